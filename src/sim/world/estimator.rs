//! The simulated monocular 3D pose estimator and person detector of the synthetic world.
//!
//! For one (camera, person, instant) it returns what a real single-image estimator
//! would: a detection (box, confidence, 50-d appearance feature) and a 15-joint 3D pose
//! whose errors depend on what that camera sees:
//! - occlusion of each joint by other people (camera-to-joint rays against capsules),
//!   self-occlusion of limbs by the own torso and head, truncation by the image frame;
//! - the viewpoint relative to the person (worse from behind and from steep elevations,
//!   left/right confusions from behind) and the distance;
//! - errors mostly along the camera's depth axis;
//! - uncertain joints regress toward a mean pose, the same in every such view, so bad
//!   views are consistently wrong (as real estimators are) and fusing them hurts;
//! - a smooth person-specific bias over the viewing sphere and time, so nearby views and
//!   consecutive instants err alike and fusing many random views is no free win.
//!
//! Ground truth never leaves through a [`ViewEstimate`] field: every field is what the
//! camera's image would support.

use super::body::{Body, BoneLengths, Ground, neutral_pose};
use super::detector::{Conditions, DetectorParams, Difficulty, Silhouette, detect};
use super::image::ImageEvidence;
use super::scene::{Scene, mix64};
use crate::algo::rig::Camera;
use crate::algo::skeleton::{JOINTS, MIRROR, Pose, ROOT};
use nalgebra::{Matrix3, Vector3};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

pub use crate::msg::FEATURE_DIM;

/// Number of random Fourier terms in each smooth random field.
const FIELD_TERMS: usize = 16;

/// Parameters of the simulated estimator. Units: millimetres, radians, seconds.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorParams {
    /// Per-axis standard deviation of the independent (per view, per instant) joint
    /// noise across the image plane, mm. Range 0..500.
    pub noise_mm: f64,
    /// Per-axis standard deviation of the smooth view- and time-dependent bias across the
    /// image plane, mm. Range 0..500.
    pub bias_mm: f64,
    /// Angular correlation length of the bias over the viewing sphere, rad. Range 0.05..3.
    pub bias_angle_rad: f64,
    /// Correlation time of the bias, s. Range 0.1..1000.
    pub bias_time_s: f64,
    /// Error along the camera's depth axis relative to the image-plane error. Range 1..10.
    pub depth_ratio: f64,
    /// Standard deviation of the person's absolute position error along depth, mm.
    pub root_depth_mm: f64,
    /// Quality loss from behind: error factor 1 + q (1 - cos(facing angle)) / 2.
    pub facing_quality: f64,
    /// Quality loss from steep elevations: an extra q at and above `steep_elevation_rad`.
    pub steep_quality: f64,
    /// Elevation (seen from the person's pelvis) where views start to count as steep, rad.
    pub steep_elevation_rad: f64,
    /// Distance at which the distance factor is 1, mm.
    pub reference_distance_mm: f64,
    /// How far a joint occluded by another person is pulled toward the mean pose (0..1).
    pub occlusion_pull: f64,
    /// How far a limb joint hidden behind the own torso or head is pulled (0..1).
    pub self_occlusion_pull: f64,
    /// How far a joint outside the image is pulled (0..1).
    pub truncation_pull: f64,
    /// How far every joint is pulled toward the mean pose per unit of quality loss.
    pub quality_pull: f64,
    /// Extra error gain for occluded or truncated joints.
    pub hidden_noise_gain: f64,
    /// Probability of a left/right confusion when seen straight from behind (0..1).
    pub swap_probability: f64,
    /// Probability of missing a fully visible person (0..1).
    pub miss_base: f64,
    /// Extra miss probability at full occlusion, scaled by the occluded fraction squared.
    pub miss_occluded: f64,
    /// Noise of the appearance feature (per dimension of a unit vector).
    pub feature_noise: f64,
    /// How much the appearance feature changes from the front to the back of a person,
    /// relative to their identity (0: a perfect re-identification feature).
    pub feature_view_change: f64,
    /// How strongly an occluder's appearance leaks into the feature, per occluded fraction.
    pub feature_contamination: f64,
    /// The 2D detector, keypoint head and segmenter.
    pub detector: DetectorParams,
}

impl Default for EstimatorParams {
    fn default() -> Self {
        Self {
            noise_mm: 22.0,
            bias_mm: 25.0,
            bias_angle_rad: 0.6,
            bias_time_s: 3.0,
            depth_ratio: 2.2,
            root_depth_mm: 50.0,
            facing_quality: 0.8,
            steep_quality: 0.6,
            steep_elevation_rad: 0.61,
            reference_distance_mm: 2750.0,
            occlusion_pull: 0.35,
            self_occlusion_pull: 0.3,
            truncation_pull: 0.3,
            quality_pull: 0.35,
            hidden_noise_gain: 1.1,
            swap_probability: 0.45,
            miss_base: 0.02,
            miss_occluded: 0.9,
            feature_noise: 0.05,
            feature_view_change: 0.35,
            feature_contamination: 0.9,
            detector: DetectorParams::default(),
        }
    }
}

/// A parameter outside its range.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("estimator parameter `{field}` = {value}: expected {expected}")]
pub struct ParamError {
    /// The parameter's name as in the TOML file.
    pub field: &'static str,
    /// The value found.
    pub value: f64,
    /// The allowed range.
    pub expected: &'static str,
}

impl EstimatorParams {
    /// Checks every parameter against its range (NaN never passes).
    pub fn validate(&self) -> Result<(), ParamError> {
        let checks: [(&'static str, f64, f64, f64, &'static str); 21] = [
            ("noise_mm", self.noise_mm, 0.0, 500.0, "0..=500"),
            ("bias_mm", self.bias_mm, 0.0, 500.0, "0..=500"),
            ("bias_angle_rad", self.bias_angle_rad, 0.05, 3.0, "0.05..=3"),
            ("bias_time_s", self.bias_time_s, 0.1, 1000.0, "0.1..=1000"),
            ("depth_ratio", self.depth_ratio, 1.0, 10.0, "1..=10"),
            ("root_depth_mm", self.root_depth_mm, 0.0, 1000.0, "0..=1000"),
            ("facing_quality", self.facing_quality, 0.0, 5.0, "0..=5"),
            ("steep_quality", self.steep_quality, 0.0, 5.0, "0..=5"),
            (
                "steep_elevation_rad",
                self.steep_elevation_rad,
                0.0,
                1.5,
                "0..=1.5",
            ),
            (
                "reference_distance_mm",
                self.reference_distance_mm,
                100.0,
                100_000.0,
                "100..=100000",
            ),
            ("occlusion_pull", self.occlusion_pull, 0.0, 1.0, "0..=1"),
            (
                "self_occlusion_pull",
                self.self_occlusion_pull,
                0.0,
                1.0,
                "0..=1",
            ),
            ("truncation_pull", self.truncation_pull, 0.0, 1.0, "0..=1"),
            ("quality_pull", self.quality_pull, 0.0, 1.0, "0..=1"),
            (
                "hidden_noise_gain",
                self.hidden_noise_gain,
                0.0,
                10.0,
                "0..=10",
            ),
            ("swap_probability", self.swap_probability, 0.0, 1.0, "0..=1"),
            ("miss_base", self.miss_base, 0.0, 1.0, "0..=1"),
            ("miss_occluded", self.miss_occluded, 0.0, 1.0, "0..=1"),
            ("feature_noise", self.feature_noise, 0.0, 1.0, "0..=1"),
            (
                "feature_view_change",
                self.feature_view_change,
                0.0,
                2.0,
                "0..=2",
            ),
            (
                "feature_contamination",
                self.feature_contamination,
                0.0,
                5.0,
                "0..=5",
            ),
        ];
        let detector = self
            .detector
            .ranges()
            .map(|(f, v, hi, e)| (f, v, 0.0, hi, e));
        for (field, value, lo, hi, expected) in checks.into_iter().chain(detector) {
            if !(lo..=hi).contains(&value) {
                return Err(ParamError {
                    field,
                    value,
                    expected,
                });
            }
        }
        Ok(())
    }
}

/// What the simulated estimator and detector report for one person in one view.
#[derive(Clone, Copy, Debug)]
pub struct ViewEstimate {
    /// Whether the detector found the person (if not, every other field is empty).
    pub detected: bool,
    /// Estimated 3D pose in the world frame (mm); all-NaN when not detected.
    pub pose: Pose,
    /// The keypoint head's per-joint confidence in 0..1 (low for joints it cannot see).
    pub joint_confidence: [f32; JOINTS],
    /// Bit j set: the detector predicts joint j hidden behind another person.
    pub occluded: u16,
    /// Bit j set: the detector predicts joint j outside the image.
    pub truncated: u16,
    /// The detector's bounding box in pixels (x0, y0, x1, y1), clipped to the image.
    pub bbox: [f32; 4],
    /// The segmenter's outline of the person.
    pub silhouette: Silhouette,
    /// Detector confidence in 0..1.
    pub confidence: f32,
    /// Unit-norm appearance feature for re-identification.
    pub feature: [f32; FEATURE_DIM],
}

impl ViewEstimate {
    /// The record of a person the detector missed.
    pub fn missed() -> Self {
        Self {
            detected: false,
            pose: Pose::missing(),
            joint_confidence: [0.0; JOINTS],
            occluded: 0,
            truncated: 0,
            bbox: [0.0; 4],
            silhouette: Silhouette::EMPTY,
            confidence: 0.0,
            feature: [0.0; FEATURE_DIM],
        }
    }
}

/// A smooth random scalar field over (unit viewing direction, time) with unit variance:
/// random Fourier features of a Gaussian kernel. Many fields share one basis and differ
/// in their amplitudes.
#[derive(Clone, Debug)]
struct FieldBasis {
    wave: [Vector3<f64>; FIELD_TERMS],
    freq: [f64; FIELD_TERMS],
    phase: [f64; FIELD_TERMS],
}

impl FieldBasis {
    fn new(rng: &mut ChaCha8Rng, angle: f64, time: f64) -> Self {
        let mut n = || rng.sample::<f64, _>(StandardNormal);
        let wave = std::array::from_fn(|_| Vector3::new(n(), n(), n()) / angle);
        let freq = std::array::from_fn(|_| n() / time);
        let phase = std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU));
        Self { wave, freq, phase }
    }

    fn eval(&self, v: &Vector3<f64>, t: f64, out: &mut [f64; FIELD_TERMS]) {
        for (m, o) in out.iter_mut().enumerate() {
            *o = (self.wave[m].dot(v) + self.freq[m] * t + self.phase[m]).cos();
        }
    }
}

fn random_amplitudes(rng: &mut ChaCha8Rng) -> [f64; FIELD_TERMS] {
    let s = (2.0 / FIELD_TERMS as f64).sqrt();
    std::array::from_fn(|_| s * rng.sample::<f64, _>(StandardNormal))
}

fn dot(a: &[f64; FIELD_TERMS], b: &[f64; FIELD_TERMS]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Person-specific parts of the estimator: bias fields, appearance and mean pose.
#[derive(Clone, Debug)]
struct PersonModel {
    basis: FieldBasis,
    /// Bias amplitudes per joint and person-frame axis (forward, left, up).
    bias: [[[f64; FIELD_TERMS]; 3]; JOINTS],
    swap: [f64; FIELD_TERMS],
    root: [f64; FIELD_TERMS],
    /// Unit appearance identity: what a re-identification feature of this person
    /// looks like from the front.
    identity: [f32; FEATURE_DIM],
    /// Unit direction the feature drifts in as the person is seen from behind.
    back_change: [f32; FEATURE_DIM],
    /// Mean (neutral standing) pose relative to the root in the person frame
    /// (forward, left, up), mm.
    mean_pose: [Vector3<f64>; JOINTS],
    /// How hard the person is for the detector and estimator (logit units).
    difficulty: f64,
}

fn unit_vector(rng: &mut ChaCha8Rng) -> [f32; FEATURE_DIM] {
    let mut v: [f32; FEATURE_DIM] = std::array::from_fn(|_| rng.sample::<f32, _>(StandardNormal));
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
    v.iter_mut().for_each(|x| *x /= n);
    v
}

/// How much of a person's appearance identity all people share (features of two
/// people have cosine similarity of about its square, as real re-identification
/// features of different people are positively correlated).
const SHARED_APPEARANCE: f32 = 0.5;

/// The appearance all people share, the same in every scene.
fn shared_appearance() -> [f32; FEATURE_DIM] {
    unit_vector(&mut ChaCha8Rng::seed_from_u64(0x5EA5_0A99))
}

/// A person's unit identity: the shared appearance plus their own.
fn identity(shared: &[f32; FEATURE_DIM], own: &[f32; FEATURE_DIM]) -> [f32; FEATURE_DIM] {
    let w = (1.0 - SHARED_APPEARANCE * SHARED_APPEARANCE).sqrt();
    let mut v: [f32; FEATURE_DIM] =
        std::array::from_fn(|k| SHARED_APPEARANCE * shared[k] + w * own[k]);
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
    v.iter_mut().for_each(|x| *x /= n);
    v
}

impl PersonModel {
    fn new(
        seed: u64,
        bones: &BoneLengths,
        params: &EstimatorParams,
        shared: &[f32; FEATURE_DIM],
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let basis = FieldBasis::new(&mut rng, params.bias_angle_rad, params.bias_time_s);
        let bias = std::array::from_fn(|_| std::array::from_fn(|_| random_amplitudes(&mut rng)));
        let swap = random_amplitudes(&mut rng);
        let root = random_amplitudes(&mut rng);
        let identity = identity(shared, &unit_vector(&mut rng));
        let back_change = unit_vector(&mut rng);
        let difficulty = params.detector.person_difficulty * rng.sample::<f64, _>(StandardNormal);
        Self {
            basis,
            bias,
            swap,
            root,
            identity,
            back_change,
            mean_pose: neutral_pose(bones),
            difficulty,
        }
    }
}

/// The simulated estimator for one scene.
#[derive(Clone, Debug)]
pub struct Estimator {
    params: EstimatorParams,
    seed: u64,
    people: Vec<PersonModel>,
}

/// Logistic approximation of the standard normal CDF (max error about 0.01).
fn normal_cdf(x: f64) -> f64 {
    1.0 / (1.0 + (-1.702 * x).exp())
}

impl Estimator {
    /// The estimator for `scene` with validated `params`.
    pub fn new(scene: &Scene, params: EstimatorParams) -> Self {
        let shared = shared_appearance();
        let people = scene
            .people
            .iter()
            .enumerate()
            .map(|(i, p)| {
                PersonModel::new(
                    mix64(scene.seed ^ (0xE571_0000 + i as u64)),
                    &p.bones,
                    &params,
                    &shared,
                )
            })
            .collect();
        Self {
            params,
            seed: scene.seed,
            people,
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &EstimatorParams {
        &self.params
    }

    /// Estimates `bodies[target]` (everyone in the scene at scene time `t`, from
    /// [`Scene::bodies_at`]) as seen by `camera`. Deterministic in (scene, camera
    /// centre, person, t).
    pub fn estimate(
        &self,
        camera: &Camera,
        bodies: &[Body],
        target: usize,
        t: f64,
        ground: &Ground,
    ) -> ViewEstimate {
        let p = &self.params;
        let body = &bodies[target];
        // The person's own model and noise, wherever they are in `bodies`.
        let Some(model) = self.people.get(body.person) else {
            return ViewEstimate::missed();
        };
        let mut view = Viewpoint::of(p, camera, body, ground);
        let mut rng = self.noise_rng(&view.c, body.person, t);
        let seen = ImageEvidence::of(camera, bodies, target);

        // Detection.
        let (n_occ, n_trunc) = (seen.n_occ, seen.n_trunc);
        let miss = p.miss_base + p.miss_occluded * n_occ * n_occ + 0.9 * n_trunc * n_trunc;
        let u_miss: f64 = rng.random();
        let bbox = seen.bbox;
        let visible_box = bbox[2] > bbox[0] && bbox[3] > bbox[1];
        if !visible_box || n_trunc > 0.6 || u_miss < miss {
            return ViewEstimate::missed();
        }
        let difficulty = Difficulty {
            person: model.difficulty,
            view: p.detector.view_difficulty * rng.sample::<f64, _>(StandardNormal),
        };
        view.scale *= difficulty.error_factor(&p.detector);

        // Smooth fields at this viewpoint and time.
        let mut basis = [0.0; FIELD_TERMS];
        model.basis.eval(&view.v, t, &mut basis);
        let pose = estimated_pose(p, model, body, &view, &seen, &basis, &mut rng);

        // What the 2D networks report.
        let conditions = Conditions {
            back: (1.0 - view.cos_facing) / 2.0,
            difficulty,
        };
        let det = detect(
            &p.detector,
            camera,
            bodies,
            target,
            &seen,
            conditions,
            &mut rng,
        );
        let feature = self.appearance(model, &view, &seen, bodies, &mut rng);

        ViewEstimate {
            detected: true,
            pose,
            joint_confidence: det.joint_confidence,
            occluded: det.occluded,
            truncated: det.truncated,
            bbox: det.bbox,
            silhouette: det.silhouette,
            confidence: det.confidence,
            feature,
        }
    }

    /// The generator of a view's independent noise, keyed by scene, camera position
    /// (1 mm grid), person and time (1 ms).
    fn noise_rng(&self, c: &Vector3<f64>, target: usize, t: f64) -> ChaCha8Rng {
        let cam_key = mix64(
            (c.x.round() as i64 as u64)
                ^ mix64((c.y.round() as i64 as u64) ^ mix64(c.z.round() as i64 as u64)),
        );
        let key = mix64(
            self.seed ^ cam_key ^ mix64(target as u64 ^ ((t * 1000.0).round() as i64 as u64) << 8),
        );
        ChaCha8Rng::seed_from_u64(key)
    }

    /// The unit appearance feature: the person's identity, drifting as they are seen
    /// from behind, leakage from the main occluder, and noise (one draw per dimension).
    fn appearance(
        &self,
        model: &PersonModel,
        view: &Viewpoint,
        seen: &ImageEvidence,
        bodies: &[Body],
        rng: &mut ChaCha8Rng,
    ) -> [f32; FEATURE_DIM] {
        let p = &self.params;
        let back = ((1.0 - view.cos_facing) / 2.0) as f32;
        let occluder = seen
            .occluder_hits
            .iter()
            .enumerate()
            .max_by_key(|(_, h)| **h)
            .filter(|(_, h)| **h > 0)
            .and_then(|(o, _)| self.people.get(bodies.get(o)?.person));
        let leak = (p.feature_contamination * seen.n_occ) as f32;
        let noise = p.feature_noise as f32;
        let drift = p.feature_view_change as f32 * back;
        let mut feature = [0f32; FEATURE_DIM];
        for (k, f) in feature.iter_mut().enumerate() {
            let own = model.identity[k] + drift * model.back_change[k];
            let other = occluder.map_or(0.0, |o| o.identity[k] * leak);
            *f = own + other + noise * rng.sample::<f32, _>(StandardNormal);
        }
        let n = feature.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
        feature.iter_mut().for_each(|x| *x /= n);
        feature
    }
}

/// The truth of what `camera`'s image shows of `bodies[target]` (ray tests against
/// the true bodies): joints covered by others and outside the image (bit masks), and
/// the extent of its joints in the image, px (empty if none is in it). For measuring
/// the estimator only: nothing a camera gives.
pub fn image_truth(camera: &Camera, bodies: &[Body], target: usize) -> (u16, u16, [f64; 4]) {
    let seen = ImageEvidence::of(camera, bodies, target);
    (seen.occluded, seen.truncated, seen.bbox)
}

/// Where one camera sees one person from, and the quality loss that implies.
struct Viewpoint {
    /// Camera centre, mm.
    c: Vector3<f64>,
    /// The person's root joint, mm.
    root: Vector3<f64>,
    /// Unit depth axis: from the camera toward the root.
    depth: Vector3<f64>,
    /// The person frame: columns forward, left, up.
    frame: Matrix3<f64>,
    /// Unit direction to the camera in the person frame.
    v: Vector3<f64>,
    /// Cosine of the horizontal angle between facing and the camera (1 = in front).
    cos_facing: f64,
    /// Error factor from facing and elevation (1 = best).
    quality: f64,
    /// `quality` times the distance factor.
    scale: f64,
}

impl Viewpoint {
    /// The viewpoint of `camera` on `body`.
    fn of(p: &EstimatorParams, camera: &Camera, body: &Body, ground: &Ground) -> Self {
        let c = camera.centre_mm;
        let root = body.pose.joints[ROOT].cast::<f64>();
        let to_cam = c - root;
        let dist = to_cam.norm().max(1.0);
        let depth = -to_cam / dist;
        // The viewing direction in the person frame (forward, left, up).
        let fwd = body.facing;
        let left = ground.up.cross(&fwd);
        let frame = Matrix3::from_columns(&[fwd, left, ground.up]);
        let v = frame.transpose() * (to_cam / dist);
        let horiz = v.x.hypot(v.y).max(1e-9);
        let cos_facing = v.x / horiz;
        let elevation = v.z.clamp(-1.0, 1.0).asin();
        let steep = ((elevation - p.steep_elevation_rad) / 0.25).clamp(0.0, 1.0);
        let quality = 1.0 + p.facing_quality * (1.0 - cos_facing) / 2.0 + p.steep_quality * steep;
        let distance = 0.5 + 0.5 * dist / p.reference_distance_mm;
        Self {
            c,
            root,
            depth,
            frame,
            v,
            cos_facing,
            quality,
            scale: quality * distance,
        }
    }
}

/// The estimated pose in the world frame: root-relative joints pulled toward the mean
/// pose where uncertain plus bias and noise (three draws per joint but the root), then
/// placed with a depth error (one draw). Left and right swap in a confused view.
fn estimated_pose(
    p: &EstimatorParams,
    model: &PersonModel,
    body: &Body,
    view: &Viewpoint,
    seen: &ImageEvidence,
    basis: &[f64; FIELD_TERMS],
    rng: &mut ChaCha8Rng,
) -> Pose {
    let (root, depth, frame) = (view.root, view.depth, view.frame);
    let (occluded, truncated, self_occluded) = (seen.occluded, seen.truncated, seen.self_occluded);
    let swap_u = normal_cdf(dot(&model.swap, basis));
    let from_behind = ((0.3 - view.cos_facing) / 1.3).clamp(0.0, 1.0);
    let swapped = swap_u < p.swap_probability * from_behind;

    // Root-relative pose: pulled toward the mean pose where uncertain, plus errors.
    let mut pose = Pose::missing();
    let lateral_to_depth = p.depth_ratio - 1.0;
    for (j, &mirror) in MIRROR.iter().enumerate() {
        if j == ROOT {
            continue;
        }
        let src = if swapped { mirror } else { j };
        let truth_rel = body.pose.joints[src].cast::<f64>() - root;
        let mean_rel = frame * model.mean_pose[j];
        let bit = 1u16 << j;
        let hidden = (occluded | truncated) & bit != 0;
        let mut w = p.quality_pull * (view.quality - 1.0);
        if occluded & bit != 0 {
            w += p.occlusion_pull;
        }
        if self_occluded & bit != 0 {
            w += p.self_occlusion_pull;
        }
        if truncated & bit != 0 {
            w += p.truncation_pull;
        }
        let w = w.clamp(0.0, 0.95);
        let gain = if hidden { p.hidden_noise_gain } else { 1.0 };
        let bias_p = Vector3::new(
            dot(&model.bias[j][0], basis),
            dot(&model.bias[j][1], basis),
            dot(&model.bias[j][2], basis),
        );
        let noise = Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
        );
        let mut e = (frame * bias_p) * p.bias_mm + noise * p.noise_mm;
        e += depth * (e.dot(&depth) * lateral_to_depth);
        let est_rel = truth_rel * (1.0 - w) + mean_rel * w + e * (view.scale * gain);
        pose.joints[j] = est_rel.cast::<f32>();
    }
    // Absolute placement: the person's position errs along depth.
    let root_err = (dot(&model.root, basis) * 0.8 + 0.6 * rng.sample::<f64, _>(StandardNormal))
        * p.root_depth_mm
        * view.scale;
    let placed = root + depth * root_err;
    pose.joints[ROOT] = Vector3::zeros();
    for j in pose.joints.iter_mut() {
        *j += placed.cast::<f32>();
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::rig::{Rig, ViewAngles};
    use crate::sim::world::scene::{SceneKind, Split};

    fn setup(kind: SceneKind, index: u32) -> (Rig, Scene, Estimator) {
        let rig = Rig::panoptic_hd();
        let scene = Scene::generate(kind, Split::Train, index, &rig);
        let est = Estimator::new(&scene, EstimatorParams::default());
        (rig, scene, est)
    }

    /// A free camera on the rig's sphere at an angle relative to where `body` faces.
    fn camera_facing(rig: &Rig, body: &Body, rel_azimuth: f64, elevation: f64) -> Camera {
        let f = body.facing;
        let heading = f.z.atan2(f.x) + rel_azimuth;
        let centre = rig.point_on_sphere(ViewAngles {
            azimuth: heading,
            elevation,
        });
        let target = body.pose.joints[ROOT].cast::<f64>();
        Camera::look_at(
            "free",
            centre,
            target,
            Vector3::new(0.0, -1.0, 0.0),
            &rig.cameras()[0],
        )
    }

    #[test]
    fn views_from_behind_err_more_than_views_from_the_front() {
        let (rig, scene, est) = setup(SceneKind::Pose, 1);
        let (mut front, mut back) = (0.0, 0.0);
        let mut bodies = Vec::new();
        for i in 0..200 {
            let t = i as f64 * 0.5;
            scene.bodies_at(t, &mut bodies);
            let truth = bodies[0].pose;
            for (acc, rel) in [(&mut front, 0.0), (&mut back, std::f64::consts::PI)] {
                let cam = camera_facing(&rig, &bodies[0], rel, 0.2);
                let e = est.estimate(&cam, &bodies, 0, t, &scene.ground);
                let err = if e.detected {
                    e.pose.mpjpe_root_aligned(&truth).unwrap()
                } else {
                    0.0
                };
                *acc += err;
            }
        }
        assert!(back > 1.25 * front, "back {back:.0} vs front {front:.0}");
    }

    #[test]
    fn joints_hidden_by_other_people_err_more_than_visible_ones() {
        let (rig, scene, est) = setup(SceneKind::Mafia, 2);
        let mut bodies = Vec::new();
        let (mut hid, mut nh, mut vis, mut nv) = (0.0, 0, 0.0, 0);
        for i in 0..10 {
            let t = 1.0 + i as f64;
            scene.bodies_at(t, &mut bodies);
            for cam in rig.cameras() {
                for target in 0..bodies.len() {
                    let e = est.estimate(cam, &bodies, target, t, &scene.ground);
                    if !e.detected {
                        continue;
                    }
                    let truth = &bodies[target].pose;
                    let shift = truth.joints[ROOT] - e.pose.joints[ROOT];
                    let (occluded, _, _) = image_truth(cam, &bodies, target);
                    for j in 0..JOINTS {
                        let d = (e.pose.joints[j] + shift - truth.joints[j]).norm() as f64;
                        if occluded & (1 << j) != 0 {
                            hid += d;
                            nh += 1;
                        } else {
                            vis += d;
                            nv += 1;
                        }
                    }
                }
            }
        }
        assert!(
            nh > 100,
            "too few occluded joints ({nh}) for the test to mean anything"
        );
        let (hid, vis) = (hid / nh as f64, vis / nv as f64);
        assert!(
            hid > 1.2 * vis,
            "occluded {hid:.0} mm vs visible {vis:.0} mm"
        );
    }

    #[test]
    fn nearby_views_err_alike_and_distant_views_do_not() {
        let (rig, scene, est) = setup(SceneKind::Pose, 3);
        let mut bodies = Vec::new();
        let (mut near, mut far) = (0.0, 0.0);
        for i in 0..100 {
            let t = i as f64 * 0.7;
            scene.bodies_at(t, &mut bodies);
            let rel = |a: f64| {
                let e = est.estimate(
                    &camera_facing(&rig, &bodies[0], a, 0.1),
                    &bodies,
                    0,
                    t,
                    &scene.ground,
                );
                e.detected.then_some(e.pose)
            };
            let (Some(a), Some(b), Some(c)) = (rel(0.5), rel(0.55), rel(0.5 + 1.6)) else {
                continue;
            };
            let diff = |p: &Pose, q: &Pose| {
                let (rp, rq) = (p.joints[ROOT], q.joints[ROOT]);
                (0..JOINTS)
                    .map(|j| ((p.joints[j] - rp) - (q.joints[j] - rq)).norm() as f64)
                    .sum::<f64>()
            };
            near += diff(&a, &b);
            far += diff(&a, &c);
        }
        assert!(far > 1.5 * near, "near {near:.0} far {far:.0}");
    }

    #[test]
    fn a_free_camera_anywhere_on_the_sphere_sees_the_person() {
        let (rig, scene, est) = setup(SceneKind::Pose, 0);
        let mut bodies = Vec::new();
        scene.bodies_at(2.0, &mut bodies);
        let (lo, hi) = rig.elevation_range();
        let mut seen = 0;
        let mut total = 0;
        for a in 0..36 {
            for e in 0..5 {
                let angles = ViewAngles {
                    azimuth: -std::f64::consts::PI + a as f64 * 10f64.to_radians(),
                    elevation: lo + (hi - lo) * e as f64 / 4.0,
                };
                let centre = rig.point_on_sphere(angles);
                let cam = Camera::look_at(
                    "free",
                    centre,
                    rig.sphere().centre_mm,
                    Vector3::new(0.0, -1.0, 0.0),
                    &rig.cameras()[0],
                );
                let v = est.estimate(&cam, &bodies, 0, 2.0, &scene.ground);
                total += 1;
                if v.detected {
                    seen += 1;
                    assert!(v.pose.present() == JOINTS);
                }
            }
        }
        assert!(
            seen * 10 >= total * 9,
            "seen from only {seen} of {total} free viewpoints"
        );
    }

    #[test]
    fn estimates_are_deterministic_finite_and_carry_unit_features() {
        let (rig, scene, est) = setup(SceneKind::Ultimatum, 5);
        let mut bodies = Vec::new();
        scene.bodies_at(3.3, &mut bodies);
        for cam in rig.cameras() {
            for target in 0..bodies.len() {
                let a = est.estimate(cam, &bodies, target, 3.3, &scene.ground);
                let b = est.estimate(cam, &bodies, target, 3.3, &scene.ground);
                assert_eq!(a.detected, b.detected);
                assert_eq!(format!("{:?}", a.pose), format!("{:?}", b.pose));
                assert_eq!(a.feature, b.feature);
                if a.detected {
                    assert_eq!(a.pose.present(), JOINTS);
                    let n: f32 = a.feature.iter().map(|x| x * x).sum();
                    assert!((n - 1.0).abs() < 1e-4);
                    assert!(a.bbox[0] < a.bbox[2] && a.bbox[1] < a.bbox[3]);
                    assert!((0.0..=1.0).contains(&a.confidence));
                }
            }
        }
    }

    #[test]
    fn appearance_features_are_closest_to_their_own_person() {
        let (rig, scene, est) = setup(SceneKind::Ultimatum, 6);
        let mut bodies = Vec::new();
        let (mut own, mut other, mut n) = (0.0, 0.0, 0);
        for i in 0..5 {
            let t = i as f64 * 2.0;
            scene.bodies_at(t, &mut bodies);
            for cam in rig.cameras() {
                let views: Vec<_> = (0..bodies.len())
                    .map(|p| est.estimate(cam, &bodies, p, t, &scene.ground))
                    .collect();
                for (p, v) in views.iter().enumerate() {
                    if !v.detected || v.occluded != 0 {
                        continue;
                    }
                    let m = &est.people[p].identity;
                    own += v
                        .feature
                        .iter()
                        .zip(m)
                        .map(|(a, b)| (a - b).powi(2))
                        .sum::<f32>() as f64;
                    let q = (p + 1) % bodies.len();
                    let m = &est.people[q].identity;
                    other += v
                        .feature
                        .iter()
                        .zip(m)
                        .map(|(a, b)| (a - b).powi(2))
                        .sum::<f32>() as f64;
                    n += 1;
                }
            }
        }
        let (own, other) = (own / n as f64, other / n as f64);
        assert!(
            own < 0.5 && other > 1.0,
            "own {own:.3} other {other:.3} (matching threshold 0.5)"
        );
    }

    #[test]
    fn parameters_out_of_range_or_nan_are_rejected_by_name() {
        assert!(EstimatorParams::default().validate().is_ok());
        let p = EstimatorParams {
            depth_ratio: f64::NAN,
            ..EstimatorParams::default()
        };
        assert_eq!(p.validate().unwrap_err().field, "depth_ratio");
        let p = EstimatorParams {
            miss_base: -0.1,
            ..EstimatorParams::default()
        };
        assert_eq!(p.validate().unwrap_err().field, "miss_base");
    }
}
