//! Helpers of the `cli_*` test binaries, which run the real `active-pose` binary:
//! the fixture paths, a scratch directory per test, running the binary and checking
//! how it succeeded or failed, and a tiny trained policy. Included with `#[path]` by
//! `tests/cli_input_errors.rs`, `tests/cli_commands.rs`, `tests/cli_policy_step.rs` and
//! `tests/cli_training.rs` (not from `mod.rs`: the other test binaries do not run the
//! CLI).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The real sample files of sequence 160906_band1.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/panoptic/160906_band1")
}

pub fn calibration_fixture() -> PathBuf {
    fixtures().join("calibration_160906_band1.json")
}

pub fn bodies_fixture_dir() -> PathBuf {
    fixtures().join("hdPose3d_stage1_coco19")
}

/// A scratch directory unique to one test of this process, removed on drop.
pub struct Scratch {
    dir: PathBuf,
}

impl Scratch {
    pub fn new(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "active-pose-cli-test-{}-{test}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self { dir }
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Writes `text` to `name` in the scratch directory (creating sub-folders).
    #[allow(dead_code)] // used by some of the test binaries that include this module
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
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
pub fn active_pose() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_active-pose"));
    cmd.env_remove("RUST_LOG").env_remove("RUST_BACKTRACE");
    cmd
}

pub fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("cannot start the active-pose binary")
}

/// Runs a command that must succeed and returns its stdout.
pub fn success(cmd: &mut Command) -> String {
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
pub fn failure(cmd: &mut Command) -> String {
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
pub fn assert_mentions(err: &str, needles: &[&str]) {
    for needle in needles {
        assert!(err.contains(needle), "expected {needle:?} in:\n{err}");
    }
}

/// `path.display()` as a string, for matching messages.
pub fn shown(path: &Path) -> String {
    path.display().to_string()
}

/// `eval --mode MODE --policy PATH`, which must fail cleanly; returns its stderr.
pub fn eval_failure(mode: &str, policy: &Path) -> String {
    failure(
        active_pose()
            .args(["eval", "--mode", mode, "--policy"])
            .arg(policy),
    )
}

/// `eval` of an S-mode policy on the smallest table: 1 seed, 1 scene, 1 sequence.
#[allow(dead_code)] // used by some of the test binaries that include this module
pub const TINY_EVAL_S: [&str; 9] = [
    "eval",
    "--mode",
    "s",
    "--seeds",
    "1",
    "--scenes",
    "1",
    "--sequences",
    "1",
];

/// A tiny training run (2 updates) that writes a real policy file.
pub fn tiny_policy(s: &Scratch, mode: &str) -> PathBuf {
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

/// Writes a little-endian f32 `.npy` of `shape` named `name` in the scratch directory,
/// its values deterministic in [-1, 1] (a sine of the index and `seed`).
#[allow(dead_code)] // used by some of the test binaries that include this module
pub fn write_npy(s: &Scratch, name: &str, shape: &[usize], seed: u32) -> PathBuf {
    use ndarray_npy::WriteNpyExt;
    let len = shape.iter().product::<usize>();
    let values = (0..len)
        .map(|i| ((i as f32) * 0.618 + seed as f32 * 1.7).sin())
        .collect();
    let a = ndarray::ArrayD::from_shape_vec(ndarray::IxDyn(shape), values).unwrap();
    let path = s.path(name);
    let file = std::fs::File::create(&path).unwrap();
    a.write_npy(std::io::BufWriter::new(file)).unwrap();
    path
}
