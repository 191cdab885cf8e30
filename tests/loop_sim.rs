//! Headless simulation of the whole control loop in one process (copper-style sim mode,
//! `active_pose::sim::headless`): the same `ControlLoop` the product runs, with an ideal
//! vehicle, the virtual camera over the synthetic world and a manual clock.

use active_pose::algo::motion::{AxisLimits, OrbitLimits, OrbitPlanner};
use active_pose::algo::policy::RandomPolicy;
use active_pose::algo::rig::{Rig, ViewAngles};
use active_pose::algo::scoring::score;
use active_pose::rt::control_loop::LoopConfig;
use active_pose::sim::headless;
use active_pose::sim::virtual_camera::{CameraConfig, VirtualCamera};
use active_pose::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};

fn planner(rig: &Rig, start: ViewAngles) -> OrbitPlanner {
    let axis = AxisLimits {
        max_velocity: 1.0,
        max_acceleration: 2.0,
        max_jerk: 10.0,
    };
    let (lo, hi) = rig.elevation_range();
    let limits = OrbitLimits {
        azimuth: axis,
        elevation: axis,
        elevation_min: lo - 0.05,
        elevation_max: hi + 0.05,
    };
    OrbitPlanner::new(limits, start).unwrap()
}

#[test]
fn loop_takes_only_settled_views_and_fuses_every_active_view() {
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(SceneKind::Ultimatum, Split::Test, 1, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let cfg = CameraConfig::default();
    let camera = VirtualCamera::new(rig.clone(), scene, est, &cfg);
    let start = rig.angles(0);
    let run = headless::run(
        &rig,
        camera,
        cfg.fps,
        LoopConfig::default(),
        RandomPolicy::new(4, 3),
        planner(&rig, start),
        start,
        0,
        10,
    );
    let c = run.counters;
    assert_eq!(c.active_views, 10, "{c:?}");
    assert_eq!(c.missed_deadlines + c.invalid_observations, 0, "{c:?}");
    assert_eq!(c.free_camera_views, 0, "every view at a rig camera: {c:?}");
    assert!(
        c.frames_in_motion > 0,
        "frames captured in motion must be seen and ignored: {c:?}"
    );
    let mut total = 0.0;
    for (k, (e, gt)) in run.estimates.iter().enumerate() {
        assert_eq!(e.views, 4, "active-view {k}");
        assert_eq!(e.frame, k as u64, "one time-freeze per active-view");
        assert!(e.people >= 1);
        total += score(e, gt).expect("people in the scene").error_mm;
    }
    let mean = total / run.estimates.len() as f64;
    assert!(mean < 200.0, "mean fused error {mean:.1} mm");
}
