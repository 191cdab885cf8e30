//! Hardware-in-the-loop: `active-pose demo` as a new user runs it. The controller and
//! firmware-sim run as separate processes on loopback (MAVLink over UDP, observations
//! over iceoryx2) with a scaled clock; the report and the simulator's record must show
//! a clean run.

mod common;

use std::path::PathBuf;
use std::process::Command;

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ap-demo-hil-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs `active-pose demo --json --out <out> <args>` with a scaled clock and returns its
/// report; fails the test with the demo's stderr if it failed.
fn run_demo(out: &std::path::Path, args: &[&str]) -> serde_json::Value {
    // The demo runs the firmware-sim next to active-pose; make sure it is built.
    let sim = common::sim_binary();
    assert!(sim.is_file(), "{}", sim.display());
    let o = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .arg("demo")
        .args(args)
        .args(["--time-scale", "3", "--json", "--out"])
        .arg(out)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env_remove("RUST_LOG")
        .output()
        .expect("running active-pose demo");
    assert!(
        o.status.success(),
        "demo {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("demo --json prints the report")
}

#[test]
fn gimbal_demo_takes_control_flies_within_limits_and_scores_every_active_view() {
    let out = out_dir("gimbal");
    let report = run_demo(
        &out,
        &[
            "--mode",
            "gimbal",
            "--scene",
            "ultimatum",
            "--seed",
            "1",
            "--active-views",
            "3",
            "--policy",
            "max-azim",
        ],
    );
    let c = &report["counters"];
    assert_eq!(c["active_views"], 3, "{c}");
    assert_eq!(
        report["weights"],
        serde_json::Value::Null,
        "a baseline flies no weights"
    );
    // At time scale 3 a period is 3.3 ms of real time: printed, not asserted (a stolen
    // vCPU charged to the loop thread would count as its own work; tests/replay_hil.rs
    // asserts at time scale 1).
    common::print_deadlines(&report);
    assert_eq!(c["invalid_observations"], 0);
    assert_eq!(
        c["free_camera_views"], 0,
        "every view must come from a frame at a settled target"
    );
    assert!(
        c["frames_in_motion"].as_u64().unwrap() > 0,
        "frames captured in motion are seen and ignored"
    );
    assert_eq!(report["setpoints_refused"], 0);
    // End to end: nearly every cycle that took a frame in had its setpoint matched with
    // the simulator's read of it, and the stages add up in order.
    let e2e = report["end_to_end_table"].as_array().unwrap();
    let taken = e2e[1]["count"].as_u64().unwrap();
    let matched = report["end_to_end_matched"].as_u64().unwrap();
    assert!(
        taken > 100 && matched * 10 >= taken * 9,
        "{matched} of {taken}"
    );
    let p50 = |k: usize| e2e[k]["p50_us"].as_f64().unwrap();
    assert!(
        p50(8) >= p50(0) && p50(1) >= p50(2) && p50(1) >= p50(3) && p50(4) >= p50(6),
        "{e2e:?}"
    );
    let views = report["active_views"].as_array().unwrap();
    assert_eq!(views.len(), 3);
    for (k, v) in views.iter().enumerate() {
        assert_eq!(
            v["frame"], k as u64,
            "time-freeze: one scene instant per active-view"
        );
        assert_eq!(v["views"], 4);
        let e = v["score"]["error_mm"]
            .as_f64()
            .expect("every active-view is scored");
        assert!(e > 0.0 && e < 300.0, "active-view {k}: {e} mm");
    }
    // The simulator saw every setpoint within its limits.
    let sim = report["simulator"].as_str().unwrap();
    assert!(sim.contains(" 0 violations"), "{sim}");
    assert!(sim.contains("3 time-freezes"), "{sim}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sim-record.json")).unwrap())
            .unwrap();
    let text = record.to_string();
    assert!(text.contains("setpoint"), "the record lists the setpoints");
    for f in ["report.json", "path.svg", "error.svg", "latency.svg"] {
        let body = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(!body.is_empty(), "{f} is empty");
    }
    // No shared memory of the run is left behind: none of its services still exists.
    let prefix = report["prefix"].as_str().unwrap().to_string();
    let left = common::services_with_prefix(&prefix);
    assert!(left.is_empty(), "stale services after the demo: {left:?}");
    // And no simulator process outlives it.
    let procs = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(Result::ok)
        .filter_map(|e| std::fs::read_to_string(e.path().join("cmdline")).ok())
        .filter(|c| c.contains(&prefix))
        .count();
    assert_eq!(procs, 0, "a process with the run's prefix is still alive");
    std::fs::remove_dir_all(&out).unwrap();
}

/// The drone demo runs the default policy: the shipped multi-target Pose-DRL agent.
#[test]
fn drone_demo_flies_the_shipped_policy_in_offboard_within_the_geofence() {
    let out = out_dir("drone");
    let report = run_demo(
        &out,
        &[
            "--mode",
            "drone",
            "--scene",
            "pose",
            "--seed",
            "2",
            "--active-views",
            "2",
        ],
    );
    assert_eq!(report["counters"]["active_views"], 2);
    assert_eq!(
        report["weights"], "models/pose-drl-m-travel.safetensors",
        "time-freeze: the policy trained in time-freeze"
    );
    // At time scale 3 a period is 3.3 ms of real time: printed, not asserted (a stolen
    // vCPU charged to the loop thread would count as its own work; tests/replay_hil.rs
    // asserts at time scale 1).
    common::print_deadlines(&report);
    assert_eq!(
        report["setpoints_refused"], 0,
        "every setpoint passed the geofence and speed checks"
    );
    let sim_line = report["simulator"].as_str().unwrap();
    assert!(sim_line.contains(" 0 violations"), "{sim_line}");
    assert_eq!(report["policy"], "pose-drl");
    for v in report["active_views"].as_array().unwrap() {
        let e = v["score"]["error_mm"].as_f64().expect("scored");
        assert!(e > 0.0 && e < 300.0, "{e}");
        let n = v["views"].as_u64().unwrap();
        assert!((1..=10).contains(&n), "{n} views");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

/// In real time the people move while the camera flies: every active-view of the
/// default policy is still scored, against the truth at its last view, for both
/// vehicles.
#[test]
fn real_time_demo_scores_every_active_view_of_the_default_policy_on_both_vehicles() {
    for mode in ["gimbal", "drone"] {
        let out = out_dir(&format!("real-time-{mode}"));
        let report = run_demo(
            &out,
            &[
                "--mode",
                mode,
                "--clock",
                "real-time",
                "--scene",
                "mafia",
                "--active-views",
                "2",
            ],
        );
        assert_eq!(report["policy"], "pose-drl", "{mode}");
        assert_eq!(
            report["weights"], "models/pose-drl-m-realtime.safetensors",
            "{mode}: the policy trained in real time"
        );
        assert_eq!(report["counters"]["active_views"], 2, "{mode}");
        let views = report["active_views"].as_array().unwrap();
        assert_eq!(views.len(), 2, "{mode}");
        let mut last = 0;
        for v in views {
            let e = v["score"]["error_mm"]
                .as_f64()
                .unwrap_or_else(|| panic!("{mode}: every active-view is scored: {v}"));
            assert!(e > 0.0 && e < 400.0, "{mode}: {e} mm");
            // Scored at its last view: later than the previous active-view's.
            let frame = v["frame"].as_u64().unwrap();
            assert!(frame > last, "{mode}: frame {frame} after {last}");
            last = frame;
        }
        std::fs::remove_dir_all(&out).unwrap();
    }
}

/// `bench`: the loop against firmware-sim for a number of cycles, then the isolated
/// stages; the report has a row per stage with ordered percentiles.
#[test]
fn bench_reports_every_stage_against_its_budget() {
    assert!(common::sim_binary().is_file());
    let out = out_dir("bench");
    let json = out.join("bench.json");
    std::fs::create_dir_all(&out).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .args([
            "bench",
            "--cycles",
            "300",
            "--iterations",
            "20",
            "--time-scale",
            "2",
        ])
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .arg(&json)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(r["cycles"].as_u64().unwrap() >= 300);
    let names: Vec<&str> = r["loop_stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "telemetry",
            "observation",
            "decision",
            "trajectory",
            "setpoint",
            "publish",
            "cycle",
            "wakeup",
            "policy compute",
            "decision wait"
        ]
    );
    for s in r["loop_stages"]
        .as_array()
        .unwrap()
        .iter()
        .chain(r["isolated"].as_array().unwrap())
    {
        // How many decisions 300 cycles see depends on the machine's speed (a loaded
        // host slows the flight to each view): the policy rows may be empty, printed.
        let per_decision =
            ["policy compute", "decision wait"].contains(&s["stage"].as_str().unwrap());
        if per_decision && s["count"].as_u64() == Some(0) {
            eprintln!("no decision in the run: {s}");
            continue;
        }
        let q: Vec<f64> = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"]
            .iter()
            .map(|k| s[k].as_f64().unwrap_or_else(|| panic!("{k}: {s}")))
            .collect();
        assert!(q.windows(2).all(|w| w[0] <= w[1]), "{s}");
        assert!(s["count"].as_u64().unwrap() > 0, "{s}");
    }
    assert_eq!(r["isolated"].as_array().unwrap().len(), 6);
    assert!(
        std::fs::read_to_string(out.join("latency.svg"))
            .unwrap()
            .contains("<svg")
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn demo_on_a_calibration_file_flies_front_auto_over_its_rig() {
    let calibration = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/panoptic/160906_band1/calibration_160906_band1.json");
    // The HD cameras (the built-in rig's), and a second real rig: the 480 VGA ones.
    for (camera_type, cameras) in [("hd", 31), ("vga", 480)] {
        let out = out_dir(&format!("calibration-{camera_type}"));
        let report = run_demo(
            &out,
            &[
                "--scene",
                "pose",
                "--active-views",
                "2",
                "--policy",
                "front-auto",
                "--calibration",
                calibration.to_str().unwrap(),
                "--type",
                camera_type,
            ],
        );
        let c = &report["counters"];
        assert_eq!(c["active_views"], 2, "{camera_type}: {c}");
        assert_eq!(c["invalid_observations"], 0);
        assert_eq!(report["policy"], "front-auto");
        let mut highest = 0;
        for a in report["active_views"].as_array().unwrap() {
            let flown = a["cameras"].as_array().unwrap();
            assert!((1..=10).contains(&flown.len()), "{a}");
            assert!(a["score"]["error_mm"].as_f64().is_some(), "scored: {a}");
            highest = highest.max(flown.iter().filter_map(|c| c.as_u64()).max().unwrap_or(0));
        }
        assert!(highest < cameras, "{camera_type}: camera {highest}");
        if camera_type == "vga" {
            assert!(
                highest >= 31,
                "a VGA rig has more than 31 cameras: {highest}"
            );
        }
        std::fs::remove_dir_all(&out).unwrap();
    }
}

/// The people follow the vendored real Panoptic skeletons (20 frames of 160906_band1,
/// three people, joints missing in most frames): firmware-sim plays them, the
/// controller flies, and every active-view is scored against the recorded people.
#[test]
fn demo_with_real_skeletons_flies_and_scores_the_recorded_people() {
    let out = out_dir("skeletons");
    let dir = "tests/fixtures/panoptic/160906_band1/hdPose3d_stage1_coco19";
    let report = run_demo(
        &out,
        &[
            "--skeletons",
            dir,
            "--active-views",
            "3",
            "--policy",
            "max-azim",
        ],
    );
    let s = &report["skeletons"];
    assert_eq!(s["frames"], 20, "{s}");
    assert_eq!(s["people"].as_array().map(Vec::len), Some(3), "{s}");
    assert!(s["filled_joints"].as_u64().unwrap() > 0, "{s}");
    let c = &report["counters"];
    assert_eq!(c["active_views"], 3, "{c}");
    assert_eq!(c["invalid_observations"], 0);
    assert_eq!(report["setpoints_refused"], 0);
    for v in report["active_views"].as_array().unwrap() {
        let score = &v["score"];
        assert_eq!(score["people"], 3, "everyone recorded is scored: {v}");
        let e = score["error_mm"].as_f64().expect("scored");
        assert!(e > 0.0 && e < 300.0, "{v}");
    }
    let sim = report["simulator"].as_str().unwrap();
    assert!(sim.contains(" 0 violations"), "{sim}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// `demo --compare` flies the same scene with the agent and every baseline, the
/// fixed-k ones at the agent's views rounded up, and keeps each session's outputs.
#[test]
fn demo_compare_flies_every_policy_on_the_same_scene() {
    let out = out_dir("compare");
    let report = run_demo(
        &out,
        &["--compare", "--scene", "pose", "--active-views", "1"],
    );
    let rows = report["rows"].as_array().unwrap();
    let policies: Vec<&str> = rows.iter().map(|r| r["policy"].as_str().unwrap()).collect();
    assert_eq!(
        policies,
        ["pose-drl", "random", "max-azim", "front", "front-auto"]
    );
    let agent_views = rows[0]["views"].as_f64().unwrap();
    let k = report["k"].as_u64().unwrap();
    assert_eq!(k, (agent_views - 1e-9).ceil() as u64, "{report}");
    for r in rows {
        assert_eq!(r["scored"], 1, "{r}");
        assert!(r["error_mm"].as_f64().unwrap() > 0.0, "{r}");
        if ["random", "max-azim", "front"].contains(&r["policy"].as_str().unwrap()) {
            assert_eq!(r["k"], k, "{r}");
            assert_eq!(r["views"].as_f64().unwrap(), k as f64, "{r}");
        }
        let own = out.join(r["policy"].as_str().unwrap()).join("report.json");
        assert!(own.is_file(), "{}", own.display());
    }
    assert!(out.join("compare.json").is_file());
    assert!(out.join("compare.svg").is_file());
    std::fs::remove_dir_all(&out).unwrap();
}
