//! SLM outputs implementing [`holorig_core::SlmOutput`].
//!
//! - [`FileSink`]: writes each presented frame as 8-bit PNGs, one per wavelength plane.
//! - [`NullOutput`]: accepts and counts frames (benchmarks, allocation tests).
//! - [`raw::RawSink`]: appends frames to one raw stream file (layout in [`raw`]).
//! - [`window::WindowOutput`]: a borderless fullscreen window on the SLM's monitor, drawn 1:1
//!   with wgpu, optionally colour-sequential.
//! - [`serial::LineControl`]: the SLM's controller over a serial line ([`serial::SlmControl`]).

pub mod raw;
pub mod serial;
pub mod window;

use holorig_core::image_io::write_gray8;
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use std::path::PathBuf;

/// Which files a [`FileSink`] keeps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileMode {
    /// Overwrite `NAME_<nm>nm.png` with every frame: the directory always shows the latest.
    Latest,
    /// Write `NAME_<sequence>_<nm>nm.png` for every frame.
    Sequence,
}

/// Writes frames to PNG files in a directory.
pub struct FileSink {
    name: String,
    dir: PathBuf,
    geometry: SlmGeometry,
    mode: FileMode,
    written: u64,
}

impl FileSink {
    /// A sink writing into `dir` (created if missing), files named after `name`.
    pub fn new(
        name: &str,
        dir: impl Into<PathBuf>,
        geometry: SlmGeometry,
        mode: FileMode,
    ) -> Result<Self, SlmError> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(|e| SlmError::Io {
            output: name.to_string(),
            message: format!("{}: {e}", dir.display()),
        })?;
        Ok(Self {
            name: name.to_string(),
            dir,
            geometry,
            mode,
            written: 0,
        })
    }

    /// Frames written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// The file a plane of a frame goes to.
    pub fn path_for(&self, sequence: u64, wavelength_m: f64) -> PathBuf {
        let nm = (wavelength_m * 1e9).round() as u64;
        match self.mode {
            FileMode::Latest => self.dir.join(format!("{}_{nm}nm.png", self.name)),
            FileMode::Sequence => self
                .dir
                .join(format!("{}_{sequence:06}_{nm}nm.png", self.name)),
        }
    }
}

impl SlmOutput for FileSink {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame(&self.name, frame)?;
        for (plane, &lambda) in frame.planes.iter().zip(&self.geometry.wavelengths_m) {
            let path = self.path_for(frame.sequence, lambda);
            // Write beside and rename, so a reader never sees a half-written file.
            let tmp = path.with_extension("png.part");
            write_gray8(&tmp, frame.width, frame.height, plane)
                .and_then(|()| {
                    std::fs::rename(&tmp, &path).map_err(|source| {
                        holorig_core::image_io::ImageError::Io {
                            path: path.display().to_string(),
                            source,
                        }
                    })
                })
                .map_err(|e| SlmError::Io {
                    output: self.name.clone(),
                    message: e.to_string(),
                })?;
        }
        self.written += 1;
        Ok(())
    }
}

/// Accepts frames and counts them.
pub struct NullOutput {
    geometry: SlmGeometry,
    presented: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl NullOutput {
    /// A null output of the given geometry.
    pub fn new(geometry: SlmGeometry) -> Self {
        Self {
            geometry,
            presented: Default::default(),
        }
    }

    /// A counter of presented frames that stays readable after the output is handed away.
    pub fn counter(&self) -> std::sync::Arc<std::sync::atomic::AtomicU64> {
        std::sync::Arc::clone(&self.presented)
    }
}

impl SlmOutput for NullOutput {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame("null", frame)?;
        self.presented
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> SlmGeometry {
        SlmGeometry {
            width: 4,
            height: 3,
            pixel_pitch_m: 8e-6,
            wavelengths_m: vec![638e-9, 520e-9],
            bit_depth: 8,
        }
    }

    #[test]
    fn file_sink_writes_one_png_per_plane_and_rejects_wrong_frames() {
        let dir = holorig_core::scratch::ScratchDir::new("slm-test").expect("scratch dir");
        let mut sink =
            FileSink::new("viewer0", dir.path(), geometry(), FileMode::Sequence).expect("sink");
        let frame = SlmFrame {
            width: 4,
            height: 3,
            viewer: 0,
            sequence: 7,
            planes: vec![(0..12).collect(), vec![200; 12]],
        };
        sink.present(&frame).expect("present");
        let path = sink.path_for(7, 638e-9);
        assert!(path.ends_with("viewer0_000007_638nm.png"));
        let decoder = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(&path).expect("file"),
        ));
        let mut reader = decoder.read_info().expect("png");
        let mut buf = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut buf).expect("frame");
        assert_eq!((info.width, info.height), (4, 3));
        assert_eq!(&buf[..12], &(0..12).collect::<Vec<u8>>()[..]);
        let bad = SlmFrame {
            width: 4,
            height: 3,
            planes: vec![vec![0; 12]],
            ..Default::default()
        };
        let e = sink.present(&bad).expect_err("one plane missing");
        assert!(e.to_string().contains("2 planes"), "{e}");
    }

    #[test]
    fn null_output_counts() {
        let mut out = NullOutput::new(geometry());
        let n = out.counter();
        let frame = SlmFrame {
            width: 4,
            height: 3,
            planes: vec![vec![0; 12], vec![0; 12]],
            ..Default::default()
        };
        out.present(&frame).expect("present");
        assert_eq!(n.load(std::sync::atomic::Ordering::Relaxed), 1);
    }
}
