//! The rule a practitioner writes first: look at people from the front, past nobody.
//!
//! [`FrontPolicy`] picks each next view of an active-view as the unvisited rig camera
//! that best faces the estimated torso fronts of the people it looks at (the
//! single-target agent's target, else everyone the current view detected) and whose ray
//! to each of them passes no other estimated person. It reads only the view's pose
//! estimates and detector confidences, as a camera and an estimator give them.
//!
//! It stops after k views ([`FrontPolicy::new`], `front`) or, in its auto variant
//! ([`FrontPolicy::auto`], `front-auto`), once the views taken are confident enough:
//! when the mean of [`ViewEvidence::confidence`] over the active-view's views that
//! detected the people it looks at reaches a threshold (tuned on the val split by
//! `active-pose tune front`), and at the most views in any case.
//!
//! [`ViewEvidence::confidence`]: crate::algo::policy::ViewEvidence::confidence

use crate::algo::policy::{Decision, EvidenceNeed, Policy, ViewState, random_unvisited};
use crate::algo::rig::Rig;
use crate::algo::skeleton::{Pose, ROOT};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Joints of the torso: neck, left shoulder, right shoulder.
const NECK: usize = 0;
const L_SHOULDER: usize = 3;
const R_SHOULDER: usize = 9;

/// A ray passing closer than this to another person's root or neck is blocked, mm.
const BODY_RADIUS_MM: f32 = 300.0;

/// When the front baseline ends an active-view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrontStop {
    /// After exactly this many views.
    Fixed,
    /// When the mean confidence of the views so far reaches `threshold` (0..1), or at
    /// the most views.
    Confident {
        /// The stop threshold on the mean view confidence.
        threshold: f32,
    },
}

/// The front baseline: `views` views per active-view (the most views, in auto mode).
#[derive(Clone, Debug)]
pub struct FrontPolicy {
    views: usize,
    stop: FrontStop,
    /// Sum and count of the view confidences of the active-view so far.
    confidence_sum: f32,
    confident_views: usize,
    /// Views of the active-view whose confidence was counted.
    counted: usize,
    /// Breaks ties and picks a camera when no pose is known.
    rng: ChaCha8Rng,
}

impl FrontPolicy {
    /// Takes `views` views per active-view (at least 1), seeded.
    pub fn new(views: usize, seed: u64) -> Self {
        Self {
            views: views.max(1),
            stop: FrontStop::Fixed,
            confidence_sum: 0.0,
            confident_views: 0,
            counted: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The auto variant: stops once the mean confidence of the views taken reaches
    /// `threshold`, after at most `max_views` views (at least 1), seeded.
    pub fn auto(max_views: usize, threshold: f32, seed: u64) -> Self {
        Self {
            stop: FrontStop::Confident { threshold },
            ..Self::new(max_views, seed)
        }
    }

    /// How it stops.
    pub fn stop(&self) -> FrontStop {
        self.stop
    }

    /// The mean confidence of the active-view's views so far that had one.
    pub fn mean_confidence(&self) -> Option<f32> {
        (self.confident_views > 0).then(|| self.confidence_sum / self.confident_views as f32)
    }

    /// Counts the current view's confidence once (a revisit shows the same image and
    /// is not counted again).
    fn count_view(&mut self, s: &ViewState) {
        let n = s.visited.len();
        if n <= self.counted {
            return;
        }
        self.counted = n;
        let revisit = s.visited[..n - 1].contains(&s.current);
        if let Some(c) = s.evidence.and_then(|e| e.confidence)
            && !revisit
            && c.is_finite()
        {
            self.confidence_sum += c;
            self.confident_views += 1;
        }
    }

    /// Whether the active-view is done after the views in `s`.
    fn done(&mut self, s: &ViewState) -> bool {
        if s.visited.len() >= self.views {
            return true;
        }
        match self.stop {
            FrontStop::Fixed => false,
            FrontStop::Confident { threshold } => {
                self.count_view(s);
                self.mean_confidence().is_some_and(|m| m >= threshold)
            }
        }
    }
}

/// The horizontal-ish unit direction a pose's torso faces: (left shoulder - right
/// shoulder) x (neck - root) points forward. None if those joints are missing.
pub fn torso_front(p: &Pose) -> Option<Vector3<f32>> {
    if ![NECK, L_SHOULDER, R_SHOULDER, ROOT]
        .iter()
        .all(|&j| p.has(j))
    {
        return None;
    }
    let left = p.joints[L_SHOULDER] - p.joints[R_SHOULDER];
    let up = p.joints[NECK] - p.joints[ROOT];
    left.cross(&up).try_normalize(1e-6)
}

/// Distance from point `q` to the segment `a`-`b`.
fn segment_distance(q: &Vector3<f32>, a: &Vector3<f32>, b: &Vector3<f32>) -> f32 {
    let ab = b - a;
    let t = ((q - a).dot(&ab) / ab.norm_squared().max(1e-9)).clamp(0.0, 1.0);
    (a + ab * t - q).norm()
}

/// Whether the ray from `camera` to `target`'s root passes another of `people` (one
/// whose root is within 1 mm of the target's is the target itself).
pub fn blocked(camera: &Vector3<f32>, target: &Pose, people: &[Pose]) -> bool {
    let to = target.joints[ROOT];
    people.iter().any(|o| {
        let near_target = o.has(ROOT) && (o.joints[ROOT] - to).norm() < 1.0;
        !near_target
            && [ROOT, NECK]
                .iter()
                .any(|&j| o.has(j) && segment_distance(&o.joints[j], camera, &to) < BODY_RADIUS_MM)
    })
}

/// Values of [`view_geometry`].
pub const GEOMETRY_LEN: usize = 4;

/// How a camera at `camera` would see `targets` among `people`, as the policy's own
/// estimates show it: the mean cosine between a target's torso front and the direction
/// to the camera (over targets with a known front), the fraction of targets with
/// someone in the way, the fraction with a known front, and the mean distance to the
/// targets in units of 3 m. All 0 without targets.
pub fn view_geometry(
    camera: &Vector3<f32>,
    targets: &[Pose],
    people: &[Pose],
) -> [f32; GEOMETRY_LEN] {
    let (mut facing, mut fronts, mut blocked_n, mut distance, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for t in targets.iter().filter(|t| t.has(ROOT)) {
        n += 1.0;
        let to_camera = camera - t.joints[ROOT];
        distance += to_camera.norm() / 3000.0;
        if blocked(camera, t, people) {
            blocked_n += 1.0;
        }
        if let (Some(front), Some(d)) = (torso_front(t), to_camera.try_normalize(1e-6)) {
            facing += d.dot(&front);
            fronts += 1.0;
        }
    }
    if n == 0.0 {
        return [0.0; GEOMETRY_LEN];
    }
    let mean_facing = if fronts > 0.0 { facing / fronts } else { 0.0 };
    [mean_facing, blocked_n / n, fronts / n, distance / n]
}

/// How well `camera` sees `targets`: per target with a known front, the cosine between
/// its front and the direction to the camera, or -1 if someone stands in the way.
fn score(camera: &Vector3<f32>, targets: &[Pose], people: &[Pose]) -> f32 {
    targets
        .iter()
        .filter_map(|t| Some((t, torso_front(t)?)))
        .map(|(t, front)| {
            if blocked(camera, t, people) {
                -1.0
            } else {
                (camera - t.joints[ROOT])
                    .try_normalize(1e-6)
                    .map_or(-1.0, |d| d.dot(&front))
            }
        })
        .sum()
}

/// The unvisited camera of `rig` that best sees `targets`; None if no target has a
/// known front or every camera was visited.
pub fn best_front_camera(
    rig: &Rig,
    visited: &[usize],
    targets: &[Pose],
    people: &[Pose],
) -> Option<usize> {
    if !targets.iter().any(|t| torso_front(t).is_some()) {
        return None;
    }
    (0..rig.len())
        .filter(|c| !visited.contains(c))
        .map(|c| {
            let centre = rig.cameras()[c].centre_mm.cast::<f32>();
            (c, score(&centre, targets, people))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        .map(|(c, _)| c)
}

impl Policy for FrontPolicy {
    fn name(&self) -> &'static str {
        match self.stop {
            FrontStop::Fixed => "front",
            FrontStop::Confident { .. } => "front-auto",
        }
    }

    fn needs(&self) -> EvidenceNeed {
        EvidenceNeed::Poses
    }

    fn start_active_view(&mut self, _rig: &Rig, _first: usize) {
        self.confidence_sum = 0.0;
        self.confident_views = 0;
        self.counted = 0;
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        if self.done(s) {
            return Decision::Stop;
        }
        let chosen = s.evidence.and_then(|e| match &e.pose {
            Some(p) => {
                best_front_camera(s.rig, s.visited, std::slice::from_ref(p.target()), e.people)
            }
            None => best_front_camera(s.rig, s.visited, e.people, e.people),
        });
        let c = chosen.unwrap_or_else(|| random_unvisited(&mut self.rng, s.rig, s.visited));
        Decision::Next(s.rig.angles(c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::policy::ViewEvidence;
    use crate::algo::skeleton::JOINTS;

    /// A standing person at `root` facing `facing` (unit, horizontal) with world up
    /// -y (Panoptic).
    fn person(root: Vector3<f32>, facing: Vector3<f32>) -> Pose {
        let up = Vector3::new(0.0, -1.0, 0.0);
        let left = up.cross(&facing);
        let mut p = Pose::missing();
        for j in 0..JOINTS {
            p.joints[j] = root;
        }
        p.joints[NECK] = root + up * 500.0;
        p.joints[L_SHOULDER] = root + up * 480.0 + left * 180.0;
        p.joints[R_SHOULDER] = root + up * 480.0 - left * 180.0;
        p
    }

    /// A person at the rig's centre facing camera 7's azimuth: them, their root, and
    /// where they face.
    fn facing_camera_7(rig: &Rig) -> (Pose, Vector3<f32>, Vector3<f32>) {
        let root = rig.sphere().centre_mm.cast::<f32>();
        let mut facing = rig.cameras()[7].centre_mm.cast::<f32>() - root;
        facing.y = 0.0;
        let facing = facing.normalize();
        (person(root, facing), root, facing)
    }

    #[test]
    fn the_torso_front_is_where_the_person_faces() {
        let f = Vector3::new(0.6, 0.0, 0.8);
        let front = torso_front(&person(Vector3::zeros(), f)).unwrap();
        assert!((front - f).norm() < 1e-5, "{front:?}");
        assert!(torso_front(&Pose::missing()).is_none());
    }

    #[test]
    fn it_flies_to_the_camera_in_front_of_the_person() {
        let rig = Rig::panoptic_hd();
        let (p, _, _) = facing_camera_7(&rig);
        let got = best_front_camera(&rig, &[0], &[p], &[p]).unwrap();
        let a = rig.angles(got).azimuth;
        let b = rig.angles(7).azimuth;
        let diff =
            (a - b + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        assert!(
            diff.abs() < 0.5,
            "camera {got} ({a:.2} rad) for camera 7 ({b:.2} rad)"
        );
    }

    #[test]
    fn a_camera_whose_ray_passes_someone_else_is_avoided() {
        let rig = Rig::panoptic_hd();
        let (p, root, facing) = facing_camera_7(&rig);
        let free = best_front_camera(&rig, &[], &[p], &[p]).unwrap();
        // Someone halfway to that camera, on its ray.
        let c = rig.cameras()[free].centre_mm.cast::<f32>();
        let blocker = person(root + (c - root) * 0.5, facing);
        let got = best_front_camera(&rig, &[], &[p], &[p, blocker]).unwrap();
        assert_ne!(got, free, "camera {free} is blocked");
    }

    #[test]
    fn view_geometry_reads_facing_blockers_and_distance_from_the_estimates() {
        let facing = Vector3::new(1.0, 0.0, 0.0);
        let target = person(Vector3::zeros(), facing);
        let front = Vector3::new(3000.0, 0.0, 0.0);
        let back = Vector3::new(-3000.0, 0.0, 0.0);
        let [f, blocked, known, distance] = view_geometry(&front, &[target], &[target]);
        assert!(
            (f - 1.0).abs() < 1e-5 && blocked == 0.0 && known == 1.0,
            "{f} {blocked}"
        );
        assert!((distance - 1.0).abs() < 1e-5, "{distance}");
        let [f, ..] = view_geometry(&back, &[target], &[target]);
        assert!((f + 1.0).abs() < 1e-5, "{f}");
        let blocker = person(Vector3::new(1500.0, 0.0, 0.0), facing);
        let [_, blocked, ..] = view_geometry(&front, &[target], &[target, blocker]);
        assert_eq!(blocked, 1.0);
        assert_eq!(view_geometry(&front, &[], &[]), [0.0; GEOMETRY_LEN]);
    }

    /// Plays one active-view from camera 4 whose n-th view (from 0) has confidence
    /// `confidence(n)`; returns the views taken.
    fn views_taken(p: &mut FrontPolicy, confidence: &dyn Fn(usize) -> Option<f32>) -> usize {
        let rig = Rig::panoptic_hd();
        let mut visited = vec![4];
        p.start_active_view(&rig, 4);
        loop {
            let evidence = ViewEvidence {
                features: &[],
                people_detected: 1,
                people: &[],
                first_of_sequence: false,
                pose: None,
                confidence: confidence(visited.len() - 1),
            };
            let s = ViewState {
                rig: &rig,
                current: *visited.last().unwrap(),
                visited: &visited,
                evidence: Some(&evidence),
                oracle: None,
            };
            match p.decide(&s) {
                Decision::Next(a) => visited.push(rig.nearest_camera(a)),
                Decision::Stop => return visited.len(),
            }
        }
    }

    #[test]
    fn auto_stops_once_the_mean_view_confidence_reaches_the_threshold() {
        // Values exact in binary, so the means are too.
        let mut p = FrontPolicy::auto(8, 0.625, 1);
        assert_eq!(p.name(), "front-auto");
        // 0.25 < 0.625, then (0.25 + 0.875) / 2 = 0.5625 < 0.625, then 0.6667.
        let c = [0.25, 0.875, 0.875, 0.875];
        assert_eq!(views_taken(&mut p, &|n| Some(c[n])), 3);
        assert_eq!(p.mean_confidence(), Some(2.0 / 3.0));
        // A confident first view ends it at once.
        assert_eq!(views_taken(&mut p, &|_| Some(0.625)), 1);
        // 0.5, 0.5, then 0.875: (0.5 + 0.5 + 0.875) / 3 = 0.625.
        let c = [0.5, 0.5, 0.875, 0.0];
        assert_eq!(views_taken(&mut p, &|n| Some(c[n])), 3);
    }

    #[test]
    fn auto_never_stops_before_a_view_and_counts_only_views_with_a_detection() {
        // Threshold 0: the first view with a detection is enough, and it is a view.
        let mut p = FrontPolicy::auto(8, 0.0, 1);
        assert_eq!(views_taken(&mut p, &|_| Some(0.0)), 1);
        // Views that detected nobody do not count: the third is the first that does.
        assert_eq!(views_taken(&mut p, &|n| (n >= 2).then_some(0.1)), 3);
        assert_eq!(p.mean_confidence(), Some(0.1));
    }

    #[test]
    fn auto_respects_the_most_views() {
        for cap in [1, 3, 8] {
            let mut p = FrontPolicy::auto(cap, 0.95, 2);
            assert_eq!(views_taken(&mut p, &|_| Some(0.5)), cap);
            assert_eq!(views_taken(&mut p, &|_| None), cap);
        }
        // Above 1, the threshold is never reached: the cap, every active-view.
        let mut p = FrontPolicy::auto(5, 1.01, 2);
        for _ in 0..3 {
            assert_eq!(views_taken(&mut p, &|_| Some(1.0)), 5);
        }
        // The fixed variant ignores confidence.
        let mut p = FrontPolicy::new(3, 2);
        assert_eq!(views_taken(&mut p, &|_| Some(1.0)), 3);
    }

    #[test]
    fn without_poses_it_takes_distinct_cameras_and_stops_at_k() {
        let rig = Rig::panoptic_hd();
        let mut p = FrontPolicy::new(3, 1);
        let mut visited = vec![4];
        loop {
            let s = ViewState {
                rig: &rig,
                current: *visited.last().unwrap(),
                visited: &visited,
                evidence: None,
                oracle: None,
            };
            match p.decide(&s) {
                Decision::Next(a) => visited.push(rig.nearest_camera(a)),
                Decision::Stop => break,
            }
        }
        let mut distinct = visited.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!((visited.len(), distinct.len()), (3, 3));
    }
}
