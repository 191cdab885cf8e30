//! The sphere a drone flies on around the subject, in local NED: viewing angles and their
//! rates to a position, velocity, heading and gimbal pitch setpoint, and back.

use crate::algo::motion::angles::{Angles, wrap_angle};
use crate::algo::motion::ned_frame::{MM_PER_M, NedFrame};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Why an [`Orbit`] is invalid.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum OrbitError {
    /// A coordinate of the centre is NaN or infinite.
    #[error("orbit centre {centre_ned:?} (NED, m) is not finite")]
    NonFiniteCentre {
        /// The centre given (NED, m).
        centre_ned: [f64; 3],
    },
    /// The radius is not a finite number > 0.
    #[error("orbit radius {radius_m} m must be a finite number > 0")]
    Radius {
        /// The radius given (m).
        radius_m: f64,
    },
}

/// The sphere a drone flies on around the subject, in local NED (m).
///
/// Angles map to NED as the rig maps them to the world frame: the point at angles a is
/// centre + r (cos el cos az, -cos el sin az, -sin el), the NED image of the rig's
/// sphere point centre + r (cos el cos az, -sin el, cos el sin az) (world axes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Orbit {
    /// The subject centre, the centre of the orbit (NED, m).
    pub centre_ned: [f64; 3],
    /// Distance from the centre (m), > 0.
    pub radius_m: f64,
}

/// A setpoint for the drone and its gimbal.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DroneSetpoint {
    /// Position (NED, m).
    pub position_ned: [f64; 3],
    /// Velocity (NED, m/s).
    pub velocity_ned: [f64; 3],
    /// Acceleration (NED, m/s²): the feed-forward that lets the vehicle track the
    /// trajectory instead of lagging it.
    pub acceleration_ned: [f64; 3],
    /// Heading (rad, NED convention: 0 = north, +pi/2 = east), in (-pi, pi]; faces the
    /// subject centre.
    pub yaw: f64,
    /// Gimbal pitch relative to the horizon (rad, negative = looking down); keeps the
    /// subject centre on the optical axis.
    pub gimbal_pitch: f64,
}

impl Orbit {
    /// An orbit around `centre_ned` (m) at `radius_m` (m).
    ///
    /// Errors: a non-finite centre or a radius that is not finite and > 0.
    pub fn new(centre_ned: [f64; 3], radius_m: f64) -> Result<Self, OrbitError> {
        if !centre_ned.iter().all(|c| c.is_finite()) {
            return Err(OrbitError::NonFiniteCentre { centre_ned });
        }
        if !(radius_m.is_finite() && radius_m > 0.0) {
            return Err(OrbitError::Radius { radius_m });
        }
        Ok(Self {
            centre_ned,
            radius_m,
        })
    }

    /// The orbit of a world-frame sphere (centre and radius in mm, e.g. the rig's sphere)
    /// in the NED frame `frame`.
    pub fn from_sphere(
        frame: &NedFrame,
        centre_mm: &Vector3<f64>,
        radius_mm: f64,
    ) -> Result<Self, OrbitError> {
        Self::new(frame.world_to_ned(centre_mm), radius_mm / MM_PER_M)
    }

    /// The setpoint at angles `pos` (rad) moving at angle rates `vel` (rad/s) with angle
    /// accelerations `acc` (rad/s², both `[azimuth, elevation]`): position on the orbit,
    /// velocity and acceleration by the chain rule, yaw facing the centre (pi - azimuth,
    /// wrapped) and gimbal pitch -elevation.
    pub fn setpoint(&self, pos: Angles, vel: [f64; 2], acc: [f64; 2]) -> DroneSetpoint {
        let (se, ce) = pos.elevation.sin_cos();
        let (sa, ca) = pos.azimuth.sin_cos();
        let r = self.radius_m;
        let u = Vector3::new(ce * ca, -ce * sa, -se);
        let du_daz = Vector3::new(-ce * sa, -ce * ca, 0.0);
        let du_del = Vector3::new(-se * ca, se * sa, -ce);
        let d2u_daz2 = Vector3::new(-ce * ca, ce * sa, 0.0);
        let d2u_del2 = Vector3::new(-ce * ca, ce * sa, se);
        let d2u_dazdel = Vector3::new(se * sa, se * ca, 0.0);
        let p = Vector3::from(self.centre_ned) + u * r;
        let v = (du_daz * vel[0] + du_del * vel[1]) * r;
        let a = (du_daz * acc[0]
            + du_del * acc[1]
            + d2u_daz2 * (vel[0] * vel[0])
            + d2u_dazdel * (2.0 * vel[0] * vel[1])
            + d2u_del2 * (vel[1] * vel[1]))
            * r;
        DroneSetpoint {
            position_ned: p.into(),
            velocity_ned: v.into(),
            acceleration_ned: a.into(),
            yaw: wrap_angle(PI - pos.azimuth),
            gimbal_pitch: -pos.elevation,
        }
    }

    /// The angles (rad, azimuth in (-pi, pi]) and distance (m) of a NED point from the
    /// centre, the inverse of the position of [`Orbit::setpoint`].
    pub fn angles_of(&self, position_ned: [f64; 3]) -> (Angles, f64) {
        let d = Vector3::from(position_ned) - Vector3::from(self.centre_ned);
        let (n, e, down) = (d.x, d.y, d.z);
        let angles = Angles {
            azimuth: wrap_angle((-e).atan2(n)),
            elevation: (-down).atan2(n.hypot(e)),
        };
        (angles, d.norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::motion::geofence::check_speed;
    use crate::algo::motion::orbit_planner::OrbitPlanner;
    use crate::algo::motion::planner_io::{OrbitInput, OrbitOutput};
    use crate::algo::motion::test_fixtures::{EPS, angles, limits};
    use rand::prelude::*;
    use rand_chacha::ChaCha8Rng;

    fn random_orbit(rng: &mut ChaCha8Rng) -> Orbit {
        Orbit::new(
            [
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-2.0..0.0),
            ],
            rng.random_range(1.0..10.0),
        )
        .unwrap()
    }

    #[test]
    fn drone_setpoint_lies_on_the_orbit_faces_the_centre_and_centres_the_gimbal() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let sp = orbit.setpoint(a, [0.0; 2], [0.0; 2]);
            let p = Vector3::from(sp.position_ned);
            let to_centre = Vector3::from(orbit.centre_ned) - p;
            assert!((to_centre.norm() - orbit.radius_m).abs() < 1e-9);
            // Yaw: the heading (cos yaw, sin yaw) in (N, E) points at the centre.
            let heading = Vector3::new(sp.yaw.cos(), sp.yaw.sin(), 0.0);
            let horizontal = Vector3::new(to_centre.x, to_centre.y, 0.0);
            assert!((heading.dot(&horizontal) - horizontal.norm()).abs() < 1e-9);
            assert!(sp.yaw > -PI && sp.yaw <= PI);
            // Gimbal: the optical axis at (yaw, pitch) is the unit vector to the centre.
            let (sp_, cp) = sp.gimbal_pitch.sin_cos();
            let axis = Vector3::new(cp * sp.yaw.cos(), cp * sp.yaw.sin(), -sp_);
            assert!((axis - to_centre / orbit.radius_m).norm() < 1e-9);
            // Above the centre the camera looks down.
            if a.elevation > 0.0 {
                assert!(sp.gimbal_pitch < 0.0 && p.z < orbit.centre_ned[2]);
            }
        }
    }

    #[test]
    fn drone_setpoint_velocity_is_the_derivative_of_its_position() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let h = 1e-6;
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let rate = [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
            let at = |t: f64| {
                let b = angles(a.azimuth + rate[0] * t, a.elevation + rate[1] * t);
                Vector3::from(orbit.setpoint(b, rate, [0.0; 2]).position_ned)
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            let v = Vector3::from(orbit.setpoint(a, rate, [0.0; 2]).velocity_ned);
            assert!((fd - v).norm() < 1e-6 * (1.0 + v.norm()), "{fd} vs {v}");
        }
    }

    #[test]
    fn drone_setpoint_acceleration_is_the_derivative_of_its_velocity() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let h = 1e-5;
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let rate = [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
            let acc = [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)];
            // Angles and rates at time t along the motion of constant `acc`.
            let at = |t: f64| {
                let b = angles(
                    a.azimuth + rate[0] * t + 0.5 * acc[0] * t * t,
                    a.elevation + rate[1] * t + 0.5 * acc[1] * t * t,
                );
                let w = [rate[0] + acc[0] * t, rate[1] + acc[1] * t];
                Vector3::from(orbit.setpoint(b, w, acc).velocity_ned)
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            let got = Vector3::from(orbit.setpoint(a, rate, acc).acceleration_ned);
            assert!(
                (fd - got).norm() < 1e-5 * (1.0 + got.norm()),
                "{fd} vs {got}"
            );
        }
    }

    #[test]
    fn drone_position_follows_a_planned_trajectory_within_the_speed_bound() {
        let l = limits();
        let orbit = Orbit::new([0.0, 0.0, -1.0], 4.0).unwrap();
        let start = angles(3.0, 0.0);
        let mut planner = OrbitPlanner::new(l, start).unwrap();
        let mut out = OrbitOutput::at_rest(start);
        let input = OrbitInput {
            target: angles(-2.0, 1.0),
        };
        let bound = orbit.radius_m * l.azimuth.max_velocity.hypot(l.elevation.max_velocity);
        let mut prev = orbit.setpoint(out.position, out.velocity, out.acceleration);
        let dt = 0.001;
        loop {
            let s = planner.update(&input, dt, &mut out).unwrap();
            let sp = orbit.setpoint(out.position, out.velocity, out.acceleration);
            let fd = (Vector3::from(sp.position_ned) - Vector3::from(prev.position_ned)) / dt;
            let mean = (Vector3::from(sp.velocity_ned) + Vector3::from(prev.velocity_ned)) / 2.0;
            assert!((fd - mean).norm() < 1e-3, "{fd} {mean}");
            let fd_v = (Vector3::from(sp.velocity_ned) - Vector3::from(prev.velocity_ned)) / dt;
            let mean_a =
                (Vector3::from(sp.acceleration_ned) + Vector3::from(prev.acceleration_ned)) / 2.0;
            assert!((fd_v - mean_a).norm() < 1e-2, "{fd_v} {mean_a}");
            assert!(check_speed(&sp, bound * (1.0 + EPS)).is_ok());
            prev = sp;
            if s.finished {
                break;
            }
        }
    }

    #[test]
    fn angles_of_inverts_the_orbit_position() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for _ in 0..5000 {
            let orbit = random_orbit(&mut rng);
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let (b, r) = orbit.angles_of(orbit.setpoint(a, [0.0; 2], [0.0; 2]).position_ned);
            assert!(wrap_angle(b.azimuth - a.azimuth).abs() < 1e-9);
            assert!((b.elevation - a.elevation).abs() < 1e-9);
            assert!((r - orbit.radius_m).abs() < 1e-9);
        }
        let orbit = Orbit::new([0.0; 3], 1.0).unwrap();
        let (a, _) = orbit.angles_of([-1.0, 0.0, 0.0]);
        assert_eq!(a.azimuth, PI);
    }

    /// Copy of `Rig::point_on_sphere` (rig.rs): the sphere point at angles `a`, world mm.
    fn rig_point_on_sphere(centre_mm: &Vector3<f64>, radius_mm: f64, a: Angles) -> Vector3<f64> {
        let (se, ce) = a.elevation.sin_cos();
        let (sa, ca) = a.azimuth.sin_cos();
        centre_mm + Vector3::new(ce * ca, -se, ce * sa) * radius_mm
    }

    /// Copy of the rig's angle convention (`ViewAngles::of_direction`, rig.rs).
    fn rig_angles_of(d: &Vector3<f64>) -> Angles {
        angles(wrap_angle(d.z.atan2(d.x)), (-d.y).atan2(d.x.hypot(d.z)))
    }

    #[test]
    fn orbit_points_are_the_rig_sphere_points_in_ned() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for _ in 0..2000 {
            let centre_mm = Vector3::new(
                rng.random_range(-500.0..500.0),
                rng.random_range(-1500.0..-500.0),
                rng.random_range(-500.0..500.0),
            );
            let radius_mm = rng.random_range(1000.0..4000.0);
            let frame = NedFrame {
                origin_mm: Vector3::new(centre_mm.x, rng.random_range(0.0..300.0), centre_mm.z),
            };
            let orbit = Orbit::from_sphere(&frame, &centre_mm, radius_mm).unwrap();
            let a = angles(rng.random_range(-PI..=PI), rng.random_range(-1.5..1.5));
            let rig_p = rig_point_on_sphere(&centre_mm, radius_mm, a);
            let ned = orbit.setpoint(a, [0.0; 2], [0.0; 2]).position_ned;
            let p = Vector3::from(ned);
            assert!((p - Vector3::from(frame.world_to_ned(&rig_p))).norm() < 1e-9);
            assert!((frame.ned_to_world(ned) - rig_p).norm() < 1e-6);
            let back = rig_angles_of(&(frame.ned_to_world(ned) - centre_mm));
            assert!(wrap_angle(back.azimuth - a.azimuth).abs() < 1e-9);
            assert!((back.elevation - a.elevation).abs() < 1e-9);
        }
    }

    #[test]
    fn orbit_rejects_bad_centre_and_radius() {
        assert!(matches!(
            Orbit::new([0.0, f64::NAN, 0.0], 1.0),
            Err(OrbitError::NonFiniteCentre { .. })
        ));
        for r in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = Orbit::new([0.0; 3], r).unwrap_err();
            assert!(matches!(e, OrbitError::Radius { .. }), "{e}");
        }
    }
}
