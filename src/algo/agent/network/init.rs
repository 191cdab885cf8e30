//! The initial weights of a new network (Xavier/Glorot uniform).

use super::NetShape;
use super::shape::tensor_shapes;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Xavier/Glorot uniform weights (bound `sqrt(6 / (fan_in + fan_out))`, fans counting
/// the kernel taps for convolutions) and zero biases, drawn in
/// [`TENSOR_NAMES`](super::TENSOR_NAMES) order from a ChaCha8 generator seeded with
/// `seed`. The single source of the initial weights of both
/// [`PolicyNet`](super::PolicyNet) and the candle training net.
pub(super) fn xavier_params(shape: &NetShape, seed: u64) -> [Vec<f32>; 16] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shapes = tensor_shapes(shape);
    std::array::from_fn(|k| {
        let dims = &shapes[k];
        let n: usize = dims.iter().product();
        if dims.len() == 1 {
            return vec![0.0; n];
        }
        let taps: usize = dims[2..].iter().product();
        let (fan_out, fan_in) = (dims[0] * taps, dims[1] * taps);
        let bound = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
        (0..n).map(|_| rng.random_range(-bound..bound)).collect()
    })
}
