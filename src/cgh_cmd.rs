//! `holorig cgh`: the hologram of a PLY point cloud, encoded for an SLM, with its numerical
//! reconstruction and a report.
//!
//! The cloud is taken in metres in the hologram frame (docs/conventions.md: the plane is
//! z = 0, the viewer looks along +z, points at z > 0) after `x, y, z <- S x, S y, S z + D`. Each
//! point's amplitude for a wavelength is the square root of the linear sRGB value of the colour
//! channel that wavelength drives (>= 590 nm red, >= 495 nm green, else blue), times |n_z| of its
//! unit normal when it has one (paper eq. 7). Back-face culling (paper eq. 6) drops points whose
//! normal does not face the plane (n_z >= 0); occlusion culling drops points hidden behind
//! nearer ones (a splatted z-buffer, [`OcclusionCull`]).
//!
//! Files written to `--out`: `hologram_<nm>nm.png` per wavelength (the 8-bit SLM image),
//! `reconstruction.png` (the encoded holograms propagated back to the recorded points' mean
//! depth, |U|^2 tone-mapped, one colour channel per wavelength, grey for a single wavelength;
//! a double-phase hologram through the low-pass its display's Fourier filter provides, an
//! amplitude one lit by its reference wave with its zero order blocked),
//! `report.txt`. With `--field PATH` the unencoded complex field goes to PATH as NumPy complex64,
//! shape (height, width), row-major; with several wavelengths one file per wavelength,
//! `<stem>_<nm>nm.npy` beside PATH.

use anyhow::{Context, Result, bail, ensure};
use clap::ValueEnum;
use glam::Vec3;
use holorig_cgh::npy::write_npy_complex64;
use holorig_cgh::{
    AmplitudeLut, CghPoint, CghStats, Complex32, Complex64, FresnelCgh, HologramGeometry, Model,
    OcclusionCull, PhaseLut, Reconstructor, ReferenceWave, Zone, double_phase_lowpass,
    encode_amplitude, encode_double_phase, encode_phase_only, field_from_amplitude_levels,
    field_from_phase_levels, reference_field,
};
use holorig_core::color::srgb_to_linear;
use holorig_core::image_io::{tone_map, write_gray8, write_rgb8};
use holorig_core::ply::read_ply_file;
use holorig_pipeline::viewer::channel_of;
use std::fmt::Write as _;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Rows per call of the reference sum, so that its progress can be shown.
const REFERENCE_STRIP_ROWS: u32 = 32;

/// How the field is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// The f64 direct sum (slow: the yardstick). The report also quotes the fast path's error
    /// against it.
    Reference,
    /// The live pipeline's separable f32 Fresnel CGH.
    Fast,
    /// The same field as tiled complex matrix products (the `gemm` crate).
    #[cfg(feature = "gemm")]
    Gemm,
    /// Wavefront recording plane (approximate; knob: --wrp-distance).
    Wrp,
    /// Layer-based angular spectrum (approximate; knob: --layers).
    Layers,
}

/// Which pixels each point writes to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ZoneArg {
    /// Only its alias-free zone.
    Nyquist,
    /// Every pixel (the paper's literal sum).
    Full,
}

/// Which points are dropped before the CGH.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum CullArg {
    /// Keep every point.
    None,
    /// Drop points whose normal does not face the hologram (n_z >= 0).
    Backface,
    /// Drop points hidden behind nearer points.
    Occlusion,
    /// Back-face, then occlusion.
    All,
}

/// How the field becomes SLM grey levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum EncodingArg {
    /// arg(field), linear phase LUT.
    Phase,
    /// Re{field x conj(reference wave)}, normalised, linear amplitude LUT.
    Amplitude,
    /// Two phases per sample on a checkerboard (Hsueh & Sawchuk).
    DoublePhase,
}

/// Arguments of `holorig cgh`.
#[derive(clap::Args, Debug)]
pub struct CghArgs {
    /// The point cloud (PLY: x y z, optional red green blue and nx ny nz), metres.
    pub input: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Field computation.
    #[arg(long, value_enum, default_value_t = Method::Fast)]
    pub method: Method,
    /// Point zones.
    #[arg(long, value_enum, default_value_t = ZoneArg::Nyquist)]
    pub zone: ZoneArg,
    /// WRP method: distance of the recording plane in front of the nearest point, metres.
    #[arg(long, default_value_t = 2e-3)]
    pub wrp_distance: f64,
    /// Layers method: number of depth layers.
    #[arg(long, default_value_t = 32)]
    pub layers: usize,
    /// Culling rules.
    #[arg(long, value_enum, default_value_t = CullArg::Backface)]
    pub cull: CullArg,
    /// Hologram size, WIDTHxHEIGHT pixels.
    #[arg(long, default_value = "1920x1080", value_parser = parse_resolution)]
    pub resolution: (u32, u32),
    /// Pixel pitch, metres.
    #[arg(long, default_value_t = 8e-6)]
    pub pitch: f64,
    /// Wavelength, metres; repeat the option (or give a comma list) for one hologram each.
    #[arg(long = "wavelength", value_delimiter = ',', default_values_t = [638e-9, 520e-9, 450e-9])]
    pub wavelengths: Vec<f64>,
    /// Scale S applied to the cloud's coordinates.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    pub scale: f64,
    /// Distance D added to z after scaling, metres.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distance: f64,
    /// Also write the complex field as NumPy complex64 (H, W) here (per wavelength
    /// `<stem>_<nm>nm.npy` when there are several).
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// SLM encoding.
    #[arg(long, value_enum, default_value_t = EncodingArg::Phase)]
    pub encoding: EncodingArg,
    /// Tilt of the amplitude encoding's plane reference wave, degrees, "AX,AY" (0,0: on axis).
    #[arg(long, default_value = "0,0", value_parser = parse_tilt, allow_hyphen_values = true)]
    pub reference_tilt: (f64, f64),
    /// Occlusion z-buffer cell, in hologram pixels.
    #[arg(long, default_value_t = 4.0)]
    pub cull_cell: f64,
    /// Occlusion depth tolerance, metres (default: two cells).
    #[arg(long)]
    pub cull_tolerance: Option<f64>,
    /// Also write a focal stack of this many reconstructions (first wavelength) spanning the
    /// recorded points' depth range: focal_<i>_<depth_um>um.png.
    #[arg(long, default_value_t = 0)]
    pub focal_stack: usize,
}

/// "1920x1080" to (1920, 1080).
fn parse_resolution(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("bad resolution {s:?}: expected WIDTHxHEIGHT, e.g. 1920x1080");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

/// "AX,AY" degrees to radians.
fn parse_tilt(s: &str) -> Result<(f64, f64), String> {
    let bad = || format!("bad reference tilt {s:?}: expected AX,AY in degrees, e.g. 1.5,0");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let a: f64 = a.trim().parse().map_err(|_| bad())?;
    let b: f64 = b.trim().parse().map_err(|_| bad())?;
    if !(a.is_finite() && b.is_finite() && a.abs() < 90.0 && b.abs() < 90.0) {
        return Err(bad());
    }
    Ok((a.to_radians(), b.to_radians()))
}

/// Wavelength in whole nanometres, for file names.
fn nm(wavelength_m: f64) -> u64 {
    (wavelength_m * 1e9).round() as u64
}

/// The `--field` file for one wavelength.
fn field_path(base: &Path, wavelength_m: f64, several: bool) -> PathBuf {
    if !several {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map_or_else(|| "field".into(), |s| s.to_string_lossy().into_owned());
    base.with_file_name(format!("{stem}_{}nm.npy", nm(wavelength_m)))
}

/// Progress on stderr (drawn on a terminal only).
type Progress = indicatif::ProgressBar;

/// A recorded point: position in the hologram frame and per-channel amplitude.
struct Recorded {
    x: f64,
    y: f64,
    z: f64,
    /// Red, green, blue amplitudes (obliquity included).
    amplitude: [f32; 3],
}

/// The cloud after the transform and the culls.
struct Prepared {
    read: usize,
    /// The PLY carries normals (else neither the cull nor the obliquity weight applies).
    has_normals: bool,
    culled_backface: usize,
    culled_occlusion: usize,
    points: Vec<Recorded>,
}

fn check_args(args: &CghArgs) -> Result<()> {
    ensure!(
        args.pitch.is_finite() && args.pitch > 0.0,
        "--pitch {} is not a positive number of metres",
        args.pitch
    );
    ensure!(!args.wavelengths.is_empty(), "no --wavelength given");
    for (i, &l) in args.wavelengths.iter().enumerate() {
        ensure!(
            l.is_finite() && l > 0.0 && l < 1e-5,
            "--wavelength {l} is not a wavelength in metres (e.g. 532e-9)"
        );
        if args.wavelengths[..i].iter().any(|&m| nm(m) == nm(l)) {
            bail!("--wavelength {} nm given twice", nm(l));
        }
    }
    ensure!(
        args.scale.is_finite() && args.scale > 0.0,
        "--scale {} must be a positive number",
        args.scale
    );
    ensure!(
        args.distance.is_finite(),
        "--distance {} is not a number",
        args.distance
    );
    ensure!(
        args.cull_cell.is_finite() && args.cull_cell > 0.0,
        "--cull-cell {} must be a positive number of pixels",
        args.cull_cell
    );
    if let Some(t) = args.cull_tolerance {
        ensure!(
            t.is_finite() && t >= 0.0,
            "--cull-tolerance {t} must be a non-negative number of metres"
        );
    }
    Ok(())
}

fn occlusion(args: &CghArgs) -> OcclusionCull {
    let mut o = OcclusionCull::for_pitch(args.pitch, args.cull_cell);
    if let Some(t) = args.cull_tolerance {
        o.depth_tolerance_m = t;
    }
    o
}

/// Reads, transforms and culls the cloud.
fn prepare(args: &CghArgs) -> Result<Prepared> {
    let ply =
        read_ply_file(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let cloud = &ply.cloud;
    let (s, d) = (args.scale, args.distance);
    let mut positions = Vec::with_capacity(cloud.len());
    for (i, p) in cloud.positions.iter().enumerate() {
        let q = [
            s * f64::from(p.x),
            s * f64::from(p.y),
            s * f64::from(p.z) + d,
        ];
        ensure!(
            q.iter().all(|c| c.is_finite()),
            "point {i}: ({}, {}, {}) is not finite after the transform",
            q[0],
            q[1],
            q[2]
        );
        if q[2] <= 0.0 {
            bail!(
                "point {i} lies at z = {} m after the transform (scale {s}, distance {d} m): \
                 points must be in front of the hologram plane, z > 0; raise --distance",
                q[2]
            );
        }
        positions.push(q);
    }
    let backface = matches!(args.cull, CullArg::Backface | CullArg::All);
    let mut culled_backface = 0;
    let mut kept = Vec::with_capacity(cloud.len());
    for (i, q) in positions.iter().enumerate() {
        // A zero (unknown) or broken normal normalises to zero: no culling, no weighting.
        let n = cloud
            .normals
            .get(i)
            .copied()
            .unwrap_or(Vec3::ZERO)
            .normalize_or_zero();
        let nz = (n != Vec3::ZERO).then_some(n.z);
        // Paper eq. 6: the viewer looks along +z, so a point is recorded only if its normal
        // faces the plane, n_z < 0.
        if backface && nz.is_some_and(|nz| nz >= 0.0) {
            culled_backface += 1;
            continue;
        }
        // Paper eq. 7: weight by |nu . N|.
        let weight = nz.map_or(1.0, f32::abs);
        let c = cloud.colors.get(i).copied().unwrap_or([255; 3]);
        kept.push(Recorded {
            x: q[0],
            y: q[1],
            z: q[2],
            amplitude: [0, 1, 2].map(|ch| srgb_to_linear(c[ch]).sqrt() * weight),
        });
    }
    let mut culled_occlusion = 0;
    if matches!(args.cull, CullArg::Occlusion | CullArg::All) {
        let pts: Vec<CghPoint> = kept
            .iter()
            .map(|r| CghPoint {
                x_m: r.x,
                y_m: r.y,
                z_m: r.z,
                amplitude: 1.0,
            })
            .collect();
        let mut visible = Vec::new();
        culled_occlusion = occlusion(args)
            .visible(&pts, &mut visible)
            .context("occlusion culling")?;
        let mut flags = visible.iter();
        kept.retain(|_| flags.next().copied().unwrap_or(true));
    }
    Ok(Prepared {
        read: cloud.len(),
        has_normals: ply.has_normals,
        culled_backface,
        culled_occlusion,
        points: kept,
    })
}

/// The reference sum in strips of rows, so that progress can be shown. Each strip is a
/// hologram of its own rows with the points shifted to match, which is the same sum.
fn reference_in_strips(
    points: &[CghPoint],
    geom: &HologramGeometry,
    wavelength_m: f64,
    zone: Zone,
    progress: &Progress,
    out: &mut [Complex32],
) -> Result<()> {
    let (w, h) = (geom.width as usize, geom.height);
    let mut shifted = points.to_vec();
    let mut v0 = 0u32;
    while v0 < h {
        let rows = REFERENCE_STRIP_ROWS.min(h - v0);
        let strip = HologramGeometry {
            height: rows,
            ..*geom
        };
        // Row r of the strip sits at (r - rows/2) p; in the hologram it is at
        // (v0 + r - h/2) p: shift the points by the difference instead.
        let dy = (f64::from(v0) - f64::from(h) / 2.0 + f64::from(rows) / 2.0) * geom.pitch_m;
        for (s, p) in shifted.iter_mut().zip(points) {
            s.y_m = p.y_m - dy;
        }
        let f = reference_field(&shifted, &strip, wavelength_m, Model::Fresnel, zone)?;
        let dst = &mut out[v0 as usize * w..(v0 + rows) as usize * w];
        for (o, c) in dst.iter_mut().zip(&f) {
            *o = Complex32::new(c.re as f32, c.im as f32);
        }
        v0 += rows;
        progress.set_message(format!("{} nm reference, rows {v0}/{h}", nm(wavelength_m)));
    }
    Ok(())
}

/// Relative L2 distance of `a` from `b`, 0 when `b` is all zero and `a` too.
fn rel_l2(a: &[Complex32], b: &[Complex32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (a, b) in a.iter().zip(b) {
        let (a, b) = (
            Complex64::new(f64::from(a.re), f64::from(a.im)),
            Complex64::new(f64::from(b.re), f64::from(b.im)),
        );
        num += (a - b).norm_sqr();
        den += b.norm_sqr();
    }
    if den > 0.0 {
        (num / den).sqrt()
    } else if num > 0.0 {
        f64::INFINITY
    } else {
        0.0
    }
}

/// Runs `holorig cgh`.
pub fn run(args: &CghArgs) -> Result<()> {
    let t0 = Instant::now();
    check_args(args)?;
    let geom = HologramGeometry {
        width: args.resolution.0,
        height: args.resolution.1,
        pitch_m: args.pitch,
    };
    let (w, h) = (geom.width as usize, geom.height as usize);
    ensure!(
        w.checked_mul(h).is_some_and(|n| n <= 1 << 28),
        "--resolution {w}x{h} is larger than this command handles (2^28 pixels)"
    );
    let prepared = prepare(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let zone = match args.zone {
        ZoneArg::Nyquist => Zone::Nyquist,
        ZoneArg::Full => Zone::Full,
    };
    let reference = if args.reference_tilt == (0.0, 0.0) {
        ReferenceWave::OnAxis
    } else {
        ReferenceWave::OffAxis {
            angle_x_rad: args.reference_tilt.0,
            angle_y_rad: args.reference_tilt.1,
        }
    };
    let recorded = &prepared.points;
    let mean_depth = if recorded.is_empty() {
        None
    } else {
        Some(recorded.iter().map(|r| r.z).sum::<f64>() / recorded.len() as f64)
    };
    // With no point there is nothing to focus on; the transform's distance is as good as any.
    let recon_depth = mean_depth.unwrap_or(args.distance);

    let mut report = report_header(args, &geom, &prepared, zone, &reference, mean_depth);

    let progress = holorig_rig::report::progress_bar(
        args.wavelengths.len() as u64,
        "holorig cgh: wavelengths",
    );
    let phase_lut = PhaseLut::linear();
    let amp_lut = AmplitudeLut::linear();
    let mut cgh = FresnelCgh::new();
    let mut recon = Reconstructor::new(&geom, 1);
    let mut field = vec![Complex32::new(0.0, 0.0); w * h];
    let mut fast_field = Vec::new();
    let mut levels = vec![0u8; w * h];
    let (mut lit, mut intensity, mut grey) = (Vec::new(), Vec::new(), Vec::new());
    let mut rgb = vec![0u8; 3 * w * h];
    let mut points = Vec::with_capacity(recorded.len());
    let several = args.wavelengths.len() > 1;
    for (k, &lambda) in args.wavelengths.iter().enumerate() {
        let ch = channel_of(lambda);
        points.clear();
        points.extend(
            recorded
                .iter()
                .filter(|r| r.amplitude[ch] > 0.0)
                .map(|r| CghPoint {
                    x_m: r.x,
                    y_m: r.y,
                    z_m: r.z,
                    amplitude: r.amplitude[ch],
                }),
        );
        let dark = recorded.len() - points.len();
        let t_cgh = Instant::now();
        let mut cgh_s = 0.0;
        let (stats, fast_check) = compute(
            args,
            &mut cgh,
            &points,
            &geom,
            lambda,
            zone,
            &progress,
            &mut field,
            &mut fast_field,
            &mut cgh_s,
        )?;
        if args.method != Method::Reference {
            cgh_s = t_cgh.elapsed().as_secs_f64();
        }
        let t_enc = Instant::now();
        match args.encoding {
            EncodingArg::Phase => encode_phase_only(&field, &phase_lut, &mut levels)?,
            EncodingArg::Amplitude => {
                encode_amplitude(&field, &reference, &geom, lambda, &amp_lut, &mut levels)?;
            }
            EncodingArg::DoublePhase => {
                encode_double_phase(&field, &geom, &phase_lut, &mut levels)?;
            }
        }
        let enc_s = t_enc.elapsed().as_secs_f64();
        let holo_name = format!("hologram_{}nm.png", nm(lambda));
        write_gray8(&args.out.join(&holo_name), geom.width, geom.height, &levels)?;
        let field_file = match &args.field {
            Some(base) => {
                let path = field_path(base, lambda, several);
                let file = std::fs::File::create(&path)
                    .with_context(|| format!("creating {}", path.display()))?;
                write_npy_complex64(BufWriter::new(file), h, w, &field)
                    .with_context(|| format!("writing {}", path.display()))?;
                Some(path)
            }
            None => None,
        };
        // What a viewer would see: the SLM's field, not the ideal one, propagated back.
        match args.encoding {
            EncodingArg::Phase => field_from_phase_levels(&levels, &phase_lut, &mut lit),
            EncodingArg::DoublePhase => {
                // Through the low-pass that a double-phase display's Fourier filter provides;
                // unfiltered, the checkerboard's carrier lands beside the image.
                field_from_phase_levels(&levels, &phase_lut, &mut fast_field);
                double_phase_lowpass(&fast_field, &geom, &mut lit)?;
            }
            EncodingArg::Amplitude => {
                // The zero order blocked, as an amplitude display's DC stop does; otherwise
                // the bias floods the picture.
                field_from_amplitude_levels(
                    &levels, &amp_lut, &reference, &geom, lambda, true, &mut lit,
                )?;
            }
        }
        recon
            .intensity(&lit, lambda, recon_depth, &mut intensity)
            .context("reconstructing")?;
        if k == 0 && args.focal_stack > 0 {
            write_focal_stack(
                args,
                &geom,
                recorded.iter().map(|r| r.z),
                &lit,
                lambda,
                &mut recon,
                &mut report,
            )?;
        }
        tone_map(&intensity, 0.999, &mut grey);
        for (px, &g) in rgb.chunks_exact_mut(3).zip(&grey) {
            px[ch] = px[ch].max(g);
        }
        let rate = if cgh_s > 0.0 {
            stats.point_pixels as f64 / cgh_s
        } else {
            0.0
        };
        let channel = ["red", "green", "blue"][ch];
        let _ = write!(
            report,
            "wavelength {} nm ({channel}): points {} (dark {dark}, outside zone {}), \
             point-pixels {}, CGH {:.1} ms ({rate:.3e} point-pixels/s), encode {:.1} ms, {holo_name}",
            nm(lambda),
            points.len(),
            stats.skipped_outside,
            stats.point_pixels,
            1e3 * cgh_s,
            1e3 * enc_s
        );
        if let Some(p) = &field_file {
            let _ = write!(report, ", field {}", p.display());
        }
        let _ = writeln!(report);
        if let Some((e, fast_s)) = fast_check {
            let _ = writeln!(
                report,
                "wavelength {} nm: fast path {:.1} ms, relative L2 error against the reference: {e:.3e}",
                nm(lambda),
                1e3 * fast_s
            );
        }
        progress.set_message("");
        progress.inc(1);
    }
    progress.finish_and_clear();
    if !several {
        // One wavelength: a grey image rather than a single colour channel.
        let ch = channel_of(args.wavelengths[0]);
        for px in rgb.chunks_exact_mut(3) {
            let v = px[ch];
            px.fill(v);
        }
    }
    write_rgb8(
        &args.out.join("reconstruction.png"),
        geom.width,
        geom.height,
        &rgb,
    )?;
    let _ = writeln!(
        report,
        "reconstruction: reconstruction.png at {recon_depth:.6} m"
    );
    let _ = writeln!(report, "time: {:.3} s", t0.elapsed().as_secs_f64());
    let report_path = args.out.join("report.txt");
    std::fs::write(&report_path, &report)
        .with_context(|| format!("writing {}", report_path.display()))?;
    print!("{report}");
    Ok(())
}

/// The report's opening lines: the input, what was culled and kept, and the settings.
fn report_header(
    args: &CghArgs,
    geom: &HologramGeometry,
    prepared: &Prepared,
    zone: Zone,
    reference: &ReferenceWave,
    mean_depth: Option<f64>,
) -> String {
    let mut report = String::new();
    let _ = writeln!(report, "holorig cgh");
    let _ = writeln!(report, "input: {}", args.input.display());
    let _ = writeln!(report, "points read: {}", prepared.read);
    let _ = writeln!(
        report,
        "transform: (x, y, z) <- {} (x, y, z) + (0, 0, {}) m",
        args.scale, args.distance
    );
    let _ = writeln!(report, "cull: {:?}", args.cull);
    let _ = writeln!(
        report,
        "culled back-face: {} (normal n_z >= 0{}{})",
        prepared.culled_backface,
        if matches!(args.cull, CullArg::Backface | CullArg::All) {
            ""
        } else {
            "; rule off"
        },
        if prepared.has_normals {
            ""
        } else {
            "; the cloud has no normals"
        }
    );
    let occ = occlusion(args);
    let _ = writeln!(
        report,
        "culled occlusion: {} (z-buffer cell {:.3e} m, tolerance {:.3e} m{})",
        prepared.culled_occlusion,
        occ.cell_m,
        occ.depth_tolerance_m,
        if matches!(args.cull, CullArg::Occlusion | CullArg::All) {
            ""
        } else {
            "; rule off"
        }
    );
    let _ = writeln!(report, "points recorded: {}", prepared.points.len());
    let _ = writeln!(report, "method: {:?}", args.method);
    let _ = writeln!(report, "zone: {:?}", zone);
    let _ = writeln!(report, "encoding: {:?}", args.encoding);
    if args.encoding == EncodingArg::Amplitude {
        let _ = writeln!(report, "reference wave: {reference:?}");
    }
    let _ = writeln!(
        report,
        "hologram: {}x{} pixels, pitch {:e} m",
        geom.width, geom.height, geom.pitch_m
    );
    match mean_depth {
        Some(z) => {
            let _ = writeln!(report, "mean depth: {z:.6} m");
        }
        None => {
            let _ = writeln!(report, "mean depth: none (no point recorded)");
        }
    }
    report
}

/// The field of `points` by the method `args` names, into `field`; with the reference, also
/// the fast path's error against it and its time (seconds). `cgh_s` gets the reference's own
/// time (the caller times the others).
#[allow(clippy::too_many_arguments)]
fn compute(
    args: &CghArgs,
    cgh: &mut FresnelCgh,
    points: &[CghPoint],
    geom: &HologramGeometry,
    lambda: f64,
    zone: Zone,
    progress: &Progress,
    field: &mut [Complex32],
    fast_field: &mut Vec<Complex32>,
    cgh_s: &mut f64,
) -> Result<(CghStats, Option<(f64, f64)>)> {
    let t_cgh = Instant::now();
    Ok(match args.method {
        Method::Fast => (
            cgh.compute(points, geom, lambda, zone, field)
                .context("computing the hologram")?,
            None,
        ),
        #[cfg(feature = "gemm")]
        Method::Gemm => (
            holorig_cgh::GemmCgh::default()
                .compute(points, geom, lambda, zone, field)
                .context("computing the hologram (tiled GEMM)")?,
            None,
        ),
        Method::Wrp => {
            let params = holorig_cgh::WrpParams {
                wrp_distance_m: args.wrp_distance,
                zone,
                ..Default::default()
            };
            (
                holorig_cgh::WrpCgh::new()
                    .compute(points, geom, lambda, &params, field)
                    .context("computing the hologram (WRP)")?,
                None,
            )
        }
        Method::Layers => {
            let params = holorig_cgh::LayerParams {
                layers: args.layers,
                zone,
                ..Default::default()
            };
            (
                holorig_cgh::LayerCgh::new()
                    .compute(points, geom, lambda, &params, field)
                    .context("computing the hologram (layers)")?,
                None,
            )
        }
        Method::Reference => {
            reference_in_strips(points, geom, lambda, zone, progress, field)
                .context("computing the reference hologram")?;
            *cgh_s = t_cgh.elapsed().as_secs_f64();
            // The fast path uses the same zones: it counts the point-pixels, and its error
            // against the reference (with its time) is worth quoting.
            fast_field.resize(geom.pixels(), Complex32::new(0.0, 0.0));
            let t_fast = Instant::now();
            let stats = cgh
                .compute(points, geom, lambda, zone, fast_field)
                .context("computing the fast hologram")?;
            let fast_s = t_fast.elapsed().as_secs_f64();
            (stats, Some((rel_l2(fast_field, field), fast_s)))
        }
    })
}

/// A focal stack over the depth range of the recorded points, written as PNGs.
fn write_focal_stack(
    args: &CghArgs,
    geom: &HologramGeometry,
    depths: impl Iterator<Item = f64>,
    field: &[Complex32],
    lambda: f64,
    recon: &mut Reconstructor,
    report: &mut String,
) -> Result<()> {
    let (lo, hi) = depths.fold((f64::INFINITY, 0.0f64), |(a, b), z| (a.min(z), b.max(z)));
    let (lo, hi) = if lo.is_finite() {
        (lo, hi)
    } else {
        (args.distance, args.distance)
    };
    let n = args.focal_stack;
    let planes: Vec<f64> = (0..n)
        .map(|i| {
            if n == 1 {
                0.5 * (lo + hi)
            } else {
                lo + (hi - lo) * i as f64 / (n - 1) as f64
            }
        })
        .filter(|z| *z > 0.0)
        .collect();
    let mut stack = Vec::new();
    recon
        .focal_stack(field, lambda, &planes, &mut stack)
        .context("focal stack")?;
    let mut grey = Vec::new();
    for (i, (img, z)) in stack.iter().zip(&planes).enumerate() {
        tone_map(img, 0.999, &mut grey);
        let name = format!("focal_{i:02}_{:.0}um.png", z * 1e6);
        write_gray8(&args.out.join(&name), geom.width, geom.height, &grey)?;
    }
    let _ = writeln!(
        report,
        "focal stack: {} planes from {lo:.6} m to {hi:.6} m (focal_*.png)",
        planes.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolution_strings() {
        assert_eq!(parse_resolution("1920x1080"), Ok((1920, 1080)));
        assert_eq!(parse_resolution("256X128"), Ok((256, 128)));
        for bad in [
            "", "1920", "1920x", "x1080", "0x10", "10x0", "-1x5", "1.5x2", "axb",
        ] {
            assert!(parse_resolution(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn tilt_strings() {
        let (a, b) = parse_tilt("1.5,-2").expect("valid");
        assert!((a - 1.5f64.to_radians()).abs() < 1e-15 && (b + 2f64.to_radians()).abs() < 1e-15);
        for bad in ["", "1", "1,x", "90,0", "nan,0"] {
            assert!(parse_tilt(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn field_paths() {
        let base = Path::new("out/f.npy");
        assert_eq!(field_path(base, 532e-9, false), PathBuf::from("out/f.npy"));
        assert_eq!(
            field_path(base, 532.2e-9, true),
            PathBuf::from("out/f_532nm.npy")
        );
    }
}
