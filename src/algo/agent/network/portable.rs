//! The portable kernel (plain Rust, auto-vectorised for the build target): the 3x3
//! convolutions, the max-pool and the dense layers.

use super::architecture::{CONV1_FILTERS, CONV2_FILTERS};
use super::precision::DenseWeight;

/// Filters computed together by [`conv3x3_acc`] (both convolutions have a multiple).
const FILTER_BLOCK: usize = 4;
/// Output columns computed together by [`conv3x3_acc`].
const COLUMN_BLOCK: usize = 8;
const _: () = assert!(
    CONV1_FILTERS.is_multiple_of(FILTER_BLOCK) && CONV2_FILTERS.is_multiple_of(FILTER_BLOCK)
);

/// 3x3 convolution, stride 1, no padding, ADDED to `out`: `input` is `c_in x h x w`,
/// `weight` is `[c_out, c_in, 3, 3]`, `out` is `c_out x (h - 2) x (w - 2)`, all
/// row-major, `c_out` a multiple of 4.
///
/// Register-blocked for auto-vectorisation: 4 filters x 8 output columns of one row
/// are accumulated in locals over all input channels and taps; each tap loads one
/// contiguous input row segment, shared by the 4 filters. Always inlined, so that a
/// caller compiled for a wider instruction set vectorises it to that width.
#[inline(always)]
pub(crate) fn conv3x3_acc(input: &[f32], h: usize, w: usize, weight: &[f32], out: &mut [f32]) {
    const XB: usize = COLUMN_BLOCK;
    let (oh, ow) = (h - 2, w - 2);
    let (plane_in, plane_out) = (h * w, oh * ow);
    let c_in = input.len() / plane_in;
    let c_out = out.len() / plane_out;
    let k_len = c_in * 9;
    for f0 in (0..c_out).step_by(FILTER_BLOCK) {
        let wb = &weight[f0 * k_len..(f0 + FILTER_BLOCK) * k_len];
        for oy in 0..oh {
            let mut x0 = 0;
            while x0 + XB <= ow {
                let mut acc = [[0.0f32; XB]; FILTER_BLOCK];
                for (c, chan) in input.chunks_exact(plane_in).enumerate() {
                    for ky in 0..3 {
                        let start = (oy + ky) * w + x0;
                        let row = &chan[start..start + XB + 2];
                        for kx in 0..3 {
                            let src = &row[kx..kx + XB];
                            for (j, a) in acc.iter_mut().enumerate() {
                                let wv = wb[j * k_len + c * 9 + ky * 3 + kx];
                                for i in 0..XB {
                                    a[i] += wv * src[i];
                                }
                            }
                        }
                    }
                }
                for (j, a) in acc.iter().enumerate() {
                    let o = (f0 + j) * plane_out + oy * ow + x0;
                    for (d, v) in out[o..o + XB].iter_mut().zip(a) {
                        *d += v;
                    }
                }
                x0 += XB;
            }
            for x in x0..ow {
                for j in 0..FILTER_BLOCK {
                    let wf = &wb[j * k_len..(j + 1) * k_len];
                    let mut acc = 0.0f32;
                    for (chan, wc) in input.chunks_exact(plane_in).zip(wf.chunks_exact(9)) {
                        for ky in 0..3 {
                            let row = &chan[(oy + ky) * w + x..(oy + ky) * w + x + 3];
                            acc += wc[ky * 3] * row[0]
                                + wc[ky * 3 + 1] * row[1]
                                + wc[ky * 3 + 2] * row[2];
                        }
                    }
                    out[(f0 + j) * plane_out + oy * ow + x] += acc;
                }
            }
        }
    }
}

/// [`conv3x3_acc`] into `out` initialised with the per-filter `bias`, then ReLU.
pub(super) fn conv3x3_relu(
    input: &[f32],
    h: usize,
    w: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let plane = (h - 2) * (w - 2);
    for (o, b) in out.chunks_exact_mut(plane).zip(bias) {
        o.fill(*b);
    }
    conv3x3_acc(input, h, w, weight, out);
    for v in out.iter_mut() {
        *v = v.max(0.0);
    }
}

/// Max-pool 2x2 stride 2 in ceil mode: `input` is `channels x h x w`, `out` is
/// `channels x ceil(h/2) x ceil(w/2)`; the last window of an odd side covers only the
/// existing row or column.
pub(super) fn max_pool2_ceil(input: &[f32], h: usize, w: usize, out: &mut [f32]) {
    let (ph, pw) = (h.div_ceil(2), w.div_ceil(2));
    for (chan, o) in input.chunks_exact(h * w).zip(out.chunks_exact_mut(ph * pw)) {
        for py in 0..ph {
            let rows = &chan[2 * py * w..((2 * py + 2).min(h)) * w];
            for px in 0..pw {
                let (x0, x1) = (2 * px, (2 * px + 2).min(w));
                let mut m = f32::NEG_INFINITY;
                for row in rows.chunks_exact(w) {
                    for &v in &row[x0..x1] {
                        m = m.max(v);
                    }
                }
                o[py * pw + px] = m;
            }
        }
    }
}

/// Fully connected layer: `out[j] = bias[j] + dot(weight row j, x)`, `weight` being
/// `[out.len(), x.len()]` row-major, each weight widened to f32 (exactly) before its
/// product: 16 lane accumulators, then the tail.
pub(super) fn dense<W: DenseWeight>(weight: &[W], bias: &[f32], x: &[f32], out: &mut [f32]) {
    const LANES: usize = 16;
    let (cx, rx) = x.as_chunks::<LANES>();
    for ((o, row), b) in out.iter_mut().zip(weight.chunks_exact(x.len())).zip(bias) {
        let (cw, rw) = row.as_chunks::<LANES>();
        let mut acc = [0.0f32; LANES];
        for (w, xs) in cw.iter().zip(cx) {
            let wide = W::widen16(w);
            for i in 0..LANES {
                acc[i] += wide[i] * xs[i];
            }
        }
        let mut tail = 0.0f32;
        for (w, xs) in rw.iter().zip(rx) {
            tail += w.to_f32() * xs;
        }
        *o = W::add_bias(*b, sum_lanes(acc), tail);
    }
}

/// Sum of 16 partial sums, pairwise.
fn sum_lanes(mut acc: [f32; 16]) -> f32 {
    let mut width = acc.len();
    while width > 1 {
        width /= 2;
        for i in 0..width {
            acc[i] += acc[i + width];
        }
    }
    acc[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ceil_pool_keeps_the_half_windows() {
        // 3 x 3 map: floor mode would give only the top-left window (max 5).
        let input = [1.0, 0.0, 2.0, 5.0, 3.0, 0.0, 0.5, 4.0, 9.0];
        let mut out = [0.0; 4];
        max_pool2_ceil(&input, 3, 3, &mut out);
        assert_eq!(out, [5.0, 2.0, 4.0, 9.0]);
    }
}
