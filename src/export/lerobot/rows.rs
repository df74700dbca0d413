//! An episode's data rows, written a group of frames at a time, and its per-episode stats.
//!
//! The per-frame audio window is the bulk of a data file (a 1 s window is 64 KB a frame), so
//! rows are built and written [`FRAMES_PER_GROUP`] frames at a time, each group its own
//! Parquet row group: what one episode holds in memory is one group's windows and the
//! encoder's copy of them, whatever the episode's length.

use super::*;

/// Frames of one data row group: at a 1 s window, 16 MB of windows built and 16 MB encoded.
pub(super) const FRAMES_PER_GROUP: usize = 256;

/// The episode's meta row and stats: every column over all its frames.
pub(super) fn episode_meta(
    t: &Target,
    ep: &EpisodeData,
    episode: u64,
    first_frame: u64,
) -> std::result::Result<EpisodeMeta, String> {
    let n = ep.num_steps() as usize;
    let task = task_of(t, ep);
    let task_index = t.tasks.get(&task).copied().unwrap_or(0) as f64;
    let fps = t.fps as f32;
    let mut stats = BTreeMap::new();
    let series = |f: &dyn Fn(usize) -> f64| stat_of(&(0..n).map(f).collect::<Vec<_>>(), 1);
    stats.insert("timestamp".into(), series(&|k| f64::from(k as f32 / fps)));
    stats.insert("frame_index".into(), series(&|k| k as f64));
    stats.insert("episode_index".into(), series(&|_| episode as f64));
    stats.insert(
        "index".into(),
        series(&|k| (first_frame as i64 + k as i64) as f64),
    );
    stats.insert("task_index".into(), series(&|_| task_index));
    for c in &t.numeric {
        if ep.steps.column_by_name(&c.name).is_none() {
            return Err(format!("no column {} in this episode", c.name));
        }
        let mut vals = Vec::new();
        let mut dims = 1;
        for k in 0..n {
            let v = crate::loader::step_floats(&ep.steps, &c.name, k).unwrap_or_default();
            dims = v.len().max(1);
            vals.extend(v.into_iter().map(f64::from));
        }
        stats.insert(c.name.clone(), stat_of(&vals, dims));
    }
    stats.insert("observation.audio".into(), stats::stat_of_track(&ep.audio));
    Ok(EpisodeMeta {
        episode_index: episode,
        file: 0,
        task,
        length: n as u64,
        from_index: first_frame,
        videos: BTreeMap::new(),
        stats,
    })
}

fn task_of(t: &Target, ep: &EpisodeData) -> String {
    t.task_of
        .get(&ep.entry.episode_index)
        .cloned()
        .unwrap_or_default()
}

/// Writes the episode's rows, one row group per [`FRAMES_PER_GROUP`] frames.
pub(super) fn write_rows<W: std::io::Write + Send>(
    data: &mut parquet::arrow::ArrowWriter<W>,
    t: &Target,
    ep: &EpisodeData,
    episode: u64,
    first_frame: u64,
) -> std::result::Result<(), String> {
    let n = ep.num_steps() as usize;
    for from in (0..n).step_by(FRAMES_PER_GROUP) {
        let to = (from + FRAMES_PER_GROUP).min(n);
        let batch = rows(t, ep, episode, first_frame, from..to)?;
        data.write(&batch).map_err(|e| e.to_string())?;
        // Written now, not when the file closes: a group's windows are all it holds.
        data.flush().map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Rows `frames` of the episode.
fn rows(
    t: &Target,
    ep: &EpisodeData,
    episode: u64,
    first_frame: u64,
    frames: std::ops::Range<usize>,
) -> std::result::Result<RecordBatch, String> {
    let len = frames.len();
    let fps = t.fps as f32;
    let task_index = t.tasks.get(&task_of(t, ep)).copied().unwrap_or(0) as i64;
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(Float32Array::from_iter_values(
            frames.clone().map(|k| k as f32 / fps),
        )),
        Arc::new(Int64Array::from_iter_values(
            frames.clone().map(|k| k as i64),
        )),
        Arc::new(Int64Array::from(vec![episode as i64; len])),
        Arc::new(Int64Array::from_iter_values(
            frames.clone().map(|k| first_frame as i64 + k as i64),
        )),
        Arc::new(Int64Array::from(vec![task_index; len])),
    ];
    for c in &t.numeric {
        let col = ep
            .steps
            .column_by_name(&c.name)
            .ok_or_else(|| format!("no column {} in this episode", c.name))?;
        cols.push(lerobot_column(&col.slice(frames.start, len)));
    }
    // The causal window of each frame: audio[n_t - W + 1 ..= n_t], zeros before sample 0.
    let w = t.window;
    let mut b = FixedSizeListBuilder::new(Float32Builder::with_capacity(len * w), w as i32);
    for k in frames {
        let end = ep.boundaries[k] as i64; // n_t, inclusive
        for i in 0..w as i64 {
            let at = end - w as i64 + 1 + i;
            let v = if at >= 0 {
                ep.audio.get(at as usize).copied().unwrap_or(0.0)
            } else {
                0.0
            };
            b.values().append_value(v);
        }
        b.append(true);
    }
    // The builder's item field (`item`, nullable float32) is the schema's.
    cols.push(Arc::new(b.finish()));
    RecordBatch::try_new(t.schema.clone(), cols).map_err(|e| e.to_string())
}
