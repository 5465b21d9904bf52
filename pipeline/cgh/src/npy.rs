//! NumPy `.npy` output (format version 1.0), so that fields and intensities can be studied with
//! NumPy (`numpy.load`) without a converter.
//!
//! The file is the magic `\x93NUMPY`, the version bytes `1, 0`, the header length as a
//! little-endian u16, then a Python dict literal such as
//! `{'descr': '<c8', 'fortran_order': False, 'shape': (1080, 1920), }` padded with spaces and
//! ended by `\n` so that the data starts at a multiple of 64 bytes (what NumPy itself writes),
//! then the values in C (row-major) order, little-endian whatever the host.

use std::io::{self, Write};

use crate::Complex32;

/// Values converted per write call: bounds the staging buffer, keeps the calls large.
const CHUNK: usize = 8192;

/// The complete header (magic to newline) for an array of type `descr` and `shape`.
fn header(descr: &str, shape: (usize, usize)) -> io::Result<Vec<u8>> {
    let dict = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({}, {}), }}",
        shape.0, shape.1
    );
    // 6 magic + 2 version + 2 length bytes precede the dict; the dict plus padding plus the
    // newline must bring the total to a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    let total = unpadded.div_ceil(64) * 64;
    let header_len = u16::try_from(total - 10).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            "npy header longer than format 1.0 allows",
        )
    })?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.resize(total - 1, b' ');
    out.push(b'\n');
    Ok(out)
}

fn check_len(height: usize, width: usize, len: usize) -> io::Result<()> {
    if height.checked_mul(width) == Some(len) {
        Ok(())
    } else {
        Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("npy: {len} values do not fill a {height}x{width} array"),
        ))
    }
}

/// Writes `data` (row-major, `height` rows of `width`) as a NumPy complex64 array of shape
/// `(height, width)`: dtype `<c8`, real then imaginary part as little-endian f32.
///
/// Errors: `data.len() != height * width` (`InvalidInput`, nothing written), or the writer's.
/// Unbuffered writers get one write per 8192 values; wrap files in a `BufWriter` anyway.
pub fn write_npy_complex64(
    mut w: impl Write,
    height: usize,
    width: usize,
    data: &[Complex32],
) -> io::Result<()> {
    check_len(height, width, data.len())?;
    w.write_all(&header("<c8", (height, width))?)?;
    let mut buf = Vec::with_capacity(8 * CHUNK.min(data.len()));
    for chunk in data.chunks(CHUNK) {
        buf.clear();
        for c in chunk {
            buf.extend_from_slice(&c.re.to_le_bytes());
            buf.extend_from_slice(&c.im.to_le_bytes());
        }
        w.write_all(&buf)?;
    }
    w.flush()
}

/// Writes `data` (row-major, `height` rows of `width`, e.g. an intensity |U|^2) as a NumPy
/// float32 array of shape `(height, width)`: dtype `<f4`, little-endian.
///
/// Errors: `data.len() != height * width` (`InvalidInput`, nothing written), or the writer's.
pub fn write_npy_f32(
    mut w: impl Write,
    height: usize,
    width: usize,
    data: &[f32],
) -> io::Result<()> {
    check_len(height, width, data.len())?;
    w.write_all(&header("<f4", (height, width))?)?;
    let mut buf = Vec::with_capacity(4 * CHUNK.min(data.len()));
    for chunk in data.chunks(CHUNK) {
        buf.clear();
        for x in chunk {
            buf.extend_from_slice(&x.to_le_bytes());
        }
        w.write_all(&buf)?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_aligned_and_ends_in_newline() {
        for shape in [(0, 0), (1, 1), (1080, 1920), (usize::MAX, usize::MAX)] {
            let h = header("<c8", shape).expect("fits");
            assert_eq!(h.len() % 64, 0, "{shape:?}");
            assert_eq!(h.last(), Some(&b'\n'));
            let len = u16::from_le_bytes([h[8], h[9]]) as usize;
            assert_eq!(len + 10, h.len());
        }
    }
}
