//! One rotary axis (a gimbal axis or a drone's heading): rate and acceleration limits,
//! a first-order servo lag on the commanded angle, hard stops or wrap-around, integrated
//! at a fixed step. Pure: no clock, no I/O.

use std::f64::consts::{PI, TAU};

/// Limits and response of an axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisLimits {
    /// Lowest angle, rad (ignored when the axis wraps).
    pub min_rad: f64,
    /// Highest angle, rad (ignored when the axis wraps).
    pub max_rad: f64,
    /// Largest rate, rad/s.
    pub max_rate_rad_s: f64,
    /// Largest acceleration, rad/s^2.
    pub max_accel_rad_s2: f64,
    /// First-order lag of the commanded angle, s (0: none).
    pub lag_s: f64,
    /// Whether the angle wraps at +-pi (a heading) instead of stopping at min/max.
    pub wraps: bool,
}

/// What the axis is asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AxisCommand {
    /// Go to an angle (rad) at no more than a rate (rad/s; the axis limit caps it).
    Angle {
        /// Target angle, rad.
        target_rad: f64,
        /// Rate cap, rad/s (infinite: the axis limit).
        max_rate_rad_s: f64,
    },
    /// Turn at a rate, rad/s, until a stop or a new command.
    Rate(f64),
}

/// The state of one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axis {
    limits: AxisLimits,
    angle: f64,
    rate: f64,
    /// The lagged reference the axis servo tracks.
    reference: f64,
    command: AxisCommand,
}

/// `a - b` wrapped into (-pi, pi].
pub fn wrapped_difference(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(TAU);
    if d > PI { d - TAU } else { d }
}

impl Axis {
    /// An axis at rest at `initial_rad`, holding it.
    pub fn new(limits: AxisLimits, initial_rad: f64) -> Self {
        Self {
            limits,
            angle: initial_rad,
            rate: 0.0,
            reference: initial_rad,
            command: AxisCommand::Angle {
                target_rad: initial_rad,
                max_rate_rad_s: f64::INFINITY,
            },
        }
    }

    /// Current angle, rad.
    pub fn angle(&self) -> f64 {
        self.angle
    }

    /// Current rate, rad/s.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// Replaces the command. Non-finite values are ignored (the previous command stays);
    /// angle targets beyond the stops are clamped to them (the hardware cannot go there).
    pub fn command(&mut self, command: AxisCommand) {
        match command {
            AxisCommand::Angle {
                target_rad,
                max_rate_rad_s,
            } if target_rad.is_finite() && !max_rate_rad_s.is_nan() => {
                let target_rad = if self.limits.wraps {
                    wrapped_difference(target_rad, 0.0)
                } else {
                    target_rad.clamp(self.limits.min_rad, self.limits.max_rad)
                };
                self.command = AxisCommand::Angle {
                    target_rad,
                    max_rate_rad_s: max_rate_rad_s.abs(),
                };
            }
            AxisCommand::Rate(rate) if rate.is_finite() => {
                self.command = AxisCommand::Rate(rate);
            }
            _ => {}
        }
    }

    /// Stops the axis where it is (decelerating within the limits).
    pub fn hold(&mut self) {
        self.command = AxisCommand::Angle {
            target_rad: self.angle,
            max_rate_rad_s: f64::INFINITY,
        };
        self.reference = self.angle;
    }

    /// Advances by `dt` seconds (> 0).
    pub fn step(&mut self, dt: f64) {
        let l = self.limits;
        let desired_rate = match self.command {
            AxisCommand::Angle {
                target_rad,
                max_rate_rad_s,
            } => {
                let alpha = if l.lag_s > 0.0 {
                    1.0 - (-dt / l.lag_s).exp()
                } else {
                    1.0
                };
                self.reference += alpha * self.difference(target_rad, self.reference);
                if l.wraps {
                    self.reference = wrapped_difference(self.reference, 0.0);
                }
                let error = self.difference(self.reference, self.angle);
                // Fastest approach that can still brake to rest at the reference with
                // this integrator (v_n = n a dt covers a dt^2 n (n + 1) / 2 while
                // braking), and no faster than closing the error in one step.
                let a_dt = l.max_accel_rad_s2 * dt;
                let braking = a_dt * ((0.25 + 2.0 * error.abs() / (a_dt * dt)).sqrt() - 0.5);
                let speed = l
                    .max_rate_rad_s
                    .min(max_rate_rad_s)
                    .min(braking)
                    .min(error.abs() / dt);
                speed.copysign(error)
            }
            AxisCommand::Rate(rate) => {
                self.reference = self.angle;
                rate.clamp(-l.max_rate_rad_s, l.max_rate_rad_s)
            }
        };
        let accel =
            ((desired_rate - self.rate) / dt).clamp(-l.max_accel_rad_s2, l.max_accel_rad_s2);
        self.rate += accel * dt;
        self.angle += self.rate * dt;
        if l.wraps {
            self.angle = wrapped_difference(self.angle, 0.0);
        } else if self.angle >= l.max_rad {
            self.angle = l.max_rad;
            self.rate = self.rate.min(0.0);
        } else if self.angle <= l.min_rad {
            self.angle = l.min_rad;
            self.rate = self.rate.max(0.0);
        }
    }

    fn difference(&self, a: f64, b: f64) -> f64 {
        if self.limits.wraps {
            wrapped_difference(a, b)
        } else {
            a - b
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: AxisLimits = AxisLimits {
        min_rad: -1.0,
        max_rad: 1.0,
        max_rate_rad_s: 1.0,
        max_accel_rad_s2: 4.0,
        lag_s: 0.03,
        wraps: false,
    };
    const DT: f64 = 0.005;

    fn run(axis: &mut Axis, seconds: f64, mut each: impl FnMut(&Axis)) {
        for _ in 0..(seconds / DT).round() as usize {
            axis.step(DT);
            each(axis);
        }
    }

    #[test]
    fn angle_command_converges_within_rate_and_acceleration_limits() {
        let mut a = Axis::new(LIMITS, -0.5);
        a.command(AxisCommand::Angle {
            target_rad: 0.8,
            max_rate_rad_s: f64::INFINITY,
        });
        let mut last_rate = 0.0;
        run(&mut a, 3.0, |a| {
            assert!(a.rate().abs() <= 1.0 + 1e-12, "rate {}", a.rate());
            assert!(((a.rate() - last_rate) / DT).abs() <= 4.0 + 1e-9);
            assert!(a.angle() <= 0.8 + 1e-3, "overshoot {}", a.angle());
            last_rate = a.rate();
        });
        assert!((a.angle() - 0.8).abs() < 1e-3, "{}", a.angle());
        assert!(a.rate().abs() < 1e-2);
        // 1.3 rad at 1 rad/s takes at least 1.3 s: half-way at 0.5 s is impossible.
        let mut b = Axis::new(LIMITS, -0.5);
        b.command(AxisCommand::Angle {
            target_rad: 0.8,
            max_rate_rad_s: f64::INFINITY,
        });
        run(&mut b, 0.5, |_| {});
        assert!(b.angle() < 0.15, "{}", b.angle());
    }

    #[test]
    fn targets_beyond_the_stops_end_at_the_stop_and_rates_stop_there_too() {
        let mut a = Axis::new(LIMITS, 0.0);
        a.command(AxisCommand::Angle {
            target_rad: 5.0,
            max_rate_rad_s: f64::INFINITY,
        });
        run(&mut a, 4.0, |a| assert!(a.angle() <= 1.0));
        assert!((a.angle() - 1.0).abs() < 1e-3);
        a.command(AxisCommand::Rate(-3.0));
        run(&mut a, 4.0, |a| {
            assert!(a.angle() >= -1.0 && a.rate().abs() <= 1.0 + 1e-12)
        });
        assert_eq!((a.angle(), a.rate()), (-1.0, 0.0));
    }

    #[test]
    fn non_finite_commands_are_ignored_and_hold_stops() {
        let mut a = Axis::new(LIMITS, 0.2);
        a.command(AxisCommand::Angle {
            target_rad: f64::NAN,
            max_rate_rad_s: 1.0,
        });
        a.command(AxisCommand::Rate(f64::INFINITY));
        run(&mut a, 1.0, |_| {});
        assert!((a.angle() - 0.2).abs() < 1e-12);
        a.command(AxisCommand::Rate(0.5));
        run(&mut a, 0.5, |_| {});
        a.hold();
        let stopped_from = a.angle();
        run(&mut a, 1.0, |_| {});
        assert!(a.rate().abs() < 1e-3 && (a.angle() - stopped_from).abs() < 0.05);
    }

    #[test]
    fn a_wrapping_axis_takes_the_short_way_round() {
        let limits = AxisLimits {
            wraps: true,
            ..LIMITS
        };
        let mut a = Axis::new(limits, 3.0);
        a.command(AxisCommand::Angle {
            target_rad: -3.0,
            max_rate_rad_s: f64::INFINITY,
        });
        run(&mut a, 2.0, |a| {
            assert!(a.angle().abs() > 2.9, "went the long way: {}", a.angle())
        });
        assert!(wrapped_difference(a.angle(), -3.0).abs() < 1e-3);
        assert!((wrapped_difference(0.1, -0.1) - 0.2).abs() < 1e-12);
        assert!((wrapped_difference(3.1, -3.1) + (TAU - 6.2)).abs() < 1e-12);
    }

    #[test]
    fn rate_capped_angle_commands_are_slower() {
        let mut a = Axis::new(LIMITS, 0.0);
        a.command(AxisCommand::Angle {
            target_rad: 1.0,
            max_rate_rad_s: 0.25,
        });
        run(&mut a, 1.0, |a| assert!(a.rate() <= 0.25 + 1e-12));
        assert!(a.angle() < 0.26);
    }
}
