//! `active-pose train-curves`: the learning curves of `train --json` runs, the val error
//! and the val views against the episodes trained, one line per run, as SVG charts.

use crate::algo::agent::config::Mode;
use crate::io::plot::{LineChart, Series};
use crate::train::reinforce::TrainConfig;
use anyhow::{Context, bail};
use std::path::{Path, PathBuf};

/// Arguments of `train-curves`.
#[derive(Debug, clap::Args)]
pub struct TrainCurvesArgs {
    /// What `train --json` printed (one JSON object per validation; other lines are
    /// skipped), one file per run; each run is a line named after its file.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Where the chart of the val error goes (SVG).
    #[arg(long)]
    pub error: PathBuf,
    /// Where the chart of the val views goes (SVG).
    #[arg(long)]
    pub views: PathBuf,
}

/// One validation of a run: (episodes trained, val error mm, val views).
type Validation = (f64, f64, f64);

/// Reads the validations of the `train --json` log at `path`.
fn validations(path: &Path) -> anyhow::Result<Vec<Validation>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    // `train` plays this many active-sequences per update (not a flag).
    let per_update = TrainConfig::new(Mode::Single).batch_sequences as f64;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if !line.starts_with('{') {
            continue;
        }
        let at = || format!("{}:{}", path.display(), i + 1);
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("{}: not JSON", at()))?;
        let field = |name: &str| {
            v[name]
                .as_f64()
                .ok_or_else(|| anyhow::anyhow!("{}: no number `{name}`", at()))
        };
        out.push((
            field("update")? * per_update,
            field("val_error_mm")?,
            field("val_views")?,
        ));
    }
    if out.is_empty() {
        bail!(
            "{}: no validation line (what `train --json` prints)",
            path.display()
        );
    }
    Ok(out)
}

/// Runs `train-curves`.
pub fn run(args: &TrainCurvesArgs) -> anyhow::Result<()> {
    let mut error = Vec::with_capacity(args.logs.len());
    let mut views = Vec::with_capacity(args.logs.len());
    for path in &args.logs {
        let name = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into(),
        );
        let runs = validations(path)?;
        error.push(Series::line(
            name.clone(),
            runs.iter().map(|r| (r.0, r.1)).collect(),
        ));
        views.push(Series::line(
            name,
            runs.iter().map(|r| (r.0, r.2)).collect(),
        ));
    }
    let chart = |title: &str, y_label: &str, series| LineChart {
        title: title.into(),
        x_label: "episodes trained".into(),
        y_label: y_label.into(),
        series,
    };
    chart(
        "Val error of the greedy agent",
        "mean error (mm/joint)",
        error,
    )
    .write_svg(&args.error)?;
    chart(
        "Val views of the greedy agent",
        "views per active-view",
        views,
    )
    .write_svg(&args.views)?;
    println!(
        "wrote {} and {}",
        args.error.display(),
        args.views.display()
    );
    Ok(())
}
