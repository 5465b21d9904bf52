//! The report's opening lines: the input, what was culled and kept, and the settings.

use crate::{Job, Prepared};
use holorig_cgh::{Encoding, ReferenceWave};
use std::fmt::Write as _;

/// The plane reference wave the amplitude encoding beats against.
pub(crate) fn reference_wave(job: &Job) -> ReferenceWave {
    match job.reference_tilt_rad {
        (0.0, 0.0) => ReferenceWave::OnAxis,
        (ax, ay) => ReferenceWave::OffAxis {
            angle_x_rad: ax,
            angle_y_rad: ay,
        },
    }
}

pub(crate) fn header(job: &Job, prepared: &Prepared, mean_depth: Option<f64>) -> String {
    let mut r = String::new();
    let rule = |on: bool| if on { "" } else { "; rule off" };
    let occ = job.occlusion();
    let g = &job.geometry;
    // Writing to a String cannot fail.
    let _ = writeln!(r, "holorig cgh");
    let _ = writeln!(r, "input: {}", job.input.display());
    let _ = writeln!(r, "points read: {}", prepared.read);
    let _ = writeln!(
        r,
        "transform: (x, y, z) <- {} (x, y, z) + (0, 0, {}) m",
        job.scale, job.distance_m
    );
    let _ = writeln!(r, "cull: {}", job.cull);
    let _ = writeln!(
        r,
        "culled back-face: {} (normal n_z >= 0{}{})",
        prepared.culled_backface,
        rule(job.cull.backface()),
        if prepared.has_normals {
            ""
        } else {
            "; the cloud has no normals"
        }
    );
    let _ = writeln!(
        r,
        "culled occlusion: {} (z-buffer cell {:.3e} m, tolerance {:.3e} m{})",
        prepared.culled_occlusion,
        occ.cell_m,
        occ.depth_tolerance_m,
        rule(job.cull.occlusion())
    );
    let _ = writeln!(r, "points recorded: {}", prepared.points.len());
    let _ = writeln!(r, "method: {}", job.method);
    let _ = writeln!(r, "zone: {}", job.zone);
    let _ = writeln!(r, "encoding: {}", job.encoding);
    if job.encoding == Encoding::Amplitude {
        let _ = writeln!(r, "reference wave: {:?}", reference_wave(job));
    }
    let _ = writeln!(
        r,
        "hologram: {}x{} pixels, pitch {:e} m",
        g.width, g.height, g.pitch_m
    );
    let _ = match mean_depth {
        Some(z) => writeln!(r, "mean depth: {z:.6} m"),
        None => writeln!(r, "mean depth: none (no point recorded)"),
    };
    r
}
