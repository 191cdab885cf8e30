//! Injected time. Algorithms never read a clock: the application passes time in. The
//! loop and the simulator read one of these clocks, so the same code runs in real time
//! or faster than real time (`--time-scale`).
//!
//! A [`ScaledClock`] reads `CLOCK_MONOTONIC` (system-wide) and multiplies it by the
//! scale, so two processes started with the same scale agree on the time without
//! sharing an epoch.
//!
//! Two kinds of time meet in the loop and are kept apart by type: [`LoopNs`], a time
//! on a [`Clock`] (scaled), and [`RealNs`], a real `CLOCK_MONOTONIC` or thread CPU
//! reading. Their differences are plain `u64` ns of the same kind; a time leaves the
//! process (messages, MAVLink, reports) as a plain `u64` through `get`.

use std::ops::{Add, AddAssign};
use std::time::Duration;

/// A newtype of ns with its constructor, its plain value and the arithmetic both kinds
/// of time share (`$what` names the kind in the docs).
macro_rules! ns_type {
    ($(#[$doc:meta])* $name:ident, $what:literal) => {
        $(#[$doc])*
        #[repr(transparent)]
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub struct $name(u64);

        impl $name {
            #[doc = concat!("The ", $what, " `ns` (e.g. a message's stamp, an atomic's value).")]
            pub const fn new(ns: u64) -> Self {
                Self(ns)
            }

            /// The time as plain ns, for a message, a link, an atomic or a report.
            pub const fn get(self) -> u64 {
                self.0
            }

            #[doc = concat!("Ns of ", $what, " from `earlier` to `self` (0 if `earlier` is later).")]
            pub const fn saturating_sub(self, earlier: Self) -> u64 {
                self.0.saturating_sub(earlier.0)
            }
        }

        #[doc = concat!("`ns` of ", $what, " later.")]
        impl Add<u64> for $name {
            type Output = Self;
            fn add(self, ns: u64) -> Self {
                Self(self.0 + ns)
            }
        }
    };
}

ns_type!(
    /// A time on the loop's clock ([`Clock`]), ns: scaled by `--time-scale`. Deadlines
    /// and the capture, receive and send stamps of messages are loop times.
    LoopNs,
    "loop time"
);

ns_type!(
    /// A real time, ns: `CLOCK_MONOTONIC` ([`monotonic_ns`]) or a thread's CPU time
    /// ([`thread_cpu_ns`]), whatever the time scale. Work durations, the host's
    /// evidence on slow cycles and the decision's wait are real times.
    RealNs,
    "real time"
);

/// Moves the time `ns` of the loop's clock on.
impl AddAssign<u64> for LoopNs {
    fn add_assign(&mut self, ns: u64) {
        self.0 += ns;
    }
}

/// A source of monotonic loop time.
pub trait Clock: Send + Sync {
    /// Current time. Never decreases.
    fn now(&self) -> LoopNs;

    /// Blocks the calling thread until `deadline` (this clock's time) has passed.
    /// Called only between cycles, never inside one.
    fn sleep_until(&self, deadline: LoopNs);

    /// This clock's seconds per real second (`--time-scale`; 1 unless scaled).
    fn time_scale(&self) -> f64 {
        1.0
    }
}

/// Real `CLOCK_MONOTONIC`, unscaled.
pub fn monotonic_ns() -> RealNs {
    RealNs(clock_ns(libc::CLOCK_MONOTONIC))
}

/// `clock_gettime(clock)` in nanoseconds, for clocks that always exist on Linux.
fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the callers pass CLOCK_MONOTONIC or
    // CLOCK_THREAD_CPUTIME_ID, which always exist on Linux, so the call cannot fail.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// CPU time the calling thread has run (`CLOCK_THREAD_CPUTIME_ID`). Time the thread
/// was preempted, blocked or had its virtual CPU stolen by the hypervisor does not
/// count, so it tells a cycle's own work from the host's stalls.
pub fn thread_cpu_ns() -> RealNs {
    RealNs(clock_ns(libc::CLOCK_THREAD_CPUTIME_ID))
}

/// Page faults the calling thread has taken so far (minor plus major, from
/// `getrusage(RUSAGE_THREAD)`): a real-time cycle should take none.
pub fn thread_page_faults() -> u64 {
    thread_usage().page_faults
}

/// What the calling thread has used so far (`getrusage(RUSAGE_THREAD)`), counts only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ThreadUsage {
    /// Minor plus major page faults.
    pub page_faults: u64,
    /// Voluntary context switches (the thread blocked).
    pub voluntary_switches: u64,
    /// Involuntary context switches (the thread was preempted).
    pub involuntary_switches: u64,
}

impl ThreadUsage {
    /// The counts since `earlier`.
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            page_faults: self.page_faults.saturating_sub(earlier.page_faults),
            voluntary_switches: self
                .voluntary_switches
                .saturating_sub(earlier.voluntary_switches),
            involuntary_switches: self
                .involuntary_switches
                .saturating_sub(earlier.involuntary_switches),
        }
    }
}

/// The calling thread's [`ThreadUsage`] so far (one system call, no allocation).
pub fn thread_usage() -> ThreadUsage {
    // SAFETY: `usage` is a valid, writable rusage (all-zero is a valid value);
    // RUSAGE_THREAD is always available on Linux, so the call cannot fail.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    let count = |v: libc::c_long| u64::try_from(v).unwrap_or(0);
    ThreadUsage {
        page_faults: count(usage.ru_minflt) + count(usage.ru_majflt),
        voluntary_switches: count(usage.ru_nvcsw),
        involuntary_switches: count(usage.ru_nivcsw),
    }
}

/// The real monotonic clock scaled by a factor: `now = monotonic * scale`. Scale 1 is
/// real time; 10 runs ten times faster.
#[derive(Clone, Copy, Debug)]
pub struct ScaledClock {
    scale: f64,
}

/// A time scale outside (0, 1000].
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("time scale {0}: expected a finite value in (0, 1000]")]
pub struct ScaleError(pub f64);

impl ScaledClock {
    /// A clock running `scale` times faster than real time.
    pub fn new(scale: f64) -> Result<Self, ScaleError> {
        if scale.is_finite() && scale > 0.0 && scale <= 1000.0 {
            Ok(Self { scale })
        } else {
            Err(ScaleError(scale))
        }
    }

    /// The real-time clock (scale 1).
    pub fn real_time() -> Self {
        Self { scale: 1.0 }
    }

    /// The scale factor.
    pub fn scale(&self) -> f64 {
        self.scale
    }
}

impl Clock for ScaledClock {
    fn time_scale(&self) -> f64 {
        self.scale
    }

    fn now(&self) -> LoopNs {
        // The one place a real time becomes a loop time.
        let real = monotonic_ns().get();
        if self.scale == 1.0 {
            LoopNs(real)
        } else {
            LoopNs((real as f64 * self.scale) as u64)
        }
    }

    fn sleep_until(&self, deadline: LoopNs) {
        loop {
            let now = self.now();
            if now >= deadline {
                return;
            }
            let real = (deadline.saturating_sub(now) as f64 / self.scale) as u64;
            std::thread::sleep(Duration::from_nanos(real.max(1)));
        }
    }
}

/// A clock that only moves when told to: `sleep_until` jumps to the deadline. For tests
/// and offline replays that run as fast as the CPU allows, deterministically.
#[derive(Debug, Default)]
pub struct ManualClock {
    now: std::sync::atomic::AtomicU64,
}

impl ManualClock {
    /// A clock at `start`.
    pub fn new(start: LoopNs) -> Self {
        Self {
            now: std::sync::atomic::AtomicU64::new(start.0),
        }
    }

    /// Moves the clock forward by `ns`.
    pub fn advance(&self, ns: u64) {
        self.now.fetch_add(ns, std::sync::atomic::Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> LoopNs {
        LoopNs(self.now.load(std::sync::atomic::Ordering::SeqCst))
    }

    fn sleep_until(&self, deadline: LoopNs) {
        self.now
            .fetch_max(deadline.0, std::sync::atomic::Ordering::SeqCst);
    }
}

/// Sets the calling thread's floating-point unit to flush denormal results to zero and
/// to read denormal inputs as zero (x86-64 MXCSR FTZ and DAZ; a no-op elsewhere), as
/// real-time DSP and control code does: a denormal operand costs about a hundred times a
/// normal one, so a network whose activations decay toward zero would take several
/// times its normal step time, unpredictably. Results change only below 1.2e-38.
pub fn flush_denormals_to_zero() {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr/ldmxcsr read and write the calling thread's SSE control and
        // status register; setting FTZ and DAZ is valid on every x86-64 CPU with SSE2
        // (all of them) and changes no other state.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= FTZ | DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly));
        }
    }
}

/// Locks every page mapped now into RAM, faulting each in (`mlockall(MCL_CURRENT)`).
/// Call it once set-up has mapped what the process will use: after it, touching the
/// iceoryx2 sample pools, the stacks or the heap mapped so far takes no page fault in
/// a cycle, and the resident set holds those pages from the start (an observation slot
/// of the shared pool first used an hour in would otherwise add its 3.6 MB then).
/// Returns whether it worked; a refusal (no `CAP_IPC_LOCK` and a low
/// `RLIMIT_MEMLOCK`) is logged, not fatal.
pub fn lock_memory() -> bool {
    // SAFETY: mlockall takes flags only and changes no memory contents.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT) };
    if r != 0 {
        tracing::warn!(
            "mlockall refused ({}): pages may be faulted in (and counted resident) on first use",
            std::io::Error::last_os_error()
        );
    }
    r == 0
}

/// Puts the calling thread under SCHED_FIFO at `priority` (0: leaves it
/// alone). Returns whether it runs real-time; a refusal is logged, not fatal.
pub fn set_realtime_priority(priority: u8) -> bool {
    // SAFETY: pthread_self() is always a valid handle of the calling thread.
    set_thread_realtime_priority(unsafe { libc::pthread_self() }, priority)
}

/// Puts the thread `thread` (a live thread of this process, e.g. from
/// `JoinHandleExt::as_pthread_t`) under SCHED_FIFO at `priority` (0: leaves it alone).
/// Returns whether it runs real-time; a refusal is logged, not fatal.
pub fn set_thread_realtime_priority(thread: libc::pthread_t, priority: u8) -> bool {
    if priority == 0 {
        return false;
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: the caller passes a handle of a thread that has not been joined; `param`
    // is a valid sched_param.
    let r = unsafe { libc::pthread_setschedparam(thread, libc::SCHED_FIFO, &param) };
    if r != 0 {
        tracing::warn!(
            "SCHED_FIFO priority {priority} refused ({}): a thread runs on the normal scheduler",
            std::io::Error::from_raw_os_error(r)
        );
    }
    r == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_clock_reads_the_monotonic_clock_times_its_scale() {
        let c = ScaledClock::new(50.0).unwrap();
        for _ in 0..1000 {
            // Bracketed by the real reads before and after, however long the thread
            // is preempted between them (1 us of slack for the float product).
            let r0 = monotonic_ns().get() as f64 * 50.0;
            let s = c.now().get() as f64;
            let r1 = monotonic_ns().get() as f64 * 50.0;
            assert!(s >= r0 - 1e3 && s <= r1 + 1e3, "{r0} <= {s} <= {r1}");
        }
    }

    #[test]
    fn scaled_sleep_returns_at_or_after_its_deadline_and_not_before_the_real_time() {
        let c = ScaledClock::new(50.0).unwrap();
        let (r0, s0) = (monotonic_ns(), c.now());
        c.sleep_until(s0 + 100_000_000); // 0.1 s of scaled time = 2 ms real
        let slept = monotonic_ns().saturating_sub(r0);
        assert!(c.now() >= s0 + 100_000_000);
        // Only "at least": a loaded machine may oversleep by any amount.
        assert!(slept >= 1_999_000, "slept {slept} ns");
    }

    #[test]
    fn manual_clock_jumps_to_deadlines_and_never_goes_back() {
        let c = ManualClock::new(LoopNs::new(5));
        c.sleep_until(LoopNs::new(100));
        assert_eq!(c.now(), LoopNs::new(100));
        c.sleep_until(LoopNs::new(50));
        assert_eq!(c.now(), LoopNs::new(100));
        c.advance(7);
        assert_eq!(c.now().get(), 107);
    }

    #[test]
    fn loop_times_add_ns_and_subtract_to_saturated_ns() {
        let t = LoopNs::new(1_000);
        assert_eq!((t + 500).get(), 1_500);
        assert_eq!((t + 500).saturating_sub(t), 500);
        assert_eq!(t.saturating_sub(t + 500), 0, "earlier minus later: 0");
        let mut d = t;
        d += 250;
        assert_eq!(d, LoopNs::new(1_250));
        assert!(t < d && d < t + 251);
        assert_eq!(LoopNs::default().get(), 0);
    }

    #[test]
    fn real_times_add_ns_and_subtract_to_saturated_ns() {
        let t = RealNs::new(7);
        assert_eq!((t + 3).get(), 10);
        assert_eq!((t + 3).saturating_sub(t), 3);
        assert_eq!(t.saturating_sub(t + 3), 0, "earlier minus later: 0");
        assert!(t < t + 1);
        let (a, b) = (monotonic_ns(), monotonic_ns());
        assert!(b >= a, "CLOCK_MONOTONIC never goes back");
        let cpu = thread_cpu_ns();
        assert!(thread_cpu_ns() >= cpu);
    }

    #[test]
    fn the_time_types_are_plain_u64s_in_memory() {
        assert_eq!(std::mem::size_of::<LoopNs>(), std::mem::size_of::<u64>());
        assert_eq!(std::mem::align_of::<RealNs>(), std::mem::align_of::<u64>());
    }

    #[test]
    fn bad_scales_are_rejected() {
        for s in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e6] {
            assert!(ScaledClock::new(s).is_err(), "{s}");
        }
    }
}
