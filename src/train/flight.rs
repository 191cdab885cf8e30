//! How the offline environment's camera moves between views: the control loop's
//! travel time between rig cameras ([`CameraTravel`]), and whether the scene waits
//! meanwhile (time-freeze) or moves on (real time).

use crate::algo::motion::CameraTravel;
use crate::algo::rig::Camera;
use crate::sim::virtual_camera::ClockMode;
use std::sync::Arc;

/// The camera's flight between views in the offline environment.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Flight {
    /// The vehicle flown, for reports (`gimbal`, `drone`).
    pub vehicle: String,
    /// Time-freeze: the scene waits while the camera travels; real time: it moves on.
    pub clock: ClockMode,
    /// The camera's frame rate, Hz: in real time a view is the first frame captured
    /// once the camera settled, and frame k shows the scene k / fps seconds after the
    /// sequence's first view.
    pub fps: f64,
    /// Mean travel between two different rig cameras, s.
    pub mean_move_s: f64,
    /// Travel time between every pair of rig cameras.
    #[serde(skip)]
    pub travel: Arc<CameraTravel>,
    /// The cameras the vehicle sees the world from at each rig camera's angles, when
    /// they are not the rig's own (a drone's orbit cameras, [`Rig::orbit_rig`]).
    ///
    /// [`Rig::orbit_rig`]: crate::algo::rig::Rig::orbit_rig
    #[serde(skip)]
    pub cameras: Option<Arc<Vec<Camera>>>,
}

impl Flight {
    /// A flight of `vehicle` with `travel` between rig cameras.
    pub fn new(vehicle: &str, clock: ClockMode, fps: f64, travel: CameraTravel) -> Self {
        Self {
            vehicle: vehicle.to_string(),
            clock,
            fps,
            mean_move_s: travel.mean_move_s(),
            travel: Arc::new(travel),
            cameras: None,
        }
    }

    /// This flight seeing the world from `cameras`, one per rig camera.
    pub fn seeing_from(mut self, cameras: Vec<Camera>) -> Self {
        self.cameras = Some(Arc::new(cameras));
        self
    }

    /// Whether the scene moves on while the camera travels.
    pub fn real_time(&self) -> bool {
        self.clock == ClockMode::RealTime
    }

    /// The frame of the view taken after flying `travel_s` from a view at `frame`: the
    /// first frame captured at or after the camera settled (always a later frame).
    pub fn frame_after(&self, frame: u64, travel_s: f64) -> u64 {
        let settled = (frame as f64 / self.fps + travel_s) * self.fps;
        ((settled - 1e-6).ceil() as u64).max(frame + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_after_travel_is_the_first_frame_at_or_after_settling() {
        let rig = crate::algo::rig::Rig::panoptic_hd();
        let settle = crate::algo::motion::Settle {
            angle_rad: 0.01,
            rate_rad_s: 0.02,
        };
        let axis = crate::algo::motion::AxisLimits {
            max_velocity: 1.0,
            max_acceleration: 2.0,
            max_jerk: 10.0,
        };
        let (lo, hi) = rig.elevation_range();
        let limits = crate::algo::motion::OrbitLimits {
            azimuth: axis,
            elevation: axis,
            elevation_min: lo - 0.02,
            elevation_max: hi + 0.02,
        };
        let mut clock = crate::algo::motion::TravelClock::new(limits, 0.01, settle).unwrap();
        let travel = CameraTravel::of_rig(&rig, &mut clock).unwrap();
        let f = Flight::new("gimbal", ClockMode::RealTime, 30.0, travel);
        assert!(f.real_time());
        assert_eq!(f.frame_after(10, 0.01), 11);
        assert_eq!(f.frame_after(10, 1.0), 40);
        assert_eq!(f.frame_after(10, 1.01), 41);
        assert!(f.mean_move_s > 0.5, "{}", f.mean_move_s);
    }
}
