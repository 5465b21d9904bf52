//! The counting allocator, installed in each allocation test binary of this crate.

pub use holorig_core::alloc_count::CountingAllocator;

/// Counts allocations while asked to.
#[global_allocator]
pub static ALLOC: CountingAllocator = CountingAllocator::new();
