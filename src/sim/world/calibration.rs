//! How much the estimator's outputs tell about its own error, and how close its 2D
//! outputs are to the truth: the calibration figures of `world stats`
//! (docs/world.md#honest-features).
//!
//! A real monocular estimator's confidences are only loosely related to its 3D error.
//! If a world's confidences read out the error, a policy that stops on them wins on a
//! leak, not on looking; these figures measure that.

use super::detector::iou;
use crate::algo::skeleton::JOINTS;
use nalgebra::{DMatrix, DVector};

/// Regressors of the linear fit: 15 joint confidences, the occluded and truncated
/// joint counts.
const REGRESSORS: usize = JOINTS + 2;

/// One detected single view: what the estimator said, its error, and the truth of
/// the image.
#[derive(Clone, Copy, Debug)]
pub struct ViewSample {
    /// Root-aligned MPJPE of the view's pose against the truth, mm.
    pub error_mm: f64,
    /// The estimator's per-joint confidences.
    pub joint_confidence: [f32; JOINTS],
    /// The estimator's bit masks: joints covered by others, joints outside the image.
    pub occluded: u16,
    /// See `occluded`.
    pub truncated: u16,
    /// The true bit masks of the image (ray tests against the true bodies).
    pub true_occluded: u16,
    /// See `true_occluded`.
    pub true_truncated: u16,
    /// The detector's box, px (x0, y0, x1, y1).
    pub bbox: [f32; 4],
    /// The true extent of the person's joints in the image, px.
    pub true_bbox: [f64; 4],
}

/// The calibration figures over a set of views.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Calibration {
    /// Views measured.
    pub views: usize,
    /// Spearman rank correlation of the single-view error with the mean joint
    /// confidence (a real estimator: weakly negative).
    pub spearman_confidence_error: f64,
    /// R^2 of a least-squares fit of the error on the 15 joint confidences and the
    /// occluded and truncated joint counts (how much of the error they explain).
    pub r2_confidence_error: f64,
    /// Fraction of joints whose hidden-or-not flag (covered by others or outside the
    /// image) agrees with the truth.
    pub visibility_accuracy: f64,
    /// Mean intersection over union of the detector's box with the true extent.
    pub box_iou: f64,
}

impl Calibration {
    /// The figures of `views` (all zero if there are fewer than two).
    pub fn of(views: &[ViewSample]) -> Self {
        if views.len() < 2 {
            return Self::default();
        }
        let errors: Vec<f64> = views.iter().map(|v| v.error_mm).collect();
        let mean_conf: Vec<f64> = views
            .iter()
            .map(|v| {
                v.joint_confidence
                    .iter()
                    .map(|&c| f64::from(c))
                    .sum::<f64>()
                    / JOINTS as f64
            })
            .collect();
        let rows: Vec<[f64; REGRESSORS]> = views.iter().map(regressors).collect();
        let agree: u32 = views
            .iter()
            .map(|v| {
                let hidden = v.occluded | v.truncated;
                let truth = v.true_occluded | v.true_truncated;
                JOINTS as u32 - ((hidden ^ truth) & ((1 << JOINTS) - 1)).count_ones()
            })
            .sum();
        Self {
            views: views.len(),
            spearman_confidence_error: spearman(&errors, &mean_conf),
            r2_confidence_error: r_squared(&rows, &errors),
            visibility_accuracy: f64::from(agree) / (views.len() * JOINTS) as f64,
            box_iou: views
                .iter()
                .map(|v| iou(&v.bbox.map(f64::from), &v.true_bbox))
                .sum::<f64>()
                / views.len() as f64,
        }
    }
}

fn regressors(v: &ViewSample) -> [f64; REGRESSORS] {
    let mut r = [0.0; REGRESSORS];
    for (d, &c) in r.iter_mut().zip(&v.joint_confidence) {
        *d = f64::from(c);
    }
    r[JOINTS] = f64::from(v.occluded.count_ones());
    r[JOINTS + 1] = f64::from(v.truncated.count_ones());
    r
}

/// Ranks of `v` from 1, ties sharing their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut out = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            out[k] = rank;
        }
        i = j + 1;
    }
    out
}

/// Pearson correlation (0 if either side is constant).
fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        0.0
    } else {
        sxy / (sxx * syy).sqrt()
    }
}

/// Spearman rank correlation of `x` and `y`.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    pearson(&ranks(x), &ranks(y))
}

/// In-sample R^2 of the least-squares fit of `y` on `rows` plus an intercept (a
/// constant regressor adds nothing; the fit is the minimum-norm solution).
pub fn r_squared(rows: &[[f64; REGRESSORS]], y: &[f64]) -> f64 {
    let n = rows.len();
    let x = DMatrix::from_fn(
        n,
        REGRESSORS + 1,
        |i, j| if j == 0 { 1.0 } else { rows[i][j - 1] },
    );
    let yv = DVector::from_column_slice(y);
    let Ok(beta) = x.clone().svd(true, true).solve(&yv, 1e-9) else {
        return 0.0;
    };
    let residual = &yv - &x * beta;
    let mean = y.iter().sum::<f64>() / n as f64;
    let total: f64 = y.iter().map(|v| (v - mean) * (v - mean)).sum();
    if total <= 0.0 {
        0.0
    } else {
        1.0 - residual.norm_squared() / total
    }
}

/// Intersection over union of two boxes (x0, y0, x1, y1).
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_is_one_for_any_increasing_map_and_minus_one_reversed() {
        let x = [1.0, 5.0, 2.0, 9.0, 3.0];
        let y: Vec<f64> = x.iter().map(|v: &f64| v.powi(3) + 1.0).collect();
        assert!((spearman(&x, &y) - 1.0).abs() < 1e-12);
        let r: Vec<f64> = y.iter().map(|v| -v).collect();
        assert!((spearman(&x, &r) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn tied_values_share_their_mean_rank() {
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), [3.5, 1.0, 3.5, 2.0]);
    }

    #[test]
    fn r_squared_is_one_for_an_exact_linear_law_and_near_zero_for_noise() {
        let rows: Vec<[f64; REGRESSORS]> = (0..60)
            .map(|i| std::array::from_fn(|j| ((i * (j + 3)) % 11) as f64))
            .collect();
        let exact: Vec<f64> = rows.iter().map(|r| 2.0 * r[0] - r[5] + 7.0).collect();
        assert!((r_squared(&rows, &exact) - 1.0).abs() < 1e-9);
        // Values unrelated to the regressors: a fit of 18 parameters on 400 points
        // explains little.
        let many: Vec<[f64; REGRESSORS]> = (0..400)
            .map(|i| std::array::from_fn(|j| ((i * 7 + j * 13) % 17) as f64))
            .collect();
        let noise: Vec<f64> = (0..400).map(|i| ((i * 7919) % 101) as f64).collect();
        assert!(r_squared(&many, &noise) < 0.1);
    }

    #[test]
    fn visibility_agreement_counts_joints() {
        let v = ViewSample {
            error_mm: 100.0,
            joint_confidence: [0.5; JOINTS],
            occluded: 0b11,
            truncated: 0,
            true_occluded: 0b1,
            true_truncated: 0b100,
            bbox: [0.0, 0.0, 1.0, 1.0],
            true_bbox: [0.0, 0.0, 1.0, 1.0],
        };
        let w = ViewSample {
            error_mm: 200.0,
            ..v
        };
        let c = Calibration::of(&[v, w]);
        assert!((c.visibility_accuracy - 13.0 / 15.0).abs() < 1e-12);
        assert_eq!(c.box_iou, 1.0);
    }
}
