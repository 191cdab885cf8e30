//! `active-pose world ...`: the synthetic Panoptic world's statistics and the
//! learnability probe.

use crate::algo::agent::config::Mode;
use crate::algo::rig::Rig;
use crate::app::config::WorldConfig;
use crate::app::outputs::{write_json, write_plot};
use crate::io::panoptic;
use crate::io::plot::{LineChart, Series};
use crate::sim::world::stats::{StatsConfig, WorldStats, world_stats};
use crate::sim::world::{Estimator, Scene};
use crate::train::env::EnvSettings;
use crate::train::probe::{ProbeConfig, ProbeReport, probe};
use anyhow::Context;
use indicatif::ProgressBar;
use std::path::PathBuf;

/// The `world` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum WorldCommand {
    /// Single-view error distribution, best/worst view ratio and fused error versus the
    /// number of views (random and oracle-sorted) for one scene, plus an SVG plot.
    Stats(StatsArgs),
    /// How much of each camera's marginal gain the policy's own inputs predict: an MLP
    /// fitted on train-split time-freezes, its R^2 on the test split and a greedy
    /// selector on its predictions against Random, Max-Azim and Oracle for k = 2..6.
    /// The default sizes take under 2 minutes per mode on two cores in a release build.
    Probe(ProbeArgs),
}

/// Arguments of `world stats`.
#[derive(Debug, clap::Args)]
pub struct StatsArgs {
    /// The synthetic scene.
    #[command(flatten)]
    pub world: crate::app::SceneArgs,
    /// Recorded people instead of synthetic ones.
    #[command(flatten)]
    pub skeletons: crate::app::skeletons::SkeletonArgs,
    /// Panoptic calibration file to take the rig from (default: the built-in 31 HD cameras).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Camera type to select from the calibration file.
    #[arg(long = "type", default_value = "hd")]
    pub camera_type: String,
    /// World config (TOML) with the estimator parameters (default: built-in defaults,
    /// the same as config/world.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Time-freezes sampled from the scene.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub instants: u32,
    /// Random subsets per (target, instant, k) for the random curve.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=10000))]
    pub draws: u32,
    /// Where to write the SVG plot of both curves.
    #[arg(long, default_value = "out/world/stats.svg")]
    pub svg: PathBuf,
    /// Print the figures as JSON on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `world probe`.
#[derive(Debug, clap::Args)]
pub struct ProbeArgs {
    /// Single-target (s) or multi-target (m): the state, the feature map and the error.
    #[arg(long, value_enum)]
    pub mode: Mode,
    /// Test-split scenes per kind to report on (one active-sequence each).
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub scenes: u32,
    /// Train-split scenes per kind to fit on (one active-sequence each).
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(1..=10000))]
    pub train_scenes: u32,
    /// Active-views (time-freezes) per active-sequence.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub active_views: u64,
    /// Passes of the MLP over the training set.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub epochs: u64,
    /// Seeds the camera growth of the data sets, the MLP and the Random and Max-Azim
    /// baselines (the sequences are those of `eval`'s seed 0).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// World config (TOML) with the estimator parameters (default: built-in defaults,
    /// the same as config/world.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Give each candidate also how it would see the targets among the people the
    /// policy estimated (facing, someone in the way, distance), its angle to the
    /// visited cameras, and what it would add to the views of the people estimated so
    /// far in the active-view: what a state with everyone's estimated poses could learn
    /// from.
    #[arg(long)]
    pub geometry: bool,
    /// Use the state of an agent with the view canvases (how each rig camera would see
    /// the people estimated so far, drawn on the ego-centric canvas) instead of the
    /// paper's state.
    #[arg(long)]
    pub view_canvases: bool,
    /// Also write the full figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Where to write the SVG of error against k for the four selectors.
    #[arg(long, default_value = "out/world/probe.svg")]
    pub svg: PathBuf,
}

/// Runs a `world` subcommand.
pub fn run(cmd: &WorldCommand) -> anyhow::Result<()> {
    match cmd {
        WorldCommand::Stats(args) => stats(args),
        WorldCommand::Probe(args) => run_probe(args),
    }
}

fn run_probe(args: &ProbeArgs) -> anyhow::Result<()> {
    let rig = Rig::panoptic_hd();
    let world = match &args.config {
        Some(path) => WorldConfig::load(path)?,
        None => WorldConfig::default(),
    };
    let mut cfg = ProbeConfig::new(args.mode);
    cfg.train_scenes = args.train_scenes;
    cfg.test_scenes = args.scenes;
    cfg.env = EnvSettings {
        active_views: args.active_views as usize,
        estimator: world.estimator,
        ..EnvSettings::default()
    };
    cfg.model.epochs = args.epochs as usize;
    cfg.seed = args.seed;
    cfg.geometry = args.geometry;
    cfg.view_canvases = args.view_canvases;
    cfg.threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    tracing::info!(
        mode = args.mode.letter(),
        train_scenes = cfg.train_scenes,
        test_scenes = cfg.test_scenes,
        threads = cfg.threads,
        "running the learnability probe"
    );
    let bar = ProgressBar::new(cfg.stages() as u64);
    let started = std::time::Instant::now();
    let report = probe(&cfg, &rig, &mut |stage| {
        bar.set_message(stage.to_string());
        bar.inc(1);
    })
    .context("fitting the probe")?;
    bar.finish_and_clear();
    println!(
        "learnability probe, mode {}: fitted on {} train-split sequences, reported on {} test-split sequences ({:.0} s)",
        args.mode.letter(),
        report.train.sequences,
        report.test.sequences,
        started.elapsed().as_secs_f64()
    );
    print!("{}", report.table());
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    if write_plot(&probe_chart(&report), &args.svg) {
        println!("plot: {}", args.svg.display());
    }
    Ok(())
}

fn probe_chart(r: &ProbeReport) -> LineChart {
    let line = |name: &str, row: &dyn Fn(&crate::train::probe::SelectorPoint) -> f64| {
        Series::line(
            name,
            r.selectors.iter().map(|p| (p.k as f64, row(p))).collect(),
        )
    };
    LineChart {
        title: format!(
            "Learnability probe ({}): error against views, test split",
            r.mode.letter()
        ),
        x_label: "views per active-view (k)".into(),
        y_label: "mean error (mm/joint)".into(),
        series: vec![
            line("Probe (greedy on predicted gain)", &|p| {
                p.probe.all().error_mm
            }),
            line("Random", &|p| p.random.all().error_mm),
            line("Max-Azim", &|p| p.max_azim.all().error_mm),
            line("Oracle", &|p| p.oracle.all().error_mm),
        ],
    }
}

fn stats(args: &StatsArgs) -> anyhow::Result<()> {
    let rig = match &args.calibration {
        Some(path) => {
            let cams = panoptic::load_calibration(path)?;
            Rig::from_calibration(&cams, &args.camera_type)
                .with_context(|| format!("building the rig from {}", path.display()))?
        }
        None => Rig::panoptic_hd(),
    };
    let cfg = match &args.config {
        Some(path) => WorldConfig::load(path)?,
        None => WorldConfig::default(),
    };
    let scene = args.skeletons.apply(Scene::generate(
        args.world.scene,
        args.world.split,
        args.world.seed,
        &rig,
    ))?;
    let estimator = Estimator::new(&scene, cfg.estimator);
    let sampling = StatsConfig {
        instants: args.instants as usize,
        random_draws: args.draws as usize,
        ..StatsConfig::default()
    };
    tracing::info!(
        scene = args.world.scene.name(),
        seed = args.world.seed,
        people = scene.people.len(),
        "computing world stats"
    );
    let s = world_stats(&scene, &rig, &estimator, &sampling);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_table(&s);
    }
    if write_plot(&curve_chart(&s), &args.svg) && !args.json {
        println!("plot: {}", args.svg.display());
    }
    Ok(())
}

fn curve_chart(s: &WorldStats) -> LineChart {
    LineChart {
        title: format!(
            "{} scene {} ({:?}): fused error vs views",
            s.scene.name(),
            s.index,
            s.split
        ),
        x_label: "views fused (k)".into(),
        y_label: "root-aligned MPJPE (mm)".into(),
        series: vec![
            Series::line(
                "random views",
                s.curve.iter().map(|p| (p.k as f64, p.random_mm)).collect(),
            ),
            Series::line(
                "oracle-sorted views",
                s.curve.iter().map(|p| (p.k as f64, p.sorted_mm)).collect(),
            ),
        ],
    }
}

fn print_table(s: &WorldStats) {
    println!(
        "scene {} #{} ({:?} split): {} people, {} cameras, {} time-freezes",
        s.scene.name(),
        s.index,
        s.split,
        s.people,
        s.cameras,
        s.config.instants
    );
    if let Some(r) = &s.recording {
        println!("{}", crate::app::skeletons::describe(r));
    }
    println!("detection rate            {:.3}", s.detection_rate);
    println!(
        "single-view error (mm)    median {:.1}  p90 {:.1}  mean {:.1}  (n = {})",
        s.single_view.median, s.single_view.p90, s.single_view.mean, s.single_view.count
    );
    println!(
        "worst/best view ratio     median {:.2}  p90 {:.2}",
        s.best_worst_ratio.median, s.best_worst_ratio.p90
    );
    let c = &s.calibration;
    println!(
        "calibration               Spearman(error, mean joint confidence) {:.2}  R^2 of error on confidences {:.2}  visibility accuracy {:.3}  box IoU {:.2}  (n = {})",
        c.spearman_confidence_error,
        c.r2_confidence_error,
        c.visibility_accuracy,
        c.box_iou,
        c.views
    );
    let m = &s.matching;
    println!(
        "matching ({} views/freeze)  accuracy {:.3}  false merges {}  false splits {}  dropped {}  (of {} detections)",
        s.config.matching_views,
        m.accuracy(),
        m.false_merges,
        m.false_splits,
        m.dropped,
        m.detections
    );
    println!("fused error vs k (mm):");
    println!("    k   random   oracle-sorted");
    for p in &s.curve {
        let mark = if p.k == s.sorted_best_k {
            "  <- sorted minimum"
        } else {
            ""
        };
        println!(
            "  {:3}  {:7.1}  {:7.1}{mark}",
            p.k, p.random_mm, p.sorted_mm
        );
    }
}
