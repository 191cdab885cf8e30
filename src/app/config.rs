//! TOML configuration files: loading with errors that name the file, the key and the
//! problem, and range validation of every value.

use crate::sim::world::EstimatorParams;
use std::path::{Path, PathBuf};

/// Loading a configuration file failed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading config {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown key, wrong type).
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A value is outside its range.
    #[error("config {path}: [{table}] {problem}")]
    Range {
        /// The file.
        path: PathBuf,
        /// The TOML table holding the value.
        table: &'static str,
        /// What is wrong.
        problem: crate::sim::world::estimator::ParamError,
    },
}

/// The synthetic world's settings (`config/world.toml`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// The simulated estimator.
    pub estimator: EstimatorParams,
}

impl WorldConfig {
    /// Reads and validates a world config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates world config text; `path` only names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.estimator
            .validate()
            .map_err(|problem| ConfigError::Range {
                path: path.to_path_buf(),
                table: "estimator",
                problem,
            })?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_world_config_equals_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/world.toml");
        assert_eq!(WorldConfig::load(&path).unwrap(), WorldConfig::default());
    }

    #[test]
    fn unknown_key_is_named() {
        let e =
            WorldConfig::parse("[estimator]\nnoise_mn = 3.0\n", Path::new("w.toml")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("w.toml") && msg.contains("noise_mn"), "{msg}");
    }

    #[test]
    fn out_of_range_and_nan_values_are_named() {
        for text in [
            "[estimator]\nswap_probability = 1.5\n",
            "[estimator]\nswap_probability = nan\n",
        ] {
            let msg = WorldConfig::parse(text, Path::new("w.toml"))
                .unwrap_err()
                .to_string();
            assert!(
                msg.contains("swap_probability") && msg.contains("0..=1"),
                "{msg}"
            );
        }
    }

    #[test]
    fn wrong_type_is_named() {
        let msg = WorldConfig::parse("[estimator]\nbias_mm = \"big\"\n", Path::new("w.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("bias_mm"), "{msg}");
    }
}

/// Which vehicle carries the camera.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum VehicleKind {
    /// An orbital pan-tilt rig over the MAVLink gimbal protocol v2.
    #[default]
    Gimbal,
    /// A multicopter in offboard mode orbiting the subject.
    Drone,
}

/// Which policy picks the viewpoints.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// k distinct random cameras per active-view.
    Random,
    /// k views equally spaced in azimuth.
    MaxAzim,
    /// k views, each the unvisited camera that best faces the estimated people's torso
    /// fronts past nobody else.
    Front,
    /// Views as `front` takes them, until the mean detector confidence of the views
    /// reaches `stop_confidence`, at most `[loop] max_views`.
    FrontAuto,
    /// The learned Pose-DRL agent (`[policy] weights`).
    #[default]
    PoseDrl,
}

/// `[transport]`: the iceoryx2 services.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransportConfig {
    /// Service name prefix (`<prefix>/observation`, ...); distinct per vehicle on a host.
    pub prefix: String,
}

impl Default for TransportConfig {
    fn default() -> Self {
        Self {
            prefix: "active-pose".into(),
        }
    }
}

/// `[motion]`: trajectory limits and the vehicle.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    /// The vehicle kind.
    pub vehicle: VehicleKind,
    /// Azimuth axis limits (rad/s, rad/s^2, rad/s^3).
    pub azimuth: crate::algo::motion::AxisLimits,
    /// Elevation axis limits (rad/s, rad/s^2, rad/s^3).
    pub elevation: crate::algo::motion::AxisLimits,
    /// Drone only: orbit radius about the subject centre, m.
    pub radius_m: f64,
    /// Drone only: the geofence every setpoint must satisfy.
    pub geofence: crate::algo::motion::Geofence,
    /// Drone only: most speed a setpoint may ask for, m/s.
    pub max_speed_m_s: f64,
    /// Drone only: the acceleration the vehicle can give, m/s² (PX4: MPC_ACC_HOR); the
    /// planned trajectory stays within it so that the vehicle can track it.
    pub max_accel_m_s2: f64,
    /// Drone only: switch to offboard mode at start (never done unless true).
    pub allow_offboard: bool,
    /// Drone only: arm at start (never done unless true).
    pub allow_arm: bool,
    /// Drone only: after the vehicle's offboard-loss failsafe put it in Hold in flight
    /// (a host stall broke the setpoint stream), ask for offboard again, at most 3 times
    /// per loss and never from a mode a pilot chose. Needs `allow_offboard`.
    pub reenter_offboard: bool,
}

impl Default for MotionConfig {
    fn default() -> Self {
        let axis = crate::algo::motion::AxisLimits {
            max_velocity: 1.0,
            max_acceleration: 2.0,
            max_jerk: 10.0,
        };
        Self {
            vehicle: VehicleKind::Gimbal,
            azimuth: axis,
            elevation: axis,
            radius_m: 2.75,
            geofence: crate::algo::motion::Geofence {
                min_altitude_m: 0.5,
                max_altitude_m: 4.5,
                min_distance_m: 1.5,
            },
            max_speed_m_s: 3.0,
            max_accel_m_s2: 3.0,
            allow_offboard: false,
            allow_arm: false,
            reenter_offboard: false,
        }
    }
}

/// The shipped multi-target policy trained in time-freeze, flying the gimbal.
pub const TIME_FREEZE_WEIGHTS: &str = "models/pose-drl-m-travel.safetensors";
/// The shipped multi-target policy trained in real time, flying the gimbal: the
/// default of `[policy] weights` (a real vehicle flies in real time).
pub const REAL_TIME_WEIGHTS: &str = "models/pose-drl-m-realtime.safetensors";

/// `[policy]`: the viewpoint policy.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Which policy.
    pub kind: PolicyKind,
    /// Views per active-view for the fixed-k baselines (1..=16).
    pub views: usize,
    /// Seed of the policy's randomness.
    pub seed: u64,
    /// The Pose-DRL weights (safetensors from `active-pose train`), for `pose-drl`.
    pub weights: Option<std::path::PathBuf>,
    /// How the Pose-DRL network stores its dense weights: "f32" (exact, the default)
    /// or "f16" (rounded at load time; see [`crate::algo::agent::network::Precision`]).
    pub precision: crate::algo::agent::network::Precision,
    /// For `front-auto`: stop when the mean detector confidence (mean joint confidence,
    /// 0..1) of the active-view's views reaches this. Default: the threshold tuned on
    /// the val split for multi-target mode (models/front-auto.toml), as the loop's
    /// front baseline looks at everyone it detects.
    pub stop_confidence: Option<f64>,
    /// Real-time milliseconds for which the decision thread keeps the policy warm (its
    /// forward pass on a blank state, back to back) once the camera has settled at a
    /// view or an active-view has ended, until the view's request comes (0: never), so
    /// that the decision runs from cache. 0..=1000.
    pub warm_ms: f64,
}

impl PolicyConfig {
    /// [`Self::warm_ms`] as a duration; None when 0.
    pub fn warm_for(&self) -> Option<std::time::Duration> {
        (self.warm_ms > 0.0).then(|| std::time::Duration::from_secs_f64(self.warm_ms / 1000.0))
    }
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            kind: PolicyKind::PoseDrl,
            views: 4,
            seed: 0,
            weights: Some(REAL_TIME_WEIGHTS.into()),
            precision: crate::algo::agent::network::Precision::F32,
            stop_confidence: None,
            warm_ms: 100.0,
        }
    }
}

/// The controller's config file (`config/gimbal.toml`, `config/drone.toml`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// iceoryx2 services.
    pub transport: TransportConfig,
    /// The MAVLink link to the vehicle.
    pub mavlink: crate::io::mavlink::LinkConfig,
    /// The control loop.
    #[serde(rename = "loop")]
    pub control: crate::rt::control_loop::LoopConfig,
    /// Trajectory limits and the vehicle.
    pub motion: MotionConfig,
    /// The viewpoint policy.
    pub policy: PolicyConfig,
    /// What a run may lose and still count as healthy.
    pub tolerance: ToleranceConfig,
}

/// `[tolerance]`: what a run may lose and still count as healthy (`soak` fails above
/// it; the loop itself never acts on it).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ToleranceConfig {
    /// Fraction of the camera's frames, in 0..=1, that may be dropped: not published by
    /// the camera (no free sample), lost in transport (`lost_frames`), or refused by
    /// the loop as invalid, duplicate, out of order or from the future. Frames the loop
    /// skipped for a newer one are not dropped. Default 0.001.
    pub max_dropped_frame_fraction: f64,
}

impl Default for ToleranceConfig {
    fn default() -> Self {
        Self {
            max_dropped_frame_fraction: 0.001,
        }
    }
}

/// A controller config value that is out of range or contradicts another.
#[derive(Debug, thiserror::Error)]
#[error("config {path}: {problem}")]
pub struct ControllerConfigError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong, naming the key.
    pub problem: String,
}

impl ControllerConfig {
    /// Reads and validates a controller config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        let cfg: Self = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|problem| ConfigError::Parse {
            path: path.to_path_buf(),
            message: problem,
        })?;
        Ok(cfg)
    }

    /// Checks every table; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.transport.prefix.is_empty() || self.transport.prefix.len() > 64 {
            return Err(format!(
                "[transport] prefix = {:?}: expected 1..=64 characters",
                self.transport.prefix
            ));
        }
        self.mavlink.validate().map_err(|e| e.to_string())?;
        self.control.validate().map_err(|e| e.to_string())?;
        let m = &self.motion;
        m.azimuth
            .validate()
            .map_err(|e| format!("[motion] azimuth: {e}"))?;
        m.elevation
            .validate()
            .map_err(|e| format!("[motion] elevation: {e}"))?;
        m.geofence
            .validate()
            .map_err(|e| format!("[motion] geofence: {e}"))?;
        if !(m.radius_m > 0.0 && m.radius_m < 100.0) {
            return Err(format!(
                "[motion] radius_m = {}: expected (0, 100)",
                m.radius_m
            ));
        }
        if m.radius_m <= m.geofence.min_distance_m {
            return Err(format!(
                "[motion] radius_m = {} is not outside geofence.min_distance_m = {}: every orbit setpoint would be refused",
                m.radius_m, m.geofence.min_distance_m
            ));
        }
        if m.reenter_offboard && !m.allow_offboard {
            return Err(
                "[motion] reenter_offboard = true needs allow_offboard = true: entering offboard again is a mode switch"
                    .into(),
            );
        }
        if !(m.max_speed_m_s > 0.0 && m.max_speed_m_s <= 30.0) {
            return Err(format!(
                "[motion] max_speed_m_s = {}: expected (0, 30]",
                m.max_speed_m_s
            ));
        }
        if !(m.max_accel_m_s2 > 0.0 && m.max_accel_m_s2 <= 30.0) {
            return Err(format!(
                "[motion] max_accel_m_s2 = {}: expected (0, 30]",
                m.max_accel_m_s2
            ));
        }
        if !(1..=crate::msg::MAX_VIEWS).contains(&self.policy.views) {
            return Err(format!(
                "[policy] views = {}: expected 1..=16",
                self.policy.views
            ));
        }
        if let Some(c) = self.policy.stop_confidence
            && !(c.is_finite() && (0.0..=2.0).contains(&c))
        {
            return Err(format!(
                "[policy] stop_confidence = {c}: expected 0..=2 (above 1: never confident enough)"
            ));
        }
        let w = self.policy.warm_ms;
        if !(w.is_finite() && (0.0..=1000.0).contains(&w)) {
            return Err(format!(
                "[policy] warm_ms = {w}: expected 0..=1000 (0: off)"
            ));
        }
        if self.policy.kind == PolicyKind::PoseDrl && self.policy.weights.is_none() {
            return Err("[policy] kind = \"pose-drl\" needs `weights` (a safetensors file)".into());
        }
        if self.policy.views > self.control.max_views {
            return Err(format!(
                "[policy] views = {} exceeds [loop] max_views = {}",
                self.policy.views, self.control.max_views
            ));
        }
        let f = self.tolerance.max_dropped_frame_fraction;
        if !(0.0..=1.0).contains(&f) {
            return Err(format!(
                "[tolerance] max_dropped_frame_fraction = {f}: expected 0..=1"
            ));
        }
        Ok(())
    }

    /// Drone mode: checks that the orbit fits inside the geofence at every elevation
    /// the planner may fly. The camera flies at `[motion] radius_m` from the subject
    /// centre, `centre_altitude_m` above the NED origin (the floor under the subject:
    /// it comes from the rig's sphere, so [`ControllerConfig::load`] cannot know it), at
    /// elevations `elevation_min_rad..=elevation_max_rad` (the planner's range, see
    /// `app::vehicle_travel::orbit_limits`); its altitude, centre + radius sin(elevation), is
    /// lowest and highest at the ends of the range and must stay within
    /// `[motion.geofence]` `min_altitude_m..=max_altitude_m`. (A radius inside the
    /// fence's `min_distance_m` is refused by [`ControllerConfig::validate`].) Ok for
    /// the orbital rig. The message names the keys and values.
    pub fn check_drone_orbit(
        &self,
        centre_altitude_m: f64,
        elevation_min_rad: f64,
        elevation_max_rad: f64,
    ) -> Result<(), String> {
        if self.motion.vehicle != VehicleKind::Drone {
            return Ok(());
        }
        if !centre_altitude_m.is_finite() {
            return Err(format!(
                "the subject centre's altitude {centre_altitude_m} m (from the rig's sphere) is not finite"
            ));
        }
        if !(elevation_min_rad.is_finite()
            && elevation_max_rad.is_finite()
            && elevation_min_rad <= elevation_max_rad)
        {
            return Err(format!(
                "the rig's elevation range {elevation_min_rad}..={elevation_max_rad} rad is not an ordered, finite range"
            ));
        }
        let m = &self.motion;
        let fence = &m.geofence;
        let altitude = |el: f64| centre_altitude_m + m.radius_m * el.sin();
        let (low, high) = (altitude(elevation_min_rad), altitude(elevation_max_rad));
        let centre =
            format!("the subject centre is {centre_altitude_m:.2} m up, from the rig's sphere");
        if low < fence.min_altitude_m {
            return Err(format!(
                "[motion] radius_m = {} with elevations down to {:.1}\u{b0} puts the camera at {low:.2} m altitude, below [motion.geofence] min_altitude_m = {} ({centre})",
                m.radius_m,
                elevation_min_rad.to_degrees(),
                fence.min_altitude_m
            ));
        }
        if high > fence.max_altitude_m {
            return Err(format!(
                "[motion] radius_m = {} with elevations up to {:.1}\u{b0} puts the camera at {high:.2} m altitude, above [motion.geofence] max_altitude_m = {} ({centre})",
                m.radius_m,
                elevation_max_rad.to_degrees(),
                fence.max_altitude_m
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod controller_tests {
    use super::*;

    #[test]
    fn shipped_gimbal_config_equals_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gimbal.toml");
        assert_eq!(
            ControllerConfig::load(&path).unwrap(),
            ControllerConfig::default()
        );
    }

    #[test]
    fn contradictions_are_named() {
        let mut c = ControllerConfig::default();
        c.motion.radius_m = 1.0;
        assert!(c.validate().unwrap_err().contains("min_distance_m"));
        let mut c = ControllerConfig::default();
        c.policy.views = 12;
        assert!(c.validate().unwrap_err().contains("max_views"));
        let mut c = ControllerConfig::default();
        c.control.cycle_budget_us = 20_000;
        assert!(c.validate().unwrap_err().contains("cycle_budget_us"));
    }

    /// One rule per row: a config file that breaks it (every other key at its
    /// default) fails to load with an error naming the file, the key and the value.
    #[test]
    fn every_contradictory_or_out_of_range_value_fails_naming_file_key_and_value() {
        let axis = |v: &str, a: &str, j: &str| {
            format!("{{ max_velocity = {v}, max_acceleration = {a}, max_jerk = {j} }}")
        };
        let fence = |lo: &str, hi: &str, d: &str| {
            format!("{{ min_altitude_m = {lo}, max_altitude_m = {hi}, min_distance_m = {d} }}")
        };
        let cases: Vec<(String, &[&str])> = vec![
            ("[loop]\nrate_hz = 0.0".into(), &["rate_hz", "= 0"]),
            ("[loop]\nrate_hz = nan".into(), &["rate_hz", "NaN"]),
            ("[loop]\nrate_hz = 5000.0".into(), &["rate_hz", "5000"]),
            (
                "[loop]\ncycle_budget_us = 20000".into(),
                &["cycle_budget_us", "20000", "period"],
            ),
            (
                "[loop]\ncycle_budget_us = 0".into(),
                &["cycle_budget_us", "= 0"],
            ),
            (
                "[loop]\nstage_budget_us = [200, 300, 3000, 200, 200, 100]".into(),
                &["stage_budget_us[2]", "3000", "cycle_budget_us"],
            ),
            (
                "[loop]\nstage_budget_us = [0, 300, 1000, 200, 200, 100]".into(),
                &["stage_budget_us[0]", "= 0"],
            ),
            (
                "[loop]\nobservation_timeout_s = 0.015".into(),
                &["observation_timeout_s", "0.015", "two cycle periods"],
            ),
            (
                "[loop]\nobservation_timeout_s = -1.0".into(),
                &["observation_timeout_s", "-1"],
            ),
            (
                "[loop]\nsettle_angle_rad = 0.0".into(),
                &["settle_angle_rad", "= 0"],
            ),
            (
                "[loop]\nsettle_rate_rad_s = -0.1".into(),
                &["settle_rate_rad_s", "-0.1"],
            ),
            ("[loop]\nmax_views = 0".into(), &["max_views", "= 0"]),
            ("[loop]\nmax_views = 17".into(), &["max_views", "17"]),
            (
                "[loop]\nrealtime_priority = 120".into(),
                &["realtime_priority", "120"],
            ),
            (
                "[loop]\npolicy_budget_us = 0".into(),
                &["policy_budget_us", "= 0"],
            ),
            (
                "[loop]\nend_to_end_budget_us = 0".into(),
                &["end_to_end_budget_us", "= 0"],
            ),
            (
                format!("[motion]\nazimuth = {}", axis("-1.0", "2.0", "10.0")),
                &["azimuth", "max_velocity", "-1"],
            ),
            (
                format!("[motion]\nelevation = {}", axis("1.0", "0.0", "10.0")),
                &["elevation", "max_acceleration", "= 0"],
            ),
            (
                format!("[motion]\nazimuth = {}", axis("1.0", "2.0", "0.0")),
                &["azimuth", "max_jerk", "= 0"],
            ),
            (
                format!("[motion]\nelevation = {}", axis("1.0", "2.0", "inf")),
                &["elevation", "max_jerk", "inf"],
            ),
            (
                format!("[motion]\ngeofence = {}", fence("5.0", "4.5", "1.5")),
                &["min_altitude_m = 5", "max_altitude_m = 4.5"],
            ),
            (
                format!("[motion]\ngeofence = {}", fence("4.5", "4.5", "1.5")),
                &["min_altitude_m = 4.5", "max_altitude_m = 4.5"],
            ),
            (
                format!("[motion]\ngeofence = {}", fence("0.5", "4.5", "-1.0")),
                &["min_distance_m", "-1"],
            ),
            (
                format!("[motion]\ngeofence = {}", fence("nan", "4.5", "1.5")),
                &["min_altitude_m", "NaN"],
            ),
            (
                "[motion]\nradius_m = 1.5".into(),
                &["radius_m = 1.5", "min_distance_m = 1.5"],
            ),
            (
                "[motion]\nradius_m = 1.0".into(),
                &["radius_m = 1", "min_distance_m = 1.5"],
            ),
            ("[motion]\nradius_m = 0.0".into(), &["radius_m", "= 0"]),
            (
                "[motion]\nmax_speed_m_s = 0.0".into(),
                &["max_speed_m_s", "= 0"],
            ),
            (
                "[motion]\nmax_speed_m_s = -3.0".into(),
                &["max_speed_m_s", "-3"],
            ),
            (
                "[motion]\nmax_accel_m_s2 = 0.0".into(),
                &["max_accel_m_s2", "= 0"],
            ),
            (
                "[motion]\nreenter_offboard = true".into(),
                &["reenter_offboard = true", "allow_offboard = true"],
            ),
            ("[policy]\nviews = 0".into(), &["views", "= 0"]),
            (
                "[policy]\nstop_confidence = -0.5".into(),
                &["stop_confidence", "-0.5", "0..=2"],
            ),
            (
                "[policy]\nwarm_ms = -1.0".into(),
                &["warm_ms", "-1", "0..=1000"],
            ),
            (
                "[policy]\nprecision = \"f8\"".into(),
                &["precision", "f8", "f16"],
            ),
            (
                "[policy]\nviews = 12".into(),
                &["views = 12", "max_views = 10"],
            ),
            ("[transport]\nprefix = \"\"".into(), &["prefix", "\"\""]),
            (
                "[tolerance]\nmax_dropped_frame_fraction = 1.5".into(),
                &["max_dropped_frame_fraction", "1.5", "0..=1"],
            ),
            (
                "[tolerance]\nmax_dropped_frame_fraction = nan".into(),
                &["max_dropped_frame_fraction", "NaN"],
            ),
            (
                "[mavlink]\nheartbeat_timeout_s = 0.0".into(),
                &["heartbeat_timeout_s", "= 0"],
            ),
            ("[mavlink]\nsystem_id = 0".into(), &["system_id", "= 0"]),
            (
                "[mavlink]\ncomponent_id = 1".into(),
                &["component_id", "= 1"],
            ),
            (
                "[mavlink]\nendpoint = \"tcp:127.0.0.1:5760\"".into(),
                &["endpoint", "tcp:127.0.0.1:5760"],
            ),
        ];
        let dir = std::env::temp_dir().join(format!("ap-cfg-rules-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (k, (text, needles)) in cases.iter().enumerate() {
            let p = dir.join(format!("rule-{k}.toml"));
            std::fs::write(&p, text).unwrap();
            let msg = match ControllerConfig::load(&p) {
                Ok(_) => panic!("rule {k} accepted:\n{text}"),
                Err(e) => e.to_string(),
            };
            assert!(msg.contains(&format!("rule-{k}.toml")), "{msg}");
            for needle in *needles {
                assert!(msg.contains(needle), "rule {k}: {needle:?} not in {msg:?}");
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unknown_keys_in_any_table_are_named_with_the_file() {
        let dir = std::env::temp_dir().join(format!("ap-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.toml");
        std::fs::write(&p, "[loop]\nrate_hz = 100.0\nrate = 5\n").unwrap();
        let msg = ControllerConfig::load(&p).unwrap_err().to_string();
        assert!(msg.contains("c.toml") && msg.contains("rate"), "{msg}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[cfg(test)]
mod drone_config_tests {
    use super::*;

    /// One rule per row: a drone config whose orbit leaves the geofence somewhere in the
    /// elevation range is refused naming the keys and values; the shipped one fits.
    #[test]
    fn a_drone_orbit_that_leaves_the_geofence_is_refused_naming_keys_and_values() {
        let drone = |radius_m: f64, lo: f64, hi: f64| {
            let mut c = ControllerConfig::default();
            c.motion.vehicle = VehicleKind::Drone;
            c.motion.radius_m = radius_m;
            c.motion.geofence.min_altitude_m = lo;
            c.motion.geofence.max_altitude_m = hi;
            c
        };
        let up_70 = 70f64.to_radians();
        // A config, the subject centre's altitude (m), the elevation range (rad) and
        // what the message must say.
        type Row = (ControllerConfig, f64, (f64, f64), &'static [&'static str]);
        let cases: Vec<Row> = vec![
            (
                drone(3.0, 0.5, 3.5),
                1.28,
                (0.0, up_70),
                &[
                    "[motion] radius_m = 3 ",
                    "up to 70.0\u{b0}",
                    "4.10 m altitude",
                    "above [motion.geofence] max_altitude_m = 3.5",
                    "1.28 m up",
                ],
            ),
            (
                drone(2.75, 0.5, 4.5),
                1.0,
                (-0.3, 0.5),
                &[
                    "radius_m = 2.75",
                    "down to -17.2\u{b0}",
                    "0.19 m altitude",
                    "below [motion.geofence] min_altitude_m = 0.5",
                ],
            ),
            (
                drone(2.75, 0.5, 4.5),
                f64::NAN,
                (0.0, 0.5),
                &["subject centre", "NaN"],
            ),
            (
                drone(2.75, 0.5, 4.5),
                1.0,
                (0.5, 0.0),
                &["elevation range", "0.5..=0"],
            ),
        ];
        for (k, (cfg, centre, (lo, hi), needles)) in cases.iter().enumerate() {
            assert!(
                cfg.validate().is_ok(),
                "row {k} must pass the load-time rules"
            );
            let msg = cfg
                .check_drone_orbit(*centre, *lo, *hi)
                .expect_err(&format!("row {k} accepted"));
            for needle in *needles {
                assert!(msg.contains(needle), "row {k}: {needle:?} not in {msg:?}");
            }
        }
        // At the fence exactly is inside; the orbital rig is not checked.
        let edge = drone(2.0, 1.0, 3.0);
        assert_eq!(
            edge.check_drone_orbit(1.0, 0.0, std::f64::consts::FRAC_PI_2),
            Ok(())
        );
        let mut gimbal = drone(3.0, 0.5, 3.5);
        gimbal.motion.vehicle = VehicleKind::Gimbal;
        assert_eq!(gimbal.check_drone_orbit(1.28, 0.0, up_70), Ok(()));
    }

    #[test]
    fn shipped_drone_config_is_the_defaults_with_the_drone_vehicle() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/drone.toml");
        let mut want = ControllerConfig::default();
        want.motion.vehicle = VehicleKind::Drone;
        assert_eq!(ControllerConfig::load(&path).unwrap(), want);
    }

    #[test]
    fn the_shipped_drone_orbit_fits_the_geofence_of_the_panoptic_rig() {
        // What `run`, `demo` and `soak` fly by default: config/drone.toml (the
        // defaults) about the Panoptic HD rig's sphere.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/drone.toml");
        let cfg = ControllerConfig::load(&path).unwrap();
        let rig = crate::algo::rig::Rig::panoptic_hd();
        crate::app::flight::drone_orbit(&cfg, &rig).unwrap();
        // The same file with a ceiling the orbit's top passes is refused at start-up.
        let mut low = cfg.clone();
        low.motion.geofence.max_altitude_m = 2.0;
        assert!(low.validate().is_ok());
        let msg = crate::app::flight::drone_orbit(&low, &rig)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("radius_m = 2.75") && msg.contains("max_altitude_m = 2"),
            "{msg}"
        );
    }
}
