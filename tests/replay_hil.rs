//! Hardware-in-the-loop replay: a Panoptic replay store written by `store export`,
//! replayed by firmware-sim (`demo --store`) to the controller as separate processes on
//! loopback, for the gimbal and the drone, against the offline twin (`eval --store`) of
//! the same policy. Also the synthetic gimbal and drone demos against `eval --scene`.
//!
//! The runs go one at a time, in real time (a 10 ms cycle period), so that the three
//! processes of a run have the 2-core host to themselves. The cycle's work stays
//! within budget at p99; missed deadlines are printed by cause (late start, host stall,
//! the loop's own), not asserted: on this VM a stall inside a syscall can be charged to
//! the loop's thread as CPU time. The policy decides on its worker thread, off the
//! cycle.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};

/// One HIL run at a time: each is three processes on a 2-core host.
static SERIAL: Mutex<()> = Mutex::new(());

const POLICY: &str = "models/pose-drl-m-travel.safetensors";
const ACTIVE_VIEWS: &str = "2";

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_active-pose"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .env_remove("RUST_LOG");
    c
}

fn run_ok(mut c: Command) -> Vec<u8> {
    let o = c.output().expect("running active-pose");
    assert!(
        o.status.success(),
        "{c:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o.stdout
}

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ap-replay-hil-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The store every test replays: 2 time-freezes of the ultimatum test scene 1. It lives
/// in cargo's scratch directory for tests under one fixed name, rewritten by every run
/// (a static cannot be cleaned up at exit, so a per-process name would pile up).
fn store() -> &'static Path {
    static STORE: OnceLock<PathBuf> = OnceLock::new();
    STORE.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("replay-hil-store");
        let _ = std::fs::remove_dir_all(&out);
        let mut c = bin();
        c.args(["store", "export", "--scene", "ultimatum", "--seed", "1"])
            .args(["--frames", ACTIVE_VIEWS, "--out"])
            .arg(&out);
        run_ok(c);
        out.join("active_pose_store")
    })
}

/// `eval --json` of the offline twin; `source` is `--store DIR` or `--scene KIND`.
fn offline(source: &[&std::ffi::OsStr]) -> serde_json::Value {
    let json = temp(&format!("eval-{}", source.len())).with_extension("json");
    let mut c = bin();
    c.args(["eval", "--policy", POLICY, "--mode", "m"])
        .args(source)
        .args(["--active-views", ACTIVE_VIEWS, "--json"])
        .arg(&json);
    run_ok(c);
    let v = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_file(&json);
    v
}

/// `demo --json` in real time; returns the report and the simulator's record.
fn demo(tag: &str, args: &[&std::ffi::OsStr]) -> (serde_json::Value, serde_json::Value) {
    assert!(common::sim_binary().is_file());
    let out = temp(tag);
    let mut c = bin();
    c.args(["demo", "--weights", POLICY, "--active-views", ACTIVE_VIEWS])
        .args(args)
        .args(["--time-scale", "1", "--json", "--out"])
        .arg(&out);
    let report: serde_json::Value = serde_json::from_slice(&run_ok(c)).unwrap();
    let record =
        serde_json::from_str(&std::fs::read_to_string(out.join("sim-record.json")).unwrap())
            .unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    (report, record)
}

fn errors(v: &serde_json::Value) -> Vec<f64> {
    v["active_views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["score"]["error_mm"].as_f64().expect("scored"))
        .collect()
}

/// What every HIL run must show, and the demo equal to its offline twin within 2%.
fn check(report: &serde_json::Value, record: &serde_json::Value, twin: &serde_json::Value) {
    let c = &report["counters"];
    assert_eq!(c["active_views"], 2, "{c}");
    eprintln!(
        "loop work: {}\nworst cycle: {}",
        report["budget_table"], report["worst_cycle"]
    );
    // The cycle's work within budget at p99 (see `assert_cycle_work_within_budget`),
    // and no deadline missed by the loop's own work: a late start, or a stall of the
    // host (CPU time, the steal count, or the other CPU's stall witness says so; a
    // 100,000-cycle bench saw the whole VM stop for 36-52 ms about once per 500 s) is
    // not the loop's. An own miss needs a cycle's CPU time beyond the 10 ms period, over
    // 50x the typical p99 of its work (about 180 us), and the policy decides off the
    // cycle, so a loaded machine does not make one.
    common::assert_cycle_work_within_budget(report);
    let (own_misses, own_overruns) = common::print_deadlines(report);
    assert_eq!(
        own_misses, 0,
        "deadlines missed by the loop's own work: {c}"
    );
    eprintln!("cycle overruns by the loop's own work: {own_overruns}");
    assert_eq!(c["decisions_refused"], 0, "{c}");
    // The camera notifies each frame and the decision worker rings when it has
    // decided: the loop served them between its deadlines (a decision then needs no
    // cycle's wait, so `decision_wait_cycles` may be 0).
    assert!(
        c["event_wakes"].as_u64().unwrap() > 0,
        "frames and decisions served between deadlines: {c}"
    );
    assert_eq!(c["invalid_observations"], 0, "{c}");
    assert_eq!(
        c["free_camera_views"], 0,
        "views only from frames at a settled rig camera: {c}"
    );
    assert!(c["frames_in_motion"].as_u64().unwrap() > 0, "{c}");
    assert_eq!(report["setpoints_refused"], 0);
    // The simulator: control taken once and released once, every setpoint in limits.
    let fw = &record["summary"]["firmware"];
    assert_eq!(fw["gimbal_control_taken"], 1, "{fw}");
    assert_eq!(fw["gimbal_control_released"], 1, "{fw}");
    let totals = &record["totals"];
    assert_eq!(totals["violations"], 0, "{totals}");
    assert!(totals["setpoints"].as_u64().unwrap() > 100, "{totals}");
    // Time-freeze: the demo's fused errors equal the offline twin's within 2%.
    let (hil, off) = (errors(report), errors(twin));
    assert_eq!(hil.len(), off.len());
    for (k, (h, o)) in hil.iter().zip(&off).enumerate() {
        assert!(
            (h - o).abs() <= 0.02 * o,
            "active-view {k}: demo {h:.2} mm, offline {o:.2} mm"
        );
    }
    let cams = |v: &serde_json::Value| -> Vec<serde_json::Value> {
        v["active_views"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["cameras"].clone())
            .collect()
    };
    assert_eq!(
        cams(report),
        cams(twin),
        "the same views, in the same order"
    );
}

#[test]
fn gimbal_replay_of_a_store_equals_the_offline_evaluation() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = store().as_os_str();
    let twin = offline(&["--store".as_ref(), s]);
    let (report, record) = demo(
        "gimbal",
        &["--mode".as_ref(), "gimbal".as_ref(), "--store".as_ref(), s],
    );
    check(&report, &record, &twin);
}

#[test]
fn drone_replay_of_a_store_equals_the_offline_evaluation() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let s = store().as_os_str();
    let twin = offline(&["--store".as_ref(), s]);
    let (report, record) = demo(
        "drone",
        &["--mode".as_ref(), "drone".as_ref(), "--store".as_ref(), s],
    );
    check(&report, &record, &twin);
}

#[test]
fn gimbal_demo_on_the_synthetic_world_equals_eval_scene() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let scene: [&std::ffi::OsStr; 4] = [
        "--scene".as_ref(),
        "ultimatum".as_ref(),
        "--scene-seed".as_ref(),
        "1".as_ref(),
    ];
    let twin = offline(&scene);
    let (report, record) = demo(
        "synthetic",
        &[
            "--mode".as_ref(),
            "gimbal".as_ref(),
            "--scene".as_ref(),
            "ultimatum".as_ref(),
            "--seed".as_ref(),
            "1".as_ref(),
        ],
    );
    check(&report, &record, &twin);
}

#[test]
fn a_store_with_a_bad_array_is_refused_naming_the_file() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp("bad");
    let mut c = bin();
    c.args([
        "store", "export", "--scene", "pose", "--frames", "1", "--out",
    ])
    .arg(&dir);
    run_ok(c);
    let st = dir.join("active_pose_store");
    // A truncated array: the header promises more data than the file holds.
    let f = st.join("confidence.npy");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() - 4]).unwrap();
    let o = bin().args(["store", "check"]).arg(&st).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("confidence.npy"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The offline twin's (`eval --scene --vehicle VEHICLE --clock ...`) run of Max-Azim
/// (whose views do not depend on what it sees) on the demo's scene, seed and first
/// camera, its scene started `start_frame` frames later.
fn twin_of(vehicle: &str, clock: &str, start_frame: u64) -> serde_json::Value {
    let json = temp(&format!("twin-{vehicle}-{clock}")).with_extension("json");
    let mut c = bin();
    c.args(["eval", "--policy", POLICY, "--mode", "m"])
        .args(["--scene", "ultimatum", "--scene-seed", "1"])
        .args(["--baseline", "max-azim", "--views", "4"])
        .args(["--vehicle", vehicle, "--clock", clock])
        .args(["--start-frame", &start_frame.to_string()])
        .args(["--active-views", ACTIVE_VIEWS, "--json"])
        .arg(&json);
    run_ok(c);
    let v = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_file(&json);
    v
}

fn per_active_view(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v["active_views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a[key].as_f64().expect(key))
        .collect()
}

#[test]
fn gimbal_demo_and_its_offline_twin_agree_on_travel_and_error_in_both_clocks() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut means = Vec::new();
    for clock in ["time-freeze", "real-time"] {
        let (report, _) = demo(
            &format!("twin-{clock}"),
            &[
                "--mode".as_ref(),
                "gimbal".as_ref(),
                "--scene".as_ref(),
                "ultimatum".as_ref(),
                "--seed".as_ref(),
                "1".as_ref(),
                "--policy".as_ref(),
                "max-azim".as_ref(),
                "--clock".as_ref(),
                clock.as_ref(),
            ],
        );
        // In real time the demo's scene started when firmware-sim did, before the
        // start-up handshake: the twin starts its scene as much later.
        let first = |v: &serde_json::Value| v["active_views"][0]["first_frame"].as_u64().unwrap();
        let mut twin = twin_of("gimbal", clock, 0);
        if clock == "real-time" {
            twin = twin_of("gimbal", clock, first(&report).saturating_sub(first(&twin)));
        }
        let cams = |v: &serde_json::Value| v["active_views"].as_array().unwrap().len();
        assert_eq!(cams(&report), cams(&twin), "{clock}");
        let (demo_t, twin_t) = (
            per_active_view(&report, "travel_s"),
            per_active_view(&twin, "travel_s"),
        );
        let (demo_e, twin_e) = (errors(&report), errors(&twin));
        let (demo_s, twin_s) = (
            per_active_view(&report, "scene_time_s"),
            per_active_view(&twin, "scene_time_s"),
        );
        eprintln!(
            "{clock}: travel demo {demo_t:?} twin {twin_t:?}; error demo {demo_e:?} twin {twin_e:?}; scene time demo {demo_s:?} twin {twin_s:?}"
        );
        let cameras = |v: &serde_json::Value| v["active_views"].clone();
        let mut moves_so_far = 0.0;
        for k in 0..demo_t.len() {
            assert_eq!(
                cameras(&report)[k]["cameras"],
                cameras(&twin)[k]["cameras"],
                "{clock}: the same views"
            );
            // The demo's gimbal lags its setpoints (30 ms servo lag) and reports its
            // attitude at 10 Hz, so it is seen settled later than the twin's ideal
            // vehicle: measured 0.11-0.13 s per move. Bound: the lag, one attitude
            // period and 5 cycles of a loaded host.
            let moves = report["active_views"][k]["views"].as_f64().unwrap() - 1.0;
            moves_so_far += moves;
            assert!(
                demo_t[k] >= twin_t[k] - 1e-6 && demo_t[k] <= twin_t[k] + 0.18 * moves,
                "{clock} active-view {k}: travel demo {} s, twin {} s",
                demo_t[k],
                twin_t[k]
            );
            if clock == "time-freeze" {
                assert!(
                    (demo_e[k] - twin_e[k]).abs() <= 0.02 * twin_e[k],
                    "{clock} active-view {k}: error demo {} mm, twin {} mm",
                    demo_e[k],
                    twin_e[k]
                );
                continue;
            }
            // Real time: the demo's views are that much later in the scene (and its
            // worker's decisions take a few cycles): measured 0.15 s per move so far.
            let late = demo_s[k] - twin_s[k];
            assert!(
                late >= -0.05 && late <= 0.25 * moves_so_far,
                "{clock} active-view {k}: last view {late} s later in the demo"
            );
        }
        let mean = |e: &[f64]| e.iter().sum::<f64>() / e.len() as f64;
        means.push((mean(&demo_e), mean(&twin_e)));
    }
    // The scene moving on costs both of them accuracy. The demo's real-time error is
    // not compared with the twin's: the instants of its views depend on how its
    // processes were scheduled (four runs of this scene erred 109-129 mm in the second
    // active-view, their means 3-23% above the twin's); the lateness of each view is
    // bounded above instead.
    let [(demo_frozen, twin_frozen), (demo_rt, twin_rt)] = [means[0], means[1]];
    assert!(demo_rt > demo_frozen && twin_rt > twin_frozen, "{means:?}");
}

#[test]
fn drone_demo_and_its_offline_twin_agree_on_travel_and_error() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let args = [
        "--mode",
        "drone",
        "--scene",
        "ultimatum",
        "--seed",
        "1",
        "--policy",
        "max-azim",
    ];
    let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_ref()).collect();
    let (report, _) = demo("twin-drone", &args);
    let twin = twin_of("drone", "time-freeze", 0);
    let (demo_t, twin_t) = (
        per_active_view(&report, "travel_s"),
        per_active_view(&twin, "travel_s"),
    );
    eprintln!("travel demo {demo_t:?} twin {twin_t:?}");
    assert_eq!(demo_t.len(), twin_t.len());
    for k in 0..demo_t.len() {
        assert_eq!(
            report["active_views"][k]["cameras"], twin["active_views"][k]["cameras"],
            "the same views"
        );
        // The drone tracks the planned trajectory with its acceleration feed-forward
        // within the planner's limits; it reports its position at 50 Hz and is seen
        // settled up to a few cycles from the ideal vehicle's instant, either side
        // (measured -0.03 to +0.02 s per move). Bound: 0.1 s per move.
        let moves = report["active_views"][k]["views"].as_f64().unwrap() - 1.0;
        assert!(
            (demo_t[k] - twin_t[k]).abs() <= 0.1 * moves,
            "active-view {k}: travel demo {} s, twin {} s",
            demo_t[k],
            twin_t[k]
        );
    }
    // Both see the scene from the drone's orbit cameras. Each view's error is not held
    // to the gimbal's 2 %: the world's estimator draws its noise from the camera's
    // centre to the mm, and the drone settles a few cm from its orbit point (measured
    // 0.6 and 4.8 % in the two active-views, the means 2.9 %; over four active-views
    // 0-9 %, the means 3 %). Bound: the means within 8 %.
    let (demo_e, twin_e) = (errors(&report), errors(&twin));
    eprintln!("error demo {demo_e:?} twin {twin_e:?}");
    let mean = |e: &[f64]| e.iter().sum::<f64>() / e.len() as f64;
    let (demo_m, twin_m) = (mean(&demo_e), mean(&twin_e));
    assert!(
        (demo_m - twin_m).abs() <= 0.08 * twin_m,
        "mean error demo {demo_m} mm, twin {twin_m} mm"
    );
}
