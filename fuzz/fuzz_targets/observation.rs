//! Hostile Observations (the 3.6 MB iceoryx2 payload) through
//! [`Observation::validate`], then through what the control loop does with an accepted
//! one.
//!
//! One observation is built once, zeroed ([`Observation::init_in_place`]), and reset to
//! a small valid frame every run (one plausible detection per slot); the input is a
//! list of edits (an opcode byte, a target byte and a value) that overwrite header
//! fields, counts, indices, timestamps, detection values and a few feature-map values.
//! Values are either small (a signed byte / 16) or raw bit patterns (NaN, infinities,
//! huge magnitudes), chosen by the input.
//!
//! Properties: `validate` never panics; an error names a real fault (the count, the
//! index, the detection it reports are the observation's); and an accepted observation
//! is safe for the loop: counts and indices within bounds, a finite unit camera
//! quaternion, time in order, boxes with finite non-negative sizes, confidences in
//! 0..=1, appearance costs (matching) and running-mean models finite, and the median
//! fusion of its poses finite wherever a joint is present.

#![no_main]

use active_pose::algo::fusion::fuse;
use active_pose::algo::matching::{COST_THRESHOLD, assign, cost};
use active_pose::msg::{FREE_CAMERA, MAP_LEN, Observation, ObservationError};
use active_pose::algo::rig::Rig;
use active_pose::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose, ROOT};
use active_pose::msg::FEATURE_DIM;
use active_pose::msg::{FEATURE_C, FEATURE_H, FEATURE_W};
use libfuzzer_sys::fuzz_target;
use nalgebra::{Quaternion, Vector3};
use std::mem::MaybeUninit;
use std::sync::{Mutex, OnceLock};

/// Reads values off the fuzz input; zeros once it is exhausted.
struct Input<'a>(&'a [u8]);

impl Input<'_> {
    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let n = N.min(self.0.len());
        out[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        out
    }

    fn u8(&mut self) -> u8 {
        self.bytes::<1>()[0]
    }

    /// A small value (byte / 16) or, when the mode bit is set, raw f32 bits.
    fn f32(&mut self) -> f32 {
        if self.u8() & 1 == 0 {
            f32::from(self.u8() as i8) / 16.0
        } else {
            f32::from_le_bytes(self.bytes())
        }
    }

    /// A small value or raw f64 bits.
    fn f64(&mut self) -> f64 {
        if self.u8() & 1 == 0 {
            f64::from(self.u8() as i8) / 16.0
        } else {
            f64::from_le_bytes(self.bytes())
        }
    }

    /// A small count (byte) or raw u32.
    fn u32(&mut self) -> u32 {
        if self.u8() & 1 == 0 {
            u32::from(self.u8())
        } else {
            u32::from_le_bytes(self.bytes())
        }
    }

    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.bytes())
    }
}

/// The observation every run edits, and the rig it is checked against.
fn fixture() -> &'static Mutex<(Box<MaybeUninit<Observation>>, Rig)> {
    static FIXTURE: OnceLock<Mutex<(Box<MaybeUninit<Observation>>, Rig)>> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let mut slot = Box::<Observation>::new_uninit();
        Observation::init_in_place(&mut slot);
        Mutex::new((slot, Rig::panoptic_hd()))
    })
}

/// A small valid frame: identity pose, every detection plausible, nobody counted yet.
fn reset(obs: &mut Observation) {
    obs.sequence = 0;
    obs.frame = 0;
    obs.capture_ns = 0;
    obs.publish_ns = 0;
    obs.camera_position_mm = [0.0; 3];
    obs.camera_orientation = [1.0, 0.0, 0.0, 0.0];
    obs.camera_index = 0;
    obs.people = 0;
    obs.map_channels = FEATURE_C as u32;
    obs.map_height = FEATURE_H as u32;
    obs.map_width = FEATURE_W as u32;
    obs.image_size = [1920, 1080];
    for (k, d) in obs.detections.iter_mut().enumerate() {
        d.bbox = [10.0, 20.0, 110.0, 320.0];
        d.confidence = 0.9;
        d.joint_confidence = [0.8; JOINTS];
        d.occluded = 0;
        d.truncated = 0;
        d.feature = [0.0; FEATURE_DIM];
        d.feature[k] = 1.0;
        d.pose_mm = [[100.0, -1500.0, 200.0]; JOINTS];
    }
}

/// A detection's pose as the control loop reads it.
fn pose_of(d: &active_pose::msg::Detection) -> Pose {
    let mut p = Pose::missing();
    for (dst, s) in p.joints.iter_mut().zip(d.pose_mm.iter()) {
        *dst = Vector3::new(s[0], s[1], s[2]);
    }
    p
}

/// Applies the input's edits; returns the feature-map slots written, to undo.
fn edit(obs: &mut Observation, input: &mut Input, maps: &mut Vec<(usize, usize)>) {
    while !input.0.is_empty() {
        let op = input.u8();
        let at = usize::from(input.u8());
        let k = at % MAX_PEOPLE;
        let d = &mut obs.detections[k];
        match op % 16 {
            0 => obs.sequence = input.u64(),
            1 => obs.frame = input.u64(),
            2 => obs.capture_ns = input.u64(),
            3 => obs.publish_ns = obs.capture_ns.wrapping_add(input.u64() >> (at % 64)),
            4 => obs.camera_position_mm[at % 3] = input.f64(),
            5 => obs.camera_orientation[at % 4] = input.f64(),
            6 => obs.camera_index = input.u32() as i32,
            7 => obs.people = input.u32(),
            8 => match at % 3 {
                0 => obs.map_channels = input.u32(),
                1 => obs.map_height = input.u32(),
                _ => obs.map_width = input.u32(),
            },
            9 => obs.image_size[at % 2] = input.u32(),
            10 => d.bbox[usize::from(input.u8()) % 4] = input.f32(),
            11 => d.confidence = input.f32(),
            12 => d.joint_confidence[usize::from(input.u8()) % JOINTS] = input.f32(),
            13 => d.feature[usize::from(input.u8()) % FEATURE_DIM] = input.f32(),
            14 => {
                let j = usize::from(input.u8());
                d.pose_mm[j % JOINTS][j / JOINTS % 3] = input.f32();
            }
            _ => {
                let map = at % (MAX_PEOPLE + 1);
                let i = usize::from(u16::from_le_bytes(input.bytes())) * 13 % MAP_LEN;
                let v = input.f32();
                match map {
                    0 => obs.image_map[i] = v,
                    m => obs.crop_maps[m - 1][i] = v,
                }
                maps.push((map, i));
            }
        }
    }
}

/// What an error says must be true of the observation.
fn check_error(obs: &Observation, rig_cameras: usize, e: ObservationError) {
    let people = obs.people as usize;
    match e {
        ObservationError::TooManyPeople(n) => assert!(n == obs.people && people > MAX_PEOPLE),
        ObservationError::MapShape(c, h, w) => {
            assert_eq!((c, h, w), (obs.map_channels, obs.map_height, obs.map_width));
            assert_ne!(
                (c, h, w),
                (FEATURE_C as u32, FEATURE_H as u32, FEATURE_W as u32)
            );
        }
        ObservationError::CameraIndex(i) => {
            assert!(i == obs.camera_index && i != FREE_CAMERA);
            assert!(i < 0 || i as usize >= rig_cameras);
        }
        ObservationError::CameraPose => {}
        ObservationError::TimeOrder => assert!(obs.publish_ns < obs.capture_ns),
        ObservationError::Detection(i) | ObservationError::Pose(i) => assert!(i < people),
    }
}

/// Everything the control loop relies on in an accepted observation.
fn check_accepted(obs: &Observation, rig: &Rig) {
    let people = obs.people as usize;
    assert!(people <= MAX_PEOPLE);
    let camera = if obs.camera_index == FREE_CAMERA {
        let p = obs.camera_position_mm;
        rig.nearest_camera_to_point(&Vector3::new(p[0], p[1], p[2]))
    } else {
        obs.camera_index as usize
    };
    assert!(camera < rig.len());
    let p = obs.camera_position_mm;
    let d = (rig.cameras()[camera].centre_mm - Vector3::new(p[0], p[1], p[2])).norm_squared();
    assert!(
        d.is_finite(),
        "camera {camera} is {d} mm^2 from the observation's camera"
    );
    let [w, x, y, z] = obs.camera_orientation;
    let q = Quaternion::new(w, x, y, z);
    assert!(q.coords.iter().all(|v| v.is_finite()) && (q.norm() - 1.0).abs() < 1e-2);
    let r = nalgebra::UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    assert!(r.matrix().iter().all(|v| v.is_finite()));
    assert!(obs.publish_ns >= obs.capture_ns);

    let detections = &obs.detections[..people];
    let mut model = [0f32; FEATURE_DIM];
    let mut costs = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
    for (i, d) in detections.iter().enumerate() {
        let [x0, y0, x1, y1] = d.bbox;
        let (bw, bh) = (x1 - x0, y1 - y0);
        assert!(
            bw.is_finite() && bh.is_finite() && bw >= 0.0 && bh >= 0.0,
            "{:?}",
            d.bbox
        );
        assert!((0.0..=1.0).contains(&d.confidence));
        for (j, e) in detections.iter().enumerate() {
            costs[i][j] = cost(&d.feature, &e.feature);
            assert!(
                costs[i][j].is_finite(),
                "cost of detections {i} and {j}: {:?} {:?}",
                d.feature,
                e.feature
            );
        }
        // The loop's running mean of a track's appearance model.
        let n = i as f32;
        for (m, u) in model.iter_mut().zip(d.feature.iter()) {
            *m = (*m * n + u) / (n + 1.0);
        }
        assert!(
            model.iter().all(|v| v.is_finite()),
            "appearance model of {} views",
            i + 1
        );
        assert!(cost(&d.feature, &model).is_finite());
    }
    let assigned = assign(&costs, people, people, COST_THRESHOLD);
    assert!(assigned.iter().flatten().all(|&r| r < people));

    let poses: Vec<Pose> = detections.iter().map(pose_of).collect();
    for p in &poses {
        for pair in [[*p, *p], [*p, poses[0]]] {
            let fused = fuse(Some(p), &pair);
            for j in 0..JOINTS {
                if fused.has(j) {
                    assert!(
                        fused.joints[j].iter().all(|v| v.is_finite()),
                        "fused joint {j}"
                    );
                }
                if fused.has(j) && fused.has(ROOT) {
                    let rel = fused.joints[j] - fused.joints[ROOT];
                    assert!(
                        rel.iter().all(|v| v.is_finite()),
                        "joint {j} relative to the root"
                    );
                }
            }
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let mut guard = fixture().lock().unwrap_or_else(|e| e.into_inner());
    let (slot, rig) = &mut *guard;
    // SAFETY: `fixture` initialised the observation with `init_in_place`.
    let obs = unsafe { slot.assume_init_mut() };
    reset(obs);
    let mut maps = Vec::new();
    edit(obs, &mut Input(data), &mut maps);
    match obs.validate(rig.len()) {
        Ok(()) => check_accepted(obs, rig),
        Err(e) => check_error(obs, rig.len(), e),
    }
    for (map, i) in maps {
        match map {
            0 => obs.image_map[i] = 0.0,
            m => obs.crop_maps[m - 1][i] = 0.0,
        }
    }
});
