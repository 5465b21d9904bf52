//! Has a camera seen anything change since the frame last processed? A cheap test on the raw
//! depth image, so that a capture set of a still scene need not be fused again.
//!
//! Per square block of pixels, each pixel's depth difference to the reference frame is divided
//! by the depth noise expected at the reference depth (sigma(z) = base + k z^2, the Kinect-like
//! model). The block changed when the median of those normalised differences exceeds a
//! threshold (the median ignores the minority of flying pixels that noise alone produces, while
//! anything that moved covers a block's majority), or when, on balance, more than half of its
//! pixels turned valid or invalid (random dropouts flip both ways and
//! cancel; an object arriving in front of an out-of-range background does not). The frame
//! changed when more than a fraction of its blocks changed.
//!
//! The reference is the frame last *accepted* (processed), not the last one seen, so that a slow
//! change accumulates until it is detected instead of slipping through frame by frame.

use holorig_core::capture::DepthImage;

/// Parameters of the change test (metres, pixels, fractions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChangeConfig {
    /// Block side, pixels, >= 1.
    pub block_px: u32,
    /// Depth noise sigma at zero distance, metres (> 0).
    pub sigma_base_m: f64,
    /// Quadratic growth of the noise sigma: sigma += this * z^2 (z in metres), >= 0.
    pub sigma_quadratic_per_m: f64,
    /// A block changed when its median |difference| / sigma exceeds this (> 0).
    pub threshold_sigmas: f64,
    /// The frame changed when more than this fraction of its blocks changed, in `[0, 1)`.
    pub changed_fraction: f64,
}

impl Default for ChangeConfig {
    fn default() -> Self {
        Self {
            block_px: 8,
            // 1.5 mm + k z^2, with k giving about 3 mm at 1.5 m: above the Azure Kinect's
            // reported per-pixel sigma, so that oblique surfaces stay "unchanged" too.
            sigma_base_m: 0.0015,
            sigma_quadratic_per_m: 0.0007,
            threshold_sigmas: 3.0,
            // Of NFOV's 80 x 72 blocks, more than about 6 (a hand's worth at 1.5 m).
            changed_fraction: 0.001,
        }
    }
}

/// A change configuration out of its documented range.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("change detection: {name} = {value} is out of range")]
pub struct ChangeConfigError {
    /// The field.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
}

impl ChangeConfig {
    /// Checks the ranges documented on the fields.
    pub fn validate(&self) -> Result<(), ChangeConfigError> {
        let bad = |name, value| Err(ChangeConfigError { name, value });
        if self.block_px == 0 {
            return bad("block_px", 0.0);
        }
        if !(self.sigma_base_m.is_finite() && self.sigma_base_m > 0.0) {
            return bad("sigma_base_m", self.sigma_base_m);
        }
        if !(self.sigma_quadratic_per_m.is_finite() && self.sigma_quadratic_per_m >= 0.0) {
            return bad("sigma_quadratic_per_m", self.sigma_quadratic_per_m);
        }
        if !(self.threshold_sigmas.is_finite() && self.threshold_sigmas > 0.0) {
            return bad("threshold_sigmas", self.threshold_sigmas);
        }
        if !(0.0..1.0).contains(&self.changed_fraction) {
            return bad("changed_fraction", self.changed_fraction);
        }
        Ok(())
    }
}

/// The outcome of one comparison.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ChangeVerdict {
    /// Beyond the noise: the frame should be processed.
    pub changed: bool,
    /// Blocks whose median normalised difference exceeded the threshold.
    pub changed_blocks: usize,
    /// Blocks compared (0 when there was no reference or its size differs).
    pub blocks: usize,
}

/// One camera's change test: its reference frame and scratch.
#[derive(Debug)]
pub struct ChangeDetector {
    config: ChangeConfig,
    reference: Option<DepthImage>,
    /// Normalised differences of one block.
    block: Vec<f32>,
}

impl ChangeDetector {
    /// A detector with no reference (its first frame is "changed"). Errors: `config` out of
    /// range.
    pub fn new(config: ChangeConfig) -> Result<Self, ChangeConfigError> {
        config.validate()?;
        let b = config.block_px as usize;
        Ok(Self {
            config,
            reference: None,
            block: Vec::with_capacity(b * b),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ChangeConfig {
        &self.config
    }

    /// Forget the reference: the next frame counts as changed.
    pub fn reset(&mut self) {
        self.reference = None;
    }

    /// Compares `depth` with the reference. No reference, or one of another size: changed.
    pub fn compare(&mut self, depth: &DepthImage) -> ChangeVerdict {
        let Some(r) = &self.reference else {
            return ChangeVerdict {
                changed: true,
                ..ChangeVerdict::default()
            };
        };
        let (w, h) = (depth.width as usize, depth.height as usize);
        if r.width != depth.width || r.height != depth.height || depth.data_mm.len() != w * h {
            return ChangeVerdict {
                changed: true,
                ..ChangeVerdict::default()
            };
        }
        let c = &self.config;
        let b = c.block_px as usize;
        // sigma in millimetres at z millimetres: base + k z^2 with the units folded in.
        let base_mm = c.sigma_base_m * 1e3;
        let k_per_mm = c.sigma_quadratic_per_m * 1e-3;
        let threshold = c.threshold_sigmas as f32;
        let mut verdict = ChangeVerdict::default();
        for by in (0..h).step_by(b) {
            for bx in (0..w).step_by(b) {
                self.block.clear();
                // Pixels valid in exactly one frame: (now valid, now invalid).
                let (mut appeared, mut vanished) = (0usize, 0usize);
                for y in by..(by + b).min(h) {
                    let row = y * w;
                    for x in bx..(bx + b).min(w) {
                        match (r.data_mm[row + x], depth.data_mm[row + x]) {
                            (0, 0) => {}
                            (0, _) => appeared += 1,
                            (_, 0) => vanished += 1,
                            (a, n) => {
                                let z = f64::from(a);
                                let sigma = base_mm + k_per_mm * z * z;
                                self.block.push(((f64::from(n) - z).abs() / sigma) as f32);
                            }
                        }
                    }
                }
                verdict.blocks += 1;
                // Where the sensor drops pixels at random (grazing surfaces, the range's end)
                // validity flips both ways and cancels; something that came or went shifts it
                // one way for most of the block.
                if appeared.abs_diff(vanished) * 2 > b * b {
                    verdict.changed_blocks += 1;
                    continue;
                }
                // Too few pixels valid in both for a median that means anything.
                if self.block.len() * 4 < b * b {
                    continue;
                }
                let mid = self.block.len() / 2;
                let (_, median, _) = self.block.select_nth_unstable_by(mid, f32::total_cmp);
                if *median > threshold {
                    verdict.changed_blocks += 1;
                }
            }
        }
        verdict.changed =
            verdict.changed_blocks as f64 > c.changed_fraction * verdict.blocks as f64;
        verdict
    }

    /// Makes `depth` the reference (the frame just processed); reuses the buffer.
    pub fn accept(&mut self, depth: &DepthImage) {
        match &mut self.reference {
            Some(r) => {
                r.width = depth.width;
                r.height = depth.height;
                r.data_mm.clone_from(&depth.data_mm);
            }
            None => self.reference = Some(depth.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::capture::Capture;
    use holorig_sim::scene::{self, Motion};
    use holorig_sim::{DepthNoise, Pacing, RigConfig, Scene, SimRig};

    fn rig(motion: Motion) -> SimRig {
        let config = RigConfig {
            noise: DepthNoise::kinect(),
            pacing: Pacing::AsFastAsPossible,
            color_resolution: None,
            ..RigConfig::default()
        };
        let raw = holorig_sim::rig::load_default_calibration()
            .expect("the sim rig needs the shared calibration");
        let scene = Scene::new(
            holorig_sim::scene::ObjectGeometry::Primitives(scene::person()),
            motion,
            2.2,
            2.8,
        );
        SimRig::new(config, scene, &raw).expect("sim rig")
    }

    fn frames(rig: &SimRig, camera: usize, ns: &[u64]) -> Vec<DepthImage> {
        let mut dev = rig.device(camera);
        ns.iter()
            .map(|&n| {
                let mut cap = Capture::default();
                dev.render(n, &mut cap);
                cap.depth
            })
            .collect()
    }

    #[test]
    fn a_still_scene_under_kinect_noise_is_unchanged() {
        let rig = rig(Motion::still(0.3));
        for camera in [0, 3, 6] {
            let f = frames(&rig, camera, &[0, 1, 7, 30]);
            assert_ne!(
                f[0].data_mm, f[1].data_mm,
                "the noise differs frame to frame"
            );
            let mut det = ChangeDetector::new(ChangeConfig::default()).unwrap();
            assert!(det.compare(&f[0]).changed, "no reference yet");
            det.accept(&f[0]);
            for later in &f[1..] {
                let v = det.compare(later);
                assert!(!v.changed, "camera {camera}: {v:?}");
                assert!(v.blocks == 80 * 72);
            }
        }
    }

    #[test]
    fn a_moving_person_is_changed() {
        let rig = rig(Motion::default());
        // 30 fps: frame 3 is 0.1 s later (the person turned 2.3 degrees and swayed).
        for camera in [0, 5] {
            let f = frames(&rig, camera, &[0, 3]);
            let mut det = ChangeDetector::new(ChangeConfig::default()).unwrap();
            det.accept(&f[0]);
            let v = det.compare(&f[1]);
            assert!(v.changed, "camera {camera}: {v:?}");
        }
    }

    #[test]
    fn the_reference_is_the_accepted_frame_and_sizes_must_match() {
        let rig = rig(Motion::default());
        let f = frames(&rig, 1, &[0, 1, 2, 30]);
        let mut det = ChangeDetector::new(ChangeConfig::default()).unwrap();
        det.accept(&f[0]);
        // Frame 30 is a second later: far from frame 0 whatever came between.
        assert!(det.compare(&f[3]).changed);
        let small = DepthImage::new(320, 288);
        assert!(det.compare(&small).changed);
        det.reset();
        assert!(det.compare(&f[0]).changed);
        let bad = ChangeConfig {
            changed_fraction: 1.0,
            ..ChangeConfig::default()
        };
        assert_eq!(
            ChangeDetector::new(bad).unwrap_err().name,
            "changed_fraction"
        );
    }
}
