//! The receive filter: which well-formed messages are for the control loop
//! ([`classify`]: the configured vehicle's components, and acknowledgements addressed
//! to us), and the sorting of one frame into an [`RxEvent`] ([`route_raw`]: signature
//! checks, decoding, then [`route`]).

use super::config::LinkIds;
use super::framing::FrameReject;
use super::signing::{SignatureReject, Verifier};
use mavlink::dialects::common::MavMessage;
use mavlink::error::ParserError;
use mavlink::{MAVLinkMessageRaw, MavHeader, Message};

/// Why a received, well-formed message was not passed to the control loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DropReason {
    /// Sent by a system other than the configured vehicle.
    ForeignSystem,
    /// Sent by the vehicle, but by a component we do not talk with.
    ForeignComponent,
    /// A reply (COMMAND_ACK) addressed to another system or component.
    AddressedElsewhere,
}

/// Decides whether a received message is for the control loop: it must come from the
/// configured vehicle system and one of its configured components (gimbal manager
/// messages from any of its components), and a COMMAND_ACK
/// must be addressed to us (or broadcast, 0). Pure; used by the receive thread.
pub fn classify(ids: &LinkIds, header: &MavHeader, msg: &MavMessage) -> Result<(), DropReason> {
    if header.system_id != u32::from(ids.vehicle_system) {
        return Err(DropReason::ForeignSystem);
    }
    // Any component of the vehicle may be a gimbal manager (discovery).
    let manager_message = matches!(
        msg,
        MavMessage::GIMBAL_MANAGER_INFORMATION(_) | MavMessage::GIMBAL_MANAGER_STATUS(_)
    );
    if !manager_message && !ids.is_vehicle_component(header.component_id) {
        return Err(DropReason::ForeignComponent);
    }
    if let MavMessage::COMMAND_ACK(_) = msg {
        let system_ok = matches!(msg.target_system_id(), None | Some(0))
            || msg.target_system_id() == Some(ids.own_system);
        let component_ok = matches!(msg.target_component_id(), None | Some(0))
            || msg.target_component_id() == Some(ids.own_component);
        if !(system_ok && component_ok) {
            return Err(DropReason::AddressedElsewhere);
        }
    }
    Ok(())
}

/// What the receive path makes of one frame, frame candidate, garbage run or read.
#[allow(clippy::large_enum_variant)] // moved by value into the queue: boxing would allocate per message
#[derive(Debug)]
pub enum RxEvent {
    /// A well-formed message from the vehicle, for the control loop.
    Accepted(MavHeader, MavMessage),
    /// A well-formed message that is not for us (see [`classify`]).
    Dropped(DropReason),
    /// A frame of a known message with a valid CRC that does not decode (an invalid
    /// enum value, a bad payload).
    ParseError,
    /// A frame candidate dropped by the framing (see
    /// [`DatagramFrames`](super::DatagramFrames) and
    /// [`StreamFrames`](super::StreamFrames)).
    Framing(FrameReject),
    /// A valid MAVLink 1 frame, dropped (the link speaks MAVLink 2 only).
    Mavlink1,
    /// Bytes outside any frame.
    Garbage(usize),
    /// A frame the signature checks rejected (see
    /// [`crate::io::mavlink::signing::Verifier`]).
    Rejected(SignatureReject),
    /// A transport error (a serial port whose far end hung up, say).
    IoError,
}

/// Sorts one decoded frame (the common dialect's decoder's result): accepted (see
/// [`classify`]), dropped or undecodable. Pure; [`route_raw`] routes every CRC-valid
/// frame through it.
pub fn route(ids: &LinkIds, result: Result<(MavHeader, MavMessage), ParserError>) -> RxEvent {
    match result {
        Ok((header, msg)) => match classify(ids, &header, &msg) {
            Ok(()) => RxEvent::Accepted(header, msg),
            Err(reason) => RxEvent::Dropped(reason),
        },
        Err(_) => RxEvent::ParseError,
    }
}

/// Sorts one CRC-valid frame, not yet decoded: the signature checks first when `verifier`
/// is given (signing on), then decoding with the common dialect, then [`route`]. A MAVLink
/// 1 frame that passes the signature checks is dropped as [`RxEvent::Mavlink1`]. Pure apart
/// from the verifier's per-stream timestamps; the receive thread of
/// [`MavlinkLink`](super::MavlinkLink) (UDP and serial) and
/// [`receive_bytes_signed`](super::receive_bytes_signed) route every frame through it.
pub fn route_raw(ids: &LinkIds, verifier: Option<&Verifier>, frame: &MAVLinkMessageRaw) -> RxEvent {
    if let Some(verifier) = verifier {
        let checked = match frame {
            MAVLinkMessageRaw::V2(f) => verifier.check(f),
            MAVLinkMessageRaw::V1(_) => verifier.check_v1(),
        };
        if let Err(reject) = checked {
            return RxEvent::Rejected(reject);
        }
    }
    if let MAVLinkMessageRaw::V1(_) = frame {
        return RxEvent::Mavlink1;
    }
    let header = MavHeader {
        system_id: frame.system_id(),
        component_id: frame.component_id(),
        sequence: frame.sequence(),
    };
    let decoded = MavMessage::parse(frame.version(), frame.message_id(), frame.payload())
        .map(|msg| (header, msg));
    route(ids, decoded)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mavlink::builders::heartbeat_message;
    use crate::io::mavlink::test_support::{from, ids};
    use crate::io::mavlink::{Applied, VehicleState};
    use mavlink::dialects::common::{COMMAND_ACK_DATA, MavCmd, MavMessage as M, MavResult};

    #[test]
    fn only_the_configured_vehicle_components_pass_the_filter() {
        let ids = ids();
        let hb = heartbeat_message();
        assert_eq!(classify(&ids, &from(1), &hb), Ok(()));
        assert_eq!(classify(&ids, &from(154), &hb), Ok(()));
        assert_eq!(
            classify(&ids, &from(100), &hb),
            Err(DropReason::ForeignComponent)
        );
        // Any component of the vehicle may be a gimbal manager.
        let info = M::GIMBAL_MANAGER_INFORMATION(Default::default());
        assert_eq!(classify(&ids, &from(100), &info), Ok(()));
        let foreign = MavHeader {
            system_id: 2,
            ..from(1)
        };
        assert_eq!(
            classify(&ids, &foreign, &hb),
            Err(DropReason::ForeignSystem)
        );
        let wide = MavHeader {
            system_id: 257, // MAVLink 2 extended system ids must not alias 1
            ..from(1)
        };
        assert_eq!(classify(&ids, &wide, &hb), Err(DropReason::ForeignSystem));
    }

    #[test]
    fn acks_for_other_clients_are_dropped_and_ours_applied() {
        let ids = ids();
        let ack = |sys, comp| {
            M::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                result: MavResult::MAV_RESULT_ACCEPTED,
                progress: 0,
                result_param2: 0,
                target_system: sys,
                target_component: comp,
            })
        };
        assert_eq!(classify(&ids, &from(154), &ack(1, 191)), Ok(()));
        assert_eq!(classify(&ids, &from(154), &ack(0, 0)), Ok(()));
        assert_eq!(
            classify(&ids, &from(154), &ack(255, 190)),
            Err(DropReason::AddressedElsewhere)
        );
        assert_eq!(
            classify(&ids, &from(154), &ack(1, 192)),
            Err(DropReason::AddressedElsewhere)
        );
        let mut s = VehicleState::new(ids);
        assert_eq!(s.apply(&from(154), &ack(1, 191), 5), Applied::Updated);
        let a = s.last_ack.unwrap();
        assert_eq!(
            (a.from_component, a.command, a.result, a.received_ns),
            (
                154,
                MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                MavResult::MAV_RESULT_ACCEPTED,
                5
            )
        );
    }
}
