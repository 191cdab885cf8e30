//! MAVLink 2 signing end to end: `active-pose run` against firmware-sim, both reading
//! their keys from owner-only files in a temporary directory. With the same key and
//! signing required on both sides the run flies; with another key (or none) the sim
//! rejects and counts every frame of the controller, and the controller reports that it
//! found no vehicle, naming the signature rejections. Nobody panics.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Waits for `child` to exit, killing it after `limit` (a watchdog, not a sleep).
fn wait_with_deadline(mut child: Child, limit: Duration, what: &str) -> Output {
    let until = Instant::now() + limit;
    loop {
        match child.try_wait().unwrap() {
            Some(_) => return child.wait_with_output().unwrap(),
            None if Instant::now() > until => {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!(
                    "{what} still running after {limit:?}: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            None => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

struct Rig {
    dir: PathBuf,
    port: u16,
    prefix: String,
}

impl Rig {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("ap-signing-hil-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        Self {
            dir,
            port,
            prefix: format!("ap-sign-{name}-{}", std::process::id()),
        }
    }

    /// An owner-only key file.
    fn key(&self, name: &str, contents: &str) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let path = self.dir.join(name);
        std::fs::write(&path, contents).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        path
    }

    /// firmware-sim with the camera on, signing `mode` with `key`, writing its record.
    fn sim(&self, mode: &str, key: &Path) -> Child {
        let root = env!("CARGO_MANIFEST_DIR");
        Command::new(common::sim_binary())
            .args([
                "--config",
                &format!("{root}/config/sim-gimbal.toml"),
                "--time-scale",
                "3",
                "--endpoint",
                &format!("udpin:127.0.0.1:{}", self.port),
                "--prefix",
                &self.prefix,
                "--scene",
                "pose",
                "--signing",
                mode,
                "--signing-key",
            ])
            .arg(key)
            .arg("--record")
            .arg(self.dir.join("record.json"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// `active-pose run` with the shipped gimbal config, this rig's endpoint and prefix,
    /// and the `[mavlink]` signing lines given.
    fn run(&self, signing_lines: &str) -> Child {
        let root = env!("CARGO_MANIFEST_DIR");
        // The shipped `signing = "off"` and `signing_link_id = 0` make way for ours.
        let shipped: String = std::fs::read_to_string(format!("{root}/config/gimbal.toml"))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with("signing = ") && !l.starts_with("signing_link_id = "))
            .flat_map(|l| [l, "\n"])
            .collect();
        let text = shipped
            .replace(
                "endpoint = \"udpout:127.0.0.1:14580\"",
                &format!(
                    "endpoint = \"udpout:127.0.0.1:{}\"\n{signing_lines}",
                    self.port
                ),
            )
            .replace(
                "prefix = \"active-pose\"",
                &format!("prefix = \"{}\"", self.prefix),
            );
        let cfg = self.dir.join("gimbal.toml");
        std::fs::write(&cfg, text).unwrap();
        Command::new(env!("CARGO_BIN_EXE_active-pose"))
            .args([
                "run",
                "--active-views",
                "1",
                "--time-scale",
                "3",
                "--json",
                "--config",
            ])
            .arg(&cfg)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// Stops the sim (SIGTERM) and returns its stderr and record.
    fn stop_sim(&self, sim: Child) -> (String, serde_json::Value) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
        let out = wait_with_deadline(sim, Duration::from_secs(20), "firmware-sim");
        let log = String::from_utf8_lossy(&out.stderr).into_owned();
        let record = std::fs::read(self.dir.join("record.json"))
            .unwrap_or_else(|e| panic!("no sim record ({e}): {log}"));
        (log, serde_json::from_slice(&record).unwrap())
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn run_flies_when_controller_and_sim_require_the_same_key() {
    let rig = Rig::new("same");
    // The sim reads a passphrase, the controller the SHA-256 of it in hex: one key.
    let sim_key = rig.key("sim.key", "passphrase:correct horse\n");
    let hex = "4104d36f8da2c254349f85836793ebe029e0c957063a34c91c2e9203187b5631";
    assert_eq!(
        active_pose::io::mavlink::signing::SigningKey::from_passphrase("correct horse").bytes()[..],
        active_pose::io::mavlink::signing::SigningKey::parse(hex.as_bytes(), Path::new("x"))
            .unwrap()
            .bytes()[..],
        "the hex below is sha256(\"correct horse\")"
    );
    let controller_key = rig.key("controller.key", &format!("{hex}\n"));
    let sim = rig.sim("require", &sim_key);
    let run = rig.run(&format!(
        "signing = \"require\"\nsigning_key = {:?}\nsigning_link_id = 2",
        controller_key.to_str().unwrap()
    ));
    let out = wait_with_deadline(run, Duration::from_secs(120), "active-pose run");
    let (sim_log, record) = rig.stop_sim(sim);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed: {stderr}\nsim: {sim_log}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["counters"]["active_views"], 1, "{summary}");
    let link = &summary["mavlink"];
    assert!(link["accepted"].as_u64().unwrap() > 10, "{link}");
    for reason in ["unsigned", "bad_signature", "stale_timestamp"] {
        assert_eq!(link["signature_rejects"][reason], 0, "{link}");
        assert_eq!(
            record["summary"]["transport"]["signature_rejects"][reason], 0,
            "{sim_log}"
        );
    }
    assert!(
        record["totals"]["obeyed"].as_u64().unwrap() > 0,
        "the sim obeyed signed setpoints: {sim_log}"
    );
    assert!(
        sim_log.contains("signing require: rejected 0 unsigned"),
        "{sim_log}"
    );
    assert!(!stderr.contains("panicked") && !sim_log.contains("panicked"));
}

/// The controller signing with `signing_lines` against a sim that requires key A: the
/// sim rejects everything (counted under `reason`), the controller times out naming
/// what it waited for.
fn rejected_controller(name: &str, signing_lines: impl Fn(&Rig) -> String, reason: &str) {
    let rig = Rig::new(name);
    let sim_key = rig.key("sim.key", &format!("{}\n", "a1".repeat(32)));
    let sim = rig.sim("require", &sim_key);
    let run = rig.run(&signing_lines(&rig));
    let out = wait_with_deadline(run, Duration::from_secs(90), "active-pose run");
    let (sim_log, record) = rig.stop_sim(sim);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "run must fail: {stderr}");
    assert!(
        stderr.contains("timed out") && stderr.contains("the vehicle's heartbeat"),
        "{stderr}"
    );
    let rejects = &record["summary"]["transport"]["signature_rejects"];
    assert!(
        rejects[reason].as_u64().unwrap() >= 5,
        "the sim counted the controller's frames as {reason}: {rejects} {sim_log}"
    );
    assert_eq!(record["totals"]["setpoints"], 0, "{sim_log}");
    assert!(!stderr.contains("panicked") && !sim_log.contains("panicked"));
}

#[test]
fn a_controller_with_another_key_is_rejected_and_finds_no_vehicle() {
    rejected_controller(
        "wrong",
        |rig| {
            let key = rig.key("controller.key", &format!("{}\n", "b2".repeat(32)));
            format!(
                "signing = \"require\"\nsigning_key = {:?}",
                key.to_str().unwrap()
            )
        },
        "bad_signature",
    );
}

#[test]
fn an_unsigned_controller_is_rejected_by_a_sim_that_requires_signing() {
    rejected_controller("unsigned", |_| String::new(), "unsigned");
}

#[test]
fn run_refuses_a_key_file_others_can_read() {
    use std::os::unix::fs::PermissionsExt;
    let rig = Rig::new("perm");
    let key = rig.key("open.key", &"c3".repeat(32));
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let run = rig.run(&format!(
        "signing = \"sign\"\nsigning_key = {:?}",
        key.to_str().unwrap()
    ));
    let out = wait_with_deadline(run, Duration::from_secs(30), "active-pose run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("open.key") && stderr.contains("0644") && stderr.contains("chmod 600"),
        "{stderr}"
    );
    // The sim refuses it the same way, before opening its socket.
    let sim = rig.sim("require", &key);
    let out = wait_with_deadline(sim, Duration::from_secs(30), "firmware-sim");
    let log = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{log}");
    assert!(log.contains("open.key") && log.contains("0644"), "{log}");
}
