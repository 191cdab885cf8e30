//! Camera rig geometry: pinhole cameras with the Panoptic/OpenCV distortion model, the
//! sphere fitted to the camera centres, viewing angles on that sphere, the nearest
//! camera to a point or to angles, and the 9 x 5 angle canvas binning of Pose-DRL.
//!
//! Units and axes: millimetres in the Panoptic world frame, where y points DOWN. Angles
//! are measured in an up-is-up frame around the sphere centre (see [`ViewAngles`]).
//!
//! ```
//! use active_pose::algo::rig::Rig;
//!
//! let rig = Rig::panoptic_hd();
//! assert_eq!(rig.len(), 31);
//! let a = rig.angles(7);
//! assert_eq!(rig.nearest_camera(a), 7);
//! ```

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};
use serde::Serialize;
use std::f64::consts::PI;

/// Number of azimuth bins of the angle and rig canvases (columns).
pub const CANVAS_AZIMUTH_BINS: usize = 9;

/// Number of elevation bins of the angle and rig canvases (rows).
pub const CANVAS_ELEVATION_BINS: usize = 5;

/// Minimum camera depth (mm) for a point to be in front of the camera.
const MIN_DEPTH_MM: f64 = 1e-6;

/// Relative singular value below which the sphere fit is called degenerate.
const SPHERE_CONDITION: f64 = 1e-9;

/// Why a rig or a sphere could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// Fewer than 4 cameras were given to [`Rig::from_cameras`].
    #[error("a rig needs at least 4 cameras, got {found}")]
    TooFewCameras {
        /// How many cameras were given.
        found: usize,
    },
    /// The calibration has fewer than 4 cameras of the requested type.
    #[error(
        "{found} camera(s) of type \"{kind}\" (a rig needs at least 4); types available: {available}"
    )]
    TooFewCamerasOfType {
        /// The requested camera type.
        kind: String,
        /// How many cameras of that type there are.
        found: usize,
        /// The types in the calibration with their counts, e.g. `hd (31), vga (479)`.
        available: String,
    },
    /// Fewer than 4 points were given to [`Sphere::fit`].
    #[error("a sphere fit needs at least 4 points, got {found}")]
    TooFewPoints {
        /// How many points were given.
        found: usize,
    },
    /// A point of the sphere fit (a camera centre) is not finite.
    #[error("point {index} of the sphere fit is not finite")]
    NonFinitePoint {
        /// Index of the point.
        index: usize,
    },
    /// The points do not determine one sphere (all on a plane, a line or one point).
    #[error("the points do not determine a sphere (they lie on a plane or a line)")]
    DegenerateSphere,
}

/// A calibrated pinhole camera in millimetres, world frame of the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Camera name, e.g. `00_03`.
    pub name: String,
    /// Panel number (Panoptic: 0 for the HD cameras).
    pub panel: u32,
    /// Node number within the panel.
    pub node: u32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Intrinsic matrix (pixels), upper triangular with last row (0, 0, 1).
    pub k: Matrix3<f64>,
    /// Distortion coefficients, OpenCV order k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
    /// Rotation world -> camera (rows: camera x right, y down, z forward in world axes).
    pub r: Matrix3<f64>,
    /// Translation world -> camera in mm: `p_cam = R p_world + t`.
    pub t_mm: Vector3<f64>,
    /// Camera centre in world mm: `-R^T t`.
    pub centre_mm: Vector3<f64>,
}

impl Camera {
    /// A world point (mm) in camera coordinates (mm; x right, y down, z forward).
    pub fn to_camera(&self, p_world_mm: &Vector3<f64>) -> Vector3<f64> {
        self.r * p_world_mm + self.t_mm
    }

    /// Pixel coordinates of a world point (mm) with the Panoptic/OpenCV distortion model
    /// (radial k1, k2, k3; tangential p1, p2).
    ///
    /// None when the point is behind the camera (depth <= 1e-6 mm), or so far off the
    /// optical axis that the radial polynomial is no longer increasing there: past that
    /// radius the model folds points far outside the field of view back into the image.
    pub fn project(&self, p_world_mm: &Vector3<f64>) -> Option<Vector2<f64>> {
        let pc = self.to_camera(p_world_mm);
        if pc.z.is_nan() || pc.z <= MIN_DEPTH_MM {
            return None;
        }
        let (x, y) = (pc.x / pc.z, pc.y / pc.z);
        let r2 = x * x + y * y;
        let [k1, k2, p1, p2, k3] = self.dist;
        if !radial_increasing_up_to(k1, k2, k3, r2) {
            return None;
        }
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let k = &self.k;
        Some(Vector2::new(
            k[(0, 0)] * xd + k[(0, 1)] * yd + k[(0, 2)],
            k[(1, 1)] * yd + k[(1, 2)],
        ))
    }

    /// Whether a pixel position lies inside the image: 0 <= x < width, 0 <= y < height.
    pub fn in_image(&self, px: &Vector2<f64>) -> bool {
        (0.0..f64::from(self.width)).contains(&px.x)
            && (0.0..f64::from(self.height)).contains(&px.y)
    }

    /// The viewing direction as a world unit vector (third row of R).
    pub fn optical_axis(&self) -> Vector3<f64> {
        self.r.row(2).transpose()
    }

    /// A free camera at `centre_mm` looking at `target_mm`, with the lens (K, distortion,
    /// image size) of `intrinsics_from`. Its image y axis points along world "down"
    /// (`-up_world`, projected perpendicular to the view direction), x = y × z, so it is
    /// a right-handed OpenCV camera: x right, y down, z forward. Panel and node are the
    /// template's (the physical camera whose lens it borrows).
    ///
    /// Degenerate inputs still give a valid rotation: when `target_mm` is (almost) at
    /// `centre_mm` the camera looks along `-up_world` (or world +y when `up_world` is
    /// zero too); when the view direction is parallel to `up_world` (or `up_world` is
    /// zero), "down" is taken from the world axis least aligned with the view direction.
    /// Inputs must be finite.
    pub fn look_at(
        name: &str,
        centre_mm: Vector3<f64>,
        target_mm: Vector3<f64>,
        up_world: Vector3<f64>,
        intrinsics_from: &Camera,
    ) -> Camera {
        let down_hint = -up_world;
        let forward = target_mm - centre_mm;
        let z = forward
            .try_normalize(1e-9)
            .or_else(|| down_hint.try_normalize(1e-12))
            .unwrap_or_else(Vector3::y);
        let y = orthogonal_part(&down_hint, &z).unwrap_or_else(|| {
            // |z . axis| <= 1/sqrt(3): the orthogonal part has norm >= sqrt(2/3).
            let axis = least_aligned_axis(&z);
            (axis - z * z.dot(&axis)).normalize()
        });
        let x = y.cross(&z);
        let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Camera {
            name: name.to_string(),
            panel: intrinsics_from.panel,
            node: intrinsics_from.node,
            width: intrinsics_from.width,
            height: intrinsics_from.height,
            k: intrinsics_from.k,
            dist: intrinsics_from.dist,
            r,
            t_mm: -(r * centre_mm),
            centre_mm,
        }
    }
}

/// Whether r ↦ r (1 + k1 r² + k2 r⁴ + k3 r⁶) is increasing on [0, sqrt(s_max)], i.e.
/// g(s) = 1 + 3 k1 s + 5 k2 s² + 7 k3 s³ > 0 on [0, s_max]. g(0) = 1, so it is enough
/// to check s_max and the critical points of g inside (0, s_max).
fn radial_increasing_up_to(k1: f64, k2: f64, k3: f64, s_max: f64) -> bool {
    let g = |s: f64| 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3));
    if !s_max.is_finite() || g(s_max) <= 0.0 {
        return false;
    }
    // g'(s) = 3 k1 + 10 k2 s + 21 k3 s².
    let (a, b, c) = (21.0 * k3, 10.0 * k2, 3.0 * k1);
    let mut critical = [f64::NAN; 2];
    if a.abs() < 1e-300 {
        if b.abs() >= 1e-300 {
            critical[0] = -c / b;
        }
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc >= 0.0 {
            let sq = disc.sqrt();
            critical = [(-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)];
        }
    }
    critical
        .iter()
        .filter(|s| **s > 0.0 && **s < s_max)
        .all(|&s| g(s) > 0.0)
}

/// The component of `v` orthogonal to the unit vector `z`, normalised, if not ~zero.
fn orthogonal_part(v: &Vector3<f64>, z: &Vector3<f64>) -> Option<Vector3<f64>> {
    let n = v.norm();
    if n.is_nan() || n <= 0.0 {
        return None;
    }
    (v - z * z.dot(v)).try_normalize(1e-6 * n)
}

/// The world axis (x, y or z) least aligned with `v`.
fn least_aligned_axis(v: &Vector3<f64>) -> Vector3<f64> {
    let a = v.abs();
    if a.x <= a.y && a.x <= a.z {
        Vector3::x()
    } else if a.y <= a.z {
        Vector3::y()
    } else {
        Vector3::z()
    }
}

/// A sphere in world mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Sphere {
    /// Centre (mm, world frame).
    pub centre_mm: Vector3<f64>,
    /// Radius (mm).
    pub radius_mm: f64,
}

impl Sphere {
    /// Least-squares sphere through points (mm): the algebraic linear fit
    /// |p|² = 2 c·p + d solved by SVD (on points centred at their mean, for
    /// conditioning), then radius = mean distance of the points to c.
    ///
    /// Errors: fewer than 4 points, a non-finite point, or points that do not determine
    /// a sphere (coplanar, collinear, coincident).
    pub fn fit(points: &[Vector3<f64>]) -> Result<Sphere, RigError> {
        if points.len() < 4 {
            return Err(RigError::TooFewPoints {
                found: points.len(),
            });
        }
        if let Some(index) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(RigError::NonFinitePoint { index });
        }
        let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
        let scale = points.iter().map(|p| (p - mean).norm()).fold(0.0, f64::max);
        if scale.is_nan() || scale <= 0.0 {
            return Err(RigError::DegenerateSphere);
        }
        // Unknowns in scaled, centred coordinates q = (p - mean) / scale.
        let n = points.len();
        let mut a = DMatrix::zeros(n, 4);
        let mut b = DVector::zeros(n);
        for (i, p) in points.iter().enumerate() {
            let q = (p - mean) / scale;
            a[(i, 0)] = 2.0 * q.x;
            a[(i, 1)] = 2.0 * q.y;
            a[(i, 2)] = 2.0 * q.z;
            a[(i, 3)] = 1.0;
            b[i] = q.norm_squared();
        }
        let svd = a.svd(true, true);
        let max = svd.singular_values.max();
        let smallest = svd.singular_values.min();
        if smallest.is_nan() || smallest <= SPHERE_CONDITION * max {
            return Err(RigError::DegenerateSphere);
        }
        let x = svd
            .solve(&b, SPHERE_CONDITION * max)
            .map_err(|_| RigError::DegenerateSphere)?;
        let centre_mm = mean + Vector3::new(x[0], x[1], x[2]) * scale;
        let radius_mm = points.iter().map(|p| (p - centre_mm).norm()).sum::<f64>() / n as f64;
        if !centre_mm.iter().all(|v| v.is_finite()) || !radius_mm.is_finite() {
            return Err(RigError::DegenerateSphere);
        }
        Ok(Sphere {
            centre_mm,
            radius_mm,
        })
    }
}

/// Viewing angles of a point around the rig's sphere centre, in radians, in an
/// up-is-up frame (world up is -y, as Panoptic's y points down).
///
/// With d = point - centre: azimuth = atan2(d.z, d.x) in (-pi, pi];
/// elevation = atan2(-d.y, sqrt(d.x² + d.z²)) in [-pi/2, pi/2], positive above the centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ViewAngles {
    /// Azimuth (rad) around the vertical axis, in (-pi, pi].
    pub azimuth: f64,
    /// Elevation (rad) above the horizontal plane through the sphere centre.
    pub elevation: f64,
}

impl ViewAngles {
    /// The angles of a direction `d` (from the sphere centre, world axes).
    fn of_direction(d: &Vector3<f64>) -> Self {
        let mut azimuth = d.z.atan2(d.x);
        if azimuth <= -PI {
            azimuth = PI;
        }
        Self {
            azimuth,
            elevation: (-d.y).atan2(d.x.hypot(d.z)),
        }
    }
}

/// A rig of calibrated cameras with the sphere fitted to their centres.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    cameras: Vec<Camera>,
    sphere: Sphere,
    angles: Vec<ViewAngles>,
    elevation_min: f64,
    elevation_max: f64,
}

impl Rig {
    /// A rig of the given cameras (at least 4, centres not coplanar).
    pub fn from_cameras(cameras: Vec<Camera>) -> Result<Rig, RigError> {
        if cameras.len() < 4 {
            return Err(RigError::TooFewCameras {
                found: cameras.len(),
            });
        }
        let centres: Vec<Vector3<f64>> = cameras.iter().map(|c| c.centre_mm).collect();
        let sphere = Sphere::fit(&centres)?;
        let angles: Vec<ViewAngles> = centres
            .iter()
            .map(|c| ViewAngles::of_direction(&(c - sphere.centre_mm)))
            .collect();
        let elevation_min = angles
            .iter()
            .map(|a| a.elevation)
            .fold(f64::INFINITY, f64::min);
        let elevation_max = angles
            .iter()
            .map(|a| a.elevation)
            .fold(f64::NEG_INFINITY, f64::max);
        Ok(Rig {
            cameras,
            sphere,
            angles,
            elevation_min,
            elevation_max,
        })
    }

    /// The cameras, in the order given.
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// Number of cameras.
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    /// Always false: a rig has at least 4 cameras.
    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// The sphere fitted to the camera centres.
    pub fn sphere(&self) -> &Sphere {
        &self.sphere
    }

    /// The viewing angles of camera `i`'s centre. Panics if `i >= len()`.
    pub fn angles(&self, i: usize) -> ViewAngles {
        self.angles[i]
    }

    /// The viewing angles of a world point (mm) around the sphere centre.
    pub fn angles_of(&self, p_world_mm: &Vector3<f64>) -> ViewAngles {
        ViewAngles::of_direction(&(p_world_mm - self.sphere.centre_mm))
    }

    /// The point of the sphere at the given angles (world mm).
    pub fn point_on_sphere(&self, a: ViewAngles) -> Vector3<f64> {
        let (se, ce) = a.elevation.sin_cos();
        let (sa, ca) = a.azimuth.sin_cos();
        self.sphere.centre_mm + Vector3::new(ce * ca, -se, ce * sa) * self.sphere.radius_mm
    }

    /// Index of the camera whose centre is nearest (Euclidean) to a world point (mm);
    /// the first on ties; 0 for a non-finite point.
    pub fn nearest_camera_to_point(&self, p_world_mm: &Vector3<f64>) -> usize {
        let mut best = (0, f64::INFINITY);
        for (i, c) in self.cameras.iter().enumerate() {
            let d = (c.centre_mm - p_world_mm).norm_squared();
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    /// Index of the camera nearest to the sphere point at the given angles (Pose-DRL's
    /// mapping of a chosen viewpoint to a rig camera).
    pub fn nearest_camera(&self, a: ViewAngles) -> usize {
        self.nearest_camera_to_point(&self.point_on_sphere(a))
    }

    /// The rig a camera orbiting the sphere centre at `radius_mm` sees from, as a drone
    /// does: at each camera's angles, a camera `radius_mm` from the centre looking at it
    /// with camera 0's lens (firmware-sim renders a drone's camera so). Same order and
    /// names; the same angles up to rounding.
    ///
    /// Errors: a radius that is not finite and > 0 (the centres do not span a sphere).
    pub fn orbit_rig(&self, radius_mm: f64) -> Result<Rig, RigError> {
        let centre = self.sphere.centre_mm;
        let up = Vector3::new(0.0, -1.0, 0.0);
        let template = &self.cameras[0];
        let cameras = self
            .cameras
            .iter()
            .zip(&self.angles)
            .map(|(c, &a)| {
                let (se, ce) = a.elevation.sin_cos();
                let (sa, ca) = a.azimuth.sin_cos();
                let at = centre + Vector3::new(ce * ca, -se, ce * sa) * radius_mm;
                Camera::look_at(&c.name, at, centre, up, template)
            })
            .collect();
        Rig::from_cameras(cameras)
    }

    /// The lowest and highest camera elevation (rad).
    pub fn elevation_range(&self) -> (f64, f64) {
        (self.elevation_min, self.elevation_max)
    }

    /// The midpoint of the elevation range (rad): the origin of Pose-DRL's elevation
    /// action.
    pub fn mean_elevation(&self) -> f64 {
        0.5 * (self.elevation_min + self.elevation_max)
    }

    /// Half the elevation span (rad): Pose-DRL's bound kappa on the elevation action.
    pub fn kappa(&self) -> f64 {
        0.5 * (self.elevation_max - self.elevation_min)
    }

    /// The canvas bin of some angles as `(row, column)` = `(elevation bin, azimuth bin)`,
    /// so that `canvas[row][column]` indexes a `[[_; CANVAS_AZIMUTH_BINS];
    /// CANVAS_ELEVATION_BINS]` canvas. Azimuth bins are uniform over [-pi, pi), wrapped
    /// (pi falls in bin 0); elevation bins are uniform over the rig's elevation range,
    /// clamped to the first and last bin. A NaN angle falls in bin 0.
    pub fn canvas_bin(&self, a: ViewAngles) -> (usize, usize) {
        let width = 2.0 * PI / CANVAS_AZIMUTH_BINS as f64;
        let column =
            (((a.azimuth + PI).rem_euclid(2.0 * PI) / width) as usize).min(CANVAS_AZIMUTH_BINS - 1);
        let span = self.elevation_max - self.elevation_min;
        let row = if span > 0.0 {
            let x = (a.elevation - self.elevation_min) / span * CANVAS_ELEVATION_BINS as f64;
            (x.max(0.0) as usize).min(CANVAS_ELEVATION_BINS - 1)
        } else {
            0
        };
        (row, column)
    }

    /// Number of rig cameras in each canvas bin, `[elevation][azimuth]`.
    pub fn canvas_counts(&self) -> [[u32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS] {
        let mut counts = [[0u32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS];
        for a in &self.angles {
            let (row, column) = self.canvas_bin(*a);
            counts[row][column] += 1;
        }
        counts
    }

    /// The rig canvas of Pose-DRL: [`Rig::canvas_counts`] divided by its maximum, so the
    /// fullest bin is 1.
    pub fn rig_canvas(&self) -> [[f32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS] {
        let counts = self.canvas_counts();
        let max = counts.iter().flatten().copied().max().unwrap_or(0).max(1) as f32;
        counts.map(|row| row.map(|n| n as f32 / max))
    }

    /// A serialisable summary of the rig (for the `rig` subcommand and reports).
    pub fn summary(&self) -> RigSummary {
        let c = self.sphere.centre_mm;
        RigSummary {
            camera_count: self.len(),
            sphere_centre_mm: [c.x, c.y, c.z],
            sphere_centre_cm: [c.x / 10.0, c.y / 10.0, c.z / 10.0],
            sphere_radius_mm: self.sphere.radius_mm,
            elevation_min_deg: self.elevation_min.to_degrees(),
            elevation_max_deg: self.elevation_max.to_degrees(),
            kappa_deg: self.kappa().to_degrees(),
            cameras: self
                .cameras
                .iter()
                .zip(&self.angles)
                .map(|(cam, a)| CameraSummary {
                    name: cam.name.clone(),
                    panel: cam.panel,
                    node: cam.node,
                    azimuth_deg: a.azimuth.to_degrees(),
                    elevation_deg: a.elevation.to_degrees(),
                    centre_mm: [cam.centre_mm.x, cam.centre_mm.y, cam.centre_mm.z],
                    distance_to_sphere_centre_mm: (cam.centre_mm - c).norm(),
                })
                .collect(),
            canvas_counts: self.canvas_counts(),
        }
    }
}

/// A serialisable summary of a [`Rig`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RigSummary {
    /// Number of cameras.
    pub camera_count: usize,
    /// Sphere centre, world mm.
    pub sphere_centre_mm: [f64; 3],
    /// Sphere centre, world cm (the unit of Panoptic files).
    pub sphere_centre_cm: [f64; 3],
    /// Sphere radius, mm.
    pub sphere_radius_mm: f64,
    /// Lowest camera elevation, degrees.
    pub elevation_min_deg: f64,
    /// Highest camera elevation, degrees.
    pub elevation_max_deg: f64,
    /// Half the elevation span, degrees.
    pub kappa_deg: f64,
    /// Per camera, in rig order.
    pub cameras: Vec<CameraSummary>,
    /// Cameras per canvas bin, `[elevation][azimuth]` (see [`Rig::canvas_bin`]).
    pub canvas_counts: [[u32; CANVAS_AZIMUTH_BINS]; CANVAS_ELEVATION_BINS],
}

/// One camera of a [`RigSummary`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CameraSummary {
    /// Camera name.
    pub name: String,
    /// Panel number.
    pub panel: u32,
    /// Node number.
    pub node: u32,
    /// Azimuth of the centre, degrees.
    pub azimuth_deg: f64,
    /// Elevation of the centre, degrees.
    pub elevation_deg: f64,
    /// Camera centre, world mm.
    pub centre_mm: [f64; 3],
    /// Distance of the centre to the sphere centre, mm.
    pub distance_to_sphere_centre_mm: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at `centre` looking at the origin, 1000 px focal length, 1000 x 800.
    fn template() -> Camera {
        let mut k = Matrix3::identity();
        k[(0, 0)] = 1000.0;
        k[(1, 1)] = 1000.0;
        k[(0, 2)] = 500.0;
        k[(1, 2)] = 400.0;
        let r = Matrix3::identity();
        Camera {
            name: "t".into(),
            panel: 1,
            node: 2,
            width: 1000,
            height: 800,
            k,
            dist: [0.0; 5],
            r,
            t_mm: Vector3::zeros(),
            centre_mm: Vector3::zeros(),
        }
    }

    fn ring_rig() -> Rig {
        // Cameras on a sphere of radius 3000 around (0, -1000, 0): 3 rings at
        // elevations -10, 20, 50 degrees, 6 cameras each.
        let centre = Vector3::new(0.0, -1000.0, 0.0);
        let mut cams = Vec::new();
        for (ring, elev) in [-10.0f64, 20.0, 50.0].iter().enumerate() {
            for i in 0..6 {
                let az = (i as f64 * 60.0 + ring as f64 * 20.0 - 170.0).to_radians();
                let e = elev.to_radians();
                let p = centre
                    + Vector3::new(e.cos() * az.cos(), -e.sin(), e.cos() * az.sin()) * 3000.0;
                cams.push(Camera::look_at(
                    &format!("{ring}_{i}"),
                    p,
                    centre,
                    -Vector3::y(),
                    &template(),
                ));
            }
        }
        Rig::from_cameras(cams).unwrap()
    }

    #[test]
    fn an_orbit_rig_looks_at_the_centre_from_the_cameras_angles_at_its_radius() {
        let rig = Rig::panoptic_hd();
        let orbit = rig.orbit_rig(2750.0).unwrap();
        assert_eq!(orbit.len(), rig.len());
        let c = rig.sphere().centre_mm;
        assert!((orbit.sphere().centre_mm - c).norm() < 1e-6);
        assert!((orbit.sphere().radius_mm - 2750.0).abs() < 1e-6);
        for i in 0..rig.len() {
            let (a, b) = (rig.angles(i), orbit.angles(i));
            assert!(
                (a.azimuth - b.azimuth).abs() < 1e-9 && (a.elevation - b.elevation).abs() < 1e-9
            );
            let cam = &orbit.cameras()[i];
            assert_eq!(cam.name, rig.cameras()[i].name);
            assert_eq!(cam.k, rig.cameras()[0].k);
            assert!(((cam.centre_mm - c).norm() - 2750.0).abs() < 1e-6);
            // The centre is on the optical axis.
            let px = cam.project(&c).expect("in front of the camera");
            let principal = Vector2::new(cam.k[(0, 2)], cam.k[(1, 2)]);
            assert!(
                (px - principal).norm() < 1.0,
                "camera {i}: {px} against {principal}"
            );
        }
        assert!(rig.orbit_rig(0.0).is_err());
        assert!(rig.orbit_rig(f64::NAN).is_err());
    }

    #[test]
    fn sphere_fit_recovers_centre_and_radius() {
        let c = Vector3::new(20.0, -1355.0, 3.0);
        let pts: Vec<_> = (0..50)
            .map(|i| {
                let a = i as f64 * 0.7;
                let e = (i as f64 * 0.31).sin();
                c + Vector3::new(e.cos() * a.cos(), e.sin(), e.cos() * a.sin()) * 2750.0
            })
            .collect();
        let s = Sphere::fit(&pts).unwrap();
        assert!((s.centre_mm - c).norm() < 1e-6, "{:?}", s.centre_mm);
        assert!((s.radius_mm - 2750.0).abs() < 1e-6);
    }

    #[test]
    fn sphere_fit_rejects_few_coplanar_or_non_finite_points() {
        let square = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(-1.0, 0.0, 0.0),
            Vector3::new(0.0, -1.0, 0.0),
        ];
        assert!(matches!(
            Sphere::fit(&square[..3]),
            Err(RigError::TooFewPoints { found: 3 })
        ));
        assert!(matches!(
            Sphere::fit(&square),
            Err(RigError::DegenerateSphere)
        ));
        assert!(matches!(
            Sphere::fit(&[Vector3::zeros(); 5]),
            Err(RigError::DegenerateSphere)
        ));
        let mut bad = square.to_vec();
        bad.push(Vector3::new(f64::NAN, 0.0, 1.0));
        assert!(matches!(
            Sphere::fit(&bad),
            Err(RigError::NonFinitePoint { index: 4 })
        ));
    }

    #[test]
    fn angles_follow_the_up_is_up_convention() {
        let rig = ring_rig();
        let c = rig.sphere().centre_mm;
        let above = rig.angles_of(&(c - Vector3::new(1.0, 1.0, 0.0)));
        assert!((above.elevation - PI / 4.0).abs() < 1e-9 && (above.azimuth - PI).abs() < 1e-9);
        let side = rig.angles_of(&(c + Vector3::new(0.0, 0.0, 5.0)));
        assert!((side.azimuth - PI / 2.0).abs() < 1e-9 && side.elevation.abs() < 1e-9);
        let back = rig.angles_of(&(c + Vector3::new(-1.0, 0.0, -0.0)));
        assert_eq!(back.azimuth, PI);
    }

    #[test]
    fn point_on_sphere_inverts_angles_of() {
        let rig = ring_rig();
        for i in 0..40 {
            let a = ViewAngles {
                azimuth: -3.0 + i as f64 * 0.15,
                elevation: -1.2 + i as f64 * 0.06,
            };
            let p = rig.point_on_sphere(a);
            let back = rig.angles_of(&p);
            assert!(
                (back.azimuth - a.azimuth).abs() < 1e-9
                    && (back.elevation - a.elevation).abs() < 1e-9
            );
            assert!(((p - rig.sphere().centre_mm).norm() - rig.sphere().radius_mm).abs() < 1e-6);
        }
    }

    #[test]
    fn rig_elevation_range_and_kappa() {
        let rig = ring_rig();
        let (lo, hi) = rig.elevation_range();
        assert!((lo.to_degrees() + 10.0).abs() < 1e-6 && (hi.to_degrees() - 50.0).abs() < 1e-6);
        assert!((rig.mean_elevation().to_degrees() - 20.0).abs() < 1e-6);
        assert!((rig.kappa().to_degrees() - 30.0).abs() < 1e-6);
        assert!((rig.sphere().radius_mm - 3000.0).abs() < 1e-6);
    }

    #[test]
    fn nearest_camera_round_trips_for_every_rig_camera() {
        let rig = ring_rig();
        for i in 0..rig.len() {
            assert_eq!(rig.nearest_camera(rig.angles(i)), i);
            assert_eq!(rig.nearest_camera_to_point(&rig.cameras()[i].centre_mm), i);
        }
        assert_eq!(rig.nearest_camera_to_point(&Vector3::repeat(f64::NAN)), 0);
    }

    #[test]
    fn canvas_bins_wrap_azimuth_and_clamp_elevation() {
        let rig = ring_rig();
        let (lo, hi) = rig.elevation_range();
        let at = |azimuth, elevation| rig.canvas_bin(ViewAngles { azimuth, elevation });
        assert_eq!(at(-PI, lo), (0, 0));
        assert_eq!(at(PI, hi), (4, 0));
        assert_eq!(at(PI - 1e-9, hi + 1.0), (4, 8));
        assert_eq!(at(0.0, lo - 1.0), (0, 4));
        assert_eq!(at(3.0 * PI, 0.5 * (lo + hi)), (2, 0));
        assert_eq!(at(f64::NAN, f64::NAN), (0, 0));
    }

    #[test]
    fn rig_canvas_counts_every_camera_and_peaks_at_one() {
        let rig = ring_rig();
        let counts = rig.canvas_counts();
        assert_eq!(counts.iter().flatten().sum::<u32>() as usize, rig.len());
        let canvas = rig.rig_canvas();
        let max = canvas.iter().flatten().copied().fold(0.0f32, f32::max);
        assert_eq!(max, 1.0);
        // Rings at -10, 20, 50 degrees over [-10, 50]: rows 0, 2, 4.
        for (row, expect) in [(0, 6), (1, 0), (2, 6), (3, 0), (4, 6)] {
            assert_eq!(counts[row].iter().sum::<u32>(), expect, "row {row}");
        }
    }

    #[test]
    fn look_at_builds_a_right_handed_camera_facing_the_target() {
        let t = template();
        let centre = Vector3::new(3000.0, -2000.0, 1000.0);
        let target = Vector3::new(0.0, -1000.0, 0.0);
        let cam = Camera::look_at("free", centre, target, -Vector3::y(), &t);
        assert!((cam.r * cam.r.transpose() - Matrix3::identity()).amax() < 1e-12);
        assert!((cam.r.determinant() - 1.0).abs() < 1e-12);
        assert!((cam.centre_mm - centre).norm() < 1e-9);
        assert!((-(cam.r.transpose() * cam.t_mm) - centre).norm() < 1e-9);
        let px = cam.project(&target).unwrap();
        assert!((px - Vector2::new(500.0, 400.0)).norm() < 1e-9);
        // A point above the target (world -y) appears higher in the image (smaller v).
        let up = cam.project(&(target - Vector3::y() * 100.0)).unwrap();
        assert!(up.y < px.y);
        // The image x axis is right: a point to the camera's right, right = y x z... the
        // camera x axis, lands at a larger u.
        let right = cam
            .project(&(target + cam.r.row(0).transpose() * 100.0))
            .unwrap();
        assert!(right.x > px.x);
        assert_eq!((cam.panel, cam.node, cam.width), (1, 2, 1000));
    }

    #[test]
    fn look_at_handles_degenerate_directions() {
        let t = template();
        let c = Vector3::new(0.0, -3000.0, 0.0);
        for (target, up) in [
            (Vector3::zeros(), -Vector3::y()),
            (c, -Vector3::y()),
            (c, Vector3::zeros()),
            (Vector3::new(1.0, 2.0, 3.0), Vector3::zeros()),
        ] {
            let cam = Camera::look_at("d", c, target, up, &t);
            assert!(
                (cam.r * cam.r.transpose() - Matrix3::identity()).amax() < 1e-9,
                "{target:?} {up:?}"
            );
            assert!((cam.r.determinant() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn project_applies_opencv_distortion_and_rejects_points_behind() {
        let mut cam = template();
        cam.dist = [0.1, 0.01, 0.001, 0.002, 0.0001];
        let p = Vector3::new(200.0, -100.0, 1000.0);
        let (x, y) = (0.2, -0.1);
        let r2: f64 = x * x + y * y;
        let radial = 1.0 + 0.1 * r2 + 0.01 * r2 * r2 + 0.0001 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * 0.001 * x * y + 0.002 * (r2 + 2.0 * x * x);
        let yd = y * radial + 0.001 * (r2 + 2.0 * y * y) + 2.0 * 0.002 * x * y;
        let px = cam.project(&p).unwrap();
        assert!((px - Vector2::new(1000.0 * xd + 500.0, 1000.0 * yd + 400.0)).norm() < 1e-9);
        assert!(cam.project(&Vector3::new(0.0, 0.0, -5.0)).is_none());
        assert!(cam.project(&Vector3::new(0.0, 0.0, 0.0)).is_none());
        assert!(cam.project(&Vector3::repeat(f64::NAN)).is_none());
    }

    #[test]
    fn project_refuses_points_where_the_distortion_folds_back() {
        let mut cam = template();
        // k1 < 0: r (1 + k1 r²) stops increasing at r² = -1 / (3 k1) = 1.
        cam.dist = [-1.0 / 3.0, 0.0, 0.0, 0.0, 0.0];
        assert!(cam.project(&Vector3::new(900.0, 0.0, 1000.0)).is_some());
        assert!(cam.project(&Vector3::new(1100.0, 0.0, 1000.0)).is_none());
        // With a k3 < 0 tail the check finds the turn too.
        assert!(radial_increasing_up_to(-0.286, 0.183, -0.048, 0.45));
        assert!(!radial_increasing_up_to(-0.286, 0.183, -0.048, 100.0));
        // Monotonic models accept any radius.
        assert!(radial_increasing_up_to(0.0, 0.0, 0.0, 1e6));
        assert!(radial_increasing_up_to(-0.222, 0.199, 0.0238, 1e3));
    }

    #[test]
    fn in_image_is_half_open() {
        let cam = template();
        assert!(cam.in_image(&Vector2::new(0.0, 0.0)));
        assert!(cam.in_image(&Vector2::new(999.9, 799.9)));
        assert!(!cam.in_image(&Vector2::new(1000.0, 10.0)));
        assert!(!cam.in_image(&Vector2::new(10.0, -0.1)));
        assert!(!cam.in_image(&Vector2::new(f64::NAN, 10.0)));
    }

    #[test]
    fn optical_axis_is_the_third_row_of_r() {
        let cam = Camera::look_at(
            "a",
            Vector3::new(0.0, 0.0, -10.0),
            Vector3::zeros(),
            -Vector3::y(),
            &template(),
        );
        assert!((cam.optical_axis() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn built_in_rig_is_the_31_hd_cameras_of_160906_band1() {
        let rig = Rig::panoptic_hd();
        assert_eq!(rig.len(), 31);
        assert!(!rig.is_empty());
        assert_eq!(rig.cameras()[0].name, "00_00");
        assert_eq!(rig.cameras()[30].name, "00_30");
        assert!((rig.sphere().radius_mm - 2750.0).abs() < 50.0);
        let s = rig.summary();
        assert_eq!(s.camera_count, 31);
        assert_eq!(s.cameras.len(), 31);
        assert_eq!(s.canvas_counts.iter().flatten().sum::<u32>(), 31);
        assert!(serde_json::to_string(&s).unwrap().contains("\"00_17\""));
    }
}
