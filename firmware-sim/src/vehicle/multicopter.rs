//! A multicopter as PX4 flies it in position control: a point mass with speed and
//! acceleration limits tracking position / velocity / yaw setpoints (velocity and
//! acceleration as feed-forward of the position), the OFFBOARD mode
//! rules (a setpoint stream of more than 2 Hz for 1 s before the switch) and the
//! offboard-loss failsafe (Hold where it happened after COM_OF_LOSS_T without
//! setpoints). The body stays level (roll = pitch = 0). Pure: time is passed in.

use crate::config::DroneConfig;
use crate::vehicle::axis::{Axis, AxisCommand, AxisLimits};
use active_pose::io::mavlink::px4;
use mavlink::dialects::common::MavResult;
use nalgebra::Vector3;

/// A setpoint gap longer than this ends a stream (PX4: "more than 2 Hz").
const STREAM_MAX_GAP_NS: u64 = 500_000_000;

/// How long a stream must have run before OFFBOARD is granted.
const STREAM_MIN_AGE_NS: u64 = 1_000_000_000;

/// MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air.
const FORCE_DISARM_MAGIC: f32 = 21196.0;

/// One decoded SET_POSITION_TARGET_LOCAL_NED; `None` for ignored fields.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionTarget {
    /// Position, m, local NED.
    pub position_ned_m: Option<Vector3<f64>>,
    /// Velocity (feed-forward when a position is set), m/s, local NED.
    pub velocity_ned_m_s: Option<Vector3<f64>>,
    /// Acceleration feed-forward, m/s², local NED.
    pub acceleration_ned_m_s2: Option<Vector3<f64>>,
    /// Heading, rad.
    pub yaw_rad: Option<f64>,
    /// Heading rate, rad/s (used when no heading is set).
    pub yaw_rate_rad_s: Option<f64>,
}

/// The flight mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FlightMode {
    /// AUTO_LOITER: hold a position (start-up, a commanded Hold, or the failsafe).
    Hold(Vector3<f64>),
    /// OFFBOARD: follow the latest setpoint.
    Offboard,
}

/// What a step did that the protocol layer should announce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepEvent {
    /// Nothing worth announcing.
    None,
    /// The offboard-loss failsafe just engaged.
    OffboardLost,
}

/// The multicopter.
#[derive(Clone, Debug)]
pub struct Multicopter {
    cfg: DroneConfig,
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    yaw: Axis,
    armed: bool,
    mode: FlightMode,
    failsafe: bool,
    setpoint: Option<PositionTarget>,
    stream_start_ns: u64,
    last_setpoint_ns: Option<u64>,
    failsafe_events: u64,
}

impl Multicopter {
    /// A multicopter at the configured start, in Hold, armed if the config says so.
    pub fn new(cfg: &DroneConfig) -> Self {
        let position = Vector3::from(cfg.initial_position_ned_m);
        let yaw_limits = AxisLimits {
            min_rad: -std::f64::consts::PI,
            max_rad: std::f64::consts::PI,
            max_rate_rad_s: cfg.yaw.max_rate_rad_s,
            max_accel_rad_s2: cfg.yaw.max_accel_rad_s2,
            lag_s: cfg.yaw.lag_time_constant_s,
            wraps: true,
        };
        Self {
            cfg: cfg.clone(),
            position,
            velocity: Vector3::zeros(),
            yaw: Axis::new(yaw_limits, cfg.initial_yaw_rad),
            armed: cfg.start_armed,
            mode: FlightMode::Hold(position),
            failsafe: false,
            setpoint: None,
            stream_start_ns: 0,
            last_setpoint_ns: None,
            failsafe_events: 0,
        }
    }

    /// Position, m, local NED.
    pub fn position(&self) -> Vector3<f64> {
        self.position
    }

    /// Velocity, m/s, local NED.
    pub fn velocity(&self) -> Vector3<f64> {
        self.velocity
    }

    /// The heading axis.
    pub fn yaw(&self) -> &Axis {
        &self.yaw
    }

    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The flight mode.
    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    /// Whether the offboard-loss failsafe holds the vehicle (until OFFBOARD is entered
    /// again).
    pub fn failsafe(&self) -> bool {
        self.failsafe
    }

    /// How many times the failsafe engaged.
    pub fn failsafe_events(&self) -> u64 {
        self.failsafe_events
    }

    /// PX4 `custom_mode` of the current mode.
    pub fn custom_mode(&self) -> u32 {
        match self.mode {
            FlightMode::Offboard => px4::custom_mode(px4::MAIN_MODE_OFFBOARD, 0),
            FlightMode::Hold(_) => px4::custom_mode(px4::MAIN_MODE_AUTO, px4::SUB_MODE_AUTO_LOITER),
        }
    }

    /// Takes a valid setpoint (the caller dropped invalid ones) received at `now_ns`.
    pub fn on_setpoint(&mut self, target: PositionTarget, now_ns: u64) {
        let gap = self.last_setpoint_ns.map(|t| now_ns.saturating_sub(t));
        if gap.is_none_or(|g| g > STREAM_MAX_GAP_NS) {
            self.stream_start_ns = now_ns;
        }
        self.last_setpoint_ns = Some(now_ns);
        self.setpoint = Some(target);
        if let (FlightMode::Offboard, Some(yaw)) = (self.mode, target.yaw_rad) {
            self.yaw.command(AxisCommand::Angle {
                target_rad: yaw,
                max_rate_rad_s: f64::INFINITY,
            });
        } else if let (FlightMode::Offboard, Some(rate)) = (self.mode, target.yaw_rate_rad_s) {
            self.yaw.command(AxisCommand::Rate(rate));
        }
    }

    /// Whether the setpoint stream satisfies PX4's rule for entering OFFBOARD at `now_ns`.
    pub fn stream_ok(&self, now_ns: u64) -> bool {
        self.last_setpoint_ns.is_some_and(|last| {
            now_ns.saturating_sub(last) <= STREAM_MAX_GAP_NS
                && now_ns.saturating_sub(self.stream_start_ns) >= STREAM_MIN_AGE_NS
        })
    }

    /// MAV_CMD_DO_SET_MODE with PX4 custom main and sub mode.
    pub fn set_mode(&mut self, main: u8, sub: u8, now_ns: u64) -> MavResult {
        match (main, sub) {
            (px4::MAIN_MODE_OFFBOARD, _) => {
                if !self.stream_ok(now_ns) {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                self.mode = FlightMode::Offboard;
                self.failsafe = false;
                if let Some(yaw) = self.setpoint.and_then(|s| s.yaw_rad) {
                    self.yaw.command(AxisCommand::Angle {
                        target_rad: yaw,
                        max_rate_rad_s: f64::INFINITY,
                    });
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            (px4::MAIN_MODE_AUTO, px4::SUB_MODE_AUTO_LOITER) | (px4::MAIN_MODE_POSCTL, _) => {
                self.enter_hold();
                self.failsafe = false;
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// MAV_CMD_COMPONENT_ARM_DISARM: arming always works; disarming in the air (more
    /// than 0.2 m up) needs the force value 21196 in param2.
    pub fn arm_disarm(&mut self, arm: bool, param2: f32) -> MavResult {
        if !arm && self.position.z < -0.2 && param2 != FORCE_DISARM_MAGIC {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = arm;
        if arm {
            self.enter_hold();
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn enter_hold(&mut self) {
        self.mode = FlightMode::Hold(self.position);
        self.yaw.hold();
    }

    /// Advances by `dt` s to `now_ns`: failsafe check, then the position and velocity
    /// loops with the speed and acceleration limits, then the heading.
    pub fn step(&mut self, dt: f64, now_ns: u64) -> StepEvent {
        let mut event = StepEvent::None;
        let loss_ns = (self.cfg.offboard_loss_timeout_s * 1e9) as u64;
        let lost = self
            .last_setpoint_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > loss_ns);
        if self.mode == FlightMode::Offboard && lost {
            self.enter_hold();
            self.failsafe = true;
            self.failsafe_events += 1;
            event = StepEvent::OffboardLost;
        }
        if !self.armed {
            self.velocity = Vector3::zeros();
            return event;
        }
        let (target_position, feed_forward, accel_feed_forward) = match (self.mode, self.setpoint) {
            (FlightMode::Offboard, Some(sp)) => (
                sp.position_ned_m,
                sp.velocity_ned_m_s.unwrap_or_default(),
                sp.acceleration_ned_m_s2.unwrap_or_default(),
            ),
            (FlightMode::Hold(p), _) => (Some(p), Vector3::zeros(), Vector3::zeros()),
            // Not reachable (OFFBOARD needs a setpoint stream); hold where it is.
            (FlightMode::Offboard, None) => {
                (Some(self.position), Vector3::zeros(), Vector3::zeros())
            }
        };
        let mut desired_velocity = feed_forward;
        if let Some(p) = target_position {
            desired_velocity += self.cfg.position_gain_1_s * (p - self.position);
        }
        let speed = desired_velocity.norm();
        if speed > self.cfg.max_speed_m_s {
            desired_velocity *= self.cfg.max_speed_m_s / speed;
        }
        let mut accel =
            accel_feed_forward + self.cfg.velocity_gain_1_s * (desired_velocity - self.velocity);
        let a = accel.norm();
        if a > self.cfg.max_accel_m_s2 {
            accel *= self.cfg.max_accel_m_s2 / a;
        }
        self.velocity += accel * dt;
        self.position += self.velocity * dt;
        if self.position.z > 0.0 {
            // The ground.
            self.position.z = 0.0;
            self.velocity.z = self.velocity.z.min(0.0);
        }
        self.yaw.step(dt);
        event
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::YawConfig;

    const MS: u64 = 1_000_000;
    const DT: f64 = 0.005;

    fn drone() -> Multicopter {
        Multicopter::new(&DroneConfig {
            max_speed_m_s: 5.0,
            max_accel_m_s2: 3.0,
            position_gain_1_s: 1.5,
            velocity_gain_1_s: 4.0,
            offboard_loss_timeout_s: 1.0,
            start_armed: true,
            initial_position_ned_m: [0.0, 0.0, -3.0],
            initial_yaw_rad: 0.0,
            yaw: YawConfig {
                max_rate_rad_s: 1.5,
                max_accel_rad_s2: 4.0,
                lag_time_constant_s: 0.05,
            },
        })
    }

    fn target(x: f64, vx: f64) -> PositionTarget {
        PositionTarget {
            position_ned_m: Some(Vector3::new(x, 0.0, -3.0)),
            velocity_ned_m_s: Some(Vector3::new(vx, 0.0, 0.0)),
            acceleration_ned_m_s2: None,
            yaw_rad: Some(0.5),
            yaw_rate_rad_s: None,
        }
    }

    /// Runs `ms` milliseconds from `t`, streaming `sp` every 100 ms when given.
    fn fly(
        d: &mut Multicopter,
        t: &mut u64,
        ms: u64,
        sp: Option<PositionTarget>,
    ) -> Vec<StepEvent> {
        let mut events = Vec::new();
        for _ in 0..ms / 5 {
            *t += 5 * MS;
            if let Some(sp) = sp
                && (*t / MS).is_multiple_of(100)
            {
                d.on_setpoint(sp, *t);
            }
            events.push(d.step(DT, *t));
        }
        events
    }

    #[test]
    fn offboard_needs_one_second_of_stream_then_converges_within_limits() {
        let (mut d, mut t) = (drone(), 0);
        assert_eq!(
            d.set_mode(6, 0, t),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        fly(&mut d, &mut t, 500, Some(target(4.0, 0.0)));
        assert_eq!(
            d.set_mode(6, 0, t),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert_eq!(
            d.position(),
            Vector3::new(0.0, 0.0, -3.0),
            "Hold ignores setpoints"
        );
        fly(&mut d, &mut t, 600, Some(target(4.0, 0.0)));
        assert_eq!(d.set_mode(6, 0, t), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(px4::main_mode(d.custom_mode()), px4::MAIN_MODE_OFFBOARD);
        let mut max_speed: f64 = 0.0;
        for _ in 0..80 {
            fly(&mut d, &mut t, 100, Some(target(4.0, 0.0)));
            max_speed = max_speed.max(d.velocity().norm());
        }
        assert!(
            (d.position() - Vector3::new(4.0, 0.0, -3.0)).norm() < 0.01,
            "{}",
            d.position()
        );
        assert!(max_speed <= 5.0 + 1e-9);
        assert!((d.yaw().angle() - 0.5).abs() < 1e-3);
    }

    #[test]
    fn losing_the_stream_in_offboard_holds_instead_of_flying_on() {
        let (mut d, mut t) = (drone(), 0);
        fly(&mut d, &mut t, 1200, Some(target(0.0, 0.0)));
        assert_eq!(d.set_mode(6, 0, t), MavResult::MAV_RESULT_ACCEPTED);
        // A moving setpoint: 2 m/s along x.
        for i in 0..30 {
            let x = 0.2 * f64::from(i);
            fly(&mut d, &mut t, 100, Some(target(x, 2.0)));
        }
        assert!(d.velocity().x > 1.5);
        let events = fly(&mut d, &mut t, 1100, None);
        assert_eq!(
            events
                .iter()
                .filter(|e| **e == StepEvent::OffboardLost)
                .count(),
            1
        );
        assert!(d.failsafe() && matches!(d.mode(), FlightMode::Hold(_)));
        fly(&mut d, &mut t, 5000, None);
        let held = d.position();
        fly(&mut d, &mut t, 3000, None);
        assert!(d.velocity().norm() < 0.01 && (d.position() - held).norm() < 0.01);
        assert!(
            held.x < 6.0 + 2.0 + 1.5,
            "it stopped instead of flying on: {held}"
        );
        assert_eq!(d.failsafe_events(), 1);
    }

    /// The largest distance from a setpoint stream (every 10 ms) of constant acceleration
    /// along x, 1 m/s² from rest for 2 s, with or without its acceleration feed-forward,
    /// each setpoint compared with the position when it arrives.
    fn tracking_error(feed_forward: bool) -> f64 {
        let (mut d, mut t) = (drone(), 0);
        fly(&mut d, &mut t, 1200, Some(target(0.0, 0.0)));
        assert_eq!(d.set_mode(6, 0, t), MavResult::MAV_RESULT_ACCEPTED);
        let mut worst: f64 = 0.0;
        for i in 1..=200 {
            let s = f64::from(i) * 0.01;
            let sp = PositionTarget {
                acceleration_ned_m_s2: feed_forward.then(|| Vector3::new(1.0, 0.0, 0.0)),
                ..target(0.5 * s * s, s)
            };
            d.on_setpoint(sp, t);
            worst = worst.max((d.position() - sp.position_ned_m.unwrap()).norm());
            for _ in 0..2 {
                t += 5 * MS;
                d.step(DT, t);
            }
        }
        worst
    }

    #[test]
    fn acceleration_feed_forward_lets_it_track_a_trajectory_within_its_limits() {
        let (with, without) = (tracking_error(true), tracking_error(false));
        assert!(with < 0.01, "{with} m behind with the feed-forward");
        assert!(without > 0.1, "{without} m behind without it");
    }

    #[test]
    fn disarming_in_the_air_needs_force() {
        let mut d = drone();
        assert_eq!(d.arm_disarm(false, 0.0), MavResult::MAV_RESULT_DENIED);
        assert_eq!(d.arm_disarm(false, 21196.0), MavResult::MAV_RESULT_ACCEPTED);
        assert!(!d.armed());
        assert_eq!(d.set_mode(1, 0, 0), MavResult::MAV_RESULT_UNSUPPORTED);
    }
}
