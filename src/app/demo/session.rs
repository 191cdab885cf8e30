//! One demo session: firmware-sim started as a child process, the controller flown
//! against it until the stop condition, then everything shut down and scored.

use super::DemoArgs;
use super::report::{Collected, DemoReport, evaluator, vehicle_reads};
use crate::app::config::{ControllerConfig, VehicleKind};
use crate::app::flight::{Flight, connect, fly};
use crate::io::mavlink::LinkConfig;
use crate::platform::clock::ScaledClock;
use crate::rt::control_loop::LoopCounters;
use crate::sim::virtual_camera::ClockMode;
use anyhow::{Context, bail};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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

/// A UDP port on loopback that nobody is bound to now.
fn free_udp_port() -> anyhow::Result<u16> {
    let s =
        std::net::UdpSocket::bind("127.0.0.1:0").context("finding a free UDP port on loopback")?;
    Ok(s.local_addr()?.port())
}

/// The firmware-sim executable next to this one.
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

/// Starts firmware-sim, flies the controller against it until `stop_at` (or Ctrl-C),
/// shuts everything down and scores every active-view. `print` prints a line per
/// active-view as it finishes.
pub fn fly_session(args: &DemoArgs, stop_at: StopAt, print: bool) -> anyhow::Result<Session> {
    fly_session_with(args, &SessionOptions::new(stop_at, print))
}

/// [`fly_session`] with the options a long run needs: bounded records, another
/// simulator config, progress for a thread outside the loop.
pub fn fly_session_with(args: &DemoArgs, opts: &SessionOptions) -> anyhow::Result<Session> {
    let cfg = demo_config(args)?;
    check_store(args)?;
    if args.store.is_some() && args.rig.calibration.is_some() {
        anyhow::bail!("--calibration and --store: a replay store brings its own calibration");
    }
    if args.store.is_some() && args.skeletons.skeletons.is_some() {
        anyhow::bail!("--skeletons and --store: a replay store brings its own people");
    }
    // The recording, checked before anything starts (firmware-sim reads it too).
    let skeletons = args.skeletons.recording()?.map(|r| r.summary());
    // The rig, checked before anything starts.
    let rig = args.rig.rig()?;
    let clock = ScaledClock::new(args.time_scale)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let prefix = format!("ap-demo-{}", std::process::id());
    let port = free_udp_port()?;
    let stop = interrupt_flag();

    // The simulator: vehicle on udpin, camera on our prefix.
    let sim_log = args.out.join("firmware-sim.log");
    let record = args.out.join("sim-record.json");
    let mut child = start_simulator(args, opts, &cfg, port, &prefix, &sim_log, &record)?;

    // The controller's side of MAVLink, and the start-up handshake (outside the loop).
    let link_cfg = LinkConfig {
        endpoint: format!("udpout:127.0.0.1:{port}"),
        ..cfg.mavlink.clone()
    };
    let (vehicle, start) = connect(&cfg, &link_cfg, &rig, &clock)?;

    // Evaluator (ground truth + fused estimates) and the loop's I/O.
    let eval = EvaluatorThread::start(&prefix, &cfg, opts, args.time_scale)?;
    // Pose-DRL: the very first view of a sequence is random (seeded).
    let first = crate::app::flight::first_camera(cfg.policy.seed, args.world.seed, &rig);
    let wall = Instant::now();
    let until = stop_condition(opts, &stop, &clock);
    let flight = fly(&cfg, &rig, &clock, &prefix, vehicle, start, first, until)?;
    let wall_s = wall.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(50));
    let collected = eval.finish()?;
    let status = child.stop(Duration::from_secs(5));
    let simulator = simulator_summary(&sim_log, status);

    let publish_errors = flight.publish_errors;
    let (mut report, stages) =
        build_report(args, &cfg, prefix, flight, collected, &record, simulator);
    report.skeletons = skeletons;
    if publish_errors > 0 {
        tracing::warn!(publish_errors, "some outputs could not be published");
    }
    Ok(Session {
        report,
        stages,
        wall_s,
        interrupted: stop.load(Ordering::Acquire),
    })
}

/// The controller config of a demo: the file or the defaults, with the demo's policy,
/// vehicle and views, validated.
fn demo_config(args: &DemoArgs) -> anyhow::Result<ControllerConfig> {
    let mut cfg = match &args.config {
        Some(p) => ControllerConfig::load(p)?,
        None => ControllerConfig::default(),
    };
    cfg.policy.kind = args.policy;
    cfg.policy.weights = Some(args.weights());
    // `--mode` picks the vehicle; the simulator is ours, so the demo may switch it to
    // offboard, and back to it after a failsafe Hold (a real vehicle only does so when
    // its config says allow_offboard and reenter_offboard).
    cfg.motion.vehicle = args.mode;
    cfg.motion.allow_offboard = true;
    cfg.motion.reenter_offboard = true;
    cfg.policy.views = args.views as usize;
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("demo settings: {e}"))?;
    Ok(cfg)
}

/// Opens `--store` (if given) and checks that it has a frame per active-view, so that
/// a bad store is reported before anything starts.
fn check_store(args: &DemoArgs) -> anyhow::Result<()> {
    if let Some(dir) = &args.store {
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
    Ok(())
}

/// The flag Ctrl-C sets. A second Ctrl-C while shutting down is ignored: cleanup
/// always runs.
fn interrupt_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Release));
    }
    stop
}

/// Starts firmware-sim with its output in `sim_log` and its record to `record`, and
/// reports its process id to the session's progress.
fn start_simulator(
    args: &DemoArgs,
    opts: &SessionOptions,
    cfg: &ControllerConfig,
    port: u16,
    prefix: &str,
    sim_log: &Path,
    record: &Path,
) -> anyhow::Result<ChildGuard> {
    let log = std::fs::File::create(sim_log)
        .with_context(|| format!("creating {}", sim_log.display()))?;
    let mut cmd = simulator_command(args, opts, cfg, port, prefix, record)?;
    cmd.stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    let child = ChildGuard(Some(cmd.spawn().context("starting firmware-sim")?));
    if let (Some(p), Some(c)) = (&opts.progress, &child.0) {
        p.sim_pid.store(c.id(), Ordering::Release);
    }
    Ok(child)
}

/// firmware-sim's command line: the vehicle on `udpin` at `port`, the camera on
/// `prefix`, the demo's scene, clock and store, the controller's signing settings.
fn simulator_command(
    args: &DemoArgs,
    opts: &SessionOptions,
    cfg: &ControllerConfig,
    port: u16,
    prefix: &str,
    record: &Path,
) -> anyhow::Result<Command> {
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
        .arg(prefix)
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
        .arg("--fps")
        .arg(args.camera_fps.to_string())
        // The simulated hardware under SCHED_FIFO just below the loop, so the host's
        // other work delays neither the vehicle nor the camera.
        .arg("--realtime-priority")
        .arg(cfg.control.realtime_priority.saturating_sub(1).to_string())
        .arg("--record")
        .arg(record)
        .args(
            args.store
                .iter()
                .flat_map(|d| [std::ffi::OsStr::new("--store"), d.as_os_str()]),
        )
        .args(
            args.skeletons
                .skeletons
                .iter()
                .flat_map(|d| [std::ffi::OsStr::new("--skeletons"), d.as_os_str()]),
        )
        .args(args.rig.calibration.iter().flat_map(|c| {
            [
                std::ffi::OsStr::new("--calibration"),
                c.as_os_str(),
                std::ffi::OsStr::new("--type"),
                std::ffi::OsStr::new(&args.rig.camera_type),
            ]
        }));
    Ok(cmd)
}

/// The evaluator running on its own thread, and the flag that stops it.
struct EvaluatorThread {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Collected>,
}

impl EvaluatorThread {
    /// Starts the evaluator on `prefix` and waits until it has subscribed.
    fn start(
        prefix: &str,
        cfg: &ControllerConfig,
        opts: &SessionOptions,
        time_scale: f64,
    ) -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let handle = {
            let (prefix, stop) = (prefix.to_string(), stop.clone());
            let budgets = (cfg.control.clone(), time_scale);
            let keep = (opts.keep_records, opts.keep_end_to_end);
            let print = opts.print;
            std::thread::spawn(move || evaluator(prefix, budgets, stop, print, keep, ready_tx))
        };
        ready_rx.recv().context("evaluator thread")??;
        Ok(Self { stop, handle })
    }

    /// Stops the evaluator (it drains first) and returns what it collected.
    fn finish(self) -> anyhow::Result<Collected> {
        self.stop.store(true, Ordering::Release);
        self.handle
            .join()
            .map_err(|_| anyhow::anyhow!("evaluator thread panicked"))
    }
}

/// The loop's stop condition: Ctrl-C or `opts.stop_at`. It also writes the loop's
/// progress to `opts.progress`.
fn stop_condition<'a>(
    opts: &SessionOptions,
    stop: &'a AtomicBool,
    clock: &'a ScaledClock,
) -> impl FnMut(&LoopCounters) -> bool + 'a {
    let stop_at = opts.stop_at;
    let progress = opts.progress.clone();
    let mut t0 = None;
    move |c: &LoopCounters| {
        use crate::platform::clock::Clock;
        let now = clock.now();
        let elapsed = now.saturating_sub(*t0.get_or_insert(now));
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
    }
}

/// The simulator's own summary line, the last line of its log that mentions setpoints.
fn simulator_summary(sim_log: &Path, status: Option<std::process::ExitStatus>) -> String {
    std::fs::read_to_string(sim_log)
        .ok()
        .and_then(|s| {
            s.lines()
                .rev()
                .find(|l| l.contains("setpoint"))
                .map(str::to_string)
        })
        .unwrap_or_else(|| format!("(no summary; exit {status:?})"))
}

/// The report of a finished flight, with the end-to-end table from the evaluator's
/// samples and the vehicle's reads in the simulator's `record`; also the loop's stage
/// histograms.
fn build_report(
    args: &DemoArgs,
    cfg: &ControllerConfig,
    prefix: String,
    flight: Flight,
    collected: Collected,
    record: &Path,
    simulator: String,
) -> (DemoReport, crate::rt::latency::StageHistograms) {
    let reads = vehicle_reads(record, u32::from(cfg.mavlink.system_id));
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
        skeletons: None,
        clock: args.clock,
        time_scale: args.time_scale,
        policy: flight.policy,
        weights: (cfg.policy.kind == crate::app::config::PolicyKind::PoseDrl)
            .then(|| cfg.policy.weights.clone())
            .flatten(),
        observation_publisher: flight.publisher,
        prefix,
        realtime: flight.realtime,
        mavlink: flight.link,
        offboard: flight.offboard,
        counters: flight.counters,
        mean_error_mm: scored_mean(totals.error_sum_mm, totals.scored),
        mean_views: totals.views_sum as f64 / n,
        mean_views_fused: scored_mean(totals.views_fused_sum, totals.scored),
        mean_travel_s: totals.travel_sum_s / n,
        evaluated: totals,
        cycle_us: [0.5, 0.9, 0.99, 0.999, 1.0].map(|q| collected.stages.cycle_quantile_us(q)),
        timings_received: collected.stages.len() as usize,
        budget_table: collected.stages.table(&cfg.control),
        worst_cycle: collected.stages.worst_cycle().cloned(),
        end_to_end_table,
        end_to_end_matched: matched.iter().flatten().count(),
        setpoints_refused: flight.refused,
        simulator,
        active_views: collected.records,
    };
    (report, collected.stages)
}

/// A mean over the scored active-views; NaN (null in the JSON) without one.
fn scored_mean(sum: f64, scored: u64) -> f64 {
    if scored == 0 {
        f64::NAN
    } else {
        sum / scored as f64
    }
}
