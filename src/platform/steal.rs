//! Hypervisor steal time per CPU, so the loop can tell a deadline it missed because
//! the virtual CPU was not running from one it missed by its own work.
//!
//! On a VM the host may deschedule a virtual CPU. Without the kernel's paravirt steal
//! accounting (`CONFIG_PARAVIRT_TIME_ACCOUNTING`, absent on this project's CI VMs) that
//! time is charged to whatever thread was running, as CPU time, so
//! `CLOCK_THREAD_CPUTIME_ID` cannot excuse it. The kernel still counts it per CPU in the
//! `steal` column of `/proc/stat` (in `USER_HZ` ticks, 10 ms), which a monitor thread
//! samples here every 2 ms and publishes through atomics. Reading a sample is one
//! atomic load: the control loop makes no I/O call for it.
//!
//! The tick is coarse: only a stall of 10 ms or more is certain to move the count,
//! which is enough for a missed deadline at 100 Hz, not for a single overrun of the
//! 2 ms cycle budget.

use crate::platform::clock::{RealNs, monotonic_ns};
use std::os::unix::fs::FileExt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// CPUs followed (the rest read as unavailable).
pub const MAX_CPUS: usize = 64;

/// Between samples.
const SAMPLE_PERIOD: Duration = Duration::from_millis(2);

/// What the monitor publishes.
struct Shared {
    /// Steal ticks per CPU; `u64::MAX` until the first sample.
    ticks: [AtomicU64; MAX_CPUS],
    /// Monotonic time of the last sample ([`RealNs::get`] of [`monotonic_ns`]), 0 before one.
    sampled_ns: AtomicU64,
}

/// The loop's read side: cheap to clone, one atomic load per read.
#[derive(Clone)]
pub struct StealProbe(Arc<Shared>);

impl StealProbe {
    /// Steal ticks of `cpu` at the last sample, if it has been sampled.
    pub fn ticks(&self, cpu: usize) -> Option<u64> {
        let t = self.0.ticks.get(cpu)?.load(Ordering::Acquire);
        (t != u64::MAX).then_some(t)
    }

    /// Monotonic time of the last sample (0 before the first).
    pub fn sampled_ns(&self) -> RealNs {
        RealNs::new(self.0.sampled_ns.load(Ordering::Acquire))
    }
}

#[cfg(test)]
impl StealProbe {
    /// A probe no monitor writes, at 0 ticks on every CPU: tests move it.
    pub(crate) fn manual() -> Self {
        Self(Arc::new(Shared {
            ticks: std::array::from_fn(|_| AtomicU64::new(0)),
            sampled_ns: AtomicU64::new(1),
        }))
    }

    /// Adds `ticks` of steal on every CPU, sampled now.
    pub(crate) fn steal_everywhere(&self, ticks: u64) {
        for t in &self.0.ticks {
            t.fetch_add(ticks, Ordering::AcqRel);
        }
        self.0
            .sampled_ns
            .store(monotonic_ns().get(), Ordering::Release);
    }
}

/// The CPU the calling thread runs on (the vDSO's getcpu: no system call).
pub fn current_cpu() -> usize {
    // SAFETY: sched_getcpu has no preconditions.
    let cpu = unsafe { libc::sched_getcpu() };
    usize::try_from(cpu).unwrap_or(usize::MAX)
}

/// The sampling thread. Dropping it stops the thread.
pub struct StealMonitor {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    probe: StealProbe,
}

impl StealMonitor {
    /// Starts sampling `/proc/stat`; `None` (logged) if it cannot be read or has no
    /// per-CPU steal column (not Linux, or a kernel before 2.6.11).
    pub fn start() -> Option<Self> {
        let file = match std::fs::File::open("/proc/stat") {
            Ok(f) => f,
            Err(e) => {
                tracing::warn!("/proc/stat: {e}; missed deadlines are not checked for steal");
                return None;
            }
        };
        let shared = Arc::new(Shared {
            ticks: std::array::from_fn(|_| AtomicU64::new(u64::MAX)),
            sampled_ns: AtomicU64::new(0),
        });
        let mut buf = vec![0u8; 1 << 16];
        if !sample(&file, &mut buf, &shared) {
            tracing::warn!(
                "/proc/stat has no per-CPU steal column; missed deadlines are not checked for steal"
            );
            return None;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let handle = {
            let (stop, shared) = (stop.clone(), shared.clone());
            std::thread::Builder::new()
                .name("steal-monitor".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::sleep(SAMPLE_PERIOD);
                        sample(&file, &mut buf, &shared);
                    }
                })
                .ok()?
        };
        Some(Self {
            stop,
            handle: Some(handle),
            probe: StealProbe(shared),
        })
    }

    /// The read side for the loop.
    pub fn probe(&self) -> StealProbe {
        self.probe.clone()
    }
}

impl Drop for StealMonitor {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Reads `/proc/stat` once into `buf` and publishes every CPU's steal; false if no CPU
/// line had one.
fn sample(file: &std::fs::File, buf: &mut [u8], shared: &Shared) -> bool {
    let mut len = 0;
    // procfs regenerates the file at offset 0; read until it ends or the buffer does.
    while len < buf.len() {
        match file.read_at(&mut buf[len..], len as u64) {
            Ok(0) => break,
            Ok(n) => len += n,
            Err(_) => return false,
        }
    }
    let mut found = false;
    for (cpu, steal) in parse_steal(&buf[..len]) {
        if let Some(slot) = shared.ticks.get(cpu) {
            slot.store(steal, Ordering::Release);
            found = true;
        }
    }
    if found {
        shared
            .sampled_ns
            .store(monotonic_ns().get(), Ordering::Release);
    }
    found
}

/// The (cpu, steal ticks) pairs of the `cpuN` lines of a `/proc/stat` text (the 8th
/// value: user nice system idle iowait irq softirq steal). Malformed lines are skipped.
pub fn parse_steal(stat: &[u8]) -> impl Iterator<Item = (usize, u64)> + '_ {
    stat.split(|&b| b == b'\n').filter_map(|line| {
        let line = std::str::from_utf8(line).ok()?;
        let mut fields = line.split_ascii_whitespace();
        let cpu: usize = fields.next()?.strip_prefix("cpu")?.parse().ok()?;
        fields.nth(7)?.parse().ok().map(|steal| (cpu, steal))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_steal_column_of_each_cpu_line_is_read_and_the_total_line_is_not() {
        let text = b"cpu  8154203 362068 623969 1824225 12797 0 6665 63987 0 0\n\
cpu0 4077101 181034 311984 912112 6398 0 3332 31990 0 0\n\
cpu1 4077102 181034 311985 912113 6399 0 3333 31997 0 0\n\
cpu2 1 2 3\n\
intr 123 0 0\nctxt 999\n";
        let got: Vec<_> = parse_steal(text).collect();
        assert_eq!(got, vec![(0, 31990), (1, 31997)]);
    }

    #[test]
    fn this_machine_reports_steal_for_every_cpu_and_the_monitor_publishes_it() {
        let stat = std::fs::read("/proc/stat").unwrap();
        let cpus = parse_steal(&stat).count();
        assert!(cpus >= 1, "no per-CPU steal in /proc/stat");
        let monitor = StealMonitor::start().expect("monitor");
        let probe = monitor.probe();
        assert!(probe.sampled_ns() > RealNs::default());
        assert!((0..cpus).all(|c| probe.ticks(c).is_some()));
        assert_eq!(probe.ticks(MAX_CPUS), None);
        assert!(current_cpu() < cpus);
    }
}
