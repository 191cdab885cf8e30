//! What the controller tells a ground station: STATUSTEXT messages (pure). A text of
//! up to 50 bytes is one message (`id` 0); a longer one goes as chunks that share a
//! non-zero `id`, numbered by `chunk_seq`, each 50 bytes but the last, which is shorter
//! (empty if need be), as MAVLink defines for reassembly. The loop's failsafes have
//! fixed texts that fit one message.

use crate::rt::control_loop::{Failsafe, FailsafeNotice};
use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};

/// Bytes of STATUSTEXT's `text` field.
pub const STATUS_TEXT_LEN: usize = 50;

/// Longest text sent, bytes (8 chunks); a longer one is cut at a character boundary.
pub const MAX_STATUS_TEXT: usize = 8 * STATUS_TEXT_LEN - 1;

/// The severity (MAV_SEVERITY_*) and text of a failsafe notice: entering "vehicle
/// lost" is an ERROR, the holds are WARNINGs, every recovery a NOTICE.
pub fn failsafe_text(notice: FailsafeNotice) -> (MavSeverity, &'static str) {
    use FailsafeNotice::{Cleared, Entered};
    use MavSeverity::{MAV_SEVERITY_ERROR, MAV_SEVERITY_NOTICE, MAV_SEVERITY_WARNING};
    match notice {
        Entered(Failsafe::VehicleLost) => (
            MAV_SEVERITY_ERROR,
            "active-pose: vehicle lost, setpoints stopped",
        ),
        Cleared(Failsafe::VehicleLost) => (
            MAV_SEVERITY_NOTICE,
            "active-pose: vehicle back, setpoints resumed",
        ),
        Entered(Failsafe::NoObservations) => (
            MAV_SEVERITY_WARNING,
            "active-pose: no observations, holding",
        ),
        Cleared(Failsafe::NoObservations) => (
            MAV_SEVERITY_NOTICE,
            "active-pose: observations back, flying",
        ),
        FailsafeNotice::Overrun => (MAV_SEVERITY_WARNING, "active-pose: cycle overrun, holding"),
    }
}

/// The STATUSTEXT messages of `text` at `severity`: one with `id` 0 if it fits, or
/// else its chunks with `id` (which must not be 0): every chunk but the last exactly
/// 50 bytes (a character may straddle two; the reassembled text is whole). Allocates
/// nothing.
pub fn status_text_messages(
    severity: MavSeverity,
    text: &str,
    id: u16,
) -> impl Iterator<Item = MavMessage> + '_ {
    let bytes = cut(text, MAX_STATUS_TEXT).as_bytes();
    let single = fits_one_status_text(text);
    let mut rest = Some(bytes);
    let mut seq = 0u8;
    std::iter::from_fn(move || {
        let now = rest?;
        let (chunk, tail) = now.split_at(now.len().min(STATUS_TEXT_LEN));
        // A full last chunk is followed by an empty one: a chunk shorter than the
        // field ends the text.
        rest = (!single && (!tail.is_empty() || chunk.len() == STATUS_TEXT_LEN)).then_some(tail);
        let mut field = [0u8; STATUS_TEXT_LEN];
        field[..chunk.len()].copy_from_slice(chunk);
        let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: field.into(),
            id: if single { 0 } else { id },
            chunk_seq: seq,
        });
        seq = seq.wrapping_add(1);
        Some(msg)
    })
}

/// Whether `text` goes as one STATUSTEXT (`id` 0).
pub fn fits_one_status_text(text: &str) -> bool {
    text.len() <= STATUS_TEXT_LEN
}

/// The longest prefix of `text` of at most `max` bytes that ends at a character
/// boundary.
fn cut(text: &str, max: usize) -> &str {
    let mut end = text.len().min(max);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    &text[..end]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(text: &str) -> Vec<(u16, u8, Vec<u8>)> {
        status_text_messages(MavSeverity::MAV_SEVERITY_INFO, text, 7)
            .map(|m| match m {
                MavMessage::STATUSTEXT(s) => {
                    let n = s
                        .text
                        .iter()
                        .position(|b| *b == 0)
                        .unwrap_or(STATUS_TEXT_LEN);
                    (s.id, s.chunk_seq, s.text[..n].to_vec())
                }
                other => panic!("{other:?}"),
            })
            .collect()
    }

    fn joined(chunks: &[(u16, u8, Vec<u8>)]) -> String {
        String::from_utf8(chunks.iter().flat_map(|c| c.2.clone()).collect()).unwrap()
    }

    #[test]
    fn every_failsafe_text_fits_one_message() {
        use Failsafe::*;
        let lasting = [VehicleLost, NoObservations]
            .into_iter()
            .flat_map(|f| [FailsafeNotice::Entered(f), FailsafeNotice::Cleared(f)]);
        for n in lasting.chain([FailsafeNotice::Overrun]) {
            let (_, text) = failsafe_text(n);
            assert!(fits_one_status_text(text), "{text:?}");
            assert_eq!(texts(text), [(0, 0, text.as_bytes().to_vec())]);
        }
    }

    #[test]
    fn a_long_text_is_chunked_and_reassembles() {
        let text = "0123456789".repeat(12);
        let chunks = texts(&text);
        assert_eq!(chunks.len(), 3);
        assert!(chunks.iter().all(|(id, _, _)| *id == 7));
        assert_eq!(
            chunks.iter().map(|c| c.1).collect::<Vec<_>>(),
            [0, 1, 2],
            "chunk_seq from 0"
        );
        assert_eq!(chunks[2].2.len(), 20);
        assert_eq!(joined(&chunks), text);
    }

    #[test]
    fn a_text_of_whole_chunks_ends_with_an_empty_one() {
        let text = "x".repeat(100);
        let chunks = texts(&text);
        assert_eq!(chunks.len(), 3);
        assert_eq!(chunks[2], (7, 2, Vec::new()));
    }

    #[test]
    fn a_character_may_straddle_two_chunks_and_an_overlong_text_is_cut() {
        // 49 ASCII bytes, then two-byte characters: the first straddles chunks 0 and 1.
        let text = format!("{}{}", "a".repeat(49), "é".repeat(300));
        let chunks = texts(&text);
        assert!(
            chunks[..chunks.len() - 1]
                .iter()
                .all(|c| c.2.len() == STATUS_TEXT_LEN)
        );
        let whole = joined(&chunks);
        assert!(
            whole.len() <= MAX_STATUS_TEXT && text.starts_with(&whole),
            "{whole}"
        );
        assert!(chunks.len() <= 8);
    }
}
