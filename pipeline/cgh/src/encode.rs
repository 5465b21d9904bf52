//! 8-bit encodings of a complex field for an SLM (phase-only, amplitude, double-phase) and the
//! fields an SLM showing them reflects, for reconstruction.

use std::f64::consts::TAU;

use rayon::prelude::*;

use crate::{CghError, Complex32, HologramGeometry, check_wavelength, reduce_cycles};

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
        Self {
            levels: std::array::from_fn(|b| b as u8),
        }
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

impl PhaseLut {
    /// The table for an SLM whose measured phase at grey level `g` is `response_rad[g]` radians
    /// (any offset or number of turns; taken modulo 2 pi). Each phase bin gets the grey level whose
    /// measured phase is circularly nearest the bin's centre `2 pi (b + 0.5) / 256`; ties go to the
    /// lower level. A response that spans less than 2 pi leaves the bins beyond it on the nearest
    /// end of the response; one that spans more picks, per bin, the nearest of its levels.
    ///
    /// [`PhaseLut::phase_of_level`] of the result is the centre of the bins that map to a level,
    /// which is within half the response's largest step of the measured phase.
    ///
    /// Errors: a non-finite entry ([`CghError::BadPhaseResponse`], its level).
    pub fn from_phase_response(response_rad: &[f64; 256]) -> Result<Self, CghError> {
        if let Some((level, &phase_rad)) = response_rad
            .iter()
            .enumerate()
            .find(|(_, p)| !p.is_finite())
        {
            return Err(CghError::BadPhaseResponse { level, phase_rad });
        }
        let wrapped = response_rad.map(|p| p.rem_euclid(TAU));
        let mut levels = [0u8; 256];
        for (b, l) in levels.iter_mut().enumerate() {
            let target = TAU * (b as f64 + 0.5) / 256.0;
            let mut best = (f64::INFINITY, 0usize);
            for (g, &p) in wrapped.iter().enumerate() {
                let d = (p - target).abs();
                // Phase is circular: 0.01 rad and 2 pi - 0.01 rad are 0.02 rad apart.
                let d = d.min(TAU - d);
                if d < best.0 {
                    best = (d, g);
                }
            }
            *l = best.1 as u8;
        }
        Ok(Self { levels })
    }
}

/// Phase bin (0..256) of `theta_rad`, any real angle: `floor(256 frac(theta / 2 pi))`.
#[inline]
fn phase_bin(theta_rad: f64) -> usize {
    let t = theta_rad / TAU;
    let t = t - t.floor();
    // NaN casts to 0; t just under 1 can round up to 256.0, hence the min.
    ((t * 256.0) as usize).min(255)
}

/// Lookup table from normalised amplitude bin to SLM grey level, for amplitude holograms.
///
/// Bin `b` covers normalised amplitudes `[b / 256, (b + 1) / 256)` (1.0 falls in bin 255);
/// `levels[b]` is the grey level that makes the SLM transmit (about) that bin's amplitude.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AmplitudeLut {
    /// Grey level for each of the 256 amplitude bins.
    pub levels: [u8; 256],
}

impl Default for AmplitudeLut {
    fn default() -> Self {
        Self::linear()
    }
}

impl AmplitudeLut {
    /// The identity table: bin b shows grey level b (an SLM whose amplitude is linear in grey;
    /// the same table as `from_gamma(1.0)`).
    pub fn linear() -> Self {
        Self {
            levels: std::array::from_fn(|b| b as u8),
        }
    }

    /// The table for an SLM whose amplitude transmittance at grey `g` is `(g / 255)^gamma`:
    /// `levels[b] = round(255 ((b + 0.5) / 256)^(1 / gamma))`.
    ///
    /// Errors: `gamma` not a positive finite number ([`CghError::BadGamma`]).
    pub fn from_gamma(gamma: f64) -> Result<Self, CghError> {
        if !(gamma.is_finite() && gamma > 0.0) {
            return Err(CghError::BadGamma { gamma });
        }
        let mut levels = [0u8; 256];
        for (b, l) in levels.iter_mut().enumerate() {
            let a = (b as f64 + 0.5) / 256.0;
            // a in (0, 1) keeps the power in (0, 1) for any positive gamma: no overflow, no NaN.
            *l = (255.0 * a.powf(1.0 / gamma)).round().clamp(0.0, 255.0) as u8;
        }
        Ok(Self { levels })
    }

    /// Normalised amplitude shown for grey `level`, in [0, 1]: the mean centre of the bins that
    /// map to it (for the linear table `(level + 0.5) / 256`). A level no bin maps to takes the
    /// bins of the nearest level that is used.
    pub fn amplitude_of_level(&self, level: u8) -> f64 {
        let nearest = self
            .levels
            .iter()
            .map(|&l| l.abs_diff(level))
            .min()
            .unwrap_or(0);
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (b, &l) in self.levels.iter().enumerate() {
            if l.abs_diff(level) == nearest {
                sum += (b as f64 + 0.5) / 256.0;
                n += 1;
            }
        }
        // n >= 1: some level is nearest.
        sum / n.max(1) as f64
    }
}

/// The plane wave that an amplitude hologram interferes the object wave with (unit amplitude).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum ReferenceWave {
    /// A plane wave travelling along +z: R = 1 on the hologram plane.
    #[default]
    OnAxis,
    /// A plane wave tilted by `angle_x_rad` in the x-z plane and `angle_y_rad` in the y-z plane:
    /// `R(x, y) = exp(j k (x sin angle_x + y sin angle_y))`, k = 2 pi / lambda. Its carrier,
    /// `sin(angle) / lambda` cycles per metre, must stay below the grid's `1 / (2 p)` to be
    /// represented (not checked: an aliased carrier is still a finite, if useless, hologram).
    OffAxis {
        /// Tilt toward +x, radians.
        angle_x_rad: f64,
        /// Tilt toward +y, radians.
        angle_y_rad: f64,
    },
}

impl ReferenceWave {
    /// Carrier frequencies (cycles per metre along x and y) at `wavelength_m` metres.
    fn carrier(&self, wavelength_m: f64) -> Result<(f64, f64), CghError> {
        match *self {
            Self::OnAxis => Ok((0.0, 0.0)),
            Self::OffAxis {
                angle_x_rad,
                angle_y_rad,
            } => {
                if !(angle_x_rad.is_finite() && angle_y_rad.is_finite()) {
                    return Err(CghError::BadReferenceAngle {
                        angle_x_rad,
                        angle_y_rad,
                    });
                }
                Ok((
                    angle_x_rad.sin() / wavelength_m,
                    angle_y_rad.sin() / wavelength_m,
                ))
            }
        }
    }

    /// `R` at every column (its x factor) and the y factor's carrier, phases reduced in f64.
    fn column_table(
        &self,
        geom: &HologramGeometry,
        wavelength_m: f64,
    ) -> Result<(Vec<(f64, f64)>, f64), CghError> {
        let (fx, fy) = self.carrier(wavelength_m)?;
        let table = (0..geom.width as usize)
            .map(|u| {
                let (s, c) = (TAU * reduce_cycles(geom.x_of(u) * fx)).sin_cos();
                (c, s)
            })
            .collect();
        Ok((table, fy))
    }
}

/// Calls `f(u, R(u, v))` for each column `u` of row `v`, R the reference as (re, im).
#[inline]
fn for_reference_row(
    columns: &[(f64, f64)],
    fy: f64,
    geom: &HologramGeometry,
    v: usize,
    mut f: impl FnMut(usize, f64, f64),
) {
    let (sy, cy) = (TAU * reduce_cycles(geom.y_of(v) * fy)).sin_cos();
    for (u, &(cx, sx)) in columns.iter().enumerate() {
        f(u, cx * cy - sx * sy, cx * sy + sx * cy);
    }
}

/// Calls `f(u, Re{O R*})` for each column `u` of row `v` of the object wave `row`.
#[inline]
fn interference_row(
    columns: &[(f64, f64)],
    fy: f64,
    geom: &HologramGeometry,
    v: usize,
    row: &[Complex32],
    mut f: impl FnMut(usize, f64),
) {
    for_reference_row(columns, fy, geom, v, |u, rr, ri| {
        let (or, oi) = finite(row[u]);
        // Re{(or + j oi)(rr - j ri)}.
        f(u, or * rr + oi * ri);
    });
}

fn check_field(geom: &HologramGeometry, len: usize, out_len: usize) -> Result<(), CghError> {
    geom.validate()?;
    if len != geom.pixels() {
        return Err(CghError::BufferSize {
            expected: geom.pixels(),
            actual: len,
        });
    }
    if out_len != geom.pixels() {
        return Err(CghError::BufferSize {
            expected: geom.pixels(),
            actual: out_len,
        });
    }
    Ok(())
}

/// A field sample as f64, non-finite ones as zero (as the reconstructor takes them).
#[inline]
fn finite(c: Complex32) -> (f64, f64) {
    if c.re.is_finite() && c.im.is_finite() {
        (f64::from(c.re), f64::from(c.im))
    } else {
        (0.0, 0.0)
    }
}

/// Relative range of `Re{O R*}` below which [`encode_amplitude`] takes a field as constant: about
/// a hundred f32 rounding steps, far below the 1/256 an 8-bit SLM resolves.
const FLAT_RELATIVE: f64 = 1e-5;

/// Encodes `field` (object wave O on the hologram plane, `geom`'s pixels, row-major) as an
/// amplitude hologram: the interference term `s = Re{O R*}` with the unit `reference` wave R at
/// `wavelength_m` metres, normalised to `t = (s - s_min) / (s_max - s_min)` in [0, 1] over the
/// whole field (the offset makes the transmittance non-negative, the scale uses the full grey
/// range), then `out[k] = lut.levels[min(floor(256 t), 255)]`. A field whose `s` is constant (all
/// zero, say; or varying by less than 1e-5 of its magnitude, which is f32 rounding) has no range
/// to scale and encodes as flat mid-grey, `t = 0.5`. Non-finite samples
/// count as zero. Reference phases are reduced in f64.
///
/// Errors (nothing written): bad geometry or wavelength, a non-finite reference angle, `field`
/// or `out` not `width * height` long.
pub fn encode_amplitude(
    field: &[Complex32],
    reference: &ReferenceWave,
    geom: &HologramGeometry,
    wavelength_m: f64,
    lut: &AmplitudeLut,
    out: &mut [u8],
) -> Result<(), CghError> {
    check_field(geom, field.len(), out.len())?;
    check_wavelength(wavelength_m)?;
    let (columns, fy) = reference.column_table(geom, wavelength_m)?;
    let w = geom.width as usize;
    let (lo, hi) = field
        .par_chunks(w)
        .enumerate()
        .map(|(v, row)| {
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            interference_row(&columns, fy, geom, v, row, |_, s| {
                lo = lo.min(s);
                hi = hi.max(s);
            });
            (lo, hi)
        })
        .reduce(
            || (f64::INFINITY, f64::NEG_INFINITY),
            |a, b| (a.0.min(b.0), a.1.max(b.1)),
        );
    let range = hi - lo;
    // A range below FLAT_RELATIVE of the level is the f32 field's own rounding, which scaling
    // to full contrast would turn into noise. `range > ..` is false for NaN too.
    let level = lo.abs().max(hi.abs());
    let flat = !(range > FLAT_RELATIVE * level && range > 0.0 && range.is_finite());
    out.par_chunks_mut(w)
        .zip(field.par_chunks(w))
        .enumerate()
        .for_each(|(v, (o, row))| {
            interference_row(&columns, fy, geom, v, row, |u, s| {
                let t = if flat { 0.5 } else { (s - lo) / range };
                o[u] = lut.levels[((t * 256.0) as usize).min(255)];
            });
        });
    Ok(())
}

/// The field an amplitude hologram `levels` transmits when lit by `reference` at `wavelength_m`
/// metres, for reconstruction: `t R(x, y)` with `t = amplitude_of_level(level)`. Re-illumination
/// gives back the object wave, plus its twin and the zero order (the bias that made `t`
/// non-negative), which an off-axis reference sends elsewhere. With `block_zero_order` the mean
/// of `t` over the hologram is subtracted first, as a display's zero-order (DC) stop would:
/// the bias no longer floods the reconstruction. `out` is cleared and refilled to
/// `width * height`.
///
/// Errors: bad geometry or wavelength, a non-finite reference angle, `levels` not
/// `width * height` long.
pub fn field_from_amplitude_levels(
    levels: &[u8],
    lut: &AmplitudeLut,
    reference: &ReferenceWave,
    geom: &HologramGeometry,
    wavelength_m: f64,
    block_zero_order: bool,
    out: &mut Vec<Complex32>,
) -> Result<(), CghError> {
    check_field(geom, levels.len(), levels.len())?;
    check_wavelength(wavelength_m)?;
    let (columns, fy) = reference.column_table(geom, wavelength_m)?;
    let mut table = [0.0f64; 256];
    for (l, t) in table.iter_mut().enumerate() {
        *t = lut.amplitude_of_level(l as u8);
    }
    if block_zero_order {
        // Mean by histogram: exact in f64 and no per-pixel float sum.
        let mut hist = [0u64; 256];
        for &l in levels {
            hist[l as usize] += 1;
        }
        let sum: f64 = hist.iter().zip(&table).map(|(&n, &t)| n as f64 * t).sum();
        let mean = sum / levels.len() as f64;
        for t in &mut table {
            *t -= mean;
        }
    }
    let w = geom.width as usize;
    out.clear();
    out.resize(levels.len(), Complex32::new(0.0, 0.0));
    out.par_chunks_mut(w)
        .zip(levels.par_chunks(w))
        .enumerate()
        .for_each(|(v, (o, row))| {
            for_reference_row(&columns, fy, geom, v, |u, rr, ri| {
                let a = table[row[u] as usize];
                o[u] = Complex32::new((a * rr) as f32, (a * ri) as f32);
            });
        });
    Ok(())
}

/// Double-phase encoding (Hsueh & Sawchuk, Appl. Opt. 17, 3874, 1978): each sample
/// `A exp(j phi)` of `field` (`geom`'s pixels, row-major), its magnitude normalised by the
/// field's largest, `a = |A| / max |A|` in [0, 1], is the mean of two unit phasors,
/// `phi + acos(a)` and `phi - acos(a)`. The SLM pixel (u, v) shows the first where `u + v` is
/// even and the second where it is odd (a checkerboard), so every 2x2 neighbourhood averages
/// to about the normalised field: its low-pass part is the field, the rest sits at the grid's
/// highest spatial frequency. Phases go to 8-bit through `lut` as in [`encode_phase_only`].
/// An all-zero field encodes as `+-pi/2` on the checkerboard (zero mean). Non-finite samples
/// count as zero.
///
/// Errors (nothing written): bad geometry, `field` or `out` not `width * height` long.
pub fn encode_double_phase(
    field: &[Complex32],
    geom: &HologramGeometry,
    lut: &PhaseLut,
    out: &mut [u8],
) -> Result<(), CghError> {
    check_field(geom, field.len(), out.len())?;
    let w = geom.width as usize;
    let peak = field
        .par_iter()
        .map(|&c| {
            let (re, im) = finite(c);
            re.hypot(im)
        })
        .reduce(|| 0.0, f64::max);
    let inv = if peak > 0.0 && peak.is_finite() {
        1.0 / peak
    } else {
        0.0
    };
    out.par_chunks_mut(w)
        .zip(field.par_chunks(w))
        .enumerate()
        .for_each(|(v, (o, row))| {
            for (u, (o, &c)) in o.iter_mut().zip(row).enumerate() {
                let (re, im) = finite(c);
                // The clamp keeps acos off NaN when rounding puts a hair above 1.
                let a = (re.hypot(im) * inv).clamp(0.0, 1.0);
                let phi = im.atan2(re);
                let half = a.acos();
                let theta = if (u + v) % 2 == 0 {
                    phi + half
                } else {
                    phi - half
                };
                *o = lut.levels[phase_bin(theta)];
            }
        });
    Ok(())
}

/// The low-pass a double-phase display relies on (its Fourier-plane filter), for reconstruction:
/// `out` is `field` (e.g. an SLM's unit phasors from [`field_from_phase_levels`]) smoothed by the
/// separable kernel `[1 2 1] / 4` along each axis, edges replicated. That is the mean of the four
/// 2x2 neighbourhood averages around each pixel, centred so nothing shifts; its response
/// `cos^2(pi f p)` vanishes at the grid's highest frequency, where the checkerboard of
/// [`encode_double_phase`] puts the part that is not the field. `out` is cleared and refilled to
/// `width * height`.
///
/// Errors: bad geometry, `field` not `width * height` long.
pub fn double_phase_lowpass(
    field: &[Complex32],
    geom: &HologramGeometry,
    out: &mut Vec<Complex32>,
) -> Result<(), CghError> {
    check_field(geom, field.len(), field.len())?;
    let (w, h) = (geom.width as usize, geom.height as usize);
    let smooth = |a: Complex32, b: Complex32, c: Complex32| (a + b * 2.0 + c) * 0.25;
    // Rows first into `out`, then columns from a copy of it row by row.
    out.clear();
    out.resize(field.len(), Complex32::new(0.0, 0.0));
    out.par_chunks_mut(w)
        .zip(field.par_chunks(w))
        .for_each(|(o, row)| {
            for (u, o) in o.iter_mut().enumerate() {
                let (l, r) = (row[u.saturating_sub(1)], row[(u + 1).min(w - 1)]);
                *o = smooth(l, row[u], r);
            }
        });
    let rows = out.clone();
    out.par_chunks_mut(w).enumerate().for_each(|(v, o)| {
        let up = &rows[v.saturating_sub(1) * w..][..w];
        let mid = &rows[v * w..][..w];
        let down = &rows[(v + 1).min(h - 1) * w..][..w];
        for (u, o) in o.iter_mut().enumerate() {
            *o = smooth(up[u], mid[u], down[u]);
        }
    });
    Ok(())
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

/// What an SLM's display gives the viewer.
#[derive(Clone, Copy, Debug)]
pub struct Display<'a> {
    /// How the levels were made.
    pub encoding: crate::Encoding,
    /// The panel's phase response (phase and double-phase encodings).
    pub phase_lut: &'a PhaseLut,
    /// The panel's amplitude response (amplitude encoding).
    pub amplitude_lut: &'a AmplitudeLut,
    /// The amplitude encoding's reference wave.
    pub reference: &'a ReferenceWave,
}

/// The field a display showing `levels` sends to the viewer, into `out`: a phase hologram as
/// its LUT's phasors; a double-phase one through the low-pass its Fourier filter provides
/// (unfiltered, the checkerboard's carrier lands beside the image); an amplitude one lit by its
/// reference wave with the zero order blocked, as its DC stop does. `scratch` is a work buffer.
pub fn displayed_field(
    levels: &[u8],
    display: &Display<'_>,
    geom: &HologramGeometry,
    wavelength_m: f64,
    scratch: &mut Vec<Complex32>,
    out: &mut Vec<Complex32>,
) -> Result<(), CghError> {
    match display.encoding {
        crate::Encoding::Phase => {
            field_from_phase_levels(levels, display.phase_lut, out);
            Ok(())
        }
        crate::Encoding::DoublePhase => {
            field_from_phase_levels(levels, display.phase_lut, scratch);
            double_phase_lowpass(scratch, geom, out)
        }
        crate::Encoding::Amplitude => field_from_amplitude_levels(
            levels,
            display.amplitude_lut,
            display.reference,
            geom,
            wavelength_m,
            true,
            out,
        ),
    }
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
