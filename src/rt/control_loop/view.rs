//! The active-view in progress: where it is ([`Phase`]), the people tracked through it
//! and their views, the rig cameras visited, and how a view's detections are matched to
//! those people and added to them. Pure state and arithmetic: no I/O, no allocation.

use crate::algo::fusion::fuse;
use crate::algo::matching::{COST_THRESHOLD, assign, cost};
use crate::algo::policy::EvidenceNeed;
use crate::algo::rig::Rig;
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose};
use crate::msg::{Detection, FEATURE_DIM, FusedEstimate, MAX_VIEWS, Observation};
use crate::platform::clock::{LoopNs, RealNs};
use nalgebra::Vector3;

/// One tracked person: appearance model and views of the current active-view.
#[derive(Clone, Copy, Debug)]
pub(super) struct Track {
    active: bool,
    model: [f32; FEATURE_DIM],
    model_samples: u32,
    fused: Pose,
    views: [Pose; MAX_VIEWS],
    n_views: usize,
}

impl Track {
    fn empty() -> Self {
        Self {
            active: false,
            model: [0.0; FEATURE_DIM],
            model_samples: 0,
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

/// Appearance samples averaged into a track's model (docs/method.md: L = 10).
const MODEL_SAMPLES: u32 = 10;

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
    pub(super) tracks: [Track; MAX_PEOPLE],
    pub(super) visited: heapless::Vec<usize, MAX_VIEWS>,
    /// The scene frame of the active-view's first view.
    pub(super) frame: u64,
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

/// A view's detections matched to the tracked people by appearance.
pub(super) struct Matching {
    cost: [[f32; MAX_PEOPLE]; MAX_PEOPLE],
    assigned: [Option<usize>; MAX_PEOPLE],
    /// Detections considered.
    pub(super) rows: usize,
    /// People tracked.
    cols: usize,
}

impl Matching {
    /// The single-target agent's target (the first tracked person)'s detection.
    pub(super) fn target(&self) -> Option<usize> {
        if self.cols > 0 {
            self.assigned[0]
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
            tracks: [Track::empty(); MAX_PEOPLE],
            visited: heapless::Vec::new(),
            frame: 0,
            start_ns: LoopNs::default(),
            travel_ns: 0,
        }
    }

    /// Matches `obs`'s detections to the tracked people (pure: the tracks change only
    /// once the view is taken, [`Self::add_view`]).
    #[inline]
    pub(super) fn match_detections(&self, obs: &Observation) -> Matching {
        let rows = (obs.people as usize).min(MAX_PEOPLE);
        let cols = self.tracks.iter().take_while(|t| t.active).count();
        let mut c = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
        for (r, d) in obs.detections[..rows].iter().enumerate() {
            for (j, t) in self.tracks[..cols].iter().enumerate() {
                c[r][j] = cost(&d.feature, &t.model);
            }
        }
        let assigned = assign(&c, rows, cols, COST_THRESHOLD);
        Matching {
            cost: c,
            assigned,
            rows,
            cols,
        }
    }

    /// Adds the view of `obs` from rig camera `cam` at `now`: starts a new active-view
    /// if one is awaited, records the camera, adds the matched detections to their
    /// tracks and starts tracks for new people while slots last. Returns the first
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
        let full = self.visited.push(cam).is_err();
        let (rows, cols) = (m.rows, m.cols);
        let mut used = [false; MAX_PEOPLE];
        for (j, a) in m.assigned[..cols].iter().enumerate() {
            if let Some(r) = *a {
                used[r] = true;
                add_view(&mut self.tracks[j], &obs.detections[r]);
            }
        }
        // Detections like nobody tracked start new tracks while slots last.
        let mut n_active = cols;
        for (r, &taken) in used.iter().enumerate().take(rows) {
            let new = !taken && m.cost[r][..cols].iter().all(|&v| v > COST_THRESHOLD);
            if new && n_active < MAX_PEOPLE {
                let t = &mut self.tracks[n_active];
                *t = Track::empty();
                t.active = true;
                add_view(t, &obs.detections[r]);
                n_active += 1;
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
        let partial = if single && target.active {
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
        f.start_ns = self.start_ns.get();
        f.done_ns = now.get();
        f.travel_ns = self.travel_ns;
        f.views = self.visited.len() as u32;
        for (k, &cam) in self.visited.iter().enumerate() {
            let a = rig.angles(cam);
            f.view_cameras[k] = cam as i32;
            f.view_angles[k] = [a.azimuth as f32, a.elevation as f32];
        }
        let mut people = 0;
        for (j, t) in self.tracks.iter_mut().enumerate() {
            if !t.active {
                f.poses[j] = [[f32::NAN; 3]; JOINTS];
                continue;
            }
            let prev = (t.fused.present() > 0).then_some(t.fused);
            t.fused = fuse(prev.as_ref(), &t.views[..t.n_views]);
            for (d, s) in f.poses[j].iter_mut().zip(t.fused.joints.iter()) {
                *d = [s.x, s.y, s.z];
            }
            people = j + 1;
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

/// A detection's pose estimate.
fn pose_of_detection(d: &Detection) -> Pose {
    let mut p = Pose::missing();
    for (dst, src) in p.joints.iter_mut().zip(d.pose_mm.iter()) {
        *dst = Vector3::new(src[0], src[1], src[2]);
    }
    p
}

/// Adds a detection's pose to a track's views and its feature to the track's model.
fn add_view(t: &mut Track, d: &Detection) {
    if t.n_views < MAX_VIEWS {
        t.views[t.n_views] = pose_of_detection(d);
        t.n_views += 1;
    }
    if t.model_samples < MODEL_SAMPLES {
        let n = t.model_samples as f32;
        for (m, u) in t.model.iter_mut().zip(d.feature.iter()) {
            *m = (*m * n + u) / (n + 1.0);
        }
        t.model_samples += 1;
    }
}
