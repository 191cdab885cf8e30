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

/// The loop's travel clock over `rig` with [`limits`] (its elevation range widened
/// to the rig's), a 10 ms cycle and a 0.01 rad, 0.02 rad/s settle tolerance.
pub(crate) fn travel_clock(rig: &crate::algo::rig::Rig) -> crate::algo::motion::TravelClock {
    let settle = crate::algo::motion::Settle {
        angle_rad: 0.01,
        rate_rad_s: 0.02,
    };
    let (lo, hi) = rig.elevation_range();
    let l = OrbitLimits {
        elevation_min: lo - 0.02,
        elevation_max: hi + 0.02,
        ..limits()
    };
    crate::algo::motion::TravelClock::new(l, 0.01, settle).expect("valid limits")
}

/// Angles (rad).
pub(super) fn angles(azimuth: f64, elevation: f64) -> Angles {
    Angles { azimuth, elevation }
}
