//! Shared helpers of the integration tests that run the simulator.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The `firmware-sim` binary of the same profile as this test, built once per test
/// binary with `cargo build -p firmware-sim` (`CARGO_BIN_EXE_*` exists only for the
/// package's own binaries); `FIRMWARE_SIM_BIN` names a prebuilt one instead.
pub fn sim_binary() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(bin) = std::env::var_os("FIRMWARE_SIM_BIN") {
            return PathBuf::from(bin);
        }
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("tests run from <target>/<profile>/deps");
        let profile = profile_dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("debug");
        let mut target_dir = profile_dir
            .parent()
            .expect("a target directory")
            .to_path_buf();
        let mut cargo = Command::new(env!("CARGO"));
        cargo
            .args([
                "build",
                "--quiet",
                "-p",
                "firmware-sim",
                "--bin",
                "firmware-sim",
            ])
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        // `cargo test --target <triple>` puts profiles under <target>/<triple>/.
        let triple = target_dir
            .file_name()
            .and_then(|n| n.to_str())
            .map(str::to_string);
        if let Some(triple) = triple.filter(|t| t.matches('-').count() >= 2) {
            cargo.args(["--target", &triple]);
            target_dir.pop();
        }
        match profile {
            "debug" => {}
            "release" => {
                cargo.arg("--release");
            }
            other => {
                cargo.args(["--profile", other]);
            }
        }
        let status = cargo
            .env("CARGO_TARGET_DIR", &target_dir)
            .status()
            .expect("running cargo build -p firmware-sim");
        assert!(
            status.success(),
            "cargo build -p firmware-sim failed: {status}"
        );
        profile_dir.join(format!("firmware-sim{}", std::env::consts::EXE_SUFFIX))
    })
}

/// The iceoryx2 services whose names start with `prefix` (a finished run must leave
/// none behind).
#[allow(dead_code)] // used by some of the test binaries that include this module
pub fn services_with_prefix(prefix: &str) -> Vec<String> {
    let mut left = Vec::new();
    <iceoryx2::prelude::ipc::Service as iceoryx2::service::Service>::list(
        iceoryx2::prelude::Config::global_config(),
        |s| {
            let name = s.static_details.name().to_string();
            if name.starts_with(prefix) {
                left.push(name);
            }
            iceoryx2::prelude::CallbackProgression::Continue
        },
    )
    .unwrap();
    left
}

/// Asserts that a run's (a `demo --json` report) cycle work stayed within its budget at
/// p99. The margin is wide: the cycle's work is about 25 us at p50 and 180 us at p99 on
/// a 2-core AMD EPYC (`active-pose demo`), against the 2 ms budget, so the p99 may grow
/// 10x on a slower or loaded machine before this fails. Single cycles over budget are
/// not asserted: this VM's kernel charges CPU time stolen by the hypervisor to the
/// running thread (no paravirt steal accounting), and the steal count's 10 ms tick is
/// too coarse to excuse a 2-10 ms stall.
#[allow(dead_code)] // used by some of the test binaries that include this module
pub fn assert_cycle_work_within_budget(report: &serde_json::Value) {
    let cycle = report["budget_table"]
        .as_array()
        .and_then(|rows| rows.iter().find(|r| r["stage"] == "cycle"))
        .unwrap_or_else(|| panic!("no cycle row: {}", report["budget_table"]));
    let (p99, budget) = (
        cycle["p99_us"].as_f64().unwrap(),
        cycle["budget_us"].as_f64().unwrap(),
    );
    assert!(
        p99 <= budget,
        "cycle work p99 {p99} us over its {budget} us budget"
    );
}

/// Prints a run's missed deadlines and overruns by cause (a `demo --json` report) and
/// returns the deadlines missed and the overruns by the loop's own work.
#[allow(dead_code)] // used by some of the test binaries that include this module
pub fn print_deadlines(report: &serde_json::Value) -> (u64, u64) {
    let c = &report["counters"];
    let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("counter {k}: {c}"));
    eprintln!(
        "missed deadlines {} (late starts {}, host stalls {}, steal {}, VM stalls {}); \
         overruns {} (host stalls {}, VM stalls {}); \
         most CPU in a cycle {} us (cycle {}); page faults in cycles {} (in {} cycles)",
        n("missed_deadlines"),
        n("late_start_misses"),
        n("host_stall_misses"),
        n("steal_misses"),
        n("vm_stall_misses"),
        n("cycle_overruns"),
        n("host_stall_overruns"),
        n("vm_stall_overruns"),
        n("max_cycle_cpu_ns") / 1000,
        n("max_cycle_cpu_at"),
        n("cycle_page_faults"),
        n("cycles_with_page_faults"),
    );
    let own_misses = n("missed_deadlines")
        - n("late_start_misses")
        - n("host_stall_misses")
        - n("steal_misses")
        - n("vm_stall_misses");
    let own_overruns = n("cycle_overruns") - n("host_stall_overruns") - n("vm_stall_overruns");
    (own_misses, own_overruns)
}

/// A scratch directory of this process's test `name` (`ap-hostile-<pid>-<name>` in the
/// temporary directory), created if missing.
#[allow(dead_code)] // used by some of the test binaries that include this module
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ap-hostile-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
