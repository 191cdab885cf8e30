//! Latency figures of the control loop: HdrHistograms of each stage's work and of the
//! whole cycle's, filled from the [`StageTimings`] the loop publishes every cycle, and
//! the budget table (p50 / p90 / p99 / p99.9 / max against the configured budgets).
//!
//! The histograms are sized once (1 ns .. 10 s at 3 significant digits, never resized),
//! so recording a cycle does not allocate.

use crate::control_loop::LoopConfig;
use crate::messages::{STAGE_NAMES, STAGES, StageTimings};
use hdrhistogram::Histogram;

/// Largest value a histogram holds, ns (larger values are clamped to it).
const MAX_NS: u64 = 10_000_000_000;

/// One row of the budget table. Times in microseconds.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BudgetRow {
    /// Stage name (or `cycle` for the whole cycle's work).
    pub stage: String,
    /// The configured budget, us.
    pub budget_us: u32,
    /// Cycles recorded.
    pub count: u64,
    /// Median, us.
    pub p50_us: f64,
    /// 90th percentile, us.
    pub p90_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// 99.9th percentile, us.
    pub p999_us: f64,
    /// Largest, us.
    pub max_us: f64,
    /// Cycles over the budget.
    pub over_budget: u64,
}

/// Per-stage and whole-cycle histograms.
#[derive(Clone, Debug)]
pub struct StageHistograms {
    stages: Vec<Histogram<u64>>,
    cycle: Histogram<u64>,
    wakeup: Histogram<u64>,
    policy: Histogram<u64>,
    decision_wait: Histogram<u64>,
    over: [u64; STAGES + 4],
}

fn histogram() -> Histogram<u64> {
    let mut h = Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid");
    h.auto(false);
    h
}

impl Default for StageHistograms {
    fn default() -> Self {
        Self::new()
    }
}

impl StageHistograms {
    /// Empty histograms.
    pub fn new() -> Self {
        Self {
            stages: (0..STAGES).map(|_| histogram()).collect(),
            cycle: histogram(),
            wakeup: histogram(),
            policy: histogram(),
            decision_wait: histogram(),
            over: [0; STAGES + 4],
        }
    }

    /// Records one cycle's timings against `cfg`'s budgets.
    pub fn record(&mut self, t: &StageTimings, cfg: &LoopConfig) {
        let mut total = 0u64;
        for (s, h) in self.stages.iter_mut().enumerate() {
            let ns = u64::from(t.stage_ns[s]);
            total += ns;
            h.saturating_record(ns.clamp(1, MAX_NS));
            if ns > u64::from(cfg.stage_budget_us[s]) * 1000 {
                self.over[s] += 1;
            }
        }
        self.cycle.saturating_record(total.clamp(1, MAX_NS));
        if total > u64::from(cfg.cycle_budget_us) * 1000 {
            self.over[STAGES] += 1;
        }
        let late = t.start_ns.saturating_sub(t.deadline_ns);
        self.wakeup.saturating_record(late.clamp(1, MAX_NS));
        if late > u64::from(wakeup_budget_us(cfg)) * 1000 {
            self.over[STAGES + 1] += 1;
        }
        let policy_budget_ns = u64::from(cfg.policy_budget_us) * 1000;
        for (k, (h, ns)) in [
            (&mut self.policy, t.decision_compute_ns),
            (&mut self.decision_wait, t.decision_wait_ns),
        ]
        .into_iter()
        .enumerate()
        {
            if ns > 0 {
                h.saturating_record(u64::from(ns));
                if u64::from(ns) > policy_budget_ns {
                    self.over[STAGES + 2 + k] += 1;
                }
            }
        }
    }

    /// Cycles recorded.
    pub fn len(&self) -> u64 {
        self.cycle.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.cycle.is_empty()
    }

    /// The whole cycle's work at quantile `q` (0..=1), us.
    pub fn cycle_quantile_us(&self, q: f64) -> f64 {
        if self.cycle.is_empty() {
            return f64::NAN;
        }
        self.cycle.value_at_quantile(q) as f64 / 1000.0
    }

    /// The budget table: one row per stage, the whole cycle, then `wakeup`: how late
    /// each cycle started after its deadline (its budget is the period's slack beyond
    /// the cycle budget; a later start risks the next deadline), then, one per
    /// decision, `policy compute` (the forward pass, wherever it ran) and `decision
    /// wait` (request handed over to decision taken), both against `policy_budget_us`.
    pub fn table(&self, cfg: &LoopConfig) -> Vec<BudgetRow> {
        let row = |name: &str, h: &Histogram<u64>, budget: u32, over: u64| {
            let q = |x: f64| {
                if h.is_empty() {
                    f64::NAN
                } else {
                    h.value_at_quantile(x) as f64 / 1000.0
                }
            };
            BudgetRow {
                stage: name.to_string(),
                budget_us: budget,
                count: h.len(),
                p50_us: q(0.5),
                p90_us: q(0.9),
                p99_us: q(0.99),
                p999_us: q(0.999),
                max_us: if h.is_empty() {
                    f64::NAN
                } else {
                    h.max() as f64 / 1000.0
                },
                over_budget: over,
            }
        };
        let mut rows: Vec<BudgetRow> = (0..STAGES)
            .map(|s| {
                row(
                    STAGE_NAMES[s],
                    &self.stages[s],
                    cfg.stage_budget_us[s],
                    self.over[s],
                )
            })
            .collect();
        rows.push(row(
            "cycle",
            &self.cycle,
            cfg.cycle_budget_us,
            self.over[STAGES],
        ));
        rows.push(row(
            "wakeup",
            &self.wakeup,
            wakeup_budget_us(cfg),
            self.over[STAGES + 1],
        ));
        rows.push(row(
            "policy compute",
            &self.policy,
            cfg.policy_budget_us,
            self.over[STAGES + 2],
        ));
        rows.push(row(
            "decision wait",
            &self.decision_wait,
            cfg.policy_budget_us,
            self.over[STAGES + 3],
        ));
        rows
    }
}

/// The period's slack beyond the cycle budget, us.
fn wakeup_budget_us(cfg: &LoopConfig) -> u32 {
    ((1e6 / cfg.rate_hz) as u32).saturating_sub(cfg.cycle_budget_us)
}

/// The budget table as aligned text.
pub fn format_table(rows: &[BudgetRow]) -> String {
    let mut s = format!(
        "{:<22} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}\n",
        "stage", "budget", "p50", "p90", "p99", "p99.9", "max", "over"
    );
    for r in rows {
        s += &format!(
            "{:<22} {:>6}us {:>7.1}us {:>7.1}us {:>7.1}us {:>7.1}us {:>7.1}us {:>8}\n",
            r.stage, r.budget_us, r.p50_us, r.p90_us, r.p99_us, r.p999_us, r.max_us, r.over_budget
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timings(stage_us: [u32; STAGES]) -> StageTimings {
        StageTimings {
            cycle: 0,
            deadline_ns: 0,
            start_ns: 0,
            stage_ns: stage_us.map(|u| u * 1000),
            overruns: 0,
            observation_capture_ns: 0,
            decision_compute_ns: 0,
            decision_wait_ns: 0,
        }
    }

    #[test]
    fn percentiles_and_overruns_follow_the_recorded_cycles() {
        let cfg = LoopConfig::default();
        let mut h = StageHistograms::new();
        for i in 0..1000u32 {
            // Decision 10..=1009 us: the last 9 exceed the 1000 us budget.
            let mut c = timings([5, 5, 10 + i, 5, 5, 5]);
            // A policy decision every 100th cycle, 4..=13 ms: 8 over the 5 ms budget.
            if i % 100 == 0 {
                c.decision_compute_ns = (4_000 + 10 * i) * 1000;
                c.decision_wait_ns = c.decision_compute_ns + 50_000;
            }
            h.record(&c, &cfg);
        }
        let t = h.table(&cfg);
        assert_eq!(t.len(), STAGES + 4);
        let (policy, wait) = (&t[STAGES + 2], &t[STAGES + 3]);
        assert_eq!(
            (policy.stage.as_str(), policy.count),
            ("policy compute", 10)
        );
        assert_eq!((wait.stage.as_str(), wait.count), ("decision wait", 10));
        assert_eq!((policy.over_budget, wait.over_budget), (8, 9));
        assert!((policy.max_us - 13_000.0).abs() < 20.0, "{policy:?}");
        assert!((wait.max_us - 13_050.0).abs() < 20.0, "{wait:?}");
        let d = &t[2];
        assert_eq!(d.stage, "decision");
        assert_eq!(d.count, 1000);
        assert_eq!(d.over_budget, 9);
        assert!((d.p50_us - 509.0).abs() < 1.0, "{d:?}");
        assert!((d.p99_us - 999.0).abs() < 1.0, "{d:?}");
        assert!((d.max_us - 1009.0).abs() < 1.0, "{d:?}");
        assert_eq!(t[0].over_budget, 0);
        let cycle = &t[STAGES];
        assert!((cycle.max_us - 1034.0).abs() < 1.5, "{cycle:?}");
        assert_eq!(cycle.over_budget, 0);
        assert!(format_table(&t).contains("decision"));
    }
}
