//! `active-pose store`: the Panoptic replay store (see `replay_store` for the format):
//! `export` writes one from the synthetic world, `check` validates one and summarises it.

use crate::io::replay_store::ReplayStore;
use crate::sim::store_export::{ExportSpec, export_synthetic};
use crate::sim::virtual_camera::CameraConfig;
use crate::sim::world::EstimatorParams;
use anyhow::Context;
use std::path::PathBuf;

/// `store` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum StoreCommand {
    /// Write a replay store of a synthetic scene: every rig camera at N time-freezes,
    /// with the calibration and the ground truth as Panoptic files beside it.
    Export(ExportArgs),
    /// Validate a replay store and print its summary.
    Check(CheckArgs),
}

/// Arguments of `store export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The synthetic scene.
    #[command(flatten)]
    pub world: crate::app::SceneArgs,
    /// Recorded people instead of synthetic ones.
    #[command(flatten)]
    pub skeletons: crate::app::skeletons::SkeletonArgs,
    /// The camera rig (default: the built-in 31 HD cameras of 160906_band1); its
    /// calibration file is copied beside the store.
    #[command(flatten)]
    pub rig: crate::app::rig::RigSourceArgs,
    /// Time-freezes to write (one per active-view; each is 31 cameras x about 2.4 MB).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=10000))]
    pub frames: u32,
    /// Output directory (the sequence folder; the store goes to DIR/active_pose_store).
    #[arg(long)]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `store check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The store directory (the one holding store.toml).
    pub dir: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// A store's summary.
#[derive(Debug, serde::Serialize)]
pub struct StoreSummary {
    /// The store directory.
    pub dir: PathBuf,
    /// What produced it.
    pub source: String,
    /// Frames.
    pub frames: usize,
    /// Stored cameras.
    pub cameras: usize,
    /// Detection slots per view.
    pub max_people: usize,
    /// First and last scene time, s.
    pub time_span_s: [f64; 2],
    /// Whether ground truth (skeleton files) is available.
    pub ground_truth: bool,
}

fn summary(store: &ReplayStore) -> StoreSummary {
    let m = store.manifest();
    StoreSummary {
        dir: store.dir().to_path_buf(),
        source: m.source.clone(),
        frames: store.len(),
        cameras: m.cameras.len(),
        max_people: m.max_people,
        time_span_s: [store.time_s(0), store.time_s(store.len() - 1)],
        ground_truth: store.truth(0).is_some(),
    }
}

fn print(s: &StoreSummary, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(s)?);
    } else {
        println!(
            "{}: {} frames x {} cameras, {} detection slots, scene time {:.2}..{:.2} s, ground truth {}; source: {}",
            s.dir.display(),
            s.frames,
            s.cameras,
            s.max_people,
            s.time_span_s[0],
            s.time_span_s[1],
            if s.ground_truth { "yes" } else { "no" },
            s.source
        );
    }
    Ok(())
}

/// Runs a `store` subcommand.
pub fn run(cmd: &StoreCommand) -> anyhow::Result<()> {
    match cmd {
        StoreCommand::Export(a) => {
            let spec = ExportSpec {
                kind: a.world.scene,
                split: a.world.split,
                index: a.world.seed,
                frames: a.frames as usize,
                camera: CameraConfig::default(),
                estimator: EstimatorParams::default(),
                recording: a.skeletons.recording()?,
                command: std::env::args().collect::<Vec<_>>().join(" "),
                rig: a.rig.rig()?,
                calibration: a.rig.calibration.clone(),
            };
            let dir = export_synthetic(&spec, &a.out)
                .with_context(|| format!("exporting a store to {}", a.out.display()))?;
            let store = ReplayStore::open(&dir)?;
            print(&summary(&store), a.json)
        }
        StoreCommand::Check(a) => {
            let store = ReplayStore::open(&a.dir)?;
            print(&summary(&store), a.json)
        }
    }
}
