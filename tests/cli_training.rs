//! End-to-end tests of training's companions: `train --keep-views-at-most` when no
//! validation meets it, training with a vehicle and a travel penalty, training from a
//! policy's weights, `train-curves`,
//! the shipped candidate-scoring policies against the baselines, and eval's trade-off
//! of error against flight time.
//!
//! Each test runs the real binary in its own scratch directory (the helpers are in
//! `tests/common/cli.rs`).

#[path = "common/cli.rs"]
#[allow(dead_code)] // the fixtures and the tiny policy serve the other cli_* binaries
mod cli;

use cli::{Scratch, active_pose, assert_mentions, failure, shown, success};
use serde_json::Value;
use std::path::Path;

/// A views budget no validation meets writes no weights and says so, naming the
/// checkpoint that holds the last ones.
#[test]
fn train_within_a_views_budget_no_validation_meets_writes_nothing_and_says_so() {
    let s = Scratch::new("budget");
    let out = s.path("budget.safetensors");
    // An untrained agent rarely stops after its first view: 1 view is out of reach.
    let err = failure(
        active_pose()
            .args([
                "train",
                "--mode",
                "s",
                "--episodes",
                "10",
                "--val-every",
                "1",
            ])
            .args(["--val-sequences", "1", "--keep-views-at-most", "1", "--out"])
            .arg(&out),
    );
    assert_mentions(
        &err,
        &[
            "at most 1 views",
            "--keep-views-at-most",
            "nothing was written",
            "checkpoint",
        ],
    );
    assert!(!out.exists());
    assert!(s.path("budget.ckpt.safetensors").exists());
}

/// Training that flies a vehicle in real time logs the val travel beside the
/// baseline's, records the flight and the travel penalty in the weights, and refuses a
/// travel budget without a vehicle.
#[test]
fn train_flying_a_vehicle_logs_travel_and_records_the_penalty_in_the_weights() {
    let s = Scratch::new("flying");
    let out = s.path("flying.safetensors");
    let log = success(
        active_pose()
            .args(["train", "--mode", "m", "--viewpoint", "candidates"])
            .args([
                "--episodes",
                "10",
                "--val-every",
                "1",
                "--val-sequences",
                "1",
            ])
            .args(["--vehicle", "drone", "--clock", "real-time"])
            .args(["--travel-penalty", "0.01", "--json", "--out"])
            .arg(&out),
    );
    let first: Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    let travel = first["val_travel_s"].as_f64().unwrap();
    let views = first["val_views"].as_f64().unwrap();
    assert_eq!(travel > 0.0, views > 1.0, "{first}");
    assert!(first["val_baseline_travel_s"].as_f64().unwrap() >= 0.0);
    let bytes = std::fs::read(&out).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    let agent: Value = serde_json::from_str(&meta["agent_config"]).unwrap();
    assert_eq!(agent["travel_penalty"], 0.01);
    let train: Value = serde_json::from_str(&meta["train_config"]).unwrap();
    assert_eq!(train["env"]["flight"]["vehicle"], "drone");
    assert_eq!(train["env"]["flight"]["clock"], "real-time");
    let err = failure(
        active_pose()
            .args(["train", "--mode", "m", "--episodes", "5"])
            .args(["--keep-travel-within-baseline", "--out"])
            .arg(s.path("never.safetensors")),
    );
    assert_mentions(&err, &["--keep-travel-within-baseline", "--vehicle"]);
    let err = failure(
        active_pose()
            .args(["train", "--mode", "m", "--episodes", "5"])
            .args(["--travel-penalty", "0.01", "--out"])
            .arg(s.path("never.safetensors")),
    );
    assert_mentions(&err, &["--travel-penalty", "--vehicle", "teleporting"]);
}

/// `train --init` starts from a policy's weights and records it; a policy of another
/// mode is refused, naming both.
#[test]
fn train_from_a_shipped_policy_records_it_and_refuses_another_mode() {
    let s = Scratch::new("init");
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let init = models.join("pose-drl-m-candidates.safetensors");
    let args = |mode: &str| {
        let mut c = active_pose();
        c.args(["train", "--mode", mode, "--viewpoint", "candidates"])
            .args(["--code-variant", "--view-reward", "expected"])
            .args([
                "--episodes",
                "5",
                "--val-every",
                "1",
                "--val-sequences",
                "1",
            ])
            .arg("--init")
            .arg(&init)
            .arg("--out")
            .arg(s.path(&format!("{mode}.safetensors")));
        c
    };
    success(&mut args("m"));
    let bytes = std::fs::read(s.path("m.safetensors")).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert!(
        meta["init"].ends_with("pose-drl-m-candidates.safetensors"),
        "{meta:?}"
    );
    let err = failure(&mut args("s"));
    assert_mentions(&err, &["pose-drl-m-candidates.safetensors"]);
}

/// `train-curves` draws a line per `train --json` log and names a broken line.
#[test]
fn train_curves_plot_each_log_and_name_a_broken_line() {
    let s = Scratch::new("curves");
    let line = |update: u32, error: f64, views: f64| {
        format!("{{\"update\":{update},\"val_error_mm\":{error},\"val_views\":{views}}}\n")
    };
    let a = s.path("seed-a.jsonl");
    let b = s.path("seed-b.jsonl");
    std::fs::write(&a, line(25, 90.0, 8.0) + &line(50, 80.0, 4.0)).unwrap();
    // Other lines (a summary on stderr, redirected) are skipped.
    std::fs::write(&b, line(25, 95.0, 6.0) + "trained 25 updates\n").unwrap();
    let (error, views) = (s.path("error.svg"), s.path("views.svg"));
    let curves = || {
        let mut cmd = active_pose();
        cmd.arg("train-curves").args([&a, &b]);
        cmd.arg("--error").arg(&error).arg("--views").arg(&views);
        cmd
    };
    success(&mut curves());
    for svg in [&error, &views] {
        let text = std::fs::read_to_string(svg).unwrap();
        assert!(text.contains("seed-a") && text.contains("seed-b"), "{text}");
    }
    std::fs::write(&b, line(25, 95.0, 6.0) + "{\"update\":50}\n").unwrap();
    let err = failure(&mut curves());
    assert_mentions(&err, &[&format!("{}:2", shown(&b)), "val_error_mm"]);
}

/// The shipped candidate-scoring policies choose better views than Random and Max-Azim
/// over the fixed k of 2..=5 (a small eval: 60 active-views per mode and k, so the
/// errors are summed over the four k; the full test split's ratios are in
/// docs/agent.md).
#[test]
fn the_shipped_candidate_policies_beat_random_and_max_azim_at_a_fixed_k() {
    let s = Scratch::new("candidates");
    // (mode, most agent / Random, most agent / Max-Azim)
    for (mode, random_at_most, max_azim_at_most) in [("s", 0.85, 0.92), ("m", 0.90, 0.95)] {
        let policy = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("models/pose-drl-{mode}-candidates.safetensors"));
        let json = s.path(&format!("eval-{mode}.json"));
        success(
            active_pose()
                .args(["eval", "--mode", mode, "--seeds", "1", "--scenes", "2"])
                .args(["--sequences", "1", "--policy"])
                .arg(&policy)
                .arg("--json")
                .arg(&json)
                .arg("--svg")
                .arg(s.path("views.svg")),
        );
        let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let curve: Vec<&Value> = report["curve"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| (2..=5).contains(&p["k"].as_u64().unwrap()))
            .collect();
        assert_eq!(curve.len(), 4);
        let sum = |key: &str| curve.iter().map(|p| p[key].as_f64().unwrap()).sum::<f64>();
        let agent = sum("agent_mm");
        assert!(
            agent < random_at_most * sum("random_mm"),
            "{mode}: {curve:?}"
        );
        assert!(
            agent < max_azim_at_most * sum("max_azim_mm"),
            "{mode}: {curve:?}"
        );
    }
}

/// A flying eval draws error against travel and plays each `--also-policy` as a row
/// of its own; weights of the other mode are refused by name.
#[test]
fn eval_plots_error_against_flight_time_with_every_weights_file() {
    let s = Scratch::new("trade-off");
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let (json, svg) = (s.path("eval.json"), s.path("trade-off.svg"));
    let eval = |also: &Path| {
        let mut cmd = active_pose();
        cmd.args(["eval", "--mode", "m", "--seeds", "1", "--scenes", "1"])
            .args([
                "--sequences",
                "1",
                "--vehicle",
                "gimbal",
                "--clock",
                "real-time",
            ])
            .arg("--policy")
            .arg(models.join("pose-drl-m-candidates.safetensors"))
            .arg("--also-policy")
            .arg(also)
            .arg("--json")
            .arg(&json)
            .arg("--svg")
            .arg(s.path("views.svg"))
            .arg("--trade-off-svg")
            .arg(&svg);
        cmd
    };
    let text = success(&mut eval(&models.join("pose-drl-m.safetensors")));
    assert!(text.contains("Pose-DRL-M auto (pose-drl-m)"), "{text}");
    let chart = std::fs::read_to_string(&svg).unwrap();
    assert!(chart.contains("error against flight time"), "{chart}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert!(
        rows.iter()
            .any(|r| r["model"] == "Pose-DRL-M auto (pose-drl-m)")
    );
    // Max-Azim's travel per active-view grows with its views; one view never travels.
    let curve = report["curve"].as_array().unwrap();
    let travel = |k: usize| curve[k - 1]["travel_s"][2].as_f64().unwrap();
    assert_eq!(travel(1), 0.0);
    assert!(travel(2) > 0.0 && travel(6) > travel(2), "{curve:?}");
    let err = failure(&mut eval(&models.join("pose-drl-s.safetensors")));
    assert_mentions(&err, &["--also-policy", "pose-drl-s.safetensors", "S-mode"]);
}
