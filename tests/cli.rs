//! End-to-end tests of the `active-pose` binary: every bad input file (calibration,
//! skeleton frames, world config) must make it exit with a non-zero status, without a
//! panic, and with one `error: ...` message on stderr that names the file and the field
//! or position that is wrong; `--help` works for every subcommand; the happy paths
//! print what they promise.
//!
//! Each test runs the real binary in its own scratch directory. The library-level
//! checks of the same loaders live in `tests/panoptic_fixtures.rs` and the unit tests.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The real sample files of sequence 160906_band1.
fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/panoptic/160906_band1")
}

fn calibration_fixture() -> PathBuf {
    fixtures().join("calibration_160906_band1.json")
}

fn bodies_fixture_dir() -> PathBuf {
    fixtures().join("hdPose3d_stage1_coco19")
}

/// The first skeleton frame of the fixture sequence.
const FIRST_FRAME: &str = "body3DScene_00000168.json";

fn read_fixture(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A scratch directory unique to one test of this process, removed on drop.
struct Scratch {
    dir: PathBuf,
}

impl Scratch {
    fn new(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "active-pose-cli-test-{}-{test}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self { dir }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Writes `text` to `name` in the scratch directory (creating sub-folders).
    fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.path(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::write(&path, text).unwrap();
        path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The binary, with no logging or backtrace settings inherited from the environment
/// (so stderr holds only the program's own message, and a panic would show the
/// `RUST_BACKTRACE` note).
fn active_pose() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_active-pose"));
    cmd.env_remove("RUST_LOG").env_remove("RUST_BACKTRACE");
    cmd
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("cannot start the active-pose binary")
}

/// Runs a command that must succeed and returns its stdout.
fn success(cmd: &mut Command) -> String {
    let out = run(cmd);
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("stdout is not UTF-8")
}

/// Runs a command that must fail cleanly and returns its stderr: a non-zero exit code
/// (not a signal), no panic, and a message starting with `error:`.
fn failure(cmd: &mut Command) -> String {
    let out = run(cmd);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{cmd:?} succeeded; stderr:\n{err}");
    assert!(
        out.status.code().is_some(),
        "{cmd:?} was killed by a signal ({}):\n{err}",
        out.status
    );
    assert!(
        !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
        "{cmd:?} panicked:\n{err}"
    );
    assert!(
        err.starts_with("error:"),
        "{cmd:?}: stderr does not start with `error:`:\n{err}"
    );
    err
}

/// Asserts that `err` contains every one of `needles`.
fn assert_mentions(err: &str, needles: &[&str]) {
    for needle in needles {
        assert!(err.contains(needle), "expected {needle:?} in:\n{err}");
    }
}

/// `path.display()` as a string, for matching messages.
fn shown(path: &Path) -> String {
    path.display().to_string()
}

/// Both commands that read a calibration file, run on `calibration`: `rig FILE` and
/// `world stats --calibration FILE --svg ...`. Both must fail cleanly; the stats run
/// must not write its plot. Returns both stderr texts.
fn calibration_failures(scratch: &Scratch, calibration: &Path) -> [String; 2] {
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
    [rig, stats]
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
        (&["soak"][..], "Usage: active-pose soak [OPTIONS]"),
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
// Happy paths.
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

/// `eval --mode MODE --policy PATH`, which must fail cleanly; returns its stderr.
fn eval_failure(mode: &str, policy: &Path) -> String {
    failure(
        active_pose()
            .args(["eval", "--mode", mode, "--policy"])
            .arg(policy),
    )
}

/// A tiny training run (2 updates) that writes a real policy file.
fn tiny_policy(s: &Scratch, mode: &str) -> PathBuf {
    let out = s.path(&format!("tiny-{mode}.safetensors"));
    success(
        active_pose()
            .args([
                "train",
                "--mode",
                mode,
                "--episodes",
                "10",
                "--val-every",
                "1",
            ])
            .args(["--val-sequences", "1", "--json", "--out"])
            .arg(&out),
    );
    assert!(out.exists(), "train wrote no {}", out.display());
    out
}

#[test]
fn train_writes_a_policy_that_eval_scores_against_every_baseline() {
    let s = Scratch::new("train-eval");
    let policy = tiny_policy(&s, "s");
    let json = s.path("eval.json");
    let text = success(
        active_pose()
            .args([
                "eval",
                "--mode",
                "s",
                "--seeds",
                "1",
                "--scenes",
                "1",
                "--sequences",
                "1",
            ])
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
        "Oracle-S",
        "All-cameras-S",
    ] {
        assert!(text.contains(row), "no {row} row in:\n{text}");
    }
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["rows"].as_array().unwrap().len(), 6);
    // The wrong mode is refused by name.
    let err = eval_failure("m", &policy);
    assert_mentions(
        &err,
        &[&shown(&policy), "S-mode policy", "--mode asks for M"],
    );
}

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
