//! The simulator's TOML configuration (`config/sim-gimbal.toml`, `config/sim-drone.toml`):
//! loading with errors that name the file and the key, and range checks of every value.
//! Units are in the key names: `_rad`, `_rad_s` (rad/s), `_rad_s2`, `_m`, `_m_s`,
//! `_m_s2`, `_s`, `_hz`. Times and rates are simulated time (see `--time-scale`).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Loading a config file failed.
#[derive(Debug, thiserror::Error)]
pub enum SimConfigError {
    /// The file could not be read.
    #[error("reading config {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not TOML, or not this schema (unknown key, wrong type, missing table).
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A value is out of range or contradicts another one.
    #[error("config {path}: {key} = {value}: expected {expected}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key, e.g. `vehicle.gimbal.pitch.max_rad`.
        key: String,
        /// The value as read.
        value: String,
        /// What would be accepted.
        expected: &'static str,
    },
}

/// The whole simulator configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// `[mavlink]`: endpoint and ids.
    #[serde(default)]
    pub mavlink: MavlinkConfig,
    /// `[vehicle]`: what is simulated and its limits.
    pub vehicle: VehicleConfig,
    /// `[telemetry]`: stream rates.
    #[serde(default)]
    pub telemetry: TelemetryConfig,
    /// `[record]`: the setpoint record.
    #[serde(default)]
    pub record: RecordConfig,
    // `[camera]`: the virtual camera's table goes here (added with camera.rs).
}

/// `[mavlink]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// `udpin:ADDR:PORT` (listen; answer every peer heard from, default
    /// `udpin:127.0.0.1:14580`) or `udpout:HOST:PORT` (also send to that address from
    /// an ephemeral port, like PX4 SITL's ground-station link).
    pub endpoint: String,
    /// The vehicle's system id, 1-255. Default 1.
    pub system_id: u8,
    /// The autopilot's component id, 1-255. Default 1.
    pub autopilot_component: u8,
    /// The gimbal device's component id, 1-255 (also the manager's when
    /// `gimbal_manager = "device"`). Default 154.
    pub gimbal_component: u8,
    /// Where the gimbal manager runs: `"device"` (default, a MAVLink gimbal that is its
    /// own manager at `gimbal_component`) or `"autopilot"` (the manager answers as
    /// `autopilot_component`, as on PX4 and ArduPilot 4.3+).
    pub gimbal_manager: GimbalManagerAt,
    /// Most peers (ground stations, companions) answered at once, 1-64. Default 8;
    /// when full, the peer heard from least recently is replaced.
    pub max_peers: usize,
    /// MAVLink 2 signing (`active_pose::io::mavlink::signing`): `off` (default), `sign` (sign what
    /// the vehicle sends, accept unsigned frames, reject badly signed ones) or
    /// `require` (also reject unsigned frames). `--signing` overrides it.
    pub signing: active_pose::io::mavlink::signing::SigningMode,
    /// The key file (64 hex digits or `passphrase:TEXT`, owner-only permissions),
    /// needed unless signing is off. Relative to the working directory.
    /// `--signing-key` overrides it.
    pub signing_key: Option<PathBuf>,
    /// The vehicle's link id in the signatures it sends, 0-255. Default 0.
    pub signing_link_id: u8,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            endpoint: "udpin:127.0.0.1:14580".to_string(),
            system_id: 1,
            autopilot_component: 1,
            gimbal_component: 154,
            gimbal_manager: GimbalManagerAt::Device,
            max_peers: 8,
            signing: active_pose::io::mavlink::signing::SigningMode::Off,
            signing_key: None,
            signing_link_id: 0,
        }
    }
}

/// Which component runs the gimbal manager (`[mavlink] gimbal_manager`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GimbalManagerAt {
    /// The gimbal device is its own manager.
    #[default]
    Device,
    /// The autopilot runs the manager; the device only moves and reports attitude.
    Autopilot,
}

impl MavlinkConfig {
    /// The gimbal manager's component id.
    pub fn manager_component(&self) -> u8 {
        match self.gimbal_manager {
            GimbalManagerAt::Device => self.gimbal_component,
            GimbalManagerAt::Autopilot => self.autopilot_component,
        }
    }
}

/// What is simulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VehicleKind {
    /// An orbital pan-tilt rig: yaw = azimuth, pitch = elevation, fixed base.
    Gimbal,
    /// A multicopter with a pitch (and yaw) gimbal.
    Drone,
}

/// `[vehicle]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// `"gimbal"` or `"drone"`.
    pub kind: VehicleKind,
    /// Fixed physics step, s, in [0.0005, 0.05]. Default 0.005 (200 Hz).
    #[serde(default = "default_physics_step_s")]
    pub physics_step_s: f64,
    /// `[vehicle.gimbal]`: the gimbal's axes (the rig, or the drone's camera gimbal).
    pub gimbal: GimbalConfig,
    /// `[vehicle.drone]`: required when kind = "drone".
    #[serde(default)]
    pub drone: Option<DroneConfig>,
    /// `[vehicle.geofence]`: required when kind = "drone"; setpoints outside are flagged.
    #[serde(default)]
    pub geofence: Option<Geofence>,
}

fn default_physics_step_s() -> f64 {
    0.005
}

/// `[vehicle.gimbal]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GimbalConfig {
    /// `[vehicle.gimbal.pitch]`, positive up.
    pub pitch: AxisConfig,
    /// `[vehicle.gimbal.yaw]`, positive to the right, relative to the vehicle.
    pub yaw: AxisConfig,
}

/// One limited axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    /// Lowest angle, rad, in [-2 pi, 2 pi].
    pub min_rad: f64,
    /// Highest angle, rad, above `min_rad`, at most 2 pi.
    pub max_rad: f64,
    /// Largest rate, rad/s, in (0, 20].
    pub max_rate_rad_s: f64,
    /// Largest acceleration, rad/s^2, in (0, 200].
    pub max_accel_rad_s2: f64,
    /// First-order lag of the servo, s, in [0, 1] (0: none). Default 0.03.
    #[serde(default = "default_lag_s")]
    pub lag_time_constant_s: f64,
    /// Angle at start, rad, within [min_rad, max_rad]. Default 0.
    #[serde(default)]
    pub initial_rad: f64,
}

fn default_lag_s() -> f64 {
    0.03
}

/// `[vehicle.drone]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DroneConfig {
    /// Largest speed, m/s, in (0, 30]; setpoints asking for more are flagged.
    pub max_speed_m_s: f64,
    /// Largest acceleration, m/s^2, in (0, 30].
    pub max_accel_m_s2: f64,
    /// Position loop gain, 1/s, in (0, 20]. Default 1.5.
    #[serde(default = "default_position_gain")]
    pub position_gain_1_s: f64,
    /// Velocity loop gain, 1/s, in (0, 50]. Default 4.
    #[serde(default = "default_velocity_gain")]
    pub velocity_gain_1_s: f64,
    /// PX4's COM_OF_LOSS_T: seconds without setpoints in offboard before the failsafe
    /// (hold position), in (0, 60]. Default 1.
    #[serde(default = "default_offboard_loss")]
    pub offboard_loss_timeout_s: f64,
    /// Whether the vehicle starts armed and hovering (in Hold) at the initial position.
    /// Default true; when false it starts disarmed and must be armed by command.
    #[serde(default = "default_true")]
    pub start_armed: bool,
    /// Position at start, m, local NED (z negative up).
    pub initial_position_ned_m: [f64; 3],
    /// Heading at start, rad. Default 0.
    #[serde(default)]
    pub initial_yaw_rad: f64,
    /// `[vehicle.drone.yaw]`: heading dynamics (wraps, no min/max).
    pub yaw: YawConfig,
}

fn default_position_gain() -> f64 {
    1.5
}
fn default_velocity_gain() -> f64 {
    4.0
}
fn default_offboard_loss() -> f64 {
    1.0
}
fn default_true() -> bool {
    true
}

/// `[vehicle.drone.yaw]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YawConfig {
    /// Largest yaw rate, rad/s, in (0, 20].
    pub max_rate_rad_s: f64,
    /// Largest yaw acceleration, rad/s^2, in (0, 200].
    pub max_accel_rad_s2: f64,
    /// First-order lag, s, in [0, 1]. Default 0.03.
    #[serde(default = "default_lag_s")]
    pub lag_time_constant_s: f64,
}

/// `[vehicle.geofence]`: where setpoints may go (checked, flagged, not enforced).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geofence {
    /// Lowest altitude above home (-z), m, >= 0.
    pub min_altitude_m: f64,
    /// Highest altitude above home, m, above `min_altitude_m`, at most 1000.
    pub max_altitude_m: f64,
    /// Closest distance to the subject centre, m, >= 0.
    pub min_distance_to_subject_m: f64,
    /// The subject centre, m, local NED.
    pub subject_centre_ned_m: [f64; 3],
}

impl Geofence {
    /// The subject centre as a vector.
    pub fn subject_centre(&self) -> Vector3<f64> {
        Vector3::from(self.subject_centre_ned_m)
    }
}

/// `[telemetry]`: stream rates, Hz of simulated time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryConfig {
    /// HEARTBEAT of each component, in [0.2, 10]. Default 1.
    pub heartbeat_hz: f64,
    /// GIMBAL_MANAGER_STATUS, in [1, 5]. Default 2 (also sent on every change).
    pub gimbal_manager_status_hz: f64,
    /// GIMBAL_DEVICE_ATTITUDE_STATUS, in [1, 100]. Default 10.
    pub gimbal_attitude_hz: f64,
    /// LOCAL_POSITION_NED (drone), in [30, 250]. Default 50.
    pub local_position_hz: f64,
    /// ATTITUDE (drone), in [30, 250]. Default 50.
    pub attitude_hz: f64,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            heartbeat_hz: 1.0,
            gimbal_manager_status_hz: 2.0,
            gimbal_attitude_hz: 10.0,
            local_position_hz: 50.0,
            attitude_hz: 50.0,
        }
    }
}

/// `[record]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Most setpoints kept in the record, in [1, 10,000,000]. Default 200,000; later
    /// ones are still counted and checked.
    pub max_setpoints: usize,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            max_setpoints: 200_000,
        }
    }
}

/// Range checks while validating one file.
struct Check<'a> {
    path: &'a Path,
}

impl Check<'_> {
    fn fail(&self, key: &str, value: impl ToString, expected: &'static str) -> SimConfigError {
        SimConfigError::Invalid {
            path: self.path.to_path_buf(),
            key: key.to_string(),
            value: value.to_string(),
            expected,
        }
    }

    fn range(
        &self,
        key: &str,
        v: f64,
        lo: f64,
        hi: f64,
        expected: &'static str,
    ) -> Result<(), SimConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.fail(key, v, expected))
        }
    }

    fn positive(
        &self,
        key: &str,
        v: f64,
        hi: f64,
        expected: &'static str,
    ) -> Result<(), SimConfigError> {
        if v.is_finite() && v > 0.0 && v <= hi {
            Ok(())
        } else {
            Err(self.fail(key, v, expected))
        }
    }

    fn id(&self, key: &str, v: u8) -> Result<(), SimConfigError> {
        if v == 0 {
            Err(self.fail(key, v, "an id in 1..=255 (0 is the broadcast address)"))
        } else {
            Ok(())
        }
    }

    fn axis(&self, key: &str, a: &AxisConfig) -> Result<(), SimConfigError> {
        let tau = std::f64::consts::TAU;
        self.range(
            &format!("{key}.min_rad"),
            a.min_rad,
            -tau,
            tau,
            "rad in [-2 pi, 2 pi]",
        )?;
        self.range(
            &format!("{key}.max_rad"),
            a.max_rad,
            -tau,
            tau,
            "rad in [-2 pi, 2 pi]",
        )?;
        if a.max_rad <= a.min_rad {
            return Err(self.fail(
                &format!("{key}.max_rad"),
                a.max_rad,
                "a value above min_rad",
            ));
        }
        self.positive(
            &format!("{key}.max_rate_rad_s"),
            a.max_rate_rad_s,
            20.0,
            "rad/s in (0, 20]",
        )?;
        self.positive(
            &format!("{key}.max_accel_rad_s2"),
            a.max_accel_rad_s2,
            200.0,
            "rad/s^2 in (0, 200]",
        )?;
        self.range(
            &format!("{key}.lag_time_constant_s"),
            a.lag_time_constant_s,
            0.0,
            1.0,
            "s in [0, 1]",
        )?;
        self.range(
            &format!("{key}.initial_rad"),
            a.initial_rad,
            a.min_rad,
            a.max_rad,
            "rad within [min_rad, max_rad]",
        )
    }

    fn vector(&self, key: &str, v: &[f64; 3]) -> Result<(), SimConfigError> {
        if v.iter().all(|x| x.is_finite() && x.abs() <= 10_000.0) {
            Ok(())
        } else {
            Err(self.fail(
                key,
                format!("{v:?}"),
                "three finite metres, each within +-10 km",
            ))
        }
    }

    /// `[mavlink]`: the endpoint's scheme, the ids, the peer count and the signing key.
    fn mavlink(&self, m: &MavlinkConfig) -> Result<(), SimConfigError> {
        if !(m.endpoint.starts_with("udpin:") || m.endpoint.starts_with("udpout:")) {
            return Err(self.fail(
                "mavlink.endpoint",
                format!("{:?}", m.endpoint),
                "udpin:ADDR:PORT or udpout:HOST:PORT",
            ));
        }
        self.id("mavlink.system_id", m.system_id)?;
        self.id("mavlink.autopilot_component", m.autopilot_component)?;
        self.id("mavlink.gimbal_component", m.gimbal_component)?;
        if m.gimbal_component == m.autopilot_component {
            return Err(self.fail(
                "mavlink.gimbal_component",
                m.gimbal_component,
                "a component id other than the autopilot's",
            ));
        }
        if !(1..=64).contains(&m.max_peers) {
            return Err(self.fail("mavlink.max_peers", m.max_peers, "a count in 1..=64"));
        }
        if m.signing != active_pose::io::mavlink::signing::SigningMode::Off
            && m.signing_key.is_none()
        {
            return Err(self.fail(
                "mavlink.signing_key",
                "(missing)",
                "a key file when signing is \"sign\" or \"require\"",
            ));
        }
        Ok(())
    }

    /// `[vehicle]`: the physics step, the gimbal's axes and, for a drone, its tables.
    fn vehicle(&self, v: &VehicleConfig) -> Result<(), SimConfigError> {
        self.range(
            "vehicle.physics_step_s",
            v.physics_step_s,
            0.0005,
            0.05,
            "s in [0.0005, 0.05]",
        )?;
        self.axis("vehicle.gimbal.pitch", &v.gimbal.pitch)?;
        self.axis("vehicle.gimbal.yaw", &v.gimbal.yaw)?;
        if v.kind == VehicleKind::Drone {
            let Some(d) = &v.drone else {
                return Err(self.fail(
                    "vehicle.drone",
                    "(missing)",
                    "a [vehicle.drone] table when kind = \"drone\"",
                ));
            };
            self.drone(d)?;
            let Some(g) = &v.geofence else {
                return Err(self.fail(
                    "vehicle.geofence",
                    "(missing)",
                    "a [vehicle.geofence] table when kind = \"drone\"",
                ));
            };
            self.geofence(g)?;
        }
        Ok(())
    }

    /// `[vehicle.drone]`.
    fn drone(&self, d: &DroneConfig) -> Result<(), SimConfigError> {
        self.positive(
            "vehicle.drone.max_speed_m_s",
            d.max_speed_m_s,
            30.0,
            "m/s in (0, 30]",
        )?;
        self.positive(
            "vehicle.drone.max_accel_m_s2",
            d.max_accel_m_s2,
            30.0,
            "m/s^2 in (0, 30]",
        )?;
        self.positive(
            "vehicle.drone.position_gain_1_s",
            d.position_gain_1_s,
            20.0,
            "1/s in (0, 20]",
        )?;
        self.positive(
            "vehicle.drone.velocity_gain_1_s",
            d.velocity_gain_1_s,
            50.0,
            "1/s in (0, 50]",
        )?;
        self.positive(
            "vehicle.drone.offboard_loss_timeout_s",
            d.offboard_loss_timeout_s,
            60.0,
            "s in (0, 60]",
        )?;
        self.vector(
            "vehicle.drone.initial_position_ned_m",
            &d.initial_position_ned_m,
        )?;
        if d.initial_position_ned_m[2] > 0.0 {
            return Err(self.fail(
                "vehicle.drone.initial_position_ned_m",
                format!("{:?}", d.initial_position_ned_m),
                "z <= 0 (NED: the ground is z = 0)",
            ));
        }
        self.range(
            "vehicle.drone.initial_yaw_rad",
            d.initial_yaw_rad,
            -std::f64::consts::PI,
            std::f64::consts::PI,
            "rad in [-pi, pi]",
        )?;
        self.positive(
            "vehicle.drone.yaw.max_rate_rad_s",
            d.yaw.max_rate_rad_s,
            20.0,
            "rad/s in (0, 20]",
        )?;
        self.positive(
            "vehicle.drone.yaw.max_accel_rad_s2",
            d.yaw.max_accel_rad_s2,
            200.0,
            "rad/s^2 in (0, 200]",
        )?;
        self.range(
            "vehicle.drone.yaw.lag_time_constant_s",
            d.yaw.lag_time_constant_s,
            0.0,
            1.0,
            "s in [0, 1]",
        )
    }

    /// `[vehicle.geofence]`.
    fn geofence(&self, g: &Geofence) -> Result<(), SimConfigError> {
        self.range(
            "vehicle.geofence.min_altitude_m",
            g.min_altitude_m,
            0.0,
            1000.0,
            "m in [0, 1000]",
        )?;
        self.range(
            "vehicle.geofence.max_altitude_m",
            g.max_altitude_m,
            0.0,
            1000.0,
            "m in [0, 1000]",
        )?;
        if g.max_altitude_m <= g.min_altitude_m {
            return Err(self.fail(
                "vehicle.geofence.max_altitude_m",
                g.max_altitude_m,
                "a value above min_altitude_m",
            ));
        }
        self.range(
            "vehicle.geofence.min_distance_to_subject_m",
            g.min_distance_to_subject_m,
            0.0,
            1000.0,
            "m in [0, 1000]",
        )?;
        self.vector(
            "vehicle.geofence.subject_centre_ned_m",
            &g.subject_centre_ned_m,
        )
    }

    /// `[telemetry]`: the stream rates.
    fn telemetry(&self, t: &TelemetryConfig) -> Result<(), SimConfigError> {
        self.range(
            "telemetry.heartbeat_hz",
            t.heartbeat_hz,
            0.2,
            10.0,
            "Hz in [0.2, 10]",
        )?;
        self.range(
            "telemetry.gimbal_manager_status_hz",
            t.gimbal_manager_status_hz,
            1.0,
            5.0,
            "Hz in [1, 5]",
        )?;
        self.range(
            "telemetry.gimbal_attitude_hz",
            t.gimbal_attitude_hz,
            1.0,
            100.0,
            "Hz in [1, 100]",
        )?;
        self.range(
            "telemetry.local_position_hz",
            t.local_position_hz,
            30.0,
            250.0,
            "Hz in [30, 250]",
        )?;
        self.range(
            "telemetry.attitude_hz",
            t.attitude_hz,
            30.0,
            250.0,
            "Hz in [30, 250]",
        )
    }

    /// `[record]`.
    fn record(&self, r: &RecordConfig) -> Result<(), SimConfigError> {
        if !(1..=10_000_000).contains(&r.max_setpoints) {
            return Err(self.fail(
                "record.max_setpoints",
                r.max_setpoints,
                "a count in 1..=10000000",
            ));
        }
        Ok(())
    }
}

impl SimConfig {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Self, SimConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates config text; `path` only names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, SimConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| SimConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks every value; `path` names the file in the error.
    pub fn validate(&self, path: &Path) -> Result<(), SimConfigError> {
        let c = Check { path };
        c.mavlink(&self.mavlink)?;
        c.vehicle(&self.vehicle)?;
        c.telemetry(&self.telemetry)?;
        c.record(&self.record)
    }

    /// The drone's settings and geofence, when the vehicle is a drone (validated to
    /// exist then).
    pub fn drone(&self) -> Option<(&DroneConfig, &Geofence)> {
        match (
            self.vehicle.kind,
            &self.vehicle.drone,
            &self.vehicle.geofence,
        ) {
            (VehicleKind::Drone, Some(d), Some(g)) => Some((d, g)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .join(name)
    }

    #[test]
    fn gimbal_manager_defaults_to_the_device_and_parses_autopilot() {
        let m = MavlinkConfig::default();
        assert_eq!(
            (m.gimbal_manager, m.manager_component()),
            (GimbalManagerAt::Device, 154)
        );
        let m: MavlinkConfig = toml::from_str("gimbal_manager = \"autopilot\"\n").unwrap();
        assert_eq!(m.manager_component(), 1);
        assert!(toml::from_str::<MavlinkConfig>("gimbal_manager = \"camera\"\n").is_err());
    }

    #[test]
    fn shipped_configs_load_and_match_their_kind() {
        let g = SimConfig::load(&shipped("sim-gimbal.toml")).unwrap();
        assert_eq!(g.vehicle.kind, VehicleKind::Gimbal);
        assert!(g.drone().is_none());
        let d = SimConfig::load(&shipped("sim-drone.toml")).unwrap();
        assert_eq!(d.vehicle.kind, VehicleKind::Drone);
        let (drone, fence) = d.drone().unwrap();
        assert_eq!(
            drone.offboard_loss_timeout_s, 1.0,
            "PX4's COM_OF_LOSS_T default"
        );
        assert!(fence.max_altitude_m > fence.min_altitude_m);
        assert_eq!(
            (
                d.mavlink.system_id,
                d.mavlink.autopilot_component,
                d.mavlink.gimbal_component
            ),
            (1, 1, 154)
        );
    }

    fn with(edit: &str, replace: &str) -> Result<SimConfig, SimConfigError> {
        let text = std::fs::read_to_string(shipped("sim-drone.toml")).unwrap();
        assert!(text.contains(edit), "{edit}");
        SimConfig::parse(&text.replacen(edit, replace, 1), Path::new("x.toml"))
    }

    #[test]
    fn bad_values_are_reported_with_file_and_key() {
        let cases = [
            (
                "max_speed_m_s = 5.0",
                "max_speed_m_s = -1.0",
                "vehicle.drone.max_speed_m_s",
            ),
            (
                "min_altitude_m = 0.5",
                "min_altitude_m = 100.0",
                "vehicle.geofence.max_altitude_m",
            ),
            ("system_id = 1", "system_id = 0", "mavlink.system_id"),
            (
                "gimbal_attitude_hz = 10.0",
                "gimbal_attitude_hz = 0.0",
                "telemetry.gimbal_attitude_hz",
            ),
        ];
        for (from, to, key) in cases {
            let e = with(from, to).unwrap_err();
            let msg = e.to_string();
            assert!(
                msg.starts_with("config x.toml: ") && msg.contains(key),
                "{msg}"
            );
        }
        let e = with("[vehicle.geofence]", "[vehicle.fence]").unwrap_err();
        assert!(matches!(e, SimConfigError::Parse { .. }), "{e}");
        let e = with("kind = \"drone\"", "kind = \"boat\"").unwrap_err();
        assert!(e.to_string().contains("boat"), "{e}");
    }

    /// One rule per row, each broken in a copy of the shipped drone config: the error
    /// names the file, the dotted key and the value.
    #[test]
    fn every_contradictory_or_out_of_range_value_fails_naming_file_key_and_value() {
        let cases: &[(&str, &str, &str, &str)] = &[
            // (text in sim-drone.toml, replacement, key, value)
            (
                "endpoint = \"udpin:127.0.0.1:14580\"",
                "endpoint = \"tcp:127.0.0.1:5760\"",
                "mavlink.endpoint",
                "tcp:127.0.0.1:5760",
            ),
            ("system_id = 1", "system_id = 0", "mavlink.system_id", "0"),
            (
                "autopilot_component = 1",
                "autopilot_component = 0",
                "mavlink.autopilot_component",
                "0",
            ),
            (
                "gimbal_component = 154",
                "gimbal_component = 1",
                "mavlink.gimbal_component",
                "1",
            ),
            ("max_peers = 8", "max_peers = 0", "mavlink.max_peers", "0"),
            (
                "physics_step_s = 0.005",
                "physics_step_s = 0.0",
                "vehicle.physics_step_s",
                "0",
            ),
            (
                "min_rad = -1.5708",
                "min_rad = 0.6",
                "vehicle.gimbal.pitch.max_rad",
                "0.5236",
            ),
            (
                "min_rad = -1.5708",
                "min_rad = 0.5236",
                "vehicle.gimbal.pitch.max_rad",
                "0.5236",
            ),
            (
                "min_rad = -1.0",
                "min_rad = -7.0",
                "vehicle.gimbal.yaw.min_rad",
                "-7",
            ),
            (
                "max_rate_rad_s = 2.0",
                "max_rate_rad_s = 0.0",
                "vehicle.gimbal.pitch.max_rate_rad_s",
                "0",
            ),
            (
                "max_accel_rad_s2 = 10.0",
                "max_accel_rad_s2 = -10.0",
                "vehicle.gimbal.pitch.max_accel_rad_s2",
                "-10",
            ),
            (
                "lag_time_constant_s = 0.02",
                "lag_time_constant_s = 2.0",
                "vehicle.gimbal.pitch.lag_time_constant_s",
                "2",
            ),
            (
                "initial_rad = 0.0",
                "initial_rad = 1.0",
                "vehicle.gimbal.pitch.initial_rad",
                "1",
            ),
            (
                "max_speed_m_s = 5.0",
                "max_speed_m_s = -1.0",
                "vehicle.drone.max_speed_m_s",
                "-1",
            ),
            (
                "max_accel_m_s2 = 3.0",
                "max_accel_m_s2 = 0.0",
                "vehicle.drone.max_accel_m_s2",
                "0",
            ),
            (
                "position_gain_1_s = 1.5",
                "position_gain_1_s = nan",
                "vehicle.drone.position_gain_1_s",
                "NaN",
            ),
            (
                "velocity_gain_1_s = 4.0",
                "velocity_gain_1_s = 0.0",
                "vehicle.drone.velocity_gain_1_s",
                "0",
            ),
            (
                "offboard_loss_timeout_s = 1.0",
                "offboard_loss_timeout_s = 0.0",
                "vehicle.drone.offboard_loss_timeout_s",
                "0",
            ),
            (
                "initial_position_ned_m = [2.75, 0.0, -1.355]",
                "initial_position_ned_m = [2.75, 0.0, 1.0]",
                "vehicle.drone.initial_position_ned_m",
                "[2.75, 0.0, 1.0]",
            ),
            (
                "initial_position_ned_m = [2.75, 0.0, -1.355]",
                "initial_position_ned_m = [inf, 0.0, -1.355]",
                "vehicle.drone.initial_position_ned_m",
                "inf",
            ),
            (
                "initial_yaw_rad = 0.0",
                "initial_yaw_rad = 4.0",
                "vehicle.drone.initial_yaw_rad",
                "4",
            ),
            (
                "max_rate_rad_s = 1.5",
                "max_rate_rad_s = 0.0",
                "vehicle.drone.yaw.max_rate_rad_s",
                "0",
            ),
            (
                "max_accel_rad_s2 = 4.0",
                "max_accel_rad_s2 = 0.0",
                "vehicle.drone.yaw.max_accel_rad_s2",
                "0",
            ),
            (
                "min_altitude_m = 0.5",
                "min_altitude_m = 100.0",
                "vehicle.geofence.max_altitude_m",
                "20",
            ),
            (
                "min_altitude_m = 0.5",
                "min_altitude_m = 20.0",
                "vehicle.geofence.max_altitude_m",
                "20",
            ),
            (
                "min_altitude_m = 0.5",
                "min_altitude_m = -1.0",
                "vehicle.geofence.min_altitude_m",
                "-1",
            ),
            (
                "min_distance_to_subject_m = 1.5",
                "min_distance_to_subject_m = -1.5",
                "vehicle.geofence.min_distance_to_subject_m",
                "-1.5",
            ),
            (
                "subject_centre_ned_m = [0.0, 0.0, -1.355]",
                "subject_centre_ned_m = [0.0, nan, -1.355]",
                "vehicle.geofence.subject_centre_ned_m",
                "NaN",
            ),
            (
                "heartbeat_hz = 1.0",
                "heartbeat_hz = 0.0",
                "telemetry.heartbeat_hz",
                "0",
            ),
            (
                "gimbal_manager_status_hz = 2.0",
                "gimbal_manager_status_hz = 50.0",
                "telemetry.gimbal_manager_status_hz",
                "50",
            ),
            (
                "gimbal_attitude_hz = 10.0",
                "gimbal_attitude_hz = 0.0",
                "telemetry.gimbal_attitude_hz",
                "0",
            ),
            (
                "local_position_hz = 50.0",
                "local_position_hz = 1.0",
                "telemetry.local_position_hz",
                "1",
            ),
            (
                "attitude_hz = 50.0",
                "attitude_hz = 1000.0",
                "telemetry.attitude_hz",
                "1000",
            ),
            (
                "max_setpoints = 200000",
                "max_setpoints = 0",
                "record.max_setpoints",
                "0",
            ),
        ];
        for (from, to, key, value) in cases {
            let msg = match with(from, to) {
                Ok(_) => panic!("{to} accepted"),
                Err(e) => e.to_string(),
            };
            assert!(
                msg.starts_with("config x.toml: ")
                    && msg.contains(&format!("{key} = "))
                    && msg.contains(value),
                "{to}: {msg}"
            );
        }
    }

    #[test]
    fn a_drone_without_its_tables_is_refused() {
        let text = std::fs::read_to_string(shipped("sim-gimbal.toml")).unwrap();
        let e = SimConfig::parse(
            &text.replacen("kind = \"gimbal\"", "kind = \"drone\"", 1),
            Path::new("g.toml"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("vehicle.drone"), "{e}");
    }
}
