//! The command-line application: argument parsing and one module per subcommand.
//! Everything here is glue; the algorithms live in the library modules.

pub mod bench;
pub mod config;
pub mod demo;
pub mod eval;
pub mod eval_vehicle;
pub mod flight;
pub mod machine;
pub mod outputs;
pub mod panoptic;
pub mod policy_file;
pub mod policy_step;
pub mod rig;
pub mod run;
pub mod skeletons;
pub mod soak;
pub mod store;
pub mod train;
pub mod train_curves;
pub mod tune;
pub mod value_enums;
pub mod vehicle_travel;
pub mod world;

use clap::{Parser, Subcommand};

/// active-pose: fly one camera to the viewpoints that estimate a 3D human pose best.
#[derive(Debug, Parser)]
#[command(name = "active-pose", version, about, long_about = None)]
pub struct Cli {
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The main job on the built-in world: firmware-sim as a child (vehicle over MAVLink,
    /// camera over iceoryx2), the controller flying it, every active-view scored.
    Demo(demo::DemoArgs),
    /// Fly a real rig or drone: the controller against `[mavlink] endpoint`, observations
    /// from the perception stack on `<prefix>/observation`.
    Run(run::RunArgs),
    /// Print the summary of a camera rig read from a Panoptic calibration file.
    Rig(rig::RigArgs),
    /// Inspect real Panoptic data files (skeletons).
    #[command(subcommand)]
    Panoptic(panoptic::PanopticCommand),
    /// The synthetic Panoptic world: statistics of its simulated estimator.
    #[command(subcommand)]
    World(world::WorldCommand),
    /// Train a Pose-DRL policy (REINFORCE) on the synthetic world's train split.
    Train(train::TrainArgs),
    /// Plot `train --json` logs: val error and val views against episodes, a line per run.
    TrainCurves(train_curves::TrainCurvesArgs),
    /// The paper's Table 1 on the synthetic world for a trained policy and the baselines.
    Eval(eval::EvalArgs),
    /// Tune a baseline on the val split (the front baseline's auto stop threshold).
    #[command(subcommand)]
    Tune(tune::TuneCommand),
    /// The latency budget: the loop against firmware-sim for N cycles and the isolated
    /// stages, as a budget table and an SVG.
    Bench(bench::BenchArgs),
    /// One policy forward pass on inputs from .npy files: its outputs and step time
    /// (the Rust side of `benches/side_by_side`).
    PolicyStep(policy_step::PolicyStepArgs),
    /// This machine's limits on one core: read bandwidth from L2 to DRAM, FMA peak, and
    /// a raw iceoryx2 ping-pong beside our observation path.
    Machine(machine::MachineArgs),
    /// The long run: hours of the loop's clock against firmware-sim, resident memory of
    /// both processes sampled, and pass/fail on growth, overruns, dropped frames and
    /// an estimate from every active-view.
    Soak(soak::SoakArgs),
    /// Panoptic replay stores: export one from the synthetic world, or check one.
    #[command(subcommand)]
    Store(store::StoreCommand),
}

/// Which synthetic scene a command uses (shared by `demo` and `world stats`).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct SceneArgs {
    /// Scene kind of the synthetic world.
    #[arg(long, value_enum, default_value_t = crate::sim::world::SceneKind::Mafia)]
    pub scene: crate::sim::world::SceneKind,
    /// Scene index within the split's seed stream.
    #[arg(long, default_value_t = 0)]
    pub seed: u32,
    /// Seed stream (train, val, test never share a scene).
    #[arg(long, value_enum, default_value_t = crate::sim::world::Split::Test)]
    pub split: crate::sim::world::Split,
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Rig(args) => rig::run(&args),
        Command::Run(args) => run::run(&args),
        Command::Panoptic(cmd) => panoptic::run(&cmd),
        Command::World(cmd) => world::run(&cmd),
        Command::Train(args) => train::run(&args),
        Command::TrainCurves(args) => train_curves::run(&args),
        Command::Store(cmd) => store::run(&cmd),
        Command::Bench(args) => bench::run(&args),
        Command::Soak(args) => soak::run(&args),
        Command::PolicyStep(args) => policy_step::run(&args),
        Command::Machine(args) => machine::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Tune(cmd) => tune::run(&cmd),
    }
}
