//! Statistics of the simulated estimator on one scene: the single-view error
//! distribution, how much better a target's best view is than its worst, and the fused
//! error against the number of views for random and for oracle-sorted views.
//!
//! These are the facts the world must show for an agent to have something to learn
//! (docs/world.md): views differ a lot, random views fuse worse than well-chosen ones, and
//! past a point more (worse) views make the fused estimate worse ("less is more").

use super::body::Body;
use super::calibration::{Calibration, ViewSample};
use super::estimator::{Estimator, image_truth};
use super::scene::{Scene, SceneKind, Split};
use crate::algo::fusion::fuse;
use crate::algo::rig::Rig;
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose, ROOT};
use crate::algo::tracking::{Sighting, Tracker, ViewTime};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;

/// How the statistics are sampled.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StatsConfig {
    /// Number of time-freezes sampled from the scene.
    pub instants: usize,
    /// Scene time of the first time-freeze, s.
    pub start_s: f64,
    /// Time between time-freezes, s.
    pub spacing_s: f64,
    /// Random subsets drawn per (target, instant, k) for the random curve.
    pub random_draws: usize,
    /// Views per time-freeze flown for the matching statistics.
    pub matching_views: usize,
}

impl Default for StatsConfig {
    fn default() -> Self {
        Self {
            instants: 10,
            start_s: 1.0,
            spacing_s: 2.0,
            random_draws: 30,
            matching_views: 8,
        }
    }
}

/// Summary of a distribution of errors in mm.
#[derive(Clone, Debug, serde::Serialize, PartialEq)]
pub struct Distribution {
    /// Number of samples.
    pub count: usize,
    /// Mean, mm.
    pub mean: f64,
    /// Median, mm.
    pub median: f64,
    /// 90th percentile, mm.
    pub p90: f64,
}

impl Distribution {
    fn of(v: &mut [f64]) -> Self {
        v.sort_by(f64::total_cmp);
        let q = |f: f64| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((v.len() - 1) as f64 * f).round() as usize]
            }
        };
        Self {
            count: v.len(),
            mean: v.iter().sum::<f64>() / v.len().max(1) as f64,
            median: q(0.5),
            p90: q(0.9),
        }
    }
}

/// One point of the fused-error curves.
#[derive(Clone, Debug, serde::Serialize, PartialEq)]
pub struct CurvePoint {
    /// Number of fused views.
    pub k: usize,
    /// Mean fused root-aligned MPJPE over targets and instants, k random distinct views, mm.
    pub random_mm: f64,
    /// The same for the k individually best views (oracle-sorted), mm.
    pub sorted_mm: f64,
}

/// Everything `world stats` reports for one scene.
#[derive(Clone, Debug, serde::Serialize)]
pub struct WorldStats {
    /// Scene kind.
    pub scene: SceneKind,
    /// Seed stream.
    pub split: Split,
    /// Scene index in the stream.
    pub index: u32,
    /// People in the scene.
    pub people: usize,
    /// The skeleton recording the people follow (`--skeletons`), if any.
    pub recording: Option<super::RecordingSummary>,
    /// Cameras in the rig.
    pub cameras: usize,
    /// Sampling used.
    pub config: StatsConfig,
    /// Fraction of (camera, person, instant) triples in which the person was detected.
    pub detection_rate: f64,
    /// Root-aligned MPJPE of single detected views, mm.
    pub single_view: Distribution,
    /// Per (target, instant): worst detected view error / best detected view error.
    pub best_worst_ratio: Distribution,
    /// Fused error versus number of views, k = 1..cameras.
    pub curve: Vec<CurvePoint>,
    /// The k at which the oracle-sorted curve is lowest.
    pub sorted_best_k: usize,
    /// How the loop's tracker matched the detections of random views.
    pub matching: MatchingStats,
    /// How much the estimator's confidences tell about its error, and how true its
    /// visibility flags and boxes are, over the detected single views.
    pub calibration: Calibration,
}

/// How the tracker of the control loop ([`Tracker`]) matched detections to people over
/// `matching_views` random views of each time-freeze, the tracks carried over from one
/// time-freeze to the next as in flight. A track is the person of its first detection;
/// a person's first track is theirs.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, PartialEq)]
pub struct MatchingStats {
    /// Detections seen.
    pub detections: usize,
    /// Of those, matched to (or starting) their own person's track.
    pub correct: usize,
    /// Matched to another person's track.
    pub false_merges: usize,
    /// Starting or joining a second track of a person already tracked.
    pub false_splits: usize,
    /// Matched to nobody (like someone tracked but not assigned, or no track left).
    pub dropped: usize,
}

impl MatchingStats {
    /// Fraction of the detections matched to their own person.
    pub fn accuracy(&self) -> f64 {
        self.correct as f64 / self.detections.max(1) as f64
    }

    /// Counts one view's outcome: `truth[r]` is detection r's person, `went[r]` the
    /// track it went to, `owner[j]` track j's person, `first[p]` person p's first track.
    fn count(
        &mut self,
        truth: &[usize],
        went: &[Option<usize>],
        owner: &mut Vec<usize>,
        first: &mut [Option<usize>],
    ) {
        for (r, &p) in truth.iter().enumerate() {
            self.detections += 1;
            let Some(j) = went[r] else {
                self.dropped += 1;
                continue;
            };
            if j == owner.len() {
                owner.push(p);
            }
            match (owner[j] == p, first[p]) {
                (true, None) => {
                    first[p] = Some(j);
                    self.correct += 1;
                }
                (true, Some(f)) if f == j => self.correct += 1,
                (true, Some(_)) => self.false_splits += 1,
                (false, _) => self.false_merges += 1,
            }
        }
    }
}

impl WorldStats {
    /// Whether the oracle-sorted curve falls and then rises again before the last k by
    /// at least `margin` (relative): its minimum lies strictly inside and the all-views
    /// error exceeds it by that margin.
    pub fn less_is_more(&self, margin: f64) -> bool {
        let (Some(first), Some(last)) = (self.curve.first(), self.curve.last()) else {
            return false;
        };
        let min = self
            .curve
            .iter()
            .map(|p| p.sorted_mm)
            .fold(f64::INFINITY, f64::min);
        self.sorted_best_k > first.k
            && self.sorted_best_k < last.k
            && last.sorted_mm > min * (1.0 + margin)
    }

    /// Whether the random curve lies above the sorted curve for every k but the last.
    pub fn random_above_sorted(&self) -> bool {
        let n = self.curve.len();
        self.curve[..n.saturating_sub(1)]
            .iter()
            .all(|p| p.random_mm > p.sorted_mm)
    }
}

/// Computes the statistics of `scene` seen by every camera of `rig`.
pub fn world_stats(
    scene: &Scene,
    rig: &Rig,
    estimator: &Estimator,
    cfg: &StatsConfig,
) -> WorldStats {
    let n_cam = rig.cameras().len();
    let mut rng = ChaCha8Rng::seed_from_u64(scene.seed ^ 0x5747_4154);
    let mut bodies: Vec<Body> = Vec::new();
    let mut singles = Vec::new();
    let mut samples = Vec::new();
    let mut ratios = Vec::new();
    let mut random_sum = vec![0.0; n_cam];
    let mut sorted_sum = vec![0.0; n_cam];
    let mut cases = 0usize;
    let mut detected = 0usize;
    let mut total = 0usize;
    let mut views: Vec<(f64, Pose)> = Vec::with_capacity(n_cam);
    let mut subset: Vec<Pose> = Vec::with_capacity(n_cam);
    let mut order: Vec<usize> = (0..n_cam).collect();
    for i in 0..cfg.instants {
        let t = cfg.start_s + cfg.spacing_s * i as f64;
        scene.bodies_at(t, &mut bodies);
        for target in 0..bodies.len() {
            let truth = bodies[target].pose;
            let placeholder = Pose::placeholder_at(truth.joints[ROOT]);
            let err = |p: &Pose| {
                let p = if p.present() == 0 { &placeholder } else { p };
                p.mpjpe_root_aligned(&truth).unwrap_or(f64::NAN)
            };
            views.clear();
            for cam in rig.cameras() {
                let e = estimator.estimate(cam, &bodies, target, t, &scene.ground);
                total += 1;
                if e.detected {
                    detected += 1;
                    let v = err(&e.pose);
                    singles.push(v);
                    let (true_occluded, true_truncated, true_bbox) =
                        image_truth(cam, &bodies, target);
                    samples.push(ViewSample {
                        error_mm: v,
                        joint_confidence: e.joint_confidence,
                        occluded: e.occluded,
                        truncated: e.truncated,
                        true_occluded,
                        true_truncated,
                        bbox: e.bbox,
                        true_bbox,
                    });
                    views.push((v, e.pose));
                } else {
                    views.push((f64::INFINITY, Pose::missing()));
                }
            }
            let finite: Vec<f64> = views
                .iter()
                .map(|v| v.0)
                .filter(|v| v.is_finite())
                .collect();
            if finite.len() >= 2 {
                let best = finite.iter().copied().fold(f64::INFINITY, f64::min);
                let worst = finite.iter().copied().fold(0.0, f64::max);
                ratios.push(worst / best.max(1e-9));
            }
            cases += 1;
            // Oracle-sorted: the k individually best views.
            let mut sorted = views.clone();
            sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
            for k in 1..=n_cam {
                subset.clear();
                subset.extend(sorted[..k].iter().map(|v| v.1));
                sorted_sum[k - 1] += err(&fuse(None, &subset));
                // The expectation over random k-subsets: exact where there are few
                // subsets (k >= n - 1), else a mean over `random_draws` samples.
                let mut acc = 0.0;
                let draws = if k == n_cam {
                    1
                } else if k + 1 == n_cam {
                    n_cam
                } else {
                    cfg.random_draws.max(1)
                };
                for d in 0..draws {
                    subset.clear();
                    if k + 1 >= n_cam {
                        // Leave out view d (k = n - 1) or nothing (k = n).
                        subset.extend(
                            (0..n_cam)
                                .filter(|&c| k == n_cam || c != d)
                                .map(|c| views[c].1),
                        );
                    } else {
                        order.shuffle(&mut rng);
                        subset.extend(order[..k].iter().map(|&c| views[c].1));
                    }
                    acc += err(&fuse(None, &subset));
                }
                random_sum[k - 1] += acc / draws as f64;
            }
        }
    }
    let matching = matching_stats(scene, rig, estimator, cfg, &mut rng);
    let curve: Vec<CurvePoint> = (0..n_cam)
        .map(|k| CurvePoint {
            k: k + 1,
            random_mm: random_sum[k] / cases.max(1) as f64,
            sorted_mm: sorted_sum[k] / cases.max(1) as f64,
        })
        .collect();
    let sorted_best_k = curve
        .iter()
        .min_by(|a, b| a.sorted_mm.total_cmp(&b.sorted_mm))
        .map_or(0, |p| p.k);
    WorldStats {
        scene: scene.kind,
        split: scene.split,
        index: scene.index,
        people: scene.people.len(),
        recording: scene.recording.as_ref().map(|r| r.summary()),
        cameras: n_cam,
        config: cfg.clone(),
        detection_rate: detected as f64 / total.max(1) as f64,
        single_view: Distribution::of(&mut singles),
        best_worst_ratio: Distribution::of(&mut ratios),
        curve,
        sorted_best_k,
        matching,
        calibration: Calibration::of(&samples),
    }
}

/// Flies `cfg.matching_views` random cameras over each time-freeze with the loop's
/// tracker and counts how it matched (see [`MatchingStats`]).
fn matching_stats(
    scene: &Scene,
    rig: &Rig,
    estimator: &Estimator,
    cfg: &StatsConfig,
    rng: &mut ChaCha8Rng,
) -> MatchingStats {
    let mut stats = MatchingStats::default();
    let mut tracker = Tracker::new();
    let mut owner = Vec::new();
    let mut first = [None; MAX_PEOPLE];
    let mut bodies: Vec<Body> = Vec::new();
    let mut order: Vec<usize> = (0..rig.len()).collect();
    for i in 0..cfg.instants {
        let t = cfg.start_s + cfg.spacing_s * i as f64;
        scene.bodies_at(t, &mut bodies);
        order.shuffle(rng);
        for (v, &cam) in order.iter().take(cfg.matching_views).enumerate() {
            let camera = &rig.cameras()[cam];
            let seen: Vec<_> = (0..bodies.len().min(MAX_PEOPLE))
                .map(|p| (p, estimator.estimate(camera, &bodies, p, t, &scene.ground)))
                .filter(|(_, e)| e.detected)
                .collect();
            let sightings: Vec<Sighting> = seen
                .iter()
                .map(|(_, e)| Sighting {
                    feature: &e.feature,
                    root_mm: e.pose.has(ROOT).then_some(e.pose.joints[ROOT]),
                    occluded: e.occluded.count_ones() as f32 / JOINTS as f32,
                })
                .collect();
            // Views of one time-freeze share its frame and scene time.
            let at = ViewTime {
                frame: i as u64,
                ns: (t * 1e9) as u64 + v as u64,
            };
            let m = tracker.match_view(&sightings, at);
            let went = tracker.add(&sightings, &m, at);
            let truth: Vec<usize> = seen.iter().map(|(p, _)| *p).collect();
            stats.count(&truth, &went[..truth.len()], &mut owner, &mut first);
        }
    }
    stats
}
