//! What a camera would add to the views of the people estimated so far in an
//! active-view: whom it would see (in its image, past nobody), how many views of them
//! there already are, and how new its direction is for each of them.
//!
//! [`Coverage`] remembers, over one active-view, every person the views estimated (a
//! root position and the cameras that detected them), from the policy's own pose
//! estimates only. [`Coverage::candidate`] describes a camera against that memory. In
//! multi-target mode the fused error of the people falls most where a view adds a first
//! or second view of someone, or a direction no view took yet; a selector that knows
//! only the cameras visited cannot tell which camera does that.

use crate::algo::front::{blocked, torso_front};
use crate::algo::rig::Rig;
use crate::algo::skeleton::{MAX_PEOPLE, Pose, ROOT};
use std::f32::consts::PI;

/// Values of [`Coverage::candidate`].
pub const COVERAGE_LEN: usize = 4;

/// Estimates of two views whose roots are closer than this are the same person, mm.
const SAME_PERSON_MM: f32 = 600.0;

/// A person estimated in the active-view so far.
#[derive(Clone, Debug)]
struct Known {
    /// The latest estimate.
    pose: Pose,
    /// Cameras that detected them, in order.
    seen_from: Vec<usize>,
}

/// The people estimated in the current active-view and the cameras that saw them.
#[derive(Clone, Debug)]
pub struct Coverage {
    /// [`MAX_PEOPLE`] slots, sized once; the first `count` hold the people known.
    slots: Vec<Known>,
    count: usize,
    /// The known people's latest poses, in slot order (for the ray tests).
    poses: Vec<Pose>,
    /// Per known person: whether the current view matched them (scratch).
    matched: Vec<bool>,
}

impl Coverage {
    /// An empty memory for a rig of `cameras` cameras (sized once, so that observing
    /// allocates nothing).
    pub fn new(cameras: usize) -> Self {
        let slots = (0..MAX_PEOPLE)
            .map(|_| Known {
                pose: Pose::missing(),
                seen_from: Vec::with_capacity(cameras),
            })
            .collect();
        Self {
            slots,
            count: 0,
            poses: Vec::with_capacity(MAX_PEOPLE),
            matched: Vec::with_capacity(MAX_PEOPLE),
        }
    }

    /// Forgets everyone: a new active-view starts.
    pub fn reset(&mut self) {
        self.count = 0;
        self.poses.clear();
    }

    /// People known so far.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether nobody is known.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The people known so far.
    fn known(&self) -> &[Known] {
        &self.slots[..self.count]
    }

    /// Records the estimates `people` of the view from `camera`: each is the nearest
    /// known person within [`SAME_PERSON_MM`] not yet matched in this view, or someone
    /// new (while fewer than [`MAX_PEOPLE`] are known). Estimates without a root are
    /// ignored.
    pub fn observe(&mut self, camera: usize, people: &[Pose]) {
        self.matched.clear();
        self.matched.resize(self.count, false);
        for p in people.iter().filter(|p| p.has(ROOT)) {
            let root = p.joints[ROOT];
            let nearest = self
                .known()
                .iter()
                .enumerate()
                .filter(|(i, _)| !self.matched[*i])
                .map(|(i, k)| (i, (k.pose.joints[ROOT] - root).norm()))
                .filter(|&(_, d)| d < SAME_PERSON_MM)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let i = match nearest {
                Some((i, _)) => i,
                None if self.count < MAX_PEOPLE => {
                    self.slots[self.count].seen_from.clear();
                    self.count += 1;
                    self.matched.push(false);
                    self.count - 1
                }
                None => continue,
            };
            let k = &mut self.slots[i];
            k.pose = *p;
            if !k.seen_from.contains(&camera) {
                k.seen_from.push(camera);
            }
            self.matched[i] = true;
        }
        self.poses.clear();
        self.poses
            .extend(self.slots[..self.count].iter().map(|k| k.pose));
    }

    /// How the rig camera `camera` would add to the known people's views: the means
    /// over them of
    /// 1. whether it sees them (their root in its image, no other known person in the
    ///    way), over one plus their views so far;
    /// 2. that, times how new its direction is for them: the smallest angle at their
    ///    root to a camera that saw them, in units of pi (1 if none did);
    /// 3. whether it sees them while they have fewer than two views;
    /// 4. item 1 times how squarely it faces their torso front (0 where unknown or
    ///    from behind).
    ///
    /// All 0 while nobody is known. With `only` set, the means are over one known
    /// person: the one nearest `only`'s root (the single-target agent's target).
    pub fn candidate(&self, rig: &Rig, camera: usize, only: Option<&Pose>) -> [f32; COVERAGE_LEN] {
        let cam = &rig.cameras()[camera];
        let centre = cam.centre_mm.cast::<f32>();
        let chosen = only.filter(|t| t.has(ROOT)).and_then(|t| {
            self.known()
                .iter()
                .enumerate()
                .map(|(i, k)| (i, (k.pose.joints[ROOT] - t.joints[ROOT]).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
        });
        if only.is_some() && chosen.is_none() {
            return [0.0; COVERAGE_LEN];
        }
        let mut sum = [0.0f32; COVERAGE_LEN];
        let mut n = 0.0f32;
        for (i, k) in self.known().iter().enumerate() {
            if chosen.is_some_and(|c| c != i) {
                continue;
            }
            n += 1.0;
            let root = k.pose.joints[ROOT];
            let in_image = cam
                .project(&root.cast::<f64>())
                .is_some_and(|px| cam.in_image(&px));
            if !in_image || blocked(&centre, &k.pose, &self.poses) {
                continue;
            }
            let Some(dir) = (centre - root).try_normalize(1e-6) else {
                continue;
            };
            let views = k.seen_from.len() as f32;
            let novelty = k
                .seen_from
                .iter()
                .filter_map(|&v| {
                    let d =
                        (rig.cameras()[v].centre_mm.cast::<f32>() - root).try_normalize(1e-6)?;
                    Some(d.dot(&dir).clamp(-1.0, 1.0).acos() / PI)
                })
                .fold(1.0f32, f32::min);
            let facing = torso_front(&k.pose).map_or(0.0, |f| f.dot(&dir).max(0.0));
            let share = 1.0 / (1.0 + views);
            sum[0] += share;
            sum[1] += share * novelty;
            sum[2] += if views < 2.0 { 1.0 } else { 0.0 };
            sum[3] += share * facing;
        }
        if n == 0.0 {
            return [0.0; COVERAGE_LEN];
        }
        sum.map(|s| s / n)
    }

    /// The known people's latest estimates.
    pub fn people(&self) -> &[Pose] {
        &self.poses
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A root-only pose at `root`.
    fn at(root: Vector3<f32>) -> Pose {
        let mut p = Pose::missing();
        p.joints[ROOT] = root;
        p
    }

    #[test]
    fn a_second_view_of_someone_counts_less_than_a_first() {
        let rig = Rig::panoptic_hd();
        let centre = rig.sphere().centre_mm.cast::<f32>();
        let person = at(centre + Vector3::new(0.0, 0.0, 0.0));
        let mut cov = Coverage::new(rig.len());
        assert_eq!(cov.candidate(&rig, 3, None), [0.0; COVERAGE_LEN]);
        cov.observe(0, &[person]);
        let once = cov.candidate(&rig, 3, None);
        cov.observe(1, &[person]);
        let twice = cov.candidate(&rig, 3, None);
        assert_eq!(cov.len(), 1);
        assert!(once[0] > 0.0, "{once:?}");
        assert!(twice[0] < once[0], "{once:?} {twice:?}");
        // Seen from 0 and 1 now: no longer short of views.
        assert_eq!(twice[2], 0.0);
        // A camera already used adds no new direction.
        assert_eq!(cov.candidate(&rig, 0, None)[1], 0.0);
        cov.reset();
        assert!(cov.is_empty());
    }

    #[test]
    fn nearby_estimates_are_one_person_and_far_ones_two() {
        let rig = Rig::panoptic_hd();
        let c = rig.sphere().centre_mm.cast::<f32>();
        let mut cov = Coverage::new(rig.len());
        cov.observe(0, &[at(c), at(c + Vector3::new(2000.0, 0.0, 0.0))]);
        cov.observe(1, &[at(c + Vector3::new(100.0, 0.0, 0.0))]);
        assert_eq!(cov.len(), 2);
        assert_eq!(cov.people().len(), 2);
    }
}
