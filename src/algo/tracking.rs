//! Who is who across views: the people tracked through the active-views, each with an
//! appearance model, and how one view's detections are matched to them.
//!
//! The cost of giving detection r to person j is the appearance cost of docs/method.md,
//! `||u_r - m_j||^2`, weighed by where the detection stands: its estimated root (pelvis)
//! against where the person was last seen. People walk at most [`WALK_MM_PER_S`], so a
//! detection beyond the person's reach cannot be them (infinite cost); one that stands
//! within [`NEAR_MM`] of where they stood in the same scene frame (a time-freeze) or a
//! moment ago probably is, and its appearance cost counts half (it may be up to twice the
//! threshold). The Hungarian algorithm then takes the cheapest assignment, and an
//! assignment costing more than the threshold (0.5) means "not this person".
//!
//! A person's appearance model is the mean of the first [`MODEL_SAMPLES`] features
//! matched on appearance alone from detections at most [`CLEAN_OCCLUDED`] covered by
//! others (until one is, the feature of the covered detection that started them); a
//! detection matched only thanks to where it stands, or covered, is fused but does not
//! train the model (an occluder's appearance leaks into its
//! feature). A new person starts only from a detection at most [`START_OCCLUDED`]
//! covered: a mostly hidden detection like nobody tracked is more likely a tracked
//! person whose feature the occluder spoiled than someone new.
//!
//! Fixed-size arrays, no allocation: the control cycle calls this.

use crate::algo::matching::{COST_THRESHOLD, assign, cost};
use crate::algo::skeleton::MAX_PEOPLE;
use crate::msg::FEATURE_DIM;
use nalgebra::Vector3;

/// Appearance samples averaged into a person's model (docs/method.md: L = 10).
pub const MODEL_SAMPLES: u32 = 10;

/// Within this distance of where a person stood a moment ago, a detection probably is
/// that person, mm (people stand at least a shoulder width apart).
pub const NEAR_MM: f32 = 400.0;

/// "A moment ago" for [`NEAR_MM`], s: a walking person moves about 0.3 m in it.
pub const NEAR_S: f64 = 0.2;

/// A detection farther than this plus the walk since from where a person was last
/// seen cannot be them, mm (covers the estimator's root error).
pub const REACH_MM: f32 = 1000.0;

/// The fastest a tracked person moves, mm/s (a brisk walk).
pub const WALK_MM_PER_S: f32 = 2000.0;

/// Most of a detection's joints covered by others for its feature to train a model.
pub const CLEAN_OCCLUDED: f32 = 0.2;

/// Most of a detection's joints covered by others for it to start a new person.
pub const START_OCCLUDED: f32 = 0.5;

/// What the matcher reads of one detection.
#[derive(Clone, Copy, Debug)]
pub struct Sighting<'a> {
    /// Unit appearance feature.
    pub feature: &'a [f32; FEATURE_DIM],
    /// Estimated root (pelvis) position in the world frame, mm, if estimated.
    pub root_mm: Option<Vector3<f32>>,
    /// Fraction of its joints covered by other people (as a person segmentation shows).
    pub occluded: f32,
}

/// When a view was taken: its scene frame and its time on the loop's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ViewTime {
    /// Scene frame the image shows (the same frame over a time-freeze).
    pub frame: u64,
    /// When the view was taken, ns.
    pub ns: u64,
}

impl ViewTime {
    /// Scene time from `earlier` to this view, s: none within one scene frame.
    fn since(&self, earlier: &ViewTime) -> f64 {
        if self.frame == earlier.frame {
            0.0
        } else {
            self.ns.saturating_sub(earlier.ns) as f64 * 1e-9
        }
    }
}

/// One tracked person.
#[derive(Clone, Copy, Debug)]
pub struct PersonTrack {
    model: [f32; FEATURE_DIM],
    model_samples: u32,
    /// Whether the model holds only features at most [`CLEAN_OCCLUDED`] covered.
    model_clean: bool,
    /// Where and when the person was last seen.
    last_seen: Option<(Vector3<f32>, ViewTime)>,
}

impl PersonTrack {
    const EMPTY: Self = Self {
        model: [0.0; FEATURE_DIM],
        model_samples: 0,
        model_clean: false,
        last_seen: None,
    };

    /// The appearance model: the mean of the features it was trained on.
    pub fn model(&self) -> &[f32; FEATURE_DIM] {
        &self.model
    }

    /// The cost of `s` being this person at `at`.
    fn cost(&self, s: &Sighting, at: &ViewTime) -> Cost {
        let appearance = cost(s.feature, &self.model);
        let place = match (self.last_seen, s.root_mm) {
            (Some((root, seen)), Some(r)) => {
                let dt = at.since(&seen);
                let d = (r - root).norm();
                if d > REACH_MM + WALK_MM_PER_S * dt as f32 {
                    Place::OutOfReach
                } else if dt <= NEAR_S && d <= NEAR_MM {
                    Place::Near
                } else {
                    Place::Unknown
                }
            }
            _ => Place::Unknown,
        };
        Cost { appearance, place }
    }

    /// Adds a matched sighting at `at`; its feature trains the model if it matched on
    /// appearance alone and is hardly covered by others.
    fn add(&mut self, s: &Sighting, at: ViewTime, by_appearance: bool) {
        if let Some(r) = s.root_mm {
            self.last_seen = Some((r, at));
        }
        let clean = s.occluded <= CLEAN_OCCLUDED;
        if self.model_samples == 0 || (clean && !self.model_clean) {
            // A new person's first feature, or the first clean one: it replaces a
            // model learnt from a covered detection.
            self.model = *s.feature;
            self.model_samples = 1;
            self.model_clean = clean;
            return;
        }
        if by_appearance && clean && self.model_samples < MODEL_SAMPLES {
            let n = self.model_samples as f32;
            for (m, u) in self.model.iter_mut().zip(s.feature.iter()) {
                *m = (*m * n + u) / (n + 1.0);
            }
            self.model_samples += 1;
        }
    }
}

/// Where a detection stands relative to a tracked person.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Place {
    /// Beyond the person's reach: someone else.
    OutOfReach,
    /// Where the person stood a moment ago.
    Near,
    /// Nothing known either way.
    Unknown,
}

/// The parts of one detection-to-person cost.
#[derive(Clone, Copy, Debug)]
struct Cost {
    appearance: f32,
    place: Place,
}

impl Cost {
    /// The cost the assignment minimises.
    fn total(&self) -> f32 {
        match self.place {
            Place::OutOfReach => f32::INFINITY,
            Place::Near => 0.5 * self.appearance,
            Place::Unknown => self.appearance,
        }
    }
}

/// How one view's detections were matched.
#[derive(Clone, Copy, Debug)]
pub struct ViewMatch {
    /// Per tracked person, the detection assigned to them.
    pub assigned: [Option<usize>; MAX_PEOPLE],
    /// Per detection, whether it matched its person on appearance alone.
    by_appearance: [bool; MAX_PEOPLE],
    /// Per detection, whether it looks like nobody tracked and is seen well enough to
    /// start a new person.
    unknown: [bool; MAX_PEOPLE],
    /// Detections considered.
    pub detections: usize,
    /// People tracked when the view was matched.
    pub people: usize,
}

impl ViewMatch {
    /// The person detection `r` went to, if any.
    pub fn person_of(&self, r: usize) -> Option<usize> {
        self.assigned[..self.people]
            .iter()
            .position(|a| *a == Some(r))
    }
}

/// The people tracked so far (the first [`Tracker::people`] slots).
#[derive(Clone, Copy, Debug)]
pub struct Tracker {
    tracks: [PersonTrack; MAX_PEOPLE],
    people: usize,
}

impl Default for Tracker {
    fn default() -> Self {
        Self::new()
    }
}

impl Tracker {
    /// Nobody tracked.
    pub const fn new() -> Self {
        Self {
            tracks: [PersonTrack::EMPTY; MAX_PEOPLE],
            people: 0,
        }
    }

    /// People tracked.
    pub fn people(&self) -> usize {
        self.people
    }

    /// Person `j`'s track.
    pub fn track(&self, j: usize) -> &PersonTrack {
        &self.tracks[j]
    }

    /// Matches one view's detections (at most [`MAX_PEOPLE`]) to the tracked people.
    /// Pure: the tracks change only in [`Self::add`].
    pub fn match_view(&self, sightings: &[Sighting], at: ViewTime) -> ViewMatch {
        let rows = sightings.len().min(MAX_PEOPLE);
        let cols = self.people;
        let mut total = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
        let mut appearance_ok = [[false; MAX_PEOPLE]; MAX_PEOPLE];
        let mut unknown = [false; MAX_PEOPLE];
        for (r, s) in sightings[..rows].iter().enumerate() {
            let mut like_anyone = false;
            for (j, t) in self.tracks[..cols].iter().enumerate() {
                let c = t.cost(s, &at);
                total[r][j] = c.total();
                appearance_ok[r][j] =
                    c.appearance <= COST_THRESHOLD && c.place != Place::OutOfReach;
                like_anyone |= total[r][j] <= COST_THRESHOLD;
            }
            unknown[r] = !like_anyone && s.occluded <= START_OCCLUDED;
        }
        let assigned = assign(&total, rows, cols, COST_THRESHOLD);
        let mut by_appearance = [false; MAX_PEOPLE];
        for (j, a) in assigned[..cols].iter().enumerate() {
            if let Some(r) = *a {
                by_appearance[r] = appearance_ok[r][j];
            }
        }
        ViewMatch {
            assigned,
            by_appearance,
            unknown,
            detections: rows,
            people: cols,
        }
    }

    /// Adds the matched view: the assigned detections to their people, and new people
    /// for detections like nobody tracked while slots last. Returns, per detection, the
    /// person it went to (None: like someone but not assigned, or no slot left).
    pub fn add(
        &mut self,
        sightings: &[Sighting],
        m: &ViewMatch,
        at: ViewTime,
    ) -> [Option<usize>; MAX_PEOPLE] {
        let mut person_of = [None; MAX_PEOPLE];
        for (j, a) in m.assigned[..m.people].iter().enumerate() {
            if let Some(r) = *a {
                self.tracks[j].add(&sightings[r], at, m.by_appearance[r]);
                person_of[r] = Some(j);
            }
        }
        for r in 0..m.detections {
            if person_of[r].is_none() && m.unknown[r] && self.people < MAX_PEOPLE {
                let j = self.people;
                self.tracks[j] = PersonTrack::EMPTY;
                self.tracks[j].add(&sightings[r], at, true);
                self.people += 1;
                person_of[r] = Some(j);
            }
        }
        person_of
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(k: usize) -> [f32; FEATURE_DIM] {
        let mut f = [0.0; FEATURE_DIM];
        f[k] = 1.0;
        f
    }

    /// A unit feature between axes `a` (weight `w`) and `b`.
    fn blend(a: usize, b: usize, w: f32) -> [f32; FEATURE_DIM] {
        let mut f = [0.0; FEATURE_DIM];
        f[a] = w;
        f[b] = (1.0 - w * w).sqrt();
        f
    }

    fn at(frame: u64, s: f64) -> ViewTime {
        ViewTime {
            frame,
            ns: (s * 1e9) as u64,
        }
    }

    fn seen<'a>(f: &'a [f32; FEATURE_DIM], x: f32) -> Sighting<'a> {
        Sighting {
            feature: f,
            root_mm: Some(Vector3::new(x, 0.0, 0.0)),
            occluded: 0.0,
        }
    }

    /// Tracks one view and returns where each detection went.
    fn view(t: &mut Tracker, s: &[Sighting], when: ViewTime) -> [Option<usize>; MAX_PEOPLE] {
        let m = t.match_view(s, when);
        t.add(s, &m, when)
    }

    #[test]
    fn people_unlike_each_other_get_their_own_tracks_and_keep_them() {
        let mut t = Tracker::new();
        let (a, b) = (unit(0), unit(1));
        let got = view(&mut t, &[seen(&a, 0.0), seen(&b, 1500.0)], at(0, 0.0));
        assert_eq!(got[..2], [Some(0), Some(1)]);
        // Seen again in the other order, far from before (a later frame, 5 s on).
        let got = view(&mut t, &[seen(&b, 6000.0), seen(&a, -3000.0)], at(10, 5.0));
        assert_eq!(got[..2], [Some(1), Some(0)]);
        assert_eq!(t.people(), 2);
    }

    #[test]
    fn a_detection_where_the_person_stands_is_them_despite_its_appearance() {
        let mut t = Tracker::new();
        let a = unit(0);
        view(&mut t, &[seen(&a, 0.0)], at(3, 0.0));
        // Cost 2 - 2 cos: cos 0.65 gives 0.7, over the threshold on appearance alone.
        let odd = blend(0, 1, 0.65);
        let same_frame = view(&mut t, &[seen(&odd, 150.0)], at(3, 1.5));
        assert_eq!(same_frame[0], Some(0), "same time-freeze, 150 mm away");
        assert_eq!(
            t.track(0).model_samples,
            1,
            "a match by place trains nothing"
        );
        let elsewhere = view(&mut t, &[seen(&odd, 900.0)], at(3, 2.0));
        assert_eq!(
            elsewhere[0],
            Some(1),
            "900 mm away it looks like someone new"
        );
    }

    #[test]
    fn a_detection_beyond_a_persons_reach_is_someone_else_even_if_alike() {
        let mut t = Tracker::new();
        let (a, a2) = (unit(0), blend(0, 1, 0.95));
        view(&mut t, &[seen(&a, 0.0)], at(0, 0.0));
        let got = view(&mut t, &[seen(&a2, 2500.0)], at(0, 1.0));
        assert_eq!(got[0], Some(1), "2.5 m away in the same time-freeze");
        // The same distance 1 s later (a new frame) is within a walk of 1 + 2 m.
        let mut t = Tracker::new();
        view(&mut t, &[seen(&a, 0.0)], at(0, 0.0));
        let got = view(&mut t, &[seen(&a2, 2500.0)], at(1, 1.0));
        assert_eq!(got[0], Some(0));
    }

    #[test]
    fn without_a_root_the_appearance_alone_decides() {
        let mut t = Tracker::new();
        let a = unit(0);
        view(&mut t, &[seen(&a, 0.0)], at(0, 0.0));
        let odd = blend(0, 1, 0.65);
        let s = Sighting {
            feature: &odd,
            root_mm: None,
            occluded: 0.0,
        };
        assert_eq!(view(&mut t, &[s], at(0, 0.1))[0], Some(1));
    }

    #[test]
    fn the_model_is_the_mean_of_its_first_samples() {
        let mut t = Tracker::new();
        let (a, a2) = (unit(0), blend(0, 1, 0.9));
        view(&mut t, &[seen(&a, 0.0)], at(0, 0.0));
        view(&mut t, &[seen(&a2, 0.0)], at(5, 5.0));
        let m = t.track(0).model();
        assert!((m[0] - 0.95).abs() < 1e-6 && (m[1] - a2[1] / 2.0).abs() < 1e-6);
        for i in 0..20 {
            view(&mut t, &[seen(&a, 0.0)], at(6 + i, 6.0 + i as f64));
        }
        assert_eq!(t.track(0).model_samples, MODEL_SAMPLES);
    }

    #[test]
    fn covered_detections_neither_train_models_nor_start_people() {
        let mut t = Tracker::new();
        let (a, b) = (unit(0), unit(1));
        view(&mut t, &[seen(&a, 0.0)], at(0, 0.0));
        let covered = Sighting {
            occluded: 0.4,
            ..seen(&a, 0.0)
        };
        assert_eq!(view(&mut t, &[covered], at(1, 1.0))[0], Some(0), "fused");
        assert_eq!(t.track(0).model_samples, 1, "but not learnt from");
        let hidden = Sighting {
            occluded: 0.6,
            ..seen(&b, 5000.0)
        };
        assert_eq!(view(&mut t, &[hidden], at(2, 2.0))[0], None);
        assert_eq!(t.people(), 1, "nobody new from a mostly hidden detection");
        assert_eq!(view(&mut t, &[seen(&b, 5000.0)], at(3, 3.0))[0], Some(1));
    }

    #[test]
    fn tracks_stop_at_the_slots_and_extra_detections_go_nowhere() {
        let mut t = Tracker::new();
        let feats: Vec<_> = (0..MAX_PEOPLE + 2).map(unit).collect();
        let s: Vec<_> = feats
            .iter()
            .enumerate()
            .map(|(i, f)| seen(f, 3000.0 * i as f32))
            .collect();
        let got = view(&mut t, &s, at(0, 0.0));
        assert_eq!(t.people(), MAX_PEOPLE);
        assert!(
            got.iter().all(|g| g.is_some()),
            "the first eight are tracked"
        );
        let m = t.match_view(&s[MAX_PEOPLE..], at(0, 0.1));
        assert_eq!(m.detections, 2);
        assert_eq!(m.person_of(0), None);
    }
}
