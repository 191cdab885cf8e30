//! The forward pass ([`PolicyNet::forward`]): the convolutional stack and the two heads
//! on the kernel the network runs, allocation-free, and its output and input errors.

use super::architecture::{
    CANDIDATE_HIDDEN, CONV1_B, CONV1_W, CONV2_B, CONV2_W, DENSE, STOP_HIDDEN, VIEW_HIDDEN,
};
use super::math::tanh_in_place;
use super::portable::{conv3x3_relu, dense, max_pool2_ceil};
use super::{Kernel, PolicyNet, Precision};
#[cfg(target_arch = "x86_64")]
use super::{avx2, avx512};

/// The two outputs of the network.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NetOutput {
    /// tanh outputs of the viewpoint head (azimuth, elevation), in [-1, 1]; the caller
    /// scales them by pi and kappa.
    pub view: [f32; 2],
    /// Sigmoid output of the stop head, in [0, 1].
    pub p_stop: f32,
}

/// Wrong input lengths given to [`PolicyNet::forward`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    /// The feature map has the wrong number of floats.
    #[error("feature map has {found} floats, the network expects {expected}")]
    Features {
        /// `C * H * W`.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// The vector input has the wrong length.
    #[error("vector input has {found} floats, the network expects {expected}")]
    Vector {
        /// `V`.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// The candidates' encodings do not fill the scores given.
    #[error("candidate encodings have {found} floats, the scores asked for need {expected}")]
    Candidates {
        /// Scores times `K`.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// The forward pass asked for is not the one of the network's viewpoint head.
    #[error("{}", if *candidates { "this network scores candidate cameras: use forward_candidates" } else { "this network outputs angles: use forward" })]
    Head {
        /// Whether the network scores candidates.
        candidates: bool,
    },
}

impl PolicyNet {
    /// Runs the network on one state: `features` is the `C x H x W` map, row-major and
    /// channel-first; `vector` has `V` floats. Never allocates. Non-finite inputs give
    /// non-finite outputs (they are not checked).
    pub fn forward(&mut self, features: &[f32], vector: &[f32]) -> Result<NetOutput, InputError> {
        self.check_inputs(features, vector)?;
        if self.shape.candidate > 0 {
            return Err(InputError::Head { candidates: true });
        }
        self.convolutions(features);
        let conv_out = self.dims.conv_out_len();
        self.input[conv_out..].copy_from_slice(vector);
        Ok(self.heads())
    }

    /// Checks the lengths of the inputs against the network's shape.
    fn check_inputs(&self, features: &[f32], vector: &[f32]) -> Result<(), InputError> {
        let s = self.shape;
        if features.len() != s.feature_len() {
            return Err(InputError::Features {
                expected: s.feature_len(),
                found: features.len(),
            });
        }
        if vector.len() != s.vector {
            return Err(InputError::Vector {
                expected: s.vector,
                found: vector.len(),
            });
        }
        Ok(())
    }

    /// The convolutional stack on `features` (of checked length) into the first
    /// `conv_out_len` floats of the FC input, on the network's kernel.
    fn convolutions(&mut self, features: &[f32]) {
        let s = self.shape;
        let d = self.dims;
        let p = &self.params;
        let kernel = self.kernel;
        let conv_out = &mut self.input[..d.conv_out_len()];
        match kernel {
            Kernel::Portable => {
                conv3x3_relu(
                    features,
                    s.height,
                    s.width,
                    &p[CONV1_W],
                    &p[CONV1_B],
                    &mut self.conv1,
                );
                max_pool2_ceil(&self.conv1, d.h1, d.w1, &mut self.pool);
                conv3x3_relu(&self.pool, d.ph, d.pw, &p[CONV2_W], &p[CONV2_B], conv_out);
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                // SAFETY: `kernel` is Avx2Fma only where the CPU has AVX2, FMA and
                // F16C (`set_kernel` and `Kernel::best` check); the slices have the sizes
                // the kernels require (`build`, and `check_inputs`).
                unsafe {
                    avx2::conv1_relu_pool(
                        features,
                        s.channels,
                        s.height,
                        s.width,
                        &self.conv1_t,
                        &p[CONV1_B],
                        &mut self.conv1,
                        &mut self.pool,
                    );
                    avx2::conv2_relu(&self.pool, d.ph, d.pw, &self.conv2_t, &p[CONV2_B], conv_out);
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                // SAFETY: `kernel` is Avx512 only where the CPU has AVX-512F besides
                // what Avx2Fma needs; the slice sizes are as for Avx2Fma (`conv1`
                // holds 8 x h1 x w1 >= 2 rows).
                unsafe {
                    avx512::conv1_relu_pool(
                        features,
                        (s.channels, s.height, s.width),
                        &self.conv1_t,
                        &p[CONV1_B],
                        &mut self.conv1,
                        &mut self.pool,
                    );
                    avx2::conv2_relu(&self.pool, d.ph, d.pw, &self.conv2_t, &p[CONV2_B], conv_out);
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2Fma | Kernel::Avx512 => {
                unreachable!("the x86-64 kernels are never available here")
            }
        }
    }

    /// Runs a network with a candidate-scoring viewpoint head on one state:
    /// `features` and `vector` as for [`PolicyNet::forward`], `candidates` the
    /// encodings of the cameras to score, `K` floats each, one after the other
    /// (`K = shape().candidate`). Writes one score per candidate into `scores` (the
    /// logits of the viewpoint choice) and returns P(stop). Never allocates.
    pub fn forward_candidates(
        &mut self,
        features: &[f32],
        vector: &[f32],
        candidates: &[f32],
        scores: &mut [f32],
    ) -> Result<f32, InputError> {
        self.check_inputs(features, vector)?;
        let k = self.shape.candidate;
        if k == 0 {
            return Err(InputError::Head { candidates: false });
        }
        if candidates.len() != scores.len() * k {
            return Err(InputError::Candidates {
                expected: scores.len() * k,
                found: candidates.len(),
            });
        }
        self.convolutions(features);
        let conv_out = self.dims.conv_out_len();
        self.input[conv_out..].copy_from_slice(vector);
        let (kernel, precision) = (self.kernel, self.precision);
        let (p, dense16) = (&self.params, &self.dense16);
        let [c1, c2] = CANDIDATE_HIDDEN;
        // view.fc2 on [context; candidate] is its context columns on the context (once,
        // with the bias) plus its candidate columns on each candidate.
        let context = &mut self.hidden1[..c1];
        fc(kernel, precision, p, dense16, 0, &self.input, context);
        tanh(kernel, context);
        let [on_context, on_candidate] = &self.candidate_split;
        let base = &mut self.candidate_base;
        dense_f32(kernel, on_context, &p[DENSE[1].1], context, base);
        let h2 = &mut self.hidden2[..c2];
        for (x, score) in candidates.chunks_exact(k).zip(scores.iter_mut()) {
            dense_f32(kernel, on_candidate, base, x, h2);
            tanh(kernel, h2);
            let mut out = [0.0f32; 1];
            fc(kernel, precision, p, dense16, 2, h2, &mut out);
            *score = out[0];
        }
        Ok(self.stop_head())
    }

    /// The viewpoint and stop heads on the FC input.
    fn heads(&mut self) -> NetOutput {
        let (kernel, precision) = (self.kernel, self.precision);
        let (p, dense16) = (&self.params, &self.dense16);
        let [v1, v2] = VIEW_HIDDEN;
        let (h1, h2) = (&mut self.hidden1[..v1], &mut self.hidden2[..v2]);
        fc(kernel, precision, p, dense16, 0, &self.input, h1);
        tanh(kernel, h1);
        fc(kernel, precision, p, dense16, 1, h1, h2);
        tanh(kernel, h2);
        let mut view = [0.0f32; 2];
        fc(kernel, precision, p, dense16, 2, h2, &mut view);
        tanh(kernel, &mut view);
        NetOutput {
            view,
            p_stop: self.stop_head(),
        }
    }

    /// The stop head on the FC input: P(stop).
    fn stop_head(&mut self) -> f32 {
        let (kernel, precision) = (self.kernel, self.precision);
        let (p, dense16) = (&self.params, &self.dense16);
        let [s1, s2] = STOP_HIDDEN;
        let (h1, h2) = (&mut self.hidden1[..s1], &mut self.hidden2[..s2]);
        fc(kernel, precision, p, dense16, 3, &self.input, h1);
        tanh(kernel, h1);
        fc(kernel, precision, p, dense16, 4, h1, h2);
        tanh(kernel, h2);
        let mut logit = [0.0f32; 1];
        fc(kernel, precision, p, dense16, 5, h2, &mut logit);
        1.0 / (1.0 + (-logit[0]).exp())
    }
}

/// Dense layer `layer` of [`DENSE`] on `x` into `out`, on `kernel` at `precision`.
fn fc(
    kernel: Kernel,
    precision: Precision,
    p: &[Vec<f32>; 16],
    dense16: &[Vec<half::f16>; 6],
    layer: usize,
    x: &[f32],
    out: &mut [f32],
) {
    let (w, b) = DENSE[layer];
    match (kernel, precision) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `kernel` is Avx2Fma or Avx512 only where the CPU has AVX2, FMA and
        // F16C (`set_kernel` and `Kernel::best` check); the weights are
        // `[out.len(), x.len()]` (`build`, `set_precision`).
        (Kernel::Avx2Fma | Kernel::Avx512, Precision::F32) => unsafe {
            avx2::dense(&p[w], &p[b], x, out)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Kernel::Avx2Fma | Kernel::Avx512, Precision::F16) => unsafe {
            avx2::dense(&dense16[layer], &p[b], x, out)
        },
        (_, Precision::F32) => dense(&p[w], &p[b], x, out),
        (_, Precision::F16) => dense(&dense16[layer], &p[b], x, out),
    }
}

/// `out = w x + b` with f32 weights `w` (`[out.len(), x.len()]`), on `kernel`.
fn dense_f32(kernel: Kernel, w: &[f32], b: &[f32], x: &[f32], out: &mut [f32]) {
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `kernel` is Avx2Fma or Avx512 only where the CPU has AVX2, FMA and
        // F16C; the callers pass `w` of `out.len() * x.len()` values.
        Kernel::Avx2Fma | Kernel::Avx512 => unsafe { avx2::dense(w, b, x, out) },
        _ => dense(w, b, x, out),
    }
}

/// tanh of every value of `v`, on `kernel`.
fn tanh(kernel: Kernel, v: &mut [f32]) {
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `kernel` is Avx2Fma or Avx512 only where the CPU has AVX2 and FMA.
        Kernel::Avx2Fma | Kernel::Avx512 => unsafe { avx2::tanh_in_place(v) },
        _ => tanh_in_place(v),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::network::NetShape;
    use crate::algo::agent::network::test_support::{SMALL, inputs, owned};

    #[test]
    fn last_conv1_row_reaches_the_output() {
        // Only the last input row differs, so only the last conv1 output row (a half
        // pooling window) differs: floor-mode pooling would drop it.
        let shape = NetShape {
            channels: 2,
            height: 23,
            width: 34,
            vector: 3,
            candidate: 0,
        };
        let mut net = PolicyNet::xavier(shape, 3);
        let (mut f, v) = inputs(&shape, 1);
        let a = net.forward(&f, &v).unwrap();
        let row = (shape.height - 1) * shape.width;
        for c in 0..shape.channels {
            let plane = c * shape.height * shape.width;
            f[plane + row..plane + row + shape.width].fill(3.0);
        }
        let b = net.forward(&f, &v).unwrap();
        assert_ne!(a, b);
    }

    /// Largest absolute difference between two outputs.
    fn max_diff(a: &NetOutput, b: &NetOutput) -> f32 {
        (a.view[0] - b.view[0])
            .abs()
            .max((a.view[1] - b.view[1]).abs())
            .max((a.p_stop - b.p_stop).abs())
    }

    /// The S state's shape.
    const S_SHAPE: NetShape = NetShape {
        channels: 128,
        height: 23,
        width: 34,
        vector: 362,
        candidate: 0,
    };

    /// `net` with its dense weights rounded to f16 values, stored as f32.
    fn f16_rounded(net: &PolicyNet) -> PolicyNet {
        let mut rounded = owned(net);
        for &(k, _) in &DENSE {
            for v in rounded[k].2.iter_mut() {
                *v = half::f16::from_f32(*v).to_f32();
            }
        }
        let views: Vec<_> = rounded
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        PolicyNet::from_tensors(&net.shape(), &views).unwrap()
    }

    #[test]
    fn f16_forward_is_f32_forward_on_rounded_weights() {
        for shape in [SMALL, S_SHAPE] {
            let exact = PolicyNet::xavier(shape, 21);
            let mut reference = f16_rounded(&exact);
            let mut exact = exact;
            let mut half_net = exact.clone();
            half_net.set_precision(Precision::F16).unwrap();
            assert_eq!(half_net.precision(), Precision::F16);
            // The loaded f32 values are kept, whatever the precision.
            assert_eq!(half_net.params, exact.params);
            for kernel in [Kernel::Portable, Kernel::best()] {
                assert!(half_net.set_kernel(kernel) && reference.set_kernel(kernel));
                assert!(exact.set_kernel(kernel));
                let mut moved = 0.0f32;
                for seed in 0..3 {
                    let (f, v) = inputs(&shape, seed);
                    let a = half_net.forward(&f, &v).unwrap();
                    let b = reference.forward(&f, &v).unwrap();
                    assert!(
                        max_diff(&a, &b) <= 1e-6,
                        "{shape} {kernel:?}: {a:?} vs {b:?}"
                    );
                    moved = moved.max(max_diff(&a, &exact.forward(&f, &v).unwrap()));
                }
                // The f16 path really reads rounded weights: it moves off the exact one.
                assert!(moved > 0.0 && moved < 1e-2, "{shape} {kernel:?}: {moved}");
            }
            half_net.set_precision(Precision::F32).unwrap();
            let (f, v) = inputs(&shape, 5);
            assert_eq!(half_net.forward(&f, &v), exact.forward(&f, &v));
        }
    }

    #[test]
    fn kernels_agree() {
        assert!(Kernel::Portable.available());
        assert!(Kernel::best().available());
        if !Kernel::Avx2Fma.available() {
            eprintln!("skipped: no AVX2/FMA on this CPU, only the portable kernel runs");
            return;
        }
        if !Kernel::Avx512.available() {
            eprintln!("skipped in part: no AVX-512F on this CPU, its kernel is not compared");
        }
        // Odd and even sides, widths with and without a partial 8-pixel block.
        let shapes = [
            SMALL,
            NetShape {
                channels: 128,
                height: 23,
                width: 34,
                vector: 362,
                candidate: 0,
            },
            NetShape {
                channels: 5,
                height: 8,
                width: 19,
                vector: 0,
                candidate: 0,
            },
            NetShape {
                channels: 2,
                height: 12,
                width: 7,
                vector: 4,
                candidate: 0,
            },
        ];
        for (k, shape) in shapes.into_iter().enumerate() {
            let mut net = PolicyNet::xavier(shape, 40 + k as u64);
            for precision in [Precision::F32, Precision::F16] {
                net.set_precision(precision).unwrap();
                for seed in 0..3 {
                    let (f, v) = inputs(&shape, seed);
                    assert!(net.set_kernel(Kernel::Portable));
                    let a = net.forward(&f, &v).unwrap();
                    for kernel in [Kernel::Avx2Fma, Kernel::Avx512] {
                        if !net.set_kernel(kernel) {
                            continue;
                        }
                        let b = net.forward(&f, &v).unwrap();
                        let d = max_diff(&a, &b);
                        assert!(
                            d < 1e-6,
                            "{shape} {precision:?} {kernel:?}, seed {seed}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn forward_rejects_wrong_lengths() {
        let mut net = PolicyNet::xavier(SMALL, 1);
        let (f, v) = inputs(&SMALL, 2);
        assert_eq!(
            net.forward(&f[1..], &v),
            Err(InputError::Features {
                expected: SMALL.feature_len(),
                found: SMALL.feature_len() - 1
            })
        );
        assert_eq!(
            net.forward(&f, &[0.0; 6]),
            Err(InputError::Vector {
                expected: 5,
                found: 6
            })
        );
        let out = net.forward(&f, &v).unwrap();
        assert!(out.view.iter().all(|x| x.abs() <= 1.0));
        assert!((0.0..=1.0).contains(&out.p_stop));
    }

    /// The candidate head by hand from the tensors: tanh(fc1 x), then per candidate
    /// fc3 tanh(fc2 [context; candidate]).
    fn candidate_scores_by_hand(net: &PolicyNet, candidates: &[f32]) -> Vec<f32> {
        let k = net.shape().candidate;
        let t = net.tensors();
        let layer = |w: &[f32], b: &[f32], x: &[f32]| -> Vec<f32> {
            b.iter()
                .enumerate()
                .map(|(o, bias)| {
                    bias + w[o * x.len()..(o + 1) * x.len()]
                        .iter()
                        .zip(x)
                        .map(|(a, b)| a * b)
                        .sum::<f32>()
                })
                .collect()
        };
        let context: Vec<f32> = layer(t[4].2, t[5].2, &net.input)
            .into_iter()
            .map(f32::tanh)
            .collect();
        candidates
            .chunks_exact(k)
            .map(|x| {
                let joined: Vec<f32> = context.iter().chain(x).copied().collect();
                let h: Vec<f32> = layer(t[6].2, t[7].2, &joined)
                    .into_iter()
                    .map(f32::tanh)
                    .collect();
                layer(t[8].2, t[9].2, &h)[0]
            })
            .collect()
    }

    #[test]
    fn the_candidate_head_scores_each_candidate_on_every_kernel() {
        let shape = NetShape {
            candidate: 6,
            ..SMALL
        };
        let mut net = PolicyNet::xavier(shape, 8);
        let (f, v) = inputs(&shape, 3);
        let candidates: Vec<f32> = (0..4 * 6)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 5.0)
            .collect();
        let mut scores = [0.0f32; 4];
        assert!(net.set_kernel(Kernel::Portable));
        let p_stop = net
            .forward_candidates(&f, &v, &candidates, &mut scores)
            .unwrap();
        let expected = candidate_scores_by_hand(&net, &candidates);
        for (a, b) in scores.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-5, "{scores:?} vs {expected:?}");
        }
        assert!((0.0..=1.0).contains(&p_stop));
        // Different candidates score differently; the same one the same.
        assert_ne!(scores[0], scores[1]);
        let mut again = [0.0f32; 1];
        net.forward_candidates(&f, &v, &candidates[6..12], &mut again)
            .unwrap();
        assert_eq!(again[0], scores[1]);
        for kernel in [Kernel::Avx2Fma, Kernel::Avx512] {
            if !net.set_kernel(kernel) {
                eprintln!("skipped: the {kernel:?} kernel is not available on this CPU");
                continue;
            }
            let mut other = [0.0f32; 4];
            let q = net
                .forward_candidates(&f, &v, &candidates, &mut other)
                .unwrap();
            for (a, b) in scores.iter().zip(&other) {
                assert!((a - b).abs() < 1e-6, "{kernel:?}: {scores:?} vs {other:?}");
            }
            assert!((p_stop - q).abs() < 1e-6);
        }
    }

    #[test]
    fn each_head_refuses_the_other_heads_forward_pass() {
        let (f, v) = inputs(&SMALL, 1);
        let mut angles = PolicyNet::xavier(SMALL, 1);
        let mut scores = [0.0f32; 2];
        assert_eq!(
            angles.forward_candidates(&f, &v, &[0.0; 4], &mut scores),
            Err(InputError::Head { candidates: false })
        );
        let mut scoring = PolicyNet::xavier(
            NetShape {
                candidate: 2,
                ..SMALL
            },
            1,
        );
        assert_eq!(
            scoring.forward(&f, &v),
            Err(InputError::Head { candidates: true })
        );
        assert_eq!(
            scoring.forward_candidates(&f, &v, &[0.0; 3], &mut scores),
            Err(InputError::Candidates {
                expected: 4,
                found: 3
            })
        );
        assert!(
            scoring
                .forward_candidates(&f, &v, &[0.0; 4], &mut scores)
                .is_ok()
        );
    }

    #[test]
    fn the_f16_candidate_head_is_the_f32_one_on_rounded_weights() {
        let shape = NetShape {
            candidate: 5,
            ..SMALL
        };
        let exact = PolicyNet::xavier(shape, 30);
        let mut reference = f16_rounded(&exact);
        let mut half_net = exact.clone();
        half_net.set_precision(Precision::F16).unwrap();
        let (f, v) = inputs(&shape, 4);
        let c: Vec<f32> = (0..3 * 5).map(|i| (i as f32 * 0.37).sin()).collect();
        for kernel in [Kernel::Portable, Kernel::best()] {
            assert!(half_net.set_kernel(kernel) && reference.set_kernel(kernel));
            let (mut a, mut b) = ([0.0f32; 3], [0.0f32; 3]);
            let pa = half_net.forward_candidates(&f, &v, &c, &mut a).unwrap();
            let pb = reference.forward_candidates(&f, &v, &c, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-6, "{kernel:?}: {a:?} vs {b:?}");
            }
            assert!((pa - pb).abs() <= 1e-6);
        }
    }
}
