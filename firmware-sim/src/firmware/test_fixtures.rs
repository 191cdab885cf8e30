//! What the firmware's tests share: a firmware built from a shipped config, an outbox
//! that keeps what is sent, and builders of the commands a ground station sends.

use super::{Firmware, Outbox};
use mavlink::MavHeader;
use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult};
use std::path::Path;

/// One second, ns.
pub(super) const S: u64 = 1_000_000_000;

/// Everything sent, with the component it was sent as.
#[derive(Default)]
pub(super) struct Sent(pub(super) Vec<(u8, MavMessage)>);

impl Outbox for Sent {
    fn send(&mut self, component: u8, msg: &MavMessage) {
        self.0.push((component, msg.clone()));
    }
}

/// A firmware booted at 0 from the shipped config `name`.
pub(super) fn firmware(name: &str) -> Firmware {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name);
    Firmware::new(&crate::config::SimConfig::load(&p).unwrap(), 0)
}

/// The header of a frame from `sys`, `comp`.
pub(super) fn from(sys: u32, comp: u8) -> MavHeader {
    MavHeader {
        system_id: sys,
        component_id: comp,
        sequence: 0,
    }
}

/// A COMMAND_LONG to `component` of system 1.
pub(super) fn command(component: u8, command: MavCmd, p: [f32; 7]) -> MavMessage {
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

/// A REQUEST_MESSAGE for message `id` to `component` of system 1.
pub(super) fn request(component: u8, id: u32) -> MavMessage {
    command(
        component,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// The first message sent, which must be a COMMAND_ACK: who sent it, its result and
/// whom it is for.
pub(super) fn ack_of(sent: &Sent) -> (u8, MavResult, u8, u8) {
    match &sent.0[0] {
        (c, MavMessage::COMMAND_ACK(a)) => (*c, a.result, a.target_system, a.target_component),
        other => panic!("expected an ACK first, got {other:?}"),
    }
}
