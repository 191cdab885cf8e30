//! The vehicle `eval` and `train` fly between views (`--vehicle`, `--clock`, `--config`): its
//! controller config, checked, and the loop's travel times between the rig's cameras.

use crate::algo::rig::Rig;
use crate::app::config::{ControllerConfig, VehicleKind};
use crate::app::vehicle_travel::name;
use crate::sim::virtual_camera::{CameraConfig, ClockMode};
use crate::train::flight::Flight;
use anyhow::bail;
use std::path::PathBuf;

/// How the camera of `eval` moves between views.
#[derive(Debug, clap::Args)]
pub struct VehicleArgs {
    /// Fly the camera between views with this vehicle's planner, limits and settling,
    /// as the control loop does. Default: the camera teleports between views (the
    /// paper's setting; eval's `--scene` and `--store` runs fly the gimbal).
    #[arg(long, value_enum)]
    pub vehicle: Option<VehicleKind>,
    /// time-freeze: the scene waits while the camera travels; real-time: it moves on,
    /// and each active-view is scored against the truth at its last view.
    #[arg(long, value_enum, default_value_t = ClockMode::TimeFreeze)]
    pub clock: ClockMode,
    /// Controller config whose `[loop]` rate and settle tolerance and `[motion]` limits
    /// plan the moves; its `[motion] vehicle` must be `--vehicle`'s. Default: the
    /// built-in defaults (those of config/gimbal.toml and config/drone.toml).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

impl VehicleArgs {
    /// The controller config of `vehicle` (`--config`, or the defaults), checked: its
    /// settings, and for a drone its orbit against the geofence.
    pub fn controller_config(
        &self,
        vehicle: VehicleKind,
        rig: &Rig,
    ) -> anyhow::Result<ControllerConfig> {
        let mut cfg = match &self.config {
            Some(path) => {
                let cfg = ControllerConfig::load(path)?;
                if cfg.motion.vehicle != vehicle {
                    bail!(
                        "{}: [motion] vehicle = \"{}\", but --vehicle is {}",
                        path.display(),
                        name(cfg.motion.vehicle),
                        name(vehicle)
                    );
                }
                cfg
            }
            None => ControllerConfig::default(),
        };
        cfg.motion.vehicle = vehicle;
        cfg.validate()
            .map_err(|e| anyhow::anyhow!("eval --vehicle {}: {e}", name(vehicle)))?;
        if vehicle == VehicleKind::Drone {
            crate::app::flight::drone_orbit(&cfg, rig)?;
        }
        Ok(cfg)
    }

    /// The rig the camera sees the synthetic world from: for a drone its orbit cameras
    /// (at `[motion] radius_m` about the rig's centre, looking at it, as firmware-sim
    /// renders them: [`Rig::orbit_rig`]), else the rig itself.
    pub fn flown_rig(&self, rig: &Rig) -> anyhow::Result<Rig> {
        match self.vehicle {
            Some(VehicleKind::Drone) => {
                let cfg = self.controller_config(VehicleKind::Drone, rig)?;
                Ok(rig.orbit_rig(cfg.motion.radius_m * 1000.0)?)
            }
            _ => Ok(rig.clone()),
        }
    }

    /// The Table-1 evaluation's flight: `None` (teleport in frozen time) without
    /// `--vehicle`.
    pub fn flight(&self, rig: &Rig) -> anyhow::Result<Option<Flight>> {
        let Some(vehicle) = self.vehicle else {
            if self.clock == ClockMode::RealTime {
                bail!(
                    "--clock real-time needs --vehicle gimbal or drone: the scene moves on only while the camera travels"
                );
            }
            if self.config.is_some() {
                bail!("--config needs --vehicle: it sets the vehicle's limits");
            }
            return Ok(None);
        };
        let cfg = self.controller_config(vehicle, rig)?;
        if !cfg.control.snap_to_cameras {
            bail!(
                "[loop] snap_to_cameras = false: the evaluation's world serves only the rig's cameras, so the {} must fly to them (free viewpoints: `eval --scene` or `demo`)",
                name(vehicle)
            );
        }
        let flight = Flight::new(
            name(vehicle),
            self.clock,
            CameraConfig::default().fps,
            crate::app::vehicle_travel::camera_travel(&cfg, rig)?,
        );
        Ok(Some(match vehicle {
            VehicleKind::Drone => {
                let orbit = rig.orbit_rig(cfg.motion.radius_m * 1000.0)?;
                flight.seeing_from(orbit.cameras().to_vec())
            }
            VehicleKind::Gimbal => flight,
        }))
    }
}
