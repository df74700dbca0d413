//! Parquet shards: the steps table and the episodes table of one source dataset, one row group per episode.
//!
//! Table design (schemas/README.md has every column):
//! * `steps-NNNNN.parquet`: one row per control step, sorted by `episode_index, frame_index`,
//!   one row group per episode (a loader fetches a step or an episode by reading one row
//!   group). Every step feature of the source is a column (`/` in keys becomes `.`): camera
//!   views as their original encoded bytes in the HF `Image` struct, tensors with their
//!   dtype (`fixed_size_list` when the shape is fixed; the shape is in the field metadata).
//!   Each row also carries its audio boundaries `audio_start = n_t`, `audio_end = n_{t+1}`.
//! * `episodes-NNNNN.parquet`: one row per episode with the 16 kHz audio (exactly N float32
//!   samples), the step boundaries, loudness figures, provenance (source dataset/version/
//!   split, shard file, record index, byte offset, sha256 of the source record, model pack id
//!   and hash, seeds) and every episode-level source feature.
//!
//! Both files carry the schema version and the HF `datasets` feature types in the Arrow
//! schema metadata and, for non-Arrow readers, in the Parquet key-value metadata. Files are
//! hashed while written and appear under their final name only when complete (atomic).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use arrow_schema::{DataType, Schema as ArrowSchema, SchemaRef};
use parquet::arrow::arrow_writer::ArrowColumnChunk;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use serde_json::json;
use sha2::{Digest, Sha256};

use crate::time::Rate;

mod columns;
mod encode;
mod schema;
use columns::*;
pub use encode::*;
pub use schema::*;

/// Version of the table layout; stored in every file and in dataset.json.
pub const SCHEMA_VERSION: &str = "openx-sound/1";
/// Metadata key of our own description of a file.
pub const META_KEY: &str = "openx_sound";

/// Why writing failed: fatal for the build (disk, permissions), unlike bad episodes.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error("{message}: {source}\n  file: {}", path.display())]
    Io {
        message: String,
        source: std::io::Error,
        path: PathBuf,
    },
    #[error("parquet: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
    #[error("arrow: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),
    #[error("episode {identity}: {message}")]
    Episode { identity: String, message: String },
}

/// Everything about an episode the episodes table records besides its source features.
#[derive(Debug, Clone)]
pub struct EpisodeRow<'a> {
    pub episode_index: i64,
    /// Global index of the episode's first step.
    pub first_step_index: i64,
    pub dataset: &'a str,
    pub dataset_version: &'a str,
    pub control: Rate,
    pub camera: &'a str,
    pub pack_id: &'a str,
    pub pack_version: &'a str,
    pub pack_sha256: &'a str,
    pub seed: u64,
    /// The episode's skill (`manifests/skills.yaml`).
    pub skill: &'a str,
}

/// Counts and checksum of one finished file.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FileSummary {
    /// Path relative to the dataset root.
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
    pub rows: u64,
    pub row_groups: u64,
}

/// Passes writes through to `inner` while hashing them (sha256) and counting bytes.
pub(crate) struct HashingWriter<W> {
    pub(crate) inner: W,
    pub(crate) hasher: Sha256,
    pub(crate) bytes: u64,
}

impl<W> HashingWriter<W> {
    pub(crate) fn new(inner: W) -> HashingWriter<W> {
        HashingWriter {
            inner,
            hasher: Sha256::new(),
            bytes: 0,
        }
    }
}

impl<W: Write> Write for HashingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

struct TableWriter {
    writer: SerializedFileWriter<HashingWriter<crate::atomic::AtomicFile>>,
    rel: String,
    rows: u64,
    row_groups: u64,
}

/// Values per row from which a tensor column is compressed.
const LARGE_TENSOR: i32 = 1024;

fn properties(schema: &SchemaRef) -> WriterProperties {
    use parquet::file::properties::EnabledStatistics;
    // Only columns where it pays are compressed. Per-step scalars and small vectors are a few
    // hundred bytes per row group, already shrunk by dictionary/RLE encoding, and a zstd
    // context per column chunk (one chunk per episode) cost more time than they saved bytes.
    let mut b = WriterProperties::builder()
        .set_compression(Compression::UNCOMPRESSED)
        // Row groups are cut by hand, one per episode.
        .set_max_row_group_row_count(Some(usize::MAX))
        .set_max_row_group_bytes(None)
        // Row-group statistics, not page ones: a row group is one episode, so they prune as
        // well, and the writer holds less per row group until the footer.
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_created_by(format!("openx-sound {}", env!("CARGO_PKG_VERSION")));
    let zstd1 = Compression::ZSTD(ZstdLevel::try_new(1).unwrap_or_default());
    // Settings go by the Parquet leaf columns the Arrow writer makes, so the paths match
    // (a list's leaf is `name.list.item`).
    // (A schema Parquet cannot hold fails, with its reason, when the writer is created.)
    let leaves = match parquet::arrow::ArrowSchemaConverter::new().convert(schema) {
        Ok(d) => d.columns().to_vec(),
        Err(_) => Vec::new(),
    };
    for leaf in leaves {
        let path = leaf.path().clone();
        let parts = path.parts();
        let top = parts.first().map(String::as_str).unwrap_or_default();
        let field = schema.field_with_name(top).ok();
        // Min/max of JPEG bytes or of list values (audio, state, action) prune nothing, and
        // their values and level histograms would be held per row group until the footer.
        if leaf.max_rep_level() > 0
            || matches!(field.map(|f| f.data_type()), Some(DataType::Struct(_)))
        {
            b = b.set_column_statistics_enabled(path.clone(), EnabledStatistics::None);
        }
        match field.map(|f| f.data_type()) {
            // Float audio is noise-like: dictionaries never help and plain zstd barely does,
            // but byte-stream-split (exponent bytes together) compresses, cheaply.
            Some(_) if top == "audio" => {
                b = b
                    .set_column_dictionary_enabled(path.clone(), false)
                    .set_column_encoding(path.clone(), parquet::basic::Encoding::BYTE_STREAM_SPLIT)
                    .set_column_compression(path, zstd1);
            }
            // Large per-step tensors (depth maps, point clouds) are worth zstd.
            Some(DataType::FixedSizeList(_, n)) if *n >= LARGE_TENSOR => {
                b = b.set_column_compression(path, zstd1);
            }
            // Encoded images are already compressed: store them as they are.
            Some(DataType::Struct(_)) if parts.last().is_some_and(|p| p == "bytes") => {
                b = b
                    .set_column_compression(path.clone(), Compression::UNCOMPRESSED)
                    .set_column_dictionary_enabled(path, false);
            }
            _ => {}
        }
    }
    // Also in the Parquet key-value metadata, for readers that do not decode ARROW:schema; sorted for stable bytes.
    let mut kv: Vec<KeyValue> = schema
        .metadata()
        .iter()
        .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
        .collect();
    kv.sort_by(|a, b| a.key.cmp(&b.key));
    b.set_key_value_metadata(Some(kv)).build()
}

impl TableWriter {
    fn create(root: &Path, rel: String, schema: &SchemaRef) -> Result<TableWriter, SinkError> {
        let path = root.join(&rel);
        let io = |e, m: &str| SinkError::Io {
            message: m.into(),
            source: e,
            path: path.clone(),
        };
        if let Some(dir) = path.parent() {
            crate::paths::create_dirs(dir).map_err(|e| io(e, "cannot create the shard folder"))?;
        }
        let file =
            crate::atomic::AtomicFile::create(&path).map_err(|e| io(e, "cannot create shard"))?;
        let w = HashingWriter::new(file);
        // The writer only appends column chunks that workers encoded (see `Encoder`).
        let (writer, _) = ArrowWriter::try_new(w, schema.clone(), Some(properties(schema)))?
            .into_serialized_writer()?;
        Ok(TableWriter {
            writer,
            rel,
            rows: 0,
            row_groups: 0,
        })
    }

    fn append_group(&mut self, chunks: Vec<ArrowColumnChunk>, rows: u64) -> Result<(), SinkError> {
        let mut rg = self.writer.next_row_group()?;
        for c in chunks {
            c.append_to_row_group(&mut rg)?;
        }
        rg.close()?;
        self.rows += rows;
        self.row_groups += 1;
        Ok(())
    }

    fn finish(self, root: &Path) -> Result<FileSummary, SinkError> {
        let path = root.join(&self.rel);
        let hw = self.writer.into_inner()?;
        let summary = FileSummary {
            path: self.rel,
            sha256: hex::encode(hw.hasher.finalize()),
            bytes: hw.bytes,
            rows: self.rows,
            row_groups: self.row_groups,
        };
        hw.inner.commit().map_err(|e| SinkError::Io {
            message: "cannot commit shard (disk full?)".into(),
            source: e,
            path,
        })?;
        Ok(summary)
    }
}

/// Writes one shard (a steps file and an episodes file) of one dataset.
pub struct ShardWriter {
    root: PathBuf,
    steps: TableWriter,
    episodes: TableWriter,
}

/// File names of shard `index` of a dataset, relative to the dataset root.
pub fn shard_paths(dataset: &str, index: usize) -> (String, String) {
    (
        format!("data/{dataset}/steps-{index:05}.parquet"),
        format!("data/{dataset}/episodes-{index:05}.parquet"),
    )
}

impl ShardWriter {
    pub fn create(
        root: &Path,
        dataset: &str,
        index: usize,
        schemas: TableSchemas,
    ) -> Result<ShardWriter, SinkError> {
        let (s, e) = shard_paths(dataset, index);
        let steps = TableWriter::create(root, s, &schemas.steps)?;
        let episodes = TableWriter::create(root, e, &schemas.episodes)?;
        Ok(ShardWriter {
            root: root.to_path_buf(),
            steps,
            episodes,
        })
    }

    /// Appends one encoded episode: its steps as one row group, its episode row as another.
    pub fn append(&mut self, e: Encoded) -> Result<(), SinkError> {
        self.steps.append_group(e.steps, e.steps_rows)?;
        self.episodes.append_group(e.episodes, 1)?;
        Ok(())
    }

    /// Path of the steps file, relative to the dataset root.
    pub fn steps_file(&self) -> &str {
        &self.steps.rel
    }

    pub fn rows(&self) -> (u64, u64) {
        (self.steps.rows, self.episodes.rows)
    }

    /// Writes both footers, fsyncs and renames both files into place.
    pub fn finish(self) -> Result<(FileSummary, FileSummary), SinkError> {
        let steps = self.steps.finish(&self.root)?;
        let episodes = self.episodes.finish(&self.root)?;
        Ok((steps, episodes))
    }
}

/// The Arrow schema as plain JSON (name, type, nullability, metadata), for the promised-schema snapshot.
pub fn schema_json(schema: &ArrowSchema) -> serde_json::Value {
    fn dt(d: &DataType) -> serde_json::Value {
        match d {
            DataType::FixedSizeList(f, n) => {
                json!({"fixed_size_list": dt(f.data_type()), "size": n})
            }
            DataType::List(f) => json!({"list": dt(f.data_type())}),
            DataType::Struct(fs) => {
                json!({"struct": fs.iter().map(|f| json!({"name": f.name(), "type": dt(f.data_type())})).collect::<Vec<_>>()})
            }
            other => json!(format!("{other}").to_lowercase()),
        }
    }
    json!(schema
        .fields()
        .iter()
        .map(|f| {
            let meta: BTreeMap<_, _> = f.metadata().iter().collect();
            json!({"name": f.name(), "type": dt(f.data_type()), "nullable": f.is_nullable(), "metadata": meta})
        })
        .collect::<Vec<_>>())
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::{FixedSizeListArray, Float32Array, Int64Array, RecordBatch};
    use arrow_buffer::OffsetBuffer;
    use arrow_schema::{Field, Fields};
    use parquet::file::reader::{FileReader, SerializedFileReader};
    use std::sync::Arc;

    #[test]
    fn a_feature_whose_column_is_taken_gets_source_before_it_until_free() {
        use crate::model::{DType, LeafKind};
        let leaf = |k: &str| crate::sink::rlds::leaf(k, LeafKind::Tensor, DType::Int64, &[], "");
        // "a/b" and "a.b" share a plain name; "skill" is reserved; "source/skill" is the
        // name a renamed "skill" would take, so that one goes one prefix further.
        let leaves = [
            leaf("a/b"),
            leaf("a.b"),
            leaf("skill"),
            leaf("source/skill"),
        ];
        let names = column_names(&leaves, "", &["skill".to_string()]);
        assert_eq!(
            names,
            ["a.b", "source.a.b", "source.source.skill", "source.skill"]
        );
    }

    #[test]
    fn large_tensors_and_audio_are_compressed_and_only_scalars_carry_statistics() {
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        let image = Fields::from(vec![
            Field::new("bytes", DataType::Binary, true),
            Field::new("path", DataType::Utf8, true),
        ]);
        let schema = Arc::new(ArrowSchema::new(vec![
            Field::new("episode_index", DataType::Int64, false),
            Field::new(
                "depth",
                DataType::FixedSizeList(item.clone(), LARGE_TENSOR),
                true,
            ),
            Field::new("state", DataType::FixedSizeList(item.clone(), 8), true),
            Field::new("audio", DataType::List(item.clone()), true),
            Field::new("image", DataType::Struct(image.clone()), true),
        ]));
        let rows = 3;
        let floats = |n: usize| Arc::new(Float32Array::from(vec![0.25f32; n]));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from(vec![7i64; rows])),
                Arc::new(
                    FixedSizeListArray::try_new(
                        item.clone(),
                        LARGE_TENSOR,
                        floats(rows * LARGE_TENSOR as usize),
                        None,
                    )
                    .unwrap(),
                ),
                Arc::new(
                    FixedSizeListArray::try_new(item.clone(), 8, floats(rows * 8), None).unwrap(),
                ),
                Arc::new(
                    arrow_array::ListArray::try_new(
                        item,
                        OffsetBuffer::from_lengths([4000, 4000, 4000]),
                        floats(12000),
                        None,
                    )
                    .unwrap(),
                ),
                Arc::new(
                    arrow_array::StructArray::try_new(
                        image,
                        vec![
                            Arc::new(arrow_array::BinaryArray::from(vec![
                                &b"\xff\xd8jpeg"[..];
                                rows
                            ])),
                            Arc::new(arrow_array::StringArray::from(vec![""; rows])),
                        ],
                        None,
                    )
                    .unwrap(),
                ),
            ],
        )
        .unwrap();
        let mut w =
            ArrowWriter::try_new(Vec::new(), schema.clone(), Some(properties(&schema))).unwrap();
        w.write(&batch).unwrap();
        let mut file = tempfile::tempfile().unwrap();
        file.write_all(&w.into_inner().unwrap()).unwrap();
        let reader = SerializedFileReader::new(file).unwrap();
        let rg = reader.metadata().row_group(0);
        let got: Vec<(String, Compression, bool)> = rg
            .columns()
            .iter()
            .map(|c| {
                (
                    c.column_path().string(),
                    c.compression(),
                    c.statistics().is_some(),
                )
            })
            .collect();
        let zstd = Compression::ZSTD(ZstdLevel::try_new(1).unwrap());
        let plain = Compression::UNCOMPRESSED;
        assert_eq!(
            got,
            vec![
                ("episode_index".to_string(), plain, true),
                ("depth.list.item".to_string(), zstd, false),
                ("state.list.item".to_string(), plain, false),
                ("audio.list.item".to_string(), zstd, false),
                ("image.bytes".to_string(), plain, false),
                ("image.path".to_string(), plain, false),
            ]
        );
    }
}
