//! The messages the firmware sends, built from its state: HEARTBEAT of each component,
//! AUTOPILOT_VERSION, HOME_POSITION, PROTOCOL_VERSION, the gimbal manager's and device's
//! information and status, LOCAL_POSITION_NED and ATTITUDE; and which of them each
//! component produces on request.

use super::Firmware;
use crate::config::VehicleKind;
use crate::vehicle::multicopter::FlightMode;
use crate::vehicle::pose::VehiclePose;
use active_pose::io::mavlink::{angular_velocity_from_rates, px4, quaternion_from_pitch_yaw};
use mavlink::MessageData;
use mavlink::dialects::common::{
    ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
    GIMBAL_DEVICE_INFORMATION_DATA, GIMBAL_MANAGER_INFORMATION_DATA, GIMBAL_MANAGER_STATUS_DATA,
    GimbalDeviceCapFlags, GimbalDeviceCapFlagsU16, GimbalDeviceErrorFlags, GimbalDeviceFlags,
    GimbalManagerCapFlags, GimbalManagerFlags, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavMessage, MavModeFlag, MavProtocolCapability,
    MavState, MavType,
};
// PROTOCOL_VERSION is deprecated (2025-11) but older ground stations and MAVSDK still
// ask for it; it is answered where it is requested.
#[allow(deprecated)]
use mavlink::dialects::common::PROTOCOL_VERSION_DATA;

/// Firmware version reported in AUTOPILOT_VERSION: 1.15.0, official release.
const FLIGHT_SW_VERSION: u32 = (1 << 24) | (15 << 16) | 255;

/// HOME_POSITION: the CMU Panoptic studio, Pittsburgh (degE7, mm).
const HOME_LAT_E7: i32 = 404_433_000;
const HOME_LON_E7: i32 = -799_436_000;
const HOME_ALT_MM: i32 = 300_000;

/// MAVLink version field of HEARTBEAT.
const HEARTBEAT_MAVLINK_VERSION: u8 = 3;

impl Firmware {
    /// The message with id `id` from the autopilot, if it produces one.
    #[allow(deprecated)] // PROTOCOL_VERSION
    pub(super) fn autopilot_message(&self, id: u32, now_ns: u64) -> Option<MavMessage> {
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

    /// The message with id `id` from the gimbal manager and device, if they produce one.
    pub(super) fn gimbal_message(&self, id: u32, now_ns: u64) -> Option<MavMessage> {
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

    pub(super) fn autopilot_heartbeat(&self) -> MavMessage {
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

    pub(super) fn autopilot_version(&self) -> MavMessage {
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

    pub(super) fn gimbal_manager_status(&self, now_ns: u64) -> MavMessage {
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

    pub(super) fn gimbal_attitude_status(&self, pose: &VehiclePose) -> MavMessage {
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

    pub(super) fn local_position_ned(&self, pose: &VehiclePose) -> MavMessage {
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

    pub(super) fn attitude_message(&self, pose: &VehiclePose) -> MavMessage {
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

pub(super) fn gimbal_heartbeat() -> MavMessage {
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
pub(super) fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}
