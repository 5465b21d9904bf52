//! No zero or non-finite normal leaves the fusion: a point whose neighbourhood gives none
//! (isolated, collinear, duplicates, a voxel whose normals cancel) gets its camera's viewing
//! ray, and the report counts it.

mod common;

use glam::{DMat3, DVec3, Vec3};
use holorig_core::camera::{CameraCalibration, DeviceCalibration, Intrinsics};
use holorig_core::capture::{Capture, DepthImage};
use holorig_core::transform::RigidTransform;
use holorig_fusion::fusion::NormalMethod;
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::prep::{
    BackgroundConfig, FloorConfig, FlyingConfig, OutlierConfig, PrepConfig, WorldBox,
};
use holorig_fusion::{CameraModel, Fusion, FusionConfig, FusionReport, PaperNormalConfig};

/// A 200 x 160 pinhole depth camera at `pose`.
fn pinhole(pose: &RigidTransform) -> CameraModel {
    let k = Intrinsics::pinhole(200, 160, 150.0, 150.0, 99.5, 79.5);
    let cal = DeviceCalibration {
        depth: CameraCalibration { intrinsics: k },
        color: CameraCalibration { intrinsics: k },
        depth_to_color: RigidTransform::IDENTITY,
    };
    CameraModel::new(&cal, pose)
}

/// The duplicate block: every one of its pixels on one ray, at one depth.
const BLOCK: (std::ops::Range<usize>, std::ops::Range<usize>) = (150..156, 20..26);

/// Depth (mm) of pixel (u, v) in the degenerate scene: isolated pixels, a row and a column
/// one pixel wide (collinear neighbourhoods), the duplicate block, and a plane whose normals
/// can be estimated. Zero elsewhere.
fn depth_mm(u: usize, v: usize) -> u16 {
    let isolated = (10..60).contains(&u) && (10..50).contains(&v) && u % 8 == 2 && v % 8 == 2;
    if isolated {
        1000
    } else if v == 70 && (10..90).contains(&u) {
        1200
    } else if u == 120 && (10..100).contains(&v) {
        900
    } else if BLOCK.0.contains(&u) && BLOCK.1.contains(&v) {
        1100
    } else if (100..180).contains(&u) && (110..150).contains(&v) {
        1500
    } else {
        0
    }
}

/// Isolated pixels of [`depth_mm`].
const ISOLATED: usize = 7 * 5;

/// Finite unit normals everywhere (with `facing`, each facing its point's camera: a voxel
/// two cameras saw may not face the first); returns how many are exactly the viewing ray.
fn check(out: &WorldCloud, centres: &[Vec3], r: &FusionReport, what: &str, facing: bool) -> usize {
    assert_eq!(r.dropped_without_normal, 0, "{what}");
    assert_eq!(out.len(), r.merge.points_out, "{what}");
    let c = &out.cloud;
    let mut rays = 0;
    for (i, ((p, n), k)) in c
        .positions
        .iter()
        .zip(&c.normals)
        .zip(&out.cameras)
        .enumerate()
    {
        assert!(p.is_finite(), "{what}: point {i} at {p}");
        assert!(
            n.is_finite() && (n.length() - 1.0).abs() < 1e-5,
            "{what}: point {i} at {p}: normal {n}"
        );
        let to_camera = centres[*k as usize] - *p;
        assert!(
            !facing || n.dot(to_camera) > 0.0,
            "{what}: point {i} at {p}: normal {n} faces away"
        );
        rays += (n.distance(to_camera.normalize()) < 1e-6) as usize;
    }
    rays
}

#[test]
fn degenerate_neighbourhoods_get_unit_normals_facing_their_camera() {
    // Two cameras far apart (their points never share a voxel), neither at the origin nor
    // aligned with the world axes: a normal in the wrong frame would show.
    let poses = [
        RigidTransform {
            rotation: DMat3::from_rotation_z(0.5) * DMat3::from_rotation_x(0.3),
            translation_m: DVec3::new(0.4, -0.3, 1.2),
        },
        RigidTransform {
            rotation: DMat3::from_rotation_y(-0.7),
            translation_m: DVec3::new(6.0, 1.0, 0.5),
        },
    ];
    let mut models: Vec<CameraModel> = poses.iter().map(pinhole).collect();
    for m in &mut models {
        let w = m.width;
        let ray = m.rays[BLOCK.1.start * w + BLOCK.0.start];
        for v in BLOCK.1 {
            for u in BLOCK.0 {
                m.rays[v * w + u] = ray;
            }
        }
    }
    let centres: Vec<Vec3> = models.iter().map(CameraModel::centre_world).collect();
    let (w, h) = (models[0].width, models[0].height);
    let mut depth = DepthImage::new(w as u32, h as u32);
    for v in 0..h {
        for u in 0..w {
            depth.data_mm[v * w + u] = depth_mm(u, v);
        }
    }
    let capture = Capture {
        depth,
        color: None,
        ..Capture::default()
    };
    // Nothing removed: every degenerate point reaches the merge.
    let prep = PrepConfig {
        range_m: (0.1, 3.0),
        bounds: None,
        background: BackgroundConfig {
            enabled: false,
            ..Default::default()
        },
        floor: FloorConfig {
            enabled: false,
            ..Default::default()
        },
        flying: FlyingConfig {
            enabled: false,
            ..Default::default()
        },
        outlier: OutlierConfig {
            enabled: false,
            ..Default::default()
        },
        ..PrepConfig::default()
    };
    for normals in [
        NormalMethod::default(),
        NormalMethod::Paper(PaperNormalConfig::default()),
    ] {
        let what = format!("{normals:?}");
        let grid = matches!(normals, NormalMethod::Grid(_));
        let config = FusionConfig {
            prep: prep.clone(),
            illumination: None,
            normals,
            ..FusionConfig::default()
        };
        let mut fusion = Fusion::new(models.clone(), config);
        let mut out = WorldCloud::default();
        let r = fusion
            .fuse(&[Some(&capture), Some(&capture)], &mut out)
            .clone();
        assert!(out.len() > 2 * ISOLATED, "{what}: {} points", out.len());
        let rays = check(&out, &centres, &r, &what, true);
        // The grid gives the isolated pixels, the row and the column no normal; the paper's
        // neighbours find the isolated pixels' lattice plane, but not the row's, the
        // column's or the duplicates'. Each camera's duplicates merge into one point.
        let expected = if grid {
            2 * (ISOLATED + 80 + 90 + 1)
        } else {
            2 * (80 + 90 + 1)
        };
        assert_eq!(r.viewing_ray_normals, expected, "{what}: {r:?}");
        assert!(rays >= r.viewing_ray_normals, "{what}: {rays} rays");
        // The plane keeps its estimated normals.
        assert!(
            out.len() > r.viewing_ray_normals + 2 * 1000,
            "{what}: {r:?}"
        );
    }
}

#[test]
fn the_demo_rigs_fused_clouds_have_unit_normals() {
    // config/demo.toml's fusion as holorig-rig assembles it: the standard sim rig (seed 1,
    // Kinect noise), [fusion]'s defaults with a 12,000-point budget, backgrounds from three
    // empty-room frames; its first two frames. (Its fused.ply held 15 zero normals.)
    let rig = common::rig();
    let models = common::models(&rig);
    let centres: Vec<Vec3> = models.iter().map(CameraModel::centre_world).collect();
    let config = FusionConfig {
        prep: PrepConfig {
            range_m: (0.1, 2.0),
            bounds: Some(WorldBox::from_corners_m(
                [-0.7, -0.7, 0.03],
                [0.7, 0.7, 2.1],
            )),
            ..PrepConfig::default()
        },
        voxel_m: 0.005,
        point_budget: 12_000,
        ..FusionConfig::default()
    };
    let mut fusion = Fusion::new(models.clone(), config);
    for k in 0..models.len() {
        fusion
            .learn_background(k, &common::empty_depths(&rig, k, 3))
            .expect("background");
    }
    let mut out = WorldCloud::default();
    let mut given = 0;
    for n in 0..2 {
        let captures: Vec<Capture> = (0..models.len())
            .map(|k| common::capture(&rig, k, n))
            .collect();
        let set: Vec<Option<&Capture>> = captures.iter().map(Some).collect();
        let r = fusion.fuse(&set, &mut out).clone();
        let what = format!("set {n}");
        assert!(out.len() > 5_000, "{what}: {} points", out.len());
        let rays = check(&out, &centres, &r, &what, false);
        assert!(rays >= r.viewing_ray_normals, "{what}: {rays} rays, {r:?}");
        assert!(r.viewing_ray_normals < out.len() / 100, "{what}: {r:?}");
        given += r.viewing_ray_normals;
    }
    eprintln!("{given} points given the viewing ray in two sets");
}
