//! `holorig bench ...`: benchmarks that print and save their tables.

pub mod cgh;
pub mod plot;
pub mod workload;
