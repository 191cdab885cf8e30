//! When the camera counts as settled at its target: the control loop takes a view only
//! from a frame captured after this holds.

use crate::algo::motion::angles::Angles;
use serde::Serialize;
use std::f64::consts::{PI, TAU};

/// The settle tolerance (`[loop] settle_angle_rad`, `settle_rate_rad_s`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Settle {
    /// Largest angle from the target on either axis, rad.
    pub angle_rad: f64,
    /// Largest angle rate on either axis, rad/s.
    pub rate_rad_s: f64,
}

impl Settle {
    /// Whether a camera at `at` turning at `rates` (rad/s, `[azimuth, elevation]`) has
    /// settled at `target` (azimuth compared the short way round).
    #[inline]
    pub fn holds(&self, at: Angles, rates: [f64; 2], target: Angles) -> bool {
        let d_az = (at.azimuth - target.azimuth + PI).rem_euclid(TAU) - PI;
        d_az.abs() < self.angle_rad
            && (at.elevation - target.elevation).abs() < self.angle_rad
            && rates.iter().all(|r| r.abs() < self.rate_rad_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settling_needs_both_angles_near_and_both_rates_low_across_the_wrap() {
        let s = Settle {
            angle_rad: 0.01,
            rate_rad_s: 0.02,
        };
        let t = Angles {
            azimuth: PI - 0.002,
            elevation: 0.3,
        };
        let across = Angles {
            azimuth: -PI + 0.003,
            elevation: 0.305,
        };
        assert!(s.holds(across, [0.0, 0.01], t));
        assert!(!s.holds(across, [0.0, 0.03], t));
        let high = Angles {
            elevation: 0.32,
            ..across
        };
        assert!(!s.holds(high, [0.0; 2], t));
    }
}
