//! Device clock drift: each device's timestamps against the reference camera's (the master),
//! fitted over a sliding window. Azure Kinect clocks differ by up to hundreds of ppm, which
//! over minutes moves a device's frames beyond any grouping tolerance; the fit predicts the
//! offset to subtract now.

use std::collections::VecDeque;

/// One device's fit.
#[derive(Clone, Debug, Default)]
struct Track {
    /// (reference time, device minus reference), microseconds.
    samples: VecDeque<(i64, i64)>,
    fit: Option<Fit>,
}

/// The line `offset(t) = offset_us + slope * (t - t0_us)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Fit {
    t0_us: i64,
    offset_us: f64,
    slope: f64,
}

/// Drift of one device against the reference, as reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriftEstimate {
    /// Rate of its clock against the reference's, parts per million (positive: runs fast).
    pub ppm: f64,
    /// Its timestamp minus the reference's at the last sample, microseconds.
    pub offset_us: f64,
    /// Samples in the window.
    pub samples: usize,
}

/// Per-device least-squares fit of (device - reference) timestamp against reference time.
#[derive(Clone, Debug)]
pub struct DriftTracker {
    tracks: Vec<Track>,
    window: usize,
    min_samples: usize,
}

impl DriftTracker {
    /// Track `cameras` devices over the last `window` samples each (at least 2); a fit is
    /// trusted after `min_samples(window)` samples.
    pub fn new(cameras: usize, window: usize) -> Self {
        let window = window.max(2);
        Self {
            tracks: vec![
                Track {
                    samples: VecDeque::with_capacity(window),
                    fit: None,
                };
                cameras
            ],
            window,
            min_samples: (window / 10).clamp(2, 30),
        }
    }

    /// Record that `camera`'s frame stamped `device_us` belongs with the reference's frame
    /// stamped `reference_us` (both microseconds of their own clocks).
    pub fn observe(&mut self, camera: usize, reference_us: i64, device_us: i64) {
        let (window, min) = (self.window, self.min_samples);
        let Some(t) = self.tracks.get_mut(camera) else {
            return;
        };
        if t.samples.len() == window {
            t.samples.pop_front();
        }
        t.samples
            .push_back((reference_us, device_us - reference_us));
        t.fit = (t.samples.len() >= min).then(|| fit(&t.samples)).flatten();
    }

    /// Predicted (device - reference) at reference time `reference_us`, microseconds, once
    /// the fit is trusted.
    pub fn predict_offset_us(&self, camera: usize, reference_us: i64) -> Option<f64> {
        let f = self.tracks.get(camera)?.fit?;
        Some(f.offset_us + f.slope * (reference_us - f.t0_us) as f64)
    }

    /// The estimate of `camera`, once trusted.
    pub fn estimate(&self, camera: usize) -> Option<DriftEstimate> {
        let t = self.tracks.get(camera)?;
        let f = t.fit?;
        let last = t.samples.back()?.0;
        Some(DriftEstimate {
            ppm: f.slope * 1e6,
            offset_us: f.offset_us + f.slope * (last - f.t0_us) as f64,
            samples: t.samples.len(),
        })
    }

    /// Every camera's estimate (index = camera).
    pub fn estimates(&self) -> Vec<Option<DriftEstimate>> {
        (0..self.tracks.len()).map(|k| self.estimate(k)).collect()
    }
}

/// Least squares over the window, times relative to its first sample (conditioning).
fn fit(samples: &VecDeque<(i64, i64)>) -> Option<Fit> {
    let &(t0, y0) = samples.front()?;
    let n = samples.len() as f64;
    let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
    for &(t, y) in samples {
        let (x, y) = ((t - t0) as f64, (y - y0) as f64);
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    let var = sxx - sx * sx / n;
    let slope = if var > 0.0 {
        (sxy - sx * sy / n) / var
    } else {
        0.0
    };
    let mean_x = sx / n;
    let mean_y = sy / n;
    Some(Fit {
        t0_us: t0,
        offset_us: y0 as f64 + mean_y - slope * mean_x,
        slope,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_linear_drift_with_jitter_is_recovered() {
        let mut d = DriftTracker::new(2, 300);
        let mut rng = holorig_core::rng::Rng::new(5);
        for n in 0..3000i64 {
            let t = 1_000_000 + n * 33_333;
            let dev = 7_000_000 + t + (t as f64 * 250e-6) as i64 + (rng.gaussian() * 30.0) as i64;
            d.observe(1, t, dev);
        }
        let e = d.estimate(1).unwrap();
        assert!((e.ppm - 250.0).abs() < 5.0, "{e:?}");
        let t = 1_000_000 + 3000 * 33_333;
        let truth = 7_000_000.0 + t as f64 * 250e-6;
        assert!((d.predict_offset_us(1, t).unwrap() - truth).abs() < 50.0);
        assert!(d.estimate(0).is_none(), "no samples, no estimate");
    }
}
