//! A persistent pool of worker threads on crossbeam channels.
//!
//! A pool of `n` workers is the calling thread and `n - 1` helper threads, which start once
//! and live until the pool is dropped. Each call hands the helpers a closure and a job
//! count and works on the same jobs itself; all pull job indices from one atomic counter
//! (the only shared mutable state), so fast workers take more tiles. A panicking job is
//! caught and reported as an error for that call; the call always returns, never hangs.
//!
//! Why the caller works and helpers spin before they sleep: on this project's 2-vCPU test
//! host, parked workers began a call's jobs 0.1-0.6 ms after it started, 5-21% of a
//! 2-3 ms pass of a small scene at two threads (timers around `map`'s jobs).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender, TryRecvError, bounded, unbounded};

type Task = Box<dyn FnOnce() + Send + 'static>;

/// How long an idle thread polls its channel before it parks: longer than the gap between
/// a frame's passes, short enough that an idle pool frees its cores within a millisecond.
const SPIN: Duration = Duration::from_micros(500);

/// The next message on `rx`, polled for up to [`SPIN`] before blocking; `None` once every
/// sender is gone.
fn recv_soon<T>(rx: &Receiver<T>) -> Option<T> {
    let deadline = Instant::now() + SPIN;
    loop {
        match rx.try_recv() {
            Ok(t) => return Some(t),
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) if Instant::now() < deadline => std::hint::spin_loop(),
            Err(TryRecvError::Empty) => return rx.recv().ok(),
        }
    }
}

/// Why a parallel call failed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PoolError {
    /// A job panicked; its message, if it had one.
    JobPanicked(String),
    /// A worker thread is gone (the pool is shutting down or a thread could not start).
    WorkerLost,
    /// A pool of zero workers was asked for.
    NoWorkers,
}

impl std::fmt::Display for PoolError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PoolError::JobPanicked(m) => write!(f, "a render job panicked: {m}"),
            PoolError::WorkerLost => write!(f, "a worker thread is gone"),
            PoolError::NoWorkers => write!(f, "a worker pool needs at least one worker"),
        }
    }
}
impl std::error::Error for PoolError {}

/// Worker threads that live across frames: the caller of [`WorkerPool::map`] and
/// `workers - 1` helpers.
pub struct WorkerPool {
    senders: Vec<Sender<Task>>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerPool")
            .field("workers", &self.workers())
            .finish()
    }
}

impl WorkerPool {
    /// A pool of `workers` workers: starts `workers - 1` helper threads.
    ///
    /// # Errors
    /// [`PoolError::NoWorkers`] for zero, [`PoolError::WorkerLost`] if a thread cannot start.
    pub fn new(workers: usize) -> Result<WorkerPool, PoolError> {
        if workers == 0 {
            return Err(PoolError::NoWorkers);
        }
        let helpers = workers - 1;
        let mut senders = Vec::with_capacity(helpers);
        let mut threads = Vec::with_capacity(helpers);
        for i in 1..workers {
            let (tx, rx) = unbounded::<Task>();
            let handle = std::thread::Builder::new()
                .name(format!("quadray-worker-{i}"))
                .spawn(move || {
                    while let Some(task) = recv_soon(&rx) {
                        task();
                    }
                })
                .map_err(|_| PoolError::WorkerLost)?;
            senders.push(tx);
            threads.push(handle);
        }
        Ok(WorkerPool { senders, threads })
    }

    /// Number of workers, the calling thread included.
    pub fn workers(&self) -> usize {
        self.threads.len() + 1
    }

    /// Runs `f(i)` for every `i` in `0..jobs` on the calling thread and the helpers and
    /// returns the results in order. Returns once every helper is done with this call.
    ///
    /// # Errors
    /// [`PoolError::JobPanicked`] if any job panicked (the other jobs still finish).
    pub fn map<R, F>(&self, jobs: usize, f: F) -> Result<Vec<R>, PoolError>
    where
        R: Send,
        F: Fn(usize) -> R + Sync,
    {
        let results: Vec<Mutex<Option<R>>> = (0..jobs).map(|_| Mutex::new(None)).collect();
        let next = AtomicUsize::new(0);
        let panicked = AtomicBool::new(false);
        let message: Mutex<String> = Mutex::new(String::new());
        let body = || loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= jobs {
                break;
            }
            match catch_unwind(AssertUnwindSafe(|| f(i))) {
                Ok(r) => {
                    if let Ok(mut slot) = results[i].lock() {
                        *slot = Some(r);
                    }
                }
                Err(p) => {
                    panicked.store(true, Ordering::Relaxed);
                    let m = p
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| p.downcast_ref::<String>().cloned());
                    if let Ok(mut msg) = message.lock() {
                        *msg = m.unwrap_or_else(|| "unknown panic".into());
                    }
                }
            }
        };
        let body_ref: &(dyn Fn() + Sync) = &body;
        // SAFETY: the borrowed closure is only used by tasks that finish before this
        // function returns: we wait below for one completion message per task sent, and a
        // task that is dropped unrun drops its sender, which ends the wait with an error,
        // after which no task can still run `body` (its channel is the only way in).
        let body_static: &'static (dyn Fn() + Sync) = unsafe { std::mem::transmute(body_ref) };
        let (done_tx, done_rx) = bounded::<()>(self.senders.len());
        let mut sent = 0;
        for s in &self.senders {
            let done = done_tx.clone();
            let task: Task = Box::new(move || {
                body_static();
                let _ = done.send(());
            });
            if s.send(task).is_ok() {
                sent += 1;
            }
        }
        drop(done_tx);
        // The caller is a worker too: its share returns once the counter runs out, and then
        // at most one job per helper is left.
        body();
        for _ in 0..sent {
            if recv_soon(&done_rx).is_none() {
                // Every task has finished or was dropped unrun (all the senders are gone),
                // so nothing still borrows `body`; its jobs all ran, here or on a helper.
                return Err(PoolError::WorkerLost);
            }
        }
        if panicked.load(Ordering::Relaxed) {
            return Err(PoolError::JobPanicked(
                message.into_inner().unwrap_or_default(),
            ));
        }
        results
            .into_iter()
            .map(|m| m.into_inner().ok().flatten())
            .collect::<Option<Vec<R>>>()
            .ok_or(PoolError::WorkerLost)
    }
}

impl Drop for WorkerPool {
    fn drop(&mut self) {
        self.senders.clear();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_returns_results_in_order() {
        let pool = WorkerPool::new(2).unwrap();
        let v = pool.map(100, |i| i * i).unwrap();
        assert_eq!(v, (0..100).map(|i| i * i).collect::<Vec<_>>());
    }

    #[test]
    fn a_panicking_job_is_an_error_and_the_pool_keeps_working() {
        let pool = WorkerPool::new(2).unwrap();
        let r = pool.map(50, |i| {
            if i == 17 {
                panic!("tile 17 failed");
            }
            i
        });
        assert_eq!(r, Err(PoolError::JobPanicked("tile 17 failed".into())));
        assert_eq!(pool.map(3, |i| i + 1).unwrap(), vec![1, 2, 3]);
    }

    #[test]
    fn one_worker_is_the_calling_thread() {
        let pool = WorkerPool::new(1).unwrap();
        let me = std::thread::current().id();
        let ids = pool.map(20, |_| std::thread::current().id()).unwrap();
        assert!(ids.iter().all(|&id| id == me));
        assert_eq!(pool.workers(), 1);
    }

    #[test]
    fn the_caller_and_the_helper_share_the_jobs() {
        let pool = WorkerPool::new(2).unwrap();
        let me = std::thread::current().id();
        // Jobs long enough that the helper, even woken from sleep, takes some of them.
        let ids = pool
            .map(40, |_| {
                std::thread::sleep(Duration::from_millis(2));
                std::thread::current().id()
            })
            .unwrap();
        let mine = ids.iter().filter(|&&id| id == me).count();
        assert!(mine > 0 && mine < ids.len(), "caller ran {mine} of 40 jobs");
        assert_eq!(pool.workers(), 2);
    }

    #[test]
    fn two_callers_can_share_one_pool() {
        let pool = WorkerPool::new(2).unwrap();
        std::thread::scope(|s| {
            let a = s.spawn(|| pool.map(500, |i| i * 2).unwrap());
            let b = s.spawn(|| pool.map(300, |i| i + 7).unwrap());
            assert_eq!(
                a.join().unwrap(),
                (0..500).map(|i| i * 2).collect::<Vec<_>>()
            );
            assert_eq!(
                b.join().unwrap(),
                (0..300).map(|i| i + 7).collect::<Vec<_>>()
            );
        });
    }

    #[test]
    fn zero_workers_is_refused() {
        assert_eq!(WorkerPool::new(0).err(), Some(PoolError::NoWorkers));
    }
}
