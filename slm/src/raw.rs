//! Raw file sink: every presented frame appended to one stream file, planes back to back.
//!
//! Layout (all integers little-endian):
//!
//! | bytes | what |
//! | --- | --- |
//! | 8 | magic `HRSLMRAW` |
//! | 4 | format version, `1` |
//! | 4 | width W, pixels |
//! | 4 | height H, pixels |
//! | 4 | plane count P (one per wavelength) |
//! | 4 P | each plane's wavelength, nanometres (rounded) |
//!
//! then one record per frame, each `16 + P W H` bytes (so frame k sits at a fixed offset):
//!
//! | bytes | what |
//! | --- | --- |
//! | 8 | capture-set sequence number |
//! | 8 | viewer index |
//! | W H, P times | the planes in wavelength order, each row-major 8-bit grey levels |

use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// The stream's first 8 bytes.
pub const RAW_MAGIC: &[u8; 8] = b"HRSLMRAW";
/// The stream format version this crate writes and reads.
pub const RAW_VERSION: u32 = 1;

/// Appends frames to a raw stream file (layout in the module docs).
pub struct RawSink {
    name: String,
    path: PathBuf,
    geometry: SlmGeometry,
    out: BufWriter<std::fs::File>,
    written: u64,
}

impl RawSink {
    /// Create (or truncate) `path` and write the stream header.
    pub fn create(
        name: &str,
        path: impl Into<PathBuf>,
        geometry: SlmGeometry,
    ) -> Result<Self, SlmError> {
        let path = path.into();
        let io = |e: std::io::Error| SlmError::Io {
            output: name.to_string(),
            message: format!("{}: {e}", path.display()),
        };
        let file = std::fs::File::create(&path).map_err(io)?;
        let mut out = BufWriter::new(file);
        let mut header = Vec::with_capacity(24 + 4 * geometry.wavelengths_m.len());
        header.extend_from_slice(RAW_MAGIC);
        for v in [
            RAW_VERSION,
            geometry.width,
            geometry.height,
            geometry.wavelengths_m.len() as u32,
        ] {
            header.extend_from_slice(&v.to_le_bytes());
        }
        for &l in &geometry.wavelengths_m {
            header.extend_from_slice(&((l * 1e9).round() as u32).to_le_bytes());
        }
        out.write_all(&header)
            .and_then(|()| out.flush())
            .map_err(io)?;
        Ok(Self {
            name: name.to_string(),
            path,
            geometry,
            out,
            written: 0,
        })
    }

    /// Frames written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// The stream file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl SlmOutput for RawSink {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame(&self.name, frame)?;
        let result = (|| {
            self.out.write_all(&frame.sequence.to_le_bytes())?;
            self.out.write_all(&(frame.viewer as u64).to_le_bytes())?;
            for plane in &frame.planes {
                self.out.write_all(plane)?;
            }
            // Whole records only reach the file: a reader never sees a frame's first half alone
            // unless the disk fills.
            self.out.flush()
        })();
        result.map_err(|e| SlmError::Io {
            output: self.name.clone(),
            message: format!("{}: frame {}: {e}", self.path.display(), self.written),
        })?;
        self.written += 1;
        Ok(())
    }
}

/// Why a raw stream could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RawError {
    /// Reading the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// The header is not a raw SLM stream's.
    #[error("{path}: byte {offset}: {message}")]
    Header {
        /// The file.
        path: String,
        /// Byte offset of the bad field.
        offset: u64,
        /// What is wrong.
        message: String,
    },
    /// The file ends inside a frame record.
    #[error("{path}: frame {frame} is cut short at byte {offset}")]
    Truncated {
        /// The file.
        path: String,
        /// Index of the incomplete frame.
        frame: u64,
        /// Where its record starts.
        offset: u64,
    },
}

/// Reads a raw stream back frame by frame.
pub struct RawReader {
    path: String,
    input: std::io::BufReader<std::fs::File>,
    /// Width, height, wavelengths (nm) from the header.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Each plane's wavelength, nanometres.
    pub wavelengths_nm: Vec<u32>,
    next: u64,
    header_len: u64,
    /// Bytes per frame record, 16 + P W H (checked to fit when opened).
    record_len: u64,
}

impl RawReader {
    /// Open a stream and read its header.
    pub fn open(path: &Path) -> Result<Self, RawError> {
        let shown = path.display().to_string();
        let io = |source| RawError::Io {
            path: shown.clone(),
            source,
        };
        let mut input = std::io::BufReader::new(std::fs::File::open(path).map_err(io)?);
        let mut fixed = [0u8; 24];
        let bad = |offset, message: &str| RawError::Header {
            path: shown.clone(),
            offset,
            message: message.into(),
        };
        input
            .read_exact(&mut fixed)
            .map_err(|_| bad(0, "shorter than the 24-byte header"))?;
        if &fixed[..8] != RAW_MAGIC {
            return Err(bad(0, "not a raw SLM stream (magic is not HRSLMRAW)"));
        }
        let word =
            |i: usize| u32::from_le_bytes([fixed[i], fixed[i + 1], fixed[i + 2], fixed[i + 3]]);
        if word(8) != RAW_VERSION {
            return Err(bad(
                8,
                &format!("version {} (this reader knows {RAW_VERSION})", word(8)),
            ));
        }
        let (width, height, planes) = (word(12), word(16), word(20));
        if width == 0 || height == 0 || planes == 0 || planes > 16 {
            return Err(bad(12, &format!("{width}x{height} with {planes} planes")));
        }
        // A record must be addressable (and a plane fit in memory's address space); nothing is
        // allocated for it until its bytes arrive, so a header claiming huge frames costs nothing.
        let plane = u64::from(width) * u64::from(height);
        let record_len = plane
            .checked_mul(u64::from(planes))
            .and_then(|b| b.checked_add(16))
            .filter(|_| usize::try_from(plane).is_ok())
            .ok_or_else(|| {
                bad(
                    12,
                    &format!("{width}x{height} with {planes} planes: a frame too large to address"),
                )
            })?;
        let mut wl = vec![0u8; 4 * planes as usize];
        input
            .read_exact(&mut wl)
            .map_err(|_| bad(24, "the wavelength list is cut short"))?;
        let wavelengths_nm = wl
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(Self {
            path: shown,
            input,
            width,
            height,
            wavelengths_nm,
            next: 0,
            header_len: 24 + 4 * planes as u64,
            record_len,
        })
    }

    /// The next frame into `frame` (its planes reused); `false` at the clean end of the stream.
    pub fn read_into(&mut self, frame: &mut SlmFrame) -> Result<bool, RawError> {
        // `next` whole records were read, so this is at most the bytes read so far.
        let offset = self.header_len + self.next * self.record_len;
        let mut head = [0u8; 16];
        let mut got = 0;
        while got < head.len() {
            match self.input.read(&mut head[got..]) {
                Ok(0) if got == 0 => return Ok(false),
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(RawError::Io {
                        path: self.path.clone(),
                        source,
                    });
                }
            }
        }
        let truncated = || RawError::Truncated {
            path: self.path.clone(),
            frame: self.next,
            offset,
        };
        if got < head.len() {
            return Err(truncated());
        }
        // Fits: checked against the address space when the header was read.
        let n = self.width as usize * self.height as usize;
        frame.width = self.width;
        frame.height = self.height;
        frame.sequence = u64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
        frame.viewer = u64::from_le_bytes(head[8..].try_into().expect("8 bytes")) as usize;
        frame
            .planes
            .resize_with(self.wavelengths_nm.len(), Vec::new);
        for plane in &mut frame.planes {
            // Grown as the bytes arrive (a reused plane already has room), never to what a
            // damaged header claims ahead of the data.
            plane.clear();
            let got = (&mut self.input)
                .take(n as u64)
                .read_to_end(plane)
                .map_err(|source| RawError::Io {
                    path: self.path.clone(),
                    source,
                })?;
            if got < n {
                return Err(truncated());
            }
        }
        self.next += 1;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> SlmGeometry {
        SlmGeometry {
            width: 5,
            height: 3,
            pixel_pitch_m: 8e-6,
            wavelengths_m: vec![638e-9, 520e-9, 450e-9],
            bit_depth: 8,
        }
    }

    fn frame(sequence: u64) -> SlmFrame {
        SlmFrame {
            width: 5,
            height: 3,
            viewer: 2,
            sequence,
            planes: (0..3)
                .map(|p| {
                    (0..15)
                        .map(|i| (i * 17 + p * 5 + sequence as usize) as u8)
                        .collect()
                })
                .collect(),
        }
    }

    #[test]
    fn frames_round_trip_with_the_documented_layout() {
        let dir = holorig_core::scratch::ScratchDir::new("raw").expect("dir");
        let path = dir.join("viewer2.raw");
        let mut sink = RawSink::create("viewer2", &path, geometry()).expect("sink");
        for s in [10, 11, 12] {
            sink.present(&frame(s)).expect("present");
        }
        let bad = SlmFrame {
            width: 5,
            height: 3,
            planes: vec![vec![0; 15]; 2],
            ..Default::default()
        };
        assert!(sink.present(&bad).is_err());
        assert_eq!(sink.written(), 3);
        drop(sink);
        let bytes = std::fs::read(&path).expect("read");
        // Header 24 + 3 wavelengths, then 3 records of 16 + 3 * 15 bytes.
        assert_eq!(bytes.len(), 24 + 12 + 3 * (16 + 45));
        assert_eq!(&bytes[..8], b"HRSLMRAW");
        assert_eq!(u32::from_le_bytes(bytes[24..28].try_into().unwrap()), 638);
        let second = 36 + 61;
        assert_eq!(
            u64::from_le_bytes(bytes[second..second + 8].try_into().unwrap()),
            11
        );
        assert_eq!(&bytes[second + 16..second + 31], &frame(11).planes[0][..]);
        let mut reader = RawReader::open(&path).expect("reader");
        assert_eq!(reader.wavelengths_nm, vec![638, 520, 450]);
        let mut got = SlmFrame::default();
        for s in [10, 11, 12] {
            assert!(reader.read_into(&mut got).expect("frame"));
            assert_eq!(got, frame(s));
        }
        assert!(!reader.read_into(&mut got).expect("end"));
        // A cut record is reported with its frame index and offset.
        std::fs::write(&path, &bytes[..bytes.len() - 7]).expect("write");
        let mut reader = RawReader::open(&path).expect("reader");
        for _ in 0..2 {
            reader.read_into(&mut got).expect("whole frame");
        }
        let e = reader.read_into(&mut got).expect_err("cut");
        assert!(
            e.to_string().contains("frame 2") && e.to_string().contains("byte 158"),
            "{e}"
        );
        std::fs::write(&path, b"HRSLMRAX").expect("write");
        let e = RawReader::open(&path).map(|_| ()).expect_err("bad magic");
        assert!(e.to_string().contains("byte 0"), "{e}");
    }
}
