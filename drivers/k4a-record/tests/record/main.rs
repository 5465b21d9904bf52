//! The recordings' integration tests, one binary (each test still runs in a process of its own
//! under cargo-nextest): one link instead of six.

#[path = "../common/mod.rs"]
mod common;
mod corruption;
mod fuzz_regressions;
mod layout;
mod real_recording;
mod sdk_oracle;
mod writer;
