//! Real peers from PyPI against the controller and firmware-sim, on loopback: pymavlink
//! as a ground station on the controller's stream and its status texts, MAVSDK and MAVProxy discovering
//! firmware-sim, the Ruckig reference against our motion stage, and a Python perception
//! publisher feeding the controller over iceoryx2.
//!
//! The peers run in `.venv/`, which `.ci/python-env` creates from the pinned
//! `tests/peers/requirements.txt` (once per test binary, under a lock; a venv that
//! matches the pins is reused). `ACTIVE_POSE_PYTHON` names an interpreter that has the
//! peers installed instead. The Python scripts are in `tests/peers/` and
//! `examples/python_perception.py`; each checks what it saw and exits non-zero with the
//! reason, and prints a JSON report as its last stdout line, which these tests check too.
//!
//! No test sleeps to synchronise: each waits for a condition (a line a process prints,
//! a process exiting) with a watchdog that fails the test with what it waited for.
//! Children are killed when a test fails (`Proc`'s `Drop`).

mod common;

use active_pose::algo::motion::{
    Angles, AxisLimits, OrbitInput, OrbitLimits, OrbitOutput, OrbitPlanner,
};
use active_pose::msg::Observation;
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Longest wall-clock wait for one condition before the test fails.
const WATCHDOG: Duration = Duration::from_secs(60);

/// The repository root.
fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Python interpreter with the pinned peers: `ACTIVE_POSE_PYTHON`, or `.venv/`'s
/// after running `.ci/python-env` (once per test binary).
fn python() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| {
        if let Some(p) = std::env::var_os("ACTIVE_POSE_PYTHON") {
            return PathBuf::from(p);
        }
        let script = root().join(".ci/python-env");
        let out = Command::new("bash")
            .arg(&script)
            .stdin(Stdio::null())
            .stderr(Stdio::inherit())
            .output()
            .unwrap_or_else(|e| panic!("running {}: {e}", script.display()));
        assert!(
            out.status.success(),
            "{} failed ({}): see its output above",
            script.display(),
            out.status
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        let path = stdout
            .lines()
            .last()
            .unwrap_or_else(|| panic!("{} printed no interpreter path", script.display()));
        PathBuf::from(path.trim())
    })
}

/// A scratch directory for one test, removed when the test passes.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Scratch {
        let dir =
            std::env::temp_dir().join(format!("active-pose-peers-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("creating the scratch directory");
        Scratch(dir)
    }

    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A child process whose stdout and stderr go to files; killed on drop.
struct Proc {
    name: String,
    child: Option<Child>,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Proc {
    fn spawn(name: &str, cmd: &mut Command, dir: &Scratch) -> Proc {
        let stdout = dir.path(&format!("{name}.stdout"));
        let stderr = dir.path(&format!("{name}.stderr"));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).expect("stdout file"))
            .stderr(std::fs::File::create(&stderr).expect("stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.to_string(),
            child: Some(child),
            stdout,
            stderr,
        }
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Waits until the process has printed `needle` on stderr; fails if it exits first.
    fn wait_stderr(&mut self, needle: &str) {
        let deadline = Instant::now() + WATCHDOG;
        while !self.stderr().contains(needle) {
            let child = self.child.as_mut().expect("running");
            if let Ok(Some(status)) = child.try_wait() {
                panic!(
                    "{} exited ({status}) before printing {needle:?}:\n{}",
                    self.name,
                    self.stderr()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{} printed no {needle:?} in {WATCHDOG:?}:\n{}",
                self.name,
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits for the process to exit by itself.
    fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let child = self.child.as_mut().expect("running");
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait().expect("waiting for a child") {
                self.child = None;
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "{} still running after {timeout:?}:\nstdout:\n{}\nstderr:\n{}",
                self.name,
                self.stdout(),
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Sends SIGINT (as Ctrl-C would) and waits for the exit.
    fn interrupt(&mut self) -> ExitStatus {
        let pid = self.child.as_ref().expect("running").id();
        let pid = libc::pid_t::try_from(pid).expect("a pid");
        // SAFETY: kill(2) on our own child's pid with a valid signal.
        assert_eq!(
            unsafe { libc::kill(pid, libc::SIGINT) },
            0,
            "signalling {}",
            self.name
        );
        self.wait(WATCHDOG)
    }

    /// The JSON report a peer script prints as its last stdout line.
    fn report(&self) -> serde_json::Value {
        let out = self.stdout();
        let line = out
            .lines()
            .last()
            .unwrap_or_else(|| panic!("{} printed no report:\n{}", self.name, self.stderr()));
        let report = serde_json::from_str(line)
            .unwrap_or_else(|e| panic!("{}'s report {line:?} is not JSON: {e}", self.name));
        eprintln!("{}: {report}", self.name);
        report
    }

    /// Fails the test with the process's output unless it exited with success.
    fn assert_success(&self, status: ExitStatus) {
        assert!(
            status.success(),
            "{} exited with {status}:\nstdout:\n{}\nstderr:\n{}",
            self.name,
            self.stdout(),
            self.stderr()
        );
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
            if std::thread::panicking() {
                eprintln!(
                    "{} stdout:\n{}\n{} stderr:\n{}",
                    self.name,
                    self.stdout(),
                    self.name,
                    self.stderr()
                );
            }
        }
    }
}

/// A free loopback UDP port (free when probed).
fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("probing a free UDP port")
        .port()
}

/// firmware-sim with `config/<config>` on a free loopback port, `extra` arguments added;
/// returns once its socket is bound.
fn start_sim(config: &str, extra: &[&str], dir: &Scratch) -> (Proc, u16) {
    for _ in 0..5 {
        let port = free_udp_port();
        let mut sim = Proc::spawn(
            "firmware-sim",
            Command::new(common::sim_binary())
                .arg("--config")
                .arg(root().join("config").join(config))
                .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
                .arg("--record")
                .arg(dir.path("record.json"))
                .args(extra),
            dir,
        );
        let deadline = Instant::now() + WATCHDOG;
        loop {
            if sim.stderr().contains("(bound ") {
                return (sim, port);
            }
            let child = sim.child.as_mut().expect("running");
            if let Ok(Some(_)) = child.try_wait() {
                // Another process took the port between the probe and the bind.
                sim.child = None;
                break;
            }
            assert!(
                Instant::now() < deadline,
                "firmware-sim printed nothing in {WATCHDOG:?}: {}",
                sim.stderr()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    panic!("firmware-sim could not bind a loopback port in 5 tries");
}

/// Stops the sim with SIGINT and returns its record (`--record`).
fn stop_sim(mut sim: Proc, dir: &Scratch) -> serde_json::Value {
    let status = sim.interrupt();
    sim.assert_success(status);
    let text = std::fs::read_to_string(dir.path("record.json")).expect("the sim's record");
    serde_json::from_str(&text).expect("the sim's record is JSON")
}

/// The shipped controller config `config/<name>` pointed at `endpoint` and `prefix`,
/// with `replacements` (exact `from` -> `to` lines) applied; written into `dir`.
fn controller_config(
    name: &str,
    endpoint: &str,
    prefix: &str,
    replacements: &[(&str, &str)],
    dir: &Scratch,
) -> PathBuf {
    let mut text = std::fs::read_to_string(root().join("config").join(name))
        .expect("the shipped controller config");
    let mut all = vec![
        (
            "endpoint = \"udpout:127.0.0.1:14580\"".to_string(),
            format!("endpoint = \"{endpoint}\""),
        ),
        (
            "prefix = \"active-pose\"".to_string(),
            format!("prefix = \"{prefix}\""),
        ),
    ];
    all.extend(
        replacements
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string())),
    );
    for (from, to) in all {
        assert!(text.contains(&from), "config/{name} has no {from:?}");
        text = text.replace(&from, &to);
    }
    let path = dir.path(name);
    std::fs::write(&path, text).expect("writing the controller config");
    path
}

/// `active-pose run --config <config> --json` (until SIGINT).
fn start_controller(config: &Path, dir: &Scratch) -> Proc {
    Proc::spawn(
        "active-pose",
        Command::new(env!("CARGO_BIN_EXE_active-pose"))
            .args(["run", "--json", "--config"])
            .arg(config),
        dir,
    )
}

/// A peer script run with the venv's Python.
fn peer(name: &str, script: &str, dir: &Scratch) -> (String, Command) {
    let mut cmd = Command::new(python());
    cmd.arg(root().join(script)).current_dir(&dir.0);
    (name.to_string(), cmd)
}

/// pymavlink between the controller and firmware-sim: relays the MAVLink 2 traffic
/// both ways and CRC-checks and decodes every frame, then checks the controller's
/// stream over a 6 s window (ids, HEARTBEAT rate, setpoint rate, masks, limits,
/// geofence; `tests/peers/mavlink_tap.py`).
fn ground_station_checks_the_stream(mode: &str) -> serde_json::Value {
    let dir = Scratch::new(&format!("tap-{mode}"));
    let prefix = format!("ap-peers-tap-{mode}-{}", std::process::id());
    let sim_config = format!("sim-{mode}.toml");
    let (sim, sim_port) = start_sim(
        &sim_config,
        &["--prefix", &prefix, "--scene", "pose", "--seed", "4"],
        &dir,
    );
    let tap_port = free_udp_port();
    let allow: &[(&str, &str)] = if mode == "drone" {
        &[("allow_offboard = false", "allow_offboard = true")]
    } else {
        &[]
    };
    let cfg = controller_config(
        &format!("{mode}.toml"),
        &format!("udpout:127.0.0.1:{tap_port}"),
        &prefix,
        allow,
        &dir,
    );
    let (name, mut cmd) = peer("pymavlink-tap", "tests/peers/mavlink_tap.py", &dir);
    cmd.args(["--listen", &format!("127.0.0.1:{tap_port}")])
        .args(["--vehicle", &format!("127.0.0.1:{sim_port}")])
        .args(["--mode", mode, "--seconds", "6"])
        .arg("--config")
        .arg(&cfg)
        .arg("--sim-config")
        .arg(root().join("config").join(&sim_config));
    let mut tap = Proc::spawn(&name, &mut cmd, &dir);
    tap.wait_stderr("tap: listening on");
    let mut controller = start_controller(&cfg, &dir);
    let status = tap.wait(WATCHDOG + Duration::from_secs(30));
    tap.assert_success(status);
    let report = tap.report();
    let status = controller.interrupt();
    controller.assert_success(status);
    let record = stop_sim(sim, &dir);
    assert_eq!(
        record["summary"]["firmware"]["own_id_frames"], 0,
        "the relay changed no frame's ids: {record}"
    );
    assert_eq!(
        record["totals"]["violations"], 0,
        "the sim found every setpoint within its limits: {}",
        record["totals"]
    );
    assert!(
        record["totals"]["obeyed"].as_u64().unwrap_or(0) > 0,
        "the sim obeyed the relayed setpoints: {}",
        record["totals"]
    );
    report
}

#[test]
fn pymavlink_ground_station_decodes_the_gimbal_stream() {
    let r = ground_station_checks_the_stream("gimbal");
    // GIMBAL_MANAGER_SET_PITCHYAW (287) streamed at the loop's rate.
    assert!(r["ids_seen"]["287"].as_u64().unwrap_or(0) >= 60, "{r}");
    assert!(r["setpoint_hz"].as_f64().unwrap() >= 10.0, "{r}");
}

#[test]
fn pymavlink_ground_station_decodes_the_drone_stream() {
    let r = ground_station_checks_the_stream("drone");
    // SET_POSITION_TARGET_LOCAL_NED (84) streamed at the loop's rate.
    assert!(r["ids_seen"]["84"].as_u64().unwrap_or(0) >= 60, "{r}");
    assert!(r["setpoint_hz"].as_f64().unwrap() >= 10.0, "{r}");
}

/// pymavlink as a ground station between the controller and firmware-sim
/// (`tests/peers/statustext_gcs.py`): it reads the controller's start text, cuts the
/// vehicle off until the controller reports it lost, relays again until it reports it
/// back, and reads the stop text after SIGINT, each at its MAV_SEVERITY.
#[test]
fn pymavlink_ground_station_reads_the_controllers_status_texts() {
    let dir = Scratch::new("statustext");
    let prefix = format!("ap-peers-text-{}", std::process::id());
    let (sim, sim_port) = start_sim(
        "sim-gimbal.toml",
        &["--prefix", &prefix, "--scene", "pose", "--seed", "4"],
        &dir,
    );
    let gcs_port = free_udp_port();
    let cfg = controller_config(
        "gimbal.toml",
        &format!("udpout:127.0.0.1:{gcs_port}"),
        &prefix,
        &[],
        &dir,
    );
    let (name, mut cmd) = peer("pymavlink-gcs", "tests/peers/statustext_gcs.py", &dir);
    cmd.args(["--listen", &format!("127.0.0.1:{gcs_port}")])
        .args(["--vehicle", &format!("127.0.0.1:{sim_port}")])
        .arg("--config")
        .arg(&cfg);
    let mut gcs = Proc::spawn(&name, &mut cmd, &dir);
    gcs.wait_stderr("gcs: listening on");
    let mut controller = start_controller(&cfg, &dir);
    gcs.wait_stderr("gcs: vehicle back");
    let status = controller.interrupt();
    controller.assert_success(status);
    let status = gcs.wait(WATCHDOG);
    gcs.assert_success(status);
    let r = gcs.report();
    let texts: Vec<&str> = r["texts"]
        .as_array()
        .expect("texts")
        .iter()
        .filter_map(|t| t["text"].as_str())
        .collect();
    assert!(
        texts.contains(&"active-pose: vehicle lost, setpoints stopped"),
        "{r}"
    );
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("active-pose: started, ")),
        "{r}"
    );
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("active-pose: stopped after ")),
        "{r}"
    );
    assert!(r["vehicle_frames_dropped"].as_u64().unwrap_or(0) > 0, "{r}");
    stop_sim(sim, &dir);
}

#[test]
fn mavsdk_discovers_the_sim_and_flies_its_gimbal_to_set_angles() {
    let dir = Scratch::new("mavsdk");
    let (sim, port) = start_sim("sim-gimbal.toml", &[], &dir);
    let mut reports = Vec::new();
    // ONCE: MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW; STREAM: GIMBAL_MANAGER_SET_ATTITUDE.
    for mode in ["once", "stream"] {
        let (name, mut cmd) = peer("mavsdk", "tests/peers/mavsdk_gimbal.py", &dir);
        cmd.args(["--url", &format!("udpout://127.0.0.1:{port}")])
            .args(["--send-mode", mode, "--tolerance", "1.0", "--timeout", "30"])
            .args(["--target=-20,30", "--target=10,-45"]);
        let mut mavsdk = Proc::spawn(&format!("{name}-{mode}"), &mut cmd, &dir);
        let status = mavsdk.wait(WATCHDOG * 2);
        mavsdk.assert_success(status);
        reports.push(mavsdk.report());
    }
    let record = stop_sim(sim, &dir);
    let r = &reports[0];
    assert_eq!(r["system_id"], 1, "{r}");
    assert_eq!(r["gimbal"]["manager_component"], 154, "{r}");
    assert_eq!(r["reached"].as_array().map(Vec::len), Some(2), "{r}");
    let c = &record["summary"]["firmware"];
    assert_eq!(
        c["gimbal_control_taken"], 2,
        "MAVSDK took control twice: {c}"
    );
    assert_eq!(
        c["gimbal_control_released"], 2,
        "and released it twice: {c}"
    );
    let setpoints = record["setpoints"]
        .as_array()
        .expect("the record's setpoints");
    // MAVSDK is a ground station: system 245, component 190.
    let obeyed = |message: &str| {
        setpoints
            .iter()
            .filter(|s| s["message"] == message && s["obeyed"] == true)
            .filter(|s| s["from_system"] == 245 && s["from_component"] == 190)
            .count()
    };
    assert!(
        obeyed("MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW") >= 2,
        "{record}"
    );
    assert!(obeyed("GIMBAL_MANAGER_SET_ATTITUDE") >= 2, "{record}");
    assert_eq!(record["totals"]["violations"], 0, "{record}");
}

#[test]
fn mavproxy_detects_the_px4_quadrotor() {
    let dir = Scratch::new("mavproxy");
    let (sim, port) = start_sim("sim-drone.toml", &[], &dir);
    let (name, mut cmd) = peer("mavproxy", "tests/peers/mavproxy_detect.py", &dir);
    cmd.args(["--vehicle", &format!("127.0.0.1:{port}")])
        .args([
            "--mav-type",
            "MAV_TYPE_QUADROTOR",
            "--mode",
            "LOITER",
            "--armed",
        ])
        .args(["--timeout", "30"]);
    let mut mavproxy = Proc::spawn(&name, &mut cmd, &dir);
    let status = mavproxy.wait(WATCHDOG);
    mavproxy.assert_success(status);
    let r = mavproxy.report();
    assert_eq!(r["heartbeat"]["type"], 2, "MAV_TYPE_QUADROTOR: {r}");
    assert_eq!(r["heartbeat"]["autopilot"], 12, "MAV_AUTOPILOT_PX4: {r}");
    let record = stop_sim(sim, &dir);
    assert!(
        record["summary"]["transport"]["datagrams"]
            .as_u64()
            .unwrap_or(0)
            > 0,
        "the sim heard MAVProxy: {record}"
    );
}

#[test]
fn pymavlink_signs_with_the_sims_key_and_rejects_another() {
    use std::os::unix::fs::PermissionsExt;
    let dir = Scratch::new("signing");
    let (key, wrong) = ("5e".repeat(32), "a7".repeat(32));
    let key_file = dir.path("vehicle.key");
    std::fs::write(&key_file, format!("{key}\n")).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let key_arg = key_file.to_str().unwrap().to_string();
    let (sim, port) = start_sim(
        "sim-gimbal.toml",
        &["--signing", "require", "--signing-key", &key_arg],
        &dir,
    );
    let (name, mut cmd) = peer("pymavlink-signing", "tests/peers/signing_peer.py", &dir);
    cmd.args(["--vehicle", &format!("127.0.0.1:{port}")]).args([
        "--key",
        &key,
        "--wrong-key",
        &wrong,
        "--seconds",
        "3",
    ]);
    let mut pymavlink = Proc::spawn(&name, &mut cmd, &dir);
    let status = pymavlink.wait(WATCHDOG * 2);
    pymavlink.assert_success(status);
    let r = pymavlink.report();
    assert!(r["right_key"]["signed"].as_u64().unwrap() >= 10, "{r}");
    assert!(
        r["wrong_key"]["bad_signature"].as_u64().unwrap() >= 5,
        "{r}"
    );
    let record = stop_sim(sim, &dir);
    let rejects = &record["summary"]["transport"]["signature_rejects"];
    // Phase 2 sends a HEARTBEAT every 0.2 s for 3 s, all signed with the wrong key.
    assert!(
        rejects["bad_signature"].as_u64().unwrap() >= 10,
        "the sim rejected the wrong key's frames: {rejects}"
    );
    assert_eq!(
        rejects["unsigned"], 0,
        "pymavlink signed everything: {rejects}"
    );
    // Both phases ask for AUTOPILOT_VERSION once: only the correctly signed ask counts.
    assert_eq!(
        record["summary"]["firmware"]["commands_answered"], 1,
        "{}",
        record["summary"]
    );
}

/// `algo::motion`'s private angle wrap, to (-pi, pi].
fn wrap_angle(x: f64) -> f64 {
    if x > -PI && x <= PI {
        return x;
    }
    let w = PI - (PI - x).rem_euclid(TAU);
    if w <= -PI { PI } else { w }
}

/// One re-plan of the motion stage as the exact rsruckig input it made, with the
/// duration rsruckig found and the positions it reached afterwards.
fn ruckig_case(rng: &mut ChaCha8Rng) -> serde_json::Value {
    let axis = |rng: &mut ChaCha8Rng| AxisLimits {
        max_velocity: rng.random_range(0.2..3.0),
        max_acceleration: rng.random_range(0.5..10.0),
        max_jerk: rng.random_range(2.0..60.0),
    };
    let limits = OrbitLimits {
        azimuth: axis(rng),
        elevation: axis(rng),
        elevation_min: rng.random_range(-1.4..-0.2),
        elevation_max: rng.random_range(0.2..1.4),
    };
    let angles = |rng: &mut ChaCha8Rng| Angles {
        azimuth: rng.random_range(-PI..PI),
        elevation: rng.random_range(limits.elevation_min..limits.elevation_max),
    };
    let start = angles(rng);
    let first = angles(rng);
    let second = angles(rng);
    let dt = [0.005, 0.01, 0.02][rng.random_range(0..3)];
    let mut planner = OrbitPlanner::new(limits, start).expect("valid limits");
    let mut out = OrbitOutput::at_rest(start);
    // Fly toward `first` for a while so the re-plan starts in motion.
    let steps = rng.random_range(0..120);
    for _ in 0..steps {
        planner
            .update(&OrbitInput { target: first }, dt, &mut out)
            .expect("planning toward the first target");
    }
    // The rsruckig input of the re-plan toward `second` (OrbitPlanner::prepare_plan).
    let p = planner.position();
    let (v, a) = (planner.velocity(), planner.acceleration());
    let target = [
        p.azimuth + wrap_angle(wrap_angle(second.azimuth) - p.azimuth),
        second.elevation,
    ];
    let lo = limits.elevation_min.min(p.elevation);
    let hi = limits.elevation_max.max(p.elevation);
    let status = planner
        .update(&OrbitInput { target: second }, dt, &mut out)
        .expect("re-planning toward the second target");
    assert!(out.new_calculation, "a new target re-plans");
    let duration = out.duration_s;
    // Every 10th cycle along the trajectory, and where it ends.
    let mut samples = vec![(dt, out.position)];
    let (mut t, mut k) = (dt, 1);
    while !out.finished && k < 4000 {
        planner
            .update(&OrbitInput { target: second }, dt, &mut out)
            .expect("following the trajectory");
        t += dt;
        k += 1;
        if k % 10 == 0 || out.finished {
            samples.push((t, out.position));
        }
    }
    assert!(out.finished, "the trajectory ends within {k} cycles");
    let samples: Vec<_> = samples
        .iter()
        .map(|(t, p)| serde_json::json!([t, [p.azimuth, p.elevation]]))
        .collect();
    let (az, el) = (limits.azimuth, limits.elevation);
    serde_json::json!({
        "current_position": [p.azimuth, p.elevation],
        "current_velocity": v,
        "current_acceleration": a,
        "target_position": target,
        "max_velocity": [az.max_velocity, el.max_velocity],
        "max_acceleration": [az.max_acceleration, el.max_acceleration],
        "max_jerk": [az.max_jerk, el.max_jerk],
        // null: unbounded (JSON has no infinity); None when the planner had to relax.
        "min_position": (!status.elevation_bounds_relaxed).then(|| serde_json::json!([null, lo])),
        "max_position": (!status.elevation_bounds_relaxed).then(|| serde_json::json!([null, hi])),
        "duration_s": duration,
        "samples": samples,
    })
}

#[test]
fn pypi_ruckig_computes_the_motion_stages_trajectories() {
    let dir = Scratch::new("ruckig");
    let mut rng = ChaCha8Rng::seed_from_u64(0x5275_636b_6967);
    let cases: Vec<_> = (0..150).map(|_| ruckig_case(&mut rng)).collect();
    let moving = cases
        .iter()
        .filter(|c| {
            c["current_velocity"]
                .as_array()
                .unwrap()
                .iter()
                .any(|v| v != 0.0)
        })
        .count();
    assert!(
        moving >= 120,
        "only {moving} of 150 re-plans start in motion"
    );
    let file = dir.path("ruckig_cases.json");
    std::fs::write(&file, serde_json::json!({ "cases": cases }).to_string())
        .expect("writing the cases");
    let (name, mut cmd) = peer("ruckig", "tests/peers/ruckig_reference.py", &dir);
    cmd.arg(&file)
        .args(["--duration-tol", "1e-9", "--position-tol", "1e-9"]);
    let mut ruckig = Proc::spawn(&name, &mut cmd, &dir);
    let status = ruckig.wait(WATCHDOG);
    ruckig.assert_success(status);
    let r = ruckig.report();
    assert_eq!(r["cases"], 150, "{r}");
    assert_eq!(r["failures"], 0, "{r}");
    assert!(r["samples"].as_u64().unwrap_or(0) >= 1000, "{r}");
}

#[test]
fn python_perception_publisher_feeds_the_controller() {
    let dir = Scratch::new("perception");
    let prefix = format!("ap-peers-perception-{}", std::process::id());
    let (sim, port) = start_sim("sim-gimbal.toml", &[], &dir);
    let cfg = controller_config(
        "gimbal.toml",
        &format!("udpout:127.0.0.1:{port}"),
        &prefix,
        &[],
        &dir,
    );
    let mut controller = start_controller(&cfg, &dir);
    // 10 Hz: the loop (100 Hz) takes each in unless it stalls for 100 ms.
    let (count, invalid_every): (u64, u64) = (40, 5);
    let (name, mut cmd) = peer("python-perception", "examples/python_perception.py", &dir);
    cmd.args(["--prefix", &prefix])
        .args(["--count", &count.to_string(), "--rate", "10"])
        .args(["--invalid-every", &invalid_every.to_string()])
        .args([
            "--camera-index",
            "0",
            "--require-echo",
            "0.9",
            "--timeout",
            "60",
        ])
        .args([
            "--expect-size",
            &std::mem::size_of::<Observation>().to_string(),
        ]);
    let mut publisher = Proc::spawn(&name, &mut cmd, &dir);
    let status = publisher.wait(WATCHDOG * 2);
    publisher.assert_success(status);
    let r = publisher.report();
    assert_eq!(r["size"], std::mem::size_of::<Observation>(), "{r}");
    assert_eq!(r["alignment"], std::mem::align_of::<Observation>(), "{r}");
    let invalid = count / invalid_every;
    assert_eq!(r["invalid"], invalid, "{r}");
    // The echo rides on StageTimings, which the controller publishes once per cycle into a
    // 2-sample buffer: a publisher descheduled for over 20 ms misses some (it exits 1 below
    // 90 %). That every observation was taken in is the controller's own count below.
    let valid = count - invalid;
    let echoed = r["echoed"].as_u64().expect("echoed is a count");
    assert!(
        echoed * 10 >= valid * 9 && echoed <= valid,
        "{echoed} of {valid} valid echoed: {r}"
    );
    let status = controller.interrupt();
    controller.assert_success(status);
    let summary: serde_json::Value =
        serde_json::from_str(&controller.stdout()).expect("run --json prints its summary");
    let c = &summary["counters"];
    assert_eq!(c["observations"], count, "{summary}");
    assert_eq!(c["invalid_observations"], invalid, "{summary}");
    stop_sim(sim, &dir);
}
