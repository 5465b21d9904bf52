//! The f64 direct sum: the yardstick, never the live pipeline.

use rayon::prelude::*;

use crate::zone::{axis_range, coord};
use crate::{
    CghError, CghPoint, CghStats, Complex32, Complex64, HologramGeometry, Model, Zone,
    check_field_inputs, reduce_cycles,
};

/// Half-open column range and row range a point may reach.
type PixelBox = ((usize, usize), (usize, usize));

/// Direct f64 sum of `points` over the whole hologram, in the given model and zone.
///
/// Fresnel (paper eq. 8): `a exp(j 2 pi [z/lambda + (dx^2 + dy^2) / (2 lambda z)])`.
/// Spherical: `a (z / r) exp(j 2 pi r / lambda)`, r the true distance. Phases are reduced modulo one
/// cycle in f64 and evaluated with `f64::sin_cos`. Returns `width * height` values, row-major.
/// Cost is points x zone pixels sin_cos calls; use it on small problems. `wavelength_m` in metres.
pub fn reference_field(
    points: &[CghPoint],
    geom: &HologramGeometry,
    wavelength_m: f64,
    model: Model,
    zone: Zone,
) -> Result<Vec<Complex64>, CghError> {
    let mut r = ReferenceCgh::default();
    r.compute_f64(points, geom, wavelength_m, model, zone)?;
    Ok(r.field)
}

/// The f64 direct sum ([`reference_field`]) with its buffers kept from call to call, so that
/// the live pipeline can run the yardstick itself (on holograms small enough for it).
#[derive(Debug, Default)]
pub struct ReferenceCgh {
    boxes: Vec<Option<PixelBox>>,
    field: Vec<Complex64>,
}

impl ReferenceCgh {
    /// A reference sum with no buffers yet (they are made by the first call, at its size).
    pub fn new() -> Self {
        Self::default()
    }

    /// The f64 field of `points` (as [`reference_field`]), kept in this value until the next
    /// call; returns it with the point-pixel pairs summed.
    pub fn compute_f64(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        model: Model,
        zone: Zone,
    ) -> Result<(&[Complex64], CghStats), CghError> {
        check_field_inputs(points, geom, wavelength_m, None)?;
        let (w, h, p) = (geom.width, geom.height, geom.pitch_m);
        let lambda = wavelength_m;
        // Sine of the largest representable ray angle, lambda / (2 p).
        let s = lambda / (2.0 * p);
        // Per point, the rectangle of pixels that can possibly receive it.
        self.boxes.clear();
        self.boxes.extend(points.iter().map(|pt| {
            let half = match (zone, model) {
                (Zone::Full, _) => f64::INFINITY,
                (Zone::Nyquist, Model::Fresnel) => lambda * pt.z_m / (2.0 * p),
                // |dx| <= s r and |dy| <= s r together bound |dx| by z s / sqrt(1 - 2 s^2);
                // pad it so the per-pixel predicate, not the box, decides the edge.
                (Zone::Nyquist, Model::Spherical) if 2.0 * s * s < 1.0 => {
                    pt.z_m * s / (1.0 - 2.0 * s * s).sqrt() * (1.0 + 1e-9) + p
                }
                (Zone::Nyquist, Model::Spherical) => f64::INFINITY,
            };
            Some((
                axis_range(pt.x_m, half, w, p)?,
                axis_range(pt.y_m, half, h, p)?,
            ))
        }));
        let mut stats = CghStats {
            points: points.len(),
            ..CghStats::default()
        };
        for b in &self.boxes {
            match b {
                Some(((u0, u1), (v0, v1))) => {
                    stats.point_pixels += ((u1 - u0) * (v1 - v0)) as u64;
                }
                None => stats.skipped_outside += 1,
            }
        }
        self.field.clear();
        self.field.resize(geom.pixels(), Complex64::new(0.0, 0.0));
        let boxes = &self.boxes;
        self.field
            .par_chunks_mut(w as usize)
            .enumerate()
            .for_each(|(v, row)| {
                let y = coord(v, h, p);
                for (pt, bx) in points.iter().zip(boxes) {
                    let Some(((u0, u1), (v0, v1))) = *bx else {
                        continue;
                    };
                    if v < v0 || v >= v1 {
                        continue;
                    }
                    let a = f64::from(pt.amplitude);
                    let z = pt.z_m;
                    let dy = y - pt.y_m;
                    match model {
                        Model::Fresnel => {
                            let base = reduce_cycles(z / lambda);
                            let inv = 1.0 / (2.0 * lambda * z);
                            for (u, o) in row.iter_mut().enumerate().take(u1).skip(u0) {
                                *o += fresnel_term(a, base, inv, coord(u, w, p) - pt.x_m, dy);
                            }
                        }
                        Model::Spherical => {
                            for (u, o) in row.iter_mut().enumerate().take(u1).skip(u0) {
                                let dx = coord(u, w, p) - pt.x_m;
                                if let Some(t) = spherical_term(a, z, lambda, s, zone, dx, dy) {
                                    *o += t;
                                }
                            }
                        }
                    }
                }
            });
        Ok((&self.field, stats))
    }

    /// The same sum rounded to f32 into `out` (`width * height`, overwritten).
    pub fn compute(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        model: Model,
        zone: Zone,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        check_field_inputs(points, geom, wavelength_m, Some(out))?;
        let (field, stats) = self.compute_f64(points, geom, wavelength_m, model, zone)?;
        for (o, c) in out.iter_mut().zip(field) {
            *o = Complex32::new(c.re as f32, c.im as f32);
        }
        Ok(stats)
    }
}

/// Fresnel term of one point at one pixel; `base` = frac(z / lambda), `inv` = 1 / (2 lambda z).
#[inline]
fn fresnel_term(a: f64, base: f64, inv: f64, dx: f64, dy: f64) -> Complex64 {
    let t = reduce_cycles(base + reduce_cycles((dx * dx + dy * dy) * inv));
    let (si, co) = (std::f64::consts::TAU * t).sin_cos();
    Complex64::new(a * co, a * si)
}

/// Spherical term of one point at one pixel, `None` outside its Nyquist zone; `s` is the sine
/// of the largest representable ray angle, lambda / (2 p).
#[inline]
fn spherical_term(
    a: f64,
    z: f64,
    lambda: f64,
    s: f64,
    zone: Zone,
    dx: f64,
    dy: f64,
) -> Option<Complex64> {
    // hypot: no underflow to r = 0 (z / r = inf) nor overflow at extreme depths.
    let r = dx.hypot(dy).hypot(z);
    if zone == Zone::Nyquist && (dx.abs() > s * r || dy.abs() > s * r) {
        return None;
    }
    let t = reduce_cycles(r / lambda);
    let (si, co) = (std::f64::consts::TAU * t).sin_cos();
    let m = a * z / r;
    Some(Complex64::new(m * co, m * si))
}

/// The f64 reference at chosen pixels only (`(u, v)` each), for judging large holograms on a
/// sample: the same sum as [`reference_field`], point by point.
pub fn reference_at(
    points: &[CghPoint],
    geom: &HologramGeometry,
    wavelength_m: f64,
    model: Model,
    zone: Zone,
    pixels: &[(u32, u32)],
) -> Result<Vec<Complex64>, CghError> {
    check_field_inputs(points, geom, wavelength_m, None)?;
    let (w, h, p) = (geom.width, geom.height, geom.pitch_m);
    let lambda = wavelength_m;
    let s = lambda / (2.0 * p);
    let (uw, vh) = (w as usize, h as usize);
    Ok(pixels
        .par_iter()
        .map(|&(u, v)| {
            let (u, v) = ((u as usize).min(uw - 1), (v as usize).min(vh - 1));
            let (x, y) = (coord(u, w, p), coord(v, h, p));
            let mut acc = Complex64::new(0.0, 0.0);
            for pt in points {
                let (a, z) = (f64::from(pt.amplitude), pt.z_m);
                let (dx, dy) = (x - pt.x_m, y - pt.y_m);
                match model {
                    Model::Fresnel => {
                        let half = lambda * z / (2.0 * p);
                        // The same edge predicate as axis_range, so edge pixels agree.
                        if zone == Zone::Nyquist && (dx.abs() > half || dy.abs() > half) {
                            continue;
                        }
                        acc += fresnel_term(
                            a,
                            reduce_cycles(z / lambda),
                            1.0 / (2.0 * lambda * z),
                            dx,
                            dy,
                        );
                    }
                    Model::Spherical => {
                        if let Some(t) = spherical_term(a, z, lambda, s, zone, dx, dy) {
                            acc += t;
                        }
                    }
                }
            }
            acc
        })
        .collect())
}
