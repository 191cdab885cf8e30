//! The command line's choices of the core enums: their `clap::ValueEnum` impls live
//! here, so that clap stays in the application layer and the core types carry no CLI
//! attributes. Each value is named as on the command line, with its help.

use crate::algo::agent::config::{Mode, PoseFrame, SameCamera, ViewReward, Viewpoint};
use crate::algo::agent::network::{Kernel, Precision};
use crate::io::mavlink::signing::SigningMode;
use crate::sim::virtual_camera::ClockMode;
use crate::sim::world::{SceneKind, Split};
use clap::builder::PossibleValue;

/// `impl clap::ValueEnum for $ty`, each variant with its command-line name and help.
macro_rules! value_enum {
    ($ty:ty { $($variant:ident => $name:literal : $help:literal),+ $(,)? }) => {
        impl clap::ValueEnum for $ty {
            fn value_variants<'a>() -> &'a [Self] {
                &[$(<$ty>::$variant),+]
            }

            fn to_possible_value(&self) -> Option<PossibleValue> {
                Some(match self {
                    $(<$ty>::$variant => PossibleValue::new($name).help($help)),+
                })
            }
        }
    };
}

value_enum!(Mode {
    Single => "s": "Single-target (Pose-DRL-S)",
    Multi => "m": "Multi-target (Pose-DRL-M)",
});

value_enum!(PoseFrame {
    Ego => "ego": "Rotated about the vertical so the current camera's azimuth is 0, like the ego-centric canvas (default)",
    World => "world": "The world's axes (weights made before this option existed)",
});

value_enum!(SameCamera {
    Keep => "keep": "Keep the revisit: it adds no estimate but costs a view",
    Random => "random": "Go to a random unvisited camera instead, as Max-Azim does",
});

value_enum!(Viewpoint {
    Angles => "angles": "Two angles relative to the current camera (von Mises draws), flown to the nearest camera (the paper's)",
    Candidates => "candidates": "A score per unvisited rig camera from the step and the camera's encoding (its direction, how it sees the people estimated so far, what it adds to their views); softmax draws",
});

value_enum!(ViewReward {
    End => "end": "The end reward 1 - err_k / err_1, shared by every view of the active-view (the paper's)",
    Gain => "gain": "The fused error's drop each view brings, over the first view's error; returns discounted by --view-discount",
    Expected => "expected": "Candidate head only: the expected drop over the softmax draw, every unvisited camera's drop from the truth in training; myopic",
});

value_enum!(Precision {
    F32 => "f32": "The weights as the file holds them (exact)",
    F16 => "f16": "The dense layers' weights rounded to IEEE half precision at load time, with f32 accumulation: half the bytes a forward pass streams",
});

value_enum!(Kernel {
    Portable => "portable": "Portable Rust, auto-vectorised for the build target",
    Avx2Fma => "avx2": "x86-64 AVX2 + FMA intrinsics (needs AVX2, FMA and F16C)",
    Avx512 => "avx512": "The AVX2 kernel with conv1 in AVX-512F (needs AVX-512F as well)",
});

value_enum!(ClockMode {
    TimeFreeze => "time-freeze": "The scene waits while the camera moves (the paper's setting)",
    RealTime => "real-time": "The scene moves on in real time",
});

value_enum!(SceneKind {
    Pose => "pose": "One person in varied full-body poses (\"Pose\" split)",
    Ultimatum => "ultimatum": "Three to five people standing and walking, occluding each other (\"Ultimatum\")",
    Mafia => "mafia": "Six to eight people in a circle, seated or standing, heavy occlusion (\"Mafia\")",
});

value_enum!(Split {
    Train => "train": "Scenes for training",
    Val => "val": "Scenes for validation and tuning",
    Test => "test": "Scenes for the final evaluation only",
});

value_enum!(SigningMode {
    Off => "off": "No signing: frames go out unsigned and incoming signatures are not checked",
    Sign => "sign": "Sign every outgoing frame; accept unsigned incoming frames, reject wrongly signed ones",
    Require => "require": "Sign every outgoing frame and accept only correctly signed incoming frames",
});
