//! The services around the live pipeline: the viewer control endpoint (HTTP/1.1 + JSON over a
//! Unix socket or TCP), live viewer position feeds (UDP or a Unix stream), the Prometheus
//! metrics endpoint, and what running under systemd needs (sd_notify, the watchdog's timing,
//! journald logging, the stop and reload signals). Each drives the pipeline only through its
//! viewer slots and reads it only through its reports.

pub mod control;
pub mod prometheus;
pub mod systemd;
pub mod viewer_feed;

pub use control::{ControlServer, ViewerControl};
pub use prometheus::{MetricsServer, SharedSnapshot, Snapshot};
pub use viewer_feed::{FeedFigures, ViewerFeeds};

/// Why a service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A socket, file or thread call failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done, naming the endpoint or file.
        what: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The request is refused as it stands (a missing token, another server in the way).
    #[error("{0}")]
    Refused(String),
}

impl From<std::io::Error> for ServiceError {
    fn from(source: std::io::Error) -> Self {
        Self::Io {
            what: "I/O".into(),
            source,
        }
    }
}

/// A service's result.
pub type Result<T, E = ServiceError> = std::result::Result<T, E>;

/// Name what an I/O call was doing when it failed.
pub(crate) trait Context<T> {
    /// With a fixed description.
    fn context(self, what: &str) -> Result<T>;
    /// With a description made only on failure.
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T>;
}

impl<T> Context<T> for std::io::Result<T> {
    fn context(self, what: &str) -> Result<T> {
        self.map_err(|source| ServiceError::Io {
            what: what.to_string(),
            source,
        })
    }

    fn with_context(self, what: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|source| ServiceError::Io {
            what: what(),
            source,
        })
    }
}

/// Return a [`ServiceError::Refused`] with a formatted message.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::ServiceError::Refused(format!($($t)*)))
    };
}
pub(crate) use bail;
