//! Arbitrary bytes into the controller's MAVLink receive path, as one UDP datagram
//! ([`active_pose::io::mavlink::receive_bytes`]: the link's framing
//! ([`DatagramFrames`]), [`route`], and [`VehicleState::apply`], the functions the
//! link's receive thread and `poll` use).
//!
//! Input: one mode byte, then the byte stream. Mode bit 0 set: the CRC of every
//! MAVLink 2 frame found in the stream is recomputed first, so that mutated payloads
//! get past the CRC check and reach the decoder and the state update; clear: the bytes
//! go in as they are (bad CRCs, garbage, truncated frames).
//!
//! Properties: never panics; the framing accounts for every byte (frames, rejected
//! candidates and garbage add up to the datagram); the counts add up (every accepted
//! message was applied, rejected or unhandled; no more frames than the bytes can hold); the state holds only
//! values that passed its checks (finite positions and attitudes, ordered gimbal
//! limits, gimbal angles in range) stamped with the time of this call; the same bytes
//! give the same state and counts again.
//!
//! [`route`]: active_pose::io::mavlink::route
//! [`DatagramFrames`]: active_pose::io::mavlink::DatagramFrames
//! [`VehicleState::apply`]: active_pose::io::mavlink::VehicleState::apply

#![no_main]

use active_pose::io::mavlink::{DatagramFrames, Framed, LinkConfig, VehicleState, receive_bytes};
use libfuzzer_sys::fuzz_target;
use mavlink::Message;
use mavlink::dialects::common::MavMessage;
use std::f64::consts::{FRAC_PI_2, PI};

/// The time passed to the receive path.
const NOW_NS: u64 = 1_234_567_890;

/// Smallest MAVLink 2 frame: 10 header bytes, an empty payload and 2 CRC bytes.
const MIN_FRAME: usize = 12;

/// Recomputes the CRC of every MAVLink 2 frame (STX 0xFD) that fits in `data`, with
/// the header layouts the crate reads (9 bytes after the STX, 12 with its 32-bit
/// system id flag).
fn fix_crcs(data: &mut [u8]) {
    let mut i = 0;
    while i + MIN_FRAME <= data.len() {
        if data[i] != mavlink::MAV_STX_V2 {
            i += 1;
            continue;
        }
        let len = usize::from(data[i + 1]);
        let flags = data[i + 2];
        let sysid32 = flags & 0x02 != 0;
        let (header, id_at) = if sysid32 { (12, i + 10) } else { (9, i + 7) };
        let crc_at = i + 1 + header + len;
        if crc_at + 2 > data.len() {
            break;
        }
        let id = u32::from_le_bytes([data[id_at], data[id_at + 1], data[id_at + 2], 0]);
        let crc = mavlink::calculate_crc(&data[i + 1..crc_at], MavMessage::extra_crc(id));
        data[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
        i = crc_at + 2 + if flags & 0x01 != 0 { 13 } else { 0 };
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let mut stream = rest.to_vec();
    if mode & 1 != 0 {
        fix_crcs(&mut stream);
    }
    let spanned: usize = DatagramFrames::new(&stream)
        .map(|item| match item {
            Framed::V2(f) | Framed::V1(f) => f.len(),
            Framed::Rejected(_, n) | Framed::Garbage(n) => n,
        })
        .sum();
    assert_eq!(spanned, stream.len());
    let ids = LinkConfig::default().ids();
    let mut state = VehicleState::new(ids);
    let c = receive_bytes(&ids, &stream, NOW_NS, &mut state);

    assert_eq!(c.accepted, c.applied + c.invalid + c.unhandled, "{c:?}");
    assert_eq!(
        (c.queue_overflow, c.io_errors, c.sent, c.send_errors),
        (0, 0, 0, 0)
    );
    let frames = c.accepted
        + c.foreign_system
        + c.foreign_component
        + c.addressed_elsewhere
        + c.parse_errors;
    assert!(
        frames as usize <= stream.len() / MIN_FRAME,
        "{frames} frames from {} bytes",
        stream.len()
    );
    if c.applied == 0 {
        assert_eq!(
            state,
            VehicleState::new(ids),
            "only applied messages change the state"
        );
    }

    let stamps = [
        state.autopilot_heartbeat.map(|h| h.received_ns),
        state.gimbal_heartbeat.map(|h| h.received_ns),
        state.autopilot_version.map(|v| v.received_ns),
        state.gimbal_manager.map(|g| g.received_ns),
        state.gimbal_manager_status.map(|s| s.received_ns),
        state.gimbal_attitude.map(|a| a.received_ns),
        state.local_position.map(|p| p.received_ns),
        state.attitude.map(|a| a.received_ns),
        state.last_ack.map(|a| a.received_ns),
    ];
    assert!(stamps.iter().flatten().all(|&t| t == NOW_NS));
    if let Some(p) = state.local_position {
        assert!(
            p.position_ned_m
                .iter()
                .chain(p.velocity_ned_m_s.iter())
                .all(|v| v.is_finite())
        );
    }
    if let Some(a) = state.attitude {
        assert!(
            a.roll_pitch_yaw_rad
                .iter()
                .chain(a.rates_rad_s.iter())
                .all(|v| v.is_finite())
        );
    }
    if let Some(g) = state.gimbal_manager {
        let limits = [
            g.pitch_min_rad,
            g.pitch_max_rad,
            g.yaw_min_rad,
            g.yaw_max_rad,
        ];
        assert!(limits.iter().all(|v| v.is_finite()), "{g:?}");
        assert!(
            g.pitch_min_rad <= g.pitch_max_rad && g.yaw_min_rad <= g.yaw_max_rad,
            "{g:?}"
        );
    }
    if let Some(a) = state.gimbal_attitude {
        assert!((-FRAC_PI_2..=FRAC_PI_2).contains(&a.pitch_rad), "{a:?}");
        assert!((-PI..=PI).contains(&a.yaw_rad), "{a:?}");
        for v in [a.pitch_rate_rad_s, a.yaw_rate_rad_s, a.delta_yaw_rad] {
            assert!(!v.is_infinite(), "{a:?}");
        }
    }

    // Compared as text: NaN (an unknown rate) is not equal to itself.
    let mut again = VehicleState::new(ids);
    assert_eq!(receive_bytes(&ids, &stream, NOW_NS, &mut again), c);
    assert_eq!(format!("{again:?}"), format!("{state:?}"));
});
