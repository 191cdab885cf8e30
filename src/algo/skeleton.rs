//! The 15-joint body format of Pose-DRL (coco19 joints 0..14 of CMU Panoptic) and the
//! root-aligned MPJPE error metric.
//!
//! Poses are in millimetres in the world frame of the rig (Panoptic: y points down).
//! A missing joint is NaN in all three coordinates, never zero.

use nalgebra::Vector3;

pub use crate::msg::{JOINTS, MAX_PEOPLE};

/// Index of the BodyCenter (pelvis) joint, the root used for alignment.
pub const ROOT: usize = 2;

/// Joint names in order (coco19 joints 0..14).
pub const JOINT_NAMES: [&str; JOINTS] = [
    "Neck",
    "Nose",
    "BodyCenter",
    "lShoulder",
    "lElbow",
    "lWrist",
    "lHip",
    "lKnee",
    "lAnkle",
    "rShoulder",
    "rElbow",
    "rWrist",
    "rHip",
    "rKnee",
    "rAnkle",
];

/// For each joint, its mirror image (left <-> right); centre joints map to themselves.
pub const MIRROR: [usize; JOINTS] = [0, 1, 2, 9, 10, 11, 12, 13, 14, 3, 4, 5, 6, 7, 8];

/// Bones as (parent, child) joint pairs of the kinematic tree rooted at BodyCenter.
pub const BONES: [(usize, usize); 14] = [
    (2, 0),
    (0, 1),
    (0, 3),
    (3, 4),
    (4, 5),
    (2, 6),
    (6, 7),
    (7, 8),
    (0, 9),
    (9, 10),
    (10, 11),
    (2, 12),
    (12, 13),
    (13, 14),
];

/// A 15-joint 3D pose in millimetres; a missing joint is NaN.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Joint positions, indexed as [`JOINT_NAMES`].
    pub joints: [Vector3<f32>; JOINTS],
}

impl Default for Pose {
    fn default() -> Self {
        Self::missing()
    }
}

impl Pose {
    /// A pose with every joint missing.
    pub fn missing() -> Self {
        Self {
            joints: [Vector3::repeat(f32::NAN); JOINTS],
        }
    }

    /// Whether joint `j` is present (all coordinates finite).
    pub fn has(&self, j: usize) -> bool {
        self.joints[j].iter().all(|v| v.is_finite())
    }

    /// Number of present joints.
    pub fn present(&self) -> usize {
        (0..JOINTS).filter(|&j| self.has(j)).count()
    }

    /// Replaces missing joints by the mean of the present ones (docs/method.md fill rule).
    /// Returns false and leaves the pose unchanged when no joint is present.
    pub fn fill_missing(&mut self) -> bool {
        let mut sum = Vector3::zeros();
        let mut n = 0u32;
        for j in 0..JOINTS {
            if self.has(j) {
                sum += self.joints[j];
                n += 1;
            }
        }
        if n == 0 {
            return false;
        }
        let mean = sum / n as f32;
        for j in 0..JOINTS {
            if !self.has(j) {
                self.joints[j] = mean;
            }
        }
        true
    }

    /// The placeholder for a person never detected: every joint at the ground truth's hip
    /// centre (BodyCenter), so the miss is penalised by the metric.
    pub fn placeholder_at(root: Vector3<f32>) -> Self {
        Self {
            joints: [root; JOINTS],
        }
    }

    /// Root-aligned mean per-joint position error in mm (docs/method.md): the estimate is
    /// translated so its BodyCenter coincides with the ground truth's, then the Euclidean
    /// distances are averaged over the joints present in the ground truth. A missing
    /// estimate joint is filled first; an estimate without a root counts as the
    /// placeholder at the ground-truth root. Returns None if the ground truth has no root
    /// or no joint.
    pub fn mpjpe_root_aligned(&self, truth: &Pose) -> Option<f64> {
        if !truth.has(ROOT) {
            return None;
        }
        let mut est = *self;
        if !est.fill_missing() {
            est = Pose::placeholder_at(truth.joints[ROOT]);
        }
        let shift = truth.joints[ROOT].cast::<f64>() - est.joints[ROOT].cast::<f64>();
        let mut sum = 0.0;
        let mut n = 0u32;
        for j in 0..JOINTS {
            if truth.has(j) {
                sum += (est.joints[j].cast::<f64>() + shift - truth.joints[j].cast::<f64>()).norm();
                n += 1;
            }
        }
        (n > 0).then(|| sum / n as f64)
    }

    /// Length of every bone in [`BONES`] order (NaN where a joint is missing).
    pub fn bone_lengths(&self) -> [f32; BONES.len()] {
        let mut out = [f32::NAN; BONES.len()];
        for (o, &(a, b)) in out.iter_mut().zip(BONES.iter()) {
            *o = (self.joints[a] - self.joints[b]).norm();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line_pose() -> Pose {
        let mut p = Pose::missing();
        for (j, joint) in p.joints.iter_mut().enumerate() {
            *joint = Vector3::new(j as f32 * 10.0, 0.0, 0.0);
        }
        p
    }

    #[test]
    fn mpjpe_ignores_a_global_translation() {
        let truth = line_pose();
        let mut est = truth;
        for j in est.joints.iter_mut() {
            *j += Vector3::new(500.0, -30.0, 7.0);
        }
        assert!(est.mpjpe_root_aligned(&truth).unwrap() < 1e-4);
    }

    #[test]
    fn mpjpe_averages_joint_distances_after_root_alignment() {
        let truth = line_pose();
        let mut est = truth;
        est.joints[5].y += 150.0;
        let e = est.mpjpe_root_aligned(&truth).unwrap();
        assert!((e - 10.0).abs() < 1e-4, "{e}");
    }

    #[test]
    fn missing_estimate_becomes_placeholder_at_truth_root() {
        let truth = line_pose();
        let e = Pose::missing().mpjpe_root_aligned(&truth).unwrap();
        let expect = Pose::placeholder_at(truth.joints[ROOT])
            .mpjpe_root_aligned(&truth)
            .unwrap();
        assert!((e - expect).abs() < 1e-9 && e > 0.0);
    }

    #[test]
    fn fill_missing_uses_mean_of_present_joints() {
        let mut p = Pose::missing();
        p.joints[0] = Vector3::new(0.0, 0.0, 0.0);
        p.joints[1] = Vector3::new(2.0, 4.0, 6.0);
        assert!(p.fill_missing());
        assert_eq!(p.joints[14], Vector3::new(1.0, 2.0, 3.0));
        assert!(!Pose::missing().fill_missing());
    }

    #[test]
    fn mirror_is_an_involution_that_swaps_sides() {
        for j in 0..JOINTS {
            assert_eq!(MIRROR[MIRROR[j]], j);
            let name = JOINT_NAMES[j];
            let m = JOINT_NAMES[MIRROR[j]];
            if let Some(rest) = name.strip_prefix('l') {
                assert_eq!(m, format!("r{rest}"));
            }
        }
    }
}
