//! The mapping between viewing angles and the yaw and pitch of an orbital pan-tilt rig.

use crate::algo::motion::angles::{Angles, wrap_angle};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::motion::test_fixtures::angles;
    use rand::prelude::*;
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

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
}
