//! Per-stage counters and latency histograms, updated with atomics only (no locks, no
//! allocation on the hot path).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

const SUB: usize = 4; // buckets per octave
const OCTAVES: usize = 28; // 1 us .. ~2.7e8 us
const BUCKETS: usize = SUB * OCTAVES;

/// A log-scale histogram of durations from 1 us to about 4.5 minutes, 4 buckets per octave
/// (quantiles are good to about 19 %).
pub struct Histogram {
    buckets: [AtomicU64; BUCKETS],
    count: AtomicU64,
    sum_us: AtomicU64,
    max_us: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
            count: AtomicU64::new(0),
            sum_us: AtomicU64::new(0),
            max_us: AtomicU64::new(0),
        }
    }
}

fn bucket_of(us: u64) -> usize {
    if us <= 1 {
        return 0;
    }
    let oct = 63 - us.leading_zeros() as usize; // floor(log2)
    // The two bits after the leading one pick the quarter of the octave.
    let frac = ((((us as u128) << 2) >> oct) as usize) & (SUB - 1);
    (oct * SUB + frac).min(BUCKETS - 1)
}

fn bucket_upper_us(b: usize) -> f64 {
    let oct = b / SUB;
    let frac = b % SUB;
    2f64.powi(oct as i32) * (1.0 + (frac + 1) as f64 / SUB as f64)
}

impl Histogram {
    /// Record one duration.
    pub fn record(&self, d: Duration) {
        let us = d.as_micros().min(u64::MAX as u128) as u64;
        self.buckets[bucket_of(us)].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_us.fetch_add(us, Ordering::Relaxed);
        self.max_us.fetch_max(us, Ordering::Relaxed);
    }

    /// Number of durations recorded.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// The `q` quantile (0..1) in milliseconds (the upper edge of its bucket, capped at the
    /// maximum seen); 0 when empty.
    pub fn quantile_ms(&self, q: f64) -> f64 {
        self.snapshot().quantile_ms(q).min(self.max_ms())
    }

    /// Mean in milliseconds.
    pub fn mean_ms(&self) -> f64 {
        let n = self.count();
        if n == 0 {
            0.0
        } else {
            self.sum_us.load(Ordering::Relaxed) as f64 / n as f64 / 1000.0
        }
    }

    /// Maximum in milliseconds.
    pub fn max_ms(&self) -> f64 {
        self.max_us.load(Ordering::Relaxed) as f64 / 1000.0
    }

    /// The bucket counts now (a plain copy, no allocation), for quantiles over a time window:
    /// see [`HistogramSnapshot::since`].
    pub fn snapshot(&self) -> HistogramSnapshot {
        HistogramSnapshot {
            buckets: std::array::from_fn(|b| self.buckets[b].load(Ordering::Relaxed)),
        }
    }
}

/// A copy of a [`Histogram`]'s bucket counts. The difference of two snapshots holds the
/// durations recorded between them, so a long run can report its quantiles window by window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HistogramSnapshot {
    buckets: [u64; BUCKETS],
}

impl Default for HistogramSnapshot {
    fn default() -> Self {
        Self {
            buckets: [0; BUCKETS],
        }
    }
}

impl HistogramSnapshot {
    /// Durations counted.
    pub fn count(&self) -> u64 {
        self.buckets.iter().sum()
    }

    /// The durations recorded after `earlier` was taken (bucket counts subtracted; a counter
    /// that went down, which cannot happen with one histogram, counts as zero).
    pub fn since(&self, earlier: &HistogramSnapshot) -> HistogramSnapshot {
        HistogramSnapshot {
            buckets: std::array::from_fn(|b| self.buckets[b].saturating_sub(earlier.buckets[b])),
        }
    }

    /// The counts of both (e.g. several stages' latencies as one).
    pub fn merged(&self, other: &HistogramSnapshot) -> HistogramSnapshot {
        HistogramSnapshot {
            buckets: std::array::from_fn(|b| self.buckets[b] + other.buckets[b]),
        }
    }

    /// The `q` quantile (0..1) in milliseconds: the upper edge of its bucket (about 19 %
    /// coarse); 0 when empty.
    pub fn quantile_ms(&self, q: f64) -> f64 {
        let n = self.count();
        if n == 0 {
            return 0.0;
        }
        let target = ((n as f64) * q.clamp(0.0, 1.0)).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (b, c) in self.buckets.iter().enumerate() {
            acc += c;
            if acc >= target {
                return bucket_upper_us(b) / 1000.0;
            }
        }
        bucket_upper_us(BUCKETS - 1) / 1000.0
    }
}

/// What one stage thread counts.
#[derive(Default)]
pub struct StageMetrics {
    /// Items processed.
    pub processed: AtomicU64,
    /// Items that failed (counted, logged, skipped).
    pub errors: AtomicU64,
    /// Panics caught while processing an item (the stage was restarted each time).
    pub panics: AtomicU64,
    /// Items this stage discarded on purpose (e.g. incomplete capture sets, late frames).
    pub discarded: AtomicU64,
    /// Time spent processing one item.
    pub process_time: Histogram,
    /// From the item's origin (capture) to the end of this stage's processing.
    pub latency: Histogram,
    /// When the stage's loop last turned (an item finished, or the input polled empty), µs
    /// of [`monotonic_us`]: a stage with work whose loop has not turned for a while is stalled.
    pub alive_at_us: AtomicU64,
    /// When the item in hand was taken, µs of [`monotonic_us`] (0: none in hand).
    pub busy_since_us: AtomicU64,
}

/// Microseconds on a monotonic clock shared by every stage of the process (from its first
/// use; never 0, so that 0 can mean "not set").
pub fn monotonic_us() -> u64 {
    static EPOCH: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    let epoch = EPOCH.get_or_init(std::time::Instant::now);
    epoch.elapsed().as_micros() as u64 + 1
}

impl StageMetrics {
    /// Add to a counter.
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    /// Read a counter.
    pub fn get(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }
}

/// Whether the `count`th occurrence of a recurring fault is logged: the first three, then the
/// powers of two, so a fault that repeats every frame cannot flood the log.
pub fn should_log(count: u64) -> bool {
    count <= 3 || count.is_power_of_two()
}

/// The message of a caught panic's payload (`panic!` with a literal or a formatted string).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> &str {
    if let Some(s) = payload.downcast_ref::<&str>() {
        s
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s
    } else {
        "(no message)"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_a_bucket() {
        let h = Histogram::default();
        for ms in 1..=100u64 {
            h.record(Duration::from_millis(ms));
        }
        let p50 = h.quantile_ms(0.5);
        let p99 = h.quantile_ms(0.99);
        assert!((40.0..=62.0).contains(&p50), "p50 {p50}");
        assert!((80.0..=100.0).contains(&p99), "p99 {p99}");
        assert_eq!(h.max_ms(), 100.0);
        assert!((h.mean_ms() - 50.5).abs() < 1e-9);
    }

    #[test]
    fn snapshots_give_the_quantiles_of_a_window() {
        let h = Histogram::default();
        for _ in 0..100 {
            h.record(Duration::from_millis(2));
        }
        let a = h.snapshot();
        for _ in 0..100 {
            h.record(Duration::from_millis(200));
        }
        let window = h.snapshot().since(&a);
        assert_eq!(window.count(), 100);
        // Only the window's slow durations: the whole run's median would be the fast ones.
        let p50 = window.quantile_ms(0.5);
        assert!((200.0..=240.0).contains(&p50), "p50 {p50}");
        assert!(a.quantile_ms(0.99) < 3.0);
        assert_eq!(HistogramSnapshot::default().quantile_ms(0.99), 0.0);
    }

    #[test]
    fn buckets_are_monotonic() {
        let mut last = 0;
        for us in [1u64, 2, 3, 5, 8, 100, 1000, 12345, 1 << 30, u64::MAX] {
            let b = bucket_of(us);
            assert!(b >= last);
            assert!(us <= 1 || bucket_upper_us(b) >= us as f64 || b == BUCKETS - 1);
            last = b;
        }
    }
}
