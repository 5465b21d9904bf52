//! Hostile capture sets through the whole fusion: every one handled without NaN, with its
//! reason counted.

use holorig_core::capture::{Capture, ColorImage, DepthImage};
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::unproject::SATURATED_MM;
use holorig_fusion::{FrameIssue, Fusion, FusionConfig, Status};

mod common;

struct Setup {
    fusion: Fusion,
    captures: Vec<Capture>,
}

fn setup() -> Setup {
    let rig = common::rig();
    let models = common::models(&rig);
    let captures = (0..models.len())
        .map(|k| common::capture(&rig, k, 0))
        .collect();
    Setup {
        fusion: Fusion::new(models, FusionConfig::default()),
        captures,
    }
}

fn fuse(s: &mut Setup) -> (WorldCloud, holorig_fusion::FusionReport) {
    let set: Vec<Option<&Capture>> = s.captures.iter().map(Some).collect();
    let mut out = WorldCloud::default();
    let report = s.fusion.fuse(&set, &mut out).clone();
    let c = &out.cloud;
    for (i, ((p, n), _)) in c
        .positions
        .iter()
        .zip(&c.normals)
        .zip(&c.colors)
        .enumerate()
    {
        assert!(p.is_finite() && n.is_finite(), "point {i}: {p} normal {n}");
    }
    (out, report)
}

#[test]
fn hostile_frames_cost_only_their_camera() {
    let mut s = setup();
    let (good, base) = fuse(&mut s);
    assert!(good.len() > 10_000, "{} points from a good set", good.len());
    assert!(base.cameras.iter().all(|c| c.issues.is_empty()), "{base:?}");

    let n = s.captures[0].depth.data_mm.len();
    // Camera 0: all zero. Camera 1: saturated. Camera 2: no frame of the right size.
    // Camera 3: colour missing. Camera 4: every pixel a flying pixel (near/far checkerboard).
    s.captures[0].depth.data_mm.fill(0);
    s.captures[1].depth.data_mm.fill(SATURATED_MM);
    s.captures[2].depth = DepthImage::new(13, 7);
    s.captures[3].color = None;
    let w = s.captures[4].depth.width as usize;
    for (i, d) in s.captures[4].depth.data_mm.iter_mut().enumerate() {
        *d = if (i % w + i / w).is_multiple_of(2) {
            800
        } else {
            1900
        };
    }
    s.captures[5].color = Some(ColorImage::new(16, 16));
    let (out, r) = fuse(&mut s);
    let issues = |k: usize| r.cameras[k].issues.clone();
    assert_eq!(issues(0), vec![FrameIssue::NoValidDepth]);
    assert_eq!(r.cameras[0].counts.get(Status::NoDepth), n);
    assert_eq!(issues(1), vec![FrameIssue::AllSaturated]);
    assert_eq!(r.cameras[1].counts.get(Status::Saturated), n);
    assert_eq!(issues(2), vec![FrameIssue::DepthSizeMismatch]);
    assert!(
        out.len() > 1000,
        "the other cameras still give {} points",
        out.len()
    );
    assert!(r.cameras[6].issues.is_empty() && r.cameras[7].issues.is_empty());
}
