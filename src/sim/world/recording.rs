//! Real human motion: a Panoptic `hdPose3d_stage1_coco19` directory made playable, so
//! the world's people follow the recorded skeletons frame by frame (docs/world.md).
//!
//! - Each body id of the recording is one person of the scene, present in the frames
//!   that list it: people enter and leave as recorded.
//! - A joint a frame lacks (confidence -1) is interpolated between that person's
//!   nearest frames that have it, as an offset from the BodyCenter; held from the
//!   nearest one at the ends. A joint the person never has is taken from the person's
//!   neutral pose, turned to where the hips (or shoulders) face.
//! - Scene time t plays the recording at its own rate from its first frame, forward
//!   then backward (a ping-pong loop, so the motion stays continuous): a recording of
//!   D seconds repeats every 2 D. Between two frames the joints are interpolated.

use super::body::{Body, BoneLengths, Ground, RecordedMotion, body_from_joints, neutral_pose};
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose, ROOT};
use crate::io::panoptic::{BodyFrame, PanopticError, load_body_sequence};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// Joints of one person at one frame, mm, world frame, every joint present.
type Joints = [Vector3<f64>; JOINTS];

/// Why a skeleton directory cannot drive the world.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The directory or one of its files could not be read or is not valid.
    #[error(transparent)]
    Panoptic(#[from] PanopticError),
    /// Frame times do not grow with the frame number.
    #[error(
        "{}: field `univTime`: frame {frame} has {time_ms} ms, not after frame {previous}'s {previous_ms} ms",
        dir.display()
    )]
    Time {
        /// The directory.
        dir: PathBuf,
        /// The frame at fault and its time.
        frame: u32,
        /// Its `univTime`, ms.
        time_ms: f64,
        /// The frame before it.
        previous: u32,
        /// That frame's `univTime`, ms.
        previous_ms: f64,
    },
    /// More people in one frame than the world holds.
    #[error("{}: frame {frame} has {people} people; the world holds at most {MAX_PEOPLE}", dir.display())]
    Crowded {
        /// The directory.
        dir: PathBuf,
        /// The frame.
        frame: u32,
        /// People in it.
        people: usize,
    },
    /// A person lacks what a body is built from in every frame.
    #[error("{}: person id {id}: {what} in none of its {frames} frames", dir.display())]
    Person {
        /// The directory.
        dir: PathBuf,
        /// The body id.
        id: i64,
        /// Frames listing the person.
        frames: usize,
        /// What is missing.
        what: &'static str,
    },
}

/// One recorded person.
#[derive(Clone, Debug)]
struct Track {
    id: i64,
    bones: BoneLengths,
    /// Per frame of the recording: the joints, or None where the person is absent.
    frames: Vec<Option<Joints>>,
}

/// A skeleton recording ready to play.
#[derive(Clone, Debug)]
pub struct Recording {
    /// The directory it was read from.
    pub dir: PathBuf,
    /// Frame numbers of the first and last frame.
    pub frame_range: (u32, u32),
    /// Joints interpolated or held because a frame lacked them.
    pub filled_joints: usize,
    /// Joints taken from the neutral pose because the person never had them.
    pub neutral_joints: usize,
    /// Frame times, s from the first frame.
    times: Vec<f64>,
    tracks: Vec<Track>,
}

/// What `world stats` and the logs say about a recording.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RecordingSummary {
    /// The directory.
    pub dir: String,
    /// Frames played.
    pub frames: usize,
    /// First and last frame number.
    pub frame_range: (u32, u32),
    /// Seconds from the first frame to the last.
    pub duration_s: f64,
    /// The ping-pong loop's period (2 x duration), s.
    pub loop_period_s: f64,
    /// Body ids, in scene order.
    pub people: Vec<i64>,
    /// Joints interpolated or held because a frame lacked them.
    pub filled_joints: usize,
    /// Joints taken from a neutral pose because the person never had them.
    pub neutral_joints: usize,
}

impl Recording {
    /// Reads and checks every `body3DScene_<frame>.json` of `dir`.
    pub fn load(dir: &Path) -> Result<Self, RecordingError> {
        Self::from_frames(dir, &load_body_sequence(dir)?)
    }

    /// Builds the recording from frames sorted by number (`dir` names them in errors).
    pub fn from_frames(dir: &Path, frames: &[(u32, BodyFrame)]) -> Result<Self, RecordingError> {
        let Some((first, f0)) = frames.first() else {
            return Err(PanopticError::NoFrames {
                path: dir.to_path_buf(),
            }
            .into());
        };
        for w in frames.windows(2) {
            let ((a, fa), (b, fb)) = (&w[0], &w[1]);
            if fb.univ_time_ms <= fa.univ_time_ms {
                return Err(RecordingError::Time {
                    dir: dir.to_path_buf(),
                    frame: *b,
                    time_ms: fb.univ_time_ms,
                    previous: *a,
                    previous_ms: fa.univ_time_ms,
                });
            }
        }
        if let Some((n, f)) = frames.iter().find(|(_, f)| f.bodies.len() > MAX_PEOPLE) {
            return Err(RecordingError::Crowded {
                dir: dir.to_path_buf(),
                frame: *n,
                people: f.bodies.len(),
            });
        }
        let mut ids: Vec<i64> = Vec::new();
        for b in frames.iter().flat_map(|(_, f)| &f.bodies) {
            if !ids.contains(&b.id) {
                ids.push(b.id);
            }
        }
        if ids.is_empty() {
            return Err(PanopticError::NoBodies {
                path: dir.to_path_buf(),
            }
            .into());
        }
        let times: Vec<f64> = frames
            .iter()
            .map(|(_, f)| (f.univ_time_ms - f0.univ_time_ms) / 1000.0)
            .collect();
        let mut rec = Recording {
            dir: dir.to_path_buf(),
            frame_range: (*first, frames[frames.len() - 1].0),
            filled_joints: 0,
            neutral_joints: 0,
            times,
            tracks: Vec::with_capacity(ids.len()),
        };
        for id in ids {
            // A listed body whose joints are all missing is not seen in that frame.
            let poses: Vec<Option<Pose>> = frames
                .iter()
                .map(|(_, f)| {
                    f.bodies
                        .iter()
                        .find(|b| b.id == id && (0..JOINTS).any(|j| b.pose.has(j)))
                        .map(|b| b.pose)
                })
                .collect();
            let track = rec.track(dir, id, &poses)?;
            rec.tracks.push(track);
        }
        Ok(rec)
    }

    /// One person's track from their poses per frame (None: absent).
    fn track(
        &mut self,
        dir: &Path,
        id: i64,
        poses: &[Option<Pose>],
    ) -> Result<Track, RecordingError> {
        let seen: Vec<Pose> = poses.iter().flatten().copied().collect();
        let err = |what| RecordingError::Person {
            dir: dir.to_path_buf(),
            id,
            frames: seen.len(),
            what,
        };
        let bones = BoneLengths::from_real_frames(&seen)
            .ok_or_else(|| err("some bone (both of its joints)"))?;
        let at = |f: usize, j: usize| {
            poses[f]
                .filter(|p| p.has(j))
                .map(|p| p.joints[j].cast::<f64>())
        };
        // The BodyCenter first: interpolated in place, then every joint as an offset.
        let root = self.fill(poses, |f| at(f, ROOT));
        let Some(root) = root else {
            return Err(err("a BodyCenter"));
        };
        let mut joints: Vec<Option<Joints>> = poses
            .iter()
            .zip(&root)
            .map(|(p, r)| p.as_ref().and(*r).map(|r| [r; JOINTS]))
            .collect();
        let mut never = Vec::new();
        for j in (0..JOINTS).filter(|&j| j != ROOT) {
            let offset = |f: usize| Some(at(f, j)? - root[f]?);
            match self.fill(poses, offset) {
                Some(off) => {
                    for (frame, o) in joints.iter_mut().zip(off) {
                        if let (Some(frame), Some(o)) = (frame, o) {
                            frame[j] += o;
                        }
                    }
                }
                None => never.push(j),
            }
        }
        if !never.is_empty() {
            let neutral = neutral_pose(&bones);
            // A frame whose own directions are degenerate takes the last good one's.
            let mut axes = joints
                .iter()
                .flatten()
                .find_map(person_frame)
                .ok_or_else(|| {
                    err("a neck apart from the BodyCenter, with hips or shoulders apart")
                })?;
            for frame in joints.iter_mut().flatten() {
                axes = person_frame(frame).unwrap_or(axes);
                let (fwd, left, up) = axes;
                for &j in &never {
                    let n = neutral[j];
                    frame[j] = frame[ROOT] + fwd * n.x + left * n.y + up * n.z;
                }
                self.neutral_joints += never.len();
            }
        }
        Ok(Track {
            id,
            bones,
            frames: joints,
        })
    }

    /// `value` at every frame where the person is present (`poses`), from the frames
    /// where it is known: interpolated in time between the nearest ones, held past the
    /// ends. None if it is known in no frame. Counts what was filled.
    fn fill(
        &mut self,
        poses: &[Option<Pose>],
        value: impl Fn(usize) -> Option<Vector3<f64>>,
    ) -> Option<Vec<Option<Vector3<f64>>>> {
        let known: Vec<usize> = (0..poses.len()).filter(|&f| value(f).is_some()).collect();
        if known.is_empty() {
            return None;
        }
        let mut out = vec![None; poses.len()];
        for (f, o) in out
            .iter_mut()
            .enumerate()
            .filter(|(f, _)| poses[*f].is_some())
        {
            if let Some(v) = value(f) {
                *o = Some(v);
                continue;
            }
            self.filled_joints += 1;
            let after = known.partition_point(|&k| k < f);
            *o = match (after.checked_sub(1).map(|i| known[i]), known.get(after)) {
                (Some(a), Some(&b)) => {
                    let w = (self.times[f] - self.times[a]) / (self.times[b] - self.times[a]);
                    value(a).zip(value(b)).map(|(va, vb)| va + (vb - va) * w)
                }
                (Some(a), None) => value(a),
                (None, Some(&b)) => value(b),
                (None, None) => None,
            };
        }
        Some(out)
    }

    /// People (body ids), in scene order.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// Whether nobody is recorded (never: loading refuses it).
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Seconds from the first frame to the last.
    pub fn duration_s(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0)
    }

    /// The recording time (s from the first frame) shown at scene time `t` (s): the
    /// ping-pong loop.
    pub fn time_at(&self, t: f64) -> f64 {
        let d = self.duration_s();
        if d <= 0.0 {
            return 0.0;
        }
        let r = t.max(0.0) % (2.0 * d);
        if r > d { 2.0 * d - r } else { r }
    }

    /// What the recording holds.
    pub fn summary(&self) -> RecordingSummary {
        RecordingSummary {
            dir: self.dir.display().to_string(),
            frames: self.times.len(),
            frame_range: self.frame_range,
            duration_s: self.duration_s(),
            loop_period_s: 2.0 * self.duration_s(),
            people: self.tracks.iter().map(|t| t.id).collect(),
            filled_joints: self.filled_joints,
            neutral_joints: self.neutral_joints,
        }
    }
}

impl RecordedMotion for Recording {
    /// The bone lengths of person `p`.
    fn bones(&self, p: usize) -> BoneLengths {
        self.tracks[p].bones
    }

    /// Person `p`'s body at scene time `t`, or None while they are not in the scene.
    /// Between two frames the joints are interpolated where the person is in both, or
    /// else taken from the nearer frame (where they may be absent).
    fn body_at(&self, p: usize, t: f64, ground: &Ground) -> Option<Body> {
        let track = &self.tracks[p];
        let r = self.time_at(t);
        let b = self
            .times
            .partition_point(|&x| x <= r)
            .min(self.times.len() - 1);
        let a = b.saturating_sub(1);
        let joints = match (&track.frames[a], &track.frames[b]) {
            (Some(ja), Some(jb)) if b > a => {
                let w = ((r - self.times[a]) / (self.times[b] - self.times[a])).clamp(0.0, 1.0);
                std::array::from_fn(|j| ja[j] + (jb[j] - ja[j]) * w)
            }
            _ => {
                let near = if r - self.times[a] <= self.times[b] - r {
                    a
                } else {
                    b
                };
                track.frames[near]?
            }
        };
        // Facing on the floor from the hips, however the trunk leans.
        let (facing, _) = facing_about(&joints, ground.up)?;
        Some(body_from_joints(&track.bones, &joints, facing))
    }
}

/// The person frame of `joints` (forward, left, up; unit vectors): up from the
/// BodyCenter to the neck, left and forward about it ([`facing_about`]).
fn person_frame(joints: &Joints) -> Option<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
    let up = (joints[0] - joints[ROOT]).try_normalize(1e-6)?;
    let (fwd, left) = facing_about(joints, up)?;
    Some((fwd, left, up))
}

/// Forward and left of `joints` about the unit vector `up`: left from the right to the
/// left hip (or, if they coincide, shoulder), square to `up`; forward `left x up`.
fn facing_about(joints: &Joints, up: Vector3<f64>) -> Option<(Vector3<f64>, Vector3<f64>)> {
    // coco19: 6 lHip, 12 rHip, 3 lShoulder, 9 rShoulder.
    let left = [(6, 12), (3, 9)].into_iter().find_map(|(l, r)| {
        let d = joints[l] - joints[r];
        (d - up * up.dot(&d)).try_normalize(1e-6)
    })?;
    Some((left.cross(&up), left))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::panoptic::Body as Recorded;

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/panoptic/160906_band1/hdPose3d_stage1_coco19")
    }

    fn ground() -> Ground {
        Ground::new(Vector3::new(0.0, -1.0, 0.0), Vector3::zeros())
    }

    /// A standing person at `x` mm with every joint, as recorded (mm).
    fn standing(x: f32) -> Pose {
        let bones = crate::sim::world::scene::real_bone_lengths()[0];
        let n = neutral_pose(&bones);
        let mut p = Pose::missing();
        for (j, q) in p.joints.iter_mut().enumerate() {
            // Person frame x forward, y left, z up -> world: forward -z, left +x, up -y.
            *q = Vector3::new(x + n[j].y as f32, -1000.0 - n[j].z as f32, -n[j].x as f32);
        }
        p
    }

    fn frame(t_ms: f64, people: &[(i64, Pose)]) -> BodyFrame {
        BodyFrame {
            univ_time_ms: t_ms,
            bodies: people
                .iter()
                .map(|&(id, pose)| Recorded {
                    id,
                    pose,
                    confidence: [0.5; JOINTS],
                })
                .collect(),
        }
    }

    #[test]
    fn the_vendored_frames_play_every_person_with_every_joint() {
        let rec = Recording::load(&fixture()).unwrap();
        let s = rec.summary();
        assert_eq!(
            (s.frames, s.frame_range, s.people.len()),
            (20, (168, 187), 3)
        );
        assert!((0.6..0.7).contains(&s.duration_s), "{s:?}");
        // The files lack 1-3 joints per person in most frames.
        assert!(s.filled_joints >= 20, "{s:?}");
        for t in [0.0, 0.1, 0.33, 0.9, 5.0] {
            for p in 0..rec.len() {
                let b = rec
                    .body_at(p, t, &ground())
                    .expect("everyone is in every frame");
                assert!((0..JOINTS).all(|j| b.pose.has(j)), "person {p} at {t}");
                assert!(b.bound_radius.is_finite() && b.facing.norm() > 0.99);
            }
        }
    }

    #[test]
    fn a_frame_of_the_recording_is_played_as_recorded() {
        let frames = load_body_sequence(&fixture()).unwrap();
        let rec = Recording::from_frames(&fixture(), &frames).unwrap();
        let (_, f5) = &frames[5];
        let t = rec.times[5];
        for (p, body) in f5.bodies.iter().enumerate() {
            let b = rec.body_at(p, t, &ground()).unwrap();
            for j in (0..JOINTS).filter(|&j| body.pose.has(j)) {
                let d = (b.pose.joints[j] - body.pose.joints[j]).norm();
                assert!(d < 0.5, "person {p} joint {j}: {d} mm");
            }
        }
    }

    #[test]
    fn the_loop_plays_forward_then_backward() {
        let rec = Recording::load(&fixture()).unwrap();
        let d = rec.duration_s();
        assert!((rec.time_at(0.25) - 0.25).abs() < 1e-12);
        assert!((rec.time_at(d + 0.25) - (d - 0.25)).abs() < 1e-9);
        assert!((rec.time_at(2.0 * d + 0.25) - 0.25).abs() < 1e-9);
    }

    #[test]
    fn people_enter_and_leave_as_recorded_and_missing_joints_are_interpolated() {
        let mut gap = standing(0.0);
        gap.joints[5] = Vector3::repeat(f32::NAN);
        let frames = vec![
            (1, frame(0.0, &[(7, standing(0.0))])),
            (2, frame(100.0, &[(7, gap), (9, standing(800.0))])),
            (3, frame(200.0, &[(7, standing(0.0)), (9, standing(800.0))])),
            (4, frame(300.0, &[(9, standing(800.0))])),
        ];
        let rec = Recording::from_frames(Path::new("dir"), &frames).unwrap();
        assert_eq!(rec.summary().people, [7, 9]);
        assert_eq!(rec.filled_joints, 1);
        let g = ground();
        assert!(rec.body_at(1, 0.0, &g).is_none(), "9 enters at frame 2");
        assert!(rec.body_at(1, 0.1, &g).is_some());
        assert!(rec.body_at(0, 0.3, &g).is_none(), "7 left after frame 3");
        let b = rec.body_at(0, 0.1, &g).unwrap();
        let want = standing(0.0).joints[5];
        assert!(
            (b.pose.joints[5] - want).norm() < 1e-3,
            "{:?}",
            b.pose.joints[5]
        );
    }

    #[test]
    fn a_joint_a_person_never_has_comes_from_the_neutral_pose() {
        // No left wrist in any frame (the right one gives the forearm's length).
        let mut p = standing(0.0);
        p.joints[5] = Vector3::repeat(f32::NAN);
        let frames = vec![(1, frame(0.0, &[(3, p)])), (2, frame(50.0, &[(3, p)]))];
        let rec = Recording::from_frames(Path::new("dir"), &frames).unwrap();
        assert_eq!((rec.filled_joints, rec.neutral_joints), (0, 2));
        let b = rec.body_at(0, 0.02, &ground()).unwrap();
        let want = standing(0.0).joints[5];
        assert!(
            (b.pose.joints[5] - want).norm() < 1e-2,
            "{:?}",
            b.pose.joints[5]
        );
        // Without a nose the head bone is never seen: refused, naming the person.
        p.joints[1] = Vector3::repeat(f32::NAN);
        let frames = vec![(1, frame(0.0, &[(3, p)]))];
        let e = Recording::from_frames(Path::new("dir"), &frames)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "dir: person id 3: some bone (both of its joints) in none of its 1 frames"
        );
    }

    #[test]
    fn bad_recordings_are_refused_naming_the_frame_and_field() {
        let frames = vec![
            (4, frame(500.0, &[(1, standing(0.0))])),
            (5, frame(400.0, &[(1, standing(0.0))])),
        ];
        let e = Recording::from_frames(Path::new("seq"), &frames)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "seq: field `univTime`: frame 5 has 400 ms, not after frame 4's 500 ms"
        );
        let crowd: Vec<(i64, Pose)> = (0..9).map(|i| (i, standing(i as f32 * 700.0))).collect();
        let e = Recording::from_frames(Path::new("seq"), &[(8, frame(0.0, &crowd))])
            .unwrap_err()
            .to_string();
        assert!(e.contains("frame 8 has 9 people"), "{e}");
    }
}
