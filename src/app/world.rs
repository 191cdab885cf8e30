//! `active-pose world ...`: the synthetic Panoptic world's statistics.

use crate::algo::rig::Rig;
use crate::app::config::WorldConfig;
use crate::app::outputs::write_plot;
use crate::io::panoptic;
use crate::io::plot::{LineChart, Series};
use crate::sim::world::stats::{StatsConfig, WorldStats, world_stats};
use crate::sim::world::{Estimator, Scene};
use anyhow::Context;
use std::path::PathBuf;

/// The `world` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum WorldCommand {
    /// Single-view error distribution, best/worst view ratio and fused error versus the
    /// number of views (random and oracle-sorted) for one scene, plus an SVG plot.
    Stats(StatsArgs),
}

/// Arguments of `world stats`.
#[derive(Debug, clap::Args)]
pub struct StatsArgs {
    /// The synthetic scene.
    #[command(flatten)]
    pub world: crate::app::SceneArgs,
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

/// Runs a `world` subcommand.
pub fn run(cmd: &WorldCommand) -> anyhow::Result<()> {
    match cmd {
        WorldCommand::Stats(args) => stats(args),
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
    let scene = Scene::generate(args.world.scene, args.world.split, args.world.seed, &rig);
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
