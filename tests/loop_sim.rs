//! Headless simulation of the whole control loop in one process (copper-style sim mode,
//! `active_pose::sim::headless`): the same `ControlLoop` the product runs, with an ideal
//! vehicle, the virtual camera over the synthetic world and a manual clock.

use active_pose::algo::motion::{AxisLimits, OrbitLimits, OrbitPlanner};
use active_pose::algo::policy::{Decision, Policy, RandomPolicy, ViewState};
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

#[test]
fn in_single_person_scenes_every_view_that_detects_the_person_is_fused() {
    let rig = Rig::panoptic_hd();
    let cfg = CameraConfig::default();
    for index in 0..3 {
        let scene = Scene::generate(SceneKind::Pose, Split::Test, index, &rig);
        let est = Estimator::new(&scene, EstimatorParams::default());
        let camera = VirtualCamera::new(rig.clone(), scene.clone(), est.clone(), &cfg);
        let start = rig.angles(5);
        let run = headless::run(
            &rig,
            camera,
            cfg.fps,
            LoopConfig::default(),
            RandomPolicy::new(6, u64::from(index)),
            planner(&rig, start),
            start,
            5,
            6,
        );
        assert_eq!(run.counters.active_views, 6, "{:?}", run.counters);
        let mut bodies = Vec::new();
        for (e, gt) in &run.estimates {
            scene.bodies_at(gt.scene_time_s, &mut bodies);
            let mut cameras = e.view_cameras[..e.views as usize].to_vec();
            cameras.sort_unstable();
            cameras.dedup();
            let detected = cameras
                .iter()
                .filter(|&&c| {
                    est.estimate(
                        &rig.cameras()[c as usize],
                        &bodies,
                        0,
                        gt.scene_time_s,
                        &scene.ground,
                    )
                    .detected
                })
                .count();
            let s = score(e, gt).expect("the person is in the scene");
            assert_eq!(
                s.views_fused,
                [detected as u32],
                "scene {index} active-view {}: cameras {:?}, one person tracked as {}",
                e.active_view,
                &e.view_cameras[..e.views as usize],
                e.people
            );
            assert!(detected >= 4, "most of the 6 views see the only person");
        }
    }
}

/// Flies camera 9, back to the first camera, to camera 9 again, and stops.
struct Revisits;

impl Policy for Revisits {
    fn name(&self) -> &'static str {
        "revisits"
    }
    fn decide(&mut self, s: &ViewState) -> Decision {
        match s.visited.len() {
            1 | 3 => Decision::Next(s.rig.angles(9)),
            2 => Decision::Next(s.rig.angles(s.visited[0])),
            _ => Decision::Stop,
        }
    }
}

#[test]
fn a_camera_revisited_in_a_time_freeze_costs_a_view_and_adds_no_estimate() {
    let rig = Rig::panoptic_hd();
    let cfg = CameraConfig::default();
    let scene = Scene::generate(SceneKind::Pose, Split::Test, 0, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let camera = VirtualCamera::new(rig.clone(), scene.clone(), est.clone(), &cfg);
    let start = rig.angles(2);
    let run = headless::run(
        &rig,
        camera,
        cfg.fps,
        LoopConfig::default(),
        Revisits,
        planner(&rig, start),
        start,
        2,
        3,
    );
    assert_eq!(run.estimates.len(), 3);
    let mut bodies = Vec::new();
    for (e, gt) in &run.estimates {
        let cameras = &e.view_cameras[..e.views as usize];
        assert_eq!(e.views, 4, "{cameras:?}");
        assert_eq!(&cameras[1..], [9, cameras[0], 9]);
        scene.bodies_at(gt.scene_time_s, &mut bodies);
        // Later active-views start where the last one ended, at camera 9.
        let distinct: &[i32] = if cameras[0] == 9 {
            &[9]
        } else {
            &[cameras[0], 9]
        };
        let detected = distinct
            .iter()
            .filter(|&&c| {
                let cam = &rig.cameras()[c as usize];
                est.estimate(cam, &bodies, 0, gt.scene_time_s, &scene.ground)
                    .detected
            })
            .count();
        let s = score(e, gt).expect("the person is in the scene");
        assert_eq!(s.views_fused, [detected as u32], "from {cameras:?}");
    }
}

#[test]
fn the_front_baseline_flies_k_distinct_cameras_from_the_views_pose_estimates() {
    let rig = Rig::panoptic_hd();
    let cfg = CameraConfig::default();
    let scene = Scene::generate(SceneKind::Ultimatum, Split::Test, 2, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let camera = VirtualCamera::new(rig.clone(), scene, est, &cfg);
    let start = rig.angles(0);
    let run = headless::run(
        &rig,
        camera,
        cfg.fps,
        LoopConfig::default(),
        active_pose::algo::front::FrontPolicy::new(4, 1),
        planner(&rig, start),
        start,
        0,
        4,
    );
    assert_eq!(run.counters.active_views, 4, "{:?}", run.counters);
    for (e, gt) in &run.estimates {
        let mut cameras = e.view_cameras[..e.views as usize].to_vec();
        assert_eq!(cameras.len(), 4);
        cameras.sort_unstable();
        cameras.dedup();
        assert_eq!(cameras.len(), 4, "distinct cameras");
        let s = score(e, gt).expect("people in the scene");
        assert!(s.error_mm < 300.0, "{s:?}");
    }
}
