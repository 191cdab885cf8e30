//! Rewards and returns of one active-view (docs/method.md, "Rewards"), and their
//! normalisation over a training batch.
//!
//! With errors err_1..err_k after each view and the end reward E = 1 - err_k / err_1:
//! - viewpoint: 0 for a new camera, -epsilon for an already visited one, E at the end;
//!   or, with the gain reward, the drop `(err_t - err_{t+1}) / err_1` its view brings
//!   (and the same penalties), its return the later rewards discounted by gamma;
//!   or, with the expected-gain reward, the drop of every candidate the draw could
//!   have chosen ([`expected_gain_weights`]);
//! - continue (paper): `1 - min_{j>t} err_j / err_t - tau` on each non-stop step, E at the
//!   end; (code): a constant `-step_penalty` per non-stop step, E at the end;
//! - flight: with a `travel_penalty`, both actions of a non-stop step also lose
//!   `travel_penalty` times the seconds the vehicle flies to the next view.
//!
//! Returns are the undiscounted sums of the rewards from a step to the end (the gain
//! reward's viewpoint returns: discounted by `view_discount`).

use super::env::ActiveViewRecord;
use crate::algo::agent::config::{AgentConfig, ReturnNorm, RewardKind, ViewReward};
use crate::algo::agent::pose_drl::CandidateDraw;

/// The returns of one decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecisionReturn {
    /// Return of the viewpoint action (None when the decision was to stop).
    pub view: Option<f64>,
    /// Return of the continue action.
    pub stop: f64,
    /// Step index within the active-view (0 = decided at the first view).
    pub step: usize,
}

/// The returns of every decision the policy made in `r` (a forced stop at the most
/// views is no decision).
pub fn returns(r: &ActiveViewRecord, cfg: &AgentConfig) -> Vec<DecisionReturn> {
    let e = &r.reward_errors;
    let k = e.len();
    if k == 0 {
        return Vec::new();
    }
    let end = 1.0 - e[k - 1] / e[0].max(1e-6);
    let flight = |t: usize| cfg.travel_penalty * r.moves_s.get(t).copied().unwrap_or(0.0);
    // Rewards of the k - 1 "take another view" steps.
    let view_reward: Vec<f64> = (0..k - 1)
        .map(|t| {
            let revisit = if r.revisits.get(t).copied().unwrap_or(false) {
                -cfg.revisit_penalty
            } else {
                0.0
            };
            let gain = match cfg.view_reward {
                ViewReward::End => 0.0,
                ViewReward::Gain | ViewReward::Expected => (e[t] - e[t + 1]) / e[0].max(1e-6),
            };
            gain + revisit - flight(t)
        })
        .collect();
    let view_return = |t: usize| match cfg.view_reward {
        ViewReward::End => view_reward[t..].iter().sum::<f64>() + end,
        ViewReward::Expected => view_reward[t],
        ViewReward::Gain => view_reward[t..]
            .iter()
            .rev()
            .fold(0.0, |later, r| r + cfg.view_discount * later),
    };
    let stop_reward: Vec<f64> = (0..k - 1)
        .map(|t| {
            let step = match cfg.reward {
                RewardKind::Paper => {
                    let best_later = e[t + 1..].iter().copied().fold(f64::INFINITY, f64::min);
                    1.0 - best_later / e[t].max(1e-6) - cfg.tau
                }
                RewardKind::Code => -cfg.step_penalty,
            };
            step - flight(t)
        })
        .collect();
    let decisions = k - usize::from(r.forced_stop);
    (0..decisions)
        .map(|t| {
            let later = t.min(k - 1);
            DecisionReturn {
                view: (t < k - 1).then(|| view_return(t)),
                stop: stop_reward[later..].iter().sum::<f64>() + end,
                step: t,
            }
        })
        .collect()
}

/// The expected-gain reward's weights: per decision (its draws, one per rig camera; a
/// decision without draws gets none) and its flight cost in mm of fused error per
/// second of travel, per camera `p_c (u_c - u) / scale`, where `u_c` is what adding
/// camera c is worth, the drop of the fused error it would bring less its flight cost
/// (`rate * travel_c`), `u` its mean under the draw and `scale` the batch's standard
/// deviation of the drawn worth about that mean. Their sum with the log-probabilities
/// is the gradient of the expected worth, scaled as a normalised return.
pub fn expected_gain_weights(decisions: &[(&[CandidateDraw], f64)]) -> Vec<Vec<f32>> {
    // u_c - u = mean cost - cost of c, a camera's cost being the error with it plus its
    // flight's.
    let advantages: Vec<Vec<f64>> = decisions
        .iter()
        .map(|&(draws, rate)| {
            let cost = |d: &CandidateDraw| f64::from(d.error_with) + rate * f64::from(d.travel_s);
            let mean: f64 = draws
                .iter()
                .map(|d| f64::from(d.probability) * cost(d))
                .sum();
            draws.iter().map(|d| mean - cost(d)).collect()
        })
        .collect();
    let (mut var, mut n) = (0.0, 0.0);
    for ((draws, _), adv) in decisions.iter().zip(&advantages) {
        if !draws.is_empty() {
            var += draws
                .iter()
                .zip(adv)
                .map(|(d, a)| f64::from(d.probability) * a * a)
                .sum::<f64>();
            n += 1.0;
        }
    }
    let scale = (var / f64::max(n, 1.0)).sqrt().max(1e-8);
    decisions
        .iter()
        .zip(&advantages)
        .map(|((draws, _), adv)| {
            draws
                .iter()
                .zip(adv)
                .map(|(d, a)| (f64::from(d.probability) * a / scale) as f32)
                .collect()
        })
        .collect()
}

/// Normalises returns in place to zero mean and unit variance: over everything
/// (`Batch`) or per step index (`PerStep`). Groups of one value become 0.
pub fn normalise(values: &mut [(usize, f64)], how: ReturnNorm) {
    let groups: Vec<usize> = match how {
        ReturnNorm::Batch => vec![usize::MAX],
        ReturnNorm::PerStep => {
            let mut s: Vec<usize> = values.iter().map(|v| v.0).collect();
            s.sort_unstable();
            s.dedup();
            s
        }
    };
    for g in groups {
        let member = |step: usize| g == usize::MAX || step == g;
        let (mut n, mut sum) = (0.0, 0.0);
        for v in values.iter().filter(|v| member(v.0)) {
            n += 1.0;
            sum += v.1;
        }
        if n == 0.0 {
            continue;
        }
        let mean = sum / n;
        let var = values
            .iter()
            .filter(|v| member(v.0))
            .map(|v| (v.1 - mean).powi(2))
            .sum::<f64>()
            / n;
        let sd = var.sqrt().max(1e-8);
        for v in values.iter_mut().filter(|v| member(v.0)) {
            v.1 = if n > 1.0 { (v.1 - mean) / sd } else { 0.0 };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::config::Mode;

    fn record(errors: &[f64], revisits: &[bool], forced: bool) -> ActiveViewRecord {
        ActiveViewRecord {
            cameras: (0..errors.len()).collect(),
            revisits: revisits.to_vec(),
            reward_errors: errors.to_vec(),
            error_mm: *errors.last().unwrap(),
            forced_stop: forced,
            views_fused: errors.len() as f64,
            travel_s: 0.0,
            moves_s: Vec::new(),
        }
    }

    #[test]
    fn paper_returns_of_a_three_view_active_view() {
        let cfg = AgentConfig::paper(Mode::Single);
        let r = returns(&record(&[100.0, 80.0, 90.0], &[false, true], false), &cfg);
        assert_eq!(r.len(), 3);
        let end = 1.0 - 90.0 / 100.0;
        // Step 0: later best 80 -> 1 - 0.8 - tau; step 1: later best 90 -> 1 - 90/80 - tau.
        let c0 = 1.0 - 0.8 - 0.07;
        let c1 = 1.0 - 90.0 / 80.0 - 0.07;
        assert!((r[0].stop - (c0 + c1 + end)).abs() < 1e-12);
        assert!((r[1].stop - (c1 + end)).abs() < 1e-12);
        assert!((r[2].stop - end).abs() < 1e-12);
        assert!((r[0].view.unwrap() - (-2.5 + end)).abs() < 1e-12);
        assert!((r[1].view.unwrap() - (-2.5 + end)).abs() < 1e-12);
        assert_eq!(r[2].view, None);
    }

    #[test]
    fn a_forced_stop_is_no_decision_and_code_rewards_are_step_penalties() {
        let mut cfg = AgentConfig::paper(Mode::Multi);
        cfg.reward = RewardKind::Code;
        let r = returns(&record(&[100.0, 50.0], &[false], true), &cfg);
        assert_eq!(r.len(), 1);
        assert!((r[0].stop - (-0.0625 + 0.5)).abs() < 1e-12);
        assert_eq!(r[0].view, Some(0.5));
        // A single view that stopped at once: E = 0.
        let r = returns(&record(&[100.0], &[], false), &cfg);
        assert_eq!((r.len(), r[0].stop, r[0].view), (1, 0.0, None));
    }

    #[test]
    fn each_move_costs_its_flight_time_in_both_actions() {
        let mut cfg = AgentConfig::paper(Mode::Multi);
        cfg.reward = RewardKind::Code;
        cfg.travel_penalty = 0.1;
        let mut rec = record(&[100.0, 80.0, 60.0], &[false, false], false);
        rec.moves_s = vec![2.0, 0.5];
        rec.travel_s = 2.5;
        let r = returns(&rec, &cfg);
        let end = 0.4;
        assert!((r[0].view.unwrap() - (end - 0.25)).abs() < 1e-12, "{r:?}");
        assert!((r[1].view.unwrap() - (end - 0.05)).abs() < 1e-12);
        let step = 0.0625;
        assert!((r[0].stop - (end - 2.0 * step - 0.25)).abs() < 1e-12);
        assert!((r[2].stop - end).abs() < 1e-12);
    }

    #[test]
    fn the_gain_reward_credits_each_view_with_its_own_drop() {
        let mut cfg = AgentConfig::paper(Mode::Multi);
        cfg.reward = RewardKind::Code;
        cfg.view_reward = ViewReward::Gain;
        let rec = record(&[100.0, 70.0, 60.0, 65.0], &[false, false, false], false);
        // Undiscounted: the drops from a step on, whose first sums to the end reward.
        let r = returns(&rec, &cfg);
        assert!((r[0].view.unwrap() - 0.35).abs() < 1e-12, "{r:?}");
        assert!((r[1].view.unwrap() - 0.05).abs() < 1e-12);
        assert!((r[2].view.unwrap() - (-0.05)).abs() < 1e-12);
        assert!((r[0].stop - (0.35 - 3.0 * 0.0625)).abs() < 1e-12);
        // Discount 0: each view its own drop only.
        cfg.view_discount = 0.0;
        let r = returns(&rec, &cfg);
        assert!((r[0].view.unwrap() - 0.3).abs() < 1e-12);
        assert!((r[1].view.unwrap() - 0.1).abs() < 1e-12);
        // Discount 0.5: 0.3 + 0.5 * (0.1 + 0.5 * -0.05).
        cfg.view_discount = 0.5;
        let r = returns(&rec, &cfg);
        assert!((r[0].view.unwrap() - 0.3375).abs() < 1e-12);
    }

    #[test]
    fn expected_gain_weights_favour_the_better_cameras_and_sum_to_zero() {
        let draw = |probability, error_with| CandidateDraw {
            probability,
            error_with,
            travel_s: 0.0,
        };
        // Camera 1 is visited (probability 0); camera 2 would help most.
        let a = [
            draw(0.5, 80.0),
            draw(0.0, 0.0),
            draw(0.25, 60.0),
            draw(0.25, 100.0),
        ];
        let b = [draw(1.0, 70.0)];
        let w = expected_gain_weights(&[(&a, 0.0), (&[], 0.0), (&b, 0.0)]);
        assert_eq!((w[0].len(), w[1].len(), w[2].len()), (4, 0, 1));
        assert!(w[0][2] > 0.0 && w[0][3] < 0.0 && w[0][1] == 0.0, "{w:?}");
        assert!(w[0].iter().sum::<f32>().abs() < 1e-6);
        // A sure draw has nothing to learn.
        assert_eq!(w[2][0], 0.0);
        // Scale: mean over the decisions with draws of sum p a^2, a = 80 - error.
        let var = (0.5 * 0.0 + 0.25 * 400.0 + 0.25 * 400.0) / 2.0;
        assert!((w[0][2] - 0.25 * 20.0 / f32::sqrt(var)).abs() < 1e-6);
    }

    #[test]
    fn a_flight_cost_turns_the_weights_towards_the_near_camera() {
        let draw = |error_with, travel_s| CandidateDraw {
            probability: 0.5,
            error_with,
            travel_s,
        };
        // Camera 0 errs 2 mm less but flies 3 s longer.
        let a = [draw(70.0, 4.0), draw(72.0, 1.0)];
        let free = expected_gain_weights(&[(&a, 0.0)]);
        assert!(free[0][0] > 0.0 && free[0][1] < 0.0, "{free:?}");
        // At 1 mm per second the near camera is worth more (72 + 1 < 70 + 4).
        let costly = expected_gain_weights(&[(&a, 1.0)]);
        assert!(costly[0][0] < 0.0 && costly[0][1] > 0.0, "{costly:?}");
    }

    #[test]
    fn normalisation_gives_zero_mean_unit_variance() {
        let mut v = vec![(0, 1.0), (1, 2.0), (0, 3.0), (1, 6.0)];
        normalise(&mut v, ReturnNorm::Batch);
        let mean: f64 = v.iter().map(|x| x.1).sum::<f64>() / 4.0;
        let var: f64 = v.iter().map(|x| (x.1 - mean).powi(2)).sum::<f64>() / 4.0;
        assert!(mean.abs() < 1e-12 && (var - 1.0).abs() < 1e-12);
        let mut v = vec![(0, 1.0), (1, 2.0), (0, 3.0), (1, 6.0), (2, 9.0)];
        normalise(&mut v, ReturnNorm::PerStep);
        assert_eq!(v[0].1, -1.0);
        assert_eq!(v[2].1, 1.0);
        assert_eq!(v[4].1, 0.0);
    }
}
