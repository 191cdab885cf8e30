//! `active-pose run` against firmware-sim standing in for real hardware: the vehicle on a
//! UDP port, the camera on an iceoryx2 prefix, both named only in the controller's
//! config file, exactly as a user points `run` at a rig and a perception stack.

mod common;

use std::process::{Command, Stdio};

#[test]
fn run_flies_the_configured_vehicle_from_its_config_file() {
    fly_the_shipped_gimbal_config("device", 154, None);
}

/// A second real rig: the 480 VGA cameras of the vendored Panoptic calibration, given
/// to firmware-sim and the controller alike.
#[test]
fn run_flies_a_second_real_rig_from_its_calibration_file() {
    fly_the_shipped_gimbal_config("device", 154, Some("vga"));
}

/// PX4 and ArduPilot run the gimbal manager on the autopilot: the shipped config finds
/// it there by itself.
#[test]
fn run_discovers_a_gimbal_manager_on_the_autopilot() {
    fly_the_shipped_gimbal_config("autopilot", 1, None);
}

/// `run` with the shipped config/gimbal.toml (no `gimbal_component`) against
/// firmware-sim with `[mavlink] gimbal_manager = arrangement`: two active-views, and
/// the log names the manager's component. With `camera_type`, both fly that type's
/// cameras of the vendored real calibration instead of the built-in rig.
fn fly_the_shipped_gimbal_config(arrangement: &str, manager: u8, camera_type: Option<&str>) {
    let name = format!(
        "ap-run-hil-{}-{arrangement}-{}",
        std::process::id(),
        camera_type.unwrap_or("builtin")
    );
    let calibration = format!(
        "{}/tests/fixtures/panoptic/160906_band1/calibration_160906_band1.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let rig_args: Vec<&str> = match camera_type {
        Some(t) => vec!["--calibration", &calibration, "--type", t],
        None => Vec::new(),
    };
    let dir = std::env::temp_dir().join(&name);
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let prefix = name;
    let root = env!("CARGO_MANIFEST_DIR");
    let sim_text = std::fs::read_to_string(format!("{root}/config/sim-gimbal.toml"))
        .unwrap()
        .replace(
            "gimbal_manager = \"device\"",
            &format!("gimbal_manager = \"{arrangement}\""),
        );
    let sim_cfg = dir.join("sim-gimbal.toml");
    std::fs::write(&sim_cfg, sim_text).unwrap();
    let sim = Command::new(common::sim_binary())
        .arg("--config")
        .arg(&sim_cfg)
        .args([
            "--time-scale",
            "3",
            "--endpoint",
            &format!("udpin:127.0.0.1:{port}"),
            "--prefix",
            &prefix,
            "--scene",
            "pose",
            "--seed",
            "4",
        ])
        .args(&rig_args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The shipped example config with this rig's endpoint and prefix.
    let text = std::fs::read_to_string(format!("{root}/config/gimbal.toml"))
        .unwrap()
        .replace(
            "endpoint = \"udpout:127.0.0.1:14580\"",
            &format!("endpoint = \"udpout:127.0.0.1:{port}\""),
        )
        .replace(
            "prefix = \"active-pose\"",
            &format!("prefix = \"{prefix}\""),
        );
    let cfg = dir.join("gimbal.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .args([
            "run",
            "--active-views",
            "2",
            "--time-scale",
            "3",
            "--json",
            "--config",
        ])
        .arg(&cfg)
        .args(&rig_args)
        .env("RUST_LOG", "active_pose=info")
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let sim_out = sim.wait_with_output().unwrap();
    let sim_log = String::from_utf8_lossy(&sim_out.stderr);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed: {log}");
    assert!(
        log.contains("gimbal manager found") && log.contains(&format!("component={manager} ")),
        "{log}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &summary["counters"];
    assert_eq!(c["active_views"], 2, "{summary}");
    // The shipped config flies the shipped Pose-DRL policy (1..=10 views each).
    assert_eq!(summary["policy"], "pose-drl", "{summary}");
    let views = c["views"].as_u64().unwrap();
    assert!(
        (2..=20).contains(&views),
        "{views} views in two active-views"
    );
    assert_eq!(c["invalid_observations"], 0);
    assert_eq!(summary["setpoints_refused"], 0);
    assert!(sim_log.contains(" 0 violations"), "{sim_log}");
    assert!(
        sim_log.contains("2 time-freezes"),
        "the camera saw both fused estimates: {sim_log}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A ground station of the test's own on loopback: heartbeats to the vehicle, and the
/// gimbal manager's view of who is in control from its GIMBAL_MANAGER_STATUS.
struct Watcher {
    socket: std::net::UdpSocket,
    vehicle: std::net::SocketAddr,
}

impl Watcher {
    fn new(port: u16) -> Self {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(std::time::Duration::from_millis(50)))
            .unwrap();
        let vehicle = format!("127.0.0.1:{port}").parse().unwrap();
        Self { socket, vehicle }
    }

    /// Waits until the gimbal manager reports `primary` in control.
    fn wait_for_primary(&self, primary: (u8, u8), what: &str) {
        use mavlink::dialects::common::MavMessage;
        self.wait_for(what, |msg| {
            matches!(msg, MavMessage::GIMBAL_MANAGER_STATUS(s)
                if (s.primary_control_sysid, s.primary_control_compid) == primary)
        });
    }

    /// Waits until the autopilot's HEARTBEAT shows the PX4 main and sub mode `mode`.
    fn wait_for_mode(&self, mode: (u8, u8), what: &str) {
        use active_pose::io::mavlink::px4;
        use mavlink::dialects::common::MavMessage;
        self.wait_for(what, |msg| {
            matches!(msg, MavMessage::HEARTBEAT(h)
                if (px4::main_mode(h.custom_mode), px4::sub_mode(h.custom_mode)) == mode)
        });
    }

    /// Waits (60 s at most) for a message from the vehicle that `done` accepts,
    /// heartbeating so the vehicle keeps answering this station, also after it
    /// restarted.
    fn wait_for(
        &self,
        what: &str,
        mut done: impl FnMut(&mavlink::dialects::common::MavMessage) -> bool,
    ) {
        use mavlink::dialects::common::{MavAutopilot, MavMessage, MavModeFlag, MavState, MavType};
        let heartbeat = MavMessage::HEARTBEAT(mavlink::dialects::common::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let header = mavlink::MavHeader {
            system_id: 250,
            component_id: 190,
            sequence: 0,
        };
        let until = std::time::Instant::now() + std::time::Duration::from_secs(60);
        let mut next_beat = std::time::Instant::now();
        let mut buf = [0u8; 2048];
        loop {
            assert!(
                std::time::Instant::now() < until,
                "timed out waiting for {what}"
            );
            if std::time::Instant::now() >= next_beat {
                let mut frame = mavlink::MAVLinkV2MessageRaw::new();
                frame.serialize_message(header, &heartbeat);
                let _ = self.socket.send_to(frame.raw_bytes(), self.vehicle);
                next_beat += std::time::Duration::from_millis(200);
            }
            let Ok(n) = self.socket.recv(&mut buf) else {
                continue;
            };
            let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
            while let Ok((_, msg)) = reader.read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
            {
                if done(&msg) {
                    return;
                }
            }
        }
    }
}

/// Kills the processes it holds when dropped (a failed test leaves none behind).
struct Reap(Vec<u32>);

impl Drop for Reap {
    fn drop(&mut self) {
        for &pid in &self.0 {
            // SAFETY: kill(2) on a child of this test not yet waited for (until then its
            // pid is not reused).
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
        }
    }
}

/// Failsafes: the vehicle reboots under the controller (firmware-sim killed with
/// SIGKILL and started again on the same port) and the controller takes gimbal control
/// again; then SIGTERM stops the controller, which releases control before it exits.
#[test]
fn run_takes_control_again_after_the_vehicle_restarts_and_releases_it_on_sigterm() {
    let dir = std::env::temp_dir().join(format!("ap-run-restart-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let root = env!("CARGO_MANIFEST_DIR");
    let sim = |record: &std::path::Path| {
        Command::new(common::sim_binary())
            .args(["--config", &format!("{root}/config/sim-gimbal.toml")])
            .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
            .arg("--record")
            .arg(record)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let watcher = Watcher::new(port);
    let mut first = sim(&dir.join("first.json"));
    // No camera: the controller holds (stale observations) but keeps control.
    let text = std::fs::read_to_string(format!("{root}/config/gimbal.toml"))
        .unwrap()
        .replace(
            "endpoint = \"udpout:127.0.0.1:14580\"",
            &format!("endpoint = \"udpout:127.0.0.1:{port}\""),
        )
        .replace(
            "prefix = \"active-pose\"",
            &format!("prefix = \"ap-run-restart-{}\"", std::process::id()),
        );
    let cfg = dir.join("gimbal.toml");
    std::fs::write(&cfg, text).unwrap();
    let controller = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .args(["run", "--json", "--config"])
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut reap = Reap(vec![first.id(), controller.id()]);
    watcher.wait_for_primary((1, 191), "the controller to take control");
    first.kill().unwrap();
    first.wait().unwrap();
    reap.0.retain(|&p| p != first.id());
    let second_record = dir.join("second.json");
    let mut second = sim(&second_record);
    reap.0.push(second.id());
    watcher.wait_for_primary((1, 191), "the controller to take control again");
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(controller.id() as libc::pid_t, libc::SIGTERM) };
    watcher.wait_for_primary((0, 0), "the controller to release control");
    let controller_pid = controller.id();
    let out = controller.wait_with_output().unwrap();
    reap.0.retain(|&p| p != controller_pid);
    assert!(
        out.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        summary["control_retakes"].as_u64().unwrap() >= 1,
        "{summary}"
    );
    assert_eq!(summary["setpoints_refused"], 0, "{summary}");
    assert!(summary["counters"]["stale_hold_cycles"].as_u64().unwrap() > 0);
    // SIGTERM left no iceoryx2 service of the controller behind.
    let prefix = format!("ap-run-restart-{}", std::process::id());
    let left = common::services_with_prefix(&prefix);
    assert!(left.is_empty(), "services left after SIGTERM: {left:?}");
    // SAFETY: as above.
    unsafe { libc::kill(second.id() as libc::pid_t, libc::SIGTERM) };
    let second_exit = second.wait().unwrap();
    reap.0.clear();
    assert!(second_exit.success());
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&second_record).unwrap()).unwrap();
    let fw = &record["summary"]["firmware"];
    assert_eq!(fw["gimbal_control_taken"], 1, "{fw}");
    assert_eq!(fw["gimbal_control_released"], 1, "{fw}");
    assert_eq!(record["totals"]["violations"], 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Failsafe: a host stall (the controller stopped with SIGSTOP) longer than the drone's
/// offboard-loss timeout puts it in Hold; once the controller runs again it streams from
/// where the drone holds and, with `reenter_offboard`, brings it back to offboard.
#[test]
fn run_brings_the_drone_back_to_offboard_after_a_stall_put_it_in_hold() {
    use active_pose::io::mavlink::px4;
    let dir = std::env::temp_dir().join(format!("ap-run-reenter-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let root = env!("CARGO_MANIFEST_DIR");
    let record = dir.join("sim.json");
    let sim = Command::new(common::sim_binary())
        .args(["--config", &format!("{root}/config/sim-drone.toml")])
        .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
        .arg("--record")
        .arg(&record)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let watcher = Watcher::new(port);
    let prefix = format!("ap-run-reenter-{}", std::process::id());
    // The shipped drone config, allowed to switch to offboard and back into it.
    let text = std::fs::read_to_string(format!("{root}/config/drone.toml"))
        .unwrap()
        .replace(
            "endpoint = \"udpout:127.0.0.1:14580\"",
            &format!("endpoint = \"udpout:127.0.0.1:{port}\""),
        )
        .replace(
            "prefix = \"active-pose\"",
            &format!("prefix = \"{prefix}\""),
        )
        .replace("allow_offboard = false", "allow_offboard = true")
        .replace("reenter_offboard = false", "reenter_offboard = true");
    let cfg = dir.join("drone.toml");
    std::fs::write(&cfg, text).unwrap();
    let mut controller = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .args(["run", "--json", "--config"])
        .arg(&cfg)
        .env("RUST_LOG", "active_pose=info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut reap = Reap(vec![sim.id(), controller.id()]);
    // The controller's log, line by line: the stall must come once the loop runs.
    let (lines_tx, lines) = std::sync::mpsc::channel::<String>();
    let stderr = controller.stderr.take().unwrap();
    let log = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            all.push_str(&line);
            all.push('\n');
            let _ = lines_tx.send(line);
        }
        all
    });
    let until = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let left = until.saturating_duration_since(std::time::Instant::now());
        match lines.recv_timeout(left) {
            Ok(line) if line.contains("control loop running") => break,
            Ok(_) => {}
            Err(e) => panic!("no \"control loop running\" in the controller's log: {e}"),
        }
    }
    let offboard = (px4::MAIN_MODE_OFFBOARD, 0);
    let hold = (px4::MAIN_MODE_AUTO, px4::SUB_MODE_AUTO_LOITER);
    watcher.wait_for_mode(offboard, "the drone in offboard under the loop");
    // Memory locked at the loop's start is what the controller uses: the allocator's
    // reserved address space is not committed (and so not made resident) by mlockall.
    let status = std::fs::read_to_string(format!("/proc/{}/status", controller.id())).unwrap();
    let resident_kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    assert!(
        resident_kib < 256 * 1024,
        "the controller holds {resident_kib} KiB resident"
    );
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(controller.id() as libc::pid_t, libc::SIGSTOP) };
    watcher.wait_for_mode(hold, "the offboard-loss failsafe to hold the drone");
    // SAFETY: as above.
    unsafe { libc::kill(controller.id() as libc::pid_t, libc::SIGCONT) };
    watcher.wait_for_mode(
        offboard,
        "the controller to bring the drone back to offboard",
    );
    // SAFETY: as above.
    unsafe { libc::kill(controller.id() as libc::pid_t, libc::SIGTERM) };
    let controller_pid = controller.id();
    let out = controller.wait_with_output().unwrap();
    reap.0.retain(|&p| p != controller_pid);
    let log = log.join().unwrap();
    assert!(out.status.success(), "run failed: {log}");
    assert!(log.contains("the drone left offboard mode"), "{log}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ob = &summary["offboard"];
    assert!(ob["losses"].as_u64().unwrap() >= 1, "{summary}");
    assert!(ob["reentries"].as_u64().unwrap() >= 1, "{summary}");
    let requests = ob["reentry_requests"].as_u64().unwrap();
    assert!((1..=3).contains(&requests), "{summary}");
    assert!(
        summary["counters"]["not_following_cycles"]
            .as_u64()
            .unwrap()
            > 0,
        "{summary}"
    );
    assert_eq!(summary["setpoints_refused"], 0, "{summary}");
    // SAFETY: as above.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let mut sim = sim;
    assert!(sim.wait().unwrap().success());
    reap.0.clear();
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert_eq!(record["totals"]["violations"], 0, "{}", record["totals"]);
    std::fs::remove_dir_all(&dir).unwrap();
}
