//! Viewing angles around the subject centre, and the azimuth wrap to (-pi, pi].

use std::f64::consts::{PI, TAU};

/// Viewing angles (rad) around the subject centre: the rig's angle type.
pub use crate::algo::rig::ViewAngles as Angles;

/// `x` wrapped to (-pi, pi]; exact (unchanged) when it is already there.
pub(super) fn wrap_angle(x: f64) -> f64 {
    if x > -PI && x <= PI {
        return x;
    }
    let w = PI - (PI - x).rem_euclid(TAU);
    if w <= -PI { PI } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::prelude::*;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn wrap_angle_maps_into_half_open_pi_interval() {
        for (x, w) in [
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (TAU, 0.0),
            (-0.5, -0.5),
        ] {
            assert!((wrap_angle(x) - w).abs() < 1e-12, "{x}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..10_000 {
            let x: f64 = rng.random_range(-100.0..100.0);
            let w = wrap_angle(x);
            assert!(w > -PI && w <= PI);
            let k = (x - w) / TAU;
            assert!((k - k.round()).abs() < 1e-9);
        }
    }
}
