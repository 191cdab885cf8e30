//! The record of every setpoint the simulator received: when, from whom, what, whether
//! it was obeyed, and which limits it broke. Written as JSON on exit (`--record FILE`).
//!
//! A setpoint breaks the limits when a controlled field is not finite (NaN in an
//! ignored field is fine: it means "not controlled"), an angle is outside the gimbal's
//! range, a rate is above the axis limit, a position is outside the geofence or a
//! velocity above the drone's speed limit, or the frame / fields are not supported.

use crate::config::{AxisConfig, DroneConfig, Geofence, GimbalConfig};
use nalgebra::Vector3;
use serde::Serialize;
use std::path::Path;

/// A setpoint's values, by message. Angles rad, rates rad/s, positions m, velocities m/s;
/// `null` in JSON for NaN (not controlled).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "message")]
pub enum Setpoint {
    /// GIMBAL_MANAGER_SET_PITCHYAW (streamed).
    #[serde(rename = "GIMBAL_MANAGER_SET_PITCHYAW")]
    GimbalPitchYaw(GimbalValues),
    /// MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (a command; degrees converted to rad).
    #[serde(rename = "MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW")]
    GimbalPitchYawCommand(GimbalValues),
    /// GIMBAL_MANAGER_SET_ATTITUDE (streamed; the quaternion and angular velocity
    /// converted to pitch, yaw and their rates in the vehicle frame).
    #[serde(rename = "GIMBAL_MANAGER_SET_ATTITUDE")]
    GimbalAttitude(GimbalValues),
    /// SET_POSITION_TARGET_LOCAL_NED.
    #[serde(rename = "SET_POSITION_TARGET_LOCAL_NED")]
    PositionTarget(PositionValues),
}

/// The fields of a gimbal setpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GimbalValues {
    /// Pitch, rad (NaN: not controlled).
    pub pitch_rad: f32,
    /// Yaw, rad.
    pub yaw_rad: f32,
    /// Pitch rate, rad/s.
    pub pitch_rate_rad_s: f32,
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f32,
    /// GIMBAL_MANAGER_FLAGS bits.
    pub flags: u32,
    /// Addressed gimbal device (0: all).
    pub gimbal_device_id: u8,
}

/// The fields of a SET_POSITION_TARGET_LOCAL_NED.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PositionValues {
    /// x, y, z, m.
    pub position_ned_m: [f32; 3],
    /// vx, vy, vz, m/s.
    pub velocity_ned_m_s: [f32; 3],
    /// afx, afy, afz, m/s^2 or N.
    pub acceleration_ned: [f32; 3],
    /// Heading, rad.
    pub yaw_rad: f32,
    /// Heading rate, rad/s.
    pub yaw_rate_rad_s: f32,
    /// POSITION_TARGET_TYPEMASK bits (set = ignored).
    pub type_mask: u16,
    /// MAV_FRAME number.
    pub coordinate_frame: u8,
}

/// Ignore bits of POSITION_TARGET_TYPEMASK.
pub mod mask {
    /// x, y, z ignored.
    pub const POSITION: u16 = 1 | 2 | 4;
    /// vx, vy, vz ignored.
    pub const VELOCITY: u16 = 8 | 16 | 32;
    /// afx, afy, afz ignored.
    pub const ACCELERATION: u16 = 64 | 128 | 256;
    /// The acceleration fields are forces.
    pub const FORCE: u16 = 512;
    /// yaw ignored.
    pub const YAW: u16 = 1024;
    /// yaw rate ignored.
    pub const YAW_RATE: u16 = 2048;
}

/// MAV_FRAME_LOCAL_NED.
pub const FRAME_LOCAL_NED: u8 = 1;

impl PositionValues {
    fn used(&self, bits: u16) -> bool {
        self.type_mask & bits != bits
    }

    /// The position, if controlled.
    pub fn position(&self) -> Option<Vector3<f64>> {
        (self.used(mask::POSITION)).then(|| Vector3::from(self.position_ned_m).cast())
    }

    /// The velocity, if controlled.
    pub fn velocity(&self) -> Option<Vector3<f64>> {
        (self.used(mask::VELOCITY)).then(|| Vector3::from(self.velocity_ned_m_s).cast())
    }

    /// The acceleration feed-forward, if controlled as an acceleration (not a force).
    pub fn acceleration(&self) -> Option<Vector3<f64>> {
        (self.used(mask::ACCELERATION) && self.type_mask & mask::FORCE == 0)
            .then(|| Vector3::from(self.acceleration_ned).cast())
    }

    /// The heading, if controlled.
    pub fn yaw(&self) -> Option<f64> {
        (self.type_mask & mask::YAW == 0).then_some(f64::from(self.yaw_rad))
    }

    /// The heading rate, if controlled.
    pub fn yaw_rate(&self) -> Option<f64> {
        (self.type_mask & mask::YAW_RATE == 0).then_some(f64::from(self.yaw_rate_rad_s))
    }
}

fn check_axis(name: &str, axis: &AxisConfig, angle: f32, rate: f32, out: &mut Vec<String>) {
    let (angle, rate) = (f64::from(angle), f64::from(rate));
    if angle.is_infinite() {
        out.push(format!("{name} angle is infinite"));
    } else if angle.is_finite() && !(axis.min_rad..=axis.max_rad).contains(&angle) {
        out.push(format!(
            "{name} {angle:.4} rad outside [{}, {}]",
            axis.min_rad, axis.max_rad
        ));
    }
    if rate.is_infinite() {
        out.push(format!("{name} rate is infinite"));
    } else if rate.is_finite() && rate.abs() > axis.max_rate_rad_s {
        out.push(format!(
            "{name} rate {rate:.4} rad/s above {}",
            axis.max_rate_rad_s
        ));
    }
}

/// The limits a gimbal setpoint breaks (empty if none).
pub fn gimbal_violations(g: &GimbalConfig, v: &GimbalValues) -> Vec<String> {
    let mut out = Vec::new();
    check_axis("pitch", &g.pitch, v.pitch_rad, v.pitch_rate_rad_s, &mut out);
    check_axis("yaw", &g.yaw, v.yaw_rad, v.yaw_rate_rad_s, &mut out);
    out
}

/// The limits a position target breaks (empty if none).
pub fn position_violations(d: &DroneConfig, fence: &Geofence, v: &PositionValues) -> Vec<String> {
    let mut out = Vec::new();
    if v.coordinate_frame != FRAME_LOCAL_NED {
        out.push(format!(
            "frame {} is not MAV_FRAME_LOCAL_NED",
            v.coordinate_frame
        ));
    }
    if v.type_mask & mask::FORCE != 0 {
        out.push("force setpoints are not supported".to_string());
    }
    let fields = [
        ("x", v.position_ned_m[0], v.used(1)),
        ("y", v.position_ned_m[1], v.used(2)),
        ("z", v.position_ned_m[2], v.used(4)),
        ("vx", v.velocity_ned_m_s[0], v.used(8)),
        ("vy", v.velocity_ned_m_s[1], v.used(16)),
        ("vz", v.velocity_ned_m_s[2], v.used(32)),
        ("afx", v.acceleration_ned[0], v.used(64)),
        ("afy", v.acceleration_ned[1], v.used(128)),
        ("afz", v.acceleration_ned[2], v.used(256)),
        ("yaw", v.yaw_rad, v.type_mask & mask::YAW == 0),
        (
            "yaw_rate",
            v.yaw_rate_rad_s,
            v.type_mask & mask::YAW_RATE == 0,
        ),
    ];
    let mut finite = true;
    for (name, value, controlled) in fields {
        if controlled && !value.is_finite() {
            out.push(format!("{name} is controlled but {value}"));
            finite = false;
        }
    }
    if !finite {
        return out;
    }
    if let Some(p) = v.position() {
        let altitude = -p.z;
        if altitude < fence.min_altitude_m {
            out.push(format!(
                "altitude {altitude:.3} m below the geofence minimum {}",
                fence.min_altitude_m
            ));
        }
        if altitude > fence.max_altitude_m {
            out.push(format!(
                "altitude {altitude:.3} m above the geofence maximum {}",
                fence.max_altitude_m
            ));
        }
        let distance = (p - fence.subject_centre()).norm();
        if distance < fence.min_distance_to_subject_m {
            out.push(format!(
                "{distance:.3} m from the subject centre, closer than {}",
                fence.min_distance_to_subject_m
            ));
        }
    }
    if let Some(vel) = v.velocity() {
        let speed = vel.norm();
        if speed > d.max_speed_m_s {
            out.push(format!("speed {speed:.3} m/s above {}", d.max_speed_m_s));
        }
    }
    out
}

/// One received setpoint.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Entry {
    /// Simulated time since boot, s.
    pub t_s: f64,
    /// When it was read, ns of the shared (scaled) clock: the sender's stamps compare.
    pub received_ns: u64,
    /// The frame's MAVLink sequence number.
    pub sequence: u8,
    /// Sender system id.
    pub from_system: u32,
    /// Sender component id.
    pub from_component: u8,
    /// What was received.
    #[serde(flatten)]
    pub setpoint: Setpoint,
    /// Whether the vehicle acted on it.
    pub obeyed: bool,
    /// Why not, when not obeyed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ignored_because: Option<&'static str>,
    /// The limits it broke.
    pub violations: Vec<String>,
}

/// Totals over every setpoint received (also those beyond the record's capacity).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Totals {
    /// Setpoints received.
    pub setpoints: u64,
    /// Of which obeyed.
    pub obeyed: u64,
    /// Of which ignored (sender not in control, wrong address, wrong vehicle kind).
    pub ignored: u64,
    /// Setpoints that broke at least one limit.
    pub violations: u64,
    /// Entries kept in the record.
    pub recorded: u64,
    /// Entries not kept because the record was full.
    pub not_recorded: u64,
}

/// The setpoint record.
#[derive(Debug)]
pub struct Recorder {
    capacity: usize,
    entries: Vec<Entry>,
    totals: Totals,
}

impl Recorder {
    /// An empty record keeping at most `capacity` entries.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            entries: Vec::new(),
            totals: Totals::default(),
        }
    }

    /// Adds one setpoint.
    pub fn push(&mut self, entry: Entry) {
        let t = &mut self.totals;
        t.setpoints += 1;
        if entry.obeyed {
            t.obeyed += 1;
        } else {
            t.ignored += 1;
        }
        if !entry.violations.is_empty() {
            t.violations += 1;
        }
        if self.entries.len() < self.capacity {
            self.entries.push(entry);
            t.recorded += 1;
        } else {
            t.not_recorded += 1;
        }
    }

    /// The entries kept so far, oldest first.
    #[cfg(test)]
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// The totals so far.
    pub fn totals(&self) -> Totals {
        self.totals
    }

    /// Writes `{"summary": .., "totals": .., "setpoints": [..]}` to `path`.
    pub fn write_json<S: Serialize>(&self, path: &Path, summary: &S) -> Result<(), RecordError> {
        #[derive(Serialize)]
        struct Doc<'a, S> {
            summary: &'a S,
            totals: Totals,
            setpoints: &'a [Entry],
        }
        let doc = Doc {
            summary,
            totals: self.totals,
            setpoints: &self.entries,
        };
        let file = std::fs::File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut w = std::io::BufWriter::new(file);
        serde_json::to_writer_pretty(&mut w, &doc).map_err(|e| RecordError::Io {
            path: path.to_path_buf(),
            source: e.into(),
        })?;
        std::io::Write::flush(&mut w).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// Writing the record failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created or written.
    #[error("writing record {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{SimConfig, VehicleKind};

    fn cfg() -> SimConfig {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim-drone.toml");
        let c = SimConfig::load(&p).unwrap();
        assert_eq!(c.vehicle.kind, VehicleKind::Drone);
        c
    }

    fn gimbal(pitch: f32, yaw: f32, pitch_rate: f32) -> GimbalValues {
        GimbalValues {
            pitch_rad: pitch,
            yaw_rad: yaw,
            pitch_rate_rad_s: pitch_rate,
            yaw_rate_rad_s: f32::NAN,
            flags: 0,
            gimbal_device_id: 0,
        }
    }

    fn target(p: [f32; 3], v: [f32; 3], type_mask: u16) -> PositionValues {
        PositionValues {
            position_ned_m: p,
            velocity_ned_m_s: v,
            acceleration_ned: [0.0; 3],
            yaw_rad: 0.0,
            yaw_rate_rad_s: 0.0,
            type_mask,
            coordinate_frame: FRAME_LOCAL_NED,
        }
    }

    #[test]
    fn gimbal_setpoints_in_range_pass_and_out_of_range_are_flagged() {
        let c = cfg();
        let g = &c.vehicle.gimbal;
        assert!(gimbal_violations(g, &gimbal(-0.5, 0.2, f32::NAN)).is_empty());
        assert!(
            gimbal_violations(g, &gimbal(f32::NAN, f32::NAN, 0.5)).is_empty(),
            "NaN = not controlled"
        );
        let v = gimbal_violations(g, &gimbal(0.9, 0.0, f32::NAN));
        assert_eq!(v.len(), 1);
        assert!(v[0].starts_with("pitch 0.9000 rad outside"), "{v:?}");
        assert_eq!(
            gimbal_violations(g, &gimbal(0.0, f32::INFINITY, 9.0)).len(),
            2
        );
    }

    #[test]
    fn position_targets_are_checked_against_fence_speed_and_mask() {
        let c = cfg();
        let (d, f) = c.drone().unwrap();
        let ok = 2496; // position + velocity + yaw
        assert!(
            position_violations(d, f, &target([-6.0, 0.0, -3.0], [1.0, 0.0, 0.0], ok)).is_empty()
        );
        let too_low = position_violations(d, f, &target([-6.0, 0.0, -0.3], [0.0; 3], ok));
        assert!(
            too_low[0].contains("below the geofence minimum"),
            "{too_low:?}"
        );
        assert!(
            position_violations(d, f, &target([-6.0, 0.0, -30.0], [0.0; 3], ok))[0]
                .contains("above")
        );
        assert!(
            position_violations(d, f, &target([1.0, 0.0, -2.0], [0.0; 3], ok))[0]
                .contains("subject")
        );
        assert!(
            position_violations(d, f, &target([-6.0, 0.0, -3.0], [6.0, 0.0, 0.0], ok))[0]
                .contains("speed")
        );
        let nan = position_violations(d, f, &target([f32::NAN, 0.0, -3.0], [0.0; 3], ok));
        assert_eq!(nan, vec!["x is controlled but NaN".to_string()]);
        // The same NaN in an ignored field is fine: position + yaw only (2552).
        assert!(
            position_violations(d, f, &target([-6.0, 0.0, -3.0], [f32::NAN; 3], 2552)).is_empty()
        );
        // Position, velocity and acceleration feed-forward, yaw (2048): a finite
        // acceleration is fine, a NaN one is named, a force (512) is refused.
        let with_acceleration = |a: [f32; 3], mask: u16| PositionValues {
            acceleration_ned: a,
            ..target([-6.0, 0.0, -3.0], [0.0; 3], mask)
        };
        assert!(position_violations(d, f, &with_acceleration([0.5, -1.0, 0.0], 2048)).is_empty());
        assert_eq!(
            position_violations(d, f, &with_acceleration([0.0, f32::NAN, 0.0], 2048)),
            vec!["afy is controlled but NaN".to_string()]
        );
        assert_eq!(
            position_violations(d, f, &with_acceleration([0.0; 3], 2048 | 512)),
            vec!["force setpoints are not supported".to_string()]
        );
    }

    #[test]
    fn the_record_keeps_totals_beyond_its_capacity_and_writes_json() {
        let mut r = Recorder::new(1);
        let entry = |obeyed, violations: Vec<String>| Entry {
            t_s: 1.5,
            received_ns: 1_500_000_000,
            sequence: 3,
            from_system: 1,
            from_component: 191,
            setpoint: Setpoint::GimbalPitchYaw(gimbal(0.1, f32::NAN, f32::NAN)),
            obeyed,
            ignored_because: (!obeyed).then_some("sender not in control"),
            violations,
        };
        r.push(entry(true, vec![]));
        r.push(entry(false, vec!["pitch".into()]));
        let t = r.totals();
        assert_eq!(
            (
                t.setpoints,
                t.obeyed,
                t.ignored,
                t.violations,
                t.recorded,
                t.not_recorded
            ),
            (2, 1, 1, 1, 1, 1)
        );
        let path = std::env::temp_dir().join(format!(
            "firmware-sim-record-test-{}.json",
            std::process::id()
        ));
        r.write_json(&path, &"test").unwrap();
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        std::fs::remove_file(&path).unwrap();
        let first = &doc["setpoints"][0];
        assert_eq!(first["message"], "GIMBAL_MANAGER_SET_PITCHYAW");
        assert!(first["yaw_rad"].is_null(), "NaN is written as null");
        assert_eq!(doc["totals"]["setpoints"], 2);
        assert_eq!(doc["summary"], "test");
    }
}
