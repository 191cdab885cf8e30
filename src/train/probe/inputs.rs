//! The probe's input for one (step, candidate camera): exactly what the policy sees at
//! that step, plus the candidate's encoding. Nothing from the ground truth enters it.
//!
//! Layout, in order:
//! 1. the state vector of [`StateEncoder`] for the paper's agent configuration of the
//!    mode (canvases, aux and, in single-target mode, the pose features): 362 (S) or
//!    92 (M) values;
//! 2. the feature map B of the current view (the target's crop in S, the whole image in
//!    M) reduced to its [`BASE_CHANNELS`] (the others are fixed mixtures of these) and
//!    average-pooled to a [`POOL_H`] x [`POOL_W`] grid: 456 values, channel-major;
//! 3. the candidate's encoding ([`encode_candidate`]: its direction and, with the
//!    geometry inputs on, how it would see the people estimated so far; all 0 past the
//!    direction when off): [`CANDIDATE_LEN`] values.
//!
//! Parts 1 and 2 are shared by the step's candidates ([`InputEncoder::step_len`]).

pub use crate::algo::agent::candidates::CANDIDATE_LEN;
use crate::algo::agent::candidates::{CandidateContext, encode_candidate};
use crate::algo::agent::config::{AgentConfig, Mode};
use crate::algo::agent::state::{DetectionMean, StateEncoder, StepFacts};
use crate::algo::agent::view_canvases::PeopleMemory;
use crate::algo::policy::ViewState;
use crate::algo::rig::Rig;
use crate::sim::world::features::{BASE_CHANNELS, FEATURE_H, FEATURE_W};

/// Rows of the pooled feature grid.
pub const POOL_H: usize = 4;
/// Columns of the pooled feature grid.
pub const POOL_W: usize = 6;
/// Values of the pooled base channels.
pub const POOLED_LEN: usize = BASE_CHANNELS * POOL_H * POOL_W;

/// Writes the probe's inputs; keeps the per-sequence facts the state needs (the running
/// mean of people detected), as the agent does.
#[derive(Clone, Debug)]
pub struct InputEncoder {
    cfg: AgentConfig,
    state: StateEncoder,
    channels: usize,
    detections: DetectionMean,
    /// Whether candidates carry their geometry.
    geometry: bool,
    /// The people estimated in the active-view so far, and the current step's.
    people: PeopleMemory,
    /// The current step's visited cameras.
    visited: Vec<usize>,
}

impl InputEncoder {
    /// The encoder of the paper's agent configuration for `mode`, for feature maps of
    /// `channels` channels (at least [`BASE_CHANNELS`]), with or without the
    /// candidates' geometry.
    pub fn new(mode: Mode, rig: &Rig, channels: usize, geometry: bool) -> Self {
        Self::of_state(AgentConfig::paper(mode), rig, channels, geometry)
    }

    /// The encoder of the agent configuration `cfg`'s state.
    pub fn of_state(cfg: AgentConfig, rig: &Rig, channels: usize, geometry: bool) -> Self {
        Self {
            state: StateEncoder::new(cfg.clone(), rig),
            cfg,
            channels,
            detections: DetectionMean::default(),
            geometry,
            people: PeopleMemory::new(rig.len()),
            visited: Vec::with_capacity(rig.len()),
        }
    }

    /// Whether candidates carry their geometry.
    pub fn geometry(&self) -> bool {
        self.geometry
    }

    /// The agent configuration whose state it encodes.
    pub fn config(&self) -> &AgentConfig {
        &self.cfg
    }

    /// Length of the state vector part.
    pub fn vector_len(&self) -> usize {
        self.state.len()
    }

    /// Length of the part shared by a step's candidates (state vector + pooled map).
    pub fn step_len(&self) -> usize {
        self.state.len() + POOLED_LEN
    }

    /// Length of one input (step part + candidate).
    pub fn input_len(&self) -> usize {
        self.step_len() + CANDIDATE_LEN
    }

    /// Writes the step part of the decision `s` into `out` (length [`Self::step_len`]).
    /// Call once per decision, in order: it updates the running mean of detections.
    pub fn encode_step(&mut self, s: &ViewState, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.step_len());
        let map_len = self.channels * FEATURE_H * FEATURE_W;
        let (features, people, first_of_sequence, pose) = match s.evidence {
            Some(e) if e.features.len() == map_len => (
                Some(e.features),
                e.people_detected,
                e.first_of_sequence,
                e.pose,
            ),
            _ => (None, 0, false, None),
        };
        let mean_detections = self
            .detections
            .update(s.visited.len(), first_of_sequence, people);
        self.visited.clear();
        self.visited.extend_from_slice(s.visited);
        self.people.update(s);
        let facts = StepFacts {
            visited: s.visited,
            people_detected: people,
            first_of_sequence,
            mean_detections,
            pose,
            seen: Some(self.people.seen(self.cfg.mode == Mode::Single)),
        };
        let (vector, pooled) = out.split_at_mut(self.state.len());
        self.state.encode(s.rig, &facts, vector);
        match features {
            Some(f) => pool_base_channels(f, pooled),
            None => pooled.fill(0.0),
        }
    }

    /// Writes the encoding of `candidate` seen from `current` into `out`
    /// ([`encode_candidate`]; parts past the direction 0 without the geometry inputs).
    pub fn encode_candidate(
        &self,
        rig: &Rig,
        current: usize,
        candidate: usize,
        out: &mut [f32; CANDIDATE_LEN],
    ) {
        let at = CandidateContext {
            rig,
            current,
            visited: &self.visited,
            mode: self.cfg.mode,
            elevation: self.cfg.elevation,
            // The probe's world teleports between cameras.
            travel: None,
        };
        let seen = self.people.seen(self.cfg.mode == Mode::Single);
        encode_candidate(&at, self.geometry.then_some(&seen), candidate, out);
    }
}

/// Average-pools the first [`BASE_CHANNELS`] channels of a C x H x W map to
/// [`POOL_H`] x [`POOL_W`] cells (cell boundaries at `floor(i * H / POOL_H)`).
pub fn pool_base_channels(map: &[f32], out: &mut [f32]) {
    debug_assert_eq!(out.len(), POOLED_LEN);
    let plane = FEATURE_H * FEATURE_W;
    let edge = |i: usize, n: usize, cells: usize| i * n / cells;
    for ch in 0..BASE_CHANNELS {
        let src = &map[ch * plane..(ch + 1) * plane];
        for gy in 0..POOL_H {
            let (y0, y1) = (edge(gy, FEATURE_H, POOL_H), edge(gy + 1, FEATURE_H, POOL_H));
            for gx in 0..POOL_W {
                let (x0, x1) = (edge(gx, FEATURE_W, POOL_W), edge(gx + 1, FEATURE_W, POOL_W));
                let mut sum = 0.0f32;
                for y in y0..y1 {
                    sum += src[y * FEATURE_W + x0..y * FEATURE_W + x1]
                        .iter()
                        .sum::<f32>();
                }
                out[(ch * POOL_H + gy) * POOL_W + gx] = sum / ((y1 - y0) * (x1 - x0)) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_averages_each_cell_of_the_base_channels_only() {
        let plane = FEATURE_H * FEATURE_W;
        let mut map = vec![0.0f32; (BASE_CHANNELS + 2) * plane];
        // Channel 3: 1 everywhere; channel 5: 1 at the first row and column only.
        map[3 * plane..4 * plane].fill(1.0);
        map[5 * plane] = 6.0 * 5.0;
        // A channel past the base ones is ignored.
        map[(BASE_CHANNELS + 1) * plane..].fill(9.0);
        let mut out = vec![f32::NAN; POOLED_LEN];
        pool_base_channels(&map, &mut out);
        let cells = POOL_H * POOL_W;
        assert!(
            out[3 * cells..4 * cells]
                .iter()
                .all(|&v| (v - 1.0).abs() < 1e-6)
        );
        // The first cell of a 23 x 34 map is 5 rows x 5 columns.
        assert!(
            (out[5 * cells] - 30.0 / 25.0).abs() < 1e-6,
            "{}",
            out[5 * cells]
        );
        assert_eq!(out.iter().filter(|&&v| v != 0.0).count(), cells + 1);
    }

    #[test]
    fn an_input_is_the_step_part_and_a_candidate() {
        let rig = Rig::panoptic_hd();
        let enc = InputEncoder::new(Mode::Single, &rig, 128, false);
        assert_eq!(enc.input_len(), 362 + POOLED_LEN + CANDIDATE_LEN);
    }
}
