//! The fixed-k baselines at the agent's flight time: a baseline is played at the two
//! view counts k and k + 1 whose mean travel per active-view brackets the agent's, and
//! its error is interpolated linearly in travel time at the agent's travel.

use super::eval::Cell;
use std::collections::BTreeMap;

/// One baseline at the agent's flight time (`all` scenes).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EqualTime {
    /// The baseline's row name ("Rand-M", ...).
    pub model: String,
    /// The agent's (auto) mean travel per active-view, s: where it is compared.
    pub travel_s: f64,
    /// The baseline's error interpolated at that travel, mm.
    pub error_mm: f64,
    /// Its views interpolated the same way.
    pub views: f64,
    /// The view counts played around it: (k, travel s, error mm) at k and k + 1 (the
    /// same twice when the agent's travel is beyond the most views').
    pub bracket: [(usize, f64, f64); 2],
    /// The agent travelled longer than the baseline does at the most views: the error
    /// is the one at the most views, not interpolated.
    pub beyond_most_views: bool,
}

/// Cells of one baseline by view count, played when first asked for.
struct Played<'a> {
    cells: BTreeMap<usize, Cell>,
    play_at: &'a mut dyn FnMut(usize) -> Cell,
}

impl Played<'_> {
    fn at(&mut self, k: usize) -> Cell {
        if let Some(c) = self.cells.get(&k) {
            return *c;
        }
        let c = (self.play_at)(k);
        self.cells.insert(k, c);
        c
    }
}

/// `model` at the agent's travel `travel_s` (s per active-view): `known` is its row at
/// one k, `play_at(k)` plays it at another (1..=`max_views`).
pub fn at_travel(
    model: &str,
    travel_s: f64,
    known: (usize, Cell),
    max_views: usize,
    play_at: &mut dyn FnMut(usize) -> Cell,
) -> EqualTime {
    let max_views = max_views.max(1);
    let mut p = Played {
        cells: BTreeMap::from([known]),
        play_at,
    };
    // First guess from the known row's travel per move; one view never travels.
    let (k0, c0) = known;
    let per_move = if k0 > 1 {
        c0.travel_s / (k0 - 1) as f64
    } else {
        0.0
    };
    let mut lo = if per_move > 0.0 {
        (1.0 + travel_s / per_move).floor().min(max_views as f64) as usize
    } else {
        1
    }
    .clamp(1, max_views);
    while lo > 1 && p.at(lo).travel_s > travel_s {
        lo -= 1;
    }
    while lo < max_views && p.at(lo + 1).travel_s <= travel_s {
        lo += 1;
    }
    let a = p.at(lo);
    let point = |k: usize, c: Cell| (k, c.travel_s, c.error_mm);
    if lo == max_views {
        return EqualTime {
            model: model.to_string(),
            travel_s,
            error_mm: a.error_mm,
            views: a.views,
            bracket: [point(lo, a); 2],
            beyond_most_views: a.travel_s < travel_s,
        };
    }
    let b = p.at(lo + 1);
    let span = b.travel_s - a.travel_s;
    let w = if span > 0.0 {
        ((travel_s - a.travel_s) / span).clamp(0.0, 1.0)
    } else {
        0.0
    };
    EqualTime {
        model: model.to_string(),
        travel_s,
        error_mm: a.error_mm + w * (b.error_mm - a.error_mm),
        views: a.views + w * (b.views - a.views),
        bracket: [point(lo, a), point(lo + 1, b)],
        beyond_most_views: false,
    }
}

/// The comparisons as text (nothing without any).
pub fn table(rows: &[EqualTime]) -> String {
    let Some(first) = rows.first() else {
        return String::new();
    };
    let mut s = format!(
        "at the agent's flight time ({:.2} s per active-view; error interpolated between k views):\n",
        first.travel_s
    );
    for r in rows {
        let [(k1, t1, _), (k2, t2, _)] = r.bracket;
        s += &format!(
            "{:<22} {:>6.2} views {:>8.1} mm  (k = {k1}: {t1:.2} s, k = {k2}: {t2:.2} s){}\n",
            r.model,
            r.views,
            r.error_mm,
            if r.beyond_most_views {
                "  beyond the most views"
            } else {
                ""
            }
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(k: usize) -> Cell {
        Cell {
            error_mm: 200.0 - 10.0 * k as f64,
            views: k as f64,
            views_fused: k as f64,
            travel_s: 2.0 * (k - 1) as f64,
            active_views: 10,
        }
    }

    #[test]
    fn the_error_is_interpolated_between_the_view_counts_that_bracket_the_travel() {
        let mut asked = Vec::new();
        let mut play = |k: usize| {
            asked.push(k);
            cell(k)
        };
        let r = at_travel("Rand-M", 5.0, (4, cell(4)), 10, &mut play);
        assert_eq!(r.bracket[0].0, 3);
        assert_eq!(r.bracket[1].0, 4);
        assert!((r.error_mm - 165.0).abs() < 1e-9, "{r:?}");
        assert!((r.views - 3.5).abs() < 1e-9);
        assert!(!r.beyond_most_views);
        assert_eq!(asked, vec![3]);
        let far = at_travel("Rand-M", 50.0, (4, cell(4)), 6, &mut cell);
        assert!(far.beyond_most_views);
        assert_eq!(far.error_mm, cell(6).error_mm);
        let none = at_travel("Rand-M", 0.0, (4, cell(4)), 6, &mut cell);
        assert_eq!(none.error_mm, cell(1).error_mm);
        assert!(table(&[r]).contains("Rand-M"));
    }
}
