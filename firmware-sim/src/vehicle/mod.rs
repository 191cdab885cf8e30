//! The simulated vehicles: a jerk-limited axis, the gimbal built of two of them, the
//! multicopter, and the pose of the camera they carry.

pub mod axis;
pub mod gimbal;
pub mod multicopter;
pub mod pose;
