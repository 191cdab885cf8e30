//! A candidate camera's encoding, as a candidate-scoring viewpoint head
//! ([`Viewpoint::Candidates`](super::config::Viewpoint::Candidates)) and the
//! learnability probe see it. From the rig's calibration and the policy's own pose
//! estimates only; allocation-free.
//!
//! Layout ([`CANDIDATE_LEN`] values):
//! 1. sine and cosine of its ego-centric azimuth offset from the current camera and of
//!    its elevation offset from the agent's elevation origin (the current camera's
//!    elevation in the paper's setting), and the unit direction from the rig's sphere
//!    centre to it, world axes: 7 values;
//! 2. how it would see the targets among the people of the current view
//!    ([`view_geometry`]): 4 values;
//! 3. its angle at the rig centre to the nearest and, on average, to the visited
//!    cameras, in units of pi: 2 values;
//! 4. what it would add to the views of the people estimated so far in the
//!    active-view ([`Coverage::candidate`](crate::algo::coverage::Coverage::candidate);
//!    the target alone in single-target mode): 4 values;
//! 5. the vehicle's travel time to it from the current camera, in units of the
//!    vehicle's mean move between two rig cameras ([`CameraTravel`]): 1 value, 0
//!    without a travel table.
//!
//! Parts 2 to 4 are 0 without the people (`seen` of `None`).

use super::config::{ElevationMode, Mode};
use super::view_canvases::SeenPeople;
use crate::algo::coverage::COVERAGE_LEN;
use crate::algo::front::{GEOMETRY_LEN, view_geometry};
use crate::algo::motion::CameraTravel;
use crate::algo::rig::Rig;
use crate::algo::skeleton::Pose;
use std::f64::consts::{PI, TAU};

/// Values of a candidate's direction encoding.
const DIRECTION_LEN: usize = 7;
/// Values of a candidate's separation from the visited cameras.
const SEPARATION_LEN: usize = 2;
/// Values of a candidate's travel cost.
const TRAVEL_LEN: usize = 1;
/// Values of a candidate's encoding.
pub const CANDIDATE_LEN: usize =
    DIRECTION_LEN + GEOMETRY_LEN + SEPARATION_LEN + COVERAGE_LEN + TRAVEL_LEN;

/// The target of a single-target step whose target no view estimated yet.
const MISSING: Pose = Pose {
    joints: [nalgebra::Vector3::new(f32::NAN, f32::NAN, f32::NAN); crate::algo::skeleton::JOINTS],
};

/// Where a decision stands: the current camera, the cameras visited in the
/// active-view, and the agent's settings that shape the encoding.
#[derive(Clone, Copy, Debug)]
pub struct CandidateContext<'a> {
    /// The rig.
    pub rig: &'a Rig,
    /// The current camera.
    pub current: usize,
    /// The cameras visited in the active-view (the current one included).
    pub visited: &'a [usize],
    /// Single- or multi-target (whose coverage counts).
    pub mode: Mode,
    /// The elevation action's origin.
    pub elevation: ElevationMode,
    /// The vehicle's travel times between rig cameras, with their mean move (s, > 0).
    pub travel: Option<(&'a CameraTravel, f64)>,
}

/// Writes the encoding of rig camera `candidate` at `at` into `out`; `seen`: the
/// people estimated so far (parts 2 to 4; 0 without).
pub fn encode_candidate(
    at: &CandidateContext,
    seen: Option<&SeenPeople>,
    candidate: usize,
    out: &mut [f32; CANDIDATE_LEN],
) {
    let rig = at.rig;
    let cur = rig.angles(at.current);
    let cand = rig.angles(candidate);
    let azimuth = (cand.azimuth - cur.azimuth + PI).rem_euclid(TAU) - PI;
    let origin = match at.elevation {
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
    let (rest, travel) = rest.split_at_mut(rest.len() - TRAVEL_LEN);
    if let Some((table, mean_move_s)) = at.travel {
        travel[0] = (table.seconds(at.current, candidate) / mean_move_s) as f32;
    }
    let Some(seen) = seen else {
        return;
    };
    let (geometry, rest) = rest.split_at_mut(GEOMETRY_LEN);
    let (separation, coverage) = rest.split_at_mut(SEPARATION_LEN);
    let camera = rig.cameras()[candidate].centre_mm.cast::<f32>();
    geometry.copy_from_slice(&view_geometry(&camera, seen.targets, seen.people));
    // Angles at the rig centre to the visited cameras, in units of pi.
    let centre = rig.sphere().centre_mm;
    let angle = |c: usize| {
        let v = (rig.cameras()[c].centre_mm - centre)
            .try_normalize(1e-9)
            .unwrap_or_default();
        (v.dot(&d).clamp(-1.0, 1.0).acos() / PI) as f32
    };
    let n = at.visited.len().max(1) as f32;
    let nearest = at.visited.iter().map(|&c| angle(c)).fold(1.0, f32::min);
    let mean = at.visited.iter().map(|&c| angle(c)).sum::<f32>() / n;
    separation.copy_from_slice(&[nearest, mean]);
    let only = match at.mode {
        Mode::Single => Some(seen.targets.first().unwrap_or(&MISSING)),
        Mode::Multi => None,
    };
    coverage.copy_from_slice(&seen.coverage.candidate(rig, candidate, only));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candidate_straight_behind_has_an_azimuth_offset_of_pi() {
        let rig = Rig::panoptic_hd();
        let at = CandidateContext {
            rig: &rig,
            current: 4,
            visited: &[4],
            mode: Mode::Single,
            elevation: ElevationMode::Relative,
            travel: None,
        };
        let mut out = [0.0; CANDIDATE_LEN];
        encode_candidate(&at, None, 4, &mut out);
        assert!((out[0]).abs() < 1e-6 && (out[1] - 1.0).abs() < 1e-6);
        assert!((out[2]).abs() < 1e-6 && (out[3] - 1.0).abs() < 1e-6);
        let norm = (out[4] * out[4] + out[5] * out[5] + out[6] * out[6]).sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
        assert!(out[DIRECTION_LEN..].iter().all(|&v| v == 0.0));
        // The camera farthest in azimuth from camera 4 has cos(offset) near -1.
        let far = (0..rig.len())
            .map(|c| {
                encode_candidate(&at, None, c, &mut out);
                out[1]
            })
            .fold(f32::INFINITY, f32::min);
        assert!(far < -0.9, "{far}");
    }

    #[test]
    fn the_visited_cameras_set_the_separation() {
        let rig = Rig::panoptic_hd();
        let memory = crate::algo::agent::view_canvases::PeopleMemory::new(rig.len());
        let seen = memory.seen(false);
        let at = CandidateContext {
            rig: &rig,
            current: 4,
            visited: &[4, 9],
            mode: Mode::Multi,
            elevation: ElevationMode::Relative,
            travel: None,
        };
        let mut out = [0.0; CANDIDATE_LEN];
        encode_candidate(&at, Some(&seen), 9, &mut out);
        let sep = DIRECTION_LEN + GEOMETRY_LEN;
        // A visited camera is at angle 0 from the nearest visited one.
        assert!(out[sep].abs() < 1e-6, "{out:?}");
        encode_candidate(&at, Some(&seen), 20, &mut out);
        assert!(out[sep] > 0.0 && out[sep + 1] >= out[sep], "{out:?}");
    }

    #[test]
    fn the_travel_slot_is_the_move_in_units_of_the_mean_move() {
        let rig = Rig::panoptic_hd();
        let mut clock = crate::algo::motion::test_fixtures::travel_clock(&rig);
        let table = CameraTravel::of_rig(&rig, &mut clock).unwrap();
        let mean = table.mean_move_s();
        let at = CandidateContext {
            rig: &rig,
            current: 4,
            visited: &[4],
            mode: Mode::Multi,
            elevation: ElevationMode::Relative,
            travel: Some((&table, mean)),
        };
        let mut out = [0.0; CANDIDATE_LEN];
        let slot = |c: usize, out: &mut [f32; CANDIDATE_LEN]| {
            encode_candidate(&at, None, c, out);
            out[CANDIDATE_LEN - 1]
        };
        let near = slot(5, &mut out);
        let far = (0..rig.len())
            .map(|c| slot(c, &mut out))
            .fold(0.0, f32::max);
        assert!((f64::from(near) - table.seconds(4, 5) / mean).abs() < 1e-6);
        assert!(far > 1.0 && far > near, "{near} {far}");
        assert!((slot(4, &mut out) - (0.01 / mean) as f32).abs() < 1e-6);
    }
}
