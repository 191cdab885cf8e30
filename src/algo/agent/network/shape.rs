//! The network's input sizes ([`NetShape`]) and what follows from them: the
//! convolutional stack's intermediate sizes, the tensors' shapes, the bytes and
//! floating-point operations of a forward pass.

use super::Precision;
use super::architecture::{
    CANDIDATE_HIDDEN, CONV1_FILTERS, CONV2_FILTERS, DENSE, STOP_FC1_W, STOP_FC2_W, STOP_FC3_W,
    STOP_HIDDEN, VIEW_FC1_W, VIEW_FC2_W, VIEW_FC3_W, VIEW_HIDDEN,
};
use std::fmt;

/// Input sizes of the network: the `channels x height x width` feature map and the
/// length of the vector concatenated after the convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct NetShape {
    /// Feature map channels (C).
    pub channels: usize,
    /// Feature map height (H), at least 7.
    pub height: usize,
    /// Feature map width (W), at least 7.
    pub width: usize,
    /// Length of the vector input (V), may be 0.
    pub vector: usize,
    /// Length of a candidate camera's encoding (K) for a viewpoint head that scores
    /// candidate cameras; 0 for the paper's head, which outputs two angles.
    pub candidate: usize,
}

impl NetShape {
    /// Floats in the feature map: `C * H * W`.
    pub fn feature_len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Floats out of the convolutional stack (4 x 9 x 14 = 504 for 23 x 34).
    pub fn conv_out_len(&self) -> usize {
        Dims::of(self).conv_out_len()
    }

    /// Inputs of the first FC layer of both heads: `conv_out_len() + vector`.
    pub fn input_len(&self) -> usize {
        self.conv_out_len() + self.vector
    }

    /// Bytes of all the network's weights and biases (f32), as a forward pass reads
    /// them: 8,520,892 for the S state (362 vector inputs), 6,862,012 for M (92).
    pub fn weight_bytes(&self) -> usize {
        self.weight_bytes_at(Precision::F32)
    }

    /// Bytes of weights and biases a forward pass reads at `precision`: the dense
    /// weight matrices take 2 bytes a value in f16, everything else 4. For the S state
    /// 4,284,604 in f16, for M (92) 3,455,164.
    pub fn weight_bytes_at(&self, precision: Precision) -> usize {
        let shapes = tensor_shapes(self);
        let dense_bytes = match precision {
            Precision::F32 => std::mem::size_of::<f32>(),
            Precision::F16 => std::mem::size_of::<half::f16>(),
        };
        shapes
            .iter()
            .enumerate()
            .map(|(k, dims)| {
                let bytes = if DENSE.iter().any(|&(w, _)| w == k) {
                    dense_bytes
                } else {
                    std::mem::size_of::<f32>()
                };
                dims.iter().product::<usize>() * bytes
            })
            .sum()
    }

    /// Floating-point operations of the two convolutions (a multiply-add counts 2):
    /// 12,458,880 for a 128 x 23 x 34 map. Biases, ReLU and pooling are not counted.
    pub fn conv_flops(&self) -> u64 {
        let d = Dims::of(self);
        let conv1 = CONV1_FILTERS * self.channels * 9 * d.h1 * d.w1;
        let conv2 = CONV2_FILTERS * CONV1_FILTERS * 9 * d.h2 * d.w2;
        2 * (conv1 + conv2) as u64
    }

    /// Floating-point operations of the dense layers of both heads (a multiply-add
    /// counts 2): twice their weight count. A candidate-scoring head runs its second
    /// and third layers once per candidate: they are counted once here.
    pub fn dense_flops(&self) -> u64 {
        let shapes = tensor_shapes(self);
        let macs: usize = [
            VIEW_FC1_W, VIEW_FC2_W, VIEW_FC3_W, STOP_FC1_W, STOP_FC2_W, STOP_FC3_W,
        ]
        .iter()
        .map(|&k| shapes[k].iter().product::<usize>())
        .sum();
        2 * macs as u64
    }
}

impl fmt::Display for NetShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} x {} x {} feature map + {} vector",
            self.channels, self.height, self.width, self.vector
        )?;
        if self.candidate > 0 {
            write!(f, ", candidates of {}", self.candidate)?;
        }
        Ok(())
    }
}

/// Intermediate sizes of the convolutional stack.
#[derive(Clone, Copy, Debug)]
pub(super) struct Dims {
    /// conv1 output height and width.
    pub(super) h1: usize,
    pub(super) w1: usize,
    /// Pooled height and width (ceil mode).
    pub(super) ph: usize,
    pub(super) pw: usize,
    /// conv2 output height and width.
    pub(super) h2: usize,
    pub(super) w2: usize,
}

impl Dims {
    pub(super) fn of(s: &NetShape) -> Dims {
        let h1 = s.height.saturating_sub(2);
        let w1 = s.width.saturating_sub(2);
        let ph = h1.div_ceil(2);
        let pw = w1.div_ceil(2);
        Dims {
            h1,
            w1,
            ph,
            pw,
            h2: ph.saturating_sub(2),
            w2: pw.saturating_sub(2),
        }
    }

    pub(super) fn conv_out_len(&self) -> usize {
        CONV2_FILTERS * self.h2 * self.w2
    }
}

/// Shapes of the tensors of [`TENSOR_NAMES`](super::TENSOR_NAMES) for a network of
/// shape `s`.
pub(super) fn tensor_shapes(s: &NetShape) -> [Vec<usize>; 16] {
    let (c, i) = (s.channels, s.input_len());
    // The viewpoint head: two angles (the paper's), or one score per candidate from
    // the step's context and the candidate's encoding.
    let ([v1, v2], v2_in, out) = match s.candidate {
        0 => (VIEW_HIDDEN, VIEW_HIDDEN[0], 2),
        k => (CANDIDATE_HIDDEN, CANDIDATE_HIDDEN[0] + k, 1),
    };
    let [s1, s2] = STOP_HIDDEN;
    [
        vec![CONV1_FILTERS, c, 3, 3],
        vec![CONV1_FILTERS],
        vec![CONV2_FILTERS, CONV1_FILTERS, 3, 3],
        vec![CONV2_FILTERS],
        vec![v1, i],
        vec![v1],
        vec![v2, v2_in],
        vec![v2],
        vec![out, v2],
        vec![out],
        vec![s1, i],
        vec![s1],
        vec![s2, s1],
        vec![s2],
        vec![1, s2],
        vec![1],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::network::test_support::SMALL;

    #[test]
    fn sizes_of_the_paper_state() {
        let s = NetShape {
            channels: 128,
            height: 23,
            width: 34,
            vector: 94,
            candidate: 0,
        };
        assert_eq!(s.feature_len(), 128 * 23 * 34);
        assert_eq!(s.conv_out_len(), 504);
        assert_eq!(s.input_len(), 598);
        let s_state = NetShape { vector: 362, ..s };
        assert_eq!(s_state.weight_bytes(), 8_520_892);
        assert_eq!(NetShape { vector: 92, ..s }.weight_bytes(), 6_862_012);
        assert_eq!(s_state.weight_bytes_at(Precision::F16), 4_284_604);
        assert_eq!(
            NetShape { vector: 92, ..s }.weight_bytes_at(Precision::F16),
            3_455_164
        );
        assert_eq!(s_state.conv_flops(), 12_458_880);
        assert_eq!(
            s_state.dense_flops(),
            2 * (2_130_223 - 9_516 - 2_563) as u64
        );
        assert!(NetShape { height: 6, ..SMALL }.validate().is_err());
        assert!(
            NetShape {
                channels: 0,
                ..SMALL
            }
            .validate()
            .is_err()
        );
    }
}
