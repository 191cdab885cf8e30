//! `firmware-sim`: the hardware-in-the-loop world of active-pose. It will play the
//! vehicle (gimbal or drone) over MAVLink and the camera over iceoryx2 shared memory,
//! replaying CMU Panoptic time-freezes or the built-in synthetic Panoptic world.
//!
//! Status: the vehicle and camera emulation are not built yet (issue 4). Until then
//! this binary only says so and exits with status 2, so no script mistakes it for a
//! running simulator.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let about = "firmware-sim: the active-pose hardware-in-the-loop world (vehicle over MAVLink, \
                 camera over iceoryx2).";
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!(
            "{about}\n\nNOT BUILT YET: the MAVLink vehicle and the virtual camera arrive with the \
                  real-time pipeline (issue 4).\n\nUsage: firmware-sim --config <FILE>"
        );
        return ExitCode::SUCCESS;
    }
    if args.iter().any(|a| a == "--version" || a == "-V") {
        println!("firmware-sim {}", env!("CARGO_PKG_VERSION"));
        return ExitCode::SUCCESS;
    }
    eprintln!(
        "firmware-sim: not built yet: the vehicle and camera emulation arrive with the real-time \
         pipeline (issue 4); world statistics are available now via `active-pose world stats`"
    );
    // The world it will play is the one in the library; referencing it here keeps the
    // dependency real and checked by the compiler.
    let _ = active_pose::world::SceneKind::ALL;
    ExitCode::from(2)
}
