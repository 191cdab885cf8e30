//! The gimbal manager and device (gimbal protocol v2) at one component: who is in
//! control (MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE), and the pitch and yaw axes that
//! follow the controller's setpoints. Pure: no clock, no I/O.
//!
//! Control rules (as PX4's manager): the last valid configure wins; -1 leaves a pair
//! unchanged, -2 puts the sender in control, -3 releases control if the sender has it,
//! 0 clears, any other value names the new controller. Only the primary controller's
//! setpoints are obeyed. Yaw is always in the vehicle frame (the rig base or the
//! drone's nose); pitch is relative to the horizon, which for the level point-mass
//! drone and the fixed rig is the same as relative to the vehicle.

use crate::config::{AxisConfig, GimbalConfig};
use crate::vehicle::axis::{Axis, AxisCommand, AxisLimits};
use mavlink::dialects::common::MavResult;

/// A (system id, component id) pair; (0, 0) is nobody.
pub type MavAddress = (u8, u8);

/// Nobody in control.
pub const NOBODY: MavAddress = (0, 0);

/// One gimbal setpoint: NaN means "not controlled" for that field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PitchYaw {
    /// Pitch angle, rad.
    pub pitch_rad: f64,
    /// Yaw angle, rad.
    pub yaw_rad: f64,
    /// Pitch rate, rad/s.
    pub pitch_rate_rad_s: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f64,
}

/// The gimbal manager with its device.
#[derive(Clone, Debug)]
pub struct GimbalManager {
    primary: MavAddress,
    secondary: MavAddress,
    pitch: Axis,
    yaw: Axis,
}

fn limits(a: &AxisConfig) -> AxisLimits {
    AxisLimits {
        min_rad: a.min_rad,
        max_rad: a.max_rad,
        max_rate_rad_s: a.max_rate_rad_s,
        max_accel_rad_s2: a.max_accel_rad_s2,
        lag_s: a.lag_time_constant_s,
        // A range of a full turn is a continuous axis (slip ring): it wraps at +-pi,
        // as an orbital rig's yaw must to go round the subject.
        wraps: a.max_rad - a.min_rad >= std::f64::consts::TAU - 1e-3,
    }
}

/// Decodes one configure parameter for the pair `current` of a sender.
fn configure_pair(
    sysid: f32,
    compid: f32,
    current: MavAddress,
    sender: MavAddress,
) -> Result<MavAddress, MavResult> {
    let code = |v: f32| -> Result<i32, MavResult> {
        if v.is_finite() && v.fract() == 0.0 && (-3.0..=255.0).contains(&v) {
            Ok(v as i32)
        } else {
            Err(MavResult::MAV_RESULT_DENIED)
        }
    };
    match (code(sysid)?, code(compid)?) {
        (-1, -1) => Ok(current),
        (-2, -2) => Ok(sender),
        (-3, -3) => Ok(if current == sender { NOBODY } else { current }),
        (s @ 0..=255, c @ 0..=255) => Ok((s as u8, c as u8)),
        _ => Err(MavResult::MAV_RESULT_DENIED),
    }
}

impl GimbalManager {
    /// A gimbal at its initial angles, nobody in control.
    pub fn new(cfg: &GimbalConfig) -> Self {
        Self {
            primary: NOBODY,
            secondary: NOBODY,
            pitch: Axis::new(limits(&cfg.pitch), cfg.pitch.initial_rad),
            yaw: Axis::new(limits(&cfg.yaw), cfg.yaw.initial_rad),
        }
    }

    /// The primary controller.
    pub fn primary(&self) -> MavAddress {
        self.primary
    }

    /// The secondary controller.
    pub fn secondary(&self) -> MavAddress {
        self.secondary
    }

    /// Whether anyone holds primary control.
    pub fn has_primary(&self) -> bool {
        self.primary != NOBODY
    }

    /// Whether `sender` is the primary controller.
    pub fn in_control(&self, sender: MavAddress) -> bool {
        self.primary != NOBODY && self.primary == sender
    }

    /// MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE from `sender` with params 1-4 (primary sysid,
    /// compid, secondary sysid, compid). Returns the result to acknowledge; on DENIED
    /// nothing changes.
    pub fn configure(&mut self, sender: MavAddress, params: [f32; 4]) -> MavResult {
        let primary = configure_pair(params[0], params[1], self.primary, sender);
        let secondary = configure_pair(params[2], params[3], self.secondary, sender);
        match (primary, secondary) {
            (Ok(p), Ok(s)) => {
                self.primary = p;
                self.secondary = s;
                MavResult::MAV_RESULT_ACCEPTED
            }
            (Err(e), _) | (_, Err(e)) => e,
        }
    }

    /// Applies a setpoint (the caller checked that its sender is in control). Per axis:
    /// an angle goes there (at no more than the rate, if that is set too); a rate
    /// alone turns; both NaN leaves the axis as it is.
    pub fn set_pitch_yaw(&mut self, sp: &PitchYaw) {
        for (axis, angle, rate) in [
            (&mut self.pitch, sp.pitch_rad, sp.pitch_rate_rad_s),
            (&mut self.yaw, sp.yaw_rad, sp.yaw_rate_rad_s),
        ] {
            if angle.is_finite() {
                let cap = if rate.is_finite() {
                    rate.abs()
                } else {
                    f64::INFINITY
                };
                axis.command(AxisCommand::Angle {
                    target_rad: angle,
                    max_rate_rad_s: cap,
                });
            } else if rate.is_finite() {
                axis.command(AxisCommand::Rate(rate));
            }
        }
    }

    /// Advances both axes by `dt` s.
    pub fn step(&mut self, dt: f64) {
        self.pitch.step(dt);
        self.yaw.step(dt);
    }

    /// The pitch axis.
    pub fn pitch(&self) -> &Axis {
        &self.pitch
    }

    /// The yaw axis.
    pub fn yaw(&self) -> &Axis {
        &self.yaw
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gimbal() -> GimbalManager {
        let axis = AxisConfig {
            min_rad: -1.0,
            max_rad: 1.0,
            max_rate_rad_s: 2.0,
            max_accel_rad_s2: 10.0,
            lag_time_constant_s: 0.02,
            initial_rad: 0.0,
        };
        GimbalManager::new(&GimbalConfig {
            pitch: axis,
            yaw: axis,
        })
    }

    const A: MavAddress = (1, 191);
    const B: MavAddress = (255, 190);

    #[test]
    fn configure_takes_releases_and_leaves_unchanged_as_the_spec_says() {
        let mut g = gimbal();
        assert!(!g.in_control(NOBODY), "nobody is never 'in control'");
        assert_eq!(
            g.configure(A, [1.0, 191.0, -1.0, -1.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(g.in_control(A) && !g.in_control(B));
        assert_eq!(
            g.configure(B, [-1.0, -1.0, -2.0, -2.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!((g.primary(), g.secondary()), (A, B));
        // B cannot release A's control with -3; A can.
        g.configure(B, [-3.0, -3.0, -1.0, -1.0]);
        assert!(g.in_control(A));
        g.configure(A, [-3.0, -3.0, -1.0, -1.0]);
        assert_eq!(g.primary(), NOBODY);
        assert_eq!(
            g.configure(B, [-2.0, -2.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!((g.primary(), g.secondary()), (B, NOBODY));
    }

    #[test]
    fn malformed_configure_params_are_denied_without_effect() {
        let mut g = gimbal();
        g.configure(A, [-2.0, -2.0, -1.0, -1.0]);
        for bad in [
            [f32::NAN, 1.0, -1.0, -1.0],
            [1.5, 1.0, -1.0, -1.0],
            [300.0, 1.0, -1.0, -1.0],
            [-2.0, 5.0, -1.0, -1.0],
        ] {
            assert_eq!(g.configure(B, bad), MavResult::MAV_RESULT_DENIED, "{bad:?}");
            assert_eq!(g.primary(), A);
        }
    }

    #[test]
    fn setpoints_move_only_the_axes_they_control() {
        let mut g = gimbal();
        g.set_pitch_yaw(&PitchYaw {
            pitch_rad: -0.5,
            yaw_rad: f64::NAN,
            pitch_rate_rad_s: f64::NAN,
            yaw_rate_rad_s: 0.4,
        });
        for _ in 0..400 {
            g.step(0.005);
        }
        assert!((g.pitch().angle() + 0.5).abs() < 1e-3);
        assert!((g.yaw().rate() - 0.4).abs() < 1e-9 && g.yaw().angle() > 0.7);
    }
}
