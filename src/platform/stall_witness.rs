//! Witness threads that tell a stalled virtual CPU from the loop's own slowness.
//!
//! A host can stop a virtual CPU, or the whole VM, for tens of milliseconds (a
//! host-side page fault, an overcommitted host) without the guest's `/proc/stat` steal
//! count moving ([`crate::platform::steal`] misses those, and its 10 ms tick cannot see shorter
//! ones): the loop's thread is then charged the lost time as CPU time and its cycle
//! looks like its own overrun. An independent observer on the same CPU settles it. One
//! witness thread is pinned to each of the first [`MAX_WITNESSES`] CPUs the process may
//! use; each wakes every [`witness_period`] under SCHED_FIFO at the highest priority, so
//! it preempts the loop (for a few microseconds) whenever it is due, and records each
//! window in which it was due but not run, in a small lock-free ring. If, over a slow
//! cycle, the witness of the loop's own CPU was not run either, that CPU did not run
//! the guest's threads at all: the host (or the guest kernel with preemption off, not
//! the loop's work either) took it. If the loop was merely busy, its witness preempted
//! it on time.
//!
//! Reading a ring is a few dozen atomic loads, done only for a slow cycle, after it.
//! Without SCHED_FIFO (no privilege) the witness could not preempt the loop and any
//! normal thread could delay it, so the witnesses do not start.

use crate::platform::clock::{RealNs, monotonic_ns};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// CPUs given a witness (the first ones the process may run on; a loop on another
/// CPU is not checked).
pub const MAX_WITNESSES: usize = 16;

/// Longest time between a witness's wake-ups (a loop of 250 Hz real time or slower).
pub const MAX_WITNESS_PERIOD: Duration = Duration::from_millis(1);

/// Shortest time between a witness's wake-ups (a loop of 2.5 kHz real time or faster).
pub const MIN_WITNESS_PERIOD: Duration = Duration::from_micros(100);

/// Between a witness's wake-ups, for a loop period of `loop_period` (real time): a
/// quarter of it within [`MIN_WITNESS_PERIOD`, `MAX_WITNESS_PERIOD`]. A wake-up more
/// than half a witness period late is recorded as a gap, so a stall of half a loop
/// period is seen (at 100 Hz: 1 ms, gaps from 1.5 ms; an accelerated 1 ms loop: 250 us,
/// gaps from 375 us, each witness then waking 4,000 times a second).
pub fn witness_period(loop_period: Duration) -> Duration {
    (loop_period / 4).clamp(MIN_WITNESS_PERIOD, MAX_WITNESS_PERIOD)
}

/// Gaps each witness remembers.
const RING: usize = 16;

/// One recorded window of a witness not run ([`RealNs::get`] of monotonic times): `end`
/// is 0 while it is being written.
struct Gap {
    start: AtomicU64,
    end: AtomicU64,
}

/// One witness's published state.
struct Witness {
    cpu: usize,
    /// Monotonic time of its last wake-up ([`RealNs::get`] of [`monotonic_ns`]), 0 before one.
    seen_ns: AtomicU64,
    gaps: [Gap; RING],
    next: AtomicU64,
}

impl Witness {
    fn new(cpu: usize) -> Self {
        Self {
            cpu,
            seen_ns: AtomicU64::new(0),
            gaps: std::array::from_fn(|_| Gap {
                start: AtomicU64::new(0),
                end: AtomicU64::new(0),
            }),
            next: AtomicU64::new(0),
        }
    }

    /// Records that it was not run over `[start, end]` (one writer: its own thread).
    fn record(&self, start: RealNs, end: RealNs) {
        let k = self.next.load(Ordering::Relaxed);
        let gap = &self.gaps[(k % RING as u64) as usize];
        gap.end.store(0, Ordering::SeqCst);
        gap.start.store(start.get(), Ordering::SeqCst);
        gap.end.store(end.get(), Ordering::SeqCst);
        self.next.store(k + 1, Ordering::Release);
    }

    /// The part of `[from, to]` covered by recorded gaps, ns (they never overlap: one
    /// witness records them one after another).
    fn not_run_within(&self, from: RealNs, to: RealNs) -> u64 {
        let mut covered = 0;
        for gap in &self.gaps {
            let end = gap.end.load(Ordering::SeqCst);
            if end == 0 {
                continue;
            }
            let start = gap.start.load(Ordering::SeqCst);
            if gap.end.load(Ordering::SeqCst) != end {
                continue; // rewritten meanwhile: the old gap is gone anyway
            }
            let (start, end) = (RealNs::new(start), RealNs::new(end));
            covered += end.min(to).saturating_sub(start.max(from));
        }
        covered
    }
}

/// The loop's read side: cheap to clone.
#[derive(Clone)]
pub struct WitnessProbe(Arc<[Witness]>);

/// What the witness of a CPU saw over a window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The witness has not woken since the window ended: ask again later.
    Unsettled,
    /// The witness was not run for this long (ns) within the window, all its gaps
    /// together (0: it ran whenever due). A cycle stalled twice needs both.
    NotRun(u64),
    /// No witness runs on that CPU.
    NoWitness,
}

impl WitnessProbe {
    /// How long, within `[from_ns, to_ns]` (monotonic), the witness of `cpu` was not
    /// run although due.
    pub fn not_run(&self, cpu: usize, from_ns: RealNs, to_ns: RealNs) -> Verdict {
        let Some(w) = self.0.iter().find(|w| w.cpu == cpu) else {
            return Verdict::NoWitness;
        };
        if RealNs::new(w.seen_ns.load(Ordering::Acquire)) < to_ns {
            return Verdict::Unsettled;
        }
        Verdict::NotRun(w.not_run_within(from_ns, to_ns))
    }
}

#[cfg(test)]
impl WitnessProbe {
    /// Witnesses on `cpus` that no thread runs, seen up to now: tests record gaps.
    pub(crate) fn manual(cpus: &[usize]) -> Self {
        let now = monotonic_ns();
        let ws: Vec<Witness> = cpus
            .iter()
            .map(|&c| {
                let w = Witness::new(c);
                w.seen_ns.store(now.get(), Ordering::Release);
                w
            })
            .collect();
        Self(ws.into())
    }

    /// Records that the witness of `cpu` was not run over `[start, end]`, seen up to
    /// `seen`.
    pub(crate) fn record(&self, cpu: usize, start: RealNs, end: RealNs, seen: RealNs) {
        for w in self.0.iter().filter(|w| w.cpu == cpu) {
            w.record(start, end);
            w.seen_ns.store(seen.get(), Ordering::Release);
        }
    }
}

/// The witness threads. Dropping it stops them.
pub struct StallWitness {
    stop: Arc<AtomicBool>,
    handles: Vec<JoinHandle<()>>,
    probe: WitnessProbe,
}

impl StallWitness {
    /// Starts a witness on each of the first [`MAX_WITNESSES`] CPUs this process may
    /// run on, under SCHED_FIFO at its highest priority, waking every
    /// [`witness_period`] of `loop_period` (real time). `None` (logged) if a witness
    /// cannot be pinned or made real-time.
    pub fn start(loop_period: Duration) -> Option<Self> {
        let period = witness_period(loop_period);
        let cpus = allowed_cpus();
        // SAFETY: sched_get_priority_max has no preconditions.
        let top = unsafe { libc::sched_get_priority_max(libc::SCHED_FIFO) };
        let priority = u8::try_from(top).unwrap_or(99);
        let witnesses: Arc<[Witness]> = cpus.iter().map(|&c| Witness::new(c)).collect();
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let mut handles = Vec::new();
        for i in 0..witnesses.len() {
            let (stop, witnesses, ready) = (stop.clone(), witnesses.clone(), ready_tx.clone());
            let spawned = std::thread::Builder::new()
                .name(format!("stall-witness-{}", witnesses[i].cpu))
                .spawn(move || {
                    let w = &witnesses[i];
                    let ok =
                        pin_to(w.cpu) && crate::platform::clock::set_realtime_priority(priority);
                    let _ = ready.send(ok);
                    if ok {
                        watch(w, &stop, period);
                    }
                });
            match spawned {
                Ok(h) => handles.push(h),
                Err(e) => tracing::warn!("stall witness thread: {e}"),
            }
        }
        drop(ready_tx);
        let started = handles.len() == witnesses.len()
            && ready_rx.iter().take(handles.len()).filter(|&ok| ok).count() == handles.len();
        let witness = Self {
            stop,
            handles,
            probe: WitnessProbe(witnesses),
        };
        if !started {
            tracing::warn!(
                "stall witnesses not started (pinning or SCHED_FIFO refused): a stalled CPU counts as the loop's own"
            );
            return None; // dropping `witness` stops the ones that run
        }
        tracing::info!(?cpus, ?period, "stall witnesses running");
        Some(witness)
    }

    /// The read side for the loop.
    pub fn probe(&self) -> WitnessProbe {
        self.probe.clone()
    }
}

impl Drop for StallWitness {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// A witness's loop: wake every `period`, record each wake-up more than half a period
/// late.
fn watch(w: &Witness, stop: &AtomicBool, period: Duration) {
    let (period_ns, slack_ns) = (period.as_nanos() as u64, period.as_nanos() as u64 / 2);
    let mut last = monotonic_ns();
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(period);
        let now = monotonic_ns();
        if now > last + period_ns + slack_ns {
            // Due at last + period; not run from then until now.
            w.record(last + period_ns, now);
        }
        w.seen_ns.store(now.get(), Ordering::Release);
        last = now;
    }
}

/// The CPUs the process may run on, at most [`MAX_WITNESSES`].
fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity writes at most
    // size_of::<cpu_set_t>() bytes into it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if r != 0 {
        return Vec::new();
    }
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: `c` is below CPU_SETSIZE, the set's capacity.
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .take(MAX_WITNESSES)
        .collect()
}

/// Pins the calling thread to `cpu`.
fn pin_to(cpu: usize) -> bool {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; `cpu` comes from
    // `allowed_cpus`, below CPU_SETSIZE; pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gaps_of_the_cpus_own_witness_within_the_window_are_summed() {
        let t = monotonic_ns();
        let p = WitnessProbe::manual(&[0, 1]);
        let ms = 1_000_000;
        // CPU 1 not run over [t+10, t+50] ms and [t+60, t+65] ms.
        p.record(1, t + 10 * ms, t + 50 * ms, t + 100 * ms);
        p.record(1, t + 60 * ms, t + 65 * ms, t + 100 * ms);
        assert_eq!(p.not_run(1, t, t + 100 * ms), Verdict::NotRun(45 * ms));
        assert_eq!(
            p.not_run(1, t + 30 * ms, t + 62 * ms),
            Verdict::NotRun(22 * ms),
            "clipped to the window"
        );
        assert_eq!(p.not_run(1, t + 51 * ms, t + 59 * ms), Verdict::NotRun(0));
        assert_eq!(
            p.not_run(0, t, t),
            Verdict::NotRun(0),
            "CPU 0's witness ran whenever due (it woke at `t` or later)"
        );
        assert_eq!(
            p.not_run(0, t, t + 100 * ms),
            Verdict::Unsettled,
            "CPU 0's witness has not woken since"
        );
        assert_eq!(p.not_run(2, t, t), Verdict::NoWitness);
    }

    #[test]
    fn the_witness_period_is_a_quarter_of_the_loop_period_within_bounds() {
        let ms = Duration::from_millis;
        assert_eq!(witness_period(ms(10)), MAX_WITNESS_PERIOD);
        assert_eq!(witness_period(ms(4)), ms(1));
        assert_eq!(witness_period(ms(1)), Duration::from_micros(250));
        assert_eq!(
            witness_period(Duration::from_micros(100)),
            MIN_WITNESS_PERIOD
        );
    }

    #[test]
    fn the_ring_keeps_the_newest_gaps() {
        let p = WitnessProbe::manual(&[0]);
        let t = RealNs::new;
        for k in 0..(RING as u64 + 4) {
            p.record(0, t(10 * k + 1), t(10 * k + 5), t(1_000));
        }
        assert_eq!(p.not_run(0, t(0), t(9)), Verdict::NotRun(0));
        let newest = t(10 * (RING as u64 + 3));
        assert_eq!(p.not_run(0, newest, newest + 10), Verdict::NotRun(4));
    }

    #[test]
    fn witnesses_start_on_this_machine_and_run_whenever_due() {
        let Some(w) = StallWitness::start(Duration::from_millis(1)) else {
            // Needs SCHED_FIFO (root, as in CI); say so rather than pass.
            // SAFETY: geteuid has no preconditions.
            let root = unsafe { libc::geteuid() } == 0;
            assert!(!root, "running as root but the witnesses did not start");
            eprintln!("skipped: the stall witnesses need SCHED_FIFO (root), which this run lacks");
            return;
        };
        let p = w.probe();
        let cpu = allowed_cpus()[0];
        let from = monotonic_ns();
        // Wait (bounded) until the witness woke after `from`.
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        let verdict = loop {
            match p.not_run(cpu, from, from) {
                Verdict::Unsettled if std::time::Instant::now() < deadline => {
                    std::thread::yield_now()
                }
                v => break v,
            }
        };
        assert_eq!(verdict, Verdict::NotRun(0));
    }
}
