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
//! - `[mavlink] gimbal_manager = "autopilot"` moves the gimbal manager to the autopilot's
//!   component (PX4, ArduPilot 4.3+): GIMBAL_MANAGER_INFORMATION and _STATUS, configure
//!   and the setpoints are then the autopilot's, and the gimbal denies them.
//! - Unknown commands get MAV_RESULT_UNSUPPORTED, malformed parameters
//!   MAV_RESULT_DENIED, requests for messages a component does not produce DENIED.
//!   Commands for other systems or for components that do not exist get no answer,
//!   as on a real network.

mod commands;
mod messages;
mod setpoints;
mod streams;

use crate::config::SimConfig;
use crate::io::record::Recorder;
use crate::vehicle::gimbal::{GimbalManager, MavAddress};
use crate::vehicle::multicopter::{Multicopter, StepEvent};
use crate::vehicle::pose::VehiclePose;
use commands::Command;
use mavlink::MavHeader;
use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};
use serde::Serialize;
use streams::Streams;

/// Where replies and telemetry go.
pub trait Outbox {
    /// Sends `msg` as component `component` of the vehicle.
    fn send(&mut self, component: u8, msg: &MavMessage);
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

/// The firmware of one vehicle.
#[derive(Debug)]
pub struct Firmware {
    cfg: SimConfig,
    boot_ns: u64,
    gimbal: GimbalManager,
    drone: Option<Multicopter>,
    recorder: Recorder,
    counters: FirmwareCounters,
    streams: Streams,
}

impl Firmware {
    /// The vehicle of `cfg` (validated), booted at simulated time `boot_ns`.
    pub fn new(cfg: &SimConfig, boot_ns: u64) -> Self {
        Self {
            cfg: cfg.clone(),
            boot_ns,
            gimbal: GimbalManager::new(&cfg.vehicle.gimbal),
            drone: cfg.drone().map(|(d, _)| Multicopter::new(d)),
            recorder: Recorder::new(cfg.record.max_setpoints),
            counters: FirmwareCounters::default(),
            streams: Streams::new(&cfg.telemetry, boot_ns),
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
            MavMessage::COMMAND_LONG(c) => {
                self.command(now_ns, header, sender, Command::from(c), out);
            }
            MavMessage::COMMAND_INT(c) => {
                self.command(now_ns, header, sender, Command::from(c), out);
            }
            MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(s) => {
                self.on_set_pitch_yaw(now_ns, header, sender, s);
            }
            MavMessage::GIMBAL_MANAGER_SET_ATTITUDE(s) => {
                self.on_set_attitude(now_ns, header, sender, s);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                self.on_set_position_target(now_ns, header, s);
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
}

#[cfg(test)]
mod test_fixtures;

#[cfg(test)]
mod tests {
    use super::test_fixtures::*;
    use active_pose::io::mavlink::px4;
    use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavState};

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
