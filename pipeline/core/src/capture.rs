//! Capture buffers: what an RGB-D source delivers for one frame.

/// A depth image in the Azure Kinect's native unit: `u16` millimetres, 0 = invalid.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major millimetres, `width * height` entries.
    pub data_mm: Vec<u16>,
}

impl DepthImage {
    /// A zeroed image.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data_mm: vec![0; (width * height) as usize],
        }
    }

    /// Resize in place (allocates only when growing beyond the current capacity).
    pub fn resize(&mut self, width: u32, height: u32) {
        self.width = width;
        self.height = height;
        self.data_mm.resize((width * height) as usize, 0);
    }

    /// The valid (non-zero) pixels' depths, millimetres, sorted (allocates: for reports, not
    /// per frame).
    pub fn sorted_valid_mm(&self) -> Vec<u16> {
        let mut valid: Vec<u16> = self.data_mm.iter().copied().filter(|&d| d > 0).collect();
        valid.sort_unstable();
        valid
    }

    /// Median of the valid (non-zero) pixels, millimetres; `None` when there is none.
    pub fn median_valid_mm(&self) -> Option<u16> {
        let valid = self.sorted_valid_mm();
        valid.get(valid.len() / 2).copied()
    }
}

/// A colour image, 8-bit BGRA (the Azure Kinect's BGRA32 layout).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ColorImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major BGRA bytes, `4 * width * height` entries.
    pub bgra: Vec<u8>,
}

impl ColorImage {
    /// A black, opaque image.
    pub fn new(width: u32, height: u32) -> Self {
        let mut img = Self::default();
        img.resize(width, height);
        img
    }

    /// Resize in place (allocates only when growing beyond the current capacity).
    pub fn resize(&mut self, width: u32, height: u32) {
        self.width = width;
        self.height = height;
        self.bgra.resize((4 * width * height) as usize, 0);
    }

    /// The (r, g, b) of pixel (u, v).
    #[inline]
    pub fn rgb(&self, u: u32, v: u32) -> [u8; 3] {
        self.rgb_at((v * self.width + u) as usize)
    }

    /// The (r, g, b) of the pixel with row-major index `texel` (`v * width + u`).
    #[inline]
    pub fn rgb_at(&self, texel: usize) -> [u8; 3] {
        let i = 4 * texel;
        [self.bgra[i + 2], self.bgra[i + 1], self.bgra[i]]
    }
}

/// An infrared image as the Azure Kinect delivers it: `u16` raw intensity (no unit), passive or
/// active IR in the depth camera's geometry.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct IrImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major intensities, `width * height` entries.
    pub data: Vec<u16>,
}

impl IrImage {
    /// Resize in place (allocates only when growing beyond the current capacity).
    pub fn resize(&mut self, width: u32, height: u32) {
        self.width = width;
        self.height = height;
        self.data.resize((width * height) as usize, 0);
    }
}

/// One frame from one RGB-D camera.
#[derive(Clone, Debug, Default)]
pub struct Capture {
    /// Index of the camera in the rig (0-based).
    pub camera_index: usize,
    /// Frame number from this camera, counting from 0 at start.
    pub sequence: u64,
    /// Device timestamp of the depth frame's centre of exposure, microseconds of the device clock.
    pub device_timestamp_us: u64,
    /// Depth in millimetres (NFOV unbinned 640x576 by default).
    pub depth: DepthImage,
    /// Colour, when the camera delivered one with this frame.
    pub color: Option<ColorImage>,
    /// Infrared, when the source delivers it (recordings do; the pipeline does not use it).
    pub ir: Option<IrImage>,
}
