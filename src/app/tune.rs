//! `active-pose tune front`: the front baseline's auto variant's stop threshold, tuned on
//! the val split (the rule is in [`crate::train::tune`]), and the thresholds file it
//! writes. The shipped file, `models/front-auto.toml`, is built into the binary: it is
//! what `eval`'s "Front auto" rows and `[policy] kind = "front-auto"` use unless told
//! otherwise.

use crate::algo::agent::Mode;
use crate::algo::agent::network::Precision;
use crate::algo::rig::Rig;
use crate::app::outputs::{create_parent, write_json};
use crate::sim::world::Split;
use crate::train::env::EnvSettings;
use crate::train::eval::EvalConfig;
use crate::train::tune::{Budget, TuneReport, grid, tune_front};
use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// The shipped thresholds, as built.
const SHIPPED: &str = include_str!("../../models/front-auto.toml");

/// The path the shipped thresholds are read from when the binary is built.
pub const SHIPPED_PATH: &str = "models/front-auto.toml";

/// One mode's tuned threshold and how it was made.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontAutoEntry {
    /// Stop when the mean view confidence of the active-view reaches this, 0..=1 (above
    /// 1: never, so always the most views).
    pub threshold: f64,
    /// The command that produced it.
    pub command: String,
    /// The seed stream tuned on.
    pub split: Split,
    /// Evaluation seeds (0 to seeds - 1).
    pub seeds: u64,
    /// Scenes per kind.
    pub scenes: u32,
    /// Active-sequences per scene and seed.
    pub sequences: u32,
    /// The grid's step.
    pub step: f64,
    /// Most views per active-view.
    pub max_views: usize,
    /// The views budget of the rule.
    pub budget_views: f64,
    /// The policy whose mean views made the budget, if one did.
    pub budget_policy: Option<PathBuf>,
    /// The chosen threshold's mean error on the tuning sequences, mm.
    pub error_mm: f64,
    /// The chosen threshold's mean views on the tuning sequences.
    pub views: f64,
}

/// The thresholds file: one entry per mode.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontAutoFile {
    /// Single-target.
    pub s: FrontAutoEntry,
    /// Multi-target.
    pub m: FrontAutoEntry,
}

impl FrontAutoFile {
    /// The thresholds built into the binary.
    pub fn shipped() -> anyhow::Result<Self> {
        Self::parse(SHIPPED, Path::new(SHIPPED_PATH))
    }

    /// Reads and checks a thresholds file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::parse(&text, path)
    }

    /// `path` names the file in errors.
    fn parse(text: &str, path: &Path) -> anyhow::Result<Self> {
        let f: Self = toml::from_str(text).map_err(|e| {
            anyhow::anyhow!("front-auto thresholds {}: {}", path.display(), e.message())
        })?;
        for (table, e) in [("s", &f.s), ("m", &f.m)] {
            if !(e.threshold.is_finite() && (0.0..=2.0).contains(&e.threshold)) {
                bail!(
                    "front-auto thresholds {}: [{table}] threshold = {}: expected 0..=2",
                    path.display(),
                    e.threshold
                );
            }
            if !(1..=crate::msg::MAX_VIEWS).contains(&e.max_views) {
                bail!(
                    "front-auto thresholds {}: [{table}] max_views = {}: expected 1..=16",
                    path.display(),
                    e.max_views
                );
            }
        }
        Ok(f)
    }

    /// The entry of `mode`.
    pub fn entry(&self, mode: Mode) -> &FrontAutoEntry {
        match mode {
            Mode::Single => &self.s,
            Mode::Multi => &self.m,
        }
    }

    fn entry_mut(&mut self, mode: Mode) -> &mut FrontAutoEntry {
        match mode {
            Mode::Single => &mut self.s,
            Mode::Multi => &mut self.m,
        }
    }

    /// The file's text: a header, then the entries.
    pub fn to_text(&self) -> anyhow::Result<String> {
        Ok(format!(
            "# Stop thresholds of the front baseline's auto variant (`[policy] kind = \"front-auto\"`,\n\
             # the \"Front-S auto\" and \"Front-M auto\" rows of `active-pose eval`): it stops an\n\
             # active-view once the mean detector confidence of its views reaches `threshold`.\n\
             # Tuned on the val split by `active-pose tune front` (each entry's `command`): the\n\
             # threshold with the lowest val error among those whose mean views do not exceed\n\
             # `budget_views`, the Pose-DRL agent's mean views on the same sequences.\n\
             # Deterministic: the sequences are seeds 0..seeds-1 of the split's stream, and every\n\
             # draw (scenes, first views, the baseline's tie-breaks) derives from them.\n\
             # Retune an entry with its `command`; `budget_policy` is the policy whose views\n\
             # are its budget (`tune front` without `--policy` takes the mode's shipped one).\n\n{}",
            toml::to_string(self)?
        ))
    }
}

/// The `tune` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum TuneCommand {
    /// The front baseline's auto variant: its stop threshold on the val split.
    Front(TuneFrontArgs),
}

/// Arguments of `tune front`.
#[derive(Debug, clap::Args)]
pub struct TuneFrontArgs {
    /// Single-target (s) or multi-target (m); both if not given.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// The Pose-DRL policy whose mean views on the tuning sequences is the budget
    /// (default: models/pose-drl-s-candidates.safetensors or -m-, by mode).
    #[arg(long, conflicts_with = "budget")]
    pub policy: Option<PathBuf>,
    /// A views budget instead of a policy's mean views.
    #[arg(long)]
    pub budget: Option<f64>,
    /// Most views per active-view (default: the policy's, or the paper's 8 for S and
    /// 10 for M with `--budget`).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub max_views: Option<u32>,
    /// Seed stream to tune on (never the test split).
    #[arg(long, value_enum, default_value_t = Split::Val)]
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
    /// Step of the threshold grid over 0..=1.
    #[arg(long, default_value_t = 0.025)]
    pub step: f64,
    /// Threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the tuned thresholds into this file (the other mode's entry is kept from
    /// it, or from the shipped file if it does not exist yet), e.g.
    /// models/front-auto.toml.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the reports (every threshold's error and views) as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Runs a `tune` subcommand.
pub fn run(cmd: &TuneCommand) -> anyhow::Result<()> {
    match cmd {
        TuneCommand::Front(args) => run_front(args),
    }
}

fn run_front(args: &TuneFrontArgs) -> anyhow::Result<()> {
    if args.split == Split::Test {
        bail!("--split test: thresholds are tuned on val (or train), never on the test split");
    }
    if !(args.step.is_finite() && args.step >= 0.001 && args.step <= 1.0) {
        bail!("--step {}: expected 0.001..=1", args.step);
    }
    if let Some(b) = args.budget
        && !(b.is_finite() && b >= 1.0)
    {
        bail!("--budget {b}: expected a number of views >= 1");
    }
    let modes: Vec<Mode> = match args.mode {
        Some(m) => vec![m],
        None => vec![Mode::Single, Mode::Multi],
    };
    if args.mode.is_none() && args.policy.is_some() {
        bail!("--policy names one mode's policy: give --mode as well");
    }
    // Read the file to update first, so a broken one stops before the work.
    let mut file = match &args.out {
        Some(p) if p.exists() => FrontAutoFile::load(p)?,
        _ => FrontAutoFile::shipped()?,
    };
    let rig = Rig::panoptic_hd();
    let cfg = EvalConfig {
        split: args.split,
        seeds: args.seeds,
        scenes: args.scenes,
        sequences: args.sequences,
        env: EnvSettings::default(),
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1),
    };
    let thresholds = grid(args.step);
    let command = std::iter::once("active-pose".to_string())
        .chain(std::env::args().skip(1))
        .collect::<Vec<_>>()
        .join(" ");
    let mut reports = Vec::new();
    for mode in modes {
        let policy = args.budget.is_none().then(|| {
            args.policy.clone().unwrap_or_else(|| {
                PathBuf::from(format!(
                    "models/pose-drl-{}-candidates.safetensors",
                    mode.letter().to_ascii_lowercase()
                ))
            })
        });
        let agent = match &policy {
            Some(p) => {
                let mut a = crate::app::policy_file::load_agent(p, &rig, Precision::F32)?;
                crate::app::vehicle_travel::give_travel(
                    &mut a,
                    &crate::app::config::ControllerConfig::default(),
                    &rig,
                )?;
                if a.config().mode != mode {
                    bail!(
                        "{} is a {}-mode policy, --mode asks for {}",
                        p.display(),
                        a.config().mode.letter(),
                        mode.letter()
                    );
                }
                Some(a)
            }
            None => None,
        };
        let paper = crate::algo::agent::AgentConfig::paper(mode).max_views;
        let max_views = args
            .max_views
            .map(|v| v as usize)
            .or(agent.as_ref().map(|a| a.config().max_views))
            .unwrap_or(paper);
        let budget = match &agent {
            Some(a) => Budget::Agent(a),
            None => Budget::Views(args.budget.unwrap_or(max_views as f64)),
        };
        let bar = ProgressBar::new(thresholds.len() as u64 + 1 + u64::from(agent.is_some()));
        bar.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
                .map_or_else(
                    |_| ProgressStyle::default_bar(),
                    |s| s.progress_chars("=> "),
                ),
        );
        bar.set_prefix(format!("tune front-{}", mode.letter().to_ascii_lowercase()));
        let started = std::time::Instant::now();
        let report = tune_front(
            &rig,
            &cfg,
            mode,
            max_views,
            budget,
            &thresholds,
            &mut |what| {
                bar.set_message(what.to_string());
                bar.inc(1);
            },
        );
        bar.finish_and_clear();
        print_report(&report, policy.as_deref(), started.elapsed().as_secs_f64());
        *file.entry_mut(mode) = FrontAutoEntry {
            threshold: report.chosen.threshold,
            command: command.clone(),
            split: args.split,
            seeds: args.seeds,
            scenes: args.scenes,
            sequences: args.sequences,
            step: args.step,
            max_views,
            budget_views: report.budget_views,
            budget_policy: policy,
            error_mm: report.chosen.error_mm,
            views: report.chosen.views,
        };
        reports.push(report);
    }
    if let Some(path) = &args.json {
        write_json(path, &reports)?;
    }
    if let Some(path) = &args.out {
        create_parent(path)?;
        std::fs::write(path, file.to_text()?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!(
            "wrote {} (`eval --front-thresholds {}` reads it now; rebuild to ship it)",
            path.display(),
            path.display()
        );
    }
    Ok(())
}

fn print_report(r: &TuneReport, policy: Option<&Path>, secs: f64) {
    let m = r.mode.letter();
    println!(
        "front-{m} auto on the synthetic {} split: {} seeds x 3 kinds x {} scenes x {} sequences of 10 active-views, at most {} views ({secs:.0} s)",
        format!("{:?}", r.config.split).to_lowercase(),
        r.config.seeds,
        r.config.scenes,
        r.config.sequences,
        r.max_views,
    );
    match (policy, r.agent_error_mm) {
        (Some(p), Some(e)) => println!(
            "budget: {:.2} views, the mean views of {} ({e:.1} mm)",
            r.budget_views,
            p.display()
        ),
        _ => println!("budget: {:.2} views", r.budget_views),
    }
    println!("{:>9} {:>10} {:>6}", "threshold", "error mm", "views");
    for p in &r.points {
        let mark = if p == &r.chosen { "  <- chosen" } else { "" };
        println!(
            "{:>9.3} {:>10.1} {:>6.2}{mark}",
            p.threshold, p.error_mm, p.views
        );
    }
    println!(
        "chosen: threshold {:.3} ({:.1} mm at {:.2} views; the lowest error within {:.2} views)",
        r.chosen.threshold, r.chosen.error_mm, r.chosen.views, r.budget_views
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_thresholds_parse_and_round_trip() {
        let f = FrontAutoFile::shipped().unwrap();
        assert!(f.s.threshold >= 0.0 && f.m.threshold >= 0.0);
        assert_eq!(f.s.split, Split::Val);
        assert_eq!(f.m.split, Split::Val);
        let again = FrontAutoFile::parse(&f.to_text().unwrap(), Path::new("x")).unwrap();
        assert_eq!(again, f);
    }

    #[test]
    fn a_bad_thresholds_file_is_refused_by_name() {
        let f = FrontAutoFile::shipped().unwrap();
        let text = f.to_text().unwrap();
        let bad = text.replacen(
            &format!("threshold = {}", f.s.threshold),
            "threshold = -1.0",
            1,
        );
        let e = FrontAutoFile::parse(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("t.toml") && e.contains("[s] threshold = -1"),
            "{e}"
        );
        let e = FrontAutoFile::parse("[s]\nthreshold = 0.5\n", Path::new("u.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("u.toml"), "{e}");
    }
}
