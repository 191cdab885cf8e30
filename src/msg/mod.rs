//! The messages between processes (docs/architecture.md, "Data flow"). Every one is a fixed-size
//! `#[repr(C)]` type sent zero-copy over iceoryx2 shared memory and read in place.
//! Every field states its unit and frame; every message is timestamped with the
//! monotonic clock of the sender ([`crate::platform::clock`]), in ns.
//!
//! World frame: the rig's (CMU Panoptic: millimetres, y pointing down).
//!
//! The type names (`#[type_name]`) are part of the wire contract: a Python publisher
//! using the PyPI `iceoryx2` package matches them by name, size and alignment.

/// Number of joints in the Pose-DRL body format (the skeleton of every pose sent).
pub const JOINTS: usize = 15;

/// Most people a scene, an observation or the agent handles at once.
pub const MAX_PEOPLE: usize = 8;

/// Length of an instance (appearance) feature.
pub const FEATURE_DIM: usize = 50;

/// Feature map height in cells.
pub const FEATURE_H: usize = 23;
/// Feature map width in cells.
pub const FEATURE_W: usize = 34;
/// Default number of channels.
pub const FEATURE_C: usize = 128;
use iceoryx2::prelude::ZeroCopySend;

/// Floats in one feature map (C x H x W).
pub const MAP_LEN: usize = FEATURE_C * FEATURE_H * FEATURE_W;

/// A zeroed feature-map buffer ([`MAP_LEN`] floats) whose pages are already mapped.
/// `vec![0.0; n]` of this size comes from lazily mapped zero pages, so the first cycle
/// that copied into it would take ~100 page faults; this writes every page once, at
/// start-up. The fill value goes through `black_box` so the compiler cannot turn the
/// writes back into a lazily zeroed allocation.
pub fn resident_map() -> Box<[f32]> {
    let mut v = Vec::with_capacity(MAP_LEN);
    v.resize(MAP_LEN, std::hint::black_box(0.0));
    v.into_boxed_slice()
}

/// Most views one active-view can visit (Pose-DRL: 8 single-target, 10 multi-target).
pub const MAX_VIEWS: usize = 16;

/// Camera index of a free camera (not one of the rig's cameras).
pub const FREE_CAMERA: i32 = -1;

/// One person detection with its monocular 3D pose estimate, as seen by one camera.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::Detection")]
pub struct Detection {
    /// Bounding box in pixels: x0, y0, x1, y1.
    pub bbox: [f32; 4],
    /// Detector confidence, 0..1.
    pub confidence: f32,
    /// Per-joint 2D detector confidence, 0..1.
    pub joint_confidence: [f32; JOINTS],
    /// Bit j set: joint j hidden behind another person (from a person segmentation).
    pub occluded: u16,
    /// Bit j set: joint j outside the image.
    pub truncated: u16,
    /// Unit-norm appearance feature for re-identification.
    pub feature: [f32; FEATURE_DIM],
    /// Estimated 3D joints in the world frame, mm; NaN = joint not estimated.
    pub pose_mm: [[f32; 3]; JOINTS],
}

/// One camera frame's perception output (virtual camera or a real perception stack).
#[derive(Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::Observation")]
pub struct Observation {
    /// Frame sequence number of the publisher, +1 per frame.
    pub sequence: u64,
    /// Frame number of the scene the image shows (time-freeze index in time-freeze
    /// replays; camera frame counter otherwise).
    pub frame: u64,
    /// When the image was captured, ns (sender's monotonic clock).
    pub capture_ns: u64,
    /// When this message was published, ns.
    pub publish_ns: u64,
    /// Camera centre at capture, world frame, mm.
    pub camera_position_mm: [f64; 3],
    /// Camera orientation at capture: unit quaternion (w, x, y, z) rotating camera
    /// coordinates (x right, y down, z forward) into the world frame.
    pub camera_orientation: [f64; 4],
    /// Index of the rig camera this view is (0-based), or [`FREE_CAMERA`].
    pub camera_index: i32,
    /// Number of valid entries in `detections`, 0..=MAX_PEOPLE.
    pub people: u32,
    /// Feature map shape: channels (must equal [`FEATURE_C`]).
    pub map_channels: u32,
    /// Feature map shape: height (must equal [`FEATURE_H`]).
    pub map_height: u32,
    /// Feature map shape: width (must equal [`FEATURE_W`]).
    pub map_width: u32,
    /// Image size in pixels: width, height.
    pub image_size: [u32; 2],
    /// The detections; entries at `people..` are unspecified.
    pub detections: [Detection; MAX_PEOPLE],
    /// Base feature map B of the whole image (multi-target mode), C x H x W row-major.
    pub image_map: [f32; MAP_LEN],
    /// Base feature map B of each detection's crop (single-target mode), C x H x W.
    pub crop_maps: [[f32; MAP_LEN]; MAX_PEOPLE],
}

/// The controller's output for one finished active-view.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::FusedEstimate")]
pub struct FusedEstimate {
    /// Active-view counter of the controller, from 0.
    pub active_view: u64,
    /// Scene frame of the active-view's first view (from the observations).
    pub frame: u64,
    /// Scene frame of its last view: the instant the estimate stands for, within a
    /// decision of when it was published (the same as `frame` in a time-freeze). The
    /// people move during an active-view in real time; it is scored against their
    /// truth at this frame.
    pub last_frame: u64,
    /// When the active-view started (first view taken), ns.
    pub start_ns: u64,
    /// When the fused estimate was ready, ns.
    pub done_ns: u64,
    /// Time the camera spent travelling between views, ns.
    pub travel_ns: u64,
    /// Number of views taken (flown to), revisits included.
    pub views: u32,
    /// Number of valid entries in `poses`.
    pub people: u32,
    /// Camera index of each view (or [`FREE_CAMERA`]); entries at `views..` unspecified.
    pub view_cameras: [i32; MAX_VIEWS],
    /// (azimuth, elevation) of each view about the rig centre, rad.
    pub view_angles: [[f32; 2]; MAX_VIEWS],
    /// Fused 3D pose of each tracked person, world frame, mm.
    pub poses: [[[f32; 3]; JOINTS]; MAX_PEOPLE],
    /// Per tracked person, the views of this active-view fused into their pose (views
    /// in which they were detected and matched).
    pub person_views: [u32; MAX_PEOPLE],
}

/// Number of timed stages of a control cycle.
pub const STAGES: usize = 6;

/// Names of the timed stages, in [`StageTimings::stage_ns`] order.
pub const STAGE_NAMES: [&str; STAGES] = [
    "telemetry",
    "observation",
    "decision",
    "trajectory",
    "setpoint",
    "publish",
];

/// Timings of one control cycle.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::StageTimings")]
pub struct StageTimings {
    /// Cycle counter, from 0.
    pub cycle: u64,
    /// The cycle's deadline (start of its period), ns.
    pub deadline_ns: u64,
    /// When the cycle's work started, ns.
    pub start_ns: u64,
    /// Duration of each stage, ns, [`STAGE_NAMES`] order.
    pub stage_ns: [u32; STAGES],
    /// Bit s set: stage s overran its budget in this cycle; bit 31: the cycle did.
    pub overruns: u32,
    /// Capture time of the valid observation taken in this cycle (0 if none), ns of
    /// the shared (scaled) clock, as are the stamps below.
    pub observation_capture_ns: u64,
    /// When that observation was published (0 if none), ns.
    pub observation_publish_ns: u64,
    /// When the loop took it in (0 if none), ns.
    pub observation_receive_ns: u64,
    /// When this cycle's setpoint was sent (0 if none was), ns.
    pub setpoint_sent_ns: u64,
    /// MAVLink sequence number of the frame that carried it (-1: none, or unnumbered).
    pub setpoint_sequence: i32,
    /// Compute time of the policy decision this cycle took in (0 if none), ns.
    pub decision_compute_ns: u32,
    /// Time from handing that decision's request over to taking the decision (0 if
    /// none), ns: the compute time plus the wait for the worker thread and the cycle.
    pub decision_wait_ns: u32,
}

/// Ground truth of one scene instant (simulation only: never read by the controller).
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("active_pose::GroundTruth")]
pub struct GroundTruth {
    /// Scene frame number (matches [`Observation::frame`]).
    pub frame: u64,
    /// Scene time, s.
    pub scene_time_s: f64,
    /// When published, ns.
    pub publish_ns: u64,
    /// Number of valid entries in `poses`.
    pub people: u32,
    /// True 3D joints of each person, world frame, mm (NaN = missing).
    pub poses: [[[f32; 3]; JOINTS]; MAX_PEOPLE],
}

impl GroundTruth {
    /// A record of nobody (every pose NaN), to be filled in.
    pub fn empty() -> Self {
        Self {
            frame: 0,
            scene_time_s: 0.0,
            publish_ns: 0,
            people: 0,
            poses: [[[f32::NAN; 3]; JOINTS]; MAX_PEOPLE],
        }
    }
}

/// Largest magnitude [`Observation::validate`] accepts for a world coordinate (camera
/// position, joint), mm: 10 km, far beyond any rig or orbit, and small enough that the
/// loop's differences, squares and sums of coordinates (nearest camera, median fusion,
/// root-relative pose features) stay finite.
pub const WORLD_LIMIT_MM: f64 = 1.0e7;

/// Largest magnitude accepted for a bounding-box coordinate, pixels.
pub const PIXEL_LIMIT: f32 = 1.0e6;

/// Largest Euclidean norm accepted for an appearance feature: features are unit-norm
/// (zero for "no appearance"), with room for rounding. It keeps the matching costs
/// `||u - m||^2` and the running-mean models of the tracks finite.
pub const FEATURE_NORM_LIMIT: f32 = 1.001;

/// Why an observation was dropped by [`Observation::validate`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ObservationError {
    /// `people` is larger than [`MAX_PEOPLE`].
    #[error("people count {0} exceeds {MAX_PEOPLE}")]
    TooManyPeople(u32),
    /// The feature map shape is not C x H x W = FEATURE_C x FEATURE_H x FEATURE_W.
    #[error("feature map shape {0} x {1} x {2} is not {FEATURE_C} x {FEATURE_H} x {FEATURE_W}")]
    MapShape(u32, u32, u32),
    /// The camera index is neither a rig camera nor [`FREE_CAMERA`].
    #[error("camera index {0} is not a rig camera")]
    CameraIndex(i32),
    /// The camera position is not finite or farther than [`WORLD_LIMIT_MM`] on an
    /// axis, or the orientation is not a finite unit quaternion.
    #[error("camera pose is not finite, out of range or its quaternion is not unit")]
    CameraPose,
    /// Publish time earlier than capture time.
    #[error("published before it was captured")]
    TimeOrder,
    /// A detection has a non-finite box, confidence or feature, a box coordinate beyond
    /// [`PIXEL_LIMIT`], a confidence or joint confidence outside 0..=1 or a feature
    /// whose norm exceeds [`FEATURE_NORM_LIMIT`].
    #[error("detection {0} has a non-finite or out-of-range box, confidence or feature")]
    Detection(usize),
    /// A detection's pose has an infinite coordinate, or one beyond [`WORLD_LIMIT_MM`]
    /// (NaN is allowed: not estimated).
    #[error("detection {0} has an infinite or out-of-range joint coordinate")]
    Pose(usize),
}

impl Observation {
    /// Initialises an observation in place (zeroed: no people, zero maps) inside a
    /// loaned shared-memory sample, without building the 3.6 MB value on the stack.
    pub fn init_in_place(slot: &mut std::mem::MaybeUninit<Observation>) -> &mut Observation {
        // SAFETY: every field of Observation (and Detection) is an integer, a float or
        // an array of them, for which the all-zero bit pattern is a valid value; the
        // pointer comes from a valid, exclusively borrowed MaybeUninit.
        unsafe {
            slot.as_mut_ptr().write_bytes(0, 1);
            Self::init_header_in_place(slot)
        }
    }

    /// Initialises everything before the feature maps as [`Self::init_in_place`] does
    /// (zeroed, the map shape and an identity orientation), leaving the maps as they
    /// are: a publisher that writes every map itself writes the 3.6 MB once.
    ///
    /// # Safety
    /// `image_map` and every `crop_maps` entry of `slot` must be initialised.
    pub unsafe fn init_header_in_place(
        slot: &mut std::mem::MaybeUninit<Observation>,
    ) -> &mut Observation {
        // SAFETY: as in `init_in_place` for the bytes before `image_map` and the tail
        // padding after `crop_maps` (the maps are the last fields); the caller
        // initialised the maps.
        unsafe {
            let bytes = slot.as_mut_ptr().cast::<u8>();
            bytes.write_bytes(0, std::mem::offset_of!(Observation, image_map));
            let end = std::mem::offset_of!(Observation, crop_maps)
                + std::mem::size_of::<[[f32; MAP_LEN]; MAX_PEOPLE]>();
            bytes
                .add(end)
                .write_bytes(0, std::mem::size_of::<Observation>() - end);
            let obs = slot.assume_init_mut();
            obs.map_channels = FEATURE_C as u32;
            obs.map_height = FEATURE_H as u32;
            obs.map_width = FEATURE_W as u32;
            obs.camera_orientation = [1.0, 0.0, 0.0, 0.0];
            obs
        }
    }

    /// Checks the fields a receiver relies on. `rig_cameras` is the number of cameras
    /// of the controller's rig. Allocation-free; feature maps are not scanned (the
    /// policy guards its own inputs).
    pub fn validate(&self, rig_cameras: usize) -> Result<(), ObservationError> {
        if self.people as usize > MAX_PEOPLE {
            return Err(ObservationError::TooManyPeople(self.people));
        }
        if (self.map_channels, self.map_height, self.map_width)
            != (FEATURE_C as u32, FEATURE_H as u32, FEATURE_W as u32)
        {
            return Err(ObservationError::MapShape(
                self.map_channels,
                self.map_height,
                self.map_width,
            ));
        }
        if self.camera_index != FREE_CAMERA
            && (self.camera_index < 0 || self.camera_index as usize >= rig_cameras)
        {
            return Err(ObservationError::CameraIndex(self.camera_index));
        }
        let q = self.camera_orientation;
        let qn = q.iter().map(|v| v * v).sum::<f64>();
        if !self
            .camera_position_mm
            .iter()
            .all(|v| v.abs() <= WORLD_LIMIT_MM)
            || !q.iter().all(|v| v.is_finite())
            || (qn - 1.0).abs() > 1e-3
        {
            return Err(ObservationError::CameraPose);
        }
        if self.publish_ns < self.capture_ns {
            return Err(ObservationError::TimeOrder);
        }
        for (i, d) in self.detections[..self.people as usize].iter().enumerate() {
            let finite = d.feature.iter().all(|v| v.is_finite());
            let unit = |v: &f32| (0.0..=1.0).contains(v);
            // Accumulated in f64: the norm of a feature of f32::MAX values is finite.
            let feature_norm_sq: f64 = d.feature.iter().map(|&v| f64::from(v).powi(2)).sum();
            if !finite
                || !d.bbox.iter().all(|v| v.abs() <= PIXEL_LIMIT)
                || !unit(&d.confidence)
                || !d.joint_confidence.iter().all(unit)
                || d.bbox[0] > d.bbox[2]
                || d.bbox[1] > d.bbox[3]
                || feature_norm_sq > f64::from(FEATURE_NORM_LIMIT).powi(2)
            {
                return Err(ObservationError::Detection(i));
            }
            let in_range = |v: &f32| v.is_nan() || f64::from(v.abs()) <= WORLD_LIMIT_MM;
            if !d.pose_mm.iter().flatten().all(in_range) {
                return Err(ObservationError::Pose(i));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::platform::clock::thread_page_faults;

    #[test]
    fn a_resident_map_takes_no_page_fault_when_first_written() {
        let touch = |map: &mut [f32]| {
            let before = thread_page_faults();
            for x in map.iter_mut().step_by(1024) {
                *x = 1.0;
            }
            std::hint::black_box(&map);
            thread_page_faults() - before
        };
        let mut resident = resident_map();
        assert!(resident.iter().all(|&x| x == 0.0));
        // `vec![0.0; MAP_LEN]` fresh from the kernel faults on about 98 of these pages.
        assert!(touch(&mut resident) <= 2, "faults writing a resident map");
    }

    fn boxed() -> Box<std::mem::MaybeUninit<Observation>> {
        Box::new_uninit()
    }

    #[test]
    fn a_fresh_observation_is_valid_and_empty() {
        let mut slot = boxed();
        let obs = Observation::init_in_place(&mut slot);
        assert_eq!(obs.people, 0);
        assert_eq!(obs.validate(31), Ok(()));
    }

    #[test]
    fn broken_observations_are_rejected_with_the_reason() {
        let mut slot = boxed();
        let obs = Observation::init_in_place(&mut slot);
        obs.people = 9;
        assert_eq!(obs.validate(31), Err(ObservationError::TooManyPeople(9)));
        obs.people = 1;
        obs.detections[0].confidence = 0.5;
        obs.detections[0].bbox = [0.0, 0.0, 10.0, 10.0];
        assert_eq!(obs.validate(31), Ok(()));
        obs.detections[0].feature[3] = f32::NAN;
        assert_eq!(obs.validate(31), Err(ObservationError::Detection(0)));
        obs.detections[0].feature[3] = 0.0;
        for bad in [f32::NAN, -0.1, 1.5, f32::INFINITY] {
            obs.detections[0].joint_confidence[7] = bad;
            assert_eq!(
                obs.validate(31),
                Err(ObservationError::Detection(0)),
                "joint confidence {bad}"
            );
        }
        obs.detections[0].joint_confidence[7] = 1.0;
        assert_eq!(obs.validate(31), Ok(()));
        obs.detections[0].pose_mm[2][1] = f32::INFINITY;
        assert_eq!(obs.validate(31), Err(ObservationError::Pose(0)));
        obs.detections[0].pose_mm[2][1] = f32::NAN;
        assert_eq!(obs.validate(31), Ok(()));
        obs.camera_index = 31;
        assert_eq!(obs.validate(31), Err(ObservationError::CameraIndex(31)));
        obs.camera_index = FREE_CAMERA;
        obs.map_width = 33;
        assert_eq!(
            obs.validate(31),
            Err(ObservationError::MapShape(128, 23, 33))
        );
        obs.map_width = FEATURE_W as u32;
        obs.camera_orientation = [2.0, 0.0, 0.0, 0.0];
        assert_eq!(obs.validate(31), Err(ObservationError::CameraPose));
        obs.camera_orientation = [1.0, 0.0, 0.0, 0.0];
        obs.capture_ns = 10;
        assert_eq!(obs.validate(31), Err(ObservationError::TimeOrder));
    }

    /// Fuzzing (`fuzz/`, target `observation`) found finite but huge values that
    /// `validate` accepted and the loop's arithmetic then overflowed: a camera position
    /// of 1e300 mm (every rig camera at an infinite distance, so the nearest-camera
    /// search silently answered camera 0) and a feature value of -4.7e37 (an infinite
    /// matching cost, and an infinite appearance model for the track). Poses and boxes
    /// of the same kind overflow the median fusion, the root-relative pose features and
    /// box sizes.
    #[test]
    fn finite_but_huge_values_are_rejected_before_they_overflow() {
        let mut slot = boxed();
        let obs = Observation::init_in_place(&mut slot);
        obs.people = 2;
        for (k, d) in obs.detections[..2].iter_mut().enumerate() {
            d.confidence = 0.9;
            d.bbox = [0.0, 0.0, 10.0, 10.0];
            d.feature[k] = 1.0;
        }
        assert_eq!(obs.validate(31), Ok(()));

        obs.camera_index = FREE_CAMERA;
        obs.camera_position_mm = [1e300, 0.0, 0.0];
        assert_eq!(obs.validate(31), Err(ObservationError::CameraPose));
        obs.camera_position_mm = [-WORLD_LIMIT_MM, 5000.0, WORLD_LIMIT_MM];
        assert_eq!(obs.validate(31), Ok(()), "the limit itself is in range");
        obs.camera_position_mm = [0.0; 3];

        obs.detections[1].feature[5] = -4.7208363e37;
        assert_eq!(obs.validate(31), Err(ObservationError::Detection(1)));
        obs.detections[1].feature[5] = 0.0;
        obs.detections[1].feature = [0.2; FEATURE_DIM];
        assert_eq!(
            obs.validate(31),
            Err(ObservationError::Detection(1)),
            "norm 1.41 is not unit"
        );
        let unit = (1.0 / FEATURE_DIM as f32).sqrt();
        obs.detections[1].feature = [unit; FEATURE_DIM];
        assert_eq!(
            obs.validate(31),
            Ok(()),
            "a unit-norm feature with rounding"
        );

        obs.detections[0].pose_mm[3] = [3e38, 0.0, f32::NAN];
        assert_eq!(obs.validate(31), Err(ObservationError::Pose(0)));
        obs.detections[0].pose_mm[3] = [1e7, -1e7, f32::NAN];
        assert_eq!(obs.validate(31), Ok(()));

        obs.detections[0].bbox = [-3e38, 0.0, 3e38, 10.0];
        assert_eq!(obs.validate(31), Err(ObservationError::Detection(0)));
    }
}
