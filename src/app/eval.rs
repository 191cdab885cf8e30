//! `active-pose eval`: the Table 1 analog of a trained policy on the synthetic world,
//! with an SVG of error versus views (the paper's Fig. 4 left), its camera teleported
//! or flown by a vehicle ([`crate::app::eval_vehicle`]); or one scene through the
//! control loop offline, the demo's twin.

use crate::algo::agent::config::Viewpoint;
use crate::algo::agent::network::Precision;
use crate::algo::agent::{Mode, PoseDrlAgent};
use crate::algo::rig::{Rig, ViewAngles};
use crate::app::config::ControllerConfig;
use crate::app::outputs::{write_json, write_plot};
use crate::io::plot::{LineChart, Series};
use crate::sim::virtual_camera::ClockMode;
use crate::sim::world::Split;
use crate::train::env::EnvSettings;
use crate::train::eval::{EvalConfig, EvalReport, evaluate};
use anyhow::bail;
use indicatif::ProgressBar;
use std::path::PathBuf;

/// Arguments of `eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The policy's weights (safetensors written by `train`).
    #[arg(long)]
    pub policy: PathBuf,
    /// Single-target (s) or multi-target (m); must match the policy.
    #[arg(long, value_enum)]
    pub mode: Mode,
    /// Seed stream to evaluate on.
    #[arg(long, value_enum, default_value_t = Split::Test)]
    pub split: Split,
    /// Evaluation seeds.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub seeds: u64,
    /// Scenes per kind.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub scenes: u32,
    /// Active-sequences per scene and seed.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub sequences: u32,
    /// Skip the error-versus-views curve (faster).
    #[arg(long)]
    pub no_curve: bool,
    /// Where to write the SVG of error versus views.
    #[arg(long, default_value = "out/eval/views.svg")]
    pub svg: PathBuf,
    /// With `--vehicle`: where to write the SVG of error against travel per
    /// active-view (each fixed-k policy as a line over k, the auto rows as points, the
    /// `--also-policy` agents as a line through theirs).
    #[arg(long, default_value = "out/eval/trade-off.svg")]
    pub trade_off_svg: PathBuf,
    /// Also play these weights' greedy agents (same mode), a row each, named by the
    /// file's stem: for example the agent trained at several travel penalties.
    #[arg(long, value_name = "FILE")]
    pub also_policy: Vec<PathBuf>,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// How the network stores its dense weights (f16: rounded at load time).
    #[arg(long, value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
    /// Threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// The vehicle and clock.
    #[command(flatten)]
    pub flight: crate::app::eval_vehicle::VehicleArgs,
    /// What the greedy agent does when its viewpoint maps to a camera it already
    /// visited: keep the revisit, or go to a random unvisited camera (the released
    /// code's eval-time `agent_eval_same_cam_strategy`). Default: the weights' setting.
    #[arg(long, value_enum)]
    pub same_camera: Option<crate::algo::agent::config::SameCamera>,
    /// Instead of the table: run this one scene through the control loop offline (an
    /// ideal vehicle, the camera in-process, a manual clock), the demo's offline twin.
    /// With `--scene-seed`, `--active-views` and `--policy-seed` equal to the demo's
    /// `--seed`, `--active-views` and `[policy] seed`, it scores the same active-views.
    #[arg(long, value_enum)]
    pub scene: Option<crate::sim::world::SceneKind>,
    /// Scene index of `--scene` within `--split`.
    #[arg(long, default_value_t = 0)]
    pub scene_seed: u32,
    /// Active-views of the `--scene` run.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=100000))]
    pub active_views: u64,
    /// The agent's seed in the `--scene` run (the demo's `[policy] seed`).
    #[arg(long, default_value_t = 0)]
    pub policy_seed: u64,
    /// Fly this policy in the `--scene` / `--store` run instead of `--policy`'s agent,
    /// as `demo --policy` does (the table plays every baseline).
    #[arg(long, value_enum)]
    pub baseline: Option<crate::app::config::PolicyKind>,
    /// Views per active-view of a fixed-k `--baseline` (the demo's `--views`).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub views: u32,
    /// Real time: start the `--scene` run's scene this many frames later (to replay a
    /// demo: its first active-view's `first_frame` less the run's own).
    #[arg(long, default_value_t = 0)]
    pub start_frame: u64,
    /// Like `--scene`, but replaying this Panoptic replay store (the directory with
    /// store.toml), as `demo --store` does.
    #[arg(long, conflicts_with = "scene")]
    pub store: Option<PathBuf>,
    /// The camera rig (default: the built-in 31 HD cameras).
    #[command(flatten)]
    pub rig: crate::app::rig::RigSourceArgs,
    /// Recorded people instead of synthetic ones: runs the one-scene loop of `--scene`
    /// (the Table 1 analog runs on the synthetic scenes).
    #[command(flatten)]
    pub skeletons: crate::app::skeletons::SkeletonArgs,
    /// The Front auto rows' stop thresholds (a file `tune front --out` wrote; default:
    /// the shipped models/front-auto.toml, built in).
    #[arg(long)]
    pub front_thresholds: Option<PathBuf>,
}

/// Runs `eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    if args.store.is_some() && args.rig.calibration.is_some() {
        bail!("--calibration and --store: a replay store brings its own calibration");
    }
    if args.store.is_some() && args.skeletons.skeletons.is_some() {
        bail!("--skeletons and --store: a replay store brings its own people");
    }
    let rig = args.rig.rig()?;
    let mut agent = crate::app::policy_file::load_agent(&args.policy, &rig, args.precision)?;
    if let Some(same_camera) = args.same_camera {
        agent.set_same_camera(same_camera);
    }
    if agent.config().mode != args.mode {
        bail!(
            "{} is a {}-mode policy, --mode asks for {}",
            args.policy.display(),
            agent.config().mode.letter(),
            args.mode.letter()
        );
    }
    if args.scene.is_some() || args.store.is_some() || args.skeletons.skeletons.is_some() {
        return run_scene(args, agent, &rig);
    }
    if args.baseline.is_some() || args.start_frame > 0 {
        bail!(
            "--baseline and --start-frame are for a --scene or --store run: the table plays every baseline"
        );
    }
    let thresholds = match &args.front_thresholds {
        Some(path) => crate::app::tune::FrontAutoFile::load(path)?,
        None => crate::app::tune::FrontAutoFile::shipped()?,
    };
    let front_auto = thresholds.entry(args.mode).threshold as f32;
    let cfg = EvalConfig {
        split: args.split,
        seeds: args.seeds,
        scenes: args.scenes,
        sequences: args.sequences,
        env: EnvSettings {
            flight: args.flight.flight(&rig)?,
            ..EnvSettings::default()
        },
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1),
    };
    let flying = cfg.env.flight.clone();
    // A candidate-scoring agent plans with the flight's travel times, or the built-in
    // gimbal's while the table teleports.
    let plan_travel = |agent: &mut PoseDrlAgent| -> anyhow::Result<()> {
        match &flying {
            Some(f) if agent.config().viewpoint == Viewpoint::Candidates => {
                agent.set_travel(f.travel.clone());
                Ok(())
            }
            _ => crate::app::vehicle_travel::give_travel(agent, &ControllerConfig::default(), &rig),
        }
    };
    plan_travel(&mut agent)?;
    let mut others = Vec::new();
    for path in &args.also_policy {
        let mut other = crate::app::policy_file::load_agent(path, &rig, args.precision)?;
        if other.config().mode != args.mode {
            bail!(
                "--also-policy {} is a {}-mode policy, --mode asks for {}",
                path.display(),
                other.config().mode.letter(),
                args.mode.letter()
            );
        }
        plan_travel(&mut other)?;
        let name = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        others.push((name, other));
    }
    let steps =
        9 + if args.no_curve {
            0
        } else {
            agent.config().max_views
        } + if flying.is_some() { 4 } else { 0 }
            + others.len();
    let bar = ProgressBar::new(steps as u64);
    let started = std::time::Instant::now();
    let report = evaluate(
        &agent,
        &others,
        &rig,
        &cfg,
        !args.no_curve,
        front_auto,
        &mut |what| {
            bar.set_message(what.to_string());
            bar.inc(1);
        },
    );
    bar.finish_and_clear();
    println!(
        "{} on the synthetic {} split: {} seeds x 3 kinds x {} scenes x {} sequences of 10 active-views ({:.0} s)",
        args.policy.display(),
        format!("{:?}", args.split).to_lowercase(),
        args.seeds,
        args.scenes,
        args.sequences,
        started.elapsed().as_secs_f64()
    );
    println!(
        "mean error, mm/joint; fixed rows at k = {}; revisits: {:?}; Front auto stops at mean view confidence >= {:.3} (tuned on val)",
        report.k,
        agent.config().same_camera,
        report.front_auto_threshold
    );
    match &flying {
        Some(f) => println!(
            "camera flown by the {} ({}), the loop's planner and settling: {:.2} s per move on average; travel is s per active-view",
            f.vehicle,
            clock_name(f.clock),
            f.mean_move_s
        ),
        None => println!("camera teleported between views in frozen time"),
    }
    if let Some(path) = &args.rig.calibration {
        println!(
            "rig: {} \"{}\" cameras from {}",
            rig.len(),
            args.rig.camera_type,
            path.display()
        );
    }
    print!("{}", report.table());
    if !report.curve.is_empty() {
        println!("fixed k, all scenes (mm), and the agent's ratios:");
        print!("{}", report.curve_table());
    }
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    if !report.curve.is_empty() && write_plot(&curve_chart(&report), &args.svg) {
        println!("curve: {}", args.svg.display());
    }
    if flying.is_some() && write_plot(&trade_off_chart(&report), &args.trade_off_svg) {
        println!("trade-off: {}", args.trade_off_svg.display());
    }
    Ok(())
}

/// Error against travel per active-view (all scenes): each fixed-k policy of the
/// curve as a line over k, the auto rows as points, and the agent's weights (the
/// report's and the `--also-policy` ones) as a line in order of travel.
fn trade_off_chart(r: &EvalReport) -> LineChart {
    let m = r.mode.letter();
    let over_k = |i: usize, f: &dyn Fn(&crate::train::eval::CurvePoint) -> f64| {
        r.curve
            .iter()
            .map(|p| (p.travel_s[i], f(p)))
            .collect::<Vec<_>>()
    };
    let point = |c: crate::train::eval::Cell| (c.travel_s, c.error_mm);
    let agent = format!("Pose-DRL-{m} auto");
    let mut weights: Vec<(f64, f64)> = r
        .rows
        .iter()
        .filter(|row| row.model.starts_with(&agent))
        .map(|row| point(row.all()))
        .collect();
    weights.sort_by(|a, b| a.0.total_cmp(&b.0));
    let front_auto = r
        .row(&format!("Front-{m} auto"))
        .map_or(Vec::new(), |row| vec![point(row.all())]);
    // Without the curve (`--no-curve`) only the auto rows' points.
    let mut series = if r.curve.is_empty() {
        Vec::new()
    } else {
        vec![
            Series::line(format!("Pose-DRL-{m} fixed k"), over_k(0, &|p| p.agent_mm)),
            Series::line("Random", over_k(1, &|p| p.random_mm)),
            Series::line("Max-Azim", over_k(2, &|p| p.max_azim_mm)),
            Series::line(format!("Front-{m}"), over_k(3, &|p| p.front_mm)),
            Series::line("Oracle", over_k(4, &|p| p.oracle_mm)),
        ]
    };
    series.push(Series::markers(format!("Front-{m} auto"), front_auto));
    series.push(if weights.len() > 1 {
        Series::line(format!("{agent}, each weights file"), weights)
    } else {
        Series::markers(agent, weights)
    });
    LineChart {
        title: format!("Pose-DRL-{m}: error against flight time (all scenes)"),
        x_label: "travel per active-view (s)".into(),
        y_label: "mean error (mm/joint)".into(),
        series,
    }
}

fn curve_chart(r: &EvalReport) -> LineChart {
    let pts = |f: &dyn Fn(&crate::train::eval::CurvePoint) -> f64| {
        r.curve
            .iter()
            .map(|p| (p.k as f64, f(p)))
            .collect::<Vec<_>>()
    };
    let m = r.mode.letter();
    let auto = r.rows[0].all();
    let front_auto = r.row(&format!("Front-{m} auto")).map_or(Vec::new(), |row| {
        vec![(row.all().views, row.all().error_mm)]
    });
    LineChart {
        title: format!("Pose-DRL-{m}: error against views (all scenes)"),
        x_label: "views per active-view".into(),
        y_label: "mean error (mm/joint)".into(),
        series: vec![
            Series::line(format!("Pose-DRL-{m} fixed k"), pts(&|p| p.agent_mm)),
            Series::line("Random", pts(&|p| p.random_mm)),
            Series::line("Max-Azim", pts(&|p| p.max_azim_mm)),
            Series::line(format!("Front-{m}"), pts(&|p| p.front_mm)),
            Series::line("Oracle", pts(&|p| p.oracle_mm)),
            Series::markers(
                format!("Pose-DRL-{m} auto"),
                vec![(auto.views, auto.error_mm)],
            ),
            Series::markers(format!("Front-{m} auto"), front_auto),
        ],
    }
}

/// The name of a clock mode as `--clock` spells it.
fn clock_name(c: ClockMode) -> &'static str {
    match c {
        ClockMode::TimeFreeze => "time-freeze",
        ClockMode::RealTime => "real-time",
    }
}

/// One scored active-view of an `eval --scene` run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SceneActiveView {
    /// Active-view index.
    pub index: u64,
    /// Scene frame of its first view.
    pub first_frame: u64,
    /// Scene frame it is scored at: its last view's.
    pub frame: u64,
    /// Scene time of that frame, s.
    pub scene_time_s: f64,
    /// Rig cameras visited, in order.
    pub cameras: Vec<i32>,
    /// Score against the ground truth.
    pub score: Option<crate::algo::scoring::ActiveViewScore>,
    /// Time spent travelling between its views, s.
    pub travel_s: f64,
}

/// What an `eval --scene` or `--store` run replayed.
#[derive(Clone, Debug, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayedWorld {
    /// A scene of the synthetic world.
    Synthetic {
        /// Scene kind.
        scene: crate::sim::world::SceneKind,
        /// Scene index.
        scene_seed: u32,
        /// Seed stream.
        split: Split,
        /// The skeleton recording the people follow (`--skeletons`), if any.
        skeletons: Option<crate::sim::world::RecordingSummary>,
    },
    /// A replay store.
    Store {
        /// Its directory.
        path: PathBuf,
        /// The scene its manifest names, if any.
        scene: Option<String>,
        /// What produced it (the manifest's `source`).
        source: String,
    },
}

/// The report of an `eval --scene` run (`--json`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct SceneReport {
    /// The policy file.
    pub policy: PathBuf,
    /// The policy flown: the file's agent, or `--baseline`.
    pub policy_name: String,
    /// What was replayed.
    pub world: ReplayedWorld,
    /// The vehicle flown (an ideal one: it follows every setpoint exactly).
    pub vehicle: crate::app::config::VehicleKind,
    /// Time-freeze or real time.
    pub clock: ClockMode,
    /// Mean fused error over the scored active-views, mm.
    pub mean_error_mm: f64,
    /// Mean views taken per active-view.
    pub mean_views: f64,
    /// Mean views fused per scored person and active-view.
    pub mean_views_fused: f64,
    /// Mean travel per active-view, s.
    pub mean_travel_s: f64,
    /// Active-views not scored: their last view's truth was no longer kept.
    pub unscored: u64,
    /// The loop's counters.
    pub counters: crate::rt::control_loop::LoopCounters,
    /// Every active-view.
    pub active_views: Vec<SceneActiveView>,
}

/// `eval --scene` / `--store`: the demo's active-sequence, offline.
fn run_scene(args: &EvalArgs, mut agent: PoseDrlAgent, rig: &Rig) -> anyhow::Result<()> {
    use crate::sim::virtual_camera::{CameraConfig, VirtualCamera};
    use crate::sim::world::{Estimator, EstimatorParams, Scene};
    let kind = args.scene.unwrap_or(crate::sim::world::SceneKind::Mafia);
    agent.reseed(args.policy_seed);
    let vehicle = args
        .flight
        .vehicle
        .unwrap_or(crate::app::config::VehicleKind::Gimbal);
    let mut cfg = args.flight.controller_config(vehicle, rig)?;
    let flies_agent = args
        .baseline
        .is_none_or(|k| k == crate::app::config::PolicyKind::PoseDrl);
    if flies_agent {
        cfg.control.max_views = cfg.control.max_views.min(agent.config().max_views);
        crate::app::vehicle_travel::give_travel(&mut agent, &cfg, rig)?;
    }
    let mut cam_cfg = CameraConfig {
        mode: args.flight.clock,
        ..CameraConfig::default()
    };
    cam_cfg.start_s += args.start_frame as f64 / cam_cfg.fps;
    let recording = args.skeletons.recording()?;
    let mut world = ReplayedWorld::Synthetic {
        scene: kind,
        scene_seed: args.scene_seed,
        split: args.split,
        skeletons: recording.as_ref().map(|r| r.summary()),
    };
    let camera = match &args.store {
        Some(dir) => {
            let store = crate::io::replay_store::ReplayStore::open(dir)?;
            world = ReplayedWorld::Store {
                path: dir.clone(),
                scene: store.manifest().scene.clone(),
                source: store.manifest().source.clone(),
            };
            if (store.len() as u64) < args.active_views {
                bail!(
                    "{} has {} frames: fewer than --active-views {}",
                    dir.display(),
                    store.len(),
                    args.active_views
                );
            }
            VirtualCamera::replay(store, &cam_cfg)
        }
        None => {
            let mut scene = Scene::generate(kind, args.split, args.scene_seed, rig);
            if let Some(rec) = recording {
                scene = scene.with_recording(rec);
            }
            let estimator = Estimator::new(&scene, EstimatorParams::default());
            // A store serves its rig's cameras; the synthetic world renders the vehicle's.
            VirtualCamera::new(args.flight.flown_rig(rig)?, scene, estimator, &cam_cfg)
        }
    };
    let start = ViewAngles {
        azimuth: 0.0,
        elevation: 0.0,
    };
    let planner = crate::algo::motion::OrbitPlanner::new(
        crate::app::vehicle_travel::orbit_limits(&cfg, rig),
        start,
    )?;
    let first = crate::app::flight::first_camera(args.policy_seed, args.scene_seed, rig);
    let policy: Box<dyn crate::algo::policy::Policy> = match args.baseline {
        Some(kind) if !flies_agent => {
            cfg.policy.kind = kind;
            cfg.policy.views = args.views as usize;
            cfg.policy.seed = args.policy_seed;
            crate::app::flight::build_policy(&cfg, rig)?.0
        }
        _ => Box::new(agent),
    };
    let policy_name = policy.name().to_string();
    let run = crate::sim::headless::run(
        rig,
        camera,
        cam_cfg.fps,
        cfg.control.clone(),
        policy,
        planner,
        start,
        first,
        args.active_views,
    );
    let active_views: Vec<SceneActiveView> = run
        .estimates
        .iter()
        .map(|(e, gt)| SceneActiveView {
            index: e.active_view,
            first_frame: e.frame,
            frame: e.last_frame,
            scene_time_s: gt.scene_time_s,
            cameras: e.view_cameras[..e.views as usize].to_vec(),
            score: crate::algo::scoring::score(e, gt),
            travel_s: e.travel_ns as f64 * 1e-9,
        })
        .collect();
    let scored: Vec<(f64, f64)> = active_views
        .iter()
        .filter_map(|a| a.score.as_ref().map(|s| (s.error_mm, s.mean_views_fused())))
        .collect();
    let n_scored = scored.len().max(1) as f64;
    let n_views = active_views.len().max(1) as f64;
    let report = SceneReport {
        policy: args.policy.clone(),
        policy_name,
        world,
        vehicle,
        clock: args.flight.clock,
        mean_travel_s: active_views.iter().map(|a| a.travel_s).sum::<f64>() / n_views,
        unscored: run.unscored,
        mean_error_mm: scored.iter().map(|s| s.0).sum::<f64>() / n_scored,
        mean_views_fused: scored.iter().map(|s| s.1).sum::<f64>() / n_scored,
        mean_views: active_views
            .iter()
            .map(|a| a.cameras.len() as f64)
            .sum::<f64>()
            / n_views,
        counters: run.counters,
        active_views,
    };
    for a in &report.active_views {
        println!(
            "active-view {:3}  t = {:6.2} s  views {:2} {:?}  fused {:?}  error {:6.1} mm  travel {:5.2} s",
            a.index,
            a.scene_time_s,
            a.cameras.len(),
            a.cameras,
            a.score.as_ref().map_or(&[][..], |s| &s.views_fused[..]),
            a.score.as_ref().map_or(f64::NAN, |s| s.error_mm),
            a.travel_s
        );
    }
    println!(
        "summary: {} active-views, mean error {:.1} mm, {:.1} views ({:.1} fused per person), travel {:.2} s per active-view (offline: ideal {}, {}, manual clock)",
        report.active_views.len(),
        report.mean_error_mm,
        report.mean_views,
        report.mean_views_fused,
        report.mean_travel_s,
        crate::app::vehicle_travel::name(vehicle),
        clock_name(report.clock)
    );
    if let ReplayedWorld::Synthetic {
        skeletons: Some(r), ..
    } = &report.world
    {
        println!("{}", crate::app::skeletons::describe(r));
    }
    if report.counters.active_views < args.active_views {
        bail!(
            "the loop finished {} of {} active-views: {:?}",
            report.counters.active_views,
            args.active_views,
            report.counters
        );
    }
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    Ok(())
}
