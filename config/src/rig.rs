//! The rig file: one TOML document describing a whole appliance run — where frames come from
//! (the synthetic rig, recordings, or Azure Kinects by serial with their modes and wired-sync
//! roles), the extrinsics file, fusion thresholds and the point budget, the viewers (fixed
//! positions or a live position feed), one SLM per viewer (output kind, monitor, serial control,
//! geometry, wavelengths, LUTs), the CGH method and its knobs, queues, logging, metrics and the
//! control endpoint. Every key has a default where one makes sense (an empty file runs the
//! synthetic rig); `config/rig.toml` spells every key out.
//!
//! [`Rig::load`] parses, resolves relative paths against the file's directory and validates;
//! every error it returns carries the file, line, column and key path ([`Located`]), and it
//! reports all the errors it finds, not only the first (type errors first; the range and
//! cross-checks run once every section has the right types).
//!
//! Units: metres, microseconds, radians; wavelengths in metres.

use crate::extrinsics::Extrinsics;
use crate::locate::{ConfigErrors, Located, Locator};
pub use holorig_cgh::{Cull, Encoding, Method, Zone};
pub use holorig_core::slm::MonitorSelector;
pub use holorig_core::source::Pacing;
pub use holorig_k4a_calibration::{ColorFormat, ColorResolution, DepthMode, SyncRole};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The most cameras a rig may have (the Azure Kinect's wired-sync chain limit).
pub use holorig_core::source::MAX_CAMERAS;

/// The synthetic rig's depth noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Noise {
    /// The Azure Kinect-like model (range- and angle-dependent, multipath, flying pixels).
    #[default]
    Kinect,
    /// Exact depth.
    None,
}

/// `[source.sim]`: the synthetic eight-camera rig.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    /// Seed of every random draw.
    pub seed: u64,
    /// Frames per camera before the run ends (0: endless).
    pub frames: u64,
    /// Depth noise model.
    pub noise: Noise,
    /// Radius of the outer camera ring, metres.
    pub ring_radius_m: f64,
    /// Where the cameras stand around the object, degrees from +x: one camera per angle on
    /// each of the two rings (1 to 4 angles: 2 to 8 cameras).
    pub azimuths_deg: Vec<f64>,
    /// Deliver frames at 30 fps (true) or as fast as the pipeline takes them (live rendering
    /// only: looped cameras always run at 30 fps).
    pub real_time: bool,
    /// Frames each camera renders at start and then plays in a loop at 30 fps with fresh
    /// timestamps, as a real device delivers them (0: render every frame live, far slower than
    /// 30 fps on a small machine).
    pub loop_frames: u32,
    /// Film this mesh (PLY with faces) instead of the built-in person.
    pub mesh: Option<PathBuf>,
    /// Factor from the mesh's units to metres.
    pub mesh_scale: f64,
}

impl Default for SimSection {
    fn default() -> Self {
        Self {
            seed: 1,
            frames: 15,
            noise: Noise::Kinect,
            ring_radius_m: 1.7,
            azimuths_deg: vec![45.0, 135.0, 225.0, 315.0],
            real_time: true,
            loop_frames: 8,
            mesh: None,
            mesh_scale: 1.0,
        }
    }
}

/// `[fusion]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionSection {
    /// Depth range kept, metres.
    pub range_m: [f64; 2],
    /// World box kept, min corner, metres.
    pub roi_min_m: [f64; 3],
    /// World box kept, max corner, metres.
    pub roi_max_m: [f64; 3],
    /// Merge voxel edge, metres.
    pub voxel_m: f64,
    /// Most points in the fused cloud.
    pub point_budget: usize,
    /// Frames of the empty scene each camera's background model is learned from at start
    /// (0 = no background model; the box and the floor fit still apply).
    pub background_frames: u32,
}

impl Default for FusionSection {
    fn default() -> Self {
        Self {
            range_m: [0.1, 2.0],
            roi_min_m: [-0.7, -0.7, 0.03],
            roi_max_m: [0.7, 0.7, 2.1],
            voxel_m: 0.005,
            point_budget: 12_000,
            background_frames: 3,
        }
    }
}

/// `[preview]`: pictures of what the rig saw and showed, written when the run ends.
#[derive(Clone, Debug, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreviewSpec {
    /// The directory to write them to (relative to the rig file's directory); unset: none.
    pub dir: Option<PathBuf>,
}

/// Visible wavelengths accepted for the hologram and the SLMs, metres.
pub const WAVELENGTH_RANGE_M: (f64, f64) = (380e-9, 780e-9);

/// Two wavelengths closer than this are the same laser, metres.
const WAVELENGTH_MATCH_M: f64 = 0.5e-9;

/// Where frames come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// The synthetic eight-camera rig (`[source.sim]`).
    #[default]
    Sim,
    /// Azure Kinect recordings (`[source.recordings]`), one per camera in rig order.
    Recordings,
    /// Installed Azure Kinects, the `[[cameras]]` entries by serial.
    Devices,
}

/// `[source.recordings]`.
#[derive(Clone, Debug, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingsSection {
    /// The .mkv files, one per camera in rig order (relative to the rig file's directory).
    pub files: Vec<PathBuf>,
    /// Playback speed.
    pub pacing: Pacing,
}

/// `[source]`.
#[derive(Clone, Debug, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceSection {
    /// Which source runs.
    pub kind: SourceKind,
    /// The synthetic rig's knobs (used when `kind = "sim"`).
    pub sim: SimSection,
    /// The recordings (used when `kind = "recordings"`).
    pub recordings: RecordingsSection,
}

/// One `[[cameras]]` entry: an Azure Kinect by serial.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    /// The device's serial number (digits, as `holorig devices` lists it).
    pub serial: String,
    /// Depth mode.
    #[serde(default)]
    pub depth_mode: DepthMode,
    /// Colour pixel format.
    #[serde(default)]
    pub color_format: ColorFormat,
    /// Colour resolution.
    #[serde(default)]
    pub color_resolution: ColorResolution,
    /// Frames per second: 5, 15 or 30.
    #[serde(default = "default_fps")]
    pub fps: u32,
    /// Wired sync role.
    #[serde(default)]
    pub sync: SyncRole,
    /// Depth capture delay after the colour capture, microseconds (negative: depth first),
    /// within one frame period.
    #[serde(default)]
    pub depth_delay_off_color_us: i32,
    /// A subordinate's capture delay after the master's, microseconds, within one frame
    /// period; 0 unless subordinate.
    #[serde(default)]
    pub subordinate_delay_off_master_us: u32,
}

fn default_fps() -> u32 {
    30
}

/// `[hologram]`: what every viewer's hologram is.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HologramSpec {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixel pitch, metres.
    pub pitch_m: f64,
    /// Wavelengths, metres (each 380-780 nm).
    pub wavelengths_m: Vec<f64>,
    /// Distance of the object's centre from the hologram plane, metres.
    pub distance_m: f64,
    /// Fraction of the aperture the object fills, (0, 1].
    pub fill: f64,
}

impl Default for HologramSpec {
    fn default() -> Self {
        Self {
            width: 1920,
            height: 1080,
            pitch_m: 8e-6,
            wavelengths_m: vec![638e-9, 520e-9, 450e-9],
            distance_m: 0.03,
            fill: 0.85,
        }
    }
}

/// Where a viewer's live positions come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LiveSource {
    /// UDP datagrams to this address (`udp://IP:PORT`).
    Udp(SocketAddr),
    /// A Unix stream socket at this path (`unix:PATH`, relative to the rig file's directory).
    Unix(PathBuf),
}

impl TryFrom<String> for LiveSource {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        if let Some(addr) = s.strip_prefix("udp://") {
            return addr.parse().map(Self::Udp).map_err(|_| {
                format!("{s:?}: expected udp://IP:PORT, e.g. \"udp://127.0.0.1:9300\"")
            });
        }
        match s.strip_prefix("unix:") {
            Some(p) if !p.is_empty() => Ok(Self::Unix(PathBuf::from(p))),
            _ => Err(format!(
                "{s:?}: allowed forms are \"udp://IP:PORT\" and \"unix:PATH\""
            )),
        }
    }
}

impl<'de> Deserialize<'de> for LiveSource {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Self::try_from(String::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

/// One `[[viewers]]` entry.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewerSpec {
    /// Name for messages and metrics (default `viewerK`).
    #[serde(default)]
    pub name: Option<String>,
    /// Position, world metres: fixed, or the start position when `live` is set.
    #[serde(default)]
    pub position_m: Option<[f64; 3]>,
    /// A feed of live positions (world metres); the viewer waits at `position_m` until the
    /// first arrives.
    #[serde(default)]
    pub live: Option<LiveSource>,
    /// The feed's key, hex (at least [`MIN_FEED_KEY_BYTES`] bytes): every datagram must carry
    /// an HMAC-SHA256 under it and a growing sequence number. Required for a UDP feed on a
    /// non-loopback address.
    #[serde(default)]
    pub live_key: Option<String>,
}

/// Shortest viewer-feed key, bytes.
pub const MIN_FEED_KEY_BYTES: usize = 16;

/// A feed key's bytes from its hex text, or why it is not one.
pub fn feed_key_bytes(hex: &str) -> Result<Vec<u8>, String> {
    let hex = hex.trim();
    if !hex.len().is_multiple_of(2) {
        return Err(format!("{} hex digits: an even count is needed", hex.len()));
    }
    let bytes = (0..hex.len())
        .step_by(2)
        .map(|i| {
            hex.get(i..i + 2)
                .and_then(|d| u8::from_str_radix(d, 16).ok())
                .ok_or_else(|| format!("characters {}-{} are not hex digits", i + 1, i + 2))
        })
        .collect::<Result<Vec<u8>, String>>()?;
    if bytes.len() < MIN_FEED_KEY_BYTES {
        return Err(format!(
            "{} bytes: at least {MIN_FEED_KEY_BYTES} ({} hex digits)",
            bytes.len(),
            2 * MIN_FEED_KEY_BYTES
        ));
    }
    Ok(bytes)
}

/// What an SLM's holograms are written to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputKind {
    /// A borderless fullscreen window on the SLM's monitor.
    Window,
    /// PNG files in `path`.
    Png,
    /// Raw frames in the file `path`.
    Raw,
    /// Nothing (timing only).
    #[default]
    Null,
}

/// `[slms.serial]`: the SLM driver's control port.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialSpec {
    /// The port's device path, e.g. `/dev/ttyUSB0`.
    pub port: PathBuf,
    /// Line speed, bits per second.
    #[serde(default = "default_baud")]
    pub baud: u32,
}

fn default_baud() -> u32 {
    115_200
}

/// `[slms.geometry]`: the panel, which must match `[hologram]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PanelSection {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixel pitch, metres.
    pub pitch_m: f64,
    /// Bits per pixel of the panel's drive levels, 1 to 16.
    #[serde(default = "default_bit_depth")]
    pub bit_depth: u32,
}

fn default_bit_depth() -> u32 {
    8
}

/// One `[[slms]]` entry: the SLM of the viewer with the same index; entries beyond the
/// `[[viewers]]` are idle viewer slots, for viewers added while running.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlmSpec {
    /// Output kind.
    #[serde(default)]
    pub output: OutputKind,
    /// `png`: the directory; `raw`: the file (relative to the rig file's directory).
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// `window`: the monitor (none: the primary one).
    #[serde(default)]
    pub monitor: Option<MonitorSelector>,
    /// `window`: wait for vertical blank.
    #[serde(default = "yes")]
    pub vsync: bool,
    /// `window`: one wavelength per frame with a laser switch (false: all planes at once).
    #[serde(default)]
    pub colour_sequential: bool,
    /// The driver's serial control port, when it has one.
    #[serde(default)]
    pub serial: Option<SerialSpec>,
    /// The panel (none: the hologram's size and pitch, 8 bits).
    #[serde(default)]
    pub geometry: Option<PanelSection>,
    /// Wavelengths it is lit with, metres (none: the hologram's); must match the hologram's.
    #[serde(default)]
    pub wavelengths_m: Option<Vec<f64>>,
    /// One LUT file per wavelength (256 drive levels), relative to the rig file's directory.
    #[serde(default)]
    pub luts: Vec<PathBuf>,
    /// A gamma for a LUT computed instead of read (not with `luts`), > 0.
    #[serde(default)]
    pub gamma: Option<f64>,
    /// On a split rig (`[distribution]`), the host this SLM hangs off when it is not the host
    /// that computes its slot: the encoded holograms then cross to it.
    #[serde(default)]
    pub host: Option<String>,
}

fn yes() -> bool {
    true
}

impl Default for SlmSpec {
    /// A null output with the hologram's geometry and wavelengths.
    fn default() -> Self {
        Self {
            output: OutputKind::Null,
            path: None,
            monitor: None,
            vsync: true,
            colour_sequential: false,
            serial: None,
            geometry: None,
            wavelengths_m: None,
            luts: Vec::new(),
            gamma: None,
            host: None,
        }
    }
}

/// `[cgh] incremental`: whether each viewer's field is kept and updated by the points that
/// came and went (the Fresnel CGH is linear in its points) instead of recomputed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Incremental {
    /// `false`: every hologram recomputed.
    Off,
    /// `true`: always kept, with the fixed rules (a diff above half the points or every
    /// `incremental_full_every` updates recomputes); the fast method on the CPU only.
    On,
    /// `"auto"`: kept where the method allows it (fast, on the CPU; otherwise off) and judged
    /// by measurement: the cheaper of a diff and a recompute as timed, standing by while the
    /// scene changes everywhere, the drift measured at each periodic recompute and held above
    /// `min_psnr_db` (see `holorig_cgh::IncrementalConfig::min_psnr_db`).
    #[default]
    Auto,
}

impl<'de> Deserialize<'de> for Incremental {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Incremental;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("true, false or \"auto\"")
            }
            fn visit_bool<E: serde::de::Error>(self, v: bool) -> Result<Incremental, E> {
                Ok(if v { Incremental::On } else { Incremental::Off })
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Incremental, E> {
                match v {
                    "auto" => Ok(Incremental::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// `[cgh]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CghSpec {
    /// Method.
    pub method: Method,
    /// Zone (`wrp` needs `nyquist`).
    pub zone: Zone,
    /// Culling.
    pub cull: Cull,
    /// Obliquity weighting (paper eq. 7).
    pub angle_weight: bool,
    /// Encoding.
    pub encoding: Encoding,
    /// `wrp`: distance of the recording plane in front of the nearest point, metres, > 0.
    pub wrp_distance_m: f64,
    /// `layers`: depth planes, 1 to 65536.
    pub layers: usize,
    /// `occlusion` and `all`: the z-buffer's cell, hologram pixels (a point is hidden behind
    /// nearer points within two cells of depth).
    pub cull_cell_px: f64,
    /// Compute the holograms on the GPU (the fast method and WRP's sum; the others stay on
    /// the CPU).
    pub gpu: bool,
    /// The GPU adapter, by part of its name (none: `HOLORIG_GPU_ADAPTER`, else the best one).
    pub gpu_adapter: Option<String>,
    /// Keep each viewer's field and update it by the points that came and went instead of
    /// recomputing it: `true`, `false` or `"auto"`.
    pub incremental: Incremental,
    /// `incremental`: updates between full recomputes (bounding the f32 drift), 1 to 10000.
    pub incremental_full_every: u32,
    /// `auto`: the least PSNR of what the viewer sees (the hologram's reconstruction against
    /// the exact field's), dB, 10 to 150.
    pub min_psnr_db: f64,
    /// `auto`: seconds between the engine's measurement rounds, 0.5 to 3600.
    pub auto_refresh_s: f64,
}

impl Default for CghSpec {
    fn default() -> Self {
        Self {
            method: Method::Fast,
            zone: Zone::Nyquist,
            cull: Cull::Backface,
            angle_weight: true,
            encoding: Encoding::Phase,
            wrp_distance_m: 2e-3,
            layers: 32,
            cull_cell_px: 4.0,
            gpu: false,
            gpu_adapter: None,
            incremental: Incremental::Auto,
            incremental_full_every: 50,
            min_psnr_db: holorig_cgh::DEFAULT_MIN_PSNR_DB,
            auto_refresh_s: holorig_cgh::DEFAULT_REFRESH_S,
        }
    }
}

/// `[pipeline]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSpec {
    /// Capacity of each link between stages, 1 to 64.
    pub queue_depth: usize,
    /// How long a capture may take before the camera counts as stalled, microseconds.
    pub capture_timeout_us: u64,
    /// Worker threads for fusion and CGH (0: one per core).
    pub threads: usize,
    /// The progress watchdog: a stage with work (an item in hand or waiting) that finishes
    /// nothing for this long is stalled: a metric, one log line, a thread dump, no more pets
    /// of systemd's watchdog, the status line naming it. Seconds; 0 turns it off.
    pub stage_stall_s: f64,
    /// Where a stall's thread dump is written (`holorig-stall-STAGE-UNIXTIME-N.txt`; default
    /// the system's temporary folder); relative to the rig file's directory.
    pub stall_dump_dir: Option<PathBuf>,
}

impl Default for PipelineSpec {
    fn default() -> Self {
        Self {
            queue_depth: 2,
            capture_timeout_us: 1_000_000,
            threads: 0,
            stage_stall_s: 30.0,
            stall_dump_dir: None,
        }
    }
}

/// Log levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogLevel {
    /// Errors only.
    Error,
    /// Warnings and errors.
    #[default]
    Warn,
    /// Progress.
    Info,
    /// Detail.
    Debug,
    /// Everything.
    Trace,
}

/// Whether logs go to the systemd journal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Journald {
    /// To journald when `$JOURNAL_STREAM` says stderr is the journal and its socket answers;
    /// stderr otherwise.
    #[default]
    Auto,
    /// To journald; failing when its socket does not answer.
    On,
    /// To stderr.
    Off,
}

/// `[logging]`.
#[derive(Clone, Debug, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggingSpec {
    /// Level (`HOLORIG_LOG` overrides it).
    pub level: LogLevel,
    /// Journal.
    pub journald: Journald,
}

/// `[metrics]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsSpec {
    /// Serve Prometheus metrics.
    pub enabled: bool,
    /// Where, `IP:PORT`.
    pub listen: SocketAddr,
    /// Print a one-line status to stderr each second.
    pub status_line: bool,
}

impl Default for MetricsSpec {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: SocketAddr::from(([127, 0, 0, 1], 9187)),
            status_line: true,
        }
    }
}

/// Where the control endpoint listens.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// A Unix socket at this path (`unix:PATH`, relative to the rig file's directory).
    Unix(PathBuf),
    /// TCP on this address (`IP:PORT`).
    Tcp(SocketAddr),
}

impl std::str::FromStr for Endpoint {
    type Err = String;

    /// `unix:PATH` or `IP:PORT`; the error names the text and the allowed forms.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.strip_prefix("unix:") {
            Some(p) if !p.is_empty() => Ok(Self::Unix(PathBuf::from(p))),
            _ => s
                .parse()
                .map(Self::Tcp)
                .map_err(|_| format!("{s:?}: allowed forms are \"unix:PATH\" and \"IP:PORT\"")),
        }
    }
}

impl<'de> Deserialize<'de> for Endpoint {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

/// `[control]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSpec {
    /// Serve the control endpoint.
    pub enabled: bool,
    /// Where.
    pub listen: Endpoint,
    /// Shared secret the client must send; required (16 characters or more) when `listen` is
    /// not a loopback address.
    pub token: Option<String>,
}

impl Default for ControlSpec {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: Endpoint::Unix(PathBuf::from("holorig-control.sock")),
            token: None,
        }
    }
}

/// What an injected fault does (`[[faults]]` `fault`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Camera: no more frames (every later capture times out).
    Stop,
    /// Camera: one capture blocks for `duration_s`, then frames go on.
    Stall,
    /// Camera: the next capture is malformed as `garbage` says.
    Garbage,
    /// Camera: every later timestamp moves by `jump_us` (a restarted device clock).
    TimestampJump,
    /// Camera: the device is lost for `duration_s`, then delivers again.
    Disappear,
    /// Camera or SLM: the driver panics once.
    Panic,
    /// SLM: one `present` blocks for `duration_s`.
    Block,
    /// SLM: one `present` fails.
    Error,
}

impl FaultKind {
    /// The kinds a camera fault may be.
    pub const CAMERA: &[FaultKind] = &[
        Self::Stop,
        Self::Stall,
        Self::Garbage,
        Self::TimestampJump,
        Self::Disappear,
        Self::Panic,
    ];
    /// The kinds an SLM fault may be.
    pub const SLM: &[FaultKind] = &[Self::Block, Self::Error, Self::Panic];

    /// Its name in the rig file.
    pub fn name(self) -> &'static str {
        match self {
            Self::Stop => "stop",
            Self::Stall => "stall",
            Self::Garbage => "garbage",
            Self::TimestampJump => "timestamp_jump",
            Self::Disappear => "disappear",
            Self::Panic => "panic",
            Self::Block => "block",
            Self::Error => "error",
        }
    }
}

/// How a `fault = "garbage"` capture is malformed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GarbageKind {
    /// The depth image at half its size.
    WrongSize,
    /// Random depth values.
    RandomDepth,
    /// An empty colour buffer.
    EmptyColor,
    /// Device timestamp 0.
    ZeroTimestamp,
    /// A timestamp before the previous capture's.
    BackwardTimestamp,
}

/// One `[[faults]]` entry: a fault injected into a synthetic or recorded camera (`camera`) or
/// an SLM output (`slm`), for fault drills and tests.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// The camera (index in rig order) the fault is injected into.
    #[serde(default)]
    pub camera: Option<usize>,
    /// The SLM (index in `[[slms]]` order) the fault is injected into.
    #[serde(default)]
    pub slm: Option<usize>,
    /// Camera: fire after this many captures were delivered.
    #[serde(default)]
    pub at_capture: Option<u64>,
    /// Camera: fire this long after the camera started, seconds.
    #[serde(default)]
    pub after_s: Option<f64>,
    /// SLM: fire at this frame (counted from 0).
    #[serde(default)]
    pub at_frame: Option<u64>,
    /// What goes wrong.
    pub fault: FaultKind,
    /// `stall`, `disappear`, `block`: how long, seconds.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// `garbage`: how the capture is malformed.
    #[serde(default)]
    pub garbage: Option<GarbageKind>,
    /// `timestamp_jump`: how far the timestamps move, microseconds (negative: back).
    #[serde(default)]
    pub jump_us: Option<i64>,
}

/// The longest injected stall, disappearance or block, seconds (an hour).
pub const MAX_FAULT_DURATION_S: f64 = 3600.0;

/// A validated rig file, its relative paths resolved against the file's directory.
#[derive(Clone, Debug)]
pub struct Rig {
    /// The rig file.
    pub path: PathBuf,
    /// `[source]`.
    pub source: SourceSection,
    /// `[[cameras]]` (with `source.kind = "devices"`), in rig order.
    pub cameras: Vec<CameraSection>,
    /// The extrinsics file (required for recordings and devices; with the sim it replaces
    /// the ground truth).
    pub extrinsics: Option<PathBuf>,
    /// `[fusion]`.
    pub fusion: FusionSection,
    /// `[hologram]`.
    pub hologram: HologramSpec,
    /// `[cgh]`.
    pub cgh: CghSpec,
    /// `[[viewers]]`.
    pub viewers: Vec<ViewerSpec>,
    /// `[[slms]]`: one per viewer in viewer order (a null output each when the file has none),
    /// then the idle slots (SLMs with no viewer at start, for viewers added while running).
    pub slms: Vec<SlmSpec>,
    /// `[pipeline]`.
    pub pipeline: PipelineSpec,
    /// `[logging]`.
    pub logging: LoggingSpec,
    /// `[metrics]`.
    pub metrics: MetricsSpec,
    /// `[control]`.
    pub control: ControlSpec,
    /// `[[faults]]`: faults injected into sim or recorded cameras and SLM outputs.
    pub faults: Vec<FaultSpec>,
    /// `[preview]`.
    pub preview: PreviewSpec,
    /// `[distribution]`: the rig split across hosts (`None`: one process, no network).
    pub distribution: Option<crate::distribution::DistributionSpec>,
    locator: Locator,
}

/// The top-level keys, for the unknown-key message.
const TOP_KEYS: &[&str] = &[
    "source",
    "cameras",
    "extrinsics",
    "fusion",
    "hologram",
    "cgh",
    "viewers",
    "slms",
    "pipeline",
    "logging",
    "metrics",
    "control",
    "faults",
    "preview",
    "distribution",
];

impl Rig {
    /// Read, parse, resolve and validate a rig file.
    pub fn load(path: &Path) -> Result<Rig, ConfigErrors> {
        let name = path.display().to_string();
        let text = crate::read_bounded(path).map_err(|e| {
            ConfigErrors(vec![Located {
                file: name.clone(),
                line: 1,
                column: 1,
                key: String::new(),
                message: format!("cannot read the rig file: {e}"),
            }])
        })?;
        Self::parse(&text, path)
    }

    /// Parse, resolve and validate rig-file text; `path` names it in errors and its directory
    /// anchors relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Rig, ConfigErrors> {
        let name = path.display().to_string();
        let (root, syntax) = toml::de::DeTable::parse_recoverable(text);
        if !syntax.is_empty() {
            let loc = Locator::empty(&name, text);
            return Err(sorted(
                syntax.iter().map(|e| loc.from_toml(e, "")).collect(),
            ));
        }
        let loc = Locator::new(&name, text, &root);
        let mut errors = Vec::new();
        let mut rig = Rig {
            path: path.to_path_buf(),
            source: SourceSection::default(),
            cameras: Vec::new(),
            extrinsics: None,
            fusion: FusionSection::default(),
            hologram: HologramSpec::default(),
            cgh: CghSpec::default(),
            viewers: default_viewers(),
            slms: Vec::new(),
            pipeline: PipelineSpec::default(),
            logging: LoggingSpec::default(),
            metrics: MetricsSpec::default(),
            control: ControlSpec::default(),
            faults: Vec::new(),
            preview: PreviewSpec::default(),
            distribution: None,
            locator: Locator::default(),
        };
        // Each section on its own, so one bad section does not hide another's errors.
        for (k, v) in root.get_ref() {
            let key = k.get_ref().as_ref();
            let e = &mut errors;
            match key {
                "source" => set(&mut rig.source, one(v, key, &loc, e)),
                "extrinsics" => rig.extrinsics = one(v, key, &loc, e),
                "fusion" => set(&mut rig.fusion, one(v, key, &loc, e)),
                "hologram" => set(&mut rig.hologram, one(v, key, &loc, e)),
                "cgh" => set(&mut rig.cgh, one(v, key, &loc, e)),
                "pipeline" => set(&mut rig.pipeline, one(v, key, &loc, e)),
                "logging" => set(&mut rig.logging, one(v, key, &loc, e)),
                "metrics" => set(&mut rig.metrics, one(v, key, &loc, e)),
                "control" => set(&mut rig.control, one(v, key, &loc, e)),
                "preview" => set(&mut rig.preview, one(v, key, &loc, e)),
                "distribution" => rig.distribution = one(v, key, &loc, e),
                "cameras" => rig.cameras = many(v, key, &loc, e),
                "viewers" => rig.viewers = many(v, key, &loc, e),
                "slms" => rig.slms = many(v, key, &loc, e),
                "faults" => rig.faults = many(v, key, &loc, e),
                _ => e.push(loc.at_key(
                    key,
                    format!(
                        "unknown key; allowed top-level keys are {}",
                        quoted_list(TOP_KEYS)
                    ),
                )),
            }
        }
        if !errors.is_empty() {
            return Err(sorted(errors));
        }
        rig.resolve_paths();
        if rig.slms.is_empty() && !loc.has("slms") {
            rig.slms = vec![SlmSpec::default(); rig.viewers.len()];
        }
        rig.locator = loc;
        let errors = rig.check();
        if errors.is_empty() {
            Ok(rig)
        } else {
            Err(sorted(errors))
        }
    }

    /// An error about `key` (a path like `slms[1].monitor`) located where the file sets it,
    /// for consumers that find a problem later (a monitor missing at start-up).
    pub fn error_at(&self, key: &str, message: String) -> Located {
        self.locator.at_value(key, message)
    }

    /// A one-line summary: cameras, viewers, SLMs, method.
    pub fn summary(&self) -> String {
        let cameras = format!(
            "{} cameras ({})",
            self.camera_count(),
            match self.source.kind {
                SourceKind::Sim => "synthetic rig",
                SourceKind::Recordings => "recordings",
                SourceKind::Devices => "devices",
            }
        );
        let live = self.viewers.iter().filter(|v| v.live.is_some()).count();
        let outputs: Vec<&str> = self
            .slms
            .iter()
            .map(|s| match s.output {
                OutputKind::Window => "window",
                OutputKind::Png => "png",
                OutputKind::Raw => "raw",
                OutputKind::Null => "null",
            })
            .collect();
        format!(
            "{cameras}, {} viewers ({live} live), {} SLMs ({}), {}x{} holograms at {:e} m pitch, {} wavelengths, CGH {}{}, metrics {}",
            self.viewers.len(),
            self.slms.len(),
            outputs.join(", "),
            self.hologram.width,
            self.hologram.height,
            self.hologram.pitch_m,
            self.hologram.wavelengths_m.len(),
            self.cgh.method.name(),
            if self.cgh.gpu { " on the GPU" } else { "" },
            if self.metrics.enabled {
                self.metrics.listen.to_string()
            } else {
                "off".into()
            }
        )
    }

    /// Relative paths joined to the rig file's directory.
    fn resolve_paths(&mut self) {
        let base = self.path.parent().unwrap_or(Path::new("")).to_path_buf();
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        self.source.recordings.files.iter_mut().for_each(fix);
        if let Some(p) = &mut self.source.sim.mesh {
            fix(p);
        }
        if let Some(p) = &mut self.preview.dir {
            fix(p);
        }
        if let Some(p) = &mut self.pipeline.stall_dump_dir {
            fix(p);
        }
        if let Some(p) = &mut self.extrinsics {
            fix(p);
        }
        for v in &mut self.viewers {
            if let Some(LiveSource::Unix(p)) = &mut v.live {
                fix(p);
            }
        }
        for s in &mut self.slms {
            if let Some(p) = &mut s.path {
                fix(p);
            }
            s.luts.iter_mut().for_each(fix);
        }
        if let Endpoint::Unix(p) = &mut self.control.listen {
            fix(p);
        }
    }

    /// Every range and cross-check.
    fn check(&self) -> Vec<Located> {
        let mut c = Checker {
            loc: &self.locator,
            errors: Vec::new(),
        };
        self.check_source(&mut c);
        self.check_fusion(&mut c);
        self.check_hologram(&mut c);
        self.check_viewers_and_slms(&mut c);
        self.check_rest(&mut c);
        self.check_faults(&mut c);
        match &self.distribution {
            Some(d) => {
                for (key, message) in crate::distribution::check(d, self.slms.len()) {
                    c.error(&key, &message);
                }
                for (i, s) in self.slms.iter().enumerate() {
                    if let Some(h) = &s.host
                        && d.host(h).is_none()
                    {
                        c.error(
                            &format!("slms[{i}].host"),
                            &format!(
                                "{h:?}: no such host; the hosts are {}",
                                d.names().join(", ")
                            ),
                        );
                    }
                }
            }
            None => {
                for (i, s) in self.slms.iter().enumerate() {
                    if s.host.is_some() {
                        c.error(
                            &format!("slms[{i}].host"),
                            "only on a rig split across hosts ([distribution])",
                        );
                    }
                }
            }
        }
        c.errors
    }

    fn check_source(&self, c: &mut Checker<'_>) {
        let s = &self.source.sim;
        c.rule(
            (1..=4).contains(&s.azimuths_deg.len()) && s.azimuths_deg.iter().all(|a| a.is_finite()),
            "source.sim.azimuths_deg",
            &format!(
                "{:?}: 1 to 4 angles in degrees (one camera per angle on each of the two rings)",
                s.azimuths_deg
            ),
        );
        c.rule(
            s.loop_frames <= 300,
            "source.sim.loop_frames",
            "at most 300 (10 s at 30 fps: each is a whole capture per camera in memory)",
        );
        if let Some(m) = &s.mesh
            && self.source.kind == SourceKind::Sim
        {
            c.file_exists("source.sim.mesh", m);
        }
        c.rule(
            s.mesh_scale > 0.0 && s.mesh_scale.is_finite(),
            "source.sim.mesh_scale",
            "must be a positive factor (mesh units to metres)",
        );
        c.rule(
            s.ring_radius_m > 0.0 && s.ring_radius_m.is_finite(),
            "source.sim.ring_radius_m",
            "must be a positive distance in metres",
        );
        let files = &self.source.recordings.files;
        if self.source.kind == SourceKind::Recordings {
            c.rule(
                !files.is_empty(),
                "source.recordings.files",
                "source.kind = \"recordings\" needs one file per camera",
            );
            c.rule(
                files.len() <= MAX_CAMERAS,
                "source.recordings.files",
                &format!("{} files: at most {MAX_CAMERAS} cameras", files.len()),
            );
            for (i, f) in files.iter().enumerate() {
                c.file_exists(&format!("source.recordings.files[{i}]"), f);
            }
        } else if !files.is_empty() {
            c.error(
                "source.recordings.files",
                "recordings are only read with source.kind = \"recordings\"",
            );
        }
        if self.source.kind == SourceKind::Devices {
            self.check_cameras(c);
        } else if !self.cameras.is_empty() {
            c.error(
                "cameras",
                "[[cameras]] are only opened with source.kind = \"devices\"",
            );
        }
        let needs_extrinsics = self.source.kind != SourceKind::Sim;
        match &self.extrinsics {
            // Missing: located at the source kind that needs it.
            None if needs_extrinsics => c.error_near(
                "extrinsics",
                "source.kind",
                "recordings and devices need an extrinsics file (holorig calibrate writes one)",
            ),
            Some(p) if c.file_exists("extrinsics", p) => self.check_extrinsics(c, p),
            _ => {}
        }
    }

    /// The cameras the source has: the synthetic rig's two rings of `azimuths_deg`, one file
    /// per recording, one `[[cameras]]` entry per device.
    pub fn camera_count(&self) -> usize {
        match self.source.kind {
            SourceKind::Sim => 2 * self.source.sim.azimuths_deg.len(),
            SourceKind::Recordings => self.source.recordings.files.len(),
            SourceKind::Devices => self.cameras.len(),
        }
    }

    fn check_extrinsics(&self, c: &mut Checker<'_>, path: &Path) {
        let e = match Extrinsics::load(path) {
            Ok(e) => e,
            Err(e) => return c.error("extrinsics", &e.to_string()),
        };
        let n = self.camera_count();
        if e.cameras.len() != n {
            return c.error(
                "extrinsics",
                &format!(
                    "{} has {} cameras but the rig has {n}",
                    path.display(),
                    e.cameras.len()
                ),
            );
        }
        for (i, cam) in self.cameras.iter().enumerate() {
            if let Some(s) = &e.cameras[i].serial
                && *s != cam.serial
            {
                c.error(
                    &format!("cameras[{i}].serial"),
                    &format!(
                        "{:?}, but {} has camera {i} as serial {s:?}",
                        cam.serial,
                        path.display()
                    ),
                );
            }
        }
    }

    fn check_cameras(&self, c: &mut Checker<'_>) {
        let cams = &self.cameras;
        if cams.is_empty() {
            return c.error_near(
                "cameras",
                "source.kind",
                "source.kind = \"devices\" needs one [[cameras]] entry per device",
            );
        }
        if cams.len() > MAX_CAMERAS {
            c.error(
                &format!("cameras[{MAX_CAMERAS}]"),
                &format!("{} cameras: at most {MAX_CAMERAS}", cams.len()),
            );
        }
        let masters = cams.iter().filter(|k| k.sync == SyncRole::Master).count();
        for (i, cam) in cams.iter().enumerate() {
            let key = |k: &str| format!("cameras[{i}].{k}");
            if cam.serial.is_empty() || !cam.serial.bytes().all(|b| b.is_ascii_digit()) {
                c.error(
                    &key("serial"),
                    &format!("{:?}: a serial is digits only", cam.serial),
                );
            }
            if let Some(j) = cams[..i].iter().position(|o| o.serial == cam.serial) {
                c.error(
                    &key("serial"),
                    &format!("{:?} is also cameras[{j}]'s serial", cam.serial),
                );
            }
            if cams.len() > 1 {
                if cam.sync == SyncRole::Standalone {
                    c.error(
                        &key("sync"),
                        "\"standalone\" in a rig of several cameras: one \"master\", the others \"subordinate\"",
                    );
                }
                if cam.sync == SyncRole::Master
                    && cams[..i].iter().any(|o| o.sync == SyncRole::Master)
                {
                    c.error(
                        &key("sync"),
                        "a second \"master\": exactly one camera drives the sync cable",
                    );
                }
            }
            let Some(period_us) = [5u32, 15, 30]
                .contains(&cam.fps)
                .then(|| 1_000_000 / cam.fps)
            else {
                c.error(
                    &key("fps"),
                    &format!("{}: allowed values are 5, 15, 30", cam.fps),
                );
                continue;
            };
            if cam.fps != cams[0].fps {
                c.error(
                    &key("fps"),
                    &format!(
                        "{}: every camera of a wired-sync rig runs at cameras[0]'s {} fps",
                        cam.fps, cams[0].fps
                    ),
                );
            }
            if cam.fps == 30 && cam.depth_mode == DepthMode::WfovUnbinned {
                c.error(
                    &key("depth_mode"),
                    "WFOV_UNBINNED runs at 15 or 5 fps, not 30",
                );
            }
            if cam.fps == 30 && cam.color_resolution == ColorResolution::R3072p {
                c.error(
                    &key("color_resolution"),
                    "3072P colour runs at 15 or 5 fps, not 30",
                );
            }
            if matches!(cam.color_format, ColorFormat::Nv12 | ColorFormat::Yuy2)
                && cam.color_resolution != ColorResolution::R720p
            {
                c.error(
                    &key("color_format"),
                    "NV12 and YUY2 exist at color_resolution = \"720P\" only",
                );
            }
            if cam.depth_delay_off_color_us.unsigned_abs() >= period_us {
                c.error(
                    &key("depth_delay_off_color_us"),
                    &format!(
                        "{} us: must be within one frame period, |delay| < {period_us} us at {} fps",
                        cam.depth_delay_off_color_us, cam.fps
                    ),
                );
            }
            if cam.subordinate_delay_off_master_us >= period_us {
                c.error(
                    &key("subordinate_delay_off_master_us"),
                    &format!(
                        "{} us: must be within one frame period, < {period_us} us at {} fps",
                        cam.subordinate_delay_off_master_us, cam.fps
                    ),
                );
            } else if cam.subordinate_delay_off_master_us != 0 && cam.sync != SyncRole::Subordinate
            {
                c.error(
                    &key("subordinate_delay_off_master_us"),
                    "only a subordinate has a delay off the master",
                );
            }
        }
        if cams.len() > 1 && masters == 0 {
            c.error(
                "cameras",
                "no camera has sync = \"master\": a rig of several cameras needs exactly one",
            );
        }
    }

    fn check_fusion(&self, c: &mut Checker<'_>) {
        let f = &self.fusion;
        c.rule(
            f.range_m[0] >= 0.0 && f.range_m[0] < f.range_m[1] && f.range_m[1].is_finite(),
            "fusion.range_m",
            "need 0 <= min < max, metres",
        );
        c.rule(
            (0..3).all(|i| f.roi_min_m[i] < f.roi_max_m[i]),
            "fusion.roi_min_m",
            "must be below roi_max_m on every axis",
        );
        c.rule(
            f.voxel_m > 0.0 && f.voxel_m < 1.0,
            "fusion.voxel_m",
            "must be in (0, 1) m",
        );
        c.rule(
            f.point_budget >= 1,
            "fusion.point_budget",
            "must be at least 1",
        );
        c.rule(
            f.background_frames <= 100,
            "fusion.background_frames",
            "at most 100",
        );
    }

    fn check_hologram(&self, c: &mut Checker<'_>) {
        let h = &self.hologram;
        for (k, v) in [("width", h.width), ("height", h.height)] {
            c.rule(
                (1..=16384).contains(&v),
                &format!("hologram.{k}"),
                "must be 1 to 16384 pixels",
            );
        }
        c.rule(
            h.pitch_m > 0.0 && h.pitch_m < 1e-3,
            "hologram.pitch_m",
            "must be in (0, 1e-3) m",
        );
        c.wavelengths("hologram.wavelengths_m", &h.wavelengths_m);
        c.rule(
            h.distance_m > 0.0 && h.distance_m.is_finite(),
            "hologram.distance_m",
            "must be a positive distance in metres",
        );
        c.rule(
            h.fill > 0.0 && h.fill <= 1.0,
            "hologram.fill",
            "must be in (0, 1]",
        );
    }

    /// A UDP feed beyond loopback takes only authenticated datagrams: it needs a key.
    fn check_feed_key(&self, c: &mut Checker<'_>, i: usize, v: &ViewerSpec) {
        let key = format!("viewers[{i}].live_key");
        match (&v.live, &v.live_key) {
            (Some(LiveSource::Udp(a)), None) if !a.ip().is_loopback() => c.error(
                &format!("viewers[{i}].live"),
                &format!(
                    "udp://{a} takes datagrams from beyond this machine: set live_key (at least {MIN_FEED_KEY_BYTES} bytes as hex, e.g. from `openssl rand -hex 32`) so that only authenticated ones move the viewer"
                ),
            ),
            (Some(LiveSource::Unix(_)), Some(_)) => c.error(
                &key,
                "is for udp:// feeds; a unix: socket is reachable by this user only (mode 0600)",
            ),
            (None, Some(_)) => c.error(&key, "needs live = \"udp://IP:PORT\""),
            (_, Some(k)) => {
                if let Err(e) = feed_key_bytes(k) {
                    c.error(&key, &e);
                }
            }
            _ => {}
        }
    }

    fn check_viewers_and_slms(&self, c: &mut Checker<'_>) {
        if self.viewers.is_empty() {
            c.error("viewers", "at least one [[viewers]] entry is needed");
        }
        for (i, v) in self.viewers.iter().enumerate() {
            match v.position_m {
                None if v.live.is_none() => c.error(
                    &format!("viewers[{i}]"),
                    "needs position_m (world metres) or live (with position_m as its start)",
                ),
                None => c.error(
                    &format!("viewers[{i}].position_m"),
                    "a live viewer needs position_m as its start position",
                ),
                Some(p) => {
                    if let Err(e) = holorig_core::viewer::check_viewer_position(p) {
                        c.error(&format!("viewers[{i}].position_m"), &e.to_string());
                    }
                }
            }
            self.check_feed_key(c, i, v);
        }
        // More SLMs than viewers is fine: the extra ones start idle.
        if self.slms.len() < self.viewers.len() {
            c.error(
                "slms",
                &format!(
                    "{} SLMs for {} viewers: one [[slms]] entry per viewer, in viewer order (extra entries are idle slots for viewers added while running)",
                    self.slms.len(),
                    self.viewers.len()
                ),
            );
        }
        for (i, s) in self.slms.iter().enumerate() {
            self.check_slm(c, i, s);
        }
    }

    fn check_slm(&self, c: &mut Checker<'_>, i: usize, s: &SlmSpec) {
        let key = |k: &str| format!("slms[{i}].{k}");
        let h = &self.hologram;
        match (s.output, &s.path) {
            (OutputKind::Png | OutputKind::Raw, None) => c.error(
                &key("output"),
                "png and raw outputs need path (png: a directory, raw: a file)",
            ),
            (OutputKind::Window | OutputKind::Null, Some(_)) => {
                c.error(&key("path"), "only png and raw outputs write to a path")
            }
            _ => {}
        }
        if s.output == OutputKind::Window {
            // A window shows one plane at a time; several wavelengths take turns, the
            // controller switching the lasers.
            if s.colour_sequential && s.serial.is_none() {
                c.error(
                    &key("colour_sequential"),
                    "needs [slms.serial]: the SLM controller switches the wavelength each sub-frame",
                );
            }
            if !s.colour_sequential && wavelengths_len(s, h) != 1 {
                // Usually not set at all: located at the output that needs it.
                c.error_near(
                    &key("colour_sequential"),
                    &key("output"),
                    &format!(
                        "false, but the hologram has {} wavelengths: a window shows one at a time (colour_sequential = true, with [slms.serial])",
                        wavelengths_len(s, h)
                    ),
                );
            }
        } else {
            if s.monitor.is_some() {
                c.error(&key("monitor"), "only output = \"window\" has a monitor");
            }
            if s.colour_sequential {
                c.error(
                    &key("colour_sequential"),
                    "only output = \"window\" runs colour-sequential",
                );
            }
        }
        if let Some(p) = &s.serial {
            c.rule(
                p.port.is_absolute(),
                &key("serial.port"),
                "must be an absolute device path, e.g. \"/dev/ttyUSB0\"",
            );
            c.rule(
                (300..=4_000_000).contains(&p.baud),
                &key("serial.baud"),
                "must be 300 to 4000000 bits per second",
            );
        }
        if let Some(g) = &s.geometry {
            c.rule(
                (g.width, g.height) == (h.width, h.height),
                &key("geometry.width"),
                &format!(
                    "{}x{}: the hologram is {}x{} ([hologram] width, height)",
                    g.width, g.height, h.width, h.height
                ),
            );
            c.rule(
                g.pitch_m > 0.0 && (g.pitch_m - h.pitch_m).abs() <= 1e-3 * h.pitch_m,
                &key("geometry.pitch_m"),
                &format!(
                    "{} m: must be positive and the hologram's pitch_m {} m",
                    g.pitch_m, h.pitch_m
                ),
            );
            c.rule(
                g.bit_depth == 8,
                &key("geometry.bit_depth"),
                &format!(
                    "{} bits: the pipeline encodes 8-bit levels only",
                    g.bit_depth
                ),
            );
        }
        let wavelengths = s.wavelengths_m.as_ref().unwrap_or(&h.wavelengths_m);
        if let Some(w) = &s.wavelengths_m
            && c.wavelengths(&key("wavelengths_m"), w)
        {
            // In the hologram's order: the frames' planes come in that order.
            let same = w.len() == h.wavelengths_m.len()
                && w.iter()
                    .zip(&h.wavelengths_m)
                    .all(|(a, b)| (a - b).abs() <= WAVELENGTH_MATCH_M);
            c.rule(
                same,
                &key("wavelengths_m"),
                &format!(
                    "{w:?}: must be the hologram's wavelengths_m {:?}, in its order",
                    h.wavelengths_m
                ),
            );
        }
        if !s.luts.is_empty() {
            c.rule(
                s.luts.len() == wavelengths.len(),
                &key("luts"),
                &format!(
                    "{} LUT files for {} wavelengths: one per wavelength",
                    s.luts.len(),
                    wavelengths.len()
                ),
            );
            for (j, f) in s.luts.iter().enumerate() {
                let key = format!("slms[{i}].luts[{j}]");
                if c.file_exists(&key, f)
                    && let Err(e) = crate::lut::read_lut(f)
                {
                    c.error(&key, &e);
                }
            }
            if s.gamma.is_some() {
                c.error(&key("gamma"), "give luts or gamma, not both");
            }
        }
        if let Some(g) = s.gamma {
            c.rule(g > 0.0 && g.is_finite(), &key("gamma"), "must be positive");
        }
    }

    fn check_faults(&self, c: &mut Checker<'_>) {
        let cameras = self.camera_count();
        for (i, f) in self.faults.iter().enumerate() {
            let key = |k: &str| format!("faults[{i}].{k}");
            let target = match (f.camera, f.slm) {
                (Some(_), None) => key("camera"),
                (None, Some(_)) => key("slm"),
                (None, None) => {
                    c.error(
                        &format!("faults[{i}]"),
                        "needs camera = K or slm = K (the device the fault is injected into)",
                    );
                    continue;
                }
                (Some(_), Some(_)) => {
                    c.error(&key("slm"), "give camera or slm, not both");
                    continue;
                }
            };
            if self.source.kind == SourceKind::Devices {
                c.error(
                    &target,
                    "source.kind = \"devices\": faults are injected with \"sim\" and \"recordings\" sources only (real hardware is not faked)",
                );
                continue;
            }
            let name = f.fault.name();
            let is_camera = f.camera.is_some();
            let (allowed, n, what) = if is_camera {
                (FaultKind::CAMERA, cameras, "cameras")
            } else {
                (FaultKind::SLM, self.slms.len(), "SLMs")
            };
            let k = f.camera.or(f.slm).unwrap_or_default();
            c.rule(
                k < n,
                &target,
                &format!("{k}: the rig has {n} {what} (0 to {})", n.saturating_sub(1)),
            );
            if !allowed.contains(&f.fault) {
                let names: Vec<&str> = allowed.iter().map(|f| f.name()).collect();
                c.error(
                    &key("fault"),
                    &format!(
                        "\"{name}\": allowed values for {} are {}",
                        if is_camera { "a camera" } else { "an SLM" },
                        quoted_list(&names)
                    ),
                );
            }
            // Each key belongs to one side or one kind; a stray one is an error, not ignored.
            let stray = |c: &mut Checker<'_>, set: bool, k: &str, why: &str| {
                if set {
                    c.error(&key(k), why);
                }
            };
            if is_camera {
                stray(
                    c,
                    f.at_frame.is_some(),
                    "at_frame",
                    "only an SLM fault has at_frame (a camera's: at_capture or after_s)",
                );
                match (f.at_capture, f.after_s) {
                    (None, None) => c.error(
                        &target,
                        "needs at_capture = N or after_s = SECONDS (when it fires)",
                    ),
                    (Some(_), Some(_)) => {
                        c.error(&key("after_s"), "give at_capture or after_s, not both")
                    }
                    (None, Some(t)) => c.rule(
                        t.is_finite() && (0.0..=MAX_FAULT_DURATION_S).contains(&t),
                        &key("after_s"),
                        &format!("{t}: must be 0 to {MAX_FAULT_DURATION_S} s"),
                    ),
                    (Some(_), None) => {}
                }
            } else {
                stray(
                    c,
                    f.at_capture.is_some(),
                    "at_capture",
                    "only a camera fault has at_capture (an SLM's: at_frame)",
                );
                stray(
                    c,
                    f.after_s.is_some(),
                    "after_s",
                    "only a camera fault has after_s (an SLM's: at_frame)",
                );
                if f.at_frame.is_none() {
                    c.error(
                        &target,
                        "needs at_frame = N (the frame it fires at, from 0)",
                    );
                }
            }
            let timed = matches!(
                f.fault,
                FaultKind::Stall | FaultKind::Disappear | FaultKind::Block
            );
            match f.duration_s {
                None if timed => c.error_near(
                    &key("duration_s"),
                    &key("fault"),
                    &format!("fault = \"{name}\" needs duration_s (seconds)"),
                ),
                Some(d) if timed => c.rule(
                    d > 0.0 && d <= MAX_FAULT_DURATION_S,
                    &key("duration_s"),
                    &format!("{d}: must be more than 0 and at most {MAX_FAULT_DURATION_S} s"),
                ),
                d => stray(
                    c,
                    d.is_some(),
                    "duration_s",
                    "only \"stall\", \"disappear\" and \"block\" last for duration_s",
                ),
            }
            let garbage = f.fault == FaultKind::Garbage;
            if garbage && f.garbage.is_none() {
                c.error_near(&key("garbage"), &key("fault"), "fault = \"garbage\" needs garbage = \"wrong_size\" | \"random_depth\" | \"empty_color\" | \"zero_timestamp\" | \"backward_timestamp\"");
            }
            stray(
                c,
                !garbage && f.garbage.is_some(),
                "garbage",
                "only fault = \"garbage\" has garbage",
            );
            let jump = f.fault == FaultKind::TimestampJump;
            match f.jump_us {
                None if jump => c.error_near(
                    &key("jump_us"),
                    &key("fault"),
                    "fault = \"timestamp_jump\" needs jump_us (microseconds, negative: back)",
                ),
                Some(0) if jump => c.error(&key("jump_us"), "0 us: a jump moves the timestamps"),
                j => stray(
                    c,
                    !jump && j.is_some(),
                    "jump_us",
                    "only fault = \"timestamp_jump\" has jump_us",
                ),
            }
        }
    }

    fn check_rest(&self, c: &mut Checker<'_>) {
        let g = &self.cgh;
        // What the live pipeline does not compute yet is refused here, so that the checker
        // and `holorig run` accept the same files.
        c.rule(
            g.method.built(),
            "cgh.method",
            &format!(
                "this holorig was built without method = \"{}\" (the gemm feature)",
                g.method
            ),
        );
        c.rule(
            !(g.method == Method::Wrp && g.zone == Zone::Full),
            "cgh.zone",
            "method = \"wrp\" computes the \"nyquist\" zone only",
        );
        c.rule(
            g.wrp_distance_m > 0.0 && g.wrp_distance_m < self.hologram.distance_m,
            "cgh.wrp_distance_m",
            &format!(
                "{} m: must be positive and less than hologram.distance_m ({} m)",
                g.wrp_distance_m, self.hologram.distance_m
            ),
        );
        c.rule(
            g.incremental != Incremental::On || (g.method == Method::Fast && !g.gpu),
            "cgh.incremental",
            "kept fields are updated by the fast kernel on the CPU: method = \"fast\" and gpu = false",
        );
        c.rule(
            (10.0..=150.0).contains(&g.min_psnr_db),
            "cgh.min_psnr_db",
            &format!("{} dB: must be 10 to 150", g.min_psnr_db),
        );
        c.rule(
            (0.5..=3600.0).contains(&g.auto_refresh_s),
            "cgh.auto_refresh_s",
            &format!("{} s: must be 0.5 to 3600", g.auto_refresh_s),
        );
        c.rule(
            (1..=10_000).contains(&g.incremental_full_every),
            "cgh.incremental_full_every",
            &format!("{}: must be 1 to 10000", g.incremental_full_every),
        );
        c.rule(
            g.cull_cell_px.is_finite() && g.cull_cell_px > 0.0 && g.cull_cell_px <= 1e4,
            "cgh.cull_cell_px",
            &format!(
                "{}: must be a positive number of pixels (up to 1e4)",
                g.cull_cell_px
            ),
        );
        c.rule(
            (1..=crate::rig::MAX_LAYERS).contains(&g.layers),
            "cgh.layers",
            &format!("{}: must be 1 to {}", g.layers, MAX_LAYERS),
        );
        let p = &self.pipeline;
        c.rule(
            (1..=64).contains(&p.queue_depth),
            "pipeline.queue_depth",
            "must be 1 to 64",
        );
        c.rule(
            (1_000..=60_000_000).contains(&p.capture_timeout_us),
            "pipeline.capture_timeout_us",
            "must be 1000 us to 60 s (60000000 us)",
        );
        c.rule(p.threads <= 1024, "pipeline.threads", "at most 1024");
        c.rule(
            p.stage_stall_s.is_finite() && (0.0..=3600.0).contains(&p.stage_stall_s),
            "pipeline.stage_stall_s",
            "must be 0 (off) to 3600 seconds",
        );
        let ctl = &self.control;
        if let Endpoint::Tcp(a) = ctl.listen
            && !a.ip().is_loopback()
        {
            c.rule(
                ctl.token.as_ref().is_some_and(|t| t.chars().count() >= 16),
                "control.token",
                &format!("control.listen = \"{a}\" is not a loopback address: a token of 16 characters or more is required"),
            );
        }
    }
}

/// How many wavelengths an SLM shows.
fn wavelengths_len(s: &SlmSpec, h: &HologramSpec) -> usize {
    s.wavelengths_m.as_ref().unwrap_or(&h.wavelengths_m).len()
}

pub use holorig_cgh::MAX_LAYERS;
pub use holorig_core::slm::MAX_WAVELENGTHS;

/// Collects located errors.
struct Checker<'a> {
    loc: &'a Locator,
    errors: Vec<Located>,
}

impl Checker<'_> {
    fn error(&mut self, key: &str, message: &str) {
        self.errors
            .push(self.loc.at_value(key, message.to_string()));
    }

    /// An error about `key`, which the file does not set, located at `near` (what needs it).
    fn error_near(&mut self, key: &str, near: &str, message: &str) {
        self.errors.push(Located {
            key: key.to_string(),
            ..self.loc.at_value(near, message.to_string())
        });
    }

    fn rule(&mut self, ok: bool, key: &str, message: &str) {
        if !ok {
            self.error(key, message);
        }
    }

    /// Whether `path` is an existing file (an error at `key` if not).
    fn file_exists(&mut self, key: &str, path: &Path) -> bool {
        let ok = path.is_file();
        if !ok {
            let why = if path.exists() {
                "is not a file"
            } else {
                "does not exist"
            };
            self.error(key, &format!("{} {why}", path.display()));
        }
        ok
    }

    /// Whether every wavelength is visible (an error at `key` if not).
    fn wavelengths(&mut self, key: &str, w: &[f64]) -> bool {
        let (lo, hi) = WAVELENGTH_RANGE_M;
        let ok =
            !w.is_empty() && w.len() <= MAX_WAVELENGTHS && w.iter().all(|l| *l >= lo && *l <= hi);
        self.rule(
            ok,
            key,
            &format!("{w:?}: 1 to {MAX_WAVELENGTHS} wavelengths, each 380e-9 to 780e-9 m"),
        );
        ok
    }
}

fn quoted_list(items: &[&str]) -> String {
    items
        .iter()
        .map(|s| format!("\"{s}\""))
        .collect::<Vec<_>>()
        .join(", ")
}

fn sorted(mut errors: Vec<Located>) -> ConfigErrors {
    errors.sort_by_key(|e| (e.line, e.column));
    ConfigErrors(errors)
}

fn set<T>(slot: &mut T, value: Option<T>) {
    if let Some(v) = value {
        *slot = v;
    }
}

/// Deserialize one section; its error goes to `errors`.
fn one<T: DeserializeOwned>(
    v: &toml::Spanned<toml::de::DeValue<'_>>,
    key: &str,
    loc: &Locator,
    errors: &mut Vec<Located>,
) -> Option<T> {
    let mut v = v.clone();
    v.get_mut().make_owned();
    T::deserialize(toml::de::ValueDeserializer::from(v))
        .map_err(|e| errors.push(loc.from_toml(&e, key)))
        .ok()
}

/// Deserialize an array section element by element, so every element's error is reported.
fn many<T: DeserializeOwned>(
    v: &toml::Spanned<toml::de::DeValue<'_>>,
    key: &str,
    loc: &Locator,
    errors: &mut Vec<Located>,
) -> Vec<T> {
    let Some(items) = v.get_ref().as_array() else {
        errors.push(loc.at_value(
            key,
            format!(
                "expected an array of tables ([[{key}]]), found a {}",
                v.get_ref().type_str()
            ),
        ));
        return Vec::new();
    };
    items
        .iter()
        .enumerate()
        .filter_map(|(i, item)| one(item, &format!("{key}[{i}]"), loc, errors))
        .collect()
}

/// Three viewers 1 m from the ring's axis at eye height, 40 degrees apart.
fn default_viewers() -> Vec<ViewerSpec> {
    [-40.0f64, 0.0, 40.0]
        .iter()
        .map(|a| {
            let a = a.to_radians();
            ViewerSpec {
                name: None,
                position_m: Some([a.cos(), a.sin(), 1.0]),
                live: None,
                live_key: None,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Rig, ConfigErrors> {
        Rig::parse(text, Path::new("/rigs/t.toml"))
    }

    /// The errors as `line:column: key: message` lines (the file name left out).
    fn errors(text: &str) -> Vec<String> {
        let e = parse(text).expect_err("the file has errors");
        e.0.iter()
            .map(|l| {
                assert_eq!(l.file, "/rigs/t.toml");
                format!("{}:{}: {}: {}", l.line, l.column, l.key, l.message)
            })
            .collect()
    }

    #[test]
    fn the_shipped_rig_file_is_the_demo_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("rig.toml");
        let rig = Rig::load(&path).expect("rig.toml is valid");
        assert_eq!(rig.source.kind, SourceKind::Sim);
        assert_eq!(rig.viewers.len(), 3);
        assert_eq!(rig.slms.len(), 3);
        assert!(rig.slms.iter().all(|s| s.output == OutputKind::Null));
        assert_eq!(rig.metrics.listen, "127.0.0.1:9187".parse().expect("addr"));
        // The control socket is resolved against config/.
        assert_eq!(
            rig.control.listen,
            Endpoint::Unix(Path::new(env!("CARGO_MANIFEST_DIR")).join("holorig-control.sock"))
        );
        // Every section of the empty file's defaults is what rig.toml spells out.
        let empty = Rig::parse("", &path).expect("empty file");
        assert_eq!(empty.source, rig.source);
        assert_eq!(empty.fusion, rig.fusion);
        assert_eq!(empty.hologram, rig.hologram);
        assert_eq!(empty.cgh, rig.cgh);
        assert_eq!(empty.slms, rig.slms);
        assert_eq!(empty.pipeline, rig.pipeline);
        assert_eq!(empty.logging, rig.logging);
        assert_eq!(empty.metrics, rig.metrics);
        assert_eq!(empty.control, rig.control);
        let positions = |r: &Rig| r.viewers.iter().map(|v| v.position_m).collect::<Vec<_>>();
        assert_eq!(positions(&empty), positions(&rig));
    }

    #[test]
    fn type_errors_of_every_section_are_reported_with_line_column_and_key() {
        let text = "[hologram]\npitch = 8e-6\n\n[cgh]\ngpu = \"yes\"\n\n[[slms]]\n\n[[slms]]\noutput = \"window\"\nmonitor = 1.5\n";
        assert_eq!(
            errors(text),
            [
                "2:1: hologram.pitch: unknown key \"pitch\": allowed keys are \"width\", \"height\", \"pitch_m\", \"wavelengths_m\", \"distance_m\", \"fill\"",
                "5:7: cgh.gpu: invalid type: string \"yes\", expected a boolean",
                "11:11: slms[1].monitor: invalid type: floating point `1.5`, expected a monitor name (string, e.g. \"DP-1\") or index (integer >= 0)",
            ]
        );
    }

    #[test]
    fn a_syntax_error_is_located() {
        let e = errors("[fusion]\nvoxel_m = = 1\n");
        assert!(e[0].starts_with("2:11: "), "{e:?}");
    }

    #[test]
    fn range_errors_point_at_the_value_with_the_key_path() {
        let text = "[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\n[[slms]]\noutput = \"png\"\n\n[[viewers]]\n  position_m = [0.0, 1.0, 1.0]\n\n[[slms]]\n  output   =   \"null\"\n  monitor = \"DP-1\"\n  wavelengths_m = [638e-9, 520e-9, 950e-9]\n";
        assert_eq!(
            errors(text),
            [
                "5:10: slms[0].output: png and raw outputs need path (png: a directory, raw: a file)",
                "12:13: slms[1].monitor: only output = \"window\" has a monitor",
                "13:19: slms[1].wavelengths_m: [6.38e-7, 5.2e-7, 9.5e-7]: 1 to 8 wavelengths, each 380e-9 to 780e-9 m",
            ]
        );
    }

    #[test]
    fn slm_wavelengths_must_be_the_holograms() {
        let text = "[hologram]\nwavelengths_m = [532e-9]\n[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[[slms]]\nwavelengths_m = [520e-9]\n";
        assert_eq!(
            errors(text),
            [
                "6:17: slms[0].wavelengths_m: [5.2e-7]: must be the hologram's wavelengths_m [5.32e-7], in its order"
            ]
        );
        // The same lasers in another order would put each plane under the wrong one.
        let swapped = "[hologram]\nwavelengths_m = [638e-9, 520e-9]\n[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[[slms]]\nwavelengths_m = [520e-9, 638e-9]\n";
        assert_eq!(errors(swapped).len(), 1);
        let ok = "[hologram]\nwavelengths_m = [532e-9]\n[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[[slms]]\nwavelengths_m = [532.1e-9]\n";
        parse(ok).expect("within half a nanometre");
    }

    #[test]
    fn at_least_one_slm_per_viewer_and_the_extra_ones_are_idle_slots() {
        let e = errors("[[slms]]\noutput = \"null\"\n");
        assert_eq!(
            e,
            [
                "1:1: slms: 1 SLMs for 3 viewers: one [[slms]] entry per viewer, in viewer order (extra entries are idle slots for viewers added while running)"
            ]
        );
        let viewer = "[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n";
        let slm = "[[slms]]\noutput = \"null\"\n";
        let rig = parse(&format!("{viewer}{slm}{slm}{slm}")).expect("two idle slots");
        assert_eq!((rig.viewers.len(), rig.slms.len()), (1, 3));
        // The extra entries are checked like the others.
        let e = errors(&format!("{viewer}{slm}[[slms]]\nwavelengths_m = [1e-9]\n"));
        assert_eq!(e.len(), 1, "{e:?}");
        assert!(e[0].contains("slms[1].wavelengths_m"), "{e:?}");
    }

    #[test]
    fn cameras_are_checked_for_roles_rates_delays_and_serials() {
        let cam = |serial: &str, rest: &str| format!("[[cameras]]\nserial = \"{serial}\"\n{rest}");
        let text = [
            "[source]\nkind = \"devices\"\n".to_string(),
            cam("1", "sync = \"master\"\n"),
            cam("2", "sync = \"master\"\nfps = 25\n"),
            cam(
                "1",
                "sync = \"subordinate\"\ndepth_mode = \"WFOV_UNBINNED\"\nsubordinate_delay_off_master_us = 40000\n",
            ),
            cam("x4", "depth_delay_off_color_us = -33333\ncolor_format = \"NV12\"\ncolor_resolution = \"1080P\"\n"),
        ]
        .concat();
        let e = errors(&text);
        let want = [
            "2:8: extrinsics: recordings and devices need an extrinsics file (holorig calibrate writes one)",
            "8:8: cameras[1].sync: a second \"master\": exactly one camera drives the sync cable",
            "9:7: cameras[1].fps: 25: allowed values are 5, 15, 30",
            "11:10: cameras[2].serial: \"1\" is also cameras[0]'s serial",
            "13:14: cameras[2].depth_mode: WFOV_UNBINNED runs at 15 or 5 fps, not 30",
            "14:35: cameras[2].subordinate_delay_off_master_us: 40000 us: must be within one frame period, < 33333 us at 30 fps",
            "15:1: cameras[3].sync: \"standalone\" in a rig of several cameras: one \"master\", the others \"subordinate\"",
            "16:10: cameras[3].serial: \"x4\": a serial is digits only",
            "17:28: cameras[3].depth_delay_off_color_us: -33333 us: must be within one frame period, |delay| < 33333 us at 30 fps",
            "18:16: cameras[3].color_format: NV12 and YUY2 exist at color_resolution = \"720P\" only",
        ];
        assert_eq!(e, want);
    }

    #[test]
    fn relative_paths_resolve_against_the_files_directory() {
        let dir = holorig_core::scratch::ScratchDir::new("rig-paths").expect("dir");
        std::fs::create_dir_all(dir.join("rec")).expect("dir");
        std::fs::write(dir.join("rec/a.mkv"), b"not checked here").expect("write");
        let rig = Rig::parse(
            "[source]\nkind = \"recordings\"\n[source.recordings]\nfiles = [\"rec/a.mkv\", \"/abs/b.mkv\"]\n",
            &dir.join("rig.toml"),
        );
        let e = rig.expect_err("b.mkv and the extrinsics are missing");
        let keys: Vec<&str> = e.0.iter().map(|l| l.key.as_str()).collect();
        assert_eq!(keys, ["extrinsics", "source.recordings.files[1]"]);
        assert_eq!(e.0[1].message, "/abs/b.mkv does not exist");
        assert_eq!((e.0[1].line, e.0[1].column), (4, 23));
        let mut slm_dir = dir.join("out");
        let rig = Rig::parse(
            "[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\nlive = \"unix:v.sock\"\n[[slms]]\noutput = \"png\"\npath = \"out\"\n",
            &dir.join("rig.toml"),
        )
        .expect("valid");
        assert_eq!(rig.slms[0].path.as_ref(), Some(&slm_dir));
        slm_dir.set_file_name("v.sock");
        assert_eq!(rig.viewers[0].live, Some(LiveSource::Unix(slm_dir)));
    }

    #[test]
    fn live_viewers_and_control_endpoints() {
        let e = errors("[[viewers]]\nlive = \"udp://127.0.0.1:9300\"\n[[slms]]\n");
        assert_eq!(
            e,
            ["1:1: viewers[0].position_m: a live viewer needs position_m as its start position"]
        );
        let ok = parse("[[viewers]]\nlive = \"udp://127.0.0.1:9300\"\nposition_m = [1.0, 0.0, 1.0]\n[[slms]]\n")
            .expect("valid");
        assert_eq!(
            ok.viewers[0].live,
            Some(LiveSource::Udp("127.0.0.1:9300".parse().expect("addr")))
        );
        let e = errors("[control]\nlisten = \"0.0.0.0:7000\"\ntoken = \"short\"\n");
        assert_eq!(
            e,
            [
                "3:9: control.token: control.listen = \"0.0.0.0:7000\" is not a loopback address: a token of 16 characters or more is required"
            ]
        );
        parse("[control]\nlisten = \"127.0.0.1:7000\"\n").expect("loopback needs no token");
        let e = errors("[control]\nlisten = \"localhost\"\n");
        assert_eq!(
            e,
            [
                "2:10: control.listen: \"localhost\": allowed forms are \"unix:PATH\" and \"IP:PORT\""
            ]
        );
    }

    #[test]
    fn cgh_knobs_are_checked() {
        let e = errors("[cgh]\nmethod = \"wrp\"\nzone = \"full\"\nlayers = 0\n");
        assert_eq!(
            e,
            [
                "3:8: cgh.zone: method = \"wrp\" computes the \"nyquist\" zone only",
                "4:10: cgh.layers: 0: must be 1 to 65536",
            ]
        );
        let e = errors("[cgh]\nencoding = \"double_phase\"\n");
        assert_eq!(
            e,
            [
                "2:12: cgh.encoding: \"double_phase\": allowed values are \"phase\", \"amplitude\", \"double-phase\""
            ]
        );
    }

    #[test]
    fn what_the_live_pipeline_cannot_run_is_refused_at_its_key() {
        for (text, key) in [
            ("[cgh]\ncull_cell_px = 0.0\n", "2:16: cgh.cull_cell_px"),
            (
                "[[slms]]\noutput = \"window\"\n[[slms]]\n[[slms]]\n",
                "2:10: slms[0].colour_sequential",
            ),
            (
                "[[slms]]\noutput = \"window\"\ncolour_sequential = true\n[[slms]]\n[[slms]]\n",
                "3:21: slms[0].colour_sequential",
            ),
            (
                "[[slms]]\n[slms.geometry]\nwidth = 1920\nheight = 1080\npitch_m = 8e-6\nbit_depth = 10\n[[slms]]\n[[slms]]\n",
                "6:13: slms[0].geometry.bit_depth",
            ),
        ] {
            let e = errors(text);
            assert_eq!(e.len(), 1, "{text}: {e:?}");
            assert!(e[0].starts_with(key), "{text}: {e:?}");
        }
        // Every method, encoding and cull runs live.
        for text in [
            "[cgh]\nmethod = \"reference\"\n",
            "[cgh]\nmethod = \"layers\"\nencoding = \"amplitude\"\n",
            "[cgh]\nmethod = \"wrp\"\nencoding = \"double-phase\"\ncull = \"all\"\n",
            "[cgh]\ncull = \"occlusion\"\ncull_cell_px = 2.5\n",
        ] {
            parse(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        }
        // One wavelength in a window needs no colour sequence.
        parse(
            "[hologram]\nwavelengths_m = [520e-9]\n[[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[[slms]]\noutput = \"window\"\n",
        )
        .expect("a one-colour window");
    }

    #[test]
    fn a_missing_key_is_located_at_its_table_or_at_what_needs_it() {
        assert_eq!(
            errors(
                "extrinsics = \"x.toml\"\n[source]\nkind = \"devices\"\n\n[[cameras]]\nfps = 15\n"
            ),
            ["5:1: cameras[0]: missing field `serial`"]
        );
        assert_eq!(
            errors("[source]\nkind = \"devices\"\n"),
            [
                "2:8: cameras: source.kind = \"devices\" needs one [[cameras]] entry per device",
                "2:8: extrinsics: recordings and devices need an extrinsics file (holorig calibrate writes one)",
            ]
        );
    }

    #[test]
    fn faults_are_parsed_for_cameras_and_slms() {
        let text = "[[faults]]\ncamera = 2\nat_capture = 100\nfault = \"stall\"\nduration_s = 1.5\n\
            [[faults]]\ncamera = 0\nafter_s = 5.0\nfault = \"garbage\"\ngarbage = \"wrong_size\"\n\
            [[faults]]\ncamera = 7\nat_capture = 3\nfault = \"timestamp_jump\"\njump_us = -2000000\n\
            [[faults]]\nslm = 1\nat_frame = 10\nfault = \"block\"\nduration_s = 30.0\n";
        let rig = parse(text).expect("valid");
        assert_eq!(rig.faults.len(), 4);
        assert_eq!(
            rig.faults[0],
            FaultSpec {
                camera: Some(2),
                slm: None,
                at_capture: Some(100),
                after_s: None,
                at_frame: None,
                fault: FaultKind::Stall,
                duration_s: Some(1.5),
                garbage: None,
                jump_us: None,
            }
        );
        assert_eq!(rig.faults[1].garbage, Some(GarbageKind::WrongSize));
        assert_eq!(rig.faults[2].jump_us, Some(-2_000_000));
        assert_eq!(
            (rig.faults[3].slm, rig.faults[3].at_frame),
            (Some(1), Some(10))
        );
    }

    #[test]
    fn fault_entries_are_checked_at_their_keys() {
        let text = "[[faults]]\ncamera = 8\nat_capture = 1\nfault = \"block\"\nduration_s = 1.0\n\
            [[faults]]\nslm = 0\nat_capture = 4\nfault = \"stall\"\n\
            [[faults]]\ncamera = 1\nfault = \"garbage\"\njump_us = 5\n\
            [[faults]]\nfault = \"panic\"\n\
            [[faults]]\ncamera = 1\nat_capture = 0\nafter_s = -1.0\nfault = \"disappear\"\nduration_s = 0.0\n\
            [[faults]]\ncamera = 1\nat_capture = 0\nfault = \"stop\"\nduration_s = 2.0\n";
        assert_eq!(
            errors(text),
            [
                "2:10: faults[0].camera: 8: the rig has 8 cameras (0 to 7)",
                "4:9: faults[0].fault: \"block\": allowed values for a camera are \"stop\", \"stall\", \"garbage\", \"timestamp_jump\", \"disappear\", \"panic\"",
                "7:7: faults[1].slm: needs at_frame = N (the frame it fires at, from 0)",
                "8:14: faults[1].at_capture: only a camera fault has at_capture (an SLM's: at_frame)",
                "9:9: faults[1].fault: \"stall\": allowed values for an SLM are \"block\", \"error\", \"panic\"",
                "9:9: faults[1].duration_s: fault = \"stall\" needs duration_s (seconds)",
                "11:10: faults[2].camera: needs at_capture = N or after_s = SECONDS (when it fires)",
                "12:9: faults[2].garbage: fault = \"garbage\" needs garbage = \"wrong_size\" | \"random_depth\" | \"empty_color\" | \"zero_timestamp\" | \"backward_timestamp\"",
                "13:11: faults[2].jump_us: only fault = \"timestamp_jump\" has jump_us",
                "14:1: faults[3]: needs camera = K or slm = K (the device the fault is injected into)",
                "19:11: faults[4].after_s: give at_capture or after_s, not both",
                "21:14: faults[4].duration_s: 0: must be more than 0 and at most 3600 s",
                "26:14: faults[5].duration_s: only \"stall\", \"disappear\" and \"block\" last for duration_s",
            ]
        );
        let e = errors("[[faults]]\ncamera = 0\nat_capture = 1\nfault = \"explode\"\n");
        assert_eq!(e.len(), 1);
        assert!(
            e[0].starts_with("4:9: faults[0].fault: \"explode\": allowed values are \"stop\""),
            "{e:?}"
        );
    }

    #[test]
    fn faults_are_refused_with_real_devices_at_their_key() {
        let text = "extrinsics = \"x.toml\"\n[source]\nkind = \"devices\"\n\
            [[cameras]]\nserial = \"000001\"\n\
            [[faults]]\ncamera = 0\nat_capture = 1\nfault = \"panic\"\n\
            [[faults]]\nslm = 0\nat_frame = 1\nfault = \"panic\"\n";
        let e = errors(text);
        let faults: Vec<&String> = e.iter().filter(|l| l.contains("faults[")).collect();
        assert_eq!(
            faults,
            [
                "7:10: faults[0].camera: source.kind = \"devices\": faults are injected with \"sim\" and \"recordings\" sources only (real hardware is not faked)",
                "11:7: faults[1].slm: source.kind = \"devices\": faults are injected with \"sim\" and \"recordings\" sources only (real hardware is not faked)",
            ]
        );
    }

    #[test]
    fn an_unknown_section_lists_the_allowed_ones() {
        let e = errors("\n[metric]\nlisten = \"127.0.0.1:1\"\n");
        assert_eq!(e.len(), 1);
        assert!(
            e[0].starts_with("2:2: metric: unknown key; allowed top-level keys are \"source\""),
            "{e:?}"
        );
    }
}
