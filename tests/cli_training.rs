//! End-to-end tests of training's companions: `train --keep-views-at-most` when no
//! validation meets it, `train-curves`, and the shipped candidate-scoring policies
//! against the baselines.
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
/// at every fixed k of 2..=5 (a small eval: 60 active-views per mode).
#[test]
fn the_shipped_candidate_policies_beat_random_and_max_azim_at_a_fixed_k() {
    let s = Scratch::new("candidates");
    for mode in ["s", "m"] {
        let policy = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("models/pose-drl-{mode}-candidates.safetensors"));
        let json = s.path(&format!("eval-{mode}.json"));
        success(
            active_pose()
                .args(["eval", "--mode", mode, "--seeds", "1", "--scenes", "2"])
                .args(["--sequences", "1", "--policy"])
                .arg(&policy)
                .arg("--json")
                .arg(&json),
        );
        let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let curve = report["curve"].as_array().unwrap();
        for p in curve
            .iter()
            .filter(|p| (2..=5).contains(&p["k"].as_u64().unwrap()))
        {
            let agent = p["agent_mm"].as_f64().unwrap();
            let random = p["random_mm"].as_f64().unwrap();
            let max_azim = p["max_azim_mm"].as_f64().unwrap();
            assert!(agent < 0.9 * random, "{mode}: {p}");
            assert!(agent < 0.97 * max_azim, "{mode}: {p}");
        }
        assert_eq!(
            curve
                .iter()
                .filter(|p| (2..=5).contains(&p["k"].as_u64().unwrap()))
                .count(),
            4
        );
    }
}
