//! The world a replay test plays: the synthetic Panoptic world, the virtual camera that
//! turns it (or a replay store) into observations, store export, and the headless loop
//! (the offline twin of `demo`).

pub mod headless;
pub mod store_export;
pub mod virtual_camera;
pub mod world;
