//! The synthetic world shows the paper's qualitative facts (docs/world.md, docs/method.md) on
//! several seeds of every scene kind. Without them an agent would have nothing to learn.

use active_pose::algo::rig::Rig;
use active_pose::sim::world::stats::{StatsConfig, WorldStats, world_stats};
use active_pose::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};

const SEEDS: u32 = 6;

fn stats(kind: SceneKind, split: Split, seed: u32) -> WorldStats {
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(kind, split, seed, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let cfg = StatsConfig {
        instants: 6,
        random_draws: 12,
        ..StatsConfig::default()
    };
    world_stats(&scene, &rig, &est, &cfg)
}

fn check_kind(kind: SceneKind) {
    let mut accuracy = 0.0;
    let (mut spearman, mut r2) = (0.0, 0.0);
    for (split, seed) in
        (0..SEEDS).map(|s| ([Split::Train, Split::Val, Split::Test][s as usize % 3], s))
    {
        let s = stats(kind, split, seed);
        let tag = format!("{} {split:?} #{seed}", kind.name());
        let med = s.single_view.median;
        assert!(
            (100.0..=250.0).contains(&med),
            "{tag}: single-view median {med:.1} mm outside 100..250"
        );
        if kind != SceneKind::Pose {
            let r = s.best_worst_ratio.median;
            assert!(
                r >= 2.0,
                "{tag}: best view only {r:.2}x better than the worst"
            );
        }
        assert!(
            s.less_is_more(0.02),
            "{tag}: oracle-sorted curve does not fall then rise: min at k = {} ({:.1} mm), k = 31 {:.1} mm",
            s.sorted_best_k,
            s.curve[s.sorted_best_k - 1].sorted_mm,
            s.curve.last().map_or(f64::NAN, |p| p.sorted_mm)
        );
        assert!(
            s.random_above_sorted(),
            "{tag}: random curve dips below the sorted one: {:?}",
            s.curve
        );
        let m = &s.matching;
        assert!(m.detections >= 40, "{tag}: {m:?}");
        if kind == SceneKind::Pose {
            assert_eq!(
                m.correct, m.detections,
                "{tag}: the only person, always: {m:?}"
            );
        } else {
            // Measured: 0.984 on the worst of these seeds, 1.0 on most; a detection the
            // tracker drops is a mostly hidden one.
            assert!(m.accuracy() >= 0.95, "{tag}: matching accuracy {m:?}");
            assert_eq!(m.false_merges, 0, "{tag}: {m:?}");
        }
        accuracy += m.accuracy();
        // The detector's outputs are only partly calibrated (docs/world.md#honest-features):
        // each scene inside a band around the target range, their mean inside it.
        let c = &s.calibration;
        assert!(
            (-0.55..=-0.05).contains(&c.spearman_confidence_error) && c.r2_confidence_error <= 0.4,
            "{tag}: confidences read out the error: {c:?}"
        );
        assert!(
            (0.8..=0.95).contains(&c.visibility_accuracy) && (0.5..=0.8).contains(&c.box_iou),
            "{tag}: visibility or boxes unlike a detector's: {c:?}"
        );
        spearman += c.spearman_confidence_error;
        r2 += c.r2_confidence_error;
    }
    let n = f64::from(SEEDS);
    let (spearman, r2) = (spearman / n, r2 / n);
    assert!(
        (-0.45..=-0.15).contains(&spearman) && r2 <= 0.3,
        "{}: mean Spearman {spearman:.3}, R^2 {r2:.3}",
        kind.name()
    );
    let mean = accuracy / n;
    assert!(
        mean >= 0.98,
        "{}: mean matching accuracy {mean:.3}",
        kind.name()
    );
}

#[test]
fn mafia_scenes_show_the_papers_facts() {
    check_kind(SceneKind::Mafia);
}

#[test]
fn ultimatum_scenes_show_the_papers_facts() {
    check_kind(SceneKind::Ultimatum);
}

#[test]
fn pose_scenes_show_the_papers_facts() {
    check_kind(SceneKind::Pose);
}

#[test]
fn stats_are_deterministic_for_a_seed() {
    let a = serde_json::to_string(&stats(SceneKind::Ultimatum, Split::Test, 4)).unwrap();
    let b = serde_json::to_string(&stats(SceneKind::Ultimatum, Split::Test, 4)).unwrap();
    assert_eq!(a, b);
}
