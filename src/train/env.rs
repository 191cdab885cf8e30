//! The offline Pose-DRL environment: active-sequences on the synthetic world, played by
//! any [`Policy`] exactly as docs/method.md describes. Used by training and evaluation; the
//! real-time loop runs the same policies against live observations instead.
//!
//! An active-sequence is `active_views` time-freezes `spacing_s` apart. In each, the
//! first view is the last view of the previous active-view (the very first is drawn at
//! random); each visited view's detections are matched to the people's appearance
//! models (median of 10 instance features from outside the sequence's time span,
//! Hungarian, cost threshold 0.5); the fused estimate is the NaN-aware median of the
//! active-view's matched estimates plus the previous fused pose. A revisited camera
//! adds no estimate (it is the same image) but costs a view.
//!
//! With a [`Flight`] the camera travels between views by the control loop's travel
//! times: in time-freeze the scene waits (the views are the same, the travel is
//! counted); in real time each view is the frame captured once the camera settled,
//! the next active-view starts at the frame after the last view, revisits are new
//! images, and each active-view is scored against the truth at its last view.

use super::flight::Flight;
use crate::algo::agent::config::{Mode, MultiReward};
use crate::algo::fusion::fuse;
use crate::algo::matching::{COST_THRESHOLD, assign, cost};
use crate::algo::policy::{
    Decision, Oracle, POSE_HISTORY, Policy, PoseEvidence, ViewEvidence, ViewState, mean_confidence,
    mean_joint_confidence,
};
use crate::algo::rig::Camera;
use crate::algo::rig::Rig;
use crate::algo::skeleton::{MAX_PEOPLE, Pose};
use crate::msg::FEATURE_DIM;
use crate::sim::world::body::{Body, Ground};
use crate::sim::world::features::{Crop, FEATURE_H, FEATURE_W, render};
use crate::sim::world::scene::mix64;
use crate::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split, ViewEstimate};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::sync::OnceLock;

/// Instance features per appearance model (docs/method.md: L = 10).
pub const MODEL_SAMPLES: usize = 10;

/// How active-sequences are laid out.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EnvSettings {
    /// Active-views per active-sequence (paper: 10).
    pub active_views: usize,
    /// Scene time between time-freezes, s (paper: 2 fps).
    pub spacing_s: f64,
    /// Channels of the feature map B.
    pub channels: usize,
    /// The simulated estimator.
    pub estimator: EstimatorParams,
    /// How the camera moves between views; `None`: it teleports in frozen time (the
    /// paper's setting, and training's).
    pub flight: Option<Flight>,
}

impl Default for EnvSettings {
    fn default() -> Self {
        Self {
            active_views: 10,
            spacing_s: 0.5,
            channels: crate::msg::FEATURE_C,
            estimator: EstimatorParams::default(),
            flight: None,
        }
    }
}

impl EnvSettings {
    /// Length of one feature map.
    pub fn feature_len(&self) -> usize {
        self.channels * FEATURE_H * FEATURE_W
    }
}

/// Which active-sequence to play; everything random in it derives from `seed`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SequenceSpec {
    /// Scene kind.
    pub kind: SceneKind,
    /// Seed stream.
    pub split: Split,
    /// Scene index in the stream.
    pub scene: u32,
    /// Seed of the start time, target, first camera and appearance samples.
    pub seed: u64,
}

/// One camera's view of a time-freeze: its estimates of every person and their
/// matching.
#[derive(Clone, Debug)]
struct CameraView {
    /// Per person.
    estimates: Vec<ViewEstimate>,
    /// Per person: the person index of the detection assigned to that person by
    /// appearance (it may be someone else: a mismatch).
    matched: Vec<Option<u8>>,
    /// Detections.
    detections: u8,
}

/// One scene instant (a time-freeze, or a real-time frame): the truth, and each
/// camera's view, computed when first asked for (an active-view looks at a few of the
/// rig's cameras). The estimator is deterministic in (scene, camera, person, time), so
/// a view is the same whenever it is computed.
#[derive(Clone, Debug)]
struct Freeze {
    t: f64,
    bodies: Vec<Body>,
    truth: Vec<Pose>,
    /// Per camera.
    views: Vec<OnceLock<CameraView>>,
}

impl Freeze {
    /// The scene at time `t` with its first `people`, for `cameras` cameras.
    fn at(scene: &Scene, people: usize, cameras: usize, t: f64) -> Self {
        let mut bodies = Vec::new();
        scene.bodies_at(t, &mut bodies);
        Self {
            t,
            truth: bodies.iter().take(people).map(|b| b.pose).collect(),
            bodies,
            views: (0..cameras).map(|_| OnceLock::new()).collect(),
        }
    }
}

/// The instant a view is taken at: a time-freeze, or a frame counted from the
/// sequence's first view (real time).
#[derive(Clone, Copy, Debug, PartialEq)]
enum At {
    Freeze(usize),
    Frame(u64),
}

/// A time-freeze of the sequence, or a real-time frame made for the view.
enum Instant<'a> {
    Freeze(&'a Freeze),
    Frame(Box<Freeze>),
}

impl std::ops::Deref for Instant<'_> {
    type Target = Freeze;
    fn deref(&self) -> &Freeze {
        match self {
            Instant::Freeze(f) => f,
            Instant::Frame(f) => f,
        }
    }
}

/// A prepared active-sequence.
#[derive(Clone, Debug)]
pub struct ActiveSequence {
    spec: SequenceSpec,
    people: usize,
    target: usize,
    first_camera: usize,
    start_s: f64,
    cameras: Vec<Camera>,
    estimator: Estimator,
    ground: Ground,
    /// The people's appearance models.
    models: Vec<[f32; FEATURE_DIM]>,
    freezes: Vec<Freeze>,
    /// The scene, for real-time frames.
    scene: Scene,
    flight: Option<Flight>,
}

/// Per-dimension median of instance features.
fn median_feature(samples: &[[f32; FEATURE_DIM]]) -> [f32; FEATURE_DIM] {
    let mut out = [0.0; FEATURE_DIM];
    let mut col = Vec::with_capacity(samples.len());
    for (d, o) in out.iter_mut().enumerate() {
        col.clear();
        col.extend(samples.iter().map(|s| s[d]));
        col.sort_by(f32::total_cmp);
        let n = col.len();
        if n > 0 {
            *o = if n % 2 == 1 {
                col[n / 2]
            } else {
                0.5 * (col[n / 2 - 1] + col[n / 2])
            };
        }
    }
    out
}

impl ActiveSequence {
    /// Generates the scene and every time-freeze of the sequence.
    pub fn new(spec: SequenceSpec, rig: &Rig, settings: &EnvSettings) -> Self {
        let scene = Scene::generate(spec.kind, spec.split, spec.scene, rig);
        let estimator = Estimator::new(&scene, settings.estimator.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(mix64(spec.seed ^ 0xA5EC_0000));
        let people = scene.people.len().min(MAX_PEOPLE);
        let span = settings.spacing_s * settings.active_views as f64;
        let start_s = rng.random_range(0.5..30.0);
        let target = rng.random_range(0..people.max(1));
        let first_camera = rng.random_range(0..rig.len());
        // What the camera sees from: the rig's cameras, or the flown vehicle's.
        let cameras: Vec<Camera> = match settings.flight.as_ref().and_then(|f| f.cameras.as_ref()) {
            Some(c) => c.to_vec(),
            None => rig.cameras().to_vec(),
        };
        let mut bodies: Vec<Body> = Vec::new();
        // Appearance models from instants outside [start - 2, start + span + 2].
        let mut models = vec![[0.0f32; FEATURE_DIM]; people];
        for (p, model) in models.iter_mut().enumerate() {
            let mut samples = Vec::with_capacity(MODEL_SAMPLES);
            for _ in 0..20 * MODEL_SAMPLES {
                if samples.len() == MODEL_SAMPLES {
                    break;
                }
                let t = if rng.random_bool(0.5) && start_s > 3.0 {
                    rng.random_range(0.0..start_s - 2.0)
                } else {
                    start_s + span + 2.0 + rng.random_range(0.0..30.0)
                };
                scene.bodies_at(t, &mut bodies);
                let cam = &cameras[rng.random_range(0..cameras.len())];
                let e = estimator.estimate(cam, &bodies, p, t, &scene.ground);
                if e.detected {
                    samples.push(e.feature);
                }
            }
            *model = median_feature(&samples);
        }
        let freezes = (0..settings.active_views)
            .map(|i| {
                let t = start_s + settings.spacing_s * i as f64;
                Freeze::at(&scene, people, rig.len(), t)
            })
            .collect();
        Self {
            spec,
            people,
            target,
            first_camera,
            start_s,
            cameras,
            estimator,
            ground: scene.ground,
            models,
            freezes,
            scene,
            flight: settings.flight.clone(),
        }
    }

    /// The scene instant `at`.
    fn instant(&self, at: At) -> Instant<'_> {
        match (at, &self.flight) {
            (At::Freeze(f), _) => Instant::Freeze(&self.freezes[f]),
            (At::Frame(k), Some(flight)) => {
                let t = self.start_s + k as f64 / flight.fps;
                Instant::Frame(Box::new(Freeze::at(
                    &self.scene,
                    self.people,
                    self.cameras.len(),
                    t,
                )))
            }
            // Frames are played only with a flight.
            (At::Frame(_), None) => Instant::Freeze(&self.freezes[0]),
        }
    }

    /// Camera `c`'s view of freeze `f`, computed on first use.
    #[cfg(test)]
    fn view(&self, f: usize, c: usize) -> &CameraView {
        self.view_of(&self.freezes[f], c)
    }

    /// Camera `c`'s view of instant `fr`, computed on first use.
    fn view_of<'a>(&self, fr: &'a Freeze, c: usize) -> &'a CameraView {
        fr.views[c].get_or_init(|| {
            let people = self.people;
            let cam = &self.cameras[c];
            let estimates: Vec<ViewEstimate> = (0..people)
                .map(|p| {
                    self.estimator
                        .estimate(cam, &fr.bodies, p, fr.t, &self.ground)
                })
                .collect();
            let dets: heapless::Vec<usize, MAX_PEOPLE> =
                (0..people).filter(|&p| estimates[p].detected).collect();
            let mut cm = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
            for (r, &d) in dets.iter().enumerate() {
                for (p, m) in self.models.iter().enumerate() {
                    cm[r][p] = cost(&estimates[d].feature, m);
                }
            }
            let a = assign(&cm, dets.len(), people, COST_THRESHOLD);
            CameraView {
                matched: (0..people).map(|p| a[p].map(|r| dets[r] as u8)).collect(),
                detections: dets.len() as u8,
                estimates,
            }
        })
    }

    /// What it was made from.
    pub fn spec(&self) -> &SequenceSpec {
        &self.spec
    }

    /// People in the scene.
    pub fn people(&self) -> usize {
        self.people
    }

    /// The single-target mode's target person.
    pub fn target(&self) -> usize {
        self.target
    }

    /// Scene time of the first time-freeze, s.
    pub fn start_s(&self) -> f64 {
        self.start_s
    }

    /// The matched estimate of `person` in `camera` at instant `fr` (all-missing if
    /// none).
    fn matched_pose(&self, fr: &Freeze, camera: usize, person: usize) -> Pose {
        let v = self.view_of(fr, camera);
        match v.matched[person] {
            Some(d) => v.estimates[d as usize].pose,
            None => Pose::missing(),
        }
    }
}

/// The outcome of one active-view.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ActiveViewRecord {
    /// Cameras visited, in order (revisits included).
    pub cameras: Vec<usize>,
    /// Whether each view after the first chose an already visited camera.
    pub revisits: Vec<bool>,
    /// The reward error after each view, mm (single-target: the target; multi-target:
    /// the mean or worst over people, per [`MultiReward`]).
    pub reward_errors: Vec<f64>,
    /// The reported error of the final fused estimate, mm (single-target: the target;
    /// multi-target: the mean over people).
    pub error_mm: f64,
    /// Whether the active-view ended at the most views rather than by the policy.
    pub forced_stop: bool,
    /// Mean over the scored people of the views fused into their estimate (distinct
    /// cameras in which a detection was matched to them).
    pub views_fused: f64,
    /// Time the camera travelled between the active-view's views, s (0 without a
    /// [`Flight`]).
    pub travel_s: f64,
    /// The travel of each move, in order, s (0 each without a [`Flight`]).
    pub moves_s: Vec<f64>,
}

impl ActiveViewRecord {
    /// Views taken.
    pub fn views(&self) -> usize {
        self.cameras.len()
    }
}

/// How a sequence is played.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaySettings {
    /// Single- or multi-target.
    pub mode: Mode,
    /// Most views per active-view.
    pub max_views: usize,
    /// How the multi-target reward error combines people.
    pub multi_reward: MultiReward,
}

/// Work buffers of [`play`], reusable across sequences.
#[derive(Clone, Debug)]
pub struct Player {
    features: Vec<f32>,
    /// The view's pose estimates of the people it detected.
    people: Vec<Pose>,
}

impl Player {
    /// Buffers for `settings`.
    pub fn new(settings: &EnvSettings) -> Self {
        Self {
            features: vec![0.0; settings.feature_len()],
            people: Vec::with_capacity(MAX_PEOPLE),
        }
    }
}

/// The people a mode tracks and scores.
fn scored(seq: &ActiveSequence, mode: Mode) -> std::ops::Range<usize> {
    match mode {
        Mode::Single => seq.target..seq.target + 1,
        Mode::Multi => 0..seq.people,
    }
}

/// Errors of fused poses against the truth of instant `fr`: (mean, worst) over
/// `people`.
fn errors(fr: &Freeze, fused: &[Pose], people: std::ops::Range<usize>) -> (f64, f64) {
    let (mut sum, mut worst, mut n) = (0.0, 0.0f64, 0);
    for p in people {
        let e = fused[p].mpjpe_root_aligned(&fr.truth[p]).unwrap_or(0.0);
        sum += e;
        worst = worst.max(e);
        n += 1;
    }
    (sum / f64::from(n.max(1)), worst)
}

/// The Oracle's view of an active-view in progress: it sees each candidate camera at
/// the instant its view would be taken (in real time, after the travel to it).
struct GroundTruthOracle<'a> {
    seq: &'a ActiveSequence,
    at: At,
    current: usize,
    mode: Mode,
    previous: &'a [Option<Pose>],
    views: &'a [Vec<Pose>],
    visited: &'a [usize],
}

impl Oracle for GroundTruthOracle<'_> {
    fn error_with(&self, camera: usize) -> f64 {
        let people = scored(self.seq, self.mode);
        let mut fused = vec![Pose::missing(); self.seq.people];
        let (at, new) = next_view(self.seq, self.at, self.current, camera, self.visited);
        let fr = self.seq.instant(at);
        for p in people.clone() {
            let mut v = self.views[p].clone();
            if new {
                v.push(self.seq.matched_pose(&fr, camera, p));
            }
            fused[p] = fuse(self.previous[p].as_ref(), &v);
        }
        errors(&fr, &fused, people).0
    }
}

/// The instant of the view at `next` after one at `at` from camera `current`, and
/// whether it is a new image: in real time always (a later frame), in a time-freeze
/// unless the camera was visited.
fn next_view(
    seq: &ActiveSequence,
    at: At,
    current: usize,
    next: usize,
    visited: &[usize],
) -> (At, bool) {
    match (at, &seq.flight) {
        (At::Frame(k), Some(f)) => (
            At::Frame(f.frame_after(k, f.travel.seconds(current, next))),
            true,
        ),
        _ => (at, !visited.contains(&next)),
    }
}

/// Plays `seq` with `policy`; returns one record per active-view.
pub fn play(
    seq: &ActiveSequence,
    rig: &Rig,
    policy: &mut dyn Policy,
    settings: &PlaySettings,
    player: &mut Player,
) -> Vec<ActiveViewRecord> {
    let people = scored(seq, settings.mode);
    let n = seq.people;
    let mut previous: Vec<Option<Pose>> = vec![None; n];
    let mut history = [Pose::missing(); POSE_HISTORY];
    let mut camera = seq.first_camera;
    let mut out = Vec::with_capacity(seq.freezes.len());
    let real_time = seq.flight.as_ref().is_some_and(Flight::real_time);
    // Real time: the frame of the current view, counted from the sequence's first.
    let mut frame = 0;
    for f in 0..seq.freezes.len() {
        policy.start_active_view(rig, camera);
        let mut visited = vec![camera];
        let mut revisits = Vec::new();
        let mut views: Vec<Vec<Pose>> = vec![Vec::new(); n];
        let mut fused = vec![Pose::missing(); n];
        let mut reward_errors = Vec::new();
        let mut new_view = true;
        let mut moves_s = Vec::new();
        let mut at = if real_time {
            At::Frame(frame)
        } else {
            At::Freeze(f)
        };
        let mut fr = seq.instant(at);
        let forced_stop = loop {
            let cam = *visited.last().unwrap_or(&camera);
            if new_view {
                for (p, v) in views
                    .iter_mut()
                    .enumerate()
                    .take(people.end)
                    .skip(people.start)
                {
                    v.push(seq.matched_pose(&fr, cam, p));
                }
            }
            for p in people.clone() {
                fused[p] = fuse(previous[p].as_ref(), &views[p]);
            }
            let (mean, worst) = errors(&fr, &fused, people.clone());
            reward_errors.push(match (settings.mode, settings.multi_reward) {
                (Mode::Multi, MultiReward::Worst) => worst,
                _ => mean,
            });
            if visited.len() >= settings.max_views {
                break true;
            }
            // The state of this view.
            let cv = seq.view_of(&fr, cam);
            let view = &cv.estimates[..];
            let crop = match settings.mode {
                Mode::Multi => Some(Crop::WholeImage),
                Mode::Single => cv.matched[seq.target].map(|d| Crop::Person(d as usize)),
            };
            let features = &mut player.features;
            let drawn = crop.is_some_and(|c| render(&seq.cameras[cam], view, c, features).is_ok());
            if !drawn {
                features.fill(0.0);
            }
            let current = seq.matched_pose(&fr, cam, seq.target);
            let pose = (settings.mode == Mode::Single).then_some(PoseEvidence {
                current: &current,
                partial: &fused[seq.target],
                history: &history,
            });
            player.people.clear();
            player
                .people
                .extend(view.iter().filter(|e| e.detected).map(|e| e.pose));
            let confidence = match settings.mode {
                Mode::Single => cv.matched[seq.target]
                    .map(|d| mean_joint_confidence(&view[d as usize].joint_confidence)),
                Mode::Multi => mean_confidence(
                    view.iter()
                        .filter(|e| e.detected)
                        .map(|e| &e.joint_confidence[..]),
                ),
            };
            let evidence = ViewEvidence {
                features: &player.features,
                people_detected: usize::from(cv.detections),
                people: &player.people,
                first_of_sequence: f == 0,
                pose,
                confidence,
            };
            let oracle = GroundTruthOracle {
                seq,
                at,
                current: cam,
                mode: settings.mode,
                previous: &previous,
                views: &views,
                visited: &visited,
            };
            let decision = policy.decide(&ViewState {
                rig,
                current: cam,
                visited: &visited,
                evidence: Some(&evidence),
                oracle: Some(&oracle),
            });
            match decision {
                Decision::Stop => break false,
                Decision::Next(a) => {
                    let next = rig.nearest_camera(a);
                    revisits.push(visited.contains(&next));
                    let next_at;
                    (next_at, new_view) = next_view(seq, at, cam, next, &visited);
                    moves_s.push(
                        seq.flight
                            .as_ref()
                            .map_or(0.0, |f| f.travel.seconds(cam, next)),
                    );
                    if next_at != at {
                        at = next_at;
                        fr = seq.instant(at);
                    }
                    visited.push(next);
                }
            }
        };
        if let At::Frame(k) = at {
            // The next active-view starts at the frame after this one's last view.
            frame = k + 1;
        }
        let error_mm = errors(&fr, &fused, people.clone()).0;
        let fused_views: usize = people
            .clone()
            .map(|p| views[p].iter().filter(|v| v.present() > 0).count())
            .sum();
        let views_fused = fused_views as f64 / people.len().max(1) as f64;
        for p in people.clone() {
            previous[p] = Some(fused[p]);
        }
        history.rotate_right(1);
        history[0] = fused[seq.target];
        camera = *visited.last().unwrap_or(&camera);
        out.push(ActiveViewRecord {
            cameras: visited,
            revisits,
            reward_errors,
            error_mm,
            forced_stop,
            views_fused,
            travel_s: moves_s.iter().sum(),
            moves_s,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::policy::{OraclePolicy, RandomPolicy};

    fn settings(k: usize) -> EnvSettings {
        EnvSettings {
            active_views: k,
            ..EnvSettings::default()
        }
    }

    fn spec(kind: SceneKind, seed: u64) -> SequenceSpec {
        SequenceSpec {
            kind,
            split: Split::Train,
            scene: 1,
            seed,
        }
    }

    #[test]
    fn a_sequence_chains_its_active_views_and_records_every_view() {
        let rig = Rig::panoptic_hd();
        let env = settings(3);
        let seq = ActiveSequence::new(spec(SceneKind::Ultimatum, 5), &rig, &env);
        let play_settings = PlaySettings {
            mode: Mode::Multi,
            max_views: 10,
            multi_reward: MultiReward::Mean,
        };
        let mut p = RandomPolicy::new(4, 9);
        let rec = play(&seq, &rig, &mut p, &play_settings, &mut Player::new(&env));
        assert_eq!(rec.len(), 3);
        assert_eq!(rec[0].cameras[0], seq.first_camera);
        for w in rec.windows(2) {
            assert_eq!(w[1].cameras[0], *w[0].cameras.last().unwrap());
        }
        for r in &rec {
            assert_eq!(r.views(), 4);
            assert_eq!(r.reward_errors.len(), 4);
            assert_eq!(r.revisits, vec![false; 3]);
            assert!(!r.forced_stop);
            assert!(r.error_mm > 0.0 && r.error_mm < 1000.0, "{r:?}");
        }
    }

    #[test]
    fn the_oracle_beats_random_views() {
        let rig = Rig::panoptic_hd();
        let env = settings(4);
        let ps = PlaySettings {
            mode: Mode::Single,
            max_views: 8,
            multi_reward: MultiReward::Mean,
        };
        let (mut oracle, mut random) = (0.0, 0.0);
        for s in 0..4 {
            let seq = ActiveSequence::new(spec(SceneKind::Mafia, s), &rig, &env);
            let mut player = Player::new(&env);
            let o = play(&seq, &rig, &mut OraclePolicy::new(3), &ps, &mut player);
            let r = play(&seq, &rig, &mut RandomPolicy::new(3, s), &ps, &mut player);
            oracle += o.iter().map(|r| r.error_mm).sum::<f64>();
            random += r.iter().map(|r| r.error_mm).sum::<f64>();
        }
        assert!(oracle < 0.8 * random, "oracle {oracle} random {random}");
    }

    #[test]
    fn a_flight_times_every_move_and_moves_real_time_on() {
        let rig = Rig::panoptic_hd();
        let mut clock = crate::algo::motion::test_fixtures::travel_clock(&rig);
        let travel = crate::algo::motion::CameraTravel::of_rig(&rig, &mut clock).unwrap();
        let flight = Flight::new(
            "gimbal",
            crate::sim::virtual_camera::ClockMode::RealTime,
            30.0,
            travel,
        );
        let env = EnvSettings {
            flight: Some(flight.clone()),
            ..settings(3)
        };
        let seq = ActiveSequence::new(spec(SceneKind::Ultimatum, 3), &rig, &env);
        let ps = PlaySettings {
            mode: Mode::Multi,
            max_views: 10,
            multi_reward: MultiReward::Mean,
        };
        let mut policy = RandomPolicy::new(3, 1);
        let rec = play(&seq, &rig, &mut policy, &ps, &mut Player::new(&env));
        for r in &rec {
            assert_eq!(r.moves_s.len(), r.views() - 1);
            for (i, m) in r.moves_s.iter().enumerate() {
                assert_eq!(*m, flight.travel.seconds(r.cameras[i], r.cameras[i + 1]));
            }
            assert!((r.moves_s.iter().sum::<f64>() - r.travel_s).abs() < 1e-9);
            assert!(r.travel_s > 0.0);
        }
    }

    #[test]
    fn a_flight_seeing_from_orbit_cameras_scores_their_views() {
        let rig = Rig::panoptic_hd();
        let mut clock = crate::algo::motion::test_fixtures::travel_clock(&rig);
        let travel = crate::algo::motion::CameraTravel::of_rig(&rig, &mut clock).unwrap();
        let frozen = crate::sim::virtual_camera::ClockMode::TimeFreeze;
        let flight = Flight::new("drone", frozen, 30.0, travel);
        let ps = PlaySettings {
            mode: Mode::Multi,
            max_views: 10,
            multi_reward: MultiReward::Mean,
        };
        let play_with = |flight: Flight| {
            let env = EnvSettings {
                flight: Some(flight),
                ..settings(3)
            };
            let seq = ActiveSequence::new(spec(SceneKind::Ultimatum, 3), &rig, &env);
            play(
                &seq,
                &rig,
                &mut RandomPolicy::new(3, 1),
                &ps,
                &mut Player::new(&env),
            )
        };
        let own = play_with(flight.clone());
        let same = play_with(flight.clone().seeing_from(rig.cameras().to_vec()));
        let orbit = rig.orbit_rig(2750.0).unwrap();
        let far = play_with(flight.seeing_from(orbit.cameras().to_vec()));
        for ((o, s), f) in own.iter().zip(&same).zip(&far) {
            // The rig's own cameras given explicitly: the same play.
            assert_eq!(
                (o.cameras.clone(), o.error_mm),
                (s.cameras.clone(), s.error_mm)
            );
            // Other cameras at the same angles: the same moves, other views.
            assert_eq!(o.cameras, f.cameras);
            assert_eq!(o.travel_s, f.travel_s);
        }
        let errors = |r: &[ActiveViewRecord]| r.iter().map(|r| r.error_mm).collect::<Vec<_>>();
        assert_ne!(errors(&own), errors(&far));
    }

    #[test]
    fn the_most_views_force_a_stop() {
        let rig = Rig::panoptic_hd();
        let env = settings(1);
        let seq = ActiveSequence::new(spec(SceneKind::Pose, 2), &rig, &env);
        let ps = PlaySettings {
            mode: Mode::Single,
            max_views: 3,
            multi_reward: MultiReward::Mean,
        };
        let rec = play(
            &seq,
            &rig,
            &mut RandomPolicy::new(20, 1),
            &ps,
            &mut Player::new(&env),
        );
        assert_eq!(rec[0].views(), 3);
        assert!(rec[0].forced_stop);
    }

    #[test]
    fn in_single_person_scenes_every_camera_that_detects_the_person_is_fused() {
        let rig = Rig::panoptic_hd();
        let env = settings(4);
        let ps = PlaySettings {
            mode: Mode::Single,
            max_views: 8,
            multi_reward: MultiReward::Mean,
        };
        for seed in 0..4 {
            let seq = ActiveSequence::new(spec(SceneKind::Pose, seed), &rig, &env);
            let mut p = RandomPolicy::new(7, seed);
            let rec = play(&seq, &rig, &mut p, &ps, &mut Player::new(&env));
            for (f, r) in rec.iter().enumerate() {
                let mut cams = r.cameras.clone();
                cams.sort_unstable();
                cams.dedup();
                let detected = cams
                    .iter()
                    .filter(|&&c| seq.view(f, c).estimates[0].detected)
                    .count();
                assert_eq!(
                    r.views_fused, detected as f64,
                    "seed {seed} freeze {f}: {r:?}"
                );
            }
        }
    }

    #[test]
    fn appearance_models_are_per_dimension_medians() {
        let mut a = [[0.0f32; FEATURE_DIM]; 3];
        a[0][0] = 3.0;
        a[1][0] = 1.0;
        a[2][0] = 2.0;
        a[0][1] = 5.0;
        let m = median_feature(&a);
        assert_eq!((m[0], m[1], m[2]), (2.0, 0.0, 0.0));
    }

    #[test]
    fn sequences_are_deterministic_in_their_seed() {
        let rig = Rig::panoptic_hd();
        let env = settings(2);
        let a = ActiveSequence::new(spec(SceneKind::Mafia, 7), &rig, &env);
        let b = ActiveSequence::new(spec(SceneKind::Mafia, 7), &rig, &env);
        let c = ActiveSequence::new(spec(SceneKind::Mafia, 8), &rig, &env);
        assert_eq!(
            (a.target, a.first_camera, a.start_s),
            (b.target, b.first_camera, b.start_s)
        );
        assert_ne!(a.start_s, c.start_s);
    }
}
