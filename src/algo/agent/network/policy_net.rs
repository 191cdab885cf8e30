//! The policy network for inference ([`PolicyNet`]): its weights, the kernels'
//! rearranged copies of them and the work buffers of a forward pass, how it is built
//! and which kernel and precision it runs.

use super::architecture::{
    CANDIDATE_HIDDEN, CONV1_FILTERS, CONV1_W, CONV2_FILTERS, CONV2_W, DENSE, STOP_HIDDEN,
    TENSOR_NAMES, VIEW_FC2_W, VIEW_HIDDEN,
};
use super::init::xavier_params;
use super::shape::Dims;
use super::{Kernel, NetShape, Precision, WeightsError};
use std::fmt;

/// The policy network for inference: weights plus preallocated work buffers, so that
/// [`PolicyNet::forward`] never allocates.
#[derive(Clone)]
pub struct PolicyNet {
    pub(super) shape: NetShape,
    pub(super) dims: Dims,
    /// Weights in [`TENSOR_NAMES`] order, row-major.
    pub(super) params: [Vec<f32>; 16],
    /// conv1 output, `8 x h1 x w1`.
    pub(super) conv1: Vec<f32>,
    /// Pooled conv1 output, `8 x ph x pw`.
    pub(super) pool: Vec<f32>,
    /// FC input: conv2 output (flattened) followed by the vector.
    pub(super) input: Vec<f32>,
    /// First hidden layer of the current head.
    pub(super) hidden1: Vec<f32>,
    /// Second hidden layer of the current head.
    pub(super) hidden2: Vec<f32>,
    /// A candidate-scoring viewpoint head's per-candidate layer (`view.fc2`) split by
    /// its inputs, at the precision `forward_candidates` runs (f16-rounded values with
    /// [`Precision::F16`]): the columns of the step's context `[128 x 256]` (applied
    /// once per decision) and those of a candidate's encoding `[128 x K]` (once per
    /// candidate). Empty for the angle head.
    pub(super) candidate_split: [Vec<f32>; 2],
    /// The context part of the per-candidate layer plus its bias (once per decision).
    pub(super) candidate_base: Vec<f32>,
    /// conv1's weights as `[c][ky][kx][filter]` (the AVX2 kernel's layout).
    pub(super) conv1_t: Vec<f32>,
    /// conv2's weights as `[filter][ky][kx][input channel]`.
    pub(super) conv2_t: Vec<f32>,
    /// With [`Precision::F16`], the f16 copies of the weights of [`DENSE`] (in that
    /// order) that `forward` reads instead of their f32 originals; empty with f32.
    pub(super) dense16: [Vec<half::f16>; 6],
    /// How the dense weights are stored.
    pub(super) precision: Precision,
    /// The kernel `forward` runs.
    pub(super) kernel: Kernel,
}

impl fmt::Debug for PolicyNet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyNet")
            .field("shape", &self.shape)
            .finish_non_exhaustive()
    }
}

impl PolicyNet {
    /// Builds a network from checked parameters.
    pub(super) fn build(shape: NetShape, params: [Vec<f32>; 16]) -> PolicyNet {
        let dims = Dims::of(&shape);
        let mut net = PolicyNet {
            shape,
            dims,
            conv1: vec![0.0; CONV1_FILTERS * dims.h1 * dims.w1],
            pool: vec![0.0; CONV1_FILTERS * dims.ph * dims.pw],
            input: vec![0.0; shape.input_len()],
            hidden1: vec![0.0; VIEW_HIDDEN[0].max(STOP_HIDDEN[0])],
            hidden2: vec![0.0; VIEW_HIDDEN[1].max(STOP_HIDDEN[1])],
            candidate_split: Default::default(),
            candidate_base: vec![
                0.0;
                if shape.candidate > 0 {
                    CANDIDATE_HIDDEN[1]
                } else {
                    0
                }
            ],
            conv1_t: filters_last(&params[CONV1_W], CONV1_FILTERS, shape.channels),
            conv2_t: channels_last(&params[CONV2_W], CONV2_FILTERS, CONV1_FILTERS),
            params,
            dense16: Default::default(),
            precision: Precision::F32,
            kernel: Kernel::best(),
        };
        net.split_candidate_layer();
        net
    }

    /// Rebuilds [`Self::candidate_split`] from `view.fc2` at the current precision.
    fn split_candidate_layer(&mut self) {
        let k = self.shape.candidate;
        if k == 0 {
            return;
        }
        let width = CANDIDATE_HIDDEN[0] + k;
        let round = |v: f32| match self.precision {
            Precision::F32 => v,
            Precision::F16 => half::f16::from_f32(v).to_f32(),
        };
        let w = &self.params[VIEW_FC2_W];
        let part = |cols: std::ops::Range<usize>| -> Vec<f32> {
            w.chunks_exact(width)
                .flat_map(|row| row[cols.clone()].iter().map(|&v| round(v)))
                .collect()
        };
        self.candidate_split = [
            part(0..CANDIDATE_HIDDEN[0]),
            part(CANDIDATE_HIDDEN[0]..width),
        ];
    }

    /// A freshly initialised network: Xavier/Glorot uniform weights and zero biases
    /// from a ChaCha8 generator seeded with `seed` (the same values as
    /// [`crate::train::net::TrainNet::new`] for the same seed).
    ///
    /// # Panics
    /// If `shape` is invalid (see [`NetShape::validate`]).
    pub fn xavier(shape: NetShape, seed: u64) -> PolicyNet {
        if let Err(e) = shape.validate() {
            panic!("PolicyNet::xavier: {e}");
        }
        PolicyNet::build(shape, xavier_params(&shape, seed))
    }

    /// The input sizes this network was built for.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    /// The kernel [`PolicyNet::forward`] runs ([`Kernel::best`] unless changed).
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// How the dense weights are stored ([`Precision::F32`] unless changed).
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Stores the dense layers' weights at `precision` for [`PolicyNet::forward`]: f16
    /// copies are made here (allocating; never in `forward`), and dropped again by
    /// [`Precision::F32`], which restores the exact weights. Fails, leaving the network
    /// unchanged, on a dense weight beyond f16's range, naming its tensor.
    pub fn set_precision(&mut self, precision: Precision) -> Result<(), WeightsError> {
        match precision {
            Precision::F32 => self.dense16 = Default::default(),
            Precision::F16 => {
                for &(k, _) in &DENSE {
                    let max = f32::from(half::f16::MAX);
                    if let Some(index) = self.params[k].iter().position(|v| v.abs() > max) {
                        return Err(WeightsError::F16Overflow {
                            tensor: TENSOR_NAMES[k].to_string(),
                            index,
                            value: self.params[k][index],
                        });
                    }
                }
                for (d, &(k, _)) in self.dense16.iter_mut().zip(&DENSE) {
                    *d = self.params[k]
                        .iter()
                        .map(|&v| half::f16::from_f32(v))
                        .collect();
                }
            }
        }
        self.precision = precision;
        self.split_candidate_layer();
        Ok(())
    }

    /// Makes [`PolicyNet::forward`] run `kernel`, if this CPU can; returns whether it
    /// did (otherwise the kernel is unchanged).
    pub fn set_kernel(&mut self, kernel: Kernel) -> bool {
        if kernel.available() {
            self.kernel = kernel;
        }
        self.kernel == kernel
    }
}

/// `weight` `[filters, channels, 3, 3]` rearranged as `[channels][3][3][filters]`.
pub(super) fn filters_last(weight: &[f32], filters: usize, channels: usize) -> Vec<f32> {
    let mut out = vec![0.0; weight.len()];
    for f in 0..filters {
        for c in 0..channels {
            for t in 0..9 {
                out[(c * 9 + t) * filters + f] = weight[(f * channels + c) * 9 + t];
            }
        }
    }
    out
}

/// `weight` `[filters, channels, 3, 3]` rearranged as `[filters][3][3][channels]`.
fn channels_last(weight: &[f32], filters: usize, channels: usize) -> Vec<f32> {
    let mut out = vec![0.0; weight.len()];
    for f in 0..filters {
        for c in 0..channels {
            for t in 0..9 {
                out[(f * 9 + t) * channels + c] = weight[(f * channels + c) * 9 + t];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::network::architecture::{
        STOP_FC2_W, VIEW_FC1_B, VIEW_FC1_W, VIEW_FC2_W,
    };
    use crate::algo::agent::network::test_support::{SMALL, owned};

    #[test]
    fn xavier_is_deterministic_and_bounded() {
        let a = PolicyNet::xavier(SMALL, 7);
        let b = PolicyNet::xavier(SMALL, 7);
        let c = PolicyNet::xavier(SMALL, 8);
        assert_eq!(a.params, b.params);
        assert_ne!(a.params[CONV1_W], c.params[CONV1_W]);
        let bound = (6.0f32 / (1024 + SMALL.input_len()) as f32).sqrt();
        let w = &a.params[VIEW_FC1_W];
        assert!(w.iter().all(|v| v.abs() <= bound));
        assert!(w.iter().any(|v| v.abs() > 0.9 * bound));
        assert!(a.params[VIEW_FC1_B].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn f16_refuses_weights_beyond_its_range() {
        let mut t = owned(&PolicyNet::xavier(SMALL, 1));
        t[STOP_FC2_W].2[3] = 65504.0;
        t[VIEW_FC2_W].2[7] = -70000.0;
        let views: Vec<_> = t
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        let mut net = PolicyNet::from_tensors(&SMALL, &views).unwrap();
        let e = net.set_precision(Precision::F16).unwrap_err();
        assert!(
            matches!(&e, WeightsError::F16Overflow { tensor, index: 7, value }
                if tensor == "view.fc2.weight" && *value == -70000.0),
            "{e}"
        );
        assert!(e.to_string().contains("view.fc2.weight"), "{e}");
        assert_eq!(net.precision(), Precision::F32);
        assert!(net.dense16.iter().all(Vec::is_empty));
        // f16's largest finite value itself is accepted.
        t[VIEW_FC2_W].2[7] = -65504.0;
        let views: Vec<_> = t
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        let mut net = PolicyNet::from_tensors(&SMALL, &views).unwrap();
        net.set_precision(Precision::F16).unwrap();
        assert_eq!(net.dense16[1][7], half::f16::MIN);
    }
}
