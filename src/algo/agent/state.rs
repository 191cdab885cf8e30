//! The Pose-DRL state's vector part (docs/method.md, "State"): the ego-centric angle canvas
//! of visits, the rig canvas shifted the same way, the auxiliary inputs and, in
//! single-target mode, the pose features. The feature map B is passed beside it.
//!
//! Layout, in order: angle canvas (5 x 9, elevation rows, azimuth columns), rig canvas
//! (5 x 9), aux (2 paper / 4 code), pose features (single-target only: current estimate,
//! partial fusion, [`POSE_HISTORY`] previous fused estimates; 15 x 3 each, relative to the
//! pose's own root, in metres, 0 where missing), and with the option on, the view
//! canvases ([`super::view_canvases`], 6 x 5 x 9, shifted like the others).
//! Allocation-free.

use super::config::{AgentConfig, AuxInputs, PoseFrame};
use super::view_canvases::{self, SeenPeople, VIEW_CANVASES_LEN};
use crate::algo::policy::{POSE_HISTORY, PoseEvidence};
use crate::algo::rig::{CANVAS_AZIMUTH_BINS, CANVAS_ELEVATION_BINS, Rig};
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose, ROOT};

/// Cells of a canvas.
pub const CANVAS_LEN: usize = CANVAS_AZIMUTH_BINS * CANVAS_ELEVATION_BINS;

/// Values of one pose feature block.
pub const POSE_LEN: usize = JOINTS * 3;

/// Values of all pose features.
pub const POSE_FEATURES_LEN: usize = POSE_LEN * (2 + POSE_HISTORY);

/// Length of the state vector for `cfg`.
pub fn vector_len(cfg: &AgentConfig) -> usize {
    2 * CANVAS_LEN
        + cfg.aux.count()
        + if cfg.uses_pose_features() {
            POSE_FEATURES_LEN
        } else {
            0
        }
        + if cfg.view_canvases {
            VIEW_CANVASES_LEN
        } else {
            0
        }
}

/// The per-step facts the vector is built from.
#[derive(Clone, Copy, Debug)]
pub struct StepFacts<'a> {
    /// Cameras visited in this active-view, in order (current last).
    pub visited: &'a [usize],
    /// People detected in the current view.
    pub people_detected: usize,
    /// Whether this active-view is the first of the sequence.
    pub first_of_sequence: bool,
    /// Running mean of people detected per view over the sequence so far.
    pub mean_detections: f32,
    /// Single-target pose inputs.
    pub pose: Option<PoseEvidence<'a>>,
    /// The people the view canvases are drawn from (read only with them on).
    pub seen: Option<SeenPeople<'a>>,
}

/// The running mean of people detected per view over an active-sequence (the state's
/// `mean_detections`), as the agent keeps it.
#[derive(Clone, Copy, Debug, Default)]
pub struct DetectionMean {
    sum: f32,
    views: f32,
}

impl DetectionMean {
    /// Counts a view with `people` detected (starting over at the first view of a
    /// sequence) and returns the mean so far.
    pub fn update(&mut self, visited: usize, first_of_sequence: bool, people: usize) -> f32 {
        if visited == 1 && first_of_sequence {
            *self = Self::default();
        }
        self.sum += people as f32;
        self.views += 1.0;
        self.sum / self.views
    }
}

/// Builds state vectors for one rig and agent configuration.
#[derive(Clone, Debug)]
pub struct StateEncoder {
    cfg: AgentConfig,
    rig_canvas: [[f32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS],
    /// Rig cameras per canvas bin.
    counts: [[u32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS],
}

impl StateEncoder {
    /// The encoder for `rig`.
    pub fn new(cfg: AgentConfig, rig: &Rig) -> Self {
        Self {
            cfg,
            rig_canvas: rig.rig_canvas(),
            counts: rig.canvas_counts(),
        }
    }

    /// Length of the vectors it writes.
    pub fn len(&self) -> usize {
        vector_len(&self.cfg)
    }

    /// Whether the vector is empty (never: the canvases are always there).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes the state vector into `out` (length [`Self::len`]).
    pub fn encode(&self, rig: &Rig, f: &StepFacts, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.len());
        out.fill(0.0);
        let Some(&current) = f.visited.last() else {
            return;
        };
        let (_, centre_col) = rig.canvas_bin(rig.angles(current));
        // Ego-centric: the current azimuth bin moves to the centre column.
        let half = CANVAS_AZIMUTH_BINS / 2;
        let shift =
            |col: usize| (col + CANVAS_AZIMUTH_BINS + half - centre_col) % CANVAS_AZIMUTH_BINS;
        let (canvas, rest) = out.split_at_mut(CANVAS_LEN);
        for &c in f.visited {
            let (row, col) = rig.canvas_bin(rig.angles(c));
            canvas[row * CANVAS_AZIMUTH_BINS + shift(col)] += 1.0;
        }
        let (rig_canvas, rest) = rest.split_at_mut(CANVAS_LEN);
        for (row, cells) in self.rig_canvas.iter().enumerate() {
            for (col, v) in cells.iter().enumerate() {
                rig_canvas[row * CANVAS_AZIMUTH_BINS + shift(col)] = *v;
            }
        }
        let (aux, rest) = rest.split_at_mut(self.cfg.aux.count());
        let steps = f.visited.len() as f32 / self.cfg.max_views as f32;
        let people = f.people_detected as f32 / MAX_PEOPLE as f32;
        match self.cfg.aux {
            AuxInputs::Paper => {
                aux[0] = steps;
                aux[1] = people;
            }
            AuxInputs::Code => {
                aux[0] = steps;
                aux[1] = f32::from(u8::from(f.visited.len() == 1));
                aux[2] = f32::from(u8::from(f.first_of_sequence));
                aux[3] = f.mean_detections / MAX_PEOPLE as f32;
            }
        }
        let pose_len = if self.cfg.uses_pose_features() {
            POSE_FEATURES_LEN
        } else {
            0
        };
        let (rest, views) = rest.split_at_mut(pose_len);
        if self.cfg.view_canvases
            && let Some(seen) = &f.seen
        {
            view_canvases::write(rig, seen, &self.counts, shift, views);
        }
        if self.cfg.uses_pose_features()
            && let Some(p) = f.pose
        {
            let azimuth = match self.cfg.pose_frame {
                PoseFrame::Ego => rig.angles(current).azimuth,
                PoseFrame::World => 0.0,
            };
            let (sin, cos) = (azimuth as f32).sin_cos();
            let blocks = [p.current, p.partial].into_iter().chain(p.history.iter());
            for (dst, pose) in rest.chunks_exact_mut(POSE_LEN).zip(blocks) {
                write_pose(pose, (sin, cos), dst);
            }
        }
    }
}

/// A pose relative to its own root, in metres, 0 where missing (or without a root),
/// rotated about the vertical (world -y) by the azimuth whose (sin, cos) is given: the
/// horizontal direction at that azimuth, (cos, 0, sin) in world axes, becomes +x.
fn write_pose(p: &Pose, (sin, cos): (f32, f32), out: &mut [f32]) {
    if !p.has(ROOT) {
        return;
    }
    let root = p.joints[ROOT];
    for (j, dst) in out.chunks_exact_mut(3).enumerate() {
        if p.has(j) {
            let d = (p.joints[j] - root) / 1000.0;
            dst.copy_from_slice(&[d.x * cos + d.z * sin, d.y, d.z * cos - d.x * sin]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::config::Mode;
    use nalgebra::Vector3;

    fn facts(visited: &[usize]) -> StepFacts<'_> {
        StepFacts {
            visited,
            people_detected: 4,
            first_of_sequence: true,
            mean_detections: 2.0,
            pose: None,
            seen: None,
        }
    }

    #[test]
    fn the_current_camera_sits_in_the_centre_column() {
        let rig = Rig::panoptic_hd();
        let enc = StateEncoder::new(AgentConfig::paper(Mode::Multi), &rig);
        let mut v = vec![0.0; enc.len()];
        assert_eq!(enc.len(), 92);
        for cam in 0..rig.len() {
            enc.encode(&rig, &facts(&[cam]), &mut v);
            let (row, _) = rig.canvas_bin(rig.angles(cam));
            assert_eq!(v[row * CANVAS_AZIMUTH_BINS + 4], 1.0, "camera {cam}");
            assert_eq!(v[..CANVAS_LEN].iter().sum::<f32>(), 1.0);
            // The rig canvas has the current camera's bin occupied too.
            assert!(v[CANVAS_LEN + row * CANVAS_AZIMUTH_BINS + 4] > 0.0);
            assert_eq!((v[90], v[91]), (1.0 / 10.0, 0.5));
        }
    }

    #[test]
    fn revisits_count_twice_and_the_rig_canvas_is_a_rotation() {
        let rig = Rig::panoptic_hd();
        let enc = StateEncoder::new(AgentConfig::paper(Mode::Multi), &rig);
        let mut a = vec![0.0; enc.len()];
        enc.encode(&rig, &facts(&[3, 9, 3]), &mut a);
        assert_eq!(a[..CANVAS_LEN].iter().sum::<f32>(), 3.0);
        assert!(a[..CANVAS_LEN].contains(&2.0));
        let total: f32 = rig.rig_canvas().iter().flatten().sum();
        assert!((a[CANVAS_LEN..2 * CANVAS_LEN].iter().sum::<f32>() - total).abs() < 1e-5);
    }

    #[test]
    fn pose_features_are_root_relative_metres_and_zero_when_missing() {
        let rig = Rig::panoptic_hd();
        let mut cfg = AgentConfig::paper(Mode::Single);
        cfg.pose_frame = PoseFrame::World;
        let enc = StateEncoder::new(cfg.clone(), &rig);
        assert_eq!(enc.len(), 92 + POSE_FEATURES_LEN);
        let mut p = Pose::missing();
        for j in 0..JOINTS {
            p.joints[j] = Vector3::new(1000.0 + 100.0 * j as f32, -500.0, 2000.0);
        }
        p.joints[5] = Vector3::repeat(f32::NAN);
        let missing = Pose::missing();
        let history = [missing; POSE_HISTORY];
        let mut f = facts(&[0]);
        f.pose = Some(PoseEvidence {
            current: &p,
            partial: &missing,
            history: &history,
        });
        let mut v = vec![7.0; enc.len()];
        enc.encode(&rig, &f, &mut v);
        let cur = &v[92..92 + POSE_LEN];
        assert!((cur[0] - (-0.2)).abs() < 1e-6, "{cur:?}");
        assert_eq!(&cur[ROOT * 3..ROOT * 3 + 3], &[0.0, 0.0, 0.0]);
        assert_eq!(&cur[15..18], &[0.0, 0.0, 0.0]);
        assert!(v[92 + POSE_LEN..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn ego_pose_features_point_the_current_camera_along_x() {
        let rig = Rig::panoptic_hd();
        let enc = StateEncoder::new(AgentConfig::paper(Mode::Single), &rig);
        let missing = Pose::missing();
        let history = [missing; POSE_HISTORY];
        let mut v = vec![0.0; enc.len()];
        for cam in [0, 7, 19] {
            // Joint 1 sits 1 m from the root toward the camera (horizontally), 0.5 m up.
            let a = rig.angles(cam).azimuth;
            let mut p = Pose::missing();
            p.joints[ROOT] = Vector3::new(100.0, -900.0, 50.0);
            let toward = Vector3::new(a.cos() as f32, 0.0, a.sin() as f32) * 1000.0;
            p.joints[1] = p.joints[ROOT] + toward + Vector3::new(0.0, -500.0, 0.0);
            let visited = [cam];
            let mut f = facts(&visited);
            f.pose = Some(PoseEvidence {
                current: &p,
                partial: &missing,
                history: &history,
            });
            enc.encode(&rig, &f, &mut v);
            let j1 = &v[92 + 3..92 + 6];
            assert!((j1[0] - 1.0).abs() < 1e-5, "camera {cam}: {j1:?}");
            assert!((j1[1] + 0.5).abs() < 1e-5, "camera {cam}: {j1:?}");
            assert!(j1[2].abs() < 1e-5, "camera {cam}: {j1:?}");
        }
    }
}
