//! Kinematic limits of the orbit planner: per-axis velocity, acceleration and jerk, and
//! the elevation range, with their validation.

use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::motion::test_fixtures::{axis, limits};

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
}
