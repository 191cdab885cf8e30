//! `active-pose soak`: the long run. It flies the demo's session (firmware-sim as a
//! child, the controller against it over MAVLink and iceoryx2) for hours of the loop's
//! scaled clock, samples the resident memory of both processes from a thread outside
//! the loop, and checks the run's health: memory growth after warm-up, overruns by the
//! loop's own work, dropped frames against `[tolerance]`, and an estimate from every
//! active-view. It exits non-zero when a criterion fails.

use crate::app::config::{ControllerConfig, PolicyKind, VehicleKind};
use crate::app::demo::{
    DemoArgs, DemoReport, Session, SessionOptions, SessionProgress, StopAt, fly_session_with,
    sim_config,
};
use crate::io::plot::{LineChart, Series};
use crate::sim::virtual_camera::ClockMode;
use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// Arguments of `active-pose soak`.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// The camera rig (default: the built-in 31 HD cameras of 160906_band1).
    #[command(flatten)]
    pub rig: crate::app::rig::RigSourceArgs,
    /// Vehicle carrying the camera.
    #[arg(long, value_enum, default_value_t = VehicleKind::Gimbal)]
    pub mode: VehicleKind,
    /// Hours of the loop's clock to run (the scaled clock both processes share; 2 h are
    /// 720,000 cycles at 100 Hz).
    #[arg(long, default_value_t = 2.0)]
    pub hours: f64,
    /// Clock speed-up of both processes. At 10 (a 1 ms period) the gimbal loop's own
    /// work never missed a deadline on the 2-core machine it was measured on; the
    /// drone's did, 4 times in 2 h, so the drone is soaked at 5 (docs/safety.md, "Soak").
    #[arg(long, default_value_t = 10.0)]
    pub time_scale: f64,
    /// Time-freeze (the scene waits while the camera moves) or real time.
    #[arg(long, value_enum, default_value_t = ClockMode::TimeFreeze)]
    pub clock: ClockMode,
    /// The synthetic scene.
    #[command(flatten)]
    pub world: crate::app::SceneArgs,
    /// Minutes of the loop's clock before the memory baseline is taken.
    #[arg(long, default_value_t = 10.0)]
    pub warmup_minutes: f64,
    /// Real seconds between two memory samples.
    #[arg(long, default_value_t = 2.0)]
    pub sample_seconds: f64,
    /// Most resident-memory growth after warm-up, KiB, per process (default 1 MiB).
    #[arg(long, default_value_t = 1024)]
    pub max_growth_kib: u64,
    /// Pose-DRL weights the loop flies (the shipped M policy by default).
    #[arg(long, default_value = "models/pose-drl-m-travel.safetensors")]
    pub weights: PathBuf,
    /// Controller config (default: built-in defaults, as in config/gimbal.toml); its
    /// `[tolerance] max_dropped_frame_fraction` is the dropped-frame criterion.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Setpoints firmware-sim keeps in its record (its `[record] max_setpoints`, 200,000
    /// in the shipped configs, is overridden: a record filling up for an hour would
    /// hide a leak).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub sim_record_setpoints: u64,
    /// Output folder (report.json, rss.svg, rss-growth.svg, the simulator's log).
    #[arg(long, default_value = "out/soak")]
    pub out: PathBuf,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Resident memory of a process, KiB, from `/proc/PID/status`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Rss {
    /// VmRSS: all resident pages.
    pub vm_rss_kib: u64,
    /// RssAnon: resident anonymous memory (the heap, stacks).
    pub anon_kib: u64,
    /// RssFile: resident file-backed pages (the binary, libraries).
    pub file_kib: u64,
    /// RssShmem: resident shared memory (iceoryx2's segments).
    pub shmem_kib: u64,
}

impl Rss {
    /// Parses the text of `/proc/PID/status`; None if it has no VmRSS line (a zombie or
    /// kernel thread).
    pub fn parse(status: &str) -> Option<Self> {
        let mut out = Self::default();
        let mut seen = false;
        for line in status.lines() {
            let Some((key, rest)) = line.split_once(':') else {
                continue;
            };
            let field = match key {
                "VmRSS" => {
                    seen = true;
                    &mut out.vm_rss_kib
                }
                "RssAnon" => &mut out.anon_kib,
                "RssFile" => &mut out.file_kib,
                "RssShmem" => &mut out.shmem_kib,
                _ => continue,
            };
            let value = rest.trim().trim_end_matches("kB").trim();
            *field = value.parse().ok()?;
        }
        seen.then_some(out)
    }

    /// Reads `/proc/<pid>/status` into `buf` (reused, so sampling does not grow the
    /// heap) and parses it.
    pub fn read(pid: u32, buf: &mut String) -> Option<Self> {
        buf.clear();
        std::fs::File::open(format!("/proc/{pid}/status"))
            .and_then(|mut f| f.read_to_string(buf))
            .ok()?;
        Self::parse(buf)
    }
}

/// One memory sample of both processes.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct RssSample {
    /// Real time since the flight started, s.
    pub wall_s: f64,
    /// Loop clock time since the loop started, s.
    pub clock_s: f64,
    /// Loop cycles run.
    pub cycles: u64,
    /// Active-views finished.
    pub active_views: u64,
    /// The controller (this process).
    pub controller: Option<Rss>,
    /// firmware-sim.
    pub simulator: Option<Rss>,
}

/// The VmRSS of one process over the run.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Growth {
    /// Samples after warm-up (the baseline included).
    pub samples: usize,
    /// VmRSS at the first sample at or after warm-up (the baseline), KiB.
    pub after_warmup_kib: u64,
    /// VmRSS at the last sample before the loop stopped, KiB.
    pub end_kib: u64,
    /// End minus baseline, KiB.
    pub end_minus_warmup_kib: i64,
    /// Highest sample after warm-up minus the baseline, KiB (the criterion).
    pub peak_minus_warmup_kib: i64,
    /// Highest minus lowest sample after warm-up, KiB.
    pub max_minus_min_kib: u64,
    /// Least-squares slope after warm-up, KiB per hour of the loop's clock.
    pub slope_kib_per_hour: f64,
}

impl Growth {
    /// The growth of the series `(clock_s, kib)` from the first point at or after
    /// `warmup_s`. None if fewer than two points are after warm-up.
    pub fn of(points: &[(f64, u64)], warmup_s: f64) -> Option<Self> {
        let after: Vec<(f64, u64)> = points.iter().copied().filter(|p| p.0 >= warmup_s).collect();
        if after.len() < 2 {
            return None;
        }
        let base = after[0].1;
        let end = after[after.len() - 1].1;
        let max = after.iter().map(|p| p.1).max().unwrap_or(base);
        let min = after.iter().map(|p| p.1).min().unwrap_or(base);
        let n = after.len() as f64;
        let mx = after.iter().map(|p| p.0).sum::<f64>() / n;
        let my = after.iter().map(|p| p.1 as f64).sum::<f64>() / n;
        let sxx: f64 = after.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let sxy: f64 = after.iter().map(|p| (p.0 - mx) * (p.1 as f64 - my)).sum();
        let slope = if sxx > 0.0 { sxy / sxx * 3600.0 } else { 0.0 };
        Some(Self {
            samples: after.len(),
            after_warmup_kib: base,
            end_kib: end,
            end_minus_warmup_kib: end as i64 - base as i64,
            peak_minus_warmup_kib: max as i64 - base as i64,
            max_minus_min_kib: max - min,
            slope_kib_per_hour: slope,
        })
    }
}

/// One pass/fail criterion of the soak.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Criterion {
    /// What must hold.
    pub name: String,
    /// Whether it held.
    pub passed: bool,
    /// What was measured.
    pub measured: String,
    /// The limit.
    pub required: String,
}

/// Frames the run dropped, against `[tolerance] max_dropped_frame_fraction`.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct DroppedFrames {
    /// Frames the camera published.
    pub published: u64,
    /// Frames the camera could not publish (no free sample).
    pub camera_dropped: u64,
    /// Frames lost in transport (`lost_frames`).
    pub lost: u64,
    /// Frames the loop refused: invalid, duplicate, out of order, from the future.
    pub refused: u64,
    /// `camera_dropped + lost + refused`.
    pub total: u64,
    /// `total / (published + camera_dropped)`.
    pub fraction: f64,
    /// The tolerance.
    pub tolerance: f64,
}

/// The soak report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SoakReport {
    /// The command line.
    pub command: String,
    /// Vehicle.
    pub mode: VehicleKind,
    /// Clock mode.
    pub clock: ClockMode,
    /// Time scale.
    pub time_scale: f64,
    /// Loop clock time asked for, s.
    pub requested_s: f64,
    /// Loop clock time flown, s (from the cycle count and the period).
    pub flown_s: f64,
    /// Scene time of the last active-view, s (in time-freeze mode the scene moves on
    /// only between active-views).
    pub last_scene_time_s: f64,
    /// Real time of the flight, s.
    pub wall_s: f64,
    /// Warm-up, s of the loop's clock.
    pub warmup_s: f64,
    /// Most growth allowed per process, KiB.
    pub max_growth_kib: u64,
    /// The controller's VmRSS after warm-up.
    pub controller_rss: Option<Growth>,
    /// firmware-sim's VmRSS after warm-up.
    pub simulator_rss: Option<Growth>,
    /// The controller's RssAnon (heap and stacks, no shared memory) after warm-up.
    pub controller_anon: Option<Growth>,
    /// firmware-sim's RssAnon after warm-up.
    pub simulator_anon: Option<Growth>,
    /// Dropped frames against the tolerance.
    pub dropped_frames: DroppedFrames,
    /// Loop cycles over budget by the loop's own work (not host stalls).
    pub own_overruns: u64,
    /// Deadlines missed by the loop's own work (not late starts or host stalls).
    pub own_missed_deadlines: u64,
    /// Every criterion, pass or fail.
    pub criteria: Vec<Criterion>,
    /// Whether every criterion passed.
    pub passed: bool,
    /// Every memory sample.
    pub samples: Vec<RssSample>,
    /// The session's report (counters, budget table, simulator summary, the first
    /// active-views and the totals over all of them).
    pub session: DemoReport,
}

/// The camera's published and dropped frames from firmware-sim's summary line
/// (`...; camera: N frames, M dropped, ...`).
pub fn camera_frames(simulator: &str) -> Option<(u64, u64)> {
    let rest = simulator.split("camera: ").nth(1)?;
    let mut words = rest.split([' ', ',']).filter(|w| !w.is_empty());
    let frames = words.next()?.parse().ok()?;
    (words.next()? == "frames").then_some(())?;
    let dropped = words.next()?.parse().ok()?;
    (words.next()? == "dropped").then_some(())?;
    Some((frames, dropped))
}

/// Samples both processes every `every` until told to stop (or the sender is gone),
/// updating `bar`. Samples are kept only while the loop runs. The vector is allocated
/// up front for `capacity` samples.
fn sampler(
    progress: Arc<SessionProgress>,
    every: Duration,
    capacity: usize,
    bar: ProgressBar,
    stop: std::sync::mpsc::Receiver<()>,
) -> Vec<RssSample> {
    let mut samples = Vec::with_capacity(capacity);
    let (mut buf_self, mut buf_sim) = (String::with_capacity(4096), String::with_capacity(4096));
    let me = std::process::id();
    let mut t0: Option<Instant> = None;
    loop {
        match stop.recv_timeout(every) {
            Err(RecvTimeoutError::Timeout) => {}
            Ok(()) | Err(RecvTimeoutError::Disconnected) => return samples,
        }
        if !progress.flying.load(Ordering::Acquire) || progress.finished.load(Ordering::Acquire) {
            continue;
        }
        let wall = t0.get_or_insert_with(Instant::now).elapsed().as_secs_f64();
        let clock_s = progress.clock_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        let sim_pid = progress.sim_pid.load(Ordering::Acquire);
        let s = RssSample {
            wall_s: wall,
            clock_s,
            cycles: progress.cycles.load(Ordering::Relaxed),
            active_views: progress.active_views.load(Ordering::Relaxed),
            controller: Rss::read(me, &mut buf_self),
            simulator: (sim_pid != 0)
                .then(|| Rss::read(sim_pid, &mut buf_sim))
                .flatten(),
        };
        // Read again: the loop may have stopped while we read /proc.
        if progress.finished.load(Ordering::Acquire) {
            continue;
        }
        let mib = |r: Option<Rss>| r.map_or(f64::NAN, |r| r.vm_rss_kib as f64 / 1024.0);
        bar.set_position(clock_s as u64);
        bar.set_message(format!(
            "controller {:.1} MiB, firmware-sim {:.1} MiB, {} active-views",
            mib(s.controller),
            mib(s.simulator),
            s.active_views
        ));
        if samples.len() < samples.capacity() {
            samples.push(s);
        }
    }
}

/// Writes the simulator config the soak starts firmware-sim with: the shipped one with
/// `[record] max_setpoints` replaced.
fn soak_sim_config(mode: VehicleKind, max_setpoints: u64, out: &Path) -> anyhow::Result<PathBuf> {
    let shipped = sim_config(match mode {
        VehicleKind::Gimbal => "sim-gimbal.toml",
        VehicleKind::Drone => "sim-drone.toml",
    })?;
    let text = std::fs::read_to_string(&shipped)
        .with_context(|| format!("reading {}", shipped.display()))?;
    let mut table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", shipped.display()))?;
    let record = table
        .entry("record")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let Some(record) = record.as_table_mut() else {
        bail!("{}: [record] is not a table", shipped.display());
    };
    record.insert(
        "max_setpoints".into(),
        toml::Value::Integer(i64::try_from(max_setpoints)?),
    );
    let path = out.join(format!("sim-{}.toml", format!("{mode:?}").to_lowercase()));
    std::fs::write(
        &path,
        format!(
            "# {} with [record] max_setpoints = {max_setpoints}, written by `active-pose soak`.\n{}",
            shipped.display(),
            toml::to_string(&table)?
        ),
    )
    .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// The memory criterion of one process: peak growth after warm-up below `max_kib`.
fn growth_criterion(name: &str, g: Option<Growth>, max_kib: u64) -> Criterion {
    match g {
        Some(g) => Criterion {
            name: format!("{name} resident memory growth after warm-up"),
            passed: g.peak_minus_warmup_kib < max_kib as i64,
            measured: format!(
                "peak {} KiB, end {} KiB above the {} KiB after warm-up ({} samples; max - min {} KiB, slope {:.0} KiB/h)",
                g.peak_minus_warmup_kib,
                g.end_minus_warmup_kib,
                g.after_warmup_kib,
                g.samples,
                g.max_minus_min_kib,
                g.slope_kib_per_hour
            ),
            required: format!("< {max_kib} KiB"),
        },
        None => Criterion {
            name: format!("{name} resident memory growth after warm-up"),
            passed: false,
            measured: "fewer than 2 samples after warm-up".into(),
            required: format!("< {max_kib} KiB"),
        },
    }
}

/// Runs the soak.
pub fn run(args: &SoakArgs) -> anyhow::Result<()> {
    check_args(args)?;
    let cfg = match &args.config {
        Some(p) => ControllerConfig::load(p)?,
        None => ControllerConfig::default(),
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let sim_cfg = soak_sim_config(args.mode, args.sim_record_setpoints, &args.out)?;
    let requested_s = args.hours * 3600.0;
    let warmup_s = args.warmup_minutes * 60.0;
    let progress = Arc::new(SessionProgress::default());
    let opts = SessionOptions {
        stop_at: StopAt::ClockTime((requested_s * 1e9) as u64),
        print: false,
        keep_records: 64,
        keep_end_to_end: 0,
        sim_config: Some(sim_cfg),
        progress: Some(progress.clone()),
    };
    let (session, samples) = fly_sampled(args, &opts, progress, requested_s)?;
    let r = &session.report;
    let c = r.counters;

    let series = |f: fn(&RssSample) -> Option<Rss>, anon: bool| -> Vec<(f64, u64)> {
        samples
            .iter()
            .filter_map(|s| f(s).map(|m| (s.clock_s, if anon { m.anon_kib } else { m.vm_rss_kib })))
            .collect()
    };
    let controller_rss = Growth::of(&series(|s| s.controller, false), warmup_s);
    let simulator_rss = Growth::of(&series(|s| s.simulator, false), warmup_s);
    let controller_anon = Growth::of(&series(|s| s.controller, true), warmup_s);
    let simulator_anon = Growth::of(&series(|s| s.simulator, true), warmup_s);

    let dropped = dropped_frames(r, cfg.tolerance.max_dropped_frame_fraction);
    let period_s = 1.0 / cfg.control.rate_hz;
    let flown_s = (c.cycles + c.missed_deadlines) as f64 * period_s;
    let mut criteria = vec![
        growth_criterion("controller", controller_rss, args.max_growth_kib),
        growth_criterion("firmware-sim", simulator_rss, args.max_growth_kib),
    ];
    criteria.extend(loop_criteria(r, &dropped));
    let passed = criteria.iter().all(|c| c.passed);
    let report = SoakReport {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        mode: args.mode,
        clock: args.clock,
        time_scale: args.time_scale,
        requested_s,
        flown_s,
        last_scene_time_s: r.evaluated.last_scene_time_s,
        wall_s: session.wall_s,
        warmup_s,
        max_growth_kib: args.max_growth_kib,
        controller_rss,
        simulator_rss,
        controller_anon,
        simulator_anon,
        dropped_frames: dropped,
        own_overruns: c.own_cycle_overruns(),
        own_missed_deadlines: c.own_missed_deadlines(),
        criteria,
        passed,
        samples,
        session: session.report.clone(),
    };
    write_outputs(&report, &args.out)?;
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    print_summary(&report);
    println!(
        "wrote {}/{{report.json, rss.svg, rss-growth.svg, firmware-sim.log}}",
        args.out.display()
    );
    verdict(&report, session.interrupted)
}

/// Checks the ranges of `--hours`, `--warmup-minutes` and `--sample-seconds`.
fn check_args(args: &SoakArgs) -> anyhow::Result<()> {
    if !(args.hours > 0.0 && args.hours <= 100.0) {
        bail!("--hours {}: expected (0, 100]", args.hours);
    }
    if !(args.warmup_minutes >= 0.0 && args.warmup_minutes < args.hours * 60.0) {
        bail!(
            "--warmup-minutes {}: expected 0 up to the run's {} minutes",
            args.warmup_minutes,
            args.hours * 60.0
        );
    }
    if !(args.sample_seconds >= 0.05 && args.sample_seconds <= 600.0) {
        bail!(
            "--sample-seconds {}: expected [0.05, 600]",
            args.sample_seconds
        );
    }
    Ok(())
}

/// Flies the session of `opts` while the sampler thread measures both processes'
/// memory and shows the progress bar; returns the session and the samples.
fn fly_sampled(
    args: &SoakArgs,
    opts: &SessionOptions,
    progress: Arc<SessionProgress>,
    requested_s: f64,
) -> anyhow::Result<(Session, Vec<RssSample>)> {
    // The demo's arguments, with the shipped policy and 4 views.
    let demo = DemoArgs {
        mode: args.mode,
        world: args.world,
        time_scale: args.time_scale,
        clock: args.clock,
        camera_fps: crate::app::demo::LOCKABLE_CAMERA_FPS,
        policy: PolicyKind::PoseDrl,
        weights: Some(args.weights.clone()),
        views: 4,
        active_views: 1,
        config: args.config.clone(),
        store: None,
        rig: args.rig.clone(),
        skeletons: Default::default(),
        out: args.out.clone(),
        json: false,
        compare: false,
    };
    let bar = ProgressBar::new(requested_s as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} s of loop clock (eta {eta}) {msg}",
        )?
        .progress_chars("=> "),
    );
    // Room for every sample of the expected wall time, three times over: the sampler
    // never reallocates while it measures.
    let capacity = (requested_s / args.time_scale / args.sample_seconds * 3.0) as usize + 64;
    let (stop_tx, stop_rx): (Sender<()>, _) = std::sync::mpsc::channel();
    let sampler_thread = {
        let bar = bar.clone();
        let every = Duration::from_secs_f64(args.sample_seconds);
        std::thread::Builder::new()
            .name("rss-sampler".into())
            .spawn(move || sampler(progress, every, capacity, bar, stop_rx))?
    };
    eprintln!(
        "soak: {} h of loop clock ({} mode, {:?} clock) at time scale {}: about {:.0} min of real time",
        args.hours,
        format!("{:?}", args.mode).to_lowercase(),
        args.clock,
        args.time_scale,
        requested_s / args.time_scale / 60.0
    );
    let session = fly_session_with(&demo, opts);
    let _ = stop_tx.send(());
    let samples = sampler_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the memory sampler panicked"))?;
    bar.finish_and_clear();
    Ok((session?, samples))
}

/// The frames the session dropped, against the tolerance.
fn dropped_frames(r: &DemoReport, tolerance: f64) -> DroppedFrames {
    let c = r.counters;
    let (published, camera_dropped) = camera_frames(&r.simulator).unwrap_or((0, 0));
    let refused = c.invalid_observations
        + c.duplicate_observations
        + c.out_of_order_observations
        + c.future_observations;
    let total = camera_dropped + c.lost_frames + refused;
    DroppedFrames {
        published,
        camera_dropped,
        lost: c.lost_frames,
        refused,
        total,
        fraction: total as f64 / (published + camera_dropped).max(1) as f64,
        tolerance,
    }
}

/// The criteria on the loop: no overrun or miss of its own, dropped frames within the
/// tolerance, the vehicle flown throughout, an estimate from every active-view.
fn loop_criteria(r: &DemoReport, dropped: &DroppedFrames) -> [Criterion; 4] {
    let c = r.counters;
    let e = r.evaluated;
    let own_overruns = c.own_cycle_overruns();
    let own_missed = c.own_missed_deadlines();
    [
        Criterion {
            name: "no overrun and no missed deadline by the loop's own work".into(),
            passed: own_overruns == 0 && own_missed == 0,
            measured: format!(
                "{own_overruns} own overruns ({} overruns, {} host stalls, {} VM stalls); {own_missed} own misses ({} missed, {} late starts, {} host stalls, {} steal, {} VM stalls); most CPU in a cycle {:.0} us",
                c.cycle_overruns,
                c.host_stall_overruns,
                c.vm_stall_overruns,
                c.missed_deadlines,
                c.late_start_misses,
                c.host_stall_misses,
                c.steal_misses,
                c.vm_stall_misses,
                c.max_cycle_cpu_ns as f64 / 1000.0
            ),
            required: "0 and 0".into(),
        },
        Criterion {
            name: "dropped frames within [tolerance] max_dropped_frame_fraction".into(),
            passed: dropped.published > 0 && dropped.fraction <= dropped.tolerance,
            measured: format!(
                "{} of {} ({:.6}): camera {}, lost {}, refused {}",
                dropped.total,
                dropped.published + dropped.camera_dropped,
                dropped.fraction,
                dropped.camera_dropped,
                c.lost_frames,
                dropped.refused
            ),
            required: format!("<= {}", dropped.tolerance),
        },
        Criterion {
            name: "the vehicle was flown throughout: setpoints withheld or not followed in at most 1% of cycles"
                .into(),
            passed: (c.setpoints_withheld + c.not_following_cycles) * 100 <= c.cycles,
            measured: format!(
                "of {} cycles, {} withheld their setpoint (vehicle lost, or setpoint refused) and {} had a vehicle not following (out of offboard, control lost)",
                c.cycles, c.setpoints_withheld, c.not_following_cycles
            ),
            required: "<= 1%".into(),
        },
        Criterion {
            name: "every active-view produced an estimate".into(),
            passed: c.active_views > 0
                && e.active_views == c.active_views
                && e.scored == c.active_views,
            measured: format!(
                "{} active-views by the loop, {} received by the evaluator, {} scored, {} without ground truth",
                c.active_views, e.active_views, e.scored, e.without_truth
            ),
            required: "all scored".into(),
        },
    ]
}

/// The soak's exit: an error if Ctrl-C stopped it or a criterion failed.
fn verdict(report: &SoakReport, interrupted: bool) -> anyhow::Result<()> {
    if interrupted {
        bail!(
            "interrupted after {:.0} s of loop clock (cleaned up)",
            report.flown_s
        );
    }
    if !report.passed {
        let failed: Vec<&str> = report
            .criteria
            .iter()
            .filter(|c| !c.passed)
            .map(|c| c.name.as_str())
            .collect();
        bail!("soak failed: {}", failed.join("; "));
    }
    Ok(())
}

/// Prints the report's summary and every criterion.
fn print_summary(r: &SoakReport) {
    let c = &r.session.counters;
    println!(
        "soak: {} mode, {:?} clock, {:.0} s of loop clock ({} cycles) in {:.0} s of real time (time scale {}); {} active-views, mean error {:.1} mm; scene time of the last {:.1} s",
        format!("{:?}", r.mode).to_lowercase(),
        r.clock,
        r.flown_s,
        c.cycles,
        r.wall_s,
        r.time_scale,
        c.active_views,
        r.session.mean_error_mm,
        r.last_scene_time_s
    );
    let show = |name: &str, g: &Option<Growth>| match g {
        Some(g) => println!(
            "{name:13} VmRSS after warm-up {:.1} MiB, end {:.1} MiB: end - warm-up {:+} KiB, peak - warm-up {:+} KiB, max - min {} KiB, slope {:+.0} KiB/h ({} samples)",
            g.after_warmup_kib as f64 / 1024.0,
            g.end_kib as f64 / 1024.0,
            g.end_minus_warmup_kib,
            g.peak_minus_warmup_kib,
            g.max_minus_min_kib,
            g.slope_kib_per_hour,
            g.samples
        ),
        None => println!("{name:13} fewer than 2 samples after warm-up"),
    };
    show("controller", &r.controller_rss);
    show("firmware-sim", &r.simulator_rss);
    let anon = |g: &Option<Growth>| {
        g.map_or("-".to_string(), |g| {
            format!(
                "{:+} KiB (peak {:+})",
                g.end_minus_warmup_kib, g.peak_minus_warmup_kib
            )
        })
    };
    println!(
        "RssAnon (heap, stacks) end - warm-up: controller {}, firmware-sim {}",
        anon(&r.controller_anon),
        anon(&r.simulator_anon)
    );
    println!(
        "loop: overruns {} ({} host stalls, {} VM stalls), missed deadlines {} ({} late starts, {} host stalls, {} steal, {} VM stalls), most CPU in a cycle {:.0} us; observations {}, lost frames {}, invalid {}, duplicate {}, out of order {}, future {}, stale-hold cycles {}, setpoints withheld {}",
        c.cycle_overruns,
        c.host_stall_overruns,
        c.vm_stall_overruns,
        c.missed_deadlines,
        c.late_start_misses,
        c.host_stall_misses,
        c.steal_misses,
        c.vm_stall_misses,
        c.max_cycle_cpu_ns as f64 / 1000.0,
        c.observations,
        c.lost_frames,
        c.invalid_observations,
        c.duplicate_observations,
        c.out_of_order_observations,
        c.future_observations,
        c.stale_hold_cycles,
        c.setpoints_withheld
    );
    println!("simulator: {}", r.session.simulator);
    for k in &r.criteria {
        println!(
            "{} {}: {} (required {})",
            if k.passed { "PASS" } else { "FAIL" },
            k.name,
            k.measured,
            k.required
        );
    }
}

/// Writes `report.json` and the memory plots into `out`.
fn write_outputs(r: &SoakReport, out: &Path) -> anyhow::Result<()> {
    crate::app::outputs::write_json(&out.join("report.json"), r)?;
    let series = |f: fn(&RssSample) -> Option<Rss>, base: Option<u64>, div: f64| {
        r.samples
            .iter()
            .filter_map(|s| {
                f(s).map(|m| {
                    let v = m.vm_rss_kib as f64 - base.map_or(0.0, |b| b as f64);
                    (s.clock_s / 60.0, v / div)
                })
            })
            .collect::<Vec<_>>()
    };
    if r.samples.is_empty() {
        return Ok(());
    }
    let growth = |g: Option<Growth>| g.map(|g| g.after_warmup_kib);
    crate::app::outputs::write_plot(
        &LineChart {
            title: format!(
                "resident memory (VmRSS), {} mode, time scale {}",
                format!("{:?}", r.mode).to_lowercase(),
                r.time_scale
            ),
            x_label: "loop clock (min)".into(),
            y_label: "MiB".into(),
            series: vec![
                Series::line("controller", series(|s| s.controller, None, 1024.0)),
                Series::line("firmware-sim", series(|s| s.simulator, None, 1024.0)),
            ],
        },
        &out.join("rss.svg"),
    );
    crate::app::outputs::write_plot(
        &LineChart {
            title: format!(
                "VmRSS change since warm-up ({:.0} min), limit {} KiB",
                r.warmup_s / 60.0,
                r.max_growth_kib
            ),
            x_label: "loop clock (min)".into(),
            y_label: "KiB".into(),
            series: vec![
                Series::line(
                    "controller",
                    series(|s| s.controller, growth(r.controller_rss), 1.0),
                ),
                Series::line(
                    "firmware-sim",
                    series(|s| s.simulator, growth(r.simulator_rss), 1.0),
                ),
            ],
        },
        &out.join("rss-growth.svg"),
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_status_parses_to_the_resident_fields() {
        let status = "Name:\tactive-pose\nVmPeak:\t  900000 kB\nVmRSS:\t  123456 kB\nRssAnon:\t   23456 kB\nRssFile:\t   90000 kB\nRssShmem:\t   10000 kB\nThreads:\t7\n";
        assert_eq!(
            Rss::parse(status),
            Some(Rss {
                vm_rss_kib: 123_456,
                anon_kib: 23_456,
                file_kib: 90_000,
                shmem_kib: 10_000
            })
        );
        assert_eq!(Rss::parse("Name:\tkthreadd\nState:\tS\n"), None);
        assert_eq!(Rss::parse("VmRSS:\t  12x kB\n"), None);
    }

    #[test]
    fn this_process_has_a_resident_size() {
        let mut buf = String::new();
        let r = Rss::read(std::process::id(), &mut buf).unwrap();
        assert!(r.vm_rss_kib > 100 && r.vm_rss_kib >= r.anon_kib, "{r:?}");
    }

    #[test]
    fn growth_is_measured_from_the_first_sample_after_warm_up() {
        // Warm-up growth (before 60 s) is ignored; after it, a peak of +300 and an end
        // of +100 KiB.
        let pts = [
            (0.0, 1000),
            (30.0, 5000),
            (60.0, 6000),
            (90.0, 6300),
            (120.0, 6100),
        ];
        let g = Growth::of(&pts, 60.0).unwrap();
        assert_eq!(g.samples, 3);
        assert_eq!(g.after_warmup_kib, 6000);
        assert_eq!(g.end_minus_warmup_kib, 100);
        assert_eq!(g.peak_minus_warmup_kib, 300);
        assert_eq!(g.max_minus_min_kib, 300);
        // 100 KiB per minute on a straight line -> 6000 KiB per hour.
        let line: Vec<(f64, u64)> = (0..10).map(|i| (60.0 * i as f64, 1000 + 100 * i)).collect();
        let g = Growth::of(&line, 0.0).unwrap();
        assert!((g.slope_kib_per_hour - 6000.0).abs() < 1e-6, "{g:?}");
        assert!(Growth::of(&pts, 100.0).is_none());
    }

    #[test]
    fn the_camera_counts_are_read_from_the_simulators_summary() {
        let line = "firmware-sim: 28406 setpoints received (28406 obeyed, 0 ignored), 0 violations, 291.7 s simulated; camera: 8714 frames, 3 dropped, 30 time-freezes; record x.json";
        assert_eq!(camera_frames(line), Some((8714, 3)));
        assert_eq!(camera_frames("firmware-sim: 1 setpoints received"), None);
        assert_eq!(camera_frames("camera: many frames, 0 dropped"), None);
    }

    #[test]
    fn the_soak_sim_config_is_the_shipped_one_with_a_small_record() {
        let dir = std::env::temp_dir().join(format!("ap-soak-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for mode in [VehicleKind::Gimbal, VehicleKind::Drone] {
            let p = soak_sim_config(mode, 1000, &dir).unwrap();
            let t: toml::Table = toml::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            assert_eq!(t["record"]["max_setpoints"].as_integer(), Some(1000));
            assert!(
                t.contains_key("vehicle") && t.contains_key("mavlink"),
                "{t:?}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
