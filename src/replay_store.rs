//! The Panoptic replay store: per-(frame, camera) perception outputs on disk, the
//! real-data source of the virtual camera (DESIGN.md, "The world a replay test plays").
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

use crate::messages::{MAP_LEN, Observation};
use crate::panoptic::{self, PanopticError};
use crate::rig::{Rig, RigError};
use crate::skeleton::{JOINTS, MAX_PEOPLE, Pose};
use crate::world::estimator::FEATURE_DIM;
use crate::world::features::{FEATURE_C, FEATURE_H, FEATURE_W};
use memmap2::Mmap;
use ndarray::{ArrayView5, ArrayView6, ArrayViewD, Dimension};
use ndarray_npy::{ReadNpyExt, ViewMutNpyExt, ViewNpyExt, WriteNpyExt};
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

fn invalid(path: &Path, problem: impl Into<String>) -> StoreError {
    StoreError::Invalid {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

fn read_array<A: ReadNpyExt>(dir: &Path, name: &str) -> Result<A, StoreError> {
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

impl ReplayStore {
    /// Opens and validates the store in `dir`.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        let mpath = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&mpath).map_err(|source| StoreError::Io {
            path: mpath.clone(),
            source,
        })?;
        let manifest: Manifest =
            toml::from_str(&text).map_err(|e| invalid(&mpath, e.to_string()))?;
        if manifest.format != FORMAT {
            return Err(invalid(
                &mpath,
                format!("format = {:?}: expected {FORMAT:?}", manifest.format),
            ));
        }
        if manifest.version != VERSION {
            return Err(invalid(
                &mpath,
                format!("version = {}: this build reads {VERSION}", manifest.version),
            ));
        }
        let p = manifest.max_people;
        if !(1..=MAX_PEOPLE).contains(&p) {
            return Err(invalid(
                &mpath,
                format!("max_people = {p}: expected 1..={MAX_PEOPLE}"),
            ));
        }
        let cams = panoptic::load_calibration(&dir.join(&manifest.calibration))?;
        let rig = Rig::from_calibration(&cams, "hd")?;
        let mut columns = Vec::with_capacity(manifest.cameras.len());
        for (i, name) in manifest.cameras.iter().enumerate() {
            let Some(c) = rig.cameras().iter().position(|c| &c.name == name) else {
                return Err(invalid(
                    &mpath,
                    format!(
                        "cameras[{i}] = {name:?}: no hd camera of that name in the calibration"
                    ),
                ));
            };
            if columns.contains(&c) {
                return Err(invalid(
                    &mpath,
                    format!("cameras[{i}] = {name:?}: listed twice"),
                ));
            }
            columns.push(c);
        }
        if columns.is_empty() {
            return Err(invalid(&mpath, "cameras = []: at least one camera"));
        }
        let served_by = (0..rig.len())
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
            .collect();

        let frames: ndarray::Array1<i64> = read_array(dir, "frames.npy")?;
        let times: ndarray::Array1<f64> = read_array(dir, "times_s.npy")?;
        let f = frames.len();
        let c = columns.len();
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
        if times.iter().any(|t| !t.is_finite())
            || times.windows(2).into_iter().any(|w| w[1] <= w[0])
        {
            return Err(invalid(
                &dir.join("times_s.npy"),
                "times must be finite and increase",
            ));
        }
        let small = SmallArrays {
            people: read_array(dir, "people.npy")?,
            bbox: read_array(dir, "bbox.npy")?,
            confidence: read_array(dir, "confidence.npy")?,
            joint_confidence: read_array(dir, "joint_confidence.npy")?,
            occluded: read_array(dir, "occluded.npy")?,
            truncated: read_array(dir, "truncated.npy")?,
            feature: read_array(dir, "feature.npy")?,
            pose_mm: read_array(dir, "pose_mm.npy")?,
        };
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
            Some(sk) => {
                let skdir = dir.join(sk);
                let mut per_frame = Vec::with_capacity(f);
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
                Some(per_frame)
            }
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

/// What [`export_synthetic`] writes.
#[derive(Clone, Debug)]
pub struct ExportSpec {
    /// Scene kind of the synthetic world.
    pub kind: crate::world::SceneKind,
    /// Seed stream.
    pub split: crate::world::Split,
    /// Scene index.
    pub index: u32,
    /// Time-freezes to write (frames of the store).
    pub frames: usize,
    /// Camera settings (first time-freeze and spacing).
    pub camera: crate::virtual_camera::CameraConfig,
    /// The estimator of the synthetic world.
    pub estimator: crate::world::EstimatorParams,
    /// The command line, recorded in the manifest's `source`.
    pub command: String,
}

/// Panoptic HD frame rate, frames per second.
const HD_FPS: f64 = 29.97;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_array<A: WriteNpyExt>(dir: &Path, name: &str, a: &A) -> Result<(), StoreError> {
    let path = dir.join(name);
    let file = std::fs::File::create(&path).map_err(io_err(&path))?;
    a.write_npy(std::io::BufWriter::new(file))
        .map_err(|e| invalid(&path, e.to_string()))
}

/// A zeroed float32 `.npy` of `shape`, memory-mapped for writing.
fn zeroed_map(dir: &Path, name: &str, shape: &[usize]) -> Result<memmap2::MmapMut, StoreError> {
    let path = dir.join(name);
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(&path)
        .map_err(io_err(&path))?;
    ndarray_npy::write_zeroed_npy::<f32, _>(&file, ndarray::IxDyn(shape))
        .map_err(|e| invalid(&path, e.to_string()))?;
    // SAFETY: the file was just created by us and nothing else writes it meanwhile.
    unsafe { memmap2::MmapMut::map_mut(&file) }.map_err(io_err(&path))
}

/// Writes a store of the synthetic world into `out`: every rig camera at `frames`
/// time-freezes, with the calibration (`calibration_synthetic.json`) and the ground
/// truth as Panoptic skeleton files (`hdPose3d_stage1_coco19/`) beside it. Returns the
/// store directory (`out/active_pose_store`).
pub fn export_synthetic(spec: &ExportSpec, out: &Path) -> Result<PathBuf, StoreError> {
    use crate::virtual_camera::{CameraPose, ClockMode, VirtualCamera};
    use crate::world::{Estimator, Scene};
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(spec.kind, spec.split, spec.index, &rig);
    let people = scene.people.len().min(MAX_PEOPLE);
    let estimator = Estimator::new(&scene, spec.estimator.clone());
    let mut cam_cfg = spec.camera.clone();
    cam_cfg.mode = ClockMode::TimeFreeze;
    let mut camera = VirtualCamera::new(rig.clone(), scene, estimator, &cam_cfg);
    let store = out.join("active_pose_store");
    let skeletons = out.join("hdPose3d_stage1_coco19");
    for d in [&store, &skeletons] {
        std::fs::create_dir_all(d).map_err(io_err(d))?;
    }
    let calib = out.join("calibration_synthetic.json");
    std::fs::write(&calib, crate::rig::PANOPTIC_HD_RIG_JSON).map_err(io_err(&calib))?;

    let (f_n, c_n, p) = (spec.frames, rig.len(), people.max(1));
    let mut frames = ndarray::Array1::<i64>::zeros(f_n);
    let mut times = ndarray::Array1::<f64>::zeros(f_n);
    let mut n_people = ndarray::Array2::<u8>::zeros((f_n, c_n));
    let mut bbox = ndarray::Array4::<f32>::zeros((f_n, c_n, p, 4));
    let mut confidence = ndarray::Array3::<f32>::zeros((f_n, c_n, p));
    let mut joint_confidence = ndarray::Array4::<f32>::zeros((f_n, c_n, p, JOINTS));
    let mut occluded = ndarray::Array3::<u16>::zeros((f_n, c_n, p));
    let mut truncated = ndarray::Array3::<u16>::zeros((f_n, c_n, p));
    let mut feature = ndarray::Array4::<f32>::zeros((f_n, c_n, p, FEATURE_DIM));
    let mut pose = ndarray::Array5::<f32>::zeros((f_n, c_n, p, JOINTS, 3));
    let mut image_mmap = zeroed_map(
        &store,
        "image_map.npy",
        &[f_n, c_n, FEATURE_C, FEATURE_H, FEATURE_W],
    )?;
    let mut crop_mmap = zeroed_map(
        &store,
        "crop_maps.npy",
        &[f_n, c_n, p, FEATURE_C, FEATURE_H, FEATURE_W],
    )?;
    {
        let mut image_maps = ndarray::ArrayViewMut5::<f32>::view_mut_npy(&mut image_mmap)
            .map_err(|e| invalid(&store.join("image_map.npy"), e.to_string()))?;
        let mut crop_maps = ndarray::ArrayViewMut6::<f32>::view_mut_npy(&mut crop_mmap)
            .map_err(|e| invalid(&store.join("crop_maps.npy"), e.to_string()))?;
        let mut slot = Box::new_uninit();
        let mut truth = crate::messages::GroundTruth::empty();
        for f in 0..f_n {
            let (_, t) = camera.scene_time(0);
            times[f] = t;
            frames[f] = (t * HD_FPS).round() as i64;
            camera.ground_truth(0, &mut truth);
            write_skeleton(&skeletons, frames[f], t, &truth)?;
            for c in 0..c_n {
                let obs = Observation::init_in_place(&mut slot);
                camera.render(&CameraPose::Orbit(rig.angles(c)), 0, obs);
                let n = (obs.people as usize).min(p);
                n_people[[f, c]] = n as u8;
                for (k, d) in obs.detections.iter().enumerate().take(n) {
                    for i in 0..4 {
                        bbox[[f, c, k, i]] = d.bbox[i];
                    }
                    confidence[[f, c, k]] = d.confidence;
                    occluded[[f, c, k]] = d.occluded;
                    truncated[[f, c, k]] = d.truncated;
                    for j in 0..JOINTS {
                        joint_confidence[[f, c, k, j]] = d.joint_confidence[j];
                        for a in 0..3 {
                            pose[[f, c, k, j, a]] = d.pose_mm[j][a];
                        }
                    }
                    for i in 0..FEATURE_DIM {
                        feature[[f, c, k, i]] = d.feature[i];
                    }
                    let mut dst = crop_maps.slice_mut(ndarray::s![f, c, k, .., .., ..]);
                    for (x, y) in dst.iter_mut().zip(obs.crop_maps[k].iter()) {
                        *x = *y;
                    }
                }
                let mut dst = image_maps.slice_mut(ndarray::s![f, c, .., .., ..]);
                for (x, y) in dst.iter_mut().zip(obs.image_map.iter()) {
                    *x = *y;
                }
            }
            camera.advance();
        }
    }
    for (m, name) in [
        (&image_mmap, "image_map.npy"),
        (&crop_mmap, "crop_maps.npy"),
    ] {
        m.flush().map_err(io_err(&store.join(name)))?;
    }
    write_array(&store, "frames.npy", &frames)?;
    write_array(&store, "times_s.npy", &times)?;
    write_array(&store, "people.npy", &n_people)?;
    write_array(&store, "bbox.npy", &bbox)?;
    write_array(&store, "confidence.npy", &confidence)?;
    write_array(&store, "joint_confidence.npy", &joint_confidence)?;
    write_array(&store, "occluded.npy", &occluded)?;
    write_array(&store, "truncated.npy", &truncated)?;
    write_array(&store, "feature.npy", &feature)?;
    write_array(&store, "pose_mm.npy", &pose)?;
    let manifest = Manifest {
        format: FORMAT.into(),
        version: VERSION,
        source: format!("active-pose synthetic world: {}", spec.command),
        calibration: PathBuf::from("../calibration_synthetic.json"),
        skeletons: Some(PathBuf::from("../hdPose3d_stage1_coco19")),
        cameras: rig.cameras().iter().map(|c| c.name.clone()).collect(),
        max_people: p,
    };
    let mpath = store.join(MANIFEST);
    let text = toml::to_string(&manifest).map_err(|e| invalid(&mpath, e.to_string()))?;
    std::fs::write(&mpath, text).map_err(io_err(&mpath))?;
    Ok(store)
}

/// Writes one Panoptic skeleton frame (cm, coco19: joints 15..18 missing).
fn write_skeleton(
    dir: &Path,
    frame: i64,
    t: f64,
    truth: &crate::messages::GroundTruth,
) -> Result<(), StoreError> {
    let bodies: Vec<serde_json::Value> = truth.poses[..(truth.people as usize).min(MAX_PEOPLE)]
        .iter()
        .enumerate()
        .map(|(id, joints)| {
            let mut j19 = Vec::with_capacity(19 * 4);
            for j in 0..panoptic::COCO19_JOINTS {
                match joints.get(j) {
                    Some(p) => {
                        j19.extend(p.iter().map(|v| f64::from(*v) / panoptic::MM_PER_CM));
                        j19.push(1.0);
                    }
                    None => j19.extend([0.0, 0.0, 0.0, -1.0]),
                }
            }
            serde_json::json!({"id": id, "joints19": j19})
        })
        .collect();
    let doc = serde_json::json!({
        "version": 0.7,
        "univTime": t * 1000.0,
        "fpsType": "hd_29_97",
        "bodies": bodies,
    });
    let path = dir.join(format!("body3DScene_{frame:08}.json"));
    std::fs::write(&path, doc.to_string()).map_err(io_err(&path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{SceneKind, Split};

    fn spec(frames: usize) -> ExportSpec {
        ExportSpec {
            kind: SceneKind::Pose,
            split: Split::Test,
            index: 0,
            frames,
            camera: crate::virtual_camera::CameraConfig::default(),
            estimator: crate::world::EstimatorParams::default(),
            command: "test".into(),
        }
    }

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ap-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn an_exported_store_replays_what_the_synthetic_camera_showed() {
        use crate::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
        let out = temp("roundtrip");
        let dir = export_synthetic(&spec(2), &out).unwrap();
        let store = ReplayStore::open(&dir).unwrap();
        assert_eq!(store.len(), 2);
        assert_eq!(store.rig().len(), 31);
        assert!(store.truth(1).is_some_and(|t| !t.is_empty()));
        let rig = Rig::panoptic_hd();
        let scene = crate::world::Scene::generate(SceneKind::Pose, Split::Test, 0, &rig);
        let est = crate::world::Estimator::new(&scene, crate::world::EstimatorParams::default());
        let cfg = CameraConfig::default();
        let mut synthetic = VirtualCamera::new(rig.clone(), scene, est, &cfg);
        let mut replay = VirtualCamera::replay(store, &cfg);
        let (mut a, mut b) = (Box::new_uninit(), Box::new_uninit());
        for cam in [0, 13, 30] {
            let pose = CameraPose::Orbit(rig.angles(cam));
            let x = Observation::init_in_place(&mut a);
            synthetic.render(&pose, 5, x);
            let y = Observation::init_in_place(&mut b);
            replay.render(&pose, 5, y);
            assert_eq!(y.camera_index, cam as i32);
            assert_eq!(x.people, y.people, "camera {cam}");
            assert_eq!(x.image_map, y.image_map);
            for k in 0..x.people as usize {
                assert_eq!(x.detections[k].feature, y.detections[k].feature);
                assert_eq!(x.crop_maps[k], y.crop_maps[k]);
                for j in 0..JOINTS {
                    for i in 0..3 {
                        let (p, q) = (x.detections[k].pose_mm[j][i], y.detections[k].pose_mm[j][i]);
                        assert!(p == q || (p.is_nan() && q.is_nan()));
                    }
                }
            }
        }
        // Ground truth survives the trip through the Panoptic skeleton files (cm).
        let (mut g1, mut g2) = (
            crate::messages::GroundTruth::empty(),
            crate::messages::GroundTruth::empty(),
        );
        synthetic.ground_truth(0, &mut g1);
        replay.ground_truth(0, &mut g2);
        assert_eq!(g1.people, g2.people);
        assert!((g1.poses[0][3][1] - g2.poses[0][3][1]).abs() < 1e-3);
        std::fs::remove_dir_all(&out).unwrap();
    }

    #[test]
    fn bad_stores_are_refused_naming_the_file_and_the_value() {
        let out = temp("bad");
        let dir = export_synthetic(&spec(1), &out).unwrap();
        let err = |dir: &Path| ReplayStore::open(dir).err().expect("refused").to_string();
        // A confidence outside 0..1.
        let path = dir.join("confidence.npy");
        let good: ndarray::Array3<f32> = read_array(&dir, "confidence.npy").unwrap();
        let mut bad = good.clone();
        bad[[0, 4, 0]] = 1.5;
        write_array(&dir, "confidence.npy", &bad).unwrap();
        let e = err(&dir);
        assert!(
            e.contains("confidence.npy") && e.contains("[0, 4, 0] = 1.5"),
            "{e}"
        );
        write_array(&dir, "confidence.npy", &good).unwrap();
        // A wrong shape.
        write_array(
            &dir,
            "confidence.npy",
            &ndarray::Array2::<f32>::zeros((1, 31)),
        )
        .unwrap();
        let e = err(&dir);
        assert!(e.contains("confidence.npy"), "{e}");
        write_array(&dir, "confidence.npy", &good).unwrap();
        // A wrong dtype.
        write_array(&dir, "confidence.npy", &good.mapv(f64::from)).unwrap();
        assert!(err(&dir).contains("confidence.npy"));
        std::fs::write(&path, b"not npy").unwrap();
        assert!(err(&dir).contains("confidence.npy"));
        write_array(&dir, "confidence.npy", &good).unwrap();
        // An unknown camera in the manifest, and an unknown key.
        let m = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&m).unwrap();
        std::fs::write(&m, text.replace("\"00_13\"", "\"07_99\"")).unwrap();
        let e = err(&dir);
        assert!(e.contains("cameras[13]") && e.contains("07_99"), "{e}");
        std::fs::write(&m, format!("{text}\nextra = 1\n")).unwrap();
        assert!(err(&dir).contains("extra"));
        std::fs::write(&m, &text).unwrap();
        // An infinite pose coordinate (NaN is a missing joint and allowed).
        let mut pose: ndarray::Array5<f32> = read_array(&dir, "pose_mm.npy").unwrap();
        pose[[0, 0, 0, 2, 1]] = f32::NAN;
        write_array(&dir, "pose_mm.npy", &pose).unwrap();
        assert!(ReplayStore::open(&dir).is_ok());
        pose[[0, 0, 0, 2, 1]] = f32::INFINITY;
        write_array(&dir, "pose_mm.npy", &pose).unwrap();
        assert!(err(&dir).contains("pose_mm.npy"));
        std::fs::remove_dir_all(&out).unwrap();
    }
}
