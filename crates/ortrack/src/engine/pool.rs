//! [`Workers`]: the engine's fork-join pool, built for about a hundred short
//! parallel regions per frame.
//!
//! # Why not rayon here
//!
//! An ORTrack-DeiT frame is ~110 parallel regions of 20-500 us each (every GEMM,
//! attention, the head's phases). Under rayon, the idle worker goes to sleep on a
//! futex between regions and is woken for the next one; `perf` on 2 threads put ~5%
//! of all samples in the kernel's scheduler (`finish_task_switch`, `sched_yield`,
//! futex wake-ups) and rayon's injector allocates a queue block every 63 jobs. Here
//! the workers spin (with `spin_loop`) while a forward pass is running ("hot") and
//! park only between passes (a wait of more than ~1 ms inside a pass yields the
//! core between polls, for oversubscribed machines), a job is a borrowed closure
//! published through one atomic epoch, and tasks are handed out by an atomic
//! counter. Nothing allocates
//! after construction. Rayon remains the crate's pool for coarse work (benchmark
//! sequences, data loading).

use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// Spins of an idle worker outside a hot period before it parks (~50-100 us).
const COLD_SPINS: u32 = 1 << 14;
/// Spins of the caller waiting for workers before it starts yielding its core
/// (a worker may have been preempted on a busy machine).
const WAIT_SPINS: u32 = 1 << 12;

/// A job as the workers see it: `f(task, worker)`, lifetime erased (see `run`).
type Job = *const (dyn Fn(usize, usize) + Sync);

struct Shared {
    job: UnsafeCell<Option<Job>>,
    tasks: AtomicUsize,
    next: AtomicUsize,
    epoch: AtomicUsize,
    finished: AtomicUsize,
    panicked: AtomicBool,
    hot: AtomicBool,
    stop: AtomicBool,
}

// SAFETY: `job` is written only by the thread calling `run` while no worker reads it
// (all have checked in for the previous epoch), and published by the Release store
// of `epoch`; workers read it after an Acquire load of a new epoch.
unsafe impl Sync for Shared {}
// SAFETY: as above; the raw pointer inside is only dereferenced under that protocol.
unsafe impl Send for Shared {}

/// A pool of `threads - 1` spinning worker threads plus the calling thread.
///
/// `Workers` is `Send` but not `Sync`: [`Workers::run`] publishes its job through
/// one unsynchronised slot, which is sound only while a single thread calls `run`
/// at a time. Not being `Sync`, a pool cannot be shared between threads, nor
/// captured by a job (jobs must be `Sync`), so `run` is never re-entered.
pub(crate) struct Workers {
    threads: usize,
    shared: Arc<Shared>,
    handles: Vec<JoinHandle<()>>,
    /// `Cell` is `Send + !Sync`: opts the pool out of `Sync`.
    _not_sync: PhantomData<Cell<()>>,
}

impl std::fmt::Debug for Workers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Workers({})", self.threads)
    }
}

impl Workers {
    /// A pool running jobs on `threads` threads (the caller and `threads - 1`
    /// workers named `ortrack-engine-N`); `threads <= 1` runs everything inline.
    pub(crate) fn new(threads: usize) -> std::io::Result<Self> {
        let threads = threads.max(1);
        let shared = Arc::new(Shared {
            job: UnsafeCell::new(None),
            tasks: AtomicUsize::new(0),
            next: AtomicUsize::new(0),
            epoch: AtomicUsize::new(0),
            finished: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            hot: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        });
        let mut handles = Vec::with_capacity(threads - 1);
        for w in 1..threads {
            let sh = Arc::clone(&shared);
            let h = std::thread::Builder::new()
                .name(format!("ortrack-engine-{w}"))
                .spawn(move || worker(&sh, w));
            match h {
                Ok(h) => handles.push(h),
                Err(e) => {
                    // Stop the ones already started before reporting.
                    shared.stop.store(true, Ordering::Release);
                    for h in &handles {
                        h.thread().unpark();
                    }
                    return Err(e);
                }
            }
        }
        Ok(Self {
            threads,
            shared,
            handles,
            _not_sync: PhantomData,
        })
    }

    /// Number of threads jobs run on.
    pub(crate) fn threads(&self) -> usize {
        self.threads
    }

    /// Keeps the workers spinning between jobs (`true`, for the span of a forward
    /// pass) or lets them park when idle (`false`).
    pub(crate) fn set_hot(&self, hot: bool) {
        self.shared.hot.store(hot, Ordering::Relaxed);
    }

    /// Runs `f(task, worker)` for every `task in 0..tasks`, spread over the threads
    /// (`worker < threads` identifies the thread, for per-thread scratch), and
    /// returns when all are done. A panic in a task is re-raised here.
    pub(crate) fn run<F: Fn(usize, usize) + Sync>(&self, tasks: usize, f: F) {
        if self.threads <= 1 || tasks <= 1 {
            (0..tasks).for_each(|i| f(i, 0));
            return;
        }
        let sh = &*self.shared;
        let dynf: &(dyn Fn(usize, usize) + Sync) = &f;
        // SAFETY: lifetime erasure only; this function does not return before every
        // worker has checked in as finished with this job (below), so no worker
        // uses the pointer after `f` is dropped.
        let job: Job = unsafe {
            std::mem::transmute::<
                &(dyn Fn(usize, usize) + Sync),
                &'static (dyn Fn(usize, usize) + Sync),
            >(dynf)
        };
        // SAFETY: every worker finished the previous job (we waited for it), so no
        // worker reads `job` now, and no other thread is in `run` (`Workers` is not
        // `Sync`, so only its owner's thread can call it).
        unsafe { *sh.job.get() = Some(job) };
        sh.tasks.store(tasks, Ordering::Relaxed);
        sh.next.store(0, Ordering::Relaxed);
        sh.finished.store(0, Ordering::Relaxed);
        sh.epoch.fetch_add(1, Ordering::Release);
        for h in &self.handles {
            h.thread().unpark();
        }
        let mine = catch_unwind(AssertUnwindSafe(|| run_tasks(sh, dynf, 0)));
        let others = self.handles.len();
        let mut spins = 0u32;
        while sh.finished.load(Ordering::Acquire) < others {
            if spins < WAIT_SPINS {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        let worker_panicked = sh.panicked.swap(false, Ordering::Relaxed);
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
        if worker_panicked {
            panic!("an engine worker thread panicked in a parallel task");
        }
    }
}

fn run_tasks(sh: &Shared, f: &(dyn Fn(usize, usize) + Sync), worker: usize) {
    let n = sh.tasks.load(Ordering::Relaxed);
    loop {
        let i = sh.next.fetch_add(1, Ordering::Relaxed);
        if i >= n {
            break;
        }
        f(i, worker);
    }
}

fn worker(sh: &Shared, w: usize) {
    let mut seen = 0usize;
    loop {
        let mut spins = 0u32;
        loop {
            let e = sh.epoch.load(Ordering::Acquire);
            if e != seen {
                seen = e;
                break;
            }
            if sh.stop.load(Ordering::Acquire) {
                return;
            }
            if spins < COLD_SPINS {
                spins += 1;
                std::hint::spin_loop();
            } else if sh.hot.load(Ordering::Relaxed) {
                // A long wait inside a pass (the caller is doing serial work, or was
                // preempted on a busy machine): keep polling, but give the core away
                // between polls so an oversubscribed machine does not lose it to us.
                std::thread::yield_now();
            } else {
                // Woken by `run` (unpark) or `drop`; spurious wake-ups re-check.
                std::thread::park();
            }
        }
        // SAFETY: the Acquire load of the new epoch saw the job `run` stored before
        // its Release increment; `run` keeps it alive until we report finished.
        let f = unsafe { (*sh.job.get()).map(|j| &*j) };
        if let Some(f) = f {
            if catch_unwind(AssertUnwindSafe(|| run_tasks(sh, f, w))).is_err() {
                sh.panicked.store(true, Ordering::Relaxed);
            }
        }
        sh.finished.fetch_add(1, Ordering::Release);
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        for h in &self.handles {
            h.thread().unpark();
        }
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_every_task_once_with_worker_indices_in_range() {
        for threads in [1, 2, 3] {
            let pool = Workers::new(threads).unwrap();
            for round in 0..200 {
                let n = round % 17;
                let hits: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                pool.set_hot(round % 3 != 0);
                pool.run(n, |i, w| {
                    assert!(w < threads);
                    hits[i].fetch_add(1, Ordering::Relaxed);
                });
                assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
            }
            pool.set_hot(false);
        }
    }

    #[test]
    fn a_panicking_task_is_reported_and_the_pool_keeps_working() {
        let pool = Workers::new(2).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| {
            pool.run(64, |i, _| {
                if i == 40 {
                    panic!("task 40");
                }
            })
        }));
        assert!(r.is_err());
        let sum = AtomicUsize::new(0);
        pool.run(10, |i, _| {
            sum.fetch_add(i, Ordering::Relaxed);
        });
        assert_eq!(sum.load(Ordering::Relaxed), 45);
    }
}
