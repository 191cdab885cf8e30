//! The messages the controller sends, built from plain values (pure): its heartbeat,
//! COMMAND_LONGs, gimbal angle setpoints and offboard position targets, with the type
//! mask and flags they carry.

use super::config::LinkIds;
use super::error::SendError;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, GIMBAL_MANAGER_SET_PITCHYAW_DATA, GimbalManagerFlags, HEARTBEAT_DATA,
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavState, MavType,
    PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::Vector3;

/// MAVLink version field of HEARTBEAT (MAVLink 2 framing, protocol version 3).
const HEARTBEAT_MAVLINK_VERSION: u8 = 3;

/// The SET_POSITION_TARGET_LOCAL_NED type mask of
/// [`MavlinkLink::send_position_target`](super::MavlinkLink::send_position_target):
/// position, velocity, acceleration and yaw used (PX4 and ArduPilot take the velocity
/// and the acceleration as feed-forward of the position); yaw rate (2048) ignored; the
/// force bit (512) clear, so `afx..afz` are accelerations. Equals 2048.
pub const POSITION_TARGET_TYPE_MASK: PositionTargetTypemask =
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;

/// One offboard setpoint: where the vehicle should be, how fast it should be moving
/// there and how it should be accelerating (local NED), and its heading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionTarget {
    /// Position, m.
    pub position_ned_m: Vector3<f64>,
    /// Velocity feed-forward, m/s.
    pub velocity_ned_m_s: Vector3<f64>,
    /// Acceleration feed-forward, m/s².
    pub acceleration_ned_m_s2: Vector3<f64>,
    /// Heading, rad.
    pub yaw_rad: f64,
}

/// The gimbal manager flags of
/// [`MavlinkLink::send_gimbal_pitch_yaw`](super::MavlinkLink::send_gimbal_pitch_yaw).
const PITCH_YAW_FLAGS: GimbalManagerFlags = GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
    .union(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK)
    .union(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME);

pub(super) fn heartbeat_message() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: HEARTBEAT_MAVLINK_VERSION,
    })
}

pub(super) fn command_long(
    ids: &LinkIds,
    component: u8,
    command: MavCmd,
    p: [f32; 7],
) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: ids.vehicle_system,
        target_component: component,
        confirmation: 0,
    })
}

pub(super) fn request_message_command(ids: &LinkIds, component: u8, message_id: u32) -> MavMessage {
    // Message ids are below 2^24, so f32 holds them exactly.
    let id = message_id as f32;
    command_long(
        ids,
        component,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// DO_GIMBAL_MANAGER_CONFIGURE for the primary control pair (sysid, compid); the
/// secondary pair is left unchanged (-1) and all devices are addressed (param7 = 0).
pub(super) fn gimbal_configure_command(ids: &LinkIds, sysid: f32, compid: f32) -> MavMessage {
    command_long(
        ids,
        ids.gimbal_manager_component,
        MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        [sysid, compid, -1.0, -1.0, 0.0, 0.0, 0.0],
    )
}

pub(super) fn gimbal_pitch_yaw_message(
    ids: &LinkIds,
    pitch_rad: f64,
    yaw_rad: f64,
) -> Result<MavMessage, SendError> {
    finite("pitch_rad", pitch_rad)?;
    finite("yaw_rad", yaw_rad)?;
    Ok(MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(
        GIMBAL_MANAGER_SET_PITCHYAW_DATA {
            flags: PITCH_YAW_FLAGS,
            pitch: pitch_rad as f32,
            yaw: yaw_rad as f32,
            pitch_rate: f32::NAN,
            yaw_rate: f32::NAN,
            target_system: ids.vehicle_system,
            target_component: ids.gimbal_manager_component,
            gimbal_device_id: 0,
        },
    ))
}

pub(super) fn position_target_message(
    ids: &LinkIds,
    now_ns: u64,
    target: &PositionTarget,
) -> Result<MavMessage, SendError> {
    let PositionTarget {
        position_ned_m: p,
        velocity_ned_m_s: v,
        acceleration_ned_m_s2: a,
        yaw_rad,
    } = *target;
    for (field, value) in [
        ("position_ned_m.x", p.x),
        ("position_ned_m.y", p.y),
        ("position_ned_m.z", p.z),
        ("velocity_ned_m_s.x", v.x),
        ("velocity_ned_m_s.y", v.y),
        ("velocity_ned_m_s.z", v.z),
        ("acceleration_ned_m_s2.x", a.x),
        ("acceleration_ned_m_s2.y", a.y),
        ("acceleration_ned_m_s2.z", a.z),
        ("yaw_rad", yaw_rad),
    ] {
        finite(field, value)?;
    }
    Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            // time_boot_ms wraps after 49.7 days, as on every autopilot.
            time_boot_ms: (now_ns / 1_000_000) as u32,
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            vx: v.x as f32,
            vy: v.y as f32,
            vz: v.z as f32,
            afx: a.x as f32,
            afy: a.y as f32,
            afz: a.z as f32,
            yaw: yaw_rad as f32,
            // Ignored by the type mask; NaN says "not controlled" as well.
            yaw_rate: f32::NAN,
            type_mask: POSITION_TARGET_TYPE_MASK,
            target_system: ids.vehicle_system,
            target_component: ids.autopilot_component,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        },
    ))
}

fn finite(field: &'static str, v: f64) -> Result<(), SendError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(SendError::NonFinite { field })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mavlink::test_support::ids;
    use mavlink::dialects::common::MavMessage as M;

    #[test]
    fn position_target_type_mask_follows_the_px4_bit_values() {
        // Ignore bits (PX4): pos 1/2/4, vel 8/16/32, acc 64/128/256, force 512,
        // yaw 1024, yaw rate 2048.
        assert_eq!(POSITION_TARGET_TYPE_MASK.bits(), 2048);
        let position_and_yaw = POSITION_TARGET_TYPE_MASK
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE;
        assert_eq!(
            position_and_yaw.bits(),
            2552,
            "PX4's documented position + yaw mask"
        );
    }

    #[test]
    fn position_target_message_carries_frame_mask_and_values() {
        let ids = ids();
        let target = PositionTarget {
            position_ned_m: Vector3::new(1.0, -2.0, -5.0),
            velocity_ned_m_s: Vector3::new(0.5, 0.0, 0.0),
            acceleration_ned_m_s2: Vector3::new(0.0, -1.5, 0.25),
            yaw_rad: 0.25,
        };
        let m = position_target_message(&ids, 12_345_678_901, &target).unwrap();
        let M::SET_POSITION_TARGET_LOCAL_NED(d) = m else {
            panic!("wrong message {m:?}");
        };
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(d.type_mask.bits(), 2048);
        assert_eq!((d.x, d.y, d.z, d.vx, d.yaw), (1.0, -2.0, -5.0, 0.5, 0.25));
        assert_eq!((d.afx, d.afy, d.afz), (0.0, -1.5, 0.25));
        assert!(d.yaw_rate.is_nan());
        assert_eq!(
            (d.target_system, d.target_component, d.time_boot_ms),
            (1, 1, 12_345)
        );
        for (bad, field) in [
            (
                PositionTarget {
                    position_ned_m: Vector3::new(f64::NAN, 0.0, 0.0),
                    ..target
                },
                "position_ned_m.x",
            ),
            (
                PositionTarget {
                    acceleration_ned_m_s2: Vector3::new(0.0, 0.0, f64::INFINITY),
                    ..target
                },
                "acceleration_ned_m_s2.z",
            ),
        ] {
            assert_eq!(
                position_target_message(&ids, 0, &bad),
                Err(SendError::NonFinite { field })
            );
        }
    }

    #[test]
    fn gimbal_messages_address_the_manager_with_angles_only() {
        let ids = ids();
        let M::GIMBAL_MANAGER_SET_PITCHYAW(d) = gimbal_pitch_yaw_message(&ids, -0.3, 1.2).unwrap()
        else {
            panic!("wrong message");
        };
        assert_eq!((d.pitch, d.yaw), (-0.3, 1.2));
        assert!(d.pitch_rate.is_nan() && d.yaw_rate.is_nan());
        assert_eq!(
            (d.target_system, d.target_component, d.gimbal_device_id),
            (1, 154, 0)
        );
        assert_eq!(d.flags.bits(), 4 + 8 + 32);
        assert_eq!(
            gimbal_pitch_yaw_message(&ids, 0.0, f64::INFINITY),
            Err(SendError::NonFinite { field: "yaw_rad" })
        );
        let M::COMMAND_LONG(take) = gimbal_configure_command(&ids, 1.0, 191.0) else {
            panic!("wrong message");
        };
        assert_eq!(take.command, MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE);
        assert_eq!(
            (
                take.param1,
                take.param2,
                take.param3,
                take.param4,
                take.param7
            ),
            (1.0, 191.0, -1.0, -1.0, 0.0)
        );
        assert_eq!((take.target_system, take.target_component), (1, 154));
        let M::COMMAND_LONG(req) = request_message_command(&ids, 154, 280) else {
            panic!("wrong message");
        };
        assert_eq!(
            (req.command, req.param1, req.target_component),
            (MavCmd::MAV_CMD_REQUEST_MESSAGE, 280.0, 154)
        );
    }
}
