//! `active-pose demo`: the main job on the built-in world. Starts `firmware-sim` as a
//! child process (the vehicle over MAVLink on loopback, the camera over iceoryx2), runs
//! the controller against it exactly as against real hardware, scores every
//! active-view against the simulator's ground truth, and writes a report and plots.

mod compare;
mod report;
mod session;

pub use report::{ActiveViewRecord, DemoReport, EvaluatorTotals};
pub(crate) use session::sim_config;
pub use session::{
    Session, SessionOptions, SessionProgress, StopAt, fly_session, fly_session_with,
};

use crate::app::config::{PolicyKind, REAL_TIME_WEIGHTS, TIME_FREEZE_WEIGHTS, VehicleKind};
use crate::sim::virtual_camera::ClockMode;
use anyhow::bail;
use report::write_outputs;
use std::path::PathBuf;

/// Arguments of `active-pose demo`.
#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// Vehicle carrying the camera.
    #[arg(long, value_enum, default_value_t = VehicleKind::Gimbal)]
    pub mode: VehicleKind,
    /// The synthetic scene.
    #[command(flatten)]
    pub world: crate::app::SceneArgs,
    /// Clock speed-up of both processes (1 = real time).
    #[arg(long, default_value_t = 4.0)]
    pub time_scale: f64,
    /// Time-freeze (the scene waits while the camera moves) or real time.
    #[arg(long, value_enum, default_value_t = ClockMode::TimeFreeze)]
    pub clock: ClockMode,
    /// firmware-sim's camera frame rate, frames per second of the (scaled) clock, in
    /// (0, 1000]; 30, as `eval --vehicle` models it. The camera free-runs on its own
    /// frame clock; at a rate that divides the loop's (25 or 50 for 100 Hz), the loop
    /// locks its deadlines to the frames (`[loop] frame_lock`).
    #[arg(long, default_value_t = crate::sim::virtual_camera::CameraConfig::default().fps, value_parser = parse_fps)]
    pub camera_fps: f64,
    /// Viewpoint policy: the shipped Pose-DRL agent or a baseline.
    #[arg(long, value_enum, default_value_t = PolicyKind::PoseDrl)]
    pub policy: PolicyKind,
    /// Pose-DRL weights (for `--policy pose-drl`). Default: the shipped multi-target
    /// policy trained in the demo's clock, which estimates everyone in the scene
    /// (models/pose-drl-m-travel.safetensors in time-freeze,
    /// models/pose-drl-m-realtime.safetensors in real time).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Views per active-view for the fixed-k policies.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub views: u32,
    /// Active-views to run (one active-sequence of the paper is 10).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=100000))]
    pub active_views: u32,
    /// Controller config (default: built-in defaults, as in config/gimbal.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Replay this Panoptic replay store (the directory with store.toml; see `store
    /// export`) instead of the synthetic scene: firmware-sim serves the stored view of
    /// the physical camera nearest to the vehicle's camera.
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// The camera rig, for the controller and firmware-sim (default: the built-in 31 HD
    /// cameras).
    #[command(flatten)]
    pub rig: crate::app::rig::RigSourceArgs,
    /// Recorded people instead of synthetic ones (passed to firmware-sim).
    #[command(flatten)]
    pub skeletons: crate::app::skeletons::SkeletonArgs,
    /// Output folder for report.json and the plots.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Print the report as JSON on stdout instead of the per-active-view lines.
    #[arg(long)]
    pub json: bool,
    /// Fly the same scene with each policy in turn (the agent, then Random, Max-Azim
    /// and Front at the agent's mean views rounded up, then Front auto) and compare
    /// their error, views and travel per active-view: a table, `<out>/compare.json`,
    /// `<out>/compare.svg`, and each session's outputs in `<out>/<policy>/`.
    #[arg(long, conflicts_with_all = ["policy", "store"])]
    pub compare: bool,
}

impl DemoArgs {
    /// The Pose-DRL weights flown: `--weights`, or the shipped policy of the clock.
    pub fn weights(&self) -> PathBuf {
        self.weights.clone().unwrap_or_else(|| {
            PathBuf::from(match self.clock {
                ClockMode::TimeFreeze => TIME_FREEZE_WEIGHTS,
                ClockMode::RealTime => REAL_TIME_WEIGHTS,
            })
        })
    }
}

/// The simulated camera's frame rate of `bench` and `soak`: a quarter of the default
/// loop rate, so the loop locks its deadlines to the frames.
pub const LOCKABLE_CAMERA_FPS: f64 = 25.0;

/// A frame rate in (0, 1000] (`--camera-fps`).
pub fn parse_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && v <= 1000.0 => Ok(v),
        _ => Err(format!("{s}: expected frames per second in (0, 1000]")),
    }
}

/// Runs the demo.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    if args.compare {
        return compare::run(args);
    }
    let session = fly_session(
        args,
        StopAt::ActiveViews(u64::from(args.active_views)),
        !args.json,
    )?;
    let report = &session.report;
    let counters = report.counters;
    let rig = args.rig.rig()?;
    write_outputs(report, &rig, &args.out)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        println!(
            "summary: {} active-views, mean error {:.1} mm, {:.1} views ({:.1} fused per person), travel {:.2} s per active-view; cycle work p50 {:.1} us p99 {:.1} us max {:.1} us; overruns {} ({} host stalls, {} VM stalls), missed deadlines {} ({} late starts, {} host stalls, {} steal, {} VM stalls), frames in motion ignored {}, invalid observations {}; {:.1} s wall",
            report.active_views.len(),
            report.mean_error_mm,
            report.mean_views,
            report.mean_views_fused,
            report.mean_travel_s,
            report.cycle_us[0],
            report.cycle_us[2],
            report.cycle_us[4],
            counters.cycle_overruns,
            counters.host_stall_overruns,
            counters.vm_stall_overruns,
            counters.missed_deadlines,
            counters.late_start_misses,
            counters.host_stall_misses,
            counters.steal_misses,
            counters.vm_stall_misses,
            counters.frames_in_motion,
            counters.invalid_observations,
            session.wall_s
        );
        let t = &report.evaluated;
        let received = t.active_views + t.without_truth;
        if t.scored < received {
            println!(
                "not scored: {} of {} active-views ({} whose ground truth never reached the evaluator, {} that estimated nobody in the scene)",
                received - t.scored,
                received,
                t.without_truth,
                t.active_views - t.scored
            );
        }
        print!(
            "loop work against the [loop] budgets:\n{}",
            crate::rt::latency::format_table(&report.budget_table)
        );
        print!(
            "end to end, frame capture to setpoint read by the vehicle ({} of {} setpoints matched):\n{}",
            report.end_to_end_matched,
            report.end_to_end_table.get(1).map_or(0, |r| r.count),
            crate::rt::latency::format_table(&report.end_to_end_table)
        );
        println!("simulator: {}", report.simulator);
        if let Some(r) = &report.skeletons {
            println!("{}", crate::app::skeletons::describe(r));
        }
        println!(
            "wrote {}/{{report.json, path.svg, error.svg, latency.svg}}",
            args.out.display()
        );
    }
    if session.interrupted {
        bail!(
            "interrupted after {} active-views (cleaned up)",
            report.active_views.len()
        );
    }
    Ok(())
}
