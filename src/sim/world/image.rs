//! What one camera's image truly shows of one person: which joints are outside the
//! frame, covered by someone else or hidden behind the own trunk, how close each joint's
//! ray passes to an occluder's edge, and the person's extent in pixels.
//!
//! These are ray tests against the true bodies. They drive the simulated estimator's
//! errors (a real estimator errs on what the image really shows) and are the input of
//! the detector model ([`super::detector`]), which turns them into noisy predictions.
//! None of it reaches an observation directly. The distance between segments they are
//! built on is here too ([`segment_distance_sq`]).

use super::body::{Body, HEAD_CAPSULE, TORSO_CAPSULE};
use crate::algo::rig::Camera;
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE};
use nalgebra::{Vector2, Vector3};

/// Margin reported for a joint no other person comes near, in occluder radii.
pub const CLEAR_MARGIN: f64 = 3.0;

/// The truth of what the image shows of the target.
#[derive(Clone, Debug)]
pub struct ImageEvidence {
    /// Bit j: joint j is outside the image.
    pub truncated: u16,
    /// Bit j: joint j is covered by another person.
    pub occluded: u16,
    /// Bit j: limb joint j is behind the own torso or head.
    pub self_occluded: u16,
    /// Per joint, how far its ray passes from the nearest other person's surface, in
    /// that body part's radii: negative inside (covered), [`CLEAR_MARGIN`] when no one
    /// is near.
    pub occluder_margin: [f64; JOINTS],
    /// Per joint, its pixel position (None behind the camera).
    pub pixels: [Option<Vector2<f64>>; JOINTS],
    /// Per other person, the target's joints it covers.
    pub occluder_hits: [u8; MAX_PEOPLE],
    /// Box of the joints in the image, px (x0, y0, x1, y1; empty if none is).
    pub bbox: [f64; 4],
    /// Fraction of the joints occluded.
    pub n_occ: f64,
    /// Fraction of the joints truncated.
    pub n_trunc: f64,
}

impl ImageEvidence {
    /// Projects every joint of `bodies[target]` into `camera` and casts its ray.
    pub fn of(camera: &Camera, bodies: &[Body], target: usize) -> Self {
        let body = &bodies[target];
        let c = camera.centre_mm;
        let mut truncated = 0u16;
        let mut occluded = 0u16;
        let mut self_occluded = 0u16;
        let mut occluder_hits = [0u8; MAX_PEOPLE];
        let mut occluder_margin = [CLEAR_MARGIN; JOINTS];
        let mut pixels = [None; JOINTS];
        let mut bbox = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for j in 0..JOINTS {
            let x = body.pose.joints[j].cast::<f64>();
            pixels[j] = camera.project(&x);
            match pixels[j] {
                Some(q) if camera.in_image(&q) => {
                    bbox[0] = bbox[0].min(q.x);
                    bbox[1] = bbox[1].min(q.y);
                    bbox[2] = bbox[2].max(q.x);
                    bbox[3] = bbox[3].max(q.y);
                }
                _ => truncated |= 1 << j,
            }
            let (margin, occluder) = nearest_occluder(&c, &x, bodies, target);
            occluder_margin[j] = margin;
            if let Some(o) = occluder.filter(|_| margin < 0.0) {
                occluded |= 1 << j;
                occluder_hits[o] += 1;
            }
            // Limbs hidden behind the own torso or head.
            if !matches!(j, 0..=2) && behind_own_trunk(&c, &x, body) {
                self_occluded |= 1 << j;
            }
        }
        Self {
            truncated,
            occluded,
            self_occluded,
            occluder_margin,
            pixels,
            occluder_hits,
            bbox,
            n_occ: occluded.count_ones() as f64 / JOINTS as f64,
            n_trunc: truncated.count_ones() as f64 / JOINTS as f64,
        }
    }

    /// Height of the person's joint box in pixels (0 if none is in the image).
    pub fn height_px(&self) -> f64 {
        (self.bbox[3] - self.bbox[1]).max(0.0)
    }
}

/// The other person (below [`MAX_PEOPLE`]) whose surface the ray from the camera
/// centre `c` to joint `x` passes closest to, and that closeness in the part's radii
/// (negative: the ray crosses it), capped at [`CLEAR_MARGIN`].
fn nearest_occluder(
    c: &Vector3<f64>,
    x: &Vector3<f64>,
    bodies: &[Body],
    target: usize,
) -> (f64, Option<usize>) {
    let mut best = (CLEAR_MARGIN, None);
    for (o, other) in bodies.iter().enumerate().take(MAX_PEOPLE) {
        if o == target {
            continue;
        }
        let reach = other.bound_radius * 2.0;
        let (d2, _) = segment_distance_sq(c, x, &other.bound_centre, &other.bound_centre);
        if d2 > reach * reach {
            continue;
        }
        for cap in &other.capsules {
            let d = segment_distance_sq(c, x, &cap.a, &cap.b).0.sqrt();
            let margin = d / cap.radius.max(1.0) - 1.0;
            if margin < best.0 {
                best = (margin, Some(o));
            }
        }
    }
    best
}

/// Whether the ray from `c` to joint `x` (not inside them) crosses the own torso or head.
fn behind_own_trunk(c: &Vector3<f64>, x: &Vector3<f64>, body: &Body) -> bool {
    [TORSO_CAPSULE, HEAD_CAPSULE].iter().any(|&ci| {
        let cap = &body.capsules[ci];
        let inside = segment_distance_sq(x, x, &cap.a, &cap.b).0 < (cap.radius * 1.15).powi(2);
        !inside && segment_distance_sq(c, x, &cap.a, &cap.b).0 < cap.radius * cap.radius
    })
}

/// Squared distance between segments p1-q1 and p2-q2 (Ericson, Real-Time Collision
/// Detection, 5.1.9), and the parameter along the first segment of the closest point.
pub fn segment_distance_sq(
    p1: &Vector3<f64>,
    q1: &Vector3<f64>,
    p2: &Vector3<f64>,
    q2: &Vector3<f64>,
) -> (f64, f64) {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    const EPS: f64 = 1e-12;
    let (s, t);
    if a <= EPS && e <= EPS {
        return (r.dot(&r), 0.0);
    }
    if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    let c1 = p1 + d1 * s;
    let c2 = p2 + d2 * t;
    ((c1 - c2).norm_squared(), s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_matches_known_cases() {
        let o = Vector3::zeros();
        let (d, _) = segment_distance_sq(
            &o,
            &Vector3::new(10.0, 0.0, 0.0),
            &Vector3::new(5.0, 3.0, -1.0),
            &Vector3::new(5.0, 3.0, 1.0),
        );
        assert!((d - 9.0).abs() < 1e-9);
        let (d, s) = segment_distance_sq(
            &o,
            &Vector3::new(10.0, 0.0, 0.0),
            &Vector3::new(12.0, 0.0, 0.0),
            &Vector3::new(20.0, 0.0, 0.0),
        );
        assert!((d - 4.0).abs() < 1e-9 && (s - 1.0).abs() < 1e-9);
    }
}
