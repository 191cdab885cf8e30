//! Framing of received bytes: MAVLink 2 frame candidates judged by their header and
//! CRC, in one UDP datagram ([`DatagramFrames`]) or in a byte stream fed in pieces
//! ([`StreamFrames`]), with every byte accounted for as a frame, a rejected candidate
//! or garbage.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavlinkVersion, Message};

/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
pub(super) const IFLAG_SIGNED: u8 = 0x01;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mavlink::builders::heartbeat_message;
    use crate::io::mavlink::signing::SigningMode;
    use crate::io::mavlink::test_support::{
        frame, framed, from, ids, signing, stream_counts, vehicle_frame,
    };
    use crate::io::mavlink::{VehicleState, receive_bytes};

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
}
