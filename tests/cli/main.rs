//! The end-to-end tests of the `holorig` command and the live chain, one module per command or
//! theme, in one test binary (one build and link for all of them).

#[path = "../common/mod.rs"]
mod common;

mod bench_cli;
mod calibrate_cli;
mod cgh_cli;
mod check_config_cli;
mod control_cli;
mod demo_cli;
mod devices_cli;
mod distributed_cli;
mod engines_cli;
mod faults_cli;
mod inspect_cli;
mod live_cli;
mod record_cli;
mod run_cli;
mod slow_stage;
mod soak_cli;
mod stall_cli;
mod viewer_feed_cli;
