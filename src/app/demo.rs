//! `active-pose demo`: the main job on the built-in world. Starts `firmware-sim` as a
//! child process (the vehicle over MAVLink on loopback, the camera over iceoryx2), runs
//! the controller against it exactly as against real hardware, scores every
//! active-view against the simulator's ground truth, and writes a report and plots.

use crate::algo::rig::Rig;
use crate::algo::scoring::{ActiveViewScore, score};
use crate::app::config::{ControllerConfig, PolicyKind, VehicleKind};
use crate::app::flight::{connect, fly};
use crate::io::mavlink::LinkConfig;
use crate::io::plot::{LineChart, Series};
use crate::io::transport::{Transport, topic};
use crate::msg::{FusedEstimate, GroundTruth, StageTimings};
use crate::platform::clock::ScaledClock;
use crate::rt::control_loop::LoopCounters;
use crate::sim::virtual_camera::ClockMode;
use crate::sim::world::{SceneKind, Split};
use anyhow::{Context, bail};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Arguments of `active-pose demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Vehicle carrying the camera.
    #[arg(long, value_enum, default_value_t = VehicleKind::Gimbal)]
    pub mode: VehicleKind,
    /// The synthetic scene.
    #[command(flatten)]
    pub world: crate::app::SceneArgs,
    /// Clock speed-up of both processes (1 = real time).
    #[arg(long, default_value_t = 4.0)]
    pub time_scale: f64,
    /// Time-freeze (the scene waits while the camera moves) or real time.
    #[arg(long, value_enum, default_value_t = ClockMode::TimeFreeze)]
    pub clock: ClockMode,
    /// Viewpoint policy: the shipped Pose-DRL agent or a baseline.
    #[arg(long, value_enum, default_value_t = PolicyKind::PoseDrl)]
    pub policy: PolicyKind,
    /// Pose-DRL weights (for `--policy pose-drl`): the shipped multi-target policy by
    /// default, which estimates everyone in the scene.
    #[arg(long, default_value = "models/pose-drl-m.safetensors")]
    pub weights: PathBuf,
    /// Views per active-view for the fixed-k policies.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub views: u32,
    /// Active-views to run (one active-sequence of the paper is 10).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=100000))]
    pub active_views: u32,
    /// Controller config (default: built-in defaults, as in config/gimbal.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Replay this Panoptic replay store (the directory with store.toml; see `store
    /// export`) instead of the synthetic scene: firmware-sim serves the stored view of
    /// the physical camera nearest to the vehicle's camera.
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Output folder for report.json and the plots.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Print the report as JSON on stdout instead of the per-active-view lines.
    #[arg(long)]
    pub json: bool,
}

/// Kills and reaps the simulator when the demo ends, however it ends.
struct ChildGuard(Option<Child>);

impl ChildGuard {
    /// Asks the child to stop (SIGTERM), waits up to `grace`, then kills it.
    fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        let mut child = self.0.take()?;
        // SAFETY: kill(2) with a pid we own and a valid signal number.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = child.kill();
        child.wait().ok()
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(2));
    }
}

/// One scored active-view for the report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ActiveViewRecord {
    /// Active-view index.
    pub index: u64,
    /// Scene frame (time-freeze) it was taken of.
    pub frame: u64,
    /// Scene time, s.
    pub scene_time_s: f64,
    /// Views fused.
    pub views: u32,
    /// Rig cameras visited, in order.
    pub cameras: Vec<i32>,
    /// (azimuth, elevation) of each view, degrees.
    pub angles_deg: Vec<[f32; 2]>,
    /// Score against ground truth.
    pub score: Option<ActiveViewScore>,
    /// Time spent travelling between views, s of scaled clock.
    pub travel_s: f64,
    /// Cycle work p99 over the cycles so far, us.
    pub cycle_p99_us: f64,
}

/// The whole demo report (`report.json`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoReport {
    /// Vehicle kind.
    pub mode: VehicleKind,
    /// Scene kind.
    pub scene: SceneKind,
    /// Scene index.
    pub seed: u32,
    /// Seed stream.
    pub split: Split,
    /// Clock mode.
    pub clock: ClockMode,
    /// Time scale.
    pub time_scale: f64,
    /// Policy name.
    pub policy: String,
    /// The observation publisher monitor's findings.
    pub observation_publisher: crate::io::loop_io::PublisherStatus,
    /// The iceoryx2 service prefix the run used (removed at exit).
    pub prefix: String,
    /// Whether the loop thread ran under SCHED_FIFO.
    pub realtime: bool,
    /// The controller's MAVLink counters at the end (drops and signature rejections).
    pub mavlink: crate::io::mavlink::LinkCounters,
    /// Drone only: offboard losses and re-entries in flight.
    pub offboard: Option<crate::io::loop_io::OffboardCounters>,
    /// Loop counters at the end.
    pub counters: LoopCounters,
    /// Mean fused error over scored active-views, mm.
    pub mean_error_mm: f64,
    /// Mean views per active-view.
    pub mean_views: f64,
    /// Mean travel time per active-view, s (scaled clock).
    pub mean_travel_s: f64,
    /// Cycle work percentiles, us: p50, p90, p99, p99.9, max.
    pub cycle_us: [f64; 5],
    /// Stage timings received by the recorder.
    pub timings_received: usize,
    /// Per-stage and whole-cycle work against the `[loop]` budgets.
    pub budget_table: Vec<crate::rt::latency::BudgetRow>,
    /// The cycle with the most work, stage by stage.
    pub worst_cycle: Option<crate::rt::latency::WorstCycle>,
    /// Frame capture to setpoint read by the vehicle, stage by stage, real time, over
    /// the cycles that took an observation in.
    pub end_to_end_table: Vec<crate::rt::latency::BudgetRow>,
    /// Of those cycles, how many setpoints were matched with their read in the
    /// simulator's record (by MAVLink sequence number).
    pub end_to_end_matched: usize,
    /// Setpoints refused by the controller before sending.
    pub setpoints_refused: u64,
    /// The simulator's own summary line (setpoints received, limit violations).
    pub simulator: String,
    /// What the evaluator counted over every active-view (the means above are over
    /// these), also those beyond the records kept.
    pub evaluated: EvaluatorTotals,
    /// Every active-view (in a long run, the first ones: see `evaluated`).
    pub active_views: Vec<ActiveViewRecord>,
}

/// What the evaluator thread collected.
struct Collected {
    records: Vec<ActiveViewRecord>,
    stages: crate::rt::latency::StageHistograms,
    end_to_end: Vec<crate::rt::latency::EndToEndSample>,
    totals: EvaluatorTotals,
}

/// Counts over every fused estimate the evaluator received, also those beyond the
/// records it keeps ([`SessionOptions::keep_records`]).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct EvaluatorTotals {
    /// Fused estimates received and matched with their ground truth.
    pub active_views: u64,
    /// Of those, the ones that produced a score (an estimate of someone in the scene).
    pub scored: u64,
    /// Fused estimates whose ground truth never arrived (not scored).
    pub without_truth: u64,
    /// Sum of the scored errors, mm.
    pub error_sum_mm: f64,
    /// Sum of the views fused.
    pub views_sum: u64,
    /// Sum of the travel times, s (scaled clock).
    pub travel_sum_s: f64,
    /// Scene time of the last active-view received, s.
    pub last_scene_time_s: f64,
}

/// Subscribes to fused estimates, ground truth and timings; scores and prints each
/// active-view as it arrives. Runs until `stop` is set (then drains). Keeps at most
/// `keep.0` active-view records and `keep.1` end-to-end samples (the first ones); the
/// totals count them all.
fn evaluator(
    prefix: String,
    budgets: crate::rt::control_loop::LoopConfig,
    stop: Arc<AtomicBool>,
    print: bool,
    keep: (usize, usize),
    ready: std::sync::mpsc::Sender<anyhow::Result<()>>,
) -> Collected {
    let mut out = Collected {
        records: Vec::new(),
        stages: crate::rt::latency::StageHistograms::new(),
        end_to_end: Vec::new(),
        totals: EvaluatorTotals::default(),
    };
    let ports = (|| -> anyhow::Result<_> {
        let t = Transport::new(&prefix, "evaluator")?;
        let fused = t.subscriber::<FusedEstimate>(topic::FUSED_ESTIMATE)?;
        let truth = t.subscriber::<GroundTruth>(topic::GROUND_TRUTH)?;
        let timings = t.subscriber::<StageTimings>(topic::STAGE_TIMINGS)?;
        Ok((t, fused, truth, timings))
    })();
    let (_t, fused, truth, timings) = match ports {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return out;
        }
    };
    // The newest TRUTHS ground truths, in a ring written in full here, so that its
    // memory is resident from the start and a long run's footprint stays flat.
    const TRUTHS: usize = 256;
    let mut truths = vec![GroundTruth::empty(); TRUTHS];
    let mut truths_received = 0usize;
    let mut pending: Vec<FusedEstimate> = Vec::with_capacity(16);
    loop {
        let stopping = stop.load(Ordering::Acquire);
        while let Ok(Some(s)) = timings.receive() {
            let t = s.payload();
            out.stages.record(t, &budgets);
            if out.end_to_end.len() < keep.1 {
                out.end_to_end
                    .extend(crate::rt::latency::EndToEndSample::of(t));
            }
        }
        while let Ok(Some(s)) = truth.receive() {
            truths[truths_received % TRUTHS] = *s.payload();
            truths_received += 1;
        }
        while let Ok(Some(s)) = fused.receive() {
            pending.push(*s.payload());
        }
        pending.retain(|f| {
            // Newest first, over the slots written so far.
            let newest = (0..truths_received.min(TRUTHS))
                .map(|k| &truths[(truths_received - 1 - k) % TRUTHS])
                .find(|g| g.frame == f.frame);
            let Some(gt) = newest else {
                if stopping {
                    out.totals.without_truth += 1;
                }
                return !stopping;
            };
            let rec = ActiveViewRecord {
                index: f.active_view,
                frame: f.frame,
                scene_time_s: gt.scene_time_s,
                views: f.views,
                cameras: f.view_cameras[..f.views as usize].to_vec(),
                angles_deg: f.view_angles[..f.views as usize].iter().map(|a| [a[0].to_degrees(), a[1].to_degrees()]).collect(),
                score: score(f, gt),
                travel_s: f.travel_ns as f64 * 1e-9,
                cycle_p99_us: out.stages.cycle_quantile_us(0.99),
            };
            if print {
                println!(
                    "active-view {:3}  t = {:6.2} s  views {:2} {:?}  error {:6.1} mm  travel {:5.2} s  cycle p99 {:6.1} us",
                    rec.index,
                    rec.scene_time_s,
                    rec.views,
                    rec.cameras,
                    rec.score.map_or(f64::NAN, |s| s.error_mm),
                    rec.travel_s,
                    rec.cycle_p99_us
                );
            }
            let t = &mut out.totals;
            t.active_views += 1;
            t.views_sum += u64::from(rec.views);
            t.travel_sum_s += rec.travel_s;
            t.last_scene_time_s = rec.scene_time_s;
            if let Some(sc) = rec.score {
                t.scored += 1;
                t.error_sum_mm += sc.error_mm;
            }
            if out.records.len() < keep.0 {
                out.records.push(rec);
            }
            false
        });
        if stopping {
            out.records.sort_by_key(|r| r.index);
            return out;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The vehicle's reads of frames from `system` in firmware-sim's record: (MAVLink
/// sequence number, time read). An unreadable record gives none (the end-to-end table
/// then has no vehicle rows; the simulator's log says why).
fn vehicle_reads(record: &Path, system: u32) -> Vec<crate::rt::latency::VehicleRead> {
    #[derive(serde::Deserialize)]
    struct Read {
        sequence: u8,
        received_ns: u64,
        from_system: u32,
    }
    #[derive(serde::Deserialize)]
    struct Record {
        setpoints: Vec<Read>,
    }
    let parsed = std::fs::read(record)
        .map_err(anyhow::Error::from)
        .and_then(|b| Ok(serde_json::from_slice::<Record>(&b)?));
    match parsed {
        Ok(r) => r
            .setpoints
            .into_iter()
            .filter(|s| s.from_system == system)
            .map(|s| (s.sequence, s.received_ns))
            .collect(),
        Err(e) => {
            tracing::warn!("reading {}: {e}", record.display());
            Vec::new()
        }
    }
}

fn free_udp_port() -> anyhow::Result<u16> {
    let s =
        std::net::UdpSocket::bind("127.0.0.1:0").context("finding a free UDP port on loopback")?;
    Ok(s.local_addr()?.port())
}

fn firmware_sim_path() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the active-pose executable")?;
    let sim = exe.with_file_name("firmware-sim");
    if !sim.is_file() {
        bail!(
            "firmware-sim not found next to {} (build it: cargo build --release --workspace)",
            exe.display()
        );
    }
    Ok(sim)
}

/// The simulator config shipped in `config/`: looked up in the working directory, then
/// in the source tree the binary was built from.
pub(crate) fn sim_config(name: &str) -> anyhow::Result<PathBuf> {
    let local = Path::new("config").join(name);
    if local.is_file() {
        return Ok(local);
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name);
    if built.is_file() {
        return Ok(built);
    }
    bail!(
        "simulator config {name} not found in ./config or {}",
        built.display()
    )
}

/// When a session stops.
#[derive(Clone, Copy, Debug)]
pub enum StopAt {
    /// After this many active-views.
    ActiveViews(u64),
    /// After this many loop cycles.
    Cycles(u64),
    /// After this much time of the loop's (scaled) clock since the loop started, ns.
    ClockTime(u64),
}

/// How a session runs, beyond the demo's arguments (see [`fly_session_with`]).
pub struct SessionOptions {
    /// When the loop stops.
    pub stop_at: StopAt,
    /// Print a line per active-view as it finishes.
    pub print: bool,
    /// Most active-view records kept for the report (the first ones; the totals count
    /// every one). A long run keeps few, so that the evaluator does not grow.
    pub keep_records: usize,
    /// Most end-to-end samples kept (one per cycle that took an observation in).
    pub keep_end_to_end: usize,
    /// The simulator config to start firmware-sim with instead of the shipped one.
    pub sim_config: Option<PathBuf>,
    /// Where the session reports how far it is, for a thread outside the loop.
    pub progress: Option<Arc<SessionProgress>>,
}

impl SessionOptions {
    /// The demo's options: stop at `stop_at`, keep everything.
    pub fn new(stop_at: StopAt, print: bool) -> Self {
        Self {
            stop_at,
            print,
            keep_records: usize::MAX,
            keep_end_to_end: usize::MAX,
            sim_config: None,
            progress: None,
        }
    }
}

/// How far a running session is, written by the loop thread between cycles (relaxed
/// atomic stores: no lock, no allocation) and read by any other thread.
#[derive(Debug, Default)]
pub struct SessionProgress {
    /// firmware-sim's process id (0 until it started).
    pub sim_pid: std::sync::atomic::AtomicU32,
    /// Time of the loop's clock since the loop started, ns.
    pub clock_ns: std::sync::atomic::AtomicU64,
    /// Loop cycles run.
    pub cycles: std::sync::atomic::AtomicU64,
    /// Active-views finished.
    pub active_views: std::sync::atomic::AtomicU64,
    /// Set when the loop started (after the start-up handshake).
    pub flying: AtomicBool,
    /// Set when the stop condition held: the loop has run its last cycle.
    pub finished: AtomicBool,
}

/// A finished session: the report, the histograms behind its budget table, and
/// whether Ctrl-C ended it.
pub struct Session {
    /// The report.
    pub report: DemoReport,
    /// The loop's stage histograms.
    pub stages: crate::rt::latency::StageHistograms,
    /// Wall time of the flight, s.
    pub wall_s: f64,
    /// Whether Ctrl-C stopped it early.
    pub interrupted: bool,
}

/// Runs the demo.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let session = fly_session(
        args,
        StopAt::ActiveViews(u64::from(args.active_views)),
        !args.json,
    )?;
    let report = &session.report;
    let counters = report.counters;
    let rig = Rig::panoptic_hd();
    write_outputs(report, &rig, &args.out)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        println!(
            "summary: {} active-views, mean error {:.1} mm, {:.1} views, travel {:.2} s per active-view; cycle work p50 {:.1} us p99 {:.1} us max {:.1} us; overruns {} ({} host stalls, {} VM stalls), missed deadlines {} ({} late starts, {} host stalls, {} steal, {} VM stalls), frames in motion ignored {}, invalid observations {}; {:.1} s wall",
            report.active_views.len(),
            report.mean_error_mm,
            report.mean_views,
            report.mean_travel_s,
            report.cycle_us[0],
            report.cycle_us[2],
            report.cycle_us[4],
            counters.cycle_overruns,
            counters.host_stall_overruns,
            counters.vm_stall_overruns,
            counters.missed_deadlines,
            counters.late_start_misses,
            counters.host_stall_misses,
            counters.steal_misses,
            counters.vm_stall_misses,
            counters.frames_in_motion,
            counters.invalid_observations,
            session.wall_s
        );
        print!(
            "loop work against the [loop] budgets:\n{}",
            crate::rt::latency::format_table(&report.budget_table)
        );
        print!(
            "end to end, frame capture to setpoint read by the vehicle ({} of {} setpoints matched):\n{}",
            report.end_to_end_matched,
            report.end_to_end_table.get(1).map_or(0, |r| r.count),
            crate::rt::latency::format_table(&report.end_to_end_table)
        );
        println!("simulator: {}", report.simulator);
        println!(
            "wrote {}/{{report.json, path.svg, error.svg, latency.svg}}",
            args.out.display()
        );
    }
    if session.interrupted {
        bail!(
            "interrupted after {} active-views (cleaned up)",
            report.active_views.len()
        );
    }
    Ok(())
}

/// Starts firmware-sim, flies the controller against it until `stop_at` (or Ctrl-C),
/// shuts everything down and scores every active-view. `print` prints a line per
/// active-view as it finishes.
pub fn fly_session(args: &DemoArgs, stop_at: StopAt, print: bool) -> anyhow::Result<Session> {
    fly_session_with(args, &SessionOptions::new(stop_at, print))
}

/// [`fly_session`] with the options a long run needs: bounded records, another
/// simulator config, progress for a thread outside the loop.
pub fn fly_session_with(args: &DemoArgs, opts: &SessionOptions) -> anyhow::Result<Session> {
    let (stop_at, print) = (opts.stop_at, opts.print);
    let mut cfg = match &args.config {
        Some(p) => ControllerConfig::load(p)?,
        None => ControllerConfig::default(),
    };
    cfg.policy.kind = args.policy;
    cfg.policy.weights = Some(args.weights.clone());
    // `--mode` picks the vehicle; the simulator is ours, so the demo may switch it to
    // offboard, and back to it after a failsafe Hold (a real vehicle only does so when
    // its config says allow_offboard and reenter_offboard).
    cfg.motion.vehicle = args.mode;
    cfg.motion.allow_offboard = true;
    cfg.motion.reenter_offboard = true;
    cfg.policy.views = args.views as usize;
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("demo settings: {e}"))?;
    if let Some(dir) = &args.store {
        // Checked here too, so a bad store is reported before anything starts.
        let store = crate::io::replay_store::ReplayStore::open(dir)?;
        if store.len() < args.active_views as usize {
            bail!(
                "{} has {} frames: fewer than --active-views {}",
                dir.display(),
                store.len(),
                args.active_views
            );
        }
    }
    let clock = ScaledClock::new(args.time_scale)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let prefix = format!("ap-demo-{}", std::process::id());
    let port = free_udp_port()?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C while shutting down is ignored: cleanup always runs.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Release));
    }

    // The simulator: vehicle on udpin, camera on our prefix.
    let sim_log = args.out.join("firmware-sim.log");
    let record = args.out.join("sim-record.json");
    let log = std::fs::File::create(&sim_log)
        .with_context(|| format!("creating {}", sim_log.display()))?;
    let mut cmd = Command::new(firmware_sim_path()?);
    let sim_cfg = match &opts.sim_config {
        Some(p) => p.clone(),
        None => sim_config(match args.mode {
            VehicleKind::Gimbal => "sim-gimbal.toml",
            VehicleKind::Drone => "sim-drone.toml",
        })?,
    };
    cmd.arg("--config")
        .arg(sim_cfg)
        .arg("--endpoint")
        .arg(format!("udpin:127.0.0.1:{port}"))
        // The controller's signing settings, so a signed config flies the demo too.
        .arg("--signing")
        .arg(cfg.mavlink.signing.as_str())
        .args(
            cfg.mavlink
                .signing_key
                .iter()
                .flat_map(|k| [std::ffi::OsStr::new("--signing-key"), k.as_os_str()]),
        )
        .arg("--time-scale")
        .arg(args.time_scale.to_string())
        .arg("--prefix")
        .arg(&prefix)
        .arg("--scene")
        .arg(args.world.scene.name())
        .arg("--split")
        .arg(format!("{:?}", args.world.split).to_lowercase())
        .arg("--seed")
        .arg(args.world.seed.to_string())
        .arg("--clock")
        .arg(match args.clock {
            ClockMode::TimeFreeze => "time-freeze",
            ClockMode::RealTime => "real-time",
        })
        .arg("--record")
        .arg(&record)
        .args(
            args.store
                .iter()
                .flat_map(|d| [std::ffi::OsStr::new("--store"), d.as_os_str()]),
        )
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    let mut child = ChildGuard(Some(cmd.spawn().context("starting firmware-sim")?));
    if let (Some(p), Some(c)) = (&opts.progress, &child.0) {
        p.sim_pid.store(c.id(), Ordering::Release);
    }

    // The controller's side of MAVLink, and the start-up handshake (outside the loop).
    let link_cfg = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{port}"),
        ..cfg.mavlink.clone()
    };
    let rig = Rig::panoptic_hd();
    let (vehicle, start) = connect(&cfg, &link_cfg, &rig, &clock)?;

    // Evaluator (ground truth + fused estimates) and the loop's I/O.
    let eval_stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let eval = {
        let (prefix, eval_stop) = (prefix.clone(), eval_stop.clone());
        let budgets = cfg.control.clone();
        let keep = (opts.keep_records, opts.keep_end_to_end);
        std::thread::spawn(move || evaluator(prefix, budgets, eval_stop, print, keep, ready_tx))
    };
    ready_rx.recv().context("evaluator thread")??;
    // Pose-DRL: the very first view of a sequence is random (seeded).
    let first = crate::app::flight::first_camera(cfg.policy.seed, args.world.seed, &rig);
    let wall = Instant::now();
    let mut t0 = None;
    let progress = opts.progress.clone();
    let flight = fly(&cfg, &rig, &clock, &prefix, vehicle, start, first, |c| {
        use crate::platform::clock::Clock;
        let now = clock.now_ns();
        let elapsed = now - *t0.get_or_insert(now);
        let done = stop.load(Ordering::Acquire)
            || match stop_at {
                StopAt::ActiveViews(n) => c.active_views >= n,
                StopAt::Cycles(n) => c.cycles >= n,
                StopAt::ClockTime(ns) => elapsed >= ns,
            };
        if let Some(p) = &progress {
            p.clock_ns.store(elapsed, Ordering::Relaxed);
            p.cycles.store(c.cycles, Ordering::Relaxed);
            p.active_views.store(c.active_views, Ordering::Relaxed);
            p.flying.store(true, Ordering::Release);
            if done {
                p.finished.store(true, Ordering::Release);
            }
        }
        done
    })?;
    let wall_s = wall.elapsed().as_secs_f64();
    let link_counters = flight.link;
    let offboard = flight.offboard;
    let (counters, refused, publish_errors, policy_name, publisher, realtime) = (
        flight.counters,
        flight.refused,
        flight.publish_errors,
        flight.policy,
        flight.publisher,
        flight.realtime,
    );
    std::thread::sleep(Duration::from_millis(50));
    eval_stop.store(true, Ordering::Release);
    let collected = eval
        .join()
        .map_err(|_| anyhow::anyhow!("evaluator thread panicked"))?;
    let status = child.stop(Duration::from_secs(5));
    let simulator = std::fs::read_to_string(&sim_log)
        .ok()
        .and_then(|s| {
            s.lines()
                .rev()
                .find(|l| l.contains("setpoint"))
                .map(str::to_string)
        })
        .unwrap_or_else(|| format!("(no summary; exit {status:?})"));

    let reads = vehicle_reads(&record, u32::from(cfg.mavlink.system_id));
    // Sequence numbers wrap after 256 frames: match within 1 s of real time.
    let matched = crate::rt::latency::match_vehicle_reads(
        &collected.end_to_end,
        &reads,
        (1e9 * args.time_scale) as u64,
    );
    let end_to_end_table = crate::rt::latency::end_to_end_table(
        &collected.end_to_end,
        &matched,
        args.time_scale,
        &cfg.control,
    );

    let totals = collected.totals;
    let n = totals.active_views.max(1) as f64;
    let report = DemoReport {
        mode: args.mode,
        scene: args.world.scene,
        seed: args.world.seed,
        split: args.world.split,
        clock: args.clock,
        time_scale: args.time_scale,
        policy: policy_name,
        observation_publisher: publisher,
        prefix: prefix.clone(),
        realtime,
        mavlink: link_counters,
        offboard,
        counters,
        mean_error_mm: totals.error_sum_mm / totals.scored.max(1) as f64,
        mean_views: totals.views_sum as f64 / n,
        mean_travel_s: totals.travel_sum_s / n,
        evaluated: totals,
        cycle_us: [0.5, 0.9, 0.99, 0.999, 1.0].map(|q| collected.stages.cycle_quantile_us(q)),
        timings_received: collected.stages.len() as usize,
        budget_table: collected.stages.table(&cfg.control),
        worst_cycle: collected.stages.worst_cycle().cloned(),
        end_to_end_table,
        end_to_end_matched: matched.iter().flatten().count(),
        setpoints_refused: refused,
        simulator,
        active_views: collected.records,
    };
    let collected_stages = collected.stages;
    if publish_errors > 0 {
        tracing::warn!(publish_errors, "some outputs could not be published");
    }
    Ok(Session {
        report,
        stages: collected_stages,
        wall_s,
        interrupted: stop.load(Ordering::Acquire),
    })
}

fn write_outputs(report: &DemoReport, rig: &Rig, out: &Path) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(report)?;
    std::fs::write(out.join("report.json"), json)
        .with_context(|| format!("writing {}", out.join("report.json").display()))?;
    let mut series = vec![Series::markers(
        "rig cameras",
        (0..rig.len())
            .map(|i| {
                (
                    rig.angles(i).azimuth.to_degrees(),
                    rig.angles(i).elevation.to_degrees(),
                )
            })
            .collect(),
    )];
    for r in report.active_views.iter().take(5) {
        series.push(Series::line(
            format!("active-view {}", r.index),
            r.angles_deg
                .iter()
                .map(|a| (f64::from(a[0]), f64::from(a[1])))
                .collect(),
        ));
    }
    LineChart {
        title: "visited viewpoints on the dome (first 5 active-views)".into(),
        x_label: "azimuth (deg)".into(),
        y_label: "elevation (deg)".into(),
        series,
    }
    .write_svg(&out.join("path.svg"))?;
    LineChart {
        title: format!("fused error per active-view ({})", report.policy),
        x_label: "active-view".into(),
        y_label: "root-aligned MPJPE (mm)".into(),
        series: vec![Series::line(
            "error",
            report
                .active_views
                .iter()
                .filter_map(|r| r.score.map(|s| (r.index as f64, s.error_mm)))
                .collect(),
        )],
    }
    .write_svg(&out.join("error.svg"))?;
    let qs = [50.0, 90.0, 99.0, 99.9, 100.0];
    LineChart {
        title: "controller cycle work time".into(),
        x_label: "percentile".into(),
        y_label: "us".into(),
        series: vec![Series::line(
            "cycle work",
            qs.iter()
                .zip(report.cycle_us.iter())
                .map(|(&q, &v)| (q, v))
                .collect(),
        )],
    }
    .write_svg(&out.join("latency.svg"))?;
    Ok(())
}
