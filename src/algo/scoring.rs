//! Scoring fused estimates against ground truth (simulation only): each true person is
//! matched to the fused track whose root is nearest (Hungarian on root distance), and
//! scored with root-aligned MPJPE; a person without a track within reach counts as the
//! placeholder (docs/method.md), so misses are penalised.

use crate::algo::matching::assign;
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose, ROOT};
use crate::msg::{FusedEstimate, GroundTruth};
use nalgebra::Vector3;

/// A track whose root is farther than this from a person cannot be that person, mm.
pub const MATCH_RADIUS_MM: f32 = 1000.0;

/// The score of one active-view.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ActiveViewScore {
    /// Mean root-aligned MPJPE over the true people, mm.
    pub error_mm: f64,
    /// True people scored.
    pub people: usize,
    /// People for whom no track was close enough (scored as the placeholder).
    pub missed: usize,
    /// Per true person scored, the views fused into the track scored as them (0 if
    /// missed), against the views taken ([`FusedEstimate::views`]).
    pub views_fused: Vec<u32>,
}

impl ActiveViewScore {
    /// Mean views fused per person scored.
    pub fn mean_views_fused(&self) -> f64 {
        let n = self.views_fused.len().max(1) as f64;
        self.views_fused.iter().map(|&v| f64::from(v)).sum::<f64>() / n
    }
}

/// Converts a message pose to a [`Pose`].
pub fn pose_of(p: &[[f32; 3]; JOINTS]) -> Pose {
    let mut out = Pose::missing();
    for (d, s) in out.joints.iter_mut().zip(p.iter()) {
        *d = Vector3::new(s[0], s[1], s[2]);
    }
    out
}

/// Scores `fused` against the ground truth of the same scene frame. None if the truth
/// has nobody.
pub fn score(fused: &FusedEstimate, truth: &GroundTruth) -> Option<ActiveViewScore> {
    let n_true = (truth.people as usize).min(MAX_PEOPLE);
    let n_fused = (fused.people as usize).min(MAX_PEOPLE);
    if n_true == 0 {
        return None;
    }
    let tracks: [Pose; MAX_PEOPLE] = std::array::from_fn(|j| pose_of(&fused.poses[j]));
    let mut c = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
    for (j, t) in tracks.iter().enumerate().take(n_fused) {
        if !t.has(ROOT) {
            continue;
        }
        for (p, row) in truth.poses.iter().enumerate().take(n_true) {
            let r = Vector3::from(row[ROOT]);
            // Rows are tracks, columns are people; the cost is the root distance in m.
            c[j][p] = (t.joints[ROOT] - r).norm() / 1000.0;
        }
    }
    let assigned = assign(&c, n_fused, n_true, MATCH_RADIUS_MM / 1000.0);
    let mut sum = 0.0;
    let mut missed = 0;
    let mut scored = 0;
    let mut views_fused = Vec::with_capacity(n_true);
    for (p, a) in assigned.iter().enumerate().take(n_true) {
        let gt = pose_of(&truth.poses[p]);
        let Some(e) = a.map_or_else(
            || Pose::placeholder_at(gt.joints[ROOT]).mpjpe_root_aligned(&gt),
            |j| tracks[j].mpjpe_root_aligned(&gt),
        ) else {
            continue;
        };
        if a.is_none() {
            missed += 1;
        }
        views_fused.push(a.map_or(0, |j| fused.person_views[j]));
        sum += e;
        scored += 1;
    }
    (scored > 0).then(|| ActiveViewScore {
        error_mm: sum / scored as f64,
        people: scored,
        missed,
        views_fused,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::MAX_VIEWS;

    fn person(x: f32) -> [[f32; 3]; JOINTS] {
        std::array::from_fn(|j| [x + j as f32 * 10.0, -1000.0 + j as f32, 0.0])
    }

    fn truth(xs: &[f32]) -> GroundTruth {
        let mut g = GroundTruth {
            frame: 3,
            scene_time_s: 1.0,
            publish_ns: 0,
            people: xs.len() as u32,
            poses: [[[f32::NAN; 3]; JOINTS]; MAX_PEOPLE],
        };
        for (i, &x) in xs.iter().enumerate() {
            g.poses[i] = person(x);
        }
        g
    }

    fn fused(xs: &[f32]) -> FusedEstimate {
        let mut f = FusedEstimate {
            active_view: 0,
            frame: 3,
            last_frame: 3,
            start_ns: 0,
            done_ns: 0,
            travel_ns: 0,
            views: 4,
            people: xs.len() as u32,
            view_cameras: [0; MAX_VIEWS],
            view_angles: [[0.0; 2]; MAX_VIEWS],
            poses: [[[f32::NAN; 3]; JOINTS]; MAX_PEOPLE],
            person_views: [0; MAX_PEOPLE],
        };
        for (i, &x) in xs.iter().enumerate() {
            f.poses[i] = person(x);
            f.person_views[i] = i as u32 + 3;
        }
        f
    }

    #[test]
    fn perfect_tracks_in_any_order_score_zero() {
        let s = score(&fused(&[2000.0, 0.0]), &truth(&[0.0, 2000.0])).unwrap();
        assert!(s.error_mm < 1e-6 && s.people == 2 && s.missed == 0, "{s:?}");
        assert_eq!(s.views_fused, [4, 3], "each person's track's views");
        assert_eq!(s.mean_views_fused(), 3.5);
    }

    #[test]
    fn a_person_without_a_track_counts_as_the_placeholder() {
        let s = score(&fused(&[0.0]), &truth(&[0.0, 3000.0])).unwrap();
        assert_eq!((s.people, s.missed), (2, 1));
        assert!(s.error_mm > 10.0);
        assert_eq!(s.views_fused, [3, 0], "a missed person has no view fused");
    }

    #[test]
    fn nobody_in_the_truth_gives_no_score() {
        assert!(score(&fused(&[0.0]), &truth(&[])).is_none());
    }
}
