//! What the probe reports: the data sets' sizes, the R^2 of the predicted gain (overall,
//! within a step, per scene kind and per visited count), how well it picks each step's
//! best camera, and the four selectors' errors per k; with the table the command prints.

use super::ProbeConfig;
use super::data::Dataset;
use super::model::{FitLog, r_squared};
use crate::algo::agent::config::Mode;
use crate::sim::world::SceneKind;
use crate::train::eval::{COLUMNS, Row};

/// A data set's size and gains.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DataSummary {
    /// Active-sequences played.
    pub sequences: usize,
    /// Steps (decisions).
    pub steps: usize,
    /// Candidates (inputs).
    pub candidates: usize,
    /// Mean true gain, mm/joint.
    pub gain_mean_mm: f64,
    /// Standard deviation of the true gain, mm/joint.
    pub gain_sd_mm: f64,
}

impl DataSummary {
    /// The summary of `d`, made from `sequences` active-sequences.
    pub(super) fn of(sequences: usize, d: &Dataset) -> Self {
        let g = d.gains();
        let n = g.len().max(1) as f64;
        let mean = g.iter().sum::<f64>() / n;
        let var = g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Self {
            sequences,
            steps: d.steps.len(),
            candidates: d.len(),
            gain_mean_mm: mean,
            gain_sd_mm: var.sqrt(),
        }
    }
}

/// The R^2 of a subset of the test candidates.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GroupR2 {
    /// What the subset is ("mafia", "visited 3", ...).
    pub group: String,
    /// Candidates in it.
    pub candidates: usize,
    /// R^2 of the predicted gain within it.
    pub r2: f64,
}

/// The four selectors at one k; each row's cells are in [`COLUMNS`] order.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SelectorPoint {
    /// Views per active-view.
    pub k: usize,
    /// Greedy on the predicted gain.
    pub probe: Row,
    /// Random.
    pub random: Row,
    /// Max-Azim.
    pub max_azim: Row,
    /// Greedy on the true gain.
    pub oracle: Row,
}

/// The probe's result.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ProbeReport {
    /// Single- or multi-target.
    pub mode: Mode,
    /// Length of one input: state vector + pooled map + candidate.
    pub input_len: usize,
    /// Of which the state vector.
    pub vector_len: usize,
    /// Whether the candidates carried their geometry.
    pub geometry: bool,
    /// Whether the state had the view canvases.
    pub view_canvases: bool,
    /// The training set (train split, without the validation sequences).
    pub train: DataSummary,
    /// The validation set (held-out train-split sequences).
    pub validation: DataSummary,
    /// The reporting set (test split).
    pub test: DataSummary,
    /// The fit: losses per epoch, the epoch kept.
    pub fit: FitLog,
    /// R^2 of the predicted gain on the training set.
    pub train_r2: f64,
    /// R^2 of the predicted gain on the test set.
    pub test_r2: f64,
    /// Test R^2 of the gains relative to their step's mean (predicted and true each
    /// centred per step): how well it tells a step's cameras apart.
    pub test_r2_within_step: f64,
    /// Test steps whose predicted best camera is the truly best one, fraction.
    pub test_top1: f64,
    /// Mean over test steps of the best true gain minus the true gain of the predicted
    /// best camera, mm/joint.
    pub test_regret_mm: f64,
    /// Test R^2 per scene kind, then per visited count.
    pub test_r2_groups: Vec<GroupR2>,
    /// The selectors at k = 2..max_k on the test sequences.
    pub selectors: Vec<SelectorPoint>,
    /// What was run.
    pub config: ProbeConfig,
}

impl ProbeReport {
    /// The table as text: R^2, then error per k and selector (mafia, ultimatum, pose,
    /// all), with the probe over Random and over Max-Azim.
    pub fn table(&self) -> String {
        let mut s = format!(
            "R^2 of the predicted gain: test {:.3} ({} candidates), train {:.3} ({}); epoch {} of {} kept\n",
            self.test_r2,
            self.test.candidates,
            self.train_r2,
            self.train.candidates,
            self.fit.kept_epoch,
            self.fit.train_loss.len()
        );
        s += &format!(
            "  within a step {:.3}; predicted best camera is the best {:.1}% of steps, regret {:.1} mm\n",
            self.test_r2_within_step,
            100.0 * self.test_top1,
            self.test_regret_mm
        );
        for g in &self.test_r2_groups {
            s += &format!("  {:<10} {:>7.3}  (n = {})\n", g.group, g.r2, g.candidates);
        }
        s += &format!(
            "\nmean fused error (mm/joint), test split, {} sequences of {} active-views\n",
            self.test.sequences, self.config.env.active_views
        );
        s += &format!(
            "{:>2}  {:<9} {:>8} {:>10} {:>8} {:>8}\n",
            "k", "selector", COLUMNS[0], COLUMNS[1], COLUMNS[2], COLUMNS[4]
        );
        for p in &self.selectors {
            for (name, r) in [
                ("Probe", &p.probe),
                ("Random", &p.random),
                ("Max-Azim", &p.max_azim),
                ("Oracle", &p.oracle),
            ] {
                let c = |i: usize| r.cells[i].error_mm;
                s += &format!(
                    "{:>2}  {:<9} {:>8.1} {:>10.1} {:>8.1} {:>8.1}\n",
                    p.k,
                    name,
                    c(0),
                    c(1),
                    c(2),
                    c(4)
                );
            }
            let all = |r: &Row| r.all().error_mm;
            s += &format!(
                "    probe/random {:.3}  probe/max-azim {:.3}\n",
                all(&p.probe) / all(&p.random),
                all(&p.probe) / all(&p.max_azim)
            );
        }
        s
    }
}

/// How well `predicted` ranks each step's candidates of `d`: the R^2 of the gains
/// centred per step, the fraction of steps whose predicted best is the best, and the
/// mean regret (best true gain minus the true gain of the predicted best), mm.
pub(super) fn ranking(d: &Dataset, predicted: &[f64]) -> (f64, f64, f64) {
    let truth = d.gains();
    let (mut t, mut p) = (Vec::with_capacity(d.len()), Vec::with_capacity(d.len()));
    let (mut hits, mut regret, mut steps) = (0usize, 0.0, 0usize);
    let mut start = 0;
    while start < d.len() {
        let step = d.candidates[start].step;
        let end = start
            + d.candidates[start..]
                .iter()
                .take_while(|c| c.step == step)
                .count();
        let n = (end - start) as f64;
        let mt = truth[start..end].iter().sum::<f64>() / n;
        let mp = predicted[start..end].iter().sum::<f64>() / n;
        t.extend(truth[start..end].iter().map(|v| v - mt));
        p.extend(predicted[start..end].iter().map(|v| v - mp));
        let argmax = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] > v[b] { i } else { b });
        let best = argmax(&truth[start..end]);
        let chosen = argmax(&predicted[start..end]);
        hits += usize::from(best == chosen);
        regret += truth[start + best] - truth[start + chosen];
        steps += 1;
        start = end;
    }
    let steps_f = steps.max(1) as f64;
    (r_squared(&t, &p), hits as f64 / steps_f, regret / steps_f)
}

/// Test R^2 per scene kind and per visited count.
pub(super) fn groups(d: &Dataset, predicted: &[f64], max_visited: usize) -> Vec<GroupR2> {
    let truth = d.gains();
    let of = |group: String, keep: &dyn Fn(usize) -> bool| {
        let (t, p): (Vec<f64>, Vec<f64>) = (0..d.len())
            .filter(|&i| keep(i))
            .map(|i| (truth[i], predicted[i]))
            .unzip();
        GroupR2 {
            group,
            candidates: t.len(),
            r2: r_squared(&t, &p),
        }
    };
    let step = |i: usize| &d.steps[d.candidates[i].step];
    let mut out: Vec<GroupR2> = SceneKind::ALL
        .iter()
        .map(|&k| of(k.name().to_string(), &|i| step(i).kind == k))
        .collect();
    for v in 1..=max_visited {
        out.push(of(format!("visited {v}"), &|i| step(i).visited == v));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::probe::data::{Candidate, Step};
    use crate::train::probe::inputs::CANDIDATE_LEN;

    #[test]
    fn ranking_scores_each_step_apart() {
        let step = Step {
            kind: SceneKind::Pose,
            visited: 1,
            error_mm: 100.0,
        };
        let cand = |step, camera, gain_mm| Candidate {
            step,
            camera,
            encoding: [0.0; CANDIDATE_LEN],
            gain_mm,
        };
        let d = Dataset {
            step_len: 0,
            step_inputs: Vec::new(),
            steps: vec![step; 2],
            candidates: vec![
                cand(0, 0, 1.0),
                cand(0, 1, 3.0),
                cand(1, 0, 10.0),
                cand(1, 1, 20.0),
            ],
        };
        // Right order in each step, offsets per step ignored: within-step R^2 is 1 for
        // a prediction that only shifts each step.
        let (r2, top1, regret) = ranking(&d, &[-5.0, -3.0, 0.0, 10.0]);
        assert!((r2 - 1.0).abs() < 1e-12 && top1 == 1.0 && regret == 0.0);
        // The second step picked wrongly: half the steps, 10 mm of regret over 2 steps.
        let (_, top1, regret) = ranking(&d, &[1.0, 3.0, 20.0, 10.0]);
        assert_eq!((top1, regret), (0.5, 5.0));
    }
}
