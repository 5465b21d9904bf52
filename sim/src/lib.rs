//! Synthetic scene and rig with ground truth.
//!
//! - [`scene`]: a textured person (or a PLY mesh) on a floor in a walled room, moving over time.
//! - [`rig`]: eight virtual Azure Kinects on two rings (0.7 m and 1.7 m), wired-sync timing with
//!   160 us subordinate delays, per-device clocks with offset, drift and jitter.
//! - [`device`]: the virtual camera, an [`holorig_core::RgbdSource`], rendering depth through the
//!   real distortion model and colour at 720p.
//! - [`target`]: a box with images on its faces (the calibration target), rendered by both cameras.
//! - [`noise`]: the Azure Kinect-like depth noise model and its sources.
//! - [`faults`]: fault injection: a source or SLM output that stops, stalls, sends garbage,
//!   restarts its clock, disappears, blocks or panics on a schedule.
//!
//! Seeded and deterministic: the same seed gives the same bytes, whatever the thread timing.

pub mod calib_target;
pub mod device;
pub mod faults;
pub mod geometry;
pub mod looped;
pub mod noise;
pub mod rig;
pub mod scene;
pub mod target;

pub use device::{GroundTruthFrame, SimCamera};
pub use holorig_core::source::Pacing;
pub use looped::LoopedCamera;
pub use noise::DepthNoise;
pub use rig::{RigConfig, SimRig};
pub use scene::Scene;
pub use target::{FaceTexture, Texture, TexturedBox};
