//! Tuning the front baseline's auto variant ([`FrontPolicy::auto`]) on the val split.
//!
//! The auto variant stops an active-view once the mean detector confidence of its views
//! reaches a threshold. The tuning plays the same active-sequences as the Table-1
//! evaluation (on the split of its [`EvalConfig`], val for the shipped thresholds) once
//! per threshold of a grid, and keeps the one [`pick`] chooses:
//!
//! **the threshold with the lowest mean error among those whose mean views per
//! active-view do not exceed the budget**; ties go to fewer views, then to the lower
//! threshold; if no threshold is within the budget, the one with the fewest views. The
//! budget is the Pose-DRL agent's mean views on the same sequences ([`Budget::Agent`]),
//! so the front auto row spends no more views than the agent it is compared with, or a
//! number given by hand ([`Budget::Views`]).
//!
//! Everything is seeded by the sequences: the same configuration gives the same report.

use super::env::PlaySettings;
use super::eval::{EvalConfig, front_seed, play_every, row, sequences};
use crate::algo::agent::config::{Mode, MultiReward};
use crate::algo::agent::pose_drl::{Acting, PoseDrlAgent};
use crate::algo::front::FrontPolicy;
use crate::algo::policy::Policy;
use crate::algo::rig::Rig;

/// One threshold's result on the tuning sequences.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TunePoint {
    /// The stop threshold on the mean view confidence, 0..1.
    pub threshold: f64,
    /// Mean error over the active-views, mm/joint (all scene kinds).
    pub error_mm: f64,
    /// Mean views taken per active-view.
    pub views: f64,
}

/// The most views a tuned threshold may spend on average.
#[derive(Clone, Copy, Debug)]
pub enum Budget<'a> {
    /// This many views per active-view.
    Views(f64),
    /// The mean views of this agent (greedy) on the same sequences.
    Agent(&'a PoseDrlAgent),
}

/// The tuning's result.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TuneReport {
    /// Single- or multi-target.
    pub mode: Mode,
    /// The most views per active-view of the auto variant.
    pub max_views: usize,
    /// The views budget of the rule.
    pub budget_views: f64,
    /// The agent's mean error on the same sequences (with [`Budget::Agent`]), mm.
    pub agent_error_mm: Option<f64>,
    /// Every threshold of the grid, in grid order.
    pub points: Vec<TunePoint>,
    /// The chosen one.
    pub chosen: TunePoint,
    /// What was played.
    pub config: EvalConfig,
}

/// Thresholds `0, step, 2 step, ..` up to 1 (both ends included), rounded to 1e-6.
/// `step` is clamped to 0.001..=1.
pub fn grid(step: f64) -> Vec<f64> {
    let step = if step.is_finite() {
        step.clamp(1e-3, 1.0)
    } else {
        1.0
    };
    let n = (1.0 / step + 1e-9).floor() as usize;
    let mut g: Vec<f64> = (0..=n)
        .map(|i| (i as f64 * step * 1e6).round() / 1e6)
        .collect();
    if g.last().is_some_and(|&t| t < 1.0 - 1e-9) {
        g.push(1.0);
    }
    g
}

/// The rule (see the module docs): the index of the lowest error within `budget_views`,
/// ties to fewer views then the lower threshold; the fewest views if none is within
/// the budget. None for an empty grid.
pub fn pick(points: &[TunePoint], budget_views: f64) -> Option<usize> {
    let by_views = |a: &TunePoint, b: &TunePoint| {
        a.views
            .total_cmp(&b.views)
            .then(a.threshold.total_cmp(&b.threshold))
    };
    let within = points
        .iter()
        .enumerate()
        .filter(|(_, p)| p.views <= budget_views + 1e-9)
        .min_by(|(_, a), (_, b)| a.error_mm.total_cmp(&b.error_mm).then(by_views(a, b)));
    within
        .or_else(|| {
            points
                .iter()
                .enumerate()
                .min_by(|(_, a), (_, b)| by_views(a, b))
        })
        .map(|(i, _)| i)
}

/// Tunes the front auto variant's threshold over `thresholds` for `mode`, at most
/// `max_views` views per active-view, on `cfg`'s sequences. `progress` is told what
/// starts (the sequences, the agent, each threshold).
pub fn tune_front(
    rig: &Rig,
    cfg: &EvalConfig,
    mode: Mode,
    max_views: usize,
    budget: Budget,
    thresholds: &[f64],
    progress: &mut dyn FnMut(&str),
) -> TuneReport {
    let ps = PlaySettings {
        mode,
        max_views,
        multi_reward: MultiReward::Mean,
    };
    progress("sequences");
    let seqs = sequences(cfg, rig);
    let seed_of = |i: usize| seqs[i].1.spec().seed;
    let (budget_views, agent_error_mm) = match budget {
        Budget::Views(v) => (v, None),
        Budget::Agent(agent) => {
            progress("agent");
            let make = |i: usize| -> Box<dyn Policy> {
                let mut a = agent.clone();
                a.set_acting(Acting::Greedy);
                a.reseed(seed_of(i));
                Box::new(a)
            };
            let agent_ps = PlaySettings {
                max_views: agent.config().max_views,
                multi_reward: agent.config().multi_reward,
                ..ps
            };
            let r = row(
                String::new(),
                &seqs,
                &play_every(&seqs, rig, cfg, &agent_ps, &make),
                cfg.seeds,
            )
            .all();
            (r.views, Some(r.error_mm))
        }
    };
    let points: Vec<TunePoint> = thresholds
        .iter()
        .map(|&threshold| {
            progress(&format!("threshold {threshold:.3}"));
            let make = |i: usize| -> Box<dyn Policy> {
                Box::new(FrontPolicy::auto(
                    max_views,
                    threshold as f32,
                    front_seed(seed_of(i)),
                ))
            };
            let r = row(
                String::new(),
                &seqs,
                &play_every(&seqs, rig, cfg, &ps, &make),
                cfg.seeds,
            )
            .all();
            TunePoint {
                threshold,
                error_mm: r.error_mm,
                views: r.views,
            }
        })
        .collect();
    let chosen = pick(&points, budget_views).map_or(
        TunePoint {
            threshold: 1.0,
            error_mm: f64::NAN,
            views: f64::NAN,
        },
        |i| points[i],
    );
    TuneReport {
        mode,
        max_views,
        budget_views,
        agent_error_mm,
        points,
        chosen,
        config: cfg.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::Split;
    use crate::train::env::EnvSettings;

    fn point(threshold: f64, error_mm: f64, views: f64) -> TunePoint {
        TunePoint {
            threshold,
            error_mm,
            views,
        }
    }

    #[test]
    fn the_grid_runs_from_0_to_1() {
        assert_eq!(grid(0.25), vec![0.0, 0.25, 0.5, 0.75, 1.0]);
        assert_eq!(grid(0.3), vec![0.0, 0.3, 0.6, 0.9, 1.0]);
        assert_eq!(grid(0.025).len(), 41);
        assert_eq!(grid(0.025)[3], 0.075);
        assert_eq!(grid(f64::NAN), vec![0.0, 1.0]);
    }

    #[test]
    fn tuning_picks_the_lowest_error_within_the_views_budget() {
        // Error falls with views until 3, then rises ("less is more").
        let points = [
            point(0.0, 150.0, 1.0),
            point(0.2, 140.0, 1.5),
            point(0.4, 132.0, 1.9),
            point(0.6, 131.0, 2.4),
            point(0.8, 128.0, 3.0),
            point(1.0, 135.0, 8.0),
        ];
        assert_eq!(pick(&points, 2.0), Some(2));
        assert_eq!(pick(&points, 2.4), Some(3));
        assert_eq!(pick(&points, 100.0), Some(4));
        // Nothing within budget: the fewest views.
        assert_eq!(pick(&points, 0.5), Some(0));
        assert_eq!(pick(&[], 2.0), None);
        // Ties go to fewer views, then to the lower threshold.
        let tied = [
            point(0.1, 130.0, 2.0),
            point(0.2, 130.0, 1.5),
            point(0.3, 130.0, 1.5),
        ];
        assert_eq!(pick(&tied, 2.0), Some(1));
    }

    #[test]
    fn a_small_tuning_is_deterministic_and_reports_every_threshold() {
        let rig = Rig::panoptic_hd();
        let cfg = EvalConfig {
            split: Split::Val,
            seeds: 1,
            scenes: 1,
            sequences: 1,
            env: EnvSettings {
                active_views: 2,
                ..EnvSettings::default()
            },
            threads: 2,
        };
        let run = || {
            let mut steps = 0;
            let r = tune_front(
                &rig,
                &cfg,
                Mode::Single,
                4,
                Budget::Views(2.0),
                &[0.0, 0.5, 1.01],
                &mut |_| steps += 1,
            );
            (r, steps)
        };
        let (a, steps) = run();
        assert_eq!(steps, 4);
        assert_eq!(a.points.len(), 3);
        // Threshold 0 stops at the first view that detected the target; above 1, never.
        assert!(a.points[0].views < 2.0, "{:?}", a.points);
        assert_eq!(a.points[2].views, 4.0);
        assert!(a.chosen.views <= 2.0);
        assert_eq!(a, run().0);
    }
}
