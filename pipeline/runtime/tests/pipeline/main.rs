//! The pipeline's integration tests, one binary (each test still runs in a process of its
//! own under cargo-nextest): one link and one copy of the pipeline's generic code instead of
//! eight.

mod clock_sim;
mod common;
mod drift_sim;
mod engines;
mod faults;
mod hotplug;
mod reacquire;
mod stall;
mod viewer_slots;
