//! Hostile MAVLink frames: every kind is dropped and counted, never applied, and never
//! a panic. The exact counts of each kind on the pure receive path, then a flood of
//! 10,000 frames/s over a real UDP socket at the controller's [`MavlinkLink`] while the
//! vehicle's telemetry keeps getting through; broken frames slipped into a flight of
//! `active-pose run`, counted exactly in its report; the same flood at firmware-sim.
//! The frames are built in `tests/common/mavlink_frames.rs`.
//!
//! No test sleeps to synchronise: waits are on conditions with watchdogs. The flood's
//! senders pace themselves on absolute deadlines (that is their job, not a wait).

mod common;
#[path = "common/mavlink_frames.rs"]
mod mavlink_frames;

use active_pose::io::mavlink::{LinkConfig, MavlinkLink, VehicleState, receive_bytes};
use common::scratch;
use mavlink::dialects::common::{MavAutopilot, MavMessage};
use mavlink_frames::{FRAMES, Frame, attitude, heartbeat, hostile_frame, v2};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::net::{SocketAddr, UdpSocket};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Longest wall-clock wait for one condition before a test fails.
const WATCHDOG: Duration = Duration::from_secs(30);

#[test]
fn each_kind_of_hostile_frame_is_dropped_and_counted_on_the_receive_path() {
    // The pure receive path (what the link's thread and poll run on each datagram):
    // each hostile frame between good ones in one datagram, so each count is exact.
    let ids = LinkConfig::default().ids();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let good = v2(1, 154, &attitude(0.1));
    let yaw_of = |s: &VehicleState| s.gimbal_attitude.map(|a| a.yaw_rad);
    for kind in FRAMES {
        let mut state = VehicleState::new(ids);
        let mut bytes = good.clone();
        bytes.extend(hostile_frame(kind, &mut rng));
        bytes.extend(&good);
        // 300 bytes of garbage between frames, then a third good frame.
        bytes.extend(std::iter::repeat_n(0u8, 300));
        bytes.extend(&good);
        let c = receive_bytes(&ids, &bytes, 5, &mut state);
        let counted = [
            c.foreign_system,
            c.foreign_component,
            c.addressed_elsewhere,
            c.parse_errors,
            c.bad_crc,
            c.truncated,
            c.unknown_message_id,
            c.mavlink1,
        ];
        let want = match kind {
            Frame::ForeignSystem => Some(0),
            Frame::ForeignComponent => Some(1),
            Frame::AddressedElsewhere => Some(2),
            Frame::BadEnum => Some(3),
            Frame::BadCrc => Some(4),
            // Its CRC runs into the good frame after it, which is found: cut short.
            Frame::Truncated => Some(5),
            Frame::UnknownId => Some(6),
            Frame::Mavlink1 => Some(7),
            // Random bytes: a 0xFD in them is a frame candidate, counted as whatever
            // its header makes it; the rest is garbage.
            Frame::Garbage => None,
        };
        match want {
            Some(i) => {
                let mut exact = [0; 8];
                exact[i] = 1;
                assert_eq!(counted, exact, "{kind:?}: {c:?}");
                assert_eq!(c.garbage_bytes, 300, "{kind:?}: {c:?}");
            }
            None => {
                assert_eq!(counted[..4], [0; 4], "{c:?}");
                assert!(c.garbage_bytes >= 300, "{c:?}");
            }
        }
        assert_eq!((c.accepted, c.applied), (3, 3), "{kind:?}: {c:?}");
        assert_eq!(c.invalid, 0, "{kind:?}: {c:?}");
        let yaw = yaw_of(&state).expect("the good frames applied");
        assert!((yaw - 0.1).abs() < 1e-5, "{kind:?}: yaw {yaw}");
    }
}

/// Sends `count` frames from `socket` to `to` at `per_second`, paced on absolute
/// deadlines (1 ms batches; a late batch is sent at once, never skipped). Returns the
/// wall time it took.
fn blast(socket: &UdpSocket, to: SocketAddr, frames: &[Vec<u8>], per_second: u64) -> Duration {
    let per_ms = (per_second / 1000).max(1) as usize;
    let t0 = Instant::now();
    for (k, batch) in frames.chunks(per_ms).enumerate() {
        for f in batch {
            // A full socket buffer on our side is the flood's problem, not the test's.
            let _ = socket.send_to(f, to);
        }
        let next = t0 + Duration::from_millis(k as u64 + 1);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    t0.elapsed()
}

/// 10,000 hostile frames, every kind in turn, from a fixed seed.
fn flood_frames() -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(10_000);
    (0..10_000)
        .map(|i| hostile_frame(FRAMES[i % FRAMES.len()], &mut rng))
        .collect()
}

#[test]
fn a_flood_of_10000_frames_a_second_is_dropped_while_the_vehicles_telemetry_gets_through() {
    // The test plays the vehicle on one socket and the attacker on another, both
    // aiming at the controller's link. The vehicle streams its heartbeat (10 Hz) and
    // gimbal attitude (100 Hz, yaw 0.1 rad); the attacker sends 10,000 frames in
    // about a second. The "loop" polls the link at 100 Hz meanwhile.
    let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
    let config = LinkConfig {
        endpoint: format!("udpout:{}", vehicle.local_addr().unwrap()),
        ..LinkConfig::default()
    };
    let budget = config.max_messages_per_poll;
    let mut link = MavlinkLink::open(&config).unwrap();
    link.send_heartbeat().unwrap();
    vehicle.set_read_timeout(Some(WATCHDOG)).unwrap();
    let (_, controller) = vehicle.recv_from(&mut [0u8; 300]).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let telemetry = {
        let stop = stop.clone();
        let vehicle = vehicle.try_clone().unwrap();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut sent = 0u64;
            let mut k = 0u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if k.is_multiple_of(10) {
                    let hb = v2(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
                    let _ = vehicle.send_to(&hb, controller);
                }
                let _ = vehicle.send_to(&v2(1, 154, &attitude(0.1)), controller);
                sent += 1;
                k += 1;
                let next = t0 + Duration::from_millis(10 * k);
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            sent
        })
    };
    let frames = flood_frames();
    let flood = std::thread::spawn(move || {
        let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
        blast(&attacker, controller, &frames, 10_000)
    });
    let mut state = VehicleState::new(link.ids());
    let t0 = Instant::now();
    let mut cycle = 0u64;
    let mut most = 0;
    let mut attitudes_seen = 0u64;
    let mut last_update = None;
    let mut lost_vehicle = 0u64;
    while !flood.is_finished() || t0.elapsed() < Duration::from_millis(1200) {
        assert!(t0.elapsed() < WATCHDOG, "the flood did not end");
        let now = t0.elapsed().as_nanos() as u64;
        let n = link.poll(now, &mut state);
        most = most.max(n);
        if let Some(a) = state.gimbal_attitude {
            assert!(
                (a.yaw_rad - 0.1).abs() < 1e-4,
                "a hostile attitude got in: {a:?}"
            );
            if last_update != Some(a.received_ns) {
                attitudes_seen += 1;
                last_update = Some(a.received_ns);
            }
        }
        // After the first heartbeat the vehicle must never look lost (T_hb = 3 s).
        if state.autopilot_heartbeat.is_some()
            && !state.vehicle_alive(now, config.heartbeat_timeout_ns())
        {
            lost_vehicle += 1;
        }
        cycle += 1;
        let next = t0 + Duration::from_millis(10 * cycle);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let flood_time = flood.join().unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let attitudes_sent = telemetry.join().unwrap();
    // Drain what is left, then the counts.
    while link.poll(u64::MAX / 2, &mut state) > 0 {}
    let c = link.counters();
    let per_kind = 10_000 / FRAMES.len() as u64;
    eprintln!(
        "flood: 10,000 frames in {:.3} s ({:.0}/s); {} polls, at most {most} messages \
         in one; {attitudes_seen} of {attitudes_sent} attitudes applied; {c:?}",
        flood_time.as_secs_f64(),
        10_000.0 / flood_time.as_secs_f64(),
        cycle
    );
    assert!(most <= budget, "a poll applied {most} > {budget}");
    assert_eq!(lost_vehicle, 0, "the vehicle looked lost during the flood");
    // The kernel may drop datagrams when the receive thread is descheduled on this
    // shared machine, so the counts are bounded, not exact: nothing hostile accepted,
    // and most of each kind seen and counted.
    assert_eq!(c.invalid, 0, "{c:?}");
    for (count, what) in [
        (c.foreign_system, "foreign system"),
        (c.foreign_component, "foreign component"),
        (c.addressed_elsewhere, "addressed elsewhere"),
        (c.parse_errors, "parse errors"),
        (c.bad_crc, "bad CRC"),
        (c.mavlink1, "MAVLink 1"),
    ] {
        assert!(
            (per_kind / 2..=per_kind + 1).contains(&count),
            "{what}: {count} of {per_kind}: {c:?}"
        );
    }
    // A 0xFD in the random garbage is a frame candidate too: near the end of its
    // datagram it counts as truncated, otherwise mostly as unsupported flags or an
    // unknown id (at most one per garbage datagram here, as they are short).
    for (count, what) in [
        (c.truncated, "truncated"),
        (c.unknown_message_id, "unknown message id"),
    ] {
        assert!(
            (per_kind / 2..=2 * per_kind + 2).contains(&count),
            "{what}: {count} of {per_kind}: {c:?}"
        );
    }
    // Every accepted message is the vehicle's (heartbeats and attitudes, none hostile).
    assert!(
        c.accepted <= attitudes_sent + attitudes_sent / 10 + 1,
        "{c:?}"
    );
    assert!(
        attitudes_seen * 2 >= attitudes_sent,
        "{attitudes_seen} of {attitudes_sent} attitudes applied"
    );
    assert_eq!(c.applied + c.unhandled, c.accepted, "{c:?}");
}

/// What the man in the middle of
/// `broken_frames_slipped_into_a_flight_are_counted_exactly_in_the_run_report` did.
struct Middle {
    /// Hostile datagrams sent to the controller, by kind (in `MIDDLE_KINDS` order).
    injected: [u64; 4],
    /// Gimbal setpoints the controller sent.
    setpoints: u64,
    /// Setpoints outside the rig's limits, or not finite.
    bad_setpoints: Vec<String>,
}

/// The broken kinds the man in the middle slips in.
const MIDDLE_KINDS: [Frame; 4] = [
    Frame::BadCrc,
    Frame::Truncated,
    Frame::UnknownId,
    Frame::Mavlink1,
];

#[test]
fn broken_frames_slipped_into_a_flight_are_counted_exactly_in_the_run_report() {
    // `active-pose run` flies firmware-sim's rig through a relay of the test's own on
    // loopback, which forwards every datagram both ways, checks every gimbal setpoint
    // the controller sends, and once the loop streams setpoints slips five frames of
    // each broken kind after each of the vehicle's datagrams, 25 of each in all, from
    // the vehicle's address as seen by the controller (within the first few of its
    // datagrams, so a policy that stops early still flies long enough). The run's
    // report must count exactly those, by reason, and the flight must finish within its
    // limits.
    const PER_KIND: u64 = 25;
    const PER_DATAGRAM: u64 = 5;
    let dir = scratch("middle");
    let free_port = || {
        UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let sim_port = free_port();
    let sim_addr: SocketAddr = format!("127.0.0.1:{sim_port}").parse().unwrap();
    let prefix = format!("ap-hostile-middle-{}", std::process::id());
    let root = env!("CARGO_MANIFEST_DIR");
    let mut sim = Command::new(common::sim_binary())
        .args(["--config", &format!("{root}/config/sim-gimbal.toml")])
        .args(["--time-scale", "3", "--prefix", &prefix])
        .args(["--endpoint", &format!("udpin:{sim_addr}")])
        .args(["--scene", "pose", "--seed", "4"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let relay = UdpSocket::bind("127.0.0.1:0").unwrap();
    relay
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let relay_addr = relay.local_addr().unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let middle = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let mut m = Middle {
                injected: [0; 4],
                setpoints: 0,
                bad_setpoints: Vec::new(),
            };
            let mut controller = None;
            let mut buf = [0u8; 2048];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let Ok((n, from)) = relay.recv_from(&mut buf) else {
                    continue;
                };
                if from == sim_addr {
                    let Some(to) = controller else { continue };
                    let _ = relay.send_to(&buf[..n], to);
                    for _ in 0..PER_DATAGRAM {
                        if m.setpoints == 0 || m.injected[0] == PER_KIND {
                            break;
                        }
                        for (k, kind) in MIDDLE_KINDS.iter().enumerate() {
                            relay.send_to(&hostile_frame(*kind, &mut rng), to).unwrap();
                            m.injected[k] += 1;
                        }
                    }
                    continue;
                }
                controller = Some(from);
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                while let Ok((_, msg)) =
                    reader.read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
                {
                    if let MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(d) = msg {
                        m.setpoints += 1;
                        // sim-gimbal.toml: pitch -0.5..=1.3 rad, yaw a full turn (pi rounded out).
                        let ok = (-0.5..=1.3).contains(&d.pitch)
                            && d.yaw.abs() <= std::f32::consts::PI + 1e-4;
                        if !ok {
                            m.bad_setpoints.push(format!("{d:?}"));
                        }
                    }
                }
                let _ = relay.send_to(&buf[..n], sim_addr);
            }
            m
        })
    };
    let text = std::fs::read_to_string(format!("{root}/config/gimbal.toml"))
        .unwrap()
        .replace(
            "endpoint = \"udpout:127.0.0.1:14580\"",
            &format!("endpoint = \"udpout:{relay_addr}\""),
        )
        .replace(
            "prefix = \"active-pose\"",
            &format!("prefix = \"{prefix}\""),
        );
    let cfg = dir.join("gimbal.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .args(["run", "--active-views", "2", "--time-scale", "3", "--json"])
        .arg("--config")
        .arg(&cfg)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let m = middle.join().unwrap();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let mut sim_log = String::new();
    std::io::Read::read_to_string(&mut sim.stderr.take().unwrap(), &mut sim_log).unwrap();
    sim.wait().unwrap();
    assert!(
        out.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let link = &report["mavlink"];
    eprintln!(
        "relay: injected {:?}, {} setpoints; the run's mavlink counters: {link}",
        m.injected, m.setpoints
    );
    assert_eq!(
        m.injected, [PER_KIND; 4],
        "the flight ended before every broken frame was sent"
    );
    for key in ["bad_crc", "truncated", "unknown_message_id", "mavlink1"] {
        assert_eq!(link[key], PER_KIND, "{key}: {link}");
    }
    for key in [
        "unsupported_flags",
        "garbage_bytes",
        "parse_errors",
        "invalid",
        "foreign_system",
    ] {
        assert_eq!(link[key], 0, "{key}: {link}");
    }
    assert_eq!(report["counters"]["active_views"], 2, "{report}");
    assert_eq!(report["setpoints_refused"], 0, "{report}");
    assert!(m.setpoints > 0);
    assert!(m.bad_setpoints.is_empty(), "{:?}", m.bad_setpoints);
    assert!(sim_log.contains(" 0 violations"), "{sim_log}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn firmware_sim_counts_a_flood_of_10000_frames_a_second_and_keeps_serving_its_peer() {
    let dir = std::env::temp_dir().join(format!("ap-hostile-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let record = dir.join("record.json");
    let root = env!("CARGO_MANIFEST_DIR");
    let stderr = std::fs::File::create(dir.join("stderr.txt")).unwrap();
    let mut sim = Command::new(common::sim_binary())
        .args(["--config", &format!("{root}/config/sim-gimbal.toml")])
        .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
        .arg("--record")
        .arg(&record)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let sim_addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    // A companion (our link) that the sim must keep answering through the flood.
    let config = LinkConfig {
        endpoint: format!("udpout:{sim_addr}"),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let mut state = VehicleState::new(link.ids());
    let wait = |link: &mut MavlinkLink,
                state: &mut VehicleState,
                what: &str,
                done: &dyn Fn(&VehicleState) -> bool| {
        let t0 = Instant::now();
        while !done(state) {
            assert!(t0.elapsed() < WATCHDOG, "waiting for {what}");
            let _ = link.send_heartbeat();
            link.poll(t0.elapsed().as_nanos() as u64, state);
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    wait(&mut link, &mut state, "the sim's attitude", &|s| {
        s.gimbal_attitude.is_some()
    });
    let frames = flood_frames();
    let flood = std::thread::spawn(move || {
        let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
        blast(&attacker, sim_addr, &frames, 10_000)
    });
    // Through the flood the sim keeps streaming its attitude to us.
    let mut updates = 0u64;
    let mut last = state.gimbal_attitude.map(|a| a.received_ns);
    let t0 = Instant::now();
    while !flood.is_finished() {
        assert!(t0.elapsed() < WATCHDOG, "the flood did not end");
        let _ = link.send_heartbeat();
        link.poll(1_000_000_000 + t0.elapsed().as_nanos() as u64, &mut state);
        let now = state.gimbal_attitude.map(|a| a.received_ns);
        if now != last {
            updates += 1;
            last = now;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    flood.join().unwrap();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let status = sim.wait().unwrap();
    let log = std::fs::read_to_string(dir.join("stderr.txt")).unwrap_or_default();
    assert!(status.success(), "firmware-sim: {status}\n{log}");
    assert!(!log.contains("panicked"), "{log}");
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    let t = &rec["summary"]["transport"];
    eprintln!("firmware-sim after the flood: {t}; {updates} attitude updates");
    // About 10 Hz of attitude for the second of the flood (at time scale 1).
    assert!(updates >= 5, "{updates} attitude updates during the flood");
    // The flood's datagrams were read (most: the kernel may drop some) and the
    // undecodable ones counted.
    let datagrams = t["datagrams"].as_u64().unwrap();
    assert!(datagrams >= 5_000, "{t}");
    let garbage = t["garbage_datagrams"].as_u64().unwrap();
    let per_kind = 10_000 / FRAMES.len() as u64;
    // Garbage, bad CRC, truncated, unknown id and MAVLink 2-only... the sim reads
    // MAVLink 1 too, so 4 kinds are undecodable; some random garbage may hold a frame
    // start that swallows part of the next datagram, never a valid frame.
    assert!(
        (2 * per_kind..=4 * per_kind + 1).contains(&garbage),
        "garbage {garbage}: {t}"
    );
    assert!(t["parse_errors"].as_u64().unwrap() >= per_kind / 2, "{t}");
    std::fs::remove_dir_all(&dir).unwrap();
}
