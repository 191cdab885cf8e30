//! The vehicle sides of the control loop over MAVLink: the gimbal (orbital rig) and the
//! drone flying the orbit in offboard mode, with the drone's offboard watch; both tell
//! a ground station of the loop's failsafes (STATUSTEXT).

use crate::platform::clock::LoopNs;

/// The gimbal (orbital rig) over MAVLink gimbal protocol v2: telemetry from
/// GIMBAL_DEVICE_ATTITUDE_STATUS, setpoints as GIMBAL_MANAGER_SET_PITCHYAW angles,
/// our HEARTBEAT at 1 Hz. Azimuth is the yaw axis, elevation the pitch axis.
pub struct MavlinkGimbal {
    link: crate::io::mavlink::MavlinkLink,
    state: crate::io::mavlink::VehicleState,
    heartbeat_timeout_ns: u64,
    next_heartbeat_ns: u64,
    refused: u64,
    send_errors: u64,
    keep_control: bool,
    next_take_ns: u64,
    control_retakes: u64,
}

impl MavlinkGimbal {
    /// Wraps an open link.
    pub fn new(link: crate::io::mavlink::MavlinkLink) -> Self {
        let state = crate::io::mavlink::VehicleState::new(link.ids());
        let heartbeat_timeout_ns = link.config().heartbeat_timeout_ns();
        Self {
            link,
            state,
            heartbeat_timeout_ns,
            next_heartbeat_ns: 0,
            refused: 0,
            send_errors: 0,
            keep_control: false,
            next_take_ns: 0,
            control_retakes: 0,
        }
    }

    /// While on, gimbal control is taken again when the vehicle is alive and reports
    /// nobody in control (it rebooted, or dropped us), at most once a second. Control
    /// another client holds is left alone. Turn it off before releasing control.
    pub fn keep_control(&mut self, on: bool) {
        self.keep_control = on;
    }

    /// How many times control was taken again ([`Self::keep_control`]).
    pub fn control_retakes(&self) -> u64 {
        self.control_retakes
    }

    /// The vehicle state as last polled.
    pub fn state(&self) -> &crate::io::mavlink::VehicleState {
        &self.state
    }

    /// Commands the gimbal manager at `component` and takes its status and limits.
    pub fn use_gimbal_manager(&mut self, component: u8) {
        self.link.use_gimbal_manager(component);
        self.state.use_gimbal_manager(component);
    }

    /// The link (for start-up and shutdown commands outside the loop).
    pub fn link_mut(&mut self) -> &mut crate::io::mavlink::MavlinkLink {
        &mut self.link
    }

    /// Setpoints refused before sending (outside the gimbal manager's limits or NaN).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Setpoints the socket did not take.
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }

    /// Tells a ground station `text` at `severity` (STATUSTEXT; outside the loop too).
    pub fn status_text(&mut self, severity: mavlink::dialects::common::MavSeverity, text: &str) {
        if self.link.send_status_text(severity, text).is_err() {
            self.send_errors += 1;
        }
    }

    /// Whether the vehicle's heartbeat is fresh and it reports us in gimbal control.
    fn alive(&self, now_ns: u64) -> bool {
        self.state.vehicle_alive(now_ns, self.heartbeat_timeout_ns)
            && self.state.in_gimbal_control()
    }

    /// Polls the link and sends the heartbeat when due (also usable outside the loop).
    pub fn service(&mut self, now_ns: u64) {
        self.link.poll(now_ns, &mut self.state);
        if now_ns >= self.next_heartbeat_ns {
            if self.link.send_heartbeat().is_err() {
                self.send_errors += 1;
            }
            self.next_heartbeat_ns = now_ns + 1_000_000_000;
        }
        if self.keep_control
            && now_ns >= self.next_take_ns
            && self.state.gimbal_control_free()
            && self.state.vehicle_alive(now_ns, self.heartbeat_timeout_ns)
        {
            if self.link.take_gimbal_control().is_err() {
                self.send_errors += 1;
            }
            self.control_retakes += 1;
            self.next_take_ns = now_ns + 1_000_000_000;
            tracing::warn!("the gimbal reports nobody in control: taking control again");
        }
    }
}

impl crate::rt::control_loop::VehicleIo for MavlinkGimbal {
    fn sent_sequence(&self) -> Option<u8> {
        self.link.last_sequence()
    }

    fn poll(&mut self, now: LoopNs) -> crate::rt::control_loop::Telemetry {
        let now_ns = now.get();
        self.service(now_ns);
        let att = self.state.gimbal_attitude;
        crate::rt::control_loop::Telemetry {
            angles: att.map(|a| crate::algo::motion::angles_from_gimbal(a.yaw_rad, a.pitch_rad)),
            rates: att.map_or([0.0; 2], |a| [a.yaw_rate_rad_s, a.pitch_rate_rad_s]),
            alive: self.alive(now_ns),
            following: self.alive(now_ns),
        }
    }

    fn send(&mut self, _now: LoopNs, sp: &crate::rt::control_loop::OrbitSetpoint) -> bool {
        let (yaw, pitch) = crate::algo::motion::gimbal_angles(sp.angles);
        let within = self.state.gimbal_manager.is_some_and(|g| {
            (g.pitch_min_rad..=g.pitch_max_rad).contains(&pitch)
                && (g.yaw_min_rad..=g.yaw_max_rad).contains(&yaw)
        });
        if !within {
            self.refused += 1;
            if self.refused <= 3 {
                tracing::warn!(yaw, pitch, limits = ?self.state.gimbal_manager, "setpoint outside the gimbal manager's limits: not sent");
            }
            return false;
        }
        if self.link.send_gimbal_pitch_yaw(pitch, yaw).is_err() {
            self.send_errors += 1;
            return false;
        }
        true
    }

    fn failsafe(&mut self, _now: LoopNs, notice: crate::rt::control_loop::FailsafeNotice) {
        let (severity, text) = crate::io::mavlink::failsafe_text(notice);
        self.status_text(severity, text);
    }
}

/// The drone over MAVLink: it flies the orbit around the subject centre in offboard
/// mode. Telemetry is LOCAL_POSITION_NED turned into orbit angles. Setpoints are
/// SET_POSITION_TARGET_LOCAL_NED (position, velocity and acceleration, yaw facing the
/// subject) and a gimbal pitch that keeps the subject centred. Every setpoint passes the
/// geofence and the speed limit first, or is refused and counted.
pub struct MavlinkDrone {
    gimbal: MavlinkGimbal,
    orbit: crate::algo::motion::Orbit,
    fence: crate::algo::motion::Geofence,
    max_speed_m_s: f64,
    reenter_offboard: bool,
    offboard: OffboardCounters,
    /// Offboard in the last heartbeat seen.
    was_offboard: bool,
    /// Requests left for the current loss; `None` while in offboard.
    requests_left: Option<u32>,
    next_request_ns: u64,
}

/// What the drone's offboard watch saw in flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct OffboardCounters {
    /// Times a heartbeat showed the drone out of offboard after one showed it in.
    pub losses: u64,
    /// Requests to enter offboard again (`[motion] reenter_offboard`).
    pub reentry_requests: u64,
    /// Times the drone was back in offboard after a loss.
    pub reentries: u64,
}

/// Requests to enter offboard again per loss of it.
const REENTRY_REQUESTS: u32 = 3;
/// Setpoint stream before the first request (PX4 needs more than 1 s of it), ns.
const REENTRY_STREAM_NS: u64 = 1_500_000_000;
/// Between requests, ns.
const REENTRY_RETRY_NS: u64 = 2_000_000_000;

/// Whether a PX4 `custom_mode` is AUTO LOITER (Hold), the mode the offboard-loss
/// failsafe of a multicopter switches to. A pilot's own modes (MANUAL, POSCTL, ...)
/// are not.
fn is_failsafe_hold(custom_mode: u32) -> bool {
    use crate::io::mavlink::px4;
    px4::main_mode(custom_mode) == px4::MAIN_MODE_AUTO
        && px4::sub_mode(custom_mode) == px4::SUB_MODE_AUTO_LOITER
}

impl MavlinkDrone {
    /// The drone on a link already wrapped (and handshaken) as a [`MavlinkGimbal`].
    pub fn new(
        gimbal: MavlinkGimbal,
        orbit: crate::algo::motion::Orbit,
        fence: crate::algo::motion::Geofence,
        max_speed_m_s: f64,
    ) -> Self {
        Self {
            gimbal,
            orbit,
            fence,
            max_speed_m_s,
            reenter_offboard: false,
            offboard: OffboardCounters::default(),
            was_offboard: false,
            requests_left: None,
            next_request_ns: 0,
        }
    }

    /// While on, a drone the offboard-loss failsafe put in Hold (armed, AUTO LOITER)
    /// is asked to enter offboard again: after 1.5 s of setpoint stream, then every
    /// 2 s, at most 3 times per loss. Only with the config's `reenter_offboard`.
    pub fn reenter_offboard(&mut self, on: bool) {
        self.reenter_offboard = on;
    }

    /// Tells the offboard watch that a heartbeat showed the drone in offboard (at
    /// start-up, before the loop polls): a heartbeat out of it after this is a loss.
    pub fn entered_offboard(&mut self) {
        self.was_offboard = true;
    }

    /// Offboard losses and re-entries seen so far.
    pub fn offboard_counters(&self) -> OffboardCounters {
        self.offboard
    }

    /// Follows the mode in the fresh heartbeat `hb`: counts losses and re-entries of
    /// offboard and asks for it again when allowed.
    fn watch_offboard(&mut self, now_ns: u64, hb: crate::io::mavlink::Heartbeat) {
        let offboard = hb.is_px4_offboard();
        match (self.was_offboard, offboard) {
            (true, false) => {
                self.offboard.losses += 1;
                self.requests_left = Some(REENTRY_REQUESTS);
                self.next_request_ns = now_ns + REENTRY_STREAM_NS;
                tracing::warn!(
                    main_mode = crate::io::mavlink::px4::main_mode(hb.custom_mode),
                    sub_mode = crate::io::mavlink::px4::sub_mode(hb.custom_mode),
                    armed = hb.armed(),
                    reenter = self.reenter_offboard,
                    "the drone left offboard mode; setpoints keep streaming from where it is"
                );
            }
            (false, true) if self.requests_left.is_some() => {
                self.offboard.reentries += 1;
                self.requests_left = None;
                tracing::info!("the drone is in offboard mode again");
            }
            _ => {}
        }
        self.was_offboard = offboard;
        if let Some(left) = self.requests_left.as_mut().filter(|n| **n > 0)
            && self.reenter_offboard
            && hb.armed()
            && is_failsafe_hold(hb.custom_mode)
            && now_ns >= self.next_request_ns
        {
            *left -= 1;
            self.offboard.reentry_requests += 1;
            self.next_request_ns = now_ns + REENTRY_RETRY_NS;
            if self.gimbal.link.set_offboard_mode().is_err() {
                self.gimbal.send_errors += 1;
            }
            if *left == 0 {
                tracing::error!(
                    "asked {REENTRY_REQUESTS} times to enter offboard again; asking no more until it does"
                );
            }
        }
    }

    /// The shared MAVLink side (state, link, counters).
    pub fn mavlink(&mut self) -> &mut MavlinkGimbal {
        &mut self.gimbal
    }

    /// The orbit flown.
    pub fn orbit(&self) -> &crate::algo::motion::Orbit {
        &self.orbit
    }

    /// Checks and sends the setpoint for the orbit angles, rates and accelerations of
    /// `at`; false if refused or not sent.
    pub fn send_orbit(&mut self, now_ns: u64, at: &crate::algo::motion::MotionState) -> bool {
        let sp = self.orbit.setpoint(at.angles, at.rates, at.accelerations);
        let ok = self.fence.check(&sp, self.orbit.centre_ned).is_ok()
            && crate::algo::motion::check_speed(&sp, self.max_speed_m_s).is_ok();
        if !ok {
            self.gimbal.refused += 1;
            if self.gimbal.refused <= 3 {
                tracing::warn!(
                    ?sp,
                    "drone setpoint outside the geofence or speed limit: not sent"
                );
            }
            return false;
        }
        let target = crate::io::mavlink::PositionTarget {
            position_ned_m: sp.position_ned.into(),
            velocity_ned_m_s: sp.velocity_ned.into(),
            acceleration_ned_m_s2: sp.acceleration_ned.into(),
            yaw_rad: sp.yaw,
        };
        let sent = self
            .gimbal
            .link
            .send_position_target(now_ns, &target)
            .is_ok();
        // The gimbal pitch keeps the subject centred; yaw is the vehicle's.
        let pitched = self
            .gimbal
            .link
            .send_gimbal_pitch_yaw(sp.gimbal_pitch, 0.0)
            .is_ok();
        if !(sent && pitched) {
            self.gimbal.send_errors += 1;
        }
        sent
    }
}

impl crate::rt::control_loop::VehicleIo for MavlinkDrone {
    fn poll(&mut self, now: LoopNs) -> crate::rt::control_loop::Telemetry {
        let now_ns = now.get();
        self.gimbal.service(now_ns);
        let fresh = self
            .gimbal
            .state
            .vehicle_alive(now_ns, self.gimbal.heartbeat_timeout_ns);
        let hb = self.gimbal.state.autopilot_heartbeat.filter(|_| fresh);
        if let Some(hb) = hb {
            self.watch_offboard(now_ns, hb);
        }
        // Armed and out of offboard (a failsafe, or a pilot's takeover), the drone still
        // gets the stream: PX4 ignores it there, and needs it to enter offboard again.
        let alive = hb.is_some_and(|h| h.armed());
        let following = hb.is_some_and(|h| h.is_px4_offboard());
        let st = &self.gimbal.state;
        let Some(lp) = st.local_position else {
            return crate::rt::control_loop::Telemetry {
                angles: None,
                rates: [0.0; 2],
                alive,
                following,
            };
        };
        let p = lp.position_ned_m;
        let (a, _) = self.orbit.angles_of([p.x, p.y, p.z]);
        // Angle rates by a 10 ms look-ahead along the measured velocity.
        let v = lp.velocity_ned_m_s;
        let h = 0.01;
        let (b, _) = self
            .orbit
            .angles_of([p.x + v.x * h, p.y + v.y * h, p.z + v.z * h]);
        let d_az = (b.azimuth - a.azimuth + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        crate::rt::control_loop::Telemetry {
            angles: Some(a),
            rates: [d_az / h, (b.elevation - a.elevation) / h],
            alive,
            following,
        }
    }

    fn send(&mut self, now: LoopNs, sp: &crate::rt::control_loop::OrbitSetpoint) -> bool {
        self.send_orbit(now.get(), sp)
    }

    fn sent_sequence(&self) -> Option<u8> {
        self.gimbal.link.last_sequence()
    }

    fn failsafe(&mut self, now: LoopNs, notice: crate::rt::control_loop::FailsafeNotice) {
        self.gimbal.failsafe(now, notice);
    }
}
