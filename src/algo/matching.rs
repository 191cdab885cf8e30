//! Matching detections to people by appearance (docs/method.md): the Hungarian algorithm on
//! the cost c = ||u_j - m_l||^2 between a detection's instance feature and a person's
//! appearance model; an assignment costing more than the threshold (0.5) means the
//! person is not visible in this view.
//!
//! Hand-written rather than taken from a crate because it runs inside the control
//! cycle: fixed-size arrays, no allocation (the crates allocate per call).

use crate::algo::skeleton::MAX_PEOPLE;

/// Cost above which an assignment means "not visible here" (docs/method.md: C = 0.5).
pub const COST_THRESHOLD: f32 = 0.5;

/// Squared Euclidean distance between two features.
pub fn cost(u: &[f32], m: &[f32]) -> f32 {
    u.iter().zip(m).map(|(a, b)| (a - b) * (a - b)).sum()
}

/// Optimal assignment of `rows` detections to `cols` people for the cost matrix
/// `c[row][col]` (only the top-left rows x cols block is read). Returns, per person, the
/// assigned detection or None when unassigned or costlier than `threshold`.
pub fn assign(
    c: &[[f32; MAX_PEOPLE]; MAX_PEOPLE],
    rows: usize,
    cols: usize,
    threshold: f32,
) -> [Option<usize>; MAX_PEOPLE] {
    let n = rows.max(cols).min(MAX_PEOPLE);
    let mut out = [None; MAX_PEOPLE];
    if n == 0 {
        return out;
    }
    // Square matrix padded with a large cost for dummy rows/columns.
    const PAD: f64 = 1e6;
    let at = |i: usize, j: usize| -> f64 {
        if i < rows && j < cols {
            let v = f64::from(c[i][j]);
            if v.is_finite() { v } else { PAD }
        } else {
            PAD
        }
    };
    // Jonker-Volgenant style potentials (e-maxx formulation), 1-based with slot 0 spare.
    let mut u = [0f64; MAX_PEOPLE + 1];
    let mut v = [0f64; MAX_PEOPLE + 1];
    let mut p = [0usize; MAX_PEOPLE + 1];
    let mut way = [0usize; MAX_PEOPLE + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = [f64::INFINITY; MAX_PEOPLE + 1];
        let mut used = [false; MAX_PEOPLE + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=n {
                if !used[j] {
                    let cur = at(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    for j in 1..=n {
        let i = p[j];
        if i >= 1 && i - 1 < rows && j - 1 < cols && at(i - 1, j - 1) <= f64::from(threshold) {
            out[j - 1] = Some(i - 1);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::prelude::*;
    use rand_chacha::ChaCha8Rng;

    fn brute(c: &[[f32; MAX_PEOPLE]; MAX_PEOPLE], n: usize) -> f32 {
        // Minimum total over all permutations (n <= 6).
        fn rec(
            c: &[[f32; MAX_PEOPLE]; MAX_PEOPLE],
            n: usize,
            row: usize,
            used: &mut [bool; MAX_PEOPLE],
        ) -> f32 {
            if row == n {
                return 0.0;
            }
            let mut best = f32::INFINITY;
            for j in 0..n {
                if !used[j] {
                    used[j] = true;
                    best = best.min(c[row][j] + rec(c, n, row + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        rec(c, n, 0, &mut [false; MAX_PEOPLE])
    }

    #[test]
    fn assignment_is_optimal_on_thousands_of_random_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let n = rng.random_range(1..=6);
            let mut c = [[0f32; MAX_PEOPLE]; MAX_PEOPLE];
            for row in c.iter_mut().take(n) {
                for v in row.iter_mut().take(n) {
                    *v = rng.random_range(0.0..4.0);
                }
            }
            let a = assign(&c, n, n, f32::INFINITY);
            let total: f32 = (0..n).map(|j| c[a[j].unwrap()][j]).sum();
            assert!((total - brute(&c, n)).abs() < 1e-4);
        }
    }

    #[test]
    fn costly_assignments_mean_not_visible() {
        let mut c = [[9f32; MAX_PEOPLE]; MAX_PEOPLE];
        c[0][1] = 0.1;
        let a = assign(&c, 1, 3, COST_THRESHOLD);
        assert_eq!(a[..3], [None, Some(0), None]);
    }

    #[test]
    fn more_detections_than_people_leave_the_worst_unassigned() {
        let mut c = [[9f32; MAX_PEOPLE]; MAX_PEOPLE];
        c[0][0] = 0.3;
        c[1][0] = 0.1;
        c[2][1] = 0.2;
        let a = assign(&c, 3, 2, COST_THRESHOLD);
        assert_eq!(a[..2], [Some(1), Some(2)]);
    }

    #[test]
    fn no_detection_gives_no_assignment() {
        let c = [[0f32; MAX_PEOPLE]; MAX_PEOPLE];
        assert_eq!(assign(&c, 0, 4, COST_THRESHOLD), [None; MAX_PEOPLE]);
        assert_eq!(assign(&c, 0, 0, COST_THRESHOLD), [None; MAX_PEOPLE]);
    }
}
