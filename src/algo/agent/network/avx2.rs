//! The AVX2 + FMA (+ F16C) kernels of [`Kernel::Avx2Fma`](super::Kernel::Avx2Fma):
//! conv1 vectorised over its 8 filters with ReLU and pooling fused, an HWC conv2, dense
//! layers streaming 4 weight rows at once, and tanh on 8 lanes. Every function requires
//! a CPU with AVX2, FMA and F16C.

use super::architecture::CONV1_FILTERS;
use super::math::{EXP_POLY, LN2_HI, LN2_LO, TANH_CLAMP, TANH_POLY, TANH_SMALL, tanh_f32};
use super::precision::DenseWeight;
use std::arch::x86_64::*;

/// Sum of the 8 lanes.
#[target_feature(enable = "avx2,fma")]
fn hsum(v: __m256) -> f32 {
    let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps::<1>(s, s)))
}

/// `P` consecutive conv1 output pixels of one row, from pixel `x0`, for all 8
/// filters: `out[(x0 + i) * 8 + f]`, bias added. `P` accumulators of 8 filters each,
/// the 3 weight vectors of a kernel row and one broadcast input pixel fill the 16
/// AVX2 registers at `P` = 12; each input pixel is broadcast once per (channel,
/// kernel row) and feeds the `P` output pixels it touches.
///
/// # Safety
/// AVX2 and FMA; `row0` points at pixel `x0` of row `oy` of channel 0 of a
/// `c_in x h x w` map with `x0 + P + 2 <= w` and `oy + 3 <= h`; `wt` holds
/// `c_in * 72` floats; `out` has room for pixel `x0 + P - 1`.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn conv1_pixels<const P: usize>(
    row0: *const f32,
    (c_in, plane, w): (usize, usize, usize),
    wt: *const f32,
    bias: __m256,
    out: *mut f32,
) {
    let mut acc = [_mm256_setzero_ps(); P];
    for c in 0..c_in {
        for ky in 0..3 {
            // SAFETY: within the map and weights, as the caller guarantees.
            unsafe {
                let row = row0.add(c * plane + ky * w);
                let wk = wt.add((c * 3 + ky) * 24);
                let w0 = _mm256_loadu_ps(wk);
                let w1 = _mm256_loadu_ps(wk.add(8));
                let w2 = _mm256_loadu_ps(wk.add(16));
                for i in 0..P + 2 {
                    let v = _mm256_broadcast_ss(&*row.add(i));
                    if i < P {
                        acc[i] = _mm256_fmadd_ps(w0, v, acc[i]);
                    }
                    if (1..=P).contains(&i) {
                        acc[i - 1] = _mm256_fmadd_ps(w1, v, acc[i - 1]);
                    }
                    if i >= 2 {
                        acc[i - 2] = _mm256_fmadd_ps(w2, v, acc[i - 2]);
                    }
                }
            }
        }
    }
    for (i, a) in acc.iter().enumerate() {
        // SAFETY: the caller guarantees room for P pixels.
        unsafe { _mm256_storeu_ps(out.add(i * 8), _mm256_add_ps(bias, *a)) };
    }
}

/// conv1 output row `oy` (8 filters, bias added, no ReLU) in HWC order:
/// `out[x * 8 + f]`. `input` is `c x h x w`, `wt` is `[c][3][3][8]`: blocks of 12
/// pixels, then of 4, then single pixels.
#[target_feature(enable = "avx2,fma")]
pub(super) fn conv1_row(
    input: &[f32],
    (c_in, h, w): (usize, usize, usize),
    oy: usize,
    wt: &[f32],
    bias: __m256,
    out: &mut [f32],
) {
    let ow = w - 2;
    let plane = h * w;
    assert!(input.len() >= c_in * plane && wt.len() >= c_in * 72);
    assert!(out.len() >= ow * 8 && oy + 3 <= h);
    let dims = (c_in, plane, w);
    let at = |x: usize| input[oy * w + x..].as_ptr();
    let (wp, op) = (wt.as_ptr(), out.as_mut_ptr());
    let mut x0 = 0;
    // SAFETY (all three): x0 + P + 2 <= w and oy + 3 <= h, with the sizes
    // asserted above.
    while x0 + 12 <= ow {
        unsafe { conv1_pixels::<12>(at(x0), dims, wp, bias, op.add(x0 * 8)) };
        x0 += 12;
    }
    while x0 + 4 <= ow {
        unsafe { conv1_pixels::<4>(at(x0), dims, wp, bias, op.add(x0 * 8)) };
        x0 += 4;
    }
    while x0 < ow {
        unsafe { conv1_pixels::<1>(at(x0), dims, wp, bias, op.add(x0 * 8)) };
        x0 += 1;
    }
}

/// conv1 + bias -> ReLU -> max-pool 2x2 stride 2 (ceil mode), fused per pair of
/// conv1 rows: `rows` holds two conv1 rows (`2 * (w - 2) * 8` floats), `pooled`
/// receives `ceil((h-2)/2) x ceil((w-2)/2) x 8` in HWC order.
///
/// # Safety
/// The CPU must have AVX2 and FMA; `input` is `c_in x h x w` (h, w >= 3), `wt` is
/// `[c_in][3][3][8]`, `bias` has 8 values, and `rows` and `pooled` are at least as
/// long as stated.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn conv1_relu_pool(
    input: &[f32],
    c_in: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    bias: &[f32],
    rows: &mut [f32],
    pooled: &mut [f32],
) {
    let (oh, ow) = (h - 2, w - 2);
    let (ph, pw) = (oh.div_ceil(2), ow.div_ceil(2));
    assert!(bias.len() == CONV1_FILTERS && rows.len() >= 2 * ow * 8);
    assert!(pooled.len() >= ph * pw * 8 && input.len() >= c_in * h * w);
    assert!(wt.len() >= c_in * 72);
    // SAFETY: `bias` holds 8 floats (asserted).
    let b = unsafe { _mm256_loadu_ps(bias.as_ptr()) };
    let zero = _mm256_setzero_ps();
    let (r0, r1) = rows.split_at_mut(ow * 8);
    for py in 0..ph {
        conv1_row(input, (c_in, h, w), 2 * py, wt, b, r0);
        let second = 2 * py + 1 < oh;
        if second {
            conv1_row(input, (c_in, h, w), 2 * py + 1, wt, b, r1);
        }
        for px in 0..pw {
            let (x0, x1) = (2 * px, 2 * px + 1);
            // SAFETY: x0 < ow and x1 < ow where read; px < pw, py < ph.
            unsafe {
                let mut m = _mm256_loadu_ps(r0.as_ptr().add(x0 * 8));
                if x1 < ow {
                    m = _mm256_max_ps(m, _mm256_loadu_ps(r0.as_ptr().add(x1 * 8)));
                }
                if second {
                    m = _mm256_max_ps(m, _mm256_loadu_ps(r1.as_ptr().add(x0 * 8)));
                    if x1 < ow {
                        m = _mm256_max_ps(m, _mm256_loadu_ps(r1.as_ptr().add(x1 * 8)));
                    }
                }
                let o = pooled.as_mut_ptr().add((py * pw + px) * 8);
                _mm256_storeu_ps(o, _mm256_max_ps(m, zero));
            }
        }
    }
}

/// conv2 + bias + ReLU on the HWC pooled map (`ph x pw x 8`), channel-first into
/// `out` (`filters x (ph-2) x (pw-2)`); `wt` is `[filters][3][3][8]`.
///
/// # Safety
/// The CPU must have AVX2 and FMA; the slices must have the stated sizes, with
/// `bias.len()` filters.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn conv2_relu(
    pooled: &[f32],
    ph: usize,
    pw: usize,
    wt: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let (oh, ow) = (ph - 2, pw - 2);
    let filters = bias.len();
    assert!(pooled.len() >= ph * pw * 8 && wt.len() >= filters * 72);
    assert!(out.len() >= filters * oh * ow);
    for y in 0..oh {
        for x in 0..ow {
            for (g, b) in bias.iter().enumerate() {
                let mut acc = _mm256_setzero_ps();
                for ky in 0..3 {
                    for kx in 0..3 {
                        // SAFETY: (y + ky, x + kx) is inside the pooled map and
                        // (g, ky, kx) inside the weights (asserted sizes).
                        unsafe {
                            let p =
                                _mm256_loadu_ps(pooled.as_ptr().add(((y + ky) * pw + x + kx) * 8));
                            let k = _mm256_loadu_ps(wt.as_ptr().add((g * 9 + ky * 3 + kx) * 8));
                            acc = _mm256_fmadd_ps(k, p, acc);
                        }
                    }
                }
                out[(g * oh + y) * ow + x] = (b + hsum(acc)).max(0.0);
            }
        }
    }
}

/// [`tanh_f32`] on 8 lanes: both branches, blended.
#[target_feature(enable = "avx2,fma")]
fn tanh8(x: __m256) -> __m256 {
    let sign = _mm256_set1_ps(-0.0);
    let a = _mm256_andnot_ps(sign, x);
    let t = _mm256_mul_ps(
        _mm256_set1_ps(2.0),
        _mm256_min_ps(a, _mm256_set1_ps(TANH_CLAMP)),
    );
    let n = _mm256_floor_ps(_mm256_fmadd_ps(
        t,
        _mm256_set1_ps(std::f32::consts::LOG2_E),
        _mm256_set1_ps(0.5),
    ));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), t);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
    let mut p = _mm256_setzero_ps();
    for c in EXP_POLY {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    let one = _mm256_set1_ps(1.0);
    let y = _mm256_add_ps(_mm256_fmadd_ps(p, _mm256_mul_ps(r, r), r), one);
    let pow2 = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    )));
    let s = _mm256_mul_ps(y, pow2);
    let big = _mm256_sub_ps(
        one,
        _mm256_div_ps(_mm256_set1_ps(2.0), _mm256_add_ps(s, one)),
    );
    let big = _mm256_or_ps(big, _mm256_and_ps(x, sign));
    let z = _mm256_mul_ps(x, x);
    let mut q = _mm256_setzero_ps();
    for c in TANH_POLY {
        q = _mm256_fmadd_ps(q, z, _mm256_set1_ps(c));
    }
    let small = _mm256_fmadd_ps(_mm256_mul_ps(q, z), x, x);
    let use_big = _mm256_cmp_ps::<_CMP_GE_OQ>(a, _mm256_set1_ps(TANH_SMALL));
    _mm256_blendv_ps(small, big, use_big)
}

/// tanh of every value, 8 at a time ([`tanh_f32`] for the tail).
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn tanh_in_place(v: &mut [f32]) {
    let (chunks, tail) = v.as_chunks_mut::<8>();
    for c in chunks {
        // SAFETY: 8 floats, unaligned load and store.
        unsafe { _mm256_storeu_ps(c.as_mut_ptr(), tanh8(_mm256_loadu_ps(c.as_ptr()))) };
    }
    for x in tail {
        *x = tanh_f32(*x);
    }
}

/// Weight storage the AVX2 dense kernel streams: 8 values at a time, widened to f32
/// lanes (exactly).
pub(super) trait Lanes8: DenseWeight {
    /// The 8 values at `p` as f32.
    ///
    /// # Safety
    /// AVX2 and F16C; `p` points at 8 readable values.
    unsafe fn load8(p: *const Self) -> __m256;
}

impl Lanes8 for f32 {
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn load8(p: *const f32) -> __m256 {
        // SAFETY: 32 readable bytes, as the caller guarantees (unaligned load).
        unsafe { _mm256_loadu_ps(p) }
    }
}

impl Lanes8 for half::f16 {
    /// Widened with F16C.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn load8(p: *const half::f16) -> __m256 {
        // SAFETY: 16 readable bytes, as the caller guarantees (unaligned load).
        unsafe { _mm256_cvtph_ps(_mm_loadu_si128(p.cast())) }
    }
}

/// Fully connected layer `out[j] = bias[j] + dot(weight row j, x)`, streaming 4
/// weight rows at once with 2 accumulators each, the weights widened to f32 8 at a
/// time as they stream in.
///
/// # Safety
/// The CPU must have AVX2, FMA and F16C; `weight` is `[out.len(), x.len()]`, `bias`
/// has `out.len()` values.
#[target_feature(enable = "avx2,fma,f16c")]
pub(super) unsafe fn dense<W: Lanes8>(weight: &[W], bias: &[f32], x: &[f32], out: &mut [f32]) {
    let (n, rows) = (x.len(), out.len());
    assert!(weight.len() == n * rows && bias.len() == rows);
    let n16 = n / 16 * 16;
    let (wp, xp) = (weight.as_ptr(), x.as_ptr());
    let tail = |row: &[W], mut s: f32| {
        for k in n16..n {
            s += row[k].to_f32() * x[k];
        }
        s
    };
    let mut r = 0;
    while r + 4 <= rows {
        let mut acc = [_mm256_setzero_ps(); 8];
        let mut i = 0;
        while i < n16 {
            // SAFETY: i + 16 <= n, rows r..r + 4 < rows.
            unsafe {
                let xa = _mm256_loadu_ps(xp.add(i));
                let xb = _mm256_loadu_ps(xp.add(i + 8));
                for j in 0..4 {
                    let row = wp.add((r + j) * n + i);
                    acc[2 * j] = _mm256_fmadd_ps(W::load8(row), xa, acc[2 * j]);
                    acc[2 * j + 1] = _mm256_fmadd_ps(W::load8(row.add(8)), xb, acc[2 * j + 1]);
                }
            }
            i += 16;
        }
        for j in 0..4 {
            let row = &weight[(r + j) * n..(r + j + 1) * n];
            let s = hsum(_mm256_add_ps(acc[2 * j], acc[2 * j + 1]));
            out[r + j] = bias[r + j] + tail(row, s);
        }
        r += 4;
    }
    for j in r..rows {
        let row = &weight[j * n..(j + 1) * n];
        let (mut a, mut b) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let mut i = 0;
        while i < n16 {
            // SAFETY: i + 16 <= n.
            unsafe {
                a = _mm256_fmadd_ps(W::load8(row.as_ptr().add(i)), _mm256_loadu_ps(xp.add(i)), a);
                b = _mm256_fmadd_ps(
                    W::load8(row.as_ptr().add(i + 8)),
                    _mm256_loadu_ps(xp.add(i + 8)),
                    b,
                );
            }
            i += 16;
        }
        out[j] = bias[j] + tail(row, hsum(_mm256_add_ps(a, b)));
    }
}
