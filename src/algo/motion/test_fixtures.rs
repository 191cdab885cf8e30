//! Limits and angles shared by the motion modules' unit tests.

use crate::algo::motion::angles::Angles;
use crate::algo::motion::limits::{AxisLimits, OrbitLimits};

/// Tolerance of the limit and bound checks.
pub(super) const EPS: f64 = 1e-9;

/// Limits of one axis: `v` rad/s, `a` rad/s², `j` rad/s³.
pub(super) fn axis(v: f64, a: f64, j: f64) -> AxisLimits {
    AxisLimits {
        max_velocity: v,
        max_acceleration: a,
        max_jerk: j,
    }
}

/// The limits most tests plan with.
pub(super) fn limits() -> OrbitLimits {
    OrbitLimits {
        azimuth: axis(1.5, 3.0, 20.0),
        elevation: axis(1.0, 2.0, 15.0),
        elevation_min: -0.3,
        elevation_max: 1.2,
    }
}

/// Angles (rad).
pub(super) fn angles(azimuth: f64, elevation: f64) -> Angles {
    Angles { azimuth, elevation }
}
