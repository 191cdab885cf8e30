//! Setpoints (GIMBAL_MANAGER_SET_PITCHYAW, GIMBAL_MANAGER_SET_ATTITUDE, the gimbal
//! pitch-yaw command, SET_POSITION_TARGET_LOCAL_NED): whether each is obeyed, and the
//! record of every one with its violations.

use super::Firmware;
use crate::io::record::{self, Entry, GimbalValues, PositionValues, Setpoint};
use crate::vehicle::gimbal::{MavAddress, PitchYaw};
use crate::vehicle::multicopter::PositionTarget;
use active_pose::io::mavlink::{pitch_yaw_from_quaternion, rates_from_angular_velocity};
use mavlink::MavHeader;
use mavlink::dialects::common::{
    GIMBAL_MANAGER_SET_ATTITUDE_DATA, GIMBAL_MANAGER_SET_PITCHYAW_DATA, GimbalManagerFlags,
    MavResult, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

impl Firmware {
    /// GIMBAL_MANAGER_SET_PITCHYAW: a streamed gimbal setpoint.
    pub(super) fn on_set_pitch_yaw(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        sender: MavAddress,
        s: &GIMBAL_MANAGER_SET_PITCHYAW_DATA,
    ) {
        let gc = self.cfg.mavlink.gimbal_component;
        let values = GimbalValues {
            pitch_rad: s.pitch,
            yaw_rad: s.yaw,
            pitch_rate_rad_s: s.pitch_rate,
            yaw_rate_rad_s: s.yaw_rate,
            flags: s.flags.bits(),
            gimbal_device_id: s.gimbal_device_id,
        };
        let manager = self.cfg.mavlink.manager_component();
        let addressed = self.addressed(s.target_system, s.target_component, manager)
            && (s.gimbal_device_id == 0 || s.gimbal_device_id == gc);
        let setpoint = Setpoint::GimbalPitchYaw(values);
        self.gimbal_setpoint(now_ns, header, sender, setpoint, addressed, None);
    }

    /// GIMBAL_MANAGER_SET_ATTITUDE: a streamed gimbal setpoint as a quaternion (counted
    /// when malformed).
    pub(super) fn on_set_attitude(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        sender: MavAddress,
        s: &GIMBAL_MANAGER_SET_ATTITUDE_DATA,
    ) {
        let gc = self.cfg.mavlink.gimbal_component;
        let manager = self.cfg.mavlink.manager_component();
        let addressed = self.addressed(s.target_system, s.target_component, manager)
            && (s.gimbal_device_id == 0 || s.gimbal_device_id == gc);
        let heading = self.drone.as_ref().map_or(0.0, |d| d.yaw().angle());
        let (values, malformed) = attitude_values(s, heading, self.gimbal.yaw().angle());
        if malformed.is_some() {
            self.counters.malformed_attitude_setpoints += 1;
        }
        let setpoint = Setpoint::GimbalAttitude(values);
        self.gimbal_setpoint(now_ns, header, sender, setpoint, addressed, malformed);
    }

    /// SET_POSITION_TARGET_LOCAL_NED: a position setpoint for the drone.
    pub(super) fn on_set_position_target(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        s: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    ) {
        let ap = self.cfg.mavlink.autopilot_component;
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

    /// A gimbal setpoint (streamed, or as a command): recorded, and obeyed if it is
    /// addressed to this gimbal, well-formed (`malformed` names what is wrong) and its
    /// sender is in control. Returns the result a command is acknowledged with.
    pub(super) fn gimbal_setpoint(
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
            || v.type_mask & record::mask::FORCE != 0
            || violations.iter().any(|m| m.contains("is controlled but"));
        let why = if !addressed {
            Some("addressed to another system or component")
        } else if unusable {
            Some("unsupported frame, a force, or a non-finite controlled field")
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
                    acceleration_ned_m_s2: v.acceleration(),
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

#[cfg(test)]
mod tests {
    use super::super::test_fixtures::*;
    use super::*;
    use active_pose::io::mavlink::{angular_velocity_from_rates, quaternion_from_pitch_yaw};
    use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};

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
}
