//! The simulated firmware: how the vehicle answers MAVLink like a PX4 autopilot with a
//! gimbal manager and device at their own component, and what it streams. Pure over
//! time and I/O: messages come in through [`Firmware::handle`] with the simulated time,
//! replies and telemetry go out through an [`Outbox`].
//!
//! - Autopilot (component 1 by default): HEARTBEAT (PX4, quadrotor or generic for the
//!   rig), COMMAND_ACK from the addressed component for every command addressed to it;
//!   MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION (MAVLINK2 capability),
//!   HOME_POSITION, PROTOCOL_VERSION, HEARTBEAT, LOCAL_POSITION_NED and ATTITUDE;
//!   the legacy MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and
//!   MAV_CMD_REQUEST_PROTOCOL_VERSION; drone only: MAV_CMD_DO_SET_MODE (PX4 OFFBOARD,
//!   Hold, Position), MAV_CMD_COMPONENT_ARM_DISARM, SET_POSITION_TARGET_LOCAL_NED.
//! - Gimbal (component 154 by default): HEARTBEAT (MAV_TYPE_GIMBAL); REQUEST_MESSAGE for
//!   GIMBAL_MANAGER_INFORMATION, GIMBAL_MANAGER_STATUS, GIMBAL_DEVICE_INFORMATION,
//!   GIMBAL_DEVICE_ATTITUDE_STATUS, HEARTBEAT; DO_GIMBAL_MANAGER_CONFIGURE;
//!   GIMBAL_MANAGER_SET_PITCHYAW, GIMBAL_MANAGER_SET_ATTITUDE (as MAVSDK streams it: a
//!   zero-roll quaternion, yaw in the vehicle or earth frame) and
//!   MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW from the primary controller only (others are
//!   recorded as ignored; the command gets MAV_RESULT_NOT_IN_CONTROL). A malformed
//!   attitude (quaternion not unit, a roll the gimbal has no axis for) is recorded as
//!   ignored and counted.
//! - Unknown commands get MAV_RESULT_UNSUPPORTED, malformed parameters
//!   MAV_RESULT_DENIED, requests for messages a component does not produce DENIED.
//!   Commands for other systems or for components that do not exist get no answer,
//!   as on a real network.

use crate::config::{SimConfig, VehicleKind};
use crate::io::record::{self, Entry, GimbalValues, PositionValues, Recorder, Setpoint};
use crate::vehicle::gimbal::{GimbalManager, MavAddress, PitchYaw};
use crate::vehicle::multicopter::{FlightMode, Multicopter, PositionTarget, StepEvent};
use crate::vehicle::pose::VehiclePose;
use active_pose::io::mavlink::{
    angular_velocity_from_rates, pitch_yaw_from_quaternion, px4, quaternion_from_pitch_yaw,
    rates_from_angular_velocity,
};
use mavlink::MessageData;
use mavlink::dialects::common::{
    ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
    GIMBAL_DEVICE_INFORMATION_DATA, GIMBAL_MANAGER_INFORMATION_DATA,
    GIMBAL_MANAGER_SET_ATTITUDE_DATA, GIMBAL_MANAGER_STATUS_DATA, GimbalDeviceCapFlags,
    GimbalDeviceCapFlagsU16, GimbalDeviceErrorFlags, GimbalDeviceFlags, GimbalManagerCapFlags,
    GimbalManagerFlags, HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot,
    MavCmd, MavMessage, MavModeFlag, MavProtocolCapability, MavResult, MavSeverity, MavState,
    MavType, STATUSTEXT_DATA,
};
// PROTOCOL_VERSION is deprecated (2025-11) but older ground stations and MAVSDK still
// ask for it; it is answered where it is requested.
use mavlink::MavHeader;
#[allow(deprecated)]
use mavlink::dialects::common::PROTOCOL_VERSION_DATA;
use serde::Serialize;

/// Where replies and telemetry go.
pub trait Outbox {
    /// Sends `msg` as component `component` of the vehicle.
    fn send(&mut self, component: u8, msg: &MavMessage);
}

/// Firmware version reported in AUTOPILOT_VERSION: 1.15.0, official release.
const FLIGHT_SW_VERSION: u32 = (1 << 24) | (15 << 16) | 255;

/// HOME_POSITION: the CMU Panoptic studio, Pittsburgh (degE7, mm).
const HOME_LAT_E7: i32 = 404_433_000;
const HOME_LON_E7: i32 = -799_436_000;
const HOME_ALT_MM: i32 = 300_000;

/// MAVLink version field of HEARTBEAT.
const HEARTBEAT_MAVLINK_VERSION: u8 = 3;

/// One periodic stream.
#[derive(Clone, Copy, Debug)]
struct Stream {
    period_ns: u64,
    next_ns: u64,
}

impl Stream {
    fn new(hz: f64, start_ns: u64) -> Self {
        Self {
            period_ns: (1e9 / hz) as u64,
            next_ns: start_ns,
        }
    }

    /// Whether the stream is due at `now_ns`; if so, schedules the next one (without
    /// bursting to catch up after a stall).
    fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        self.next_ns += self.period_ns;
        if self.next_ns <= now_ns {
            self.next_ns = now_ns + self.period_ns;
        }
        true
    }
}

/// What the firmware counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FirmwareCounters {
    /// Messages handled.
    pub messages: u64,
    /// Commands (COMMAND_LONG / COMMAND_INT) answered.
    pub commands_answered: u64,
    /// Commands answered with MAV_RESULT_ACCEPTED.
    pub commands_accepted: u64,
    /// Commands for another system or a component that does not exist (no answer).
    pub commands_not_for_us: u64,
    /// Frames claiming to come from one of our own components (ignored).
    pub own_id_frames: u64,
    /// Messages of a type the firmware does not act on (other HEARTBEATs included).
    pub unhandled_messages: u64,
    /// Times the offboard-loss failsafe engaged.
    pub failsafe_events: u64,
    /// Times a client took primary gimbal control while nobody held it.
    pub gimbal_control_taken: u64,
    /// Times primary gimbal control was released (nobody holds it afterwards).
    pub gimbal_control_released: u64,
    /// GIMBAL_MANAGER_SET_ATTITUDE setpoints ignored as malformed (quaternion not
    /// finite or not unit, or a roll the gimbal cannot make).
    pub malformed_attitude_setpoints: u64,
}

/// A command from COMMAND_LONG or COMMAND_INT, with COMMAND_INT's x and y as floats.
#[derive(Clone, Copy, Debug)]
struct Command {
    command: MavCmd,
    params: [f32; 7],
    target_system: u8,
    target_component: u8,
}

/// The firmware of one vehicle.
#[derive(Debug)]
pub struct Firmware {
    cfg: SimConfig,
    boot_ns: u64,
    gimbal: GimbalManager,
    drone: Option<Multicopter>,
    recorder: Recorder,
    counters: FirmwareCounters,
    heartbeat: Stream,
    gimbal_status: Stream,
    gimbal_attitude: Stream,
    local_position: Stream,
    attitude: Stream,
}

impl Firmware {
    /// The vehicle of `cfg` (validated), booted at simulated time `boot_ns`.
    pub fn new(cfg: &SimConfig, boot_ns: u64) -> Self {
        let t = &cfg.telemetry;
        Self {
            cfg: cfg.clone(),
            boot_ns,
            gimbal: GimbalManager::new(&cfg.vehicle.gimbal),
            drone: cfg.drone().map(|(d, _)| Multicopter::new(d)),
            recorder: Recorder::new(cfg.record.max_setpoints),
            counters: FirmwareCounters::default(),
            heartbeat: Stream::new(t.heartbeat_hz, boot_ns),
            gimbal_status: Stream::new(t.gimbal_manager_status_hz, boot_ns),
            gimbal_attitude: Stream::new(t.gimbal_attitude_hz, boot_ns),
            local_position: Stream::new(t.local_position_hz, boot_ns),
            attitude: Stream::new(t.attitude_hz, boot_ns),
        }
    }

    /// The counters.
    pub fn counters(&self) -> FirmwareCounters {
        FirmwareCounters {
            failsafe_events: self.drone.as_ref().map_or(0, Multicopter::failsafe_events),
            ..self.counters
        }
    }

    /// The setpoint record.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    fn ids(&self) -> (u8, u8, u8) {
        let m = &self.cfg.mavlink;
        (m.system_id, m.autopilot_component, m.gimbal_component)
    }

    fn time_boot_ms(&self, now_ns: u64) -> u32 {
        // Wraps after 49.7 days, as on every autopilot.
        (now_ns.saturating_sub(self.boot_ns) / 1_000_000) as u32
    }

    fn t_s(&self, now_ns: u64) -> f64 {
        now_ns.saturating_sub(self.boot_ns) as f64 * 1e-9
    }

    /// Handles one received message at simulated time `now_ns`.
    pub fn handle(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        msg: &MavMessage,
        out: &mut impl Outbox,
    ) {
        self.counters.messages += 1;
        let (sys, ap, gc) = self.ids();
        if header.system_id == u32::from(sys)
            && (header.component_id == ap || header.component_id == gc)
        {
            self.counters.own_id_frames += 1;
            return;
        }
        // Senders with MAVLink 2 extended system ids above 255 cannot take control or
        // be acknowledged in u8 fields; they are treated as system 0 (nobody).
        let sender: MavAddress = (
            u8::try_from(header.system_id).unwrap_or(0),
            header.component_id,
        );
        match msg {
            MavMessage::COMMAND_LONG(c) => self.command(
                now_ns,
                header,
                sender,
                Command {
                    command: c.command,
                    params: [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                    target_system: c.target_system,
                    target_component: c.target_component,
                },
                out,
            ),
            MavMessage::COMMAND_INT(c) => self.command(
                now_ns,
                header,
                sender,
                Command {
                    command: c.command,
                    params: [
                        c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                    ],
                    target_system: c.target_system,
                    target_component: c.target_component,
                },
                out,
            ),
            MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(s) => {
                let values = GimbalValues {
                    pitch_rad: s.pitch,
                    yaw_rad: s.yaw,
                    pitch_rate_rad_s: s.pitch_rate,
                    yaw_rate_rad_s: s.yaw_rate,
                    flags: s.flags.bits(),
                    gimbal_device_id: s.gimbal_device_id,
                };
                let addressed = self.addressed(s.target_system, s.target_component, gc)
                    && (s.gimbal_device_id == 0 || s.gimbal_device_id == gc);
                let setpoint = Setpoint::GimbalPitchYaw(values);
                self.gimbal_setpoint(now_ns, header, sender, setpoint, addressed, None);
            }
            MavMessage::GIMBAL_MANAGER_SET_ATTITUDE(s) => {
                let addressed = self.addressed(s.target_system, s.target_component, gc)
                    && (s.gimbal_device_id == 0 || s.gimbal_device_id == gc);
                let heading = self.drone.as_ref().map_or(0.0, |d| d.yaw().angle());
                let (values, malformed) = attitude_values(s, heading, self.gimbal.yaw().angle());
                if malformed.is_some() {
                    self.counters.malformed_attitude_setpoints += 1;
                }
                let setpoint = Setpoint::GimbalAttitude(values);
                self.gimbal_setpoint(now_ns, header, sender, setpoint, addressed, malformed);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                let values = PositionValues {
                    position_ned_m: [s.x, s.y, s.z],
                    velocity_ned_m_s: [s.vx, s.vy, s.vz],
                    acceleration_ned: [s.afx, s.afy, s.afz],
                    yaw_rad: s.yaw,
                    yaw_rate_rad_s: s.yaw_rate,
                    type_mask: s.type_mask.bits(),
                    coordinate_frame: s.coordinate_frame as u8,
                };
                let addressed = self.addressed(s.target_system, s.target_component, ap);
                self.position_setpoint(now_ns, header, values, addressed);
            }
            _ => self.counters.unhandled_messages += 1,
        }
    }

    /// Whether a message with these targets is for `component` of this vehicle
    /// (0 broadcasts).
    fn addressed(&self, target_system: u8, target_component: u8, component: u8) -> bool {
        (target_system == 0 || target_system == self.cfg.mavlink.system_id)
            && (target_component == 0 || target_component == component)
    }

    /// A gimbal setpoint (streamed, or as a command): recorded, and obeyed if it is
    /// addressed to this gimbal, well-formed (`malformed` names what is wrong) and its
    /// sender is in control. Returns the result a command is acknowledged with.
    fn gimbal_setpoint(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        sender: MavAddress,
        setpoint: Setpoint,
        addressed: bool,
        malformed: Option<&'static str>,
    ) -> MavResult {
        let v = match setpoint {
            Setpoint::GimbalPitchYaw(v)
            | Setpoint::GimbalPitchYawCommand(v)
            | Setpoint::GimbalAttitude(v) => v,
            Setpoint::PositionTarget(_) => unreachable!("a gimbal setpoint"),
        };
        let violations = record::gimbal_violations(&self.cfg.vehicle.gimbal, &v);
        let (obeyed, why, result) = if !addressed {
            (
                false,
                Some("addressed to another system, component or gimbal device"),
                MavResult::MAV_RESULT_DENIED,
            )
        } else if let Some(why) = malformed {
            (false, Some(why), MavResult::MAV_RESULT_DENIED)
        } else if !self.gimbal.in_control(sender) {
            (
                false,
                Some("sender not in control of the gimbal"),
                MavResult::MAV_RESULT_NOT_IN_CONTROL,
            )
        } else {
            self.gimbal.set_pitch_yaw(&PitchYaw {
                pitch_rad: f64::from(v.pitch_rad),
                yaw_rad: f64::from(v.yaw_rad),
                pitch_rate_rad_s: f64::from(v.pitch_rate_rad_s),
                yaw_rate_rad_s: f64::from(v.yaw_rate_rad_s),
            });
            (true, None, MavResult::MAV_RESULT_ACCEPTED)
        };
        self.record(now_ns, header, setpoint, obeyed, why, violations);
        result
    }

    fn position_setpoint(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        v: PositionValues,
        addressed: bool,
    ) {
        let setpoint = Setpoint::PositionTarget(v);
        let Some((drone_cfg, fence)) = self.cfg.drone() else {
            self.record(
                now_ns,
                header,
                setpoint,
                false,
                Some("the vehicle is not a multicopter"),
                Vec::new(),
            );
            return;
        };
        let violations = record::position_violations(drone_cfg, fence, &v);
        let unusable = v.coordinate_frame != record::FRAME_LOCAL_NED
            || v.type_mask & (record::mask::ACCELERATION | record::mask::FORCE)
                != record::mask::ACCELERATION
            || violations.iter().any(|m| m.contains("is controlled but"));
        let why = if !addressed {
            Some("addressed to another system or component")
        } else if unusable {
            Some("unsupported frame, acceleration/force, or a non-finite controlled field")
        } else {
            None
        };
        if why.is_none()
            && let Some(drone) = &mut self.drone
        {
            drone.on_setpoint(
                PositionTarget {
                    position_ned_m: v.position(),
                    velocity_ned_m_s: v.velocity(),
                    yaw_rad: v.yaw(),
                    yaw_rate_rad_s: v.yaw_rate(),
                },
                now_ns,
            );
        }
        self.record(now_ns, header, setpoint, why.is_none(), why, violations);
    }

    fn record(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        setpoint: Setpoint,
        obeyed: bool,
        why: Option<&'static str>,
        violations: Vec<String>,
    ) {
        self.recorder.push(Entry {
            t_s: self.t_s(now_ns),
            received_ns: now_ns,
            sequence: header.sequence,
            from_system: header.system_id,
            from_component: header.component_id,
            setpoint,
            obeyed,
            ignored_because: why,
            violations,
        });
    }

    /// The component a broadcast (target 0) command goes to.
    fn default_component(&self, c: &Command) -> u8 {
        let (_, ap, gc) = self.ids();
        let gimbal_message = matches!(c.params[0] as u32, 280..=288);
        match c.command {
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
            | MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => gc,
            MavCmd::MAV_CMD_REQUEST_MESSAGE if gimbal_message => gc,
            _ => ap,
        }
    }

    fn command(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        sender: MavAddress,
        c: Command,
        out: &mut impl Outbox,
    ) {
        let (sys, ap, gc) = self.ids();
        if c.target_system != 0 && c.target_system != sys {
            self.counters.commands_not_for_us += 1;
            return;
        }
        let component = match c.target_component {
            0 => self.default_component(&c),
            t if t == ap || t == gc => t,
            _ => {
                self.counters.commands_not_for_us += 1;
                return;
            }
        };
        let (result, reply) = if component == gc {
            self.gimbal_command(now_ns, header, sender, &c)
        } else {
            self.autopilot_command(now_ns, &c)
        };
        self.counters.commands_answered += 1;
        if result == MavResult::MAV_RESULT_ACCEPTED {
            self.counters.commands_accepted += 1;
        }
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: sender.0,
            target_component: sender.1,
        });
        out.send(component, &ack);
        if let Some(reply) = reply {
            out.send(component, &reply);
        }
    }

    /// The message id of a REQUEST_MESSAGE, if param1 is one.
    fn requested_id(c: &Command) -> Option<u32> {
        let id = c.params[0];
        (id.is_finite() && id >= 0.0 && id.fract() == 0.0 && id < 16_777_216.0).then_some(id as u32)
    }

    #[allow(deprecated)] // the legacy request commands are still what MAVSDK sends
    fn autopilot_command(&mut self, now_ns: u64, c: &Command) -> (MavResult, Option<MavMessage>) {
        let accepted = MavResult::MAV_RESULT_ACCEPTED;
        match c.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let reply = Self::requested_id(c).and_then(|id| self.autopilot_message(id, now_ns));
                match reply {
                    Some(m) => (accepted, Some(m)),
                    None => (MavResult::MAV_RESULT_DENIED, None),
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                (accepted, Some(self.autopilot_version()))
            }
            MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION => (accepted, Some(protocol_version())),
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let Some(drone) = &mut self.drone else {
                    return (MavResult::MAV_RESULT_UNSUPPORTED, None);
                };
                let [base, main, sub, ..] = c.params;
                let custom = u32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits());
                let integral =
                    |v: f32| v.is_finite() && v.fract() == 0.0 && (0.0..=255.0).contains(&v);
                if !(integral(base) && integral(main) && integral(sub))
                    || (base as u32) & custom == 0
                {
                    return (MavResult::MAV_RESULT_DENIED, None);
                }
                (drone.set_mode(main as u8, sub as u8, now_ns), None)
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let Some(drone) = &mut self.drone else {
                    return (MavResult::MAV_RESULT_UNSUPPORTED, None);
                };
                match c.params[0] {
                    1.0 => (drone.arm_disarm(true, c.params[1]), None),
                    0.0 => (drone.arm_disarm(false, c.params[1]), None),
                    _ => (MavResult::MAV_RESULT_DENIED, None),
                }
            }
            _ => (MavResult::MAV_RESULT_UNSUPPORTED, None),
        }
    }

    fn gimbal_command(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        sender: MavAddress,
        c: &Command,
    ) -> (MavResult, Option<MavMessage>) {
        let gc = self.cfg.mavlink.gimbal_component;
        let device_ok = |p7: f32| p7 == 0.0 || p7 == f32::from(gc);
        match c.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let reply = Self::requested_id(c).and_then(|id| self.gimbal_message(id, now_ns));
                match reply {
                    Some(m) => (MavResult::MAV_RESULT_ACCEPTED, Some(m)),
                    None => (MavResult::MAV_RESULT_DENIED, None),
                }
            }
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE => {
                if !device_ok(c.params[6]) {
                    return (MavResult::MAV_RESULT_DENIED, None);
                }
                let [p1, p2, p3, p4, ..] = c.params;
                let before = self.gimbal.has_primary();
                let result = self.gimbal.configure(sender, [p1, p2, p3, p4]);
                match (before, self.gimbal.has_primary()) {
                    (false, true) => self.counters.gimbal_control_taken += 1,
                    (true, false) => self.counters.gimbal_control_released += 1,
                    _ => {}
                }
                // Tell everyone at once who is in control now.
                let status = (result == MavResult::MAV_RESULT_ACCEPTED)
                    .then(|| self.gimbal_manager_status(now_ns));
                (result, status)
            }
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => {
                let [pitch, yaw, pitch_rate, yaw_rate, flags, _, device] = c.params;
                let deg = |v: f32| v.to_radians();
                let flags_ok = flags.is_finite()
                    && flags >= 0.0
                    && flags.fract() == 0.0
                    && flags < 4_294_967_296.0;
                let values = GimbalValues {
                    pitch_rad: deg(pitch),
                    yaw_rad: deg(yaw),
                    pitch_rate_rad_s: deg(pitch_rate),
                    yaw_rate_rad_s: deg(yaw_rate),
                    flags: if flags_ok { flags as u32 } else { 0 },
                    gimbal_device_id: if device_ok(device) {
                        device as u8
                    } else {
                        u8::MAX
                    },
                };
                let addressed = device_ok(device) && flags_ok;
                let setpoint = Setpoint::GimbalPitchYawCommand(values);
                let result =
                    self.gimbal_setpoint(now_ns, header, sender, setpoint, addressed, None);
                (result, None)
            }
            _ => (MavResult::MAV_RESULT_UNSUPPORTED, None),
        }
    }

    #[allow(deprecated)] // PROTOCOL_VERSION
    fn autopilot_message(&self, id: u32, now_ns: u64) -> Option<MavMessage> {
        let drone = self.drone.is_some();
        let pose = self.pose(now_ns);
        match id {
            HEARTBEAT_DATA::ID => Some(self.autopilot_heartbeat()),
            AUTOPILOT_VERSION_DATA::ID => Some(self.autopilot_version()),
            HOME_POSITION_DATA::ID => Some(self.home_position(now_ns)),
            PROTOCOL_VERSION_DATA::ID => Some(protocol_version()),
            LOCAL_POSITION_NED_DATA::ID if drone => Some(self.local_position_ned(&pose)),
            ATTITUDE_DATA::ID if drone => Some(self.attitude_message(&pose)),
            _ => None,
        }
    }

    fn gimbal_message(&self, id: u32, now_ns: u64) -> Option<MavMessage> {
        match id {
            HEARTBEAT_DATA::ID => Some(gimbal_heartbeat()),
            GIMBAL_MANAGER_INFORMATION_DATA::ID => Some(self.gimbal_manager_information(now_ns)),
            GIMBAL_MANAGER_STATUS_DATA::ID => Some(self.gimbal_manager_status(now_ns)),
            GIMBAL_DEVICE_INFORMATION_DATA::ID => Some(self.gimbal_device_information(now_ns)),
            GIMBAL_DEVICE_ATTITUDE_STATUS_DATA::ID => {
                Some(self.gimbal_attitude_status(&self.pose(now_ns)))
            }
            _ => None,
        }
    }

    /// Advances the physics by `dt` s to simulated time `now_ns`; announces a failsafe.
    pub fn step(&mut self, dt: f64, now_ns: u64, out: &mut impl Outbox) {
        self.gimbal.step(dt);
        let event = self
            .drone
            .as_mut()
            .map_or(StepEvent::None, |d| d.step(dt, now_ns));
        if event == StepEvent::OffboardLost {
            let text = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_WARNING,
                text: "Failsafe: no offboard setpoints, holding position".into(),
                id: 0,
                chunk_seq: 0,
            });
            out.send(self.cfg.mavlink.autopilot_component, &text);
            out.send(
                self.cfg.mavlink.autopilot_component,
                &self.autopilot_heartbeat(),
            );
        }
    }

    /// Sends every telemetry stream that is due at simulated time `now_ns`.
    pub fn telemetry(&mut self, now_ns: u64, out: &mut impl Outbox) {
        let (_, ap, gc) = self.ids();
        let pose = self.pose(now_ns);
        if self.heartbeat.due(now_ns) {
            out.send(ap, &self.autopilot_heartbeat());
            out.send(gc, &gimbal_heartbeat());
        }
        if self.gimbal_status.due(now_ns) {
            out.send(gc, &self.gimbal_manager_status(now_ns));
        }
        if self.gimbal_attitude.due(now_ns) {
            out.send(gc, &self.gimbal_attitude_status(&pose));
        }
        if pose.kind == VehicleKind::Drone {
            if self.local_position.due(now_ns) {
                out.send(ap, &self.local_position_ned(&pose));
            }
            if self.attitude.due(now_ns) {
                out.send(ap, &self.attitude_message(&pose));
            }
        }
    }

    /// The pose at simulated time `now_ns` (the state after the last step).
    pub fn pose(&self, now_ns: u64) -> VehiclePose {
        let (position, velocity, yaw, yaw_rate) = match &self.drone {
            Some(d) => (d.position(), d.velocity(), d.yaw().angle(), d.yaw().rate()),
            None => (Default::default(), Default::default(), 0.0, 0.0),
        };
        VehiclePose {
            t_ns: now_ns,
            kind: self.cfg.vehicle.kind,
            gimbal_pitch_rad: self.gimbal.pitch().angle(),
            gimbal_yaw_rad: self.gimbal.yaw().angle(),
            gimbal_pitch_rate_rad_s: self.gimbal.pitch().rate(),
            gimbal_yaw_rate_rad_s: self.gimbal.yaw().rate(),
            position_ned_m: position,
            velocity_ned_m_s: velocity,
            yaw_rad: yaw,
            yaw_rate_rad_s: yaw_rate,
        }
    }

    // --- messages -------------------------------------------------------------

    fn autopilot_heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        let (mavtype, custom_mode, status) = match &self.drone {
            Some(d) => {
                if d.armed() {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                        | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
                }
                if d.mode() == FlightMode::Offboard {
                    base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
                }
                let status = if d.failsafe() {
                    MavState::MAV_STATE_CRITICAL
                } else if d.armed() {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                };
                (MavType::MAV_TYPE_QUADROTOR, d.custom_mode(), status)
            }
            // The rig does not fly: a generic vehicle keeps ground stations from
            // applying multicopter logic; it is always operating.
            None => (
                MavType::MAV_TYPE_GENERIC,
                px4::custom_mode(px4::MAIN_MODE_AUTO, px4::SUB_MODE_AUTO_LOITER),
                MavState::MAV_STATE_ACTIVE,
            ),
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: status,
            mavlink_version: HEARTBEAT_MAVLINK_VERSION,
        })
    }

    fn autopilot_version(&self) -> MavMessage {
        let mut capabilities = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT;
        if self.drone.is_some() {
            capabilities |=
                MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED;
        }
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities,
            uid: 0x4649_524d_5349_4d00 | u64::from(self.cfg.mavlink.system_id),
            flight_sw_version: FLIGHT_SW_VERSION,
            middleware_sw_version: 0,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: *b"firmsim\0",
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
            uid2: [0; 18],
        })
    }

    fn home_position(&self, now_ns: u64) -> MavMessage {
        let start = self
            .cfg
            .drone()
            .map_or([0.0; 3], |(d, _)| d.initial_position_ned_m);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: HOME_LAT_E7,
            longitude: HOME_LON_E7,
            altitude: HOME_ALT_MM,
            x: start[0] as f32,
            y: start[1] as f32,
            z: 0.0,
            q: [1.0, 0.0, 0.0, 0.0],
            approach_x: 0.0,
            approach_y: 0.0,
            approach_z: 0.0,
            time_usec: now_ns.saturating_sub(self.boot_ns) / 1000,
        })
    }

    fn gimbal_manager_information(&self, now_ns: u64) -> MavMessage {
        let g = &self.cfg.vehicle.gimbal;
        MavMessage::GIMBAL_MANAGER_INFORMATION(GIMBAL_MANAGER_INFORMATION_DATA {
            time_boot_ms: self.time_boot_ms(now_ns),
            cap_flags: GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
                | GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
                | GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                | GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW,
            roll_min: 0.0,
            roll_max: 0.0,
            pitch_min: g.pitch.min_rad as f32,
            pitch_max: g.pitch.max_rad as f32,
            yaw_min: g.yaw.min_rad as f32,
            yaw_max: g.yaw.max_rad as f32,
            gimbal_device_id: self.cfg.mavlink.gimbal_component,
        })
    }

    fn gimbal_manager_status(&self, now_ns: u64) -> MavMessage {
        let (p, s) = (self.gimbal.primary(), self.gimbal.secondary());
        MavMessage::GIMBAL_MANAGER_STATUS(GIMBAL_MANAGER_STATUS_DATA {
            time_boot_ms: self.time_boot_ms(now_ns),
            flags: GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK
                | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME,
            gimbal_device_id: self.cfg.mavlink.gimbal_component,
            primary_control_sysid: p.0,
            primary_control_compid: p.1,
            secondary_control_sysid: s.0,
            secondary_control_compid: s.1,
        })
    }

    fn gimbal_device_information(&self, now_ns: u64) -> MavMessage {
        let g = &self.cfg.vehicle.gimbal;
        let caps = GimbalDeviceCapFlags::GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS
            | GimbalDeviceCapFlags::GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK
            | GimbalDeviceCapFlags::GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
            | GimbalDeviceCapFlags::GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW;
        let model = match self.cfg.vehicle.kind {
            VehicleKind::Gimbal => "firmware-sim orbital rig",
            VehicleKind::Drone => "firmware-sim drone gimbal",
        };
        MavMessage::GIMBAL_DEVICE_INFORMATION(GIMBAL_DEVICE_INFORMATION_DATA {
            uid: 0x4749_4d42_0000_0000 | u64::from(self.cfg.mavlink.system_id),
            time_boot_ms: self.time_boot_ms(now_ns),
            firmware_version: 1,
            hardware_version: 1,
            roll_min: 0.0,
            roll_max: 0.0,
            pitch_min: g.pitch.min_rad as f32,
            pitch_max: g.pitch.max_rad as f32,
            yaw_min: g.yaw.min_rad as f32,
            yaw_max: g.yaw.max_rad as f32,
            cap_flags: GimbalDeviceCapFlagsU16::from_bits_truncate(caps.bits() as u16),
            custom_cap_flags: 0,
            vendor_name: "active-pose".into(),
            model_name: model.into(),
            custom_name: "".into(),
            gimbal_device_id: 0,
            cap_flags2: caps,
        })
    }

    fn gimbal_attitude_status(&self, pose: &VehiclePose) -> MavMessage {
        let ms = self.time_boot_ms(pose.t_ns);
        let w = angular_velocity_from_rates(
            pose.gimbal_pitch_rate_rad_s,
            pose.gimbal_yaw_rate_rad_s,
            pose.gimbal_yaw_rad,
        );
        MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
            time_boot_ms: ms,
            q: quaternion_from_pitch_yaw(pose.gimbal_pitch_rad, pose.gimbal_yaw_rad),
            angular_velocity_x: w[0],
            angular_velocity_y: w[1],
            angular_velocity_z: w[2],
            failure_flags: GimbalDeviceErrorFlags::empty(),
            flags: GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_ROLL_LOCK
                | GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                | GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
            target_system: 0,
            target_component: 0,
            delta_yaw: pose.yaw_rad as f32,
            delta_yaw_velocity: pose.yaw_rate_rad_s as f32,
            gimbal_device_id: 0,
        })
    }

    fn local_position_ned(&self, pose: &VehiclePose) -> MavMessage {
        let (p, v) = (
            pose.position_ned_m.cast::<f32>(),
            pose.velocity_ned_m_s.cast::<f32>(),
        );
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: self.time_boot_ms(pose.t_ns),
            x: p.x,
            y: p.y,
            z: p.z,
            vx: v.x,
            vy: v.y,
            vz: v.z,
        })
    }

    fn attitude_message(&self, pose: &VehiclePose) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: self.time_boot_ms(pose.t_ns),
            roll: 0.0,
            pitch: 0.0,
            yaw: pose.yaw_rad as f32,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: pose.yaw_rate_rad_s as f32,
        })
    }
}

/// Largest roll (rad) a GIMBAL_MANAGER_SET_ATTITUDE may ask of this 2-axis gimbal.
const MAX_ATTITUDE_ROLL_RAD: f64 = 0.01;

/// The pitch, yaw and rates of a GIMBAL_MANAGER_SET_ATTITUDE, yaw in the vehicle frame,
/// with what makes it malformed, if anything.
///
/// - A NaN first quaternion element means "angles not controlled" (pitch, yaw NaN);
///   otherwise the quaternion must be finite and unit within 10%, with no roll.
/// - The yaw is in the earth frame with GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME, or
///   with YAW_LOCK unless YAW_IN_VEHICLE_FRAME says otherwise (as for the device's
///   flags); it is turned into the vehicle frame with the vehicle's `heading_rad`.
/// - The angular velocity (NaN: not controlled) is converted at the gimbal's current
///   yaw `gimbal_yaw_rad` (vehicle frame) into pitch and yaw rates.
fn attitude_values(
    s: &GIMBAL_MANAGER_SET_ATTITUDE_DATA,
    heading_rad: f64,
    gimbal_yaw_rad: f64,
) -> (GimbalValues, Option<&'static str>) {
    let flags = s.flags;
    let earth = flags.contains(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME)
        || (flags.contains(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_LOCK)
            && !flags.contains(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME));
    let to_vehicle = |yaw: f64| {
        if earth {
            let y = (yaw - heading_rad).rem_euclid(std::f64::consts::TAU);
            if y > std::f64::consts::PI {
                y - std::f64::consts::TAU
            } else {
                y
            }
        } else {
            yaw
        }
    };
    let mut malformed = None;
    let (pitch, yaw) = if s.q[0].is_nan() {
        (f64::NAN, f64::NAN)
    } else {
        match pitch_yaw_from_quaternion(s.q) {
            Some((pitch, yaw)) => {
                let [w, x, y, z] = s.q.map(f64::from);
                let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
                if roll.abs() > MAX_ATTITUDE_ROLL_RAD {
                    malformed = Some("a roll was requested; the gimbal has no roll axis");
                }
                (pitch, to_vehicle(yaw))
            }
            None => {
                malformed = Some("the quaternion is not finite or not unit");
                (f64::NAN, f64::NAN)
            }
        }
    };
    let w = [
        s.angular_velocity_x,
        s.angular_velocity_y,
        s.angular_velocity_z,
    ];
    let frame_yaw = if earth {
        gimbal_yaw_rad + heading_rad
    } else {
        gimbal_yaw_rad
    };
    let (pitch_rate, yaw_rate) = rates_from_angular_velocity(w, frame_yaw);
    if w.iter().any(|v| v.is_infinite()) {
        malformed = Some("the angular velocity is infinite");
    }
    let values = GimbalValues {
        pitch_rad: pitch as f32,
        yaw_rad: yaw as f32,
        pitch_rate_rad_s: pitch_rate as f32,
        yaw_rate_rad_s: yaw_rate as f32,
        flags: flags.bits(),
        gimbal_device_id: s.gimbal_device_id,
    };
    (values, malformed)
}

fn gimbal_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GIMBAL,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: HEARTBEAT_MAVLINK_VERSION,
    })
}

#[allow(deprecated)]
fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{COMMAND_LONG_DATA, GIMBAL_MANAGER_SET_PITCHYAW_DATA};
    use std::path::Path;

    const S: u64 = 1_000_000_000;

    #[derive(Default)]
    struct Sent(Vec<(u8, MavMessage)>);

    impl Outbox for Sent {
        fn send(&mut self, component: u8, msg: &MavMessage) {
            self.0.push((component, msg.clone()));
        }
    }

    fn firmware(name: &str) -> Firmware {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .join(name);
        Firmware::new(&crate::config::SimConfig::load(&p).unwrap(), 0)
    }

    fn from(sys: u32, comp: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        }
    }

    fn command(component: u8, command: MavCmd, p: [f32; 7]) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: component,
            confirmation: 0,
        })
    }

    fn request(component: u8, id: u32) -> MavMessage {
        command(
            component,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn ack_of(sent: &Sent) -> (u8, MavResult, u8, u8) {
        match &sent.0[0] {
            (c, MavMessage::COMMAND_ACK(a)) => (*c, a.result, a.target_system, a.target_component),
            other => panic!("expected an ACK first, got {other:?}"),
        }
    }

    fn pitch_yaw(pitch: f32, yaw: f32) -> MavMessage {
        MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(GIMBAL_MANAGER_SET_PITCHYAW_DATA {
            flags: GimbalManagerFlags::empty(),
            pitch,
            yaw,
            pitch_rate: f32::NAN,
            yaw_rate: f32::NAN,
            target_system: 1,
            target_component: 154,
            gimbal_device_id: 0,
        })
    }

    #[test]
    fn requested_messages_come_from_the_addressed_component_after_an_ack() {
        let mut fw = firmware("sim-gimbal.toml");
        let cases: [(u8, u32, &str); 6] = [
            (1, 148, "AUTOPILOT_VERSION"),
            (1, 242, "HOME_POSITION"),
            (1, 300, "PROTOCOL_VERSION"),
            (154, 280, "GIMBAL_MANAGER_INFORMATION"),
            (154, 283, "GIMBAL_DEVICE_INFORMATION"),
            (154, 281, "GIMBAL_MANAGER_STATUS"),
        ];
        for (component, id, name) in cases {
            let mut out = Sent::default();
            fw.handle(S, &from(255, 190), &request(component, id), &mut out);
            assert_eq!(
                ack_of(&out),
                (component, MavResult::MAV_RESULT_ACCEPTED, 255, 190),
                "{name}"
            );
            assert_eq!(out.0.len(), 2);
            assert_eq!(out.0[1].0, component);
            assert_eq!(mavlink::Message::message_name(&out.0[1].1), name);
        }
        let mut out = Sent::default();
        fw.handle(S, &from(255, 190), &request(1, 280), &mut out);
        assert_eq!(
            ack_of(&out).1,
            MavResult::MAV_RESULT_DENIED,
            "the autopilot has no gimbal manager"
        );
        let mut out = Sent::default();
        fw.handle(S, &from(255, 190), &request(1, 32), &mut out);
        assert_eq!(
            ack_of(&out).1,
            MavResult::MAV_RESULT_DENIED,
            "the rig has no local position"
        );
    }

    #[test]
    fn legacy_capability_request_and_unknown_commands_are_answered() {
        let mut fw = firmware("sim-gimbal.toml");
        let mut out = Sent::default();
        #[allow(deprecated)]
        let legacy = command(
            1,
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        fw.handle(S, &from(255, 190), &legacy, &mut out);
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_ACCEPTED);
        let MavMessage::AUTOPILOT_VERSION(v) = &out.0[1].1 else {
            panic!("{:?}", out.0[1])
        };
        assert!(
            v.capabilities
                .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        );
        let mut out = Sent::default();
        fw.handle(
            S,
            &from(255, 190),
            &command(1, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]),
            &mut out,
        );
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_UNSUPPORTED);
        let mut out = Sent::default();
        fw.handle(
            S,
            &from(255, 190),
            &command(
                1,
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            &mut out,
        );
        assert_eq!(
            ack_of(&out).1,
            MavResult::MAV_RESULT_UNSUPPORTED,
            "a rig has no flight modes"
        );
        // Nobody answers for a component that does not exist or another system.
        let mut out = Sent::default();
        fw.handle(S, &from(255, 190), &request(100, 148), &mut out);
        let MavMessage::COMMAND_LONG(mut other) = request(1, 148) else {
            unreachable!()
        };
        other.target_system = 7;
        fw.handle(
            S,
            &from(255, 190),
            &MavMessage::COMMAND_LONG(other),
            &mut out,
        );
        assert!(out.0.is_empty());
        assert_eq!(fw.counters().commands_not_for_us, 2);
    }

    #[test]
    fn only_the_client_in_control_moves_the_gimbal_and_everything_is_recorded() {
        let mut fw = firmware("sim-gimbal.toml");
        let (a, b) = (from(1, 191), from(255, 190));
        let mut out = Sent::default();
        fw.handle(S, &a, &pitch_yaw(0.5, 0.5), &mut out);
        let take = command(
            154,
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            [1.0, 191.0, -1.0, -1.0, 0.0, 0.0, 0.0],
        );
        fw.handle(S, &a, &take, &mut out);
        assert_eq!(
            ack_of(&out).1,
            MavResult::MAV_RESULT_ACCEPTED,
            "{:?}",
            out.0
        );
        let MavMessage::GIMBAL_MANAGER_STATUS(st) = &out.0[1].1 else {
            panic!("status follows the ack")
        };
        assert_eq!(
            (st.primary_control_sysid, st.primary_control_compid),
            (1, 191)
        );
        fw.handle(S, &a, &pitch_yaw(0.8, -1.0), &mut out);
        fw.handle(S, &b, &pitch_yaw(-0.4, 2.0), &mut out);
        let mut out = Sent::default();
        let by_command = command(
            154,
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
            [10.0, 10.0, f32::NAN, f32::NAN, 0.0, 0.0, 0.0],
        );
        fw.handle(S, &b, &by_command, &mut out);
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_NOT_IN_CONTROL);
        for i in 0..1000 {
            fw.step(0.005, S + i * 5_000_000, &mut out);
        }
        let pose = fw.pose(6 * S);
        assert!(
            (pose.gimbal_pitch_rad - 0.8).abs() < 1e-3 && (pose.gimbal_yaw_rad + 1.0).abs() < 1e-3,
            "{pose:?}"
        );
        let t = fw.recorder().totals();
        assert_eq!(
            (t.setpoints, t.obeyed, t.ignored, t.violations),
            (4, 1, 3, 0)
        );
        // Out of range: recorded with a violation, and the axis stops at its limit.
        fw.handle(6 * S, &a, &pitch_yaw(2.0, 0.0), &mut out);
        assert_eq!(fw.recorder().totals().violations, 1);
    }

    fn attitude(q: [f32; 4], w: [f32; 3], flags: GimbalManagerFlags) -> MavMessage {
        MavMessage::GIMBAL_MANAGER_SET_ATTITUDE(GIMBAL_MANAGER_SET_ATTITUDE_DATA {
            flags,
            q,
            angular_velocity_x: w[0],
            angular_velocity_y: w[1],
            angular_velocity_z: w[2],
            target_system: 1,
            target_component: 154,
            gimbal_device_id: 0,
        })
    }

    #[test]
    fn set_attitude_from_the_client_in_control_moves_the_gimbal() {
        let mut fw = firmware("sim-gimbal.toml");
        let (a, b) = (from(245, 190), from(255, 190));
        let mut out = Sent::default();
        let take = command(
            154,
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            [-2.0, -2.0, -1.0, -1.0, 0.0, 0.0, 0.0],
        );
        fw.handle(S, &a, &take, &mut out);
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_ACCEPTED);
        // As MAVSDK streams it: zero roll, yaw following the vehicle, rates NaN.
        let follow = GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
            | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK;
        let q = quaternion_from_pitch_yaw(-0.35, 0.5);
        fw.handle(S, &a, &attitude(q, [f32::NAN; 3], follow), &mut out);
        // Not in control: ignored.
        let q_b = quaternion_from_pitch_yaw(0.2, -0.5);
        fw.handle(S, &b, &attitude(q_b, [f32::NAN; 3], follow), &mut out);
        for i in 0..1000 {
            fw.step(0.005, S + i * 5_000_000, &mut out);
        }
        let pose = fw.pose(6 * S);
        assert!(
            (pose.gimbal_pitch_rad + 0.35).abs() < 1e-3 && (pose.gimbal_yaw_rad - 0.5).abs() < 1e-3,
            "{pose:?}"
        );
        let t = fw.recorder().totals();
        assert_eq!(
            (t.setpoints, t.obeyed, t.ignored, t.violations),
            (2, 1, 1, 0)
        );
        let e = &fw.recorder().entries()[0];
        let Setpoint::GimbalAttitude(v) = e.setpoint else {
            panic!("{e:?}")
        };
        assert!((v.pitch_rad + 0.35).abs() < 1e-6 && (v.yaw_rad - 0.5).abs() < 1e-6);
        assert!(v.pitch_rate_rad_s.is_nan() && v.yaw_rate_rad_s.is_nan());
        assert_eq!(fw.counters().malformed_attitude_setpoints, 0);
    }

    #[test]
    fn set_attitude_converts_frames_and_rates_and_rejects_malformed_ones() {
        let yaw_lock = GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
            | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK
            | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_LOCK;
        let MavMessage::GIMBAL_MANAGER_SET_ATTITUDE(s) =
            attitude(quaternion_from_pitch_yaw(0.1, 0.3), [f32::NAN; 3], yaw_lock)
        else {
            unreachable!()
        };
        // Yaw locked to north, vehicle heading 1.0: 0.3 - 1.0 in the vehicle frame.
        let (v, bad) = attitude_values(&s, 1.0, 0.0);
        assert_eq!(bad, None);
        assert!((v.yaw_rad + 0.7).abs() < 1e-6 && (v.pitch_rad - 0.1).abs() < 1e-6);
        // YAW_IN_VEHICLE_FRAME overrides YAW_LOCK.
        let s2 = GIMBAL_MANAGER_SET_ATTITUDE_DATA {
            flags: yaw_lock | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME,
            ..s.clone()
        };
        assert!((attitude_values(&s2, 1.0, 0.0).0.yaw_rad - 0.3).abs() < 1e-6);
        // Angles not controlled (q[0] NaN), rates given: converted at the current yaw.
        let w = angular_velocity_from_rates(0.2, -0.4, 0.6);
        let s3 = GIMBAL_MANAGER_SET_ATTITUDE_DATA {
            q: [f32::NAN, 0.0, 0.0, 0.0],
            angular_velocity_x: w[0],
            angular_velocity_y: w[1],
            angular_velocity_z: w[2],
            flags: GimbalManagerFlags::empty(),
            ..s.clone()
        };
        let (v, bad) = attitude_values(&s3, 0.0, 0.6);
        assert_eq!(bad, None);
        assert!(v.pitch_rad.is_nan() && v.yaw_rad.is_nan());
        assert!((v.pitch_rate_rad_s - 0.2).abs() < 1e-6 && (v.yaw_rate_rad_s + 0.4).abs() < 1e-6);
        // Malformed: not unit, rolled, infinite rate.
        let roll = (0.2f64 / 2.0).sin_cos();
        for (q, w) in [
            ([2.0, 0.0, 0.0, 0.0], [f32::NAN; 3]),
            ([roll.1 as f32, roll.0 as f32, 0.0, 0.0], [f32::NAN; 3]),
            ([1.0, 0.0, 0.0, 0.0], [0.0, f32::INFINITY, 0.0]),
        ] {
            let bad = GIMBAL_MANAGER_SET_ATTITUDE_DATA {
                q,
                angular_velocity_x: w[0],
                angular_velocity_y: w[1],
                angular_velocity_z: w[2],
                ..s.clone()
            };
            assert!(attitude_values(&bad, 0.0, 0.0).1.is_some(), "{q:?} {w:?}");
        }
        // A malformed one from the client in control is ignored and counted.
        let mut fw = firmware("sim-gimbal.toml");
        let a = from(245, 190);
        let mut out = Sent::default();
        let take = command(
            154,
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            [-2.0, -2.0, -1.0, -1.0, 0.0, 0.0, 0.0],
        );
        fw.handle(S, &a, &take, &mut out);
        fw.handle(
            S,
            &a,
            &attitude([2.0, 0.0, 0.0, 0.0], [f32::NAN; 3], yaw_lock),
            &mut out,
        );
        assert_eq!(fw.counters().malformed_attitude_setpoints, 1);
        assert_eq!(fw.recorder().totals().ignored, 1);
        assert_eq!(
            fw.recorder().entries()[0].ignored_because,
            Some("the quaternion is not finite or not unit")
        );
    }

    #[test]
    fn telemetry_streams_at_the_configured_rates() {
        let mut fw = firmware("sim-drone.toml");
        let mut out = Sent::default();
        for i in 0..=200 {
            fw.telemetry(i * 5_000_000, &mut out); // 1 s at 200 Hz
        }
        let count = |name: &str, comp: u8| {
            out.0
                .iter()
                .filter(|(c, m)| *c == comp && mavlink::Message::message_name(m) == name)
                .count()
        };
        assert_eq!(count("HEARTBEAT", 1), 2); // at t = 0 and t = 1 s
        assert_eq!(count("HEARTBEAT", 154), 2);
        assert_eq!(count("GIMBAL_DEVICE_ATTITUDE_STATUS", 154), 11);
        assert_eq!(count("GIMBAL_MANAGER_STATUS", 154), 3);
        assert_eq!(count("LOCAL_POSITION_NED", 1), 51);
        assert_eq!(count("ATTITUDE", 1), 51);
    }

    #[test]
    fn the_drone_announces_the_offboard_loss_failsafe() {
        let mut fw = firmware("sim-drone.toml");
        let mut out = Sent::default();
        let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: -6.0,
                y: 0.0,
                z: -3.0,
                type_mask: mavlink::dialects::common::PositionTargetTypemask::from_bits_truncate(
                    2552,
                ),
                target_system: 1,
                target_component: 1,
                coordinate_frame: mavlink::dialects::common::MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            },
        );
        let mut t = 0;
        for _ in 0..12 {
            t += S / 10;
            fw.handle(t, &from(1, 191), &sp, &mut out);
        }
        let offboard = command(
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        let mut out = Sent::default();
        fw.handle(t, &from(1, 191), &offboard, &mut out);
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_ACCEPTED);
        let mut out = Sent::default();
        for _ in 0..300 {
            t += 5_000_000;
            fw.step(0.005, t, &mut out);
        }
        assert!(
            out.0
                .iter()
                .any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(_)))
        );
        let Some((_, MavMessage::HEARTBEAT(hb))) = out
            .0
            .iter()
            .find(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_)))
        else {
            panic!("no heartbeat with the failsafe")
        };
        assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
        assert_eq!(px4::main_mode(hb.custom_mode), px4::MAIN_MODE_AUTO);
        assert_eq!(fw.counters().failsafe_events, 1);
    }
}
