//! The active-view in progress: where it is ([`Phase`]), the people tracked through it
//! and their views, the rig cameras visited, and how a view's detections are matched to
//! those people and added to them. Pure state and arithmetic: no I/O, no allocation.

use crate::algo::fusion::fuse;
use crate::algo::policy::{EvidenceNeed, mean_confidence, mean_joint_confidence};
use crate::algo::rig::Rig;
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose, ROOT};
use crate::algo::tracking::{Sighting, Tracker, ViewMatch, ViewTime};
use crate::msg::{Detection, FusedEstimate, MAX_VIEWS, Observation};
use crate::platform::clock::{LoopNs, RealNs};
use nalgebra::Vector3;

/// One tracked person's views of the current active-view and last fused estimate
/// (who is who lives in the [`Tracker`], slot for slot).
#[derive(Clone, Copy, Debug)]
pub(super) struct Track {
    fused: Pose,
    views: [Pose; MAX_VIEWS],
    n_views: usize,
}

impl Track {
    fn empty() -> Self {
        Self {
            fused: Pose::missing(),
            views: [Pose::missing(); MAX_VIEWS],
            n_views: 0,
        }
    }

    /// The fused estimate of the last finished active-view.
    pub(super) fn fused(&self) -> Pose {
        self.fused
    }
}

/// Where the active-view is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Phase {
    /// Waiting for the first frame of a new scene frame at the current camera.
    AwaitFirst {
        /// Frame number the new active-view must be later than.
        after_frame: Option<u64>,
    },
    /// A view was taken and the policy is deciding (the camera holds).
    Deciding {
        /// When the request was handed over (real time).
        requested_ns: RealNs,
    },
    /// Flying to (or settled at) the next view's target.
    Moving {
        /// Time the camera settled at the target, if it has.
        settled_ns: Option<LoopNs>,
    },
}

/// The state of the active-view in progress (also what a view that is not taken puts
/// back, see [`ViewUndo`]).
#[derive(Clone)]
pub(super) struct ActiveView {
    pub(super) phase: Phase,
    /// Who is who.
    pub(super) tracker: Tracker,
    /// Per tracked person (the tracker's slots), the views of this active-view.
    pub(super) tracks: [Track; MAX_PEOPLE],
    pub(super) visited: heapless::Vec<usize, MAX_VIEWS>,
    /// The scene frame of the active-view's first view.
    pub(super) frame: u64,
    /// The scene frame of its latest view.
    last_frame: u64,
    /// When its first view was taken, ns of the loop's clock.
    pub(super) start_ns: LoopNs,
    /// Time spent flying between its views, ns.
    pub(super) travel_ns: u64,
}

/// The loop's state before a view was taken: a view whose feature map turns out not
/// finite is not taken (the next frame at that viewpoint is).
#[derive(Clone)]
pub(super) struct ViewUndo {
    pub(super) view: ActiveView,
    pub(super) views: u64,
    pub(super) free_camera_views: u64,
}

/// A view's detections matched to the tracked people.
pub(super) struct Matching {
    m: ViewMatch,
    at: ViewTime,
}

impl Matching {
    /// Detections considered.
    pub(super) fn detections(&self) -> usize {
        self.m.detections
    }

    /// The single-target agent's target (the first tracked person)'s detection.
    pub(super) fn target(&self) -> Option<usize> {
        if self.m.people > 0 {
            self.m.assigned[0]
        } else {
            None
        }
    }
}

impl ActiveView {
    /// Before the first view: waiting for a first frame, nobody tracked.
    pub(super) fn new() -> Self {
        Self {
            phase: Phase::AwaitFirst { after_frame: None },
            tracker: Tracker::new(),
            tracks: [Track::empty(); MAX_PEOPLE],
            visited: heapless::Vec::new(),
            frame: 0,
            last_frame: 0,
            start_ns: LoopNs::default(),
            travel_ns: 0,
        }
    }

    /// Matches `obs`'s detections, seen at `now`, to the tracked people (pure: the
    /// tracks change only once the view is taken, [`Self::add_view`]).
    #[inline]
    pub(super) fn match_detections(&self, obs: &Observation, now: LoopNs) -> Matching {
        let at = ViewTime {
            frame: obs.frame,
            ns: now.get(),
        };
        let mut s = [EMPTY_SIGHTING; MAX_PEOPLE];
        let sightings = sightings(obs, &mut s);
        Matching {
            m: self.tracker.match_view(sightings, at),
            at,
        }
    }

    /// Adds the view of `obs` from rig camera `cam` at `now`: starts a new active-view
    /// if one is awaited, records the camera, adds the matched detections to their
    /// tracks and starts tracks for new people while slots last (unless the view is a
    /// revisit of the same image). Returns the first
    /// camera if this view started the active-view, and whether the visited cameras were
    /// already full.
    #[inline]
    pub(super) fn add_view(
        &mut self,
        obs: &Observation,
        m: &Matching,
        cam: usize,
        now: LoopNs,
    ) -> (Option<usize>, bool) {
        let starts = matches!(self.phase, Phase::AwaitFirst { .. }).then_some(cam);
        if starts.is_some() {
            self.visited.clear();
            for t in self.tracks.iter_mut() {
                t.n_views = 0;
            }
            self.frame = obs.frame;
            self.start_ns = now;
            self.travel_ns = 0;
        }
        self.last_frame = obs.frame;
        // A camera revisited in the same scene frame (a time-freeze) shows the same
        // image: it costs a view but adds no estimate (docs/method.md#fusion).
        let same_image = self.visited.contains(&cam) && obs.frame == self.frame;
        let full = self.visited.push(cam).is_err();
        if same_image {
            return (starts, full);
        }
        let mut s = [EMPTY_SIGHTING; MAX_PEOPLE];
        let sightings = sightings(obs, &mut s);
        let known = self.tracker.people();
        let person_of = self.tracker.add(sightings, &m.m, m.at);
        for (r, j) in person_of.iter().enumerate().take(m.m.detections) {
            if let Some(j) = *j {
                if j >= known {
                    self.tracks[j] = Track::empty();
                }
                add_view(&mut self.tracks[j], &obs.detections[r]);
            }
        }
        (starts, full)
    }

    /// The target's poses the single-target agent reads (`single`): this view's
    /// estimate of it and its fused estimate so far; all-missing otherwise.
    #[inline]
    pub(super) fn target_poses(&self, single: bool, obs: &Observation, m: &Matching) -> [Pose; 2] {
        let target = &self.tracks[0];
        let current = match m.target() {
            Some(r) if single => pose_of_detection(&obs.detections[r]),
            _ => Pose::missing(),
        };
        let partial = if single && self.tracker.people() > 0 {
            let prev = (target.fused.present() > 0).then_some(target.fused);
            fuse(prev.as_ref(), &target.views[..target.n_views])
        } else {
            Pose::missing()
        };
        [current, partial]
    }

    /// Fuses every track and writes the finished active-view, number `active_view`, into
    /// `f` (done at `now`).
    #[inline]
    pub(super) fn close(
        &mut self,
        rig: &Rig,
        active_view: u64,
        now: LoopNs,
        f: &mut FusedEstimate,
    ) {
        f.active_view = active_view;
        f.frame = self.frame;
        f.last_frame = self.last_frame;
        f.start_ns = self.start_ns.get();
        f.done_ns = now.get();
        f.travel_ns = self.travel_ns;
        f.views = self.visited.len() as u32;
        for (k, &cam) in self.visited.iter().enumerate() {
            let a = rig.angles(cam);
            f.view_cameras[k] = cam as i32;
            f.view_angles[k] = [a.azimuth as f32, a.elevation as f32];
        }
        let people = self.tracker.people();
        for (j, t) in self.tracks.iter_mut().enumerate() {
            if j >= people {
                f.poses[j] = [[f32::NAN; 3]; JOINTS];
                f.person_views[j] = 0;
                continue;
            }
            let prev = (t.fused.present() > 0).then_some(t.fused);
            t.fused = fuse(prev.as_ref(), &t.views[..t.n_views]);
            for (d, s) in f.poses[j].iter_mut().zip(t.fused.joints.iter()) {
                *d = [s.x, s.y, s.z];
            }
            f.person_views[j] = t.n_views as u32;
        }
        f.people = people as u32;
    }
}

/// The feature map the policy reads for a view: the whole image for the multi-target
/// agent, the target's crop for the single-target one, else `zero_map`.
#[inline]
pub(super) fn evidence_map<'a>(
    need: EvidenceNeed,
    target: Option<usize>,
    obs: &'a Observation,
    zero_map: &'a [f32],
) -> &'a [f32] {
    match (need, target) {
        (EvidenceNeed::MultiTarget, _) => &obs.image_map,
        (EvidenceNeed::SingleTarget, Some(r)) => &obs.crop_maps[r],
        _ => zero_map,
    }
}

/// The view's confidence a policy reads ([`ViewEvidence::confidence`]): the target's
/// detection (row `target`) for the single-target agent (`single`), else every
/// detection of `obs`.
///
/// [`ViewEvidence::confidence`]: crate::algo::policy::ViewEvidence::confidence
#[inline]
pub(super) fn view_confidence(
    single: bool,
    target: Option<usize>,
    obs: &Observation,
) -> Option<f32> {
    let rows = (obs.people as usize).min(MAX_PEOPLE);
    if single {
        target
            .filter(|&r| r < rows)
            .map(|r| mean_joint_confidence(&obs.detections[r].joint_confidence))
    } else {
        mean_confidence(
            obs.detections[..rows]
                .iter()
                .map(|d| &d.joint_confidence[..]),
        )
    }
}

/// The pose estimates of `obs`'s detections, in `out`.
#[inline]
pub(super) fn detection_poses<'a>(
    obs: &Observation,
    out: &'a mut [Pose; MAX_PEOPLE],
) -> &'a [Pose] {
    let rows = (obs.people as usize).min(MAX_PEOPLE);
    for (p, d) in out.iter_mut().zip(&obs.detections[..rows]) {
        *p = pose_of_detection(d);
    }
    &out[..rows]
}

/// A detection's pose estimate.
fn pose_of_detection(d: &Detection) -> Pose {
    let mut p = Pose::missing();
    for (dst, src) in p.joints.iter_mut().zip(d.pose_mm.iter()) {
        *dst = Vector3::new(src[0], src[1], src[2]);
    }
    p
}

/// Adds a detection's pose to a track's views.
fn add_view(t: &mut Track, d: &Detection) {
    if t.n_views < MAX_VIEWS {
        t.views[t.n_views] = pose_of_detection(d);
        t.n_views += 1;
    }
}

/// A placeholder for the sightings array.
const EMPTY_SIGHTING: Sighting<'static> = Sighting {
    feature: &[0.0; crate::msg::FEATURE_DIM],
    root_mm: None,
    occluded: 0.0,
};

/// What the tracker reads of `obs`'s detections, in `buf`.
fn sightings<'o, 'b>(
    obs: &'o Observation,
    buf: &'b mut [Sighting<'o>; MAX_PEOPLE],
) -> &'b [Sighting<'o>] {
    let rows = (obs.people as usize).min(MAX_PEOPLE);
    for (s, d) in buf.iter_mut().zip(&obs.detections[..rows]) {
        let r = d.pose_mm[ROOT];
        *s = Sighting {
            feature: &d.feature,
            root_mm: r
                .iter()
                .all(|v| v.is_finite())
                .then(|| Vector3::new(r[0], r[1], r[2])),
            occluded: d.occluded.count_ones() as f32 / JOINTS as f32,
        };
    }
    &buf[..rows]
}
