//! Hardware-in-the-loop tests of the MAVLink path: `firmware-sim` runs as a child
//! process on loopback UDP (its own free port per test, time scale 10) and the
//! controller's [`MavlinkLink`] talks to it as a real companion would.
//!
//! Finding the simulator: `CARGO_BIN_EXE_*` only exists for binaries of the package
//! under test, and `firmware-sim` is another workspace member, so the first test to
//! need it runs `cargo build -p firmware-sim` (the `cargo` that runs these tests, same
//! profile, same target directory: the one holding this test executable,
//! `<target>/<profile>/deps/`), once per test binary, and starts
//! `<target>/<profile>/firmware-sim`. In a fresh clone `cargo test --workspace` thus
//! builds it on first use; later runs only check that it is up to date. Set
//! `FIRMWARE_SIM_BIN` to use a prebuilt binary instead.
//!
//! No test sleeps to synchronise: each waits for a condition on the vehicle state,
//! polling, with a wall-clock watchdog that fails the test with what it was waiting
//! for. Child processes are killed when a test fails (the `Sim` guard's `Drop`).

use active_pose::io::mavlink::{
    LinkConfig, MavlinkLink, PositionTarget, VehicleState, choose_gimbal_manager, px4,
};
use active_pose::platform::clock::{Clock, ScaledClock};
use mavlink::dialects::common::{MavCmd, MavProtocolCapability, MavResult, MavState, MavType};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Simulated seconds per wall-clock second in every test.
const TIME_SCALE: f64 = 10.0;

/// Longest wall-clock wait for one condition before the test fails.
const WATCHDOG: Duration = Duration::from_secs(30);

/// One simulated second, ns.
const SIM_S: u64 = 1_000_000_000;

mod common;
use common::sim_binary;

/// AUTOPILOT_VERSION and GIMBAL_MANAGER_INFORMATION message ids.
const AUTOPILOT_VERSION: u32 = 148;
const GIMBAL_MANAGER_INFORMATION: u32 = 280;

/// A running simulator; killed on drop (also when the test panics).
struct Sim {
    child: Option<Child>,
    port: u16,
    dir: PathBuf,
}

impl Sim {
    /// Starts `config/<config>` on a free loopback port.
    fn start(config: &str, name: &str) -> Sim {
        Self::start_with_manager(config, name, "device")
    }

    /// Starts `config/<config>` with `[mavlink] gimbal_manager = arrangement`.
    fn start_with_manager(config: &str, name: &str, arrangement: &str) -> Sim {
        let dir =
            std::env::temp_dir().join(format!("active-pose-hil-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(config);
        let text = std::fs::read_to_string(&shipped)
            .expect("shipped sim config")
            .replace(
                "gimbal_manager = \"device\"",
                &format!("gimbal_manager = \"{arrangement}\""),
            );
        let config = dir.join(config);
        std::fs::write(&config, text).expect("writing the sim config");
        // The port is free when probed; if another process takes it before the sim
        // binds it, the sim exits at once and we try another.
        for _ in 0..5 {
            let port = std::net::UdpSocket::bind("127.0.0.1:0")
                .and_then(|s| s.local_addr())
                .expect("probing a free UDP port")
                .port();
            let stderr = std::fs::File::create(dir.join("stderr.txt")).expect("stderr file");
            let child = Command::new(sim_binary())
                .arg("--config")
                .arg(&config)
                .args(["--time-scale", &TIME_SCALE.to_string()])
                .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
                .arg("--record")
                .arg(dir.join("record.json"))
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(stderr)
                .spawn()
                .expect("starting firmware-sim");
            let mut sim = Sim {
                child: Some(child),
                port,
                dir: dir.clone(),
            };
            if sim.wait_bound() {
                return sim;
            }
        }
        panic!("firmware-sim did not start; see {}", dir.display());
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(self.dir.join("stderr.txt")).unwrap_or_default()
    }

    /// Waits for the start-up line the sim prints once its socket is bound; false if
    /// it exited instead.
    fn wait_bound(&mut self) -> bool {
        let deadline = Instant::now() + WATCHDOG;
        while Instant::now() < deadline {
            if self.stderr().contains("(bound ") {
                return true;
            }
            let child = self.child.as_mut().expect("running");
            if let Ok(Some(_)) = child.try_wait() {
                self.child = None;
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        panic!(
            "firmware-sim printed nothing for {WATCHDOG:?}: {}",
            self.stderr()
        );
    }

    /// Stops the sim with SIGINT, as a user would, and returns its record.
    fn stop(mut self) -> serde_json::Value {
        let mut child = self.child.take().expect("running");
        let pid = libc::pid_t::try_from(child.id()).expect("a pid");
        // SAFETY: kill(2) with a pid we own and a valid signal number has no memory
        // effects on this process.
        assert_eq!(
            unsafe { libc::kill(pid, libc::SIGINT) },
            0,
            "signalling firmware-sim"
        );
        let deadline = Instant::now() + WATCHDOG;
        let status = loop {
            if let Some(status) = child.try_wait().expect("waiting for firmware-sim") {
                break status;
            }
            assert!(
                Instant::now() < deadline,
                "firmware-sim ignored SIGINT: {}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(2));
        };
        let stderr = self.stderr();
        assert!(
            status.success(),
            "firmware-sim exited with {status}: {stderr}"
        );
        assert!(
            stderr.contains("setpoints received"),
            "no summary line: {stderr}"
        );
        let text = std::fs::read_to_string(self.dir.join("record.json")).expect("record written");
        serde_json::from_str(&text).expect("record is JSON")
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
            if std::thread::panicking() {
                eprintln!("firmware-sim stderr:\n{}", self.stderr());
            }
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A controller-side client of the sim.
struct Client {
    link: MavlinkLink,
    state: VehicleState,
    clock: ScaledClock,
    next_heartbeat_ns: u64,
    /// The gimbal manager's component, as discovered.
    manager: u8,
}

impl Client {
    fn connect(sim: &Sim, system_id: u8, component_id: u8) -> Client {
        let config = LinkConfig {
            endpoint: format!("udpout:127.0.0.1:{}", sim.port),
            system_id,
            component_id,
            ..LinkConfig::default()
        };
        let link = MavlinkLink::open(&config).expect("opening the link");
        let state = VehicleState::new(link.ids());
        let mut client = Client {
            link,
            state,
            clock: ScaledClock::new(TIME_SCALE).expect("scale"),
            next_heartbeat_ns: 0,
            manager: 0,
        };
        client.pump();
        client.manager = client.discover_gimbal_manager();
        client
    }

    /// Discovers the gimbal manager as `connect` does (asks components 1 and 154,
    /// half a simulated second for a second answer, then the choice) and uses it.
    fn discover_gimbal_manager(&mut self) -> u8 {
        self.run_until(
            "GIMBAL_MANAGER_INFORMATION from component 1 or 154",
            SIM_S,
            |l, _| {
                for c in [1, 154] {
                    l.request_message(c, GIMBAL_MANAGER_INFORMATION).unwrap();
                }
            },
            |s, _| !s.gimbal_managers.is_empty(),
        );
        let until = self.now() + SIM_S / 2;
        self.wait_for("other gimbal managers", |_, now| now >= until);
        let m = choose_gimbal_manager(&self.state.gimbal_managers, 154, 1).expect("a manager");
        self.link.use_gimbal_manager(m.component);
        self.state.use_gimbal_manager(m.component);
        m.component
    }

    fn now(&self) -> u64 {
        self.clock.now().get()
    }

    /// Reads telemetry and sends our heartbeat at 1 Hz (it also makes the sim learn us).
    fn pump(&mut self) {
        let now = self.now();
        self.link.poll(now, &mut self.state);
        if now >= self.next_heartbeat_ns {
            self.link.send_heartbeat().expect("heartbeat");
            self.next_heartbeat_ns = now + SIM_S;
        }
    }

    /// Pumps, calling `each` every `period_ns` of simulated time, until `done` holds.
    fn run_until(
        &mut self,
        what: &str,
        period_ns: u64,
        mut each: impl FnMut(&mut MavlinkLink, u64),
        mut done: impl FnMut(&VehicleState, u64) -> bool,
    ) {
        let deadline = Instant::now() + WATCHDOG;
        let mut next = self.now();
        loop {
            self.pump();
            let now = self.now();
            if done(&self.state, now) {
                return;
            }
            if now >= next {
                each(&mut self.link, now);
                next = now.saturating_add(period_ns);
            }
            assert!(
                Instant::now() < deadline,
                "waited {WATCHDOG:?} for {what}; state {:#?}; counters {:?}",
                self.state,
                self.link.counters()
            );
            std::thread::sleep(Duration::from_micros(500));
        }
    }

    fn wait_for(&mut self, what: &str, done: impl FnMut(&VehicleState, u64) -> bool) {
        self.run_until(what, u64::MAX, |_, _| {}, done);
    }

    /// Sends a command (through `send`) and waits for its ACK; returns the result.
    fn command(&mut self, command: MavCmd, send: impl FnOnce(&mut MavlinkLink)) -> MavResult {
        let sent_at = self.now();
        send(&mut self.link);
        let mut result = MavResult::MAV_RESULT_FAILED;
        self.wait_for(&format!("COMMAND_ACK of {command:?}"), |s, _| {
            match s.last_ack {
                Some(a) if a.command == command && a.received_ns >= sent_at => {
                    result = a.result;
                    true
                }
                _ => false,
            }
        });
        result
    }

    /// Streams gimbal angles at 20 Hz until the attitude is within 0.01 rad of them.
    fn point_gimbal(&mut self, pitch: f64, yaw: f64) {
        self.run_until(
            &format!("the gimbal at pitch {pitch}, yaw {yaw}"),
            SIM_S / 20,
            |link, _| link.send_gimbal_pitch_yaw(pitch, yaw).expect("setpoint"),
            |s, _| {
                s.gimbal_attitude.is_some_and(|a| {
                    (a.pitch_rad - pitch).abs() < 0.01 && (a.yaw_rad - yaw).abs() < 0.01
                })
            },
        );
    }
}

/// A setpoint to hold `position_ned_m` facing `yaw_rad`.
fn at_rest(position_ned_m: Vector3<f64>, yaw_rad: f64) -> PositionTarget {
    PositionTarget {
        position_ned_m,
        velocity_ned_m_s: Vector3::zeros(),
        acceleration_ned_m_s2: Vector3::zeros(),
        yaw_rad,
    }
}

fn totals(record: &serde_json::Value) -> (u64, u64, u64, u64) {
    let t = &record["totals"];
    let n = |k: &str| t[k].as_u64().unwrap_or(u64::MAX);
    (n("setpoints"), n("obeyed"), n("ignored"), n("violations"))
}

#[test]
#[allow(clippy::approx_constant)] // 3.1416: the shipped config value, pi rounded outward
fn gimbal_sim_is_discovered_like_an_autopilot_with_a_gimbal_manager() {
    let sim = Sim::start("sim-gimbal.toml", "discover");
    let mut c = Client::connect(&sim, 1, 191);
    c.wait_for("heartbeats from components 1 and 154", |s, _| {
        s.autopilot_heartbeat.is_some() && s.gimbal_heartbeat.is_some()
    });
    let (ap, gimbal) = (
        c.state.autopilot_heartbeat.unwrap(),
        c.state.gimbal_heartbeat.unwrap(),
    );
    assert_eq!(
        ap.autopilot,
        mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_PX4
    );
    assert_eq!(ap.mav_type, MavType::MAV_TYPE_GENERIC);
    assert_eq!(gimbal.mav_type, MavType::MAV_TYPE_GIMBAL);

    let r = c.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, |l| {
        l.request_message(1, AUTOPILOT_VERSION).unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    c.wait_for("AUTOPILOT_VERSION", |s, _| s.autopilot_version.is_some());
    let caps = c.state.autopilot_version.unwrap().capabilities;
    assert!(caps.contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2));

    let r = c.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, |l| {
        l.request_message(154, GIMBAL_MANAGER_INFORMATION).unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    c.wait_for("GIMBAL_MANAGER_INFORMATION", |s, _| {
        s.gimbal_manager.is_some()
    });
    let g = c.state.gimbal_manager.unwrap();
    // config/sim-gimbal.toml: pitch [-0.5, 1.3], yaw a full turn [-3.1416, 3.1416].
    for (got, want) in [
        (g.pitch_min_rad, -0.5),
        (g.pitch_max_rad, 1.3),
        (g.yaw_min_rad, -3.1416),
        (g.yaw_max_rad, 3.1416),
    ] {
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }
    assert_eq!(g.gimbal_device_id, 154);
    let counters = c.link.counters();
    assert_eq!(
        (
            counters.foreign_system,
            counters.parse_errors,
            counters.invalid
        ),
        (0, 0, 0),
        "{counters:?}"
    );
    sim.stop();
}

#[test]
fn gimbal_control_is_taken_streamed_to_convergence_and_released() {
    take_stream_and_release("device", 154);
}

/// PX4 and ArduPilot: the manager answers as the autopilot, the device stays at 154.
#[test]
fn a_gimbal_manager_on_the_autopilot_is_discovered_and_flown() {
    take_stream_and_release("autopilot", 1);
}

/// Discovers the manager of firmware-sim's `arrangement` (expected at `manager`), takes
/// control, points the gimbal twice and releases it.
fn take_stream_and_release(arrangement: &str, manager: u8) {
    let sim = Sim::start_with_manager(
        "sim-gimbal.toml",
        &format!("control-{arrangement}"),
        arrangement,
    );
    let mut c = Client::connect(&sim, 1, 191);
    assert_eq!(c.manager, manager);
    assert_eq!(c.state.gimbal_manager.unwrap().gimbal_device_id, 154);
    c.wait_for("the gimbal manager's status", |s, _| {
        s.gimbal_manager_status.is_some()
    });
    assert!(!c.state.in_gimbal_control());
    let r = c.command(MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, |l| {
        l.take_gimbal_control().unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    c.wait_for("GIMBAL_MANAGER_STATUS naming us", |s, _| {
        s.in_gimbal_control()
    });

    c.point_gimbal(0.6, -1.2);
    c.point_gimbal(-0.3, 0.9);
    let a = c.state.gimbal_attitude.unwrap();
    assert!(a.pitch_rate_rad_s.is_finite() && a.yaw_rate_rad_s.is_finite());

    let r = c.command(MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, |l| {
        l.release_gimbal_control().unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    c.wait_for("GIMBAL_MANAGER_STATUS naming nobody", |s, _| {
        s.gimbal_manager_status
            .is_some_and(|st| st.primary == (0, 0))
    });

    let record = sim.stop();
    let (setpoints, obeyed, ignored, violations) = totals(&record);
    assert_eq!((ignored, violations), (0, 0), "{:#}", record["totals"]);
    assert_eq!(setpoints, obeyed);
    assert!(setpoints >= 10, "{setpoints} setpoints");
    let first = &record["setpoints"][0];
    assert_eq!(first["message"], "GIMBAL_MANAGER_SET_PITCHYAW");
    assert_eq!(
        (
            first["from_system"].as_u64(),
            first["from_component"].as_u64()
        ),
        (Some(1), Some(191))
    );
    assert!((first["pitch_rad"].as_f64().unwrap() - 0.6).abs() < 1e-6);
    assert!(
        first["pitch_rate_rad_s"].is_null(),
        "rates are NaN (not controlled)"
    );
}

#[test]
fn setpoints_from_a_client_not_in_control_are_ignored() {
    let sim = Sim::start("sim-gimbal.toml", "second-client");
    let mut a = Client::connect(&sim, 1, 191);
    let mut b = Client::connect(&sim, 255, 190); // a ground station
    a.wait_for("a heartbeat", |s, _| s.autopilot_heartbeat.is_some());
    b.wait_for("a heartbeat", |s, _| s.autopilot_heartbeat.is_some());
    let r = a.command(MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, |l| {
        l.take_gimbal_control().unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    a.point_gimbal(0.3, 0.4);

    // B streams elsewhere for 2 s of simulated time while A keeps its setpoint.
    let until = b.now() + 2 * SIM_S;
    let mut a_sent = 0;
    b.run_until(
        "two seconds of B's stream",
        SIM_S / 20,
        |link, _| {
            link.send_gimbal_pitch_yaw(-0.4, 2.0).expect("setpoint");
            a.link.send_gimbal_pitch_yaw(0.3, 0.4).expect("setpoint");
            a_sent += 1;
        },
        |_, now| now >= until,
    );
    a.wait_for("a fresh attitude", |s, now| {
        s.gimbal_attitude
            .is_some_and(|g| g.received_ns + SIM_S / 5 > now)
    });
    let g = a.state.gimbal_attitude.unwrap();
    assert!(
        (g.pitch_rad - 0.3).abs() < 0.01 && (g.yaw_rad - 0.4).abs() < 0.01,
        "moved by B: {g:?}"
    );
    assert!(!b.state.in_gimbal_control());

    let record = sim.stop();
    let (_, _, ignored, violations) = totals(&record);
    assert_eq!(violations, 0);
    let from_b: Vec<_> = record["setpoints"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["from_system"] == 255)
        .collect();
    assert!(
        from_b.len() >= 30,
        "B's setpoints recorded: {}",
        from_b.len()
    );
    assert!(
        from_b.iter().all(|e| e["obeyed"] == false
            && e["ignored_because"] == "sender not in control of the gimbal")
    );
    assert_eq!(ignored, from_b.len() as u64);
    assert!(a_sent >= 30);
}

#[test]
fn an_out_of_range_gimbal_setpoint_is_flagged_and_stops_at_the_limit() {
    let sim = Sim::start("sim-gimbal.toml", "out-of-range");
    let mut c = Client::connect(&sim, 1, 191);
    let r = c.command(MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, |l| {
        l.take_gimbal_control().unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    c.link.send_gimbal_pitch_yaw(2.0, 0.0).expect("setpoint"); // max pitch is 1.3
    c.wait_for("the pitch at its 1.3 rad stop", |s, _| {
        s.gimbal_attitude
            .is_some_and(|a| (a.pitch_rad - 1.3).abs() < 0.01)
    });
    let record = sim.stop();
    assert_eq!(totals(&record), (1, 1, 0, 1));
    let v = &record["setpoints"][0]["violations"];
    assert!(
        v[0].as_str()
            .unwrap()
            .starts_with("pitch 2.0000 rad outside [-0.5, 1.3]"),
        "{v}"
    );
}

#[test]
fn drone_offboard_converges_and_the_failsafe_holds_when_the_stream_stops() {
    let sim = Sim::start("sim-drone.toml", "drone");
    let mut c = Client::connect(&sim, 1, 191);
    c.wait_for("the drone's position", |s, _| {
        s.local_position.is_some() && s.autopilot_heartbeat.is_some()
    });
    let hb = c.state.autopilot_heartbeat.unwrap();
    assert_eq!(hb.mav_type, MavType::MAV_TYPE_QUADROTOR);
    assert!(hb.armed() && !hb.is_px4_offboard());

    // PX4 refuses OFFBOARD before a setpoint stream has run for 1 s.
    let r = c.command(MavCmd::MAV_CMD_DO_SET_MODE, |l| {
        l.set_offboard_mode().unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);

    let target = Vector3::new(-4.0, 3.0, -4.0);
    let stream_start = c.now();
    let stream = |target: Vector3<f64>| {
        move |link: &mut MavlinkLink, now: u64| {
            link.send_position_target(now, &at_rest(target, 0.5))
                .expect("setpoint")
        }
    };
    c.run_until(
        "1.2 s of setpoint stream",
        SIM_S / 20,
        stream(target),
        |_, now| now >= stream_start + SIM_S * 6 / 5,
    );
    let r = c.command(MavCmd::MAV_CMD_DO_SET_MODE, |l| {
        l.set_offboard_mode().unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    c.run_until(
        "the position at the target",
        SIM_S / 20,
        stream(target),
        |s, _| {
            s.autopilot_heartbeat.is_some_and(|h| h.is_px4_offboard())
                && s.local_position
                    .is_some_and(|p| (p.position_ned_m - target).norm() < 0.05)
        },
    );
    assert!(
        c.state
            .attitude
            .is_some_and(|a| (a.roll_pitch_yaw_rad.z - 0.5).abs() < 0.01)
    );

    // Fly along +y at 1.5 m/s, then stop streaming.
    let leg_start = c.now();
    c.run_until(
        "a 2 s moving leg",
        SIM_S / 20,
        |link, now| {
            let t = (now - leg_start) as f64 * 1e-9;
            let p = target + Vector3::new(0.0, 1.5 * t, 0.0);
            let moving = PositionTarget {
                velocity_ned_m_s: Vector3::new(0.0, 1.5, 0.0),
                ..at_rest(p, 0.5)
            };
            link.send_position_target(now, &moving).expect("setpoint");
        },
        |_, now| now >= leg_start + 2 * SIM_S,
    );
    let stopped_at = c.state.local_position.unwrap().position_ned_m;
    c.wait_for("the failsafe (Hold, critical) in HEARTBEAT", |s, _| {
        s.autopilot_heartbeat.is_some_and(|h| {
            h.system_status == MavState::MAV_STATE_CRITICAL
                && px4::main_mode(h.custom_mode) == px4::MAIN_MODE_AUTO
                && px4::sub_mode(h.custom_mode) == px4::SUB_MODE_AUTO_LOITER
        })
    });
    // Braking and settling take a few seconds; then it must stay put.
    let failsafe = c.now();
    c.wait_for("5 s after the failsafe", |_, now| {
        now >= failsafe + 5 * SIM_S
    });
    let held = c.state.local_position.unwrap();
    c.wait_for("3 s more of holding", |_, now| now >= failsafe + 8 * SIM_S);
    let later = c.state.local_position.unwrap();
    assert!(held.velocity_ned_m_s.norm() < 0.02 && later.velocity_ned_m_s.norm() < 0.02);
    let (held, later) = (held.position_ned_m, later.position_ned_m);
    assert!(
        (later - held).norm() < 0.05,
        "drifted from {held} to {later}"
    );
    // 1 s at 1.5 m/s before the failsafe plus braking: well under 3 m; flying on would
    // have gone 1.5 m for every further second.
    assert!(
        (held - stopped_at).norm() < 3.0,
        "flew on from {stopped_at} to {held}"
    );

    let record = sim.stop();
    let (setpoints, obeyed, ignored, violations) = totals(&record);
    assert_eq!((ignored, violations), (0, 0), "{:#}", record["totals"]);
    assert!(setpoints > 60 && setpoints == obeyed);
    assert_eq!(record["summary"]["firmware"]["failsafe_events"], 1);
    let first = &record["setpoints"][0];
    assert_eq!(first["message"], "SET_POSITION_TARGET_LOCAL_NED");
    assert_eq!(first["type_mask"], 2048);
}

#[test]
fn drone_setpoints_outside_the_geofence_are_flagged() {
    let sim = Sim::start("sim-drone.toml", "geofence");
    let mut c = Client::connect(&sim, 1, 191);
    c.wait_for("a heartbeat", |s, _| s.autopilot_heartbeat.is_some());
    let now = c.now();
    // In the fence, too low (0.3 m < 0.5 m), too close to the subject, then in the fence.
    for p in [
        Vector3::new(-6.0, 0.0, -3.0),
        Vector3::new(-6.0, 0.0, -0.3),
        Vector3::new(1.0, 0.0, -2.0),
        Vector3::new(-6.0, 1.0, -3.0),
    ] {
        c.link
            .send_position_target(now, &at_rest(p, 0.0))
            .expect("setpoint");
    }
    // The sim acknowledges commands in order, so an ACK after the setpoints means
    // they have all been handled.
    let r = c.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, |l| {
        l.request_message(1, AUTOPILOT_VERSION).unwrap()
    });
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    let record = sim.stop();
    assert_eq!(totals(&record), (4, 4, 0, 2));
    let flagged: Vec<_> = record["setpoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["violations"].as_array().map_or(0, Vec::len))
        .collect();
    assert_eq!(flagged, [0, 1, 1, 0]);
    assert!(
        record["setpoints"][1]["violations"][0]
            .as_str()
            .unwrap()
            .contains("below the geofence minimum")
    );
    assert!(
        record["setpoints"][2]["violations"][0]
            .as_str()
            .unwrap()
            .contains("subject centre")
    );
}
