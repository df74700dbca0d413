//! Reading a finished OpenX-Sound dataset back: episodes and steps by index, and the VSLA observation of docs/time.md.
//!
//! `dataset.json` says where every episode is (shard and row group), so one episode costs
//! one row group of the episodes file (its audio) and one of the steps file (its frames and
//! tensors). The index rules come from [`crate::time`], the same code the writer uses.

use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int64Type, UInt64Type};
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rand::SeedableRng as _;
use rand_distr::Distribution as _;

use crate::error::{Error, Result};
use crate::sink::dataset::{DatasetManifest, EpisodeEntry};
use crate::time::{self, Rate};

/// Reads one row group of a Parquet file.
pub fn read_row_group(path: &Path, row_group: usize) -> Result<RecordBatch> {
    // A regular file only: a FIFO planted among the shards would block the open forever.
    let (file, _) = crate::paths::open_bounded(path, u64::MAX)
        .map_err(|e| Error::io(e, "cannot open shard", path))?;
    let fail = |e: String| Error::schema(format!("row group {row_group}: {e}"), path);
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| fail(e.to_string()))?;
    let n = builder.metadata().num_row_groups();
    if row_group >= n {
        return Err(fail(format!("the file has only {n} row groups")));
    }
    let rows = builder.metadata().row_group(row_group).num_rows() as usize;
    let schema = builder.schema().clone();
    let reader = builder
        .with_row_groups(vec![row_group])
        .with_batch_size(rows.max(1))
        .build()
        .map_err(|e| fail(e.to_string()))?;
    let batches: Vec<RecordBatch> = reader
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| fail(e.to_string()))?;
    arrow_select_concat(&schema, &batches).map_err(fail)
}

fn arrow_select_concat(
    schema: &arrow_schema::SchemaRef,
    batches: &[RecordBatch],
) -> std::result::Result<RecordBatch, String> {
    match batches {
        [] => Ok(RecordBatch::new_empty(schema.clone())),
        [one] => Ok(one.clone()),
        _ => Err("row group was split into several batches".into()),
    }
}

/// Where episodes keep proprioception, by dataset family: the first group whose first
/// column a steps table has is the state, its columns concatenated in this order (those
/// present). A query's `state_column` overrides it, as one column or a comma-separated list.
pub const STATE_GROUPS: &[&[&str]] = &[
    &["observation.state"],
    &["observation.robot_state"],
    &["observation.joint_states"],
    &["observation.robot_obs"],
    // DROID: joint angles, then the gripper.
    &["observation.joint_position", "observation.gripper_position"],
    // RT-1 / Fractal and MT-Opt style: the tool pose, then the gripper.
    &[
        "observation.base_pose_tool_reached",
        "observation.gripper_closed",
    ],
    &[
        "observation.gripper_pose",
        "observation.gripper_closed",
        "observation.gripper_distance",
    ],
];

/// An opened dataset.
pub struct Dataset {
    pub root: PathBuf,
    pub manifest: DatasetManifest,
    /// With [`Dataset::verifying`]: each shard's check against dataset.json's sha256, made
    /// once, when an episode of it is first read.
    verified: Option<Vec<std::sync::OnceLock<std::result::Result<(), String>>>>,
}

/// One episode, read back.
pub struct EpisodeData {
    pub entry: EpisodeEntry,
    pub control: Rate,
    pub audio: Vec<f32>,
    pub boundaries: Vec<u64>,
    pub instruction: Option<String>,
    /// Every step column (one row per step).
    pub steps: RecordBatch,
    /// The episode row (provenance, stats, episode-level source features).
    pub row: RecordBatch,
}

impl Dataset {
    /// The dataset at `root`, each shard checked against the sha256 dataset.json records
    /// before its first episode is returned ([`Dataset::verifying`]): a damaged or altered
    /// shard is an error naming the file, never data read from it. Training reads through
    /// here; [`Dataset::open_unverified`] is for a caller that has checked the files itself.
    pub fn open(root: &Path) -> Result<Dataset> {
        Ok(Dataset::of(root, DatasetManifest::read(root)?).verifying())
    }

    /// [`Dataset::open`] without the shards' sha256 check.
    pub fn open_unverified(root: &Path) -> Result<Dataset> {
        Ok(Dataset::of(root, DatasetManifest::read(root)?))
    }

    /// The dataset at `root` described by `manifest` (already read).
    pub fn of(root: &Path, manifest: DatasetManifest) -> Dataset {
        Dataset {
            root: root.to_path_buf(),
            manifest,
            verified: None,
        }
    }

    /// Checks each shard's files against the sha256 dataset.json records before any of its
    /// episodes is used: an export or audit must not pass on a damaged or altered file. A
    /// shard that fails makes each of its episodes an error (the caller skips and reports
    /// them); the others read as before.
    pub fn verifying(mut self) -> Dataset {
        let n = self.manifest.shards.len();
        self.verified = Some((0..n).map(|_| std::sync::OnceLock::new()).collect());
        self
    }

    /// The check of shard `i` (see [`Dataset::verifying`]); always Ok when not verifying.
    fn check_shard(&self, i: usize) -> Result<()> {
        let (Some(cells), Some(shard)) = (&self.verified, self.manifest.shards.get(i)) else {
            return Ok(());
        };
        let Some(cell) = cells.get(i) else {
            return Ok(());
        };
        let r = cell.get_or_init(|| {
            for f in [&shard.steps, &shard.episodes] {
                let path = self.root.join(&f.path);
                let (sha, _) = crate::sink::dataset::hash_file(&path)
                    .map_err(|e| format!("{}: cannot read ({e})", path.display()))?;
                if sha != f.sha256 {
                    return Err(format!(
                        "{}: sha256 {sha} is not the {} dataset.json records: the file was damaged or changed after the build",
                        path.display(),
                        f.sha256
                    ));
                }
            }
            Ok(())
        });
        r.clone().map_err(Error::Invalid)
    }

    pub fn episodes(&self) -> &[EpisodeEntry] {
        &self.manifest.episodes
    }

    /// Reads the episode with this `episode_index`.
    pub fn episode(&self, episode_index: u64) -> Result<EpisodeData> {
        // dataset.json lists episodes by episode_index (finalize writes them in plan order):
        // a search, not a scan, so reading every episode is not quadratic.
        let eps = &self.manifest.episodes;
        let entry = eps
            .binary_search_by_key(&episode_index, |e| e.episode_index)
            .ok()
            .or_else(|| eps.iter().position(|e| e.episode_index == episode_index))
            .map(|i| eps[i].clone())
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "no episode {episode_index} in {}: valid episode indices are {}",
                    self.root.display(),
                    index_ranges(eps.iter().map(|e| e.episode_index))
                ))
            })?;
        let shard = self.manifest.shards.get(entry.shard).ok_or_else(|| {
            Error::Invalid(format!(
                "episode {episode_index}: shard {} is not listed",
                entry.shard
            ))
        })?;
        self.check_shard(entry.shard)?;
        let row = read_row_group(
            &self.root.join(&shard.episodes.path),
            entry.row_group as usize,
        )?;
        let steps = read_row_group(&self.root.join(&shard.steps.path), entry.row_group as usize)?;
        let bad = |m: &str| {
            Error::schema(
                format!("episode {episode_index}: {m}"),
                self.root.join(&shard.episodes.path),
            )
        };
        let col = |name: &str| {
            row.column_by_name(name)
                .ok_or_else(|| bad(&format!("no column {name}")))
        };
        let audio = col("audio")?
            .as_list_opt::<i32>()
            .ok_or_else(|| bad("audio is not a list"))?
            .value(0)
            .as_primitive_opt::<Float32Type>()
            .ok_or_else(|| bad("audio is not float32"))?
            .values()
            .to_vec();
        let boundaries: Vec<u64> = col("audio_boundaries")?
            .as_list_opt::<i32>()
            .ok_or_else(|| bad("boundaries"))?
            .value(0)
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| bad("boundaries"))?
            .values()
            .iter()
            .map(|&b| b as u64)
            .collect();
        let num = col("control_hz_num")?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| bad("control_hz_num"))?
            .value(0) as u64;
        let den = col("control_hz_den")?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| bad("control_hz_den"))?
            .value(0) as u64;
        let control = Rate::new(num, den).map_err(|m| bad(&m))?;
        let instruction = col("instruction")?
            .as_string_opt::<i32>()
            .and_then(|s| s.is_valid(0).then(|| s.value(0).to_string()));
        // What dataset.json says of the episode must be what its row groups hold: an export
        // sized by a wrong `num_steps` would index past the steps or cut the episode short.
        let consistent = [
            ("steps", steps.num_rows() as u64, entry.num_steps),
            ("audio samples", audio.len() as u64, entry.num_samples),
            (
                "step boundaries",
                boundaries.len() as u64,
                entry.num_steps.saturating_add(1),
            ),
        ];
        for (what, held, says) in consistent {
            if held != says {
                return Err(bad(&format!(
                    "the shard holds {held} {what}, dataset.json says {says}"
                )));
            }
        }
        let row_index = col("episode_index")?
            .as_primitive_opt::<Int64Type>()
            .map(|c| c.value(0) as u64);
        if row_index.is_some_and(|i| i != episode_index) {
            return Err(bad(&format!(
                "its row group holds episode {}, not the one dataset.json puts there",
                row_index.unwrap_or_default()
            )));
        }
        Ok(EpisodeData {
            entry,
            control,
            audio,
            boundaries,
            instruction,
            steps,
            row,
        })
    }
}

/// What a loader returns for one decision step (docs/time.md).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Observation {
    pub t_k: u64,
    pub tbar: u64,
    /// Camera frames of step `tbar`: (column, encoded bytes), every view.
    pub frames: Vec<(String, Vec<u8>)>,
    pub state: Option<Vec<f32>>,
    pub instruction: Option<String>,
    /// `N_win` samples ending at `n_tbar`, zero-padded before the episode start.
    pub audio_window: Vec<f32>,
    /// New samples since the previous decision, in packets of L (the last zero-padded).
    pub packets: Vec<Vec<f32>>,
    /// Samples in `packets` that are real audio (the rest of the last packet is padding).
    pub packet_samples: u64,
    /// Samples between `tbar_k` and `tbar_{k+1}` (the future-audio target).
    pub future_audio: Vec<f32>,
    /// `H` actions from `t_k`; past the episode end they are zeros with `action_valid` false.
    pub actions: Vec<Vec<f32>>,
    pub action_valid: Vec<bool>,
}

/// Parameters of an observation query.
#[derive(Debug, Clone, PartialEq)]
pub struct Query {
    pub t_k: u64,
    pub tau_sys: u64,
    /// Window length in seconds (exact), `N_win = floor(16000 * T_win)`.
    pub t_win: Rate,
    /// Previous decision step (for streaming packets); `None` = first decision.
    pub prev_t_k: Option<u64>,
    /// Next decision step (for the future-audio target); `None` = `t_k + 1`.
    pub next_t_k: Option<u64>,
    pub packet: usize,
    pub horizon: usize,
    pub state_column: Option<String>,
    pub action_column: Option<String>,
    pub augment: Option<Augment>,
}

impl Query {
    /// The paper's settings: T_win = 4 s, L = 640, H = 32.
    pub fn paper(t_k: u64, tau_sys: u64) -> Query {
        Query {
            t_k,
            tau_sys,
            t_win: Rate::hz(4),
            prev_t_k: t_k.checked_sub(1),
            next_t_k: None,
            packet: 640,
            horizon: 32,
            state_column: None,
            action_column: None,
            augment: None,
        }
    }
}

/// Seeded training augmentation of the audio window (docs/time.md): additive white noise at an SNR
/// drawn from `snr_db`, then a gain drawn from `gain_db`.
#[derive(Debug, Clone, PartialEq)]
pub struct Augment {
    pub seed: u64,
    pub snr_db: (f32, f32),
    pub gain_db: (f32, f32),
}

impl Augment {
    pub fn paper(seed: u64) -> Augment {
        Augment {
            seed,
            snr_db: (0.0, 20.0),
            gain_db: (-6.0, 6.0),
        }
    }

    /// Applies the augmentation; returns the drawn (snr_db, gain_db).
    pub fn apply(&self, x: &mut [f32]) -> (f32, f32) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let snr = rand_distr::Uniform::new_inclusive(self.snr_db.0, self.snr_db.1)
            .map(|u| u.sample(&mut rng))
            .unwrap_or(self.snr_db.0);
        let gain = rand_distr::Uniform::new_inclusive(self.gain_db.0, self.gain_db.1)
            .map(|u| u.sample(&mut rng))
            .unwrap_or(self.gain_db.0);
        let power = x.iter().map(|&v| v as f64 * v as f64).sum::<f64>() / x.len().max(1) as f64;
        let sigma = (power / 10f64.powf(snr as f64 / 10.0)).sqrt() as f32;
        let g = 10f32.powf(gain / 20.0);
        for v in x.iter_mut() {
            let n: f32 = rand_distr::StandardNormal.sample(&mut rng);
            *v = (*v + sigma * n) * g;
        }
        (snr, gain)
    }
}

/// Float values of a step column at row `t` (scalar, fixed-size or variable list of f32/f64/i64/bool).
pub fn step_floats(batch: &RecordBatch, column: &str, t: usize) -> Option<Vec<f32>> {
    let one = step_cell(batch, column, t)?;
    Some(match one.data_type() {
        DataType::Float32 => one.as_primitive::<Float32Type>().values().to_vec(),
        DataType::Float64 => one
            .as_primitive::<Float64Type>()
            .values()
            .iter()
            .map(|&v| v as f32)
            .collect(),
        DataType::Int64 => one
            .as_primitive::<Int64Type>()
            .values()
            .iter()
            .map(|&v| v as f32)
            .collect(),
        DataType::UInt64 => one
            .as_primitive::<UInt64Type>()
            .values()
            .iter()
            .map(|&v| v as f32)
            .collect(),
        DataType::Boolean => one
            .as_boolean()
            .iter()
            .map(|b| b.map_or(0.0, |b| b as u8 as f32))
            .collect(),
        _ => return None,
    })
}

/// Step `t`'s values of a numeric column, as a flat array of its element type (a list
/// column's list; a scalar column's one value). None when the column or step is absent.
pub fn step_cell(batch: &RecordBatch, column: &str, t: usize) -> Option<arrow_array::ArrayRef> {
    let arr = batch.column_by_name(column)?;
    if t >= arr.len() {
        return None;
    }
    Some(match arr.data_type() {
        DataType::FixedSizeList(_, _) => arr.as_fixed_size_list().value(t),
        DataType::List(_) => arr.as_list::<i32>().value(t),
        _ => arr.slice(t, 1),
    })
}

impl EpisodeData {
    pub fn num_steps(&self) -> u64 {
        self.entry.num_steps
    }

    /// Encoded frames of every camera view at step `t`.
    pub fn frames(&self, t: usize) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for (i, f) in self.steps.schema().fields().iter().enumerate() {
            if let DataType::Struct(_) = f.data_type() {
                let s = self.steps.column(i).as_struct();
                if let Some(bytes) = s
                    .column_by_name("bytes")
                    .and_then(|b| b.as_binary_opt::<i32>())
                {
                    if t < bytes.len() {
                        out.push((f.name().clone(), bytes.value(t).to_vec()));
                    }
                }
            }
        }
        out
    }

    /// The proprioception columns of this episode: the first of [`STATE_GROUPS`] whose
    /// first column the steps table has, with its other columns that exist, in order.
    fn default_state_columns(&self) -> Vec<String> {
        STATE_GROUPS
            .iter()
            .find(|g| self.steps.column_by_name(g[0]).is_some())
            .map(|g| {
                g.iter()
                    .filter(|c| self.steps.column_by_name(c).is_some())
                    .map(|c| c.to_string())
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Step `t` of `columns` concatenated in order; None if one is missing.
    fn state_of(&self, columns: &[String], t: usize) -> Option<Vec<f32>> {
        if columns.is_empty() {
            return None;
        }
        let mut out = Vec::new();
        for c in columns {
            out.extend(step_floats(&self.steps, c, t)?);
        }
        Some(out)
    }

    /// Actions of step `t`: the `action` column, or all `action.*` columns concatenated in name order.
    fn action(&self, column: Option<&str>, t: usize) -> Option<Vec<f32>> {
        if let Some(c) = column {
            return step_floats(&self.steps, c, t);
        }
        if self.steps.column_by_name("action").is_some() {
            return step_floats(&self.steps, "action", t);
        }
        let mut names: Vec<String> = self
            .steps
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .filter(|n| n.starts_with("action."))
            .collect();
        names.sort();
        if names.is_empty() {
            return None;
        }
        Some(
            names
                .iter()
                .flat_map(|n| step_floats(&self.steps, n, t).unwrap_or_default())
                .collect(),
        )
    }

    /// `audio[range]` with zeros outside the track.
    fn audio_span(&self, start: i64, len: u64) -> Vec<f32> {
        (0..len as i64)
            .map(|i| {
                let n = start + i;
                if n < 0 {
                    0.0
                } else {
                    self.audio.get(n as usize).copied().unwrap_or(0.0)
                }
            })
            .collect()
    }

    /// The observation at decision step `q.t_k` (docs/time.md).
    /// The observation at `q.t_k`, which must be a step of the episode: a step past the end
    /// is an error naming the valid range, never the last step silently.
    pub fn observation(&self, q: &Query) -> Result<Observation> {
        let steps = self.num_steps();
        if q.t_k >= steps {
            return Err(Error::Invalid(format!(
                "episode {}: t_k = {} is not one of its steps 0..={} ({steps} steps)",
                self.entry.episode_index,
                q.t_k,
                steps.saturating_sub(1)
            )));
        }
        let last = steps - 1;
        let t_k = q.t_k;
        let tbar = time::delayed_step(t_k, q.tau_sys);
        let n = |t: u64| self.control.sample_index(t);
        let n_win = time::window_samples(q.t_win);
        let mut audio_window = self.audio_span(time::window_start(n(tbar), n_win), n_win);
        if let Some(a) = &q.augment {
            a.apply(&mut audio_window);
        }
        let n_prev = q
            .prev_t_k
            .map(|p| n(time::delayed_step(p.min(last), q.tau_sys)));
        let stream = time::stream_range(n_prev, n(tbar));
        let fresh = self.audio_span(stream.start as i64, stream.end - stream.start);
        let packets: Vec<Vec<f32>> = fresh
            .chunks(q.packet.max(1))
            .map(|c| {
                let mut p = c.to_vec();
                p.resize(q.packet.max(1), 0.0);
                p
            })
            .collect();
        let next = q.next_t_k.unwrap_or(t_k + 1).min(last);
        let future = time::stream_range(
            Some(n(tbar)),
            n(time::delayed_step(next, q.tau_sys)).max(n(tbar)),
        );
        let future_audio = self.audio_span(future.start as i64, future.end - future.start);
        let mut actions = Vec::with_capacity(q.horizon);
        let mut action_valid = Vec::with_capacity(q.horizon);
        let width = self
            .action(q.action_column.as_deref(), 0)
            .map_or(0, |a| a.len());
        for h in 0..q.horizon as u64 {
            let t = t_k + h;
            match (t <= last)
                .then(|| self.action(q.action_column.as_deref(), t as usize))
                .flatten()
            {
                Some(a) => {
                    actions.push(a);
                    action_valid.push(true);
                }
                None => {
                    actions.push(vec![0.0; width]);
                    action_valid.push(false);
                }
            }
        }
        let state_cols: Vec<String> = match &q.state_column {
            Some(c) => c.split(',').map(|s| s.trim().to_string()).collect(),
            None => self.default_state_columns(),
        };
        Ok(Observation {
            t_k,
            tbar,
            frames: self.frames(tbar as usize),
            state: self.state_of(&state_cols, tbar as usize),
            instruction: self.instruction.clone(),
            audio_window,
            packets,
            packet_samples: stream.end - stream.start,
            future_audio,
            actions,
            action_valid,
        })
    }
}

/// Sorted indices as ranges (`0..=41, 50..=99`), at most four shown.
fn index_ranges(indices: impl Iterator<Item = u64>) -> String {
    let mut all: Vec<u64> = indices.collect();
    all.sort_unstable();
    let mut ranges: Vec<(u64, u64)> = Vec::new();
    for i in all {
        match ranges.last_mut() {
            Some(r) if i <= r.1 + 1 => r.1 = r.1.max(i),
            _ => ranges.push((i, i)),
        }
    }
    if ranges.is_empty() {
        return "none (the dataset has no episodes)".into();
    }
    let shown: Vec<String> = ranges
        .iter()
        .take(4)
        .map(|(a, b)| format!("{a}..={b}"))
        .collect();
    let more = ranges.len().saturating_sub(4);
    format!(
        "{}{}",
        shown.join(", "),
        if more > 0 {
            format!(" and {more} more ranges")
        } else {
            String::new()
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array};
    use std::sync::Arc;

    fn list(rows: &[&[f32]]) -> ArrayRef {
        let width = rows[0].len() as i32;
        let values = Float32Array::from(
            rows.iter()
                .flat_map(|r| r.iter().copied())
                .collect::<Vec<_>>(),
        );
        let field = Arc::new(arrow_schema::Field::new("item", DataType::Float32, false));
        Arc::new(FixedSizeListArray::new(
            field,
            width,
            Arc::new(values),
            None,
        ))
    }

    fn episode(columns: Vec<(&str, ArrayRef)>) -> EpisodeData {
        EpisodeData {
            entry: EpisodeEntry {
                episode_index: 0,
                dataset: "d".into(),
                split: "train".into(),
                identity: "e".into(),
                shard: 0,
                row_group: 0,
                num_steps: 2,
                num_samples: 3200,
                source_sha256: String::new(),
                skill: String::new(),
                damaged_frames: 0,
                blank_camera: false,
                empty_text: false,
            },
            control: Rate::hz(10),
            audio: vec![0.0; 3200],
            boundaries: vec![0, 1600, 3200],
            instruction: None,
            steps: RecordBatch::try_from_iter(columns).unwrap(),
            row: RecordBatch::try_from_iter(vec![(
                "x",
                Arc::new(Float32Array::from(vec![0.0])) as ArrayRef,
            )])
            .unwrap(),
        }
    }

    #[test]
    fn droid_and_fractal_style_proprioception_is_found_and_concatenated_in_order() {
        let droid = episode(vec![
            (
                "observation.joint_position",
                list(&[&[0.0, 1.0, 2.0], &[3.0, 4.0, 5.0]]),
            ),
            (
                "observation.cartesian_position",
                list(&[&[9.0; 6], &[9.0; 6]]),
            ),
            ("observation.gripper_position", list(&[&[0.5], &[0.25]])),
        ]);
        let o = droid.observation(&Query::paper(1, 0)).unwrap();
        assert_eq!(o.state, Some(vec![3.0, 4.0, 5.0, 0.25]));
        // Named columns win, comma-separated, in the order given.
        let q = Query {
            state_column: Some("observation.gripper_position, observation.joint_position".into()),
            ..Query::paper(1, 0)
        };
        assert_eq!(
            droid.observation(&q).unwrap().state,
            Some(vec![0.25, 3.0, 4.0, 5.0])
        );
        let fractal = episode(vec![
            (
                "observation.base_pose_tool_reached",
                list(&[&[1.0; 7], &[2.0; 7]]),
            ),
            ("observation.gripper_closed", list(&[&[0.0], &[1.0]])),
        ]);
        let mut want = vec![2.0; 7];
        want.push(1.0);
        assert_eq!(
            fractal.observation(&Query::paper(1, 0)).unwrap().state,
            Some(want)
        );
    }
}
