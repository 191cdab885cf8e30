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

/// A headless flight of `policy` over scene `index` of `kind` (test split), from rig
/// camera `first`, for `active_views` active-views; and what it flew over.
struct Flight {
    rig: Rig,
    scene: Scene,
    est: Estimator,
    run: headless::HeadlessRun,
}

fn fly(
    kind: SceneKind,
    index: u32,
    policy: impl Policy,
    first: usize,
    active_views: u64,
) -> Flight {
    let rig = Rig::panoptic_hd();
    let cfg = CameraConfig::default();
    let scene = Scene::generate(kind, Split::Test, index, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let camera = VirtualCamera::new(rig.clone(), scene.clone(), est.clone(), &cfg);
    let start = rig.angles(first);
    let run = headless::run(
        &rig,
        camera,
        cfg.fps,
        LoopConfig::default(),
        policy,
        planner(&rig, start),
        start,
        first,
        active_views,
    );
    assert_eq!(
        run.counters.active_views, active_views,
        "{:?}",
        run.counters
    );
    Flight {
        rig,
        scene,
        est,
        run,
    }
}

impl Flight {
    /// Of `cameras`, the distinct ones whose image at `t` detects person 0.
    fn detecting(&self, cameras: &[i32], t: f64) -> u32 {
        let mut distinct = cameras.to_vec();
        distinct.sort_unstable();
        distinct.dedup();
        let mut bodies = Vec::new();
        self.scene.bodies_at(t, &mut bodies);
        let sees = |c: &i32| {
            let cam = &self.rig.cameras()[*c as usize];
            self.est
                .estimate(cam, &bodies, 0, t, &self.scene.ground)
                .detected
        };
        distinct.iter().filter(|c| sees(c)).count() as u32
    }
}

#[test]
fn in_single_person_scenes_every_view_that_detects_the_person_is_fused() {
    for index in 0..3 {
        let f = fly(
            SceneKind::Pose,
            index,
            RandomPolicy::new(6, u64::from(index)),
            5,
            6,
        );
        for (e, gt) in &f.run.estimates {
            let cameras = &e.view_cameras[..e.views as usize];
            let detected = f.detecting(cameras, gt.scene_time_s);
            let s = score(e, gt).expect("the person is in the scene");
            assert_eq!(
                s.views_fused,
                [detected],
                "scene {index} active-view {}: cameras {cameras:?}, one person tracked as {}",
                e.active_view,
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
    let f = fly(SceneKind::Pose, 0, Revisits, 2, 3);
    for (e, gt) in &f.run.estimates {
        let cameras = &e.view_cameras[..e.views as usize];
        assert_eq!(e.views, 4, "{cameras:?}");
        assert_eq!(&cameras[1..], [9, cameras[0], 9]);
        let s = score(e, gt).expect("the person is in the scene");
        let detected = f.detecting(cameras, gt.scene_time_s);
        assert_eq!(s.views_fused, [detected], "from {cameras:?}");
    }
}

#[test]
fn the_front_baseline_flies_k_distinct_cameras_from_the_views_pose_estimates() {
    let front = active_pose::algo::front::FrontPolicy::new(4, 1);
    let f = fly(SceneKind::Ultimatum, 2, front, 0, 4);
    for (e, gt) in &f.run.estimates {
        let mut cameras = e.view_cameras[..e.views as usize].to_vec();
        assert_eq!(cameras.len(), 4);
        cameras.sort_unstable();
        cameras.dedup();
        assert_eq!(cameras.len(), 4, "distinct cameras");
        let s = score(e, gt).expect("people in the scene");
        assert!(s.error_mm < 300.0, "{s:?}");
    }
}

#[test]
fn front_auto_in_the_loop_stops_on_the_views_detector_confidence() {
    use active_pose::algo::front::FrontPolicy;
    // Threshold 0: the first view that detects anyone is enough (the pose scene's only
    // person is seen from most cameras).
    let f = fly(SceneKind::Pose, 1, FrontPolicy::auto(10, 0.0, 1), 0, 4);
    let views: Vec<u32> = f.run.estimates.iter().map(|(e, _)| e.views).collect();
    assert!(views.iter().all(|&v| v >= 1), "{views:?}");
    assert!(views.iter().filter(|&&v| v == 1).count() >= 3, "{views:?}");
    // Above 1 it is never confident enough: the loop's most views (10 by default).
    let f = fly(SceneKind::Pose, 1, FrontPolicy::auto(16, 1.01, 1), 0, 2);
    for (e, _) in &f.run.estimates {
        assert_eq!(e.views, LoopConfig::default().max_views as u32);
    }
}

/// The offline table's travel between rig cameras ([`CameraTravel`], rest to rest) is
/// what the loop flies, for every move of a headless flight, within three cycles per
/// move: the loop's next move starts as soon as the camera is settled, still braking,
/// which costs or saves a cycle or two (measured -0.03 to +0.02 s per move). In real
/// time the scene moves on meanwhile.
#[test]
fn the_tables_travel_times_are_the_loops() {
    use active_pose::algo::motion::{CameraTravel, TravelClock};
    use active_pose::sim::virtual_camera::ClockMode;
    let rig = Rig::panoptic_hd();
    let start = rig.angles(5);
    let limits = *planner(&rig, start).limits();
    let loop_cfg = LoopConfig::default();
    let period = 1.0 / loop_cfg.rate_hz;
    let mut clock = TravelClock::new(limits, period, loop_cfg.settle()).unwrap();
    let table = CameraTravel::of_rig(&rig, &mut clock).unwrap();
    for mode in [ClockMode::TimeFreeze, ClockMode::RealTime] {
        let scene = Scene::generate(SceneKind::Mafia, Split::Test, 2, &rig);
        let est = Estimator::new(&scene, EstimatorParams::default());
        let cfg = CameraConfig {
            mode,
            ..CameraConfig::default()
        };
        let camera = VirtualCamera::new(rig.clone(), scene, est, &cfg);
        let run = headless::run(
            &rig,
            camera,
            cfg.fps,
            loop_cfg.clone(),
            RandomPolicy::new(5, 7),
            planner(&rig, start),
            start,
            5,
            4,
        );
        assert_eq!(run.estimates.len(), 4, "{:?}", run.counters);
        let mut last_frame = 0;
        for (e, gt) in &run.estimates {
            let cams = &e.view_cameras[..e.views as usize];
            let moves = cams.len() - 1;
            let expected: f64 = cams
                .windows(2)
                .map(|w| table.seconds(w[0] as usize, w[1] as usize))
                .sum();
            let flown = e.travel_ns as f64 * 1e-9;
            assert!(
                (flown - expected).abs() <= 3.0 * moves as f64 * period + 1e-6,
                "{mode:?} {cams:?}: loop {flown} s, table {expected} s"
            );
            assert_eq!(gt.frame, e.last_frame, "scored at its last view");
            if mode == ClockMode::RealTime {
                // At 30 fps the scene moved on by at least the loop's travel.
                assert!(e.last_frame as f64 >= e.frame as f64 + 30.0 * flown - 1.0);
                assert!(e.frame > last_frame || last_frame == 0);
            }
            last_frame = e.last_frame;
        }
    }
}
