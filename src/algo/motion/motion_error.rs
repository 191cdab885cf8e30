//! Why a planner operation failed: invalid input, invalid limits, or a failure of
//! rsruckig, mapped from its result code.

use crate::algo::motion::limits::LimitsError;
use rsruckig::prelude::RuckigResult;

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
