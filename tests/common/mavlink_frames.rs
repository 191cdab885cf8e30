//! MAVLink frames of `tests/hostile_mavlink.rs`: the vehicle's own messages (heartbeat,
//! gimbal attitude, command ack) framed as MAVLink 2 or 1, and the hostile frames by
//! kind. Included with `#[path]` (not from `mod.rs`: only that test binary sends them).

use active_pose::io::mavlink::quaternion_from_pitch_yaw;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA, GimbalDeviceErrorFlags,
    GimbalDeviceFlags, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult,
    MavState, MavType,
};
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;

pub fn heartbeat(autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

pub fn attitude(yaw_rad: f64) -> MavMessage {
    MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
        time_boot_ms: 1,
        q: quaternion_from_pitch_yaw(-0.1, yaw_rad),
        angular_velocity_x: 0.0,
        angular_velocity_y: 0.0,
        angular_velocity_z: 0.0,
        failure_flags: GimbalDeviceErrorFlags::empty(),
        flags: GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
        target_system: 0,
        target_component: 0,
        delta_yaw: f32::NAN,
        delta_yaw_velocity: f32::NAN,
        gimbal_device_id: 0,
    })
}

pub fn ack_for(system: u8, component: u8) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        result: MavResult::MAV_RESULT_ACCEPTED,
        progress: 0,
        result_param2: 0,
        target_system: system,
        target_component: component,
    })
}

pub fn v2(system: u32, component: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: system,
            component_id: component,
            sequence: 0,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

pub fn v1(system: u8, component: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: u32::from(system),
            component_id: component,
            sequence: 0,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

/// Recomputes the CRC of a MAVLink 2 frame (no signature) after its bytes were edited,
/// with the extra CRC of `message_id`.
pub fn recrc(frame: &mut [u8], message_id: u32) {
    let end = frame.len() - 2;
    let crc = mavlink::calculate_crc(&frame[1..end], MavMessage::extra_crc(message_id));
    frame[end..].copy_from_slice(&crc.to_le_bytes());
}

/// The hostile MAVLink frames, by kind. Wild values ride on every frame that must not
/// reach the state (yaw 3 rad); the vehicle's own frames say yaw 0.1 rad.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Frame {
    /// Random bytes.
    Garbage,
    /// The vehicle's attitude with one payload byte flipped (CRC wrong).
    BadCrc,
    /// The first half of the vehicle's attitude frame.
    Truncated,
    /// A frame whose message id (0xABCDE) the dialect does not know.
    UnknownId,
    /// A HEARTBEAT whose MAV_TYPE is 250 (no such value), with a correct CRC.
    BadEnum,
    /// Attitude from system 7.
    ForeignSystem,
    /// Attitude from component 99 of the vehicle.
    ForeignComponent,
    /// A COMMAND_ACK from the autopilot addressed to 255:190.
    AddressedElsewhere,
    /// The autopilot's HEARTBEAT as MAVLink 1 (the link is MAVLink 2 only).
    Mavlink1,
}

pub const FRAMES: [Frame; 9] = [
    Frame::Garbage,
    Frame::BadCrc,
    Frame::Truncated,
    Frame::UnknownId,
    Frame::BadEnum,
    Frame::ForeignSystem,
    Frame::ForeignComponent,
    Frame::AddressedElsewhere,
    Frame::Mavlink1,
];

pub fn hostile_frame(kind: Frame, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let wild = attitude(3.0);
    match kind {
        Frame::Garbage => {
            let n = rng.random_range(1..280);
            (0..n).map(|_| rng.random()).collect()
        }
        Frame::BadCrc => {
            let mut f = v2(1, 154, &wild);
            f[12] ^= 0x5a;
            f
        }
        Frame::Truncated => {
            let f = v2(1, 154, &wild);
            f[..f.len() / 2].to_vec()
        }
        Frame::UnknownId => {
            let mut f = v2(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
            f[7..10].copy_from_slice(&[0xde, 0xbc, 0x0a]);
            f
        }
        Frame::BadEnum => {
            let mut f = v2(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
            // HEARTBEAT payload: custom_mode (4 bytes), then type.
            f[10 + 4] = 250;
            recrc(&mut f, 0);
            f
        }
        Frame::ForeignSystem => v2(7, 154, &wild),
        Frame::ForeignComponent => v2(1, 99, &wild),
        Frame::AddressedElsewhere => v2(1, 1, &ack_for(255, 190)),
        Frame::Mavlink1 => v1(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4)),
    }
}
