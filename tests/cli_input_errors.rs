//! End-to-end tests of the `active-pose` binary on bad input files (calibration,
//! skeleton frames, world config, policy weights, `policy-step` inputs): each must make it exit with a
//! non-zero status, without a panic, and with one `error: ...` message on stderr that
//! names the file and the field or position that is wrong.
//!
//! Each test runs the real binary in its own scratch directory (the helpers are in
//! `tests/common/cli.rs`). The library-level checks of the same loaders live in
//! `tests/panoptic_fixtures.rs` and the unit tests; the commands' happy paths in
//! `tests/cli_commands.rs`.

#[path = "common/cli.rs"]
mod cli;

use cli::{
    Scratch, active_pose, assert_mentions, bodies_fixture_dir, calibration_fixture, eval_failure,
    failure, fixtures, shown, success, tiny_policy, write_npy,
};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The first skeleton frame of the fixture sequence.
const FIRST_FRAME: &str = "body3DScene_00000168.json";

fn read_fixture(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every command that reads a calibration file, run on `calibration`: `rig FILE`,
/// `world stats --calibration FILE --svg ...`, `eval --calibration FILE` and `demo
/// --calibration FILE`. All must fail cleanly, before writing anything. Returns their
/// stderr texts.
fn calibration_failures(scratch: &Scratch, calibration: &Path) -> [String; 4] {
    let rig = failure(active_pose().arg("rig").arg(calibration));
    let svg = scratch.path("s.svg");
    let stats = failure(
        active_pose()
            .args(["world", "stats", "--instants", "1", "--draws", "1"])
            .arg("--calibration")
            .arg(calibration)
            .arg("--svg")
            .arg(&svg),
    );
    assert!(!svg.exists(), "a plot was written from a bad calibration");
    let policy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let json = scratch.path("e.json");
    let eval = failure(
        active_pose()
            .args(["eval", "--mode", "s", "--seeds", "1", "--scenes", "1"])
            .args(["--sequences", "1", "--no-curve", "--policy"])
            .arg(&policy)
            .arg("--calibration")
            .arg(calibration)
            .arg("--json")
            .arg(&json),
    );
    assert!(
        !json.exists(),
        "an eval report was written from a bad calibration"
    );
    let out = scratch.path("demo");
    let demo = failure(
        active_pose()
            .args(["demo", "--active-views", "1", "--calibration"])
            .arg(calibration)
            .arg("--out")
            .arg(&out),
    );
    assert!(!out.exists(), "the demo started on a bad calibration");
    [rig, stats, eval, demo]
}

/// `world stats --config FILE` with small sampling; must fail cleanly without writing
/// the plot. Returns stderr.
fn config_failure(scratch: &Scratch, config: &Path) -> String {
    let svg = scratch.path("s.svg");
    let err = failure(
        active_pose()
            .args(["world", "stats", "--scene", "pose"])
            .args(["--instants", "1", "--draws", "1"])
            .arg("--config")
            .arg(config)
            .arg("--svg")
            .arg(&svg),
    );
    assert!(!svg.exists(), "a plot was written from a bad config");
    err
}

/// Replaces the single occurrence of `needle` in `text`; returns the new text and the
/// 1-based (line, column) where the replacement starts.
fn replace_once(text: &str, needle: &str, replacement: &str) -> (String, (usize, usize)) {
    assert_eq!(
        text.matches(needle).count(),
        1,
        "{needle:?} must occur exactly once in the fixture"
    );
    let at = text.find(needle).unwrap();
    let out = format!("{}{replacement}{}", &text[..at], &text[at + needle.len()..]);
    (out, position(text, at))
}

/// 1-based (line, column) of byte `at` (ASCII text).
fn position(text: &str, at: usize) -> (usize, usize) {
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let column = at - before.rfind('\n').map_or(0, |n| n + 1) + 1;
    (line, column)
}

/// The first half of `text` (cut on a character boundary) and the 1-based position of
/// its end, where a JSON parser reports the unexpected end of file.
fn first_half(text: &str) -> (String, (usize, usize)) {
    let mut cut = text.len() / 2;
    while !text.is_char_boundary(cut) {
        cut -= 1;
    }
    let half = &text[..cut];
    let line = half.matches('\n').count() + 1;
    let column = cut - half.rfind('\n').map_or(0, |n| n + 1);
    (half.to_string(), (line, column))
}

/// The fixture calibration parsed, and the index in `cameras` of the HD camera `name`.
fn calibration_with_camera(name: &str) -> (Value, usize) {
    let v: Value = serde_json::from_str(&read_fixture(&calibration_fixture())).unwrap();
    let i = v["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .position(|c| c["name"] == name && c["type"] == "hd")
        .unwrap_or_else(|| panic!("no hd camera {name} in the fixture"));
    (v, i)
}

/// Writes the fixture calibration with camera `name`'s `R` replaced by `r`; returns
/// the file and the camera's index.
fn calibration_with_r(scratch: &Scratch, name: &str, r: Value) -> (PathBuf, usize) {
    let (mut v, i) = calibration_with_camera(name);
    v["cameras"][i]["R"] = r;
    let text = serde_json::to_string_pretty(&v).unwrap();
    (scratch.write("calibration_bad.json", &text), i)
}

// ---------------------------------------------------------------------------------
// Calibration files: `rig FILE` and `world stats --calibration FILE`.
// ---------------------------------------------------------------------------------

#[test]
fn truncated_calibration_json_names_file_and_position() {
    let scratch = Scratch::new("truncated_calibration");
    let (half, (line, column)) = first_half(&read_fixture(&calibration_fixture()));
    let path = scratch.write("calibration_160906_band1.json", &half);
    let at = format!("{}:{line}:{column}: invalid JSON", shown(&path));
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(&err, &[&at, "EOF"]);
    }
}

#[test]
fn calibration_rotation_of_wrong_type_names_the_camera_field() {
    let scratch = Scratch::new("calibration_r_string");
    let (path, i) = calibration_with_r(&scratch, "00_03", Value::from("identity"));
    let field = format!("`cameras[{i}].R`");
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(
            &err,
            &[
                &shown(&path),
                &field,
                "camera \"00_03\"",
                "3x3",
                "\"identity\"",
            ],
        );
    }
}

#[test]
fn calibration_intrinsics_of_wrong_type_name_the_camera_field() {
    let scratch = Scratch::new("calibration_k_number");
    let (mut v, i) = calibration_with_camera("00_10");
    v["cameras"][i]["K"] = Value::from(1000.0);
    let path = scratch.write("calibration.json", &serde_json::to_string(&v).unwrap());
    let field = format!("`cameras[{i}].K`");
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(&err, &[&shown(&path), &field, "camera \"00_10\""]);
    }
}

#[test]
fn nan_in_calibration_intrinsics_names_file_and_position() {
    let scratch = Scratch::new("calibration_nan");
    let text = read_fixture(&calibration_fixture());
    // The first row of K of HD camera 00_03.
    let (bad, (line, column)) = replace_once(&text, "[1395.71,0,949.456]", "[NaN,0,949.456]");
    let path = scratch.write("calibration_nan.json", &bad);
    // The parser stops at the `N`, one past the row's `[`.
    let at = format!("{}:{line}:{}: invalid JSON", shown(&path), column + 1);
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(&err, &[&at]);
    }
}

#[test]
fn singular_rotation_names_the_camera_and_r() {
    let scratch = Scratch::new("calibration_r_zero");
    let zeros = serde_json::json!([[0, 0, 0], [0, 0, 0], [0, 0, 0]]);
    let (path, i) = calibration_with_r(&scratch, "00_03", zeros);
    let field = format!("`cameras[{i}].R`");
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(
            &err,
            &[&shown(&path), &field, "camera \"00_03\"", "not a rotation"],
        );
    }
}

#[test]
fn reflection_instead_of_rotation_names_the_camera_and_r() {
    let scratch = Scratch::new("calibration_r_reflection");
    let mirror = serde_json::json!([[1, 0, 0], [0, 1, 0], [0, 0, -1]]);
    let (path, i) = calibration_with_r(&scratch, "00_17", mirror);
    let field = format!("`cameras[{i}].R`");
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(
            &err,
            &[
                &shown(&path),
                &field,
                "camera \"00_17\"",
                "det R = -1",
                "reflection",
            ],
        );
    }
}

#[test]
fn missing_calibration_file_names_the_path() {
    let scratch = Scratch::new("calibration_missing");
    let path = scratch.path("no_such_calibration.json");
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(&err, &["cannot read", &shown(&path)]);
    }
}

#[test]
fn calibration_path_that_is_a_directory_names_the_path() {
    let scratch = Scratch::new("calibration_is_dir");
    for err in calibration_failures(&scratch, &fixtures()) {
        assert_mentions(&err, &["cannot read", &shown(&fixtures())]);
    }
}

#[test]
fn skeleton_file_given_as_calibration_names_the_missing_cameras_field() {
    let scratch = Scratch::new("calibration_is_skeleton");
    let path = bodies_fixture_dir().join(FIRST_FRAME);
    for err in calibration_failures(&scratch, &path) {
        assert_mentions(&err, &[&shown(&path), "`cameras`", "missing"]);
    }
}

// ---------------------------------------------------------------------------------
// Skeleton frames: `panoptic bodies FILE_OR_DIR`.
// ---------------------------------------------------------------------------------

fn bodies_failure(path: &Path) -> String {
    failure(active_pose().args(["panoptic", "bodies"]).arg(path))
}

/// A copy of the fixture sequence in `scratch/name`, with frame `FIRST_FRAME`
/// replaced by `first`.
fn sequence_with_first_frame(scratch: &Scratch, name: &str, first: &str) -> PathBuf {
    let dir = scratch.path(name);
    std::fs::create_dir_all(&dir).unwrap();
    for entry in std::fs::read_dir(bodies_fixture_dir()).unwrap() {
        let src = entry.unwrap().path();
        std::fs::copy(&src, dir.join(src.file_name().unwrap())).unwrap();
    }
    std::fs::write(dir.join(FIRST_FRAME), first).unwrap();
    dir
}

#[test]
fn truncated_skeleton_json_names_file_and_position() {
    let scratch = Scratch::new("bodies_truncated");
    let (half, (line, column)) = first_half(&read_fixture(&bodies_fixture_dir().join(FIRST_FRAME)));
    let path = scratch.write(FIRST_FRAME, &half);
    let err = bodies_failure(&path);
    let at = format!("{}:{line}:{column}: invalid JSON", shown(&path));
    assert_mentions(&err, &[&at, "EOF"]);
}

#[test]
fn truncated_frame_in_a_folder_names_that_frame_file_and_position() {
    let scratch = Scratch::new("bodies_dir_truncated");
    let (half, (line, column)) = first_half(&read_fixture(&bodies_fixture_dir().join(FIRST_FRAME)));
    let dir = sequence_with_first_frame(&scratch, "hdPose3d_stage1_coco19", &half);
    let err = bodies_failure(&dir);
    let at = format!(
        "{}:{line}:{column}: invalid JSON",
        shown(&dir.join(FIRST_FRAME))
    );
    assert_mentions(&err, &[&at]);
}

#[test]
fn joints19_of_wrong_type_names_the_body_field() {
    let scratch = Scratch::new("bodies_joints_string");
    let mut v: Value =
        serde_json::from_str(&read_fixture(&bodies_fixture_dir().join(FIRST_FRAME))).unwrap();
    v["bodies"][1]["joints19"] = Value::from("x");
    let path = scratch.write(FIRST_FRAME, &serde_json::to_string(&v).unwrap());
    let err = bodies_failure(&path);
    assert_mentions(
        &err,
        &[&shown(&path), "`bodies[1].joints19`", "the string \"x\""],
    );
}

#[test]
fn univ_time_of_wrong_type_in_a_folder_names_the_frame_file_and_field() {
    let scratch = Scratch::new("bodies_dir_univtime");
    let text = read_fixture(&bodies_fixture_dir().join(FIRST_FRAME));
    let (bad, _) = replace_once(&text, "\"univTime\" :47896.621", "\"univTime\" :\"soon\"");
    let dir = sequence_with_first_frame(&scratch, "seq", &bad);
    let err = bodies_failure(&dir);
    assert_mentions(
        &err,
        &[&shown(&dir.join(FIRST_FRAME)), "`univTime`", "\"soon\""],
    );
}

#[test]
fn nan_in_joints19_names_file_and_position() {
    let scratch = Scratch::new("bodies_nan");
    let text = read_fixture(&bodies_fixture_dir().join(FIRST_FRAME));
    // The neck x of body 0, the first number of the first `joints19`.
    let (bad, (line, column)) = replace_once(&text, "124.136", "NaN");
    let path = scratch.write(FIRST_FRAME, &bad);
    let err = bodies_failure(&path);
    let at = format!("{}:{line}:{column}: invalid JSON", shown(&path));
    assert_mentions(&err, &[&at]);
}

#[test]
fn folder_whose_frames_all_have_empty_bodies_is_no_person_naming_the_folder() {
    let scratch = Scratch::new("bodies_dir_empty_frames");
    let empty = r#"{"version":0.7,"univTime":1.0,"fpsType":"hd_29_97","bodies":[]}"#;
    scratch.write("seq/body3DScene_00000001.json", empty);
    scratch.write("seq/body3DScene_00000002.json", empty);
    let dir = scratch.path("seq");
    let err = bodies_failure(&dir);
    assert_mentions(&err, &["no person", &shown(&dir)]);
}

#[test]
fn folder_without_frame_files_names_the_folder() {
    let scratch = Scratch::new("bodies_dir_no_frames");
    scratch.write("seq/notes.txt", "not a frame");
    let dir = scratch.path("seq");
    let err = bodies_failure(&dir);
    assert_mentions(&err, &["no body3DScene_<frame>.json file in", &shown(&dir)]);
}

#[test]
fn missing_skeleton_file_names_the_path() {
    let scratch = Scratch::new("bodies_missing_file");
    let path = scratch.path("body3DScene_00000042.json");
    let err = bodies_failure(&path);
    assert_mentions(&err, &["cannot read", &shown(&path)]);
}

#[test]
fn missing_skeleton_directory_names_the_path() {
    let scratch = Scratch::new("bodies_missing_dir");
    let dir = scratch.path("no_such_dir").join("hdPose3d_stage1_coco19");
    let err = bodies_failure(&dir);
    assert_mentions(&err, &["cannot read", &shown(&dir)]);
}

#[test]
fn calibration_given_as_skeleton_frame_names_the_missing_univ_time_field() {
    let path = calibration_fixture();
    let err = bodies_failure(&path);
    assert_mentions(&err, &[&shown(&path), "`univTime`", "missing"]);
}

// ---------------------------------------------------------------------------------
// World config: `world stats --config FILE`.
// ---------------------------------------------------------------------------------

#[test]
fn unknown_config_key_is_named_with_the_file_and_line() {
    let scratch = Scratch::new("config_unknown_key");
    let path = scratch.write("world.toml", "[estimator]\nnoise_mn = 3.0\n");
    let err = config_failure(&scratch, &path);
    assert_mentions(&err, &[&shown(&path), "line 2", "unknown field `noise_mn`"]);
}

#[test]
fn unknown_config_table_is_named_with_the_file() {
    let scratch = Scratch::new("config_unknown_table");
    let path = scratch.write("world.toml", "[estimatr]\nnoise_mm = 3.0\n");
    let err = config_failure(&scratch, &path);
    assert_mentions(&err, &[&shown(&path), "unknown field `estimatr`"]);
}

#[test]
fn config_value_of_wrong_type_is_named_with_the_file() {
    let scratch = Scratch::new("config_wrong_type");
    let path = scratch.write("world.toml", "[estimator]\nbias_mm = \"big\"\n");
    let err = config_failure(&scratch, &path);
    assert_mentions(&err, &[&shown(&path), "line 2", "bias_mm", "invalid type"]);
}

#[test]
fn out_of_range_config_value_names_the_key_the_range_and_the_file() {
    let scratch = Scratch::new("config_out_of_range");
    let path = scratch.write("world.toml", "[estimator]\nswap_probability = 2\n");
    let err = config_failure(&scratch, &path);
    assert_mentions(
        &err,
        &[
            &shown(&path),
            "[estimator]",
            "`swap_probability` = 2",
            "0..=1",
        ],
    );
}

#[test]
fn nan_config_value_names_the_key_and_the_file() {
    let scratch = Scratch::new("config_nan");
    let path = scratch.write("world.toml", "[estimator]\nswap_probability = nan\n");
    let err = config_failure(&scratch, &path);
    assert_mentions(
        &err,
        &[
            &shown(&path),
            "[estimator]",
            "`swap_probability` = NaN",
            "0..=1",
        ],
    );
}

#[test]
fn missing_config_file_names_the_path() {
    let scratch = Scratch::new("config_missing");
    let path = scratch.path("no_such_world.toml");
    let err = config_failure(&scratch, &path);
    assert_mentions(&err, &[&shown(&path)]);
}

#[test]
fn out_of_range_config_value_is_reported_once() {
    let scratch = Scratch::new("config_range_once");
    let path = scratch.write("world.toml", "[estimator]\nswap_probability = 2\n");
    let err = config_failure(&scratch, &path);
    assert_eq!(err.matches("expected 0..=1").count(), 1, "{err}");
}

#[test]
fn missing_config_file_reports_the_os_error_once() {
    let scratch = Scratch::new("config_missing_once");
    let path = scratch.path("no_such_world.toml");
    let err = config_failure(&scratch, &path);
    assert_eq!(err.matches("os error").count(), 1, "{err}");
}

// ---------------------------------------------------------------------------------
// Policy weights: `eval --policy FILE`.
// ---------------------------------------------------------------------------------

#[test]
fn eval_refuses_missing_garbage_and_nan_weight_files_by_name() {
    let s = Scratch::new("eval-bad");
    let missing = s.path("nope.safetensors");
    let err = eval_failure("s", &missing);
    assert_mentions(&err, &[&shown(&missing)]);
    let garbage = s.write("garbage.safetensors", "this is not a safetensors file");
    let err = eval_failure("s", &garbage);
    assert_mentions(&err, &[&shown(&garbage), "not a safetensors file"]);
    // A real policy with one NaN weight.
    let policy = tiny_policy(&s, "m");
    let bytes = std::fs::read(&policy).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap_or_default();
    let cfg = active_pose::train::reinforce::agent_config_of(&meta, &policy).unwrap();
    let shape = active_pose::algo::agent::PoseDrlAgent::net_shape(&cfg, 128);
    let (net, _) =
        active_pose::algo::agent::network::PolicyNet::from_safetensors(&bytes, &shape).unwrap();
    let mut data: Vec<(&str, Vec<usize>, Vec<f32>)> = net
        .tensors()
        .into_iter()
        .map(|(n, d, v)| (n, d, v.to_vec()))
        .collect();
    data[6].2[17] = f32::NAN;
    let bad = s.path("nan.safetensors");
    let views: Vec<(&str, Vec<usize>, &[f32])> = data
        .iter()
        .map(|(n, d, v)| (*n, d.clone(), v.as_slice()))
        .collect();
    active_pose::algo::agent::network::write_safetensors(&bad, &views, &meta).unwrap();
    let err = eval_failure("m", &bad);
    assert_mentions(&err, &[&shown(&bad), data[6].0, "17"]);

    // A weight beyond f16's range: fine in f32, refused by name with --precision f16.
    data[6].2[17] = 0.0;
    data[12].2[5] = 70000.0;
    let big = s.path("beyond-f16.safetensors");
    let views: Vec<(&str, Vec<usize>, &[f32])> = data
        .iter()
        .map(|(n, d, v)| (*n, d.clone(), v.as_slice()))
        .collect();
    active_pose::algo::agent::network::write_safetensors(&big, &views, &meta).unwrap();
    let step = |precision: &str| {
        let mut c = active_pose();
        c.args(["eval", "--mode", "m", "--seeds", "1", "--scenes", "1"])
            .args(["--sequences", "1", "--no-curve", "--precision", precision])
            .arg("--policy")
            .arg(&big);
        c
    };
    success(&mut step("f32"));
    let err = failure(&mut step("f16"));
    assert_mentions(&err, &[&shown(&big), data[12].0, "70000", "f16"]);
}

/// Every command that takes `--skeletons DIR`, run on `dir`: `world stats`, `eval`,
/// `store export` and `demo`. All must fail cleanly before writing anything. Returns
/// their stderr texts.
fn skeletons_failures(scratch: &Scratch, dir: &Path) -> [String; 4] {
    let svg = scratch.path("s.svg");
    let stats = failure(
        active_pose()
            .args([
                "world",
                "stats",
                "--instants",
                "1",
                "--draws",
                "1",
                "--skeletons",
            ])
            .arg(dir)
            .arg("--svg")
            .arg(&svg),
    );
    let policy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-m.safetensors");
    let json = scratch.path("e.json");
    let eval = failure(
        active_pose()
            .args(["eval", "--mode", "m", "--active-views", "1", "--policy"])
            .arg(&policy)
            .arg("--skeletons")
            .arg(dir)
            .arg("--json")
            .arg(&json),
    );
    let store = scratch.path("store");
    let export = failure(
        active_pose()
            .args(["store", "export", "--frames", "1", "--skeletons"])
            .arg(dir)
            .arg("--out")
            .arg(&store),
    );
    let out = scratch.path("demo");
    let demo = failure(
        active_pose()
            .args(["demo", "--active-views", "1", "--skeletons"])
            .arg(dir)
            .arg("--out")
            .arg(&out),
    );
    for written in [&svg, &json, &store, &out] {
        assert!(
            !written.exists(),
            "{} written from bad skeletons",
            written.display()
        );
    }
    [stats, eval, export, demo]
}

#[test]
fn skeletons_with_a_bad_frame_name_that_frame_file_and_field_in_every_command() {
    let scratch = Scratch::new("skeletons_univtime");
    let text = read_fixture(&bodies_fixture_dir().join(FIRST_FRAME));
    let (bad, _) = replace_once(&text, "\"univTime\" :47896.621", "\"univTime\" :\"soon\"");
    let dir = sequence_with_first_frame(&scratch, "seq", &bad);
    for err in skeletons_failures(&scratch, &dir) {
        assert_mentions(
            &err,
            &[&shown(&dir.join(FIRST_FRAME)), "`univTime`", "\"soon\""],
        );
    }
}

#[test]
fn skeletons_whose_time_runs_backwards_name_the_frames_and_times_in_every_command() {
    let scratch = Scratch::new("skeletons_backwards");
    let text = read_fixture(&bodies_fixture_dir().join(FIRST_FRAME));
    // Frame 168 after frame 169's 47929.977 ms.
    let (late, _) = replace_once(&text, "\"univTime\" :47896.621", "\"univTime\" :48000");
    let dir = sequence_with_first_frame(&scratch, "seq", &late);
    for err in skeletons_failures(&scratch, &dir) {
        assert_mentions(
            &err,
            &[
                &shown(&dir),
                "`univTime`",
                "frame 169 has 47929.977 ms, not after frame 168's 48000 ms",
            ],
        );
    }
}

// ---------------------------------------------------------------------------------
// `policy-step` inputs that do not fit the weights.
// ---------------------------------------------------------------------------------

#[test]
fn policy_step_refuses_candidate_inputs_that_do_not_fit_the_weights() {
    let s = Scratch::new("policy_step_inputs");
    let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let scoring = models.join("pose-drl-m-travel.safetensors");
    let angles = models.join("pose-drl-m.safetensors");
    let features = write_npy(&s, "features.npy", &[2, 128, 23, 34], 1);
    let vectors = write_npy(&s, "vector.npy", &[2, 94], 2);
    let good = write_npy(&s, "candidates.npy", &[2, 31, 18], 3);
    let short = write_npy(&s, "short.npy", &[2, 31, 17], 4);
    let fewer = write_npy(&s, "fewer.npy", &[3, 31, 18], 5);
    let step = |weights: &Path, candidates: Option<&Path>| {
        let mut cmd = active_pose();
        cmd.args([
            "policy-step",
            "--mode",
            "m",
            "--iterations",
            "1",
            "--weights",
        ])
        .arg(weights)
        .arg("--features")
        .arg(&features)
        .arg("--vector")
        .arg(&vectors);
        if let Some(c) = candidates {
            cmd.arg("--candidates").arg(c);
        }
        failure(&mut cmd)
    };
    assert_mentions(
        &step(&scoring, Some(&short)),
        &[
            &shown(&short),
            "--candidates",
            "[2, 31, 17]",
            "(N, M, 18)",
            "view.fc2.weight",
        ],
    );
    assert_mentions(
        &step(&scoring, None),
        &[
            &shown(&scoring),
            "viewpoint = candidates",
            "--candidates",
            "(N, M, 18)",
        ],
    );
    assert_mentions(
        &step(&angles, Some(&good)),
        &[&shown(&good), "--candidates", &shown(&angles), "angle head"],
    );
    assert_mentions(
        &step(&scoring, Some(&fewer)),
        &[&shown(&features), "2 inputs", &shown(&fewer), "holds 3"],
    );
}
