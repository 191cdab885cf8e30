//! Commands (COMMAND_LONG, COMMAND_INT): which component they are for, what each
//! component does with them, and the COMMAND_ACK (with any requested message) that
//! answers them.

use super::messages::protocol_version;
use super::{Firmware, Outbox};
use crate::io::record::{GimbalValues, Setpoint};
use crate::vehicle::gimbal::MavAddress;
use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_INT_DATA, COMMAND_LONG_DATA, MavCmd, MavMessage, MavModeFlag,
    MavResult,
};

/// A command from COMMAND_LONG or COMMAND_INT, with COMMAND_INT's x and y as floats.
#[derive(Clone, Copy, Debug)]
pub(super) struct Command {
    command: MavCmd,
    params: [f32; 7],
    target_system: u8,
    target_component: u8,
}

impl From<&COMMAND_LONG_DATA> for Command {
    fn from(c: &COMMAND_LONG_DATA) -> Self {
        Self {
            command: c.command,
            params: [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ],
            target_system: c.target_system,
            target_component: c.target_component,
        }
    }
}

impl From<&COMMAND_INT_DATA> for Command {
    fn from(c: &COMMAND_INT_DATA) -> Self {
        Self {
            command: c.command,
            params: [
                c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
            ],
            target_system: c.target_system,
            target_component: c.target_component,
        }
    }
}

impl Firmware {
    /// Whether a command is for the gimbal manager: configure, pitch-yaw, or a request
    /// for GIMBAL_MANAGER_INFORMATION (280) or GIMBAL_MANAGER_STATUS (281).
    fn is_manager_command(c: &Command) -> bool {
        match c.command {
            MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
            | MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => true,
            MavCmd::MAV_CMD_REQUEST_MESSAGE => matches!(Self::requested_id(c), Some(280 | 281)),
            _ => false,
        }
    }

    /// The component a broadcast (target 0) command goes to.
    fn default_component(&self, c: &Command) -> u8 {
        let (_, ap, gc) = self.ids();
        let gimbal_message = matches!(c.params[0] as u32, 280..=288);
        if Self::is_manager_command(c) {
            self.cfg.mavlink.manager_component()
        } else if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && gimbal_message {
            gc
        } else {
            ap
        }
    }

    /// Answers a command for one of this vehicle's components with a COMMAND_ACK from
    /// that component, followed by the reply it asked for, if any; commands for anyone
    /// else are counted and go unanswered.
    pub(super) fn command(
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
        let manager = self.cfg.mavlink.manager_component();
        let for_manager = Self::is_manager_command(&c);
        let (result, reply) = if (component == manager && for_manager) || component == gc {
            if component == gc && gc != manager && for_manager {
                // A gimbal device whose manager runs on the autopilot.
                match c.command {
                    MavCmd::MAV_CMD_REQUEST_MESSAGE => (MavResult::MAV_RESULT_DENIED, None),
                    _ => (MavResult::MAV_RESULT_UNSUPPORTED, None),
                }
            } else {
                self.gimbal_command(now_ns, header, sender, &c)
            }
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

    /// A command for the autopilot: its result and reply.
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

    /// A command for the gimbal manager: its result and reply.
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
}

#[cfg(test)]
mod tests {
    use super::super::test_fixtures::*;
    use mavlink::dialects::common::{MavCmd, MavMessage, MavProtocolCapability, MavResult};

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
    fn an_autopilot_manager_answers_as_the_autopilot_and_the_device_denies() {
        let mut fw = firmware("sim-gimbal.toml");
        fw.cfg.mavlink.gimbal_manager = crate::config::GimbalManagerAt::Autopilot;
        let mut out = Sent::default();
        fw.handle(S, &from(1, 191), &request(1, 280), &mut out);
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_ACCEPTED);
        let MavMessage::GIMBAL_MANAGER_INFORMATION(info) = &out.0[1].1 else {
            panic!("{:?}", out.0[1])
        };
        assert_eq!((out.0[1].0, info.gimbal_device_id), (1, 154));
        let mut out = Sent::default();
        fw.handle(S, &from(1, 191), &request(154, 280), &mut out);
        assert_eq!(ack_of(&out), (154, MavResult::MAV_RESULT_DENIED, 1, 191));
        let mut out = Sent::default();
        fw.handle(S, &from(1, 191), &request(154, 283), &mut out);
        assert_eq!(
            ack_of(&out).1,
            MavResult::MAV_RESULT_ACCEPTED,
            "device info"
        );
        let configure = |component| {
            command(
                component,
                MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                [-2.0, -2.0, -1.0, -1.0, 0.0, 0.0, 0.0],
            )
        };
        let mut out = Sent::default();
        fw.handle(S, &from(1, 191), &configure(154), &mut out);
        assert_eq!(ack_of(&out).1, MavResult::MAV_RESULT_UNSUPPORTED);
        let mut out = Sent::default();
        fw.handle(S, &from(1, 191), &configure(1), &mut out);
        assert_eq!(ack_of(&out), (1, MavResult::MAV_RESULT_ACCEPTED, 1, 191));
        assert!(matches!(
            out.0[1],
            (1, MavMessage::GIMBAL_MANAGER_STATUS(_))
        ));
        let mut out = Sent::default();
        fw.telemetry(2 * S, &mut out);
        assert!(out.0.iter().any(|(c, m)| *c == 1
            && matches!(m, MavMessage::GIMBAL_MANAGER_STATUS(s) if s.primary_control_compid == 191)));
        assert!(
            out.0
                .iter()
                .all(|(c, m)| !matches!(m, MavMessage::GIMBAL_MANAGER_STATUS(_)) || *c == 1)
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
}
