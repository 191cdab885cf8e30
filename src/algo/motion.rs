//! Jerk-limited motion between viewpoints: the trajectory stage of the control loop.
//!
//! - [`OrbitPlanner`] plans time-optimal trajectories in angle space (axis 0 = azimuth,
//!   axis 1 = elevation) under per-axis velocity, acceleration and jerk limits with
//!   `rsruckig` (2 DoF, stack storage, no heap allocation per update). It follows the
//!   Ruckig update triad: an [`OrbitInput`] (the target), an [`OrbitOutput`] (the new
//!   state) and [`OrbitPlanner::update`] once per cycle with the elapsed time injected.
//! - [`gimbal_angles`] / [`angles_from_gimbal`] map angles to the yaw and pitch of an
//!   orbital pan-tilt rig.
//! - [`Orbit`] maps angles and angle rates to a drone setpoint in local NED (metres) that
//!   keeps the orbit radius, faces the subject and keeps it centred with the gimbal;
//!   [`NedFrame`] relates NED to the Panoptic world frame (millimetres, y down).
//! - [`Geofence`] and [`check_speed`] are the last checks before a setpoint is sent.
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

use nalgebra::Vector3;
use rsruckig::prelude::{
    DataArrayOrVec, InputParameter, OutputParameter, Ruckig, RuckigError, RuckigErrorHandler,
    RuckigResult,
};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Viewing angles (rad) around the subject centre: the rig's angle type.
pub use crate::algo::rig::ViewAngles as Angles;

/// Largest time step (s) one [`OrbitPlanner::update`] advances by; larger steps are
/// clamped to it (as PX4 clamps `dt`), so a stalled loop cannot make the setpoint jump.
pub const MAX_DT_S: f64 = 0.1;

/// Millimetres per metre (world frame mm, NED m).
const MM_PER_M: f64 = 1000.0;

/// `x` wrapped to (-pi, pi]; exact (unchanged) when it is already there.
fn wrap_angle(x: f64) -> f64 {
    if x > -PI && x <= PI {
        return x;
    }
    let w = PI - (PI - x).rem_euclid(TAU);
    if w <= -PI { PI } else { w }
}

/// Why a set of kinematic limits is invalid.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum LimitsError {
    /// A velocity, acceleration or jerk limit is not a finite number > 0.
    #[error("{field} = {value} must be a finite number > 0")]
    NotPositive {
        /// The field, e.g. `azimuth.max_jerk`.
        field: &'static str,
        /// The value found.
        value: f64,
    },
    /// The elevation range is empty, not finite or outside [-pi/2, pi/2].
    #[error(
        "elevation_min = {elevation_min} rad must be < elevation_max = {elevation_max} rad, \
         both finite within [-pi/2, pi/2]"
    )]
    ElevationRange {
        /// The lower bound found (rad).
        elevation_min: f64,
        /// The upper bound found (rad).
        elevation_max: f64,
    },
}

/// Kinematic limits of one axis, in the axis unit: rad/s, rad/s², rad/s³ for the angle
/// axes (m/s, m/s², m/s³ for a translational axis).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisLimits {
    /// Largest speed (unit/s), > 0.
    pub max_velocity: f64,
    /// Largest acceleration magnitude (unit/s²), > 0.
    pub max_acceleration: f64,
    /// Largest jerk magnitude (unit/s³), > 0.
    pub max_jerk: f64,
}

impl AxisLimits {
    /// Checks that every limit is finite and > 0; the error names the field and value.
    pub fn validate(&self) -> Result<(), LimitsError> {
        self.validate_fields(["max_velocity", "max_acceleration", "max_jerk"])
    }

    /// [`AxisLimits::validate`] reporting the given field names.
    fn validate_fields(&self, names: [&'static str; 3]) -> Result<(), LimitsError> {
        let values = [self.max_velocity, self.max_acceleration, self.max_jerk];
        for (field, value) in names.into_iter().zip(values) {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitsError::NotPositive { field, value });
            }
        }
        Ok(())
    }
}

/// Limits of the orbit planner: per-axis kinematics and the elevation range (rad).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitLimits {
    /// Azimuth axis (axis 0) limits: rad/s, rad/s², rad/s³.
    pub azimuth: AxisLimits,
    /// Elevation axis (axis 1) limits: rad/s, rad/s², rad/s³.
    pub elevation: AxisLimits,
    /// Lowest elevation a target may have (rad), >= -pi/2.
    pub elevation_min: f64,
    /// Highest elevation a target may have (rad), <= pi/2, > `elevation_min`.
    pub elevation_max: f64,
}

impl OrbitLimits {
    /// Checks both axes ([`AxisLimits::validate`], fields named `azimuth.*` and
    /// `elevation.*`) and that -pi/2 <= elevation_min < elevation_max <= pi/2.
    pub fn validate(&self) -> Result<(), LimitsError> {
        self.azimuth.validate_fields([
            "azimuth.max_velocity",
            "azimuth.max_acceleration",
            "azimuth.max_jerk",
        ])?;
        self.elevation.validate_fields([
            "elevation.max_velocity",
            "elevation.max_acceleration",
            "elevation.max_jerk",
        ])?;
        let (lo, hi) = (self.elevation_min, self.elevation_max);
        if !(lo >= -FRAC_PI_2 && hi <= FRAC_PI_2 && lo < hi) {
            return Err(LimitsError::ElevationRange {
                elevation_min: lo,
                elevation_max: hi,
            });
        }
        Ok(())
    }
}

/// Why the planner failed to compute a trajectory (the rsruckig result code).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlannerFailure {
    /// rsruckig rejected the input (-100).
    InvalidInput,
    /// The trajectory would exceed rsruckig's supported duration (-101).
    TrajectoryDuration,
    /// No trajectory within the position limits was found (-102).
    PositionLimits,
    /// A zero limit conflicts with the motion (-104).
    ZeroLimits,
    /// The per-axis minimum-time step failed (-110).
    ExecutionTime,
    /// Synchronising the axes failed (-111).
    Synchronization,
    /// Any other failure (-1).
    Unclassified,
}

impl From<RuckigResult> for PlannerFailure {
    fn from(r: RuckigResult) -> Self {
        match r {
            RuckigResult::ErrorInvalidInput => Self::InvalidInput,
            RuckigResult::ErrorTrajectoryDuration => Self::TrajectoryDuration,
            RuckigResult::ErrorPositionalLimits => Self::PositionLimits,
            RuckigResult::ErrorZeroLimits => Self::ZeroLimits,
            RuckigResult::ErrorExecutionTimeCalculation => Self::ExecutionTime,
            RuckigResult::ErrorSynchronizationCalculation => Self::Synchronization,
            RuckigResult::Working | RuckigResult::Finished | RuckigResult::Error => {
                Self::Unclassified
            }
        }
    }
}

/// Why a planner operation failed. The planner state is unchanged after any error.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum MotionError {
    /// A target angle is NaN or infinite.
    #[error("target (azimuth {azimuth}, elevation {elevation}) rad is not finite")]
    NonFiniteTarget {
        /// The azimuth given (rad).
        azimuth: f64,
        /// The elevation given (rad).
        elevation: f64,
    },
    /// A start or reset position is NaN or infinite.
    #[error("position (azimuth {azimuth}, elevation {elevation}) rad is not finite")]
    NonFinitePosition {
        /// The azimuth given (rad).
        azimuth: f64,
        /// The elevation given (rad).
        elevation: f64,
    },
    /// The limits are invalid.
    #[error("invalid motion limits: {0}")]
    Limits(#[from] LimitsError),
    /// rsruckig found no trajectory.
    #[error("trajectory planning failed: {0:?}")]
    Planner(PlannerFailure),
}

/// What happened in one [`OrbitPlanner::update`], beside the new state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct MotionStatus {
    /// The trajectory has ended: the state is at rest at the (clamped) target.
    pub finished: bool,
    /// The target elevation was outside [elevation_min, elevation_max] and was clamped.
    pub elevation_clamped: bool,
    /// `dt_s` was not finite or outside [0, [`MAX_DT_S`]] and was clamped (NaN -> 0).
    pub dt_clamped: bool,
    /// The current trajectory was planned without the elevation range as a position
    /// limit, because no trajectory from the current state stays inside it (this needs a
    /// limit change mid-flight). The target is still clamped into the range.
    pub elevation_bounds_relaxed: bool,
}

/// The input of one [`OrbitPlanner::update`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OrbitInput {
    /// Where to go (rad). Any finite azimuth (taken the short way round); the elevation is
    /// clamped into the limits' range.
    pub target: Angles,
}

/// The output of one [`OrbitPlanner::update`]: the state to command this cycle.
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

/// rsruckig error policy: invalid input stops the calculation (as an `Err`, carrying no
/// message, so nothing more is allocated), calculation failures come back as result
/// codes. Every rsruckig calculator error site returns its code right after the call.
#[derive(Clone, Copy, Debug, Default)]
struct CodesOnly;

impl RuckigErrorHandler for CodesOnly {
    fn handle_validation_error(_message: &str) -> Result<(), RuckigError> {
        Err(RuckigError::ValidationError(String::new()))
    }

    fn handle_calculator_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
}

/// The part of the planner's rsruckig input a re-plan changes, to undo a failed one.
#[derive(Clone, Copy, Debug)]
struct PlanSnapshot {
    current_azimuth: f64,
    target: [f64; 2],
    bounds: Option<[f64; 2]>,
    planned: Option<(Angles, Angles)>,
    relaxed: bool,
}

/// Time-optimal, jerk-limited trajectories in angle space (axis 0 = azimuth, axis 1 =
/// elevation), both axes time-synchronised so they arrive together.
///
/// - Azimuth wraps: a target is unwrapped to its equivalent nearest to the current
///   position, so the planner takes the short way round; the internal state stays
///   continuous and the output is wrapped to (-pi, pi].
/// - Elevation targets are clamped into [elevation_min, elevation_max], and the range is
///   a position limit of the trajectory (widened to include the current elevation if it
///   is outside, e.g. after [`OrbitPlanner::reset`]), so re-targeting mid-flight does not
///   overshoot it.
/// - A new target re-plans from the current position, velocity and acceleration; an
///   unchanged target only advances along the trajectory.
/// - All storage is allocated in [`OrbitPlanner::new`]; `update` does not allocate
///   (rsruckig formats an error message on its failure paths only).
#[derive(Clone, Debug)]
pub struct OrbitPlanner {
    otg: Ruckig<2, CodesOnly>,
    input: InputParameter<2>,
    output: OutputParameter<2>,
    limits: OrbitLimits,
    /// The last target requested (azimuth wrapped, elevation as given) and the target
    /// planned for it (elevation clamped); None forces a re-plan.
    planned: Option<(Angles, Angles)>,
    relaxed: bool,
}

impl OrbitPlanner {
    /// A planner at rest at `start` (azimuth wrapped to (-pi, pi]).
    ///
    /// Errors: invalid limits, or a non-finite start.
    pub fn new(limits: OrbitLimits, start: Angles) -> Result<Self, MotionError> {
        let mut planner = Self {
            otg: Ruckig::new(None, MAX_DT_S),
            input: InputParameter::new(None),
            output: OutputParameter::new(None),
            limits,
            planned: None,
            relaxed: false,
        };
        planner.set_limits(limits)?;
        planner.reset(start)?;
        Ok(planner)
    }

    /// The limits in force.
    pub fn limits(&self) -> &OrbitLimits {
        &self.limits
    }

    /// Replaces the limits; the next update re-plans from the current state. If the
    /// current velocity or acceleration exceed the new limits, rsruckig brakes into them
    /// first (the limits are exceeded only during that brake).
    ///
    /// Errors: invalid limits (the old ones stay in force).
    pub fn set_limits(&mut self, limits: OrbitLimits) -> Result<(), MotionError> {
        limits.validate()?;
        let (az, el) = (limits.azimuth, limits.elevation);
        self.input.max_velocity = DataArrayOrVec::Stack([az.max_velocity, el.max_velocity]);
        self.input.max_acceleration =
            DataArrayOrVec::Stack([az.max_acceleration, el.max_acceleration]);
        self.input.max_jerk = DataArrayOrVec::Stack([az.max_jerk, el.max_jerk]);
        self.limits = limits;
        self.planned = None;
        Ok(())
    }

    /// Puts the state at rest at `position` (azimuth wrapped to (-pi, pi]; an elevation
    /// outside the range is kept, and the next trajectory leads back into it). The next
    /// update re-plans.
    ///
    /// Errors: a non-finite position (the state is unchanged).
    pub fn reset(&mut self, position: Angles) -> Result<(), MotionError> {
        if !(position.azimuth.is_finite() && position.elevation.is_finite()) {
            return Err(MotionError::NonFinitePosition {
                azimuth: position.azimuth,
                elevation: position.elevation,
            });
        }
        let p = [wrap_angle(position.azimuth), position.elevation];
        self.input.current_position = DataArrayOrVec::Stack(p);
        self.input.current_velocity = DataArrayOrVec::Stack([0.0; 2]);
        self.input.current_acceleration = DataArrayOrVec::Stack([0.0; 2]);
        self.input.target_position = DataArrayOrVec::Stack(p);
        self.planned = None;
        self.relaxed = false;
        self.otg.reset();
        Ok(())
    }

    /// The current position (rad), azimuth wrapped to (-pi, pi].
    pub fn position(&self) -> Angles {
        Angles {
            azimuth: wrap_angle(self.input.current_position[0]),
            elevation: self.input.current_position[1],
        }
    }

    /// The current angle rates (rad/s), `[azimuth, elevation]`.
    pub fn velocity(&self) -> [f64; 2] {
        [
            self.input.current_velocity[0],
            self.input.current_velocity[1],
        ]
    }

    /// The current angle accelerations (rad/s²), `[azimuth, elevation]`.
    pub fn acceleration(&self) -> [f64; 2] {
        [
            self.input.current_acceleration[0],
            self.input.current_acceleration[1],
        ]
    }

    /// Advances the state by `dt_s` seconds toward `input.target` and writes the new
    /// state to `output`.
    ///
    /// `dt_s` is the time since the previous update, injected by the caller's clock; it
    /// is clamped to [0, [`MAX_DT_S`]] (NaN counts as 0), as reported in the status. A
    /// target different from the previous one re-plans from the current state.
    ///
    /// Errors: a non-finite target, or no trajectory found. After an error the state and
    /// `output` are unchanged, and the next update plans again from the current state.
    pub fn update(
        &mut self,
        input: &OrbitInput,
        dt_s: f64,
        output: &mut OrbitOutput,
    ) -> Result<MotionStatus, MotionError> {
        let requested = input.target;
        if !(requested.azimuth.is_finite() && requested.elevation.is_finite()) {
            return Err(MotionError::NonFiniteTarget {
                azimuth: requested.azimuth,
                elevation: requested.elevation,
            });
        }
        let dt = if dt_s.is_nan() {
            0.0
        } else {
            dt_s.clamp(0.0, MAX_DT_S)
        };
        let dt_clamped = dt != dt_s;
        let requested = Angles {
            azimuth: wrap_angle(requested.azimuth),
            elevation: requested.elevation,
        };
        let target = Angles {
            azimuth: requested.azimuth,
            elevation: requested
                .elevation
                .clamp(self.limits.elevation_min, self.limits.elevation_max),
        };
        let elevation_clamped = target.elevation != requested.elevation;

        let result = if self.planned.map(|(r, _)| r) == Some(requested) {
            self.step(dt)
        } else {
            let snapshot = self.snapshot();
            self.prepare_plan(target);
            self.planned = Some((requested, target));
            let mut result = self.step(dt);
            if result == Err(PlannerFailure::PositionLimits) && !self.relaxed {
                self.input.min_position = None;
                self.input.max_position = None;
                self.relaxed = true;
                result = self.step(dt);
            }
            if result.is_err() {
                self.restore(&snapshot);
            }
            result
        };
        let finished = match result {
            Ok(finished) => finished,
            Err(failure) => {
                self.otg.reset();
                return Err(MotionError::Planner(failure));
            }
        };

        let o = &self.output;
        // rsruckig meets position limits to its precision (~1e-8); report them exactly.
        let elevation = match (&self.input.min_position, &self.input.max_position) {
            (Some(lo), Some(hi)) => o.new_position[1].clamp(lo[1], hi[1]),
            _ => o.new_position[1],
        };
        output.position = Angles {
            azimuth: wrap_angle(o.new_position[0]),
            elevation,
        };
        output.velocity = [o.new_velocity[0], o.new_velocity[1]];
        output.acceleration = [o.new_acceleration[0], o.new_acceleration[1]];
        output.target = self.planned.map_or(target, |(_, t)| t);
        output.new_calculation = o.new_calculation;
        output.calculation_us = o.calculation_duration;
        output.duration_s = o.trajectory.get_duration();
        output.time_left_s = (output.duration_s - o.time).max(0.0);
        output.finished = finished;
        Ok(MotionStatus {
            finished,
            elevation_clamped,
            dt_clamped,
            elevation_bounds_relaxed: self.relaxed,
        })
    }

    /// Sets up a re-plan toward `target`: re-bases the current azimuth to (-pi, pi] (a
    /// multiple of 2 pi, invisible outside), unwraps the target azimuth to the nearest
    /// equivalent, and sets the elevation range, widened to the current elevation, as a
    /// position limit.
    fn prepare_plan(&mut self, target: Angles) {
        let azimuth = wrap_angle(self.input.current_position[0]);
        let elevation = self.input.current_position[1];
        self.input.current_position[0] = azimuth;
        self.input.target_position = DataArrayOrVec::Stack([
            azimuth + wrap_angle(target.azimuth - azimuth),
            target.elevation,
        ]);
        let lo = self.limits.elevation_min.min(elevation);
        let hi = self.limits.elevation_max.max(elevation);
        self.input.min_position = Some(DataArrayOrVec::Stack([f64::NEG_INFINITY, lo]));
        self.input.max_position = Some(DataArrayOrVec::Stack([f64::INFINITY, hi]));
        self.relaxed = false;
    }

    /// One rsruckig update by `dt` seconds; on success the new state becomes the current
    /// one and the result tells whether the trajectory has ended.
    fn step(&mut self, dt: f64) -> Result<bool, PlannerFailure> {
        self.otg.delta_time = dt;
        let finished = match self.otg.update(&self.input, &mut self.output) {
            Ok(RuckigResult::Working) => false,
            Ok(RuckigResult::Finished) => true,
            Ok(code) => return Err(code.into()),
            Err(_) => return Err(PlannerFailure::InvalidInput),
        };
        let o = &self.output;
        let state = [o.new_position[0], o.new_position[1]]
            .into_iter()
            .chain(o.new_velocity.iter().copied())
            .chain(o.new_acceleration.iter().copied());
        if !state.into_iter().all(f64::is_finite) {
            return Err(PlannerFailure::Unclassified);
        }
        self.output.pass_to_input(&mut self.input);
        Ok(finished)
    }

    /// What a re-plan changes.
    fn snapshot(&self) -> PlanSnapshot {
        let bounds = match (&self.input.min_position, &self.input.max_position) {
            (Some(lo), Some(hi)) => Some([lo[1], hi[1]]),
            _ => None,
        };
        PlanSnapshot {
            current_azimuth: self.input.current_position[0],
            target: [self.input.target_position[0], self.input.target_position[1]],
            bounds,
            planned: self.planned,
            relaxed: self.relaxed,
        }
    }

    /// Undoes a failed re-plan.
    fn restore(&mut self, s: &PlanSnapshot) {
        self.input.current_position[0] = s.current_azimuth;
        self.input.target_position = DataArrayOrVec::Stack(s.target);
        match s.bounds {
            Some([lo, hi]) => {
                self.input.min_position = Some(DataArrayOrVec::Stack([f64::NEG_INFINITY, lo]));
                self.input.max_position = Some(DataArrayOrVec::Stack([f64::INFINITY, hi]));
            }
            None => {
                self.input.min_position = None;
                self.input.max_position = None;
            }
        }
        self.planned = s.planned;
        self.relaxed = s.relaxed;
    }
}

/// Yaw and pitch (rad) of an orbital pan-tilt rig at angles `a`: the yaw axis turns the
/// camera around the subject in azimuth and the pitch axis lifts it in elevation, so
/// yaw = azimuth and pitch = elevation (positive above the subject centre).
pub fn gimbal_angles(a: Angles) -> (f64, f64) {
    (a.azimuth, a.elevation)
}

/// The angles of an orbital pan-tilt rig at `yaw`, `pitch` (rad), the inverse of
/// [`gimbal_angles`]; azimuth is wrapped to (-pi, pi].
pub fn angles_from_gimbal(yaw: f64, pitch: f64) -> Angles {
    Angles {
        azimuth: wrap_angle(yaw),
        elevation: pitch,
    }
}

/// A local NED frame (metres) tied to the Panoptic world frame (mm, y down):
/// N = (x - ox) / 1000, E = -(z - oz) / 1000, D = (y - oy) / 1000, where `origin_mm` =
/// (ox, oy, oz) is a world point on the floor under the subject. The frame is
/// right-handed, as NED must be.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NedFrame {
    /// The NED origin in the world frame (mm).
    pub origin_mm: Vector3<f64>,
}

impl NedFrame {
    /// A world point (mm) in NED (m).
    pub fn world_to_ned(&self, p_mm: &Vector3<f64>) -> [f64; 3] {
        let d = (p_mm - self.origin_mm) / MM_PER_M;
        [d.x, -d.z, d.y]
    }

    /// A NED point (m) in the world frame (mm), the inverse of [`NedFrame::world_to_ned`].
    pub fn ned_to_world(&self, p_ned: [f64; 3]) -> Vector3<f64> {
        let [n, e, d] = p_ned;
        self.origin_mm + Vector3::new(n, d, -e) * MM_PER_M
    }
}

/// Why an [`Orbit`] is invalid.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum OrbitError {
    /// A coordinate of the centre is NaN or infinite.
    #[error("orbit centre {centre_ned:?} (NED, m) is not finite")]
    NonFiniteCentre {
        /// The centre given (NED, m).
        centre_ned: [f64; 3],
    },
    /// The radius is not a finite number > 0.
    #[error("orbit radius {radius_m} m must be a finite number > 0")]
    Radius {
        /// The radius given (m).
        radius_m: f64,
    },
}

/// The sphere a drone flies on around the subject, in local NED (m).
///
/// Angles map to NED as the rig maps them to the world frame: the point at angles a is
/// centre + r (cos el cos az, -cos el sin az, -sin el), the NED image of the rig's
/// sphere point centre + r (cos el cos az, -sin el, cos el sin az) (world axes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Orbit {
    /// The subject centre, the centre of the orbit (NED, m).
    pub centre_ned: [f64; 3],
    /// Distance from the centre (m), > 0.
    pub radius_m: f64,
}

/// A setpoint for the drone and its gimbal.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DroneSetpoint {
    /// Position (NED, m).
    pub position_ned: [f64; 3],
    /// Velocity (NED, m/s).
    pub velocity_ned: [f64; 3],
    /// Heading (rad, NED convention: 0 = north, +pi/2 = east), in (-pi, pi]; faces the
    /// subject centre.
    pub yaw: f64,
    /// Gimbal pitch relative to the horizon (rad, negative = looking down); keeps the
    /// subject centre on the optical axis.
    pub gimbal_pitch: f64,
}

impl Orbit {
    /// An orbit around `centre_ned` (m) at `radius_m` (m).
    ///
    /// Errors: a non-finite centre or a radius that is not finite and > 0.
    pub fn new(centre_ned: [f64; 3], radius_m: f64) -> Result<Self, OrbitError> {
        if !centre_ned.iter().all(|c| c.is_finite()) {
            return Err(OrbitError::NonFiniteCentre { centre_ned });
        }
        if !(radius_m.is_finite() && radius_m > 0.0) {
            return Err(OrbitError::Radius { radius_m });
        }
        Ok(Self {
            centre_ned,
            radius_m,
        })
    }

    /// The orbit of a world-frame sphere (centre and radius in mm, e.g. the rig's sphere)
    /// in the NED frame `frame`.
    pub fn from_sphere(
        frame: &NedFrame,
        centre_mm: &Vector3<f64>,
        radius_mm: f64,
    ) -> Result<Self, OrbitError> {
        Self::new(frame.world_to_ned(centre_mm), radius_mm / MM_PER_M)
    }

    /// The setpoint at angles `pos` (rad) moving at angle rates `vel` (rad/s,
    /// `[azimuth, elevation]`): position on the orbit, velocity by the chain rule, yaw
    /// facing the centre (pi - azimuth, wrapped) and gimbal pitch -elevation.
    pub fn setpoint(&self, pos: Angles, vel: [f64; 2]) -> DroneSetpoint {
        let (se, ce) = pos.elevation.sin_cos();
        let (sa, ca) = pos.azimuth.sin_cos();
        let r = self.radius_m;
        let u = Vector3::new(ce * ca, -ce * sa, -se);
        let du_daz = Vector3::new(-ce * sa, -ce * ca, 0.0);
        let du_del = Vector3::new(-se * ca, se * sa, -ce);
        let p = Vector3::from(self.centre_ned) + u * r;
        let v = (du_daz * vel[0] + du_del * vel[1]) * r;
        DroneSetpoint {
            position_ned: p.into(),
            velocity_ned: v.into(),
            yaw: wrap_angle(PI - pos.azimuth),
            gimbal_pitch: -pos.elevation,
        }
    }

    /// The angles (rad, azimuth in (-pi, pi]) and distance (m) of a NED point from the
    /// centre, the inverse of the position of [`Orbit::setpoint`].
    pub fn angles_of(&self, position_ned: [f64; 3]) -> (Angles, f64) {
        let d = Vector3::from(position_ned) - Vector3::from(self.centre_ned);
        let (n, e, down) = (d.x, d.y, d.z);
        let angles = Angles {
            azimuth: wrap_angle((-e).atan2(n)),
            elevation: (-down).atan2(n.hypot(e)),
        };
        (angles, d.norm())
    }
}

/// Why a geofence is invalid.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum GeofenceError {
    /// A field is NaN or infinite.
    #[error("{field} = {value} must be finite")]
    NonFinite {
        /// The field.
        field: &'static str,
        /// The value found.
        value: f64,
    },
    /// A lower bound is not below its upper bound.
    #[error("{low_field} = {low} must be < {high_field} = {high}")]
    Contradiction {
        /// The lower bound's field.
        low_field: &'static str,
        /// The lower bound.
        low: f64,
        /// The upper bound's field.
        high_field: &'static str,
        /// The upper bound.
        high: f64,
    },
    /// The minimum distance is negative.
    #[error("min_distance_m = {value} must be >= 0")]
    NegativeDistance {
        /// The value found (m).
        value: f64,
    },
}

/// What a setpoint violated, and by how much.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum GeofenceViolation {
    /// A coordinate of the setpoint (position, velocity, yaw or pitch) is NaN or infinite.
    #[error("the setpoint is not finite")]
    NonFinite,
    /// The altitude is below the minimum.
    #[error(
        "altitude {altitude_m} m is {} m below the minimum {min_m} m",
        min_m - altitude_m
    )]
    BelowMinAltitude {
        /// The setpoint's altitude (m above the NED origin).
        altitude_m: f64,
        /// The minimum (m).
        min_m: f64,
    },
    /// The altitude is above the maximum.
    #[error(
        "altitude {altitude_m} m is {} m above the maximum {max_m} m",
        altitude_m - max_m
    )]
    AboveMaxAltitude {
        /// The setpoint's altitude (m above the NED origin).
        altitude_m: f64,
        /// The maximum (m).
        max_m: f64,
    },
    /// The setpoint is too close to the subject centre.
    #[error(
        "distance {distance_m} m to the subject is {} m short of the minimum {min_m} m",
        min_m - distance_m
    )]
    TooClose {
        /// The setpoint's distance to the subject centre (m).
        distance_m: f64,
        /// The minimum (m).
        min_m: f64,
    },
    /// The setpoint's speed exceeds the maximum.
    #[error(
        "speed {speed_m_s} m/s is {} m/s above the maximum {max_m_s} m/s",
        speed_m_s - max_m_s
    )]
    TooFast {
        /// The setpoint's speed (m/s).
        speed_m_s: f64,
        /// The maximum (m/s).
        max_m_s: f64,
    },
}

/// Where a drone setpoint may be: an altitude band above the NED origin (altitude = -D)
/// and a minimum distance to the subject centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geofence {
    /// Lowest altitude (m above the NED origin).
    pub min_altitude_m: f64,
    /// Highest altitude (m above the NED origin), > `min_altitude_m`.
    pub max_altitude_m: f64,
    /// Smallest distance to the subject centre (m), >= 0.
    pub min_distance_m: f64,
}

impl Geofence {
    /// Checks that every field is finite, min_altitude_m < max_altitude_m and
    /// min_distance_m >= 0.
    pub fn validate(&self) -> Result<(), GeofenceError> {
        for (field, value) in [
            ("min_altitude_m", self.min_altitude_m),
            ("max_altitude_m", self.max_altitude_m),
            ("min_distance_m", self.min_distance_m),
        ] {
            if !value.is_finite() {
                return Err(GeofenceError::NonFinite { field, value });
            }
        }
        if self.min_altitude_m >= self.max_altitude_m {
            return Err(GeofenceError::Contradiction {
                low_field: "min_altitude_m",
                low: self.min_altitude_m,
                high_field: "max_altitude_m",
                high: self.max_altitude_m,
            });
        }
        if self.min_distance_m < 0.0 {
            return Err(GeofenceError::NegativeDistance {
                value: self.min_distance_m,
            });
        }
        Ok(())
    }

    /// Checks a setpoint against the fence, with the subject centre at
    /// `subject_centre_ned` (m): finite, min altitude, max altitude, min distance, in
    /// that order; the first violation found is returned. Fails closed: a NaN anywhere
    /// (setpoint, centre or fence) is a violation.
    pub fn check(
        &self,
        setpoint: &DroneSetpoint,
        subject_centre_ned: [f64; 3],
    ) -> Result<(), GeofenceViolation> {
        let finite = setpoint
            .position_ned
            .iter()
            .chain(&setpoint.velocity_ned)
            .chain(&[setpoint.yaw, setpoint.gimbal_pitch])
            .chain(&subject_centre_ned)
            .all(|v| v.is_finite());
        if !finite {
            return Err(GeofenceViolation::NonFinite);
        }
        let altitude_m = -setpoint.position_ned[2];
        if altitude_m < self.min_altitude_m || self.min_altitude_m.is_nan() {
            return Err(GeofenceViolation::BelowMinAltitude {
                altitude_m,
                min_m: self.min_altitude_m,
            });
        }
        if altitude_m > self.max_altitude_m || self.max_altitude_m.is_nan() {
            return Err(GeofenceViolation::AboveMaxAltitude {
                altitude_m,
                max_m: self.max_altitude_m,
            });
        }
        let distance_m =
            (Vector3::from(setpoint.position_ned) - Vector3::from(subject_centre_ned)).norm();
        if distance_m < self.min_distance_m || self.min_distance_m.is_nan() {
            return Err(GeofenceViolation::TooClose {
                distance_m,
                min_m: self.min_distance_m,
            });
        }
        Ok(())
    }
}

/// Checks a setpoint's speed |velocity_ned| against `max_speed_m_s` (m/s). Fails closed:
/// a NaN speed or limit is a violation.
pub fn check_speed(setpoint: &DroneSetpoint, max_speed_m_s: f64) -> Result<(), GeofenceViolation> {
    let speed_m_s = Vector3::from(setpoint.velocity_ned).norm();
    if speed_m_s <= max_speed_m_s {
        Ok(())
    } else {
        Err(GeofenceViolation::TooFast {
            speed_m_s,
            max_m_s: max_speed_m_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::prelude::*;
    use rand_chacha::ChaCha8Rng;

    const EPS: f64 = 1e-9;

    fn axis(v: f64, a: f64, j: f64) -> AxisLimits {
        AxisLimits {
            max_velocity: v,
            max_acceleration: a,
            max_jerk: j,
        }
    }

    fn limits() -> OrbitLimits {
        OrbitLimits {
            azimuth: axis(1.5, 3.0, 20.0),
            elevation: axis(1.0, 2.0, 15.0),
            elevation_min: -0.3,
            elevation_max: 1.2,
        }
    }

    fn angles(azimuth: f64, elevation: f64) -> Angles {
        Angles { azimuth, elevation }
    }

    fn random_limits(rng: &mut ChaCha8Rng) -> OrbitLimits {
        let mut ax = || {
            axis(
                rng.random_range(0.3..3.0),
                rng.random_range(0.5..10.0),
                rng.random_range(2.0..100.0),
            )
        };
        let (azimuth, elevation) = (ax(), ax());
        let elevation_min = rng.random_range(-1.5..0.5);
        OrbitLimits {
            azimuth,
            elevation,
            elevation_min,
            elevation_max: rng.random_range(elevation_min + 0.1..1.5),
        }
    }

    /// Checks one step from `prev` to `next` over `dt`: limits, elevation bounds, and
    /// that the step is what a jerk bounded by the limits produces (continuity of
    /// position, velocity and acceleration: a Taylor bound with |jerk| <= j_max).
    fn check_step(l: &OrbitLimits, prev: &OrbitOutput, next: &OrbitOutput, dt: f64) {
        let p0 = [prev.position.azimuth, prev.position.elevation];
        let p1 = [next.position.azimuth, next.position.elevation];
        for (i, ax) in [l.azimuth, l.elevation].iter().enumerate() {
            let (v, a) = (next.velocity[i], next.acceleration[i]);
            assert!(
                v.abs() <= ax.max_velocity * (1.0 + EPS) + EPS,
                "v {v} {ax:?}"
            );
            assert!(
                a.abs() <= ax.max_acceleration * (1.0 + EPS) + EPS,
                "a {a} {ax:?}"
            );
            let dp = if i == 0 {
                wrap_angle(p1[0] - p0[0])
            } else {
                p1[1] - p0[1]
            };
            let (v0, a0) = (prev.velocity[i], prev.acceleration[i]);
            let j = ax.max_jerk;
            let p_err = (dp - v0 * dt - a0 * dt * dt / 2.0).abs();
            let v_err = (v - v0 - a0 * dt).abs();
            assert!(
                p_err <= j * dt.powi(3) / 6.0 + 1e-9,
                "axis {i} p_err {p_err}"
            );
            assert!(v_err <= j * dt * dt / 2.0 + 1e-9, "axis {i} v_err {v_err}");
            assert!((a - a0).abs() <= j * dt + 1e-9, "axis {i} jerk");
        }
        assert!(next.position.azimuth > -PI && next.position.azimuth <= PI);
        let (lo, hi) = (l.elevation_min, l.elevation_max);
        let el = next.position.elevation;
        assert!(
            el >= lo - EPS && el <= hi + EPS,
            "elevation {el} outside [{lo}, {hi}]"
        );
    }

    /// Runs until finished with random steps of 1..10 ms, checking every step; returns
    /// the last output and the signed azimuth travelled.
    fn run_to_finish(
        planner: &mut OrbitPlanner,
        target: Angles,
        rng: &mut ChaCha8Rng,
        out: &mut OrbitOutput,
        max_steps: usize,
    ) -> f64 {
        let l = *planner.limits();
        let input = OrbitInput { target };
        let mut travelled = 0.0;
        for _ in 0..max_steps {
            let dt = rng.random_range(0.001..=0.01);
            let prev = *out;
            let status = planner.update(&input, dt, out).unwrap();
            check_step(&l, &prev, out, dt);
            travelled += wrap_angle(out.position.azimuth - prev.position.azimuth);
            if status.finished {
                return travelled;
            }
        }
        panic!("not finished after {max_steps} steps toward {target:?}");
    }

    #[test]
    fn random_trajectories_reach_the_target_stop_and_respect_limits_and_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for case in 0..2000 {
            let l = random_limits(&mut rng);
            let start = angles(
                rng.random_range(-PI..PI),
                rng.random_range(l.elevation_min..=l.elevation_max),
            );
            let target = angles(
                rng.random_range(-10.0..10.0),
                rng.random_range(l.elevation_min - 0.3..l.elevation_max + 0.3),
            );
            let mut planner = OrbitPlanner::new(l, start).unwrap();
            let mut out = OrbitOutput::at_rest(start);
            let travelled = run_to_finish(&mut planner, target, &mut rng, &mut out, 100_000);
            let el = target.elevation.clamp(l.elevation_min, l.elevation_max);
            assert!(out.finished, "case {case}");
            assert!(out.velocity.iter().all(|v| v.abs() < 1e-8), "case {case}");
            assert!(
                out.acceleration.iter().all(|a| a.abs() < 1e-8),
                "case {case}"
            );
            assert!(wrap_angle(out.position.azimuth - target.azimuth).abs() < 1e-7);
            assert!((out.position.elevation - el).abs() < 1e-7, "case {case}");
            assert_eq!(out.target, angles(wrap_angle(target.azimuth), el));
            // The short way round: the signed travel is the wrapped difference.
            let short = wrap_angle(target.azimuth - start.azimuth);
            assert!(
                (travelled - short).abs() < 1e-6,
                "case {case}: {travelled} vs {short}"
            );
            assert_eq!(out.time_left_s, 0.0);
        }
    }

    #[test]
    fn random_retargeting_mid_flight_is_continuous_and_within_limits() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for case in 0..1000 {
            let l = random_limits(&mut rng);
            let start = angles(rng.random_range(-PI..PI), l.elevation_min);
            let mut planner = OrbitPlanner::new(l, start).unwrap();
            let mut out = OrbitOutput::at_rest(start);
            let mut retargets = 0;
            for _ in 0..rng.random_range(1..5) {
                let target = angles(
                    rng.random_range(-PI..=PI),
                    rng.random_range(l.elevation_min - 0.2..l.elevation_max + 0.2),
                );
                let input = OrbitInput { target };
                for step in 0..rng.random_range(1..400) {
                    let dt = rng.random_range(0.001..=0.01);
                    let prev = out;
                    planner.update(&input, dt, &mut out).unwrap();
                    check_step(&l, &prev, &out, dt);
                    assert_eq!(out.new_calculation, step == 0, "case {case}");
                }
                retargets += 1;
            }
            assert!(retargets >= 1);
            // Whatever the state, a last target is still reached.
            let target = angles(rng.random_range(-PI..=PI), l.elevation_max + 1.0);
            run_to_finish(&mut planner, target, &mut rng, &mut out, 100_000);
            assert!((out.position.elevation - l.elevation_max).abs() < 1e-7);
        }
    }

    #[test]
    fn retargeting_toward_the_elevation_bound_at_speed_does_not_overshoot_it() {
        let l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut planner = OrbitPlanner::new(l, angles(0.0, l.elevation_min)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        let far = OrbitInput {
            target: angles(0.0, l.elevation_max),
        };
        // Climb until fast and close to the top, then ask for the top again via a clamp.
        while out.velocity[1] < 0.99 * l.elevation.max_velocity
            || out.position.elevation < l.elevation_max - 0.3
        {
            let prev = out;
            planner.update(&far, 0.005, &mut out).unwrap();
            check_step(&l, &prev, &out, 0.005);
        }
        let top = angles(0.0, l.elevation_max + 0.5);
        let mut travelled_max = out.position.elevation;
        for _ in 0..2000 {
            let prev = out;
            let s = planner
                .update(&OrbitInput { target: top }, 0.005, &mut out)
                .unwrap();
            assert!(s.elevation_clamped && !s.elevation_bounds_relaxed);
            check_step(&l, &prev, &out, 0.005);
            travelled_max = travelled_max.max(out.position.elevation);
            if s.finished {
                break;
            }
        }
        assert!(out.finished);
        assert!(travelled_max <= l.elevation_max + EPS);
        run_to_finish(&mut planner, angles(1.0, 0.0), &mut rng, &mut out, 10_000);
    }

    #[test]
    fn azimuth_takes_the_short_way_across_pi() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for (from, to) in [(3.0, -3.0), (-3.0, 3.0), (PI, -PI + 0.1), (2.5, 2.5 - TAU)] {
            let start = angles(from, 0.2);
            let mut planner = OrbitPlanner::new(limits(), start).unwrap();
            let mut out = OrbitOutput::at_rest(start);
            let l = limits();
            let input = OrbitInput {
                target: angles(to, 0.2),
            };
            let expected = wrap_angle(to - from);
            loop {
                let prev = out;
                let s = planner.update(&input, 0.002, &mut out).unwrap();
                check_step(&l, &prev, &out, 0.002);
                // Never through 0: stays on the far side of the circle.
                assert!(out.position.azimuth.abs() >= from.abs().min(to.abs()) - 1e-9);
                let step = wrap_angle(out.position.azimuth - prev.position.azimuth);
                assert!(step * expected >= -1e-12, "moves backwards {from} -> {to}");
                if s.finished {
                    break;
                }
            }
            assert!(wrap_angle(out.position.azimuth - to).abs() < 1e-9);
            run_to_finish(&mut planner, angles(0.0, 0.0), &mut rng, &mut out, 10_000);
        }
    }

    #[test]
    fn many_turns_keep_the_reported_azimuth_wrapped_and_continuous() {
        let l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut planner = OrbitPlanner::new(l, angles(0.0, 0.0)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        let mut total = 0.0;
        for k in 1..=30 {
            // Steps of 2.5 rad, always forward: 75 rad in all (about 12 turns).
            let target = angles(wrap_angle(2.5 * f64::from(k)), 0.0);
            total += run_to_finish(&mut planner, target, &mut rng, &mut out, 100_000);
        }
        assert!((total - 75.0).abs() < 1e-6, "{total}");
    }

    #[test]
    fn non_finite_targets_are_rejected_without_changing_state() {
        let l = limits();
        let start = angles(0.5, 0.1);
        let mut planner = OrbitPlanner::new(l, start).unwrap();
        let mut twin = planner.clone();
        let mut out = OrbitOutput::at_rest(start);
        let mut twin_out = out;
        let input = OrbitInput {
            target: angles(2.0, 0.8),
        };
        for _ in 0..50 {
            planner.update(&input, 0.01, &mut out).unwrap();
            twin.update(&input, 0.01, &mut twin_out).unwrap();
        }
        assert!(out.velocity[0] > 0.1);
        let before = (
            planner.position(),
            planner.velocity(),
            planner.acceleration(),
        );
        for bad in [
            angles(f64::NAN, 0.1),
            angles(0.1, f64::NAN),
            angles(f64::INFINITY, 0.1),
            angles(0.1, f64::NEG_INFINITY),
        ] {
            let saved = out;
            let e = planner
                .update(&OrbitInput { target: bad }, 0.01, &mut out)
                .unwrap_err();
            assert!(matches!(e, MotionError::NonFiniteTarget { .. }), "{e}");
            assert_eq!(out, saved);
            let after = (
                planner.position(),
                planner.velocity(),
                planner.acceleration(),
            );
            assert_eq!(after, before);
        }
        // The rejected targets left no trace: the planner continues like its twin.
        for _ in 0..500 {
            planner.update(&input, 0.01, &mut out).unwrap();
            twin.update(&input, 0.01, &mut twin_out).unwrap();
            assert_eq!(out.position, twin_out.position);
            assert_eq!(out.velocity, twin_out.velocity);
        }
        assert!(out.finished);
        let e = planner.reset(angles(f64::NAN, 0.0)).unwrap_err();
        assert!(matches!(e, MotionError::NonFinitePosition { .. }));
        assert_eq!(planner.position(), out.position);
        assert!(OrbitPlanner::new(l, angles(0.0, f64::INFINITY)).is_err());
    }

    #[test]
    fn dt_is_clamped_to_zero_and_max_dt() {
        let l = limits();
        let start = angles(0.0, 0.0);
        let input = OrbitInput {
            target: angles(1.0, 0.5),
        };
        let mut a = OrbitPlanner::new(l, start).unwrap();
        let mut b = a.clone();
        let (mut oa, mut ob) = (OrbitOutput::at_rest(start), OrbitOutput::at_rest(start));
        let s = a.update(&input, 5.0, &mut oa).unwrap();
        assert!(s.dt_clamped);
        let s = b.update(&input, MAX_DT_S, &mut ob).unwrap();
        assert!(!s.dt_clamped);
        assert_eq!(oa.position, ob.position);
        let held = oa;
        for dt in [f64::NAN, -1.0, 0.0, f64::NEG_INFINITY] {
            let s = a.update(&input, dt, &mut oa).unwrap();
            assert_eq!(s.dt_clamped, dt != 0.0);
            assert_eq!(oa.position, held.position);
            assert_eq!(oa.velocity, held.velocity);
        }
    }

    #[test]
    fn elevation_targets_are_clamped_and_reported() {
        let l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut planner = OrbitPlanner::new(l, angles(0.0, 0.0)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        for (el, clamped_to) in [(2.0, l.elevation_max), (-1.0, l.elevation_min)] {
            let s = planner
                .update(
                    &OrbitInput {
                        target: angles(0.3, el),
                    },
                    0.01,
                    &mut out,
                )
                .unwrap();
            assert!(s.elevation_clamped);
            assert_eq!(out.target.elevation, clamped_to);
            run_to_finish(&mut planner, angles(0.3, el), &mut rng, &mut out, 10_000);
            assert!((out.position.elevation - clamped_to).abs() < 1e-9);
        }
        let s = planner
            .update(
                &OrbitInput {
                    target: angles(0.3, 0.5),
                },
                0.01,
                &mut out,
            )
            .unwrap();
        assert!(!s.elevation_clamped);
    }

    #[test]
    fn reset_outside_the_elevation_range_leads_back_into_it() {
        let mut l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let below = angles(-2.0, -1.0);
        let mut planner = OrbitPlanner::new(l, below).unwrap();
        assert_eq!(planner.velocity(), [0.0; 2]);
        let mut out = OrbitOutput::at_rest(below);
        let input = OrbitInput {
            target: angles(-1.0, 0.0),
        };
        // The trajectory may pass below the range on its way in: check only continuity.
        l.elevation_min = -1.0;
        loop {
            let prev = out;
            let s = planner.update(&input, 0.01, &mut out).unwrap();
            assert!(!s.elevation_bounds_relaxed);
            check_step(&l, &prev, &out, 0.01);
            assert!(out.position.elevation >= -1.0 - EPS);
            if s.finished {
                break;
            }
        }
        assert!(out.position.elevation.abs() < 1e-9);
        planner.reset(angles(4.0, 0.5)).unwrap();
        assert!((planner.position().azimuth - wrap_angle(4.0)).abs() < 1e-15);
        let mut out = OrbitOutput::at_rest(planner.position());
        run_to_finish(&mut planner, angles(4.5, 0.5), &mut rng, &mut out, 10_000);
    }

    #[test]
    fn set_limits_mid_flight_replans_and_still_arrives() {
        let l = limits();
        let mut planner = OrbitPlanner::new(l, angles(0.0, l.elevation_min)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        let input = OrbitInput {
            target: angles(3.0, l.elevation_max),
        };
        for _ in 0..100 {
            planner.update(&input, 0.01, &mut out).unwrap();
        }
        // Slower and with a narrower range that the current motion cannot stay inside.
        let mut slow = l;
        slow.azimuth.max_acceleration = 0.5;
        slow.elevation.max_acceleration = 0.2;
        slow.elevation_max = out.position.elevation + 0.01;
        planner.set_limits(slow).unwrap();
        let mut relaxed = false;
        for step in 0..20_000 {
            let prev = out;
            let s = planner.update(&input, 0.01, &mut out).unwrap();
            assert_eq!(out.new_calculation, step == 0);
            relaxed |= s.elevation_bounds_relaxed;
            let dp = wrap_angle(out.position.azimuth - prev.position.azimuth);
            assert!(dp.abs() <= l.azimuth.max_velocity * 0.01 * (1.0 + EPS));
            if s.finished {
                break;
            }
        }
        assert!(relaxed);
        assert!(out.finished);
        assert!((out.position.azimuth - 3.0).abs() < 1e-7);
        assert!((out.position.elevation - slow.elevation_max).abs() < 1e-7);
        let mut bad = l;
        bad.elevation.max_jerk = 0.0;
        assert!(planner.set_limits(bad).is_err());
        assert_eq!(planner.limits(), &slow);
    }

    #[test]
    fn output_reports_duration_time_left_and_new_calculation() {
        let start = angles(0.0, 0.0);
        let mut planner = OrbitPlanner::new(limits(), start).unwrap();
        let mut out = OrbitOutput::at_rest(start);
        let input = OrbitInput {
            target: angles(1.0, 0.0),
        };
        planner.update(&input, 0.01, &mut out).unwrap();
        assert!(out.new_calculation && !out.finished);
        let duration = out.duration_s;
        assert!(duration > 0.5 && duration < 5.0, "{duration}");
        assert!((out.time_left_s - (duration - 0.01)).abs() < 1e-12);
        assert!(out.calculation_us >= 0.0);
        planner.update(&input, 0.01, &mut out).unwrap();
        assert!(!out.new_calculation);
        assert_eq!(out.duration_s, duration);
        assert!((out.time_left_s - (duration - 0.02)).abs() < 1e-12);
        // The same angle written differently is the same target.
        planner
            .update(
                &OrbitInput {
                    target: angles(1.0 - TAU, 0.0),
                },
                0.01,
                &mut out,
            )
            .unwrap();
        assert!(!out.new_calculation);
    }

    #[test]
    fn limits_validation_names_the_field_and_value() {
        assert!(limits().validate().is_ok());
        let e = axis(1.0, -2.0, 3.0).validate().unwrap_err();
        assert_eq!(
            e,
            LimitsError::NotPositive {
                field: "max_acceleration",
                value: -2.0
            }
        );
        assert!(e.to_string().contains("max_acceleration = -2"), "{e}");
        let mut l = limits();
        l.elevation.max_jerk = f64::NAN;
        let e = l.validate().unwrap_err().to_string();
        assert!(e.contains("elevation.max_jerk = NaN"), "{e}");
        let mut l = limits();
        l.azimuth.max_velocity = f64::INFINITY;
        assert!(
            l.validate()
                .unwrap_err()
                .to_string()
                .contains("azimuth.max_velocity")
        );
        for (lo, hi) in [
            (0.5, 0.5),
            (0.6, 0.5),
            (-2.0, 0.5),
            (0.0, 1.6),
            (f64::NAN, 1.0),
        ] {
            let mut l = limits();
            l.elevation_min = lo;
            l.elevation_max = hi;
            let e = l.validate().unwrap_err();
            assert!(matches!(e, LimitsError::ElevationRange { .. }));
            let s = e.to_string();
            assert!(
                s.contains("elevation_min") && s.contains("elevation_max"),
                "{s}"
            );
        }
    }

    #[test]
    fn wrap_angle_maps_into_half_open_pi_interval() {
        for (x, w) in [
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (TAU, 0.0),
            (-0.5, -0.5),
        ] {
            assert!((wrap_angle(x) - w).abs() < 1e-12, "{x}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..10_000 {
            let x: f64 = rng.random_range(-100.0..100.0);
            let w = wrap_angle(x);
            assert!(w > -PI && w <= PI);
            let k = (x - w) / TAU;
            assert!((k - k.round()).abs() < 1e-9);
        }
    }

    #[test]
    fn gimbal_mapping_is_yaw_azimuth_pitch_elevation_and_round_trips() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..1000 {
            let a = angles(rng.random_range(-PI..PI), rng.random_range(-1.5..1.5));
            let (yaw, pitch) = gimbal_angles(a);
            assert_eq!((yaw, pitch), (a.azimuth, a.elevation));
            assert_eq!(angles_from_gimbal(yaw, pitch), a);
        }
        assert_eq!(angles_from_gimbal(-PI, 0.0).azimuth, PI);
    }

    fn random_orbit(rng: &mut ChaCha8Rng) -> Orbit {
        Orbit::new(
            [
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-2.0..0.0),
            ],
            rng.random_range(1.0..10.0),
        )
        .unwrap()
    }

    #[test]
    fn drone_setpoint_lies_on_the_orbit_faces_the_centre_and_centres_the_gimbal() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let sp = orbit.setpoint(a, [0.0; 2]);
            let p = Vector3::from(sp.position_ned);
            let to_centre = Vector3::from(orbit.centre_ned) - p;
            assert!((to_centre.norm() - orbit.radius_m).abs() < 1e-9);
            // Yaw: the heading (cos yaw, sin yaw) in (N, E) points at the centre.
            let heading = Vector3::new(sp.yaw.cos(), sp.yaw.sin(), 0.0);
            let horizontal = Vector3::new(to_centre.x, to_centre.y, 0.0);
            assert!((heading.dot(&horizontal) - horizontal.norm()).abs() < 1e-9);
            assert!(sp.yaw > -PI && sp.yaw <= PI);
            // Gimbal: the optical axis at (yaw, pitch) is the unit vector to the centre.
            let (sp_, cp) = sp.gimbal_pitch.sin_cos();
            let axis = Vector3::new(cp * sp.yaw.cos(), cp * sp.yaw.sin(), -sp_);
            assert!((axis - to_centre / orbit.radius_m).norm() < 1e-9);
            // Above the centre the camera looks down.
            if a.elevation > 0.0 {
                assert!(sp.gimbal_pitch < 0.0 && p.z < orbit.centre_ned[2]);
            }
        }
    }

    #[test]
    fn drone_setpoint_velocity_is_the_derivative_of_its_position() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let h = 1e-6;
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let rate = [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
            let at = |t: f64| {
                let b = angles(a.azimuth + rate[0] * t, a.elevation + rate[1] * t);
                Vector3::from(orbit.setpoint(b, rate).position_ned)
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            let v = Vector3::from(orbit.setpoint(a, rate).velocity_ned);
            assert!((fd - v).norm() < 1e-6 * (1.0 + v.norm()), "{fd} vs {v}");
        }
    }

    #[test]
    fn drone_position_follows_a_planned_trajectory_within_the_speed_bound() {
        let l = limits();
        let orbit = Orbit::new([0.0, 0.0, -1.0], 4.0).unwrap();
        let start = angles(3.0, 0.0);
        let mut planner = OrbitPlanner::new(l, start).unwrap();
        let mut out = OrbitOutput::at_rest(start);
        let input = OrbitInput {
            target: angles(-2.0, 1.0),
        };
        let bound = orbit.radius_m * l.azimuth.max_velocity.hypot(l.elevation.max_velocity);
        let mut prev = orbit.setpoint(out.position, out.velocity);
        let dt = 0.001;
        loop {
            let s = planner.update(&input, dt, &mut out).unwrap();
            let sp = orbit.setpoint(out.position, out.velocity);
            let fd = (Vector3::from(sp.position_ned) - Vector3::from(prev.position_ned)) / dt;
            let mean = (Vector3::from(sp.velocity_ned) + Vector3::from(prev.velocity_ned)) / 2.0;
            assert!((fd - mean).norm() < 1e-3, "{fd} {mean}");
            assert!(check_speed(&sp, bound * (1.0 + EPS)).is_ok());
            prev = sp;
            if s.finished {
                break;
            }
        }
    }

    #[test]
    fn angles_of_inverts_the_orbit_position() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let (b, r) = orbit.angles_of(orbit.setpoint(a, [0.0; 2]).position_ned);
            assert!(wrap_angle(b.azimuth - a.azimuth).abs() < 1e-9);
            assert!((b.elevation - a.elevation).abs() < 1e-9);
            assert!((r - orbit.radius_m).abs() < 1e-9);
        }
        let orbit = Orbit::new([0.0; 3], 1.0).unwrap();
        let (a, _) = orbit.angles_of([-1.0, 0.0, 0.0]);
        assert_eq!(a.azimuth, PI);
    }

    /// Copy of `Rig::point_on_sphere` (rig.rs): the sphere point at angles `a`, world mm.
    fn rig_point_on_sphere(centre_mm: &Vector3<f64>, radius_mm: f64, a: Angles) -> Vector3<f64> {
        let (se, ce) = a.elevation.sin_cos();
        let (sa, ca) = a.azimuth.sin_cos();
        centre_mm + Vector3::new(ce * ca, -se, ce * sa) * radius_mm
    }

    /// Copy of the rig's angle convention (`ViewAngles::of_direction`, rig.rs).
    fn rig_angles_of(d: &Vector3<f64>) -> Angles {
        angles(wrap_angle(d.z.atan2(d.x)), (-d.y).atan2(d.x.hypot(d.z)))
    }

    #[test]
    fn orbit_points_are_the_rig_sphere_points_in_ned() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for _ in 0..2000 {
            let centre_mm = Vector3::new(
                rng.random_range(-500.0..500.0),
                rng.random_range(-1500.0..-500.0),
                rng.random_range(-500.0..500.0),
            );
            let radius_mm = rng.random_range(1000.0..4000.0);
            let frame = NedFrame {
                origin_mm: Vector3::new(centre_mm.x, rng.random_range(0.0..300.0), centre_mm.z),
            };
            let orbit = Orbit::from_sphere(&frame, &centre_mm, radius_mm).unwrap();
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let rig_p = rig_point_on_sphere(&centre_mm, radius_mm, a);
            let ned = orbit.setpoint(a, [0.0; 2]).position_ned;
            let p = Vector3::from(ned);
            assert!((p - Vector3::from(frame.world_to_ned(&rig_p))).norm() < 1e-9);
            assert!((frame.ned_to_world(ned) - rig_p).norm() < 1e-6);
            let back = rig_angles_of(&(frame.ned_to_world(ned) - centre_mm));
            assert!(wrap_angle(back.azimuth - a.azimuth).abs() < 1e-9);
            assert!((back.elevation - a.elevation).abs() < 1e-9);
        }
    }

    #[test]
    fn ned_frame_is_right_handed_with_down_along_world_y() {
        let frame = NedFrame {
            origin_mm: Vector3::new(100.0, 50.0, -20.0),
        };
        let o = frame.origin_mm;
        let n = Vector3::from(frame.world_to_ned(&(o + Vector3::x() * 1000.0)));
        let e = Vector3::from(frame.world_to_ned(&(o - Vector3::z() * 1000.0)));
        let d = Vector3::from(frame.world_to_ned(&(o + Vector3::y() * 1000.0)));
        assert_eq!((n, e, d), (Vector3::x(), Vector3::y(), Vector3::z()));
        assert!((n.cross(&e) - d).norm() < 1e-15);
        // World up (-y) is negative D: altitude.
        assert_eq!(frame.world_to_ned(&(o - Vector3::y() * 2000.0))[2], -2.0);
    }

    #[test]
    fn orbit_rejects_bad_centre_and_radius() {
        assert!(matches!(
            Orbit::new([0.0, f64::NAN, 0.0], 1.0),
            Err(OrbitError::NonFiniteCentre { .. })
        ));
        for r in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = Orbit::new([0.0; 3], r).unwrap_err();
            assert!(matches!(e, OrbitError::Radius { .. }), "{e}");
        }
    }

    fn fence() -> Geofence {
        Geofence {
            min_altitude_m: 1.0,
            max_altitude_m: 10.0,
            min_distance_m: 2.0,
        }
    }

    fn at(position_ned: [f64; 3]) -> DroneSetpoint {
        DroneSetpoint {
            position_ned,
            velocity_ned: [0.0; 3],
            yaw: 0.0,
            gimbal_pitch: 0.0,
        }
    }

    #[test]
    fn geofence_rejects_below_min_above_max_and_too_close() {
        let f = fence();
        let centre = [0.0, 0.0, -1.5];
        assert_eq!(f.check(&at([3.0, 0.0, -2.0]), centre), Ok(()));
        let e = f.check(&at([3.0, 0.0, -0.5]), centre).unwrap_err();
        assert_eq!(
            e,
            GeofenceViolation::BelowMinAltitude {
                altitude_m: 0.5,
                min_m: 1.0
            }
        );
        assert!(e.to_string().contains("0.5 m below"), "{e}");
        let e = f.check(&at([3.0, 0.0, -12.0]), centre).unwrap_err();
        assert!(matches!(e, GeofenceViolation::AboveMaxAltitude { .. }));
        assert!(e.to_string().contains("2 m above"), "{e}");
        let e = f.check(&at([1.0, 0.0, -1.5]), centre).unwrap_err();
        assert_eq!(
            e,
            GeofenceViolation::TooClose {
                distance_m: 1.0,
                min_m: 2.0
            }
        );
        assert!(e.to_string().contains("1 m short"), "{e}");
        let mut sp = at([3.0, 0.0, -2.0]);
        sp.yaw = f64::NAN;
        assert_eq!(f.check(&sp, centre), Err(GeofenceViolation::NonFinite));
        assert_eq!(
            f.check(&at([3.0, 0.0, -2.0]), [0.0, f64::NAN, 0.0]),
            Err(GeofenceViolation::NonFinite)
        );
        // An unvalidated fence with a NaN bound rejects everything.
        for field in 0..3 {
            let mut bad = fence();
            *[
                &mut bad.min_altitude_m,
                &mut bad.max_altitude_m,
                &mut bad.min_distance_m,
            ][field] = f64::NAN;
            assert!(bad.check(&at([3.0, 0.0, -2.0]), centre).is_err(), "{field}");
        }
    }

    #[test]
    fn geofence_validation_names_both_fields_of_a_contradiction() {
        assert!(fence().validate().is_ok());
        let mut f = fence();
        f.min_altitude_m = 10.0;
        let e = f.validate().unwrap_err().to_string();
        assert!(
            e.contains("min_altitude_m = 10") && e.contains("max_altitude_m = 10"),
            "{e}"
        );
        let mut f = fence();
        f.min_distance_m = -1.0;
        assert_eq!(
            f.validate(),
            Err(GeofenceError::NegativeDistance { value: -1.0 })
        );
        let mut f = fence();
        f.max_altitude_m = f64::INFINITY;
        let e = f.validate().unwrap_err().to_string();
        assert!(e.contains("max_altitude_m = inf"), "{e}");
    }

    #[test]
    fn speed_check_rejects_too_fast_and_fails_closed() {
        let mut sp = at([0.0; 3]);
        sp.velocity_ned = [3.0, 4.0, 0.0];
        assert!(check_speed(&sp, 5.0).is_ok());
        let e = check_speed(&sp, 4.0).unwrap_err();
        assert_eq!(
            e,
            GeofenceViolation::TooFast {
                speed_m_s: 5.0,
                max_m_s: 4.0
            }
        );
        assert!(e.to_string().contains("1 m/s above"), "{e}");
        assert!(check_speed(&sp, f64::NAN).is_err());
        sp.velocity_ned[2] = f64::NAN;
        assert!(check_speed(&sp, 100.0).is_err());
    }
}
