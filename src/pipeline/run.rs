//! Running work in parallel with bounded memory and ordered results: the ordered executor
//! the build uses, and the sequential synthesis path of `synth`.
//!
//! Episodes are read one record at a time by the offset the plan recorded, decoded, and
//! handed to the model in groups of the pack's batch size, so memory holds the batches in
//! flight, whatever the dataset size.

use crate::error::Result;
use crate::model::AudioTrack;
use crate::pipeline::plan::{Plan, WorkUnit};
use crate::source::tfds::{self, Build};
use crate::transform::synth::{Prepared, Synth};

/// Reads and decodes the record a work unit points at, checking it is still the record
/// that was planned (same CRC32C, length and step count; with `rehash`, for a plan this
/// process did not make, the same sha256 too).
pub fn read_unit(
    build: &Build,
    unit: &WorkUnit,
    rehash: bool,
) -> std::result::Result<crate::model::Episode, String> {
    let raw = tfds::read_record(
        build,
        &unit.split,
        unit.shard_index,
        unit.record_index,
        unit.offset,
    )
    .map_err(|s| s.to_string())?;
    let planned = <[u8; 32]>::try_from(hex::decode(&unit.source_sha256).unwrap_or_default());
    let source = raw.source.to_string();
    let changed =
        |what: &str| format!("{source}: the source record changed since planning ({what} differs)");
    // A record that changed has another CRC (or length) but for a 2^-32 chance; a plan made
    // in this process hashed every record already.
    let (Ok(sha256), true) = (
        planned,
        raw.crc == unit.source_crc32c && raw.data.len() as u64 == unit.record_bytes,
    ) else {
        return Err(changed("CRC32C or length"));
    };
    let ep = if rehash {
        let ep = tfds::decode_episode(&build.schema, raw).map_err(|e| e.to_string())?;
        if ep.sha256 != sha256 {
            return Err(changed("sha256"));
        }
        ep
    } else {
        tfds::decode_episode_hashed(&build.schema, raw, sha256).map_err(|e| e.to_string())?
    };
    if ep.num_steps as u64 != unit.num_steps {
        return Err(changed("step count"));
    }
    Ok(ep)
}

/// What became of one work unit.
pub type Outcome = std::result::Result<AudioTrack, String>;

/// Generates the audio of every unit of `plan` (up to `limit`), calling `done` in plan order.
pub fn synthesize(
    plan: &Plan,
    synth: &mut Synth,
    limit: Option<usize>,
    mut done: impl FnMut(&WorkUnit, Outcome) -> Result<()>,
) -> Result<()> {
    let builds: Vec<Build> = plan
        .datasets
        .iter()
        .map(|d| Build::open(&d.dir))
        .collect::<Result<_>>()?;
    let units: Vec<&WorkUnit> = plan
        .units
        .iter()
        .take(limit.unwrap_or(usize::MAX))
        .collect();
    let batch = synth.batch();
    for group in units.chunks(batch) {
        let mut prepared: Vec<Prepared> = Vec::new();
        let mut slots: Vec<std::result::Result<usize, String>> = Vec::new();
        for unit in group {
            let d = &plan.datasets[unit.dataset];
            let build = &builds[unit.dataset];
            let p = read_unit(build, unit, !plan.records_hashed).and_then(|ep| {
                Prepared::from_episode(&ep, &d.camera, d.control_hz, unit.seed, &synth.pack)
                    .map_err(|e| format!("{}: {e}", ep.source))
            });
            slots.push(p.map(|p| {
                prepared.push(p);
                prepared.len() - 1
            }));
        }
        let mut tracks: Vec<Option<std::result::Result<AudioTrack, String>>> = synth
            .generate(&prepared)
            .into_iter()
            .map(|r| Some(r.map_err(|e| e.to_string())))
            .collect();
        for (unit, slot) in group.iter().zip(slots) {
            let outcome = match slot {
                Ok(i) => tracks[i]
                    .take()
                    .unwrap_or_else(|| Err("missing result".into())),
                Err(e) => Err(e),
            };
            done(unit, outcome)?;
        }
    }
    Ok(())
}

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
