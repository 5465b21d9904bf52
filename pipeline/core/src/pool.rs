//! Buffer pools: frame buffers are taken from a pool and go back to it when dropped, so the
//! steady state of the pipeline allocates nothing.
//!
//! The free list is a lock-free bounded queue. A pool never blocks: when it is empty it makes a
//! new buffer (counted as a miss) and when its free list is full a returned buffer is freed, so
//! the memory a pool holds is bounded by its capacity plus what is in flight.

use crossbeam_queue::ArrayQueue;
use std::ops::{Deref, DerefMut};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

type Factory<T> = Box<dyn Fn() -> T + Send + Sync>;
type Reset<T> = Box<dyn Fn(&mut T) + Send + Sync>;

struct Inner<T> {
    free: ArrayQueue<Box<T>>,
    make: Factory<T>,
    reset: Option<Reset<T>>,
    created: AtomicUsize,
    misses: AtomicUsize,
}

/// A pool of reusable `T` buffers. Cheap to clone (shared).
pub struct Pool<T> {
    inner: Arc<Inner<T>>,
}

impl<T> Clone for Pool<T> {
    fn clone(&self) -> Self {
        Self {
            inner: Arc::clone(&self.inner),
        }
    }
}

impl<T: Send + 'static> Pool<T> {
    /// A pool holding up to `capacity` idle buffers, pre-filled with `prefill` of them, each
    /// made by `make`.
    pub fn new(
        capacity: usize,
        prefill: usize,
        make: impl Fn() -> T + Send + Sync + 'static,
    ) -> Self {
        Self::build(capacity, prefill, Box::new(make), None)
    }

    /// Like [`Pool::new`], with `reset` run on every buffer as it comes back (e.g. to release
    /// buffers it holds from other pools).
    pub fn with_reset(
        capacity: usize,
        prefill: usize,
        make: impl Fn() -> T + Send + Sync + 'static,
        reset: impl Fn(&mut T) + Send + Sync + 'static,
    ) -> Self {
        Self::build(capacity, prefill, Box::new(make), Some(Box::new(reset)))
    }

    fn build(capacity: usize, prefill: usize, make: Factory<T>, reset: Option<Reset<T>>) -> Self {
        let inner = Arc::new(Inner {
            free: ArrayQueue::new(capacity.max(1)),
            make,
            reset,
            created: AtomicUsize::new(0),
            misses: AtomicUsize::new(0),
        });
        for _ in 0..prefill.min(capacity.max(1)) {
            inner.created.fetch_add(1, Ordering::Relaxed);
            // Cannot fail: prefill <= capacity.
            let _ = inner.free.push(Box::new((inner.make)()));
        }
        Self { inner }
    }

    /// A buffer from the free list, or a new one when the list is empty. Its contents are
    /// whatever the previous user left: callers overwrite or clear it.
    pub fn get(&self) -> Pooled<T> {
        let value = match self.inner.free.pop() {
            Some(b) => b,
            None => {
                self.inner.misses.fetch_add(1, Ordering::Relaxed);
                self.inner.created.fetch_add(1, Ordering::Relaxed);
                Box::new((self.inner.make)())
            }
        };
        Pooled {
            value: Some(value),
            pool: Arc::clone(&self.inner),
        }
    }

    /// Buffers made so far (prefill plus misses).
    pub fn created(&self) -> usize {
        self.inner.created.load(Ordering::Relaxed)
    }

    /// Times `get` found the free list empty.
    pub fn misses(&self) -> usize {
        self.inner.misses.load(Ordering::Relaxed)
    }

    /// Idle buffers now on the free list.
    pub fn idle(&self) -> usize {
        self.inner.free.len()
    }
}

/// A buffer on loan from a [`Pool`]; returns itself to the pool when dropped.
pub struct Pooled<T> {
    value: Option<Box<T>>,
    pool: Arc<Inner<T>>,
}

impl<T> Deref for Pooled<T> {
    type Target = T;
    fn deref(&self) -> &T {
        // Invariant: `value` is only taken in `drop`.
        self.value
            .as_deref()
            .expect("pooled value present until drop")
    }
}

impl<T> DerefMut for Pooled<T> {
    fn deref_mut(&mut self) -> &mut T {
        self.value
            .as_deref_mut()
            .expect("pooled value present until drop")
    }
}

impl<T> Drop for Pooled<T> {
    fn drop(&mut self) {
        if let Some(mut v) = self.value.take() {
            if let Some(reset) = &self.pool.reset {
                reset(&mut v);
            }
            // A full free list means more buffers are out than the pool keeps: free this one.
            let _ = self.pool.free.push(v);
        }
    }
}

impl<T: std::fmt::Debug> std::fmt::Debug for Pooled<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        (**self).fmt(f)
    }
}

/// Buffers written by one producer and read by several consumers at once (the fused cloud,
/// read by every viewer's CGH stage and the preview): each is handed out as an `Arc<T>`, so
/// every consumer reads the same buffer and none gets a copy. The producer owns the ring and
/// refills only a buffer that no consumer holds any more (`Arc::get_mut` succeeds), so a
/// buffer never changes under a reader; when all are held it makes one more (counted), which
/// bounds the ring by the buffers ever in flight at once.
pub struct SharedPool<T> {
    ring: Vec<Arc<T>>,
    make: Factory<T>,
    created: Arc<AtomicUsize>,
}

impl<T: Send + Sync + 'static> SharedPool<T> {
    /// A ring pre-filled with `prefill` buffers, each made by `make`.
    pub fn new(prefill: usize, make: impl Fn() -> T + Send + Sync + 'static) -> Self {
        let ring = (0..prefill).map(|_| Arc::new(make())).collect();
        Self {
            ring,
            make: Box::new(make),
            created: Arc::new(AtomicUsize::new(prefill)),
        }
    }

    /// Fill a buffer no consumer holds with `write` (it gets what the buffer's previous use
    /// left: overwrite or clear it) and hand it out; every clone of the result reads it.
    pub fn fill(&mut self, write: impl FnOnce(&mut T)) -> Arc<T> {
        let free = self.ring.iter_mut().position(|a| Arc::get_mut(a).is_some());
        let i = match free {
            Some(i) => i,
            None => {
                self.created.fetch_add(1, Ordering::Relaxed);
                self.ring.push(Arc::new((self.make)()));
                self.ring.len() - 1
            }
        };
        // Invariant: the ring alone holds slot i (checked above, or just made), and only this
        // producer can clone it.
        let slot = &mut self.ring[i];
        write(Arc::get_mut(slot).expect("a shared buffer nobody else holds"));
        Arc::clone(slot)
    }

    /// A counter of the buffers made so far (prefill plus growth), readable from elsewhere.
    pub fn created_counter(&self) -> Arc<AtomicUsize> {
        Arc::clone(&self.created)
    }

    /// Buffers made so far.
    pub fn created(&self) -> usize {
        self.created.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_reused_and_bounded() {
        let pool = Pool::new(2, 1, || Vec::<u8>::with_capacity(16));
        let mut a = pool.get();
        a.push(1);
        drop(a);
        let b = pool.get();
        assert_eq!(&*b, &[1], "same buffer came back");
        assert_eq!(pool.created(), 1);
        let c = pool.get();
        assert_eq!(pool.misses(), 1);
        let d = pool.get();
        drop((b, c, d));
        assert_eq!(pool.idle(), 2, "free list holds at most its capacity");
        assert_eq!(pool.created(), 3);
    }

    #[test]
    fn shared_buffers_are_refilled_only_once_no_reader_holds_them() {
        let mut pool = SharedPool::new(1, Vec::<u32>::new);
        let a = pool.fill(|v| {
            v.clear();
            v.push(1)
        });
        let reader = Arc::clone(&a);
        drop(a);
        // The one buffer is still read: a second is made, the first left alone.
        let b = pool.fill(|v| {
            v.clear();
            v.push(2)
        });
        assert_eq!((&*reader, &*b), (&vec![1], &vec![2]));
        assert_eq!(pool.created(), 2);
        drop((reader, b));
        for n in 3..10 {
            let c = pool.fill(|v| {
                v.clear();
                v.push(n)
            });
            assert_eq!(*c, vec![n]);
        }
        assert_eq!(pool.created(), 2, "released buffers are reused");
    }
}
