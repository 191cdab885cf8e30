//! The last checks before a drone setpoint is sent: the geofence (an altitude band and a
//! minimum distance to the subject) and the speed limit.

use crate::algo::motion::drone_orbit::DroneSetpoint;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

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
            acceleration_ned: [0.0; 3],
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
