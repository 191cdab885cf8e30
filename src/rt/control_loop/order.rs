//! The order of accepted observations: duplicates, frames from the past or the future,
//! and the frames lost between two accepted ones.

use crate::platform::clock::LoopNs;

/// What [`ObservationOrder::check`] makes of a valid observation's sequence number and
/// capture time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrderVerdict {
    /// In order: take it. `lost` frames were numbered between the last accepted one
    /// and this one but never seen; `restart` is set when the sequence number went
    /// backwards while time went forwards (the publisher restarted).
    Accept {
        /// Sequence numbers skipped and not accounted for.
        lost: u64,
        /// The publisher restarted its numbering.
        restart: bool,
    },
    /// The same sequence number as the last accepted observation: drop it.
    Duplicate,
    /// Captured before the last accepted observation: drop it.
    Backwards,
    /// Captured more than the horizon after the loop's clock: drop it.
    Future,
}

/// The order of accepted observations: the sequence number and capture time of the
/// last one, and how many frames were seen (and dropped) since. Pure, `Copy`, no
/// allocation; the loop keeps one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ObservationOrder {
    last: Option<(u64, LoopNs)>,
    seen_since: u64,
}

impl ObservationOrder {
    /// Records `n` frames that reached the loop (or the transport) after the last
    /// accepted one but were dropped or superseded: their sequence numbers are not lost.
    pub fn seen_dropped(&mut self, n: u64) {
        self.seen_since = self.seen_since.saturating_add(n);
    }

    /// Checks a valid observation with `sequence` captured at `capture` against the
    /// last accepted one, at `now` of the loop's clock; a capture later than
    /// `now + horizon_ns` is from the future. Accepting makes it the last one; a drop
    /// counts as seen.
    pub fn check(
        &mut self,
        sequence: u64,
        capture: LoopNs,
        now: LoopNs,
        horizon_ns: u64,
    ) -> OrderVerdict {
        let verdict = if capture.saturating_sub(now) > horizon_ns {
            OrderVerdict::Future
        } else {
            match self.last {
                None => OrderVerdict::Accept {
                    lost: 0,
                    restart: false,
                },
                Some((_, last_capture)) if capture < last_capture => OrderVerdict::Backwards,
                Some((last_sequence, _)) if sequence == last_sequence => OrderVerdict::Duplicate,
                Some((last_sequence, _)) if sequence < last_sequence => OrderVerdict::Accept {
                    lost: 0,
                    restart: true,
                },
                Some((last_sequence, _)) => OrderVerdict::Accept {
                    lost: (sequence - last_sequence - 1).saturating_sub(self.seen_since),
                    restart: false,
                },
            }
        };
        if matches!(verdict, OrderVerdict::Accept { .. }) {
            self.last = Some((sequence, capture));
            self.seen_since = 0;
        } else {
            self.seen_dropped(1);
        }
        verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_order_drops_repeats_the_past_and_the_future_and_counts_real_gaps() {
        use OrderVerdict::{Accept, Backwards, Duplicate, Future};
        let ok = |lost| Accept {
            lost,
            restart: false,
        };
        let t = LoopNs::new;
        let mut o = ObservationOrder::default();
        let h = 1_000;
        assert_eq!(
            o.check(10, t(100), t(100), h),
            ok(0),
            "the first one sets the order"
        );
        assert_eq!(o.check(10, t(200), t(200), h), Duplicate);
        assert_eq!(o.check(11, t(99), t(200), h), Backwards);
        assert_eq!(o.check(12, t(1_201), t(200), h), Future);
        // 11 was seen (backwards), so nothing was lost.
        assert_eq!(
            o.check(12, t(1_200), t(200), h),
            ok(0),
            "at the horizon: in time"
        );
        // 13..=15 numbered; 14 seen and dropped (invalid), 13 and 15 never seen.
        o.seen_dropped(1);
        assert_eq!(o.check(16, t(1_300), t(1_300), h), ok(2));
        assert_eq!(
            o.check(17, t(1_300), t(1_300), h),
            ok(0),
            "same capture time: in order"
        );
        // Two superseded in the transport: not lost.
        o.seen_dropped(2);
        assert_eq!(o.check(20, t(1_400), t(1_400), h), ok(0));
        assert_eq!(
            o.check(3, t(1_500), t(1_500), h),
            Accept {
                lost: 0,
                restart: true
            },
            "numbered from scratch, time moving on: a restarted publisher"
        );
        assert_eq!(o.check(4, t(1_500), t(1_500), h), ok(0));
        assert_eq!(
            o.check(u64::MAX, t(u64::MAX), t(0), u64::MAX),
            ok(u64::MAX - 5)
        );
    }
}
