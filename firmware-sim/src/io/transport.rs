//! The simulator's UDP link: one non-blocking socket, the peers heard from (answered
//! all at once, as an autopilot's MAVLink router does), frames decoded and encoded by
//! the `mavlink` crate (MAVLink 1 or 2 in, MAVLink 2 out).
//!
//! The crate's own `udpin` connection answers only the last sender, which would starve
//! one of two clients; so the socket is ours and the crate does the framing:
//! `MavlinkReader` over each datagram, `MAVLinkV2MessageRaw::serialize_message` for
//! each outgoing message.
//!
//! Each datagram is decoded on its own: a reader that holds the tail of a truncated
//! frame would otherwise wait for the next datagram to complete it, and so hold back
//! (or swallow) the next sender's frames. A datagram with no decodable frame (garbage,
//! a bad CRC, a truncated frame, an unknown message id) is counted.
//!
//! With MAVLink 2 signing on ([`UdpTransport::with_signing`]) every frame read is
//! checked by `active_pose::io::mavlink::signing::Verifier` before it is decoded; a rejected frame
//! is counted by reason and its sender is not learned as a peer. Every frame sent is
//! signed.

use crate::firmware::Outbox;
use active_pose::io::mavlink::signing::{SignatureRejects, Signer, SigningSettings, Verifier};
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, Message};
use serde::Serialize;
use std::io::{self, Read};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

/// Largest datagram read; a MAVLink 2 frame is at most 280 bytes.
const DATAGRAM_BYTES: usize = 2048;

/// Opening the link failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The endpoint is not `udpin:ADDR:PORT` or `udpout:HOST:PORT`.
    #[error("endpoint {endpoint:?}: expected udpin:ADDR:PORT or udpout:HOST:PORT")]
    Syntax {
        /// The endpoint.
        endpoint: String,
    },
    /// The address could not be resolved.
    #[error("endpoint {endpoint}: cannot resolve the address: {source}")]
    Resolve {
        /// The endpoint.
        endpoint: String,
        /// The resolver's error.
        source: io::Error,
    },
    /// The socket could not be bound or configured.
    #[error("endpoint {endpoint}: {source}")]
    Socket {
        /// The endpoint.
        endpoint: String,
        /// The OS error.
        source: io::Error,
    },
}

/// What the link counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TransportCounters {
    /// Datagrams read.
    pub datagrams: u64,
    /// Frames decoded into messages.
    pub frames: u64,
    /// Frames the crate could not parse (a known id with a bad enum value or payload).
    pub parse_errors: u64,
    /// Datagrams with no frame in them the crate could decode or report: garbage, bad
    /// CRCs, truncated frames, unknown message ids (the crate skips those silently).
    pub garbage_datagrams: u64,
    /// Frames rejected by the signature checks (`[mavlink] signing`), by reason.
    pub signature_rejects: SignatureRejects,
    /// Messages sent (one per peer).
    pub sent: u64,
    /// Sends that failed (socket buffer full, unreachable peer).
    pub send_errors: u64,
    /// Peers replaced because the peer table was full.
    pub peers_replaced: u64,
}

/// One datagram as a byte source for the crate's reader.
#[derive(Clone, Copy)]
struct Datagram {
    bytes: [u8; DATAGRAM_BYTES],
    len: usize,
    pos: usize,
}

impl Datagram {
    const EMPTY: Datagram = Datagram {
        bytes: [0; DATAGRAM_BYTES],
        len: 0,
        pos: 0,
    };
}

impl Read for Datagram {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let n = out.len().min(self.len - self.pos);
        out[..n].copy_from_slice(&self.bytes[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

/// A peer and when it was last heard from (in datagrams read).
#[derive(Clone, Copy, Debug)]
struct Peer {
    addr: SocketAddr,
    last_heard: u64,
}

/// The link.
pub struct UdpTransport {
    socket: UdpSocket,
    fixed_peer: Option<SocketAddr>,
    peers: Vec<Peer>,
    max_peers: usize,
    reader: MavlinkReader<Datagram>,
    /// Whether the current datagram may hold more frames.
    in_datagram: bool,
    /// Whether the current datagram held a frame (its sender is a MAVLink peer).
    sender: Option<SocketAddr>,
    sender_spoke: bool,
    system_id: u8,
    sequence: [u8; 256],
    counters: TransportCounters,
    signer: Option<Signer>,
    verifier: Option<Verifier>,
}

impl UdpTransport {
    /// Binds the endpoint (`udpin:ADDR:PORT`, or `udpout:HOST:PORT` from an ephemeral
    /// port) for vehicle `system_id`, answering at most `max_peers` peers.
    pub fn open(endpoint: &str, system_id: u8, max_peers: usize) -> Result<Self, TransportError> {
        let syntax = || TransportError::Syntax {
            endpoint: endpoint.to_string(),
        };
        let (scheme, address) = endpoint.split_once(':').ok_or_else(syntax)?;
        let resolve = |a: &str| {
            a.to_socket_addrs()
                .and_then(|mut it| it.next().ok_or_else(|| io::Error::other("no address")))
                .map_err(|source| TransportError::Resolve {
                    endpoint: endpoint.to_string(),
                    source,
                })
        };
        let (bind, fixed_peer) = match scheme {
            "udpin" => (resolve(address)?, None),
            "udpout" => {
                let peer = resolve(address)?;
                let any: SocketAddr = if peer.is_ipv4() {
                    ([0, 0, 0, 0], 0).into()
                } else {
                    ([0u16; 8], 0).into()
                };
                (any, Some(peer))
            }
            _ => return Err(syntax()),
        };
        let socket_error = |source| TransportError::Socket {
            endpoint: endpoint.to_string(),
            source,
        };
        let socket = UdpSocket::bind(bind).map_err(socket_error)?;
        socket.set_nonblocking(true).map_err(socket_error)?;
        Ok(Self {
            socket,
            fixed_peer,
            peers: Vec::with_capacity(max_peers),
            max_peers,
            reader: MavlinkReader::new(Datagram::EMPTY),
            in_datagram: false,
            sender: None,
            sender_spoke: false,
            system_id,
            sequence: [0; 256],
            counters: TransportCounters::default(),
            signer: None,
            verifier: None,
        })
    }

    /// Turns MAVLink 2 signing on (None: off): outgoing frames signed, incoming ones
    /// checked as `settings.mode` says.
    pub fn with_signing(mut self, settings: Option<&SigningSettings>) -> Self {
        let (signer, verifier) = settings.map(SigningSettings::split).unzip();
        self.signer = signer;
        self.verifier = verifier;
        self
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The counters.
    pub fn counters(&self) -> TransportCounters {
        self.counters
    }

    /// Waits up to `timeout` for a datagram to read; true if one is there (or the
    /// socket has an error to report), false at the timeout. Reads nothing. A `ppoll`
    /// on the socket, so the timeout is kept to the high-resolution timer's precision
    /// (a socket receive timeout counts in scheduler ticks: a 1 ms one waits 4-8 ms).
    pub fn wait_readable(&self, timeout: std::time::Duration) -> bool {
        use std::os::fd::AsRawFd;
        active_pose::platform::doorbell::wait_readable(&[self.socket.as_raw_fd()], timeout)
    }

    /// The next received message, reading at most `budget` more datagrams (decremented);
    /// None when the socket is drained or the budget is spent. Never blocks.
    pub fn next_message(&mut self, budget: &mut usize) -> Option<(MavHeader, MavMessage)> {
        loop {
            if self.in_datagram {
                match self.reader.read_any_raw_message::<MavMessage>() {
                    Ok(frame) => {
                        if let Some(verifier) = &self.verifier {
                            let checked = match &frame {
                                MAVLinkMessageRaw::V2(f) => verifier.check(f),
                                MAVLinkMessageRaw::V1(_) => verifier.check_v1(),
                            };
                            if let Err(reject) = checked {
                                self.counters.signature_rejects.count(reject);
                                continue;
                            }
                        }
                        self.sender_spoke = true;
                        let header = MavHeader {
                            system_id: frame.system_id(),
                            component_id: frame.component_id(),
                            sequence: frame.sequence(),
                        };
                        match MavMessage::parse(
                            frame.version(),
                            frame.message_id(),
                            frame.payload(),
                        ) {
                            Ok(message) => {
                                self.counters.frames += 1;
                                return Some((header, message));
                            }
                            Err(_) => {
                                self.counters.parse_errors += 1;
                                continue;
                            }
                        }
                    }
                    Err(MessageReadError::Parse(_)) => {
                        self.counters.parse_errors += 1;
                        self.sender_spoke = true;
                        continue;
                    }
                    // The datagram is used up (the crate reports end of input).
                    Err(MessageReadError::Io(_)) => {
                        self.in_datagram = false;
                        if !self.sender_spoke {
                            self.counters.garbage_datagrams += 1;
                        }
                        if let (Some(addr), true) = (self.sender, self.sender_spoke) {
                            self.learn_peer(addr);
                        }
                    }
                }
            }
            if *budget == 0 {
                return None;
            }
            let mut d = Datagram::EMPTY;
            match self.socket.recv_from(&mut d.bytes) {
                Ok((len, addr)) => {
                    *budget -= 1;
                    d.len = len;
                    // A fresh reader: nothing of the last datagram carries over.
                    self.reader = MavlinkReader::new(d);
                    self.counters.datagrams += 1;
                    self.in_datagram = true;
                    self.sender = Some(addr);
                    self.sender_spoke = false;
                }
                // Drained (WouldBlock), or an ICMP error surfaced on the socket: either
                // way nothing more to read now.
                Err(_) => return None,
            }
        }
    }

    fn learn_peer(&mut self, addr: SocketAddr) {
        if Some(addr) == self.fixed_peer {
            return;
        }
        let now = self.counters.datagrams;
        if let Some(p) = self.peers.iter_mut().find(|p| p.addr == addr) {
            p.last_heard = now;
        } else if self.peers.len() < self.max_peers {
            self.peers.push(Peer {
                addr,
                last_heard: now,
            });
        } else if let Some(oldest) = self.peers.iter_mut().min_by_key(|p| p.last_heard) {
            *oldest = Peer {
                addr,
                last_heard: now,
            };
            self.counters.peers_replaced += 1;
        }
    }
}

impl Outbox for UdpTransport {
    fn send(&mut self, component: u8, msg: &MavMessage) {
        let seq = &mut self.sequence[usize::from(component)];
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: component,
            sequence: *seq,
        };
        *seq = seq.wrapping_add(1);
        let mut frame = MAVLinkV2MessageRaw::new();
        match &self.signer {
            Some(signer) => signer.sign(&mut frame, header, msg),
            None => frame.serialize_message(header, msg),
        }
        let peers = self
            .fixed_peer
            .into_iter()
            .chain(self.peers.iter().map(|p| p.addr));
        for addr in peers {
            match self.socket.send_to(frame.raw_bytes(), addr) {
                Ok(_) => self.counters.sent += 1,
                Err(_) => self.counters.send_errors += 1,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use active_pose::io::mavlink::signing::{SigningKey, SigningMode};
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType};
    use std::time::{Duration, Instant};

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn settings(key: u8) -> SigningSettings {
        SigningSettings {
            mode: SigningMode::Require,
            key: SigningKey::from_bytes([key; 32]),
            link_id: 0,
        }
    }

    fn frame(signer: Option<&Signer>) -> Vec<u8> {
        let header = MavHeader {
            system_id: 250,
            component_id: 190,
            sequence: 0,
        };
        let mut f = MAVLinkV2MessageRaw::new();
        match signer {
            Some(s) => s.sign(&mut f, header, &heartbeat()),
            None => f.serialize_message(header, &heartbeat()),
        }
        f.raw_bytes().to_vec()
    }

    #[test]
    fn requiring_signing_passes_only_signed_frames_learns_only_their_sender_and_signs_replies() {
        let mut sim = UdpTransport::open("udpin:127.0.0.1:0", 1, 4)
            .unwrap()
            .with_signing(Some(&settings(3)));
        let to = sim.local_addr().unwrap();
        let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
        let station = UdpSocket::bind("127.0.0.1:0").unwrap();
        station
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let (ours, _) = settings(3).split();
        let (theirs, _) = settings(4).split();
        stranger.send_to(&frame(None), to).unwrap();
        stranger.send_to(&frame(Some(&theirs)), to).unwrap();
        station.send_to(&frame(Some(&ours)), to).unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut got = Vec::new();
        while sim.counters().datagrams < 3 || sim.in_datagram {
            assert!(Instant::now() < deadline, "{:?}", sim.counters());
            if let Some(m) = sim.next_message(&mut 8) {
                got.push(m);
            }
        }
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].0.system_id, 250);
        let c = sim.counters();
        assert_eq!(
            (
                c.frames,
                c.signature_rejects.unsigned,
                c.signature_rejects.bad_signature
            ),
            (1, 1, 1)
        );
        // Only the station that signed is answered, and the answer is signed.
        assert_eq!(sim.peers.len(), 1);
        sim.send(1, &heartbeat());
        let mut buf = [0u8; 300];
        let (n, _) = station.recv_from(&mut buf).unwrap();
        let mut reader = MavlinkReader::new(&buf[..n]);
        let Ok(MAVLinkMessageRaw::V2(reply)) = reader.read_any_raw_message::<MavMessage>() else {
            panic!("no MAVLink 2 reply");
        };
        let (_, verifier) = settings(3).split();
        assert_eq!(verifier.check(&reply), Ok(()));
        assert_eq!(c.sent, 0);
        assert_eq!(sim.counters().sent, 1);
    }

    #[test]
    fn a_truncated_datagram_neither_holds_back_nor_swallows_the_next_one() {
        let mut t = UdpTransport::open("udpin:127.0.0.1:0", 1, 8).unwrap();
        let to = t.local_addr().unwrap();
        let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut hb = MAVLinkV2MessageRaw::new();
        hb.serialize_message(
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GCS,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
        );
        // A frame start claiming a 200-byte payload, then 3 bytes of it: a reader that
        // kept it would wait for 200 more bytes and take the heartbeat in as payload.
        let truncated = [0xfd, 200, 0, 0, 0, 255, 190, 0, 0, 0, 1, 2, 3];
        peer.send_to(&truncated, to).unwrap();
        peer.send_to(b"not mavlink at all", to).unwrap();
        peer.send_to(hb.raw_bytes(), to).unwrap();
        let t0 = Instant::now();
        let mut got = Vec::new();
        while t.counters().datagrams < 3 || t.in_datagram {
            assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t.counters());
            let mut budget = 8;
            while let Some((h, _)) = t.next_message(&mut budget) {
                got.push((h.system_id, h.component_id));
            }
            std::thread::yield_now();
        }
        assert_eq!(got, [(255, 190)]);
        let c = t.counters();
        assert_eq!(
            (c.datagrams, c.frames, c.garbage_datagrams),
            (3, 1, 2),
            "{c:?}"
        );
        assert_eq!(t.peers.len(), 1, "only the heartbeat's sender is a peer");
    }
}
