//! A persistent pool of worker threads on crossbeam channels.
//!
//! Threads start once and live until the pool is dropped. Each call hands the workers a
//! closure and a job count; workers pull job indices from one atomic counter (the only
//! shared mutable state), so fast workers take more tiles. A panicking job is caught and
//! reported as an error for that call; the call always returns, never hangs.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;

use crossbeam::channel::{Sender, bounded, unbounded};

type Task = Box<dyn FnOnce() + Send + 'static>;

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

/// Worker threads that live across frames.
pub struct WorkerPool {
    senders: Vec<Sender<Task>>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerPool")
            .field("workers", &self.threads.len())
            .finish()
    }
}

impl WorkerPool {
    /// Starts `workers` threads.
    ///
    /// # Errors
    /// [`PoolError::NoWorkers`] for zero, [`PoolError::WorkerLost`] if a thread cannot start.
    pub fn new(workers: usize) -> Result<WorkerPool, PoolError> {
        if workers == 0 {
            return Err(PoolError::NoWorkers);
        }
        let mut senders = Vec::with_capacity(workers);
        let mut threads = Vec::with_capacity(workers);
        for i in 0..workers {
            let (tx, rx) = unbounded::<Task>();
            let handle = std::thread::Builder::new()
                .name(format!("quadray-worker-{i}"))
                .spawn(move || {
                    while let Ok(task) = rx.recv() {
                        task();
                    }
                })
                .map_err(|_| PoolError::WorkerLost)?;
            senders.push(tx);
            threads.push(handle);
        }
        Ok(WorkerPool { senders, threads })
    }

    /// Number of workers.
    pub fn workers(&self) -> usize {
        self.threads.len()
    }

    /// Runs `f(i)` for every `i` in `0..jobs` on the workers and returns the results in
    /// order. Blocks until every worker is done with this call.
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
        let mut lost = sent == 0;
        for _ in 0..sent {
            if done_rx.recv().is_err() {
                lost = true;
                break;
            }
        }
        if lost {
            // Finish the remaining jobs here so nothing borrowed outlives the call.
            body();
            return Err(PoolError::WorkerLost);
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
    fn zero_workers_is_refused() {
        assert_eq!(WorkerPool::new(0).err(), Some(PoolError::NoWorkers));
    }
}
