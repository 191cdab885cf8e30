//! Fixtures shared by the network's unit tests.

use super::{NetShape, PolicyNet};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small network shape: 3 x 9 x 10 feature map, 5 vector floats.
pub(super) const SMALL: NetShape = NetShape {
    channels: 3,
    height: 9,
    width: 10,
    vector: 5,
    candidate: 0,
};

/// Owned (name, shape, data) of a network, for editing.
pub(super) fn owned(net: &PolicyNet) -> Vec<(&'static str, Vec<usize>, Vec<f32>)> {
    net.tensors()
        .into_iter()
        .map(|(n, s, d)| (n, s, d.to_vec()))
        .collect()
}

/// Inputs for `shape` from `seed`: features in [0, 1) (about a quarter zeros), the
/// vector in [-1, 1).
pub(super) fn inputs(shape: &NetShape, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let f = (0..shape.feature_len())
        .map(|_| (rng.random_range(-0.3f32..1.0)).max(0.0))
        .collect();
    let v = (0..shape.vector)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    (f, v)
}
