//! The calibration target and its detection.
//!
//! - [`board`]: ChArUco boards, planar or on the faces of a box (the paper's cuboid target), their
//!   corner ids and 3D positions (metres), read from a TOML board file.
//! - [`texture`]: each board's printed image (drawn by OpenCV) and the simulator's textured box.
//! - [`detect`]: [`BoardDetector`], and the OpenCV implementation: corners (id, sub-pixel pixel)
//!   and the target's pose in the camera.
//! - [`lift`]: colour pixels to 3D points through the depth image.
//! - [`intrinsics`]: camera intrinsics from an Azure Kinect calibration JSON or an OpenCV YAML.
//! - [`features`]: ORB matches between two colour images, lifted to 3D-3D pairs.
//! - [`markerless`]: relative poses of camera pairs from those pairs (RANSAC), chained into all.

pub mod board;
pub mod cv;
pub mod detect;
pub mod features;
pub mod image;
pub mod intrinsics;
pub mod lift;
pub mod markerless;
pub mod texture;

pub use board::{BoardError, BoardSpec, Dictionary, Target, TargetSpec};
pub use detect::{
    BoardDetector, CornerDetection, DetectError, Detections, OpencvDetector, TargetPose,
};
pub use image::GreyImage;
pub use lift::{DepthLifter, LiftedCorner};
