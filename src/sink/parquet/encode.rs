//! An episode to its encoded row groups, off the writer's thread: the batches and their column chunks.

use super::*;
use crate::model::{AudioTrack, Episode};
use arrow_array::{
    Array, ArrayRef, Float32Array, Float64Array, Int32Array, Int64Array, ListArray, RecordBatch,
    StringArray, UInt64Array,
};
use arrow_buffer::{OffsetBuffer, ScalarBuffer};
use arrow_schema::{DataType, Field, SchemaRef};
use parquet::arrow::arrow_writer::{compute_leaves, ArrowColumnChunk, ArrowRowGroupWriterFactory};
use parquet::arrow::ArrowWriter;
use std::sync::Arc;

/// One episode encoded as Parquet column chunks (steps row group + episode row group).
pub struct Encoded {
    pub(super) steps: Vec<ArrowColumnChunk>,
    pub(super) episodes: Vec<ArrowColumnChunk>,
    pub(super) steps_rows: u64,
}

/// Encodes episodes for one dataset's tables; one per worker thread. The column-writer
/// factories come from throwaway writers with the same schema and properties as the real
/// files, so the chunks are exactly what an ArrowWriter would have written.
pub struct Encoder {
    schemas: TableSchemas,
    steps: ArrowRowGroupWriterFactory,
    episodes: ArrowRowGroupWriterFactory,
}

pub(super) fn factory(schema: &SchemaRef) -> Result<ArrowRowGroupWriterFactory, SinkError> {
    let (_, f) = ArrowWriter::try_new(Vec::new(), schema.clone(), Some(properties(schema)))?
        .into_serialized_writer()?;
    Ok(f)
}

pub(super) fn encode_batch(
    factory: &ArrowRowGroupWriterFactory,
    batch: &RecordBatch,
) -> Result<Vec<ArrowColumnChunk>, SinkError> {
    let mut writers = factory.create_column_writers(0)?.into_iter();
    let mut chunks = Vec::new();
    for (field, array) in batch.schema().fields().iter().zip(batch.columns()) {
        for leaf in compute_leaves(field, array)? {
            let mut w = writers.next().ok_or_else(|| {
                SinkError::Parquet(parquet::errors::ParquetError::General(
                    "column writer count".into(),
                ))
            })?;
            w.write(&leaf)?;
            chunks.push(w.close()?);
        }
    }
    Ok(chunks)
}

impl Encoder {
    pub fn new(schemas: TableSchemas) -> Result<Encoder, SinkError> {
        Ok(Encoder {
            steps: factory(&schemas.steps)?,
            episodes: factory(&schemas.episodes)?,
            schemas,
        })
    }

    /// Encodes one episode (both tables) into column chunks, ready for `ShardWriter::append`.
    /// Runs on worker threads; everything that can fail for this episode fails here, before
    /// the writer sees it, so a bad episode never leaves a partial row group. Takes the
    /// track: its samples become the audio column's buffer as they are, not a copy (4 bytes
    /// a sample of an episode's peak memory).
    pub fn encode(
        &self,
        ep: &Episode,
        track: AudioTrack,
        row: &EpisodeRow,
        steps_file: &str,
    ) -> Result<Encoded, SinkError> {
        let steps_batch = self.steps_batch(ep, &track, row)?;
        let episodes_batch = self.episodes_batch(ep, track, row, steps_file)?;
        if steps_batch.num_rows() != ep.num_steps || episodes_batch.num_rows() != 1 {
            return Err(SinkError::Episode {
                identity: ep.identity.clone(),
                message: "row counts".into(),
            });
        }
        Ok(Encoded {
            steps: encode_batch(&self.steps, &steps_batch)?,
            episodes: encode_batch(&self.episodes, &episodes_batch)?,
            steps_rows: steps_batch.num_rows() as u64,
        })
    }

    fn steps_batch(
        &self,
        ep: &Episode,
        track: &AudioTrack,
        row: &EpisodeRow,
    ) -> Result<RecordBatch, SinkError> {
        let t = ep.num_steps;
        let r = row.control;
        let mut cols: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(vec![row.episode_index; t])),
            Arc::new(Int64Array::from((0..t as i64).collect::<Vec<_>>())),
            Arc::new(Int64Array::from(
                (0..t as i64)
                    .map(|k| row.first_step_index + k)
                    .collect::<Vec<_>>(),
            )),
            Arc::new(Float64Array::from(
                (0..t)
                    .map(|k| k as f64 * r.den() as f64 / r.num() as f64)
                    .collect::<Vec<_>>(),
            )),
            Arc::new(Int64Array::from(
                track.boundaries[..t]
                    .iter()
                    .map(|&b| b as i64)
                    .collect::<Vec<_>>(),
            )),
            Arc::new(Int64Array::from(
                track.boundaries[1..=t]
                    .iter()
                    .map(|&b| b as i64)
                    .collect::<Vec<_>>(),
            )),
        ];
        let fixed = cols.len();
        for (i, leaf) in self.schemas.step_leaves.iter().enumerate() {
            let field = self.schemas.steps.field(fixed + i);
            cols.push(column_array(
                ep.steps.iter().find(|c| c.leaf.key == leaf.key),
                field,
                t,
                &ep.identity,
            )?);
        }
        Ok(RecordBatch::try_new(self.schemas.steps.clone(), cols)?)
    }

    fn episodes_batch(
        &self,
        ep: &Episode,
        mut track: AudioTrack,
        row: &EpisodeRow,
        steps_file: &str,
    ) -> Result<RecordBatch, SinkError> {
        let s = &ep.source;
        let str1 = |v: &str| Arc::new(StringArray::from(vec![v])) as ArrayRef;
        let i64_1 = |v: i64| Arc::new(Int64Array::from(vec![v])) as ArrayRef;
        let f32_1 = |v: f32| Arc::new(Float32Array::from(vec![v])) as ArrayRef;
        let list = |item: DataType, values: ArrayRef| -> Result<ArrayRef, SinkError> {
            let n = values.len() as i32;
            Ok(Arc::new(ListArray::try_new(
                Arc::new(Field::new("item", item, true)),
                OffsetBuffer::new(ScalarBuffer::from(vec![0, n])),
                values,
                None,
            )?))
        };
        let st = track.stats.clone();
        let sync = track.sync;
        let samples = track.samples.len();
        let mut cols: Vec<ArrayRef> = vec![
            i64_1(row.episode_index),
            str1(row.dataset),
            str1(row.dataset_version),
            str1(&s.split),
            str1(&ep.identity),
            str1(&s.shard),
            i64_1(s.record_index as i64),
            i64_1(s.offset as i64),
            str1(&ep.sha256_hex()),
            i64_1(ep.num_steps as i64),
            str1(&row.control.to_string()),
            i64_1(row.control.num() as i64),
            i64_1(row.control.den() as i64),
            str1(row.camera),
            Arc::new(StringArray::from(vec![ep.instruction()])),
            str1(row.skill),
            Arc::new(Int32Array::from(vec![track.sample_rate as i32])),
            i64_1(samples as i64),
            list(
                DataType::Float32,
                Arc::new(Float32Array::from(std::mem::take(&mut track.samples))),
            )?,
            list(
                DataType::Int64,
                Arc::new(Int64Array::from(
                    track
                        .boundaries
                        .iter()
                        .map(|&b| b as i64)
                        .collect::<Vec<_>>(),
                )),
            )?,
            f32_1(st.peak),
            f32_1(st.rms_dbfs),
            f32_1(st.clip_fraction),
            f32_1(st.silent_fraction),
            Arc::new(Float32Array::from(vec![sync.map(|s| s.offset_ms)])),
            Arc::new(Float32Array::from(vec![sync.map(|s| s.correlation)])),
            Arc::new(Float32Array::from(vec![sync.map(|s| s.peak_to_sidelobe)])),
            Arc::new(Float32Array::from(vec![sync.map(|s| s.resolution_ms)])),
            Arc::new(StringArray::from(vec![sync.map(|s| s.verdict.as_str())])),
            str1(row.pack_id),
            str1(row.pack_version),
            str1(row.pack_sha256),
            Arc::new(UInt64Array::from(vec![row.seed])),
            list(
                DataType::UInt64,
                Arc::new(UInt64Array::from(
                    track.windows.iter().map(|w| w.seed).collect::<Vec<_>>(),
                )),
            )?,
            list(
                DataType::Int64,
                Arc::new(Int64Array::from(
                    track
                        .windows
                        .iter()
                        .map(|w| w.start_sample as i64)
                        .collect::<Vec<_>>(),
                )),
            )?,
            str1(steps_file),
        ];
        let fixed = cols.len();
        for (i, leaf) in self.schemas.episode_leaves.iter().enumerate() {
            let field = self.schemas.episodes.field(fixed + i);
            cols.push(column_array(
                ep.meta.iter().find(|c| c.leaf.key == leaf.key),
                field,
                1,
                &ep.identity,
            )?);
        }
        Ok(RecordBatch::try_new(self.schemas.episodes.clone(), cols)?)
    }
}
