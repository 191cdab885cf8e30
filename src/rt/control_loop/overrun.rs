//! What made a cycle slow: a missed deadline or an overrun of the cycle budget is put
//! down to a late start, a host stall (by the cycle's CPU time), steal of its CPU
//! ([`crate::platform::steal`]) or a stopped virtual CPU ([`crate::platform::stall_witness`]),
//! or else to the loop's own work. The host's evidence arrives after the cycle, so a
//! slow stretch waits for it here, in fixed slots (no allocation), and is settled in a
//! later cycle.

use crate::platform::clock::RealNs;
use crate::platform::stall_witness::{Verdict, WitnessProbe};
use crate::platform::steal::StealProbe;
use crate::rt::control_loop::counters::{LoopCounters, OverrunCause, OverrunLog, OverrunRecord};

/// A slow cycle (a missed deadline, or a cycle over its budget) that neither a late
/// start nor its CPU time explains, waiting for the host's evidence: the steal count of
/// its CPU ([`crate::platform::steal`]) and that CPU's stall witness ([`crate::platform::stall_witness`]).
#[derive(Clone, Copy, Debug)]
struct PendingSlow {
    cpu: usize,
    /// Steal ticks of `cpu` when the cycle woke (misses only: the 10 ms tick is too
    /// coarse for an overrun of the 2 ms budget).
    ticks: Option<u64>,
    /// Deadlines missed (1 for an overrun).
    count: u64,
    /// The (last) slow cycle's number.
    cycle: u64,
    /// The slow window (real monotonic time).
    from_ns: RealNs,
    to_ns: RealNs,
    /// How much of the window a VM stall must cover for the rest to have fitted (in
    /// the period for a miss, in the budget for an overrun), ns.
    excess_ns: u64,
    /// An overrun already put down to a host stall by its CPU time: it waits only for
    /// the witness's figure in its record.
    host_stall: bool,
}

/// Overruns waiting for the host's evidence at once, each on its own window.
const PENDING_OVERRUNS: usize = 4;

/// What the host's evidence makes of a [`PendingSlow`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SlowCause {
    /// The steal count of its CPU moved.
    Steal,
    /// Its CPU's witness was not run over the excess: the CPU did not run the guest.
    VmStall,
    /// Nothing from the host explains it: the loop's own.
    Own,
}

/// How long after a miss a steal sample must be taken to clear the host: the kernel
/// folds steal into `/proc/stat` at its next tick on that CPU (10 ms at HZ = 100).
const STEAL_SETTLE_NS: u64 = 12_000_000;

/// A cycle that ended past its next deadline, as the loop's `run` measured it.
#[derive(Clone, Copy, Debug)]
pub(super) struct LateCycle {
    /// Deadlines it missed.
    pub(super) missed: u64,
    /// The period, ns of the loop's clock.
    pub(super) period: u64,
    /// Its time from wake-up to end, ns of the loop's clock.
    pub(super) wall: u64,
    /// Its thread CPU time, real ns.
    pub(super) cpu_ns: u64,
    /// The CPU it woke on.
    pub(super) cpu: usize,
    /// That CPU's steal ticks at wake-up, when steal is checked.
    pub(super) steal_at_wake: Option<u64>,
    /// Its wake-up and end, real monotonic time.
    pub(super) woke_real: RealNs,
    pub(super) ended_real: RealNs,
}

/// The host's evidence the loop checks its slow cycles against, and the slow cycles
/// waiting for it.
pub(super) struct SlowDiagnosis {
    /// Steal time of the loop's CPU (see [`crate::platform::steal`]), when checked.
    steal: Option<StealProbe>,
    /// The CPUs' stall witnesses (see [`crate::platform::stall_witness`]), when checked.
    witness: Option<WitnessProbe>,
    /// A miss waiting for the host's evidence.
    pending_miss: Option<PendingSlow>,
    /// An overrun waiting for the host's evidence.
    pending_overruns: [Option<PendingSlow>; PENDING_OVERRUNS],
}

impl SlowDiagnosis {
    /// Checking nothing yet: slow cycles are judged by their times alone.
    pub(super) fn new() -> Self {
        Self {
            steal: None,
            witness: None,
            pending_miss: None,
            pending_overruns: [None; PENDING_OVERRUNS],
        }
    }

    /// Checks misses against the steal count of the loop's CPU.
    pub(super) fn check_steal(&mut self, probe: StealProbe) {
        self.steal = Some(probe);
    }

    /// Checks misses and overruns against the stall witness of the loop's CPU.
    pub(super) fn check_witness(&mut self, probe: WitnessProbe) {
        self.witness = Some(probe);
    }

    /// The steal ticks of `cpu` now, when steal is checked.
    #[inline]
    pub(super) fn steal_ticks(&self, cpu: usize) -> Option<u64> {
        self.steal.as_ref().and_then(|p| p.ticks(cpu))
    }

    /// Whether a miss or an overrun still waits for the host's evidence.
    pub(super) fn pending(&self) -> bool {
        self.pending_miss.is_some() || self.pending_overruns.iter().any(Option::is_some)
    }

    /// Counts what a late cycle's missed deadlines (already counted in
    /// [`LoopCounters::missed_deadlines`]) are put down to: a late start or a host stall
    /// at once, else, with the host's evidence checked, a pending miss (back to back
    /// with the pending one on the same CPU: one slow stretch).
    #[inline]
    pub(super) fn late(&mut self, c: &mut LoopCounters, l: &LateCycle) {
        let LateCycle {
            missed,
            period,
            wall,
            cpu,
            steal_at_wake,
            woke_real,
            ended_real,
            ..
        } = *l;
        let real = ended_real.saturating_sub(woke_real);
        if wall <= period {
            // The cycle's work fit in a period: it started too late.
            c.late_start_misses += missed;
        } else if own_share(wall, l.cpu_ns, real) <= period {
            // Its CPU time fit in a period: the host stalled it.
            c.host_stall_misses += missed;
        } else if steal_at_wake.is_some() || self.witness.is_some() {
            // The loop's own, unless the host's evidence says otherwise. The
            // period in real time (the clock may be scaled): period * real / wall.
            let period_real = (period as f64 * real as f64 / wall as f64) as u64;
            let slow = PendingSlow {
                cpu,
                ticks: steal_at_wake,
                count: missed,
                cycle: c.cycles.saturating_sub(1),
                from_ns: woke_real,
                to_ns: ended_real,
                excess_ns: real.saturating_sub(period_real),
                host_stall: false,
            };
            match &mut self.pending_miss {
                // Back to back with the last one: one slow stretch.
                Some(p) if p.cpu == cpu => {
                    p.count += missed;
                    p.cycle = slow.cycle;
                    p.to_ns = ended_real;
                    p.excess_ns = p.excess_ns.max(slow.excess_ns);
                }
                p => *p = Some(slow),
            }
        }
    }

    /// Counts and logs `record`, a cycle over its `budget_ns` on `cpu` over the real
    /// window `from_ns..to_ns`: a host stall if its CPU time fit in the budget; with a
    /// witness checked it waits for the witness (a host stall only for its figure), else
    /// it is the loop's own.
    #[inline]
    pub(super) fn overrun(
        &mut self,
        c: &mut LoopCounters,
        mut record: OverrunRecord,
        cpu: usize,
        (from_ns, to_ns): (RealNs, RealNs),
        budget_ns: u64,
    ) {
        c.cycle_overruns += 1;
        let host_stall = record.cpu_ns <= budget_ns;
        if host_stall {
            c.host_stall_overruns += 1;
        }
        record.cause = if self.witness.is_some() {
            // The loop's own unless its CPU's witness saw the CPU stop (a host stall
            // waits only for the witness's figure).
            let p = PendingSlow {
                cpu,
                ticks: None,
                count: 1,
                cycle: record.cycle,
                from_ns,
                to_ns,
                excess_ns: record.wall_ns - budget_ns,
                host_stall,
            };
            self.queue_overrun(p, &mut c.overrun_log);
            if host_stall {
                OverrunCause::HostStall
            } else {
                OverrunCause::Pending
            }
        } else if host_stall {
            OverrunCause::HostStall
        } else {
            OverrunCause::Own
        };
        c.overrun_log.push(record);
    }

    /// Settles the pending miss and overrun whose evidence is in (see [`Self::judge`]).
    pub(super) fn resolve(&mut self, c: &mut LoopCounters, now_real: RealNs) {
        if let Some(p) = self.pending_miss
            && let Some(cause) = self.judge(&p, now_real)
        {
            match cause {
                SlowCause::Steal => c.steal_misses += p.count,
                SlowCause::VmStall => c.vm_stall_misses += p.count,
                SlowCause::Own => {}
            }
            self.pending_miss = None;
        }
        for k in 0..PENDING_OVERRUNS {
            if let Some(p) = self.pending_overruns[k]
                && let Some(cause) = self.judge(&p, now_real)
            {
                if cause == SlowCause::VmStall && !p.host_stall {
                    c.vm_stall_overruns += p.count;
                }
                let logged = match cause {
                    _ if p.host_stall => OverrunCause::HostStall,
                    SlowCause::VmStall => OverrunCause::VmStall,
                    SlowCause::Steal | SlowCause::Own => OverrunCause::Own,
                };
                let not_run = match self
                    .witness
                    .as_ref()
                    .map(|w| w.not_run(p.cpu, p.from_ns, p.to_ns))
                {
                    Some(Verdict::NotRun(ns)) => Some(ns),
                    _ => None,
                };
                c.overrun_log.settle(p.cycle, logged, not_run);
                self.pending_overruns[k] = None;
            }
        }
    }

    /// The cause of a slow stretch, once the evidence is in (`None`: not yet): steal
    /// if its CPU's count moved; a VM stall if its CPU's witness was not run over its
    /// excess; else the loop's own, once a steal sample taken
    /// [`STEAL_SETTLE_NS`] after it and every witness's wake-up after it are in (or a
    /// second later, whatever arrived).
    fn judge(&self, p: &PendingSlow, now_real: RealNs) -> Option<SlowCause> {
        let steal = p.ticks.and_then(|t| self.steal.as_ref().map(|s| (t, s)));
        if steal.is_some_and(|(t, s)| s.ticks(p.cpu).is_some_and(|now| now > t)) {
            return Some(SlowCause::Steal);
        }
        let witness = self
            .witness
            .as_ref()
            .map_or(Verdict::NoWitness, |w| w.not_run(p.cpu, p.from_ns, p.to_ns));
        if matches!(witness, Verdict::NotRun(ns) if ns >= p.excess_ns) {
            return Some(SlowCause::VmStall);
        }
        let steal_in = steal.is_none_or(|(_, s)| s.sampled_ns() >= p.to_ns + STEAL_SETTLE_NS);
        let witness_in = witness != Verdict::Unsettled;
        (steal_in && witness_in || now_real >= p.to_ns + 1_000_000_000).then_some(SlowCause::Own)
    }

    /// Queues an overrun for the host's evidence. Each waits for its own; with every
    /// slot taken (overruns back to back faster than the witnesses wake), the oldest
    /// is settled without it (own, or a host stall by its CPU time).
    fn queue_overrun(&mut self, p: PendingSlow, log: &mut OverrunLog) {
        let slot = match self.pending_overruns.iter().position(Option::is_none) {
            Some(k) => k,
            None => {
                let k = (0..PENDING_OVERRUNS)
                    .min_by_key(|&k| self.pending_overruns[k].map_or(0, |p| p.cycle))
                    .unwrap_or(0);
                if let Some(old) = self.pending_overruns[k] {
                    let cause = if old.host_stall {
                        OverrunCause::HostStall
                    } else {
                        OverrunCause::Own
                    };
                    log.settle(old.cycle, cause, None);
                }
                k
            }
        };
        self.pending_overruns[slot] = Some(p);
    }
}

/// The part of a cycle's `wall` time (the loop clock's units, wake-up to end) that was
/// the cycle's own work: `wall` scaled by its CPU share (`cpu_ns / wall_ns`, both real
/// time over the same span, so a stall before the cycle's body counts as the host's).
fn own_share(wall: u64, cpu_ns: u64, wall_ns: u64) -> u64 {
    if wall_ns == 0 {
        return wall;
    }
    (wall as f64 * (cpu_ns.min(wall_ns) as f64 / wall_ns as f64)) as u64
}
