//! Fusion: eight depth+colour frames to one clean, dense, coloured point cloud with normals.
//!
//! Per camera, on its organised depth grid: unprojection and range crop ([`unproject`]),
//! preprocessing ([`prep`]: background, floor, flying pixels, outliers, colour), fast grid
//! normals and regularisation of sparse regions; then integration into the world frame with
//! illumination compensation and a budgeted merge ([`integrate`]). Every pixel removed is
//! counted under its reason ([`frame::Status`]).

pub mod change;
pub mod density;
pub mod frame;
pub mod fusion;
pub mod integrate;
pub mod knn;
pub mod normals;
pub mod prep;
pub mod regularise;
pub mod unproject;

pub use change::{ChangeConfig, ChangeConfigError, ChangeDetector, ChangeVerdict};
pub use frame::{CameraFrame, FrameIssue, Status, StatusCounts};
pub use fusion::{Fusion, FusionConfig, FusionReport};
pub use knn::KdTree;
pub use normals::{GridNormalConfig, GridNormalScratch, PaperNormalConfig, PaperNormals, View};
pub use prep::{PrepConfig, PrepReport, PrepTimings, Preprocessor};
pub use regularise::{RegulariseConfig, Regularised, Regulariser};
pub use unproject::CameraModel;
