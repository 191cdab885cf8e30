//! The jerk-limited trajectory the loop advances each cycle toward its target, and its
//! implementation by the orbit planner.

use crate::algo::motion::StepStatus;
use crate::algo::rig::ViewAngles;
use crate::rt::control_loop::io::OrbitSetpoint;

/// The jerk-limited trajectory toward the target viewpoint.
pub trait Trajectory {
    /// Starts at rest at `at`.
    fn reset(&mut self, at: ViewAngles);
    /// Advances by `dt_s` toward `target` and returns the new setpoint with the planner's
    /// status; on [`StepStatus::Error`] the setpoint holds where the trajectory is, at rest.
    fn step(&mut self, target: ViewAngles, dt_s: f64) -> (OrbitSetpoint, StepStatus);
}

impl Trajectory for crate::algo::motion::OrbitPlanner {
    fn reset(&mut self, at: ViewAngles) {
        // A non-finite start is refused by the planner, which keeps its state.
        let _ = crate::algo::motion::OrbitPlanner::reset(self, at);
    }

    fn step(&mut self, target: ViewAngles, dt_s: f64) -> (OrbitSetpoint, StepStatus) {
        self.step_toward(target, dt_s)
    }
}
