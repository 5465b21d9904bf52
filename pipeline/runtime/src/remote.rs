//! The pipeline split across hosts: the fusion host hands each fused cloud to a [`CloudSink`]
//! (its own stage, so a slow link never holds the fusion up), a CGH host takes its clouds from
//! a [`CloudSource`] instead of cameras, and either reports its link through [`LinkStatus`].
//! The traits name no transport: the rig's assembly implements them over its network link.

use crate::fuse::FusedCloud;
use holorig_core::source::RgbdSource;
use holorig_core::transform::RigidTransform;
use std::time::Duration;

/// Where a fused cloud goes besides this host's viewers (the CGH hosts).
pub trait CloudSink: Send + 'static {
    /// Sends `cloud` (or queues it in place of one not yet sent); never waits for the network
    /// longer than it takes to hand the frame over. An error names the capture set.
    fn publish(&mut self, cloud: &FusedCloud) -> Result<(), String>;
}

/// Where a CGH host's fused clouds come from (the fusion host).
pub trait CloudSource: Send + 'static {
    /// Waits at most `timeout` for a cloud newer than the last one taken; whether one came.
    fn wait(&mut self, timeout: Duration) -> bool;

    /// Decodes the cloud [`CloudSource::wait`] found into `out`, reusing its buffers, with
    /// [`FusedCloud::origin`] set to when its capture set's first frame arrived (where the
    /// hosts' clocks allow; else when the cloud did). A bad frame is an error naming what was
    /// wrong; the caller drops `out` and keeps its last good cloud.
    fn decode(&mut self, out: &mut FusedCloud) -> Result<(), String>;
}

/// The state of a host's link, for reports, metrics and the status line.
pub trait LinkStatus: Send + Sync {
    /// Figures now.
    fn report(&self) -> LinkReport;
}

/// One host of a split rig as another sees it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PeerReport {
    /// The host's name in the rig file.
    pub host: String,
    /// Its liveliness tokens are all there.
    pub up: bool,
    /// Times it went away.
    pub losses: u64,
    /// Seconds since it went away (while it is away).
    pub down_for_s: Option<f64>,
}

/// A host's link: what crossed it and which hosts it sees.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkReport {
    /// This host's name.
    pub host: String,
    /// Cloud frames sent (fusion host) or received (CGH host).
    pub clouds: u64,
    /// Bytes of those frames.
    pub bytes: u64,
    /// Whole frames dropped because a newer one replaced them (newest wins).
    pub replaced: u64,
    /// Frames the link refused (sender) or that did not decode (receiver).
    pub failed: u64,
    /// Seconds since the last cloud was sent or received (`None` before the first).
    pub last_cloud_age_s: Option<f64>,
    /// Encoded holograms this host received for the SLMs it hosts and showed there (slots
    /// computed on another host).
    pub holograms_relayed: u64,
    /// The other hosts this one depends on or serves.
    pub peers: Vec<PeerReport>,
}

impl LinkReport {
    /// The hosts that are away now.
    pub fn lost(&self) -> Vec<&str> {
        self.peers
            .iter()
            .filter(|p| !p.up)
            .map(|p| p.host.as_str())
            .collect()
    }
}

/// Where the pipeline's fused clouds come from.
pub enum Front {
    /// Cameras on this host, grouped and fused here; each cloud also goes to `publish`.
    Cameras {
        /// One per camera, in rig order.
        sources: Vec<Box<dyn RgbdSource>>,
        /// Depth camera to world, per camera.
        extrinsics: Vec<RigidTransform>,
        /// The CGH hosts' link (`None`: every viewer is computed here).
        publish: Option<Box<dyn CloudSink>>,
    },
    /// Another host's fusion: this host only computes and shows holograms.
    Clouds(Box<dyn CloudSource>),
}
