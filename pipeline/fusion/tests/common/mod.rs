//! Shared by the sim-based prep tests and the prep evaluation example: a synthetic rig, its
//! empty-room background frames, and scoring of a preprocessed frame against ground truth.
#![allow(dead_code)]

use holorig_core::capture::{Capture, DepthImage};
use holorig_fusion::prep::{BackgroundConfig, BackgroundModel, ColorGain};
use holorig_fusion::{CameraFrame, CameraModel, Status};
use holorig_sim::scene::{ID_FLOOR, ID_OBJECT, ID_WALL};
use holorig_sim::{GroundTruthFrame, RigConfig, SimRig};

/// The standard rig (eight cameras, person scene), rendering as fast as asked.
pub fn rig() -> SimRig {
    SimRig::standard(RigConfig {
        pacing: holorig_sim::Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })
    .expect("the default calibration ships with the project")
}

/// Camera models of every camera of `rig`.
pub fn models(rig: &SimRig) -> Vec<CameraModel> {
    rig.extrinsics()
        .iter()
        .map(|t| CameraModel::new(&rig.calibration, t))
        .collect()
}

/// `frames` depth images of the empty room from camera `camera`.
pub fn empty_depths(rig: &SimRig, camera: usize, frames: u64) -> Vec<DepthImage> {
    let mut empty = rig.empty_room();
    empty.config.color_resolution = None;
    let mut dev = empty.device(camera);
    (0..frames)
        .map(|n| {
            let mut c = Capture::default();
            dev.render(n, &mut c);
            c.depth
        })
        .collect()
}

/// A background model of camera `camera` learned from `frames` empty-room frames.
pub fn background(rig: &SimRig, camera: usize, frames: u64) -> BackgroundModel {
    BackgroundModel::learn(
        &empty_depths(rig, camera, frames),
        &BackgroundConfig::default(),
    )
    .expect("same-size frames")
}

/// Live frame `n` of camera `camera`.
pub fn capture(rig: &SimRig, camera: usize, n: u64) -> Capture {
    let mut c = Capture::default();
    rig.device(camera).render(n, &mut c);
    c
}

/// Live frame `n` of camera `camera` and its ground truth.
pub fn live(rig: &SimRig, camera: usize, n: u64) -> (Capture, GroundTruthFrame) {
    let mut dev = rig.device(camera);
    let mut c = Capture::default();
    dev.render(n, &mut c);
    (c, dev.ground_truth(n))
}

/// True where the unprojection left a measured point (so a later step could remove it).
pub fn after_unproject(s: Status) -> bool {
    !matches!(
        s,
        Status::NoDepth | Status::InvalidRay | Status::Saturated | Status::OutOfRange
    )
}

/// Scores of preprocessed frames against ground truth, summed over frames.
#[derive(Clone, Debug, Default)]
pub struct Score {
    /// Object pixels with a point after unprojection.
    pub object: usize,
    /// ... of those, good (measured within 1 cm of the truth).
    pub object_good: usize,
    /// Good object pixels removed, per status.
    pub object_good_removed: [usize; Status::ALL.len()],
    /// Object pixels removed (good or not), per status.
    pub object_removed: [usize; Status::ALL.len()],
    /// Floor and wall pixels with a point after unprojection.
    pub background: usize,
    /// ... of those, removed per status (index Kept: still kept).
    pub background_status: [usize; Status::ALL.len()],
    /// Floor pixels only (the ceiling and walls left out), per status.
    pub floor_status: [usize; Status::ALL.len()],
    /// Pixels whose depth is off the truth by more than 2 cm (the sim's flying pixels, nearly
    /// all) with a point after unprojection.
    pub flying_2cm: usize,
    /// ... and per status.
    pub flying_2cm_status: [usize; Status::ALL.len()],
    /// Pixels off by more than 5 cm.
    pub flying_5cm: usize,
    /// ... and per status.
    pub flying_5cm_status: [usize; Status::ALL.len()],
}

impl Score {
    /// Add one preprocessed frame.
    pub fn add(&mut self, frame: &CameraFrame, gt: &GroundTruthFrame) {
        for (i, &s) in frame.status.iter().enumerate() {
            if !after_unproject(s) {
                continue;
            }
            let k = s as usize;
            let err = (frame.points[i].z as f64 - gt.depth_m[i]).abs();
            let id = gt.ids[i];
            if err > 0.02 {
                self.flying_2cm += 1;
                self.flying_2cm_status[k] += 1;
            }
            if err > 0.05 {
                self.flying_5cm += 1;
                self.flying_5cm_status[k] += 1;
            }
            if id == ID_OBJECT {
                self.object += 1;
                if s != Status::Kept {
                    self.object_removed[k] += 1;
                }
                if err < 0.01 {
                    self.object_good += 1;
                    if s != Status::Kept {
                        self.object_good_removed[k] += 1;
                    }
                }
            } else if id == ID_FLOOR || id == ID_WALL {
                self.background += 1;
                self.background_status[k] += 1;
                if id == ID_FLOOR {
                    self.floor_status[k] += 1;
                }
            }
        }
    }

    /// Fraction of floor/wall pixels removed by any step.
    pub fn background_removed(&self) -> f64 {
        1.0 - self.background_status[Status::Kept as usize] as f64 / self.background.max(1) as f64
    }

    /// Fraction of good object pixels removed by `status`.
    pub fn good_removed_by(&self, status: Status) -> f64 {
        self.object_good_removed[status as usize] as f64 / self.object_good.max(1) as f64
    }

    /// Fraction of good object pixels removed by any step.
    pub fn good_removed(&self) -> f64 {
        self.object_good_removed.iter().sum::<usize>() as f64 / self.object_good.max(1) as f64
    }

    /// Fraction of the >2 cm (or, `five`, >5 cm) wrong pixels that reached the flying step
    /// (not removed as background, outside the box or floor) which `status` removed.
    pub fn flying_caught_by(&self, status: Status, five: bool) -> f64 {
        let s = if five {
            &self.flying_5cm_status
        } else {
            &self.flying_2cm_status
        };
        let reached: usize = [Status::Kept, Status::Flying, Status::Outlier]
            .iter()
            .map(|x| s[*x as usize])
            .sum();
        s[status as usize] as f64 / reached.max(1) as f64
    }

    /// A report, one line a measure.
    pub fn describe(&self) -> String {
        let pct = |x: f64| format!("{:.2}%", 100.0 * x);
        let mut out = format!(
            "background/floor pixels: {} (removed {}: bg {}, floor {}, box {}, flying {}, outlier {})\n",
            self.background,
            pct(self.background_removed()),
            pct(self.background_status[Status::Background as usize] as f64
                / self.background.max(1) as f64),
            pct(self.background_status[Status::Floor as usize] as f64
                / self.background.max(1) as f64),
            pct(self.background_status[Status::OutsideBox as usize] as f64
                / self.background.max(1) as f64),
            pct(self.background_status[Status::Flying as usize] as f64
                / self.background.max(1) as f64),
            pct(self.background_status[Status::Outlier as usize] as f64
                / self.background.max(1) as f64),
        );
        out += &format!(
            "object pixels: {} (good {}); good removed {}: bg {}, box {}, floor {}, flying {}, outlier {}\n",
            self.object,
            self.object_good,
            pct(self.good_removed()),
            pct(self.good_removed_by(Status::Background)),
            pct(self.good_removed_by(Status::OutsideBox)),
            pct(self.good_removed_by(Status::Floor)),
            pct(self.good_removed_by(Status::Flying)),
            pct(self.good_removed_by(Status::Outlier)),
        );
        out += &format!(
            "depth error > 2 cm: {} pixels; of those reaching the flying step, caught by flying {}, outlier {}; removed by all steps {}\n",
            self.flying_2cm,
            pct(self.flying_caught_by(Status::Flying, false)),
            pct(self.flying_caught_by(Status::Outlier, false)),
            pct(1.0
                - self.flying_2cm_status[Status::Kept as usize] as f64
                    / self.flying_2cm.max(1) as f64),
        );
        out += &format!(
            "depth error > 5 cm: {} pixels; of those reaching the flying step, caught by flying {}, outlier {}; removed by all steps {}",
            self.flying_5cm,
            pct(self.flying_caught_by(Status::Flying, true)),
            pct(self.flying_caught_by(Status::Outlier, true)),
            pct(1.0
                - self.flying_5cm_status[Status::Kept as usize] as f64
                    / self.flying_5cm.max(1) as f64),
        );
        out
    }
}

/// Mean colour error of cameras 1.. against the reference camera 0, before and after `gains`,
/// from the sim's true per-device colour gains and offsets, over levels 40-160 of every
/// channel (levels).
pub fn colour_error_vs_reference(rig: &SimRig, gains: &[ColorGain]) -> (f64, f64) {
    let truth = |k: usize, c: f64, ch: usize| {
        let b = rig.cameras[k].bias;
        b.color_gain[ch] * c + b.color_offset_levels[ch]
    };
    let (mut before, mut after, mut samples) = (0.0, 0.0, 0);
    for (k, g) in gains.iter().enumerate().skip(1) {
        for ch in 0..3 {
            for c in [40.0, 80.0, 120.0, 160.0] {
                let (observed, reference) = (truth(k, c, ch), truth(0, c, ch));
                before += (observed - reference).abs();
                after += (g.gain[ch] as f64 * observed + g.offset[ch] as f64 - reference).abs();
                samples += 1;
            }
        }
    }
    (
        before / samples.max(1) as f64,
        after / samples.max(1) as f64,
    )
}
