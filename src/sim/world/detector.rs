//! The simulated 2D person detector, keypoint head and person segmenter: what a real
//! network would predict from the image, with its mistakes (docs/world.md#honest-features).
//!
//! The inputs are what the image shows ([`ImageEvidence`]: occluder pixels over each
//! joint, truncation, the person's size in pixels) and two latent difficulties a real
//! image has and the world does not otherwise model: the person's (clothing, build) and
//! the view's (blur, light, background). Both also make the 3D estimate worse, so the
//! confidences are partly calibrated, as a real estimator's are. Nothing here sees the
//! 3D error multiplier, the pull toward the mean pose or the bias field.
//!
//! - Joint visibility is a prediction from how close each joint's ray passes to an
//!   occluder's edge, with noise (most mistakes near edges) and a base rate of mistakes.
//! - Boxes jitter in centre and scale in proportion to their size and sometimes merge
//!   with an overlapping person.
//! - The segmenter gives each detected person's silhouette (the body parts' outlines in
//!   the image, with jittered widths and occasionally a missing limb), from which the
//!   feature map's occlusion channel is drawn.

use super::body::{Body, CAPSULES, HEAD_CAPSULE, TORSO_CAPSULE};
use super::image::ImageEvidence;
use crate::algo::rig::Camera;
use crate::algo::skeleton::{JOINTS, ROOT};
use nalgebra::Vector2;
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Person height in pixels at which the size term of the confidences is zero.
const REFERENCE_HEIGHT_PX: f64 = 600.0;

/// Parameters of the simulated detector and segmenter. Confidence terms are logits.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorParams {
    /// Standard deviation of the per-person difficulty (logit). Range 0..3.
    pub person_difficulty: f64,
    /// Standard deviation of the per-view difficulty (logit). Range 0..3.
    pub view_difficulty: f64,
    /// How much a unit of difficulty scales the 3D error: factor exp(g d). Range 0..2.
    pub difficulty_error: f64,
    /// Standard deviation of each joint confidence's own noise (logit). Range 0..5.
    pub confidence_noise: f64,
    /// Standard deviation of a view's confidence offset that has nothing to do with the
    /// 3D error (background clutter, the network's over- or under-confidence; logit).
    /// Range 0..5.
    pub confidence_offset: f64,
    /// Confidence lost by a joint fully covered by another person (logit). Range 0..10.
    pub covered_confidence: f64,
    /// Confidence lost by a limb joint behind the own trunk (logit). Range 0..10.
    pub self_covered_confidence: f64,
    /// Confidence lost by a joint outside the image (logit). Range 0..10.
    pub truncated_confidence: f64,
    /// Confidence gained per unit of log person height in pixels (logit). Range 0..5.
    pub size_confidence: f64,
    /// Face confidence lost when seen straight from behind (logit). Range 0..10.
    pub back_face_confidence: f64,
    /// Noise of a joint's occluder margin in the visibility prediction, in body-part
    /// radii (mistakes near occluder edges). Range 0..5.
    pub visibility_edge_noise: f64,
    /// Probability of flagging a clearly visible joint as hidden. Range 0..1.
    pub visibility_false_rate: f64,
    /// Probability of flagging a hidden joint as visible. Range 0..1.
    pub visibility_miss_rate: f64,
    /// Standard deviation of the box centre's jitter per axis, fraction of its size.
    /// Range 0..1.
    pub box_jitter: f64,
    /// Standard deviation of the box's log scale. Range 0..1.
    pub box_scale_jitter: f64,
    /// Probability of merging with an overlapping person's box, per unit of their
    /// boxes' intersection over union. Range 0..1.
    pub merge_probability: f64,
    /// Standard deviation of a silhouette part's log width. Range 0..1.
    pub segment_width_jitter: f64,
    /// Probability that the segmenter misses a limb. Range 0..1.
    pub segment_dropout: f64,
}

impl Default for DetectorParams {
    fn default() -> Self {
        Self {
            person_difficulty: 0.1,
            view_difficulty: 0.5,
            difficulty_error: 0.6,
            confidence_noise: 0.9,
            confidence_offset: 0.75,
            covered_confidence: 0.5,
            self_covered_confidence: 0.5,
            truncated_confidence: 0.5,
            size_confidence: 0.1,
            back_face_confidence: 1.0,
            visibility_edge_noise: 0.9,
            visibility_false_rate: 0.07,
            visibility_miss_rate: 0.15,
            box_jitter: 0.05,
            box_scale_jitter: 0.08,
            merge_probability: 0.6,
            segment_width_jitter: 0.2,
            segment_dropout: 0.05,
        }
    }
}

impl DetectorParams {
    /// The (name, value, maximum, range text) of every parameter; all are at least 0.
    pub fn ranges(&self) -> [(&'static str, f64, f64, &'static str); 18] {
        [
            ("person_difficulty", self.person_difficulty, 3.0, "0..=3"),
            ("view_difficulty", self.view_difficulty, 3.0, "0..=3"),
            ("difficulty_error", self.difficulty_error, 2.0, "0..=2"),
            ("confidence_noise", self.confidence_noise, 5.0, "0..=5"),
            ("confidence_offset", self.confidence_offset, 5.0, "0..=5"),
            (
                "covered_confidence",
                self.covered_confidence,
                10.0,
                "0..=10",
            ),
            (
                "self_covered_confidence",
                self.self_covered_confidence,
                10.0,
                "0..=10",
            ),
            (
                "truncated_confidence",
                self.truncated_confidence,
                10.0,
                "0..=10",
            ),
            ("size_confidence", self.size_confidence, 5.0, "0..=5"),
            (
                "back_face_confidence",
                self.back_face_confidence,
                10.0,
                "0..=10",
            ),
            (
                "visibility_edge_noise",
                self.visibility_edge_noise,
                5.0,
                "0..=5",
            ),
            (
                "visibility_false_rate",
                self.visibility_false_rate,
                1.0,
                "0..=1",
            ),
            (
                "visibility_miss_rate",
                self.visibility_miss_rate,
                1.0,
                "0..=1",
            ),
            ("box_jitter", self.box_jitter, 1.0, "0..=1"),
            ("box_scale_jitter", self.box_scale_jitter, 1.0, "0..=1"),
            ("merge_probability", self.merge_probability, 1.0, "0..=1"),
            (
                "segment_width_jitter",
                self.segment_width_jitter,
                1.0,
                "0..=1",
            ),
            ("segment_dropout", self.segment_dropout, 1.0, "0..=1"),
        ]
    }
}

/// One detected person's outline in the image, as a person segmenter gives it: the
/// body parts as pixel capsules, and the person's depth for ordering overlaps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Silhouette {
    /// Per body part: end a (x, y), end b (x, y), half-width, px; width 0 when missing.
    pub parts: [[f32; 5]; CAPSULES],
    /// The outline's box, px (x0, y0, x1, y1).
    pub bbox: [f32; 4],
    /// Distance of the person from the camera along its axis, mm.
    pub depth_mm: f32,
}

impl Silhouette {
    /// The outline of nobody.
    pub const EMPTY: Self = Self {
        parts: [[0.0; 5]; CAPSULES],
        bbox: [0.0; 4],
        depth_mm: f32::INFINITY,
    };

    /// Whether pixel (x, y) lies inside the outline.
    pub fn covers(&self, x: f32, y: f32) -> bool {
        if x < self.bbox[0] || x > self.bbox[2] || y < self.bbox[1] || y > self.bbox[3] {
            return false;
        }
        self.parts.iter().any(|&[ax, ay, bx, by, r]| {
            if r <= 0.0 {
                return false;
            }
            let (dx, dy) = (bx - ax, by - ay);
            let len2 = dx * dx + dy * dy;
            let s = if len2 > 0.0 {
                (((x - ax) * dx + (y - ay) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (px, py) = (ax + s * dx - x, ay + s * dy - y);
            px * px + py * py <= r * r
        })
    }
}

/// The latent difficulties of one (person, view), logit units (positive: harder).
#[derive(Clone, Copy, Debug)]
pub struct Difficulty {
    /// The person's, the same in every view.
    pub person: f64,
    /// This view's.
    pub view: f64,
}

/// How the camera sees the person, beyond what [`ImageEvidence`] holds.
#[derive(Clone, Copy, Debug)]
pub struct Conditions {
    /// How much the camera sees the person from behind, 0..1 (the face shows only from
    /// the front).
    pub back: f64,
    /// The latent difficulties.
    pub difficulty: Difficulty,
}

impl Difficulty {
    /// The 3D error factor these difficulties imply.
    pub fn error_factor(&self, p: &DetectorParams) -> f64 {
        (p.difficulty_error * (self.person + self.view)).exp()
    }
}

/// What the detector, keypoint head and segmenter report for one detected person.
#[derive(Clone, Copy, Debug)]
pub struct Detection2d {
    /// Per-joint confidence in 0..1.
    pub joint_confidence: [f32; JOINTS],
    /// Bit j: the joint is predicted hidden behind another person.
    pub occluded: u16,
    /// Bit j: the joint is predicted outside the image.
    pub truncated: u16,
    /// Box, px (x0, y0, x1, y1), clipped to the image.
    pub bbox: [f32; 4],
    /// Detection confidence in 0..1.
    pub confidence: f32,
    /// The person's outline.
    pub silhouette: Silhouette,
}

fn logistic(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// The detector's output for `bodies[target]` seen by `camera`, `seen` being the truth
/// of the image. A fixed number of draws from `rng`.
pub fn detect(
    p: &DetectorParams,
    camera: &Camera,
    bodies: &[Body],
    target: usize,
    seen: &ImageEvidence,
    conditions: Conditions,
    rng: &mut ChaCha8Rng,
) -> Detection2d {
    let Conditions { back, difficulty } = conditions;
    let height = seen.height_px().max(1.0);
    let size = (height / REFERENCE_HEIGHT_PX).ln().clamp(-2.0, 1.0);
    let hardness = difficulty.person + difficulty.view;
    let offset = p.confidence_offset * normal(rng);
    let mut joint_confidence = [0f32; JOINTS];
    let mut occluded = 0u16;
    let mut truncated = 0u16;
    for (j, jc) in joint_confidence.iter_mut().enumerate() {
        let bit = 1u16 << j;
        let margin = seen.occluder_margin[j];
        // Visibility: the margin as the network perceives it, plus base mistakes.
        let perceived = margin + p.visibility_edge_noise * normal(rng);
        let u: f64 = rng.random();
        let hidden = if margin < 0.0 {
            perceived < 0.0 && u >= p.visibility_miss_rate
        } else {
            perceived < 0.0 || u < p.visibility_false_rate
        };
        if hidden {
            occluded |= bit;
        }
        // Truncation: the joint's 2D estimate, jittered by a few percent of the
        // person's height, falls outside the image.
        let jitter = 0.03 * height;
        let out = match seen.pixels[j] {
            Some(q) => !camera.in_image(&Vector2::new(
                q.x + jitter * normal(rng),
                q.y + jitter * normal(rng),
            )),
            None => {
                normal(rng);
                normal(rng);
                true
            }
        };
        if out {
            truncated |= bit;
        }
        // Confidence: how much of the joint the image shows.
        let cover = logistic(-margin / 0.25);
        let mut z =
            2.4 - p.covered_confidence * cover + p.size_confidence * size - hardness + offset;
        if seen.self_occluded & bit != 0 {
            z -= p.self_covered_confidence;
        }
        if seen.truncated & bit != 0 {
            z -= p.truncated_confidence;
        }
        if j == 1 {
            z -= p.back_face_confidence * back;
        }
        z += p.confidence_noise * normal(rng);
        *jc = logistic(z) as f32;
    }
    let z = 3.0 - 4.0 * seen.n_occ - 3.0 * seen.n_trunc + 0.5 * size - 0.6 * hardness
        + offset
        + 0.4 * normal(rng);
    Detection2d {
        joint_confidence,
        occluded,
        truncated,
        bbox: noisy_box(p, camera, bodies, target, &seen.bbox, rng),
        confidence: logistic(z) as f32,
        silhouette: silhouette(p, camera, &bodies[target], rng),
    }
}

/// Intersection over union of two boxes (x0, y0, x1, y1).
pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: &[f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// The rough box of a person in the image from their bounding sphere (None if behind).
fn rough_box(camera: &Camera, body: &Body) -> Option<[f64; 4]> {
    let c = camera.project(&body.bound_centre)?;
    let z = camera.to_camera(&body.bound_centre).z.max(1.0);
    let r = camera.k[(0, 0)] * body.bound_radius / z;
    Some([c.x - 0.5 * r, c.y - r, c.x + 0.5 * r, c.y + r])
}

/// The detector's box: the joints' extent grown by a margin of 8% of its longer side
/// (a body is wider than its joints), jittered, sometimes merged with an overlapping
/// person's, clipped to the image (five draws).
fn noisy_box(
    p: &DetectorParams,
    camera: &Camera,
    bodies: &[Body],
    target: usize,
    joints: &[f64; 4],
    rng: &mut ChaCha8Rng,
) -> [f32; 4] {
    let margin = 0.08 * (joints[2] - joints[0]).max(joints[3] - joints[1]);
    let mut b = [
        joints[0] - margin,
        joints[1] - margin,
        joints[2] + margin,
        joints[3] + margin,
    ];
    let (w, h) = (b[2] - b[0], b[3] - b[1]);
    let scale = (p.box_scale_jitter * normal(rng)).exp();
    let cx = (b[0] + b[2]) / 2.0 + p.box_jitter * w * normal(rng);
    let cy = (b[1] + b[3]) / 2.0 + p.box_jitter * h * normal(rng);
    b = [
        cx - scale * w / 2.0,
        cy - scale * h / 2.0,
        cx + scale * w / 2.0,
        cy + scale * h / 2.0,
    ];
    let u: f64 = rng.random();
    let overlap = bodies
        .iter()
        .enumerate()
        .filter(|&(o, _)| o != target)
        .filter_map(|(_, other)| rough_box(camera, other))
        .map(|r| (iou(&b, &r), r))
        .max_by(|x, y| x.0.total_cmp(&y.0));
    if let Some((overlap, r)) = overlap
        && u < p.merge_probability * overlap
    {
        b = [
            b[0].min(r[0]),
            b[1].min(r[1]),
            b[2].max(r[2]),
            b[3].max(r[3]),
        ];
    }
    let (w_img, h_img) = (f64::from(camera.width), f64::from(camera.height));
    [
        b[0].clamp(0.0, w_img) as f32,
        b[1].clamp(0.0, h_img) as f32,
        b[2].clamp(0.0, w_img) as f32,
        b[3].clamp(0.0, h_img) as f32,
    ]
}

/// The segmenter's outline of `body`: each body part projected, its width jittered,
/// limbs sometimes missing (two draws per part).
fn silhouette(
    p: &DetectorParams,
    camera: &Camera,
    body: &Body,
    rng: &mut ChaCha8Rng,
) -> Silhouette {
    let f = camera.k[(0, 0)];
    let mut out = Silhouette {
        depth_mm: camera
            .to_camera(&body.pose.joints[ROOT].cast::<f64>())
            .z
            .max(1.0) as f32,
        ..Silhouette::EMPTY
    };
    let mut bbox = [
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    for (k, cap) in body.capsules.iter().enumerate() {
        let width = (p.segment_width_jitter * normal(rng)).exp();
        let dropped = rng.random::<f64>() < p.segment_dropout;
        if dropped && k != TORSO_CAPSULE && k != HEAD_CAPSULE {
            continue;
        }
        let (Some(a), Some(b)) = (camera.project(&cap.a), camera.project(&cap.b)) else {
            continue;
        };
        let z = camera.to_camera(&((cap.a + cap.b) / 2.0)).z;
        if z <= 1.0 {
            continue;
        }
        let r = (f * cap.radius / z * width) as f32;
        let (a, b) = (a.cast::<f32>(), b.cast::<f32>());
        out.parts[k] = [a.x, a.y, b.x, b.y, r];
        bbox[0] = bbox[0].min(a.x.min(b.x) - r);
        bbox[1] = bbox[1].min(a.y.min(b.y) - r);
        bbox[2] = bbox[2].max(a.x.max(b.x) + r);
        bbox[3] = bbox[3].max(a.y.max(b.y) + r);
    }
    if bbox[0] <= bbox[2] {
        out.bbox = bbox;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_silhouette_covers_its_parts_and_nothing_far_away() {
        let mut s = Silhouette::EMPTY;
        s.parts[0] = [100.0, 100.0, 100.0, 300.0, 20.0];
        s.bbox = [80.0, 80.0, 120.0, 320.0];
        assert!(s.covers(100.0, 200.0));
        assert!(s.covers(115.0, 300.0));
        assert!(!s.covers(130.0, 200.0));
        assert!(!s.covers(100.0, 330.0));
        assert!(!Silhouette::EMPTY.covers(0.0, 0.0));
    }

    #[test]
    fn iou_of_equal_disjoint_and_half_overlapping_boxes() {
        let a = [0.0, 0.0, 2.0, 2.0];
        assert!((iou(&a, &a) - 1.0).abs() < 1e-12);
        assert_eq!(iou(&a, &[3.0, 3.0, 4.0, 4.0]), 0.0);
        assert!((iou(&a, &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn default_parameters_are_in_range() {
        for (name, v, hi, _) in DetectorParams::default().ranges() {
            assert!((0.0..=hi).contains(&v), "{name}");
        }
    }
}
