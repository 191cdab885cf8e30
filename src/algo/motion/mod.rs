//! Jerk-limited motion between viewpoints: the trajectory stage of the control loop.
//!
//! - [`OrbitPlanner`] plans time-optimal trajectories in angle space (axis 0 = azimuth,
//!   axis 1 = elevation) under per-axis velocity, acceleration and jerk limits with
//!   `rsruckig` (2 DoF, stack storage, no heap allocation per update). It follows the
//!   Ruckig update triad: an [`OrbitInput`] (the target), an [`OrbitOutput`] (the new
//!   state) and [`OrbitPlanner::update`] once per cycle with the elapsed time injected;
//!   [`OrbitPlanner::step_toward`] is that cycle as the control loop runs it, returning
//!   the command and a [`StepStatus`] (holding where it is when the planner refuses).
//! - [`gimbal_angles`] / [`angles_from_gimbal`] map angles to the yaw and pitch of an
//!   orbital pan-tilt rig.
//! - [`Orbit`] maps angles and angle rates to a drone setpoint in local NED (metres) that
//!   keeps the orbit radius, faces the subject and keeps it centred with the gimbal;
//!   [`NedFrame`] relates NED to the Panoptic world frame (millimetres, y down).
//! - [`Geofence`] and [`check_speed`] are the last checks before a setpoint is sent.
//! - [`Settle`] is when the camera counts as settled at its target; [`TravelClock`] and
//!   [`CameraTravel`] give the loop's travel time between viewpoints.
//!
//! Angles follow the rig convention: with d = point - centre in world axes (y down),
//! azimuth = atan2(d.z, d.x) in (-pi, pi] and elevation = atan2(-d.y, hypot(d.x, d.z)),
//! positive above the centre.
//!
//! ```
//! use active_pose::algo::motion::{Angles, AxisLimits, OrbitInput, OrbitLimits, OrbitOutput, OrbitPlanner};
//!
//! let axis = AxisLimits { max_velocity: 1.0, max_acceleration: 2.0, max_jerk: 10.0 };
//! let limits = OrbitLimits {
//!     azimuth: axis,
//!     elevation: axis,
//!     elevation_min: -0.2,
//!     elevation_max: 1.0,
//! };
//! let start = Angles { azimuth: 3.0, elevation: 0.3 };
//! let mut planner = OrbitPlanner::new(limits, start)?;
//! let input = OrbitInput { target: Angles { azimuth: -3.0, elevation: 0.5 } };
//! let mut output = OrbitOutput::at_rest(start);
//! while !planner.update(&input, 0.01, &mut output)?.finished {}
//! assert!((output.position.azimuth + 3.0).abs() < 1e-6);
//! # Ok::<(), active_pose::algo::motion::MotionError>(())
//! ```

pub mod angles;
pub mod drone_orbit;
pub mod geofence;
pub mod gimbal;
pub mod limits;
pub mod motion_error;
pub mod ned_frame;
pub mod orbit_planner;
pub mod planner_io;
pub mod settle;
#[cfg(test)]
pub(crate) mod test_fixtures;
pub mod travel;

pub use angles::Angles;
pub use drone_orbit::{DroneSetpoint, Orbit, OrbitError};
pub use geofence::{Geofence, GeofenceError, GeofenceViolation, check_speed};
pub use gimbal::{angles_from_gimbal, gimbal_angles};
pub use limits::{AxisLimits, LimitsError, OrbitLimits};
pub use motion_error::{MotionError, PlannerFailure};
pub use ned_frame::NedFrame;
pub use orbit_planner::{MAX_DT_S, OrbitPlanner};
pub use planner_io::{MotionState, MotionStatus, OrbitInput, OrbitOutput, StepStatus};
pub use settle::Settle;
pub use travel::{CameraTravel, TravelClock};
