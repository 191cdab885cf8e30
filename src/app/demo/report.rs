//! What a demo session reports: the per-active-view records and the whole report, the
//! evaluator thread that scores every active-view against the simulator's ground
//! truth, the vehicle's reads from the simulator's record, and the report's files.

use crate::algo::rig::Rig;
use crate::algo::scoring::{ActiveViewScore, score};
use crate::app::config::VehicleKind;
use crate::io::plot::{LineChart, Series};
use crate::io::transport::{Transport, topic};
use crate::msg::{FusedEstimate, GroundTruth, StageTimings};
use crate::rt::control_loop::LoopCounters;
use crate::sim::virtual_camera::ClockMode;
use crate::sim::world::{SceneKind, Split};
use anyhow::Context;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// One scored active-view for the report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ActiveViewRecord {
    /// Active-view index.
    pub index: u64,
    /// Scene frame of its first view.
    pub first_frame: u64,
    /// Scene frame it is scored at: its last view's (in a time-freeze, every view's).
    pub frame: u64,
    /// Scene time, s.
    pub scene_time_s: f64,
    /// Views taken (flown to), revisits included.
    pub views: u32,
    /// Rig cameras visited, in order.
    pub cameras: Vec<i32>,
    /// (azimuth, elevation) of each view, degrees.
    pub angles_deg: Vec<[f32; 2]>,
    /// Score against ground truth.
    pub score: Option<ActiveViewScore>,
    /// Time spent travelling between views, s of scaled clock.
    pub travel_s: f64,
    /// Cycle work p99 over the cycles so far, us.
    pub cycle_p99_us: f64,
}

/// The whole demo report (`report.json`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoReport {
    /// Vehicle kind.
    pub mode: VehicleKind,
    /// Scene kind.
    pub scene: SceneKind,
    /// Scene index.
    pub seed: u32,
    /// Seed stream.
    pub split: Split,
    /// The skeleton recording the people follow (`--skeletons`), if any.
    pub skeletons: Option<crate::sim::world::RecordingSummary>,
    /// Clock mode.
    pub clock: ClockMode,
    /// Time scale.
    pub time_scale: f64,
    /// Policy name.
    pub policy: String,
    /// The Pose-DRL weights flown (none for a baseline).
    pub weights: Option<std::path::PathBuf>,
    /// The observation publisher monitor's findings.
    pub observation_publisher: crate::io::loop_io::PublisherStatus,
    /// The iceoryx2 service prefix the run used (removed at exit).
    pub prefix: String,
    /// Whether the loop thread ran under SCHED_FIFO.
    pub realtime: bool,
    /// The controller's MAVLink counters at the end (drops and signature rejections).
    pub mavlink: crate::io::mavlink::LinkCounters,
    /// Drone only: offboard losses and re-entries in flight.
    pub offboard: Option<crate::io::vehicle_io::OffboardCounters>,
    /// Loop counters at the end.
    pub counters: LoopCounters,
    /// Mean fused error over scored active-views, mm (null when none was scored:
    /// `evaluated` says why).
    pub mean_error_mm: f64,
    /// Mean views taken per active-view.
    pub mean_views: f64,
    /// Mean views fused per scored person and active-view (views in which the person
    /// was detected and matched; null when none was scored).
    pub mean_views_fused: f64,
    /// Mean travel time per active-view, s (scaled clock).
    pub mean_travel_s: f64,
    /// Cycle work percentiles, us: p50, p90, p99, p99.9, max.
    pub cycle_us: [f64; 5],
    /// Stage timings received by the recorder.
    pub timings_received: usize,
    /// Per-stage and whole-cycle work against the `[loop]` budgets.
    pub budget_table: Vec<crate::rt::latency::BudgetRow>,
    /// The cycle with the most work, stage by stage.
    pub worst_cycle: Option<crate::rt::latency::WorstCycle>,
    /// Frame capture to setpoint read by the vehicle, stage by stage, real time, over
    /// the cycles that took an observation in.
    pub end_to_end_table: Vec<crate::rt::latency::BudgetRow>,
    /// Of those cycles, how many setpoints were matched with their read in the
    /// simulator's record (by MAVLink sequence number).
    pub end_to_end_matched: usize,
    /// Setpoints refused by the controller before sending.
    pub setpoints_refused: u64,
    /// The simulator's own summary line (setpoints received, limit violations).
    pub simulator: String,
    /// What the evaluator counted over every active-view (the means above are over
    /// these), also those beyond the records kept.
    pub evaluated: EvaluatorTotals,
    /// Every active-view (in a long run, the first ones: see `evaluated`).
    pub active_views: Vec<ActiveViewRecord>,
}

/// What the evaluator thread collected.
pub(super) struct Collected {
    pub(super) records: Vec<ActiveViewRecord>,
    pub(super) stages: crate::rt::latency::StageHistograms,
    pub(super) end_to_end: Vec<crate::rt::latency::EndToEndSample>,
    pub(super) totals: EvaluatorTotals,
}

/// Counts over every fused estimate the evaluator received, also those beyond the
/// records it keeps ([`SessionOptions::keep_records`](super::SessionOptions::keep_records)).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct EvaluatorTotals {
    /// Fused estimates received and matched with their ground truth.
    pub active_views: u64,
    /// Of those, the ones that produced a score (an estimate of someone in the scene).
    pub scored: u64,
    /// Fused estimates whose ground truth never arrived (not scored).
    pub without_truth: u64,
    /// Sum of the scored errors, mm.
    pub error_sum_mm: f64,
    /// Sum of the views taken.
    pub views_sum: u64,
    /// Sum over the scored active-views of the mean views fused per person.
    pub views_fused_sum: f64,
    /// Sum of the travel times, s (scaled clock).
    pub travel_sum_s: f64,
    /// Scene time of the last active-view received, s.
    pub last_scene_time_s: f64,
}

impl EvaluatorTotals {
    /// Counts one active-view.
    fn add(&mut self, rec: &ActiveViewRecord) {
        self.active_views += 1;
        self.views_sum += u64::from(rec.views);
        self.travel_sum_s += rec.travel_s;
        self.last_scene_time_s = rec.scene_time_s;
        if let Some(sc) = &rec.score {
            self.scored += 1;
            self.error_sum_mm += sc.error_mm;
            self.views_fused_sum += sc.mean_views_fused();
        }
    }
}

/// The record of the fused estimate `f`, scored against its ground truth `gt`.
fn record_of(f: &FusedEstimate, gt: &GroundTruth, cycle_p99_us: f64) -> ActiveViewRecord {
    ActiveViewRecord {
        index: f.active_view,
        first_frame: f.frame,
        frame: f.last_frame,
        scene_time_s: gt.scene_time_s,
        views: f.views,
        cameras: f.view_cameras[..f.views as usize].to_vec(),
        angles_deg: f.view_angles[..f.views as usize]
            .iter()
            .map(|a| [a[0].to_degrees(), a[1].to_degrees()])
            .collect(),
        score: score(f, gt),
        travel_s: f.travel_ns as f64 * 1e-9,
        cycle_p99_us,
    }
}

/// Prints the line of one active-view.
fn print_record(rec: &ActiveViewRecord) {
    println!(
        "active-view {:3}  t = {:6.2} s  views {:2} {:?}  fused {:?}  error {:6.1} mm  travel {:5.2} s  cycle p99 {:6.1} us",
        rec.index,
        rec.scene_time_s,
        rec.views,
        rec.cameras,
        rec.score.as_ref().map_or(&[][..], |s| &s.views_fused[..]),
        rec.score.as_ref().map_or(f64::NAN, |s| s.error_mm),
        rec.travel_s,
        rec.cycle_p99_us
    );
}

/// Subscribes to fused estimates, ground truth and timings; scores and prints each
/// active-view as it arrives. Runs until `stop` is set (then drains). Keeps at most
/// `keep.0` active-view records and `keep.1` end-to-end samples (the first ones); the
/// totals count them all.
pub(super) fn evaluator(
    prefix: String,
    (budgets, time_scale): (crate::rt::control_loop::LoopConfig, f64),
    stop: Arc<AtomicBool>,
    print: bool,
    keep: (usize, usize),
    ready: std::sync::mpsc::Sender<anyhow::Result<()>>,
) -> Collected {
    let mut out = Collected {
        records: Vec::new(),
        stages: crate::rt::latency::StageHistograms::new(time_scale),
        end_to_end: Vec::new(),
        totals: EvaluatorTotals::default(),
    };
    let ports = (|| -> anyhow::Result<_> {
        let t = Transport::new(&prefix, "evaluator")?;
        let fused = t.subscriber::<FusedEstimate>(topic::FUSED_ESTIMATE)?;
        let truth = t.subscriber::<GroundTruth>(topic::GROUND_TRUTH)?;
        let timings = t.subscriber::<StageTimings>(topic::STAGE_TIMINGS)?;
        Ok((t, fused, truth, timings))
    })();
    let (_t, fused, truth, timings) = match ports {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return out;
        }
    };
    // The newest TRUTHS ground truths, in a ring written in full here, so that its
    // memory is resident from the start and a long run's footprint stays flat.
    const TRUTHS: usize = 256;
    let mut truths = vec![GroundTruth::empty(); TRUTHS];
    let mut truths_received = 0usize;
    let mut pending: Vec<FusedEstimate> = Vec::with_capacity(16);
    loop {
        let stopping = stop.load(Ordering::Acquire);
        while let Ok(Some(s)) = timings.receive() {
            let t = s.payload();
            out.stages.record(t, &budgets);
            if out.end_to_end.len() < keep.1 {
                out.end_to_end
                    .extend(crate::rt::latency::EndToEndSample::of(t));
            }
        }
        while let Ok(Some(s)) = truth.receive() {
            truths[truths_received % TRUTHS] = *s.payload();
            truths_received += 1;
        }
        while let Ok(Some(s)) = fused.receive() {
            pending.push(*s.payload());
        }
        pending.retain(|f| {
            // Newest first, over the slots written so far.
            let newest = (0..truths_received.min(TRUTHS))
                .map(|k| &truths[(truths_received - 1 - k) % TRUTHS])
                .find(|g| g.frame == f.last_frame);
            let Some(gt) = newest else {
                if stopping {
                    out.totals.without_truth += 1;
                }
                return !stopping;
            };
            let rec = record_of(f, gt, out.stages.cycle_quantile_us(0.99));
            if print {
                print_record(&rec);
            }
            out.totals.add(&rec);
            if out.records.len() < keep.0 {
                out.records.push(rec);
            }
            false
        });
        if stopping {
            out.records.sort_by_key(|r| r.index);
            return out;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The vehicle's reads of frames from `system` in firmware-sim's record: (MAVLink
/// sequence number, time read). An unreadable record gives none (the end-to-end table
/// then has no vehicle rows; the simulator's log says why).
pub(super) fn vehicle_reads(record: &Path, system: u32) -> Vec<crate::rt::latency::VehicleRead> {
    #[derive(serde::Deserialize)]
    struct Read {
        sequence: u8,
        received_ns: u64,
        from_system: u32,
    }
    #[derive(serde::Deserialize)]
    struct Record {
        setpoints: Vec<Read>,
    }
    let parsed = std::fs::read(record)
        .map_err(anyhow::Error::from)
        .and_then(|b| Ok(serde_json::from_slice::<Record>(&b)?));
    match parsed {
        Ok(r) => r
            .setpoints
            .into_iter()
            .filter(|s| s.from_system == system)
            .map(|s| (s.sequence, s.received_ns))
            .collect(),
        Err(e) => {
            tracing::warn!("reading {}: {e}", record.display());
            Vec::new()
        }
    }
}

/// Writes `report.json` and the plots of the path on the dome, the error per
/// active-view and the cycle work into `out`.
pub(super) fn write_outputs(report: &DemoReport, rig: &Rig, out: &Path) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(report)?;
    std::fs::write(out.join("report.json"), json)
        .with_context(|| format!("writing {}", out.join("report.json").display()))?;
    let mut series = vec![Series::markers(
        "rig cameras",
        (0..rig.len())
            .map(|i| {
                (
                    rig.angles(i).azimuth.to_degrees(),
                    rig.angles(i).elevation.to_degrees(),
                )
            })
            .collect(),
    )];
    for r in report.active_views.iter().take(5) {
        series.push(Series::line(
            format!("active-view {}", r.index),
            r.angles_deg
                .iter()
                .map(|a| (f64::from(a[0]), f64::from(a[1])))
                .collect(),
        ));
    }
    crate::app::outputs::write_plot(
        &LineChart {
            title: "visited viewpoints on the dome (first 5 active-views)".into(),
            x_label: "azimuth (deg)".into(),
            y_label: "elevation (deg)".into(),
            series,
        },
        &out.join("path.svg"),
    );
    crate::app::outputs::write_plot(
        &LineChart {
            title: format!("fused error per active-view ({})", report.policy),
            x_label: "active-view".into(),
            y_label: "root-aligned MPJPE (mm)".into(),
            series: vec![Series::line(
                "error",
                report
                    .active_views
                    .iter()
                    .filter_map(|r| r.score.as_ref().map(|s| (r.index as f64, s.error_mm)))
                    .collect(),
            )],
        },
        &out.join("error.svg"),
    );
    let qs = [50.0, 90.0, 99.0, 99.9, 100.0];
    crate::app::outputs::write_plot(
        &LineChart {
            title: "controller cycle work time".into(),
            x_label: "percentile".into(),
            y_label: "us".into(),
            series: vec![Series::line(
                "cycle work",
                qs.iter()
                    .zip(report.cycle_us.iter())
                    .map(|(&q, &v)| (q, v))
                    .collect(),
            )],
        },
        &out.join("latency.svg"),
    );
    Ok(())
}
