//! Unit tests of the link over loopback UDP and pseudo-terminals.

use super::*;
use crate::io::mavlink::TX_QUEUE_CAPACITY;
use crate::io::mavlink::builders::heartbeat_message;
use crate::io::mavlink::framing::{Framed, IFLAG_SIGNED};
use crate::io::mavlink::signing::{SignatureRejects, SigningMode};
use crate::io::mavlink::test_support::{frame, framed, signing, stream_counts, vehicle_frame};
use mavlink::dialects::common::{MavMessage as M, MavSeverity, MavType};
use mavlink::{MAVLinkMessageRaw, MavlinkVersion, Message};

/// Polls `link` until `done` holds for its counters (or fails after 5 s).
fn wait_for_counts(link: &mut MavlinkLink, done: impl Fn(&LinkCounters) -> bool) {
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    let mut state = VehicleState::new(link.ids());
    while !done(&link.counters()) {
        assert!(
            std::time::Instant::now() < deadline,
            "{:?}",
            link.counters()
        );
        link.poll(1, &mut state);
        std::thread::yield_now();
    }
}

#[test]
fn the_link_counts_broken_frames_by_reason_and_udpin_answers_only_the_vehicle() {
    // A udpin link: a stranger's datagrams (broken frames, garbage, another
    // system's heartbeat) are counted and do not make it the peer; the vehicle's
    // heartbeat does, and stays the peer through the stranger's next datagram.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config = LinkConfig {
        endpoint: format!("udpin:127.0.0.1:{port}"),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let to = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let good = frame(1, 1, &heartbeat_message());
    let mut bad_crc = good.clone();
    bad_crc[12] ^= 0x01;
    let mut unknown = good.clone();
    unknown[7..10].copy_from_slice(&[0xde, 0xbc, 0x0a]);
    for d in [
        &bad_crc[..],
        &good[..good.len() - 1],
        &unknown,
        b"garbage",
        &frame(9, 1, &heartbeat_message()),
    ] {
        stranger.send_to(d, to).unwrap();
    }
    wait_for_counts(&mut link, |c| c.foreign_system == 1);
    let c = link.counters();
    assert_eq!(
        (
            c.bad_crc,
            c.truncated,
            c.unknown_message_id,
            c.garbage_bytes,
            c.accepted
        ),
        (1, 1, 1, 7, 0),
        "{c:?}"
    );
    // No vehicle heard yet: the send thread has nowhere to write, and counts it.
    link.send_heartbeat().unwrap();
    wait_for_counts(&mut link, |c| c.no_peer == 1);
    vehicle.send_to(&good, to).unwrap();
    wait_for_counts(&mut link, |c| c.accepted == 1);
    stranger.send_to(b"garbage", to).unwrap();
    wait_for_counts(&mut link, |c| c.garbage_bytes == 14);
    link.send_heartbeat().unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut buf = [0u8; 300];
    let (n, _) = vehicle.recv_from(&mut buf).unwrap();
    assert!(matches!(framed(&buf[..n])[..], [Framed::V2(_)]));
    stranger.set_nonblocking(true).unwrap();
    assert!(
        stranger.recv_from(&mut buf).is_err(),
        "the stranger got a frame"
    );
}

#[test]
fn open_reports_the_endpoint_it_could_not_open() {
    let config = LinkConfig {
        endpoint: "udpin:256.1.1.1:1".into(),
        ..LinkConfig::default()
    };
    let Err(e) = MavlinkLink::open(&config) else {
        panic!("opened an impossible endpoint");
    };
    assert!(e.to_string().contains("udpin:256.1.1.1:1"), "{e}");
}

#[test]
fn frames_queued_for_the_send_thread_are_written_in_order_before_the_link_closes() {
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let port = vehicle.local_addr().unwrap().port();
    let config = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{port}"),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    // A burst as large as the queue, then the link is dropped at once: Drop lets the
    // send thread write all of it (a release of control at exit must not be lost).
    let mut queued = 0;
    for _ in 0..TX_QUEUE_CAPACITY {
        queued += u32::from(link.send_heartbeat().is_ok());
    }
    let c = link.counters();
    assert_eq!(
        u64::from(queued) + c.send_queue_full,
        TX_QUEUE_CAPACITY as u64
    );
    drop(link);
    let mut buf = [0u8; 300];
    for k in 0..queued {
        let (n, _) = vehicle.recv_from(&mut buf).unwrap();
        let (h, _) = mavlink::MavlinkReader::new(&buf[..n])
            .read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
            .unwrap();
        assert_eq!(u32::from(h.sequence), k, "frame {k} out of order");
    }
}

#[test]
fn status_texts_arrive_whole_or_as_numbered_chunks_with_fresh_ids() {
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let port = vehicle.local_addr().unwrap().port();
    let config = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{port}"),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let long = "active-pose: ".to_string() + &"x".repeat(80);
    let warning = MavSeverity::MAV_SEVERITY_WARNING;
    link.send_status_text(warning, "short").unwrap();
    link.send_status_text(warning, &long).unwrap();
    link.send_status_text(warning, &long).unwrap();
    let mut buf = [0u8; 300];
    let mut got = Vec::new();
    for _ in 0..5 {
        let (n, _) = vehicle.recv_from(&mut buf).unwrap();
        let (h, msg) = mavlink::MavlinkReader::new(&buf[..n])
            .read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
            .unwrap();
        assert_eq!(h.component_id, config.component_id);
        let M::STATUSTEXT(t) = msg else {
            panic!("{msg:?}")
        };
        assert_eq!(t.severity, warning);
        let len = t.text.iter().position(|b| *b == 0).unwrap_or(50);
        got.push((t.id, t.chunk_seq, t.text[..len].to_vec()));
    }
    assert_eq!(got[0], (0, 0, b"short".to_vec()));
    assert_eq!((got[1].0, got[1].1, got[2].1), (1, 0, 1));
    assert_eq!((got[3].0, got[4].0), (2, 2), "a fresh id per long text");
    let whole: Vec<u8> = [&got[1].2[..], &got[2].2[..]].concat();
    assert_eq!(whole, long.as_bytes());
}

#[test]
fn link_sends_and_receives_over_loopback_udp() {
    // A peer socket plays the vehicle: it must see our heartbeat, and what it sends
    // from system 1 comes back through poll, while system 9 is counted as foreign.
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = vehicle.local_addr().unwrap().port();
    let config = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{port}"),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    link.send_heartbeat().unwrap();
    let mut buf = [0u8; 300];
    vehicle
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let (n, ours) = vehicle.recv_from(&mut buf).unwrap();
    let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
    let (h, m) = reader
        .read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
        .unwrap();
    assert_eq!((h.system_id, h.component_id), (1, 191));
    assert!(matches!(m, M::HEARTBEAT(ref d) if d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER));
    // The mirrored sequence number is the one on the wire, frame after frame.
    assert_eq!(link.last_sequence(), Some(h.sequence));
    for _ in 0..300 {
        link.send_heartbeat().unwrap();
        let (n, _) = vehicle.recv_from(&mut buf).unwrap();
        let (h, _) = mavlink::MavlinkReader::new(&buf[..n])
            .read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
            .unwrap();
        assert_eq!(link.last_sequence(), Some(h.sequence));
    }

    let send_from = |system_id: u32| {
        let mut frame = mavlink::MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        };
        frame.serialize_message(header, &heartbeat_message());
        vehicle.send_to(frame.raw_bytes(), ours).unwrap();
    };
    send_from(9);
    send_from(1);
    let mut state = VehicleState::new(link.ids());
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while state.autopilot_heartbeat.is_none() && std::time::Instant::now() < deadline {
        link.poll(77, &mut state);
        std::thread::yield_now();
    }
    assert_eq!(state.autopilot_heartbeat.map(|h| h.received_ns), Some(77));
    let c = link.counters();
    assert_eq!(
        (c.accepted, c.foreign_system, c.applied, c.sent),
        (1, 1, 1, 301)
    );
    let started = std::time::Instant::now();
    drop(link);
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "the receive thread stops promptly"
    );
}

#[test]
fn a_poll_applies_at_most_its_budget_and_counts_the_deferred_messages() {
    // 200 heartbeats from the autopilot queue up before the first poll; with a
    // budget of 64 a poll applies 64 and leaves the rest, counted, for the next.
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = vehicle.local_addr().unwrap().port();
    let config = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{port}"),
        max_messages_per_poll: 64,
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    link.send_heartbeat().unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let (_, ours) = vehicle.recv_from(&mut [0u8; 300]).unwrap();
    for _ in 0..200 {
        vehicle
            .send_to(&frame(1, 1, &heartbeat_message()), ours)
            .unwrap();
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while link.counters().accepted < 200 {
        assert!(
            std::time::Instant::now() < deadline,
            "queued {:?}",
            link.counters()
        );
        std::thread::yield_now();
    }
    let mut state = VehicleState::new(link.ids());
    let mut polls = Vec::new();
    let mut deferred = Vec::new();
    loop {
        let n = link.poll(1, &mut state);
        if n == 0 {
            break;
        }
        polls.push(n);
        deferred.push(link.counters().deferred);
    }
    assert_eq!(polls, [64, 64, 64, 8]);
    // Left behind: 136, then 72 and 8; the last poll emptied the queue.
    assert_eq!(deferred, [136, 208, 216, 216]);
    let c = link.counters();
    assert_eq!((c.applied, c.queue_overflow), (200, 0));
    let bad = LinkConfig {
        max_messages_per_poll: 0,
        ..LinkConfig::default()
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("max_messages_per_poll = 0"), "{e}");
}

#[test]
fn a_signing_link_signs_every_frame_and_counts_what_it_rejects() {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("ap-link-signing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("link.key");
    std::fs::write(&key_file, format!("{}\n", "05".repeat(32))).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let config = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{}", vehicle.local_addr().unwrap().port()),
        signing: SigningMode::Require,
        signing_key: Some(key_file),
        signing_link_id: 7,
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let (vehicle_signer, vehicle_verifier) = signing(SigningMode::Require, 5).split();
    let mut buf = [0u8; 300];
    let mut ours = None;
    for i in 0..20u8 {
        link.send_heartbeat().unwrap();
        let (n, addr) = vehicle.recv_from(&mut buf).unwrap();
        ours = Some(addr);
        let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
        let Ok(MAVLinkMessageRaw::V2(frame)) =
            reader.read_raw_message::<MavMessage>(MavlinkVersion::V2)
        else {
            panic!("not a MAVLink 2 frame");
        };
        assert_eq!(frame.incompatibility_flags() & 1, 1, "signed");
        assert_eq!(frame.signature_link_id(), 7);
        assert_eq!(frame.sequence(), i);
        assert_eq!(link.last_sequence(), Some(i));
        assert_eq!(vehicle_verifier.check(&frame), Ok(()));
    }
    let ours = ours.unwrap();
    // Unsigned, a stranger's key, then the right key.
    let (stranger, _) = signing(SigningMode::Require, 6).split();
    vehicle.send_to(&vehicle_frame(None, 0), ours).unwrap();
    vehicle
        .send_to(&vehicle_frame(Some(&stranger), 1), ours)
        .unwrap();
    let signed = vehicle_frame(Some(&vehicle_signer), 2);
    vehicle.send_to(&signed, ours).unwrap();
    vehicle.send_to(&signed, ours).unwrap(); // a replay
    let mut state = VehicleState::new(link.ids());
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while link.counters().signature_rejects.total() < 3 && std::time::Instant::now() < deadline {
        link.poll(5, &mut state);
        std::thread::yield_now();
    }
    link.poll(5, &mut state);
    let c = link.counters();
    assert_eq!(
        c.signature_rejects,
        SignatureRejects {
            unsigned: 1,
            bad_signature: 1,
            stale_timestamp: 1
        },
        "{c:?}"
    );
    assert_eq!((c.accepted, c.applied), (1, 1));
    assert!(state.autopilot_heartbeat.is_some());
    drop(link);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A pseudo-terminal pair: the link opens the slave's path as its serial port, the
/// test plays the vehicle on the master.
struct Pty {
    master: std::fs::File,
    /// Held open so the terminal stays up whatever the link does.
    _slave: std::fs::File,
    /// The slave's path, e.g. `/dev/pts/3`.
    path: String,
}

impl Pty {
    /// Opens a pair, or fails the test saying why (no silent pass).
    fn open() -> Self {
        use std::os::fd::FromRawFd;
        let (mut master, mut slave) = (-1, -1);
        let mut name = [0 as libc::c_char; 256];
        // SAFETY: the out-pointers are valid; `name` is far longer than the paths
        // glibc writes there (/dev/pts/N); no termios or window size is given.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                name.as_mut_ptr(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(
            rc,
            0,
            "openpty failed ({}): the serial link tests need pseudo-terminals \
             (/dev/ptmx and a devpts mount)",
            io::Error::last_os_error()
        );
        // SAFETY: openpty succeeded, so both are open descriptors owned by nobody
        // else, and `name` is NUL-terminated.
        let (master, slave, path) = unsafe {
            (
                std::fs::File::from_raw_fd(master),
                std::fs::File::from_raw_fd(slave),
                std::ffi::CStr::from_ptr(name.as_ptr()),
            )
        };
        let path = path.to_str().expect("a UTF-8 pty path").to_string();
        Self {
            master,
            _slave: slave,
            path,
        }
    }

    /// The link's endpoint for the slave.
    fn endpoint(&self) -> String {
        format!("serial:{}:115200", self.path)
    }

    /// Writes `bytes` to the link, as the vehicle.
    fn write(&mut self, bytes: &[u8]) {
        self.master.write_all(bytes).unwrap();
    }

    /// The first `count` MAVLink 2 frames the link writes (read with the `mavlink`
    /// crate's reader, which checks each CRC), or a failure after 5 s.
    fn read_frames(&mut self, count: usize) -> Vec<MAVLinkV2MessageRaw> {
        use std::os::fd::AsRawFd;
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let mut bytes = Vec::new();
        loop {
            let mut reader = mavlink::MavlinkReader::new(&bytes[..]);
            let mut frames = Vec::new();
            while let Ok(MAVLinkMessageRaw::V2(frame)) =
                reader.read_raw_message::<MavMessage>(MavlinkVersion::V2)
            {
                frames.push(frame);
            }
            if frames.len() >= count {
                return frames;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            assert!(!left.is_zero(), "{} frames in {bytes:02x?}", frames.len());
            let mut poll = libc::pollfd {
                fd: self.master.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd.
            let ready = unsafe { libc::poll(&mut poll, 1, left.as_millis() as libc::c_int) };
            if ready == 1 {
                let mut chunk = [0u8; 512];
                let n = self.master.read(&mut chunk).unwrap();
                bytes.extend_from_slice(&chunk[..n]);
            }
        }
    }
}

/// Polls `link` into `state` until `done` holds for its counters (or fails after
/// 5 s), then once more (a message counted as accepted is already queued).
fn poll_until(
    link: &mut MavlinkLink,
    state: &mut VehicleState,
    done: impl Fn(&LinkCounters) -> bool,
) {
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while !done(&link.counters()) {
        assert!(
            std::time::Instant::now() < deadline,
            "{:?}",
            link.counters()
        );
        link.poll(1, state);
        std::thread::yield_now();
    }
    link.poll(1, state);
}

#[test]
fn a_serial_link_frames_the_byte_stream_and_counts_broken_frames_by_reason() {
    let mut pty = Pty::open();
    let config = LinkConfig {
        endpoint: pty.endpoint(),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let mut state = VehicleState::new(link.ids());
    let good = frame(1, 1, &heartbeat_message());
    // The vehicle's heartbeat, in two writes.
    pty.write(&good[..7]);
    pty.write(&good[7..]);
    poll_until(&mut link, &mut state, |c| c.accepted == 1);
    assert!(state.vehicle_alive(1, 1), "the link sees the vehicle");

    let mut bad_crc = good.clone();
    bad_crc[12] ^= 0x01;
    let mut unknown = good.clone();
    unknown[7..10].copy_from_slice(&[0xde, 0xbc, 0x0a]);
    let broken: [&[u8]; 7] = [
        &bad_crc,
        // Cut short, then garbage: the candidate takes 10 garbage bytes and fails
        // its CRC; 6 garbage bytes are left.
        &good[..11],
        b"garbage-garbage!",
        // Cut short by the next frame: truncated, and the frame is decoded.
        &good[..11],
        &good,
        &unknown,
        &good,
    ];
    for part in broken {
        pty.write(part);
    }
    poll_until(&mut link, &mut state, |c| c.accepted == 3);
    let c = link.counters();
    assert_eq!(
        (
            c.bad_crc,
            c.truncated,
            c.unknown_message_id,
            c.garbage_bytes,
            c.applied,
            c.io_errors
        ),
        (2, 1, 1, 6, 3, 0),
        "{c:?}"
    );
    // The same counts as the stream framer's on the bytes, however they arrived.
    let expected = stream_counts(&broken);
    assert_eq!(
        (expected.bad_crc, expected.truncated, expected.garbage_bytes),
        (2, 1, 6)
    );

    // What the link sends reaches the vehicle whole.
    for _ in 0..3 {
        link.send_heartbeat().unwrap();
    }
    let frames = pty.read_frames(3);
    for (i, frame) in frames.iter().enumerate() {
        assert!(frame.has_valid_crc::<MavMessage>());
        assert_eq!(
            (frame.sequence(), frame.system_id(), frame.component_id()),
            (i as u8, 1, 191)
        );
        let msg = MavMessage::parse(MavlinkVersion::V2, frame.message_id(), frame.payload());
        assert!(matches!(msg, Ok(MavMessage::HEARTBEAT(_))), "{msg:?}");
    }
    poll_until(&mut link, &mut state, |c| c.sent == 3);
    assert_eq!(link.counters().send_errors, 0);
}

#[test]
fn a_serial_link_with_signing_required_rejects_and_counts_unsigned_and_wrongly_signed_frames() {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("ap-serial-signing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("link.key");
    std::fs::write(&key_file, format!("{}\n", "05".repeat(32))).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let mut pty = Pty::open();
    let config = LinkConfig {
        endpoint: pty.endpoint(),
        signing: SigningMode::Require,
        signing_key: Some(key_file),
        signing_link_id: 7,
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let mut state = VehicleState::new(link.ids());
    let (vehicle_signer, vehicle_verifier) = signing(SigningMode::Require, 5).split();
    let (stranger, _) = signing(SigningMode::Require, 6).split();
    pty.write(&vehicle_frame(None, 0));
    pty.write(&vehicle_frame(Some(&stranger), 1));
    poll_until(&mut link, &mut state, |c| c.signature_rejects.total() == 2);
    assert!(state.autopilot_heartbeat.is_none(), "nothing applied yet");
    let signed = vehicle_frame(Some(&vehicle_signer), 2);
    pty.write(&signed);
    poll_until(&mut link, &mut state, |c| c.accepted == 1);
    pty.write(&signed); // a replay
    poll_until(&mut link, &mut state, |c| c.signature_rejects.total() == 3);
    let c = link.counters();
    assert_eq!(
        c.signature_rejects,
        SignatureRejects {
            unsigned: 1,
            bad_signature: 1,
            stale_timestamp: 1
        },
        "{c:?}"
    );
    assert_eq!((c.applied, c.bad_crc, c.garbage_bytes), (1, 0, 0), "{c:?}");
    assert!(state.autopilot_heartbeat.is_some());

    link.send_heartbeat().unwrap();
    let frames = pty.read_frames(1);
    let frame = &frames[0];
    assert!(frame.has_valid_crc::<MavMessage>());
    assert_eq!(frame.incompatibility_flags() & IFLAG_SIGNED, IFLAG_SIGNED);
    assert_eq!(frame.signature_link_id(), 7);
    assert_eq!(vehicle_verifier.check(frame), Ok(()));
    drop(link);
    std::fs::remove_dir_all(&dir).unwrap();
}
