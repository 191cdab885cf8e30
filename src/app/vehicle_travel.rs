//! How the configured vehicle flies between the rig's cameras: the trajectory limits
//! the loop plans with, the loop's travel time of every move between two cameras, and
//! handing those times to a candidate-scoring agent.

use crate::algo::agent::PoseDrlAgent;
use crate::algo::agent::config::Viewpoint;
use crate::algo::motion::{CameraTravel, OrbitLimits, TravelClock};
use crate::algo::rig::Rig;
use crate::app::config::{ControllerConfig, VehicleKind};

/// The trajectory limits the loop plans with: the configured axes, and for a drone both
/// angle rates capped so that the orbit speed (rates times radius) stays within
/// `max_speed_m_s` and no setpoint needs refusing.
pub fn orbit_limits(cfg: &ControllerConfig, rig: &Rig) -> OrbitLimits {
    let (lo, hi) = rig.elevation_range();
    let (mut azimuth, mut elevation) = (cfg.motion.azimuth, cfg.motion.elevation);
    if cfg.motion.vehicle == VehicleKind::Drone {
        let cap =
            0.95 * cfg.motion.max_speed_m_s / (cfg.motion.radius_m * std::f64::consts::SQRT_2);
        azimuth.max_velocity = azimuth.max_velocity.min(cap);
        elevation.max_velocity = elevation.max_velocity.min(cap);
    }
    OrbitLimits {
        azimuth,
        elevation,
        elevation_min: lo - 0.02,
        elevation_max: hi + 0.02,
    }
}

/// The control loop's travel times between `rig`'s cameras under `cfg`'s `[loop]` rate
/// and settle tolerance and `[motion]` limits.
///
/// Errors: a move between two cameras that the planner refuses or that never settles.
pub fn camera_travel(cfg: &ControllerConfig, rig: &Rig) -> anyhow::Result<CameraTravel> {
    let mut clock = TravelClock::new(
        orbit_limits(cfg, rig),
        1.0 / cfg.control.rate_hz,
        cfg.control.settle(),
    )?;
    CameraTravel::of_rig(rig, &mut clock).map_err(|(a, b)| {
        anyhow::anyhow!(
            "the {} cannot fly from rig camera {a} to camera {b} and settle with these limits",
            name(cfg.motion.vehicle)
        )
    })
}

/// Gives a candidate-scoring agent the travel times of `cfg`'s vehicle between
/// `rig`'s cameras (the angle head needs none).
///
/// Errors: a move the vehicle cannot fly and settle with `cfg`'s limits.
pub fn give_travel(
    agent: &mut PoseDrlAgent,
    cfg: &ControllerConfig,
    rig: &Rig,
) -> anyhow::Result<()> {
    if agent.config().viewpoint == Viewpoint::Candidates {
        let travel = camera_travel(cfg, rig)?;
        agent.set_travel(std::sync::Arc::new(travel));
    }
    Ok(())
}

/// The vehicle's name as `--vehicle` spells it.
pub fn name(v: VehicleKind) -> &'static str {
    match v {
        VehicleKind::Gimbal => "gimbal",
        VehicleKind::Drone => "drone",
    }
}
