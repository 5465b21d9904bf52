//! The GPU CGH against the f64 reference of holorig-cgh, on whatever adapter the machine has
//! (lavapipe in CI). Without an adapter these tests fail, naming what is missing.

use holorig_cgh::{
    CghError, CghPoint, Complex32, Complex64, HologramGeometry, Model, PhaseLut, WrpCgh, WrpParams,
    Zone, encode_phase_only, reference_field,
};
use holorig_cgh_gpu::{Gpu, GpuCgh, GpuError, GpuWrp, measure_f32_flops};
use holorig_core::Rng;
use std::sync::OnceLock;

const RGB: [f64; 3] = [638e-9, 520e-9, 450e-9];

fn ctx() -> &'static Gpu {
    static CTX: OnceLock<Gpu> = OnceLock::new();
    CTX.get_or_init(|| {
        Gpu::from_env().unwrap_or_else(|e| {
            panic!("the GPU CGH tests need a Vulkan adapter (lavapipe will do): {e}")
        })
    })
}

fn gpu() -> GpuCgh {
    GpuCgh::new(&ctx().device, &ctx().queue).expect("pipelines")
}

fn geom(n: u32) -> HologramGeometry {
    HologramGeometry {
        width: n,
        height: n,
        pitch_m: 8e-6,
    }
}

/// `n` points over (and a little beyond) the hologram at depths in [z0, z1] metres.
fn cloud(seed: u64, n: usize, g: &HologramGeometry, z0: f64, z1: f64) -> Vec<CghPoint> {
    let mut rng = Rng::new(seed);
    let half_w = f64::from(g.width) * g.pitch_m * 0.6;
    let half_h = f64::from(g.height) * g.pitch_m * 0.6;
    (0..n)
        .map(|_| CghPoint {
            x_m: rng.range(-half_w, half_w),
            y_m: rng.range(-half_h, half_h),
            z_m: rng.range(z0, z1),
            amplitude: rng.range(0.2, 1.0) as f32,
        })
        .collect()
}

fn rel_l2(a: &[Complex32], b: &[Complex64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in a.iter().zip(b) {
        num += (Complex64::new(f64::from(a.re), f64::from(a.im)) - b).norm_sqr();
        den += b.norm_sqr();
    }
    (num / den).sqrt()
}

/// Each colour of one view against the f64 reference.
fn check_against_reference(points: &[CghPoint], g: &HologramGeometry, zone: Zone) -> f64 {
    let mut gpu = gpu();
    let stats = gpu.compute(&[points], g, &RGB, zone).expect("compute");
    assert_eq!(stats.batches, 3);
    assert_eq!(stats.cgh.points, 3 * points.len());
    let mut worst: f64 = 0.0;
    let mut field = Vec::new();
    for (c, &lambda) in RGB.iter().enumerate() {
        gpu.read_field(c, &mut field).expect("read");
        let reference = reference_field(points, g, lambda, Model::Fresnel, zone).expect("ref");
        let e = rel_l2(&field, &reference);
        assert!(e <= 1e-3, "{zone:?} {lambda} m: relative L2 {e}");
        worst = worst.max(e);
    }
    worst
}

#[test]
fn nyquist_zone_matches_the_f64_reference() {
    let g = geom(256);
    let pts = cloud(1, 2000, &g, 10e-3, 12e-3);
    let e = check_against_reference(&pts, &g, Zone::Nyquist);
    // The f32 phases are reduced in f64 first, so the error is far below the bound.
    assert!(e < 1e-5, "{e}");
}

#[test]
fn nyquist_zone_at_512_with_deep_points() {
    let g = geom(512);
    let pts = cloud(2, 1500, &g, 20e-3, 40e-3);
    check_against_reference(&pts, &g, Zone::Nyquist);
}

#[test]
fn full_zone_matches_the_f64_reference() {
    // Full zone over 384 px: alpha d^2 reaches hundreds of cycles, the case the exact split is for.
    let g = geom(384);
    let pts = cloud(3, 300, &g, 4e-3, 6e-3);
    let e = check_against_reference(&pts, &g, Zone::Full);
    assert!(e < 1e-4, "{e}");
}

#[test]
fn a_batch_of_views_and_colours_equals_one_by_one() {
    let g = HologramGeometry {
        width: 200,
        height: 136,
        pitch_m: 8e-6,
    };
    let views: Vec<Vec<CghPoint>> = (0..3)
        .map(|k| cloud(10 + k, 500 + 300 * k as usize, &g, 8e-3, 14e-3))
        .collect();
    let slices: Vec<&[CghPoint]> = views.iter().map(|v| v.as_slice()).collect();
    let mut batched = gpu();
    batched
        .compute(&slices, &g, &RGB, Zone::Nyquist)
        .expect("batch");
    let mut single = gpu();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (k, v) in views.iter().enumerate() {
        for (c, &l) in RGB.iter().enumerate() {
            batched.read_field(k * 3 + c, &mut a).expect("read");
            single.compute(&[v], &g, &[l], Zone::Nyquist).expect("one");
            single.read_field(0, &mut b).expect("read");
            assert_eq!(a, b, "view {k} colour {c}");
            assert!(a.iter().any(|z| z.norm() > 0.0));
        }
    }
    assert!(matches!(
        batched.read_field(9, &mut a),
        Err(GpuError::Mismatch {
            expected: 9,
            actual: 9,
            ..
        })
    ));
}

#[test]
fn bad_points_are_refused_with_view_and_index() {
    let g = geom(64);
    let good = cloud(4, 10, &g, 10e-3, 11e-3);
    let mut bad = good.clone();
    bad[7].y_m = f64::NAN;
    let mut gpu = gpu();
    let e = gpu
        .compute(&[&good, &bad], &g, &RGB, Zone::Nyquist)
        .unwrap_err();
    assert!(
        matches!(
            e,
            GpuError::Input {
                view: 1,
                source: CghError::NonFinitePoint { index: 7, .. }
            }
        ),
        "{e}"
    );
    bad[7].y_m = 0.0;
    bad[3].amplitude = f32::INFINITY;
    let e = gpu.compute(&[&bad], &g, &RGB, Zone::Nyquist).unwrap_err();
    assert!(e.to_string().contains("point 3"), "{e}");
    let e = gpu
        .compute(&[&good], &g, &[520e-9, -1.0], Zone::Nyquist)
        .unwrap_err();
    assert!(
        matches!(e, GpuError::Cgh(CghError::BadWavelength { .. })),
        "{e}"
    );
    // A point 1 m away with the full zone would need pixel offsets beyond the exact chirp's range.
    let far = [CghPoint {
        x_m: 1.0,
        y_m: 0.0,
        z_m: 0.01,
        amplitude: 1.0,
    }];
    let e = gpu
        .compute(&[&good, &far], &g, &RGB, Zone::Full)
        .unwrap_err();
    assert!(
        matches!(e, GpuError::PointTooFar { view: 1, index: 0 }),
        "{e}"
    );
}

#[test]
fn no_points_give_a_zero_field_and_outside_points_are_counted() {
    let g = geom(96);
    let mut gpu = gpu();
    // Fill the buffer with something first, so that zeros are written, not left over.
    let pts = cloud(5, 50, &g, 10e-3, 11e-3);
    gpu.compute(&[&pts], &g, &RGB, Zone::Nyquist).expect("fill");
    let s = gpu.compute(&[&[]], &g, &RGB, Zone::Nyquist).expect("empty");
    assert_eq!(s.cgh.point_pixels, 0);
    let mut f = Vec::new();
    for c in 0..3 {
        gpu.read_field(c, &mut f).expect("read");
        assert_eq!(f.len(), g.pixels());
        assert!(f.iter().all(|z| *z == Complex32::new(0.0, 0.0)));
    }
    let outside = [CghPoint {
        x_m: 0.05,
        y_m: 0.0,
        z_m: 0.01,
        amplitude: 1.0,
    }];
    let s = gpu
        .compute(&[&outside], &g, &RGB, Zone::Nyquist)
        .expect("outside");
    assert_eq!(s.cgh.skipped_outside, 3);
}

#[test]
fn a_missing_adapter_is_a_typed_error() {
    let e = GpuError::from(Gpu::open(Some("no-such-adapter-anywhere")).unwrap_err());
    match &e {
        GpuError::Open(holorig_gpu::GpuError::NoAdapter { filter, available }) => {
            assert_eq!(filter.as_deref(), Some("no-such-adapter-anywhere"));
            // The machine's own adapter is listed, so the message says what there is instead.
            assert!(available.iter().any(|n| *n == ctx().adapter_name), "{e}");
        }
        e => panic!("{e}"),
    }
    assert!(e.to_string().contains("mesa-vulkan-drivers"), "{e}");
}

/// Circular distance between phase bins.
fn bin_distance(a: usize, b: usize) -> usize {
    let d = a.abs_diff(b);
    d.min(256 - d)
}

#[test]
fn phase_encoding_matches_the_cpu_with_a_lut_per_colour() {
    let g = HologramGeometry {
        width: 300,
        height: 120,
        pitch_m: 8e-6,
    };
    let pts = cloud(6, 800, &g, 9e-3, 12e-3);
    let luts: Vec<PhaseLut> = (0..3u8)
        .map(|c| PhaseLut {
            levels: std::array::from_fn(|b| (b as u8).wrapping_mul(2 * c + 1).wrapping_add(17 * c)),
        })
        .collect();
    let mut gpu = gpu();
    gpu.compute(&[&pts, &pts[..400]], &g, &RGB, Zone::Nyquist)
        .expect("compute");
    // Encoding before the field is there is refused.
    let mut levels = Vec::new();
    assert!(gpu.read_levels(0, &mut levels).is_err());
    assert!(matches!(
        gpu.encode_phase(&luts[..2]),
        Err(GpuError::Mismatch {
            expected: 3,
            actual: 2,
            ..
        })
    ));
    gpu.encode_phase(&luts).expect("encode");
    let (mut field, mut cpu) = (Vec::new(), Vec::new());
    let mut off_by_one = 0;
    for b in 0..6 {
        let lut = &luts[b % 3];
        gpu.read_field(b, &mut field).expect("field");
        gpu.read_levels(b, &mut levels).expect("levels");
        cpu.resize(field.len(), 0);
        encode_phase_only(&field, lut, &mut cpu).expect("cpu");
        // Bins of the CPU's rule and of the GPU's level (the LUTs are invertible).
        let bin_of = |l: u8| lut.levels.iter().position(|&x| x == l).expect("level");
        for (k, (&gl, &cl)) in levels.iter().zip(&cpu).enumerate() {
            if gl != cl {
                // Only a phase on a bin edge may land in the next bin (atan2 in f32 differs).
                assert_eq!(
                    bin_distance(bin_of(gl), bin_of(cl)),
                    1,
                    "entry {b} pixel {k}"
                );
                off_by_one += 1;
            }
        }
    }
    assert!(
        off_by_one * 1000 <= 6 * g.pixels(),
        "{off_by_one} off by one bin"
    );
}

#[test]
fn levels_reach_a_texture_without_the_host() {
    let g = HologramGeometry {
        width: 100,
        height: 40,
        pitch_m: 8e-6,
    };
    let pts = cloud(7, 300, &g, 9e-3, 12e-3);
    let mut gpu = gpu();
    gpu.compute(&[&pts], &g, &RGB, Zone::Nyquist)
        .expect("compute");
    gpu.encode_phase(&[PhaseLut::linear(); 3]).expect("encode");
    let device = &ctx().device;
    let make = |format, usage| {
        device.create_texture(&wgpu::TextureDescriptor {
            label: None,
            size: wgpu::Extent3d {
                width: 128,
                height: 48,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
    };
    let copy = wgpu::TextureUsages::COPY_DST | wgpu::TextureUsages::COPY_SRC;
    let wrong = make(wgpu::TextureFormat::Rgba8Unorm, copy);
    assert!(matches!(
        gpu.copy_levels_to_texture(1, &wrong),
        Err(GpuError::Texture { .. })
    ));
    let tex = make(wgpu::TextureFormat::R8Uint, copy);
    gpu.copy_levels_to_texture(1, &tex).expect("copy");
    // Read the texture back (the test's own round trip) and compare with the levels buffer.
    let rb = 256u32;
    let readback = device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: u64::from(rb) * 48,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&Default::default());
    enc.copy_texture_to_buffer(
        tex.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &readback,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(rb),
                rows_per_image: Some(48),
            },
        },
        tex.size(),
    );
    ctx().queue.submit([enc.finish()]);
    readback
        .slice(..)
        .map_async(wgpu::MapMode::Read, |r| r.expect("map"));
    device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        })
        .expect("poll");
    let mapped = readback.slice(..).get_mapped_range().expect("mapped");
    let mut levels = Vec::new();
    gpu.read_levels(1, &mut levels).expect("levels");
    for v in 0..40 {
        let row = &mapped[v * rb as usize..][..100];
        assert_eq!(row, &levels[v * 100..][..100], "row {v}");
    }
    assert!(levels.iter().any(|&l| l != levels[0]));
}

#[test]
fn wrp_with_its_sum_on_the_gpu_equals_the_cpu_wrp() {
    let g = geom(256);
    let pts = cloud(8, 2000, &g, 10e-3, 12e-3);
    let params = WrpParams {
        wrp_distance_m: 2e-3,
        ..WrpParams::default()
    };
    let lambda = 520e-9;
    let mut cpu = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let s_cpu = WrpCgh::new()
        .compute(&pts, &g, lambda, &params, &mut cpu)
        .expect("cpu");
    let mut gpu_out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut gpu = gpu();
    let s_gpu = GpuWrp::new()
        .compute(&mut gpu, &pts, &g, lambda, &params, &mut gpu_out)
        .expect("gpu");
    assert_eq!(s_cpu, s_gpu);
    let cpu64: Vec<Complex64> = cpu
        .iter()
        .map(|c| Complex64::new(f64::from(c.re), f64::from(c.im)))
        .collect();
    let d = rel_l2(&gpu_out, &cpu64);
    assert!(d < 1e-4, "GPU WRP against CPU WRP: {d}");
    let bad = WrpParams {
        zone: Zone::Full,
        ..params
    };
    assert!(matches!(
        GpuWrp::new().compute(&mut gpu, &pts, &g, lambda, &bad, &mut gpu_out),
        Err(GpuError::Cgh(CghError::UnsupportedZone { .. }))
    ));
}

#[test]
fn the_f32_rate_is_measured() {
    let flops = measure_f32_flops(&ctx().device, &ctx().queue, 4096, 2000).expect("rate");
    assert!(flops.is_finite() && flops > 1e6, "{flops}");
}

/// The GPU as the pipeline's engine factory: the fast method and WRP on the adapter agree with
/// the CPU engines of the same settings; the methods without a GPU kernel are the CPU's.
#[test]
fn the_gpu_engines_match_the_cpu_engines() {
    use holorig_cgh::{CpuEngines, EngineFactory, EngineSettings, Method, Wave};
    use holorig_cgh_gpu::GpuEngines;
    let g = geom(96);
    let pts = cloud(11, 60, &g, 0.02, 0.03);
    let dim: Vec<CghPoint> = pts
        .iter()
        .map(|p| CghPoint {
            amplitude: 0.5 * p.amplitude,
            ..*p
        })
        .collect();
    let waves = [
        Wave {
            wavelength_m: RGB[0],
            points: &pts,
        },
        Wave {
            wavelength_m: RGB[2],
            points: &dim,
        },
    ];
    let factory = GpuEngines::new(ctx().clone());
    assert!(factory.device().starts_with("GPU "), "{}", factory.device());
    for method in [Method::Fast, Method::Wrp, Method::Layers] {
        let settings = EngineSettings {
            method,
            ..EngineSettings::default()
        };
        let (mut on_gpu, mut on_cpu) = (vec![Vec::new(); 2], vec![Vec::new(); 2]);
        let s = factory
            .engine(&settings)
            .and_then(|mut e| e.compute(&g, &waves, &mut on_gpu))
            .expect("GPU engine");
        let c = CpuEngines
            .engine(&settings)
            .and_then(|mut e| e.compute(&g, &waves, &mut on_cpu))
            .expect("CPU engine");
        assert_eq!((s.points, s.skipped_outside), (c.points, c.skipped_outside));
        for (a, b) in on_gpu.iter().zip(&on_cpu) {
            let (num, den) = a.iter().zip(b).fold((0.0f64, 0.0f64), |(n, d), (x, y)| {
                (
                    n + f64::from((x - y).norm_sqr()),
                    d + f64::from(y.norm_sqr()),
                )
            });
            let rel = (num / den).sqrt();
            assert!(
                rel < 1e-3,
                "{method}: relative L2 {rel:e} between GPU and CPU"
            );
        }
    }
    // A bad point is the CGH's own error, with its index.
    let bad = [CghPoint {
        z_m: -1.0,
        ..pts[0]
    }];
    let e = factory
        .engine(&EngineSettings::default())
        .and_then(|mut e| {
            e.compute(
                &g,
                &[Wave {
                    wavelength_m: RGB[1],
                    points: &bad,
                }],
                &mut [Vec::new()],
            )
        })
        .expect_err("refused");
    assert!(
        matches!(e, CghError::NonPositiveDepth { index: 0, .. }),
        "{e}"
    );
}
