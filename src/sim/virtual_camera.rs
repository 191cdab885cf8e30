//! The virtual camera: turns the simulated camera pose into the [`Observation`] a real
//! perception stack would publish for that frame, from the synthetic world.
//!
//! A pose within `snap_rad` of a rig camera (as an orbital rig settled on a target is)
//! is served as that physical camera, exactly as the Panoptic replay serves the nearest
//! real camera; any other pose is rendered as a free camera.
//!
//! Two clock modes (docs/world.md): in time-freeze mode the scene shows one instant until
//! [`VirtualCamera::advance`] moves it to the next time-freeze (the controller has
//! finished an active-view); in real-time mode the scene moves on with the clock, so
//! travel time costs accuracy.

use crate::algo::rig::{Camera, Rig, ViewAngles};
use crate::algo::skeleton::MAX_PEOPLE;
use crate::io::replay_store::ReplayStore;
use crate::msg::{FREE_CAMERA, GroundTruth, Observation};
use crate::sim::world::body::Body;
use crate::sim::world::estimator::ViewEstimate;
use crate::sim::world::features::{Crop, render, render_uninit};
use crate::sim::world::{Estimator, Scene};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use std::mem::MaybeUninit;

/// How scene time relates to the clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockMode {
    /// The scene waits while the camera moves (the paper's setting).
    TimeFreeze,
    /// The scene moves on in real time.
    RealTime,
}

/// Where the camera is, as the vehicle simulation reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraPose {
    /// Orbital rig: the camera at these angles on the rig sphere, looking at its centre.
    Orbit(ViewAngles),
    /// Free camera: centre (world, mm) and the point it looks at (world, mm).
    Free {
        /// Camera centre, mm.
        centre_mm: Vector3<f64>,
        /// Point on the optical axis, mm.
        target_mm: Vector3<f64>,
    },
}

/// Virtual camera settings (the `[camera]` table of the simulator config).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Time-freeze (the paper's setting) or real time.
    pub mode: ClockMode,
    /// Scene time of the first time-freeze, s.
    pub start_s: f64,
    /// Scene time between consecutive time-freezes, s (Pose-DRL: 2 fps, 0.5 s).
    pub freeze_spacing_s: f64,
    /// Camera frame rate, frames per second of clock time.
    pub fps: f64,
    /// A pose within this angle of a rig camera is served as that camera, rad.
    pub snap_rad: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            mode: ClockMode::TimeFreeze,
            start_s: 1.0,
            freeze_spacing_s: 0.5,
            fps: 30.0,
            snap_rad: 0.02,
        }
    }
}

/// What the camera shows.
enum Source {
    /// The synthetic world: any pose, rig camera or free.
    Synthetic {
        scene: Box<Scene>,
        estimator: Box<Estimator>,
    },
    /// A Panoptic replay store: the stored view of the physical camera nearest to the pose.
    Replay(Box<ReplayStore>),
}

/// The virtual camera over one synthetic scene or one replay store.
pub struct VirtualCamera {
    rig: Rig,
    source: Source,
    mode: ClockMode,
    start_s: f64,
    freeze_spacing_s: f64,
    fps: f64,
    snap_rad: f64,
    freeze: u64,
    origin_ns: Option<u64>,
    sequence: u64,
    bodies: Vec<Body>,
    estimates: [ViewEstimate; MAX_PEOPLE],
}

/// A feature map's place in a sample, as values that may not be initialised.
///
/// # Safety
/// `map` must point into a live, exclusively borrowed observation, and nothing else
/// may use that map while the slice lives.
unsafe fn map_slot<'a>(map: *mut [f32; crate::msg::MAP_LEN]) -> &'a mut [MaybeUninit<f32>] {
    // SAFETY: the caller's; MaybeUninit<f32> has f32's layout.
    unsafe { std::slice::from_raw_parts_mut(map.cast::<MaybeUninit<f32>>(), crate::msg::MAP_LEN) }
}

/// Draws one map into `out`, or zeroes it if it cannot be drawn (never for a detected
/// person's crop or the whole image).
fn draw_or_clear(
    camera: &Camera,
    estimates: &[ViewEstimate],
    crop: Crop,
    out: &mut [MaybeUninit<f32>],
) {
    if render_uninit(camera, estimates, crop, &mut *out).is_err() {
        for v in out.iter_mut() {
            v.write(0.0);
        }
    }
}

impl VirtualCamera {
    /// A camera over `scene` seen through `estimator`, with `cfg`'s clock mode, frame
    /// rate and snap tolerance.
    pub fn new(rig: Rig, scene: Scene, estimator: Estimator, cfg: &CameraConfig) -> Self {
        Self::with_source(
            rig,
            Source::Synthetic {
                scene: Box::new(scene),
                estimator: Box::new(estimator),
            },
            cfg,
        )
    }

    /// A camera replaying `store` (its rig is the store's calibration): every pose is
    /// served the stored view of the nearest physical camera, time-freeze k shows the
    /// store's frame k (the last one past the end), and real time runs from the first
    /// frame's time.
    pub fn replay(store: ReplayStore, cfg: &CameraConfig) -> Self {
        let mut cfg = cfg.clone();
        cfg.start_s = store.time_s(0);
        Self::with_source(store.rig().clone(), Source::Replay(Box::new(store)), &cfg)
    }

    fn with_source(rig: Rig, source: Source, cfg: &CameraConfig) -> Self {
        Self {
            rig,
            source,
            mode: cfg.mode,
            start_s: cfg.start_s,
            freeze_spacing_s: cfg.freeze_spacing_s,
            fps: cfg.fps,
            snap_rad: cfg.snap_rad,
            freeze: 0,
            origin_ns: None,
            sequence: 0,
            bodies: Vec::with_capacity(MAX_PEOPLE),
            estimates: [ViewEstimate::missed(); MAX_PEOPLE],
        }
    }

    /// The rig the camera snaps to.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// Moves a time-freeze replay to its next instant; returns whether it did (never in
    /// real-time mode).
    pub fn advance(&mut self) -> bool {
        if self.mode == ClockMode::TimeFreeze {
            self.freeze += 1;
        }
        self.mode == ClockMode::TimeFreeze
    }

    /// Scene frame number and scene time (s) at clock time `now_ns`.
    pub fn scene_time(&mut self, now_ns: u64) -> (u64, f64) {
        if let Source::Replay(store) = &self.source {
            let f = match self.mode {
                ClockMode::TimeFreeze => self.freeze as usize,
                ClockMode::RealTime => {
                    let origin = *self.origin_ns.get_or_insert(now_ns);
                    store.frame_at(self.start_s + now_ns.saturating_sub(origin) as f64 * 1e-9)
                }
            };
            let f = f.min(store.len() - 1);
            return (f as u64, store.time_s(f));
        }
        match self.mode {
            ClockMode::TimeFreeze => (
                self.freeze,
                self.start_s + self.freeze as f64 * self.freeze_spacing_s,
            ),
            ClockMode::RealTime => {
                let origin = *self.origin_ns.get_or_insert(now_ns);
                let t = now_ns.saturating_sub(origin) as f64 * 1e-9;
                ((t * self.fps).floor() as u64, self.start_s + t)
            }
        }
    }

    /// The physical camera for a pose: a rig camera if the pose is within the snap
    /// tolerance of one, else a free camera.
    fn camera_for(&self, pose: &CameraPose) -> (i32, Camera) {
        let template = &self.rig.cameras()[0];
        let up = Vector3::new(0.0, -1.0, 0.0);
        match *pose {
            CameraPose::Orbit(a) => {
                let i = self.rig.nearest_camera(a);
                let c = self.rig.angles(i);
                let d_az = (a.azimuth - c.azimuth + std::f64::consts::PI)
                    .rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                if d_az.abs() <= self.snap_rad && (a.elevation - c.elevation).abs() <= self.snap_rad
                {
                    (i as i32, self.rig.cameras()[i].clone())
                } else {
                    let centre = self.rig.point_on_sphere(a);
                    (
                        FREE_CAMERA,
                        Camera::look_at("free", centre, self.rig.sphere().centre_mm, up, template),
                    )
                }
            }
            CameraPose::Free {
                centre_mm,
                target_mm,
            } => (
                FREE_CAMERA,
                Camera::look_at("free", centre_mm, target_mm, up, template),
            ),
        }
    }

    /// Renders the frame captured at `capture_ns` from `pose` into `out` (initialised
    /// with [`Observation::init_in_place`]); `publish_ns` is stamped by the caller.
    pub fn render(&mut self, pose: &CameraPose, capture_ns: u64, out: &mut Observation) {
        let (frame, t) = self.scene_time(capture_ns);
        let (index, camera) = match &self.source {
            Source::Replay(store) => {
                let nearest = match *pose {
                    CameraPose::Orbit(a) => self.rig.nearest_camera(a),
                    CameraPose::Free { centre_mm, .. } => {
                        self.rig.nearest_camera_to_point(&centre_mm)
                    }
                };
                let i = store.served_camera(nearest);
                (i as i32, self.rig.cameras()[i].clone())
            }
            Source::Synthetic { .. } => self.camera_for(pose),
        };
        out.sequence = self.sequence;
        self.sequence += 1;
        out.frame = frame;
        out.capture_ns = capture_ns;
        out.publish_ns = capture_ns;
        self.stamp_camera(index, &camera, out);
        let (scene, estimator) = match &self.source {
            Source::Replay(store) => {
                store.fill(frame as usize, index as usize, out);
                return;
            }
            Source::Synthetic { scene, estimator } => (scene, estimator),
        };
        scene.bodies_at(t, &mut self.bodies);
        let n = self.bodies.len().min(MAX_PEOPLE);
        for p in 0..n {
            self.estimates[p] = estimator.estimate(&camera, &self.bodies, p, t, &scene.ground);
        }
        // Detections in scene order, skipping missed people (a detector does not know
        // who it missed); crop maps follow the detections.
        let k = self.write_detections(n, out);
        let detected = (0..n).filter(|&p| self.estimates[p].detected);
        for (slot, p) in detected.enumerate() {
            // The map buffers have the right length by construction.
            let _ = render(
                &camera,
                &self.estimates[..n],
                Crop::Person(p),
                &mut out.crop_maps[slot],
            );
        }
        out.people = k as u32;
        let _ = render(
            &camera,
            &self.estimates[..n],
            Crop::WholeImage,
            &mut out.image_map,
        );
    }

    /// Renders the frame captured at `capture_ns` from `pose` into `slot` (a loaned
    /// sample, initialised or not), as [`Self::render`] does into an initialised
    /// observation, but writing each feature map once: the maps of the detections and
    /// of the whole image are drawn into the slot, the unused crop maps zeroed, and
    /// only then the rest of the message initialised. `publish_ns` is stamped by the
    /// caller.
    pub fn render_in_place<'a>(
        &mut self,
        pose: &CameraPose,
        capture_ns: u64,
        slot: &'a mut MaybeUninit<Observation>,
    ) -> &'a mut Observation {
        if !matches!(self.source, Source::Synthetic { .. }) {
            let out = Observation::init_in_place(slot);
            self.render(pose, capture_ns, out);
            return out;
        }
        let (frame, t) = self.scene_time(capture_ns);
        let (index, camera) = self.camera_for(pose);
        let Source::Synthetic { scene, estimator } = &self.source else {
            unreachable!("a synthetic source, checked above");
        };
        scene.bodies_at(t, &mut self.bodies);
        let n = self.bodies.len().min(MAX_PEOPLE);
        for p in 0..n {
            self.estimates[p] = estimator.estimate(&camera, &self.bodies, p, t, &scene.ground);
        }
        let obs = slot.as_mut_ptr();
        let estimates = &self.estimates[..n];
        let mut k = 0;
        for p in (0..n).filter(|&p| estimates[p].detected) {
            // SAFETY: a place inside the exclusively borrowed slot, written only here.
            let map = unsafe { map_slot(&raw mut (*obs).crop_maps[k]) };
            draw_or_clear(&camera, estimates, Crop::Person(p), map);
            k += 1;
        }
        for j in k..MAX_PEOPLE {
            // SAFETY: as above.
            let map = unsafe { map_slot(&raw mut (*obs).crop_maps[j]) };
            for v in map.iter_mut() {
                v.write(0.0);
            }
        }
        // SAFETY: as above.
        let map = unsafe { map_slot(&raw mut (*obs).image_map) };
        draw_or_clear(&camera, estimates, Crop::WholeImage, map);
        // SAFETY: every map was written above.
        let out = unsafe { Observation::init_header_in_place(slot) };
        out.sequence = self.sequence;
        self.sequence += 1;
        out.frame = frame;
        out.capture_ns = capture_ns;
        out.publish_ns = capture_ns;
        self.stamp_camera(index, &camera, out);
        out.people = self.write_detections(n, out) as u32;
        out
    }

    /// Writes the detected people's detections (in scene order) into `out`; returns
    /// how many.
    fn write_detections(&self, n: usize, out: &mut Observation) -> usize {
        let mut k = 0;
        for e in self.estimates[..n].iter().filter(|e| e.detected) {
            let d = &mut out.detections[k];
            d.bbox = e.bbox;
            d.confidence = e.confidence;
            d.joint_confidence = e.joint_confidence;
            d.occluded = e.occluded;
            d.truncated = e.truncated;
            d.feature = e.feature;
            for (dst, src) in d.pose_mm.iter_mut().zip(e.pose.joints.iter()) {
                *dst = [src.x, src.y, src.z];
            }
            k += 1;
        }
        k
    }

    /// Stamps the camera's index, pose and image size.
    fn stamp_camera(&self, index: i32, camera: &Camera, out: &mut Observation) {
        let c = camera.centre_mm;
        out.camera_position_mm = [c.x, c.y, c.z];
        let rot = Rotation3::from_matrix_unchecked(camera.r.transpose());
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        out.camera_orientation = [q.w, q.i, q.j, q.k];
        out.camera_index = index;
        out.image_size = [camera.width, camera.height];
    }

    /// Writes the ground truth of the scene instant shown at `now_ns` into `out`.
    pub fn ground_truth(&mut self, now_ns: u64, out: &mut GroundTruth) {
        let (frame, t) = self.scene_time(now_ns);
        out.frame = frame;
        out.scene_time_s = t;
        out.publish_ns = now_ns;
        let scene = match &self.source {
            Source::Replay(store) => {
                let people = store.truth(frame as usize).unwrap_or(&[]);
                out.people = people.len().min(MAX_PEOPLE) as u32;
                for (dst, p) in out.poses.iter_mut().zip(people.iter()) {
                    for (d, s) in dst.iter_mut().zip(p.joints.iter()) {
                        *d = [s.x, s.y, s.z];
                    }
                }
                return;
            }
            Source::Synthetic { scene, .. } => scene,
        };
        scene.bodies_at(t, &mut self.bodies);
        let n = self.bodies.len().min(MAX_PEOPLE);
        out.people = n as u32;
        for (dst, b) in out.poses.iter_mut().zip(self.bodies.iter()) {
            for (d, s) in dst.iter_mut().zip(b.pose.joints.iter()) {
                *d = [s.x, s.y, s.z];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::{EstimatorParams, SceneKind, Split};

    fn camera(mode: ClockMode) -> VirtualCamera {
        let rig = Rig::panoptic_hd();
        let scene = Scene::generate(SceneKind::Ultimatum, Split::Test, 0, &rig);
        let est = Estimator::new(&scene, EstimatorParams::default());
        let cfg = CameraConfig {
            mode,
            snap_rad: 1f64.to_radians(),
            ..CameraConfig::default()
        };
        VirtualCamera::new(rig, scene, est, &cfg)
    }

    #[test]
    fn a_pose_at_a_rig_camera_is_served_as_that_camera() {
        let mut vc = camera(ClockMode::TimeFreeze);
        let mut slot = Box::new_uninit();
        let obs = Observation::init_in_place(&mut slot);
        let a = vc.rig().angles(7);
        vc.render(&CameraPose::Orbit(a), 1_000, obs);
        assert_eq!(obs.camera_index, 7);
        assert_eq!(obs.validate(31), Ok(()));
        assert!(obs.people >= 1);
        let off = ViewAngles {
            azimuth: a.azimuth + 0.2,
            elevation: a.elevation,
        };
        vc.render(&CameraPose::Orbit(off), 2_000, obs);
        assert_eq!(obs.camera_index, FREE_CAMERA);
        assert_eq!(obs.sequence, 1);
    }

    #[test]
    fn a_frame_rendered_in_place_equals_one_rendered_into_an_initialised_observation() {
        let (mut a, mut b) = (camera(ClockMode::RealTime), camera(ClockMode::RealTime));
        let mut zeroed = Box::new_uninit();
        // A slot holding garbage, as a reused shared-memory sample does.
        let mut stale: Box<MaybeUninit<Observation>> = Box::new_uninit();
        // SAFETY: writes bytes into the slot's own memory.
        unsafe {
            stale
                .as_mut_ptr()
                .cast::<u8>()
                .write_bytes(0xA5, size_of::<Observation>())
        };
        for (k, pose) in [
            CameraPose::Orbit(a.rig().angles(3)),
            CameraPose::Orbit(ViewAngles {
                azimuth: 0.4,
                elevation: 0.3,
            }),
        ]
        .iter()
        .enumerate()
        {
            let t = 1_000_000_000 + k as u64 * 40_000_000;
            let x = Observation::init_in_place(&mut zeroed);
            a.render(pose, t, x);
            let y = b.render_in_place(pose, t, &mut stale);
            assert!(y.people >= 1);
            // SAFETY: both are fully initialised observations; compared as bytes.
            let bytes = |o: &Observation| unsafe {
                std::slice::from_raw_parts(
                    (o as *const Observation).cast::<u8>(),
                    size_of::<Observation>(),
                )
            };
            // The detections past `people` are zero in both, as the maps past it.
            let first = bytes(x).iter().zip(bytes(y)).position(|(p, q)| p != q);
            assert_eq!(first, None, "pose {k}: the first byte that differs");
        }
    }

    #[test]
    fn time_freeze_holds_the_scene_until_advanced_and_real_time_moves_on() {
        let mut vc = camera(ClockMode::TimeFreeze);
        assert_eq!(vc.scene_time(0), vc.scene_time(5_000_000_000));
        vc.advance();
        assert_eq!(vc.scene_time(0), (1, 1.5));
        let mut rt = camera(ClockMode::RealTime);
        let (f0, t0) = rt.scene_time(1_000_000_000);
        let (f1, t1) = rt.scene_time(2_000_000_000);
        assert_eq!((f0, f1), (0, 30));
        assert!((t1 - t0 - 1.0).abs() < 1e-9);
    }

    #[test]
    fn ground_truth_lists_every_person() {
        let mut vc = camera(ClockMode::TimeFreeze);
        let mut gt = GroundTruth::empty();
        vc.ground_truth(0, &mut gt);
        assert!((3..=5).contains(&gt.people));
        assert!(gt.poses[0][2].iter().all(|v| v.is_finite()));
    }
}
