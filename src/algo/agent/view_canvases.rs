//! The state's view canvases, an option of the agent's state (off in the paper's): for
//! every rig camera, how it would see the people estimated so far, drawn on the
//! ego-centric canvas as the visits are. Each canvas cell holds the mean over the rig
//! cameras in its bin (0 where there is none) of one value:
//! 1. the cosine between the targets' estimated torso fronts and the direction to the
//!    camera ([`view_geometry`]);
//! 2. the fraction of the targets with another estimated person in the way;
//! 3. to 6. what the camera would add to the views of the people estimated so far in the
//!    active-view ([`Coverage::candidate`]: first views, new directions, people with
//!    fewer than two views, facing).
//!
//! Targets: in single-target mode the target's best estimate, else everyone the current
//! view detected. All from the policy's own pose estimates and the rig's calibration.

use crate::algo::coverage::Coverage;
use crate::algo::front::view_geometry;
use crate::algo::policy::ViewState;
use crate::algo::rig::{CANVAS_AZIMUTH_BINS, CANVAS_ELEVATION_BINS, Rig};
use crate::algo::skeleton::{MAX_PEOPLE, Pose};

/// Number of view canvases.
pub const VIEW_CANVASES: usize = 6;

/// Values of the view canvases.
pub const VIEW_CANVASES_LEN: usize = VIEW_CANVASES * CANVAS_AZIMUTH_BINS * CANVAS_ELEVATION_BINS;

/// The people estimated in the active-view so far, as a policy remembers them between
/// decisions. Sized once; updating allocates nothing.
#[derive(Clone, Debug)]
pub struct PeopleMemory {
    coverage: Coverage,
    /// The current decision's targets and people detected.
    targets: Vec<Pose>,
    people: Vec<Pose>,
}

impl PeopleMemory {
    /// An empty memory for a rig of `cameras` cameras.
    pub fn new(cameras: usize) -> Self {
        Self {
            coverage: Coverage::new(cameras),
            targets: Vec::with_capacity(MAX_PEOPLE),
            people: Vec::with_capacity(MAX_PEOPLE),
        }
    }

    /// Takes in the decision `s`: forgets the people at the first view of an
    /// active-view, then records the current view's estimates.
    pub fn update(&mut self, s: &ViewState) {
        if s.visited.len() <= 1 {
            self.coverage.reset();
        }
        self.targets.clear();
        self.people.clear();
        if let Some(e) = s.evidence {
            self.coverage.observe(s.current, e.people);
            let people = &e.people[..e.people.len().min(MAX_PEOPLE)];
            self.people.extend_from_slice(people);
            match e.pose {
                Some(p) => self.targets.push(*p.target()),
                None => self.targets.extend_from_slice(people),
            }
        }
    }

    /// What the canvases are drawn from; `single`: the single-target agent's (the
    /// coverage of the target alone).
    pub fn seen(&self, single: bool) -> SeenPeople<'_> {
        SeenPeople {
            targets: &self.targets,
            people: &self.people,
            coverage: &self.coverage,
            single,
        }
    }
}

/// The people a decision's view canvases are drawn from.
#[derive(Clone, Copy, Debug)]
pub struct SeenPeople<'a> {
    /// The targets (S: the target's best estimate; M: everyone detected).
    pub targets: &'a [Pose],
    /// Everyone the current view detected.
    pub people: &'a [Pose],
    /// The people estimated in the active-view so far.
    pub coverage: &'a Coverage,
    /// Whether the coverage is of the single target alone.
    pub single: bool,
}

impl SeenPeople<'_> {
    /// The values of rig camera `camera`, in canvas order.
    pub fn camera_values(&self, rig: &Rig, camera: usize) -> [f32; VIEW_CANVASES] {
        let centre = rig.cameras()[camera].centre_mm.cast::<f32>();
        let g = view_geometry(&centre, self.targets, self.people);
        let only = match (self.single, self.targets.first()) {
            (true, Some(t)) => Some(t),
            (true, None) => return [0.0; VIEW_CANVASES],
            (false, _) => None,
        };
        let c = self.coverage.candidate(rig, camera, only);
        [g[0], g[1], c[0], c[1], c[2], c[3]]
    }
}

/// Writes the view canvases of `seen` into `out` ([`VIEW_CANVASES_LEN`] values, canvas
/// after canvas, elevation rows, azimuth columns), with `column` mapping a rig canvas
/// column to the ego-centric one and `counts` the rig cameras per bin.
pub fn write(
    rig: &Rig,
    seen: &SeenPeople,
    counts: &[[u32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS],
    column: impl Fn(usize) -> usize,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), VIEW_CANVASES_LEN);
    out.fill(0.0);
    let cells = CANVAS_AZIMUTH_BINS * CANVAS_ELEVATION_BINS;
    for camera in 0..rig.len() {
        let (row, col) = rig.canvas_bin(rig.angles(camera));
        let n = counts[row][col].max(1) as f32;
        let cell = row * CANVAS_AZIMUTH_BINS + column(col);
        for (k, v) in seen.camera_values(rig, camera).into_iter().enumerate() {
            out[k * cells + cell] += v / n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::config::{AgentConfig, Mode};
    use crate::algo::agent::state::{StateEncoder, StepFacts};
    use crate::algo::skeleton::ROOT;

    #[test]
    fn canvases_follow_the_people_seen_and_are_zero_without_them() {
        let rig = Rig::panoptic_hd();
        let mut cfg = AgentConfig::paper(Mode::Multi);
        cfg.view_canvases = true;
        let enc = StateEncoder::new(cfg, &rig);
        assert_eq!(enc.len(), 92 + VIEW_CANVASES_LEN);
        let mut person = Pose::missing();
        person.joints[ROOT] = rig.sphere().centre_mm.cast::<f32>();
        let empty = Coverage::new(rig.len());
        let mut coverage = Coverage::new(rig.len());
        coverage.observe(0, &[person]);
        let people = [person];
        let seen = |coverage| SeenPeople {
            targets: &people,
            people: &people,
            coverage,
            single: false,
        };
        let visited = [0];
        let mut facts = StepFacts {
            visited: &visited,
            people_detected: 1,
            first_of_sequence: true,
            mean_detections: 1.0,
            pose: None,
            seen: Some(seen(&empty)),
        };
        let mut v = vec![f32::NAN; enc.len()];
        enc.encode(&rig, &facts, &mut v);
        // Nobody in the active-view's memory yet: the coverage canvases are 0.
        let cells = VIEW_CANVASES_LEN / VIEW_CANVASES;
        let canvas = |v: &[f32], k: usize| v[92 + k * cells..92 + (k + 1) * cells].to_vec();
        assert!((2..VIEW_CANVASES).all(|k| canvas(&v, k).iter().all(|&x| x == 0.0)));
        facts.seen = Some(seen(&coverage));
        enc.encode(&rig, &facts, &mut v);
        assert!(v.iter().all(|x| x.is_finite()));
        // Seen once: every camera that sees them would add a second view.
        let share = canvas(&v, 2);
        assert!(share.iter().any(|&x| x > 0.0), "{share:?}");
        assert!(share.iter().all(|&x| (0.0..=0.5 + 1e-6).contains(&x)));
        // Camera 0 saw them: its direction is not new (the centre column holds it,
        // possibly with other cameras of its bin).
        let novelty = canvas(&v, 3);
        let (row, _) = rig.canvas_bin(rig.angles(0));
        assert!(novelty[row * CANVAS_AZIMUTH_BINS + 4] < share[row * CANVAS_AZIMUTH_BINS + 4]);
        // Off: the same facts give the paper's state.
        let paper = StateEncoder::new(AgentConfig::paper(Mode::Multi), &rig);
        let mut w = vec![0.0; paper.len()];
        paper.encode(&rig, &facts, &mut w);
        assert_eq!(&w[..], &v[..92]);
    }
}
