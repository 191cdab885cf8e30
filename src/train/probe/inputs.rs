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
//! 3. the candidate: sine and cosine of its ego-centric azimuth offset from the current
//!    camera and of its elevation offset from the agent's elevation origin (the current
//!    camera's elevation in the paper's setting), the unit direction from the rig's
//!    sphere centre to the candidate camera, world axes, and, with the geometry inputs
//!    on, how the candidate would see the targets among the people of the current view
//!    ([`view_geometry`] of the policy's own pose estimates), its angular separation
//!    from the visited cameras (nearest and mean, in units of pi) and what it would add
//!    to the views of the people estimated so far in the active-view
//!    ([`Coverage::candidate`]; all 0 when off): [`CANDIDATE_LEN`] values.
//!
//! Parts 1 and 2 are shared by the step's candidates ([`InputEncoder::step_len`]).

use crate::algo::agent::config::{AgentConfig, ElevationMode, Mode};
use crate::algo::agent::state::{DetectionMean, StateEncoder, StepFacts};
use crate::algo::agent::view_canvases::PeopleMemory;
use crate::algo::coverage::COVERAGE_LEN;
use crate::algo::front::{GEOMETRY_LEN, view_geometry};
use crate::algo::policy::ViewState;
use crate::algo::rig::Rig;
use crate::algo::skeleton::Pose;
use crate::sim::world::features::{BASE_CHANNELS, FEATURE_H, FEATURE_W};
use std::f64::consts::{PI, TAU};

/// The target of a single-target step whose target no view estimated yet.
const MISSING: Pose = Pose {
    joints: [nalgebra::Vector3::new(f32::NAN, f32::NAN, f32::NAN); crate::algo::skeleton::JOINTS],
};

/// Rows of the pooled feature grid.
pub const POOL_H: usize = 4;
/// Columns of the pooled feature grid.
pub const POOL_W: usize = 6;
/// Values of the pooled base channels.
pub const POOLED_LEN: usize = BASE_CHANNELS * POOL_H * POOL_W;
/// Values of a candidate's direction encoding.
const DIRECTION_LEN: usize = 7;
/// Values of a candidate's separation from the visited cameras.
const SEPARATION_LEN: usize = 2;
/// Values of a candidate's encoding.
pub const CANDIDATE_LEN: usize = DIRECTION_LEN + GEOMETRY_LEN + SEPARATION_LEN + COVERAGE_LEN;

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

    /// Writes the encoding of `candidate` seen from `current` into `out`.
    pub fn encode_candidate(
        &self,
        rig: &Rig,
        current: usize,
        candidate: usize,
        out: &mut [f32; CANDIDATE_LEN],
    ) {
        let cur = rig.angles(current);
        let cand = rig.angles(candidate);
        let azimuth = (cand.azimuth - cur.azimuth + PI).rem_euclid(TAU) - PI;
        let origin = match self.cfg.elevation {
            ElevationMode::Relative => cur.elevation,
            ElevationMode::Absolute => rig.mean_elevation(),
        };
        let elevation = cand.elevation - origin;
        let d = (rig.cameras()[candidate].centre_mm - rig.sphere().centre_mm)
            .try_normalize(1e-9)
            .unwrap_or_default();
        let (sa, ca) = azimuth.sin_cos();
        let (se, ce) = elevation.sin_cos();
        let (direction, rest) = out.split_at_mut(DIRECTION_LEN);
        direction.copy_from_slice(&[sa, ca, se, ce, d.x, d.y, d.z].map(|v| v as f32));
        rest.fill(0.0);
        if self.geometry {
            let (geometry, rest) = rest.split_at_mut(GEOMETRY_LEN);
            let (separation, coverage) = rest.split_at_mut(SEPARATION_LEN);
            let camera = rig.cameras()[candidate].centre_mm.cast::<f32>();
            let seen = self.people.seen(self.cfg.mode == Mode::Single);
            geometry.copy_from_slice(&view_geometry(&camera, seen.targets, seen.people));
            // Angles at the rig centre to the visited cameras, in units of pi.
            let centre = rig.sphere().centre_mm;
            let angle = |c: usize| {
                let v = (rig.cameras()[c].centre_mm - centre)
                    .try_normalize(1e-9)
                    .unwrap_or_default();
                (v.dot(&d).clamp(-1.0, 1.0).acos() / PI) as f32
            };
            let n = self.visited.len().max(1) as f32;
            let nearest = self.visited.iter().map(|&c| angle(c)).fold(1.0, f32::min);
            let mean = self.visited.iter().map(|&c| angle(c)).sum::<f32>() / n;
            separation.copy_from_slice(&[nearest, mean]);
            let only = match self.cfg.mode {
                Mode::Single => Some(seen.targets.first().unwrap_or(&MISSING)),
                Mode::Multi => None,
            };
            coverage.copy_from_slice(&seen.coverage.candidate(rig, candidate, only));
        }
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
    fn a_candidate_straight_behind_has_an_azimuth_offset_of_pi() {
        let rig = Rig::panoptic_hd();
        let enc = InputEncoder::new(Mode::Single, &rig, 128, false);
        assert_eq!(enc.input_len(), 362 + POOLED_LEN + CANDIDATE_LEN);
        let mut out = [0.0; CANDIDATE_LEN];
        enc.encode_candidate(&rig, 4, 4, &mut out);
        assert!((out[0]).abs() < 1e-6 && (out[1] - 1.0).abs() < 1e-6);
        assert!((out[2]).abs() < 1e-6 && (out[3] - 1.0).abs() < 1e-6);
        let norm = (out[4] * out[4] + out[5] * out[5] + out[6] * out[6]).sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
        // The camera farthest in azimuth from camera 4 has cos(offset) near -1.
        let far = (0..rig.len())
            .map(|c| {
                enc.encode_candidate(&rig, 4, c, &mut out);
                out[1]
            })
            .fold(f32::INFINITY, f32::min);
        assert!(far < -0.9, "{far}");
    }
}
