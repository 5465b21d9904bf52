//! Shared vocabulary of holorig.
//!
//! Everything that more than one pipeline stage, driver or simulator needs lives here: the Azure
//! Kinect camera model, rigid transforms, capture and point-cloud buffers, the two hardware traits
//! ([`RgbdSource`] and [`SlmOutput`]), buffer pools, a seeded RNG and PNG/PLY I/O.
//!
//! Units: lengths in metres (`_m`), times in microseconds (`_us`), angles in radians, depth
//! images in the Azure Kinect's native `u16` millimetres.

pub mod alloc_count;
pub mod camera;
pub mod capture;
pub mod cloud;
pub mod color;
pub mod cuboid;
pub mod hash;
pub mod image_io;
pub mod noise;
pub mod pixel;
pub mod ply;
pub mod pool;
pub mod rng;
pub mod scratch;
pub mod slm;
pub mod source;
pub mod step;
pub mod transform;
pub mod viewer;

pub use camera::{CameraCalibration, DeviceCalibration, DistortionModel, Intrinsics};
pub use capture::{Capture, ColorImage, DepthImage};
pub use cloud::PointCloud;
pub use pool::{Pool, Pooled, SharedPool};
pub use rng::Rng;
pub use slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
pub use source::{RgbdSource, SourceError};
pub use transform::RigidTransform;
