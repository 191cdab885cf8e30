//! The AVX-512F conv1 of [`Kernel::Avx512`](super::Kernel::Avx512): 16 output pixels
//! of a filter per register, 8 filters x 32 pixels in 16 accumulators. Every function
//! requires a CPU with AVX-512F.

use super::architecture::CONV1_FILTERS;
use std::arch::x86_64::*;

/// Channels ahead of the one being convolved whose rows are prefetched.
const PREFETCH: usize = 2;

/// The first `n` (at most 16) lanes.
fn lanes(n: usize) -> __mmask16 {
    ((1u32 << n.min(16)) - 1) as __mmask16
}

/// Up to `16 * G` consecutive conv1 output pixels of one row, from pixel `x0`, for
/// all 8 filters, bias added: `out[f * ow + x0 + i]`. `masks` select the valid
/// pixels of each of the `G` registers of 16.
///
/// # Safety
/// AVX-512F; `row0` points at pixel `x0` of row `oy` of channel 0 of a
/// `c_in x h x w` map with `oy + 3 <= h`, and every pixel a mask selects, plus 2,
/// is inside its row; `wt` holds `c_in * 72` floats; `out` holds `8 * ow` floats and
/// `x0 + 16 * G` stays within `ow` for the selected lanes.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn conv1_pixels<const G: usize>(
    row0: *const f32,
    (c_in, plane, w, ow): (usize, usize, usize, usize),
    wt: *const f32,
    bias: &[f32],
    masks: [__mmask16; G],
    out: *mut f32,
) {
    let mut acc = [[_mm512_setzero_ps(); G]; CONV1_FILTERS];
    for c in 0..c_in {
        // The three rows of a channel PREFETCH channels ahead, into L1.
        let ahead = row0.wrapping_add((c + PREFETCH) * plane);
        for line in (0..3 * w).step_by(16) {
            _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(line).cast());
        }
        for ky in 0..3 {
            // SAFETY: within the map and the weights, as the caller guarantees;
            // masked-off lanes are not read.
            unsafe {
                let row = row0.add(c * plane + ky * w);
                let wk = wt.add((c * 3 + ky) * 24);
                for kx in 0..3 {
                    let mut x = [_mm512_setzero_ps(); G];
                    for (g, v) in x.iter_mut().enumerate() {
                        *v = _mm512_maskz_loadu_ps(masks[g], row.add(kx + 16 * g));
                    }
                    for (f, a) in acc.iter_mut().enumerate() {
                        let wv = _mm512_set1_ps(*wk.add(kx * 8 + f));
                        for g in 0..G {
                            a[g] = _mm512_fmadd_ps(wv, x[g], a[g]);
                        }
                    }
                }
            }
        }
    }
    for (f, a) in acc.iter().enumerate() {
        let b = _mm512_set1_ps(bias[f]);
        for g in 0..G {
            // SAFETY: the selected lanes are inside filter f's row of `out`.
            unsafe {
                _mm512_mask_storeu_ps(out.add(f * ow + 16 * g), masks[g], _mm512_add_ps(b, a[g]))
            };
        }
    }
}

/// conv1 output row `oy` (8 filters, bias added, no ReLU), filter-major:
/// `out[f * (w - 2) + x]`. `input` is `c x h x w`, `wt` is `[c][3][3][8]`: blocks
/// of 32 pixels, the last one masked.
#[target_feature(enable = "avx512f")]
pub(super) fn conv1_row(
    input: &[f32],
    (c_in, h, w): (usize, usize, usize),
    oy: usize,
    wt: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let ow = w - 2;
    assert!(input.len() >= c_in * h * w && wt.len() >= c_in * 72);
    assert!(out.len() >= ow * 8 && oy + 3 <= h && bias.len() == CONV1_FILTERS);
    let dims = (c_in, h * w, w, ow);
    let (wp, op) = (wt.as_ptr(), out.as_mut_ptr());
    let mut x0 = 0;
    while x0 < ow {
        let n = ow - x0;
        let at = input[oy * w + x0..].as_ptr();
        // SAFETY: the masks select pixels x0..x0 + n (n <= 32) < ow, whose taps end
        // at x0 + n + 1 < w, in row oy + 2 < h; the sizes are asserted above.
        unsafe {
            if n > 16 {
                let masks = [lanes(16), lanes(n - 16)];
                conv1_pixels::<2>(at, dims, wp, bias, masks, op.add(x0));
            } else {
                conv1_pixels::<1>(at, dims, wp, bias, [lanes(n)], op.add(x0));
            }
        }
        x0 += 32;
    }
}

/// conv1 + bias -> ReLU -> max-pool 2x2 stride 2 (ceil mode), fused per pair of
/// conv1 rows: `rows` holds two filter-major conv1 rows (`2 * 8 * (w - 2)` floats),
/// `pooled` receives `ceil((h-2)/2) x ceil((w-2)/2) x 8` in HWC order (as the AVX2
/// conv2 reads it).
///
/// # Safety
/// The CPU must have AVX-512F; `input` is `c_in x h x w` (h, w >= 3), `wt` is
/// `[c_in][3][3][8]`, `bias` has 8 values, and `rows` and `pooled` are at least as
/// long as stated.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn conv1_relu_pool(
    input: &[f32],
    (c_in, h, w): (usize, usize, usize),
    wt: &[f32],
    bias: &[f32],
    rows: &mut [f32],
    pooled: &mut [f32],
) {
    let (oh, ow) = (h - 2, w - 2);
    let (ph, pw) = (oh.div_ceil(2), ow.div_ceil(2));
    assert!(rows.len() >= 2 * ow * 8 && pooled.len() >= ph * pw * 8);
    let (r0, r1) = rows.split_at_mut(ow * 8);
    for py in 0..ph {
        conv1_row(input, (c_in, h, w), 2 * py, wt, bias, r0);
        // A half window at the bottom pools the one row with itself.
        let second = if 2 * py + 1 < oh {
            conv1_row(input, (c_in, h, w), 2 * py + 1, wt, bias, r1);
            &*r1
        } else {
            &*r0
        };
        let out = &mut pooled[py * pw * 8..(py + 1) * pw * 8];
        for f in 0..CONV1_FILTERS {
            let (a, b) = (&r0[f * ow..(f + 1) * ow], &second[f * ow..(f + 1) * ow]);
            for px in 0..pw {
                let x1 = (2 * px + 1).min(ow - 1);
                let m = a[2 * px].max(a[x1]).max(b[2 * px]).max(b[x1]);
                out[px * 8 + f] = m.max(0.0);
            }
        }
    }
}
