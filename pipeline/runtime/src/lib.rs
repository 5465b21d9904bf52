//! holorig's frame pipeline.
//!
//! Stage threads connected by bounded lock-free links ([`link`]); buffers recycled through
//! pools so the steady state allocates nothing; a slow stage makes frames drop (newest wins),
//! counted per stage, never memory grow; per-stage latency histograms ([`metrics`]); clean
//! shutdown with every thread joined ([`runtime`]).
//!
//! The stages, in order: capture sets grouped by device time ([`group`]), unprojection and
//! merging into one world-frame cloud ([`fuse`]), and per viewer the mapping into its hologram
//! frame with back-face selection and obliquity weighting, the Fresnel CGH and phase-only
//! encoding ([`viewer`]). [`rig`] wires them between RGB-D sources and SLM outputs; [`camera`] runs each source's thread,
//! surviving its faults.

pub mod camera;
pub mod clock;
pub mod drift;
pub mod fuse;
pub mod group;
pub mod link;
pub mod metrics;
pub mod reacquire;
pub mod remote;
pub mod rig;
pub mod runtime;
pub mod viewer;

pub use rig::{
    CaptureSnapshot, PipelineConfig, PipelineError, PipelineReport, RunningPipeline, ViewerError,
    ViewerSink, ViewerSlotInfo, ViewerSlots,
};
