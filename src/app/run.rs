//! `active-pose run --config config/gimbal.toml`: the controller on real hardware.
//! Nothing is simulated: the vehicle is whatever answers on `[mavlink] endpoint`, and
//! the observations come from the upstream perception stack publishing on
//! `<[transport] prefix>/observation` (or from `firmware-sim --prefix` in a HIL rig).

use crate::algo::rig::Rig;
use crate::app::config::{ControllerConfig, VehicleKind};
use crate::app::flight::{connect, drone_orbit, fly};
use crate::io::panoptic;
use crate::platform::clock::{Clock, ScaledClock};
use anyhow::Context;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Arguments of `active-pose run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Controller config (TOML): `config/gimbal.toml` or `config/drone.toml` as examples.
    #[arg(long)]
    pub config: PathBuf,
    /// Calibration of the rig the observations' camera indices refer to (default: the
    /// built-in 31 Panoptic HD cameras).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Camera type to select from the calibration.
    #[arg(long = "type", default_value = "hd")]
    pub camera_type: String,
    /// Stop after this many active-views (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub active_views: Option<u64>,
    /// Clock speed-up for hardware-in-the-loop rigs whose simulator runs scaled; must
    /// match the simulator's. Real hardware: 1.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The summary `run` prints at exit.
#[derive(Debug, serde::Serialize)]
pub struct RunSummary {
    /// Policy used.
    pub policy: String,
    /// The loop's counters.
    pub counters: crate::rt::control_loop::LoopCounters,
    /// Setpoints refused before sending.
    pub setpoints_refused: u64,
    /// Outputs that could not be published.
    pub publish_errors: u64,
    /// The observation publisher monitor's findings.
    pub observation_publisher: crate::io::loop_io::PublisherStatus,
    /// Whether the loop thread ran under SCHED_FIFO.
    pub realtime: bool,
    /// Times gimbal control was taken again after the vehicle dropped it (a reboot).
    pub control_retakes: u64,
    /// Drone only: offboard losses and re-entries in flight.
    pub offboard: Option<crate::io::vehicle_io::OffboardCounters>,
    /// What the MAVLink link counted: accepted, dropped by reason (signature rejections
    /// too), deferred.
    pub mavlink: crate::io::mavlink::LinkCounters,
}

/// Runs the controller until Ctrl-C or `--active-views`.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    let cfg = ControllerConfig::load(&args.config)?;
    let rig = match &args.calibration {
        Some(path) => Rig::from_calibration(&panoptic::load_calibration(path)?, &args.camera_type)
            .with_context(|| format!("building the rig from {}", path.display()))?,
        None => Rig::panoptic_hd(),
    };
    if cfg.motion.vehicle == VehicleKind::Drone {
        // Known only with the rig (the subject centre's altitude): checked before
        // anything is sent, named with the config file as a load error is.
        drone_orbit(&cfg, &rig)
            .map_err(|e| anyhow::anyhow!("config {}: {e:#}", args.config.display()))?;
    }
    let clock = ScaledClock::new(args.time_scale)?;
    // SIGINT, SIGTERM or SIGHUP: stop the loop, release control, clean up.
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Release));
    }
    tracing::info!(endpoint = %cfg.mavlink.endpoint, prefix = %cfg.transport.prefix, vehicle = ?cfg.motion.vehicle, "connecting");
    let (vehicle, start) = connect(&cfg, &cfg.mavlink, &rig, &clock as &dyn Clock)?;
    // On hardware the first view is where the camera already is (no surprise move).
    let first = rig.nearest_camera(start);
    let limit = args.active_views.unwrap_or(u64::MAX);
    let flight = fly(
        &cfg,
        &rig,
        &clock,
        &cfg.transport.prefix,
        vehicle,
        start,
        first,
        |c| stop.load(Ordering::Acquire) || c.active_views >= limit,
    )?;
    let summary = RunSummary {
        policy: flight.policy,
        counters: flight.counters,
        setpoints_refused: flight.refused,
        publish_errors: flight.publish_errors,
        observation_publisher: flight.publisher,
        realtime: flight.realtime,
        control_retakes: flight.control_retakes,
        offboard: flight.offboard,
        mavlink: flight.link,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        let c = &summary.counters;
        println!(
            "run ({}): {} active-views, {} views, {} cycles; overruns {}, missed deadlines {}, frames in motion ignored {}, invalid observations {}, stale-hold cycles {}, setpoints withheld {}, refused {}",
            summary.policy,
            c.active_views,
            c.views,
            c.cycles,
            c.cycle_overruns,
            c.missed_deadlines,
            c.frames_in_motion,
            c.invalid_observations,
            c.stale_hold_cycles,
            c.setpoints_withheld,
            summary.setpoints_refused
        );
    }
    Ok(())
}
