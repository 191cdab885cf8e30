//! `active-pose machine`: what this machine allows the policy step and the observation
//! transport, measured on one core. It measures the read bandwidth of one core at
//! working-set sizes from L2 to far beyond the last-level cache, the single-core FMA
//! peak (AVX2/FMA and, where the CPU has it, AVX-512, chosen at run time), a raw
//! iceoryx2 ping-pong with the smallest payload and an Observation-sized one, and our
//! observation publish -> receive path beside it. `benches/side_by_side` turns these
//! into the machine bound of the policy network.

use crate::io::loop_io::IceoryxObservations;
use crate::io::transport::{Transport, topic};
use crate::msg::Observation;
use crate::rt::control_loop::ObservationIo;
use anyhow::Context;
use iceoryx2::prelude::ZeroCopySend;
use std::hint::black_box;
use std::mem::MaybeUninit;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::policy_step::TimeStats;

/// Arguments of `machine`.
#[derive(Debug, clap::Args)]
pub struct MachineArgs {
    /// Working-set sizes of the read-bandwidth test, MiB (the last should be far
    /// beyond the last-level cache: `lscpu` shows it).
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 8.0, 64.0, 2048.0])]
    pub read_mib: Vec<f64>,
    /// Round trips of each iceoryx2 ping-pong and calls of each observation path.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..))]
    pub iterations: u64,
    /// Write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Read bandwidth of one core at one working-set size.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Bandwidth {
    /// Buffer size, bytes.
    pub bytes: usize,
    /// Best of the timed passes, GB/s (1e9 bytes per second).
    pub best_gb_s: f64,
    /// Median of the timed passes, GB/s.
    pub median_gb_s: f64,
    /// Passes timed.
    pub passes: usize,
    /// The summing kernel ("avx2" or "portable").
    pub kernel: &'static str,
}

/// Single-core FMA throughput of one instruction set.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct FmaPeak {
    /// "avx2+fma" or "avx512f".
    pub isa: &'static str,
    /// Best of the timed runs, GFLOP/s (an FMA counts 2 per lane).
    pub best_gflop_s: f64,
    /// Median of the timed runs, GFLOP/s.
    pub median_gflop_s: f64,
}

/// One iceoryx2 or observation-path timing.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TransportTiming {
    /// What was timed.
    pub name: String,
    /// Payload bytes.
    pub payload_bytes: usize,
    /// Per call (one-way figures: half a round trip), ns.
    pub time: TimeStats,
}

/// The `machine` report.
#[derive(Debug, serde::Serialize)]
pub struct MachineReport {
    /// Read bandwidth per working-set size.
    pub read_bandwidth: Vec<Bandwidth>,
    /// FMA peaks, one per instruction set this CPU has.
    pub fma_peak: Vec<FmaPeak>,
    /// Raw iceoryx2 and our observation path.
    pub transport: Vec<TransportTiming>,
}

/// Sums `data` (f32); AVX2 with 8 independent accumulators where the CPU has it.
fn sum(data: &[f32]) -> (f32, &'static str) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked above).
        return (unsafe { sum_avx2(data) }, "avx2");
    }
    let mut acc = [0.0f32; 16];
    let (chunks, rest) = data.as_chunks::<16>();
    for c in chunks {
        for i in 0..16 {
            acc[i] += c[i];
        }
    }
    (
        acc.iter().sum::<f32>() + rest.iter().sum::<f32>(),
        "portable",
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn sum_avx2(data: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let (chunks, rest) = data.as_chunks::<64>();
    let mut acc = [_mm256_setzero_ps(); 8];
    for c in chunks {
        for (j, a) in acc.iter_mut().enumerate() {
            // SAFETY: each chunk holds 64 floats, so 8 x 8 are in bounds.
            let v = unsafe { _mm256_loadu_ps(c.as_ptr().add(8 * j)) };
            *a = _mm256_add_ps(*a, v);
        }
    }
    let mut lanes = [0.0f32; 8];
    let mut total = _mm256_setzero_ps();
    for a in acc {
        total = _mm256_add_ps(total, a);
    }
    // SAFETY: `lanes` has room for 8 floats.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), total) };
    lanes.iter().sum::<f32>() + rest.iter().sum::<f32>()
}

/// Read bandwidth over a buffer of `bytes`: passes are repeated for at least 0.4 s
/// (at least 3 passes), after one untimed pass that brings the buffer in.
fn read_bandwidth(bytes: usize) -> Bandwidth {
    let n = (bytes / 4).max(64);
    let data: Vec<f32> = (0..n).map(|i| (i % 7) as f32).collect();
    let (_, kernel) = sum(&data);
    black_box(sum(black_box(&data)));
    let mut rates = Vec::new();
    let t_start = crate::platform::clock::monotonic_ns();
    while rates.len() < 3
        || crate::platform::clock::monotonic_ns().saturating_sub(t_start) < 400_000_000
    {
        let t0 = crate::platform::clock::monotonic_ns();
        black_box(sum(black_box(&data)));
        let dt = crate::platform::clock::monotonic_ns()
            .saturating_sub(t0)
            .max(1);
        rates.push((n * 4) as f64 / dt as f64);
    }
    rates.sort_by(f64::total_cmp);
    Bandwidth {
        bytes: n * 4,
        best_gb_s: rates[rates.len() - 1],
        median_gb_s: rates[rates.len() / 2],
        passes: rates.len(),
        kernel,
    }
}

/// Independent FMA chains of the peak kernels: 2 ports x 4 cycles of latency, plus
/// margin.
const CHAINS: usize = 12;
/// Inner iterations of one peak run.
const FMA_ITERS: usize = 2_000_000;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_run_avx2(iters: usize, seed: f32) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm256_set1_ps(seed); CHAINS];
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut total = _mm256_setzero_ps();
    for x in acc {
        total = _mm256_add_ps(total, x);
    }
    let mut lanes = [0.0f32; 8];
    // SAFETY: `lanes` has room for 8 floats.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), total) };
    lanes.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_run_avx512(iters: usize, seed: f32) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_set1_ps(seed); CHAINS];
    let a = _mm512_set1_ps(0.999_999);
    let b = _mm512_set1_ps(1e-7);
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut total = _mm512_setzero_ps();
    for x in acc {
        total = _mm512_add_ps(total, x);
    }
    _mm512_reduce_add_ps(total)
}

/// FMA peaks of the instruction sets this CPU has: 9 timed runs each (after one
/// untimed), each `FMA_ITERS x CHAINS` vector FMAs.
pub(crate) fn fma_peaks() -> Vec<FmaPeak> {
    let mut out = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        type Run = fn(usize, f32) -> f32;
        let mut kernels: Vec<(&'static str, usize, Run)> = Vec::new();
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            kernels.push(("avx2+fma", 8, |n, s| unsafe { fma_run_avx2(n, s) }));
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked above).
            kernels.push(("avx512f", 16, |n, s| unsafe { fma_run_avx512(n, s) }));
        }
        for (isa, lanes, run) in kernels {
            black_box(run(FMA_ITERS / 4, 1.0));
            let mut rates: Vec<f64> = (0..9)
                .map(|k| {
                    let t0 = crate::platform::clock::monotonic_ns();
                    black_box(run(black_box(FMA_ITERS), k as f32));
                    let dt = crate::platform::clock::monotonic_ns()
                        .saturating_sub(t0)
                        .max(1);
                    (FMA_ITERS * CHAINS * lanes * 2) as f64 / dt as f64
                })
                .collect();
            rates.sort_by(f64::total_cmp);
            out.push(FmaPeak {
                isa,
                best_gflop_s: rates[rates.len() - 1],
                median_gflop_s: rates[rates.len() / 2],
            });
        }
    }
    out
}

/// The smallest payload of the raw ping-pong: a sequence number.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::bench::Ping")]
struct Ping {
    seq: u64,
}

/// Bytes of [`Blob`] after its sequence number: an Observation's size in all.
const BLOB_LEN: usize = std::mem::size_of::<Observation>() - 8;

/// An Observation-sized payload: a sequence number and bytes that are written only in
/// the "written" variant (zero-copy transfer does not touch them).
#[derive(ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::bench::Blob")]
struct Blob {
    seq: u64,
    bytes: [MaybeUninit<u8>; BLOB_LEN],
}

impl std::fmt::Debug for Blob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Blob").field("seq", &self.seq).finish()
    }
}

/// A payload the ping-pong can stamp with a sequence number in an uninitialised loan.
trait Stamped: std::fmt::Debug + ZeroCopySend + Sized + 'static {
    /// Writes `seq` (and, if `fill`, every other byte) into `slot`, leaving it fully
    /// initialised.
    fn stamp(slot: &mut MaybeUninit<Self>, seq: u64, fill: bool);
    /// The sequence number.
    fn seq(&self) -> u64;
}

impl Stamped for Ping {
    fn stamp(slot: &mut MaybeUninit<Self>, seq: u64, _fill: bool) {
        slot.write(Ping { seq });
    }
    fn seq(&self) -> u64 {
        self.seq
    }
}

impl Stamped for Blob {
    fn stamp(slot: &mut MaybeUninit<Self>, seq: u64, fill: bool) {
        let p = slot.as_mut_ptr();
        // SAFETY: `p` points to a writable Blob-sized slot; `bytes` is MaybeUninit, so
        // writing `seq` initialises the whole value.
        unsafe {
            std::ptr::addr_of_mut!((*p).seq).write(seq);
            if fill {
                std::ptr::addr_of_mut!((*p).bytes).write_bytes(seq as u8, 1);
            }
        }
    }
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// Sends `seq` (stamped, optionally filled) on `publisher`.
fn send<T: Stamped>(
    publisher: &iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, T, ()>,
    seq: u64,
    fill: bool,
) -> anyhow::Result<()> {
    let mut sample = publisher
        .loan_uninit()
        .map_err(|e| anyhow::anyhow!("iceoryx2 loan: {e:?}"))?;
    T::stamp(sample.payload_mut(), seq, fill);
    // SAFETY: `stamp` initialised the payload.
    unsafe { sample.assume_init() }
        .send()
        .map_err(|e| anyhow::anyhow!("iceoryx2 send: {e:?}"))?;
    Ok(())
}

/// Waiting in the ping-pong: spin for a while, then yield the core (on a shared
/// machine a spinning thread would otherwise hold the core its peer needs).
fn backoff(idle: &mut u32) {
    *idle = idle.saturating_add(1);
    if *idle < 2000 {
        std::hint::spin_loop();
    } else {
        std::thread::yield_now();
    }
}

/// Raw iceoryx2 ping-pong between this thread and a second one, both polling:
/// `iterations` round trips after 20 untimed ones; the figure is half a round trip.
fn ping_pong<T: Stamped>(prefix: &str, iterations: u64, fill: bool) -> anyhow::Result<TimeStats> {
    let t = Transport::new(prefix, "ping")?;
    let ping = t.publisher::<T>("ping")?;
    let pong = t.subscriber::<T>("pong")?;
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));
    let echo = {
        let (prefix, stop, ready) = (prefix.to_string(), stop.clone(), ready.clone());
        std::thread::spawn(move || -> anyhow::Result<()> {
            let t = Transport::new(&prefix, "pong")?;
            let ping = t.subscriber::<T>("ping")?;
            let pong = t.publisher::<T>("pong")?;
            ready.store(true, Ordering::Release);
            let mut idle = 0u32;
            while !stop.load(Ordering::Acquire) {
                match ping.receive() {
                    Ok(Some(sample)) => {
                        idle = 0;
                        send(&pong, sample.payload().seq(), fill)?;
                    }
                    Ok(None) => backoff(&mut idle),
                    Err(e) => anyhow::bail!("iceoryx2 receive: {e:?}"),
                }
            }
            Ok(())
        })
    };
    while !ready.load(Ordering::Acquire) {
        std::thread::yield_now();
    }
    let mut samples = Vec::with_capacity(iterations as usize);
    let deadline = crate::platform::clock::monotonic_ns() + 60_000_000_000;
    let mut result = Ok(());
    for seq in 1..=iterations + 20 {
        let t0 = crate::platform::clock::monotonic_ns();
        if let Err(e) = send(&ping, seq, fill) {
            result = Err(e);
            break;
        }
        let mut idle = 0u32;
        loop {
            match pong.receive() {
                Ok(Some(s)) if s.payload().seq() == seq => break,
                Ok(_) if crate::platform::clock::monotonic_ns() > deadline => {
                    result = Err(anyhow::anyhow!("ping-pong timed out"));
                    break;
                }
                Ok(_) => backoff(&mut idle),
                Err(e) => {
                    result = Err(anyhow::anyhow!("iceoryx2 receive: {e:?}"));
                    break;
                }
            }
        }
        if result.is_err() {
            break;
        }
        if seq > 20 {
            samples.push(crate::platform::clock::monotonic_ns().saturating_sub(t0) / 2);
        }
    }
    stop.store(true, Ordering::Release);
    let echoed = echo
        .join()
        .map_err(|_| anyhow::anyhow!("the echo thread panicked"))?;
    result?;
    echoed?;
    Ok(TimeStats::of(&mut samples))
}

/// Times `f` `n` times after 20 untimed calls.
fn time_calls(n: u64, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<TimeStats> {
    for _ in 0..20 {
        f()?;
    }
    let mut samples = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let t0 = crate::platform::clock::monotonic_ns();
        f()?;
        samples.push(crate::platform::clock::monotonic_ns().saturating_sub(t0));
    }
    Ok(TimeStats::of(&mut samples))
}

/// Raw iceoryx2 send + receive on one thread (no second thread to wake), then our
/// observation path: the publish the camera does (`Observation::init_in_place` in the
/// loaned sample, the detections copied in) and the loop's receive and validation
/// (`IceoryxObservations`), as `cargo bench --bench loop_stages` times it.
fn same_thread(prefix: &str, iterations: u64) -> anyhow::Result<Vec<TransportTiming>> {
    let t = Transport::new(prefix, "same-thread")?;
    let mut out = Vec::new();
    for fill in [false, true] {
        let publisher = t.publisher::<Blob>("blob")?;
        let subscriber = t.subscriber::<Blob>("blob")?;
        let mut seq = 0u64;
        let time = time_calls(iterations, || {
            seq += 1;
            send(&publisher, seq, fill)?;
            let s = subscriber
                .receive()
                .map_err(|e| anyhow::anyhow!("iceoryx2 receive: {e:?}"))?
                .context("the sample just sent did not arrive")?;
            black_box(s.payload().seq);
            Ok(())
        })?;
        out.push(TransportTiming {
            name: format!(
                "raw send + receive, same thread, payload {}",
                if fill { "written" } else { "untouched" }
            ),
            payload_bytes: std::mem::size_of::<Blob>(),
            time,
        });
    }
    let rig = crate::algo::rig::Rig::panoptic_hd();
    let publisher = t.publisher::<Observation>(topic::OBSERVATION)?;
    let mut observations = IceoryxObservations::new(&t)?;
    let time = time_calls(iterations, || {
        let mut sample = publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("iceoryx2 loan: {e:?}"))?;
        let obs = Observation::init_in_place(sample.payload_mut());
        obs.people = 1;
        obs.camera_index = 16;
        // SAFETY: init_in_place initialised the whole payload.
        unsafe { sample.assume_init() }
            .send()
            .map_err(|e| anyhow::anyhow!("iceoryx2 send: {e:?}"))?;
        anyhow::ensure!(observations.receive(), "the observation did not arrive");
        black_box(observations.current().map(|o| o.validate(rig.len())));
        Ok(())
    })?;
    out.push(TransportTiming {
        name: "ours: observation publish (init_in_place) + receive + validate".into(),
        payload_bytes: std::mem::size_of::<Observation>(),
        time,
    });
    let time = time_calls(iterations, || {
        black_box(observations.receive());
        black_box(observations.current().map(|o| o.validate(rig.len())));
        Ok(())
    })?;
    out.push(TransportTiming {
        name: "ours: observation receive + validate (nothing new)".into(),
        payload_bytes: std::mem::size_of::<Observation>(),
        time,
    });
    Ok(out)
}

/// Runs `machine`.
pub fn run(args: &MachineArgs) -> anyhow::Result<()> {
    let mut bandwidths = Vec::new();
    for mib in &args.read_mib {
        anyhow::ensure!(
            mib.is_finite() && *mib > 0.0 && *mib <= 16384.0,
            "--read-mib {mib}: must be in (0, 16384]"
        );
        let b = read_bandwidth((mib * 1048576.0) as usize);
        println!(
            "read bandwidth {:>9.1} MiB: best {:6.1} GB/s, median {:6.1} GB/s ({} passes, {})",
            b.bytes as f64 / 1048576.0,
            b.best_gb_s,
            b.median_gb_s,
            b.passes,
            b.kernel
        );
        bandwidths.push(b);
    }
    let fma_peak = fma_peaks();
    for p in &fma_peak {
        println!(
            "FMA peak {:<9} best {:6.1} GFLOP/s, median {:6.1} GFLOP/s",
            p.isa, p.best_gflop_s, p.median_gflop_s
        );
    }
    let prefix = format!("ap-machine-{}", std::process::id());
    let n = args.iterations;
    let mut transport = vec![
        TransportTiming {
            name: "raw ping-pong one-way (half round trip), 2 threads".into(),
            payload_bytes: std::mem::size_of::<Ping>(),
            time: ping_pong::<Ping>(&format!("{prefix}-small"), n, false)?,
        },
        TransportTiming {
            name: "raw ping-pong one-way, 2 threads, payload untouched".into(),
            payload_bytes: std::mem::size_of::<Blob>(),
            time: ping_pong::<Blob>(&format!("{prefix}-blob"), n, false)?,
        },
        TransportTiming {
            name: "raw ping-pong one-way, 2 threads, payload written".into(),
            payload_bytes: std::mem::size_of::<Blob>(),
            time: ping_pong::<Blob>(&format!("{prefix}-blobw"), n, true)?,
        },
    ];
    transport.extend(same_thread(&format!("{prefix}-same"), n)?);
    for t in &transport {
        println!(
            "{:<66} {:>8} B: median {:8.2} us, p10 {:8.2} us, min {:8.2} us",
            t.name,
            t.payload_bytes,
            t.time.median_ns / 1e3,
            t.time.p10_ns / 1e3,
            t.time.min_ns / 1e3
        );
    }
    let report = MachineReport {
        read_bandwidth: bandwidths,
        fma_peak,
        transport,
    };
    if let Some(path) = &args.json {
        crate::app::outputs::write_json(path, &report)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sum_matches_a_plain_sum() {
        let data: Vec<f32> = (0..1000).map(|i| (i % 5) as f32).collect();
        let plain: f32 = data.iter().sum();
        assert_eq!(sum(&data).0, plain);
    }

    #[test]
    fn blob_is_observation_sized() {
        assert_eq!(
            std::mem::size_of::<Blob>(),
            std::mem::size_of::<Observation>()
        );
    }
}
