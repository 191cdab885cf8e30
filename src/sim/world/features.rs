//! The base feature map B of one view (docs/method.md: C x 23 x 34, default C = 128), as the
//! simulated estimator's backbone would produce it.
//!
//! It carries only what the image shows: the 2D joint evidence of the detector (heat
//! maps at the estimate's projected joints, weighted by the per-joint confidence, so a
//! left/right confusion shows as swapped maps), the pixels a person segmenter gives to
//! other people, the person's extent, the part of the crop outside the image, and where
//! other people's joints are. The remaining channels are fixed sparse mixtures of those,
//! standing in for a backbone's redundant channels. No ground truth and no error enters
//! it: every input is a field of the detections.

use super::estimator::ViewEstimate;
use crate::algo::rig::Camera;
use crate::algo::skeleton::JOINTS;
use std::mem::MaybeUninit;

pub use crate::msg::{FEATURE_C, FEATURE_H, FEATURE_W};
/// Channels with a fixed meaning (joint maps, occlusion, extent, truncation, others).
pub const BASE_CHANNELS: usize = JOINTS + 4;
/// Channel of the segmenter's other people: in a person's crop, the cells whose nearest
/// segmented person is someone else; in the whole image, the cells where two or more
/// people's outlines overlap.
pub const OCCLUSION_CHANNEL: usize = JOINTS;
/// Channel of the person's extent (detection box, weighted by confidence).
pub const EXTENT_CHANNEL: usize = JOINTS + 1;
/// Channel marking the part of the crop outside the image.
pub const OUTSIDE_CHANNEL: usize = JOINTS + 2;
/// Channel of other people's joints.
pub const OTHERS_CHANNEL: usize = JOINTS + 3;

/// What region of the image the map covers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Crop {
    /// Single-target mode: the target's detection box, widened to the map's aspect.
    Person(usize),
    /// Multi-target mode: the whole image.
    WholeImage,
}

/// A feature map description error.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FeatureError {
    /// The output buffer is not a whole number of channels, or has too few.
    #[error(
        "feature map buffer of {len} floats: expected C x {FEATURE_H} x {FEATURE_W} with C >= {BASE_CHANNELS}"
    )]
    BadLength {
        /// Length given.
        len: usize,
    },
    /// The crop names a person without a detection.
    #[error("crop target {0} has no detection in this view")]
    NoTarget(usize),
}

/// Maps pixels to cells for a crop.
struct CropFrame {
    x0: f64,
    y0: f64,
    cell: f64,
}

impl CropFrame {
    fn new(camera: &Camera, crop: Crop, estimates: &[ViewEstimate]) -> Result<Self, FeatureError> {
        let (w, h) = (FEATURE_W as f64, FEATURE_H as f64);
        let (cx, cy, bw, bh) = match crop {
            Crop::WholeImage => {
                let (iw, ih) = (f64::from(camera.width), f64::from(camera.height));
                (iw / 2.0, ih / 2.0, iw, ih)
            }
            Crop::Person(i) => {
                let e = estimates
                    .get(i)
                    .filter(|e| e.detected)
                    .ok_or(FeatureError::NoTarget(i))?;
                let b = e.bbox.map(f64::from);
                (
                    (b[0] + b[2]) / 2.0,
                    (b[1] + b[3]) / 2.0,
                    (b[2] - b[0]).max(8.0),
                    (b[3] - b[1]).max(8.0),
                )
            }
        };
        let cell = (bw / w).max(bh / h);
        Ok(Self {
            x0: cx - cell * w / 2.0,
            y0: cy - cell * h / 2.0,
            cell,
        })
    }

    fn to_cell(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x - self.x0) / self.cell - 0.5,
            (y - self.y0) / self.cell - 0.5,
        )
    }
}

/// Adds a Gaussian blob (sigma 1 cell) of height `amp` at cell (u, v) to one channel.
fn splat(ch: &mut [f32], u: f64, v: f64, amp: f32) {
    if !(u.is_finite() && v.is_finite()) || amp <= 0.0 {
        return;
    }
    let (ui, vi) = (u.round() as i64, v.round() as i64);
    for r in (vi - 3).max(0)..=(vi + 3).min(FEATURE_H as i64 - 1) {
        for c in (ui - 3).max(0)..=(ui + 3).min(FEATURE_W as i64 - 1) {
            let d2 = (c as f64 - u).powi(2) + (r as f64 - v).powi(2);
            ch[r as usize * FEATURE_W + c as usize] += amp * (-0.5 * d2).exp() as f32;
        }
    }
}

/// Fixed mixing of base channels into the remaining ones: channel `c` combines three
/// base channels with weights from a fixed integer hash (no RNG state, same forever).
fn mixture(c: usize) -> [(usize, f32); 3] {
    let h = super::scene::mix64(0xB0B0_0000 + c as u64);
    std::array::from_fn(|i| {
        let bits = h >> (i * 20);
        let ch = (bits % BASE_CHANNELS as u64) as usize;
        let w = ((bits >> 8) % 1000) as f32 / 1000.0 * 2.0 - 1.0;
        (ch, w)
    })
}

/// Renders the feature map of one view into `out` (C x 23 x 34, row-major, channel
/// first; C = out.len() / (23 * 34)). `estimates` are all people's detections in this
/// view, in scene order. Allocation-free; every value of `out` is written once, but
/// for the few base channels, which are cleared first and then drawn.
pub fn render(
    camera: &Camera,
    estimates: &[ViewEstimate],
    crop: Crop,
    out: &mut [f32],
) -> Result<(), FeatureError> {
    // SAFETY: MaybeUninit<f32> has f32's layout, and `render_uninit` writes only
    // initialised floats through it.
    let slots = unsafe { &mut *(out as *mut [f32] as *mut [MaybeUninit<f32>]) };
    render_uninit(camera, estimates, crop, slots).map(|_| ())
}

/// [`render`] into a buffer that need not be initialised (a loaned shared-memory
/// sample): on success every value is written and the map is returned; on an error
/// nothing is written.
pub fn render_uninit<'a>(
    camera: &Camera,
    estimates: &[ViewEstimate],
    crop: Crop,
    out: &'a mut [MaybeUninit<f32>],
) -> Result<&'a mut [f32], FeatureError> {
    let plane = FEATURE_H * FEATURE_W;
    if !out.len().is_multiple_of(plane) || out.len() / plane < BASE_CHANNELS {
        return Err(FeatureError::BadLength { len: out.len() });
    }
    let frame = CropFrame::new(camera, crop, estimates)?;
    let (base, rest) = out.split_at_mut(BASE_CHANNELS * plane);
    for v in base.iter_mut() {
        v.write(0.0);
    }
    // SAFETY: every value of `base` was written just above.
    let base = unsafe { &mut *(base as *mut [MaybeUninit<f32>] as *mut [f32]) };
    draw_base(camera, estimates, crop, &frame, base);
    for (k, ch) in rest.chunks_exact_mut(plane).enumerate() {
        let [(b0, w0), (b1, w1), (b2, w2)] = mixture(BASE_CHANNELS + k);
        let plane_of = |b: usize| &base[b * plane..(b + 1) * plane];
        let (x0, x1, x2) = (plane_of(b0), plane_of(b1), plane_of(b2));
        for (((o, a), b), c) in ch.iter_mut().zip(x0).zip(x1).zip(x2) {
            // The terms in the order of a sum over the mixture (which starts at -0.0,
            // so the first term is exact).
            o.write((w0 * a + w1 * b + w2 * c).max(0.0));
        }
    }
    // SAFETY: the base channels and every mixed channel were written above.
    Ok(unsafe { &mut *(out as *mut [MaybeUninit<f32>] as *mut [f32]) })
}

/// Draws the base channels (cleared) of one view's map.
fn draw_base(
    camera: &Camera,
    estimates: &[ViewEstimate],
    crop: Crop,
    frame: &CropFrame,
    base: &mut [f32],
) {
    let plane = FEATURE_H * FEATURE_W;
    let target = match crop {
        Crop::Person(i) => Some(i),
        Crop::WholeImage => None,
    };
    for (i, e) in estimates.iter().enumerate().filter(|(_, e)| e.detected) {
        let mine = target.is_none_or(|t| t == i);
        for j in 0..JOINTS {
            let Some(px) = camera.project(&e.pose.joints[j].cast::<f64>()) else {
                continue;
            };
            let (u, v) = frame.to_cell(px.x, px.y);
            if mine {
                splat(
                    &mut base[j * plane..(j + 1) * plane],
                    u,
                    v,
                    e.joint_confidence[j],
                );
            } else {
                splat(
                    &mut base[OTHERS_CHANNEL * plane..(OTHERS_CHANNEL + 1) * plane],
                    u,
                    v,
                    e.joint_confidence[j],
                );
            }
        }
        if mine {
            let (u0, v0) = frame.to_cell(f64::from(e.bbox[0]), f64::from(e.bbox[1]));
            let (u1, v1) = frame.to_cell(f64::from(e.bbox[2]), f64::from(e.bbox[3]));
            let ch = &mut base[EXTENT_CHANNEL * plane..(EXTENT_CHANNEL + 1) * plane];
            for r in 0..FEATURE_H {
                for c in 0..FEATURE_W {
                    let (x, y) = (c as f64, r as f64);
                    if x >= u0 && x <= u1 && y >= v0 && y <= v1 {
                        ch[r * FEATURE_W + c] = ch[r * FEATURE_W + c].max(e.confidence);
                    }
                }
            }
        }
    }
    segmentation(
        frame,
        estimates,
        target,
        &mut base[OCCLUSION_CHANNEL * plane..(OCCLUSION_CHANNEL + 1) * plane],
    );
    let (iw, ih) = (f64::from(camera.width), f64::from(camera.height));
    let outside = &mut base[OUTSIDE_CHANNEL * plane..(OUTSIDE_CHANNEL + 1) * plane];
    for r in 0..FEATURE_H {
        for c in 0..FEATURE_W {
            let x = frame.x0 + (c as f64 + 0.5) * frame.cell;
            let y = frame.y0 + (r as f64 + 0.5) * frame.cell;
            if x < 0.0 || y < 0.0 || x > iw || y > ih {
                outside[r * FEATURE_W + c] = 1.0;
            }
        }
    }
}

/// Draws the occlusion channel from the detections' outlines (see [`OCCLUSION_CHANNEL`]).
fn segmentation(
    frame: &CropFrame,
    estimates: &[ViewEstimate],
    target: Option<usize>,
    ch: &mut [f32],
) {
    for r in 0..FEATURE_H {
        for c in 0..FEATURE_W {
            let x = (frame.x0 + (c as f64 + 0.5) * frame.cell) as f32;
            let y = (frame.y0 + (r as f64 + 0.5) * frame.cell) as f32;
            let mut nearest = (f32::INFINITY, usize::MAX);
            let mut covering = 0;
            for (k, e) in estimates.iter().enumerate().filter(|(_, e)| e.detected) {
                if e.silhouette.covers(x, y) {
                    covering += 1;
                    if e.silhouette.depth_mm < nearest.0 {
                        nearest = (e.silhouette.depth_mm, k);
                    }
                }
            }
            let other = match target {
                Some(t) => covering > 0 && nearest.1 != t,
                None => covering >= 2,
            };
            if other {
                ch[r * FEATURE_W + c] = 1.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::rig::Rig;
    use crate::sim::world::scene::{Scene, SceneKind, Split};
    use crate::sim::world::{Estimator, EstimatorParams};

    fn views(kind: SceneKind) -> (Rig, Vec<ViewEstimate>, usize) {
        let rig = Rig::panoptic_hd();
        let scene = Scene::generate(kind, Split::Train, 1, &rig);
        let est = Estimator::new(&scene, EstimatorParams::default());
        let mut bodies = Vec::new();
        scene.bodies_at(2.0, &mut bodies);
        for cam in 0..rig.cameras().len() {
            let v: Vec<_> = (0..bodies.len())
                .map(|t| est.estimate(&rig.cameras()[cam], &bodies, t, 2.0, &scene.ground))
                .collect();
            if v.iter().any(|e| e.detected && e.occluded != 0)
                || (kind == SceneKind::Pose && v[0].detected)
            {
                return (rig, v, cam);
            }
        }
        panic!("no camera with an occluded detection");
    }

    #[test]
    fn joint_maps_peak_at_the_projected_joints() {
        let (rig, v, cam) = views(SceneKind::Pose);
        let cam = &rig.cameras()[cam];
        let mut map = vec![0f32; FEATURE_C * FEATURE_H * FEATURE_W];
        render(cam, &v, Crop::Person(0), &mut map).unwrap();
        let frame = CropFrame::new(cam, Crop::Person(0), &v).unwrap();
        let plane = FEATURE_H * FEATURE_W;
        for j in 0..JOINTS {
            if v[0].joint_confidence[j] < 0.3 {
                continue;
            }
            let ch = &map[j * plane..(j + 1) * plane];
            let (best, _) = ch
                .iter()
                .enumerate()
                .fold((0, f32::MIN), |a, (i, &x)| if x > a.1 { (i, x) } else { a });
            let px = cam.project(&v[0].pose.joints[j].cast::<f64>()).unwrap();
            let (u, w) = frame.to_cell(px.x, px.y);
            if !(0.0..FEATURE_W as f64 - 1.0).contains(&u)
                || !(0.0..FEATURE_H as f64 - 1.0).contains(&w)
            {
                continue;
            }
            let (bu, bw) = ((best % FEATURE_W) as f64, (best / FEATURE_W) as f64);
            assert!(
                (bu - u).abs() <= 1.0 && (bw - w).abs() <= 1.0,
                "joint {j}: peak ({bu},{bw}) vs ({u:.1},{w:.1})"
            );
        }
    }

    #[test]
    fn occlusion_channel_marks_cells_where_someone_else_is_nearest() {
        let (rig, v, cam) = views(SceneKind::Mafia);
        let cam = &rig.cameras()[cam];
        let plane = FEATURE_H * FEATURE_W;
        let mut map = vec![0f32; FEATURE_C * plane];
        let mut lit = 0;
        for (i, _) in v.iter().enumerate().filter(|(_, e)| e.detected) {
            render(cam, &v, Crop::Person(i), &mut map).unwrap();
            let frame = CropFrame::new(cam, Crop::Person(i), &v).unwrap();
            let ch = &map[OCCLUSION_CHANNEL * plane..(OCCLUSION_CHANNEL + 1) * plane];
            for r in 0..FEATURE_H {
                for c in 0..FEATURE_W {
                    let x = (frame.x0 + (c as f64 + 0.5) * frame.cell) as f32;
                    let y = (frame.y0 + (r as f64 + 0.5) * frame.cell) as f32;
                    let nearer_other = v.iter().enumerate().any(|(k, e)| {
                        k != i
                            && e.detected
                            && e.silhouette.covers(x, y)
                            && (!v[i].silhouette.covers(x, y)
                                || e.silhouette.depth_mm < v[i].silhouette.depth_mm)
                    });
                    assert_eq!(ch[r * FEATURE_W + c] == 1.0, nearer_other, "person {i}");
                    lit += usize::from(nearer_other);
                }
            }
            assert!(map.iter().all(|x| x.is_finite() && *x >= 0.0));
        }
        assert!(lit > 0, "no other person in any crop of a mafia scene");
    }

    #[test]
    fn mixed_channels_are_the_mixture_sums_of_the_base_channels() {
        let (rig, v, cam) = views(SceneKind::Mafia);
        let plane = FEATURE_H * FEATURE_W;
        // Stale values in the buffer must not show through.
        let mut map = vec![f32::NAN; FEATURE_C * plane];
        render(&rig.cameras()[cam], &v, Crop::WholeImage, &mut map).unwrap();
        let (base, rest) = map.split_at(BASE_CHANNELS * plane);
        assert!(base.iter().any(|&x| x > 0.0));
        for (k, ch) in rest.chunks_exact(plane).enumerate() {
            let mix = mixture(BASE_CHANNELS + k);
            for (cell, &o) in ch.iter().enumerate() {
                let s: f32 = mix.iter().map(|&(b, w)| w * base[b * plane + cell]).sum();
                assert_eq!(
                    o.to_bits(),
                    s.max(0.0).to_bits(),
                    "channel {k}, cell {cell}"
                );
            }
        }
    }

    #[test]
    fn a_person_alone_has_an_empty_occlusion_channel() {
        let (rig, v, cam) = views(SceneKind::Pose);
        let plane = FEATURE_H * FEATURE_W;
        let mut map = vec![0f32; FEATURE_C * plane];
        render(&rig.cameras()[cam], &v, Crop::Person(0), &mut map).unwrap();
        let ch = &map[OCCLUSION_CHANNEL * plane..(OCCLUSION_CHANNEL + 1) * plane];
        assert!(ch.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn bad_buffers_and_missing_targets_are_errors() {
        let (rig, v, cam) = views(SceneKind::Pose);
        let cam = &rig.cameras()[cam];
        let mut small = vec![0f32; 10];
        assert_eq!(
            render(cam, &v, Crop::WholeImage, &mut small),
            Err(FeatureError::BadLength { len: 10 })
        );
        let mut map = vec![0f32; FEATURE_C * FEATURE_H * FEATURE_W];
        assert_eq!(
            render(cam, &v, Crop::Person(7), &mut map),
            Err(FeatureError::NoTarget(7))
        );
    }
}
