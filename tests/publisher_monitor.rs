//! The observation publisher monitor: a publisher that leaves, and a camera process that
//! dies (SIGKILL, no clean-up), are both detected, counted and reported; a returning
//! publisher is seen again.

mod common;

use active_pose::messages::Observation;
use active_pose::pipeline::{PublisherMonitor, PublisherStatus};
use active_pose::transport::{Transport, topic};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Waits (up to 20 s) until the monitor's status satisfies `ok`.
fn wait_status(m: &PublisherMonitor, what: &str, ok: impl Fn(&PublisherStatus) -> bool) {
    let t0 = Instant::now();
    loop {
        let s = m.status();
        if ok(&s) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "timed out waiting for {what}: {s:?}"
        );
        std::thread::yield_now();
    }
}

#[test]
fn a_publisher_that_leaves_is_reported_and_its_return_seen() {
    let prefix = format!("ap-monitor-leave-{}", std::process::id());
    let monitor = PublisherMonitor::start(&prefix, Duration::from_millis(10)).unwrap();
    {
        let cam = Transport::new(&prefix, "camera").unwrap();
        let _publisher = cam.publisher::<Observation>(topic::OBSERVATION).unwrap();
        wait_status(&monitor, "the publisher", |s| s.publishers == 1);
        assert_eq!(monitor.status().losses, 0);
    }
    wait_status(&monitor, "the loss", |s| s.losses == 1 && s.publishers == 0);
    let cam = Transport::new(&prefix, "camera-2").unwrap();
    let _publisher = cam.publisher::<Observation>(topic::OBSERVATION).unwrap();
    wait_status(&monitor, "the return", |s| s.publishers == 1);
    assert_eq!(monitor.stop().losses, 1);
}

#[test]
fn a_killed_camera_process_is_cleaned_up_and_reported() {
    let prefix = format!("ap-monitor-kill-{}", std::process::id());
    let monitor = PublisherMonitor::start(&prefix, Duration::from_millis(10)).unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .unwrap()
        .port();
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim-gimbal.toml");
    let mut sim = Command::new(common::sim_binary())
        .arg("--config")
        .arg(&config)
        .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
        .args(["--prefix", &prefix])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_status(&monitor, "the simulator's camera", |s| s.publishers >= 1);
    sim.kill().unwrap();
    sim.wait().unwrap();
    wait_status(&monitor, "the dead camera", |s| {
        s.losses == 1 && s.publishers == 0
    });
    monitor.stop();
}
