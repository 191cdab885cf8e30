//! End-to-end tests of the `active-pose` binary's commands: `--help` works for every
//! subcommand; `rig`, `world stats`, `world probe`, `panoptic bodies`, `train` and
//! `eval` print what they promise on good input (`policy-step`:
//! `tests/cli_policy_step.rs`).
//!
//! Each test runs the real binary in its own scratch directory (the helpers are in
//! `tests/common/cli.rs`). The bad input files are in `tests/cli_input_errors.rs`.

#[path = "common/cli.rs"]
mod cli;

use cli::{
    Scratch, TINY_EVAL_S, active_pose, assert_mentions, bodies_fixture_dir, calibration_fixture,
    eval_failure, failure, run, shown, success, tiny_policy,
};
use serde_json::Value;
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------
// Help.
// ---------------------------------------------------------------------------------

#[test]
fn help_works_for_the_top_level_and_every_subcommand() {
    for (args, usage) in [
        (&[][..], "Usage: active-pose <COMMAND>"),
        (&["rig"][..], "Usage: active-pose rig [OPTIONS] [PATH]"),
        (&["panoptic"][..], "Usage: active-pose panoptic <COMMAND>"),
        (
            &["panoptic", "bodies"][..],
            "Usage: active-pose panoptic bodies [OPTIONS] <PATH>",
        ),
        (&["world"][..], "Usage: active-pose world <COMMAND>"),
        (
            &["world", "stats"][..],
            "Usage: active-pose world stats [OPTIONS]",
        ),
        (
            &["world", "probe"][..],
            "Usage: active-pose world probe [OPTIONS] --mode <MODE>",
        ),
        (&["soak"][..], "Usage: active-pose soak [OPTIONS]"),
        (&["tune"][..], "Usage: active-pose tune <COMMAND>"),
        (
            &["tune", "front"][..],
            "Usage: active-pose tune front [OPTIONS]",
        ),
    ] {
        let out = run(active_pose().args(args).arg("--help"));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{args:?} --help: {}", out.status);
        assert!(stdout.contains(usage), "{args:?} --help:\n{stdout}");
        assert!(stdout.contains("--help"), "{args:?} --help:\n{stdout}");
    }
}

#[test]
fn world_stats_help_lists_the_scenes() {
    let stdout = success(active_pose().args(["world", "stats", "--help"]));
    assert_mentions(
        &stdout,
        &["pose", "ultimatum", "mafia", "--calibration", "--config"],
    );
}

// ---------------------------------------------------------------------------------
// `rig`, `world stats` and `panoptic bodies`.
// ---------------------------------------------------------------------------------

#[test]
fn rig_table_on_the_real_calibration_lists_31_hd_cameras() {
    let stdout = success(active_pose().arg("rig").arg(calibration_fixture()));
    let first = stdout.lines().next().unwrap_or_default();
    assert!(
        first.starts_with("rig: 31 \"hd\" cameras from ")
            && first.contains("calibration_160906_band1.json"),
        "{stdout}"
    );
    let rows = stdout
        .lines()
        .filter(|l| l.starts_with("00_") && l.contains(" 0/"))
        .count();
    assert_eq!(rows, 31, "{stdout}");
}

#[test]
fn rig_json_on_the_real_calibration_has_31_distinct_hd_cameras() {
    let stdout = success(
        active_pose()
            .args(["rig", "--json"])
            .arg(calibration_fixture()),
    );
    let v: Value = serde_json::from_str(&stdout).expect("rig --json is not JSON");
    let cameras = v["cameras"].as_array().expect("no `cameras` list");
    assert_eq!(cameras.len(), 31);
    assert_eq!(v["camera_count"], 31);
    let mut names: Vec<&str> = cameras
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    names.sort_unstable();
    names.dedup();
    let expected: Vec<String> = (0..31).map(|n| format!("00_{n:02}")).collect();
    assert_eq!(names, expected);
}

/// `world stats --scene pose --seed 0 --instants 2 --draws 3 --json --svg <svg>`.
fn pose_stats_json(svg: &Path, extra: &[&std::ffi::OsStr]) -> String {
    success(
        active_pose()
            .args(["world", "stats", "--scene", "pose", "--seed", "0"])
            .args(["--instants", "2", "--draws", "3", "--json", "--svg"])
            .arg(svg)
            .args(extra),
    )
}

#[test]
fn world_stats_json_has_a_31_point_curve_and_writes_the_svg() {
    let scratch = Scratch::new("stats_json");
    let svg = scratch.path("plots/p.svg");
    let stdout = pose_stats_json(&svg, &[]);
    let v: Value = serde_json::from_str(&stdout).expect("world stats --json is not JSON");
    let curve = v["curve"].as_array().expect("no `curve` list");
    assert_eq!(curve.len(), 31);
    let ks: Vec<u64> = curve.iter().map(|p| p["k"].as_u64().unwrap()).collect();
    assert_eq!(ks, (1..=31).collect::<Vec<_>>());
    for p in curve {
        for key in ["random_mm", "sorted_mm"] {
            let mm = p[key].as_f64().unwrap_or(f64::NAN);
            assert!(mm.is_finite() && mm > 0.0, "{key} of {p}");
        }
    }
    assert_eq!(v["cameras"], 31);
    let plot = std::fs::read_to_string(&svg).expect("the SVG was not written");
    assert!(plot.starts_with("<svg"), "{}", &plot[..plot.len().min(200)]);
}

#[test]
fn world_stats_json_is_deterministic() {
    let scratch = Scratch::new("stats_deterministic");
    let first = pose_stats_json(&scratch.path("a.svg"), &[]);
    let second = pose_stats_json(&scratch.path("b.svg"), &[]);
    assert_eq!(first, second);
    assert_eq!(
        std::fs::read(scratch.path("a.svg")).unwrap(),
        std::fs::read(scratch.path("b.svg")).unwrap()
    );
}

#[test]
fn shipped_world_config_gives_the_same_stats_as_the_defaults() {
    let scratch = Scratch::new("stats_shipped_config");
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/world.toml");
    let defaults = pose_stats_json(&scratch.path("a.svg"), &[]);
    let shipped = pose_stats_json(
        &scratch.path("b.svg"),
        &["--config".as_ref(), config.as_os_str()],
    );
    assert_eq!(defaults, shipped);
}

#[test]
fn world_stats_on_the_real_calibration_runs_the_ultimatum_scene() {
    let scratch = Scratch::new("stats_calibration");
    let svg = scratch.path("u.svg");
    let stdout = success(
        active_pose()
            .args(["world", "stats", "--scene", "ultimatum"])
            .args(["--instants", "1", "--draws", "2"])
            .arg("--calibration")
            .arg(calibration_fixture())
            .arg("--svg")
            .arg(&svg),
    );
    let first = stdout.lines().next().unwrap_or_default();
    assert!(
        first.starts_with("scene ultimatum #0") && first.contains("31 cameras"),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("plot: {}", shown(&svg))),
        "{stdout}"
    );
    let plot = std::fs::read_to_string(&svg).expect("the SVG was not written");
    assert!(plot.starts_with("<svg"));
}

#[test]
fn world_probe_writes_its_figures_as_json_and_the_plot() {
    let scratch = Scratch::new("world_probe");
    let json = scratch.path("res/probe.json");
    let svg = scratch.path("plots/probe.svg");
    let stdout = success(
        active_pose()
            .args(["world", "probe", "--mode", "s", "--scenes", "1"])
            .args([
                "--train-scenes",
                "1",
                "--active-views",
                "2",
                "--epochs",
                "1",
            ])
            .args(["--threads", "2", "--json"])
            .arg(&json)
            .arg("--svg")
            .arg(&svg),
    );
    assert_mentions(
        &stdout,
        &["R^2", "Random", "Max-Azim", "Oracle", "probe/random"],
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap())
        .expect("world probe --json is not JSON");
    assert_eq!(v["mode"], "s");
    // The state vector, the pooled feature map, one candidate camera's encoding.
    assert_eq!(v["input_len"], 362 + 456 + 18);
    assert_eq!(
        (v["geometry"].as_bool(), v["view_canvases"].as_bool()),
        (Some(false), Some(false))
    );
    assert_eq!(v["test"]["sequences"], 3);
    assert!(v["test_r2"].is_number() && v["train_r2"].is_number(), "{v}");
    let points = v["selectors"].as_array().expect("no `selectors` list");
    let ks: Vec<u64> = points.iter().map(|p| p["k"].as_u64().unwrap()).collect();
    assert_eq!(ks, [2, 3, 4, 5, 6]);
    for p in points {
        for selector in ["probe", "random", "max_azim", "oracle"] {
            let cells = p[selector]["cells"].as_array().expect("no cells");
            assert_eq!(cells.len(), 5, "{selector} at {p}");
            for c in cells {
                let mm = c["error_mm"].as_f64().unwrap_or(f64::NAN);
                assert!(mm.is_finite() && mm > 0.0, "{selector}: {c}");
            }
        }
    }
    let plot = std::fs::read_to_string(&svg).expect("the SVG was not written");
    assert!(plot.starts_with("<svg"));
}

#[test]
fn panoptic_bodies_text_summary_of_the_real_sequence() {
    let stdout = success(
        active_pose()
            .args(["panoptic", "bodies"])
            .arg(bodies_fixture_dir()),
    );
    assert_mentions(
        &stdout,
        &[
            "frames: 20 (frame 168 to 187), 0 without people",
            "people: 3",
        ],
    );
}

// ---------------------------------------------------------------------------------
// Training and evaluation.
// ---------------------------------------------------------------------------------

#[test]
fn train_writes_a_policy_that_eval_scores_against_every_baseline() {
    let s = Scratch::new("train-eval");
    let policy = tiny_policy(&s, "s");
    let json = s.path("eval.json");
    let text = success(
        active_pose()
            .args(TINY_EVAL_S)
            .args(["--no-curve", "--policy"])
            .arg(&policy)
            .arg("--json")
            .arg(&json),
    );
    for row in [
        "Pose-DRL-S auto",
        "Pose-DRL-S fixed",
        "Rand-S",
        "Max-Azim-S",
        "Front-S",
        "Front-S auto",
        "Oracle-S",
        "All-cameras-S",
    ] {
        assert!(text.contains(row), "no {row} row in:\n{text}");
    }
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["rows"].as_array().unwrap().len(), 8);
    // The wrong mode is refused by name.
    let err = eval_failure("m", &policy);
    assert_mentions(
        &err,
        &[&shown(&policy), "S-mode policy", "--mode asks for M"],
    );
}

/// `eval --vehicle ... --clock ...` on the shipped S policy, tiny: its report.
fn flown_eval(s: &Scratch, tag: &str, flight: &[&str]) -> Value {
    let policy = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let json = s.path(&format!("{tag}.json"));
    let text = success(
        active_pose()
            .args(TINY_EVAL_S)
            .args(["--no-curve", "--policy"])
            .arg(&policy)
            .args(flight)
            .arg("--json")
            .arg(&json),
    );
    if !flight.is_empty() {
        assert!(
            text.contains("travel") && text.contains("flight time"),
            "{text}"
        );
    }
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

/// The `all` cell of a row.
fn all_cell<'a>(report: &'a Value, model: &str) -> &'a Value {
    let rows = report["rows"].as_array().unwrap();
    let row = rows.iter().find(|r| r["model"] == model).unwrap();
    &row["cells"][4]
}

#[test]
fn eval_flies_the_camera_and_compares_the_baselines_at_the_agents_flight_time() {
    let s = Scratch::new("eval-flight");
    let teleport = flown_eval(&s, "teleport", &[]);
    let frozen = flown_eval(&s, "frozen", &["--vehicle", "gimbal"]);
    let drone = flown_eval(&s, "drone", &["--vehicle", "drone", "--clock", "real-time"]);
    // In a time-freeze the flight changes nothing but the travel.
    for model in ["Pose-DRL-S auto", "Rand-S", "Oracle-S"] {
        let (t, f) = (all_cell(&teleport, model), all_cell(&frozen, model));
        assert_eq!(t["error_mm"], f["error_mm"], "{model}");
        assert_eq!(t["travel_s"], 0.0, "{model}");
    }
    let k = teleport["k"].as_u64().unwrap();
    for r in [&frozen, &drone] {
        let rand = all_cell(r, "Rand-S")["travel_s"].as_f64().unwrap();
        assert!(k == 1 || rand > 0.2, "{rand} s at k = {k}");
        let equal = r["equal_time"].as_array().unwrap();
        assert_eq!(equal.len(), 4, "{r}");
        let agent = all_cell(r, "Pose-DRL-S auto")["travel_s"].as_f64().unwrap();
        for e in equal {
            assert_eq!(e["travel_s"].as_f64().unwrap(), agent, "{e}");
            let [lo, hi] = [&e["bracket"][0], &e["bracket"][1]];
            let (t_lo, t_hi) = (lo[1].as_f64().unwrap(), hi[1].as_f64().unwrap());
            assert!(
                e["beyond_most_views"] == true || (t_lo <= agent && agent <= t_hi),
                "{e}"
            );
        }
    }
    // The drone is slower than the gimbal (its angle rates are capped by its speed).
    let per_view = |r: &Value| {
        let c = all_cell(r, "Max-Azim-S");
        c["travel_s"].as_f64().unwrap() / (c["views"].as_f64().unwrap() - 1.0).max(1.0)
    };
    assert!(per_view(&drone) > per_view(&frozen), "{drone}");
    assert_eq!(drone["config"]["env"]["flight"]["clock"], "real-time");
    // Inputs that cannot fly are refused by name.
    let policy = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let refused = |extra: &[&str]| {
        failure(
            active_pose()
                .args(TINY_EVAL_S)
                .arg("--policy")
                .arg(&policy)
                .args(extra),
        )
    };
    let err = refused(&["--clock", "real-time"]);
    assert_mentions(&err, &["--clock real-time", "--vehicle"]);
    let gimbal_toml = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gimbal.toml");
    let err = refused(&[
        "--vehicle",
        "drone",
        "--config",
        gimbal_toml.to_str().unwrap(),
    ]);
    assert_mentions(
        &err,
        &["[motion] vehicle = \"gimbal\"", "--vehicle is drone"],
    );
    let err = refused(&["--baseline", "max-azim"]);
    assert_mentions(&err, &["--baseline", "--scene"]);
}

#[test]
fn train_bench_reports_throughput_against_the_fma_peak() {
    let text = success(active_pose().args([
        "train",
        "--mode",
        "m",
        "--episodes",
        "5",
        "--bench",
        "--json",
    ]));
    let v: Value = serde_json::from_str(text.trim()).unwrap();
    for key in [
        "decisions_per_s",
        "episodes_per_s",
        "gflop_s",
        "mflop_per_decision",
    ] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key} in {v}");
    }
    assert_eq!(v["totals"]["updates"], 1, "{v}");
    assert_eq!(v["totals"]["sequences"], 5, "{v}");
    // A bench writes nothing, so it takes no --out.
    let err = failure(active_pose().args(["train", "--mode", "m", "--bench", "--out", "x"]));
    assert!(err.contains("--out"), "{err}");
}

/// Training, the offline twin and store export run on a user's rig: the real file's
/// 480 VGA cameras for training and `eval`, its HD cameras for the store, whose
/// calibration is that file.
#[test]
fn train_eval_and_store_export_take_a_calibration_file() {
    let text = success(
        active_pose()
            .args([
                "train",
                "--mode",
                "s",
                "--episodes",
                "2",
                "--bench",
                "--json",
            ])
            .arg("--calibration")
            .arg(calibration_fixture())
            .args(["--type", "vga"]),
    );
    let v: Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["totals"]["updates"], 1, "{v}");
    assert!(
        v["decisions_per_s"].as_f64().is_some_and(|x| x > 0.0),
        "{v}"
    );
    // The offline twin flies the same rig: views of cameras past the 31 HD ones.
    let text = success(
        active_pose()
            .args([
                "eval",
                "--policy",
                "models/pose-drl-m.safetensors",
                "--mode",
                "m",
            ])
            .args(["--scene", "pose", "--active-views", "1", "--calibration"])
            .arg(calibration_fixture())
            .args(["--type", "vga"]),
    );
    assert!(text.contains("summary: 1 active-views"), "{text}");
    let err = failure(
        active_pose()
            .args(["train", "--mode", "s", "--episodes", "2", "--bench"])
            .args(["--calibration", "no/such/calibration.json"]),
    );
    assert!(err.contains("no/such/calibration.json"), "{err}");
    let scratch = Scratch::new("store_calibration");
    let out = scratch.path("seq");
    success(
        active_pose()
            .args(["store", "export", "--scene", "pose", "--frames", "1"])
            .arg("--calibration")
            .arg(calibration_fixture())
            .arg("--out")
            .arg(&out),
    );
    assert_eq!(
        std::fs::read(out.join("calibration_synthetic.json")).unwrap(),
        std::fs::read(calibration_fixture()).unwrap()
    );
}

#[test]
fn the_shipped_policies_load_and_run() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    for mode in ["s", "m"] {
        let policy = root.join(format!("pose-drl-{mode}.safetensors"));
        let text = success(
            active_pose()
                .args([
                    "eval",
                    "--mode",
                    mode,
                    "--seeds",
                    "1",
                    "--scenes",
                    "1",
                    "--sequences",
                    "1",
                ])
                .args(["--no-curve", "--policy"])
                .arg(&policy),
        );
        assert!(text.contains("Oracle"), "{text}");
    }
}

#[test]
fn commands_that_write_files_work_from_an_empty_directory() {
    let s = Scratch::new("empty-cwd");
    let policy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let in_empty = |args: &[&str]| {
        let mut cmd = active_pose();
        cmd.current_dir(s.path("")).args(args);
        success(&mut cmd)
    };
    // Default output folders (out/...) and nested ones that do not exist yet.
    let mut eval = TINY_EVAL_S.to_vec();
    eval.extend([
        "--json",
        "res/a/e.json",
        "--policy",
        policy.to_str().unwrap(),
    ]);
    in_empty(&eval);
    in_empty(&[
        "world",
        "stats",
        "--scene",
        "pose",
        "--instants",
        "1",
        "--draws",
        "2",
    ]);
    in_empty(&[
        "store", "export", "--scene", "pose", "--frames", "1", "--out", "st/x",
    ]);
    let mut scene = vec![
        "eval",
        "--mode",
        "s",
        "--scene",
        "pose",
        "--active-views",
        "1",
    ];
    scene.extend([
        "--json",
        "res/b/scene.json",
        "--policy",
        policy.to_str().unwrap(),
    ]);
    in_empty(&scene);
    in_empty(&[
        "train",
        "--mode",
        "s",
        "--episodes",
        "4",
        "--val-every",
        "1",
        "--val-sequences",
        "1",
        "--out",
        "w/t/p.safetensors",
    ]);
    for f in [
        "res/a/e.json",
        "out/eval/views.svg",
        "out/world/stats.svg",
        "st/x/active_pose_store/store.toml",
        "res/b/scene.json",
        "w/t/p.safetensors",
    ] {
        assert!(s.path(f).is_file(), "{f} not written");
    }
}

#[test]
fn a_plot_that_cannot_be_drawn_does_not_lose_the_results() {
    let s = Scratch::new("blocked-plot");
    // A file where the plot's folder would go.
    s.write("blocked", "");
    let policy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let mut cmd = active_pose();
    cmd.current_dir(s.path(""))
        .args(TINY_EVAL_S)
        .args(["--svg", "blocked/views.svg", "--json", "e.json", "--policy"])
        .arg(&policy);
    let out = run(&mut cmd);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("blocked/views.svg"),
        "the warning names the plot: {err}"
    );
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(s.path("e.json")).unwrap()).unwrap();
    assert_eq!(report["rows"].as_array().unwrap().len(), 8);
}

#[test]
fn tune_front_writes_thresholds_that_eval_uses_for_the_front_auto_row() {
    let s = Scratch::new("tune-front");
    let out = s.path("thresholds/front-auto.toml");
    let json = s.path("tune.json");
    let tiny = ["--seeds", "1", "--scenes", "1", "--sequences", "1"];
    let text = success(
        active_pose()
            .args([
                "tune", "front", "--mode", "s", "--budget", "2", "--step", "0.5",
            ])
            .args(tiny)
            .arg("--out")
            .arg(&out)
            .arg("--json")
            .arg(&json),
    );
    assert_mentions(
        &text,
        &["budget: 2.00 views", "<- chosen", "chosen: threshold"],
    );
    let reports: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let points = reports[0]["points"].as_array().unwrap();
    assert_eq!(points.len(), 3, "thresholds 0, 0.5, 1");
    let chosen = reports[0]["chosen"]["threshold"].as_f64().unwrap();
    let written = std::fs::read_to_string(&out).unwrap();
    assert_mentions(
        &written,
        &[
            "[s]",
            "[m]",
            &format!("threshold = {chosen:?}"),
            "command = \"active-pose tune front --mode s --budget 2",
            "split = \"val\"",
        ],
    );
    // eval's Front auto row stops at the file's threshold.
    let policy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let eval = success(
        active_pose()
            .args(TINY_EVAL_S)
            .args(["--no-curve", "--front-thresholds"])
            .arg(&out)
            .arg("--policy")
            .arg(&policy),
    );
    assert_mentions(
        &eval,
        &[
            "Front-S auto",
            &format!("Front auto stops at mean view confidence >= {chosen:.3}"),
        ],
    );
    // Never on the test split; a broken thresholds file is named.
    let err = cli::failure(active_pose().args(["tune", "front", "--mode", "s", "--split", "test"]));
    assert_mentions(&err, &["--split test", "never on the test split"]);
    let bad = s.write("bad.toml", &written.replacen("[m]", "[m]\nbogus = 1", 1));
    let err = cli::failure(
        active_pose()
            .args(TINY_EVAL_S)
            .args(["--no-curve", "--front-thresholds"])
            .arg(&bad)
            .arg("--policy")
            .arg(&policy),
    );
    assert_mentions(&err, &[&shown(&bad), "bogus"]);
}

#[test]
fn eval_on_a_calibration_file_runs_on_its_rig() {
    let policy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let eval = |extra: &[&std::ffi::OsStr]| {
        success(
            active_pose()
                .args(TINY_EVAL_S)
                .args(["--no-curve", "--threads", "2", "--policy"])
                .arg(&policy)
                .args(extra),
        )
    };
    let fixture = calibration_fixture();
    let own = eval(&[
        "--calibration".as_ref(),
        fixture.as_os_str(),
        "--type".as_ref(),
        "hd".as_ref(),
    ]);
    assert_mentions(&own, &["rig: 31 \"hd\" cameras from", &shown(&fixture)]);
    // The fixture is the sequence the built-in rig comes from: the same table.
    let table = |text: &str| {
        text.lines()
            .skip_while(|l| !l.starts_with("model"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(table(&own), table(&eval(&[])));
    // A camera type the file does not have is named with the types it has.
    let err = cli::failure(
        active_pose()
            .args(TINY_EVAL_S)
            .arg("--policy")
            .arg(&policy)
            .arg("--calibration")
            .arg(&fixture)
            .args(["--type", "thermal"]),
    );
    assert_mentions(&err, &[&shown(&fixture), "\"thermal\"", "hd (31)"]);
}
