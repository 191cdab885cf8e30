//! Fusion of per-view pose estimates (docs/method.md): the NaN-aware per-joint,
//! per-coordinate median over the visited views' estimates plus the previous fused pose.
//!
//! Allocation-free: the work buffers live on the stack, sized by [`MAX_FUSED`].

use crate::algo::skeleton::{JOINTS, Pose};

/// Most poses (views plus the previous fused pose) one fusion takes.
pub const MAX_FUSED: usize = 64;

/// Median of the finite values in `v` (reorders `v`); None if there is none.
fn median(v: &mut [f32]) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    v.sort_unstable_by(f32::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Fuses `views` (estimates of one person; an all-NaN pose is a view without a
/// matched detection) with the `previous` fused pose, following docs/method.md:
/// per joint and coordinate the median of the present values; if no view has the
/// person, the previous pose is carried forward; joints still missing get the mean of
/// the present joints. Returns an all-missing pose only when nothing at all is known.
/// Views beyond [`MAX_FUSED`] - 1 are ignored.
pub fn fuse(previous: Option<&Pose>, views: &[Pose]) -> Pose {
    let mut out = Pose::missing();
    let any_view = views.iter().any(|v| v.present() > 0);
    if !any_view {
        if let Some(p) = previous {
            out = *p;
            out.fill_missing();
        }
        return out;
    }
    let mut buf = [0f32; MAX_FUSED];
    for j in 0..JOINTS {
        for axis in 0..3 {
            let mut n = 0;
            let sources = previous.into_iter().chain(views.iter());
            for p in sources {
                if n == MAX_FUSED {
                    break;
                }
                if p.has(j) {
                    buf[n] = p.joints[j][axis];
                    n += 1;
                }
            }
            if let Some(m) = median(&mut buf[..n]) {
                out.joints[j][axis] = m;
            }
        }
    }
    out.fill_missing();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn pose(v: f32) -> Pose {
        Pose {
            joints: [Vector3::repeat(v); JOINTS],
        }
    }

    #[test]
    fn one_view_is_returned_unchanged() {
        let p = pose(3.0);
        assert_eq!(fuse(None, &[p]), p);
    }

    #[test]
    fn median_resists_an_outlier_view() {
        let f = fuse(None, &[pose(1.0), pose(2.0), pose(1000.0)]);
        assert_eq!(f.joints[4], Vector3::repeat(2.0));
    }

    #[test]
    fn previous_pose_takes_part_in_the_median() {
        let f = fuse(Some(&pose(0.0)), &[pose(10.0)]);
        assert_eq!(f.joints[0], Vector3::repeat(5.0));
    }

    #[test]
    fn missing_views_contribute_nothing_and_previous_is_carried() {
        let prev = pose(7.0);
        assert_eq!(fuse(Some(&prev), &[Pose::missing(), Pose::missing()]), prev);
        assert_eq!(fuse(None, &[Pose::missing(), pose(4.0)]), pose(4.0));
        assert_eq!(fuse(None, &[]).present(), 0);
    }

    #[test]
    fn joints_missing_everywhere_get_the_mean_of_present_joints() {
        let mut a = pose(0.0);
        a.joints[5] = Vector3::repeat(f32::NAN);
        a.joints[0] = Vector3::repeat(14.0);
        let f = fuse(None, &[a]);
        assert_eq!(f.joints[5], Vector3::repeat(1.0));
    }
}
