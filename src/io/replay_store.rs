//! The Panoptic replay store: per-(frame, camera) perception outputs on disk, the
//! real-data source of the virtual camera (docs/world.md).
//!
//! A store is a directory of NumPy `.npy` arrays (write them with `np.save`, C order)
//! and a `store.toml` manifest, kept beside the Panoptic calibration and skeleton files
//! of its sequence. F frames, C cameras (the manifest's `cameras`, in column order),
//! P = `max_people` detection slots, J = 15 joints, K x H x W = 128 x 23 x 34 maps:
//!
//! | file | dtype | shape | meaning |
//! |---|---|---|---|
//! | `frames.npy` | int64 | (F) | Panoptic HD frame numbers, increasing |
//! | `times_s.npy` | float64 | (F) | scene time of each frame, s, increasing |
//! | `people.npy` | uint8 | (F, C) | detections in the view, <= P |
//! | `bbox.npy` | float32 | (F, C, P, 4) | x0, y0, x1, y1 in pixels |
//! | `confidence.npy` | float32 | (F, C, P) | detection confidence, 0..1 |
//! | `joint_confidence.npy` | float32 | (F, C, P, J) | 2D joint confidence, 0..1 |
//! | `occluded.npy` | uint16 | (F, C, P) | bit j: joint j covered by someone else |
//! | `truncated.npy` | uint16 | (F, C, P) | bit j: joint j outside the image |
//! | `feature.npy` | float32 | (F, C, P, 50) | appearance (instance) feature |
//! | `pose_mm.npy` | float32 | (F, C, P, J, 3) | 3D pose estimate, world mm; NaN = not estimated |
//! | `image_map.npy` | float32 | (F, C, K, H, W) | feature map of the whole image |
//! | `crop_maps.npy` | float32 | (F, C, P, K, H, W) | feature map of each detection's box |
//!
//! Slots past a view's `people` are ignored. The manifest names the calibration file
//! and, optionally, the `hdPose3d_stage1_coco19` directory whose `body3DScene_<frame>.json`
//! files give the ground truth, both relative to the store directory.
//!
//! Everything is validated on [`ReplayStore::open`]: a bad store gives a [`StoreError`]
//! naming the file and what is wrong. The large map arrays are memory-mapped, not read.

use crate::algo::rig::{Rig, RigError};
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose};
use crate::io::panoptic::{self, PanopticError};
use crate::msg::FEATURE_DIM;
use crate::msg::{FEATURE_C, FEATURE_H, FEATURE_W};
use crate::msg::{MAP_LEN, Observation};
use memmap2::Mmap;
use ndarray::{ArrayView5, ArrayView6, ArrayViewD, Dimension};
use ndarray_npy::{ReadNpyExt, ViewNpyExt};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest's file name.
pub const MANIFEST: &str = "store.toml";

/// The manifest's `format` value.
pub const FORMAT: &str = "active-pose-replay-store";

/// The format version this build reads and writes.
pub const VERSION: u32 = 1;

/// Why a store could not be opened or written.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file's content is wrong (manifest key, array dtype, shape or value).
    #[error("{}: {problem}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the key, index or value.
        problem: String,
    },
    /// The calibration or a skeleton file is bad.
    #[error(transparent)]
    Panoptic(#[from] PanopticError),
    /// The calibration does not make a rig.
    #[error("store calibration: {0}")]
    Rig(#[from] RigError),
}

/// `store.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Format version, [`VERSION`].
    pub version: u32,
    /// What produced the store (free text: the estimator, the command).
    pub source: String,
    /// The scene it holds, if named: a Panoptic sequence (e.g. `160422_ultimatum1`) or
    /// a synthetic scene (`pose test 9001`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// The Panoptic calibration file, relative to the store directory.
    pub calibration: PathBuf,
    /// The Panoptic skeleton directory (ground truth), relative to the store directory.
    pub skeletons: Option<PathBuf>,
    /// The `hd` camera names of the columns, as in the calibration.
    pub cameras: Vec<String>,
    /// Detection slots per view, P (1..=8).
    pub max_people: usize,
}

/// An opened, validated store.
pub struct ReplayStore {
    dir: PathBuf,
    manifest: Manifest,
    rig: Rig,
    /// Rig camera index of each column.
    columns: Vec<usize>,
    /// For each rig camera, the column serving it (the nearest stored camera).
    served_by: Vec<usize>,
    frames: Vec<i64>,
    times_s: Vec<f64>,
    small: SmallArrays,
    image_map: Mmap,
    crop_maps: Mmap,
    truth: Option<Vec<Vec<Pose>>>,
}

/// The per-detection arrays, read into memory (small next to the maps).
struct SmallArrays {
    people: ndarray::Array2<u8>,
    bbox: ndarray::Array4<f32>,
    confidence: ndarray::Array3<f32>,
    joint_confidence: ndarray::Array4<f32>,
    occluded: ndarray::Array3<u16>,
    truncated: ndarray::Array3<u16>,
    feature: ndarray::Array4<f32>,
    pose_mm: ndarray::Array5<f32>,
}

pub(crate) fn invalid(path: &Path, problem: impl Into<String>) -> StoreError {
    StoreError::Invalid {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

pub(crate) fn read_array<A: ReadNpyExt>(dir: &Path, name: &str) -> Result<A, StoreError> {
    let path = dir.join(name);
    let file = std::fs::File::open(&path).map_err(|source| StoreError::Io {
        path: path.clone(),
        source,
    })?;
    A::read_npy(std::io::BufReader::new(file)).map_err(|e| invalid(&path, e.to_string()))
}

fn check_shape(path: &Path, found: &[usize], expected: &[usize]) -> Result<(), StoreError> {
    if found != expected {
        return Err(invalid(
            path,
            format!("shape {found:?}, expected {expected:?} (F, C, P, ...)"),
        ));
    }
    Ok(())
}

fn map_file(dir: &Path, name: &str, expected: &[usize]) -> Result<Mmap, StoreError> {
    let path = dir.join(name);
    let file = std::fs::File::open(&path).map_err(|source| StoreError::Io {
        path: path.clone(),
        source,
    })?;
    // SAFETY: the map is read-only; the store's files are not modified while a replay
    // runs (documented), and every view into it is validated below before use.
    let mmap = unsafe { Mmap::map(&file) }.map_err(|source| StoreError::Io {
        path: path.clone(),
        source,
    })?;
    let view = ArrayViewD::<f32>::view_npy(&mmap).map_err(|e| {
        invalid(
            &path,
            format!("{e} (expected a C-ordered little-endian float32 .npy)"),
        )
    })?;
    check_shape(&path, view.shape(), expected)?;
    if !view.is_standard_layout() {
        return Err(invalid(&path, "Fortran order: save it C-ordered"));
    }
    if let Some(i) = view.iter().position(|v| !v.is_finite()) {
        return Err(invalid(
            &path,
            format!(
                "value {} at flat index {i} is not finite",
                view.iter().nth(i).copied().unwrap_or(f32::NAN)
            ),
        ));
    }
    Ok(mmap)
}

/// Reads the manifest at `mpath` and checks its format, version and `max_people`.
fn read_manifest(mpath: &Path) -> Result<Manifest, StoreError> {
    let text = std::fs::read_to_string(mpath).map_err(|source| StoreError::Io {
        path: mpath.to_path_buf(),
        source,
    })?;
    let manifest: Manifest = toml::from_str(&text).map_err(|e| invalid(mpath, e.to_string()))?;
    if manifest.format != FORMAT {
        return Err(invalid(
            mpath,
            format!("format = {:?}: expected {FORMAT:?}", manifest.format),
        ));
    }
    if manifest.version != VERSION {
        return Err(invalid(
            mpath,
            format!("version = {}: this build reads {VERSION}", manifest.version),
        ));
    }
    let p = manifest.max_people;
    if !(1..=MAX_PEOPLE).contains(&p) {
        return Err(invalid(
            mpath,
            format!("max_people = {p}: expected 1..={MAX_PEOPLE}"),
        ));
    }
    Ok(manifest)
}

/// The rig camera index of each of the manifest's columns: every name an hd camera of
/// the calibration, none twice, at least one.
fn camera_columns(mpath: &Path, manifest: &Manifest, rig: &Rig) -> Result<Vec<usize>, StoreError> {
    let mut columns = Vec::with_capacity(manifest.cameras.len());
    for (i, name) in manifest.cameras.iter().enumerate() {
        let Some(c) = rig.cameras().iter().position(|c| &c.name == name) else {
            return Err(invalid(
                mpath,
                format!("cameras[{i}] = {name:?}: no hd camera of that name in the calibration"),
            ));
        };
        if columns.contains(&c) {
            return Err(invalid(
                mpath,
                format!("cameras[{i}] = {name:?}: listed twice"),
            ));
        }
        columns.push(c);
    }
    if columns.is_empty() {
        return Err(invalid(mpath, "cameras = []: at least one camera"));
    }
    Ok(columns)
}

/// For each rig camera, the column whose camera is nearest to it.
fn nearest_columns(rig: &Rig, columns: &[usize]) -> Vec<usize> {
    (0..rig.len())
        .map(|r| {
            let centre = rig.cameras()[r].centre_mm;
            (0..columns.len())
                .min_by(|&a, &b| {
                    let da = (rig.cameras()[columns[a]].centre_mm - centre).norm();
                    let db = (rig.cameras()[columns[b]].centre_mm - centre).norm();
                    da.total_cmp(&db)
                })
                .unwrap_or(0)
        })
        .collect()
}

/// Reads `frames.npy` and `times_s.npy`: at least one frame, frame numbers increasing,
/// one finite, increasing time per frame.
fn read_timeline(dir: &Path) -> Result<(ndarray::Array1<i64>, ndarray::Array1<f64>), StoreError> {
    let frames: ndarray::Array1<i64> = read_array(dir, "frames.npy")?;
    let times: ndarray::Array1<f64> = read_array(dir, "times_s.npy")?;
    let f = frames.len();
    if f == 0 {
        return Err(invalid(&dir.join("frames.npy"), "no frames"));
    }
    if frames.windows(2).into_iter().any(|w| w[1] <= w[0]) {
        return Err(invalid(
            &dir.join("frames.npy"),
            "frame numbers must increase",
        ));
    }
    check_shape(&dir.join("times_s.npy"), times.shape(), &[f])?;
    if times.iter().any(|t| !t.is_finite()) || times.windows(2).into_iter().any(|w| w[1] <= w[0]) {
        return Err(invalid(
            &dir.join("times_s.npy"),
            "times must be finite and increase",
        ));
    }
    Ok((frames, times))
}

/// The ground truth of each of `frames` from the skeleton directory `skdir` (at most
/// [`MAX_PEOPLE`] people a frame).
fn read_truth(skdir: &Path, frames: &ndarray::Array1<i64>) -> Result<Vec<Vec<Pose>>, StoreError> {
    let mut per_frame = Vec::with_capacity(frames.len());
    for &n in frames.iter() {
        let path = skdir.join(format!("body3DScene_{n:08}.json"));
        let frame = panoptic::load_body_frame(&path)?;
        per_frame.push(
            frame
                .bodies
                .into_iter()
                .map(|b| b.pose)
                .take(MAX_PEOPLE)
                .collect(),
        );
    }
    Ok(per_frame)
}

impl ReplayStore {
    /// Opens and validates the store in `dir`.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        let mpath = dir.join(MANIFEST);
        let manifest = read_manifest(&mpath)?;
        let p = manifest.max_people;
        let cams = panoptic::load_calibration(&dir.join(&manifest.calibration))?;
        let rig = Rig::from_calibration(&cams, "hd")?;
        let columns = camera_columns(&mpath, &manifest, &rig)?;
        let served_by = nearest_columns(&rig, &columns);
        let (frames, times) = read_timeline(dir)?;
        let f = frames.len();
        let c = columns.len();
        let small = SmallArrays::read(dir)?;
        small.validate(dir, f, c, p)?;
        let image_map = map_file(
            dir,
            "image_map.npy",
            &[f, c, FEATURE_C, FEATURE_H, FEATURE_W],
        )?;
        let crop_maps = map_file(
            dir,
            "crop_maps.npy",
            &[f, c, p, FEATURE_C, FEATURE_H, FEATURE_W],
        )?;
        let truth = match &manifest.skeletons {
            None => None,
            Some(sk) => Some(read_truth(&dir.join(sk), &frames)?),
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            rig,
            columns,
            served_by,
            frames: frames.to_vec(),
            times_s: times.to_vec(),
            small,
            image_map,
            crop_maps,
            truth,
        })
    }

    /// The directory it was opened from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The rig of the store's calibration (its `hd` cameras).
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the store has no frame (never: `open` refuses that).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Panoptic frame number of frame `f`.
    pub fn frame_number(&self, f: usize) -> i64 {
        self.frames[f.min(self.frames.len() - 1)]
    }

    /// Scene time of frame `f`, s.
    pub fn time_s(&self, f: usize) -> f64 {
        self.times_s[f.min(self.times_s.len() - 1)]
    }

    /// The last frame at or before scene time `t` (the first frame before it starts).
    pub fn frame_at(&self, t: f64) -> usize {
        self.times_s.partition_point(|&x| x <= t).saturating_sub(1)
    }

    /// The rig camera whose stored view serves rig camera `camera` (itself when stored,
    /// else the stored camera nearest to it).
    pub fn served_camera(&self, camera: usize) -> usize {
        self.columns[self.served_by[camera.min(self.served_by.len() - 1)]]
    }

    /// The ground-truth people of frame `f`, if the store names skeleton files.
    pub fn truth(&self, f: usize) -> Option<&[Pose]> {
        self.truth
            .as_ref()
            .map(|t| t[f.min(t.len() - 1)].as_slice())
    }

    /// Writes the perception outputs of frame `f` as seen by rig camera `camera` (served
    /// by [`Self::served_camera`]) into `out`: people, detections and maps. The caller
    /// stamps times and the camera pose.
    pub fn fill(&self, f: usize, camera: usize, out: &mut Observation) {
        let f = f.min(self.frames.len() - 1);
        let col = self.served_by[camera.min(self.served_by.len() - 1)];
        let s = &self.small;
        let n = usize::from(s.people[[f, col]]).min(self.manifest.max_people);
        out.people = n as u32;
        for (k, d) in out.detections.iter_mut().enumerate().take(n) {
            for i in 0..4 {
                d.bbox[i] = s.bbox[[f, col, k, i]];
            }
            d.confidence = s.confidence[[f, col, k]];
            for j in 0..JOINTS {
                d.joint_confidence[j] = s.joint_confidence[[f, col, k, j]];
                for a in 0..3 {
                    d.pose_mm[j][a] = s.pose_mm[[f, col, k, j, a]];
                }
            }
            d.occluded = s.occluded[[f, col, k]];
            d.truncated = s.truncated[[f, col, k]];
            for i in 0..FEATURE_DIM {
                d.feature[i] = s.feature[[f, col, k, i]];
            }
        }
        // The views were validated in `open`; a failure here would be a changed file.
        if let Ok(maps) = ArrayView5::<f32>::view_npy(&self.image_map)
            && let Some(src) = maps.slice(ndarray::s![f, col, .., .., ..]).to_slice()
        {
            out.image_map.copy_from_slice(&src[..MAP_LEN]);
        }
        if let Ok(maps) = ArrayView6::<f32>::view_npy(&self.crop_maps) {
            for k in 0..n {
                if let Some(src) = maps.slice(ndarray::s![f, col, k, .., .., ..]).to_slice() {
                    out.crop_maps[k].copy_from_slice(&src[..MAP_LEN]);
                }
            }
        }
    }
}

impl SmallArrays {
    /// Reads the per-detection arrays of the store in `dir` (shapes unchecked).
    fn read(dir: &Path) -> Result<Self, StoreError> {
        Ok(Self {
            people: read_array(dir, "people.npy")?,
            bbox: read_array(dir, "bbox.npy")?,
            confidence: read_array(dir, "confidence.npy")?,
            joint_confidence: read_array(dir, "joint_confidence.npy")?,
            occluded: read_array(dir, "occluded.npy")?,
            truncated: read_array(dir, "truncated.npy")?,
            feature: read_array(dir, "feature.npy")?,
            pose_mm: read_array(dir, "pose_mm.npy")?,
        })
    }

    fn validate(&self, dir: &Path, f: usize, c: usize, p: usize) -> Result<(), StoreError> {
        let path = |n: &str| dir.join(n);
        check_shape(&path("people.npy"), self.people.shape(), &[f, c])?;
        check_shape(&path("bbox.npy"), self.bbox.shape(), &[f, c, p, 4])?;
        check_shape(&path("confidence.npy"), self.confidence.shape(), &[f, c, p])?;
        check_shape(
            &path("joint_confidence.npy"),
            self.joint_confidence.shape(),
            &[f, c, p, JOINTS],
        )?;
        check_shape(&path("occluded.npy"), self.occluded.shape(), &[f, c, p])?;
        check_shape(&path("truncated.npy"), self.truncated.shape(), &[f, c, p])?;
        check_shape(
            &path("feature.npy"),
            self.feature.shape(),
            &[f, c, p, FEATURE_DIM],
        )?;
        check_shape(
            &path("pose_mm.npy"),
            self.pose_mm.shape(),
            &[f, c, p, JOINTS, 3],
        )?;
        if let Some(((fi, ci), n)) = self
            .people
            .indexed_iter()
            .find(|(_, n)| usize::from(**n) > p)
        {
            return Err(invalid(
                &path("people.npy"),
                format!("[{fi}, {ci}] = {n}: more than max_people = {p}"),
            ));
        }
        let bad_unit = |a: &ndarray::ArrayViewD<f32>| {
            a.indexed_iter()
                .find(|(_, v)| !(0.0..=1.0).contains(*v))
                .map(|(i, v)| (i.slice().to_vec(), *v))
        };
        for (name, a) in [
            ("confidence.npy", self.confidence.view().into_dyn()),
            (
                "joint_confidence.npy",
                self.joint_confidence.view().into_dyn(),
            ),
        ] {
            if let Some((i, v)) = bad_unit(&a) {
                return Err(invalid(&path(name), format!("{i:?} = {v}: expected 0..=1")));
            }
        }
        for (name, a, nan_ok) in [
            ("bbox.npy", self.bbox.view().into_dyn(), false),
            ("feature.npy", self.feature.view().into_dyn(), false),
            ("pose_mm.npy", self.pose_mm.view().into_dyn(), true),
        ] {
            if let Some((i, v)) = a
                .indexed_iter()
                .find(|(_, v)| v.is_infinite() || (!nan_ok && v.is_nan()))
            {
                return Err(invalid(
                    &path(name),
                    format!(
                        "{:?} = {v}: not finite{}",
                        i.slice(),
                        if nan_ok {
                            " (NaN marks a missing joint; inf is refused)"
                        } else {
                            ""
                        }
                    ),
                ));
            }
        }
        Ok(())
    }
}
