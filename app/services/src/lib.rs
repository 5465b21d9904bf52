//! The services around the live pipeline: the viewer control endpoint (HTTP/1.1 + JSON over a
//! Unix socket or TCP), live viewer position feeds (UDP or a Unix stream), the Prometheus
//! metrics endpoint, and what running under systemd needs (sd_notify, the watchdog's timing,
//! journald logging, the stop and reload signals), and the run loop's side of them ([`live`]:
//! starting them for a rig, sampling the pipeline, applying a reload). Each drives the pipeline only through its
//! viewer slots and reads it only through its reports.

pub mod control;
pub mod live;
pub mod prometheus;
pub mod stall;
pub mod systemd;
pub mod viewer_feed;

pub use control::{ControlServer, ViewerControl};
pub use live::{Overrides, Sampler, Services};
pub use prometheus::{MetricsServer, SharedSnapshot, Snapshot};
pub use stall::StallWatch;
pub use viewer_feed::{FeedFigures, ViewerFeeds};

/// Why a service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A socket, file or thread call failed: what was being done (naming the endpoint or
    /// file), and why.
    #[error(transparent)]
    Step(#[from] holorig_core::step::StepError),
    /// A socket or thread call failed where the step names itself.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A value of the rig file cannot be used, located where the file sets it.
    #[error(transparent)]
    Located(#[from] holorig_config::Located),
    /// An HTTP endpoint could not start.
    #[error(transparent)]
    Http(#[from] holorig_http::HttpError),
    /// The rig file does not re-read.
    #[error(transparent)]
    Rig(#[from] holorig_rig::RigError),
    /// The request is refused as it stands (a missing token, another server in the way).
    #[error("{0}")]
    Refused(String),
}

/// A service's result.
pub type Result<T, E = ServiceError> = std::result::Result<T, E>;

pub(crate) use holorig_core::step::Context;

/// Return a [`ServiceError::Refused`] with a formatted message.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::ServiceError::Refused(format!($($t)*)))
    };
}
pub(crate) use bail;
