//! Policy network benchmarks: one hand-written [`PolicyNet::forward`] (the per-action cost
//! inside the control loop) for the Pose-DRL-S state (128 x 23 x 34 feature map + 362
//! vector) and the Pose-DRL-M state (128 x 23 x 34 + 92).

use active_pose::agent::network::{NetShape, PolicyNet};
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

criterion_group!(benches, forward);
criterion_main!(benches);
