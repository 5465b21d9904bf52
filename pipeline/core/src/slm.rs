//! The SLM output trait: what a window on the SLM's monitor, a file sink and a null output share.

/// The most wavelengths (colour planes) an SLM is driven at, and so a hologram has.
pub const MAX_WAVELENGTHS: usize = 8;

/// What an SLM can show.
#[derive(Clone, Debug, PartialEq)]
pub struct SlmGeometry {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel pitch, metres.
    pub pixel_pitch_m: f64,
    /// Wavelengths the SLM is driven at, metres (one pattern plane each).
    pub wavelengths_m: Vec<f64>,
    /// Grey levels are `0..2^bit_depth`.
    pub bit_depth: u8,
}

/// Which monitor the SLM window goes to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MonitorSelector {
    /// The display's primary monitor.
    Primary,
    /// The monitor of this name, as the display reports it (X11: the RandR output name, e.g. `HDMI-1`).
    Name(String),
    /// The monitor at this position in the display's list of monitors.
    Index(usize),
}

impl std::fmt::Display for MonitorSelector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Primary => write!(f, "the primary monitor"),
            Self::Name(n) => write!(f, "monitor '{n}'"),
            Self::Index(i) => write!(f, "monitor #{i}"),
        }
    }
}

/// In rig files a monitor name (a string, e.g. `"DP-1"`) or index (an integer >= 0); the
/// primary monitor is the key left out.
impl<'de> serde::Deserialize<'de> for MonitorSelector {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = MonitorSelector;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a monitor name (string, e.g. \"DP-1\") or index (integer >= 0)")
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<MonitorSelector, E> {
                if s.is_empty() {
                    return Err(E::custom("an empty monitor name"));
                }
                Ok(MonitorSelector::Name(s.to_string()))
            }
            fn visit_i64<E: serde::de::Error>(self, i: i64) -> Result<MonitorSelector, E> {
                usize::try_from(i)
                    .map(MonitorSelector::Index)
                    .map_err(|_| E::custom(format!("monitor index {i}: must be 0 or more")))
            }
            fn visit_u64<E: serde::de::Error>(self, i: u64) -> Result<MonitorSelector, E> {
                usize::try_from(i)
                    .map(MonitorSelector::Index)
                    .map_err(|_| E::custom(format!("monitor index {i} is too large")))
            }
        }
        d.deserialize_any(V)
    }
}

/// One displayable frame: one 8-bit plane per wavelength of the geometry, row-major.
#[derive(Debug, Default, PartialEq)]
pub struct SlmFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Index of the viewer this frame is for.
    pub viewer: usize,
    /// Capture-set sequence number it was computed from.
    pub sequence: u64,
    /// One plane per wavelength, each `width * height` grey levels.
    pub planes: Vec<Vec<u8>>,
}

// By hand: the derived `clone_from` would allocate anew instead of reusing the planes.
impl Clone for SlmFrame {
    fn clone(&self) -> Self {
        Self {
            width: self.width,
            height: self.height,
            viewer: self.viewer,
            sequence: self.sequence,
            planes: self.planes.clone(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.width = source.width;
        self.height = source.height;
        self.viewer = source.viewer;
        self.sequence = source.sequence;
        self.planes.clone_from(&source.planes);
    }
}

/// Why an SLM output failed.
#[derive(Debug, thiserror::Error)]
pub enum SlmError {
    /// The frame does not match the output's geometry.
    #[error("SLM {output}: frame is {got}, output expects {expected}")]
    Geometry {
        /// Name of the output.
        output: String,
        /// What the frame carried.
        got: String,
        /// What the output expects.
        expected: String,
    },
    /// Writing or showing failed.
    #[error("SLM {output}: {message}")]
    Io {
        /// Name of the output.
        output: String,
        /// What went wrong.
        message: String,
    },
}

/// A spatial light modulator (or anything standing in for one).
pub trait SlmOutput: Send {
    /// What this output shows.
    fn geometry(&self) -> &SlmGeometry;

    /// Show one frame. May block until the display takes it.
    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError>;

    /// Check a frame against the geometry (for implementations to call first).
    fn check_frame(&self, name: &str, frame: &SlmFrame) -> Result<(), SlmError> {
        let g = self.geometry();
        let plane_ok = frame
            .planes
            .iter()
            .all(|p| p.len() == (g.width * g.height) as usize);
        if frame.width != g.width
            || frame.height != g.height
            || frame.planes.len() != g.wavelengths_m.len()
            || !plane_ok
        {
            return Err(SlmError::Geometry {
                output: name.to_string(),
                got: format!(
                    "{}x{} with {} planes",
                    frame.width,
                    frame.height,
                    frame.planes.len()
                ),
                expected: format!(
                    "{}x{} with {} planes",
                    g.width,
                    g.height,
                    g.wavelengths_m.len()
                ),
            });
        }
        Ok(())
    }
}

/// A boxed output is an output.
impl<T: SlmOutput + ?Sized> SlmOutput for Box<T> {
    fn geometry(&self) -> &SlmGeometry {
        (**self).geometry()
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        (**self).present(frame)
    }

    fn check_frame(&self, name: &str, frame: &SlmFrame) -> Result<(), SlmError> {
        (**self).check_frame(name, frame)
    }
}
