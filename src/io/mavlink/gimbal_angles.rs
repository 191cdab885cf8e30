//! The gimbal protocol v2's angle conventions, shared with firmware-sim: quaternions
//! `[w, x, y, z]` of a pitch (positive up) and a yaw (positive to the right) with roll
//! ignored, and angular velocities of pitch and yaw rates.

/// The gimbal quaternion `[w, x, y, z]` of a pitch (positive up) and yaw (positive to
/// the right) with zero roll: `q = q_z(yaw) * q_y(pitch)` in the FRD convention of the
/// gimbal protocol.
pub fn quaternion_from_pitch_yaw(pitch_rad: f64, yaw_rad: f64) -> [f32; 4] {
    let (sp, cp) = (pitch_rad / 2.0).sin_cos();
    let (sy, cy) = (yaw_rad / 2.0).sin_cos();
    [
        (cp * cy) as f32,
        (-sp * sy) as f32,
        (sp * cy) as f32,
        (cp * sy) as f32,
    ]
}

/// Pitch and yaw (rad) of a gimbal quaternion `[w, x, y, z]`, roll ignored. None when
/// the quaternion is not finite or its norm is not within 10% of 1 (it is normalised
/// otherwise).
pub fn pitch_yaw_from_quaternion(q: [f32; 4]) -> Option<(f64, f64)> {
    let [w, x, y, z] = q.map(f64::from);
    let norm = (w * w + x * x + y * y + z * z).sqrt();
    if !norm.is_finite() || !(0.9..=1.1).contains(&norm) {
        return None;
    }
    let (w, x, y, z) = (w / norm, x / norm, y / norm, z / norm);
    let pitch = (2.0 * (w * y - x * z)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    Some((pitch, yaw))
}

/// The angular velocity `[x, y, z]` (rad/s, in the frame of the yaw) of a gimbal
/// turning at `pitch_rate` and `yaw_rate` while at yaw `yaw_rad`, roll zero:
/// `w = yaw_rate * e_z + pitch_rate * R_z(yaw) e_y`.
pub fn angular_velocity_from_rates(pitch_rate: f64, yaw_rate: f64, yaw_rad: f64) -> [f32; 3] {
    let (s, c) = yaw_rad.sin_cos();
    [
        (-s * pitch_rate) as f32,
        (c * pitch_rate) as f32,
        yaw_rate as f32,
    ]
}

/// Inverse of [`angular_velocity_from_rates`]: (pitch rate, yaw rate) in rad/s. A NaN
/// component (unknown) makes the rates that depend on it NaN.
pub fn rates_from_angular_velocity(w: [f32; 3], yaw_rad: f64) -> (f64, f64) {
    let (s, c) = yaw_rad.sin_cos();
    let [x, y, z] = w.map(f64::from);
    (-s * x + c * y, z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_and_rate_conversions_round_trip() {
        for i in 0..41 {
            for j in 0..41 {
                let pitch = -1.5 + 3.0 * f64::from(i) / 40.0;
                let yaw = -3.1 + 6.2 * f64::from(j) / 40.0;
                let (p, y) =
                    pitch_yaw_from_quaternion(quaternion_from_pitch_yaw(pitch, yaw)).unwrap();
                assert!(
                    (p - pitch).abs() < 1e-5 && (y - yaw).abs() < 1e-5,
                    "{pitch} {yaw}: {p} {y}"
                );
                let w = angular_velocity_from_rates(0.3, -0.7, yaw);
                let (pr, yr) = rates_from_angular_velocity(w, yaw);
                assert!((pr - 0.3).abs() < 1e-6 && (yr + 0.7).abs() < 1e-6);
            }
        }
        // Known values: 90 degrees of yaw, pitch up 30 degrees.
        let q = quaternion_from_pitch_yaw(0.0, std::f64::consts::FRAC_PI_2);
        assert!((q[0] - q[3]).abs() < 1e-7 && q[1] == 0.0 && q[2] == 0.0);
        let q = quaternion_from_pitch_yaw(std::f64::consts::FRAC_PI_6, 0.0);
        assert!(
            q[2] > 0.0,
            "positive pitch is a positive rotation about y (FRD)"
        );
    }
}
