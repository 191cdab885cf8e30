//! Arbitrary text into the CMU Panoptic parsers: [`parse_calibration`] and
//! [`parse_body_frame`] (the functions `load_calibration` and `load_body_frame` call on
//! a file's contents).
//!
//! Properties: never panics; what either parser accepts holds what its documentation
//! promises. A calibration: at least one camera, positive resolution, an upper
//! triangular K with positive focal lengths and a last row (0, 0, 1), an orthonormal
//! R with det +1, and finite distortion and translation. A skeleton frame: a finite
//! time, unique ids, every joint finite where its confidence is not negative and NaN
//! where it is.
//!
//! [`parse_calibration`]: active_pose::io::panoptic::parse_calibration
//! [`parse_body_frame`]: active_pose::io::panoptic::parse_body_frame

#![no_main]

use active_pose::io::panoptic::{parse_body_frame, parse_calibration};
use libfuzzer_sys::fuzz_target;
use nalgebra::Matrix3;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let origin = Path::new("fuzz.json");

    if let Ok(cameras) = parse_calibration(&text, origin) {
        assert!(!cameras.is_empty());
        for c in &cameras {
            assert!(c.width >= 1 && c.height >= 1);
            assert!(c.k.iter().all(|v| v.is_finite()), "{}: K {}", c.name, c.k);
            // The parser's tolerance for the zeros and the one of K is 1e-9.
            for (row, col) in [(1, 0), (2, 0), (2, 1)] {
                assert!(c.k[(row, col)].abs() <= 1e-9, "{}: K {}", c.name, c.k);
            }
            assert!((c.k[(2, 2)] - 1.0).abs() <= 1e-9 && c.k[(0, 0)] > 0.0 && c.k[(1, 1)] > 0.0);
            assert!(c.dist.iter().all(|v| v.is_finite()));
            assert!(c.r.iter().all(|v| v.is_finite()));
            assert!((c.r * c.r.transpose() - Matrix3::identity()).amax() < 1e-3);
            assert!((c.r.determinant() - 1.0).abs() < 1e-3);
            assert!(
                c.t_mm.iter().all(|v| v.is_finite()),
                "{}: t_mm {}",
                c.name,
                c.t_mm
            );
        }
    }

    if let Ok(frame) = parse_body_frame(&text, origin) {
        assert!(frame.univ_time_ms.is_finite());
        for (i, b) in frame.bodies.iter().enumerate() {
            assert!(
                frame.bodies[..i].iter().all(|o| o.id != b.id),
                "id {} twice",
                b.id
            );
            for (j, (joint, &conf)) in b.pose.joints.iter().zip(&b.confidence).enumerate() {
                let missing = joint.iter().all(|v| v.is_nan());
                let present = joint.iter().all(|v| v.is_finite());
                // A confidence that rounds to zero in f32 may have been either sign.
                assert!(
                    if conf < 0.0 {
                        missing
                    } else if conf > 0.0 {
                        present
                    } else {
                        missing || present
                    },
                    "joint {j} of body {i} is {joint:?} (confidence {conf})"
                );
            }
        }
    }
});
