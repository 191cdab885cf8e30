//! The soak's short version: `active-pose soak` for 2.4 minutes of the loop's clock at
//! time scale 5 (gimbal and drone, about 30 s of real time each), plus start-up,
//! one after the other. The long run (2 h each) is done by hand; its figures are in
//! benches/REPORT.md.
//!
//! What holds: the anonymous resident memory (heap, stacks) of the controller and of
//! firmware-sim grew less than 256 KiB after a 1-minute warm-up (the 2-hour soak allows
//! 1 MiB; a leak of 32 bytes per cycle would show here); their whole VmRSS less
//! than 4 MiB (after so short a warm-up, a slot of iceoryx2's shared sample pool, one
//! 3.6 MB observation, may still be touched for the first time); the vehicle flown
//! throughout; and every active-view produced a scored estimate. Overruns, missed
//! deadlines and dropped frames are printed, not asserted: at these periods (1-2 ms of
//! real time) a host stall counts against them (docs/safety.md, "Soak").

mod common;

use std::path::PathBuf;
use std::process::Command;
use std::sync::Mutex;

/// One soak at a time: each is two processes on a 2-core host.
static SERIAL: Mutex<()> = Mutex::new(());

const MAX_ANON_GROWTH_KIB: i64 = 256;
const MAX_GROWTH_KIB: i64 = 4096;

fn soak(mode: &str, time_scale: &str) -> serde_json::Value {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    assert!(common::sim_binary().is_file());
    let out = std::env::temp_dir().join(format!("ap-soak-{mode}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let json: PathBuf = out.with_extension("json");
    let o = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env_remove("RUST_LOG")
        .args([
            "soak",
            "--mode",
            mode,
            "--hours",
            "0.04",
            "--time-scale",
            time_scale,
        ])
        .args(["--warmup-minutes", "1", "--sample-seconds", "1"])
        .args(["--max-growth-kib", &MAX_GROWTH_KIB.to_string(), "--json"])
        .arg(&json)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("running active-pose soak");
    let stdout = String::from_utf8_lossy(&o.stdout);
    eprintln!("{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap_or_else(|e| {
            panic!(
                "no report {} ({e}); stderr: {}",
                json.display(),
                String::from_utf8_lossy(&o.stderr)
            )
        }))
        .unwrap();
    assert!(
        out.join("rss.svg").is_file() && out.join("rss-growth.svg").is_file(),
        "no RSS plots in {}",
        out.display()
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(&json);
    // The criteria one by one, for a message that says which failed.
    let counters = &report["session"]["counters"];
    // Printed, not asserted: at a 1-2 ms period a stolen vCPU, which this VM charges to
    // the running thread, counts as the loop's own work (docs/safety.md, "Soak").
    common::print_deadlines(&report["session"]);
    for process in ["controller_rss", "simulator_rss"] {
        let g = &report[process];
        let samples = g["samples"].as_u64().unwrap_or(0);
        assert!(
            samples >= 5,
            "{process}: {samples} samples after warm-up: {g}"
        );
        let peak = g["peak_minus_warmup_kib"].as_i64().unwrap();
        assert!(peak < MAX_GROWTH_KIB, "{process} grew {peak} KiB: {g}");
        assert!(g["after_warmup_kib"].as_u64().unwrap() > 1024, "{g}");
    }
    for process in ["controller_anon", "simulator_anon"] {
        let g = &report[process];
        let peak = g["peak_minus_warmup_kib"].as_i64().unwrap();
        assert!(peak < MAX_ANON_GROWTH_KIB, "{process} grew {peak} KiB: {g}");
    }
    let d = &report["dropped_frames"];
    assert!(d["published"].as_u64().unwrap() > 1000, "{d}");
    // A host stall of the loop longer than the subscriber's buffer loses frames: the
    // configured tolerance (0.1%) allows a few.
    let (fraction, tolerance) = (
        d["fraction"].as_f64().unwrap(),
        d["tolerance"].as_f64().unwrap(),
    );
    eprintln!("dropped frames {fraction} (tolerance {tolerance}): {d}");
    // How many active-views fit in the run depends on the machine's speed (a loaded
    // host slows the flight between views): at least one, each scored.
    let active_views = counters["active_views"].as_u64().unwrap();
    eprintln!("{active_views} active-views");
    assert!(active_views >= 1, "{active_views} active-views: {counters}");
    let e = &report["session"]["evaluated"];
    assert_eq!(e["active_views"].as_u64(), Some(active_views), "{e}");
    assert_eq!(e["scored"].as_u64(), Some(active_views), "{e}");
    // The loop's clock ran at least the asked 144 s (missed deadlines included), and
    // stopped: a stall at the end adds to it, so the upper bound is 2x, not a tolerance.
    let flown = report["flown_s"].as_f64().unwrap();
    eprintln!("flown {flown} s of the loop's clock");
    assert!((143.0..288.0).contains(&flown), "flown {flown} s");
    // Every criterion but the two timing ones above passed, and the exit status says
    // whether all did.
    let criteria = report["criteria"].as_array().unwrap();
    for c in criteria {
        let name = c["name"].as_str().unwrap();
        let timing = name.starts_with("no overrun") || name.starts_with("dropped frames");
        assert!(timing || c["passed"] == true, "{c}");
    }
    let all = criteria.iter().all(|c| c["passed"] == true);
    assert_eq!(report["passed"], all, "{}", report["criteria"]);
    assert_eq!(o.status.success(), all, "soak exited {:?}", o.status);
    report
}

#[test]
fn a_short_gimbal_soak_keeps_memory_flat_and_scores_every_active_view() {
    soak("gimbal", "5");
}

#[test]
fn a_short_drone_soak_keeps_memory_flat_and_scores_every_active_view() {
    // At time scale 5 the drone's 1 s offboard-loss failsafe is 0.2 s of real time,
    // shorter than loading the policy: the flight switches back to offboard before the
    // loop starts. (At 10, a 0.1 s host stall in flight strands it in Hold; see
    // docs/safety.md, "Soak".)
    soak("drone", "5");
}
