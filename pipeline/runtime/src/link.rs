//! Bounded lock-free links between stage threads.
//!
//! A link is a fixed-capacity queue: pushing into a full link evicts the oldest item (newest
//! wins) and counts a drop, so a slow consumer costs frames, never memory. The consumer parks
//! while the link is empty and the producer unparks it.

use crossbeam_queue::ArrayQueue;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::Thread;
use std::time::Duration;

/// A bounded single-consumer link.
pub struct Link<T> {
    name: String,
    queue: ArrayQueue<T>,
    consumer: OnceLock<Thread>,
    pushed: AtomicU64,
    dropped: AtomicU64,
    max_depth: AtomicUsize,
    closed: AtomicBool,
}

impl<T: Send> Link<T> {
    /// A link named `name` holding at most `capacity` items.
    pub fn new(name: impl Into<String>, capacity: usize) -> Arc<Self> {
        Arc::new(Self {
            name: name.into(),
            queue: ArrayQueue::new(capacity.max(1)),
            consumer: OnceLock::new(),
            pushed: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            max_depth: AtomicUsize::new(0),
            closed: AtomicBool::new(false),
        })
    }

    /// The link's name (for metrics).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Push, evicting the oldest item when full (it is returned to its pool as it drops).
    pub fn push(&self, item: T) {
        self.pushed.fetch_add(1, Ordering::Relaxed);
        if let Some(evicted) = self.queue.force_push(item) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            drop(evicted);
        }
        self.max_depth
            .fetch_max(self.queue.len(), Ordering::Relaxed);
        if let Some(t) = self.consumer.get() {
            t.unpark();
        }
    }

    /// Pop without waiting.
    pub fn try_pop(&self) -> Option<T> {
        self.queue.pop()
    }

    /// Pop, parking the calling thread (the link's one consumer) up to `timeout` while empty.
    pub fn pop_timeout(&self, timeout: Duration) -> Option<T> {
        if let Some(x) = self.queue.pop() {
            return Some(x);
        }
        // The first consumer to wait registers itself for wake-ups.
        let _ = self.consumer.get_or_init(std::thread::current);
        if let Some(x) = self.queue.pop() {
            return Some(x);
        }
        std::thread::park_timeout(timeout);
        self.queue.pop()
    }

    /// Mark the link closed: its producer will push no more.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Release);
        if let Some(t) = self.consumer.get() {
            t.unpark();
        }
    }

    /// True once closed and drained.
    pub fn is_finished(&self) -> bool {
        self.closed.load(Ordering::Acquire) && self.queue.is_empty()
    }

    /// Wake the consumer (used at shutdown).
    pub fn wake(&self) {
        if let Some(t) = self.consumer.get() {
            t.unpark();
        }
    }

    /// Counters of this link.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            pushed: self.pushed.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            depth: self.queue.len(),
            max_depth: self.max_depth.load(Ordering::Relaxed),
            capacity: self.queue.capacity(),
        }
    }
}

/// A link's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Items pushed.
    pub pushed: u64,
    /// Items evicted unconsumed (newest wins).
    pub dropped: u64,
    /// Items waiting now.
    pub depth: usize,
    /// Most items ever waiting at once.
    pub max_depth: usize,
    /// Capacity.
    pub capacity: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_link_drops_the_oldest() {
        let l = Link::new("t", 2);
        for i in 0..5 {
            l.push(i);
        }
        assert_eq!(l.try_pop(), Some(3));
        assert_eq!(l.try_pop(), Some(4));
        assert_eq!(l.try_pop(), None);
        let s = l.stats();
        assert_eq!((s.pushed, s.dropped, s.max_depth), (5, 3, 2));
    }

    #[test]
    fn a_parked_consumer_is_woken_by_a_push() {
        let l = Link::new("t", 4);
        let l2 = Arc::clone(&l);
        let h = std::thread::spawn(move || {
            let t0 = std::time::Instant::now();
            loop {
                if let Some(x) = l2.pop_timeout(Duration::from_secs(10)) {
                    return (x, t0.elapsed());
                }
            }
        });
        std::thread::sleep(Duration::from_millis(50));
        l.push(7u32);
        let (x, waited) = h.join().expect("consumer");
        assert_eq!(x, 7);
        assert!(waited < Duration::from_secs(5), "woken, not timed out");
    }
}
