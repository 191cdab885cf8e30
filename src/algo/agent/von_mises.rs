//! Von Mises sampling (Best & Fisher 1979, the sampler of the released Pose-DRL code)
//! and its truncated variant for the elevation action.
//!
//! Hand-written: rand_distr has no von Mises distribution, and the sampler runs inside
//! the control cycle (no allocation, bounded work).

use rand::RngExt;
use std::f64::consts::PI;

/// Draws from a von Mises distribution with mean `mu` and precision `kappa` (> 0) on
/// (mu - pi, mu + pi]. Bounded: after 64 rejected proposals it returns `mu`.
pub fn sample<R: RngExt + ?Sized>(rng: &mut R, mu: f64, kappa: f64) -> f64 {
    if kappa.is_nan() || kappa <= 1e-6 {
        // Precision ~0: uniform on the circle.
        return mu + rng.random_range(-PI..PI);
    }
    let tau = 1.0 + (1.0 + 4.0 * kappa * kappa).sqrt();
    let rho = (tau - (2.0 * tau).sqrt()) / (2.0 * kappa);
    let r = (1.0 + rho * rho) / (2.0 * rho);
    for _ in 0..64 {
        let u1: f64 = rng.random();
        let u2: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
        let u3: f64 = rng.random();
        let z = (PI * u1).cos();
        let f = (1.0 + r * z) / (r + z);
        let c = kappa * (r - f);
        if c * (2.0 - c) - u2 > 0.0 || (c / u2).ln() + 1.0 - c >= 0.0 {
            let theta = f.clamp(-1.0, 1.0).acos();
            return if u3 < 0.5 { mu - theta } else { mu + theta };
        }
    }
    mu
}

/// Draws from a von Mises distribution truncated to `[lo, hi]` by re-drawing (at most
/// 64 times, then clamping the last draw).
pub fn sample_truncated<R: RngExt + ?Sized>(
    rng: &mut R,
    mu: f64,
    kappa: f64,
    lo: f64,
    hi: f64,
) -> f64 {
    let mut x = mu;
    for _ in 0..64 {
        x = sample(rng, mu, kappa);
        if (lo..=hi).contains(&x) {
            return x;
        }
    }
    x.clamp(lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Modified Bessel function I_n(x) by its series (n = 0, 1).
    fn bessel_i(n: i32, x: f64) -> f64 {
        let mut sum = 0.0;
        let mut term = (x / 2.0).powi(n);
        for k in 0..200 {
            sum += term;
            let k = f64::from(k);
            term *= (x / 2.0).powi(2) / ((k + 1.0) * (k + 1.0 + f64::from(n)));
        }
        sum
    }

    #[test]
    fn mean_resultant_length_matches_the_bessel_ratio() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for kappa in [0.5, 1.0, 10.0, 25.0, 50.0] {
            let n = 40_000;
            let (mut c, mut s) = (0.0, 0.0);
            for _ in 0..n {
                let x = sample(&mut rng, 1.0, kappa);
                c += (x - 1.0).cos();
                s += (x - 1.0).sin();
                assert!((x - 1.0).abs() <= PI + 1e-12);
            }
            let r = c / n as f64;
            let want = bessel_i(1, kappa) / bessel_i(0, kappa);
            assert!((r - want).abs() < 0.01, "kappa {kappa}: {r} vs {want}");
            assert!((s / n as f64).abs() < 0.01, "kappa {kappa}: biased");
        }
    }

    #[test]
    fn truncated_samples_stay_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..10_000 {
            let x = sample_truncated(&mut rng, 0.5, 1.0, -0.53, 0.53);
            assert!((-0.53..=0.53).contains(&x));
        }
        // A mean far outside still yields in-range values.
        let x = sample_truncated(&mut rng, 3.0, 50.0, -0.1, 0.1);
        assert!((-0.1..=0.1).contains(&x));
    }
}
