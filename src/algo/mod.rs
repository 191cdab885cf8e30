//! Pure algorithms: no I/O, no clock, no allocation where the loop calls them. Time and
//! data come in as arguments.

pub mod agent;
pub mod coverage;
pub mod front;
pub mod fusion;
pub mod matching;
pub mod motion;
pub mod policy;
pub mod rig;
pub mod scoring;
pub mod skeleton;
pub mod tracking;
