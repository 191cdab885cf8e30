//! The lock of the loop's deadlines to the camera's frame clock ([`FramePhase`]).
//!
//! A camera free-runs on its own clock: frames are captured every `I` ns and published
//! a processing time later. With the loop's deadlines at an arbitrary phase of that
//! clock, the setpoint that follows a frame waits up to a whole period for its
//! deadline. When the frame interval is a whole number of periods (or the period a
//! whole number of frame intervals), the lock moves the deadlines, by at most
//! `frame_lock_max_slew` of a period per cycle, until one lands `frame_lock_margin_us`
//! after the frame's expected publication: `capture + lead + margin`. The lead is the
//! one of the recent frames' capture -> publish times that, as the aim, gives those
//! frames the least mean wait for a deadline: a tight spread is waited out whole, a
//! rare late frame waits for the next deadline rather than delaying every frame.
//! Once locked the deadlines keep the
//! period exactly (a camera whose interval is exactly k periods needs no further
//! correction); every period stays within the slew of the configured one. Pure: no
//! clock, no I/O, no allocation; fed the accepted frames' stamps.

use crate::platform::clock::LoopNs;

/// Capture -> publish times the lead is chosen from (at 25 fps: 2.6 s of frames).
pub const LEAD_WINDOW: usize = 64;

/// Consecutive frame intervals that must agree before the loop locks.
const LOCK_AFTER_INTERVALS: u32 = 3;

/// The most whole periods per frame interval (or frame intervals per period) locked to.
const MAX_RATIO: u64 = 64;

/// The lock's settings, from the loop config.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PhaseSettings {
    /// Whether to lock at all.
    pub enabled: bool,
    /// The loop's period, ns of the loop's clock.
    pub period_ns: u64,
    /// The deadline's aim after the frame's expected publication, ns.
    pub margin_ns: u64,
    /// The most a deadline moves per cycle, ns.
    pub max_slew_ns: u64,
}

/// What the lock knows of the camera's frame clock, and the correction in progress.
#[derive(Clone, Debug)]
pub struct FramePhase {
    cfg: PhaseSettings,
    /// The last accepted frame: its sequence number and capture time.
    last: Option<(u64, u64)>,
    /// The frame interval last measured, ns.
    interval_ns: u64,
    /// Consecutive intervals within tolerance of `interval_ns`.
    agreeing: u32,
    /// The modulus the deadlines are aligned in: the smaller of the period and the
    /// frame interval, when one is a whole multiple of the other (0: not lockable).
    modulus_ns: u64,
    /// The recent capture -> publish times, ns (a ring; `leads_len` of them filled).
    leads: [u32; LEAD_WINDOW],
    leads_next: usize,
    leads_len: usize,
    /// The lead chosen from them at the last frame, ns.
    lead_ns: u64,
    /// The correction still to apply to the deadlines, ns (positive: later).
    pending_ns: i64,
    /// The last phase error measured, ns (deadline minus aim, wrapped).
    error_ns: i64,
}

impl FramePhase {
    /// Not locked, nothing seen yet.
    pub fn new(cfg: PhaseSettings) -> Self {
        Self {
            cfg,
            last: None,
            interval_ns: 0,
            agreeing: 0,
            modulus_ns: 0,
            leads: [0; LEAD_WINDOW],
            leads_next: 0,
            leads_len: 0,
            lead_ns: 0,
            pending_ns: 0,
            error_ns: 0,
        }
    }

    /// Whether the deadlines follow the frame clock: enabled, and the frame interval
    /// measured steady at a whole multiple or divisor of the period.
    pub fn locked(&self) -> bool {
        self.cfg.enabled && self.agreeing >= LOCK_AFTER_INTERVALS && self.modulus_ns > 0
    }

    /// The frame interval last measured, ns (0 before two frames).
    pub fn interval_ns(&self) -> u64 {
        self.interval_ns
    }

    /// The lead chosen at the last frame while locked, ns: the recent capture ->
    /// publish time that, as the aim, gives the recent frames the least mean wait.
    pub fn lead_ns(&self) -> u64 {
        self.lead_ns
    }

    /// The last phase error, ns: where a deadline fell after the aim for the last frame
    /// (negative: before it), within half the modulus.
    pub fn error_ns(&self) -> i64 {
        self.error_ns
    }

    /// An accepted frame: its sequence number, capture and publish times (the camera's
    /// stamps, on the loop's clock), and any deadline of the loop's schedule as it is
    /// now (corrections already applied). Bounded work, no allocation.
    pub fn frame(&mut self, sequence: u64, capture: LoopNs, published: LoopNs, deadline: LoopNs) {
        let cap = capture.get();
        self.measure_interval(sequence, cap);
        let lead = published.get().saturating_sub(cap).min(u64::from(u32::MAX));
        self.leads[self.leads_next] = lead as u32;
        self.leads_next = (self.leads_next + 1) % LEAD_WINDOW;
        self.leads_len = (self.leads_len + 1).min(LEAD_WINDOW);
        if !self.locked() {
            self.pending_ns = 0;
            return;
        }
        let m = self.modulus_ns;
        self.lead_ns = least_wait(&self.leads[..self.leads_len], m);
        let aim = cap + self.lead_ns + self.cfg.margin_ns;
        // Signed distance from the aim to the deadline, wrapped into (-m/2, m/2].
        let mut e = (deadline.get() as i128 - aim as i128).rem_euclid(i128::from(m)) as i64;
        if e > (m / 2) as i64 {
            e -= m as i64;
        }
        self.error_ns = e;
        self.pending_ns = -e;
    }

    /// The correction for the next deadline, ns (positive: later), at most the slew;
    /// what is left of the correction is applied over the next cycles.
    pub fn slew(&mut self) -> i64 {
        if !self.locked() {
            return 0;
        }
        let max = self.cfg.max_slew_ns.min(i64::MAX as u64) as i64;
        let s = self.pending_ns.clamp(-max, max);
        self.pending_ns -= s;
        s
    }

    /// Updates the interval from the frame after the last one (`sequence` counts the
    /// frames lost between them).
    fn measure_interval(&mut self, sequence: u64, cap: u64) {
        let last = self.last.replace((sequence, cap));
        let Some((seq0, cap0)) = last else {
            return;
        };
        if sequence <= seq0 || cap <= cap0 {
            // A restarted or reordered publisher: measure again.
            self.agreeing = 0;
            return;
        }
        let iv = (cap - cap0) / (sequence - seq0);
        let tol = (self.interval_ns / 100).max(20_000);
        if self.interval_ns > 0 && iv.abs_diff(self.interval_ns) <= tol {
            self.agreeing = self.agreeing.saturating_add(1);
        } else {
            self.agreeing = 0;
            self.interval_ns = iv;
            self.modulus_ns = lock_modulus(self.cfg.period_ns, iv);
        }
    }
}

/// The one of `leads` (ns) that, as the aim modulo `m`, gives them the least summed
/// wait `(aim - lead) mod m`; `LEAD_WINDOW`^2 steps at most, no division in the loop.
fn least_wait(leads: &[u32], m: u64) -> u64 {
    let mut r = [0u64; LEAD_WINDOW];
    for (r, &x) in r.iter_mut().zip(leads) {
        *r = u64::from(x) % m;
    }
    let r = &r[..leads.len()];
    let mut best = (u64::MAX, 0u64);
    for (&c, &lead) in r.iter().zip(leads) {
        let wait: u64 = r
            .iter()
            .map(|&x| if c >= x { c - x } else { c + m - x })
            .sum();
        if wait < best.0 || (wait == best.0 && u64::from(lead) < best.1) {
            best = (wait, u64::from(lead));
        }
    }
    best.1
}

/// The smaller of `period` and `interval` when the larger is a whole multiple of it
/// (within 1% of the smaller, up to [`MAX_RATIO`]), else 0.
fn lock_modulus(period: u64, interval: u64) -> u64 {
    let (big, small) = (period.max(interval), period.min(interval));
    if small == 0 {
        return 0;
    }
    let n = (big + small / 2) / small;
    let whole = (1..=MAX_RATIO).contains(&n) && big.abs_diff(n * small) <= small / 100;
    if whole { small } else { 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn settings() -> PhaseSettings {
        PhaseSettings {
            enabled: true,
            period_ns: 10 * MS,
            margin_ns: 250_000,
            max_slew_ns: 200_000,
        }
    }

    #[test]
    fn whole_ratios_of_period_and_frame_interval_are_lockable_and_others_not() {
        assert_eq!(lock_modulus(10 * MS, 40 * MS), 10 * MS);
        assert_eq!(lock_modulus(10 * MS, 10 * MS), 10 * MS);
        assert_eq!(lock_modulus(10 * MS, 5 * MS), 5 * MS);
        assert_eq!(lock_modulus(10 * MS, 40 * MS + 50_000), 10 * MS);
        assert_eq!(lock_modulus(10 * MS, 33_333_333), 0, "30 fps at 100 Hz");
        assert_eq!(lock_modulus(10 * MS, 15 * MS), 0);
        assert_eq!(lock_modulus(10 * MS, 0), 0);
    }

    #[test]
    fn the_lead_covers_a_tight_spread_and_lets_a_rare_late_frame_wait() {
        let mut p = FramePhase::new(settings());
        assert_eq!(p.lead_ns(), 0);
        for k in 0..200u64 {
            let cap = LoopNs::new(k * 40 * MS);
            // 1.0 ms, 1.1 ms, ... 1.9 ms; one frame of 7 ms.
            let lead = if k == 180 {
                7 * MS
            } else {
                MS + (k % 10) * 100_000
            };
            p.frame(k, cap, cap + lead, LoopNs::new(0));
        }
        assert_eq!(p.lead_ns(), 1_900_000);
        assert_eq!(p.interval_ns(), 40 * MS);
        assert!(p.locked());
        // Waits modulo the period: a lead past it counts from its remainder.
        assert_eq!(
            least_wait(&[1_000_000, 11_500_000, 1_200_000], 10 * MS),
            11_500_000
        );
        assert_eq!(least_wait(&[3_000_000], 10 * MS), 3_000_000);
        // Half the frames at 1 ms, half at 4 ms: the aim at 4 ms (mean wait 1.5 ms)
        // beats 1 ms (mean wait 3.5 ms).
        let two = [MS as u32, 4 * MS as u32].repeat(32);
        assert_eq!(least_wait(&two, 10 * MS), 4 * MS);
    }

    #[test]
    fn it_locks_only_after_steady_intervals_and_unlocks_on_a_change() {
        let mut p = FramePhase::new(settings());
        let frame = |p: &mut FramePhase, k: u64, cap: u64| {
            p.frame(k, LoopNs::new(cap), LoopNs::new(cap + MS), LoopNs::new(0));
            p.locked()
        };
        let locked: Vec<bool> = (0..6).map(|k| frame(&mut p, k, k * 40 * MS)).collect();
        assert_eq!(locked, [false, false, false, false, true, true]);
        // A frame lost (sequence 7 missing) keeps the interval.
        assert!(frame(&mut p, 8, 8 * 40 * MS));
        // 30 fps from now on: not a whole number of periods.
        let base = 8 * 40 * MS;
        let locked: Vec<bool> = (1..6)
            .map(|k| frame(&mut p, 8 + k, base + k * 33_333_333))
            .collect();
        assert!(locked.iter().all(|l| !l));
        assert_eq!(p.slew(), 0);
        let mut off = FramePhase::new(PhaseSettings {
            enabled: false,
            ..settings()
        });
        assert!(!(0..10).any(|k| frame(&mut off, k, k * 40 * MS)));
    }

    #[test]
    fn slews_are_bounded_and_bring_a_deadline_to_the_aim() {
        let mut p = FramePhase::new(settings());
        // Frames every 40 ms captured at 3 ms past the deadline grid, published 1 ms
        // later: the aim is capture + 1 ms + 0.25 ms = 4.25 ms past the grid.
        let mut deadline = 0u64;
        let mut slews = Vec::new();
        for k in 0..40u64 {
            let cap = 3 * MS + k * 40 * MS;
            p.frame(
                k,
                LoopNs::new(cap),
                LoopNs::new(cap + MS),
                LoopNs::new(deadline),
            );
            for _ in 0..4 {
                let s = p.slew();
                slews.push(s);
                deadline = (deadline as i64 + 10 * MS as i64 + s) as u64;
            }
        }
        assert!(slews.iter().all(|s| s.abs() <= 200_000), "bounded");
        assert_eq!(deadline % (10 * MS), 4_250_000, "on the aim");
        assert_eq!(p.error_ns(), 0);
        assert_eq!(
            slews[slews.len() - 8..],
            [0; 8],
            "locked: no more correction"
        );
        // It went the short way (later by 4.25 ms), not 5.75 ms earlier.
        assert!(slews.iter().all(|&s| s >= 0));
        assert_eq!(slews.iter().sum::<i64>(), 4_250_000);
    }
}
