//! Replay-store export: writes the synthetic world as a Panoptic replay store (the
//! format of [`crate::io::replay_store`]), every rig camera at a number of
//! time-freezes, with its calibration and ground-truth skeleton files beside it.

use crate::algo::rig::Rig;
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE};
use crate::io::panoptic;
use crate::io::replay_store::{FORMAT, MANIFEST, Manifest, StoreError, VERSION, invalid};
use crate::msg::{FEATURE_C, FEATURE_DIM, FEATURE_H, FEATURE_W, Observation};
use ndarray_npy::{ViewMutNpyExt, WriteNpyExt};
use std::path::{Path, PathBuf};

/// What [`export_synthetic`] writes.
#[derive(Clone, Debug)]
pub struct ExportSpec {
    /// Scene kind of the synthetic world.
    pub kind: crate::sim::world::SceneKind,
    /// Seed stream.
    pub split: crate::sim::world::Split,
    /// Scene index.
    pub index: u32,
    /// Time-freezes to write (frames of the store).
    pub frames: usize,
    /// Camera settings (first time-freeze and spacing).
    pub camera: crate::sim::virtual_camera::CameraConfig,
    /// The estimator of the synthetic world.
    pub estimator: crate::sim::world::EstimatorParams,
    /// The skeleton recording the people follow (`--skeletons`), if any.
    pub recording: Option<std::sync::Arc<crate::sim::world::Recording>>,
    /// The command line, recorded in the manifest's `source`.
    pub command: String,
    /// The rig whose cameras shoot the scene.
    pub rig: Rig,
    /// The calibration file it was read from, copied beside the store (None: the
    /// built-in rig's file).
    pub calibration: Option<PathBuf>,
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
    use crate::sim::virtual_camera::{CameraPose, ClockMode, VirtualCamera};
    use crate::sim::world::{Estimator, Scene};
    let rig = spec.rig.clone();
    let mut scene = Scene::generate(spec.kind, spec.split, spec.index, &rig);
    if let Some(rec) = &spec.recording {
        scene = scene.with_recording(rec.clone());
    }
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
    match &spec.calibration {
        Some(source) => std::fs::copy(source, &calib).map(|_| ()),
        None => std::fs::write(&calib, crate::io::panoptic::PANOPTIC_HD_RIG_JSON),
    }
    .map_err(io_err(&calib))?;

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
        let mut truth = crate::msg::GroundTruth::empty();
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
        scene: Some(format!(
            "{} {} {}{}",
            spec.kind.name(),
            format!("{:?}", spec.split).to_lowercase(),
            spec.index,
            spec.recording.as_ref().map_or(String::new(), |r| format!(
                ", people following {}",
                r.dir.display()
            ))
        )),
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
    truth: &crate::msg::GroundTruth,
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
    use crate::io::replay_store::{ReplayStore, read_array};
    use crate::sim::world::{SceneKind, Split};

    fn spec(frames: usize) -> ExportSpec {
        ExportSpec {
            kind: SceneKind::Pose,
            split: Split::Test,
            index: 0,
            frames,
            camera: crate::sim::virtual_camera::CameraConfig::default(),
            estimator: crate::sim::world::EstimatorParams::default(),
            recording: None,
            command: "test".into(),
            rig: Rig::panoptic_hd(),
            calibration: None,
        }
    }

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ap-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn an_exported_store_replays_what_the_synthetic_camera_showed() {
        use crate::sim::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
        let out = temp("roundtrip");
        let dir = export_synthetic(&spec(2), &out).unwrap();
        let store = ReplayStore::open(&dir).unwrap();
        assert_eq!(store.len(), 2);
        assert_eq!(store.rig().len(), 31);
        assert!(store.truth(1).is_some_and(|t| !t.is_empty()));
        let rig = Rig::panoptic_hd();
        let scene = crate::sim::world::Scene::generate(SceneKind::Pose, Split::Test, 0, &rig);
        let est = crate::sim::world::Estimator::new(
            &scene,
            crate::sim::world::EstimatorParams::default(),
        );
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
            crate::msg::GroundTruth::empty(),
            crate::msg::GroundTruth::empty(),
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
