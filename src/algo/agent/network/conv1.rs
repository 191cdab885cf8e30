//! The first convolution alone (bias added, no ReLU, no pooling) on the fastest kernel
//! this CPU runs: the forward pass of the training twin's conv1, whose ReLU and pooling
//! need the unpooled output for their gradients.

use super::architecture::CONV1_FILTERS;
use super::kernel::Kernel;
use super::policy_net::filters_last;
use super::portable::conv3x3_acc;

/// conv1 weights prepared for one kernel, and a row of scratch space.
#[derive(Clone, Debug)]
pub(crate) struct Conv1 {
    kernel: Kernel,
    /// `[C, 8, 3, 3]` as given (portable), or `[C][3][3][8]` (AVX2, AVX-512).
    weight: Vec<f32>,
    bias: [f32; CONV1_FILTERS],
    row: Vec<f32>,
}

impl Conv1 {
    /// Its filters.
    pub(crate) const FILTERS: usize = CONV1_FILTERS;

    /// conv1 with `weight` `[8, channels, 3, 3]` and `bias` `[8]`, on the fastest kernel.
    pub(crate) fn new(weight: &[f32], bias: [f32; CONV1_FILTERS], channels: usize) -> Self {
        let kernel = Kernel::best();
        let weight = match kernel {
            Kernel::Portable => weight.to_vec(),
            Kernel::Avx2Fma | Kernel::Avx512 => filters_last(weight, CONV1_FILTERS, channels),
        };
        Self {
            kernel,
            weight,
            bias,
            row: Vec::new(),
        }
    }

    /// conv1 of `input` (`c x h x w`, `c` the channels given to [`Conv1::new`],
    /// `h, w >= 3`) into `out`, `8 x (h - 2) x (w - 2)` channel-first. Equal to
    /// [`conv3x3_acc`] with the bias within float rounding (the SIMD kernels fuse
    /// multiply-adds and sum in another order).
    pub(crate) fn run(&mut self, input: &[f32], (c, h, w): (usize, usize, usize), out: &mut [f32]) {
        let (oh, ow) = (h - 2, w - 2);
        assert!(input.len() == c * h * w && self.weight.len() == c * 9 * CONV1_FILTERS);
        assert!(out.len() == CONV1_FILTERS * oh * ow);
        let plane = oh * ow;
        self.row.resize(CONV1_FILTERS * ow, 0.0);
        let row = &mut self.row;
        match self.kernel {
            Kernel::Portable => {
                for (f, o) in out.chunks_exact_mut(plane).enumerate() {
                    o.fill(self.bias[f]);
                }
                conv3x3_acc(input, h, w, &self.weight, out);
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                // SAFETY: the CPU has AVX2 and FMA (`Kernel::best` checks).
                let bias = unsafe { std::arch::x86_64::_mm256_loadu_ps(self.bias.as_ptr()) };
                for oy in 0..oh {
                    // SAFETY: as above; the sizes are asserted at the top.
                    unsafe {
                        super::avx2::conv1_row(input, (c, h, w), oy, &self.weight, bias, row)
                    };
                    // HWC row -> channel-first.
                    for (x, px) in row.chunks_exact(CONV1_FILTERS).enumerate() {
                        for (f, v) in px.iter().enumerate() {
                            out[f * plane + oy * ow + x] = *v;
                        }
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                for oy in 0..oh {
                    // SAFETY: the CPU has AVX-512F (`Kernel::best` checks); the sizes
                    // are asserted at the top.
                    unsafe {
                        super::avx512::conv1_row(
                            input,
                            (c, h, w),
                            oy,
                            &self.weight,
                            &self.bias,
                            row,
                        )
                    };
                    for (f, r) in row.chunks_exact(ow).enumerate() {
                        out[f * plane + oy * ow..f * plane + (oy + 1) * ow].copy_from_slice(r);
                    }
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2Fma | Kernel::Avx512 => {
                unreachable!("the x86-64 kernels are never available here")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_fastest_conv1_matches_the_portable_convolution() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (c, h, w) in [(128, 23, 34), (5, 7, 9), (3, 3, 40)] {
            let input: Vec<f32> = (0..c * h * w).map(|_| rng.random_range(0.0..1.0)).collect();
            let weight: Vec<f32> = (0..8 * c * 9)
                .map(|_| rng.random_range(-0.1..0.1))
                .collect();
            let bias = [0.1, -0.2, 0.3, 0.0, 0.5, -0.6, 0.7, 0.05];
            let plane = (h - 2) * (w - 2);
            let mut expected = vec![0.0f32; 8 * plane];
            for (f, o) in expected.chunks_exact_mut(plane).enumerate() {
                o.fill(bias[f]);
            }
            conv3x3_acc(&input, h, w, &weight, &mut expected);
            let mut out = vec![f32::NAN; 8 * plane];
            Conv1::new(&weight, bias, c).run(&input, (c, h, w), &mut out);
            for (a, b) in out.iter().zip(&expected) {
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "{c}x{h}x{w}: {a} vs {b}"
                );
            }
        }
    }
}
