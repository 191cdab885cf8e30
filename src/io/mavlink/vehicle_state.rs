//! What the control loop knows about the vehicle ([`VehicleState`], plain `Copy` data)
//! and how one received message updates it ([`VehicleState::apply`]).
//!
//! Angles are radians, positions metres in the vehicle's local NED frame, rates per
//! second. Gimbal angles follow the gimbal protocol v2: pitch positive up, yaw positive
//! to the right, both from the quaternion of GIMBAL_DEVICE_ATTITUDE_STATUS with roll
//! ignored.

use super::config::LinkIds;
use super::discovery::GimbalManagers;
use super::gimbal_angles::{pitch_yaw_from_quaternion, rates_from_angular_velocity};
use super::px4;
use mavlink::MavHeader;
use mavlink::dialects::common::{
    ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
    GIMBAL_MANAGER_INFORMATION_DATA, GIMBAL_MANAGER_STATUS_DATA, GimbalDeviceFlags,
    GimbalManagerCapFlags, GimbalManagerFlags, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavProtocolCapability, MavResult, MavState,
    MavType,
};
use nalgebra::Vector3;

/// The last HEARTBEAT of one component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Heartbeat {
    /// When it was applied (caller's clock, ns).
    pub received_ns: u64,
    /// Vehicle or component type.
    pub mav_type: MavType,
    /// Autopilot class (`MAV_AUTOPILOT_INVALID` for non-autopilot components).
    pub autopilot: MavAutopilot,
    /// `base_mode` bits (`MavModeFlag`).
    pub base_mode: u8,
    /// Autopilot-specific mode (PX4: see [`px4`]).
    pub custom_mode: u32,
    /// System status (e.g. `MAV_STATE_CRITICAL` during a failsafe).
    pub system_status: MavState,
}

impl Heartbeat {
    /// Whether the `MAV_MODE_FLAG_SAFETY_ARMED` bit is set.
    pub fn armed(&self) -> bool {
        self.base_mode & MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED.bits() != 0
    }

    /// Whether the custom mode is PX4 OFFBOARD (and custom modes are enabled).
    pub fn is_px4_offboard(&self) -> bool {
        self.base_mode & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() != 0
            && px4::main_mode(self.custom_mode) == px4::MAIN_MODE_OFFBOARD
    }
}

/// AUTOPILOT_VERSION of the autopilot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotVersion {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// Protocol capabilities.
    pub capabilities: MavProtocolCapability,
    /// Firmware version (major, minor, patch, type bytes from MSB to LSB).
    pub flight_sw_version: u32,
}

/// GIMBAL_MANAGER_INFORMATION: what the gimbal can do and its limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GimbalManagerInfo {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The manager's component id (the sender).
    pub component: u8,
    /// Capability flags.
    pub cap_flags: GimbalManagerCapFlags,
    /// Lowest pitch, rad (positive up).
    pub pitch_min_rad: f64,
    /// Highest pitch, rad.
    pub pitch_max_rad: f64,
    /// Leftmost yaw, rad (positive to the right).
    pub yaw_min_rad: f64,
    /// Rightmost yaw, rad.
    pub yaw_max_rad: f64,
    /// The gimbal device this manager drives (component id, or 1-6).
    pub gimbal_device_id: u8,
}

/// GIMBAL_MANAGER_STATUS: who controls the gimbal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GimbalManagerStatus {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// Manager flags in effect.
    pub flags: GimbalManagerFlags,
    /// (system, component) in primary control, (0, 0) for none.
    pub primary: (u8, u8),
    /// (system, component) in secondary control, (0, 0) for none.
    pub secondary: (u8, u8),
}

/// The frame the yaw of a gimbal attitude is measured in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum YawFrame {
    /// Relative to the vehicle's heading (the rig base or the drone's nose).
    Vehicle,
    /// Relative to North.
    Earth,
}

/// GIMBAL_DEVICE_ATTITUDE_STATUS, converted to angles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GimbalAttitude {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The device's time since boot, ms.
    pub time_boot_ms: u32,
    /// Pitch, rad (positive up).
    pub pitch_rad: f64,
    /// Yaw, rad (positive to the right), in [`Self::yaw_frame`].
    pub yaw_rad: f64,
    /// The frame of the yaw.
    pub yaw_frame: YawFrame,
    /// Pitch rate, rad/s (NaN if the device did not report it).
    pub pitch_rate_rad_s: f64,
    /// Yaw rate, rad/s (NaN if unknown).
    pub yaw_rate_rad_s: f64,
    /// Yaw of the vehicle relative to North, rad (NaN if unknown).
    pub delta_yaw_rad: f64,
    /// Failure flag bits (`GimbalDeviceErrorFlags`), 0 for none.
    pub failure_flags: u32,
}

/// LOCAL_POSITION_NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalPosition {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The autopilot's time since boot, ms.
    pub time_boot_ms: u32,
    /// Position, m, local NED.
    pub position_ned_m: Vector3<f64>,
    /// Velocity, m/s, local NED.
    pub velocity_ned_m_s: Vector3<f64>,
}

/// ATTITUDE of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attitude {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The autopilot's time since boot, ms.
    pub time_boot_ms: u32,
    /// Roll, pitch, yaw, rad.
    pub roll_pitch_yaw_rad: Vector3<f64>,
    /// Body rates (roll, pitch, yaw speed), rad/s.
    pub rates_rad_s: Vector3<f64>,
}

/// The last COMMAND_ACK addressed to us.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandAck {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The component that answered.
    pub from_component: u8,
    /// The acknowledged command.
    pub command: MavCmd,
    /// Its result.
    pub result: MavResult,
}

/// What [`VehicleState::apply`] did with a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Applied {
    /// The state was updated.
    Updated,
    /// The message type is not tracked (or came from a component that does not own it).
    Unhandled,
    /// The message carried an invalid value and was dropped; says which.
    Invalid(&'static str),
}

/// Everything the control loop knows about the vehicle, updated from messages. Plain
/// data (`Copy`, no heap); `None` until the first message of a kind arrives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleState {
    ids: LinkIds,
    /// Last HEARTBEAT of the autopilot component.
    pub autopilot_heartbeat: Option<Heartbeat>,
    /// Last HEARTBEAT of the gimbal device component.
    pub gimbal_heartbeat: Option<Heartbeat>,
    /// Last AUTOPILOT_VERSION.
    pub autopilot_version: Option<AutopilotVersion>,
    /// Last GIMBAL_MANAGER_INFORMATION of the gimbal manager in use (the gimbal's
    /// limits); None until one is chosen ([`Self::use_gimbal_manager`]).
    pub gimbal_manager: Option<GimbalManagerInfo>,
    /// Every gimbal manager heard from (discovery).
    pub gimbal_managers: GimbalManagers,
    /// Last GIMBAL_MANAGER_STATUS.
    pub gimbal_manager_status: Option<GimbalManagerStatus>,
    /// Last GIMBAL_DEVICE_ATTITUDE_STATUS.
    pub gimbal_attitude: Option<GimbalAttitude>,
    /// Last LOCAL_POSITION_NED.
    pub local_position: Option<LocalPosition>,
    /// Last ATTITUDE.
    pub attitude: Option<Attitude>,
    /// Last COMMAND_ACK for us.
    pub last_ack: Option<CommandAck>,
}

impl VehicleState {
    /// An empty state for the vehicle and components named by `ids`.
    pub fn new(ids: LinkIds) -> Self {
        Self {
            ids,
            autopilot_heartbeat: None,
            gimbal_heartbeat: None,
            autopilot_version: None,
            gimbal_manager: None,
            gimbal_managers: GimbalManagers::default(),
            gimbal_manager_status: None,
            gimbal_attitude: None,
            local_position: None,
            attitude: None,
            last_ack: None,
        }
    }

    /// Commands and takes status and limits from the gimbal manager at `component`
    /// from now on (its information, if already heard, becomes the limits).
    pub fn use_gimbal_manager(&mut self, component: u8) {
        self.ids.gimbal_manager_component = component;
        self.gimbal_manager = self.gimbal_managers.get(component);
    }

    /// Whether the autopilot's last HEARTBEAT is at most `timeout_ns` old at `now_ns`
    /// (false before the first one).
    pub fn vehicle_alive(&self, now_ns: u64, timeout_ns: u64) -> bool {
        self.autopilot_heartbeat
            .is_some_and(|h| now_ns.saturating_sub(h.received_ns) <= timeout_ns)
    }

    /// Whether the last GIMBAL_MANAGER_STATUS names us as the primary controller.
    pub fn in_gimbal_control(&self) -> bool {
        self.gimbal_manager_status
            .is_some_and(|s| s.primary == (self.ids.own_system, self.ids.own_component))
    }

    /// Whether the last GIMBAL_MANAGER_STATUS says nobody has primary control.
    pub fn gimbal_control_free(&self) -> bool {
        self.gimbal_manager_status
            .is_some_and(|s| s.primary == (0, 0))
    }

    /// Updates the state from one message that [`classify`](super::classify) accepted.
    /// Values that are not finite (or limits with min > max) are rejected whole: the
    /// previous value stays. Never panics.
    pub fn apply(&mut self, header: &MavHeader, msg: &MavMessage, now_ns: u64) -> Applied {
        let from = header.component_id;
        let ids = self.ids;
        match msg {
            MavMessage::HEARTBEAT(h) => self.apply_heartbeat(from, h, now_ns),
            MavMessage::AUTOPILOT_VERSION(v) if from == ids.autopilot_component => {
                self.apply_autopilot_version(v, now_ns)
            }
            MavMessage::GIMBAL_MANAGER_INFORMATION(g) => {
                self.apply_gimbal_manager_information(from, g, now_ns)
            }
            MavMessage::GIMBAL_MANAGER_STATUS(s) if from == ids.gimbal_manager_component => {
                self.apply_gimbal_manager_status(s, now_ns)
            }
            MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(a) if from == ids.gimbal_device_component => {
                self.apply_gimbal_attitude(a, now_ns)
            }
            MavMessage::LOCAL_POSITION_NED(p) if from == ids.autopilot_component => {
                self.apply_local_position(p, now_ns)
            }
            MavMessage::ATTITUDE(a) if from == ids.autopilot_component => {
                self.apply_attitude(a, now_ns)
            }
            MavMessage::COMMAND_ACK(a) => self.apply_command_ack(from, a, now_ns),
            _ => Applied::Unhandled,
        }
    }

    /// A HEARTBEAT of the autopilot or of the gimbal device (others are unhandled).
    fn apply_heartbeat(&mut self, from: u8, h: &HEARTBEAT_DATA, now_ns: u64) -> Applied {
        let hb = Heartbeat {
            received_ns: now_ns,
            mav_type: h.mavtype,
            autopilot: h.autopilot,
            base_mode: h.base_mode.bits(),
            custom_mode: h.custom_mode,
            system_status: h.system_status,
        };
        if from == self.ids.autopilot_component {
            self.autopilot_heartbeat = Some(hb);
        } else if from == self.ids.gimbal_device_component {
            self.gimbal_heartbeat = Some(hb);
        } else {
            return Applied::Unhandled;
        }
        Applied::Updated
    }

    /// AUTOPILOT_VERSION of the autopilot.
    fn apply_autopilot_version(&mut self, v: &AUTOPILOT_VERSION_DATA, now_ns: u64) -> Applied {
        self.autopilot_version = Some(AutopilotVersion {
            received_ns: now_ns,
            capabilities: v.capabilities,
            flight_sw_version: v.flight_sw_version,
        });
        Applied::Updated
    }

    /// GIMBAL_MANAGER_INFORMATION of any manager (remembered for discovery; the limits
    /// of the one in use): limits not finite or with min > max are invalid.
    fn apply_gimbal_manager_information(
        &mut self,
        from: u8,
        g: &GIMBAL_MANAGER_INFORMATION_DATA,
        now_ns: u64,
    ) -> Applied {
        let limits = [g.pitch_min, g.pitch_max, g.yaw_min, g.yaw_max];
        if limits.iter().any(|v| !v.is_finite()) {
            return Applied::Invalid("GIMBAL_MANAGER_INFORMATION limits not finite");
        }
        if g.pitch_min > g.pitch_max || g.yaw_min > g.yaw_max {
            return Applied::Invalid("GIMBAL_MANAGER_INFORMATION min above max");
        }
        let info = GimbalManagerInfo {
            received_ns: now_ns,
            component: from,
            cap_flags: g.cap_flags,
            pitch_min_rad: f64::from(g.pitch_min),
            pitch_max_rad: f64::from(g.pitch_max),
            yaw_min_rad: f64::from(g.yaw_min),
            yaw_max_rad: f64::from(g.yaw_max),
            gimbal_device_id: g.gimbal_device_id,
        };
        self.gimbal_managers.record(info);
        if from == self.ids.gimbal_manager_component {
            self.gimbal_manager = Some(info);
        }
        Applied::Updated
    }

    /// GIMBAL_MANAGER_STATUS of the manager.
    fn apply_gimbal_manager_status(
        &mut self,
        s: &GIMBAL_MANAGER_STATUS_DATA,
        now_ns: u64,
    ) -> Applied {
        self.gimbal_manager_status = Some(GimbalManagerStatus {
            received_ns: now_ns,
            flags: s.flags,
            primary: (s.primary_control_sysid, s.primary_control_compid),
            secondary: (s.secondary_control_sysid, s.secondary_control_compid),
        });
        Applied::Updated
    }

    /// GIMBAL_DEVICE_ATTITUDE_STATUS of the device, converted to angles: a quaternion
    /// that is not a rotation or an infinite rate is invalid (NaN rates are unknown).
    fn apply_gimbal_attitude(
        &mut self,
        a: &GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
        now_ns: u64,
    ) -> Applied {
        let Some((pitch, yaw)) = pitch_yaw_from_quaternion(a.q) else {
            return Applied::Invalid("GIMBAL_DEVICE_ATTITUDE_STATUS quaternion not a rotation");
        };
        let w = [
            a.angular_velocity_x,
            a.angular_velocity_y,
            a.angular_velocity_z,
        ];
        if w.iter().chain([&a.delta_yaw]).any(|v| v.is_infinite()) {
            return Applied::Invalid("GIMBAL_DEVICE_ATTITUDE_STATUS rate infinite");
        }
        let (pitch_rate, yaw_rate) = rates_from_angular_velocity(w, yaw);
        self.gimbal_attitude = Some(GimbalAttitude {
            received_ns: now_ns,
            time_boot_ms: a.time_boot_ms,
            pitch_rad: pitch,
            yaw_rad: yaw,
            yaw_frame: yaw_frame(a.flags),
            pitch_rate_rad_s: pitch_rate,
            yaw_rate_rad_s: yaw_rate,
            delta_yaw_rad: f64::from(a.delta_yaw),
            failure_flags: a.failure_flags.bits(),
        });
        Applied::Updated
    }

    /// LOCAL_POSITION_NED of the autopilot: a value not finite is invalid.
    fn apply_local_position(&mut self, p: &LOCAL_POSITION_NED_DATA, now_ns: u64) -> Applied {
        let v = [p.x, p.y, p.z, p.vx, p.vy, p.vz];
        if v.iter().any(|x| !x.is_finite()) {
            return Applied::Invalid("LOCAL_POSITION_NED value not finite");
        }
        self.local_position = Some(LocalPosition {
            received_ns: now_ns,
            time_boot_ms: p.time_boot_ms,
            position_ned_m: Vector3::new(p.x, p.y, p.z).cast(),
            velocity_ned_m_s: Vector3::new(p.vx, p.vy, p.vz).cast(),
        });
        Applied::Updated
    }

    /// ATTITUDE of the autopilot: a value not finite is invalid.
    fn apply_attitude(&mut self, a: &ATTITUDE_DATA, now_ns: u64) -> Applied {
        let v = [
            a.roll,
            a.pitch,
            a.yaw,
            a.rollspeed,
            a.pitchspeed,
            a.yawspeed,
        ];
        if v.iter().any(|x| !x.is_finite()) {
            return Applied::Invalid("ATTITUDE value not finite");
        }
        self.attitude = Some(Attitude {
            received_ns: now_ns,
            time_boot_ms: a.time_boot_ms,
            roll_pitch_yaw_rad: Vector3::new(a.roll, a.pitch, a.yaw).cast(),
            rates_rad_s: Vector3::new(a.rollspeed, a.pitchspeed, a.yawspeed).cast(),
        });
        Applied::Updated
    }

    /// A COMMAND_ACK ([`classify`](super::classify) has dropped those addressed elsewhere).
    fn apply_command_ack(&mut self, from: u8, a: &COMMAND_ACK_DATA, now_ns: u64) -> Applied {
        self.last_ack = Some(CommandAck {
            received_ns: now_ns,
            from_component: from,
            command: a.command,
            result: a.result,
        });
        Applied::Updated
    }
}

/// The yaw frame a GIMBAL_DEVICE_ATTITUDE_STATUS declares: the explicit frame flags
/// first, then (for older devices) YAW_LOCK meaning earth frame.
fn yaw_frame(flags: GimbalDeviceFlags) -> YawFrame {
    if flags.contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME) {
        YawFrame::Vehicle
    } else if flags.contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME)
        || flags.contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_LOCK)
    {
        YawFrame::Earth
    } else {
        YawFrame::Vehicle
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mavlink::LinkConfig;
    use crate::io::mavlink::builders::heartbeat_message;
    use crate::io::mavlink::test_support::{from, ids};
    use crate::io::mavlink::{angular_velocity_from_rates, quaternion_from_pitch_yaw};
    use mavlink::dialects::common::{COMMAND_LONG_DATA, GimbalDeviceErrorFlags, MavMessage as M};

    fn attitude_status(q: [f32; 4], w: [f32; 3], flags: GimbalDeviceFlags) -> MavMessage {
        M::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
            time_boot_ms: 1234,
            q,
            angular_velocity_x: w[0],
            angular_velocity_y: w[1],
            angular_velocity_z: w[2],
            failure_flags: GimbalDeviceErrorFlags::empty(),
            flags,
            target_system: 0,
            target_component: 0,
            delta_yaw: f32::NAN,
            delta_yaw_velocity: f32::NAN,
            gimbal_device_id: 0,
        })
    }

    #[test]
    fn heartbeats_are_kept_per_component_with_mode_and_armed() {
        let mut s = VehicleState::new(ids());
        let hb = M::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: px4::custom_mode(px4::MAIN_MODE_OFFBOARD, 0),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        assert!(!s.vehicle_alive(0, 1));
        assert_eq!(s.apply(&from(1), &hb, 100), Applied::Updated);
        let a = s.autopilot_heartbeat.unwrap();
        assert!(a.armed() && a.is_px4_offboard());
        assert_eq!(a.mav_type, MavType::MAV_TYPE_QUADROTOR);
        assert!(s.gimbal_heartbeat.is_none());
        assert!(s.vehicle_alive(100 + 3_000_000_000, 3_000_000_000));
        assert!(!s.vehicle_alive(101 + 3_000_000_000, 3_000_000_000));
        assert_eq!(
            s.apply(&from(154), &heartbeat_message(), 200),
            Applied::Updated
        );
        let g = s.gimbal_heartbeat.unwrap();
        assert!(!g.armed() && !g.is_px4_offboard());
        assert_eq!(g.received_ns, 200);
    }

    #[test]
    fn gimbal_manager_information_gives_limits_and_rejects_nonsense() {
        let mut s = VehicleState::new(ids());
        let info = |pmin: f32, pmax: f32| {
            M::GIMBAL_MANAGER_INFORMATION(GIMBAL_MANAGER_INFORMATION_DATA {
                time_boot_ms: 1,
                cap_flags: GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
                    | GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS,
                roll_min: 0.0,
                roll_max: 0.0,
                pitch_min: pmin,
                pitch_max: pmax,
                yaw_min: -3.0,
                yaw_max: 3.0,
                gimbal_device_id: 154,
            })
        };
        assert_eq!(s.apply(&from(154), &info(-1.5, 0.5), 9), Applied::Updated);
        let g = s.gimbal_manager.unwrap();
        assert_eq!(
            (
                g.pitch_min_rad,
                g.pitch_max_rad,
                g.yaw_min_rad,
                g.yaw_max_rad
            ),
            (-1.5, 0.5, -3.0, 3.0)
        );
        assert!(matches!(
            s.apply(&from(154), &info(f32::NAN, 0.5), 10),
            Applied::Invalid(_)
        ));
        assert!(matches!(
            s.apply(&from(154), &info(0.6, 0.5), 11),
            Applied::Invalid(_)
        ));
        assert_eq!(
            s.gimbal_manager.unwrap().received_ns,
            9,
            "bad messages keep the old limits"
        );
        // Another manager's information is remembered, not taken as the limits.
        assert_eq!(s.apply(&from(1), &info(-1.0, 0.2), 12), Applied::Updated);
        assert_eq!(s.gimbal_manager.unwrap().received_ns, 9);
        assert_eq!(s.gimbal_managers.len(), 2);
        assert_eq!(
            s.gimbal_managers.get(1).unwrap().pitch_max_rad,
            0.2f32 as f64
        );
        // Until one is chosen, none gives the limits.
        let mut d = VehicleState::new(LinkConfig::default().ids());
        d.apply(&from(1), &info(-1.0, 0.2), 1);
        assert!(d.gimbal_manager.is_none() && d.gimbal_managers.get(1).is_some());
        d.use_gimbal_manager(1);
        assert_eq!(d.gimbal_manager.unwrap().component, 1);
    }

    #[test]
    fn gimbal_manager_status_tells_who_is_in_control() {
        let mut s = VehicleState::new(ids());
        let status = |sys, comp| {
            M::GIMBAL_MANAGER_STATUS(GIMBAL_MANAGER_STATUS_DATA {
                time_boot_ms: 1,
                flags: GimbalManagerFlags::empty(),
                gimbal_device_id: 154,
                primary_control_sysid: sys,
                primary_control_compid: comp,
                secondary_control_sysid: 0,
                secondary_control_compid: 0,
            })
        };
        assert!(!s.in_gimbal_control());
        s.apply(&from(154), &status(1, 191), 1);
        assert!(s.in_gimbal_control());
        s.apply(&from(154), &status(255, 190), 2);
        assert!(!s.in_gimbal_control());
        assert_eq!(s.gimbal_manager_status.unwrap().primary, (255, 190));
        // Only the chosen manager's status counts.
        assert_eq!(s.apply(&from(1), &status(1, 191), 3), Applied::Unhandled);
        assert!(!s.in_gimbal_control());
        s.use_gimbal_manager(1);
        s.apply(&from(1), &status(1, 191), 4);
        assert!(s.in_gimbal_control());
    }

    #[test]
    fn gimbal_attitude_is_converted_and_bad_quaternions_dropped() {
        let mut s = VehicleState::new(ids());
        let q = quaternion_from_pitch_yaw(-0.4, 0.8);
        let w = angular_velocity_from_rates(0.1, 0.2, 0.8);
        let frame = GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME;
        assert_eq!(
            s.apply(&from(154), &attitude_status(q, w, frame), 42),
            Applied::Updated
        );
        let a = s.gimbal_attitude.unwrap();
        assert!((a.pitch_rad + 0.4).abs() < 1e-6 && (a.yaw_rad - 0.8).abs() < 1e-6);
        assert!((a.pitch_rate_rad_s - 0.1).abs() < 1e-6 && (a.yaw_rate_rad_s - 0.2).abs() < 1e-6);
        assert_eq!(
            (a.yaw_frame, a.time_boot_ms, a.received_ns),
            (YawFrame::Vehicle, 1234, 42)
        );
        assert!(a.delta_yaw_rad.is_nan());
        let lock = GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_LOCK;
        s.apply(&from(154), &attitude_status(q, [f32::NAN; 3], lock), 43);
        let a = s.gimbal_attitude.unwrap();
        assert_eq!(a.yaw_frame, YawFrame::Earth);
        assert!(a.pitch_rate_rad_s.is_nan(), "unknown rates stay unknown");
        for bad in [[0.0; 4], [f32::NAN, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]] {
            assert!(matches!(
                s.apply(&from(154), &attitude_status(bad, w, frame), 44),
                Applied::Invalid(_)
            ));
        }
        let inf = [f32::INFINITY, 0.0, 0.0];
        assert!(matches!(
            s.apply(&from(154), &attitude_status(q, inf, frame), 45),
            Applied::Invalid(_)
        ));
        assert_eq!(s.gimbal_attitude.unwrap().received_ns, 43);
    }

    #[test]
    fn local_position_and_attitude_are_kept_and_non_finite_values_dropped() {
        let mut s = VehicleState::new(ids());
        let pos = |x: f32| {
            M::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 5,
                x,
                y: 2.0,
                z: -3.0,
                vx: 0.5,
                vy: 0.0,
                vz: -0.1,
            })
        };
        assert_eq!(s.apply(&from(1), &pos(1.0), 1), Applied::Updated);
        let p = s.local_position.unwrap();
        assert_eq!(p.position_ned_m, Vector3::new(1.0, 2.0, -3.0));
        assert!((p.velocity_ned_m_s.z + 0.1).abs() < 1e-7);
        assert!(matches!(
            s.apply(&from(1), &pos(f32::NAN), 2),
            Applied::Invalid(_)
        ));
        assert_eq!(s.local_position.unwrap().received_ns, 1);
        let att = M::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 6,
            roll: 0.0,
            pitch: 0.1,
            yaw: 1.0,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.2,
        });
        assert_eq!(s.apply(&from(1), &att, 3), Applied::Updated);
        assert!((s.attitude.unwrap().roll_pitch_yaw_rad.z - 1.0).abs() < 1e-7);
        assert_eq!(s.apply(&from(154), &att, 4), Applied::Unhandled);
    }

    #[test]
    fn unknown_message_types_are_unhandled_not_errors() {
        let mut s = VehicleState::new(ids());
        let m = M::COMMAND_LONG(COMMAND_LONG_DATA::default());
        assert_eq!(s.apply(&from(1), &m, 1), Applied::Unhandled);
        assert_eq!(s, VehicleState::new(ids()));
    }
}
