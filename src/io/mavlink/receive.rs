//! The receive path on framed bytes, without a thread or a socket: every item of a
//! datagram or a stream routed, counted and, when accepted, handed on.
//! [`receive_bytes`] runs it on one datagram into a [`VehicleState`].

use super::config::LinkIds;
use super::counters::{LinkCounters, RxCounters};
use super::framing::{DatagramFrames, Framed};
use super::routing::{RxEvent, route_raw};
use super::signing::Verifier;
use super::vehicle_state::VehicleState;
use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader};

/// Routes one item of a datagram ([`DatagramFrames`]) or of a stream
/// ([`StreamFrames`](super::StreamFrames)) through [`route_raw`], counts it into `counters`
/// if it is dropped and hands it to `accept` (which counts it) if it is accepted. Returns
/// whether it was accepted. Never panics; no allocation (the frame is copied into a raw
/// frame on the stack).
pub(super) fn receive_item(
    ids: &LinkIds,
    verifier: Option<&Verifier>,
    item: Framed<'_>,
    counters: &RxCounters,
    accept: &mut impl FnMut(MavHeader, MavMessage),
) -> bool {
    let event = match item {
        Framed::V2(bytes) => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.as_mut_slice()[..bytes.len()].copy_from_slice(bytes);
            route_raw(ids, verifier, &MAVLinkMessageRaw::V2(raw))
        }
        Framed::V1(bytes) => {
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.as_mut_slice()[..bytes.len()].copy_from_slice(bytes);
            route_raw(ids, verifier, &MAVLinkMessageRaw::V1(raw))
        }
        Framed::Rejected(reject, _) => RxEvent::Framing(reject),
        Framed::Garbage(bytes) => RxEvent::Garbage(bytes),
    };
    match event {
        RxEvent::Accepted(header, msg) => {
            accept(header, msg);
            true
        }
        other => {
            counters.record(&other);
            false
        }
    }
}

/// Routes every item of one datagram ([`DatagramFrames`]) with [`receive_item`].
/// Returns whether any message was accepted.
pub(super) fn receive_datagram(
    ids: &LinkIds,
    verifier: Option<&Verifier>,
    datagram: &[u8],
    counters: &RxCounters,
    mut accept: impl FnMut(MavHeader, MavMessage),
) -> bool {
    let mut accepted = false;
    for item in DatagramFrames::new(datagram) {
        accepted |= receive_item(ids, verifier, item, counters, &mut accept);
    }
    accepted
}

/// [`receive_bytes_signed`] with signing off.
pub fn receive_bytes(
    ids: &LinkIds,
    datagram: &[u8],
    now_ns: u64,
    state: &mut VehicleState,
) -> LinkCounters {
    receive_bytes_signed(ids, None, datagram, now_ns, state)
}

/// The whole UDP receive path on one datagram, without a thread or a socket: splits
/// `datagram` into frames, broken candidates and garbage ([`DatagramFrames`]), routes each
/// frame through [`route_raw`] (signature checks with `verifier`, decoding,
/// [`route`](super::route)) and applies every accepted message to `state` at `now_ns`, as
/// the link's receive thread and [`MavlinkLink::poll`](super::MavlinkLink::poll) do.
/// Returns the counts the link would show for this datagram; the queue is not modelled
/// (`queue_overflow` stays 0). Nothing is kept between calls but `state` (each datagram is
/// framed on its own, so a truncated frame never holds back the next datagram). Never
/// panics.
pub fn receive_bytes_signed(
    ids: &LinkIds,
    verifier: Option<&Verifier>,
    datagram: &[u8],
    now_ns: u64,
    state: &mut VehicleState,
) -> LinkCounters {
    let rx = RxCounters::default();
    let mut counts = LinkCounters::default();
    receive_datagram(ids, verifier, datagram, &rx, |header, msg| {
        RxCounters::bump(&rx.accepted);
        counts.count_applied(state.apply(&header, &msg, now_ns));
    });
    rx.snapshot_into(&mut counts);
    counts
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mavlink::builders::heartbeat_message;
    use crate::io::mavlink::signing::{SignatureRejects, SigningMode};
    use crate::io::mavlink::test_support::{frame, from, ids, signing, vehicle_frame};
    use mavlink::dialects::common::{COMMAND_LONG_DATA, LOCAL_POSITION_NED_DATA, MavMessage as M};

    #[test]
    fn receive_bytes_applies_the_vehicles_frames_and_counts_the_rest() {
        let position = |x: f32| {
            M::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 5,
                x,
                y: 2.0,
                z: -3.0,
                vx: 0.0,
                vy: 0.0,
                vz: 0.0,
            })
        };
        let mut bad_crc = frame(1, 1, &position(7.0));
        let last = bad_crc.len() - 1;
        bad_crc[last] ^= 0x5a;
        let mut stream = b"\x00garbage".to_vec();
        stream.extend(bad_crc);
        stream.extend(frame(1, 1, &heartbeat_message()));
        stream.extend(frame(9, 1, &heartbeat_message()));
        stream.extend(frame(1, 50, &heartbeat_message()));
        stream.extend(frame(1, 1, &position(f32::NAN)));
        stream.extend(frame(1, 1, &position(4.0)));
        stream.extend(frame(
            1,
            154,
            &M::COMMAND_LONG(COMMAND_LONG_DATA::default()),
        ));
        let truncated = frame(1, 1, &position(5.0));
        stream.extend(&truncated[..truncated.len() - 3]);

        let mut state = VehicleState::new(ids());
        let c = receive_bytes(&ids(), &stream, 99, &mut state);
        assert_eq!(
            (c.accepted, c.applied, c.invalid, c.unhandled),
            (4, 2, 1, 1),
            "{c:?}"
        );
        assert_eq!(
            (
                c.foreign_system,
                c.foreign_component,
                c.parse_errors,
                c.io_errors
            ),
            (1, 1, 0, 0)
        );
        assert_eq!(
            (
                c.bad_crc,
                c.truncated,
                c.unknown_message_id,
                c.garbage_bytes
            ),
            (1, 1, 0, 8),
            "{c:?}"
        );
        assert_eq!(state.autopilot_heartbeat.map(|h| h.received_ns), Some(99));
        let p = state.local_position.unwrap();
        assert_eq!(
            p.position_ned_m.x, 4.0,
            "the bad-CRC, NaN and truncated frames are dropped"
        );
        // Nothing is kept between calls but `state`: the same bytes, the same state.
        let mut again = VehicleState::new(ids());
        receive_bytes(&ids(), &stream, 99, &mut again);
        assert_eq!(again, state);
        assert_eq!(
            receive_bytes(&ids(), &[], 0, &mut again),
            LinkCounters::default()
        );
    }

    #[test]
    fn mavlink1_frames_are_dropped_and_counted_or_rejected_as_unsigned() {
        let mut v1 = mavlink::MAVLinkV1MessageRaw::new();
        v1.serialize_message(from(1), &heartbeat_message());
        let ids = ids();
        let mut state = VehicleState::new(ids);
        let c = receive_bytes(&ids, v1.raw_bytes(), 5, &mut state);
        assert_eq!((c.mavlink1, c.accepted), (1, 0), "{c:?}");
        assert_eq!(state, VehicleState::new(ids));
        let (_, verifier) = signing(SigningMode::Require, 3).split();
        let c = receive_bytes_signed(&ids, Some(&verifier), v1.raw_bytes(), 5, &mut state);
        assert_eq!((c.signature_rejects.unsigned, c.mavlink1), (1, 0), "{c:?}");
    }

    #[test]
    fn with_signing_required_only_correctly_signed_fresh_frames_are_applied() {
        let (vehicle, _) = signing(SigningMode::Require, 5).split();
        let (stranger, _) = signing(SigningMode::Require, 6).split();
        let (_, verifier) = signing(SigningMode::Require, 5).split();
        let good = vehicle_frame(Some(&vehicle), 1);
        let mut stream = good.clone();
        stream.extend(vehicle_frame(None, 2));
        stream.extend(vehicle_frame(Some(&stranger), 3));
        stream.extend(&good); // replayed
        stream.extend(vehicle_frame(Some(&vehicle), 4));
        let mut state = VehicleState::new(ids());
        let c = receive_bytes_signed(&ids(), Some(&verifier), &stream, 9, &mut state);
        assert_eq!((c.accepted, c.applied), (2, 2), "{c:?}");
        assert_eq!(
            c.signature_rejects,
            SignatureRejects {
                unsigned: 1,
                bad_signature: 1,
                stale_timestamp: 1
            }
        );
        assert_eq!(state.autopilot_heartbeat.map(|h| h.received_ns), Some(9));
        // Signing off: the same stream is taken whole, signatures unchecked.
        let mut state = VehicleState::new(ids());
        let c = receive_bytes(&ids(), &stream, 9, &mut state);
        assert_eq!((c.accepted, c.signature_rejects.total()), (5, 0));
    }

    #[test]
    fn a_wrong_key_leaves_the_vehicle_unseen() {
        let (stranger, _) = signing(SigningMode::Sign, 6).split();
        let (_, verifier) = signing(SigningMode::Sign, 5).split();
        let stream: Vec<u8> = (0..10)
            .flat_map(|i| vehicle_frame(Some(&stranger), i))
            .collect();
        let mut state = VehicleState::new(ids());
        let c = receive_bytes_signed(&ids(), Some(&verifier), &stream, 1, &mut state);
        assert_eq!((c.accepted, c.signature_rejects.bad_signature), (0, 10));
        assert_eq!(state, VehicleState::new(ids()));
        // `sign` still takes unsigned frames.
        let c = receive_bytes_signed(
            &ids(),
            Some(&verifier),
            &vehicle_frame(None, 0),
            1,
            &mut state,
        );
        assert_eq!(c.accepted, 1);
    }
}
