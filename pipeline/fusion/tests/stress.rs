//! Hostile capture sets through the whole fusion: every one handled without NaN, with its
//! reason counted.

use holorig_core::capture::{Capture, ColorImage, DepthImage};
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::unproject::SATURATED_MM;
use holorig_fusion::{FrameIssue, Fusion, FusionConfig, Status};

mod common;

/// A log sink for the test's subscriber.
#[derive(Clone, Default)]
struct Log(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl Log {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().map(|b| b.clone()).unwrap_or_default()).into_owned()
    }
}

impl std::io::Write for Log {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut b) = self.0.lock() {
            b.extend_from_slice(buf);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for Log {
    type Writer = Log;

    fn make_writer(&'a self) -> Self::Writer {
        self.clone()
    }
}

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
    // Every problem is logged (once, when it appears) as well as counted.
    let log = Log::default();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(log.clone())
        .with_ansi(false)
        .finish();
    let (out, r) = tracing::subscriber::with_default(subscriber, || fuse(&mut s));
    let text = log.text();
    for (camera, issue) in [
        (0, FrameIssue::NoValidDepth),
        (1, FrameIssue::AllSaturated),
        (2, FrameIssue::DepthSizeMismatch),
        (3, FrameIssue::ColorMissing),
        (4, FrameIssue::MostlyFlying),
        (5, FrameIssue::ColorSizeMismatch),
    ] {
        let line = text
            .lines()
            .find(|l| l.contains(&format!("camera={camera} ")) && l.contains(issue.describe()));
        assert!(
            line.is_some_and(|l| l.contains("WARN")),
            "no warning of {issue:?} in:\n{text}"
        );
    }
    let issues = |k: usize| r.cameras[k].issues.clone();
    assert_eq!(issues(0), vec![FrameIssue::NoValidDepth]);
    assert_eq!(r.cameras[0].counts.get(Status::NoDepth), n);
    assert_eq!(issues(1), vec![FrameIssue::AllSaturated]);
    assert_eq!(r.cameras[1].counts.get(Status::Saturated), n);
    assert_eq!(issues(2), vec![FrameIssue::DepthSizeMismatch]);
    // Colour missing: the camera's points stay, grey, and the reason is noted.
    assert_eq!(issues(3), vec![FrameIssue::ColorMissing]);
    assert!(r.cameras[3].counts.get(Status::Kept) > 1000);
    assert_eq!(r.cameras[3].prep.colour.sampled, 0);
    assert_eq!(issues(5), vec![FrameIssue::ColorSizeMismatch]);
    // Every pixel a flying pixel: nothing of it survives, and the frame is called noise.
    assert!(
        issues(4).contains(&FrameIssue::MostlyFlying),
        "{:?}",
        issues(4)
    );
    let c4 = &r.cameras[4].counts;
    assert!(c4.get(Status::Flying) > n / 2, "{c4:?}");
    assert!(c4.get(Status::Kept) < n / 100, "{c4:?}");
    assert!(
        out.len() > 1000,
        "the other cameras still give {} points",
        out.len()
    );
    assert!(r.cameras[6].issues.is_empty() && r.cameras[7].issues.is_empty());

    // A camera missing from a set, after sets that had it, and back again.
    for missing in [Some(7), None, Some(0), Some(7)] {
        let set: Vec<Option<&Capture>> = s
            .captures
            .iter()
            .enumerate()
            .map(|(k, c)| (Some(k) != missing).then_some(c))
            .collect();
        let mut out = WorldCloud::default();
        let r = s.fusion.fuse(&set, &mut out);
        let expect = if missing.is_some() { 7 } else { 8 };
        assert_eq!(r.present(), expect);
        if let Some(k) = missing {
            assert!(!r.cameras[k].present && r.cameras[k].counts.total() == 0);
        }
        assert!(out.cloud.positions.iter().all(|p| p.is_finite()));
    }
}
