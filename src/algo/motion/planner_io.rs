//! The input, output and status of one orbit planner update, and the status of one
//! trajectory step of the control cycle.

use crate::algo::motion::angles::Angles;
use crate::algo::motion::motion_error::MotionError;
use serde::Serialize;

/// What happened in one
/// [`OrbitPlanner::update`](crate::algo::motion::OrbitPlanner::update), beside
/// the new state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct MotionStatus {
    /// The trajectory has ended: the state is at rest at the (clamped) target.
    pub finished: bool,
    /// The target elevation was outside [elevation_min, elevation_max] and was clamped.
    pub elevation_clamped: bool,
    /// `dt_s` was not finite or outside [0, [`MAX_DT_S`](crate::algo::motion::MAX_DT_S)]
    /// and was clamped (NaN -> 0).
    pub dt_clamped: bool,
    /// The current trajectory was planned without the elevation range as a position
    /// limit, because no trajectory from the current state stays inside it (this needs a
    /// limit change mid-flight). The target is still clamped into the range.
    pub elevation_bounds_relaxed: bool,
}

/// The input of one
/// [`OrbitPlanner::update`](crate::algo::motion::OrbitPlanner::update).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OrbitInput {
    /// Where to go (rad). Any finite azimuth (taken the short way round); the elevation is
    /// clamped into the limits' range.
    pub target: Angles,
}

/// Where a trajectory is in one cycle: angles, their rates and their accelerations.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MotionState {
    /// Viewpoint angles, rad.
    pub angles: Angles,
    /// Angle rates (rad/s): `[azimuth, elevation]`.
    pub rates: [f64; 2],
    /// Angle accelerations (rad/s²): `[azimuth, elevation]`.
    pub accelerations: [f64; 2],
}

impl MotionState {
    /// At rest at `angles`.
    pub fn at_rest(angles: Angles) -> Self {
        Self {
            angles,
            rates: [0.0; 2],
            accelerations: [0.0; 2],
        }
    }
}

/// The output of one
/// [`OrbitPlanner::update`](crate::algo::motion::OrbitPlanner::update): the state
/// to command this cycle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OrbitOutput {
    /// Position (rad), azimuth wrapped to (-pi, pi]; elevation inside the range the
    /// trajectory was planned in (rsruckig's ~1e-8 rad excursions clamped away).
    pub position: Angles,
    /// Angle rates (rad/s): `[azimuth, elevation]`.
    pub velocity: [f64; 2],
    /// Angle accelerations (rad/s²): `[azimuth, elevation]`.
    pub acceleration: [f64; 2],
    /// The target actually planned for (rad): azimuth wrapped, elevation clamped.
    pub target: Angles,
    /// A new trajectory was calculated in this update.
    pub new_calculation: bool,
    /// Duration of rsruckig's update call (µs) as rsruckig measures it itself;
    /// informational only, never used for control.
    pub calculation_us: f64,
    /// Total duration of the current trajectory (s), from its last (re-)plan.
    pub duration_s: f64,
    /// Time left until the current trajectory ends (s), >= 0.
    pub time_left_s: f64,
    /// The trajectory has ended: at rest at the target.
    pub finished: bool,
}

impl OrbitOutput {
    /// An output describing rest at `position` (e.g. before the first update).
    pub fn at_rest(position: Angles) -> Self {
        Self {
            position,
            velocity: [0.0; 2],
            acceleration: [0.0; 2],
            target: position,
            new_calculation: false,
            calculation_us: 0.0,
            duration_s: 0.0,
            time_left_s: 0.0,
            finished: true,
        }
    }
}

/// How one trajectory step went: the planner's status, for the caller to see.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepStatus {
    /// On the way to the target.
    Working,
    /// At rest at the (clamped) target.
    Finished,
    /// The planner refused the step (a non-finite target, or no trajectory found): its
    /// state is unchanged and the step's setpoint holds where it is, at rest.
    Error(MotionError),
}

impl StepStatus {
    /// The status of an
    /// [`OrbitPlanner::update`](crate::algo::motion::OrbitPlanner::update) result.
    pub fn of(result: &Result<MotionStatus, MotionError>) -> Self {
        match result {
            Ok(s) if s.finished => Self::Finished,
            Ok(_) => Self::Working,
            Err(e) => Self::Error(*e),
        }
    }

    /// Whether the planner refused the step (the setpoint holds).
    pub fn is_error(&self) -> bool {
        matches!(self, Self::Error(_))
    }
}
