//! `firmware-sim`: the hardware-in-the-loop world of active-pose. It plays the vehicle
//! over MAVLink 2 like a PX4 autopilot with a gimbal manager and device: an orbital
//! pan-tilt rig (`kind = "gimbal"`) or a multicopter with a camera gimbal
//! (`kind = "drone"`), and records every setpoint it receives, flagging those that break
//! the vehicle's limits or geofence.
//!
//! Layers: `main` (CLI, signals, files) -> `sim` (the loop) -> `transport` (UDP) and
//! `firmware` (MAVLink behaviour) -> `gimbal`, `multicopter`, `axis`, `record` (pure).
//! The virtual camera plugs in through [`vehicle::pose::CameraSink`] (see `sim.rs`).

mod config;
mod firmware;
mod io;
mod sim;
mod vehicle;

use active_pose::platform::clock::ScaledClock;
use clap::Parser;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The vehicle half of the active-pose hardware-in-the-loop world: a PX4-like
/// autopilot with a gimbal (orbital rig or drone) over MAVLink 2 on UDP.
///
/// It answers any ground station: HEARTBEAT from the autopilot (component 1) and the
/// gimbal (154), COMMAND_ACK, requested messages, gimbal protocol v2, PX4 offboard with
/// its failsafe. On SIGINT or SIGTERM it stops, writes the record (--record) and prints
/// a one-line summary on stderr.
#[derive(Debug, Parser)]
#[command(name = "firmware-sim", version)]
struct Cli {
    /// The vehicle's TOML config (config/sim-gimbal.toml or config/sim-drone.toml).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,

    /// Simulated seconds per wall-clock second, in (0, 1000]. The controller must run
    /// with the same scale.
    #[arg(long, value_name = "X", default_value_t = 1.0)]
    time_scale: f64,

    /// Overrides [mavlink] endpoint: udpin:ADDR:PORT (listen) or udpout:HOST:PORT.
    #[arg(long, value_name = "ENDPOINT")]
    endpoint: Option<String>,

    /// Overrides [mavlink] signing: off, sign (sign what we send, reject badly signed
    /// frames) or require (also reject unsigned frames).
    #[arg(long, value_enum, value_name = "MODE")]
    signing: Option<active_pose::io::mavlink::signing::SigningMode>,

    /// Overrides [mavlink] signing_key: the key file (64 hex digits or
    /// passphrase:TEXT, owner-only permissions).
    #[arg(long, value_name = "FILE")]
    signing_key: Option<PathBuf>,

    /// Writes every setpoint received, with its violations, as JSON to FILE on exit.
    #[arg(long, value_name = "FILE.json")]
    record: Option<PathBuf>,

    /// Turns the virtual camera on: publishes observations and ground truth on the
    /// iceoryx2 services `<PREFIX>/...` (the controller's [transport] prefix).
    #[arg(long, value_name = "PREFIX")]
    prefix: Option<String>,

    /// Scene kind of the synthetic world the camera shows.
    #[arg(long, value_enum, default_value_t = active_pose::sim::world::SceneKind::Mafia)]
    scene: active_pose::sim::world::SceneKind,

    /// Seed stream of the scene.
    #[arg(long, value_enum, default_value_t = active_pose::sim::world::Split::Test)]
    split: active_pose::sim::world::Split,

    /// Scene index in the seed stream.
    #[arg(long, default_value_t = 0)]
    seed: u32,

    /// Time-freeze (the scene waits while the camera moves) or real time.
    #[arg(long, value_enum, default_value_t = active_pose::sim::virtual_camera::ClockMode::TimeFreeze)]
    clock: active_pose::sim::virtual_camera::ClockMode,

    /// The camera's frame rate, frames per second of simulated time, in (0, 1000]. The
    /// camera free-runs on its own frame clock; a rate that divides the controller's
    /// loop rate (25 or 50 for 100 Hz) keeps every frame at one phase of the loop's
    /// deadlines, which the controller then locks to.
    #[arg(long, value_name = "FPS", default_value_t = 30.0, value_parser = parse_fps)]
    fps: f64,

    /// SCHED_FIFO priority of the simulation thread (vehicle and camera), 1..=99, or 0
    /// for the normal scheduler. Hardware is not slowed by the host's other work; a
    /// priority keeps the simulated vehicle and camera on time on a busy host. A
    /// refusal (no CAP_SYS_NICE / rtprio limit) is reported, not fatal.
    #[arg(long, value_name = "N", default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
    realtime_priority: u8,

    /// Replays this Panoptic replay store (the directory with store.toml) instead of
    /// the synthetic world: the stored view of the physical camera nearest to the
    /// vehicle's camera pose, and the store's ground truth.
    #[arg(long, value_name = "DIR")]
    store: Option<PathBuf>,

    /// World config (TOML) with the simulated estimator's parameters.
    #[arg(long, value_name = "FILE")]
    world_config: Option<PathBuf>,

    /// Panoptic calibration JSON whose cameras shoot the synthetic world (default: the
    /// built-in 31 HD cameras); the controller must fly the same rig.
    #[arg(long, value_name = "FILE", conflicts_with = "store")]
    calibration: Option<PathBuf>,

    /// Camera type of --calibration (the JSON `type`: hd, vga, ...).
    #[arg(long = "type", value_name = "TYPE", default_value = "hd")]
    camera_type: String,

    /// A Panoptic `hdPose3d_stage1_coco19` directory: the synthetic world's people
    /// follow these recorded skeletons (forward, then backward, in a loop).
    #[arg(long, value_name = "DIR", conflicts_with = "store")]
    skeletons: Option<PathBuf>,
}

/// The summary written into the record.
#[derive(Serialize)]
struct Summary<'a> {
    config: &'a std::path::Path,
    kind: config::VehicleKind,
    endpoint: &'a str,
    time_scale: f64,
    run: sim::LoopStats,
    firmware: firmware::FirmwareCounters,
    transport: io::transport::TransportCounters,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // iceoryx2 logs to stderr on its own; keep only its errors.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    match simulate(&cli) {
        Ok(code) | Err(code) => code,
    }
}

/// The whole run, step by step. `Err` is the exit code of the step that failed (its
/// error already printed); `Ok` the exit code after the summary.
fn simulate(cli: &Cli) -> Result<ExitCode, ExitCode> {
    let cfg = load_config(cli)?;
    let signing = load_signing(&cfg)?;
    let clock =
        ScaledClock::new(cli.time_scale).map_err(|e| fail(2, &format!("--time-scale: {e}")))?;
    let mut transport = open_transport(&cfg, signing.as_ref())?;
    let stop = stop_on_signal()?;
    announce(cli, &cfg, &transport);
    let priority = cli.realtime_priority;
    if priority > 0 {
        if active_pose::platform::clock::set_realtime_priority(priority) {
            eprintln!("firmware-sim: SCHED_FIFO priority {priority}");
        } else {
            eprintln!("firmware-sim: SCHED_FIFO priority {priority} refused: normal scheduler");
        }
    }
    let (firmware, stats, frames) = match &cli.prefix {
        None => {
            let (f, s) = sim::run(
                &cfg,
                &clock,
                &mut transport,
                &mut vehicle::pose::NoCamera,
                &stop,
            );
            (f, s, None)
        }
        Some(prefix) => {
            let mut cam = start_camera(cli, prefix, clock)?;
            // The camera's sample pool (tens of 3.6 MB observations) resident from the
            // start, not slot by slot as the publisher first uses each.
            active_pose::platform::clock::lock_memory();
            let (f, s) = sim::run(&cfg, &clock, &mut transport, &mut cam, &stop);
            (f, s, Some(cam.counters()))
        }
    };
    Ok(report(cli, &cfg, &firmware, stats, frames, &transport))
}

/// The config file with the command line's overrides, validated again after each.
fn load_config(cli: &Cli) -> Result<config::SimConfig, ExitCode> {
    let mut cfg = config::SimConfig::load(&cli.config).map_err(|e| fail(2, &e))?;
    if let Some(endpoint) = &cli.endpoint {
        cfg.mavlink.endpoint.clone_from(endpoint);
        if let Err(e) = cfg.validate(&cli.config) {
            return Err(fail(2, &format!("--endpoint: {e}")));
        }
    }
    if cli.signing.is_some() || cli.signing_key.is_some() {
        if let Some(mode) = cli.signing {
            cfg.mavlink.signing = mode;
        }
        if let Some(key) = &cli.signing_key {
            cfg.mavlink.signing_key = Some(key.clone());
        }
        if let Err(e) = cfg.validate(&cli.config) {
            return Err(fail(2, &format!("--signing/--signing-key: {e}")));
        }
    }
    Ok(cfg)
}

/// The signing key and settings (none when signing is off).
fn load_signing(
    cfg: &config::SimConfig,
) -> Result<Option<active_pose::io::mavlink::signing::SigningSettings>, ExitCode> {
    active_pose::io::mavlink::signing::SigningSettings::load(
        cfg.mavlink.signing,
        cfg.mavlink
            .signing_key
            .as_deref()
            .unwrap_or(std::path::Path::new("")),
        cfg.mavlink.signing_link_id,
    )
    .map_err(|e| {
        fail(
            2,
            &format!(
                "[mavlink] signing = {:?}: {e}",
                cfg.mavlink.signing.as_str()
            ),
        )
    })
}

/// The UDP socket of `[mavlink] endpoint`, signing with `signing`.
fn open_transport(
    cfg: &config::SimConfig,
    signing: Option<&active_pose::io::mavlink::signing::SigningSettings>,
) -> Result<io::transport::UdpTransport, ExitCode> {
    let m = &cfg.mavlink;
    match io::transport::UdpTransport::open(&m.endpoint, m.system_id, m.max_peers) {
        Ok(t) => Ok(t.with_signing(signing)),
        Err(e) => Err(fail(1, &e)),
    }
}

/// The flag SIGINT and SIGTERM set to stop the run.
fn stop_on_signal() -> Result<Arc<AtomicBool>, ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed)) {
            return Err(fail(
                1,
                &format!("installing the SIGINT/SIGTERM handler: {e}"),
            ));
        }
    }
    Ok(stop)
}

/// Says on stderr what is simulated, where, and how.
fn announce(cli: &Cli, cfg: &config::SimConfig, transport: &io::transport::UdpTransport) {
    let m = &cfg.mavlink;
    let bound = transport
        .local_addr()
        .map_or_else(|_| "?".to_string(), |a| a.to_string());
    let kind = match cfg.vehicle.kind {
        config::VehicleKind::Gimbal => "gimbal rig",
        config::VehicleKind::Drone => "drone",
    };
    eprintln!(
        "firmware-sim: {kind}, system {}, on {} (bound {bound}), time scale {}, signing {}",
        m.system_id,
        m.endpoint,
        cli.time_scale,
        m.signing.as_str()
    );
}

/// The virtual camera publishing under `prefix`: the replay store of `--store`, or the
/// synthetic scene of `--scene`, `--split` and `--seed` (its people following
/// `--skeletons`, if given).
fn start_camera(
    cli: &Cli,
    prefix: &str,
    clock: ScaledClock,
) -> Result<io::camera::CameraPublisher, ExitCode> {
    let world = match &cli.world_config {
        Some(p) => active_pose::app::config::WorldConfig::load(p).map_err(|e| fail(2, &e))?,
        None => active_pose::app::config::WorldConfig::default(),
    };
    let camera_cfg = active_pose::sim::virtual_camera::CameraConfig {
        mode: cli.clock,
        fps: cli.fps,
        ..Default::default()
    };
    let source = match &cli.store {
        Some(dir) => match active_pose::io::replay_store::ReplayStore::open(dir) {
            Ok(store) => {
                active_pose::sim::virtual_camera::VirtualCamera::replay(store, &camera_cfg)
            }
            Err(e) => return Err(fail(2, &e)),
        },
        None => {
            let rig = active_pose::app::rig::load_rig(cli.calibration.as_deref(), &cli.camera_type)
                .map_err(|e| fail(2, &format!("{e:#}")))?;
            let mut scene =
                active_pose::sim::world::Scene::generate(cli.scene, cli.split, cli.seed, &rig);
            if let Some(dir) = &cli.skeletons {
                let rec = active_pose::sim::world::Recording::load(dir)
                    .map_err(|e| fail(2, &format!("--skeletons {}: {e}", dir.display())))?;
                scene = scene.with_recording(std::sync::Arc::new(rec));
            }
            let estimator = active_pose::sim::world::Estimator::new(&scene, world.estimator);
            active_pose::sim::virtual_camera::VirtualCamera::new(rig, scene, estimator, &camera_cfg)
        }
    };
    io::camera::CameraPublisher::new(prefix, source, &camera_cfg, clock).map_err(|e| fail(1, &e))
}

/// Prints the one-line summary on stderr and writes the record (`--record`); the exit
/// code is a failure if the record could not be written.
fn report(
    cli: &Cli,
    cfg: &config::SimConfig,
    firmware: &firmware::Firmware,
    stats: sim::LoopStats,
    frames: Option<io::camera::CameraCounters>,
    transport: &io::transport::UdpTransport,
) -> ExitCode {
    let totals = firmware.recorder().totals();
    let mut line = format!(
        "firmware-sim: {} setpoints received ({} obeyed, {} ignored), {} violations, {:.1} s simulated",
        totals.setpoints, totals.obeyed, totals.ignored, totals.violations, stats.sim_time_s
    );
    if let Some(c) = frames {
        line.push_str(&format!(
            "; camera: {} frames, {} dropped, {} time-freezes",
            c.frames, c.dropped, c.advances
        ));
    }
    if cfg.mavlink.signing != active_pose::io::mavlink::signing::SigningMode::Off {
        let r = transport.counters().signature_rejects;
        line.push_str(&format!(
            "; signing {}: rejected {} unsigned, {} bad signature, {} stale timestamp",
            cfg.mavlink.signing.as_str(),
            r.unsigned,
            r.bad_signature,
            r.stale_timestamp
        ));
    }
    let mut code = ExitCode::SUCCESS;
    if let Some(path) = &cli.record {
        let summary = Summary {
            config: &cli.config,
            kind: cfg.vehicle.kind,
            endpoint: &cfg.mavlink.endpoint,
            time_scale: cli.time_scale,
            run: stats,
            firmware: firmware.counters(),
            transport: transport.counters(),
        };
        match firmware.recorder().write_json(path, &summary) {
            Ok(()) => line.push_str(&format!("; record {}", path.display())),
            Err(e) => {
                line.push_str(&format!("; {e}"));
                code = ExitCode::FAILURE;
            }
        }
    }
    eprintln!("{line}");
    code
}

/// `--fps`: a frame rate in (0, 1000].
fn parse_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && v <= 1000.0 => Ok(v),
        _ => Err(format!("{s}: expected frames per second in (0, 1000]")),
    }
}

fn fail(code: u8, error: &dyn std::fmt::Display) -> ExitCode {
    eprintln!("firmware-sim: {error}");
    ExitCode::from(code)
}
