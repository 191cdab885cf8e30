//! The Pose-DRL agent behind the common [`Policy`] interface: the state encoder, the
//! policy network and the action distributions (docs/method.md, "Actions").
//!
//! Per decision: encode the state, run the network, then either stop (Bernoulli on
//! P(stop), or P >= 0.5 when greedy) or pick a viewpoint: azimuth = current camera's
//! azimuth + a von Mises draw around pi * tanh(.), elevation = origin + a von Mises draw
//! around kappa * tanh(.), re-drawn until the target elevation lies within the rig's
//! [mean - kappa, mean + kappa]. The caller maps the angles to the nearest camera on the
//! fitted sphere. Allocation-free after [`PoseDrlAgent::new`] (unless recording for
//! training).

use super::candidates::{CANDIDATE_LEN, CandidateContext, encode_candidate};
use super::config::{AgentConfig, ElevationMode, Mode, SameCamera, ViewReward, Viewpoint};
use super::network::{NetShape, PolicyNet};
use super::state::{DetectionMean, StateEncoder, StepFacts};
use super::view_canvases::PeopleMemory;
use super::von_mises;
use crate::algo::motion::CameraTravel;
use crate::algo::policy::{Decision, EvidenceNeed, Policy, ViewState};
use crate::algo::rig::{Rig, ViewAngles};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::sync::Arc;

/// How the agent acts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Acting {
    /// Training: sample angles and the stop action.
    Sample {
        /// Azimuth precision m_a.
        azimuth_precision: f64,
        /// Elevation precision m_e.
        elevation_precision: f64,
    },
    /// Evaluation: mean angles, stop when P(stop) >= 0.5.
    Greedy,
    /// Evaluation at a fixed number of views: mean angles, stop exactly at `views`.
    Fixed {
        /// Views per active-view.
        views: usize,
    },
}

/// One decision as the training needs it.
#[derive(Clone, Debug, PartialEq)]
pub struct StepSample {
    /// The feature map the decision saw.
    pub features: Vec<f32>,
    /// The state vector the decision saw.
    pub vector: Vec<f32>,
    /// Whether the agent stopped.
    pub stop: bool,
    /// Sampled azimuth offset (rad), relative to the current camera.
    pub azimuth: f32,
    /// Sampled elevation offset (rad) from the elevation origin.
    pub elevation: f32,
    /// The precisions it was sampled with.
    pub precision: [f32; 2],
    /// Candidate-scoring head: every rig camera's encoding, [`CANDIDATE_LEN`] floats
    /// each, in camera order (empty for the angle head).
    pub candidates: Vec<f32>,
    /// Candidate-scoring head: per rig camera, whether it could be chosen (not visited).
    pub allowed: Vec<bool>,
    /// Candidate-scoring head: the camera chosen (when not stopping).
    pub chosen: usize,
    /// Candidate-scoring head sampling with the expected-gain reward
    /// ([`ViewReward::Expected`]), when it did not stop: per rig camera, the
    /// probability of its draw, the fused error (mm) the truth gives after adding it
    /// (the oracle's) and the vehicle's travel to it, all 0 for visited cameras; empty
    /// otherwise.
    pub draws: Vec<CandidateDraw>,
}

/// One candidate camera of a sampled decision, as the expected-gain reward uses it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CandidateDraw {
    /// Probability of drawing it.
    pub probability: f32,
    /// Fused error after adding its view, mm (training's oracle).
    pub error_with: f32,
    /// The vehicle's travel from the current camera to it, s (0 without travel times).
    pub travel_s: f32,
}

/// The learned agent.
#[derive(Clone)]
pub struct PoseDrlAgent {
    cfg: AgentConfig,
    net: PolicyNet,
    encoder: StateEncoder,
    vector: Vec<f32>,
    zeros: Vec<f32>,
    rng: ChaCha8Rng,
    acting: Acting,
    detections: DetectionMean,
    /// The people estimated in the active-view (read with the view canvases or the
    /// candidate-scoring head on).
    people: PeopleMemory,
    /// Candidate-scoring head: every rig camera's encoding, and their scores.
    candidates: Vec<f32>,
    scores: Vec<f32>,
    /// Candidate-scoring head: the vehicle's travel times between rig cameras and
    /// their mean move, s (the candidates' travel slot is 0 without).
    travel: Option<(Arc<CameraTravel>, f64)>,
    recording: Option<Vec<StepSample>>,
}

/// A network whose input sizes do not fit the agent's configuration.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("policy network takes a state vector of {found}, the agent configuration gives {expected}")]
pub struct ShapeMismatch {
    /// From the configuration.
    pub expected: usize,
    /// From the network.
    pub found: usize,
}

impl std::fmt::Debug for PoseDrlAgent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseDrlAgent")
            .field("cfg", &self.cfg)
            .field("shape", &self.net.shape())
            .field("acting", &self.acting)
            .finish()
    }
}

impl PoseDrlAgent {
    /// The agent for `rig` with a network whose vector input matches `cfg`.
    pub fn new(
        cfg: AgentConfig,
        net: PolicyNet,
        rig: &Rig,
        acting: Acting,
        seed: u64,
    ) -> Result<Self, ShapeMismatch> {
        let encoder = StateEncoder::new(cfg.clone(), rig);
        let shape = net.shape();
        if shape.vector != encoder.len() {
            return Err(ShapeMismatch {
                expected: encoder.len(),
                found: shape.vector,
            });
        }
        Ok(Self {
            vector: vec![0.0; encoder.len()],
            zeros: vec![0.0; shape.feature_len()],
            cfg,
            net,
            encoder,
            rng: ChaCha8Rng::seed_from_u64(seed),
            acting,
            detections: DetectionMean::default(),
            people: PeopleMemory::new(rig.len()),
            candidates: match shape.candidate {
                0 => Vec::new(),
                k => vec![0.0; k * rig.len()],
            },
            scores: vec![0.0; if shape.candidate > 0 { rig.len() } else { 0 }],
            travel: None,
            recording: None,
        })
    }

    /// The network's input shape for `cfg` with `channels` feature channels.
    pub fn net_shape(cfg: &AgentConfig, channels: usize) -> NetShape {
        NetShape {
            channels,
            height: crate::msg::FEATURE_H,
            width: crate::msg::FEATURE_W,
            vector: super::state::vector_len(cfg),
            candidate: match cfg.viewpoint {
                Viewpoint::Angles => 0,
                Viewpoint::Candidates => CANDIDATE_LEN,
            },
        }
    }

    /// The configuration.
    pub fn config(&self) -> &AgentConfig {
        &self.cfg
    }

    /// Changes how it acts (e.g. the precision schedule during training).
    pub fn set_acting(&mut self, acting: Acting) {
        self.acting = acting;
    }

    /// Sets what a greedy agent does on a revisit (overriding the weights' metadata).
    pub fn set_same_camera(&mut self, same_camera: SameCamera) {
        self.cfg.same_camera = same_camera;
    }

    /// Gives the candidate-scoring head the travel times of the vehicle it flies
    /// (ignored by the angle head and when no two cameras are apart in time).
    pub fn set_travel(&mut self, travel: Arc<CameraTravel>) {
        let mean = travel.mean_move_s();
        self.travel = (mean > 0.0 && mean.is_finite()).then_some((travel, mean));
    }

    /// Re-seeds the action sampler.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Starts (or stops, with false) recording every decision for training.
    pub fn record(&mut self, on: bool) {
        self.recording = on.then(Vec::new);
    }

    /// The decisions recorded since the last call.
    pub fn take_samples(&mut self) -> Vec<StepSample> {
        self.recording
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }
}

impl PoseDrlAgent {
    /// A decision of the candidate-scoring head at `s` (state vector encoded, people
    /// memory updated): score every rig camera, then stop, or fly to the best unvisited
    /// one (greedy) or to one drawn from the softmax of the unvisited ones' scores.
    fn decide_candidate(&mut self, s: &ViewState) -> Decision {
        let rig = s.rig;
        let features = match s.evidence {
            Some(e) if e.features.len() == self.zeros.len() => e.features,
            _ => &self.zeros[..],
        };
        let at = CandidateContext {
            rig,
            current: s.current,
            visited: s.visited,
            mode: self.cfg.mode,
            elevation: self.cfg.elevation,
            travel: self.travel.as_ref().map(|(t, mean)| (&**t, *mean)),
        };
        let seen = self.people.seen(self.cfg.mode == Mode::Single);
        for (c, out) in self.candidates.chunks_exact_mut(CANDIDATE_LEN).enumerate() {
            let out: &mut [f32; CANDIDATE_LEN] = out.try_into().expect("chunks of CANDIDATE_LEN");
            encode_candidate(&at, Some(&seen), c, out);
        }
        let Ok(p_stop) =
            self.net
                .forward_candidates(features, &self.vector, &self.candidates, &mut self.scores)
        else {
            return Decision::Stop;
        };
        // Non-finite input gives non-finite output: end the active-view where the
        // camera is, never fly on it.
        if !(self.scores.iter().all(|v| v.is_finite()) && p_stop.is_finite()) {
            return Decision::Stop;
        }
        let allowed = |c: &usize| !s.visited.contains(c);
        let best = (0..rig.len())
            .filter(allowed)
            .max_by(|&a, &b| self.scores[a].total_cmp(&self.scores[b]));
        let Some(best) = best else {
            return Decision::Stop;
        };
        let p_stop = f64::from(p_stop);
        let mut draws = Vec::new();
        let (stop, chosen) = match self.acting {
            Acting::Greedy => (p_stop >= 0.5, best),
            Acting::Fixed { views } => (s.visited.len() >= views, best),
            Acting::Sample { .. } => {
                let stop = self.rng.random_bool(p_stop.clamp(0.0, 1.0));
                // Softmax over the unvisited cameras, shifted by the best score.
                let top = self.scores[best];
                let weight = |c: usize| f64::from(self.scores[c] - top).exp();
                let total: f64 = (0..rig.len()).filter(allowed).map(weight).sum();
                if let (Some(oracle), true, ViewReward::Expected, false) = (
                    s.oracle,
                    self.recording.is_some(),
                    self.cfg.view_reward,
                    stop,
                ) {
                    draws = (0..rig.len())
                        .map(|c| match allowed(&c) {
                            true => CandidateDraw {
                                probability: (weight(c) / total) as f32,
                                error_with: oracle.error_with(c) as f32,
                                travel_s: self
                                    .travel
                                    .as_ref()
                                    .map_or(0.0, |(t, _)| t.seconds(s.current, c) as f32),
                            },
                            false => CandidateDraw::default(),
                        })
                        .collect();
                }
                let mut draw = self.rng.random::<f64>() * total;
                let mut chosen = best;
                for c in (0..rig.len()).filter(allowed) {
                    draw -= weight(c);
                    chosen = c;
                    if draw <= 0.0 {
                        break;
                    }
                }
                (stop, chosen)
            }
        };
        if let Some(rec) = self.recording.as_mut() {
            rec.push(StepSample {
                features: features.to_vec(),
                vector: self.vector.clone(),
                stop,
                azimuth: 0.0,
                elevation: 0.0,
                precision: [0.0; 2],
                candidates: self.candidates.clone(),
                allowed: (0..rig.len()).map(|c| allowed(&c)).collect(),
                chosen,
                draws,
            });
        }
        if stop {
            return Decision::Stop;
        }
        Decision::Next(rig.angles(chosen))
    }
}

impl Policy for PoseDrlAgent {
    fn name(&self) -> &'static str {
        "pose-drl"
    }

    fn needs(&self) -> EvidenceNeed {
        match self.cfg.mode {
            Mode::Single => EvidenceNeed::SingleTarget,
            Mode::Multi => EvidenceNeed::MultiTarget,
        }
    }

    /// One forward pass on a blank map and the last state vector: the weights, the
    /// buffers and the code the next decision runs.
    fn keep_warm(&mut self) {
        let k = self.net.shape().candidate;
        if k == 0 {
            let _ = std::hint::black_box(self.net.forward(&self.zeros, &self.vector));
        } else {
            let (c, scores) = (&self.candidates[..k], &mut self.scores[..1]);
            let _ = std::hint::black_box(self.net.forward_candidates(
                &self.zeros,
                &self.vector,
                c,
                scores,
            ));
        }
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        let rig = s.rig;
        let (features, people, first_of_sequence, pose) = match s.evidence {
            Some(e) if e.features.len() == self.zeros.len() => {
                (e.features, e.people_detected, e.first_of_sequence, e.pose)
            }
            _ => (&self.zeros[..], 0, false, None),
        };
        let mean_detections = self
            .detections
            .update(s.visited.len(), first_of_sequence, people);
        let facts = StepFacts {
            visited: s.visited,
            people_detected: people,
            first_of_sequence,
            mean_detections,
            pose,
            seen: self.cfg.view_canvases.then(|| {
                self.people.update(s);
                self.people.seen(self.cfg.mode == Mode::Single)
            }),
        };
        self.encoder.encode(rig, &facts, &mut self.vector);
        if self.cfg.viewpoint == Viewpoint::Candidates {
            if !self.cfg.view_canvases {
                self.people.update(s);
            }
            return self.decide_candidate(s);
        }
        let Ok(out) = self.net.forward(features, &self.vector) else {
            return Decision::Stop;
        };
        // Non-finite input (a feature map is not scanned by validation) gives
        // non-finite output: end the active-view where the camera is, never fly on it.
        if !(out.view.iter().all(|v| v.is_finite()) && out.p_stop.is_finite()) {
            return Decision::Stop;
        }
        let kappa = rig.kappa();
        let mu_a = PI * f64::from(out.view[0]);
        let mu_e = kappa * f64::from(out.view[1]);
        let p_stop = f64::from(out.p_stop);
        let (stop, a, e, precision) = match self.acting {
            Acting::Greedy => (p_stop >= 0.5, mu_a, mu_e, [0.0; 2]),
            Acting::Fixed { views } => (s.visited.len() >= views, mu_a, mu_e, [0.0; 2]),
            Acting::Sample {
                azimuth_precision,
                elevation_precision,
            } => {
                let stop = self.rng.random_bool(p_stop.clamp(0.0, 1.0));
                let a = von_mises::sample(&mut self.rng, mu_a, azimuth_precision);
                (
                    stop,
                    a,
                    mu_e,
                    [azimuth_precision as f32, elevation_precision as f32],
                )
            }
        };
        let current = rig.angles(s.current);
        let origin = match self.cfg.elevation {
            ElevationMode::Relative => current.elevation,
            ElevationMode::Absolute => rig.mean_elevation(),
        };
        // The target elevation stays within the rig's band: offsets in [lo, hi].
        let lo = rig.mean_elevation() - kappa - origin;
        let hi = rig.mean_elevation() + kappa - origin;
        let e = match self.acting {
            Acting::Sample {
                elevation_precision,
                ..
            } => von_mises::sample_truncated(&mut self.rng, e, elevation_precision, lo, hi),
            _ => e.clamp(lo, hi),
        };
        if let Some(rec) = self.recording.as_mut() {
            rec.push(StepSample {
                features: features.to_vec(),
                vector: self.vector.clone(),
                stop,
                azimuth: a as f32,
                elevation: e as f32,
                precision,
                candidates: Vec::new(),
                allowed: Vec::new(),
                chosen: 0,
                draws: Vec::new(),
            });
        }
        if stop {
            return Decision::Stop;
        }
        let target = ViewAngles {
            azimuth: current.azimuth + a,
            elevation: origin + e,
        };
        let greedy = matches!(self.acting, Acting::Greedy | Acting::Fixed { .. });
        if greedy
            && self.cfg.same_camera == SameCamera::Random
            && s.visited.contains(&rig.nearest_camera(target))
        {
            let c = crate::algo::policy::random_unvisited(&mut self.rng, rig, s.visited);
            return Decision::Next(rig.angles(c));
        }
        Decision::Next(target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::{SceneKind, Split};
    use crate::train::env::{
        ActiveSequence, EnvSettings, PlaySettings, Player, SequenceSpec, play,
    };

    /// Scene 0 of `kind` in `split`, `active_views` active-views from `seed`.
    fn sequence(
        active_views: usize,
        kind: SceneKind,
        split: Split,
        seed: u64,
        rig: &Rig,
    ) -> (EnvSettings, ActiveSequence) {
        let env = EnvSettings {
            active_views,
            ..EnvSettings::default()
        };
        let spec = SequenceSpec {
            kind,
            split,
            scene: 0,
            seed,
        };
        let seq = ActiveSequence::new(spec, rig, &env);
        (env, seq)
    }

    /// Play settings of `mode`, at most `max_views` views, the paper's mean reward.
    fn play_settings(mode: Mode, max_views: usize) -> PlaySettings {
        PlaySettings {
            mode,
            max_views,
            multi_reward: crate::algo::agent::config::MultiReward::Mean,
        }
    }

    fn agent(mode: Mode, acting: Acting) -> PoseDrlAgent {
        let rig = Rig::panoptic_hd();
        let cfg = AgentConfig::paper(mode);
        let net = PolicyNet::xavier(PoseDrlAgent::net_shape(&cfg, 128), 11);
        PoseDrlAgent::new(cfg, net, &rig, acting, 5).unwrap()
    }

    #[test]
    fn a_non_finite_feature_map_stops_instead_of_flying_on_nan() {
        let rig = Rig::panoptic_hd();
        let mut a = agent(Mode::Multi, Acting::Greedy);
        let mut features = vec![0.1f32; crate::msg::MAP_LEN];
        let state = |features: &[f32], f: &mut dyn FnMut(&ViewState) -> Decision| {
            let evidence = crate::algo::policy::ViewEvidence {
                features,
                people_detected: 1,
                people: &[],
                first_of_sequence: true,
                pose: None,
                confidence: None,
            };
            f(&ViewState {
                rig: &rig,
                current: 3,
                visited: &[3],
                evidence: Some(&evidence),
                oracle: None,
            })
        };
        a.start_active_view(&rig, 3);
        let finite = state(&features, &mut |s| a.decide(s));
        if let Decision::Next(to) = finite {
            assert!(to.azimuth.is_finite() && to.elevation.is_finite());
        }
        features[777] = f32::NAN;
        a.start_active_view(&rig, 3);
        assert_eq!(state(&features, &mut |s| a.decide(s)), Decision::Stop);
    }

    #[test]
    fn keeping_warm_changes_no_decision() {
        let rig = Rig::panoptic_hd();
        let features: Vec<f32> = (0..crate::msg::MAP_LEN)
            .map(|i| (i % 13) as f32 / 13.0)
            .collect();
        let evidence = crate::algo::policy::ViewEvidence {
            features: &features,
            people_detected: 2,
            people: &[],
            first_of_sequence: true,
            pose: None,
            confidence: None,
        };
        let state = ViewState {
            rig: &rig,
            current: 3,
            visited: &[3],
            evidence: Some(&evidence),
            oracle: None,
        };
        let mut cold = agent(Mode::Multi, Acting::Greedy);
        let mut warm = cold.clone();
        for k in 0..3 {
            for _ in 0..k {
                warm.keep_warm();
            }
            assert_eq!(
                warm.decide(&state),
                cold.decide(&state),
                "after {k} warm-ups"
            );
        }
    }

    #[test]
    fn a_network_of_the_wrong_size_is_refused() {
        let rig = Rig::panoptic_hd();
        let net = PolicyNet::xavier(
            PoseDrlAgent::net_shape(&AgentConfig::paper(Mode::Multi), 128),
            1,
        );
        let e = PoseDrlAgent::new(
            AgentConfig::paper(Mode::Single),
            net,
            &rig,
            Acting::Greedy,
            0,
        )
        .unwrap_err();
        assert_eq!(e.found, 92);
    }

    #[test]
    fn sampled_play_records_one_sample_per_decision_and_targets_stay_in_band() {
        let rig = Rig::panoptic_hd();
        let (env, seq) = sequence(3, SceneKind::Ultimatum, Split::Train, 3, &rig);
        let mut a = agent(
            Mode::Single,
            Acting::Sample {
                azimuth_precision: 1.0,
                elevation_precision: 10.0,
            },
        );
        a.record(true);
        let ps = play_settings(Mode::Single, 8);
        let rec = play(&seq, &rig, &mut a, &ps, &mut Player::new(&env));
        let samples = a.take_samples();
        let decisions: usize = rec
            .iter()
            .map(|r| r.views() - usize::from(r.forced_stop))
            .sum();
        assert_eq!(samples.len(), decisions);
        let k = rig.kappa();
        let decided = rec
            .iter()
            .flat_map(|r| r.cameras[..r.views() - usize::from(r.forced_stop)].iter());
        for (s, r) in samples.iter().zip(decided) {
            let cur = rig.angles(*r).elevation;
            let target = cur + f64::from(s.elevation);
            assert!(
                (rig.mean_elevation() - k - 1e-6..=rig.mean_elevation() + k + 1e-6)
                    .contains(&target)
                    || s.stop
            );
            assert_eq!(s.features.len(), 128 * 23 * 34);
        }
    }

    #[test]
    fn greedy_revisits_go_to_an_unvisited_camera_with_the_random_strategy() {
        let rig = Rig::panoptic_hd();
        let (env, seq) = sequence(3, SceneKind::Mafia, Split::Val, 4, &rig);
        let ps = play_settings(Mode::Multi, 10);
        let revisits = |same_camera| {
            let mut a = agent(Mode::Multi, Acting::Fixed { views: 10 });
            a.cfg.same_camera = same_camera;
            let rec = play(&seq, &rig, &mut a, &ps, &mut Player::new(&env));
            assert!(rec.iter().all(|r| r.views() == 10));
            rec.iter()
                .map(|r| r.revisits.iter().filter(|&&x| x).count())
                .sum::<usize>()
        };
        // An untrained greedy agent turns by about the same angle each step, so it
        // comes back to cameras it has seen; the random strategy never does.
        assert!(revisits(SameCamera::Keep) > 0);
        assert_eq!(revisits(SameCamera::Random), 0);
    }

    #[test]
    fn fixed_acting_takes_exactly_k_views() {
        let rig = Rig::panoptic_hd();
        let (env, seq) = sequence(2, SceneKind::Mafia, Split::Val, 1, &rig);
        let mut a = agent(Mode::Multi, Acting::Fixed { views: 3 });
        let ps = play_settings(Mode::Multi, 10);
        let rec = play(&seq, &rig, &mut a, &ps, &mut Player::new(&env));
        assert!(rec.iter().all(|r| r.views() == 3 && !r.forced_stop));
    }

    #[test]
    fn a_candidate_agent_flies_to_unvisited_cameras_and_records_what_it_chose_from() {
        let rig = Rig::panoptic_hd();
        let mut cfg = AgentConfig::paper(Mode::Multi);
        cfg.viewpoint = Viewpoint::Candidates;
        let shape = PoseDrlAgent::net_shape(&cfg, 128);
        assert_eq!(shape.candidate, CANDIDATE_LEN);
        let (env, seq) = sequence(2, SceneKind::Mafia, Split::Val, 2, &rig);
        let ps = play_settings(Mode::Multi, 10);
        for acting in [
            Acting::Fixed { views: 10 },
            Acting::Sample {
                azimuth_precision: 1.0,
                elevation_precision: 10.0,
            },
        ] {
            let net = PolicyNet::xavier(shape, 3);
            let mut a = PoseDrlAgent::new(cfg.clone(), net, &rig, acting, 9).unwrap();
            a.record(true);
            let rec = play(&seq, &rig, &mut a, &ps, &mut Player::new(&env));
            // Never a revisit, greedy or sampled.
            assert!(rec.iter().all(|r| r.revisits.iter().all(|&x| !x)));
            let samples = a.take_samples();
            assert!(!samples.is_empty());
            let decided = rec.iter().flat_map(|r| {
                let n = r.views() - usize::from(r.forced_stop);
                (0..n).map(move |i| (&r.cameras[..=i], r.cameras.get(i + 1)))
            });
            for (s, (visited, next)) in samples.iter().zip(decided) {
                assert_eq!(s.candidates.len(), rig.len() * CANDIDATE_LEN);
                for c in 0..rig.len() {
                    assert_eq!(s.allowed[c], !visited.contains(&c), "camera {c}");
                }
                if !s.stop {
                    assert!(s.allowed[s.chosen]);
                    assert_eq!(next, Some(&s.chosen));
                }
            }
        }
    }

    #[test]
    fn a_candidate_agent_sees_each_cameras_travel_time_once_given_its_vehicles() {
        let rig = Rig::panoptic_hd();
        let mut cfg = AgentConfig::paper(Mode::Multi);
        cfg.viewpoint = Viewpoint::Candidates;
        let shape = PoseDrlAgent::net_shape(&cfg, 128);
        let (env, seq) = sequence(1, SceneKind::Mafia, Split::Val, 2, &rig);
        let ps = play_settings(Mode::Multi, 10);
        let mut clock = crate::algo::motion::test_fixtures::travel_clock(&rig);
        let travel = Arc::new(CameraTravel::of_rig(&rig, &mut clock).unwrap());
        let slot = |with: Option<&Arc<CameraTravel>>| {
            let net = PolicyNet::xavier(shape, 3);
            let mut a =
                PoseDrlAgent::new(cfg.clone(), net, &rig, Acting::Fixed { views: 2 }, 9).unwrap();
            if let Some(t) = with {
                a.set_travel(t.clone());
            }
            a.record(true);
            let rec = play(&seq, &rig, &mut a, &ps, &mut Player::new(&env));
            let s = a.take_samples().remove(0);
            let from = rec[0].cameras[0];
            (0..rig.len())
                .map(|c| (from, c, s.candidates[(c + 1) * CANDIDATE_LEN - 1]))
                .collect::<Vec<_>>()
        };
        assert!(slot(None).iter().all(|&(_, _, v)| v == 0.0));
        let mean = travel.mean_move_s();
        for (from, c, v) in slot(Some(&travel)) {
            let expected = (travel.seconds(from, c) / mean) as f32;
            assert!((v - expected).abs() < 1e-6, "camera {c}: {v} vs {expected}");
        }
    }
}
