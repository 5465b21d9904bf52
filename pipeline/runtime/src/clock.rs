//! Initial clock offsets of a rig whose devices each stamp frames with their own clock.
//!
//! Every Azure Kinect's device clock starts near zero when that device starts, so the offsets a
//! [`crate::group::Grouper`] subtracts are unknown for real devices and recordings. They are
//! estimated from the first frames in two steps:
//!
//! 1. coarse: the median over each camera's first frames of `device_ts - host_arrival`, relative
//!    to the reference camera's (the median keeps one late frame from spoiling it). This is only
//!    as good as the USB and thread latency (milliseconds), but well inside half a frame period;
//! 2. snapped: the frames of one trigger are `clock offset + sync delay` apart on the device
//!    clocks, and every camera's frames lie on a grid of the frame period. Each camera's grid
//!    phase is measured precisely from its own timestamps (a circular median, robust to jitter
//!    and to a missing frame), and the coarse estimate picks the grid line: the offset is then
//!    precise to the timestamp jitter, not the arrival latency.
//!
//! The rig's time base is the reference camera's clock at the trigger (its configured sync delay
//! removed).

use std::fmt;

/// One frame's two times.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClockSample {
    /// Device timestamp, microseconds of the device's clock.
    pub device_us: i64,
    /// Host arrival, microseconds since any host epoch (the same for every camera).
    pub host_us: i64,
}

/// What the estimation needs to know about the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct ClockModel {
    /// Frame period, microseconds.
    pub period_us: f64,
    /// Configured sync delay of each camera off the master, microseconds (index = camera; the
    /// wired-sync stagger, e.g. 160 us steps; all zero for free-running cameras).
    pub sync_delays_us: Vec<i64>,
    /// The camera the others are measured against (the master).
    pub reference: usize,
    /// Fewest frames a camera needs for an estimate.
    pub min_samples: usize,
}

/// The estimated offsets.
#[derive(Clone, Debug, PartialEq)]
pub struct ClockEstimate {
    /// Per camera: the offset to subtract from its timestamps to reach the rig's time base,
    /// microseconds; `None` for a camera with too few frames.
    pub offsets_us: Vec<Option<i64>>,
    /// Per camera: its clock minus the reference's at the same instant, microseconds (the
    /// offset without the sync delays).
    pub clock_offsets_us: Vec<Option<i64>>,
    /// Per camera: the coarse (host arrival) estimate minus the snapped one, microseconds: the
    /// difference of the cameras' mean delivery latencies. Beyond a quarter period the grid line
    /// picked is doubtful.
    pub latency_skew_us: Vec<Option<i64>>,
    /// Frames used per camera.
    pub samples: Vec<usize>,
}

impl ClockEstimate {
    /// Cameras without an estimate.
    pub fn missing(&self) -> Vec<usize> {
        (0..self.offsets_us.len())
            .filter(|&k| self.offsets_us[k].is_none())
            .collect()
    }
}

impl fmt::Display for ClockEstimate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, c) in self.clock_offsets_us.iter().enumerate() {
            if k > 0 {
                write!(f, ", ")?;
            }
            match c {
                Some(c) => write!(f, "camera {k} {c:+} us")?,
                None => write!(f, "camera {k} not estimated")?,
            }
        }
        Ok(())
    }
}

/// Why no estimate could be made.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum ClockError {
    /// The reference camera delivered too few frames.
    #[error("clock estimation: reference camera {reference} delivered {got} frames, {need} needed")]
    Reference {
        /// The reference camera.
        reference: usize,
        /// Frames it delivered.
        got: usize,
        /// Frames needed.
        need: usize,
    },
    /// The model does not fit the samples.
    #[error("clock estimation: {0}")]
    Model(String),
}

/// `x` wrapped into [-period/2, period/2).
fn wrap(x: f64, period: f64) -> f64 {
    x - (x / period).round() * period
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// A device timestamp on the camera's frame grid, from all its frames: the first frame's time
/// moved by the median of every frame's distance to the nearest grid line (jitter averages out,
/// a lost frame changes nothing).
fn grid_phase(samples: &[ClockSample], period: f64, scratch: &mut Vec<f64>) -> f64 {
    let anchor = samples[0].device_us as f64;
    scratch.clear();
    scratch.extend(
        samples
            .iter()
            .map(|s| wrap(s.device_us as f64 - anchor, period)),
    );
    anchor + median(scratch)
}

/// Estimate each camera's offset from its first frames (`samples[k]`: camera k's, any order).
pub fn estimate(
    samples: &[Vec<ClockSample>],
    model: &ClockModel,
) -> Result<ClockEstimate, ClockError> {
    let n = samples.len();
    let p = model.period_us;
    if !(p.is_finite() && p > 0.0) {
        return Err(ClockError::Model(format!("frame period {p} us")));
    }
    if model.sync_delays_us.len() != n || model.reference >= n {
        return Err(ClockError::Model(format!(
            "{n} cameras, {} sync delays, reference camera {}",
            model.sync_delays_us.len(),
            model.reference
        )));
    }
    let need = model.min_samples.max(1);
    let r = model.reference;
    if samples[r].len() < need {
        return Err(ClockError::Reference {
            reference: r,
            got: samples[r].len(),
            need,
        });
    }
    let mut scratch = Vec::new();
    let mut coarse = |s: &[ClockSample]| {
        scratch.clear();
        scratch.extend(s.iter().map(|s| (s.device_us - s.host_us) as f64));
        median(&mut scratch)
    };
    let coarse_ref = coarse(&samples[r]);
    let mut scratch = Vec::new();
    let phase_ref = grid_phase(&samples[r], p, &mut scratch);
    let base = model.sync_delays_us[r];
    let mut out = ClockEstimate {
        offsets_us: vec![None; n],
        clock_offsets_us: vec![None; n],
        latency_skew_us: vec![None; n],
        samples: samples.iter().map(Vec::len).collect(),
    };
    for (k, s) in samples.iter().enumerate() {
        if s.len() < need {
            continue;
        }
        let rough = coarse(s) - coarse_ref;
        let exact = grid_phase(s, p, &mut scratch) - phase_ref;
        // The grid line nearest the rough estimate: frames of one trigger.
        let rel = exact + ((rough - exact) / p).round() * p;
        let rel = rel.round() as i64;
        out.offsets_us[k] = Some(base + rel);
        out.clock_offsets_us[k] = Some(rel - model.sync_delays_us[k] + base);
        out.latency_skew_us[k] = Some((rough - rel as f64).round() as i64);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(n: usize) -> ClockModel {
        ClockModel {
            period_us: 33_333.3,
            sync_delays_us: (0..n as i64).map(|k| 160 * k).collect(),
            reference: 0,
            min_samples: 3,
        }
    }

    /// Camera k's frame i: clock starts at `clock[k]`, trigger i at host time i * period plus
    /// `lag` microseconds of delivery.
    fn sample(clock: i64, delay: i64, i: i64, lag: i64) -> ClockSample {
        let t = (i as f64 * 33_333.3) as i64;
        ClockSample {
            device_us: clock + delay + t,
            host_us: 10_000_000 + t + delay + lag,
        }
    }

    #[test]
    fn offsets_snap_to_the_trigger_grid_despite_latency_and_a_late_frame() {
        let clocks = [1_234_567i64, 250, 4_000_001, 77_777];
        let m = model(4);
        let samples: Vec<Vec<ClockSample>> = (0..4)
            .map(|k| {
                // Camera 2 lost its first two frames; camera 3's frame 1 came 40 ms late;
                // latencies differ by milliseconds per camera.
                let first = if k == 2 { 2 } else { 0 };
                (first..first + 5)
                    .map(|i| {
                        let lag =
                            2_000 + 1_500 * k as i64 + if k == 3 && i == 1 { 40_000 } else { 0 };
                        sample(clocks[k], m.sync_delays_us[k], i, lag)
                    })
                    .collect()
            })
            .collect();
        let e = estimate(&samples, &m).unwrap();
        for k in 0..4 {
            let want_clock = clocks[k] - clocks[0];
            let got = e.clock_offsets_us[k].unwrap();
            assert!(
                (got - want_clock).abs() <= 1,
                "camera {k}: {got} vs {want_clock}"
            );
            // Offsets map frame i of every camera to the same time.
            let t = samples[k][0].device_us - e.offsets_us[k].unwrap();
            let i = if k == 2 { 2 } else { 0 };
            let t0 = sample(clocks[0], 0, i, 0).device_us - e.offsets_us[0].unwrap();
            assert!((t - t0).abs() <= 1, "camera {k}: {t} vs {t0}");
            // Camera k delivers 1.5 ms and its sync delay later than camera 0 does.
            let skew = e.latency_skew_us[k].unwrap();
            assert!(
                (skew + 1_660 * k as i64).abs() <= 1,
                "camera {k}: skew {skew}"
            );
        }
        assert!(e.missing().is_empty());
    }

    #[test]
    fn too_few_frames_leave_a_camera_unestimated_or_fail_for_the_reference() {
        let m = model(2);
        let ok: Vec<ClockSample> = (0..3).map(|i| sample(0, 0, i, 100)).collect();
        let e = estimate(&[ok.clone(), ok[..2].to_vec()], &m).unwrap();
        assert_eq!(e.missing(), vec![1]);
        assert_eq!(
            estimate(&[ok[..1].to_vec(), ok.clone()], &m),
            Err(ClockError::Reference {
                reference: 0,
                got: 1,
                need: 3
            })
        );
        let bad = ClockModel {
            period_us: f64::NAN,
            ..m
        };
        assert!(matches!(
            estimate(&[ok.clone(), ok], &bad),
            Err(ClockError::Model(_))
        ));
    }
}
