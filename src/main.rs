//! The `active-pose` binary.

use clap::Parser;
use std::process::ExitCode;

/// mimalloc rather than glibc's allocator: training allocates and frees hundreds of MB
/// of tensors per update (candle allocates every op's output), which glibc hands back
/// to the kernel and then page-faults in again (a fifth of a training run's time). The
/// control loop does not allocate after start-up, so its timing does not depend on the
/// allocator.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (`mimalloc.h`: after `eager_commit_delay`, 14, and
/// before `use_numa_nodes`, 16, which `libmimalloc-sys` names).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// mimalloc's `mi_option_arena_eager_commit` (`mimalloc.h`: after `eager_commit`, 3).
const MI_OPTION_ARENA_EAGER_COMMIT: libmimalloc_sys::mi_option_t = 4;

/// Runs before `main` and before the Rust runtime's first allocation (an `.init_array`
/// entry, as a C constructor), when mimalloc reserves its first arena: reserved address
/// space is committed only when used, so that `mlockall` at the control loop's start
/// locks what the process uses, not the whole 1 GiB arena (seconds of page faults
/// that starve a drone of setpoints, and a controller resident at 1 GiB).
extern "C" fn set_allocator_options() {
    // SAFETY: sets a process-wide allocator option; any value is valid for it.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_ARENA_EAGER_COMMIT, 0) };
}

#[used]
#[unsafe(link_section = ".init_array")]
static SET_ALLOCATOR_OPTIONS: extern "C" fn() = set_allocator_options;

fn main() -> ExitCode {
    // candle's element-wise ops run on a pool of its own whose idle threads spin, beside
    // the trainer's rayon pool that already spreads the work over the cores (conv
    // blocks, gemm, rollouts); with both, training ran at two thirds of the speed on two
    // cores. `CANDLE_NUM_THREADS` set by the user is kept.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: the first statement of `main`: no other thread exists yet to read
        // the environment.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    // Freed memory stays with the process (-1: never purged), so that the next update's
    // tensors reuse it without page faults; the peak is what training needs anyway.
    // SAFETY: sets a process-wide allocator option; any value is valid for it.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    // iceoryx2 logs to stderr on its own; keep only its errors.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = active_pose::app::Cli::parse();
    match active_pose::app::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
