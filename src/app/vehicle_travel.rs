//! How the configured vehicle flies between the rig's cameras: the trajectory limits
//! the loop plans with, the loop's travel time of every move between two cameras, and
//! handing those times to a candidate-scoring agent.

use crate::algo::agent::PoseDrlAgent;
use crate::algo::agent::config::Viewpoint;
use crate::algo::motion::{CameraTravel, OrbitLimits, TravelClock};
use crate::algo::rig::Rig;
use crate::app::config::{ControllerConfig, VehicleKind};

/// The trajectory limits the loop plans with: the configured axes, and for a drone both
/// angle rates and both angle accelerations capped, so that the vehicle can fly and
/// track the trajectory. The orbit speed (rates times radius, both axes) stays within
/// 95 % of `max_speed_m_s`, so that no setpoint needs refusing; the tangential
/// acceleration (angle accelerations times radius, both axes) within two thirds of
/// `max_accel_m_s2`, leaving the rest to the centripetal part of flying on the sphere
/// (the tests check the whole acceleration on every move between the rig's cameras).
pub fn orbit_limits(cfg: &ControllerConfig, rig: &Rig) -> OrbitLimits {
    let (lo, hi) = rig.elevation_range();
    let (mut azimuth, mut elevation) = (cfg.motion.azimuth, cfg.motion.elevation);
    if cfg.motion.vehicle == VehicleKind::Drone {
        let per_axis = 1.0 / (cfg.motion.radius_m * std::f64::consts::SQRT_2);
        let speed = 0.95 * per_axis * cfg.motion.max_speed_m_s;
        let accel = 2.0 / 3.0 * per_axis * cfg.motion.max_accel_m_s2;
        for axis in [&mut azimuth, &mut elevation] {
            axis.max_velocity = axis.max_velocity.min(speed);
            axis.max_acceleration = axis.max_acceleration.min(accel);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::motion::{Orbit, OrbitPlanner};

    #[test]
    fn every_drone_move_between_rig_cameras_stays_within_its_speed_and_acceleration() {
        let mut cfg = ControllerConfig::default();
        cfg.motion.vehicle = VehicleKind::Drone;
        let rig = Rig::panoptic_hd();
        let limits = orbit_limits(&cfg, &rig);
        let orbit = Orbit::new([0.0, 0.0, -1.5], cfg.motion.radius_m).unwrap();
        let dt = 1.0 / cfg.control.rate_hz;
        let (mut top_speed, mut top_accel) = (0.0_f64, 0.0_f64);
        for from in 0..rig.len() {
            for to in (0..rig.len()).filter(|&to| to != from) {
                let mut planner = OrbitPlanner::new(limits, rig.angles(from)).unwrap();
                for _ in 0..2000 {
                    let (at, status) = planner.step_toward(rig.angles(to), dt);
                    let sp = orbit.setpoint(at.angles, at.rates, at.accelerations);
                    let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
                    top_speed = top_speed.max(norm(sp.velocity_ned));
                    top_accel = top_accel.max(norm(sp.acceleration_ned));
                    if status == crate::algo::motion::StepStatus::Finished {
                        break;
                    }
                }
            }
        }
        let m = &cfg.motion;
        assert!(top_speed <= m.max_speed_m_s, "{top_speed} m/s");
        assert!(top_accel <= m.max_accel_m_s2, "{top_accel} m/s²");
        // The caps leave little unused.
        assert!(top_accel > 0.8 * m.max_accel_m_s2, "{top_accel} m/s²");
    }
}
