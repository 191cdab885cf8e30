//! What the link counts: the snapshot the caller reads ([`LinkCounters`]), and the
//! atomic counters the receive and send threads write.

use super::framing::FrameReject;
use super::routing::{DropReason, RxEvent};
use super::signing::{SignatureReject, SignatureRejects};
use super::vehicle_state::Applied;
use std::sync::atomic::{AtomicU64, Ordering};

/// Everything the link counted since it was opened.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkCounters {
    /// Messages accepted and queued for the control loop.
    pub accepted: u64,
    /// Dropped: from a system other than the vehicle.
    pub foreign_system: u64,
    /// Dropped: from a component of the vehicle we do not talk with.
    pub foreign_component: u64,
    /// Dropped: a COMMAND_ACK addressed to someone else.
    pub addressed_elsewhere: u64,
    /// Frames of a known message with a valid CRC that the common dialect could not
    /// decode (an invalid enum value, a bad payload).
    pub parse_errors: u64,
    /// Dropped: a MAVLink 2 frame whose CRC is wrong (see [`FrameReject::BadCrc`]). On
    /// a serial stream this includes a frame cut short by garbage (the garbage is
    /// taken as the rest of the frame).
    pub bad_crc: u64,
    /// Dropped: a frame shorter than its header claims ([`FrameReject::Truncated`]): on
    /// a serial stream, one cut short by the next valid frame.
    pub truncated: u64,
    /// Dropped: a message id the common dialect does not know
    /// ([`FrameReject::UnknownMessageId`]).
    pub unknown_message_id: u64,
    /// Dropped: incompatibility flags we do not understand
    /// ([`FrameReject::UnsupportedFlags`]).
    pub unsupported_flags: u64,
    /// Dropped: a valid MAVLink 1 frame (the link speaks MAVLink 2 only). With
    /// `signing = "require"` it is counted as unsigned instead.
    pub mavlink1: u64,
    /// Bytes outside any frame or frame candidate
    /// ([`Framed::Garbage`](super::Framed::Garbage)).
    pub garbage_bytes: u64,
    /// Frames rejected by the signature checks (`[mavlink] signing`), by reason. They
    /// are checked before anything else, so a rejected frame is counted only here.
    pub signature_rejects: SignatureRejects,
    /// Transport read errors other than timeouts.
    pub io_errors: u64,
    /// Dropped because the receive queue was full.
    pub queue_overflow: u64,
    /// Messages left in the receive queue by a
    /// [`MavlinkLink::poll`](super::MavlinkLink::poll) that reached its budget
    /// (`max_messages_per_poll`); they are applied by a later poll (a message deferred
    /// twice counts twice).
    pub deferred: u64,
    /// Messages applied to the state by [`MavlinkLink::poll`](super::MavlinkLink::poll).
    pub applied: u64,
    /// Messages [`VehicleState::apply`](super::VehicleState::apply) rejected as invalid.
    pub invalid: u64,
    /// Messages of a type the state does not track.
    pub unhandled: u64,
    /// Frames written by the send thread.
    pub sent: u64,
    /// Messages not sent (any [`SendError`](super::SendError), a full send queue, or a
    /// write the send thread could not make).
    pub send_errors: u64,
    /// Of those, frames dropped because the send queue was full.
    pub send_queue_full: u64,
    /// Of those, frames the send thread dropped because a `udpin` endpoint had no
    /// peer yet (nothing heard from the vehicle).
    pub no_peer: u64,
}

/// Counters written by the send thread.
#[derive(Default)]
pub(super) struct TxCounters {
    pub(super) sent: AtomicU64,
    pub(super) write_errors: AtomicU64,
    pub(super) no_peer: AtomicU64,
}

/// Counters written by the receive thread.
#[derive(Default)]
pub(super) struct RxCounters {
    pub(super) accepted: AtomicU64,
    foreign_system: AtomicU64,
    foreign_component: AtomicU64,
    addressed_elsewhere: AtomicU64,
    parse_errors: AtomicU64,
    bad_crc: AtomicU64,
    truncated: AtomicU64,
    unknown_message_id: AtomicU64,
    unsupported_flags: AtomicU64,
    mavlink1: AtomicU64,
    garbage_bytes: AtomicU64,
    unsigned: AtomicU64,
    bad_signature: AtomicU64,
    stale_timestamp: AtomicU64,
    io_errors: AtomicU64,
    pub(super) queue_overflow: AtomicU64,
}

impl RxCounters {
    pub(super) fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts one routed read (an accepted message as accepted: the queue is the
    /// caller's).
    pub(super) fn record(&self, event: &RxEvent) {
        match event {
            RxEvent::Accepted(..) => Self::bump(&self.accepted),
            RxEvent::Dropped(DropReason::ForeignSystem) => Self::bump(&self.foreign_system),
            RxEvent::Dropped(DropReason::ForeignComponent) => Self::bump(&self.foreign_component),
            RxEvent::Dropped(DropReason::AddressedElsewhere) => {
                Self::bump(&self.addressed_elsewhere)
            }
            RxEvent::ParseError => Self::bump(&self.parse_errors),
            RxEvent::Framing(FrameReject::BadCrc) => Self::bump(&self.bad_crc),
            RxEvent::Framing(FrameReject::Truncated) => Self::bump(&self.truncated),
            RxEvent::Framing(FrameReject::UnknownMessageId) => Self::bump(&self.unknown_message_id),
            RxEvent::Framing(FrameReject::UnsupportedFlags) => Self::bump(&self.unsupported_flags),
            RxEvent::Mavlink1 => Self::bump(&self.mavlink1),
            RxEvent::Garbage(bytes) => {
                self.garbage_bytes
                    .fetch_add(*bytes as u64, Ordering::Relaxed);
            }
            RxEvent::Rejected(SignatureReject::Unsigned) => Self::bump(&self.unsigned),
            RxEvent::Rejected(SignatureReject::BadSignature) => Self::bump(&self.bad_signature),
            RxEvent::Rejected(SignatureReject::StaleTimestamp) => Self::bump(&self.stale_timestamp),
            RxEvent::IoError => Self::bump(&self.io_errors),
        }
    }

    /// Copies the receive-side counts into `out` (the loop-side fields are kept).
    pub(super) fn snapshot_into(&self, out: &mut LinkCounters) {
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        out.accepted = load(&self.accepted);
        out.foreign_system = load(&self.foreign_system);
        out.foreign_component = load(&self.foreign_component);
        out.addressed_elsewhere = load(&self.addressed_elsewhere);
        out.parse_errors = load(&self.parse_errors);
        out.bad_crc = load(&self.bad_crc);
        out.truncated = load(&self.truncated);
        out.unknown_message_id = load(&self.unknown_message_id);
        out.unsupported_flags = load(&self.unsupported_flags);
        out.mavlink1 = load(&self.mavlink1);
        out.garbage_bytes = load(&self.garbage_bytes);
        out.signature_rejects = SignatureRejects {
            unsigned: load(&self.unsigned),
            bad_signature: load(&self.bad_signature),
            stale_timestamp: load(&self.stale_timestamp),
        };
        out.io_errors = load(&self.io_errors);
        out.queue_overflow = load(&self.queue_overflow);
    }
}

impl LinkCounters {
    /// Counts what [`VehicleState::apply`](super::VehicleState::apply) did with one
    /// message.
    pub(super) fn count_applied(&mut self, applied: Applied) {
        match applied {
            Applied::Updated => self.applied += 1,
            Applied::Unhandled => self.unhandled += 1,
            Applied::Invalid(_) => self.invalid += 1,
        }
    }
}
