//! `active-pose run` against firmware-sim standing in for real hardware: the vehicle on a
//! UDP port, the camera on an iceoryx2 prefix, both named only in the controller's
//! config file, exactly as a user points `run` at a rig and a perception stack.

mod common;

use std::process::{Command, Stdio};

#[test]
fn run_flies_the_configured_vehicle_from_its_config_file() {
    let dir = std::env::temp_dir().join(format!("ap-run-hil-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let prefix = format!("ap-run-hil-{}", std::process::id());
    let root = env!("CARGO_MANIFEST_DIR");
    let sim = Command::new(common::sim_binary())
        .args([
            "--config",
            &format!("{root}/config/sim-gimbal.toml"),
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
        .output()
        .unwrap();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let sim_out = sim.wait_with_output().unwrap();
    let sim_log = String::from_utf8_lossy(&sim_out.stderr);
    assert!(
        out.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&out.stderr)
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
