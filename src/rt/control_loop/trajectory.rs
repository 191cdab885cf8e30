//! The jerk-limited trajectory the loop advances each cycle toward its target, and its
//! implementation by the orbit planner.

use crate::algo::rig::ViewAngles;
use crate::rt::control_loop::io::OrbitSetpoint;

/// The jerk-limited trajectory toward the target viewpoint.
pub trait Trajectory {
    /// Starts at rest at `at`.
    fn reset(&mut self, at: ViewAngles);
    /// Advances by `dt_s` toward `target` and returns the new setpoint.
    fn step(&mut self, target: ViewAngles, dt_s: f64) -> OrbitSetpoint;
}

impl Trajectory for crate::algo::motion::OrbitPlanner {
    fn reset(&mut self, at: ViewAngles) {
        // A non-finite start is refused by the planner, which keeps its state.
        let _ = crate::algo::motion::OrbitPlanner::reset(self, at);
    }

    fn step(&mut self, target: ViewAngles, dt_s: f64) -> OrbitSetpoint {
        let mut out = crate::algo::motion::OrbitOutput::at_rest(self.position());
        match self.update(&crate::algo::motion::OrbitInput { target }, dt_s, &mut out) {
            Ok(_) => OrbitSetpoint {
                angles: out.position,
                rates: out.velocity,
            },
            // A target the planner refuses: hold where the camera is.
            Err(_) => OrbitSetpoint {
                angles: self.position(),
                rates: [0.0; 2],
            },
        }
    }
}
