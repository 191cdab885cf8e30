//! The local NED frame (metres) of a drone, tied to the Panoptic world frame (mm, y down).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Millimetres per metre (world frame mm, NED m).
pub(super) const MM_PER_M: f64 = 1000.0;

/// A local NED frame (metres) tied to the Panoptic world frame (mm, y down):
/// N = (x - ox) / 1000, E = -(z - oz) / 1000, D = (y - oy) / 1000, where `origin_mm` =
/// (ox, oy, oz) is a world point on the floor under the subject. The frame is
/// right-handed, as NED must be.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NedFrame {
    /// The NED origin in the world frame (mm).
    pub origin_mm: Vector3<f64>,
}

impl NedFrame {
    /// A world point (mm) in NED (m).
    pub fn world_to_ned(&self, p_mm: &Vector3<f64>) -> [f64; 3] {
        let d = (p_mm - self.origin_mm) / MM_PER_M;
        [d.x, -d.z, d.y]
    }

    /// A NED point (m) in the world frame (mm), the inverse of [`NedFrame::world_to_ned`].
    pub fn ned_to_world(&self, p_ned: [f64; 3]) -> Vector3<f64> {
        let [n, e, d] = p_ned;
        self.origin_mm + Vector3::new(n, d, -e) * MM_PER_M
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ned_frame_is_right_handed_with_down_along_world_y() {
        let frame = NedFrame {
            origin_mm: Vector3::new(100.0, 50.0, -20.0),
        };
        let o = frame.origin_mm;
        let n = Vector3::from(frame.world_to_ned(&(o + Vector3::x() * 1000.0)));
        let e = Vector3::from(frame.world_to_ned(&(o - Vector3::z() * 1000.0)));
        let d = Vector3::from(frame.world_to_ned(&(o + Vector3::y() * 1000.0)));
        assert_eq!((n, e, d), (Vector3::x(), Vector3::y(), Vector3::z()));
        assert!((n.cross(&e) - d).norm() < 1e-15);
        // World up (-y) is negative D: altitude.
        assert_eq!(frame.world_to_ned(&(o - Vector3::y() * 2000.0))[2], -2.0);
    }
}
