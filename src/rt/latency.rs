//! Latency figures of the control loop: HdrHistograms of each stage's work and of the
//! whole cycle's, filled from the [`StageTimings`] the loop publishes every cycle, and
//! the budget table (p50 / p90 / p99 / p99.9 / max against the configured budgets).
//!
//! The histograms are sized once (1 ns .. 10 s at 3 significant digits, never resized),
//! so recording a cycle does not allocate.

use crate::msg::{STAGE_NAMES, STAGES, StageTimings};
use crate::rt::control_loop::LoopConfig;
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

/// Per-stage and whole-cycle histograms, in real time (stage and decision times are
/// measured on the real clock; a cycle's lateness, on the loop's clock, is divided by
/// the time scale).
#[derive(Clone, Debug)]
pub struct StageHistograms {
    /// Loop-clock seconds per real second (`--time-scale`).
    time_scale: f64,
    stages: Vec<Histogram<u64>>,
    cycle: Histogram<u64>,
    wakeup: Histogram<u64>,
    policy: Histogram<u64>,
    decision_wait: Histogram<u64>,
    over: [u64; STAGES + 4],
    worst: Option<WorstCycle>,
}

/// The cycle with the most work: where its time went.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct WorstCycle {
    /// Its cycle number.
    pub cycle: u64,
    /// Its work, us (the sum of its stages).
    pub total_us: f64,
    /// Each stage's share, us, as (stage name, us).
    pub stage_us: Vec<(String, f64)>,
}

fn histogram() -> Histogram<u64> {
    let mut h = Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid");
    h.auto(false);
    h
}

impl StageHistograms {
    /// Empty histograms of a loop whose clock runs `time_scale` times real time.
    pub fn new(time_scale: f64) -> Self {
        Self {
            time_scale: if time_scale.is_finite() && time_scale > 0.0 {
                time_scale
            } else {
                1.0
            },
            stages: (0..STAGES).map(|_| histogram()).collect(),
            cycle: histogram(),
            wakeup: histogram(),
            policy: histogram(),
            decision_wait: histogram(),
            over: [0; STAGES + 4],
            worst: None,
        }
    }

    /// The cycle with the most work recorded so far.
    pub fn worst_cycle(&self) -> Option<&WorstCycle> {
        self.worst.as_ref()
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
        let total_us = total as f64 / 1000.0;
        if self.worst.as_ref().is_none_or(|w| total_us > w.total_us) {
            // Allocates, but only in the recorder, never in the loop's cycle.
            self.worst = Some(WorstCycle {
                cycle: t.cycle,
                total_us,
                stage_us: (0..STAGES)
                    .map(|s| {
                        (
                            STAGE_NAMES[s].to_string(),
                            f64::from(t.stage_ns[s]) / 1000.0,
                        )
                    })
                    .collect(),
            });
        }
        if total > u64::from(cfg.cycle_budget_us) * 1000 {
            self.over[STAGES] += 1;
        }
        let late = (t.start_ns.saturating_sub(t.deadline_ns) as f64 / self.time_scale) as u64;
        self.wakeup.saturating_record(late.clamp(1, MAX_NS));
        if late > u64::from(wakeup_budget_us(cfg, self.time_scale)) * 1000 {
            self.over[STAGES + 1] += 1;
        }
        for (k, (h, ns, budget_us)) in [
            (
                &mut self.policy,
                t.decision_compute_ns,
                cfg.policy_budget_us,
            ),
            (
                &mut self.decision_wait,
                t.decision_wait_ns,
                decision_wait_budget_us(cfg, self.time_scale),
            ),
        ]
        .into_iter()
        .enumerate()
        {
            if ns > 0 {
                h.saturating_record(u64::from(ns));
                if u64::from(ns) > u64::from(budget_us) * 1000 {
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
    /// wait` (request handed over to decision taken), against `policy_budget_us` (the
    /// wait: plus one period).
    pub fn table(&self, cfg: &LoopConfig) -> Vec<BudgetRow> {
        let row = budget_row;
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
            wakeup_budget_us(cfg, self.time_scale),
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
            decision_wait_budget_us(cfg, self.time_scale),
            self.over[STAGES + 3],
        ));
        rows
    }
}

/// A decision made on the worker is taken by the first cycle after it is done: the
/// wait's budget is the policy's plus one period (real time).
fn decision_wait_budget_us(cfg: &LoopConfig, time_scale: f64) -> u32 {
    cfg.policy_budget_us
        .saturating_add(real_period_us(cfg, time_scale))
}

/// The period's slack beyond the cycle budget, us of real time.
fn wakeup_budget_us(cfg: &LoopConfig, time_scale: f64) -> u32 {
    real_period_us(cfg, time_scale).saturating_sub(cfg.cycle_budget_us)
}

/// The loop's period in real time, us: `rate_hz` is per second of the loop's clock.
fn real_period_us(cfg: &LoopConfig, time_scale: f64) -> u32 {
    (1e6 / (cfg.rate_hz * time_scale)) as u32
}

/// The stamps of one cycle that took an observation in, as a recorder keeps them from
/// the published [`StageTimings`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndToEndSample {
    /// Frame capture, ns of the shared (scaled) clock.
    pub capture_ns: u64,
    /// Observation published.
    pub publish_ns: u64,
    /// Observation taken in by the loop (by a wake before the cycle, or the cycle).
    pub receive_ns: u64,
    /// The cycle's setpoint sent (0 if none): the first after the observation.
    pub sent_ns: u64,
    /// Its MAVLink sequence number (-1: none).
    pub sequence: i32,
    /// The loop's take of the observation (receive + validate), real ns.
    pub take_ns: u64,
    /// The loop's work from taking the observation to the setpoint on the wire
    /// (stages observation to setpoint), real ns.
    pub work_ns: u64,
}

impl EndToEndSample {
    /// The sample of a cycle, or None if it took no observation in.
    pub fn of(t: &StageTimings) -> Option<Self> {
        (t.observation_receive_ns > 0).then(|| Self {
            capture_ns: t.observation_capture_ns,
            publish_ns: t.observation_publish_ns,
            receive_ns: t.observation_receive_ns,
            sent_ns: t.setpoint_sent_ns,
            sequence: t.setpoint_sequence,
            take_ns: u64::from(t.stage_ns[1]),
            work_ns: t.stage_ns[1..5].iter().map(|&n| u64::from(n)).sum(),
        })
    }
}

/// When the vehicle read a frame: its sequence number and the time, ns of the shared
/// clock (from firmware-sim's record).
pub type VehicleRead = (u8, u64);

/// For each sample, when the vehicle read the frame that carried its setpoint: the
/// first read of the same sequence number at or after the send, within `window_ns`
/// (shorter than 256 frames, so a wrapped number cannot match). Reads in time order.
pub fn match_vehicle_reads(
    samples: &[EndToEndSample],
    reads: &[VehicleRead],
    window_ns: u64,
) -> Vec<Option<u64>> {
    let mut by_sequence: Vec<Vec<u64>> = vec![Vec::new(); 256];
    for &(seq, t) in reads {
        by_sequence[usize::from(seq)].push(t);
    }
    let mut cursor = [0usize; 256];
    samples
        .iter()
        .map(|s| {
            let seq = usize::try_from(s.sequence).ok().filter(|&q| q < 256)?;
            if s.sent_ns == 0 {
                return None;
            }
            let times = &by_sequence[seq];
            let c = &mut cursor[seq];
            while *c < times.len() && times[*c] < s.sent_ns {
                *c += 1;
            }
            let t = *times.get(*c)?;
            (t - s.sent_ns <= window_ns).then_some(t)
        })
        .collect()
}

/// The end-to-end table: frame capture to the setpoint read by the vehicle, stage by
/// stage, over the cycles that took an observation in (themselves or by a wake before
/// them). Clock stamps are divided by `time_scale` (real time); `reads` are the
/// vehicle's reads ([`match_vehicle_reads`]). A budget of 0 means the row has none in
/// the config.
pub fn end_to_end_table(
    samples: &[EndToEndSample],
    reads: &[Option<u64>],
    time_scale: f64,
    cfg: &LoopConfig,
) -> Vec<BudgetRow> {
    let real = |ns: u64| ((ns as f64 / time_scale) as u64).clamp(1, MAX_NS);
    let period_us = (1e6 / cfg.rate_hz) as u32;
    let rows: [(&str, u32); 9] = [
        ("capture -> publish", 0),
        ("publish -> received", period_us),
        ("  waiting for the cycle", period_us),
        ("  take (receive, validate)", cfg.stage_budget_us[1]),
        ("received -> setpoint sent", period_us + cfg.cycle_budget_us),
        ("  waiting for the period", period_us),
        ("  controller work", cfg.cycle_budget_us),
        ("setpoint sent -> vehicle read", 0),
        ("capture -> vehicle read", cfg.end_to_end_budget_us),
    ];
    let mut h: Vec<Histogram<u64>> = rows.iter().map(|_| histogram()).collect();
    let mut over = [0u64; 9];
    let mut put = |k: usize, ns: u64, h: &mut Vec<Histogram<u64>>| {
        h[k].saturating_record(ns);
        if rows[k].1 > 0 && ns > u64::from(rows[k].1) * 1000 {
            over[k] += 1;
        }
    };
    for (s, read) in samples.iter().zip(reads) {
        let transit = real(s.receive_ns.saturating_sub(s.publish_ns));
        put(0, real(s.publish_ns.saturating_sub(s.capture_ns)), &mut h);
        put(1, transit, &mut h);
        put(2, transit.saturating_sub(s.take_ns).max(1), &mut h);
        put(3, s.take_ns.max(1), &mut h);
        if s.sent_ns > 0 {
            // Never below the work: a cycle's own take and setpoint are its stages.
            let to_sent = real(s.sent_ns.saturating_sub(s.receive_ns)).max(s.work_ns.max(1));
            put(4, to_sent, &mut h);
            put(5, to_sent.saturating_sub(s.work_ns).max(1), &mut h);
        }
        put(6, s.work_ns.max(1), &mut h);
        if let Some(r) = read {
            put(7, real(r.saturating_sub(s.sent_ns)), &mut h);
            put(8, real(r.saturating_sub(s.capture_ns)), &mut h);
        }
    }
    rows.iter()
        .zip(&h)
        .zip(over)
        .map(|(((name, budget), h), over)| budget_row(name, h, *budget, over))
        .collect()
}

fn budget_row(name: &str, h: &Histogram<u64>, budget: u32, over: u64) -> BudgetRow {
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
}

/// The budget table as aligned text (a budget of 0 prints as `-`: none).
pub fn format_table(rows: &[BudgetRow]) -> String {
    let mut s = format!(
        "{:<30} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}\n",
        "stage", "budget", "p50", "p90", "p99", "p99.9", "max", "over"
    );
    for r in rows {
        let budget = if r.budget_us == 0 {
            "-".to_string()
        } else {
            format!("{}us", r.budget_us)
        };
        s += &format!(
            "{:<30} {:>8} {:>7.1}us {:>7.1}us {:>7.1}us {:>7.1}us {:>7.1}us {:>8}\n",
            r.stage, budget, r.p50_us, r.p90_us, r.p99_us, r.p999_us, r.max_us, r.over_budget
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
            observation_publish_ns: 0,
            observation_receive_ns: 0,
            setpoint_sent_ns: 0,
            setpoint_sequence: -1,
            decision_compute_ns: 0,
            decision_wait_ns: 0,
        }
    }

    #[test]
    fn a_scaled_loops_lateness_is_judged_in_real_time() {
        let cfg = LoopConfig::default();
        let (period, budget) = ((1e6 / cfg.rate_hz) as u32, cfg.cycle_budget_us);
        for scale in [1.0, 4.0] {
            let mut h = StageHistograms::new(scale);
            // Started 4 ms of the loop's clock after its deadline.
            let mut c = timings([5, 5, 5, 5, 5, 5]);
            c.deadline_ns = 1_000_000_000;
            c.start_ns = c.deadline_ns + 4_000_000;
            h.record(&c, &cfg);
            let w = &h.table(&cfg)[STAGES + 1];
            assert_eq!(w.stage, "wakeup");
            let real_us = 4000.0 / scale;
            assert!((w.max_us - real_us).abs() < 0.01 * real_us, "{w:?}");
            let slack = (f64::from(period) / scale) as u32 - budget;
            assert_eq!(
                w.budget_us, slack,
                "the real period's slack at scale {scale}"
            );
            assert_eq!(w.over_budget, u64::from(real_us > f64::from(slack)));
        }
    }

    #[test]
    fn percentiles_and_overruns_follow_the_recorded_cycles() {
        let cfg = LoopConfig::default();
        let mut h = StageHistograms::new(1.0);
        for i in 0..1000u32 {
            // Decision 10..=1009 us: the last 9 exceed the 1000 us budget.
            let mut c = timings([5, 5, 10 + i, 5, 5, 5]);
            // A policy decision every 100th cycle, 4..=13 ms: 8 over the 5 ms budget; the
            // waits, 50 us longer, all within the wait's (5 ms + a 10 ms period).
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
        assert_eq!((policy.over_budget, wait.over_budget), (8, 0));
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

    fn sample(sent_ns: u64, sequence: i32) -> EndToEndSample {
        EndToEndSample {
            capture_ns: sent_ns - 5_000_000,
            publish_ns: sent_ns - 3_000_000,
            receive_ns: sent_ns - 100_000,
            sent_ns,
            sequence,
            take_ns: 10_000,
            work_ns: 50_000,
        }
    }

    #[test]
    fn setpoints_match_the_first_read_of_their_sequence_number_after_the_send() {
        let samples = [
            sample(10_000_000, 7),
            sample(20_000_000, 8),
            sample(30_000_000, 7),
            sample(40_000_000, -1),
            sample(50_000_000, 9),
        ];
        let reads = [
            (7, 9_000_000), // an older frame numbered 7: before the send, skipped
            (7, 10_200_000),
            (8, 20_300_000),
            (7, 30_400_000),
            (9, 2_000_000_000), // beyond the window: a wrapped number, not ours
        ];
        let m = match_vehicle_reads(&samples, &reads, 1_000_000_000);
        assert_eq!(
            m,
            [
                Some(10_200_000),
                Some(20_300_000),
                Some(30_400_000),
                None,
                None
            ]
        );
        // At time scale 2 every clock difference is halved; work times are real.
        let t = end_to_end_table(&samples, &m, 2.0, &LoopConfig::default());
        let row = |name: &str| t.iter().find(|r| r.stage == name).unwrap().clone();
        assert_eq!(row("capture -> publish").count, 5);
        assert!((row("capture -> publish").max_us - 1000.0).abs() < 1.0);
        assert!((row("publish -> received").max_us - 1450.0).abs() < 2.0);
        assert!((row("  waiting for the cycle").max_us - 1440.0).abs() < 2.0);
        // Received 100 us of the clock (50 us real) before the send: all of it work.
        assert!((row("received -> setpoint sent").p50_us - 50.0).abs() < 0.1);
        assert!(row("  waiting for the period").p50_us < 0.01);
        assert!((row("  controller work").p50_us - 50.0).abs() < 0.1);
        let sent_read = row("setpoint sent -> vehicle read");
        assert_eq!(sent_read.count, 3);
        assert!((sent_read.max_us - 200.0).abs() < 0.5, "{sent_read:?}");
        assert!((row("capture -> vehicle read").max_us - 2700.0).abs() < 3.0);
    }

    #[test]
    fn a_frame_taken_in_by_a_wake_waits_for_the_period_not_for_the_cycle() {
        // Published 3 ms before the send, taken in 50 us later by a wake; the cycle
        // that sends is 50 us of work.
        let mut s = sample(10_000_000, 7);
        s.receive_ns = s.publish_ns + 50_000;
        let t = end_to_end_table(&[s], &[Some(10_200_000)], 1.0, &LoopConfig::default());
        let row = |name: &str| t.iter().find(|r| r.stage == name).unwrap().clone();
        assert!((row("  waiting for the cycle").p50_us - 40.0).abs() < 0.1);
        assert!((row("received -> setpoint sent").p50_us - 2950.0).abs() < 3.0);
        assert!((row("  waiting for the period").p50_us - 2900.0).abs() < 3.0);
        assert!((row("  controller work").p50_us - 50.0).abs() < 0.1);
        assert!((row("capture -> vehicle read").p50_us - 5200.0).abs() < 6.0);
    }
}
