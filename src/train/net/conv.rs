//! The custom candle ops of [`TrainNet`](super::TrainNet)'s 3x3 convolutions: forward,
//! kernel gradient and input gradient, on the hand-written kernels, the batch split
//! over threads in fixed blocks of samples.

use crate::algo::agent::network::{Conv1, conv3x3_acc};
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};

/// Defines `$name`, which runs the always-inlined kernel `$kernel` compiled for the
/// instruction set `$isa` where the CPU has it, else for the build target. Both do the
/// same operations in the same order (Rust never fuses a multiply and an add on its
/// own), so the results are the same bit for bit; `$isa` only widens the vectors.
macro_rules! wide_build {
    ($name:ident, $wide:ident, $isa:tt, $kernel:path, ($($arg:ident: $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $isa)]
        fn $wide($($arg: $ty),*) {
            $kernel($($arg),*)
        }

        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!($isa) {
                // SAFETY: the CPU has the instruction set (checked just above).
                return unsafe { $wide($($arg),*) };
            }
            $kernel($($arg),*)
        }
    };
}

// The forward kernel works on 8 output columns at a time, AVX2's width; the kernel
// gradient on runs of 32 channels, two AVX-512 registers.
wide_build!(conv_fwd, conv_fwd_avx2, "avx2", conv3x3_acc, (input: &[f32], h: usize, w: usize, weight: &[f32], out: &mut [f32]));
wide_build!(kernel_grad, kernel_grad_avx512, "avx512f", kernel_grad_acc, (input: &[f32], h: usize, w: usize, grad: &[f32], gk_t: &mut [f32], scratch: &mut GradScratch));
wide_build!(input_grad, input_grad_avx2, "avx2", input_grad_acc, (grad: &[f32], oh: usize, ow: usize, kernel: &[f32], gin: &mut [f32]));

/// Samples per block of work of the convolution ops (fixed, so that the summation
/// order of the kernel gradient does not depend on the thread count).
const SAMPLES_PER_BLOCK: usize = 8;

/// The contiguous f32 data and the 4 dimensions of a custom op argument.
fn data4<'a>(s: &'a CpuStorage, l: &Layout) -> Result<(&'a [f32], [usize; 4])> {
    let (n, c, h, w) = l.shape().dims4()?;
    let Some((start, end)) = l.contiguous_offsets() else {
        bail!("policy conv: non-contiguous argument");
    };
    Ok((&s.as_slice::<f32>()?[start..end], [n, c, h, w]))
}

/// Runs `job` for every block of `n` samples (block `b` holds samples `8b .. 8b + 8`)
/// on the current rayon pool (the trainer's); results in block order.
fn par_blocks<T: Send>(n: usize, job: impl Fn(std::ops::Range<usize>) -> T + Sync) -> Vec<T> {
    use rayon::prelude::*;
    (0..n.div_ceil(SAMPLES_PER_BLOCK))
        .into_par_iter()
        .map(|b| job(b * SAMPLES_PER_BLOCK..((b + 1) * SAMPLES_PER_BLOCK).min(n)))
        .collect()
}

/// 3x3 convolution (stride 1, no padding, no bias) of `[N, C, H, W]` by an
/// `[F, C, 3, 3]` kernel (F a multiple of 4), giving `[N, F, H - 2, W - 2]`. The
/// backward pass gives the kernel gradient, and the input gradient if `input_grad`.
#[derive(Clone, Copy)]
pub(super) struct Conv3x3 {
    /// Whether the backward pass computes the input gradient.
    pub(super) input_grad: bool,
}

impl CustomOp2 for Conv3x3 {
    fn name(&self) -> &'static str {
        "policy-conv3x3"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, [n, c, h, w]) = data4(s1, l1)?;
        let (k, [f, kc, kh, kw]) = data4(s2, l2)?;
        if (kc, kh, kw) != (c, 3, 3) || !f.is_multiple_of(4) || h < 3 || w < 3 {
            bail!(
                "policy conv: kernel {:?} does not fit input {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        let (sample_in, sample_out) = (c * h * w, f * (h - 2) * (w - 2));
        // conv1 (8 filters) runs on the inference network's fastest kernel.
        let conv1 = (f == Conv1::FILTERS).then(|| Conv1::new(k, [0.0; Conv1::FILTERS], c));
        let blocks = par_blocks(n, |samples| {
            let mut conv1 = conv1.clone();
            let mut out = vec![0.0f32; samples.len() * sample_out];
            for (i, o) in samples.zip(out.chunks_exact_mut(sample_out)) {
                let xi = &x[i * sample_in..(i + 1) * sample_in];
                match conv1.as_mut() {
                    Some(conv1) => conv1.run(xi, (c, h, w), o),
                    None => conv_fwd(xi, h, w, k, o),
                }
            }
            out
        });
        Ok((
            CpuStorage::F32(blocks.concat()),
            Shape::from((n, f, h - 2, w - 2)),
        ))
    }

    fn bwd(
        &self,
        input: &Tensor,
        kernel: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let grad_kernel = input.apply_op2_no_bwd(&grad, &KernelGrad)?;
        let grad_input = if self.input_grad {
            Some(grad.apply_op2_no_bwd(kernel, &InputGrad)?)
        } else {
            None
        };
        Ok((grad_input, Some(grad_kernel)))
    }
}

/// Kernel gradient of [`Conv3x3`]: arguments are the input `[N, C, H, W]` and the
/// output gradient `[N, F, H - 2, W - 2]`; the result is `[F, C, 3, 3]`.
struct KernelGrad;

impl CustomOp2 for KernelGrad {
    fn name(&self) -> &'static str {
        "policy-conv3x3-kernel-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, [n, c, h, w]) = data4(s1, l1)?;
        let (g, [gn, f, oh, ow]) = data4(s2, l2)?;
        if (gn, oh + 2, ow + 2) != (n, h, w) {
            bail!(
                "policy conv: gradient {:?} does not fit input {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        let (sample_in, sample_g) = (c * h * w, f * oh * ow);
        let partials = par_blocks(n, |samples| {
            let (mut gk_t, mut scratch) = (vec![0.0f32; f * 9 * c], GradScratch::default());
            for i in samples {
                let xi = &x[i * sample_in..(i + 1) * sample_in];
                let gi = &g[i * sample_g..(i + 1) * sample_g];
                kernel_grad(xi, h, w, gi, &mut gk_t, &mut scratch);
            }
            gk_t
        });
        let mut total_t = vec![0.0f32; f * 9 * c];
        for p in &partials {
            for (t, v) in total_t.iter_mut().zip(p) {
                *t += v;
            }
        }
        // [F, 3, 3, C] -> [F, C, 3, 3].
        let mut total = vec![0.0f32; f * c * 9];
        for (ft, row) in total_t.chunks_exact(c).enumerate() {
            let (fi, t) = (ft / 9, ft % 9);
            for (ci, v) in row.iter().enumerate() {
                total[(fi * c + ci) * 9 + t] = *v;
            }
        }
        Ok((CpuStorage::F32(total), Shape::from((f, c, 3, 3))))
    }
}

/// Input gradient of [`Conv3x3`]: arguments are the output gradient
/// `[N, F, H - 2, W - 2]` and the kernel `[F, C, 3, 3]`; the result is `[N, C, H, W]`.
struct InputGrad;

impl CustomOp2 for InputGrad {
    fn name(&self) -> &'static str {
        "policy-conv3x3-input-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (g, [n, f, oh, ow]) = data4(s1, l1)?;
        let (k, [kf, c, kh, kw]) = data4(s2, l2)?;
        if (kf, kh, kw) != (f, 3, 3) {
            bail!(
                "policy conv: kernel {:?} does not fit gradient {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        let (h, w) = (oh + 2, ow + 2);
        let (sample_g, sample_in) = (f * oh * ow, c * h * w);
        let blocks = par_blocks(n, |samples| {
            let mut out = vec![0.0f32; samples.len() * sample_in];
            for (i, o) in samples.zip(out.chunks_exact_mut(sample_in)) {
                input_grad(&g[i * sample_g..(i + 1) * sample_g], oh, ow, k, o);
            }
            out
        });
        Ok((CpuStorage::F32(blocks.concat()), Shape::from((n, c, h, w))))
    }
}

/// Adds the kernel gradient of one sample to `gk_t`, stored tap-major as
/// `[F, 3, 3, C]`: `gk_t[f, ky, kx, c] += sum over (oy, ox) of grad[f, oy, ox] *
/// input[c, oy + ky, ox + kx]`, with `input` `C x h x w` and `grad`
/// `F x (h - 2) x (w - 2)`. `scratch` is reused space.
///
/// The input is first made channel-last (in blocks of pixels, so that both sides
/// stream through the cache), so that every (filter, tap, output position) adds one
/// contiguous run of channels scaled by one gradient value: the vectorised axpy of the
/// forward kernel, with 32 channels of accumulators held in registers. Zero gradient
/// values (most of them: ReLU and max-pooling) are listed out once per filter.
#[inline(always)]
fn kernel_grad_acc(
    input: &[f32],
    h: usize,
    w: usize,
    grad: &[f32],
    gk_t: &mut [f32],
    scratch: &mut GradScratch,
) {
    const CB: usize = 32;
    let (oh, ow) = (h - 2, w - 2);
    let plane = h * w;
    let c_in = input.len() / plane;
    let GradScratch { xt, nonzero } = scratch;
    xt.resize(input.len(), 0.0);
    // A plain slice: stores through it cannot change its length, so the bounds are
    // loaded once rather than on every store.
    let xt: &mut [f32] = xt;
    // Transposed in 16 x 16 tiles (a cache line of 16 pixels or of 16 channels per
    // row), so that reads and writes both stay within a few lines.
    const TILE: usize = 16;
    for c0 in (0..c_in).step_by(TILE) {
        let c1 = (c0 + TILE).min(c_in);
        for p0 in (0..plane).step_by(TILE) {
            let p1 = (p0 + TILE).min(plane);
            for c in c0..c1 {
                let src = &input[c * plane + p0..c * plane + p1];
                for (i, v) in src.iter().enumerate() {
                    xt[(p0 + i) * c_in + c] = *v;
                }
            }
        }
    }
    for (f, gf) in grad.chunks_exact(oh * ow).enumerate() {
        // (input pixel of the output position, gradient value), in scan order.
        nonzero.clear();
        for (oy, grow) in gf.chunks_exact(ow).enumerate() {
            for (ox, &g) in grow.iter().enumerate() {
                if g != 0.0 {
                    nonzero.push((oy * w + ox, g));
                }
            }
        }
        for t in 0..9 {
            let shift = (t / 3) * w + t % 3;
            let dst = &mut gk_t[(f * 9 + t) * c_in..(f * 9 + t + 1) * c_in];
            let mut c0 = 0;
            while c0 + CB <= c_in {
                let mut acc = [0.0f32; CB];
                for &(pixel, g) in nonzero.iter() {
                    let base = (pixel + shift) * c_in + c0;
                    let x = &xt[base..base + CB];
                    for i in 0..CB {
                        acc[i] += g * x[i];
                    }
                }
                for (d, a) in dst[c0..c0 + CB].iter_mut().zip(acc) {
                    *d += a;
                }
                c0 += CB;
            }
            if c0 < c_in {
                let rest = &mut dst[c0..];
                for &(pixel, g) in nonzero.iter() {
                    let base = (pixel + shift) * c_in + c0;
                    for (d, x) in rest.iter_mut().zip(&xt[base..base + c_in - c0]) {
                        *d += g * x;
                    }
                }
            }
        }
    }
}

/// Reused space of [`kernel_grad_acc`].
#[derive(Default)]
struct GradScratch {
    /// The input, channel-last.
    xt: Vec<f32>,
    /// A filter's non-zero gradient values with their input pixel.
    nonzero: Vec<(usize, f32)>,
}

/// Adds the input gradient of one sample to `gin` (`C x (oh + 2) x (ow + 2)`):
/// `gin[c, oy + ky, ox + kx] += kernel[f, c, ky, kx] * grad[f, oy, ox]`, with `grad`
/// `F x oh x ow` and `kernel` `[F, C, 3, 3]`.
#[inline(always)]
fn input_grad_acc(grad: &[f32], oh: usize, ow: usize, kernel: &[f32], gin: &mut [f32]) {
    let w = ow + 2;
    let plane_in = (oh + 2) * w;
    let c_in = gin.len() / plane_in;
    for (f, gf) in grad.chunks_exact(oh * ow).enumerate() {
        for (c, gc) in gin.chunks_exact_mut(plane_in).enumerate() {
            let k = &kernel[(f * c_in + c) * 9..(f * c_in + c + 1) * 9];
            for (oy, grow) in gf.chunks_exact(ow).enumerate() {
                for ky in 0..3 {
                    for kx in 0..3 {
                        let kv = k[ky * 3 + kx];
                        let start = (oy + ky) * w + kx;
                        for (d, g) in gc[start..start + ow].iter_mut().zip(grow) {
                            *d += kv * g;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// All values of a tensor, flattened.
    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// `a` and `b` agree within `tol * (1 + |b|)` element-wise.
    fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (u, v) in a.iter().zip(b) {
            assert!((u - v).abs() <= tol * (1.0 + v.abs()), "{what}: {u} vs {v}");
        }
    }

    #[test]
    fn conv_op_gradients_match_candle_conv2d() {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (n, c, h, w, f) in [(2, 5, 7, 9, 4), (3, 40, 8, 13, 4), (3, 40, 8, 13, 8)] {
            let mut uniform = |len: usize, zeros: f32| -> Vec<f32> {
                (0..len)
                    .map(|_| {
                        let v = rng.random_range(-1.0f32..1.0);
                        if v.abs() < zeros { 0.0 } else { v }
                    })
                    .collect()
            };
            let x = Var::from_slice(&uniform(n * c * h * w, 0.0), (n, c, h, w), &dev).unwrap();
            let k = Var::from_slice(&uniform(f * c * 9, 0.0), (f, c, 3, 3), &dev).unwrap();
            let r = uniform(n * f * (h - 2) * (w - 2), 0.5);
            let r = Tensor::from_slice(&r, (n, f, h - 2, w - 2), &dev).unwrap();
            let ours = x
                .as_tensor()
                .apply_op2(k.as_tensor(), Conv3x3 { input_grad: true })
                .unwrap();
            let reference = x.as_tensor().conv2d(k.as_tensor(), 0, 1, 1, 1).unwrap();
            assert_close(&values(&ours), &values(&reference), 1e-5, "forward");
            let g1 = (ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (reference * &r).unwrap().sum_all().unwrap();
            let g2 = g2.backward().unwrap();
            for (var, what) in [(&x, "input gradient"), (&k, "kernel gradient")] {
                let (a, b) = (values(g1.get(var).unwrap()), values(g2.get(var).unwrap()));
                assert_close(&a, &b, 1e-4, what);
            }
        }
    }
}
