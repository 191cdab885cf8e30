//! `active-pose train`: REINFORCE training of a Pose-DRL policy on the synthetic world's
//! train split, validated on the val split, the best weights written to `--out`.

use crate::algo::agent::config::{
    ElevationMode, Mode, PoseFrame, ReturnNorm, RewardKind, SameCamera, ViewReward, Viewpoint,
};
use crate::algo::agent::network::Kernel;
use crate::algo::rig::Rig;
use crate::train::reinforce::{TrainConfig, Trainer};
use crate::train::throughput::{Throughput, flops_per_decision};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The camera rig to train on (default: the built-in 31 HD cameras of
    /// 160906_band1).
    #[command(flatten)]
    pub rig: crate::app::rig::RigSourceArgs,
    /// Single-target (s) or multi-target (m).
    #[arg(long, value_enum)]
    pub mode: Mode,
    /// Where the best (by val error) weights go (safetensors). A resumable checkpoint
    /// is written beside it as NAME.ckpt.safetensors.
    #[arg(long, required_unless_present = "bench")]
    pub out: Option<PathBuf>,
    /// Active-sequences to train on (5 per update).
    #[arg(long, default_value_t = 2000)]
    pub episodes: usize,
    /// Seed of the initial weights, the sequences and the action draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Resume from a checkpoint written by an earlier run with the same settings.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Start from these weights (a policy of the same mode, head and inputs) instead
    /// of a random initialisation: fine-tuning, e.g. with a travel penalty. With
    /// `--resume`, the checkpoint's weights win.
    #[arg(long, value_name = "WEIGHTS")]
    pub init: Option<PathBuf>,
    /// Adam learning rate (halved at 1/3 and 2/3 of the updates).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Updates between validations.
    #[arg(long, default_value_t = 20)]
    pub val_every: usize,
    /// Val active-sequences per validation.
    #[arg(long, default_value_t = 30)]
    pub val_sequences: usize,
    /// The continue reward: the paper's (tau) or the code's (step penalty).
    #[arg(long, value_enum, default_value_t = RewardArg::Paper)]
    pub reward: RewardArg,
    /// The paper's tau.
    #[arg(long, default_value_t = 0.07, allow_hyphen_values = true)]
    pub tau: f64,
    /// The code reward's penalty per non-stop step.
    #[arg(long, default_value_t = 0.0625)]
    pub step_penalty: f64,
    /// Use the released code's options instead of the paper's: 4 aux inputs, no pose
    /// features, absolute elevation, per-step return normalisation.
    #[arg(long)]
    pub code_variant: bool,
    /// Frame of the single-target pose features.
    #[arg(long, value_enum, default_value_t = PoseFrame::Ego)]
    pub pose_frame: PoseFrame,
    /// What the greedy agent (validation, eval, the loop) does on a revisit; stored in
    /// the weights. Training keeps every sampled revisit and its penalty.
    #[arg(long, value_enum, default_value_t = SameCamera::Keep)]
    pub same_camera: SameCamera,
    /// Give the state the view canvases: how each rig camera would see the people
    /// estimated so far (facing, someone in the way, what it adds to their views).
    /// Stored in the weights.
    #[arg(long)]
    pub view_canvases: bool,
    /// What the viewpoint action chooses: two angles (the paper's) or one of the
    /// unvisited rig cameras, scored from each camera's encoding. Stored in the weights.
    #[arg(long, value_enum, default_value_t = Viewpoint::Angles)]
    pub viewpoint: Viewpoint,
    /// The viewpoint action's reward: the end reward shared by every view of an
    /// active-view (the paper's), or the fused error's drop each view brings. Stored in
    /// the weights.
    #[arg(long, value_enum, default_value_t = ViewReward::End)]
    pub view_reward: ViewReward,
    /// The discount of later drops in a `--view-reward gain` return (0 = each view's
    /// own drop only, 1 = every later drop). Stored in the weights.
    #[arg(long, default_value_t = 1.0, requires = "view_reward")]
    pub view_discount: f64,
    /// The reward's cost of flying, per second of the vehicle's travel to the next view
    /// (needs `--vehicle`), in units of the first view's error. Stored in the weights.
    #[arg(long, default_value_t = 0.0)]
    pub travel_penalty: f64,
    /// With `--view-reward expected`: what each candidate is charged per second of its
    /// move, in `--travel-penalty`'s units, instead of `--travel-penalty` (which then
    /// prices only the moves flown, in both actions): the viewpoint's price of flight
    /// apart from the stop's. Needs `--vehicle`. Stored in the weights.
    #[arg(long, value_name = "P")]
    pub candidate_travel_penalty: Option<f64>,
    /// How the camera moves between views while training (and validating).
    #[command(flatten)]
    pub flight: crate::app::eval_vehicle::VehicleArgs,
    /// Keep only weights whose greedy agent takes at most this many views per
    /// active-view on val (on average); by default the best val score at any views.
    #[arg(long)]
    pub keep_views_at_most: Option<f64>,
    /// Keep only weights whose greedy agent travels no longer per active-view on val
    /// than the best baseline (Random, Max-Azim or Front) at its views; needs `--vehicle`.
    #[arg(long, requires = "vehicle")]
    pub keep_travel_within_baseline: bool,
    /// Threads of the rollouts and the gradient (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print one JSON line per validation instead of a progress bar.
    #[arg(long)]
    pub json: bool,
    /// Measure throughput instead: run the `--episodes` updates without validation or
    /// files and report decisions/s, episodes/s and GFLOP/s against the FMA peak.
    #[arg(long, conflicts_with_all = ["out", "resume"])]
    pub bench: bool,
}

/// The continue-reward choice.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum RewardArg {
    /// 1 - min_{j>t} err_j / err_t - tau on each non-stop step.
    Paper,
    /// A constant step penalty of 0.0625.
    Code,
}

/// Runs `train`.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let mut cfg = TrainConfig::new(args.mode);
    cfg.episodes = args.episodes;
    cfg.seed = args.seed;
    cfg.learning_rate = args.lr;
    cfg.val_every = args.val_every;
    cfg.val_sequences = args.val_sequences;
    cfg.agent.tau = args.tau;
    cfg.agent.step_penalty = args.step_penalty;
    cfg.agent.pose_frame = args.pose_frame;
    cfg.agent.same_camera = args.same_camera;
    cfg.agent.view_canvases = args.view_canvases;
    cfg.agent.viewpoint = args.viewpoint;
    cfg.agent.travel_penalty = args.travel_penalty;
    cfg.agent.candidate_travel_penalty = args.candidate_travel_penalty;
    cfg.agent.view_reward = args.view_reward;
    cfg.agent.view_discount = args.view_discount;
    cfg.keep_views_at_most = args.keep_views_at_most;
    cfg.keep_travel_within_baseline = args.keep_travel_within_baseline;
    cfg.agent.reward = match args.reward {
        RewardArg::Paper => RewardKind::Paper,
        RewardArg::Code => RewardKind::Code,
    };
    if args.code_variant {
        cfg.agent.aux = crate::algo::agent::config::AuxInputs::Code;
        cfg.agent.pose_features = false;
        cfg.agent.elevation = ElevationMode::Absolute;
        cfg.agent.return_norm = ReturnNorm::PerStep;
    }
    if let Some(t) = args.threads {
        cfg.threads = t.max(1);
    }
    let rig = args.rig.rig()?;
    cfg.env.flight = args.flight.flight(&rig)?;
    for (flag, p) in [
        ("--travel-penalty", cfg.agent.travel_penalty),
        (
            "--candidate-travel-penalty",
            cfg.agent.candidate_travel_penalty.unwrap_or(0.0),
        ),
    ] {
        if p != 0.0 && cfg.env.flight.is_none() {
            anyhow::bail!("{flag} {p} needs --vehicle: a teleporting camera flies nothing");
        }
    }
    if cfg.env.flight.is_none() && cfg.agent.viewpoint == Viewpoint::Candidates {
        // The agent plans with the built-in gimbal's travel times while it teleports.
        cfg.travel = Some(std::sync::Arc::new(
            crate::app::vehicle_travel::camera_travel(
                &crate::app::config::ControllerConfig::default(),
                &rig,
            )?,
        ));
    }
    if args.bench {
        return bench(cfg, rig, args.json);
    }
    let Some(out) = args.out.as_ref() else {
        anyhow::bail!("--out is required unless --bench");
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let started = Instant::now();
    let mut trainer = Trainer::new(cfg.clone(), rig, None)?;
    if let Some(init) = &args.init {
        trainer.init_from(init)?;
    }
    if let Some(resume) = &args.resume {
        trainer.resume_from(resume)?;
    }
    let updates = cfg.updates();
    let command: Vec<String> = std::env::args().collect();
    let mut meta = HashMap::from([
        ("command".to_string(), command.join(" ")),
        ("seed".to_string(), args.seed.to_string()),
        ("episodes".to_string(), args.episodes.to_string()),
        ("learning_rate".to_string(), args.lr.to_string()),
        ("train_config".to_string(), serde_json::to_string(&cfg)?),
    ]);
    if let Some(init) = &args.init {
        meta.insert("init".to_string(), init.display().to_string());
    }
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(updates as u64)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} updates (eta {eta}) {msg}",
        )?
        .progress_chars("=> "),
    );
    bar.set_position(trainer.update() as u64);
    let ckpt = Trainer::checkpoint_path(out);
    let (mut reward, mut error, mut views) = (f64::NAN, f64::NAN, f64::NAN);
    let mut last_val = (f64::NAN, f64::NAN, f64::NAN);
    while trainer.update() < updates {
        let p = trainer.step()?;
        // Running means over about 20 updates.
        let a = 0.05;
        let ema = |old: f64, new: f64| {
            if old.is_nan() {
                new
            } else {
                old + a * (new - old)
            }
        };
        reward = ema(reward, p.reward);
        error = ema(error, p.error_mm);
        views = ema(views, p.views);
        bar.set_position(trainer.update() as u64);
        if trainer.update() % cfg.val_every == 0 || trainer.update() == updates {
            meta.insert(
                "training_time_s".to_string(),
                format!("{:.0}", started.elapsed().as_secs_f64()),
            );
            let val = trainer.validate_and_keep(out, &meta)?;
            trainer.save_checkpoint(&ckpt)?;
            last_val = (val.error_mm, val.views, val.score);
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "update": trainer.update(),
                        "reward": reward,
                        "error_mm": error,
                        "views": views,
                        "val_error_mm": val.error_mm,
                        "val_views": val.views,
                        "val_travel_s": val.travel_s,
                        "val_baseline_travel_s": val.baseline_travel_s,
                        "val_score": val.score,
                        "best_val_score": trainer.best_val(),
                        "elapsed_s": started.elapsed().as_secs_f64(),
                    })
                );
            }
        }
        bar.set_message(format!(
            "reward {reward:+.3} err {error:.1} mm views {views:.2} | val {:.1} mm {:.2} views score {:.3} (best {:.3})",
            last_val.0,
            last_val.1,
            last_val.2,
            trainer.best_val()
        ));
    }
    bar.finish();
    if !trainer.best_val().is_finite() {
        let mut budgets = Vec::new();
        if let Some(most) = cfg.keep_views_at_most {
            budgets.push(format!(
                "took at most {most} views per active-view (--keep-views-at-most)"
            ));
        }
        if cfg.keep_travel_within_baseline {
            budgets.push(
                "travelled no longer than the best baseline (--keep-travel-within-baseline)"
                    .to_string(),
            );
        }
        let why = if budgets.is_empty() {
            "no validation gave a finite score".to_string()
        } else {
            format!("no validation's greedy agent {}", budgets.join(" and "))
        };
        anyhow::bail!(
            "{why}: nothing was written to {}; the last weights are in the checkpoint {}",
            out.display(),
            ckpt.display()
        );
    }
    eprintln!(
        "trained {updates} updates in {:.0} s; best val score {:.3} (error over the best baseline's) -> {}",
        started.elapsed().as_secs_f64(),
        trainer.best_val(),
        out.display()
    );
    Ok(())
}

/// Runs `train --bench`: the updates of `cfg` from its seed, timed, then this machine's
/// FMA peak (measured after the updates, so that it does not compete with them).
fn bench(cfg: TrainConfig, rig: Rig, json: bool) -> anyhow::Result<()> {
    let mut trainer = Trainer::new(cfg.clone(), rig, None)?;
    let mut sum = Throughput::default();
    // Steps/s of each update, for the median and the worst.
    let mut rates = Vec::with_capacity(cfg.updates());
    let wall = Instant::now();
    while trainer.update() < cfg.updates() {
        let p = trainer.step()?;
        rates.push(p.decisions as f64 / (p.rollout_s + p.gradient_s).max(1e-9));
        sum.add(&p, cfg.env.active_views);
    }
    rates.sort_by(f64::total_cmp);
    let (median, worst) = (rates[rates.len() / 2], rates[0]);
    let wall_s = wall.elapsed().as_secs_f64();
    let shape = trainer.shape();
    let gflop_s = sum.gflop_s(&shape);
    let peaks = super::machine::fma_peaks();
    let threads = cfg.threads as f64;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "mode": format!("{:?}", cfg.agent.mode),
                "seed": cfg.seed,
                "threads": cfg.threads,
                "kernel": Kernel::best().name(),
                "totals": sum,
                "wall_s": wall_s,
                "decisions_per_s": sum.decisions_per_s(),
                "episodes_per_s": sum.sequences_per_s(),
                "mflop_per_decision": flops_per_decision(&shape) as f64 * 1e-6,
                "gflop_s": gflop_s,
                "update_decisions_per_s_median": median,
                "update_decisions_per_s_worst": worst,
                "fma_peak_per_core": peaks,
            })
        );
        return Ok(());
    }
    println!(
        "train bench: mode {:?}, {} updates of {} active-sequences x {} active-views, seed {}, {} threads, rollout kernel {}",
        cfg.agent.mode,
        sum.updates,
        cfg.batch_sequences,
        cfg.env.active_views,
        cfg.seed,
        cfg.threads,
        Kernel::best().name()
    );
    println!(
        "{} decisions in {:.2} s: {:.0} steps/s, {:.1} episodes/s, {:.2} views per active-view; rollouts {:.0} %, gradients {:.0} % of the time",
        sum.decisions,
        sum.seconds(),
        sum.decisions_per_s(),
        sum.sequences_per_s(),
        sum.decisions as f64 / sum.active_views.max(1) as f64,
        100.0 * sum.rollout_s / sum.seconds().max(1e-9),
        100.0 * sum.gradient_s / sum.seconds().max(1e-9),
    );
    println!("per update: median {median:.0} steps/s, worst {worst:.0} steps/s");
    for p in &peaks {
        println!(
            "{:.1} GFLOP/s ({:.1} MFLOP per step) = {:.1} % of the {} FMA peak of {} cores ({:.0} GFLOP/s: {:.1} per core, best of 9)",
            gflop_s,
            flops_per_decision(&shape) as f64 * 1e-6,
            100.0 * gflop_s / (p.best_gflop_s * threads),
            p.isa,
            cfg.threads,
            p.best_gflop_s * threads,
            p.best_gflop_s,
        );
    }
    Ok(())
}
