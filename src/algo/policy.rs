//! Viewpoint policies behind one interface: given the active-view so far, pick the next
//! viewpoint or stop. The baselines of the paper (docs/method.md) live here (Random, Max-Azim); the
//! learned Pose-DRL agent implements the same trait.
//!
//! Policies run inside the control cycle: `decide` must not allocate or block.

use crate::algo::rig::{Rig, ViewAngles};
use crate::algo::skeleton::Pose;
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;

/// What a policy sees when it decides.
#[derive(Clone, Copy)]
pub struct ViewState<'a> {
    /// The rig (camera positions, sphere, elevation range).
    pub rig: &'a Rig,
    /// Rig camera the current view was taken from.
    pub current: usize,
    /// Rig cameras visited in this active-view so far, in order (current last).
    pub visited: &'a [usize],
    /// What the current view showed (the learned agent's input); None where the caller
    /// has no perception output (the baselines do not need it).
    pub evidence: Option<&'a ViewEvidence<'a>>,
    /// Ground-truth access for the Oracle baseline (offline evaluation only).
    pub oracle: Option<&'a dyn Oracle>,
}

impl std::fmt::Debug for ViewState<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewState")
            .field("current", &self.current)
            .field("visited", &self.visited)
            .field("evidence", &self.evidence.is_some())
            .field("oracle", &self.oracle.is_some())
            .finish()
    }
}

/// The perception output of the current view, as the Pose-DRL state needs it.
#[derive(Clone, Copy, Debug)]
pub struct ViewEvidence<'a> {
    /// The base feature map B of the view (C x 23 x 34): the target's crop in
    /// single-target mode, the whole image in multi-target mode.
    pub features: &'a [f32],
    /// People detected in the view.
    pub people_detected: usize,
    /// The view's pose estimates of the people it detected (world frame, at most
    /// [`MAX_PEOPLE`](crate::algo::skeleton::MAX_PEOPLE)).
    pub people: &'a [Pose],
    /// Whether this active-view is the first of its active-sequence.
    pub first_of_sequence: bool,
    /// Single-target pose inputs (None in multi-target mode).
    pub pose: Option<PoseEvidence<'a>>,
    /// How sure the 2D detector is of what the view shows, 0..1: the mean joint
    /// confidence of the view's detection of the target when [`Self::pose`] is given,
    /// else the mean over the view's detections of their mean joint confidence. None if
    /// the view detected nobody (or not the target). An output of the estimator, as the
    /// observation carries it: never the ground truth or the estimator's error.
    pub confidence: Option<f32>,
}

/// The mean of a detection's per-joint confidences, 0..1.
pub fn mean_joint_confidence(joint_confidence: &[f32]) -> f32 {
    joint_confidence.iter().sum::<f32>() / joint_confidence.len().max(1) as f32
}

/// The mean over detections of their mean joint confidence; None without a detection.
pub fn mean_confidence<'a>(detections: impl Iterator<Item = &'a [f32]>) -> Option<f32> {
    let (sum, n) = detections.fold((0.0f32, 0usize), |(s, n), j| {
        (s + mean_joint_confidence(j), n + 1)
    });
    (n > 0).then(|| sum / n as f32)
}

/// The target's poses that the single-target state may include (docs/method.md).
#[derive(Clone, Copy, Debug)]
pub struct PoseEvidence<'a> {
    /// The current view's estimate of the target (all-missing if not matched).
    pub current: &'a Pose,
    /// The target's fused estimate over the active-view so far.
    pub partial: &'a Pose,
    /// The fused estimates of the previous active-views, newest first.
    pub history: &'a [Pose; POSE_HISTORY],
}

impl PoseEvidence<'_> {
    /// The best estimate of the target so far: its fused estimate, else this view's.
    pub fn target(&self) -> &Pose {
        if self.partial.present() > 0 {
            self.partial
        } else {
            self.current
        }
    }
}

/// Previous fused estimates in the single-target state.
pub const POSE_HISTORY: usize = 4;

/// Ground truth for the Oracle baseline: the error the active-view's fused estimate
/// would have if `camera` were added next.
pub trait Oracle {
    /// Fused error (mm) after adding `camera`.
    fn error_with(&self, camera: usize) -> f64;
}

/// A policy's choice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    /// Fly to this viewpoint and take another view.
    Next(ViewAngles),
    /// The active-view is complete.
    Stop,
}

/// Which perception evidence a policy needs in [`ViewState::evidence`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EvidenceNeed {
    /// None (the baselines).
    Nothing,
    /// The target's crop feature map and poses (single-target Pose-DRL).
    SingleTarget,
    /// The whole-image feature map (multi-target Pose-DRL).
    MultiTarget,
    /// The view's pose estimates only (the front baseline).
    Poses,
}

/// A viewpoint policy.
pub trait Policy: Send {
    /// Short name for reports.
    fn name(&self) -> &'static str;
    /// The evidence it decides on.
    fn needs(&self) -> EvidenceNeed {
        EvidenceNeed::Nothing
    }
    /// Called when a new active-view starts (from `first`, already visited).
    fn start_active_view(&mut self, _rig: &Rig, _first: usize) {}
    /// The next viewpoint, or stop. Allocation-free.
    fn decide(&mut self, state: &ViewState) -> Decision;
    /// Touches what the next decision reads (weights, buffers), so that a decision
    /// after a long pause runs from cache: called between decisions by the thread that
    /// runs them. Allocation-free; nothing for the baselines.
    fn keep_warm(&mut self) {}
}

impl Policy for Box<dyn Policy> {
    fn name(&self) -> &'static str {
        self.as_ref().name()
    }

    fn needs(&self) -> EvidenceNeed {
        self.as_ref().needs()
    }

    fn start_active_view(&mut self, rig: &Rig, first: usize) {
        self.as_mut().start_active_view(rig, first);
    }

    fn decide(&mut self, state: &ViewState) -> Decision {
        self.as_mut().decide(state)
    }

    fn keep_warm(&mut self) {
        self.as_mut().keep_warm();
    }
}

/// Baseline: k distinct random cameras per active-view.
#[derive(Clone, Debug)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    views: usize,
}

impl RandomPolicy {
    /// Takes `views` views per active-view (at least 1), seeded.
    pub fn new(views: usize, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            views: views.max(1),
        }
    }
}

/// A random camera not in `visited` (any camera if all were visited).
pub fn random_unvisited(rng: &mut ChaCha8Rng, rig: &Rig, visited: &[usize]) -> usize {
    let free = (0..rig.len()).filter(|c| !visited.contains(c)).count();
    if free == 0 {
        return rng.random_range(0..rig.len().max(1));
    }
    let pick = rng.random_range(0..free);
    (0..rig.len())
        .filter(|c| !visited.contains(c))
        .nth(pick)
        .unwrap_or(0)
}

impl Policy for RandomPolicy {
    fn name(&self) -> &'static str {
        "random"
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        if s.visited.len() >= self.views {
            return Decision::Stop;
        }
        let c = random_unvisited(&mut self.rng, s.rig, s.visited);
        Decision::Next(s.rig.angles(c))
    }
}

/// Baseline: k views equally spaced in azimuth (2 pi / k) from the first view, random
/// elevation, nearest camera (a random unvisited one if that was seen already).
#[derive(Clone, Debug)]
pub struct MaxAzimPolicy {
    rng: ChaCha8Rng,
    views: usize,
    first_azimuth: f64,
}

impl MaxAzimPolicy {
    /// Takes `views` views per active-view (at least 1), seeded.
    pub fn new(views: usize, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            views: views.max(1),
            first_azimuth: 0.0,
        }
    }
}

impl Policy for MaxAzimPolicy {
    fn name(&self) -> &'static str {
        "max-azim"
    }

    fn start_active_view(&mut self, rig: &Rig, first: usize) {
        self.first_azimuth = rig.angles(first).azimuth;
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        let n = s.visited.len();
        if n >= self.views {
            return Decision::Stop;
        }
        let (lo, hi) = s.rig.elevation_range();
        let a = ViewAngles {
            azimuth: self.first_azimuth + std::f64::consts::TAU * n as f64 / self.views as f64,
            elevation: self.rng.random_range(lo..=hi),
        };
        let mut c = s.rig.nearest_camera(a);
        if s.visited.contains(&c) {
            c = random_unvisited(&mut self.rng, s.rig, s.visited);
        }
        Decision::Next(s.rig.angles(c))
    }
}

/// Baseline (a lower bound, not a method): greedily adds the unvisited camera that
/// minimises the fused error against ground truth, `views` views per active-view.
/// Needs [`ViewState::oracle`]; without it, it stops.
#[derive(Clone, Debug)]
pub struct OraclePolicy {
    views: usize,
}

impl OraclePolicy {
    /// Takes `views` views per active-view (at least 1).
    pub fn new(views: usize) -> Self {
        Self {
            views: views.max(1),
        }
    }
}

impl Policy for OraclePolicy {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        let Some(oracle) = s.oracle else {
            return Decision::Stop;
        };
        if s.visited.len() >= self.views {
            return Decision::Stop;
        }
        let best = (0..s.rig.len())
            .filter(|c| !s.visited.contains(c))
            .map(|c| (c, oracle.error_with(c)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((c, _)) => Decision::Next(s.rig.angles(c)),
            None => Decision::Stop,
        }
    }
}

/// Baseline: every camera of the rig, in index order after the first.
#[derive(Clone, Copy, Debug, Default)]
pub struct AllCamerasPolicy;

impl Policy for AllCamerasPolicy {
    fn name(&self) -> &'static str {
        "all-cameras"
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        match (0..s.rig.len()).find(|c| !s.visited.contains(c)) {
            Some(c) => Decision::Next(s.rig.angles(c)),
            None => Decision::Stop,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(policy: &mut dyn Policy, rig: &Rig, first: usize) -> Vec<usize> {
        let mut visited = vec![first];
        policy.start_active_view(rig, first);
        loop {
            let s = ViewState {
                rig,
                current: *visited.last().unwrap(),
                visited: &visited,
                evidence: None,
                oracle: None,
            };
            match policy.decide(&s) {
                Decision::Stop => return visited,
                Decision::Next(a) => visited.push(rig.nearest_camera(a)),
            }
        }
    }

    /// Camera c's error is c itself: the oracle must pick the lowest indices first.
    struct ByIndex;
    impl Oracle for ByIndex {
        fn error_with(&self, camera: usize) -> f64 {
            camera as f64
        }
    }

    #[test]
    fn oracle_picks_the_lowest_error_cameras_and_stops_without_truth() {
        let rig = Rig::panoptic_hd();
        let mut p = OraclePolicy::new(4);
        let mut visited = vec![7];
        loop {
            let s = ViewState {
                rig: &rig,
                current: *visited.last().unwrap(),
                visited: &visited,
                evidence: None,
                oracle: Some(&ByIndex),
            };
            match p.decide(&s) {
                Decision::Stop => break,
                Decision::Next(a) => visited.push(rig.nearest_camera(a)),
            }
        }
        assert_eq!(visited, vec![7, 0, 1, 2]);
        let s = ViewState {
            rig: &rig,
            current: 7,
            visited: &[7],
            evidence: None,
            oracle: None,
        };
        assert_eq!(p.decide(&s), Decision::Stop);
    }

    #[test]
    fn all_cameras_visits_every_camera_once() {
        let rig = Rig::panoptic_hd();
        let mut v = run(&mut AllCamerasPolicy, &rig, 5);
        assert_eq!(v.len(), rig.len());
        v.sort();
        v.dedup();
        assert_eq!(v.len(), rig.len());
    }

    #[test]
    fn random_visits_k_distinct_cameras() {
        let rig = Rig::panoptic_hd();
        let mut p = RandomPolicy::new(5, 1);
        for first in 0..rig.len() {
            let v = run(&mut p, &rig, first);
            assert_eq!(v.len(), 5);
            let mut u = v.clone();
            u.sort();
            u.dedup();
            assert_eq!(u.len(), 5, "{v:?}");
        }
    }

    #[test]
    fn max_azim_spreads_views_around_the_subject() {
        let rig = Rig::panoptic_hd();
        let mut p = MaxAzimPolicy::new(4, 2);
        for first in 0..rig.len() {
            let v = run(&mut p, &rig, first);
            assert_eq!(v.len(), 4);
            let mut u = v.clone();
            u.sort();
            u.dedup();
            assert_eq!(u.len(), 4);
            // Consecutive views are far apart in azimuth (rings are ~72 deg apart).
            let a0 = rig.angles(v[0]).azimuth;
            let a2 = rig.angles(v[2]).azimuth;
            let d = (a2 - a0 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(
                d.abs() > 1.5,
                "first and third views only {d:.2} rad apart: {v:?}"
            );
        }
    }
}
