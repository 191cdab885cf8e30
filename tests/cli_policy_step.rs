//! End-to-end tests of `active-pose policy-step`: on the shipped weights of both heads
//! its outputs are the in-process network's. Its refusals of bad inputs are in
//! `tests/cli_input_errors.rs`.

#[path = "common/cli.rs"]
#[allow(dead_code)] // the fixtures and the tiny policy serve the other cli_* binaries
mod cli;

use cli::{Scratch, active_pose, success, write_npy};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// `policy-step --json` on the shipped weights `name`: its report.
fn policy_step_report(
    s: &Scratch,
    name: &str,
    mode: &str,
    inputs: &[&Path],
    extra: &[&str],
) -> Value {
    let json = s.path(&format!("{name}.json"));
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name);
    let mut cmd = active_pose();
    cmd.args([
        "policy-step",
        "--mode",
        mode,
        "--iterations",
        "3",
        "--warmup",
        "1",
    ])
    .arg("--weights")
    .arg(&weights);
    for (flag, path) in ["--features", "--vector", "--candidates"]
        .iter()
        .zip(inputs)
    {
        cmd.arg(flag).arg(path);
    }
    let stdout = success(cmd.args(extra).arg("--json").arg(&json));
    assert!(stdout.contains("input 1: "), "{stdout}");
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

/// The `outputs` of a `policy-step` report as f32 rows.
fn report_outputs(report: &Value) -> Vec<Vec<f32>> {
    report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| {
            row.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect()
        })
        .collect()
}

#[test]
fn policy_step_outputs_are_the_in_process_networks_for_both_heads() {
    use active_pose::algo::agent::network::Precision;
    use active_pose::app::policy_file::load_net;
    let s = Scratch::new("policy_step_heads");
    let (n, m, k) = (2, 31, 18);
    let features = write_npy(&s, "features.npy", &[n, 128, 23, 34], 1);
    let candidates = write_npy(&s, "candidates.npy", &[n, m, k], 2);
    for (name, mode, vector, precision) in [
        (
            "pose-drl-s-candidates.safetensors",
            "s",
            362,
            Precision::F32,
        ),
        ("pose-drl-m-travel.safetensors", "m", 94, Precision::F16),
        ("pose-drl-m.safetensors", "m", 94, Precision::F32),
    ] {
        let vectors = write_npy(&s, &format!("vector-{vector}.npy"), &[n, vector], 3);
        let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(name);
        let (mut net, _) = load_net(&weights, precision).unwrap();
        let scoring = net.shape().candidate > 0;
        let inputs: &[&Path] = if scoring {
            &[&features, &vectors, &candidates]
        } else {
            &[&features, &vectors]
        };
        let report = policy_step_report(&s, name, mode, inputs, &["--precision", precision.name()]);
        let f = read_npy(&features);
        let v = read_npy(&vectors);
        let c = read_npy(&candidates);
        let expected: Vec<Vec<f32>> = (0..n)
            .map(|i| {
                let (fi, vi) = (
                    &f[i * 128 * 23 * 34..][..128 * 23 * 34],
                    &v[i * vector..][..vector],
                );
                if scoring {
                    let mut out = vec![0.0; m + 1];
                    let (scores, stop) = out.split_at_mut(m);
                    stop[0] = net
                        .forward_candidates(fi, vi, &c[i * m * k..][..m * k], scores)
                        .unwrap();
                    out
                } else {
                    let o = net.forward(fi, vi).unwrap();
                    vec![o.view[0], o.view[1], o.p_stop]
                }
            })
            .collect();
        assert_eq!(report_outputs(&report), expected, "{name}");
        let head = if scoring { "candidates" } else { "angles" };
        assert_eq!(report["head"], head, "{name}");
        let shape = if scoring {
            serde_json::json!([m, k])
        } else {
            Value::Null
        };
        assert_eq!(report["candidates"], shape, "{name}");
        assert_eq!(report["precision"], precision.name(), "{name}");
        assert_eq!(report["kernel"], net.kernel().name(), "{name}");
    }
}

/// The values of an f32 `.npy`, flattened.
fn read_npy(path: &Path) -> Vec<f32> {
    use ndarray_npy::ReadNpyExt;
    let file = std::fs::File::open(path).unwrap();
    ndarray::ArrayD::<f32>::read_npy(file)
        .unwrap()
        .iter()
        .copied()
        .collect()
}
