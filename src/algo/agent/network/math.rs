//! The approximations of tanh (and the exp inside it) that the kernels share: Cephes
//! polynomials in f32, scalar here and on 8 lanes in the AVX2 kernel.

/// Where [`tanh_f32`] switches from its odd polynomial to `1 - 2 / (exp(2|x|) + 1)`.
pub(super) const TANH_SMALL: f32 = 0.625;
/// |x| beyond which tanh(x) is +-1 in f32 (the exp argument is clamped here).
pub(super) const TANH_CLAMP: f32 = 10.0;
/// Odd polynomial of tanh below [`TANH_SMALL`], highest degree first (Cephes `tanhf`).
pub(super) const TANH_POLY: [f32; 5] = [
    -5.704_988_7e-3,
    2.063_909e-2,
    -5.373_971_6e-2,
    1.333_144_2e-1,
    -3.333_328e-1,
];
/// Polynomial of exp(r) - 1 - r over r^2 on |r| <= ln(2)/2, highest degree first
/// (Cephes `expf`).
pub(super) const EXP_POLY: [f32; 6] = [
    1.987_569_1e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];
/// ln(2) split in a part exact in f32 and the rest, for the range reduction of exp:
/// the exact part.
pub(super) const LN2_HI: f32 = 0.693_359_4;
/// The rest of ln(2) after [`LN2_HI`].
pub(super) const LN2_LO: f32 = -2.121_944_4e-4;

/// tanh in f32 within 1e-7 of the exact value (the unit test's bound over [-20, 20]),
/// the formula the AVX2 kernel vectorises: an odd polynomial for |x| < 0.625, else
/// `1 - 2 / (exp(2|x|) + 1)` with the sign of x. NaN stays NaN.
pub(super) fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    if a >= TANH_SMALL {
        // exp(t) = 2^n * exp(r), t = n ln 2 + r.
        let t = 2.0 * a.min(TANH_CLAMP);
        let n = (t * std::f32::consts::LOG2_E + 0.5).floor();
        let r = t - n * LN2_HI - n * LN2_LO;
        let y = EXP_POLY.iter().fold(0.0, |p, &c| p * r + c) * (r * r) + r + 1.0;
        let s = y * f32::from_bits(((n as i32 + 127) as u32) << 23);
        (1.0 - 2.0 / (s + 1.0)).copysign(x)
    } else {
        let z = x * x;
        TANH_POLY.iter().fold(0.0, |p, &c| p * z + c) * z * x + x
    }
}

/// [`tanh_f32`] of every value.
pub(super) fn tanh_in_place(v: &mut [f32]) {
    for x in v {
        *x = tanh_f32(*x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::network::Kernel;
    #[cfg(target_arch = "x86_64")]
    use crate::algo::agent::network::avx2;

    #[test]
    fn tanh_is_within_1e7_of_the_exact_value() {
        let xs: Vec<f32> = (-200_000..=200_000)
            .map(|i| i as f32 * 1e-4)
            .chain([
                0.625,
                -0.625,
                0.624_999_9,
                8.999,
                9.0,
                30.0,
                f32::MAX,
                f32::INFINITY,
            ])
            .chain([f32::NEG_INFINITY, f32::MIN_POSITIVE, -1e-30])
            .collect();
        let mut fast = xs.clone();
        tanh_in_place(&mut fast);
        let mut kernels = vec![("portable", fast)];
        #[cfg(target_arch = "x86_64")]
        if Kernel::Avx2Fma.available() {
            let mut v = xs.clone();
            // SAFETY: the CPU has AVX2 and FMA (checked).
            unsafe { avx2::tanh_in_place(&mut v) };
            kernels.push(("avx2", v));
        }
        for (name, ys) in &kernels {
            let worst = xs
                .iter()
                .zip(ys)
                .map(|(&x, &y)| (f64::from(y) - f64::from(x).tanh()).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-7, "{name}: {worst:e}");
            assert_eq!(ys[ys.len() - 4], 1.0, "{name}: tanh(inf)");
            assert_eq!(ys[ys.len() - 3], -1.0, "{name}: tanh(-inf)");
        }
        let mut nan = [f32::NAN; 9];
        tanh_in_place(&mut nan);
        assert!(nan.iter().all(|v| v.is_nan()));
        #[cfg(target_arch = "x86_64")]
        if Kernel::Avx2Fma.available() {
            let mut nan = [f32::NAN; 9];
            // SAFETY: as above.
            unsafe { avx2::tanh_in_place(&mut nan) };
            assert!(nan.iter().all(|v| v.is_nan()));
        }
    }
}
