//! LeRobot v3.0 export: per source dataset a LeRobot root (meta/, data/, videos/, audio/) that `LeRobotDataset` loads, with a per-frame causal audio window and the whole track per episode.
//!
//! Layout (lerobot `datasets/utils.py`, codebase v3.0): `meta/info.json`,
//! `meta/tasks.parquet`, `meta/episodes/chunk-000/file-000.parquet` (one row per episode
//! with its stats), `meta/stats.json`, `data/chunk-CCC/file-FFF.parquet` and
//! `videos/<camera>/chunk-CCC/file-FFF.mp4`: one data file and one video per camera for
//! each built shard (file f is chunk f / 1000, file f % 1000), episodes in order, so an
//! episode's video starts at exactly (frames before it) / fps. Feature names are the steps
//! table's (`observation.state`: no `/`). `observation.audio` at frame t is the spec's
//! causal window with tau_sys = 0: the W samples `audio[n_t - W + 1 ..= n_t]`, zero where
//! the index is negative. The whole track is `audio/chunk-CCC/episode-EEEEEE.wav` (32-bit
//! float, 16 kHz), named in info.json's `audio_path` (LeRobot ignores unknown keys).
//!
//! LeRobot's fps is an integer: a dataset at a fractional rate (3.75, 12.5 Hz) is refused
//! unless `--skip-fractional-fps`, which skips its episodes, reported; steps are never
//! resampled or their timing truncated.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use arrow_array::{
    Array, ArrayRef, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch, StringArray,
};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value as Json};

use super::steps::{self, Kind};
use super::{Claim, Done, ExportOptions, Skipped};
use crate::atomic::AtomicFile;
use crate::error::{Error, Result};
use crate::loader::{Dataset, EpisodeData};
use crate::sink::dataset::EpisodeEntry;

mod meta;
mod rows;
mod stats;

use meta::write_meta;
use stats::{aggregate, image_stat, stat_of, Stat, QUANTILES};

const CHUNKS_SIZE: usize = 1000;
/// What one episode of the export is, for meta/episodes (kept in the file's receipt).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EpisodeMeta {
    episode_index: u64,
    /// Its data file (and videos): chunk file / 1000, file file % 1000.
    file: usize,
    task: String,
    length: u64,
    from_index: u64,
    /// Per camera: (from, to) seconds in its video file.
    videos: BTreeMap<String, (f64, f64)>,
    stats: BTreeMap<String, Stat>,
}

/// One data file (and its videos): the episodes of one built shard.
#[derive(Debug, Clone)]
struct FileJob {
    file: usize,
    entries: Vec<EpisodeEntry>,
    /// LeRobot index of its first episode, and global index of its first frame.
    first_episode: u64,
    first_frame: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct FileReceipt {
    bytes: u64,
    files: Vec<(String, u64)>,
    episodes: Vec<EpisodeMeta>,
}

/// One source dataset's export: its rate, cameras, numeric columns, tasks.
struct Target<'a> {
    name: String,
    root: PathBuf,
    fps: u32,
    window: usize,
    cameras: Vec<steps::Column>,
    numeric: Vec<steps::Column>,
    schema: Arc<Schema>,
    tasks: &'a BTreeMap<String, u64>,
    task_of: BTreeMap<u64, String>,
    /// Camera → (width, height) of its frames.
    sizes: BTreeMap<String, (u32, u32)>,
}

fn path_of(kind: &str, file: usize, ext: &str) -> String {
    format!(
        "{kind}/chunk-{:03}/file-{:03}.{ext}",
        file / CHUNKS_SIZE,
        file % CHUNKS_SIZE
    )
}

pub(super) fn export(
    ds: &Dataset,
    o: &ExportOptions,
    claim: &Claim,
    on_episode: &(dyn Fn() + Sync),
) -> Result<Done> {
    let mut done = Done::default();
    for d in &ds.manifest.datasets {
        let entries: Vec<EpisodeEntry> = ds
            .episodes()
            .iter()
            .filter(|e| e.dataset == d.name)
            .cloned()
            .collect();
        if entries.is_empty() {
            continue;
        }
        // The layout comes from the first episode that reads (a damaged shard's episodes are
        // skipped below, with the others of their data file).
        let mut first_error = None;
        let Some(sample) = entries
            .iter()
            .find_map(|e| match ds.episode(e.episode_index) {
                Ok(s) => Some(s),
                Err(err) => {
                    first_error.get_or_insert(err.to_string());
                    None
                }
            })
        else {
            skip_all(
                &mut done,
                &entries,
                &first_error.unwrap_or_default(),
                on_episode,
            );
            continue;
        };
        if sample.control.den() != 1 {
            let why = format!(
                "{} is at {} Hz and LeRobot's fps is an integer: its steps are not resampled and their times never truncated. Export it with --skip-fractional-fps (its episodes are then skipped, reported), or to RLDS or MCAP, which keep any rate",
                d.name, sample.control
            );
            if !o.skip_fractional_fps {
                return Err(Error::Invalid(why));
            }
            skip_all(&mut done, &entries, &why, on_episode);
            continue;
        }
        let d_done = export_dataset(ds, o, claim, &d.name, &entries, sample, on_episode)?;
        done.kept += d_done.kept;
        done.files += d_done.files;
        done.bytes += d_done.bytes;
        done.skipped.extend(d_done.skipped);
        done.not_exported.extend(d_done.not_exported);
    }
    Ok(done)
}

/// Records every episode of `entries` as skipped for `why`.
fn skip_all(done: &mut Done, entries: &[EpisodeEntry], why: &str, on_episode: &(dyn Fn() + Sync)) {
    for e in entries {
        on_episode();
        done.skipped.push(Skipped {
            episode_index: e.episode_index,
            identity: e.identity.clone(),
            reason: why.to_string(),
        });
    }
}

/// The instruction of every episode of `entries`, read from the episodes tables' one column.
fn instructions(ds: &Dataset, entries: &[EpisodeEntry]) -> Result<BTreeMap<u64, String>> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::arrow::ProjectionMask;
    let mut out = BTreeMap::new();
    let mut shards: Vec<usize> = entries.iter().map(|e| e.shard).collect();
    shards.dedup();
    for s in shards {
        let Some(shard) = ds.manifest.shards.get(s) else {
            continue;
        };
        let path = ds.root.join(&shard.episodes.path);
        let fail = |e: String| Error::schema(e, &path);
        let f = std::fs::File::open(&path).map_err(|e| Error::io(e, "cannot open", &path))?;
        let b = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| fail(e.to_string()))?;
        let names = ["episode_index", "instruction"];
        let leaves: Vec<usize> = b
            .parquet_schema()
            .columns()
            .iter()
            .enumerate()
            .filter(|(_, c)| names.contains(&c.path().parts()[0].as_str()))
            .map(|(i, _)| i)
            .collect();
        let mask = ProjectionMask::leaves(b.parquet_schema(), leaves);
        for batch in b
            .with_projection(mask)
            .build()
            .map_err(|e| fail(e.to_string()))?
        {
            let batch = batch.map_err(|e| fail(e.to_string()))?;
            let (Some(idx), Some(ins)) = (
                batch
                    .column_by_name("episode_index")
                    .and_then(|c| c.as_primitive_opt::<Int64Type>()),
                batch
                    .column_by_name("instruction")
                    .and_then(|c| c.as_string_opt::<i32>()),
            ) else {
                return Err(fail("no episode_index and instruction columns".into()));
            };
            for i in 0..batch.num_rows() {
                let text = if ins.is_valid(i) { ins.value(i) } else { "" };
                out.insert(idx.value(i) as u64, text.to_string());
            }
        }
    }
    Ok(out)
}

/// Each camera's frame size, from the first frame of `sample`.
fn frame_sizes(
    name: &str,
    sample: &EpisodeData,
    cameras: &[steps::Column],
) -> Result<BTreeMap<String, (u32, u32)>> {
    let mut sizes = BTreeMap::new();
    for c in cameras {
        let bytes = steps::image(&sample.steps, c, 0)
            .ok_or_else(|| Error::Invalid(format!("{name}: camera {} has no frame 0", c.name)))?;
        let mut px = Vec::new();
        let (w, h) = crate::transform::frames::decode_rgb8_into(&bytes, &mut px)
            .map_err(|e| Error::Invalid(format!("{name}: camera {}: {e}", c.name)))?;
        sizes.insert(c.name.clone(), (w, h));
    }
    Ok(sizes)
}

/// Task indices in order of first appearance (episode order): text -> index, and the list.
fn task_indices(
    entries: &[EpisodeEntry],
    task_of: &BTreeMap<u64, String>,
) -> (BTreeMap<String, u64>, Vec<String>) {
    let mut tasks = BTreeMap::new();
    let mut order = Vec::new();
    for e in entries {
        let t = task_of.get(&e.episode_index).cloned().unwrap_or_default();
        if !tasks.contains_key(&t) {
            tasks.insert(t.clone(), tasks.len() as u64);
            order.push(t);
        }
    }
    (tasks, order)
}

/// The depth views of a dataset, left out: LeRobot's video features are 8-bit RGB, where
/// depth would keep a few grey levels (MCAP and the RLDS write-back keep it exactly).
fn depth_left_out(name: &str, cols: &[steps::Column]) -> Vec<super::NotExported> {
    cols.iter()
        .filter(|c| steps::is_depth(c))
        .map(|c| super::NotExported {
            dataset: name.to_string(),
            feature: c.name.clone(),
            reason: format!(
                "a {} depth view: LeRobot's video features are 8-bit RGB, which would keep a few of its levels; export to MCAP or RLDS for depth",
                if c.kind == Kind::Depth16 { "uint16" } else { "float32" }
            ),
        })
        .collect()
}

fn export_dataset(
    ds: &Dataset,
    o: &ExportOptions,
    claim: &Claim,
    name: &str,
    entries: &[EpisodeEntry],
    sample: EpisodeData,
    on_episode: &(dyn Fn() + Sync),
) -> Result<Done> {
    let root = o.out.join(name);
    let cols = steps::columns(&sample.steps);
    let cameras: Vec<steps::Column> = cols
        .iter()
        .filter(|c| c.kind == Kind::Image)
        .cloned()
        .collect();
    let not_exported = depth_left_out(name, &cols);
    // LeRobot features have a fixed shape: scalars and fixed-size lists of numbers.
    let numeric: Vec<steps::Column> = cols
        .iter()
        .filter(|c| c.kind == Kind::Numeric)
        .filter(|c| {
            !matches!(
                sample.steps.schema().field(c.index).data_type(),
                DataType::List(_)
            )
        })
        .cloned()
        .collect();
    let sizes = frame_sizes(name, &sample, &cameras)?;
    let task_of = instructions(ds, entries)?;
    let (tasks, order) = task_indices(entries, &task_of);
    let window = claim.audio_window_samples as usize;
    let schema = data_schema(&sample.steps, &numeric, window);
    let target = Target {
        name: name.to_string(),
        root: root.clone(),
        fps: sample.control.num() as u32,
        window,
        cameras,
        numeric,
        schema,
        tasks: &tasks,
        task_of,
        sizes,
    };
    // The layout is read; the episode (its frames and track) goes before the others load.
    drop(sample);
    let mut jobs = Vec::new();
    let (mut first_episode, mut first_frame) = (0u64, 0u64);
    for e in entries {
        if jobs
            .last()
            .is_none_or(|j: &FileJob| j.entries[0].shard != e.shard)
        {
            jobs.push(FileJob {
                file: jobs.len(),
                entries: Vec::new(),
                first_episode,
                first_frame,
            });
        }
        if let Some(j) = jobs.last_mut() {
            j.entries.push(e.clone());
        }
        first_episode += 1;
        // Saturating: a dataset.json's count is checked against the shard only when read.
        first_frame = first_frame.saturating_add(e.num_steps);
    }
    let pool = crate::pipeline::run::Pool::new(o.jobs.max(1));
    let results = pool.map(&jobs, |j| write_file(ds, o, &target, j, on_episode));
    let mut done = Done {
        not_exported,
        ..Done::default()
    };
    let mut metas = Vec::new();
    for (j, r) in jobs.iter().zip(results) {
        match r {
            Ok((receipt, kept)) => {
                done.kept += if kept { j.entries.len() as u64 } else { 0 };
                done.files += receipt.files.len() as u64;
                done.bytes += receipt.bytes;
                metas.extend(receipt.episodes);
            }
            Err((at, reason)) => {
                // A data file and its videos are written whole or not at all: all its
                // episodes are skipped with the one that failed named.
                for e in &j.entries {
                    done.skipped.push(Skipped {
                        episode_index: e.episode_index,
                        identity: e.identity.clone(),
                        reason: if e.episode_index == at {
                            format!(
                                "{reason} (data file {} is not written; rerun to retry)",
                                j.file
                            )
                        } else {
                            format!(
                                "in data file {} with episode {}, which failed (rerun to retry)",
                                j.file, at
                            )
                        },
                    });
                }
            }
        }
    }
    if done.skipped.is_empty() {
        let splits: Vec<&str> = entries.iter().map(|e| e.split.as_str()).collect();
        write_meta(&target, &order, &metas, &splits, total_frames(entries))?;
        done.files += 4;
    }
    Ok(done)
}

fn total_frames(entries: &[EpisodeEntry]) -> u64 {
    entries
        .iter()
        .fold(0u64, |n, e| n.saturating_add(e.num_steps))
}

/// The data files' schema: LeRobot's defaults, the numeric step columns as they are, and
/// the audio window.
fn data_schema(steps_batch: &RecordBatch, numeric: &[steps::Column], window: usize) -> Arc<Schema> {
    let mut fields = vec![
        Field::new("timestamp", DataType::Float32, false),
        Field::new("frame_index", DataType::Int64, false),
        Field::new("episode_index", DataType::Int64, false),
        Field::new("index", DataType::Int64, false),
        Field::new("task_index", DataType::Int64, false),
    ];
    for c in numeric {
        let f = steps_batch.schema().field(c.index).clone();
        fields.push(Field::new(f.name(), lerobot_type(f.data_type()), true));
    }
    fields.push(Field::new(
        "observation.audio",
        DataType::FixedSizeList(
            Arc::new(Field::new("item", DataType::Float32, true)),
            window as i32,
        ),
        true,
    ));
    Arc::new(Schema::new(fields))
}

/// A camera's LeRobot key: `observation.images.<view>`, the prefix LeRobot's own datasets
/// use and its policies look for (`observation.image_3` becomes `observation.images.image_3`).
pub(super) fn video_key(column: &str) -> String {
    let view = column.strip_prefix("observation.").unwrap_or(column);
    format!("observation.images.{view}")
}

/// The column type LeRobot reads for a step column: LeRobot maps a feature of shape `[1]` to
/// a scalar (`datasets.Value`), so one-element lists are written as their element; longer
/// lists stay fixed-size lists (`datasets.Sequence(length=n)`).
fn lerobot_type(dt: &DataType) -> DataType {
    match dt {
        DataType::FixedSizeList(f, 1) => f.data_type().clone(),
        d => d.clone(),
    }
}

/// A step column as [`lerobot_type`] has it.
fn lerobot_column(col: &arrow_array::ArrayRef) -> arrow_array::ArrayRef {
    use arrow_array::cast::AsArray as _;
    match col.data_type() {
        DataType::FixedSizeList(_, 1) => {
            // values() ignores a slice's offset: take this array's own rows.
            let l = col.as_fixed_size_list();
            let start = if l.is_empty() {
                0
            } else {
                l.value_offset_at(0)
            };
            l.values().slice(start, l.len())
        }
        _ => col.clone(),
    }
}

/// The episode (by index) that failed a data file, and why.
type FileError = (u64, String);

/// Writes one data file, its videos and its episodes' WAVs (or keeps those a finished
/// earlier run wrote); true when kept.
fn write_file(
    ds: &Dataset,
    o: &ExportOptions,
    t: &Target,
    j: &FileJob,
    on_episode: &(dyn Fn() + Sync),
) -> std::result::Result<(FileReceipt, bool), FileError> {
    let receipt_path = o
        .out
        .join(".receipts")
        .join(&t.name)
        .join(format!("file-{:06}.json.gz", j.file));
    let first = j.entries[0].clone();
    let err = |e: &EpisodeEntry, m: String| (e.episode_index, m);
    if let Ok(r) = read_receipt(&receipt_path) {
        let intact = r
            .files
            .iter()
            .all(|(p, n)| std::fs::metadata(t.root.join(p)).is_ok_and(|m| m.len() == *n));
        if intact {
            for _ in &j.entries {
                on_episode();
            }
            return Ok((r, true));
        }
    }
    let data_rel = path_of("data", j.file, "parquet");
    let create = |rel: &str| -> std::result::Result<AtomicFile, FileError> {
        let p = t.root.join(rel);
        if let Some(dir) = p.parent() {
            crate::paths::create_dirs(dir)
                .map_err(|e| err(&first, format!("{}: {e}", dir.display())))?;
        }
        AtomicFile::create(&p).map_err(|e| err(&first, format!("{}: {e}", p.display())))
    };
    let data_file = create(&data_rel)?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .set_created_by(format!("openx-sound {}", env!("CARGO_PKG_VERSION")))
        .build();
    let mut data = parquet::arrow::ArrowWriter::try_new(data_file, t.schema.clone(), Some(props))
        .map_err(|e| err(&first, e.to_string()))?;
    let mut videos = Vec::new();
    for c in &t.cameras {
        let rel = path_of(&format!("videos/{}", video_key(&c.name)), j.file, "mp4");
        let f = create(&rel)?;
        let (w, h) = t.sizes[&c.name];
        let v = crate::media::video::VideoWriter::create(f.temp_path(), w, h, t.fps)
            .map_err(|m| err(&first, m))?;
        videos.push((rel, f, v));
    }
    let mut receipt = FileReceipt {
        bytes: 0,
        files: Vec::new(),
        episodes: Vec::new(),
    };
    let (mut episode, mut frame) = (j.first_episode, j.first_frame);
    let mut video_frames = 0u64;
    for e in &j.entries {
        let ep = ds
            .episode(e.episode_index)
            .map_err(|x| err(e, x.to_string()))?;
        let mut meta = rows::episode_meta(t, &ep, episode, frame).map_err(|m| err(e, m))?;
        meta.file = j.file;
        for ((_, _, v), c) in videos.iter_mut().zip(&t.cameras) {
            let stat =
                push_frames(v, &ep, c).map_err(|m| err(e, format!("camera {}: {m}", c.name)))?;
            meta.stats.insert(video_key(&c.name), stat);
            let from = video_frames as f64 / t.fps as f64;
            let to = (video_frames + ep.num_steps()) as f64 / t.fps as f64;
            meta.videos.insert(video_key(&c.name), (from, to));
        }
        rows::write_rows(&mut data, t, &ep, episode, frame).map_err(|m| err(e, m))?;
        let wav = format!(
            "audio/chunk-{:03}/episode-{episode:06}.wav",
            episode as usize / CHUNKS_SIZE
        );
        let n = write_wav(&t.root.join(&wav), &ep.audio).map_err(|m| err(e, m))?;
        receipt.files.push((wav, n));
        receipt.episodes.push(meta);
        video_frames += ep.num_steps();
        episode += 1;
        frame += ep.num_steps();
        on_episode();
    }
    let mut data_file = data.into_inner().map_err(|x| err(&first, x.to_string()))?;
    std::io::Write::flush(&mut data_file).map_err(|x| err(&first, x.to_string()))?;
    data_file.commit().map_err(|x| err(&first, x.to_string()))?;
    let n = std::fs::metadata(t.root.join(&data_rel))
        .map(|m| m.len())
        .unwrap_or(0);
    receipt.files.push((data_rel, n));
    for (rel, f, v) in videos {
        v.finish().map_err(|m| err(&first, m))?;
        let n = std::fs::metadata(f.temp_path())
            .map(|m| m.len())
            .unwrap_or(0);
        f.commit().map_err(|x| err(&first, x.to_string()))?;
        receipt.files.push((rel, n));
    }
    receipt.bytes = receipt.files.iter().map(|(_, n)| n).sum();
    if let Some(dir) = receipt_path.parent() {
        crate::paths::create_dirs(dir)
            .map_err(|x| err(&first, format!("{}: {x}", dir.display())))?;
    }
    write_receipt(&receipt_path, &receipt).map_err(|x| err(&first, x.to_string()))?;
    Ok((receipt, false))
}

/// Largest receipt read back, decompressed: a data file of 1000 episodes with a 512-d
/// feature is about 60 MB of stats.
const RECEIPT_LIMIT: u64 = 256 << 20;

/// Writes a data file's receipt: compact JSON, gzip'd. Its stats are what `meta/` is made of
/// when a rerun keeps the file; pretty JSON of a 512-d embedding's stats was a quarter of
/// a Bridge export (8.5 of 31.9 MB).
fn write_receipt(path: &Path, r: &FileReceipt) -> std::io::Result<()> {
    use std::io::Write as _;
    let json = serde_json::to_vec(r).map_err(std::io::Error::other)?;
    let mut f = AtomicFile::create(path)?;
    {
        let mut gz = flate2::write::GzEncoder::new(&mut f, flate2::Compression::default());
        gz.write_all(&json)?;
        gz.finish()?;
    }
    f.commit()
}

/// A receipt [`write_receipt`] wrote; any other content is an error (the file is remade).
fn read_receipt(path: &Path) -> std::io::Result<FileReceipt> {
    use std::io::Read as _;
    let gz = flate2::read::GzDecoder::new(std::fs::File::open(path)?);
    let mut json = Vec::new();
    gz.take(RECEIPT_LIMIT).read_to_end(&mut json)?;
    serde_json::from_slice(&json).map_err(std::io::Error::other)
}

/// Decodes one camera's frames into the video and returns their stats.
fn push_frames(
    v: &mut crate::media::video::VideoWriter,
    ep: &EpisodeData,
    c: &steps::Column,
) -> std::result::Result<Stat, String> {
    let mut hist = [[0u64; 256]; 3];
    let mut px = Vec::new();
    for k in 0..ep.num_steps() as usize {
        let bytes = steps::image(&ep.steps, c, k).ok_or(format!("no frame {k}"))?;
        let (w, h) = crate::transform::frames::decode_rgb8_into(&bytes, &mut px)
            .map_err(|e| format!("frame {k}: {e}"))?;
        if (w, h) != (v.width, v.height) {
            return Err(format!(
                "frame {k} is {w}x{h}, the video is {}x{}",
                v.width, v.height
            ));
        }
        for p in px.chunks_exact(3) {
            for ch in 0..3 {
                hist[ch][p[ch] as usize] += 1;
            }
        }
        v.push(&px)?;
    }
    Ok(image_stat(&hist, ep.num_steps()))
}

/// The whole track as a 32-bit float WAV at 16 kHz; returns its size.
fn write_wav(path: &Path, audio: &[f32]) -> std::result::Result<u64, String> {
    let fail = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    if let Some(dir) = path.parent() {
        crate::paths::create_dirs(dir).map_err(|e| fail(&e))?;
    }
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: crate::time::SAMPLE_RATE,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut file = AtomicFile::create(path).map_err(|e| fail(&e))?;
    {
        let mut w = hound::WavWriter::new(&mut file, spec).map_err(|e| fail(&e))?;
        for &x in audio {
            w.write_sample(x).map_err(|e| fail(&e))?;
        }
        w.finalize().map_err(|e| fail(&e))?;
    }
    file.commit().map_err(|e| fail(&e))?;
    std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|e| fail(&e))
}

fn write_parquet(path: &Path, batch: RecordBatch) -> std::io::Result<()> {
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .set_created_by(format!("openx-sound {}", env!("CARGO_PKG_VERSION")))
        .build();
    let file = AtomicFile::create(path)?;
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), Some(props))
        .map_err(std::io::Error::other)?;
    w.write(&batch).map_err(std::io::Error::other)?;
    let mut f = w.into_inner().map_err(std::io::Error::other)?;
    std::io::Write::flush(&mut f)?;
    f.commit()
}
