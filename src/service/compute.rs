//! The compute pool: CPU-heavy requests (path planning, batches, world construction, large
//! geometry) run here, never on the runtime threads that carry the Teleoperate streams.
//!
//! A few dedicated threads take jobs from one bounded queue. On Linux they run under
//! `SCHED_IDLE` (or, configured so, at nice 19), so the kernel gives the runtime threads the
//! core whenever they want it: a stream's command preempts a planning job at once instead of
//! waiting for its time slice. Measured beside 16 × 1 kHz streams and two 100 000-waypoint
//! PlanPaths on two cores, the streams' p99 was 1.5–1.8 ms under `SCHED_IDLE` and 2.9–3.2 ms at
//! nice 19 (0.9–1.1 ms without the PlanPaths). A request that finds the queue full is refused at once with
//! `RESOURCE_EXHAUSTED` and a retry hint; one whose caller goes away (cancellation, deadline)
//! has its [`Cancel`] cancelled, which the planning and batch loops check cooperatively.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;

use tokio::sync::oneshot;

use super::error::Error;
use crate::cancel::Cancel;

type Job = Box<dyn FnOnce() + Send + 'static>;

/// Waiting jobs with their tokens (a job whose caller has gone stops counting at once).
#[derive(Default)]
struct Queue {
    jobs: VecDeque<(Cancel, Job)>,
    closed: bool,
}

/// The pool's shared state.
struct Inner {
    queue: Mutex<Queue>,
    ready: Condvar,
    /// Jobs waiting (not yet running) at most, beyond one per thread.
    max_queued: usize,
    /// Jobs running now.
    running: AtomicUsize,
    threads: usize,
    /// Running mean of job durations, microseconds (for the retry hint).
    mean_us: AtomicU64,
}

/// A bounded pool of low-priority compute threads with admission control.
pub(crate) struct ComputePool {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for ComputePool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ComputePool")
            .field("threads", &self.inner.threads)
            .field("max_queued", &self.inner.max_queued)
            .finish_non_exhaustive()
    }
}

/// Cancels its token when dropped: the handler future that waits for a job is dropped when the
/// caller cancels or its deadline passes, and that must stop the job.
struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

impl ComputePool {
    /// `threads` compute threads (≥ 1) and a queue of at most `max_queued` waiting jobs; `idle`:
    /// see [`lower_priority`].
    pub(crate) fn new(threads: usize, max_queued: usize, idle: bool) -> Self {
        let inner = Arc::new(Inner {
            queue: Mutex::new(Queue::default()),
            ready: Condvar::new(),
            max_queued,
            running: AtomicUsize::new(0),
            threads: threads.max(1),
            mean_us: AtomicU64::new(100_000),
        });
        for i in 0..inner.threads {
            let inner = inner.clone();
            let spawned = std::thread::Builder::new()
                .name(format!("elbowroom-compute-{i}"))
                .spawn(move || worker(&inner, idle));
            if let Err(e) = spawned {
                tracing::error!(error = %e, "cannot start a compute thread");
            }
        }
        ComputePool { inner }
    }

    /// Runs `work` on the pool and waits for it without blocking the runtime. `work` gets a
    /// token that is cancelled when `cancel` is, when this future is dropped (the caller went
    /// away) or when `cancel`'s deadline passes; work that notices returns early.
    ///
    /// # Errors
    /// [`Error::Busy`] when the queue is full (nothing was run), [`Error::Internal`] when the
    /// job panicked, [`Error::Unavailable`] when the pool has shut down, or the job's own error.
    pub(crate) async fn run<T, F>(&self, cancel: Cancel, work: F) -> Result<T, Error>
    where
        T: Send + 'static,
        F: FnOnce(&Cancel) -> Result<T, Error> + Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        let token = cancel.clone();
        let inner = self.inner.clone();
        let job: Job = Box::new(move || {
            // The running count drops before the answer leaves, so a caller that has its
            // answer never finds its own job still counted.
            let done = || inner.running.fetch_sub(1, Ordering::AcqRel);
            if token.is_cancelled() {
                done();
                return; // the caller is gone or its deadline passed: nothing to do
            }
            let began = Instant::now();
            let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(&token)))
                .unwrap_or_else(|_| {
                    Err(Error::Internal(
                        "the computation failed; the request was not completed".into(),
                    ))
                });
            let us = began.elapsed().as_micros().min(u128::from(u64::MAX)) as u64;
            if let Some(d) = token.deadline().filter(|_| token.is_cancelled()) {
                // How promptly the cooperative checks stopped the work (negative: it stopped
                // for another reason before its deadline).
                let now = Instant::now();
                let overrun_ms = if now >= d {
                    (now - d).as_secs_f64() * 1e3
                } else {
                    -(d - now).as_secs_f64() * 1e3
                };
                tracing::info!(ran_ms = us / 1000, overrun_ms, "computation stopped");
            }
            let old = inner.mean_us.load(Ordering::Relaxed);
            inner
                .mean_us
                .store(old - old / 8 + us / 8, Ordering::Relaxed);
            done();
            let _ = tx.send(out);
        });
        {
            let mut q = self.inner.queue.lock().unwrap_or_else(|p| p.into_inner());
            if q.closed {
                return Err(Error::Unavailable {
                    reason: "server shutting down: no new computations are started".into(),
                    retry_after_ms: None,
                });
            }
            // Admitted while every thread has a job and at most `max_queued` wait behind them.
            q.jobs.retain(|(c, _)| !c.is_cancelled());
            let busy = q.jobs.len() + self.inner.running.load(Ordering::Acquire);
            if busy >= self.inner.threads + self.inner.max_queued {
                return Err(Error::Busy {
                    queued: q.jobs.len(),
                    max: self.inner.max_queued,
                    retry_after_ms: self.retry_hint_ms(q.jobs.len()),
                });
            }
            q.jobs.push_back((cancel.clone(), job));
        }
        self.inner.ready.notify_one();
        let _guard = CancelOnDrop(cancel.clone());
        match rx.await {
            Ok(r) => r,
            // The job was skipped (cancelled before it started) or the pool closed.
            Err(_) if cancel.is_cancelled() => Err(Error::DeadlineExceeded { elapsed_ms: 0 }),
            Err(_) => Err(Error::Unavailable {
                reason: "server shutting down: the computation was not run".into(),
                retry_after_ms: None,
            }),
        }
    }

    /// Milliseconds after which a refused request could expect a free place: the waiting jobs
    /// at the recent mean duration, shared by the threads (at least 50 ms, at most 60 s).
    fn retry_hint_ms(&self, queued: usize) -> u64 {
        let mean_ms = self.inner.mean_us.load(Ordering::Relaxed) / 1000;
        (mean_ms * (queued as u64 + 1) / self.inner.threads as u64).clamp(50, 60_000)
    }

    /// Jobs running or waiting now.
    pub(crate) fn busy(&self) -> usize {
        let q = self.inner.queue.lock().unwrap_or_else(|p| p.into_inner());
        q.jobs.len() + self.inner.running.load(Ordering::Acquire)
    }

    /// Stops taking jobs: waiting ones are dropped (their callers get `UNAVAILABLE`), running
    /// ones finish or notice their cancellation.
    pub(crate) fn close(&self) {
        let dropped = {
            let mut q = self.inner.queue.lock().unwrap_or_else(|p| p.into_inner());
            q.closed = true;
            std::mem::take(&mut q.jobs)
        };
        drop(dropped);
        self.inner.ready.notify_all();
    }
}

impl Drop for ComputePool {
    fn drop(&mut self) {
        self.close();
    }
}

fn worker(inner: &Inner, idle: bool) {
    lower_priority(idle);
    loop {
        let job = {
            let mut q = inner.queue.lock().unwrap_or_else(|p| p.into_inner());
            loop {
                if let Some((_, j)) = q.jobs.pop_front() {
                    // Counted under the lock, so admission never sees the job in neither place.
                    inner.running.fetch_add(1, Ordering::AcqRel);
                    break j;
                }
                if q.closed {
                    return;
                }
                q = inner.ready.wait(q).unwrap_or_else(|p| p.into_inner());
            }
        };
        job();
    }
}

/// Lowers the calling thread's priority (Linux only; elsewhere the threads keep the default
/// priority and only the pool's size bounds them): nice 19, the lowest of the normal
/// scheduling class, and with `idle` the `SCHED_IDLE` policy on top. Under `SCHED_IDLE` the
/// thread runs only on CPU time no normal thread wants, so a runtime thread that wakes for a
/// stream's command takes the core at once; at nice 19 it still gets a small share of a machine
/// other work keeps busy, where `SCHED_IDLE` would wait (a caller's deadline then ends the
/// request). A refused policy change leaves nice 19.
fn lower_priority(idle: bool) {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid, setpriority and sched_setscheduler only change the calling thread's own
    // priority; `param` outlives the call; none touches other Rust-visible memory.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid, 19);
        if idle {
            let param = libc::sched_param { sched_priority: 0 };
            let _ = libc::sched_setscheduler(tid as libc::pid_t, libc::SCHED_IDLE, &param);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = idle;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// The policy a pool's jobs run under, as the kernel reports it for the job's thread.
    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn jobs_run_under_the_configured_policy() {
        for (idle, want) in [(true, libc::SCHED_IDLE), (false, libc::SCHED_OTHER)] {
            let pool = ComputePool::new(1, 1, idle);
            // SAFETY: sched_getscheduler and getpriority only read the calling thread's own
            // scheduling state.
            let (policy, nice) = pool
                .run(Cancel::new(), |_| unsafe {
                    let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
                    Ok((
                        libc::sched_getscheduler(tid as libc::pid_t),
                        libc::getpriority(libc::PRIO_PROCESS, tid),
                    ))
                })
                .await
                .unwrap();
            assert_eq!(policy, want, "idle = {idle}");
            assert_eq!(nice, 19, "idle = {idle}");
        }
    }

    #[tokio::test]
    async fn runs_jobs_refuses_past_the_queue_and_cancels_on_drop() {
        let pool = Arc::new(ComputePool::new(1, 1, true));
        assert_eq!(pool.busy(), 0);
        assert_eq!(pool.run(Cancel::new(), |_| Ok(41 + 1)).await, Ok(42));
        // Occupy the one thread until told, then fill the one queue place.
        let (go, wait) = std::sync::mpsc::channel::<()>();
        let p = pool.clone();
        let blocker = tokio::spawn(async move {
            p.run(Cancel::new(), move |_| {
                let _ = wait.recv();
                Ok(())
            })
            .await
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let seen = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let seen2 = seen.clone();
        let queued = pool.run(Cancel::new(), move |c| {
            seen2.store(!c.is_cancelled(), Ordering::SeqCst);
            Ok(())
        });
        let mut queued = Box::pin(queued);
        // Polling once enqueues it.
        assert!(
            tokio::time::timeout(Duration::from_millis(20), &mut queued)
                .await
                .is_err()
        );
        let refused = pool.run(Cancel::new(), |_| Ok(())).await;
        assert!(
            matches!(refused, Err(Error::Busy { max: 1, .. })),
            "{refused:?}"
        );
        drop(queued); // the caller goes away: the job is skipped when its turn comes
        go.send(()).unwrap();
        assert_eq!(blocker.await.unwrap(), Ok(()));
        assert_eq!(pool.run(Cancel::new(), |_| Ok(7)).await, Ok(7));
        assert!(!seen.load(Ordering::SeqCst));
        let panicked = pool.run::<(), _>(Cancel::new(), |_| panic!("boom")).await;
        assert!(matches!(panicked, Err(Error::Internal(_))), "{panicked:?}");
        pool.close();
        assert!(matches!(
            pool.run(Cancel::new(), |_| Ok(())).await,
            Err(Error::Unavailable { .. })
        ));
    }
}
