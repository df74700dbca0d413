//! Every thread the tool uses: the bounded, ordered executor of the build, ordered pool
//! maps (planning, shard checks), parallel start-up and background work. It knows nothing of
//! what a task does, so results come back in input order and output never depends on the
//! thread count.

use crate::error::Result;

/// Runs `tasks` on `workers` (one thread each, owning its state, e.g. its own ONNX sessions)
/// and hands results to `sink` strictly in task order. At most `window` tasks are in flight
/// or waiting to be written, so memory is bounded by the window, not by the task count.
/// The first error from `sink` stops the run; workers finish their current task and exit.
/// Returns the workers' states (e.g. their timings) when every task was written.
pub fn ordered<T, R, W>(
    tasks: Vec<T>,
    workers: Vec<W>,
    window: usize,
    work: impl Fn(&mut W, T) -> R + Sync,
    mut sink: impl FnMut(usize, R) -> Result<()>,
) -> Result<Vec<W>>
where
    T: Send,
    R: Send,
    W: Send,
{
    use std::collections::BTreeMap;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{mpsc, Condvar, Mutex};

    let n = tasks.len();
    let window = window.max(1);
    let stop = AtomicBool::new(false);
    // Number of results the sink has consumed; the feeder stays within `window` of it.
    let written = (Mutex::new(0usize), Condvar::new());
    let (task_tx, task_rx) = mpsc::sync_channel::<(usize, T)>(workers.len().max(1));
    let task_rx = Mutex::new(task_rx);
    let (res_tx, res_rx) = mpsc::channel::<(usize, R)>();
    std::thread::scope(|scope| {
        let (stop, written, task_rx, work) = (&stop, &written, &task_rx, &work);
        scope.spawn(move || {
            for (i, t) in tasks.into_iter().enumerate() {
                let (lock, cv) = written;
                let mut w = lock.lock().unwrap_or_else(|e| e.into_inner());
                while i >= *w + window && !stop.load(Ordering::Relaxed) {
                    w = cv.wait(w).unwrap_or_else(|e| e.into_inner());
                }
                drop(w);
                if stop.load(Ordering::Relaxed) || task_tx.send((i, t)).is_err() {
                    break;
                }
            }
        });
        let mut handles = Vec::new();
        for mut state in workers {
            let res_tx = res_tx.clone();
            handles.push(scope.spawn(move || {
                loop {
                    let next = task_rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                    let Ok((i, t)) = next else { break };
                    // After a stop keep draining (without working) so a feeder blocked on a
                    // full channel can finish and close it.
                    if stop.load(Ordering::Relaxed) {
                        continue;
                    }
                    let r = work(&mut state, t);
                    if res_tx.send((i, r)).is_err() {
                        stop.store(true, Ordering::Relaxed);
                    }
                }
                state
            }));
        }
        drop(res_tx);
        let mut pending: BTreeMap<usize, R> = BTreeMap::new();
        let mut next = 0usize;
        let mut outcome = Ok(());
        while next < n {
            let Ok((i, r)) = res_rx.recv() else { break };
            pending.insert(i, r);
            while let Some(r) = pending.remove(&next) {
                if let Err(e) = sink(next, r) {
                    outcome = Err(e);
                    break;
                }
                next += 1;
                let (lock, cv) = written;
                *lock.lock().unwrap_or_else(|e| e.into_inner()) = next;
                cv.notify_all();
            }
            if outcome.is_err() {
                break;
            }
        }
        stop.store(true, Ordering::Relaxed);
        written.1.notify_all();
        // Unblock workers waiting on results so the scope can join them.
        drop(res_rx);
        let states: Vec<W> = handles.into_iter().filter_map(|h| h.join().ok()).collect();
        outcome.map(|()| states)
    })
}

/// A pool of `jobs` threads for maps whose results come back in input order (so nothing
/// built from them depends on `jobs`); without threads (one job, or the pool could not be
/// built) the maps run on the calling thread, with the same results.
pub struct Pool {
    pool: Option<rayon::ThreadPool>,
}

impl Pool {
    pub fn new(jobs: usize) -> Pool {
        let pool = (jobs > 1)
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(jobs)
                    .build()
                    .ok()
            })
            .flatten();
        Pool { pool }
    }

    /// Threads the maps use (1 without a pool).
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// `f` over `items`, results in input order.
    pub fn map<T: Sync, R: Send>(&self, items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
        use rayon::prelude::*;
        match &self.pool {
            Some(p) if items.len() > 1 => p.install(|| items.par_iter().map(&f).collect()),
            _ => items.iter().map(f).collect(),
        }
    }

    /// [`Pool::map`] over owned items.
    pub fn map_owned<T: Send, R: Send>(&self, items: Vec<T>, f: impl Fn(T) -> R + Sync) -> Vec<R> {
        use rayon::prelude::*;
        match &self.pool {
            Some(p) if items.len() > 1 => p.install(|| items.into_par_iter().map(&f).collect()),
            _ => items.into_iter().map(f).collect(),
        }
    }
}

/// `f` over `items` on `jobs` threads, results in input order: checking finished shards
/// hashes their files, which dominates a resume or a finalize of a large tree.
pub fn each_ordered<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    // No pool for a single item: building one costs more than the work.
    Pool::new(if items.len() > 1 { jobs } else { 1 }).map(items, f)
}

/// `make` on `n` threads at once (e.g. opening model sessions, tens of ms each), results in
/// order; the first error wins.
pub fn start_each<W: Send>(n: usize, make: impl Fn() -> Result<W> + Sync) -> Result<Vec<W>> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n).map(|_| scope.spawn(&make)).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(crate::error::Error::Invalid(
                        "a worker failed to start".into(),
                    ))
                })
            })
            .collect()
    })
}

/// `f` on a thread of its own, for work that overlaps the caller's (loading the runtime
/// while planning); join the handle to wait for it.
pub fn in_background(f: impl FnOnce() + Send + 'static) -> std::thread::JoinHandle<()> {
    std::thread::spawn(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_arrive_in_order_whatever_the_workers() {
        for workers in [1usize, 2, 4] {
            let tasks: Vec<u64> = (0..200).collect();
            let mut seen = Vec::new();
            ordered(
                tasks,
                (0..workers).map(|_| ()).collect(),
                3,
                |_, t| {
                    // Uneven work so results finish out of order.
                    std::thread::sleep(std::time::Duration::from_micros((t * 7919) % 300));
                    t * t
                },
                |i, r| {
                    seen.push((i, r));
                    Ok(())
                },
            )
            .unwrap();
            assert_eq!(
                seen,
                (0..200).map(|t| (t as usize, t * t)).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn in_flight_work_is_bounded_by_the_window() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let started = AtomicUsize::new(0);
        let mut max_ahead = 0;
        ordered(
            (0..100).collect::<Vec<usize>>(),
            vec![(), ()],
            4,
            |_, t| {
                started.fetch_add(1, Ordering::SeqCst);
                t
            },
            |i, _| {
                max_ahead = max_ahead.max(started.load(Ordering::SeqCst) - i);
                Ok(())
            },
        )
        .unwrap();
        assert!(max_ahead <= 4 + 2, "{max_ahead}");
    }

    #[test]
    fn a_sink_error_stops_the_run() {
        let mut calls = 0;
        let r = ordered(
            (0..1000).collect::<Vec<usize>>(),
            vec![(), ()],
            2,
            |_, t| t,
            |i, _| {
                calls += 1;
                if i == 10 {
                    Err(crate::Error::Invalid("disk full".into()))
                } else {
                    Ok(())
                }
            },
        );
        assert!(r.is_err());
        assert_eq!(calls, 11);
    }
}
