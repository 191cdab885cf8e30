//! conv1's bias, ReLU and 2x2 stride-2 ceil-mode max-pooling as one custom candle op:
//! one pass forward, one backward, instead of half a dozen tensor operations on the
//! largest activation of the network (and as many gradient tensors).
//!
//! The gradient follows candle's rules for the same operations: a window's gradient
//! goes, whole, to every position whose row maximum and window maximum it equals (max
//! over columns, then over rows), and on through ReLU where the biased input is >= 0.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};

/// `max-pool(relu(x + bias))` of `x` `[N, F, H, W]` and `bias` `[F]`, giving
/// `[N, F, ceil(H / 2), ceil(W / 2)]`.
pub(super) struct BiasReluPool;

/// The contiguous f32 data of a custom op argument.
fn data<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        bail!("bias-relu-pool: non-contiguous argument");
    };
    Ok(&s.as_slice::<f32>()?[start..end])
}

/// The ReLU of `v`.
fn relu(v: f32) -> f32 {
    if v < 0.0 { 0.0 } else { v }
}

/// Calls `cell(plane, py, px, rows, cols)` for every window of every `h x w` plane:
/// `rows` and `cols` are the window's in-bounds rows and columns.
fn windows(
    planes: usize,
    (h, w): (usize, usize),
    mut cell: impl FnMut(usize, usize, usize, std::ops::Range<usize>, std::ops::Range<usize>),
) {
    for p in 0..planes {
        for py in 0..h.div_ceil(2) {
            for px in 0..w.div_ceil(2) {
                cell(
                    p,
                    py,
                    px,
                    2 * py..(2 * py + 2).min(h),
                    2 * px..(2 * px + 2).min(w),
                );
            }
        }
    }
}

impl CustomOp2 for BiasReluPool {
    fn name(&self) -> &'static str {
        "policy-bias-relu-pool"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, f, h, w) = l1.shape().dims4()?;
        let (x, bias) = (data(s1, l1)?, data(s2, l2)?);
        if bias.len() != f {
            bail!(
                "bias-relu-pool: bias {:?} for input {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        let (ph, pw) = (h.div_ceil(2), w.div_ceil(2));
        let mut out = vec![0.0f32; n * f * ph * pw];
        windows(n * f, (h, w), |p, py, px, rows, cols| {
            let b = bias[p % f];
            // ReLU output >= 0: the padding of the odd row or column (0) never wins.
            let mut m = 0.0f32;
            for y in rows {
                for xx in cols.clone() {
                    m = m.max(relu(x[(p * h + y) * w + xx] + b));
                }
            }
            out[(p * ph + py) * pw + px] = m;
        });
        Ok((CpuStorage::F32(out), Shape::from((n, f, ph, pw))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (n, f, h, w) = x.dims4()?;
        let (ph, pw) = (h.div_ceil(2), w.div_ceil(2));
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let bv = bias.to_vec1::<f32>()?;
        let yv = res.flatten_all()?.to_vec1::<f32>()?;
        let gv = grad.flatten_all()?.to_vec1::<f32>()?;
        let mut gx = vec![0.0f32; xv.len()];
        windows(n * f, (h, w), |p, py, px, rows, cols| {
            let cell = (p * ph + py) * pw + px;
            let (m, g) = (yv[cell], gv[cell]);
            let b = bv[p % f];
            for y in rows {
                let at = |xx: usize| (p * h + y) * w + xx;
                // The row's maximum, the padding column included.
                let mut row_max = if cols.len() < 2 { 0.0f32 } else { f32::MIN };
                for xx in cols.clone() {
                    row_max = row_max.max(relu(xv[at(xx)] + b));
                }
                if row_max != m {
                    continue;
                }
                for xx in cols.clone() {
                    let v = xv[at(xx)] + b;
                    if relu(v) == row_max && v >= 0.0 {
                        gx[at(xx)] = g;
                    }
                }
            }
        });
        // The bias gradient: per filter, the sum over samples and positions.
        let gx = Tensor::from_vec(gx, (n, f, h, w), x.device())?;
        let gb = gx
            .sum_keepdim(3)?
            .sum_keepdim(2)?
            .sum_keepdim(0)?
            .flatten_all()?;
        Ok((Some(gx), Some(gb)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// The same with candle's own operations: bias, ReLU, zero padding, max, max.
    fn reference(x: &Tensor, bias: &Tensor) -> Tensor {
        let (n, c, h, w) = x.dims4().unwrap();
        let x = x
            .broadcast_add(&bias.reshape((1, (), 1, 1)).unwrap())
            .unwrap()
            .relu()
            .unwrap();
        let x = x.pad_with_zeros(2, 0, h % 2).unwrap();
        let x = x.pad_with_zeros(3, 0, w % 2).unwrap();
        x.reshape((n, c, h.div_ceil(2), 2, w.div_ceil(2), 2))
            .unwrap()
            .max(5)
            .unwrap()
            .max(3)
            .unwrap()
    }

    #[test]
    fn ceil_pool_values_and_gradient() {
        // 3 x 3 input: the bottom-right half window holds the global maximum.
        let dev = Device::Cpu;
        let x = [1.0f32, 0.0, 2.0, 5.0, 3.0, 0.0, 0.5, 4.0, 9.0];
        let v = Var::from_slice(&x, (1, 1, 3, 3), &dev).unwrap();
        let b = Var::from_slice(&[0.0f32], 1, &dev).unwrap();
        let y = v
            .as_tensor()
            .apply_op2(b.as_tensor(), BiasReluPool)
            .unwrap();
        assert_eq!(values(&y), [5.0, 2.0, 4.0, 9.0]);
        let grads = y.sum_all().unwrap().backward().unwrap();
        let g = values(grads.get(&v).unwrap());
        assert_eq!(g, [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
        assert_eq!(values(grads.get(&b).unwrap()), [4.0]);
    }

    #[test]
    fn matches_candle_bias_relu_and_pooling_with_ties_and_zero_maps() {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (n, f, h, w) in [(2, 3, 7, 9), (3, 8, 21, 32), (1, 2, 4, 5)] {
            // Values on a coarse grid (ties), some samples all zero (no feature map).
            let x: Vec<f32> = (0..n * f * h * w)
                .map(|i| {
                    if i < f * h * w && n > 1 {
                        0.0
                    } else {
                        f32::from(rng.random_range(-4i8..5)) * 0.25
                    }
                })
                .collect();
            let bias: Vec<f32> = (0..f).map(|k| [0.0, 0.25, -0.5][k % 3]).collect();
            let xv = Var::from_slice(&x, (n, f, h, w), &dev).unwrap();
            let bv = Var::from_slice(&bias, f, &dev).unwrap();
            let r: Vec<f32> = (0..n * f * h.div_ceil(2) * w.div_ceil(2))
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect();
            let r = Tensor::from_slice(&r, (n, f, h.div_ceil(2), w.div_ceil(2)), &dev).unwrap();
            let ours = xv
                .as_tensor()
                .apply_op2(bv.as_tensor(), BiasReluPool)
                .unwrap();
            let theirs = reference(xv.as_tensor(), bv.as_tensor());
            assert_eq!(values(&ours), values(&theirs), "forward {n}x{f}x{h}x{w}");
            let g1 = (ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (theirs * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let (a, b) = (values(g1.get(&xv).unwrap()), values(g2.get(&xv).unwrap()));
            assert_eq!(a, b, "input gradient {n}x{f}x{h}x{w}");
            let (a, b) = (values(g1.get(&bv).unwrap()), values(g2.get(&bv).unwrap()));
            for (u, v) in a.iter().zip(&b) {
                assert!(
                    (u - v).abs() <= 1e-4 * (1.0 + v.abs()),
                    "bias gradient: {u} vs {v}"
                );
            }
        }
    }
}
