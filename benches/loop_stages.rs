//! The control loop's stages one by one, on realistic inputs: observation read (an
//! iceoryx2 publish of a rendered 3.6 MB Observation and its in-place receive and
//! validation, as the loop's observation stage does), Hungarian matching, median
//! fusion and the rsruckig trajectory update.

use active_pose::algo::fusion::fuse;
use active_pose::algo::matching::{assign, cost};
use active_pose::algo::motion::OrbitPlanner;
use active_pose::algo::rig::Rig;
use active_pose::algo::skeleton::{MAX_PEOPLE, Pose};
use active_pose::app::config::ControllerConfig;
use active_pose::io::loop_io::IceoryxObservations;
use active_pose::io::transport::{Transport, topic};
use active_pose::msg::Observation;
use active_pose::rt::control_loop::{ObservationIo, Trajectory};
use active_pose::sim::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
use active_pose::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn rendered() -> (Rig, Box<std::mem::MaybeUninit<Observation>>) {
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(SceneKind::Mafia, Split::Test, 0, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let mut camera = VirtualCamera::new(rig.clone(), scene, est, &CameraConfig::default());
    let mut slot = Box::new_uninit();
    let obs = Observation::init_in_place(&mut slot);
    camera.render(&CameraPose::Orbit(rig.angles(16)), 0, obs);
    (rig, slot)
}

fn observation_read(c: &mut Criterion) {
    let (rig, slot) = rendered();
    // SAFETY: `rendered` initialised the slot.
    let frame = unsafe { slot.assume_init_ref() };
    let prefix = format!("ap-bench-{}", std::process::id());
    let t = Transport::new(&prefix, "bench").expect("iceoryx2 node");
    let publisher = t
        .publisher::<Observation>(topic::OBSERVATION)
        .expect("publisher");
    let mut observations = IceoryxObservations::new(&t).expect("subscriber");
    c.bench_function("observation/publish_receive_validate", |b| {
        b.iter(|| {
            let mut sample = publisher.loan_uninit().expect("a free sample");
            let obs = Observation::init_in_place(sample.payload_mut());
            obs.people = frame.people;
            obs.detections = frame.detections;
            obs.camera_index = frame.camera_index;
            // SAFETY: init_in_place initialised the whole payload.
            unsafe { sample.assume_init() }.send().expect("send");
            assert!(observations.receive());
            black_box(observations.current().map(|o| o.validate(rig.len())));
        })
    });
    c.bench_function("observation/receive_validate_only", |b| {
        b.iter(|| {
            black_box(observations.receive());
            black_box(observations.current().map(|o| o.validate(rig.len())));
        })
    });
}

fn matching_and_fusion(c: &mut Criterion) {
    let (_, slot) = rendered();
    // SAFETY: `rendered` initialised the slot.
    let obs = unsafe { slot.assume_init_ref() };
    let n = (obs.people as usize).min(MAX_PEOPLE);
    let mut costs = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
    for (r, d) in obs.detections[..n].iter().enumerate() {
        for (k, e) in obs.detections[..n].iter().enumerate() {
            costs[r][k] = cost(&d.feature, &e.feature);
        }
    }
    c.bench_function(&format!("matching/hungarian_{n}x{n}"), |b| {
        b.iter(|| black_box(assign(black_box(&costs), n, n, 0.5)))
    });
    let views: Vec<Pose> = obs.detections[..n.min(4)]
        .iter()
        .map(|d| {
            let mut p = Pose::missing();
            for (dst, s) in p.joints.iter_mut().zip(d.pose_mm.iter()) {
                *dst = nalgebra::Vector3::new(s[0], s[1], s[2]);
            }
            p
        })
        .collect();
    let previous = views[0];
    c.bench_function("fusion/median_4_views_and_previous", |b| {
        b.iter(|| black_box(fuse(Some(black_box(&previous)), black_box(&views))))
    });
}

fn trajectory(c: &mut Criterion) {
    let rig = Rig::panoptic_hd();
    let cfg = ControllerConfig::default();
    let (lo, hi) = rig.elevation_range();
    let limits = active_pose::algo::motion::OrbitLimits {
        azimuth: cfg.motion.azimuth,
        elevation: cfg.motion.elevation,
        elevation_min: lo - 0.02,
        elevation_max: hi + 0.02,
    };
    let mut planner = OrbitPlanner::new(limits, rig.angles(0)).expect("valid limits");
    let mut k = 0usize;
    c.bench_function("trajectory/orbit_step_100hz", |b| {
        b.iter(|| {
            k += 1;
            // A new target every 200 cycles (2 s), as views come.
            let target = rig.angles((k / 200) % rig.len());
            black_box(planner.step(target, 0.01))
        })
    });
}

criterion_group!(benches, observation_read, matching_and_fusion, trajectory);
criterion_main!(benches);
