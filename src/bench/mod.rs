//! `holorig bench ...`: benchmarks that print and save their tables.

#[cfg(feature = "gemm")]
pub mod cgh;
pub mod fusion;
#[cfg(feature = "gemm")]
pub mod plot;
#[cfg(feature = "gemm")]
pub mod workload;
