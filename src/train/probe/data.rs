//! The probe's data set: steps of active-views played on the offline environment, each
//! with every unvisited camera as a candidate and its true marginal gain.
//!
//! At each step the camera has visited a set of cameras: the active-view's first camera,
//! then random unvisited cameras, so the steps cover visited counts 1 to
//! `max_visited`. A candidate's gain is the fused error (mm/joint, as the evaluation
//! scores the mode) before minus after adding its view to the fused estimate, given by
//! the environment's ground-truth oracle. The inputs are written by [`InputEncoder`]
//! from what the policy sees; the oracle gives only the targets.

use super::inputs::{CANDIDATE_LEN, InputEncoder};
use crate::algo::agent::config::{Mode, MultiReward};
use crate::algo::policy::{Decision, EvidenceNeed, Policy, ViewState, random_unvisited};
use crate::algo::rig::Rig;
use crate::sim::world::SceneKind;
use crate::sim::world::scene::mix64;
use crate::train::env::{ActiveSequence, EnvSettings, PlaySettings, Player, play};
use crate::train::eval::parallel_map;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// One step: the part of the input its candidates share, and where it was taken.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// Scene kind of its sequence.
    pub kind: SceneKind,
    /// Cameras visited at the step (the current one included).
    pub visited: usize,
    /// The fused error before any candidate is added, mm/joint.
    pub error_mm: f64,
}

/// One candidate camera of a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Index of its step in [`Dataset::steps`].
    pub step: usize,
    /// The rig camera.
    pub camera: usize,
    /// Its encoding (the input's last part).
    pub encoding: [f32; CANDIDATE_LEN],
    /// True marginal gain: fused error before minus after adding it, mm/joint.
    pub gain_mm: f32,
}

/// Steps and candidates; input `i` is the step part of candidate `i`'s step followed by
/// its encoding.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dataset {
    /// Length of a step part.
    pub step_len: usize,
    /// Step parts, `steps.len() * step_len` values.
    pub step_inputs: Vec<f32>,
    /// The steps.
    pub steps: Vec<Step>,
    /// The candidates, grouped by step.
    pub candidates: Vec<Candidate>,
}

impl Dataset {
    /// Length of one input.
    pub fn input_len(&self) -> usize {
        self.step_len + CANDIDATE_LEN
    }

    /// Number of inputs (candidates).
    pub fn len(&self) -> usize {
        self.candidates.len()
    }

    /// Whether it holds no candidate.
    pub fn is_empty(&self) -> bool {
        self.candidates.is_empty()
    }

    /// The step part of step `s`.
    pub fn step_input(&self, s: usize) -> &[f32] {
        &self.step_inputs[s * self.step_len..(s + 1) * self.step_len]
    }

    /// Writes input `i` into `out` (length [`Self::input_len`]).
    pub fn input(&self, i: usize, out: &mut [f32]) {
        let c = &self.candidates[i];
        let (step, cand) = out.split_at_mut(self.step_len);
        step.copy_from_slice(self.step_input(c.step));
        cand.copy_from_slice(&c.encoding);
    }

    /// The true gains, in candidate order.
    pub fn gains(&self) -> Vec<f64> {
        self.candidates
            .iter()
            .map(|c| f64::from(c.gain_mm))
            .collect()
    }

    /// Appends `other` (of the same step length).
    fn append(&mut self, other: Dataset) {
        let offset = self.steps.len();
        self.step_len = other.step_len;
        self.step_inputs.extend_from_slice(&other.step_inputs);
        self.steps.extend_from_slice(&other.steps);
        self.candidates
            .extend(other.candidates.into_iter().map(|c| Candidate {
                step: c.step + offset,
                ..c
            }));
    }
}

/// Plays an active-sequence, recording every step: grows the visited set by random
/// unvisited cameras and stops at `max_visited` views.
struct Collector {
    encoder: InputEncoder,
    mode: Mode,
    kind: SceneKind,
    max_visited: usize,
    rng: ChaCha8Rng,
    step: Vec<f32>,
    data: Dataset,
}

impl Policy for Collector {
    fn name(&self) -> &'static str {
        "probe-collector"
    }

    fn needs(&self) -> EvidenceNeed {
        match self.mode {
            Mode::Single => EvidenceNeed::SingleTarget,
            Mode::Multi => EvidenceNeed::MultiTarget,
        }
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        let Some(oracle) = s.oracle else {
            return Decision::Stop;
        };
        self.encoder.encode_step(s, &mut self.step);
        let before = oracle.error_with(s.current);
        let index = self.data.steps.len();
        self.data.step_inputs.extend_from_slice(&self.step);
        self.data.steps.push(Step {
            kind: self.kind,
            visited: s.visited.len(),
            error_mm: before,
        });
        for camera in (0..s.rig.len()).filter(|c| !s.visited.contains(c)) {
            let mut encoding = [0.0; CANDIDATE_LEN];
            self.encoder
                .encode_candidate(s.rig, s.current, camera, &mut encoding);
            self.data.candidates.push(Candidate {
                step: index,
                camera,
                encoding,
                gain_mm: (before - oracle.error_with(camera)) as f32,
            });
        }
        if s.visited.len() >= self.max_visited {
            return Decision::Stop;
        }
        let next = random_unvisited(&mut self.rng, s.rig, s.visited);
        Decision::Next(s.rig.angles(next))
    }
}

/// The data set of `seqs` (as [`crate::train::eval::sequences`] gives them) in `mode`: every active-view's steps at visited counts 1 to
/// `max_visited`, the growth seeded by `seed` and each sequence's own seed. The same
/// for any thread count.
pub fn collect(
    seqs: &[(u64, ActiveSequence)],
    rig: &Rig,
    env: &EnvSettings,
    encoder: &InputEncoder,
    max_visited: usize,
    seed: u64,
    threads: usize,
) -> Dataset {
    let mode = encoder.config().mode;
    let settings = PlaySettings {
        mode,
        max_views: rig.len(),
        multi_reward: MultiReward::Mean,
    };
    let parts = parallel_map(seqs, threads, |(_, seq)| {
        let encoder = encoder.clone();
        let step_len = encoder.step_len();
        let mut c = Collector {
            encoder,
            mode,
            kind: seq.spec().kind,
            max_visited: max_visited.max(1),
            rng: ChaCha8Rng::seed_from_u64(mix64(seq.spec().seed ^ mix64(seed ^ 0x9E0B))),
            step: vec![0.0; step_len],
            data: Dataset {
                step_len,
                ..Dataset::default()
            },
        };
        play(seq, rig, &mut c, &settings, &mut Player::new(env));
        c.data
    });
    let mut out = Dataset::default();
    for part in parts {
        out.append(part);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::Split;
    use crate::train::env::SequenceSpec;

    fn sequences(rig: &Rig, active_views: usize) -> Vec<(u64, ActiveSequence)> {
        let env = EnvSettings {
            active_views,
            ..EnvSettings::default()
        };
        SceneKind::ALL
            .iter()
            .map(|&kind| {
                let spec = SequenceSpec {
                    kind,
                    split: Split::Train,
                    scene: 0,
                    seed: 11,
                };
                (0, ActiveSequence::new(spec, rig, &env))
            })
            .collect()
    }

    #[test]
    fn probe_inputs_have_the_documented_length_and_no_nan() {
        let rig = Rig::panoptic_hd();
        let seqs = sequences(&rig, 2);
        for (mode, vector) in [(Mode::Single, 362), (Mode::Multi, 92)] {
            let enc = InputEncoder::new(mode, &rig, EnvSettings::default().channels, false);
            let d = collect(&seqs, &rig, &EnvSettings::default(), &enc, 5, 3, 2);
            assert_eq!(d.input_len(), vector + 456 + CANDIDATE_LEN, "{mode:?}");
            // 3 sequences x 2 active-views x visited counts 1..5.
            assert_eq!(d.steps.len(), 3 * 2 * 5);
            let visited: Vec<usize> = d.steps.iter().map(|s| s.visited).collect();
            assert_eq!(&visited[..5], &[1, 2, 3, 4, 5]);
            // Every unvisited camera is a candidate.
            let per_step: usize = d.steps.iter().map(|s| rig.len() - s.visited).sum();
            assert_eq!(d.len(), per_step);
            let mut x = vec![0.0; d.input_len()];
            for i in 0..d.len() {
                d.input(i, &mut x);
                assert!(x.iter().all(|v| v.is_finite()), "{mode:?} input {i}");
            }
            assert!(d.candidates.iter().all(|c| c.gain_mm.is_finite()));
            // The pooled map is not all zeros: the views show people.
            let pooled = |s: usize| &d.step_input(s)[vector..];
            assert!((0..d.steps.len()).any(|s| pooled(s).iter().any(|&v| v > 0.0)));
            // Some candidates help and some hurt.
            assert!(d.candidates.iter().any(|c| c.gain_mm > 1.0));
            assert!(d.candidates.iter().any(|c| c.gain_mm < -1.0));
        }
    }

    #[test]
    fn geometry_inputs_are_zero_when_off_and_vary_between_candidates_when_on() {
        let rig = Rig::panoptic_hd();
        let seqs = sequences(&rig, 1);
        let env = EnvSettings::default();
        // Geometry (4), separation (2) and coverage (4): after the direction (7),
        // before the travel slot (1).
        let geometry = |d: &Dataset| -> Vec<[f32; 10]> {
            d.candidates
                .iter()
                .map(|c| std::array::from_fn(|i| c.encoding[CANDIDATE_LEN - 11 + i]))
                .collect()
        };
        for mode in [Mode::Single, Mode::Multi] {
            let off = InputEncoder::new(mode, &rig, env.channels, false);
            let on = InputEncoder::new(mode, &rig, env.channels, true);
            let d_off = collect(&seqs, &rig, &env, &off, 3, 3, 1);
            let d_on = collect(&seqs, &rig, &env, &on, 3, 3, 1);
            assert!(geometry(&d_off).iter().flatten().all(|&v| v == 0.0));
            let g = geometry(&d_on);
            assert!(g.iter().flatten().all(|v| v.is_finite()));
            // Facing, the nearest visited camera's angle, the share of new views and
            // the novelty of the direction: each differs between cameras.
            for value in [0, 4, 6, 7] {
                let first = g[0][value];
                assert!(
                    g.iter().any(|c| (c[value] - first).abs() > 0.1),
                    "{mode:?} {value}"
                );
            }
            // The rest of the input is the same with or without the geometry.
            assert_eq!(d_off.step_inputs, d_on.step_inputs);
        }
    }

    #[test]
    fn the_data_set_does_not_depend_on_the_thread_count() {
        let rig = Rig::panoptic_hd();
        let seqs = sequences(&rig, 1);
        let env = EnvSettings::default();
        let enc = InputEncoder::new(Mode::Multi, &rig, env.channels, true);
        let a = collect(&seqs, &rig, &env, &enc, 3, 5, 1);
        let b = collect(&seqs, &rig, &env, &enc, 3, 5, 3);
        assert_eq!(a, b);
        let c = collect(&seqs, &rig, &env, &enc, 3, 6, 1);
        assert_ne!(a.candidates, c.candidates);
    }
}
