//! `demo --compare`: the same scene flown by each policy in turn, one demo session
//! each, and the comparison as a table, JSON and a chart of error against flight
//! time.

use super::report::write_outputs;
use super::{DemoArgs, StopAt, fly_session};
use crate::app::config::PolicyKind;
use crate::app::outputs::{write_json, write_plot};
use crate::io::plot::{LineChart, Series};
use anyhow::bail;

/// The policies compared, in the order flown: the agent first (its views set the
/// fixed-k baselines' k), then the baselines.
const ORDER: [PolicyKind; 5] = [
    PolicyKind::PoseDrl,
    PolicyKind::Random,
    PolicyKind::MaxAzim,
    PolicyKind::Front,
    PolicyKind::FrontAuto,
];

/// One policy's demo session, as compared.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CompareRow {
    /// The policy (`--policy`'s spelling).
    pub policy: String,
    /// Views per active-view of a fixed-k policy (none for the agent and front-auto).
    pub k: Option<usize>,
    /// Active-views scored against the truth.
    pub scored: u64,
    /// Mean error of the scored active-views, mm.
    pub error_mm: f64,
    /// Mean views per active-view.
    pub views: f64,
    /// Mean travel per active-view, s.
    pub travel_s: f64,
    /// Missed deadlines of the session's loop.
    pub missed_deadlines: u64,
    /// Wall time of the session, s.
    pub wall_s: f64,
}

/// The whole comparison.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CompareReport {
    /// The k of the fixed-k baselines: the agent's mean views rounded up.
    pub k: usize,
    /// One row per policy, in the order flown.
    pub rows: Vec<CompareRow>,
}

/// The name of a policy as `--policy` spells it.
fn name(kind: PolicyKind) -> &'static str {
    match kind {
        PolicyKind::Random => "random",
        PolicyKind::MaxAzim => "max-azim",
        PolicyKind::Front => "front",
        PolicyKind::FrontAuto => "front-auto",
        PolicyKind::PoseDrl => "pose-drl",
    }
}

/// Runs `demo --compare`: each policy's session writes its outputs to
/// `<out>/<policy>/`; the table is printed, `<out>/compare.json` and
/// `<out>/compare.svg` written.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let rig = args.rig.rig()?;
    let mut rows: Vec<CompareRow> = Vec::new();
    let mut k = args.views as usize;
    for kind in ORDER {
        let fixed = matches!(
            kind,
            PolicyKind::Random | PolicyKind::MaxAzim | PolicyKind::Front
        );
        let mut one = args.clone();
        one.policy = kind;
        one.views = k as u32;
        one.out = args.out.join(name(kind));
        one.compare = false;
        if !args.json {
            println!(
                "flying {}{} ...",
                name(kind),
                if fixed {
                    format!(" at k = {k}")
                } else {
                    String::new()
                }
            );
        }
        let session = fly_session(
            &one,
            StopAt::ActiveViews(u64::from(args.active_views)),
            false,
        )?;
        let report = &session.report;
        write_outputs(report, &rig, &one.out)?;
        if session.interrupted {
            bail!("interrupted while flying {} (cleaned up)", name(kind));
        }
        if kind == PolicyKind::PoseDrl {
            k = ((report.mean_views - 1e-9).ceil().max(1.0) as usize).min(16);
        }
        rows.push(CompareRow {
            policy: name(kind).to_string(),
            k: fixed.then_some(k),
            scored: report.evaluated.scored,
            error_mm: report.mean_error_mm,
            views: report.mean_views,
            travel_s: report.mean_travel_s,
            missed_deadlines: report.counters.missed_deadlines,
            wall_s: session.wall_s,
        });
    }
    let out = CompareReport { k, rows };
    write_json(&args.out.join("compare.json"), &out)?;
    let svg = args.out.join("compare.svg");
    let drawn = write_plot(&chart(&out, args), &svg);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{}", table(&out));
        println!(
            "wrote {}/compare.json{} and each policy's outputs in {}/<policy>/",
            args.out.display(),
            if drawn { ", compare.svg" } else { "" },
            args.out.display()
        );
    }
    Ok(())
}

/// The comparison as text, with each policy's error and travel over the agent's.
pub fn table(r: &CompareReport) -> String {
    let agent = r.rows.first();
    let mut s = format!(
        "{:<12} {:>4} {:>7} {:>9} {:>6} {:>9} {:>9} {:>9}\n",
        "policy", "k", "scored", "error mm", "views", "travel s", "agent/it", "missed"
    );
    for row in &r.rows {
        let ratio = agent.map_or(f64::NAN, |a| a.error_mm / row.error_mm);
        s += &format!(
            "{:<12} {:>4} {:>7} {:>9.1} {:>6.2} {:>9.2} {:>9.3} {:>9}\n",
            row.policy,
            row.k.map_or("-".to_string(), |k| k.to_string()),
            row.scored,
            row.error_mm,
            row.views,
            row.travel_s,
            ratio,
            row.missed_deadlines
        );
    }
    s
}

/// Error against travel per active-view, a point per policy.
fn chart(r: &CompareReport, args: &DemoArgs) -> LineChart {
    LineChart {
        title: format!(
            "demo {} scene {}: error against flight time",
            args.world.scene.name(),
            args.world.seed
        ),
        x_label: "travel per active-view (s)".into(),
        y_label: "mean error (mm/joint)".into(),
        series: r
            .rows
            .iter()
            .filter(|row| row.error_mm.is_finite())
            .map(|row| Series::markers(row.policy.clone(), vec![(row.travel_s, row.error_mm)]))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_gives_the_agents_error_over_each_policys() {
        let row = |policy: &str, k: Option<usize>, error_mm: f64| CompareRow {
            policy: policy.into(),
            k,
            scored: 10,
            error_mm,
            views: 3.0,
            travel_s: 4.0,
            missed_deadlines: 0,
            wall_s: 30.0,
        };
        let r = CompareReport {
            k: 3,
            rows: vec![row("pose-drl", None, 90.0), row("max-azim", Some(3), 100.0)],
        };
        let t = table(&r);
        assert!(t.contains("max-azim") && t.contains("0.900"), "{t}");
        assert!(t.lines().nth(1).unwrap().contains("1.000"), "{t}");
    }
}
