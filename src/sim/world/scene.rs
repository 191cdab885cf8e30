//! Scenes of the synthetic world: who is where, doing what, deterministic from a seed.

use super::body::{Activity, Body, BoneLengths, Ground, Person};
use super::recording::Recording;
use crate::algo::rig::Rig;
use crate::algo::skeleton::{MAX_PEOPLE, Pose};
use crate::io::panoptic;
use nalgebra::Vector3;
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// The kinds of scene, mirroring the Panoptic splits used by Pose-DRL.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// One person in varied full-body poses ("Pose" split).
    Pose,
    /// Three to five people standing and walking, occluding each other ("Ultimatum").
    Ultimatum,
    /// Six to eight people in a circle, seated or standing, heavy occlusion ("Mafia").
    Mafia,
}

impl SceneKind {
    /// All kinds, in table order.
    pub const ALL: [SceneKind; 3] = [SceneKind::Mafia, SceneKind::Ultimatum, SceneKind::Pose];

    /// Lower-case name as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Pose => "pose",
            SceneKind::Ultimatum => "ultimatum",
            SceneKind::Mafia => "mafia",
        }
    }
}

/// Which seed stream a scene comes from; the streams never share a scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Scenes for training.
    Train,
    /// Scenes for validation and tuning.
    Val,
    /// Scenes for the final evaluation only.
    Test,
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash step (used to derive seeds).
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of scene `index` of a kind and split. The split and kind occupy their own
/// bits of the hashed key, so no two (kind, split, index) triples share a seed stream.
pub fn scene_seed(kind: SceneKind, split: Split, index: u32) -> u64 {
    let k = kind as u64;
    let s = split as u64;
    mix64((s << 60) | (k << 56) | u64::from(index))
}

/// Bone lengths of the real people in the vendored Panoptic skeleton frames
/// (`src/data/body3DScene_*.json`, sequence 160906_band1), one entry per body id.
pub fn real_bone_lengths() -> &'static [BoneLengths] {
    static BONES: OnceLock<Vec<BoneLengths>> = OnceLock::new();
    BONES.get_or_init(|| {
        let files = [
            include_str!("../../data/body3DScene_00000168.json"),
            include_str!("../../data/body3DScene_00000177.json"),
            include_str!("../../data/body3DScene_00000187.json"),
        ];
        let mut by_id: Vec<(i64, Vec<Pose>)> = Vec::new();
        for text in files {
            // The vendored files are checked by a unit test; a parse failure here would be
            // a build defect, so it only drops that file.
            let Ok(frame) = panoptic::parse_body_frame(text, Path::new("src/data")) else {
                continue;
            };
            for body in frame.bodies {
                match by_id.iter_mut().find(|(id, _)| *id == body.id) {
                    Some((_, v)) => v.push(body.pose),
                    None => by_id.push((body.id, vec![body.pose])),
                }
            }
        }
        by_id
            .iter()
            .filter_map(|(_, poses)| BoneLengths::from_real_frames(poses))
            .collect()
    })
}

/// One scene: its people and the ground they stand on.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Kind of scene.
    pub kind: SceneKind,
    /// Seed stream it came from.
    pub split: Split,
    /// Index within the stream.
    pub index: u32,
    /// The seed all of its randomness derives from.
    pub seed: u64,
    /// Up direction and floor.
    pub ground: Ground,
    /// The people (at most [`MAX_PEOPLE`] in the scene at any instant).
    pub people: Vec<Person>,
    /// The skeleton recording the people follow, if any ([`Scene::with_recording`]).
    pub recording: Option<Arc<Recording>>,
}

impl Scene {
    /// Generates scene `index` of `kind` from the `split` stream, laid out under the
    /// centre of `rig`'s camera sphere. The floor is the Panoptic convention: the plane
    /// y = 0 with y pointing down.
    pub fn generate(kind: SceneKind, split: Split, index: u32, rig: &Rig) -> Self {
        let seed = scene_seed(kind, split, index);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = rig.sphere().centre_mm;
        let ground = Ground::new(Vector3::new(0.0, -1.0, 0.0), Vector3::new(c.x, 0.0, c.z));
        let real = real_bone_lengths();
        let bones = |rng: &mut ChaCha8Rng| {
            let base = real[rng.random_range(0..real.len())];
            base.scaled(rng.random_range(0.92..1.08))
        };
        let mut people = Vec::new();
        match kind {
            SceneKind::Pose => {
                let r = rng.random_range(0.0..300.0);
                let a = rng.random_range(-PI..PI);
                let heading = rng.random_range(-PI..PI);
                let b = bones(&mut rng);
                people.push(Person::new(
                    b,
                    Activity::Posing,
                    [r * a.cos(), r * a.sin()],
                    heading,
                    None,
                    rng.random(),
                ));
            }
            SceneKind::Ultimatum => {
                // Standing people at spots, walking people on circles of their own; every
                // path keeps 600 mm clear of every other. Rejection sampling is bounded:
                // after many tries the clearance is dropped.
                let n = rng.random_range(3..=5);
                let mut spots: Vec<[f64; 2]> = Vec::new();
                let mut circles: Vec<([f64; 2], f64)> = Vec::new();
                let clear = 600.0;
                let mut tries = 0u32;
                while people.len() < n {
                    tries += 1;
                    let strict = tries < 20_000;
                    let walking = circles.len() < 2 && rng.random::<f64>() < 0.4;
                    let r = rng.random_range(0.0..1.0_f64).sqrt() * 1300.0;
                    let a = rng.random_range(-PI..PI);
                    let p = [r * a.cos(), r * a.sin()];
                    let dist = |q: &[f64; 2]| (q[0] - p[0]).hypot(q[1] - p[1]);
                    let b = bones(&mut rng);
                    if walking {
                        let radius = rng.random_range(400.0..800.0);
                        let clash = spots.iter().any(|s| (dist(s) - radius).abs() < clear)
                            || circles.iter().any(|(c, cr)| {
                                let d = dist(c);
                                d < radius + cr + clear && (radius - cr).abs() - d < clear
                            });
                        if strict && clash {
                            continue;
                        }
                        circles.push((p, radius));
                        let omega = rng.random_range(350.0..850.0) / radius
                            * if rng.random::<bool>() { 1.0 } else { -1.0 };
                        let start = rng.random_range(-PI..PI);
                        people.push(Person::new(
                            b,
                            Activity::Walking,
                            p,
                            0.0,
                            Some((radius, omega, start)),
                            rng.random(),
                        ));
                    } else {
                        let clash = spots.iter().any(|s| dist(s) < 700.0)
                            || circles.iter().any(|(c, cr)| (dist(c) - cr).abs() < clear);
                        if strict && clash {
                            continue;
                        }
                        spots.push(p);
                        // Facing the centre, with a wide spread.
                        let look = (-p[1]).atan2(-p[0]) + rng.random_range(-1.2..1.2);
                        people.push(Person::new(
                            b,
                            Activity::Standing,
                            p,
                            look,
                            None,
                            rng.random(),
                        ));
                    }
                }
            }
            SceneKind::Mafia => {
                let n = rng.random_range(6..=8);
                let radius = rng.random_range(1200.0..1600.0);
                let start = rng.random_range(-PI..PI);
                for i in 0..n {
                    let a = start + 2.0 * PI * i as f64 / n as f64 + rng.random_range(-0.15..0.15);
                    let p = [radius * a.cos(), radius * a.sin()];
                    let heading = a + PI + rng.random_range(-0.45..0.45);
                    let act = if rng.random::<f64>() < 0.7 {
                        Activity::Seated
                    } else {
                        Activity::Standing
                    };
                    let b = bones(&mut rng);
                    people.push(Person::new(b, act, p, heading, None, rng.random()));
                }
            }
        }
        debug_assert!(people.len() <= MAX_PEOPLE);
        Self {
            kind,
            split,
            index,
            seed,
            ground,
            people,
            recording: None,
        }
    }

    /// This scene with its people replaced by the people of `recording`, who follow
    /// the recorded skeletons; the seed (the estimator's noise) stays.
    pub fn with_recording(mut self, recording: Arc<Recording>) -> Self {
        self.people = (0..recording.len())
            .map(|i| Person::recorded(recording.clone(), i))
            .collect();
        self.recording = Some(recording);
        self
    }

    /// The body of everyone in the scene at scene time `t` (seconds), in the order of
    /// [`Scene::people`], written into `out` (cleared first). A recorded person who is
    /// not in the scene at `t` has no body.
    pub fn bodies_at(&self, t: f64, out: &mut Vec<Body>) {
        out.clear();
        out.extend(
            self.people
                .iter()
                .enumerate()
                .filter_map(|(i, p)| p.body_at(t, &self.ground).map(|b| Body { person: i, ..b })),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_bone_lengths_come_from_three_people() {
        let b = real_bone_lengths();
        assert_eq!(b.len(), 3);
        for l in b {
            assert!((350.0..550.0).contains(&l.torso), "{l:?}");
            assert!((330.0..480.0).contains(&l.thigh), "{l:?}");
            assert!((200.0..340.0).contains(&l.upper_arm), "{l:?}");
        }
    }

    #[test]
    fn scene_kinds_have_the_right_head_counts() {
        let rig = Rig::panoptic_hd();
        for i in 0..20 {
            assert_eq!(
                Scene::generate(SceneKind::Pose, Split::Train, i, &rig)
                    .people
                    .len(),
                1
            );
            let u = Scene::generate(SceneKind::Ultimatum, Split::Val, i, &rig)
                .people
                .len();
            assert!((3..=5).contains(&u));
            let m = Scene::generate(SceneKind::Mafia, Split::Test, i, &rig)
                .people
                .len();
            assert!((6..=8).contains(&m));
        }
    }

    #[test]
    fn splits_never_share_a_seed() {
        let mut seen = std::collections::HashSet::new();
        for kind in SceneKind::ALL {
            for split in [Split::Train, Split::Val, Split::Test] {
                for i in 0..2000 {
                    assert!(seen.insert(scene_seed(kind, split, i)));
                }
            }
        }
    }

    #[test]
    fn people_in_a_scene_never_walk_through_each_other() {
        let rig = Rig::panoptic_hd();
        let mut bodies = Vec::new();
        for kind in [SceneKind::Ultimatum, SceneKind::Mafia] {
            for (i, step) in (0..40).flat_map(|i| (0..60).map(move |s| (i, s))) {
                let s = Scene::generate(kind, Split::Train, i, &rig);
                s.bodies_at(step as f64 * 0.5, &mut bodies);
                for a in 0..bodies.len() {
                    for b in a + 1..bodies.len() {
                        let d = bodies[a].pose.joints[2] - bodies[b].pose.joints[2];
                        assert!(d.norm() > 350.0, "{kind:?} {i}: people {a} and {b} overlap");
                    }
                }
            }
        }
    }
}
