//! Phase-only 8-bit encoding for an SLM, and its inverse for reconstruction.

use std::f64::consts::TAU;

use rayon::prelude::*;

use crate::{CghError, Complex32};

/// Per-wavelength lookup table from phase bin to SLM grey level.
///
/// Bin `b` covers phases `[2 pi b / 256, 2 pi (b + 1) / 256)`; `levels[b]` is the grey level that
/// makes the SLM show (about) that bin's phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PhaseLut {
    /// Grey level for each of the 256 phase bins.
    pub levels: [u8; 256],
}

impl Default for PhaseLut {
    fn default() -> Self {
        Self::linear()
    }
}

impl PhaseLut {
    /// The identity table: bin b shows grey level b (an SLM whose 0..255 spans exactly 2 pi).
    pub fn linear() -> Self {
        let mut levels = [0u8; 256];
        for (b, l) in levels.iter_mut().enumerate() {
            *l = b as u8;
        }
        Self { levels }
    }

    /// Phase shown for grey `level`, radians in [0, 2 pi): the centre of the bin(s) that map to
    /// it (for the linear table, `2 pi (level + 0.5) / 256`). Several bins: their circular mean.
    /// A level no bin maps to takes the bins of the nearest level that is used.
    pub fn phase_of_level(&self, level: u8) -> f64 {
        let nearest = self
            .levels
            .iter()
            .map(|&l| l.abs_diff(level))
            .min()
            .unwrap_or(0);
        let (mut sc, mut ss, mut n) = (0.0f64, 0.0f64, 0usize);
        let mut last = 0.0;
        for (b, &l) in self.levels.iter().enumerate() {
            if l.abs_diff(level) == nearest {
                let phi = TAU * (b as f64 + 0.5) / 256.0;
                sc += phi.cos();
                ss += phi.sin();
                n += 1;
                last = phi;
            }
        }
        if n == 1 {
            // Exact bin centre, no round trip through atan2.
            return last;
        }
        let phi = ss.atan2(sc);
        // Opposite bins cancel to (0, 0); atan2 then gives 0, a finite answer.
        if phi < 0.0 { phi + TAU } else { phi }
    }
}

/// Encodes `field` as phase-only grey levels: `out[k] = lut.levels[floor(256 frac(arg / 2 pi))]`,
/// arg taken in [0, 2 pi). A zero (or non-finite) value encodes as phase 0, i.e. `lut.levels[0]`.
/// `out` must have `field`'s length.
pub fn encode_phase_only(
    field: &[Complex32],
    lut: &PhaseLut,
    out: &mut [u8],
) -> Result<(), CghError> {
    if out.len() != field.len() {
        return Err(CghError::BufferSize {
            expected: field.len(),
            actual: out.len(),
        });
    }
    out.par_chunks_mut(8192)
        .zip(field.par_chunks(8192))
        .for_each(|(o, f)| {
            for (o, c) in o.iter_mut().zip(f) {
                let mut t = c.im.atan2(c.re) / std::f32::consts::TAU;
                if t < 0.0 {
                    t += 1.0;
                }
                // NaN casts to 0; t just under 0 can round to exactly 1.0, hence the min.
                let bin = ((t * 256.0) as usize).min(255);
                *o = lut.levels[bin];
            }
        });
    Ok(())
}

/// The field an SLM showing `levels` reflects, for reconstruction: `exp(j phase_of_level)`, unit
/// magnitude. `out` is cleared and refilled to `levels`' length.
pub fn field_from_phase_levels(levels: &[u8], lut: &PhaseLut, out: &mut Vec<Complex32>) {
    let mut table = [Complex32::new(0.0, 0.0); 256];
    for (l, t) in table.iter_mut().enumerate() {
        let (s, c) = lut.phase_of_level(l as u8).sin_cos();
        *t = Complex32::new(c as f32, s as f32);
    }
    out.clear();
    out.extend(levels.iter().map(|&l| table[l as usize]));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_inverse_is_bin_centre() {
        let lut = PhaseLut::linear();
        for l in 0..=255u8 {
            let phi = lut.phase_of_level(l);
            assert!((phi - TAU * (f64::from(l) + 0.5) / 256.0).abs() < 1e-12);
        }
    }

    #[test]
    fn nonlinear_lut_inverse() {
        // Two bins per level (levels 0..128), and level 200 unused.
        let mut levels = [0u8; 256];
        for (b, l) in levels.iter_mut().enumerate() {
            *l = (b / 2) as u8;
        }
        let lut = PhaseLut { levels };
        let phi = lut.phase_of_level(10);
        assert!((phi - TAU * 21.0 / 256.0).abs() < 1e-9, "{phi}");
        let far = lut.phase_of_level(200);
        assert!(far.is_finite() && (0.0..TAU).contains(&far));
    }
}
