//! Synthetic world benchmarks: simulated estimates per second (the target is at least
//! 20,000 (camera, person, instant) estimates per second on one core), body generation and
//! feature map rendering.

use active_pose::algo::rig::Rig;
use active_pose::sim::world::body::Body;
use active_pose::sim::world::features::{Crop, FEATURE_C, FEATURE_H, FEATURE_W, render};
use active_pose::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;

fn estimates(c: &mut Criterion) {
    let rig = Rig::panoptic_hd();
    let mut group = c.benchmark_group("estimate");
    for kind in SceneKind::ALL {
        let scene = Scene::generate(kind, Split::Test, 0, &rig);
        let est = Estimator::new(&scene, EstimatorParams::default());
        let mut bodies: Vec<Body> = Vec::new();
        scene.bodies_at(3.0, &mut bodies);
        let n = (rig.cameras().len() * bodies.len()) as u64;
        // One element = one (camera, person, instant) estimate.
        group.throughput(Throughput::Elements(n));
        group.bench_function(kind.name(), |b| {
            b.iter(|| {
                for cam in rig.cameras() {
                    for target in 0..bodies.len() {
                        black_box(est.estimate(cam, &bodies, target, 3.0, &scene.ground));
                    }
                }
            })
        });
    }
    group.finish();
}

fn bodies(c: &mut Criterion) {
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(SceneKind::Mafia, Split::Test, 0, &rig);
    let mut out = Vec::new();
    c.bench_function("bodies_at/mafia", |b| {
        b.iter(|| {
            scene.bodies_at(black_box(4.2), &mut out);
            black_box(&out);
        })
    });
}

fn feature_map(c: &mut Criterion) {
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(SceneKind::Mafia, Split::Test, 0, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let mut bodies = Vec::new();
    scene.bodies_at(3.0, &mut bodies);
    let cam = &rig.cameras()[0];
    let views: Vec<_> = (0..bodies.len())
        .map(|t| est.estimate(cam, &bodies, t, 3.0, &scene.ground))
        .collect();
    let target = views.iter().position(|v| v.detected).unwrap_or(0);
    let mut map = vec![0f32; FEATURE_C * FEATURE_H * FEATURE_W];
    c.bench_function("feature_map/person_crop", |b| {
        b.iter(|| render(cam, black_box(&views), Crop::Person(target), &mut map))
    });
    c.bench_function("feature_map/whole_image", |b| {
        b.iter(|| render(cam, black_box(&views), Crop::WholeImage, &mut map))
    });
}

criterion_group!(benches, estimates, bodies, feature_map);
criterion_main!(benches);
