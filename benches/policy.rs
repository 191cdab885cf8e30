//! Policy network benchmarks: one hand-written [`PolicyNet::forward`] (the per-action cost
//! inside the control loop) for the Pose-DRL-S state (128 x 23 x 34 feature map + 362
//! vector) and the Pose-DRL-M state (128 x 23 x 34 + 92), with the fastest kernel this
//! CPU runs, with f16 dense weights, with the portable kernel (the forward pass before
//! the AVX2/FMA kernel) and, where AVX-512 is the fastest, with AVX2/FMA; and one whole
//! agent step.

use active_pose::algo::agent::network::{Kernel, NetShape, PolicyNet, Precision};
use active_pose::algo::agent::{Acting, AgentConfig, Mode, PoseDrlAgent};
use active_pose::algo::policy::{POSE_HISTORY, Policy, PoseEvidence, ViewEvidence, ViewState};
use active_pose::algo::rig::Rig;
use active_pose::algo::skeleton::Pose;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("policy_forward");
    for (name, vector) in [("S", 362), ("M", 92)] {
        let shape = NetShape {
            channels: 128,
            height: 23,
            width: 34,
            vector,
            candidate: 0,
        };
        let mut net = PolicyNet::xavier(shape, 1);
        // Deterministic inputs: features in [0, 1) with zeros, vector in [-1, 1).
        let features: Vec<f32> = (0..shape.feature_len())
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .map(|x| if x < 0.25 { 0.0 } else { x })
            .collect();
        let vec_in: Vec<f32> = (0..vector)
            .map(|i| ((i * 104_729) % 2000) as f32 / 1000.0 - 1.0)
            .collect();
        group.bench_function(name, |b| {
            b.iter(|| {
                black_box(
                    net.forward(black_box(&features), black_box(&vec_in))
                        .expect("input lengths match the shape"),
                )
            })
        });
        let mut half = net.clone();
        half.set_precision(Precision::F16)
            .expect("Xavier weights are within f16's range");
        let mut avx2 = net.clone();
        let mut portable = net.clone();
        portable.set_kernel(Kernel::Portable);
        let mut variants = vec![("f16", half), ("portable", portable)];
        if avx2.set_kernel(Kernel::Avx2Fma) && Kernel::best() != Kernel::Avx2Fma {
            variants.push(("avx2", avx2));
        }
        for (variant, mut other) in variants {
            group.bench_function(format!("{name}/{variant}"), |b| {
                b.iter(|| {
                    black_box(
                        other
                            .forward(black_box(&features), black_box(&vec_in))
                            .expect("input lengths match the shape"),
                    )
                })
            });
        }
        // As in the loop: between two decisions (33 ms or more apart) the camera's
        // frames and the other threads have been through the caches. Each untimed setup
        // writes 32 MiB first, so the weights come from memory.
        let mut thrash = vec![0u8; 32 << 20];
        group.bench_function(format!("{name}/cold"), |b| {
            b.iter_batched(
                || {
                    for (i, x) in thrash.iter_mut().enumerate().step_by(64) {
                        *x = x.wrapping_add(i as u8);
                    }
                },
                |()| {
                    black_box(
                        net.forward(black_box(&features), black_box(&vec_in))
                            .expect("input lengths match the shape"),
                    )
                },
                criterion::BatchSize::PerIteration,
            )
        });
    }
    group.finish();
}

/// One whole agent decision as the control loop makes it: state encoding, forward pass
/// and the action (greedy), for the S and M agents.
fn step(c: &mut Criterion) {
    let rig = Rig::panoptic_hd();
    let mut group = c.benchmark_group("policy_step");
    for mode in [Mode::Single, Mode::Multi] {
        let cfg = AgentConfig::paper(mode);
        let shape = PoseDrlAgent::net_shape(&cfg, 128);
        let net = PolicyNet::xavier(shape, 1);
        let mut agent = PoseDrlAgent::new(cfg, net, &rig, Acting::Greedy, 0).expect("shape");
        let features: Vec<f32> = (0..shape.feature_len())
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .collect();
        let pose = Pose::missing();
        let history = [Pose::missing(); POSE_HISTORY];
        let visited = [3usize, 17, 9];
        group.bench_function(mode.letter(), |b| {
            b.iter(|| {
                let evidence = ViewEvidence {
                    features: &features,
                    people_detected: 4,
                    people: &[],
                    first_of_sequence: false,
                    pose: (mode == Mode::Single).then_some(PoseEvidence {
                        current: &pose,
                        partial: &pose,
                        history: &history,
                    }),
                    confidence: None,
                };
                black_box(agent.decide(&ViewState {
                    rig: &rig,
                    current: 9,
                    visited: &visited,
                    evidence: Some(&evidence),
                    oracle: None,
                }))
            })
        });
    }
    group.finish();
}

/// The shipped M policy on a frame the virtual camera rendered (mafia test scene 0,
/// camera 16), with the FPU as it starts and with denormals flushed to zero.
fn shipped(c: &mut Criterion) {
    use active_pose::msg::Observation;
    use active_pose::sim::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
    use active_pose::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};
    let rig = Rig::panoptic_hd();
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-m.safetensors");
    let mut net = PolicyNet::load(
        &path,
        &NetShape {
            channels: 128,
            height: 23,
            width: 34,
            vector: 92,
            candidate: 0,
        },
    )
    .expect("the shipped M policy loads")
    .0;
    let scene = Scene::generate(SceneKind::Mafia, Split::Test, 0, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let mut cam = VirtualCamera::new(rig.clone(), scene, est, &CameraConfig::default());
    let mut slot = Box::new_uninit();
    let obs = Observation::init_in_place(&mut slot);
    cam.render(&CameraPose::Orbit(rig.angles(16)), 0, obs);
    let denormal = obs.image_map.iter().filter(|v| v.is_subnormal()).count();
    eprintln!(
        "rendered map: {denormal} subnormal values of {}",
        obs.image_map.len()
    );
    let vector = vec![0.1f32; 92];
    let mut group = c.benchmark_group("policy_forward_shipped");
    group.bench_function("M", |b| {
        b.iter(|| black_box(net.forward(&obs.image_map, &vector).unwrap()))
    });
    active_pose::platform::clock::flush_denormals_to_zero();
    group.bench_function("M/ftz", |b| {
        b.iter(|| black_box(net.forward(&obs.image_map, &vector).unwrap()))
    });
    group.finish();
}

criterion_group!(benches, forward, step, shipped);
criterion_main!(benches);
