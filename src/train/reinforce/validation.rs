//! Validation of the greedy agent on the fixed val sequences, its score against the
//! baselines, and keeping the best weights.

use super::{Trainer, play_all};
use crate::algo::agent::pose_drl::Acting;
use crate::train::env::{ActiveSequence, ActiveViewRecord, Player, play};
use anyhow::Result;
use std::collections::HashMap;
use std::path::Path;

/// One validation of the greedy agent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Validation {
    /// Mean error per active-view, mm.
    pub error_mm: f64,
    /// Mean views per active-view.
    pub views: f64,
    /// Mean travel per active-view, s (0 without a flight).
    pub travel_s: f64,
    /// The best baseline's travel at the agent's views rounded up, s.
    pub baseline_travel_s: f64,
    /// The error over the best baseline's at those views.
    pub score: f64,
    /// Whether these weights were written as the best so far.
    pub kept: bool,
}

/// Sums of error (mm), views and travel (s) over `records`, and their count.
fn mean_cell(records: &[ActiveViewRecord]) -> [f64; 4] {
    records.iter().fold([0.0; 4], |[e, v, t, n], r| {
        [
            e + r.error_mm,
            v + r.views() as f64,
            t + r.travel_s,
            n + 1.0,
        ]
    })
}

/// Means per active-view of summed cells.
fn mean_of(cells: &[[f64; 4]]) -> [f64; 3] {
    let total = cells
        .iter()
        .fold([0.0; 4], |a, c| std::array::from_fn(|i| a[i] + c[i]));
    let n = total[3].max(1.0);
    [total[0] / n, total[1] / n, total[2] / n]
}

impl Trainer {
    /// Scores the greedy agent on the fixed val sequences: mean error (mm), views and
    /// travel (s) per active-view.
    pub fn validate(&self) -> Result<[f64; 3]> {
        self.pool.install(|| self.validate_in_pool())
    }

    fn validate_in_pool(&self) -> Result<[f64; 3]> {
        let agent = self.agent(Acting::Greedy)?;
        let ps = self.play_settings();
        let per_seq = play_all(
            &self.val_specs,
            &agent,
            &self.rig,
            &self.cfg.env,
            |a, seq, player, _| mean_cell(&play(seq, &self.rig, a, &ps, player)),
        );
        Ok(mean_of(&per_seq))
    }

    /// The best baseline (by error, of Random, Max-Azim and Front) for k = 1..=max views,
    /// on the same val sequences and first views: its (error mm, travel s).
    fn baseline_errors(&self) -> Vec<(f64, f64)> {
        let ps = self.play_settings();
        let seqs: Vec<ActiveSequence> = self
            .val_specs
            .iter()
            .map(|s| ActiveSequence::new(*s, &self.rig, &self.cfg.env))
            .collect();
        let mut player = Player::new(&self.cfg.env);
        (1..=self.cfg.agent.max_views)
            .map(|k| {
                let mut mean = |make: &dyn Fn(u64) -> Box<dyn crate::algo::policy::Policy>| {
                    let cells: Vec<_> = seqs
                        .iter()
                        .map(|seq| {
                            let mut p = make(seq.spec().seed);
                            mean_cell(&play(seq, &self.rig, p.as_mut(), &ps, &mut player))
                        })
                        .collect();
                    let [e, _, t] = mean_of(&cells);
                    (e, t)
                };
                let random = mean(&|s| Box::new(crate::algo::policy::RandomPolicy::new(k, s)));
                let max_azim = mean(&|s| Box::new(crate::algo::policy::MaxAzimPolicy::new(k, s)));
                let front = mean(&|s| {
                    Box::new(crate::algo::front::FrontPolicy::new(
                        k,
                        crate::train::eval::front_seed(s),
                    ))
                });
                [random, max_azim, front]
                    .into_iter()
                    .fold(
                        (f64::INFINITY, 0.0),
                        |best, b| if b.0 < best.0 { b } else { best },
                    )
            })
            .collect()
    }

    /// Validates; writes `out` when the val score is the best so far among the
    /// validations within the budgets (`keep_views_at_most`, and with
    /// `keep_travel_within_baseline` the baseline's travel). The score is the greedy
    /// agent's val error over the best baseline's (Random, Max-Azim or Front) at k = its
    /// average views rounded up: the done-when criterion of the method, measured on
    /// val.
    pub fn validate_and_keep(
        &mut self,
        out: &Path,
        meta: &HashMap<String, String>,
    ) -> Result<Validation> {
        if self.val_baseline.is_empty() {
            self.val_baseline = self.baseline_errors();
        }
        let [e, v, travel_s] = self.validate()?;
        let k = ((v - 1e-9).ceil().max(1.0) as usize).min(self.val_baseline.len());
        let (base_e, base_travel_s) = self.val_baseline[k - 1];
        let score = e / base_e.max(1e-9);
        let within = self.cfg.keep_views_at_most.is_none_or(|most| v <= most)
            && (!self.cfg.keep_travel_within_baseline || travel_s <= base_travel_s + 1e-9);
        let kept = within && score < self.best_val;
        if kept {
            self.best_val = score;
            let mut m = meta.clone();
            m.insert("val_error_mm".into(), format!("{e:.2}"));
            m.insert("val_views".into(), format!("{v:.3}"));
            m.insert("val_travel_s".into(), format!("{travel_s:.3}"));
            m.insert("val_score".into(), format!("{score:.4}"));
            m.insert("update".into(), self.update.to_string());
            self.save_weights(out, &m)?;
        }
        Ok(Validation {
            error_mm: e,
            views: v,
            travel_s,
            baseline_travel_s: base_travel_s,
            score,
            kept,
        })
    }

    /// The best validation score so far (error over the best baseline's).
    pub fn best_val(&self) -> f64 {
        self.best_val
    }
}
