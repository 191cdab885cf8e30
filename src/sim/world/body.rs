//! People of the synthetic world: bone lengths taken from real Panoptic skeletons,
//! kinematic poses within joint limits, smooth motion with the feet on the floor, and
//! the capsule volumes that occlude other people's joints.
//!
//! Geometry is in millimetres in the rig's world frame, whose up vector is `up`
//! (Panoptic: y points down, so up = (0, -1, 0)); the floor is the plane through
//! `floor` with that normal.

use crate::algo::skeleton::{JOINTS, Pose};
use nalgebra::Vector3;
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Lengths of one person's bones in millimetres (left and right sides equal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoneLengths {
    /// BodyCenter to Neck.
    pub torso: f64,
    /// Neck to Nose.
    pub head: f64,
    /// Neck to each shoulder.
    pub shoulder: f64,
    /// Shoulder to elbow.
    pub upper_arm: f64,
    /// Elbow to wrist.
    pub forearm: f64,
    /// BodyCenter to each hip.
    pub hip: f64,
    /// Hip to knee.
    pub thigh: f64,
    /// Knee to ankle.
    pub shin: f64,
}

impl BoneLengths {
    /// Median bone lengths of one real person over several frames of the same body id.
    /// Left and right bones are pooled; missing joints are skipped. Returns None when a
    /// bone was never observed.
    pub fn from_real_frames(poses: &[Pose]) -> Option<Self> {
        let bone = |pairs: &[(usize, usize)]| -> Option<f64> {
            let mut v: Vec<f64> = poses
                .iter()
                .flat_map(|p| {
                    pairs
                        .iter()
                        .filter(|&&(a, b)| p.has(a) && p.has(b))
                        .map(|&(a, b)| (p.joints[a] - p.joints[b]).norm() as f64)
                })
                .collect();
            if v.is_empty() {
                return None;
            }
            v.sort_by(f64::total_cmp);
            Some(v[v.len() / 2])
        };
        Some(Self {
            torso: bone(&[(2, 0)])?,
            head: bone(&[(0, 1)])?,
            shoulder: bone(&[(0, 3), (0, 9)])?,
            upper_arm: bone(&[(3, 4), (9, 10)])?,
            forearm: bone(&[(4, 5), (10, 11)])?,
            hip: bone(&[(2, 6), (2, 12)])?,
            thigh: bone(&[(6, 7), (12, 13)])?,
            shin: bone(&[(7, 8), (13, 14)])?,
        })
    }

    /// These lengths scaled by `s`.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            torso: self.torso * s,
            head: self.head * s,
            shoulder: self.shoulder * s,
            upper_arm: self.upper_arm * s,
            forearm: self.forearm * s,
            hip: self.hip * s,
            thigh: self.thigh * s,
            shin: self.shin * s,
        }
    }
}

/// What a person does during a scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Activity {
    /// Standing with arm gestures and small sway.
    Standing,
    /// Walking along an arc around the stage centre.
    Walking,
    /// Seated (the chair adapts to the legs), gesturing.
    Seated,
    /// Varied full-body poses: arms raised, squats, lunges, bends, twists.
    Posing,
}

/// Joint angles of one arm (radians).
#[derive(Clone, Copy, Debug, Default)]
struct Arm {
    /// Angle of the upper arm away from hanging straight down (-60 .. 170 deg; negative
    /// swings it opposite to `azimuth`, e.g. backward while walking).
    elevation: f64,
    /// Direction the arm is raised toward, about the trunk axis: 0 forward, pi/2 sideways out.
    azimuth: f64,
    /// Elbow flexion (0 straight .. 150 deg).
    elbow: f64,
}

/// Joint angles of one leg (radians).
#[derive(Clone, Copy, Debug, Default)]
struct Leg {
    /// Hip flexion: thigh forward of straight down (-25 .. 110 deg).
    flexion: f64,
    /// Hip abduction: thigh sideways out (0 .. 40 deg).
    abduction: f64,
    /// Knee flexion (0 straight .. 140 deg).
    knee: f64,
}

/// All joint angles of a body pose.
#[derive(Clone, Copy, Debug, Default)]
struct Angles {
    lean_forward: f64,
    lean_side: f64,
    twist: f64,
    head_yaw: f64,
    head_pitch: f64,
    arms: [Arm; 2],
    legs: [Leg; 2],
}

impl Angles {
    fn lerp(&self, o: &Self, w: f64) -> Self {
        let l = |a: f64, b: f64| a + (b - a) * w;
        let arm = |a: &Arm, b: &Arm| Arm {
            elevation: l(a.elevation, b.elevation),
            azimuth: l(a.azimuth, b.azimuth),
            elbow: l(a.elbow, b.elbow),
        };
        let leg = |a: &Leg, b: &Leg| Leg {
            flexion: l(a.flexion, b.flexion),
            abduction: l(a.abduction, b.abduction),
            knee: l(a.knee, b.knee),
        };
        Self {
            lean_forward: l(self.lean_forward, o.lean_forward),
            lean_side: l(self.lean_side, o.lean_side),
            twist: l(self.twist, o.twist),
            head_yaw: l(self.head_yaw, o.head_yaw),
            head_pitch: l(self.head_pitch, o.head_pitch),
            arms: [
                arm(&self.arms[0], &o.arms[0]),
                arm(&self.arms[1], &o.arms[1]),
            ],
            legs: [
                leg(&self.legs[0], &o.legs[0]),
                leg(&self.legs[1], &o.legs[1]),
            ],
        }
    }

    /// Clamps every angle into its joint limit.
    fn clamp_to_limits(&mut self) {
        let d = PI / 180.0;
        self.lean_forward = self.lean_forward.clamp(-15.0 * d, 60.0 * d);
        self.lean_side = self.lean_side.clamp(-25.0 * d, 25.0 * d);
        self.twist = self.twist.clamp(-45.0 * d, 45.0 * d);
        self.head_yaw = self.head_yaw.clamp(-70.0 * d, 70.0 * d);
        self.head_pitch = self.head_pitch.clamp(-40.0 * d, 40.0 * d);
        for a in &mut self.arms {
            a.elevation = a.elevation.clamp(-60.0 * d, 170.0 * d);
            a.azimuth = a.azimuth.clamp(-30.0 * d, 150.0 * d);
            a.elbow = a.elbow.clamp(0.0, 150.0 * d);
        }
        for l in &mut self.legs {
            l.flexion = l.flexion.clamp(-25.0 * d, 110.0 * d);
            l.abduction = l.abduction.clamp(0.0, 40.0 * d);
            l.knee = l.knee.clamp(0.0, 140.0 * d);
        }
    }
}

/// A uniform angle in [a, b] degrees, returned in radians.
fn deg(rng: &mut ChaCha8Rng, a: f64, b: f64) -> f64 {
    rng.random_range(a..=b).to_radians()
}

/// True with probability `p`.
fn chance(rng: &mut ChaCha8Rng, p: f64) -> bool {
    rng.random::<f64>() < p
}

/// Draws a key pose for an activity within the joint limits.
fn key_pose(activity: Activity, rng: &mut ChaCha8Rng) -> Angles {
    let mut k = Angles {
        lean_forward: deg(rng, -5.0, 10.0),
        lean_side: deg(rng, -5.0, 5.0),
        twist: deg(rng, -15.0, 15.0),
        head_yaw: deg(rng, -40.0, 40.0),
        head_pitch: deg(rng, -15.0, 20.0),
        ..Angles::default()
    };
    for side in 0..2 {
        k.arms[side] = Arm {
            elevation: deg(rng, 5.0, 40.0),
            azimuth: deg(rng, 0.0, 60.0),
            elbow: deg(rng, 5.0, 70.0),
        };
        k.legs[side] = Leg {
            flexion: deg(rng, -5.0, 10.0),
            abduction: deg(rng, 2.0, 8.0),
            knee: deg(rng, 0.0, 10.0),
        };
    }
    match activity {
        Activity::Standing | Activity::Walking => {
            // Occasional gesture: one arm raised or pointing.
            if chance(rng, 0.4) {
                let side = usize::from(chance(rng, 0.5));
                k.arms[side] = Arm {
                    elevation: deg(rng, 50.0, 110.0),
                    azimuth: deg(rng, 0.0, 90.0),
                    elbow: deg(rng, 10.0, 90.0),
                };
            }
        }
        Activity::Seated => {
            k.lean_forward = deg(rng, -10.0, 25.0);
            for side in 0..2 {
                k.legs[side] = Leg {
                    flexion: deg(rng, 75.0, 100.0),
                    abduction: deg(rng, 5.0, 20.0),
                    knee: deg(rng, 70.0, 110.0),
                };
                k.arms[side].elbow = deg(rng, 30.0, 110.0);
            }
        }
        Activity::Posing => {
            k.lean_forward = deg(rng, -10.0, 50.0);
            k.lean_side = deg(rng, -20.0, 20.0);
            k.twist = deg(rng, -40.0, 40.0);
            for side in 0..2 {
                k.arms[side] = Arm {
                    elevation: deg(rng, 0.0, 170.0),
                    azimuth: deg(rng, -20.0, 140.0),
                    elbow: deg(rng, 0.0, 140.0),
                };
            }
            if chance(rng, 0.3) {
                let f = deg(rng, 40.0, 100.0);
                for side in 0..2 {
                    k.legs[side] = Leg {
                        flexion: f,
                        abduction: deg(rng, 5.0, 30.0),
                        knee: (f * 1.4).min(135.0_f64.to_radians()),
                    };
                }
            } else if chance(rng, 0.5) {
                let side = usize::from(chance(rng, 0.5));
                k.legs[side] = Leg {
                    flexion: deg(rng, 40.0, 80.0),
                    abduction: deg(rng, 0.0, 15.0),
                    knee: deg(rng, 50.0, 90.0),
                };
                k.legs[1 - side] = Leg {
                    flexion: deg(rng, -25.0, -5.0),
                    abduction: deg(rng, 0.0, 15.0),
                    knee: deg(rng, 0.0, 30.0),
                };
            } else if chance(rng, 0.4) {
                // Standing on one leg.
                let side = usize::from(chance(rng, 0.5));
                k.legs[side] = Leg {
                    flexion: deg(rng, 20.0, 90.0),
                    abduction: deg(rng, 0.0, 40.0),
                    knee: deg(rng, 20.0, 120.0),
                };
            }
        }
    }
    k.clamp_to_limits();
    k
}

/// A capsule: the set of points within `radius` of the segment `a`-`b` (millimetres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capsule {
    /// One end of the axis.
    pub a: Vector3<f64>,
    /// The other end of the axis.
    pub b: Vector3<f64>,
    /// Radius in mm.
    pub radius: f64,
}

/// Number of capsules that make up one body.
pub const CAPSULES: usize = 12;

/// Index of the torso capsule in [`Body::capsules`].
pub const TORSO_CAPSULE: usize = 0;
/// Index of the head capsule in [`Body::capsules`].
pub const HEAD_CAPSULE: usize = 3;

/// One person's body at one instant: joints, facing direction and volumes.
#[derive(Clone, Copy, Debug)]
pub struct Body {
    /// Which person of the scene it is ([`Scene::people`](super::Scene::people)).
    pub person: usize,
    /// The true 15-joint pose (mm, world frame).
    pub pose: Pose,
    /// Unit horizontal vector the pelvis faces.
    pub facing: Vector3<f64>,
    /// The body volumes: torso, hips, shoulders, head, then upper arm, forearm, thigh,
    /// shin for the left side and the same for the right.
    pub capsules: [Capsule; CAPSULES],
    /// Centre and radius of a sphere holding every capsule (for quick rejection).
    pub bound_centre: Vector3<f64>,
    /// Radius of the bounding sphere (mm).
    pub bound_radius: f64,
}

/// The frame the world is laid out in: up direction and the floor point under the
/// stage centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ground {
    /// Unit up vector.
    pub up: Vector3<f64>,
    /// A point on the floor below the stage centre.
    pub floor: Vector3<f64>,
    /// Unit horizontal vector for heading 0.
    pub east: Vector3<f64>,
    /// Unit horizontal vector for heading pi/2 (`up x east`).
    pub north: Vector3<f64>,
}

impl Ground {
    /// Ground frame with the given up vector and floor point.
    pub fn new(up: Vector3<f64>, floor: Vector3<f64>) -> Self {
        let up = up.normalize();
        let seed = if up.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::z()
        };
        let east = (seed - up * up.dot(&seed)).normalize();
        let north = up.cross(&east);
        Self {
            up,
            floor,
            east,
            north,
        }
    }

    /// Horizontal unit vector for a heading angle.
    pub fn heading(&self, h: f64) -> Vector3<f64> {
        self.east * h.cos() + self.north * h.sin()
    }

    /// The floor point at planar coordinates (x east, y north) in mm.
    pub fn at(&self, x: f64, y: f64) -> Vector3<f64> {
        self.floor + self.east * x + self.north * y
    }
}

/// People whose motion was recorded (implemented by a skeleton recording, which builds
/// its bodies with [`body_from_joints`]).
pub trait RecordedMotion: std::fmt::Debug + Send + Sync {
    /// The bone lengths of person `p`.
    fn bones(&self, p: usize) -> BoneLengths;
    /// Person `p`'s body at scene time `t` s, or None while they are not in the scene.
    fn body_at(&self, p: usize, t: f64, ground: &Ground) -> Option<Body>;
}

/// A person of a scene: bone lengths and how they move (deterministic in time).
#[derive(Clone, Debug)]
pub struct Person {
    /// Bone lengths (mm).
    pub bones: BoneLengths,
    motion: Motion,
}

/// How a person moves.
#[derive(Clone, Debug)]
enum Motion {
    /// Key poses of an activity (the synthetic world).
    Keyed(Keyed),
    /// Person `.1` of recorded motion (a skeleton recording).
    Recorded(std::sync::Arc<dyn RecordedMotion>, usize),
}

/// A synthetic person's motion: key poses of an activity at a spot or on an arc.
#[derive(Clone, Debug)]
struct Keyed {
    activity: Activity,
    seed: u64,
    /// Planar position (east, north) in mm of the standing spot or walking circle centre.
    home: [f64; 2],
    /// Heading when not walking (rad).
    heading: f64,
    /// Walking: radius of the arc around `home` (mm) and signed angular speed (rad/s).
    walk: Option<(f64, f64, f64)>,
    /// Seconds per key pose.
    key_period: f64,
}

impl Person {
    /// A person at planar position `home` facing `heading` (or walking an arc of
    /// `walk = (radius, angular speed, start phase)` around `home`).
    pub fn new(
        bones: BoneLengths,
        activity: Activity,
        home: [f64; 2],
        heading: f64,
        walk: Option<(f64, f64, f64)>,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let key_period = match activity {
            Activity::Posing => rng.random_range(2.0..3.5),
            Activity::Walking => rng.random_range(3.0..5.0),
            _ => rng.random_range(2.5..5.0),
        };
        let motion = Motion::Keyed(Keyed {
            activity,
            seed,
            home,
            heading,
            walk,
            key_period,
        });
        Self { bones, motion }
    }

    /// Person `index` of `recording`, following the recorded skeletons.
    pub fn recorded(recording: std::sync::Arc<dyn RecordedMotion>, index: usize) -> Self {
        Self {
            bones: recording.bones(index),
            motion: Motion::Recorded(recording, index),
        }
    }

    /// The body at scene time `t` seconds (t >= 0) on the given ground, or None while
    /// the person is not in the scene (a recorded person who left).
    pub fn body_at(&self, t: f64, ground: &Ground) -> Option<Body> {
        match &self.motion {
            Motion::Keyed(k) => Some(k.body_at(&self.bones, t, ground)),
            Motion::Recorded(r, i) => r.body_at(*i, t, ground),
        }
    }
}

impl Keyed {
    fn key(&self, i: u64) -> Angles {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        key_pose(self.activity, &mut rng)
    }

    /// The body of a person with `bones` at scene time `t` s (t >= 0).
    fn body_at(&self, bones: &BoneLengths, t: f64, ground: &Ground) -> Body {
        let t = t.max(0.0);
        let phase = t / self.key_period;
        let i = phase.floor() as u64;
        let f = phase - phase.floor();
        let w = f * f * (3.0 - 2.0 * f); // smoothstep: C1 between key poses
        let mut a = self.key(i).lerp(&self.key(i + 1), w);
        // Small continuous sway so no joint is ever perfectly still.
        let s = (self.seed % 1000) as f64;
        a.lean_side += 0.02 * (0.7 * t + s).sin();
        a.head_yaw += 0.15 * (0.4 * t + 2.0 * s).sin();
        for (side, arm) in a.arms.iter_mut().enumerate() {
            arm.elbow += 0.08 * (0.9 * t + s + side as f64).sin();
        }
        let (pos, heading) = match self.walk {
            Some((radius, omega, start)) => {
                let ang = start + omega * t;
                let pos = [
                    self.home[0] + radius * ang.cos(),
                    self.home[1] + radius * ang.sin(),
                ];
                let heading = ang + omega.signum() * PI / 2.0;
                // Gait: legs and arms swing in opposition at the step frequency.
                let speed = (radius * omega).abs();
                let step_hz = 0.9 * (speed / 1000.0).clamp(0.3, 1.5) + 0.4;
                let g = 2.0 * PI * step_hz * t;
                for side in 0..2 {
                    let ph = g + side as f64 * PI;
                    a.legs[side].flexion = 0.35 * ph.sin() + 0.05;
                    a.legs[side].knee = 0.35 * (1.0 + (ph + PI / 2.0).sin()) + 0.05;
                    a.legs[side].abduction = 0.05;
                    a.arms[side].elevation = 0.3 * (-ph).sin();
                    a.arms[side].azimuth = 0.1;
                }
                (pos, heading)
            }
            None => (self.home, self.heading),
        };
        a.clamp_to_limits();
        build_body(bones, &a, pos, heading, ground)
    }
}

/// Rotates `v` about unit axis `k` by `angle` (Rodrigues).
fn rotate(v: Vector3<f64>, k: Vector3<f64>, angle: f64) -> Vector3<f64> {
    let (s, c) = angle.sin_cos();
    v * c + k.cross(&v) * s + k * k.dot(&v) * (1.0 - c)
}

/// Forward kinematics: joint angles + planar position + heading -> body, with the
/// lowest ankle resting on the floor.
fn build_body(
    bones: &BoneLengths,
    a: &Angles,
    pos: [f64; 2],
    heading: f64,
    ground: &Ground,
) -> Body {
    let f = BodyFrame::new(a, ground, heading);
    let mut j = [Vector3::<f64>::zeros(); JOINTS];
    let head_dir = trunk_joints(bones, a, &f, &mut j);
    for side in 0..2 {
        arm_joints(bones, &a.arms[side], &f, side, &mut j);
        leg_joints(bones, &a.legs[side], &f, side, &mut j);
    }
    let jw = on_the_floor(bones, &j, f.up, ground.at(pos[0], pos[1]));
    body_of(bones, &jw, f.fwd, f.trunk, head_dir)
}

/// The body of a person with `bones` whose world joints `jw` are all known (mm),
/// facing the horizontal unit vector `facing`: the trunk axis runs from the
/// BodyCenter to the neck, the head from the neck to the nose. For recorded skeletons.
pub fn body_from_joints(
    bones: &BoneLengths,
    jw: &[Vector3<f64>; JOINTS],
    facing: Vector3<f64>,
) -> Body {
    let trunk = (jw[0] - jw[2]).try_normalize(1e-9).unwrap_or(facing);
    let head_dir = (jw[1] - jw[0]).try_normalize(1e-9).unwrap_or(trunk);
    body_of(bones, jw, facing, trunk, head_dir)
}

/// The body with world joints `jw`, its facing, trunk axis and head direction.
fn body_of(
    bones: &BoneLengths,
    jw: &[Vector3<f64>; JOINTS],
    facing: Vector3<f64>,
    trunk: Vector3<f64>,
    head_dir: Vector3<f64>,
) -> Body {
    let mut pose = Pose::missing();
    for (p, q) in pose.joints.iter_mut().zip(jw.iter()) {
        *p = q.cast::<f32>();
    }
    let capsules = body_capsules(bones, jw, trunk, head_dir);
    let centre = capsules.iter().map(|c| c.a + c.b).sum::<Vector3<f64>>() / (2.0 * CAPSULES as f64);
    let bound_radius = capsules
        .iter()
        .map(|c| ((c.a - centre).norm()).max((c.b - centre).norm()) + c.radius)
        .fold(0.0, f64::max);
    Body {
        person: 0,
        pose,
        facing,
        capsules,
        bound_centre: centre,
        bound_radius,
    }
}

/// The directions a body is built along: the pelvis frame on the ground (up, forward,
/// left) and the trunk frame, leaning forward and sideways and twisted about its axis.
struct BodyFrame {
    up: Vector3<f64>,
    fwd: Vector3<f64>,
    left: Vector3<f64>,
    trunk: Vector3<f64>,
    t_fwd: Vector3<f64>,
    t_left: Vector3<f64>,
}

impl BodyFrame {
    /// The frames of a body facing `heading` in the pose `a`.
    fn new(a: &Angles, ground: &Ground, heading: f64) -> Self {
        let up = ground.up;
        let fwd = ground.heading(heading);
        let left = up.cross(&fwd);
        // Trunk axis leans forward and sideways; the shoulders twist about it.
        let trunk = rotate(rotate(up, left, a.lean_forward), fwd, a.lean_side);
        let t_fwd = rotate(rotate(fwd, left, a.lean_forward), fwd, a.lean_side);
        let t_fwd = rotate(t_fwd, trunk, a.twist);
        let t_left = trunk.cross(&t_fwd);
        Self {
            up,
            fwd,
            left,
            trunk,
            t_fwd,
            t_left,
        }
    }
}

/// Writes the BodyCenter (at the origin), Neck and Nose into `j`; returns the unit
/// direction from the neck to the nose.
fn trunk_joints(
    bones: &BoneLengths,
    a: &Angles,
    f: &BodyFrame,
    j: &mut [Vector3<f64>; JOINTS],
) -> Vector3<f64> {
    let root = Vector3::<f64>::zeros();
    j[2] = root;
    j[0] = root + f.trunk * bones.torso;
    let head_dir = rotate(
        rotate(
            (f.trunk * 0.8 + f.t_fwd * 0.6).normalize(),
            f.trunk,
            a.head_yaw,
        ),
        f.t_left,
        -a.head_pitch,
    );
    j[1] = j[0] + head_dir * bones.head;
    head_dir
}

/// Writes the shoulder, elbow and wrist of `side` (0 left, 1 right) into `j`; needs
/// the neck in `j`.
fn arm_joints(
    bones: &BoneLengths,
    arm: &Arm,
    f: &BodyFrame,
    side: usize,
    j: &mut [Vector3<f64>; JOINTS],
) {
    let (sgn, sh, el, wr) = if side == 0 {
        (1.0, 3, 4, 5)
    } else {
        (-1.0, 9, 10, 11)
    };
    let (trunk, t_fwd) = (f.trunk, f.t_fwd);
    let out = f.t_left * sgn;
    j[sh] = j[0] + out * bones.shoulder;
    let raise_dir = t_fwd * arm.azimuth.cos() + out * arm.azimuth.sin();
    let upper = -trunk * arm.elevation.cos() + raise_dir * arm.elevation.sin();
    j[el] = j[sh] + upper * bones.upper_arm;
    // The forearm bends toward the front/up of the upper arm.
    let bend = {
        let p = t_fwd + trunk * 0.3;
        let perp = p - upper * upper.dot(&p);
        if perp.norm() > 1e-6 {
            perp.normalize()
        } else {
            trunk
        }
    };
    let fore = upper * arm.elbow.cos() + bend * arm.elbow.sin();
    j[wr] = j[el] + fore * bones.forearm;
}

/// Writes the hip, knee and ankle of `side` (0 left, 1 right) into `j`.
fn leg_joints(
    bones: &BoneLengths,
    leg: &Leg,
    f: &BodyFrame,
    side: usize,
    j: &mut [Vector3<f64>; JOINTS],
) {
    let (sgn, hp, kn, an) = if side == 0 {
        (1.0, 6, 7, 8)
    } else {
        (-1.0, 12, 13, 14)
    };
    let root = Vector3::<f64>::zeros();
    let hip_out = f.left * sgn;
    j[hp] = root + hip_out * bones.hip;
    let thigh_axis = rotate(-f.up, f.left, -leg.flexion);
    let thigh = rotate(thigh_axis, f.fwd, sgn * leg.abduction);
    j[kn] = j[hp] + thigh * bones.thigh;
    let shin = rotate(thigh, f.left, leg.knee);
    j[an] = j[kn] + shin * bones.shin;
}

/// The joints `j` (relative to the BodyCenter) moved to the floor point `base`, the
/// pelvis lifted so that the lowest ankle is at ankle height.
fn on_the_floor(
    bones: &BoneLengths,
    j: &[Vector3<f64>; JOINTS],
    up: Vector3<f64>,
    base: Vector3<f64>,
) -> [Vector3<f64>; JOINTS] {
    let ankle_height = 0.18 * bones.shin;
    let lowest = j[8].dot(&up).min(j[14].dot(&up));
    let lift = up * (ankle_height - lowest);
    std::array::from_fn(|i| base + lift + j[i])
}

/// The body volumes around the world joints `jw` (see [`Body::capsules`]), scaled
/// with the torso length.
fn body_capsules(
    bones: &BoneLengths,
    jw: &[Vector3<f64>; JOINTS],
    trunk: Vector3<f64>,
    head_dir: Vector3<f64>,
) -> [Capsule; CAPSULES] {
    let s = bones.torso / 470.0;
    let cap = |a: Vector3<f64>, b: Vector3<f64>, radius: f64| Capsule { a, b, radius };
    let head_top = jw[1] + head_dir * 40.0 * s + trunk * 50.0 * s;
    [
        cap(jw[2], jw[0] - trunk * 40.0 * s, 135.0 * s),
        cap(jw[6], jw[12], 95.0 * s),
        cap(jw[3], jw[9], 60.0 * s),
        cap(jw[0] + trunk * 60.0 * s, head_top, 95.0 * s),
        cap(jw[3], jw[4], 48.0 * s),
        cap(jw[4], jw[5], 40.0 * s),
        cap(jw[6], jw[7], 72.0 * s),
        cap(jw[7], jw[8], 52.0 * s),
        cap(jw[9], jw[10], 48.0 * s),
        cap(jw[10], jw[11], 40.0 * s),
        cap(jw[12], jw[13], 72.0 * s),
        cap(jw[13], jw[14], 52.0 * s),
    ]
}

/// The neutral standing pose (arms relaxed, legs straight) of a person with these
/// bones, relative to the BodyCenter, in the person frame (x forward, y left, z up), mm.
/// It is the mean pose an uncertain estimator regresses toward.
pub fn neutral_pose(bones: &BoneLengths) -> [Vector3<f64>; JOINTS] {
    let d = PI / 180.0;
    let arm = Arm {
        elevation: 10.0 * d,
        azimuth: 40.0 * d,
        elbow: 15.0 * d,
    };
    let leg = Leg {
        flexion: 0.0,
        abduction: 4.0 * d,
        knee: 3.0 * d,
    };
    let angles = Angles {
        arms: [arm; 2],
        legs: [leg; 2],
        ..Angles::default()
    };
    let frame = Ground::new(Vector3::z(), Vector3::zeros());
    let body = build_body(bones, &angles, [0.0, 0.0], 0.0, &frame);
    let root = body.pose.joints[2].cast::<f64>();
    std::array::from_fn(|j| body.pose.joints[j].cast::<f64>() - root)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::skeleton::BONES;

    fn ground() -> Ground {
        Ground::new(Vector3::new(0.0, -1.0, 0.0), Vector3::zeros())
    }

    fn bones() -> BoneLengths {
        BoneLengths {
            torso: 470.0,
            head: 200.0,
            shoulder: 160.0,
            upper_arm: 290.0,
            forearm: 250.0,
            hip: 110.0,
            thigh: 420.0,
            shin: 410.0,
        }
    }

    fn all_activities() -> [Activity; 4] {
        [
            Activity::Standing,
            Activity::Walking,
            Activity::Seated,
            Activity::Posing,
        ]
    }

    fn person(activity: Activity, seed: u64) -> Person {
        let walk = (activity == Activity::Walking).then_some((900.0, 0.8, 0.3));
        Person::new(bones(), activity, [100.0, -200.0], 0.7, walk, seed)
    }

    #[test]
    fn bone_lengths_are_kept_in_every_pose() {
        let g = ground();
        for act in all_activities() {
            for seed in 0..5 {
                let p = person(act, seed);
                for k in 0..60 {
                    let body = p.body_at(k as f64 * 0.37, &g).unwrap();
                    let b = body.pose.bone_lengths();
                    let want = [
                        470.0, 200.0, 160.0, 290.0, 250.0, 110.0, 420.0, 410.0, 160.0, 290.0,
                        250.0, 110.0, 420.0, 410.0,
                    ];
                    for (i, (&got, &w)) in b.iter().zip(want.iter()).enumerate() {
                        assert!(
                            (got as f64 - w).abs() < 0.5,
                            "{act:?} bone {:?}: {got} vs {w}",
                            BONES[i]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn lowest_ankle_rests_on_the_floor() {
        let g = ground();
        for act in all_activities() {
            let p = person(act, 3);
            for k in 0..100 {
                let body = p.body_at(k as f64 * 0.1, &g).unwrap();
                let h = |j: usize| body.pose.joints[j].cast::<f64>().dot(&g.up);
                let low = h(8).min(h(14));
                assert!((low - 0.18 * 410.0).abs() < 1e-2, "{act:?}: {low}");
                for j in 0..JOINTS {
                    assert!(h(j) > 0.0, "{act:?} joint {j} below the floor");
                }
            }
        }
    }

    #[test]
    fn motion_is_smooth_at_30_fps() {
        let g = ground();
        for act in all_activities() {
            let p = person(act, 11);
            let mut prev = p.body_at(0.0, &g).unwrap().pose;
            for k in 1..900 {
                let cur = p.body_at(k as f64 / 30.0, &g).unwrap().pose;
                for j in 0..JOINTS {
                    let step = (cur.joints[j] - prev.joints[j]).norm();
                    // 150 mm per frame = 4.5 m/s: faster than any limb here moves.
                    assert!(
                        step < 150.0,
                        "{act:?} joint {j} jumped {step} mm at frame {k}"
                    );
                }
                prev = cur;
            }
        }
    }
}
