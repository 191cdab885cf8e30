//! Fixtures shared by the link's unit tests: ids, headers and encoded vehicle frames,
//! signing settings, and the framers' accounting checks.

use super::builders::heartbeat_message;
use super::config::{LinkConfig, LinkIds};
use super::counters::{LinkCounters, RxCounters};
use super::framing::{DatagramFrames, Framed, StreamFrames};
use super::receive::receive_item;
use super::signing::{Signer, SigningKey, SigningMode, SigningSettings};
use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};

/// The default config's ids with the gimbal manager at 154 chosen.
pub(super) fn ids() -> LinkIds {
    LinkIds {
        gimbal_manager_component: 154,
        ..LinkConfig::default().ids()
    }
}

pub(super) fn from(component: u8) -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: component,
        sequence: 7,
    }
}

/// One MAVLink 2 frame of `msg` from `system`/`component`, as the vehicle sends it.
pub(super) fn frame(system_id: u32, component_id: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        system_id,
        component_id,
        sequence: 3,
    };
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

/// The items of one datagram, and a check that their lengths add up to it.
pub(super) fn framed(datagram: &[u8]) -> Vec<Framed<'_>> {
    let items: Vec<_> = DatagramFrames::new(datagram).collect();
    let bytes: usize = items
        .iter()
        .map(|item| match item {
            Framed::V2(f) | Framed::V1(f) => f.len(),
            Framed::Rejected(_, n) | Framed::Garbage(n) => *n,
        })
        .sum();
    assert_eq!(bytes, datagram.len(), "{items:?}");
    items
}

/// The counts of the serial receive path ([`StreamFrames`] and [`receive_item`]) on
/// `parts` fed in turn.
pub(super) fn stream_counts(parts: &[&[u8]]) -> LinkCounters {
    let ids = ids();
    let rx = RxCounters::default();
    let mut stream = StreamFrames::<1024>::new();
    let mut accept = |_, _| RxCounters::bump(&rx.accepted);
    for part in parts {
        stream.feed(part, |item| {
            receive_item(&ids, None, item, &rx, &mut accept);
        });
    }
    let mut counts = LinkCounters::default();
    rx.snapshot_into(&mut counts);
    counts
}

pub(super) fn signing(mode: SigningMode, key: u8) -> SigningSettings {
    SigningSettings {
        mode,
        key: SigningKey::from_bytes([key; 32]),
        link_id: 1,
    }
}

/// A vehicle heartbeat from component 1, signed with `signer` or unsigned.
pub(super) fn vehicle_frame(signer: Option<&Signer>, sequence: u8) -> Vec<u8> {
    let mut frame = MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        sequence,
        ..from(1)
    };
    match signer {
        Some(s) => s.sign(&mut frame, header, &heartbeat_message()),
        None => frame.serialize_message(header, &heartbeat_message()),
    }
    frame.raw_bytes().to_vec()
}
