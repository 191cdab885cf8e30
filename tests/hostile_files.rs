//! Hostile config and weights files: the binaries refuse them with one message naming
//! the file, the key or tensor and the value (`error: ...` and exit status 1 from
//! `active-pose`, `firmware-sim: config ...` and exit status 2 from firmware-sim);
//! never a panic.
//!
//! The other hostile input: observations in `tests/hostile_observations.rs`, MAVLink
//! frames in `tests/hostile_mavlink.rs`.

mod common;

use common::scratch;
use std::path::Path;
use std::process::Command;

/// Runs a command that must fail cleanly with exit status `code`, no panic, and a
/// message starting with `prefix`.
fn refused_with(cmd: &mut Command, code: i32, prefix: &str) -> String {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(code),
        "{cmd:?}: {}\n{err}",
        out.status
    );
    assert!(!err.contains("panicked"), "{cmd:?} panicked:\n{err}");
    assert!(err.starts_with(prefix), "{cmd:?}:\n{err}");
    err
}

/// `active-pose` refusing its input: status 1, `error: ...`.
fn refused(cmd: &mut Command) -> String {
    refused_with(cmd, 1, "error:")
}

#[test]
fn contradictory_controller_configs_stop_run_naming_file_key_and_value() {
    let dir = scratch("cfg");
    let shipped =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/drone.toml"))
            .unwrap();
    let cases = [
        (
            "min_altitude_m = 0.5, max_altitude_m = 4.5",
            "min_altitude_m = 4.5, max_altitude_m = 0.5",
            &["min_altitude_m = 4.5", "max_altitude_m = 0.5"][..],
        ),
        (
            "radius_m = 2.75",
            "radius_m = 1.5",
            &["radius_m = 1.5", "min_distance_m = 1.5"],
        ),
        // Loads, but the orbit about the Panoptic rig's subject centre rises above
        // the ceiling: refused before any vehicle is contacted.
        (
            "min_altitude_m = 0.5, max_altitude_m = 4.5",
            "min_altitude_m = 0.5, max_altitude_m = 2.0",
            &[
                "radius_m = 2.75",
                "elevations up to",
                "above [motion.geofence] max_altitude_m = 2",
            ],
        ),
        ("rate_hz = 100.0", "rate_hz = 0.0", &["rate_hz = 0"]),
        (
            "cycle_budget_us = 2000",
            "cycle_budget_us = 500",
            &["stage_budget_us[2] (decision) = 1000", "cycle_budget_us"],
        ),
        (
            "azimuth = { max_velocity = 1.0,",
            "azimuth = { max_velocity = -1.0,",
            &["azimuth", "max_velocity = -1"],
        ),
        (
            "max_messages_per_poll = 64",
            "max_messages_per_poll = 0",
            &["max_messages_per_poll = 0"],
        ),
    ];
    for (k, (from, to, needles)) in cases.iter().enumerate() {
        assert!(shipped.contains(from), "{from}");
        let path = dir.join(format!("drone-{k}.toml"));
        std::fs::write(&path, shipped.replacen(from, to, 1)).unwrap();
        let err = refused(
            Command::new(env!("CARGO_BIN_EXE_active-pose"))
                .args(["run", "--config"])
                .arg(&path),
        );
        assert!(err.contains(&path.display().to_string()), "{err}");
        for n in *needles {
            assert!(err.contains(n), "{n:?} not in {err}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn contradictory_simulator_configs_stop_firmware_sim_naming_file_key_and_value() {
    let dir = scratch("simcfg");
    let shipped = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim-drone.toml"),
    )
    .unwrap();
    let cases = [
        (
            "max_rad = 0.5236",
            "max_rad = -1.6",
            "vehicle.gimbal.pitch.max_rad = -1.6",
        ),
        (
            "max_altitude_m = 20.0",
            "max_altitude_m = 0.5",
            "vehicle.geofence.max_altitude_m = 0.5",
        ),
        (
            "max_accel_m_s2 = 3.0",
            "max_accel_m_s2 = 0.0",
            "vehicle.drone.max_accel_m_s2 = 0",
        ),
        (
            "physics_step_s = 0.005",
            "physics_step_s = 0.0",
            "vehicle.physics_step_s = 0",
        ),
    ];
    for (k, (from, to, needle)) in cases.iter().enumerate() {
        assert!(shipped.contains(from), "{from}");
        let path = dir.join(format!("sim-{k}.toml"));
        std::fs::write(&path, shipped.replacen(from, to, 1)).unwrap();
        // firmware-sim exits with status 2 on a bad config.
        let err = refused_with(
            Command::new(common::sim_binary())
                .arg("--config")
                .arg(&path),
            2,
            "firmware-sim: config ",
        );
        assert!(
            err.contains(&path.display().to_string()) && err.contains(needle),
            "{needle:?} not in {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A policy file's tensors: name, shape, values.
type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

/// A policy file's metadata.
type Metadata = std::collections::HashMap<String, String>;

/// The shipped single-target policy's tensors and metadata.
fn shipped_policy() -> (Tensors, Metadata) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap_or_default();
    let mut tensors: Vec<_> = file
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, view.shape().to_vec(), data)
        })
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    (tensors, meta)
}

/// Writes tensors (as F32, or `f64_tensor` as F64) with the metadata.
fn write_policy(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    meta: &Metadata,
    f64_tensor: Option<&str>,
) {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(n, _, d)| {
            if Some(n.as_str()) == f64_tensor {
                d.iter().flat_map(|v| f64::from(*v).to_le_bytes()).collect()
            } else {
                d.iter().flat_map(|v| v.to_le_bytes()).collect()
            }
        })
        .collect();
    let views = tensors.iter().zip(&bytes).map(|((n, s, _), b)| {
        let dtype = if Some(n.as_str()) == f64_tensor {
            safetensors::Dtype::F64
        } else {
            safetensors::Dtype::F32
        };
        (
            n.clone(),
            safetensors::tensor::TensorView::new(dtype, s.clone(), b).unwrap(),
        )
    });
    let out = safetensors::serialize(views, Some(meta.clone())).unwrap();
    std::fs::write(path, out).unwrap();
}

#[test]
fn broken_weights_are_refused_naming_the_file_and_the_tensor() {
    let dir = scratch("weights");
    let (good, meta) = shipped_policy();
    let victim = good
        .iter()
        .position(|t| t.0 == "conv2.weight")
        .expect("conv2.weight");
    let name = good[victim].0.clone();
    // (file label, tensors, the tensor stored as F64, what the error must name)
    let mut cases: Vec<(&str, Tensors, Option<&str>, Vec<String>)> = Vec::new();
    let mut renamed = good.clone();
    renamed[victim].0 = "conv2.weights".into();
    cases.push((
        "renamed",
        renamed,
        None,
        vec![name.clone(), "missing".into()],
    ));
    let mut extra = good.clone();
    extra.push(("head.extra".into(), vec![2], vec![0.0, 0.0]));
    cases.push((
        "extra",
        extra,
        None,
        vec!["head.extra".into(), "unexpected".into()],
    ));
    let mut reshaped = good.clone();
    let n = reshaped[victim].2.len();
    reshaped[victim].1 = vec![n];
    cases.push((
        "reshaped",
        reshaped,
        None,
        vec![name.clone(), "shape".into()],
    ));
    let mut nan = good.clone();
    nan[victim].2[5] = f32::NAN;
    cases.push((
        "nan",
        nan,
        None,
        vec![name.clone(), "NaN".into(), "index 5".into()],
    ));
    let mut inf = good.clone();
    inf[victim].2[9] = f32::NEG_INFINITY;
    cases.push((
        "inf",
        inf,
        None,
        vec![name.clone(), "-inf".into(), "index 9".into()],
    ));
    cases.push((
        "f64",
        good.clone(),
        Some(name.as_str()),
        vec![name.clone(), "F64".into()],
    ));
    for (label, tensors, f64_tensor, needles) in &cases {
        let path = dir.join(format!("{label}.safetensors"));
        write_policy(&path, tensors, &meta, *f64_tensor);
        let err = refused(
            Command::new(env!("CARGO_BIN_EXE_active-pose"))
                .args(["eval", "--mode", "s", "--policy"])
                .arg(&path),
        );
        assert!(err.contains(&path.display().to_string()), "{label}: {err}");
        for n in needles {
            assert!(err.contains(n.as_str()), "{label}: {n:?} not in {err}");
        }
    }
    // A truncated file.
    let path = dir.join("truncated.safetensors");
    write_policy(&path, &good, &meta, None);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = refused(
        Command::new(env!("CARGO_BIN_EXE_active-pose"))
            .args(["eval", "--mode", "s", "--policy"])
            .arg(&path),
    );
    assert!(err.contains(&path.display().to_string()), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
