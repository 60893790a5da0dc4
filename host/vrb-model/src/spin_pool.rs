//! A pool of helper threads that stay awake for a while between jobs.
//!
//! An int8 run hands its threads dozens of operators a few hundred
//! microseconds apart. A general pool (rayon) puts idle threads to sleep
//! and wakes each one per job, which costs about as much as a small
//! operator; here helpers spin for [`SPIN`] after their last share before
//! they park, so the operators of one run reach threads that are awake,
//! and a pool left alone (between runs) sleeps.
//!
//! The caller takes part: a pool of `n` threads is the caller and `n - 1`
//! helpers, each claiming the next unclaimed share until none is left.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicUsize, Ordering::SeqCst};
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use vrb_core::model::workers::{Job, Share};
use vrb_core::nn::NnError;

/// How long a helper spins after a job before it parks.
pub const SPIN: Duration = Duration::from_micros(500);

/// One posted job: the shares of one operator and what to run on them.
struct Task {
    shares: *mut Share<'static>,
    len: usize,
    job: *const Job<'static>,
    next: AtomicUsize,
    done: AtomicUsize,
    failed: AtomicBool,
}

impl Task {
    /// Claims and runs shares until none is left.
    ///
    /// # Safety
    /// `shares` and `job` are alive and `shares` is not touched elsewhere
    /// but through claims on `next`, until `done == len`.
    unsafe fn work(&self) {
        loop {
            let i = self.next.fetch_add(1, SeqCst);
            if i >= self.len {
                return;
            }
            // SAFETY: index `i` is claimed once (fetch_add), so this is the
            // only reference to share `i`; both pointers live until `done`
            // reaches `len`, which needs this share's increment below.
            let (share, job) = unsafe { (&mut *self.shares.add(i), &*self.job) };
            let ok = matches!(catch_unwind(AssertUnwindSafe(|| job(share))), Ok(Ok(())));
            if !ok {
                self.failed.store(true, SeqCst);
            }
            self.done.fetch_add(1, SeqCst);
        }
    }
}

/// What the caller and the helpers share.
struct Inner {
    /// The posted task, null between tasks.
    task: AtomicPtr<Task>,
    /// Bumped at every post (and at shutdown).
    epoch: AtomicUsize,
    /// Helpers between reading `task` and done with it.
    inside: AtomicUsize,
    /// Per helper: parked or about to park.
    sleeping: Vec<AtomicBool>,
    stop: AtomicBool,
}

/// The caller and `n - 1` helper threads.
pub struct SpinPool {
    inner: Arc<Inner>,
    helpers: Vec<(Thread, JoinHandle<()>)>,
}

impl SpinPool {
    /// A pool of `n >= 1` threads in all (the caller among them).
    pub fn new(n: usize) -> std::io::Result<Self> {
        let helpers = n.saturating_sub(1);
        let inner = Arc::new(Inner {
            task: AtomicPtr::new(std::ptr::null_mut()),
            epoch: AtomicUsize::new(0),
            inside: AtomicUsize::new(0),
            sleeping: (0..helpers).map(|_| AtomicBool::new(false)).collect(),
            stop: AtomicBool::new(false),
        });
        let mut pool = Self {
            inner,
            helpers: Vec::with_capacity(helpers),
        };
        for k in 0..helpers {
            let inner = Arc::clone(&pool.inner);
            let h = std::thread::Builder::new()
                .name(format!("vrb-int8-{}", k + 1))
                .spawn(move || helper(&inner, k, 0))?;
            pool.helpers.push((h.thread().clone(), h));
        }
        Ok(pool)
    }

    /// Threads in all, the caller's included.
    pub fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Runs `job` once on every share, the caller's thread included, and
    /// returns when all are done: `Err` if any failed (or panicked).
    pub fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError> {
        let task = Task {
            shares: shares.as_mut_ptr().cast(),
            len: shares.len(),
            // SAFETY: erases the lifetime only (same fat pointer); the task
            // is unpublished and every helper out of it before we return.
            job: unsafe { std::mem::transmute::<*const Job<'_>, *const Job<'static>>(job) },
            next: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            failed: AtomicBool::new(false),
        };
        let inner = &*self.inner;
        inner.task.store(&task as *const Task as *mut Task, SeqCst);
        inner.epoch.fetch_add(1, SeqCst);
        for (k, (thread, _)) in self.helpers.iter().enumerate() {
            if inner.sleeping[k].swap(false, SeqCst) {
                thread.unpark();
            }
        }
        // SAFETY: `shares` and `job` outlive this call, and the waits below
        // keep `task` alive until no helper can reach it.
        unsafe { task.work() };
        while task.done.load(SeqCst) < task.len {
            std::hint::spin_loop();
        }
        // Unpublish, then wait out helpers that read the pointer before.
        inner.task.store(std::ptr::null_mut(), SeqCst);
        while inner.inside.load(SeqCst) != 0 {
            std::hint::spin_loop();
        }
        if task.failed.load(SeqCst) {
            Err(NnError::Param)
        } else {
            Ok(())
        }
    }
}

impl Drop for SpinPool {
    fn drop(&mut self) {
        self.inner.stop.store(true, SeqCst);
        self.inner.epoch.fetch_add(1, SeqCst);
        for (thread, _) in &self.helpers {
            thread.unpark();
        }
        for (_, h) in self.helpers.drain(..) {
            let _ = h.join();
        }
    }
}

/// A helper's life: wait for an epoch after `seen` (spinning, then
/// parked), help. `seen` is the epoch when the pool was made, not when this
/// thread first runs: a thread scheduled late must still see the posts and
/// the shutdown that came before it ran (reading it here once hung `Drop`).
fn helper(inner: &Inner, k: usize, mut seen: usize) {
    loop {
        let mut idle_since = Instant::now();
        let mut spins = 0u32;
        while inner.epoch.load(SeqCst) == seen {
            std::hint::spin_loop();
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(256) && idle_since.elapsed() > SPIN {
                park(inner, k, seen);
                idle_since = Instant::now();
            }
        }
        seen = inner.epoch.load(SeqCst);
        if inner.stop.load(SeqCst) {
            return;
        }
        inner.inside.fetch_add(1, SeqCst);
        let task = inner.task.load(SeqCst);
        if !task.is_null() {
            // SAFETY: `task` was published and this helper is counted in
            // `inside`, so the caller keeps it alive until we leave.
            unsafe { (*task).work() };
        }
        inner.inside.fetch_sub(1, SeqCst);
    }
}

/// Parks helper `k` unless a new epoch came after `seen`.
fn park(inner: &Inner, k: usize, seen: usize) {
    inner.sleeping[k].store(true, SeqCst);
    if inner.epoch.load(SeqCst) == seen {
        std::thread::park();
    }
    inner.sleeping[k].store(false, SeqCst);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shares<'a>(out: &'a mut [u8], scratch: &'a mut [i32], rows: usize) -> Vec<Share<'a>> {
        let w = out.len() / rows;
        out.chunks_mut(w)
            .zip(scratch.chunks_mut(1))
            .enumerate()
            .map(|(i, (o, s))| Share {
                rows: i..i + 1,
                cols: None,
                out: o,
                scratch: s,
            })
            .collect()
    }

    #[test]
    fn every_share_runs_once_across_many_jobs() {
        let pool = SpinPool::new(3).unwrap();
        assert_eq!(pool.threads(), 3);
        for round in 0..2000u32 {
            let rows = 1 + (round as usize % 9);
            let (mut out, mut scratch) = (vec![0u8; rows * 4], vec![0i32; rows]);
            let mut s = shares(&mut out, &mut scratch, rows);
            let job = |s: &mut Share<'_>| {
                s.out.fill(s.rows.start as u8 + 1);
                s.scratch[0] += 1;
                Ok(())
            };
            pool.run(&mut s, &job).unwrap();
            drop(s);
            let want: Vec<u8> = (0..rows).flat_map(|i| [i as u8 + 1; 4]).collect();
            assert_eq!(out, want, "round {round}");
            assert!(
                scratch.iter().all(|&c| c == 1),
                "round {round}: {scratch:?}"
            );
            if round % 500 == 0 {
                // Long enough for the helpers to park: they must wake.
                std::thread::sleep(SPIN * 3);
            }
        }
    }

    #[test]
    fn a_failing_or_panicking_share_is_an_error_not_a_hang() {
        let pool = SpinPool::new(2).unwrap();
        let (mut out, mut scratch) = (vec![0u8; 8], vec![0i32; 8]);
        let mut s = shares(&mut out, &mut scratch, 8);
        let fail = |s: &mut Share<'_>| match s.rows.start {
            3 => Err(NnError::Shape),
            _ => Ok(()),
        };
        assert_eq!(pool.run(&mut s, &fail), Err(NnError::Param));
        let boom = |s: &mut Share<'_>| {
            assert_ne!(s.rows.start, 5, "a kernel bug");
            Ok(())
        };
        assert_eq!(pool.run(&mut s, &boom), Err(NnError::Param));
        assert_eq!(pool.run(&mut s, &|_| Ok(())), Ok(()));
    }

    #[test]
    fn a_helper_that_starts_after_shutdown_returns() {
        let inner = Arc::new(Inner {
            task: AtomicPtr::new(std::ptr::null_mut()),
            epoch: AtomicUsize::new(0),
            inside: AtomicUsize::new(0),
            sleeping: vec![AtomicBool::new(false)],
            stop: AtomicBool::new(false),
        });
        // What Drop does before the helper thread is first scheduled.
        inner.stop.store(true, SeqCst);
        inner.epoch.fetch_add(1, SeqCst);
        let (tx, rx) = std::sync::mpsc::channel();
        let i = Arc::clone(&inner);
        std::thread::spawn(move || {
            helper(&i, 0, 0);
            tx.send(()).unwrap();
        });
        let waited = rx.recv_timeout(Duration::from_secs(20));
        assert!(
            waited.is_ok(),
            "the helper waits for a post that came before it ran"
        );
    }

    #[test]
    fn pools_dropped_at_once_shut_down() {
        for _ in 0..200 {
            drop(SpinPool::new(4).unwrap());
        }
    }

    #[test]
    fn a_pool_of_one_is_the_caller_alone() {
        let pool = SpinPool::new(1).unwrap();
        let caller = std::thread::current().id();
        let (mut out, mut scratch) = (vec![0u8; 4], vec![0i32; 4]);
        let mut s = shares(&mut out, &mut scratch, 4);
        let job = |_: &mut Share<'_>| {
            assert_eq!(std::thread::current().id(), caller);
            Ok(())
        };
        pool.run(&mut s, &job).unwrap();
    }
}
