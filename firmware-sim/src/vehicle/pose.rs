//! The simulated vehicle's pose as the virtual camera needs it, and the hook through
//! which the simulation loop hands it over.
//!
//! CAMERA HOOK: the loop in `sim.rs` calls [`CameraSink::on_tick`] once after every
//! physics step with the step's simulated time and the pose, and wakes at the frame
//! times the camera's own clock names ([`CameraSink::next_frame_ns`]) to call
//! [`CameraSink::on_frame`]: a camera free-runs on its frame clock (e.g. 25 fps of
//! simulated time), whatever the physics step and the setpoints do. Both calls are
//! inside the loop, so their work must be bounded.

use crate::config::VehicleKind;
use nalgebra::Vector3;

/// Where the camera is and how it moves, at one instant of simulated time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehiclePose {
    /// Simulated time (the `ScaledClock` of the run), ns.
    pub t_ns: u64,
    /// Rig or drone.
    pub kind: VehicleKind,
    /// Gimbal pitch, rad, positive up, relative to the horizon. For the orbital rig:
    /// the elevation.
    pub gimbal_pitch_rad: f64,
    /// Gimbal yaw, rad, positive to the right, relative to the vehicle's heading. For
    /// the orbital rig: the azimuth.
    pub gimbal_yaw_rad: f64,
    /// Gimbal pitch rate, rad/s.
    pub gimbal_pitch_rate_rad_s: f64,
    /// Gimbal yaw rate, rad/s.
    pub gimbal_yaw_rate_rad_s: f64,
    /// Vehicle position, m, local NED (the rig: zero).
    pub position_ned_m: Vector3<f64>,
    /// Vehicle velocity, m/s, local NED (the rig: zero).
    pub velocity_ned_m_s: Vector3<f64>,
    /// Vehicle heading, rad from North (the rig: zero).
    pub yaw_rad: f64,
    /// Vehicle heading rate, rad/s.
    pub yaw_rate_rad_s: f64,
}

/// Receives the pose after every physics step and captures frames on its own clock.
/// The defaults do nothing (no frames).
pub trait CameraSink {
    /// Called once per physics step, after the step, at simulated time `now_ns`.
    /// Must do a bounded amount of work.
    fn on_tick(&mut self, now_ns: u64, pose: &VehiclePose) {
        let _ = (now_ns, pose);
    }

    /// When the next frame is due, simulated ns (None: no frames).
    fn next_frame_ns(&self) -> Option<u64> {
        None
    }

    /// Captures the frame due at `at_ns` (the last [`Self::next_frame_ns`]) from the
    /// pose of the last physics step at or before it; called once per due frame, at or
    /// after `at_ns`. Must do a bounded amount of work.
    fn on_frame(&mut self, at_ns: u64) {
        let _ = at_ns;
    }
}

/// No camera: the vehicle alone.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoCamera;

impl CameraSink for NoCamera {}
