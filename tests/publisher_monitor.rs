//! The observation publisher monitor: a publisher that leaves, and a camera process that
//! dies (SIGKILL, no clean-up), are both detected, counted and reported; a returning
//! publisher is seen again. A service a killed process left half-created does not hang
//! the next process on the host.

mod common;

use active_pose::io::loop_io::{PublisherMonitor, PublisherStatus};
use active_pose::io::transport::{Transport, topic};
use active_pose::msg::Observation;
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

/// Starts firmware-sim (gimbal) with the service prefix `prefix`.
fn start_sim(prefix: &str) -> std::process::Child {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .unwrap()
        .port();
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim-gimbal.toml");
    Command::new(common::sim_binary())
        .arg("--config")
        .arg(&config)
        .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
        .args(["--prefix", prefix])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn a_killed_camera_process_is_cleaned_up_and_reported() {
    let prefix = format!("ap-monitor-kill-{}", std::process::id());
    let monitor = PublisherMonitor::start(&prefix, Duration::from_millis(10)).unwrap();
    let mut sim = start_sim(&prefix);
    wait_status(&monitor, "the simulator's camera", |s| s.publishers >= 1);
    sim.kill().unwrap();
    sim.wait().unwrap();
    wait_status(&monitor, "the dead camera", |s| {
        s.losses == 1 && s.publishers == 0
    });
    monitor.stop();
}

/// The shared-memory object of the dynamic config of the publish-subscribe service
/// `name` (from its static config under /tmp/iceoryx2/services; the event service of
/// the same name is passed over). The file is read line by line, not as TOML: its ids
/// are u64 values that a TOML parser refuses above i64::MAX.
fn dynamic_config_of(name: &str) -> std::path::PathBuf {
    for entry in std::fs::read_dir("/tmp/iceoryx2/services")
        .unwrap()
        .flatten()
    {
        let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
        let value = |key: &str| {
            text.lines().find_map(|l| {
                let (k, v) = l.split_once('=')?;
                (k.trim() == key).then(|| v.trim().trim_matches('"').to_string())
            })
        };
        let publish_subscribe = text
            .lines()
            .any(|l| l.trim() == "[messaging_pattern.PublishSubscribe]");
        if value("service_name").as_deref() != Some(name) || !publish_subscribe {
            continue;
        }
        let part = |k: &str| -> u128 {
            value(k)
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or_else(|| panic!("no `{k}` in {}", entry.path().display()))
                .into()
        };
        let suffix = format!(
            "_{}.dynamic",
            (part("unique_value") << 64) | part("payload_value")
        );
        for shm in std::fs::read_dir("/dev/shm").unwrap().flatten() {
            if shm.file_name().to_string_lossy().ends_with(&suffix) {
                return shm.path();
            }
        }
    }
    panic!("no dynamic config for `{name}`");
}

/// Seen in CI: firmware-sim killed between iceoryx2's create and size of a service's
/// dynamic config left it zero bytes and write-only, and every later iceoryx2 node on the
/// host hung forever in its dead-node clean-up. Here that state is made on purpose (a
/// killed sim, then its observation service's dynamic config emptied and aged): the next
/// node must come up, and the service must be usable again.
#[test]
fn a_service_left_half_created_by_a_killed_process_hangs_nothing() {
    use std::os::unix::fs::PermissionsExt;
    let prefix = format!("ap-monitor-abandoned-{}", std::process::id());
    let monitor = PublisherMonitor::start(&prefix, Duration::from_millis(10)).unwrap();
    let mut sim = start_sim(&prefix);
    wait_status(&monitor, "the simulator's camera", |s| s.publishers >= 1);
    // The monitor's thread must be gone before the service's shared memory is emptied
    // below: a thread still mapping it would fault (SIGBUS). On a loaded machine it may
    // take longer than the product's 2 s stop bound, so wait up to 60 s.
    assert!(
        monitor.stop_within(Duration::from_secs(60)).is_some(),
        "the publisher monitor did not stop within 60 s"
    );
    sim.kill().unwrap();
    sim.wait().unwrap();
    let dynamic = dynamic_config_of(&format!("{prefix}/{}", topic::OBSERVATION));
    let file = std::fs::OpenOptions::new()
        .write(true)
        .open(&dynamic)
        .unwrap();
    file.set_len(0).unwrap();
    file.set_permissions(std::fs::Permissions::from_mode(0o200))
        .unwrap();
    file.set_modified(std::time::SystemTime::now() - Duration::from_secs(60))
        .unwrap();
    drop(file);

    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let p = prefix.clone();
    std::thread::spawn(move || {
        let result = Transport::new(&p, "after-the-crash").and_then(|t| {
            let _publisher = t.publisher::<Observation>(topic::OBSERVATION)?;
            t.publishers::<Observation>(topic::OBSERVATION)
        });
        let _ = done_tx.send(result.map_err(|e| e.to_string()));
    });
    let result = done_rx
        .recv_timeout(Duration::from_secs(30))
        .expect("a new node and the service came up within 30 s (iceoryx2 hung?)");
    assert_eq!(
        result,
        Ok(1),
        "the service is created anew with our publisher"
    );
    assert!(!dynamic.exists(), "the abandoned dynamic config is removed");
}
