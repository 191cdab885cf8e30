//! Policy network benchmarks: one hand-written [`PolicyNet::forward`] (the per-action cost
//! inside the control loop) for the Pose-DRL-S state (128 x 23 x 34 feature map + 362
//! vector) and the Pose-DRL-M state (128 x 23 x 34 + 92), and one whole agent step.

use active_pose::agent::network::{NetShape, PolicyNet};
use active_pose::agent::{Acting, AgentConfig, Mode, PoseDrlAgent};
use active_pose::policy::{POSE_HISTORY, Policy, PoseEvidence, ViewEvidence, ViewState};
use active_pose::rig::Rig;
use active_pose::skeleton::Pose;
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
                    first_of_sequence: false,
                    pose: (mode == Mode::Single).then_some(PoseEvidence {
                        current: &pose,
                        partial: &pose,
                        history: &history,
                    }),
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

criterion_group!(benches, forward, step);
criterion_main!(benches);
