//! MAVLink adapter of the controller: one connection to one vehicle (a PX4-like
//! autopilot, a gimbal manager and a gimbal device), MAVLink 2 only, every message
//! encoded and decoded by the `mavlink` crate's generated common dialect.
//!
//! Threads and real-time rules:
//! - [`MavlinkLink::open`] spawns one receive thread. It owns the socket or the serial
//!   port and blocks in a read with a timeout (100 ms, so it notices shutdown), and
//!   frames the bytes itself: on UDP each datagram on its own ([`DatagramFrames`]), on
//!   serial the byte stream, where a frame may be split across reads
//!   ([`StreamFrames`], a fixed buffer). Both use the same candidate checks, so on every
//!   endpoint bad CRCs, truncated frames, unknown message ids, unsupported flags,
//!   MAVLink 1 frames and garbage are counted by reason, and MAVLink 2 signing
//!   ([`crate::io::mavlink::signing`]) is checked the same way. It keeps only messages from the
//!   configured vehicle (see [`classify`]) and pushes them into a fixed-capacity
//!   lock-free SPSC queue ([`RX_QUEUE_CAPACITY`] messages). When the queue is full the
//!   message is dropped and counted, the thread never waits for the control loop.
//! - The control loop calls [`MavlinkLink::poll`] once per cycle: it drains the queue
//!   without blocking or allocating and updates a plain [`VehicleState`] (`Copy`, no
//!   heap) through the pure [`VehicleState::apply`].
//! - Senders encode on the stack (and sign) in the caller's thread, number the frame
//!   and hand it to a send thread through a second lock-free SPSC queue
//!   ([`TX_QUEUE_CAPACITY`] frames). The send thread polls the queue every
//!   [`TX_POLL`] and writes one datagram (UDP, to a peer address behind a mutex the
//!   receive thread takes only when a `udpin` link learns a new vehicle address) or
//!   frame (serial). So the control loop makes no system call and takes no lock to
//!   send: a write the kernel or the host stalls (a CI run saw one UDP send take
//!   29 ms) stalls the send thread, not the cycle. The loop does not wake the send
//!   thread either: a wake-up takes the other CPU's run-queue lock, and on a VM whose
//!   other vCPU the host has descheduled the waker can spin for the host's time slice
//!   (a 100,000-cycle `bench` saw the setpoint stage, whose only system call was
//!   then that wake-up, take 36 ms once). A full queue drops the frame and counts it.
//! - No clock is read here: every function that needs the time takes `now_ns` (the
//!   loop's injected clock, see [`crate::platform::clock`]).
//!
//! Ids: by default the controller is an onboard companion of vehicle 1: it uses the
//! vehicle's system id (1) with component `MAV_COMP_ID_ONBOARD_COMPUTER` (191), as the
//! MAVLink microservices recommend for companion computers (255 is the usual ground
//! station system id; a second ground station should pick its own pair).
//!
//! Angles are radians, positions metres in the vehicle's local NED frame, rates per
//! second. Gimbal angles follow the gimbal protocol v2: pitch positive up, yaw positive
//! to the right, both from the quaternion of GIMBAL_DEVICE_ATTITUDE_STATUS with roll
//! ignored.
//!
//! ```no_run
//! use active_pose::io::mavlink::{LinkConfig, MavlinkLink, VehicleState};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let config = LinkConfig::default(); // udpout:127.0.0.1:14580, vehicle 1
//! let mut link = MavlinkLink::open(&config)?;
//! let mut state = VehicleState::new(link.ids());
//! link.send_heartbeat()?;
//! link.poll(0, &mut state);
//! # Ok(())
//! # }
//! ```

pub mod signing;

use crate::io::mavlink::signing::{
    SignatureReject, SignatureRejects, Signer, SigningError, SigningMode, SigningSettings, Verifier,
};
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, GIMBAL_MANAGER_SET_PITCHYAW_DATA, GimbalDeviceFlags, GimbalManagerCapFlags,
    GimbalManagerFlags, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavComponent, MavFrame, MavMessage,
    MavModeFlag, MavProtocolCapability, MavResult, MavState, MavType, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::error::ParserError;
use mavlink::{
    MAVLinkMessageRaw, MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message,
};
use nalgebra::Vector3;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

/// Slots of the receive queue (heapless keeps one slot free).
const RX_QUEUE_SLOTS: usize = 512;

/// Messages the receive queue holds before new ones are dropped (and counted as
/// [`LinkCounters::queue_overflow`]). At 100 Hz polling this absorbs a burst of
/// about 51,000 messages/s.
pub const RX_QUEUE_CAPACITY: usize = RX_QUEUE_SLOTS - 1;

/// Slots of the send queue (heapless keeps one slot free).
const TX_QUEUE_SLOTS: usize = 64;

/// Frames the send queue holds; a frame sent when it is full is dropped and counted
/// ([`LinkCounters::send_queue_full`]). A cycle sends at most 3.
pub const TX_QUEUE_CAPACITY: usize = TX_QUEUE_SLOTS - 1;

/// How often the send thread looks for queued frames: the most a setpoint waits before
/// its write (polled, so the control loop never has to wake the thread).
pub const TX_POLL: Duration = Duration::from_micros(200);

/// How long the receive thread may block in one read before it checks for shutdown.
const RX_WAKE: Duration = Duration::from_millis(100);

/// Pause after an unexpected transport error, so a broken port cannot spin a core.
const RX_ERROR_BACKOFF: Duration = Duration::from_millis(10);

/// MAVLink version field of HEARTBEAT (MAVLink 2 framing, protocol version 3).
const HEARTBEAT_MAVLINK_VERSION: u8 = 3;

/// PX4's encoding of its flight modes in `HEARTBEAT.custom_mode` and
/// `MAV_CMD_DO_SET_MODE` (main mode in bits 16-23, sub mode in bits 24-31).
pub mod px4 {
    /// Main mode MANUAL.
    pub const MAIN_MODE_MANUAL: u8 = 1;
    /// Main mode POSCTL (position control).
    pub const MAIN_MODE_POSCTL: u8 = 3;
    /// Main mode AUTO (sub modes below).
    pub const MAIN_MODE_AUTO: u8 = 4;
    /// Main mode OFFBOARD (setpoints streamed over MAVLink).
    pub const MAIN_MODE_OFFBOARD: u8 = 6;
    /// AUTO sub mode LOITER ("Hold"), the offboard-loss failsafe of a multicopter.
    pub const SUB_MODE_AUTO_LOITER: u8 = 3;

    /// `custom_mode` of a HEARTBEAT for a main and sub mode.
    pub const fn custom_mode(main: u8, sub: u8) -> u32 {
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// The main mode of a HEARTBEAT `custom_mode`.
    pub const fn main_mode(custom_mode: u32) -> u8 {
        ((custom_mode >> 16) & 0xff) as u8
    }

    /// The sub mode of a HEARTBEAT `custom_mode`.
    pub const fn sub_mode(custom_mode: u32) -> u8 {
        ((custom_mode >> 24) & 0xff) as u8
    }
}

// ---------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------

/// The `[mavlink]` settings of the controller.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Where the vehicle is. `udpout:HOST:PORT` sends to the vehicle from an ephemeral
    /// port (default `udpout:127.0.0.1:14580`, firmware-sim's default);
    /// `udpin:ADDR:PORT` listens and answers the last sender (PX4 SITL's offboard
    /// port is `udpin:0.0.0.0:14540`); `udpbcast:ADDR:PORT` broadcasts;
    /// `serial:DEVICE:BAUD`, e.g. `serial:/dev/ttyACM0:921600`.
    pub endpoint: String,
    /// Our system id, 1-255. Default 1: an onboard companion shares the vehicle's id.
    pub system_id: u8,
    /// Our component id, 1-255. Default 191 (`MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The vehicle's system id, 1-255. Default 1. Messages from other systems are
    /// dropped and counted.
    pub target_system: u8,
    /// The autopilot's component id, 1-255. Default 1 (`MAV_COMP_ID_AUTOPILOT1`).
    pub target_component: u8,
    /// The gimbal manager's component id, 1-255: where gimbal commands and setpoints
    /// go. Default 154 (`MAV_COMP_ID_GIMBAL`, firmware-sim's combined manager and
    /// device); PX4 implements the manager in the autopilot, so use 1 there.
    pub gimbal_component: u8,
    /// The gimbal device's component id, 1-255: the sender of
    /// GIMBAL_DEVICE_ATTITUDE_STATUS. Default 154 (`MAV_COMP_ID_GIMBAL`).
    pub gimbal_device_component: u8,
    /// T_hb, seconds, in (0, 60]: a vehicle whose autopilot HEARTBEAT is older than this
    /// is considered lost (stop streaming, report). Default 3 s.
    pub heartbeat_timeout_s: f64,
    /// Most received messages one [`MavlinkLink::poll`] (one control cycle) applies,
    /// 1..=[`RX_QUEUE_CAPACITY`]. The rest wait in the queue for the next cycle and are
    /// counted ([`LinkCounters::deferred`]), so a flood of frames that pass the id
    /// filter cannot stretch a cycle. Default 64 (a vehicle sends about 150 messages a
    /// second; at 100 Hz that is 2 a cycle).
    pub max_messages_per_poll: usize,
    /// MAVLink 2 signing (see [`crate::io::mavlink::signing`]): `off` (default), `sign` (sign what we
    /// send, accept unsigned frames, reject badly signed ones) or `require` (also
    /// reject unsigned frames), on UDP and serial endpoints alike.
    pub signing: SigningMode,
    /// The signing key file (64 hex digits or `passphrase:TEXT`, owner-only
    /// permissions), needed unless `signing = "off"`. A relative path is relative to the
    /// working directory.
    pub signing_key: Option<PathBuf>,
    /// Our link id in the signatures we send, 0-255. Default 0.
    pub signing_link_id: u8,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            endpoint: "udpout:127.0.0.1:14580".to_string(),
            system_id: 1,
            component_id: MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8,
            target_system: 1,
            target_component: MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8,
            gimbal_component: MavComponent::MAV_COMP_ID_GIMBAL as u8,
            gimbal_device_component: MavComponent::MAV_COMP_ID_GIMBAL as u8,
            heartbeat_timeout_s: 3.0,
            max_messages_per_poll: 64,
            signing: SigningMode::Off,
            signing_key: None,
            signing_link_id: 0,
        }
    }
}

/// A [`LinkConfig`] value outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("mavlink.{key} = {value}: expected {expected}")]
pub struct LinkConfigError {
    /// The key, e.g. `component_id`.
    pub key: &'static str,
    /// The offending value as written.
    pub value: String,
    /// What would have been accepted.
    pub expected: &'static str,
}

impl LinkConfig {
    /// Checks every value; the first bad one is reported.
    pub fn validate(&self) -> Result<(), LinkConfigError> {
        let scheme = self.endpoint.split_once(':').map(|(s, _)| s);
        if !matches!(scheme, Some("udpin" | "udpout" | "udpbcast" | "serial"))
            || self.endpoint.split(':').count() < 3
        {
            return Err(LinkConfigError {
                key: "endpoint",
                value: format!("{:?}", self.endpoint),
                expected: "udpin:ADDR:PORT, udpout:HOST:PORT, udpbcast:ADDR:PORT or serial:DEVICE:BAUD",
            });
        }
        if scheme == Some("serial") && serial_device(&self.endpoint).is_none() {
            return Err(LinkConfigError {
                key: "endpoint",
                value: format!("{:?}", self.endpoint),
                expected: "serial:DEVICE:BAUD with a baud rate in 1..=4294967295",
            });
        }
        let ids = [
            ("system_id", self.system_id),
            ("component_id", self.component_id),
            ("target_system", self.target_system),
            ("target_component", self.target_component),
            ("gimbal_component", self.gimbal_component),
            ("gimbal_device_component", self.gimbal_device_component),
        ];
        for (key, id) in ids {
            if id == 0 {
                return Err(LinkConfigError {
                    key,
                    value: "0".to_string(),
                    expected: "an id in 1..=255 (0 is the broadcast address)",
                });
            }
        }
        if self.system_id == self.target_system
            && [
                self.target_component,
                self.gimbal_component,
                self.gimbal_device_component,
            ]
            .contains(&self.component_id)
        {
            return Err(LinkConfigError {
                key: "component_id",
                value: self.component_id.to_string(),
                expected: "a component id not used by the vehicle's own components",
            });
        }
        if !(self.heartbeat_timeout_s.is_finite()
            && self.heartbeat_timeout_s > 0.0
            && self.heartbeat_timeout_s <= 60.0)
        {
            return Err(LinkConfigError {
                key: "heartbeat_timeout_s",
                value: self.heartbeat_timeout_s.to_string(),
                expected: "seconds in (0, 60]",
            });
        }
        if !(1..=RX_QUEUE_CAPACITY).contains(&self.max_messages_per_poll) {
            return Err(LinkConfigError {
                key: "max_messages_per_poll",
                value: self.max_messages_per_poll.to_string(),
                expected: "a count in 1..=511 (the receive queue's capacity)",
            });
        }
        if self.signing != SigningMode::Off && self.signing_key.is_none() {
            return Err(LinkConfigError {
                key: "signing_key",
                value: "(missing)".to_string(),
                expected: "a key file when signing is \"sign\" or \"require\"",
            });
        }
        Ok(())
    }

    /// Loads the signing key named by `signing_key` (None when signing is off).
    pub fn signing_settings(&self) -> Result<Option<SigningSettings>, SigningError> {
        let key = self.signing_key.as_deref().unwrap_or(Path::new(""));
        SigningSettings::load(self.signing, key, self.signing_link_id)
    }

    /// T_hb in nanoseconds.
    pub fn heartbeat_timeout_ns(&self) -> u64 {
        (self.heartbeat_timeout_s * 1e9) as u64
    }

    /// The ids this configuration talks with.
    pub fn ids(&self) -> LinkIds {
        LinkIds {
            own_system: self.system_id,
            own_component: self.component_id,
            vehicle_system: self.target_system,
            autopilot_component: self.target_component,
            gimbal_manager_component: self.gimbal_component,
            gimbal_device_component: self.gimbal_device_component,
        }
    }
}

/// Who we are and which components of which vehicle we listen to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinkIds {
    /// Our system id.
    pub own_system: u8,
    /// Our component id.
    pub own_component: u8,
    /// The vehicle's system id.
    pub vehicle_system: u8,
    /// The autopilot's component id.
    pub autopilot_component: u8,
    /// The gimbal manager's component id.
    pub gimbal_manager_component: u8,
    /// The gimbal device's component id.
    pub gimbal_device_component: u8,
}

impl LinkIds {
    fn is_vehicle_component(&self, component: u8) -> bool {
        component == self.autopilot_component
            || component == self.gimbal_manager_component
            || component == self.gimbal_device_component
    }
}

// ---------------------------------------------------------------------------------
// Framing
// ---------------------------------------------------------------------------------

/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
const IFLAG_SIGNED: u8 = 0x01;

/// Bytes of a MAVLink 2 frame before its payload (start byte and header).
const V2_HEADER_LEN: usize = 10;

/// Bytes of a MAVLink 1 frame before its payload (start byte and header).
const V1_HEADER_LEN: usize = 6;

/// Bytes of a MAVLink 2 signature.
const SIGNATURE_LEN: usize = 13;

/// Why [`DatagramFrames`] or [`StreamFrames`] dropped a frame candidate (a MAVLink 2
/// start byte, 0xFD, and what follows it) before decoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameReject {
    /// A complete frame of a known message whose checksum does not match (the CRC
    /// covers the header and payload and the message's CRC_EXTRA).
    BadCrc,
    /// A frame that ends before the length its header claims: at the end of the
    /// datagram, or where a valid frame starts inside it (on a stream only the latter:
    /// a frame still arriving is waited for).
    Truncated,
    /// A message id whose CRC_EXTRA the common dialect does not know, so its checksum
    /// cannot be checked.
    UnknownMessageId,
    /// Incompatibility flags other than "signed" (0x01): MAVLink 2 says a frame with a
    /// flag the receiver does not understand must be dropped.
    UnsupportedFlags,
}

/// One item of [`DatagramFrames`] or [`StreamFrames`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Framed<'a> {
    /// A MAVLink 2 frame of a known message with a valid CRC: its bytes from the start
    /// byte to the end of the CRC (or of the signature).
    V2(&'a [u8]),
    /// A MAVLink 1 frame (0xFE) of a known message with a valid CRC.
    V1(&'a [u8]),
    /// A MAVLink 2 frame candidate dropped, why, and how many bytes it spanned.
    Rejected(FrameReject, usize),
    /// This many bytes outside any frame or frame candidate (garbage between frames,
    /// before the first or after the last).
    Garbage(usize),
}

/// What the bytes at a start byte are.
enum Candidate {
    /// A valid frame of this many bytes.
    Valid(MavlinkVersion, usize),
    /// A MAVLink 2 candidate dropped: why, and how many bytes its header claims (which
    /// may be more than there are).
    Invalid(FrameReject, usize),
    /// A 0xFE byte that does not start a valid MAVLink 1 frame: a garbage byte.
    NotAFrame,
    /// The bytes end before the candidate can be judged (its header or the rest of
    /// the frame its header claims is missing). At the end of a datagram that makes a
    /// MAVLink 2 candidate [`FrameReject::Truncated`] and a MAVLink 1 one a garbage
    /// byte; in a stream it waits for more bytes.
    Incomplete,
}

/// True when the common dialect knows `message_id` (and so its CRC_EXTRA): the
/// generated `extra_crc` answers 0 for an unknown id, which is also a possible real
/// CRC_EXTRA, so the id is looked up.
fn known_message(message_id: u32) -> bool {
    MavMessage::default_message_from_id(message_id).is_some()
}

/// Sorts the bytes at `b[0]`, a MAVLink 2 (0xFD) or 1 (0xFE) start byte, as far as
/// `b` goes. The flags and the message id are judged from the header alone, the CRC
/// once the whole frame is there.
fn candidate(b: &[u8]) -> Candidate {
    if b[0] == mavlink::MAV_STX {
        return v1_candidate(b);
    }
    if b.len() < V2_HEADER_LEN {
        return Candidate::Incomplete;
    }
    let flags = b[2];
    let signature = if flags & IFLAG_SIGNED != 0 {
        SIGNATURE_LEN
    } else {
        0
    };
    let crc_at = V2_HEADER_LEN + usize::from(b[1]);
    let len = crc_at + 2 + signature;
    if flags & !IFLAG_SIGNED != 0 {
        return Candidate::Invalid(FrameReject::UnsupportedFlags, len);
    }
    let id = u32::from_le_bytes([b[7], b[8], b[9], 0]);
    if !known_message(id) {
        return Candidate::Invalid(FrameReject::UnknownMessageId, len);
    }
    if b.len() < len {
        return Candidate::Incomplete;
    }
    let crc = mavlink::calculate_crc(&b[1..crc_at], MavMessage::extra_crc(id));
    if crc.to_le_bytes() != [b[crc_at], b[crc_at + 1]] {
        return Candidate::Invalid(FrameReject::BadCrc, len);
    }
    Candidate::Valid(MavlinkVersion::V2, len)
}

/// A MAVLink 1 candidate at `b[0]` (0xFE): valid, or a garbage byte. The link does not
/// speak MAVLink 1, so an invalid candidate is not counted as a broken frame (a 0xFE
/// byte is common in garbage and payloads).
fn v1_candidate(b: &[u8]) -> Candidate {
    if b.len() < V1_HEADER_LEN {
        return Candidate::Incomplete;
    }
    let crc_at = V1_HEADER_LEN + usize::from(b[1]);
    let id = u32::from(b[5]);
    if !known_message(id) {
        return Candidate::NotAFrame;
    }
    if b.len() < crc_at + 2 {
        return Candidate::Incomplete;
    }
    let crc = mavlink::calculate_crc(&b[1..crc_at], MavMessage::extra_crc(id));
    if crc.to_le_bytes() != [b[crc_at], b[crc_at + 1]] {
        return Candidate::NotAFrame;
    }
    Candidate::Valid(MavlinkVersion::V1, crc_at + 2)
}

/// The scan shared by [`DatagramFrames`] and [`StreamFrames`]: where it is in a byte
/// buffer, and the rejected candidate it has not reported yet. Offsets are into the
/// buffer passed to [`Scan::next`].
#[derive(Default)]
struct Scan {
    /// The next byte to look at.
    at: usize,
    /// The end of the last rejected candidate (bytes before it are accounted for).
    covered: usize,
    /// The last rejected candidate and where it starts, reported once the scan leaves
    /// it (or sees a valid frame start inside it).
    pending: Option<(FrameReject, usize)>,
}

impl Scan {
    /// The next item of `bytes`, or None when there is none to report yet. `end` says
    /// that nothing follows `bytes` (a datagram): a candidate cut off by the end is
    /// judged then. Otherwise (a stream) the scan stops before it, and before the end
    /// of a rejected candidate still arriving, to go on when more bytes are there.
    fn next<'a>(&mut self, bytes: &'a [u8], end: bool) -> Option<Framed<'a>> {
        loop {
            if self.at >= self.covered
                && let Some((reject, start)) = self.pending.take()
            {
                return Some(Framed::Rejected(reject, self.covered - start));
            }
            let rest = bytes.get(self.at..).unwrap_or_default();
            if rest.is_empty() {
                return None;
            }
            let mut skip = rest
                .iter()
                .position(|&b| b == mavlink::MAV_STX_V2 || b == mavlink::MAV_STX)
                .unwrap_or(rest.len());
            if self.at < self.covered {
                // Stop at the end of the rejected candidate, to report it before the
                // garbage after it.
                skip = skip.min(self.covered - self.at);
            }
            if skip > 0 {
                let from = self.at.max(self.covered);
                self.at += skip;
                let garbage = self.at.saturating_sub(from);
                if garbage > 0 {
                    return Some(Framed::Garbage(garbage));
                }
                continue;
            }
            let start = self.at;
            let judged = match candidate(rest) {
                Candidate::Incomplete if !end => return None,
                Candidate::Incomplete if rest[0] == mavlink::MAV_STX_V2 => {
                    Candidate::Invalid(FrameReject::Truncated, rest.len())
                }
                Candidate::Incomplete => Candidate::NotAFrame,
                judged => judged,
            };
            match judged {
                Candidate::Valid(version, len) => {
                    if start < self.covered {
                        // A frame inside a rejected candidate: that one was cut short
                        // here. Report it first, then come back to this frame.
                        if let Some((reject @ FrameReject::BadCrc, _)) = &mut self.pending {
                            *reject = FrameReject::Truncated;
                        }
                        self.covered = start;
                        continue;
                    }
                    self.at = start + len;
                    self.covered = self.at;
                    let frame = &rest[..len];
                    return Some(match version {
                        MavlinkVersion::V2 => Framed::V2(frame),
                        MavlinkVersion::V1 => Framed::V1(frame),
                    });
                }
                Candidate::Invalid(reject, claimed) => {
                    self.at = start + 1;
                    if start >= self.covered {
                        self.pending = Some((reject, start));
                        // A datagram's candidate ends with the datagram at the latest.
                        self.covered = start
                            + if end {
                                claimed.min(rest.len())
                            } else {
                                claimed
                            };
                    }
                }
                Candidate::NotAFrame | Candidate::Incomplete => {
                    self.at = start + 1;
                    if start >= self.covered {
                        return Some(Framed::Garbage(1));
                    }
                }
            }
        }
    }
}

/// The frames of one UDP datagram, in order, with everything else accounted for: each
/// byte of the datagram is in exactly one valid frame, one rejected candidate or one
/// garbage run (their lengths add up to the datagram's). Never panics; the work is
/// bounded by the datagram (each byte is looked at as a start byte at most once, a CRC
/// covers at most 280 bytes).
///
/// Resynchronisation follows the `mavlink` crate's decoder: after a rejected candidate
/// the search goes on from its second byte, so a frame that starts inside a broken one
/// (after a truncated frame, in the same datagram) is still found. Such a frame makes
/// the candidate around it [`FrameReject::Truncated`] (its CRC had been checked over
/// the next frame's bytes); start bytes inside a rejected candidate that do not begin a
/// valid frame are part of it and not counted again. A 0xFD byte in garbage is a
/// candidate too and counts as whatever its header makes it (most often an unknown
/// message id).
pub struct DatagramFrames<'a> {
    bytes: &'a [u8],
    scan: Scan,
}

impl<'a> DatagramFrames<'a> {
    /// Scans `datagram`.
    pub fn new(datagram: &'a [u8]) -> Self {
        Self {
            bytes: datagram,
            scan: Scan::default(),
        }
    }
}

impl<'a> Iterator for DatagramFrames<'a> {
    type Item = Framed<'a>;

    fn next(&mut self) -> Option<Framed<'a>> {
        self.scan.next(self.bytes, true)
    }
}

/// Bytes of the longest MAVLink 2 frame (a 255-byte payload, signed).
pub const MAX_FRAME_LEN: usize = V2_HEADER_LEN + 255 + 2 + SIGNATURE_LEN;

/// The frames of a byte stream (a serial port), fed in pieces as they arrive, in a
/// buffer of `N` bytes fixed when it is made (no allocation). A stream has no
/// datagram boundaries: a frame may be split across feeds and garbage may sit between
/// frames. The items and their reasons are those of [`DatagramFrames`] (the same
/// candidate checks and resynchronisation), with one difference: a candidate the
/// buffered bytes end before is not truncated but waited for, until the length its
/// header claims has arrived. So on a stream a candidate is rejected only for its
/// flags, its message id or its CRC, and [`FrameReject::Truncated`] means a frame cut
/// short by a valid frame that starts inside it (a frame cut short by garbage fails
/// its CRC). Waiting holds back what follows: a stray 0xFD whose header claims a long
/// frame delays the frames behind it until that many bytes have arrived.
///
/// Bounded: the undecided bytes kept between feeds (a rejected candidate not yet left
/// behind and the incomplete candidate after it) are fewer than 2 x [`MAX_FRAME_LEN`],
/// and `N` must be larger (checked when it is compiled), so every feed makes
/// progress however much it brings: it is copied in as room allows and scanned piece
/// by piece. Every byte fed is reported in exactly one item or is still
/// [`StreamFrames::buffered`]. Never panics.
pub struct StreamFrames<const N: usize> {
    buffer: [u8; N],
    /// Bytes of `buffer` in use.
    len: usize,
    scan: Scan,
}

impl<const N: usize> StreamFrames<N> {
    /// `N` holds two of the longest frames (see the type's doc).
    const ROOMY: () = assert!(N > 2 * MAX_FRAME_LEN, "a stream buffer needs > 560 bytes");

    /// An empty framer.
    pub fn new() -> Self {
        let () = Self::ROOMY;
        Self {
            buffer: [0; N],
            len: 0,
            scan: Scan::default(),
        }
    }

    /// Adds `bytes` to the stream and hands every item they complete to `item`, in
    /// order. A frame item borrows the buffer only for the call.
    pub fn feed(&mut self, mut bytes: &[u8], mut item: impl FnMut(Framed<'_>)) {
        while !bytes.is_empty() {
            let n = (N - self.len).min(bytes.len());
            self.buffer[self.len..self.len + n].copy_from_slice(&bytes[..n]);
            self.len += n;
            bytes = &bytes[n..];
            while let Some(framed) = self.scan.next(&self.buffer[..self.len], false) {
                item(framed);
            }
            self.compact();
        }
    }

    /// Bytes fed but not reported in an item yet: a candidate still arriving, or a
    /// rejected one whose end has not.
    pub fn buffered(&self) -> usize {
        self.len - self.keep_from()
    }

    /// The first byte the scan may still need: the start of the rejected candidate it
    /// has not reported, or the next byte it looks at.
    fn keep_from(&self) -> usize {
        match self.scan.pending {
            Some((_, start)) => start.min(self.scan.at),
            None => self.scan.at,
        }
    }

    /// Moves the bytes the scan may still need to the front of the buffer.
    fn compact(&mut self) {
        let from = self.keep_from();
        self.buffer.copy_within(from..self.len, 0);
        self.len -= from;
        self.scan.at -= from;
        self.scan.covered = self.scan.covered.saturating_sub(from);
        if let Some((_, start)) = &mut self.scan.pending {
            *start -= from;
        }
    }
}

impl<const N: usize> Default for StreamFrames<N> {
    fn default() -> Self {
        Self::new()
    }
}

// ---------------------------------------------------------------------------------
// Filtering of received messages
// ---------------------------------------------------------------------------------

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
/// configured vehicle system and one of its configured components, and a COMMAND_ACK
/// must be addressed to us (or broadcast, 0). Pure; used by the receive thread.
pub fn classify(ids: &LinkIds, header: &MavHeader, msg: &MavMessage) -> Result<(), DropReason> {
    if header.system_id != u32::from(ids.vehicle_system) {
        return Err(DropReason::ForeignSystem);
    }
    if !ids.is_vehicle_component(header.component_id) {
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

// ---------------------------------------------------------------------------------
// Vehicle state
// ---------------------------------------------------------------------------------

/// The last HEARTBEAT of one component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Heartbeat {
    /// When it was applied (caller's clock, ns).
    pub received_ns: u64,
    /// Vehicle or component type.
    pub mav_type: MavType,
    /// Autopilot class (`MAV_AUTOPILOT_INVALID` for non-autopilot components).
    pub autopilot: MavAutopilot,
    /// `base_mode` bits (`MavModeFlag`).
    pub base_mode: u8,
    /// Autopilot-specific mode (PX4: see [`px4`]).
    pub custom_mode: u32,
    /// System status (e.g. `MAV_STATE_CRITICAL` during a failsafe).
    pub system_status: MavState,
}

impl Heartbeat {
    /// Whether the `MAV_MODE_FLAG_SAFETY_ARMED` bit is set.
    pub fn armed(&self) -> bool {
        self.base_mode & MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED.bits() != 0
    }

    /// Whether the custom mode is PX4 OFFBOARD (and custom modes are enabled).
    pub fn is_px4_offboard(&self) -> bool {
        self.base_mode & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() != 0
            && px4::main_mode(self.custom_mode) == px4::MAIN_MODE_OFFBOARD
    }
}

/// AUTOPILOT_VERSION of the autopilot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotVersion {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// Protocol capabilities.
    pub capabilities: MavProtocolCapability,
    /// Firmware version (major, minor, patch, type bytes from MSB to LSB).
    pub flight_sw_version: u32,
}

/// GIMBAL_MANAGER_INFORMATION: what the gimbal can do and its limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GimbalManagerInfo {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// Capability flags.
    pub cap_flags: GimbalManagerCapFlags,
    /// Lowest pitch, rad (positive up).
    pub pitch_min_rad: f64,
    /// Highest pitch, rad.
    pub pitch_max_rad: f64,
    /// Leftmost yaw, rad (positive to the right).
    pub yaw_min_rad: f64,
    /// Rightmost yaw, rad.
    pub yaw_max_rad: f64,
    /// The gimbal device this manager drives (component id, or 1-6).
    pub gimbal_device_id: u8,
}

/// GIMBAL_MANAGER_STATUS: who controls the gimbal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GimbalManagerStatus {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// Manager flags in effect.
    pub flags: GimbalManagerFlags,
    /// (system, component) in primary control, (0, 0) for none.
    pub primary: (u8, u8),
    /// (system, component) in secondary control, (0, 0) for none.
    pub secondary: (u8, u8),
}

/// The frame the yaw of a gimbal attitude is measured in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum YawFrame {
    /// Relative to the vehicle's heading (the rig base or the drone's nose).
    Vehicle,
    /// Relative to North.
    Earth,
}

/// GIMBAL_DEVICE_ATTITUDE_STATUS, converted to angles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GimbalAttitude {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The device's time since boot, ms.
    pub time_boot_ms: u32,
    /// Pitch, rad (positive up).
    pub pitch_rad: f64,
    /// Yaw, rad (positive to the right), in [`Self::yaw_frame`].
    pub yaw_rad: f64,
    /// The frame of the yaw.
    pub yaw_frame: YawFrame,
    /// Pitch rate, rad/s (NaN if the device did not report it).
    pub pitch_rate_rad_s: f64,
    /// Yaw rate, rad/s (NaN if unknown).
    pub yaw_rate_rad_s: f64,
    /// Yaw of the vehicle relative to North, rad (NaN if unknown).
    pub delta_yaw_rad: f64,
    /// Failure flag bits (`GimbalDeviceErrorFlags`), 0 for none.
    pub failure_flags: u32,
}

/// LOCAL_POSITION_NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalPosition {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The autopilot's time since boot, ms.
    pub time_boot_ms: u32,
    /// Position, m, local NED.
    pub position_ned_m: Vector3<f64>,
    /// Velocity, m/s, local NED.
    pub velocity_ned_m_s: Vector3<f64>,
}

/// ATTITUDE of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attitude {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The autopilot's time since boot, ms.
    pub time_boot_ms: u32,
    /// Roll, pitch, yaw, rad.
    pub roll_pitch_yaw_rad: Vector3<f64>,
    /// Body rates (roll, pitch, yaw speed), rad/s.
    pub rates_rad_s: Vector3<f64>,
}

/// The last COMMAND_ACK addressed to us.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandAck {
    /// When it was applied (ns).
    pub received_ns: u64,
    /// The component that answered.
    pub from_component: u8,
    /// The acknowledged command.
    pub command: MavCmd,
    /// Its result.
    pub result: MavResult,
}

/// What [`VehicleState::apply`] did with a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Applied {
    /// The state was updated.
    Updated,
    /// The message type is not tracked (or came from a component that does not own it).
    Unhandled,
    /// The message carried an invalid value and was dropped; says which.
    Invalid(&'static str),
}

/// Everything the control loop knows about the vehicle, updated from messages. Plain
/// data (`Copy`, no heap); `None` until the first message of a kind arrives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleState {
    ids: LinkIds,
    /// Last HEARTBEAT of the autopilot component.
    pub autopilot_heartbeat: Option<Heartbeat>,
    /// Last HEARTBEAT of the gimbal device component.
    pub gimbal_heartbeat: Option<Heartbeat>,
    /// Last AUTOPILOT_VERSION.
    pub autopilot_version: Option<AutopilotVersion>,
    /// Last GIMBAL_MANAGER_INFORMATION (the gimbal's limits).
    pub gimbal_manager: Option<GimbalManagerInfo>,
    /// Last GIMBAL_MANAGER_STATUS.
    pub gimbal_manager_status: Option<GimbalManagerStatus>,
    /// Last GIMBAL_DEVICE_ATTITUDE_STATUS.
    pub gimbal_attitude: Option<GimbalAttitude>,
    /// Last LOCAL_POSITION_NED.
    pub local_position: Option<LocalPosition>,
    /// Last ATTITUDE.
    pub attitude: Option<Attitude>,
    /// Last COMMAND_ACK for us.
    pub last_ack: Option<CommandAck>,
}

impl VehicleState {
    /// An empty state for the vehicle and components named by `ids`.
    pub fn new(ids: LinkIds) -> Self {
        Self {
            ids,
            autopilot_heartbeat: None,
            gimbal_heartbeat: None,
            autopilot_version: None,
            gimbal_manager: None,
            gimbal_manager_status: None,
            gimbal_attitude: None,
            local_position: None,
            attitude: None,
            last_ack: None,
        }
    }

    /// Whether the autopilot's last HEARTBEAT is at most `timeout_ns` old at `now_ns`
    /// (false before the first one).
    pub fn vehicle_alive(&self, now_ns: u64, timeout_ns: u64) -> bool {
        self.autopilot_heartbeat
            .is_some_and(|h| now_ns.saturating_sub(h.received_ns) <= timeout_ns)
    }

    /// Whether the last GIMBAL_MANAGER_STATUS names us as the primary controller.
    pub fn in_gimbal_control(&self) -> bool {
        self.gimbal_manager_status
            .is_some_and(|s| s.primary == (self.ids.own_system, self.ids.own_component))
    }

    /// Whether the last GIMBAL_MANAGER_STATUS says nobody has primary control.
    pub fn gimbal_control_free(&self) -> bool {
        self.gimbal_manager_status
            .is_some_and(|s| s.primary == (0, 0))
    }

    /// Updates the state from one message that [`classify`] accepted. Values that are
    /// not finite (or limits with min > max) are rejected whole: the previous value
    /// stays. Never panics.
    pub fn apply(&mut self, header: &MavHeader, msg: &MavMessage, now_ns: u64) -> Applied {
        let from = header.component_id;
        let ids = self.ids;
        match msg {
            MavMessage::HEARTBEAT(h) => {
                let hb = Heartbeat {
                    received_ns: now_ns,
                    mav_type: h.mavtype,
                    autopilot: h.autopilot,
                    base_mode: h.base_mode.bits(),
                    custom_mode: h.custom_mode,
                    system_status: h.system_status,
                };
                if from == ids.autopilot_component {
                    self.autopilot_heartbeat = Some(hb);
                } else if from == ids.gimbal_device_component {
                    self.gimbal_heartbeat = Some(hb);
                } else {
                    return Applied::Unhandled;
                }
            }
            MavMessage::AUTOPILOT_VERSION(v) if from == ids.autopilot_component => {
                self.autopilot_version = Some(AutopilotVersion {
                    received_ns: now_ns,
                    capabilities: v.capabilities,
                    flight_sw_version: v.flight_sw_version,
                });
            }
            MavMessage::GIMBAL_MANAGER_INFORMATION(g) if from == ids.gimbal_manager_component => {
                let limits = [g.pitch_min, g.pitch_max, g.yaw_min, g.yaw_max];
                if limits.iter().any(|v| !v.is_finite()) {
                    return Applied::Invalid("GIMBAL_MANAGER_INFORMATION limits not finite");
                }
                if g.pitch_min > g.pitch_max || g.yaw_min > g.yaw_max {
                    return Applied::Invalid("GIMBAL_MANAGER_INFORMATION min above max");
                }
                self.gimbal_manager = Some(GimbalManagerInfo {
                    received_ns: now_ns,
                    cap_flags: g.cap_flags,
                    pitch_min_rad: f64::from(g.pitch_min),
                    pitch_max_rad: f64::from(g.pitch_max),
                    yaw_min_rad: f64::from(g.yaw_min),
                    yaw_max_rad: f64::from(g.yaw_max),
                    gimbal_device_id: g.gimbal_device_id,
                });
            }
            MavMessage::GIMBAL_MANAGER_STATUS(s) if from == ids.gimbal_manager_component => {
                self.gimbal_manager_status = Some(GimbalManagerStatus {
                    received_ns: now_ns,
                    flags: s.flags,
                    primary: (s.primary_control_sysid, s.primary_control_compid),
                    secondary: (s.secondary_control_sysid, s.secondary_control_compid),
                });
            }
            MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(a) if from == ids.gimbal_device_component => {
                let Some((pitch, yaw)) = pitch_yaw_from_quaternion(a.q) else {
                    return Applied::Invalid(
                        "GIMBAL_DEVICE_ATTITUDE_STATUS quaternion not a rotation",
                    );
                };
                let w = [
                    a.angular_velocity_x,
                    a.angular_velocity_y,
                    a.angular_velocity_z,
                ];
                if w.iter().chain([&a.delta_yaw]).any(|v| v.is_infinite()) {
                    return Applied::Invalid("GIMBAL_DEVICE_ATTITUDE_STATUS rate infinite");
                }
                let (pitch_rate, yaw_rate) = rates_from_angular_velocity(w, yaw);
                self.gimbal_attitude = Some(GimbalAttitude {
                    received_ns: now_ns,
                    time_boot_ms: a.time_boot_ms,
                    pitch_rad: pitch,
                    yaw_rad: yaw,
                    yaw_frame: yaw_frame(a.flags),
                    pitch_rate_rad_s: pitch_rate,
                    yaw_rate_rad_s: yaw_rate,
                    delta_yaw_rad: f64::from(a.delta_yaw),
                    failure_flags: a.failure_flags.bits(),
                });
            }
            MavMessage::LOCAL_POSITION_NED(p) if from == ids.autopilot_component => {
                let v = [p.x, p.y, p.z, p.vx, p.vy, p.vz];
                if v.iter().any(|x| !x.is_finite()) {
                    return Applied::Invalid("LOCAL_POSITION_NED value not finite");
                }
                self.local_position = Some(LocalPosition {
                    received_ns: now_ns,
                    time_boot_ms: p.time_boot_ms,
                    position_ned_m: Vector3::new(p.x, p.y, p.z).cast(),
                    velocity_ned_m_s: Vector3::new(p.vx, p.vy, p.vz).cast(),
                });
            }
            MavMessage::ATTITUDE(a) if from == ids.autopilot_component => {
                let v = [
                    a.roll,
                    a.pitch,
                    a.yaw,
                    a.rollspeed,
                    a.pitchspeed,
                    a.yawspeed,
                ];
                if v.iter().any(|x| !x.is_finite()) {
                    return Applied::Invalid("ATTITUDE value not finite");
                }
                self.attitude = Some(Attitude {
                    received_ns: now_ns,
                    time_boot_ms: a.time_boot_ms,
                    roll_pitch_yaw_rad: Vector3::new(a.roll, a.pitch, a.yaw).cast(),
                    rates_rad_s: Vector3::new(a.rollspeed, a.pitchspeed, a.yawspeed).cast(),
                });
            }
            MavMessage::COMMAND_ACK(a) => {
                self.last_ack = Some(CommandAck {
                    received_ns: now_ns,
                    from_component: from,
                    command: a.command,
                    result: a.result,
                });
            }
            _ => return Applied::Unhandled,
        }
        Applied::Updated
    }
}

/// The yaw frame a GIMBAL_DEVICE_ATTITUDE_STATUS declares: the explicit frame flags
/// first, then (for older devices) YAW_LOCK meaning earth frame.
fn yaw_frame(flags: GimbalDeviceFlags) -> YawFrame {
    if flags.contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME) {
        YawFrame::Vehicle
    } else if flags.contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME)
        || flags.contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_LOCK)
    {
        YawFrame::Earth
    } else {
        YawFrame::Vehicle
    }
}

// ---------------------------------------------------------------------------------
// Gimbal angle conventions (shared with firmware-sim)
// ---------------------------------------------------------------------------------

/// The gimbal quaternion `[w, x, y, z]` of a pitch (positive up) and yaw (positive to
/// the right) with zero roll: `q = q_z(yaw) * q_y(pitch)` in the FRD convention of the
/// gimbal protocol.
pub fn quaternion_from_pitch_yaw(pitch_rad: f64, yaw_rad: f64) -> [f32; 4] {
    let (sp, cp) = (pitch_rad / 2.0).sin_cos();
    let (sy, cy) = (yaw_rad / 2.0).sin_cos();
    [
        (cp * cy) as f32,
        (-sp * sy) as f32,
        (sp * cy) as f32,
        (cp * sy) as f32,
    ]
}

/// Pitch and yaw (rad) of a gimbal quaternion `[w, x, y, z]`, roll ignored. None when
/// the quaternion is not finite or its norm is not within 10% of 1 (it is normalised
/// otherwise).
pub fn pitch_yaw_from_quaternion(q: [f32; 4]) -> Option<(f64, f64)> {
    let [w, x, y, z] = q.map(f64::from);
    let norm = (w * w + x * x + y * y + z * z).sqrt();
    if !norm.is_finite() || !(0.9..=1.1).contains(&norm) {
        return None;
    }
    let (w, x, y, z) = (w / norm, x / norm, y / norm, z / norm);
    let pitch = (2.0 * (w * y - x * z)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    Some((pitch, yaw))
}

/// The angular velocity `[x, y, z]` (rad/s, in the frame of the yaw) of a gimbal
/// turning at `pitch_rate` and `yaw_rate` while at yaw `yaw_rad`, roll zero:
/// `w = yaw_rate * e_z + pitch_rate * R_z(yaw) e_y`.
pub fn angular_velocity_from_rates(pitch_rate: f64, yaw_rate: f64, yaw_rad: f64) -> [f32; 3] {
    let (s, c) = yaw_rad.sin_cos();
    [
        (-s * pitch_rate) as f32,
        (c * pitch_rate) as f32,
        yaw_rate as f32,
    ]
}

/// Inverse of [`angular_velocity_from_rates`]: (pitch rate, yaw rate) in rad/s. A NaN
/// component (unknown) makes the rates that depend on it NaN.
pub fn rates_from_angular_velocity(w: [f32; 3], yaw_rad: f64) -> (f64, f64) {
    let (s, c) = yaw_rad.sin_cos();
    let [x, y, z] = w.map(f64::from);
    (-s * x + c * y, z)
}

// ---------------------------------------------------------------------------------
// The link
// ---------------------------------------------------------------------------------

/// Opening a link failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] LinkConfigError),
    /// The endpoint could not be parsed or opened (port in use, no such device).
    #[error("opening MAVLink endpoint {endpoint}: {source}")]
    Endpoint {
        /// The endpoint string.
        endpoint: String,
        /// The OS or parser error.
        source: io::Error,
    },
    /// The receive thread could not be started.
    #[error("starting the MAVLink receive thread: {0}")]
    Spawn(io::Error),
    /// Signing is on, but its key file or the clock is unusable.
    #[error("[mavlink] signing = {mode:?}: {source}")]
    Signing {
        /// The configured mode.
        mode: &'static str,
        /// What is wrong (names the key file).
        source: SigningError,
    },
}

/// A message could not be sent. Counted in [`LinkCounters`] as well.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// A value to send is NaN or infinite; nothing was sent.
    #[error("not sent: {field} is not finite")]
    NonFinite {
        /// The argument.
        field: &'static str,
    },
    /// The send queue is full (the send thread has fallen behind); nothing was sent.
    #[error("not sent: the send queue is full")]
    QueueFull,
}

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
    /// Bytes outside any frame or frame candidate ([`Framed::Garbage`]).
    pub garbage_bytes: u64,
    /// Frames rejected by the signature checks (`[mavlink] signing`), by reason. They
    /// are checked before anything else, so a rejected frame is counted only here.
    pub signature_rejects: SignatureRejects,
    /// Transport read errors other than timeouts.
    pub io_errors: u64,
    /// Dropped because the receive queue was full.
    pub queue_overflow: u64,
    /// Messages left in the receive queue by a [`MavlinkLink::poll`] that reached its
    /// budget (`max_messages_per_poll`); they are applied by a later poll (a message
    /// deferred twice counts twice).
    pub deferred: u64,
    /// Messages applied to the state by [`MavlinkLink::poll`].
    pub applied: u64,
    /// Messages [`VehicleState::apply`] rejected as invalid.
    pub invalid: u64,
    /// Messages of a type the state does not track.
    pub unhandled: u64,
    /// Frames written by the send thread.
    pub sent: u64,
    /// Messages not sent (any [`SendError`], a full send queue, or a write the send
    /// thread could not make).
    pub send_errors: u64,
    /// Of those, frames dropped because the send queue was full.
    pub send_queue_full: u64,
    /// Of those, frames the send thread dropped because a `udpin` endpoint had no
    /// peer yet (nothing heard from the vehicle).
    pub no_peer: u64,
}

/// Counters written by the send thread.
#[derive(Default)]
struct TxCounters {
    sent: AtomicU64,
    write_errors: AtomicU64,
    no_peer: AtomicU64,
}

/// Counters written by the receive thread.
#[derive(Default)]
struct RxCounters {
    accepted: AtomicU64,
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
    queue_overflow: AtomicU64,
}

impl RxCounters {
    fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts one routed read (an accepted message as accepted: the queue is the
    /// caller's).
    fn record(&self, event: &RxEvent) {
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
    fn snapshot_into(&self, out: &mut LinkCounters) {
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
    /// Counts what [`VehicleState::apply`] did with one message.
    fn count_applied(&mut self, applied: Applied) {
        match applied {
            Applied::Updated => self.applied += 1,
            Applied::Unhandled => self.unhandled += 1,
            Applied::Invalid(_) => self.invalid += 1,
        }
    }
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
    /// A frame candidate dropped by the framing (see [`DatagramFrames`] and
    /// [`StreamFrames`]).
    Framing(FrameReject),
    /// A valid MAVLink 1 frame, dropped (the link speaks MAVLink 2 only).
    Mavlink1,
    /// Bytes outside any frame.
    Garbage(usize),
    /// A frame the signature checks rejected (see [`crate::io::mavlink::signing::Verifier`]).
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

/// Sorts one CRC-valid frame, not yet decoded: the signature checks first when
/// `verifier` is given (signing on), then decoding with the common dialect, then
/// [`route`]. A MAVLink 1 frame that passes the signature checks is dropped as
/// [`RxEvent::Mavlink1`]. Pure apart from the verifier's per-stream timestamps; the
/// receive thread of [`MavlinkLink`] (UDP and serial) and [`receive_bytes_signed`]
/// route every frame through it.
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

/// Routes one item of a datagram ([`DatagramFrames`]) or of a stream
/// ([`StreamFrames`]) through [`route_raw`], counts it into `counters` if it is dropped
/// and hands it to `accept` (which counts it) if it is accepted. Returns whether it was
/// accepted. Never panics; no allocation (the frame is copied into a raw frame on the
/// stack).
fn receive_item(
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
fn receive_datagram(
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
/// `datagram` into frames, broken candidates and garbage ([`DatagramFrames`]), routes
/// each frame through [`route_raw`] (signature checks with `verifier`, decoding,
/// [`route`]) and applies every accepted message to `state` at `now_ns`, as the link's
/// receive thread and [`MavlinkLink::poll`] do. Returns the counts the link would show
/// for this datagram; the queue is not modelled (`queue_overflow` stays 0). Nothing is
/// kept between calls but `state` (each datagram is framed on its own, so a truncated
/// frame never holds back the next datagram). Never panics.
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

/// One received message.
struct Received {
    header: MavHeader,
    msg: MavMessage,
}

/// The heap allocation of one SPSC queue (receive or send), shared by its producer
/// and consumer threads for the lifetime of a [`MavlinkLink`].
struct QueueAllocation<T, const N: usize>(NonNull<heapless::spsc::Queue<T, N>>);

impl<T, const N: usize> QueueAllocation<T, N> {
    /// Allocates an empty queue and splits it. The endpoints claim `'static`; the
    /// caller must drop both of them (join the thread owning one end) before the
    /// returned allocation.
    fn new() -> (
        Self,
        heapless::spsc::Producer<'static, T>,
        heapless::spsc::Consumer<'static, T>,
    ) {
        let queue: &'static mut heapless::spsc::Queue<T, N> =
            Box::leak(Box::new(heapless::spsc::Queue::new()));
        let ptr = NonNull::from(&mut *queue);
        let (producer, consumer) = queue.split();
        (Self(ptr), producer, consumer)
    }
}

impl<T, const N: usize> Drop for QueueAllocation<T, N> {
    fn drop(&mut self) {
        // SAFETY: the pointer came from `Box::leak` in `new` and is freed only here,
        // once. `MavlinkLink` declares its consumer and producer before these fields
        // (so they are dropped first) and joins the receive and send threads, which own
        // the other ends, in its own `Drop` before any field is dropped; `open` keeps
        // the same order on its error path. No reference into the queue outlives this
        // call.
        unsafe { drop(Box::from_raw(self.0.as_ptr())) };
    }
}

// SAFETY: the allocation is only reached through the producer and consumer endpoints,
// which heapless makes `Send` for `Send` items, and freed once in `Drop`; moving the
// owner to another thread moves no shared access with it.
unsafe impl<T: Send, const N: usize> Send for QueueAllocation<T, N> {}

/// Largest UDP datagram the receive thread reads whole (the UDP maximum payload).
const MAX_DATAGRAM: usize = 65_536;

/// Bytes of the serial receive thread's stream buffer ([`StreamFrames`]).
const SERIAL_BUFFER: usize = 2048;

/// Most bytes the serial receive thread reads from the port at once.
const SERIAL_READ: usize = 512;

/// Where frames go to and come from, as one thread holds it: the receive and the send
/// thread each own one (see [`Transport::try_clone`]).
enum Transport {
    /// A UDP socket of the link's own: each datagram is framed by [`DatagramFrames`],
    /// so every broken frame is counted.
    Udp(Arc<UdpTransport>),
    /// A serial port of the link's own, with the receive thread's read timeout: the
    /// byte stream is framed by [`StreamFrames`], so every broken frame is counted.
    Serial(serialport::TTYPort),
}

impl Transport {
    /// Opens `serial:DEVICE:BAUD` (8N1, no flow control, exclusive) or a UDP endpoint
    /// (see [`UdpTransport::open`]).
    fn open(endpoint: &str) -> io::Result<Self> {
        if !endpoint.starts_with("serial:") {
            return UdpTransport::open(endpoint).map(|udp| Self::Udp(Arc::new(udp)));
        }
        let (device, baud) = serial_device(endpoint).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                "expected serial:DEVICE:BAUD with a baud rate > 0",
            )
        })?;
        let port = serialport::new(device, baud)
            .timeout(RX_WAKE)
            .open_native()?;
        Ok(Self::Serial(port))
    }

    /// The same transport for the other thread: the same socket, or a duplicate of the
    /// serial port's descriptor (one reads, the other writes).
    fn try_clone(&self) -> io::Result<Self> {
        Ok(match self {
            Self::Udp(udp) => Self::Udp(udp.clone()),
            Self::Serial(port) => Self::Serial(port.try_clone_native()?),
        })
    }
}

/// The device and baud rate of `serial:DEVICE:BAUD` (None for anything else, a baud
/// rate of 0 or one that is not a number).
fn serial_device(endpoint: &str) -> Option<(&str, u32)> {
    let (device, baud) = endpoint.strip_prefix("serial:")?.rsplit_once(':')?;
    let baud = baud.parse().ok().filter(|&baud| baud > 0)?;
    (!device.is_empty()).then_some((device, baud))
}

/// The UDP side of a [`Transport`].
struct UdpTransport {
    socket: UdpSocket,
    /// Where frames go: the vehicle's address (`udpout`, `udpbcast`), or for `udpin`
    /// the sender of the last datagram that held a message accepted from the vehicle
    /// (None before the first). Taken by the sender for each frame and by the receive
    /// thread only when the vehicle's address changes.
    peer: Mutex<Option<SocketAddr>>,
    /// `udpin`: the peer is learned from what is received.
    learns_peer: bool,
}

impl UdpTransport {
    /// Binds the socket of `udpin:ADDR:PORT` (listen there), `udpout:HOST:PORT` or
    /// `udpbcast:ADDR:PORT` (an ephemeral port, sending there), with the receive
    /// thread's read timeout.
    fn open(endpoint: &str) -> io::Result<Self> {
        let (scheme, address) = endpoint.split_once(':').unwrap_or(("", endpoint));
        let address = address.to_socket_addrs()?.next().ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                "the address resolves to nothing",
            )
        })?;
        let any: SocketAddr = if address.is_ipv6() {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        } else {
            (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
        };
        let learns_peer = scheme == "udpin";
        let socket = UdpSocket::bind(if learns_peer { address } else { any })?;
        socket.set_read_timeout(Some(RX_WAKE))?;
        if scheme == "udpbcast" {
            socket.set_broadcast(true)?;
        }
        Ok(Self {
            socket,
            peer: Mutex::new((!learns_peer).then_some(address)),
            learns_peer,
        })
    }

    fn peer(&self) -> Option<SocketAddr> {
        *self.peer.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Sends one datagram to the peer: Ok(false) when there is none yet.
    fn send(&self, datagram: &[u8]) -> io::Result<bool> {
        let Some(peer) = self.peer() else {
            return Ok(false);
        };
        self.socket.send_to(datagram, peer).map(|_| true)
    }
}

/// One MAVLink 2 connection to one vehicle: a receive thread filling a lock-free queue,
/// and a send thread emptying another. Closing: drop it (the send thread writes what
/// is queued; both threads stop within 100 ms).
pub struct MavlinkLink {
    config: LinkConfig,
    ids: LinkIds,
    stop: Arc<AtomicBool>,
    rx_thread: Option<JoinHandle<()>>,
    tx_thread: Option<JoinHandle<()>>,
    rx: Arc<RxCounters>,
    tx: Arc<TxCounters>,
    /// The loop-side counts (applied, invalid, unhandled, sent, send errors).
    counts: LinkCounters,
    /// Signs every frame we send (signing on).
    signer: Option<Signer>,
    /// The sequence number of our next frame (we number every frame we write, from 0),
    /// so a setpoint can be matched at the far end.
    next_sequence: u8,
    last_sequence: Option<u8>,
    // Drop order matters: the queue ends before the allocations they point into.
    consumer: heapless::spsc::Consumer<'static, Received>,
    producer: heapless::spsc::Producer<'static, MAVLinkV2MessageRaw>,
    _rx_queue: QueueAllocation<Received, RX_QUEUE_SLOTS>,
    _tx_queue: QueueAllocation<MAVLinkV2MessageRaw, TX_QUEUE_SLOTS>,
}

impl MavlinkLink {
    /// Validates the config, opens the endpoint (MAVLink 2 only, both ways) and starts
    /// the receive thread.
    pub fn open(config: &LinkConfig) -> Result<Self, LinkError> {
        config.validate()?;
        let signing = config
            .signing_settings()
            .map_err(|source| LinkError::Signing {
                mode: config.signing.as_str(),
                source,
            })?;
        let (signer, verifier) = match signing.as_ref().map(SigningSettings::split) {
            Some((signer, verifier)) => (Some(signer), Some(verifier)),
            None => (None, None),
        };
        let endpoint_error = |source| LinkError::Endpoint {
            endpoint: config.endpoint.clone(),
            source,
        };
        let transport = Transport::open(&config.endpoint).map_err(endpoint_error)?;
        let tx_transport = transport.try_clone().map_err(endpoint_error)?;

        let (rx_queue, producer, consumer) = QueueAllocation::new();
        let (tx_queue, tx_producer, tx_consumer) = QueueAllocation::new();
        let stop = Arc::new(AtomicBool::new(false));
        let rx = Arc::new(RxCounters::default());
        let tx = Arc::new(TxCounters::default());
        let ids = config.ids();
        let tx_thread = {
            let (stop, tx) = (stop.clone(), tx.clone());
            std::thread::Builder::new()
                .name("mavlink-tx".to_string())
                .spawn(move || send_loop(tx_transport, tx_consumer, &stop, &tx))
                .map_err(LinkError::Spawn)?
        };
        let rx_thread = {
            let (stop, rx) = (stop.clone(), rx.clone());
            std::thread::Builder::new()
                .name("mavlink-rx".to_string())
                .spawn(move || {
                    receive_loop(transport, ids, verifier.as_ref(), producer, &stop, &rx)
                })
                .map_err(LinkError::Spawn)
        };
        let rx_thread = match rx_thread {
            Ok(t) => t,
            Err(e) => {
                // Stop the send thread before its queue is freed.
                stop.store(true, Ordering::Release);
                tx_thread.thread().unpark();
                let _ = tx_thread.join();
                return Err(e);
            }
        };
        Ok(Self {
            config: config.clone(),
            ids,
            stop,
            rx_thread: Some(rx_thread),
            tx_thread: Some(tx_thread),
            rx,
            tx,
            counts: LinkCounters::default(),
            signer,
            next_sequence: 0,
            last_sequence: None,
            consumer,
            producer: tx_producer,
            _rx_queue: rx_queue,
            _tx_queue: tx_queue,
        })
    }

    /// The configuration the link was opened with.
    pub fn config(&self) -> &LinkConfig {
        &self.config
    }

    /// Our ids and the vehicle's.
    pub fn ids(&self) -> LinkIds {
        self.ids
    }

    /// Applies the queued messages to `state`, oldest first, at most
    /// `max_messages_per_poll` of them, without blocking or allocating; messages still
    /// queued at the budget are left for the next poll and counted as
    /// [`LinkCounters::deferred`]. Returns how many messages were applied.
    pub fn poll(&mut self, now_ns: u64, state: &mut VehicleState) -> usize {
        let budget = self.config.max_messages_per_poll;
        let mut drained = 0;
        while drained < budget {
            let Some(received) = self.consumer.dequeue() else {
                return drained;
            };
            drained += 1;
            self.counts
                .count_applied(state.apply(&received.header, &received.msg, now_ns));
        }
        self.counts.deferred += self.consumer.len() as u64;
        drained
    }

    /// A snapshot of every counter.
    pub fn counters(&self) -> LinkCounters {
        let mut counters = self.counts;
        self.rx.snapshot_into(&mut counters);
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        counters.sent = load(&self.tx.sent);
        counters.no_peer = load(&self.tx.no_peer);
        counters.send_errors += counters.no_peer + load(&self.tx.write_errors);
        counters
    }

    /// Puts the send thread under SCHED_FIFO at `priority` (give it the control loop's:
    /// it writes the loop's setpoints). Returns whether it runs real-time.
    pub fn set_send_priority(&self, priority: u8) -> bool {
        use std::os::unix::thread::JoinHandleExt;
        self.tx_thread.as_ref().is_some_and(|t| {
            crate::platform::clock::set_thread_realtime_priority(t.as_pthread_t(), priority)
        })
    }

    /// The MAVLink sequence number of the last frame handed to the send thread (None
    /// before the first), to match a setpoint with its receipt at the vehicle.
    pub fn last_sequence(&self) -> Option<u8> {
        self.last_sequence
    }

    /// Our HEARTBEAT (`MAV_TYPE_ONBOARD_CONTROLLER`, `MAV_AUTOPILOT_INVALID`, active).
    /// Send it at 1 Hz.
    pub fn send_heartbeat(&mut self) -> Result<(), SendError> {
        self.send(&heartbeat_message())
    }

    /// Asks `component` of the vehicle for one `message_id` (MAV_CMD_REQUEST_MESSAGE).
    /// The answer arrives as that message, after a COMMAND_ACK.
    pub fn request_message(&mut self, component: u8, message_id: u32) -> Result<(), SendError> {
        let msg = request_message_command(&self.ids, component, message_id);
        self.send(&msg)
    }

    /// Takes primary control of the gimbal (MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE to the
    /// gimbal manager, primary = our system and component, secondary unchanged, all
    /// devices). The GIMBAL_MANAGER_STATUS that follows shows whether it worked.
    pub fn take_gimbal_control(&mut self) -> Result<(), SendError> {
        let (sys, comp) = (
            f32::from(self.ids.own_system),
            f32::from(self.ids.own_component),
        );
        let msg = gimbal_configure_command(&self.ids, sys, comp);
        self.send(&msg)
    }

    /// Releases primary control of the gimbal if we have it (DO_GIMBAL_MANAGER_CONFIGURE
    /// with -3, "remove control if currently in control"; secondary unchanged).
    pub fn release_gimbal_control(&mut self) -> Result<(), SendError> {
        let msg = gimbal_configure_command(&self.ids, -3.0, -3.0);
        self.send(&msg)
    }

    /// Streams one gimbal angle setpoint (GIMBAL_MANAGER_SET_PITCHYAW to the manager,
    /// all devices): angles set, rates NaN (not controlled). Flags: roll and pitch
    /// locked to the horizon, yaw in the vehicle frame (relative to the rig base or the
    /// drone's heading). Limits are the caller's to enforce; non-finite angles are
    /// refused here.
    pub fn send_gimbal_pitch_yaw(&mut self, pitch_rad: f64, yaw_rad: f64) -> Result<(), SendError> {
        let msg = gimbal_pitch_yaw_message(&self.ids, pitch_rad, yaw_rad);
        match msg {
            Ok(msg) => self.send(&msg),
            Err(e) => self.count_error(e),
        }
    }

    /// Streams one offboard setpoint (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED)
    /// with position (m), velocity feed-forward (m/s) and yaw (rad) controlled and
    /// acceleration, force and yaw rate ignored ([`POSITION_VELOCITY_YAW_TYPE_MASK`]),
    /// their fields NaN ("not controlled"). `now_ns` fills `time_boot_ms`. Non-finite values are refused. PX4 needs this
    /// stream at more than 2 Hz (DESIGN: 10 Hz or more) to enter and stay in offboard.
    pub fn send_position_target(
        &mut self,
        now_ns: u64,
        position_ned_m: &Vector3<f64>,
        velocity_ned_m_s: &Vector3<f64>,
        yaw_rad: f64,
    ) -> Result<(), SendError> {
        let msg =
            position_target_message(&self.ids, now_ns, position_ned_m, velocity_ned_m_s, yaw_rad);
        match msg {
            Ok(msg) => self.send(&msg),
            Err(e) => self.count_error(e),
        }
    }

    /// Asks the autopilot to switch to PX4 OFFBOARD (MAV_CMD_DO_SET_MODE, custom main
    /// mode 6). Call only when the controller's config allows mode switches, and only
    /// after the setpoint stream has run for more than 1 s (PX4 refuses otherwise).
    pub fn set_offboard_mode(&mut self) -> Result<(), SendError> {
        let msg = command_long(
            &self.ids,
            self.ids.autopilot_component,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
                f32::from(px4::MAIN_MODE_OFFBOARD),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
        self.send(&msg)
    }

    /// Asks the autopilot to arm (MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1, no force).
    /// Call only when the controller's config allows arming.
    pub fn arm(&mut self) -> Result<(), SendError> {
        let msg = command_long(
            &self.ids,
            self.ids.autopilot_component,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        self.send(&msg)
    }

    /// Encodes on the stack (signed when signing is on), numbers the frame and hands
    /// it to the send thread, which writes it as one datagram or serial frame. Never
    /// blocks or allocates; a full send queue drops the frame
    /// ([`SendError::QueueFull`]).
    fn send(&mut self, msg: &MavMessage) -> Result<(), SendError> {
        let header = MavHeader {
            system_id: u32::from(self.ids.own_system),
            component_id: self.ids.own_component,
            sequence: self.next_sequence,
        };
        let mut frame = MAVLinkV2MessageRaw::new();
        match &self.signer {
            Some(signer) => signer.sign(&mut frame, header, msg),
            None => frame.serialize_message(header, msg),
        }
        if self.producer.enqueue(frame).is_err() {
            self.counts.send_queue_full += 1;
            return self.count_error(SendError::QueueFull);
        }
        self.last_sequence = Some(self.next_sequence);
        self.next_sequence = self.next_sequence.wrapping_add(1);
        Ok(())
    }

    fn count_error(&mut self, error: SendError) -> Result<(), SendError> {
        self.counts.send_errors += 1;
        Err(error)
    }
}

impl Drop for MavlinkLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(thread) = self.tx_thread.take() {
            // It writes what is queued (a release of gimbal control, say), then stops.
            let _ = thread.join();
        }
        if let Some(thread) = self.rx_thread.take() {
            // A panic in the receive thread has already been reported by the panic
            // hook; all that matters here is that the thread (and its producer) is gone.
            let _ = thread.join();
        }
    }
}

/// The receive thread: read, route, queue, count; return when `stop` is set (a read
/// waits at most [`RX_WAKE`]). UDP reads whole datagrams from the link's own socket and
/// frames each on its own ([`receive_datagram`]); a `udpin` link learns its peer from a
/// datagram only when it held a message accepted from the vehicle. Serial reads what
/// the port has (up to [`SERIAL_READ`] bytes) from the link's own port and feeds it to
/// one [`StreamFrames`] for the life of the link, so a frame split across reads is
/// put together. Both route every item with [`receive_item`]: every broken frame is
/// counted by reason, and the signature checks count what they reject. The buffers are
/// allocated once, before the first read.
fn receive_loop(
    transport: Transport,
    ids: LinkIds,
    verifier: Option<&Verifier>,
    mut producer: heapless::spsc::Producer<'static, Received>,
    stop: &AtomicBool,
    counters: &RxCounters,
) {
    let mut enqueue = |header, msg| match producer.enqueue(Received { header, msg }) {
        Ok(()) => RxCounters::bump(&counters.accepted),
        Err(_) => RxCounters::bump(&counters.queue_overflow),
    };
    let idle = |e: &io::Error| {
        matches!(
            e.kind(),
            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
        )
    };
    let io_error = || {
        counters.record(&RxEvent::IoError);
        std::thread::sleep(RX_ERROR_BACKOFF);
    };
    match transport {
        Transport::Udp(udp) => {
            let mut datagram = vec![0u8; MAX_DATAGRAM];
            let mut learned = None;
            while !stop.load(Ordering::Relaxed) {
                match udp.socket.recv_from(&mut datagram) {
                    Ok((n, from)) => {
                        let accepted = receive_datagram(
                            &ids,
                            verifier,
                            &datagram[..n],
                            counters,
                            &mut enqueue,
                        );
                        if accepted && udp.learns_peer && learned != Some(from) {
                            learned = Some(from);
                            *udp.peer.lock().unwrap_or_else(PoisonError::into_inner) = learned;
                        }
                    }
                    Err(e) if idle(&e) => {}
                    Err(_) => io_error(),
                }
            }
        }
        Transport::Serial(mut port) => {
            let mut stream = StreamFrames::<SERIAL_BUFFER>::new();
            let mut chunk = [0u8; SERIAL_READ];
            while !stop.load(Ordering::Relaxed) {
                match port.read(&mut chunk) {
                    // The far end hung up (a closed pseudo-terminal, say).
                    Ok(0) => io_error(),
                    Ok(n) => stream.feed(&chunk[..n], |item| {
                        receive_item(&ids, verifier, item, counters, &mut enqueue);
                    }),
                    Err(e) if idle(&e) => {}
                    Err(_) => io_error(),
                }
            }
        }
    }
}

/// The send thread: writes every queued frame (one datagram, or the frame's bytes to
/// the serial port), then sleeps for [`TX_POLL`]; returns once `stop` is set and the
/// queue is empty.
fn send_loop(
    mut transport: Transport,
    mut consumer: heapless::spsc::Consumer<'static, MAVLinkV2MessageRaw>,
    stop: &AtomicBool,
    counters: &TxCounters,
) {
    loop {
        let stopping = stop.load(Ordering::Acquire);
        while let Some(frame) = consumer.dequeue() {
            let written = match &mut transport {
                Transport::Udp(udp) => udp.send(frame.raw_bytes()),
                Transport::Serial(port) => port.write_all(frame.raw_bytes()).map(|()| true),
            };
            let counter = match written {
                // A `udpin` endpoint with no peer yet wrote nothing.
                Ok(false) => &counters.no_peer,
                Ok(true) => &counters.sent,
                Err(_) => &counters.write_errors,
            };
            counter.fetch_add(1, Ordering::Relaxed);
        }
        if stopping {
            return;
        }
        std::thread::sleep(TX_POLL);
    }
}

// ---------------------------------------------------------------------------------
// Message builders (pure)
// ---------------------------------------------------------------------------------

/// The SET_POSITION_TARGET_LOCAL_NED type mask of [`MavlinkLink::send_position_target`]:
/// position, velocity and yaw used; acceleration (64 + 128 + 256) and yaw rate (2048)
/// ignored; the force bit (512) clear. Equals 2496.
pub const POSITION_VELOCITY_YAW_TYPE_MASK: PositionTargetTypemask =
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);

/// The gimbal manager flags of [`MavlinkLink::send_gimbal_pitch_yaw`].
const PITCH_YAW_FLAGS: GimbalManagerFlags = GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
    .union(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK)
    .union(GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME);

fn heartbeat_message() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: HEARTBEAT_MAVLINK_VERSION,
    })
}

fn command_long(ids: &LinkIds, component: u8, command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: ids.vehicle_system,
        target_component: component,
        confirmation: 0,
    })
}

fn request_message_command(ids: &LinkIds, component: u8, message_id: u32) -> MavMessage {
    // Message ids are below 2^24, so f32 holds them exactly.
    let id = message_id as f32;
    command_long(
        ids,
        component,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// DO_GIMBAL_MANAGER_CONFIGURE for the primary control pair (sysid, compid); the
/// secondary pair is left unchanged (-1) and all devices are addressed (param7 = 0).
fn gimbal_configure_command(ids: &LinkIds, sysid: f32, compid: f32) -> MavMessage {
    command_long(
        ids,
        ids.gimbal_manager_component,
        MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        [sysid, compid, -1.0, -1.0, 0.0, 0.0, 0.0],
    )
}

fn gimbal_pitch_yaw_message(
    ids: &LinkIds,
    pitch_rad: f64,
    yaw_rad: f64,
) -> Result<MavMessage, SendError> {
    finite("pitch_rad", pitch_rad)?;
    finite("yaw_rad", yaw_rad)?;
    Ok(MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(
        GIMBAL_MANAGER_SET_PITCHYAW_DATA {
            flags: PITCH_YAW_FLAGS,
            pitch: pitch_rad as f32,
            yaw: yaw_rad as f32,
            pitch_rate: f32::NAN,
            yaw_rate: f32::NAN,
            target_system: ids.vehicle_system,
            target_component: ids.gimbal_manager_component,
            gimbal_device_id: 0,
        },
    ))
}

fn position_target_message(
    ids: &LinkIds,
    now_ns: u64,
    position_ned_m: &Vector3<f64>,
    velocity_ned_m_s: &Vector3<f64>,
    yaw_rad: f64,
) -> Result<MavMessage, SendError> {
    for (field, v) in [
        ("position_ned_m.x", position_ned_m.x),
        ("position_ned_m.y", position_ned_m.y),
        ("position_ned_m.z", position_ned_m.z),
        ("velocity_ned_m_s.x", velocity_ned_m_s.x),
        ("velocity_ned_m_s.y", velocity_ned_m_s.y),
        ("velocity_ned_m_s.z", velocity_ned_m_s.z),
        ("yaw_rad", yaw_rad),
    ] {
        finite(field, v)?;
    }
    Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            // time_boot_ms wraps after 49.7 days, as on every autopilot.
            time_boot_ms: (now_ns / 1_000_000) as u32,
            x: position_ned_m.x as f32,
            y: position_ned_m.y as f32,
            z: position_ned_m.z as f32,
            vx: velocity_ned_m_s.x as f32,
            vy: velocity_ned_m_s.y as f32,
            vz: velocity_ned_m_s.z as f32,
            // Ignored by the type mask; NaN says "not controlled" as well.
            afx: f32::NAN,
            afy: f32::NAN,
            afz: f32::NAN,
            yaw: yaw_rad as f32,
            yaw_rate: f32::NAN,
            type_mask: POSITION_VELOCITY_YAW_TYPE_MASK,
            target_system: ids.vehicle_system,
            target_component: ids.autopilot_component,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        },
    ))
}

fn finite(field: &'static str, v: f64) -> Result<(), SendError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(SendError::NonFinite { field })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{
        ATTITUDE_DATA, COMMAND_ACK_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
        GIMBAL_MANAGER_INFORMATION_DATA, GIMBAL_MANAGER_STATUS_DATA, GimbalDeviceErrorFlags,
        LOCAL_POSITION_NED_DATA, MavMessage as M,
    };

    fn ids() -> LinkIds {
        LinkConfig::default().ids()
    }

    fn from(component: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: component,
            sequence: 7,
        }
    }

    fn attitude_status(q: [f32; 4], w: [f32; 3], flags: GimbalDeviceFlags) -> MavMessage {
        M::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
            time_boot_ms: 1234,
            q,
            angular_velocity_x: w[0],
            angular_velocity_y: w[1],
            angular_velocity_z: w[2],
            failure_flags: GimbalDeviceErrorFlags::empty(),
            flags,
            target_system: 0,
            target_component: 0,
            delta_yaw: f32::NAN,
            delta_yaw_velocity: f32::NAN,
            gimbal_device_id: 0,
        })
    }

    /// One MAVLink 2 frame of `msg` from `system`/`component`, as the vehicle sends it.
    fn frame(system_id: u32, component_id: u8, msg: &MavMessage) -> Vec<u8> {
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id,
            component_id,
            sequence: 3,
        };
        raw.serialize_message(header, msg);
        raw.raw_bytes().to_vec()
    }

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

    /// The items of one datagram, and a check that their lengths add up to it.
    fn framed(datagram: &[u8]) -> Vec<Framed<'_>> {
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

    #[test]
    fn a_datagram_is_split_into_frames_rejects_by_reason_and_garbage() {
        let good = frame(1, 1, &heartbeat_message());
        let mut bad_crc = good.clone();
        bad_crc[12] ^= 0x01;
        let mut unknown = good.clone();
        unknown[7..10].copy_from_slice(&[0xde, 0xbc, 0x0a]);
        let mut flags = good.clone();
        flags[2] = 0x04;
        let mut v1 = mavlink::MAVLinkV1MessageRaw::new();
        v1.serialize_message(from(1), &heartbeat_message());
        let v1 = v1.raw_bytes().to_vec();

        let mut d = b"junk".to_vec();
        for part in [&good, &bad_crc, &good[..11], &good, &unknown, &flags, &v1] {
            d.extend_from_slice(part);
        }
        d.extend_from_slice(b"tail");
        d.extend_from_slice(&good[..15]);
        let n = good.len();
        assert_eq!(
            framed(&d),
            vec![
                Framed::Garbage(4),
                Framed::V2(&good),
                Framed::Rejected(FrameReject::BadCrc, n),
                // Its CRC reaches into the next frame, which is found: cut short.
                Framed::Rejected(FrameReject::Truncated, 11),
                Framed::V2(&good),
                Framed::Rejected(FrameReject::UnknownMessageId, n),
                Framed::Rejected(FrameReject::UnsupportedFlags, n),
                Framed::V1(&v1),
                Framed::Garbage(4),
                // At the end of the datagram: cut short.
                Framed::Rejected(FrameReject::Truncated, 15),
            ]
        );
        let ids = ids();
        let mut state = VehicleState::new(ids);
        let c = receive_bytes(&ids, &d, 5, &mut state);
        assert_eq!((c.accepted, c.applied), (2, 2), "{c:?}");
        assert_eq!(
            (
                c.bad_crc,
                c.truncated,
                c.unknown_message_id,
                c.unsupported_flags,
                c.mavlink1,
                c.garbage_bytes,
                c.parse_errors
            ),
            (1, 2, 1, 1, 1, 8, 0),
            "{c:?}"
        );
        // A lone start byte, a bare header and nothing at all.
        assert_eq!(
            framed(&[0xfd]),
            vec![Framed::Rejected(FrameReject::Truncated, 1)]
        );
        assert_eq!(framed(&[0xfe, 0xfe]), vec![Framed::Garbage(1); 2]);
        assert_eq!(framed(&good[..10]).len(), 1);
        assert!(framed(&[]).is_empty());
    }

    /// Up to `pieces - 1` random pieces around `good`: whole copies (counted), cut-short
    /// copies, copies with one bit flipped and random bytes.
    fn random_traffic(
        rng: &mut rand_chacha::ChaCha8Rng,
        good: &[u8],
        pieces: usize,
    ) -> (Vec<u8>, usize) {
        use rand::prelude::*;
        let mut d = Vec::new();
        let mut planted = 0;
        for _ in 0..rng.random_range(0..pieces) {
            match rng.random_range(0..4) {
                0 => {
                    d.extend_from_slice(good);
                    planted += 1;
                }
                1 => {
                    let k = rng.random_range(1..good.len());
                    d.extend_from_slice(&good[..k]);
                }
                2 => {
                    let mut f = good.to_vec();
                    let i = rng.random_range(0..f.len());
                    f[i] ^= 1 << rng.random_range(0..8);
                    d.extend_from_slice(&f);
                }
                _ => {
                    let k = rng.random_range(0..300);
                    d.extend((0..k).map(|_| rng.random::<u8>()));
                }
            }
        }
        (d, planted)
    }

    #[test]
    fn random_datagrams_never_lose_a_frame_and_account_for_every_byte() {
        // Good frames between random bytes, truncated frames and flipped bits: the
        // scan never panics, its items always add up to the datagram, and every good
        // frame is found (a random prefix can claim it only with a valid CRC).
        use rand::prelude::*;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let good = frame(1, 154, &heartbeat_message());
        for _ in 0..3000 {
            let (d, planted) = random_traffic(&mut rng, &good, 6);
            let found = framed(&d)
                .iter()
                .filter(|item| **item == Framed::V2(&good))
                .count();
            assert!(found >= planted, "{found} of {planted} in {d:02x?}");
        }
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

    /// An owned [`Framed`] item of a stream.
    #[derive(Clone, Debug, PartialEq, Eq)]
    enum Item {
        V2(Vec<u8>),
        V1(Vec<u8>),
        Rejected(FrameReject, usize),
        Garbage(usize),
    }

    /// Adds `framed` to `items`, merging a garbage run with the one before it (a stream
    /// reports a run in as many pieces as it arrived in).
    fn push_item(items: &mut Vec<Item>, framed: Framed<'_>) {
        let item = match framed {
            Framed::V2(f) => Item::V2(f.to_vec()),
            Framed::V1(f) => Item::V1(f.to_vec()),
            Framed::Rejected(reject, n) => Item::Rejected(reject, n),
            Framed::Garbage(n) => Item::Garbage(n),
        };
        if let (Some(Item::Garbage(before)), Item::Garbage(n)) = (items.last_mut(), &item) {
            *before += n;
            return;
        }
        items.push(item);
    }

    /// The items of `parts` fed one after the other into a new stream framer, and a
    /// check that they and the bytes still buffered add up to what was fed.
    fn streamed(parts: &[&[u8]]) -> (Vec<Item>, usize) {
        let mut stream = StreamFrames::<1024>::new();
        let mut items = Vec::new();
        for part in parts {
            stream.feed(part, |framed| push_item(&mut items, framed));
            assert!(
                stream.buffered() < 2 * MAX_FRAME_LEN,
                "{}",
                stream.buffered()
            );
        }
        let reported: usize = items
            .iter()
            .map(|item| match item {
                Item::V2(f) | Item::V1(f) => f.len(),
                Item::Rejected(_, n) | Item::Garbage(n) => *n,
            })
            .sum();
        let fed: usize = parts.iter().map(|p| p.len()).sum();
        assert_eq!(reported + stream.buffered(), fed, "{items:?}");
        (items, stream.buffered())
    }

    /// The counts of the serial receive path ([`StreamFrames`] and [`receive_item`]) on
    /// `parts` fed in turn.
    fn stream_counts(parts: &[&[u8]]) -> LinkCounters {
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

    #[test]
    fn a_frame_split_at_every_byte_across_two_feeds_decodes_once() {
        let good = frame(1, 1, &heartbeat_message());
        let (signer, _) = signing(SigningMode::Sign, 5).split();
        let signed = vehicle_frame(Some(&signer), 1);
        for f in [&good, &signed] {
            for k in 0..=f.len() {
                let mut stream = StreamFrames::<1024>::new();
                let mut items = Vec::new();
                stream.feed(&f[..k], |framed| push_item(&mut items, framed));
                if k < f.len() {
                    assert!(items.is_empty(), "{k}: {items:?}");
                    assert_eq!(stream.buffered(), k);
                }
                stream.feed(&f[k..], |framed| push_item(&mut items, framed));
                assert_eq!(items, vec![Item::V2(f.to_vec())], "split at {k}");
                assert_eq!(stream.buffered(), 0);
            }
            // And byte by byte, between other frames.
            let bytes: Vec<&[u8]> = f.chunks(1).collect();
            let mut parts = vec![&good[..]];
            parts.extend(bytes);
            parts.push(&good);
            let (items, buffered) = streamed(&parts);
            assert_eq!(
                items,
                vec![
                    Item::V2(good.clone()),
                    Item::V2(f.to_vec()),
                    Item::V2(good.clone())
                ]
            );
            assert_eq!(buffered, 0);
        }
    }

    #[test]
    fn garbage_between_frames_is_counted_as_garbage_bytes() {
        let good = frame(1, 1, &heartbeat_message());
        let parts: [&[u8]; 7] = [b"abc", &good, b"xy", b"z12", &good[..4], &good[4..], b"!"];
        let (items, _) = streamed(&parts);
        assert_eq!(
            items,
            vec![
                Item::Garbage(3),
                Item::V2(good.clone()),
                Item::Garbage(5),
                Item::V2(good.clone()),
                Item::Garbage(1),
            ]
        );
        let c = stream_counts(&parts);
        assert_eq!((c.accepted, c.garbage_bytes), (2, 9), "{c:?}");
        assert_eq!(c.bad_crc + c.truncated + c.unknown_message_id, 0);
    }

    #[test]
    fn a_bad_crc_frame_followed_by_a_good_one_counts_one_bad_crc_and_decodes_the_good_one() {
        let good = frame(1, 1, &heartbeat_message());
        let mut bad_crc = good.clone();
        bad_crc[12] ^= 0x01;
        let mut both = bad_crc.clone();
        both.extend(&good);
        for k in 0..=both.len() {
            let (items, _) = streamed(&[&both[..k], &both[k..]]);
            assert_eq!(
                items,
                vec![
                    Item::Rejected(FrameReject::BadCrc, good.len()),
                    Item::V2(good.clone())
                ],
                "split at {k}"
            );
        }
        let c = stream_counts(&[&both]);
        assert_eq!((c.bad_crc, c.accepted, c.garbage_bytes), (1, 1, 0), "{c:?}");
    }

    #[test]
    fn a_start_byte_inside_garbage_does_not_hide_the_next_frame() {
        let good = frame(1, 1, &heartbeat_message());
        // A stray 0xFD whose "flags" are the frame's start byte: rejected at once, and
        // the frame inside what it claims is found.
        let mut d = b"xx\xfd\x09".to_vec();
        d.extend(&good);
        d.extend(b"yy");
        let (items, buffered) = streamed(&[&d]);
        assert_eq!(
            items,
            vec![
                Item::Garbage(2),
                Item::Rejected(FrameReject::UnsupportedFlags, 2),
                Item::V2(good.clone()),
                Item::Garbage(2),
            ]
        );
        assert_eq!(buffered, 0);
        // A stray header of a known message claiming 255 bytes: the frame behind it
        // waits until they have arrived, then the candidate fails its CRC, is cut short
        // where the frame starts (truncated) and the frame is decoded.
        let stray = [0xfd, 0xff, 0x00, 0x00, 0x00, 0x01, 0x01, 0x00, 0x00, 0x00];
        let mut stream = StreamFrames::<1024>::new();
        let mut items = Vec::new();
        stream.feed(&stray, |framed| push_item(&mut items, framed));
        stream.feed(&good, |framed| push_item(&mut items, framed));
        assert!(items.is_empty(), "{items:?}");
        assert_eq!(stream.buffered(), stray.len() + good.len());
        stream.feed(&[0x55; 300], |framed| push_item(&mut items, framed));
        assert_eq!(
            items,
            vec![
                Item::Rejected(FrameReject::Truncated, stray.len()),
                Item::V2(good.clone()),
                Item::Garbage(300),
            ]
        );
        // A lone 0xFE is a garbage byte once its header shows it is no frame.
        let (items, _) = streamed(&[b"\xfe\x01\x02\x03\x04\xff", &good]);
        assert_eq!(items, vec![Item::Garbage(6), Item::V2(good)]);
    }

    #[test]
    fn a_feed_larger_than_the_buffer_is_framed_in_pieces_within_the_buffer() {
        // 50 buffers' worth in one feed: frames, broken frames and start-byte-laden
        // garbage. The framer takes it in pieces, never keeps more than two frames'
        // worth undecided, and accounts for every byte (see `streamed`).
        let good = frame(1, 154, &heartbeat_message());
        let mut bad_crc = good.clone();
        bad_crc[12] ^= 0x01;
        let mut d = Vec::new();
        let mut planted = 0;
        while d.len() < 50 * 1024 {
            d.extend_from_slice(&good);
            d.extend_from_slice(&bad_crc);
            d.extend_from_slice(&[0xfd, 0xff, 0x01, 0, 0, 1, 1, 0, 0, 0]);
            d.extend_from_slice(&[0xfe; 40]);
            d.extend_from_slice(&good[..15]);
            planted += 1;
        }
        d.extend_from_slice(&[0; 2 * MAX_FRAME_LEN]);
        let (items, buffered) = streamed(&[&d]);
        assert_eq!(
            buffered, 0,
            "every candidate is judged once enough bytes follow"
        );
        // Fed in small pieces (`streamed` checks the bound after each), the same.
        let pieces: Vec<&[u8]> = d.chunks(7).collect();
        assert_eq!(streamed(&pieces).0, items);
        let found = items
            .iter()
            .filter(|i| **i == Item::V2(good.clone()))
            .count();
        assert_eq!(found, planted);
        let rejected = items
            .iter()
            .filter(|i| matches!(i, Item::Rejected(..)))
            .count();
        assert!(rejected >= planted, "{rejected}");
    }

    #[test]
    fn random_streams_frame_the_same_however_they_are_split() {
        // A stream fed whole and in random pieces gives the same items; every good
        // frame is found once enough bytes follow it (a zero tail).
        use rand::prelude::*;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let good = frame(1, 154, &heartbeat_message());
        for _ in 0..2000 {
            let (mut d, planted) = random_traffic(&mut rng, &good, 8);
            d.extend_from_slice(&[0; 2 * MAX_FRAME_LEN]);
            let (whole, buffered) = streamed(&[&d]);
            assert_eq!(buffered, 0);
            let mut parts = Vec::new();
            let mut rest = &d[..];
            while !rest.is_empty() {
                let k = rng.random_range(1..=rest.len().min(64));
                parts.push(&rest[..k]);
                rest = &rest[k..];
            }
            assert_eq!(streamed(&parts).0, whole, "{d:02x?}");
            let found = whole
                .iter()
                .filter(|i| **i == Item::V2(good.clone()))
                .count();
            assert!(found >= planted, "{found} of {planted} in {d:02x?}");
        }
    }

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
    fn default_config_is_a_companion_of_vehicle_1_and_valid() {
        let c = LinkConfig::default();
        assert_eq!((c.system_id, c.component_id), (1, 191));
        assert_eq!(
            (c.target_system, c.target_component, c.gimbal_component),
            (1, 1, 154)
        );
        assert_eq!(c.heartbeat_timeout_ns(), 3_000_000_000);
        c.validate().unwrap();
    }

    #[test]
    fn config_rejects_each_bad_value_by_key() {
        type Mutation = fn(&mut LinkConfig);
        let cases: [(Mutation, &str); 8] = [
            (|c| c.endpoint = "tcp:1.2.3.4:5".into(), "endpoint"),
            (|c| c.endpoint = "udpout:nohostport".into(), "endpoint"),
            (
                |c| c.endpoint = "serial:/dev/ttyACM0:fast".into(),
                "endpoint",
            ),
            (|c| c.endpoint = "serial:/dev/ttyACM0:0".into(), "endpoint"),
            (|c| c.system_id = 0, "system_id"),
            (|c| c.gimbal_component = 0, "gimbal_component"),
            (|c| c.component_id = 154, "component_id"),
            (|c| c.heartbeat_timeout_s = f64::NAN, "heartbeat_timeout_s"),
        ];
        for (mutate, key) in cases {
            let mut c = LinkConfig::default();
            mutate(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.key, key, "{e}");
            assert!(
                e.to_string().starts_with(&format!("mavlink.{key} = ")),
                "{e}"
            );
        }
    }

    #[test]
    fn config_parses_from_toml_and_refuses_unknown_keys() {
        let c: LinkConfig = toml::from_str("endpoint = \"serial:/dev/ttyACM0:921600\"\n").unwrap();
        assert_eq!(c.endpoint, "serial:/dev/ttyACM0:921600");
        assert_eq!(c.gimbal_device_component, 154);
        c.validate().unwrap();
        assert!(toml::from_str::<LinkConfig>("sysid = 3\n").is_err());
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
    fn only_the_configured_vehicle_components_pass_the_filter() {
        let ids = ids();
        let hb = heartbeat_message();
        assert_eq!(classify(&ids, &from(1), &hb), Ok(()));
        assert_eq!(classify(&ids, &from(154), &hb), Ok(()));
        assert_eq!(
            classify(&ids, &from(100), &hb),
            Err(DropReason::ForeignComponent)
        );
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

    #[test]
    fn heartbeats_are_kept_per_component_with_mode_and_armed() {
        let mut s = VehicleState::new(ids());
        let hb = M::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: px4::custom_mode(px4::MAIN_MODE_OFFBOARD, 0),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        assert!(!s.vehicle_alive(0, 1));
        assert_eq!(s.apply(&from(1), &hb, 100), Applied::Updated);
        let a = s.autopilot_heartbeat.unwrap();
        assert!(a.armed() && a.is_px4_offboard());
        assert_eq!(a.mav_type, MavType::MAV_TYPE_QUADROTOR);
        assert!(s.gimbal_heartbeat.is_none());
        assert!(s.vehicle_alive(100 + 3_000_000_000, 3_000_000_000));
        assert!(!s.vehicle_alive(101 + 3_000_000_000, 3_000_000_000));
        assert_eq!(
            s.apply(&from(154), &heartbeat_message(), 200),
            Applied::Updated
        );
        let g = s.gimbal_heartbeat.unwrap();
        assert!(!g.armed() && !g.is_px4_offboard());
        assert_eq!(g.received_ns, 200);
    }

    #[test]
    fn px4_modes_round_trip_through_custom_mode() {
        let m = px4::custom_mode(px4::MAIN_MODE_AUTO, px4::SUB_MODE_AUTO_LOITER);
        assert_eq!(m, 0x0304_0000);
        assert_eq!((px4::main_mode(m), px4::sub_mode(m)), (4, 3));
        assert_eq!(px4::custom_mode(px4::MAIN_MODE_OFFBOARD, 0), 393_216);
    }

    #[test]
    fn gimbal_manager_information_gives_limits_and_rejects_nonsense() {
        let mut s = VehicleState::new(ids());
        let info = |pmin: f32, pmax: f32| {
            M::GIMBAL_MANAGER_INFORMATION(GIMBAL_MANAGER_INFORMATION_DATA {
                time_boot_ms: 1,
                cap_flags: GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
                    | GimbalManagerCapFlags::GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS,
                roll_min: 0.0,
                roll_max: 0.0,
                pitch_min: pmin,
                pitch_max: pmax,
                yaw_min: -3.0,
                yaw_max: 3.0,
                gimbal_device_id: 154,
            })
        };
        assert_eq!(s.apply(&from(154), &info(-1.5, 0.5), 9), Applied::Updated);
        let g = s.gimbal_manager.unwrap();
        assert_eq!(
            (
                g.pitch_min_rad,
                g.pitch_max_rad,
                g.yaw_min_rad,
                g.yaw_max_rad
            ),
            (-1.5, 0.5, -3.0, 3.0)
        );
        assert!(matches!(
            s.apply(&from(154), &info(f32::NAN, 0.5), 10),
            Applied::Invalid(_)
        ));
        assert!(matches!(
            s.apply(&from(154), &info(0.6, 0.5), 11),
            Applied::Invalid(_)
        ));
        assert_eq!(
            s.gimbal_manager.unwrap().received_ns,
            9,
            "bad messages keep the old limits"
        );
        // The manager's information from a component that is not the manager is ignored.
        assert_eq!(s.apply(&from(1), &info(-1.0, 0.2), 12), Applied::Unhandled);
    }

    #[test]
    fn gimbal_manager_status_tells_who_is_in_control() {
        let mut s = VehicleState::new(ids());
        let status = |sys, comp| {
            M::GIMBAL_MANAGER_STATUS(GIMBAL_MANAGER_STATUS_DATA {
                time_boot_ms: 1,
                flags: GimbalManagerFlags::empty(),
                gimbal_device_id: 154,
                primary_control_sysid: sys,
                primary_control_compid: comp,
                secondary_control_sysid: 0,
                secondary_control_compid: 0,
            })
        };
        assert!(!s.in_gimbal_control());
        s.apply(&from(154), &status(1, 191), 1);
        assert!(s.in_gimbal_control());
        s.apply(&from(154), &status(255, 190), 2);
        assert!(!s.in_gimbal_control());
        assert_eq!(s.gimbal_manager_status.unwrap().primary, (255, 190));
    }

    #[test]
    fn quaternion_and_rate_conversions_round_trip() {
        for i in 0..41 {
            for j in 0..41 {
                let pitch = -1.5 + 3.0 * f64::from(i) / 40.0;
                let yaw = -3.1 + 6.2 * f64::from(j) / 40.0;
                let (p, y) =
                    pitch_yaw_from_quaternion(quaternion_from_pitch_yaw(pitch, yaw)).unwrap();
                assert!(
                    (p - pitch).abs() < 1e-5 && (y - yaw).abs() < 1e-5,
                    "{pitch} {yaw}: {p} {y}"
                );
                let w = angular_velocity_from_rates(0.3, -0.7, yaw);
                let (pr, yr) = rates_from_angular_velocity(w, yaw);
                assert!((pr - 0.3).abs() < 1e-6 && (yr + 0.7).abs() < 1e-6);
            }
        }
        // Known values: 90 degrees of yaw, pitch up 30 degrees.
        let q = quaternion_from_pitch_yaw(0.0, std::f64::consts::FRAC_PI_2);
        assert!((q[0] - q[3]).abs() < 1e-7 && q[1] == 0.0 && q[2] == 0.0);
        let q = quaternion_from_pitch_yaw(std::f64::consts::FRAC_PI_6, 0.0);
        assert!(
            q[2] > 0.0,
            "positive pitch is a positive rotation about y (FRD)"
        );
    }

    #[test]
    fn gimbal_attitude_is_converted_and_bad_quaternions_dropped() {
        let mut s = VehicleState::new(ids());
        let q = quaternion_from_pitch_yaw(-0.4, 0.8);
        let w = angular_velocity_from_rates(0.1, 0.2, 0.8);
        let frame = GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME;
        assert_eq!(
            s.apply(&from(154), &attitude_status(q, w, frame), 42),
            Applied::Updated
        );
        let a = s.gimbal_attitude.unwrap();
        assert!((a.pitch_rad + 0.4).abs() < 1e-6 && (a.yaw_rad - 0.8).abs() < 1e-6);
        assert!((a.pitch_rate_rad_s - 0.1).abs() < 1e-6 && (a.yaw_rate_rad_s - 0.2).abs() < 1e-6);
        assert_eq!(
            (a.yaw_frame, a.time_boot_ms, a.received_ns),
            (YawFrame::Vehicle, 1234, 42)
        );
        assert!(a.delta_yaw_rad.is_nan());
        let lock = GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_LOCK;
        s.apply(&from(154), &attitude_status(q, [f32::NAN; 3], lock), 43);
        let a = s.gimbal_attitude.unwrap();
        assert_eq!(a.yaw_frame, YawFrame::Earth);
        assert!(a.pitch_rate_rad_s.is_nan(), "unknown rates stay unknown");
        for bad in [[0.0; 4], [f32::NAN, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]] {
            assert!(matches!(
                s.apply(&from(154), &attitude_status(bad, w, frame), 44),
                Applied::Invalid(_)
            ));
        }
        let inf = [f32::INFINITY, 0.0, 0.0];
        assert!(matches!(
            s.apply(&from(154), &attitude_status(q, inf, frame), 45),
            Applied::Invalid(_)
        ));
        assert_eq!(s.gimbal_attitude.unwrap().received_ns, 43);
    }

    #[test]
    fn local_position_and_attitude_are_kept_and_non_finite_values_dropped() {
        let mut s = VehicleState::new(ids());
        let pos = |x: f32| {
            M::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 5,
                x,
                y: 2.0,
                z: -3.0,
                vx: 0.5,
                vy: 0.0,
                vz: -0.1,
            })
        };
        assert_eq!(s.apply(&from(1), &pos(1.0), 1), Applied::Updated);
        let p = s.local_position.unwrap();
        assert_eq!(p.position_ned_m, Vector3::new(1.0, 2.0, -3.0));
        assert!((p.velocity_ned_m_s.z + 0.1).abs() < 1e-7);
        assert!(matches!(
            s.apply(&from(1), &pos(f32::NAN), 2),
            Applied::Invalid(_)
        ));
        assert_eq!(s.local_position.unwrap().received_ns, 1);
        let att = M::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 6,
            roll: 0.0,
            pitch: 0.1,
            yaw: 1.0,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.2,
        });
        assert_eq!(s.apply(&from(1), &att, 3), Applied::Updated);
        assert!((s.attitude.unwrap().roll_pitch_yaw_rad.z - 1.0).abs() < 1e-7);
        assert_eq!(s.apply(&from(154), &att, 4), Applied::Unhandled);
    }

    #[test]
    fn unknown_message_types_are_unhandled_not_errors() {
        let mut s = VehicleState::new(ids());
        let m = M::COMMAND_LONG(COMMAND_LONG_DATA::default());
        assert_eq!(s.apply(&from(1), &m, 1), Applied::Unhandled);
        assert_eq!(s, VehicleState::new(ids()));
    }

    #[test]
    fn position_target_type_mask_follows_the_px4_bit_values() {
        // Ignore bits (DESIGN.md): pos 1/2/4, vel 8/16/32, acc 64/128/256, force 512,
        // yaw 1024, yaw rate 2048.
        assert_eq!(
            POSITION_VELOCITY_YAW_TYPE_MASK.bits(),
            64 + 128 + 256 + 2048
        );
        assert_eq!(POSITION_VELOCITY_YAW_TYPE_MASK.bits(), 2496);
        let position_and_yaw = POSITION_VELOCITY_YAW_TYPE_MASK
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE;
        assert_eq!(
            position_and_yaw.bits(),
            2552,
            "PX4's documented position + yaw mask"
        );
    }

    #[test]
    fn position_target_message_carries_frame_mask_and_values() {
        let ids = ids();
        let m = position_target_message(
            &ids,
            12_345_678_901,
            &Vector3::new(1.0, -2.0, -5.0),
            &Vector3::new(0.5, 0.0, 0.0),
            0.25,
        )
        .unwrap();
        let M::SET_POSITION_TARGET_LOCAL_NED(d) = m else {
            panic!("wrong message {m:?}");
        };
        assert_eq!(d.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(d.type_mask.bits(), 2496);
        assert_eq!((d.x, d.y, d.z, d.vx, d.yaw), (1.0, -2.0, -5.0, 0.5, 0.25));
        assert_eq!(
            (d.target_system, d.target_component, d.time_boot_ms),
            (1, 1, 12_345)
        );
        let bad = position_target_message(
            &ids,
            0,
            &Vector3::new(f64::NAN, 0.0, 0.0),
            &Vector3::zeros(),
            0.0,
        );
        assert_eq!(
            bad,
            Err(SendError::NonFinite {
                field: "position_ned_m.x"
            })
        );
    }

    #[test]
    fn gimbal_messages_address_the_manager_with_angles_only() {
        let ids = ids();
        let M::GIMBAL_MANAGER_SET_PITCHYAW(d) = gimbal_pitch_yaw_message(&ids, -0.3, 1.2).unwrap()
        else {
            panic!("wrong message");
        };
        assert_eq!((d.pitch, d.yaw), (-0.3, 1.2));
        assert!(d.pitch_rate.is_nan() && d.yaw_rate.is_nan());
        assert_eq!(
            (d.target_system, d.target_component, d.gimbal_device_id),
            (1, 154, 0)
        );
        assert_eq!(d.flags.bits(), 4 + 8 + 32);
        assert_eq!(
            gimbal_pitch_yaw_message(&ids, 0.0, f64::INFINITY),
            Err(SendError::NonFinite { field: "yaw_rad" })
        );
        let M::COMMAND_LONG(take) = gimbal_configure_command(&ids, 1.0, 191.0) else {
            panic!("wrong message");
        };
        assert_eq!(take.command, MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE);
        assert_eq!(
            (
                take.param1,
                take.param2,
                take.param3,
                take.param4,
                take.param7
            ),
            (1.0, 191.0, -1.0, -1.0, 0.0)
        );
        assert_eq!((take.target_system, take.target_component), (1, 154));
        let M::COMMAND_LONG(req) = request_message_command(&ids, 154, 280) else {
            panic!("wrong message");
        };
        assert_eq!(
            (req.command, req.param1, req.target_component),
            (MavCmd::MAV_CMD_REQUEST_MESSAGE, 280.0, 154)
        );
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
        assert!(
            matches!(m, M::HEARTBEAT(ref d) if d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER)
        );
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

    fn signing(mode: SigningMode, key: u8) -> SigningSettings {
        SigningSettings {
            mode,
            key: crate::io::mavlink::signing::SigningKey::from_bytes([key; 32]),
            link_id: 1,
        }
    }

    /// A vehicle heartbeat from component 1, signed with `signer` or unsigned.
    fn vehicle_frame(signer: Option<&Signer>, sequence: u8) -> Vec<u8> {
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

    #[test]
    fn signing_needs_a_key_file_on_any_endpoint() {
        let mut c = LinkConfig {
            signing: SigningMode::Require,
            ..LinkConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "signing_key");
        c.signing_key = Some("k".into());
        assert!(c.validate().is_ok());
        // Serial endpoints sign and check signatures as UDP ones do.
        c.endpoint = "serial:/dev/ttyACM0:921600".into();
        assert!(c.validate().is_ok());
        // A missing key file is reported when the link opens, naming the file.
        let c = LinkConfig {
            signing: SigningMode::Sign,
            signing_key: Some("/nonexistent/ap.key".into()),
            ..LinkConfig::default()
        };
        let msg = MavlinkLink::open(&c).err().unwrap().to_string();
        assert!(
            msg.contains("/nonexistent/ap.key") && msg.contains("signing = \"sign\""),
            "{msg}"
        );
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
        while link.counters().signature_rejects.total() < 3 && std::time::Instant::now() < deadline
        {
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
}
