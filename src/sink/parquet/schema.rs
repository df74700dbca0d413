//! The tables' Arrow schemas: source leaves to fields, the fixed columns, the HF feature types in the metadata.

use super::*;
use crate::model::{DType, Leaf, LeafKind};
use crate::source::features::Schema;
use crate::time::Rate;
use arrow_schema::{DataType, Field, Fields, Schema as ArrowSchema, SchemaRef};
use serde_json::json;
use std::sync::Arc;

/// Plain column name of a source feature: the key without the step prefix, `/` → `.`.
pub fn column_name(leaf: &Leaf, steps_prefix: &str) -> String {
    leaf.short_key(steps_prefix).replace('/', ".")
}

/// Prefix of a source feature's column when its plain name is one openx-sound adds (or an
/// earlier feature's): `source.skill` for an episode feature `skill`.
pub const SOURCE_PREFIX: &str = "source.";

/// The columns openx-sound adds to every steps table (schemas/README.md).
pub fn reserved_step_columns() -> Vec<String> {
    step_fixed_fields()
        .iter()
        .map(|(f, _)| f.name().clone())
        .collect()
}

/// The columns openx-sound adds to every episodes table (schemas/README.md).
pub fn reserved_episode_columns() -> Vec<String> {
    episode_fixed_fields()
        .iter()
        .map(|(f, _)| f.name().clone())
        .collect()
}

/// The column of each of `leaves` in a table whose own columns are `reserved`: its plain
/// name, or, when that is reserved or an earlier feature's, `source.` before it (again,
/// until free). No source feature fails a build or vanishes, and the project's columns
/// keep their names.
pub fn column_names(leaves: &[Leaf], steps_prefix: &str, reserved: &[String]) -> Vec<String> {
    let plain: Vec<String> = leaves
        .iter()
        .map(|l| column_name(l, steps_prefix))
        .collect();
    let mut taken: std::collections::BTreeSet<String> = reserved.iter().cloned().collect();
    // A plain name that is free is its feature's, whatever comes before it.
    taken.extend(plain.iter().filter(|p| !reserved.contains(p)).cloned());
    let mut given = std::collections::BTreeSet::new();
    plain
        .iter()
        .map(|p| {
            if !reserved.contains(p) && given.insert(p.clone()) {
                return p.clone();
            }
            let mut name = format!("{SOURCE_PREFIX}{p}");
            while taken.contains(&name) {
                name = format!("{SOURCE_PREFIX}{name}");
            }
            taken.insert(name.clone());
            name
        })
        .collect()
}

/// The source features of `schema` written under another column than their plain name:
/// (feature key, column), steps first.
pub fn renamed_columns(schema: &Schema) -> Vec<(String, String)> {
    let prefix = schema.steps_prefix.clone().unwrap_or_default();
    let steps: Vec<Leaf> = schema.step_leaves().cloned().collect();
    let episodes: Vec<Leaf> = schema
        .leaves
        .iter()
        .filter(|l| !l.per_step)
        .cloned()
        .collect();
    let mut out = Vec::new();
    for (leaves, reserved) in [
        (steps, reserved_step_columns()),
        (episodes, reserved_episode_columns()),
    ] {
        for (l, c) in leaves.iter().zip(column_names(&leaves, &prefix, &reserved)) {
            if c != column_name(l, &prefix) {
                out.push((l.key.clone(), c));
            }
        }
    }
    out
}

pub(super) fn item_type(leaf: &Leaf, values_f64: bool) -> DataType {
    match leaf.dtype {
        DType::Bool => DataType::Boolean,
        DType::Uint64 => DataType::UInt64,
        DType::Float16 | DType::Float32 => DataType::Float32,
        // float64 with encoding none is float32 on disk (TFRecord has no doubles).
        DType::Float64 if values_f64 => DataType::Float64,
        DType::Float64 => DataType::Float32,
        DType::String => DataType::Utf8,
        _ => DataType::Int64,
    }
}

pub(super) fn image_struct() -> DataType {
    DataType::Struct(Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ]))
}

/// Arrow field (and HF feature type) of one source feature.
pub(super) fn feature_field(leaf: &Leaf, name: &str) -> (Field, serde_json::Value) {
    let encoded_f64 = leaf.dtype == DType::Float64 && leaf.encoding != crate::model::Encoding::None;
    let (dt, hf) = match leaf.kind {
        LeafKind::Image if leaf.dtype == DType::Float32 => (
            DataType::Binary,
            json!({"_type": "Value", "dtype": "binary"}),
        ),
        LeafKind::Image => (image_struct(), json!({"_type": "Image"})),
        LeafKind::Text => (DataType::Utf8, json!({"_type": "Value", "dtype": "string"})),
        LeafKind::ClassLabel => (DataType::Int64, json!({"_type": "Value", "dtype": "int64"})),
        LeafKind::Tensor => {
            let item = item_type(leaf, encoded_f64);
            let hf_item = json!({"_type": "Value", "dtype": hf_dtype(&item)});
            if leaf.shape.is_empty() {
                (item, hf_item)
            } else if let Some(n) = leaf.known_len() {
                (
                    DataType::FixedSizeList(Arc::new(Field::new("item", item, true)), n as i32),
                    json!({"_type": "List", "feature": hf_item, "length": n}),
                )
            } else {
                (
                    DataType::List(Arc::new(Field::new("item", item, true))),
                    json!({"_type": "List", "feature": hf_item}),
                )
            }
        }
    };
    let mut meta = std::collections::HashMap::new();
    meta.insert("source_key".to_string(), leaf.key.clone());
    meta.insert("source_dtype".to_string(), leaf.dtype.name().to_string());
    meta.insert("source_shape".to_string(), leaf.shape_string());
    // Nullable like pyarrow-written tables: HF `datasets` applies its feature types only to
    // fields equal to the ones it would write itself.
    (Field::new(name, dt, true).with_metadata(meta), hf)
}

pub(super) fn hf_dtype(dt: &DataType) -> &'static str {
    match dt {
        DataType::Boolean => "bool",
        DataType::Int32 => "int32",
        DataType::Int64 => "int64",
        DataType::UInt64 => "uint64",
        DataType::Float32 => "float32",
        DataType::Float64 => "float64",
        DataType::Utf8 => "string",
        _ => "binary",
    }
}

/// The two table schemas of one dataset, with the source leaves behind their columns.
#[derive(Debug, Clone)]
pub struct TableSchemas {
    pub steps: SchemaRef,
    pub episodes: SchemaRef,
    pub(super) step_leaves: Vec<Leaf>,
    pub(super) episode_leaves: Vec<Leaf>,
}

pub(super) fn fixed(name: &str, dt: DataType) -> (Field, serde_json::Value) {
    let hf = match &dt {
        DataType::List(f) => {
            json!({"_type": "List", "feature": {"_type": "Value", "dtype": hf_dtype(f.data_type())}})
        }
        other => json!({"_type": "Value", "dtype": hf_dtype(other)}),
    };
    (Field::new(name, dt, true), hf)
}

pub(super) fn list_of(dt: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", dt, true)))
}

/// Columns every episodes table has, before the dataset's own episode-level features.
pub(super) fn episode_fixed_fields() -> Vec<(Field, serde_json::Value)> {
    let mut v = vec![
        fixed("episode_index", DataType::Int64),
        fixed("dataset", DataType::Utf8),
        fixed("dataset_version", DataType::Utf8),
        fixed("split", DataType::Utf8),
        fixed("identity", DataType::Utf8),
        fixed("source_shard", DataType::Utf8),
        fixed("source_record_index", DataType::Int64),
        fixed("source_offset", DataType::Int64),
        fixed("source_sha256", DataType::Utf8),
        fixed("num_steps", DataType::Int64),
        fixed("control_hz", DataType::Utf8),
        fixed("control_hz_num", DataType::Int64),
        fixed("control_hz_den", DataType::Int64),
        fixed("camera", DataType::Utf8),
    ];
    let (f, hf) = fixed("instruction", DataType::Utf8);
    v.push((f.with_nullable(true), hf));
    v.extend([
        fixed("skill", DataType::Utf8),
        fixed("sample_rate", DataType::Int32),
        fixed("num_samples", DataType::Int64),
        fixed("audio", list_of(DataType::Float32)),
        fixed("audio_boundaries", list_of(DataType::Int64)),
        fixed("audio_peak", DataType::Float32),
        fixed("audio_rms_dbfs", DataType::Float32),
        fixed("audio_clip_fraction", DataType::Float32),
        fixed("audio_silent_fraction", DataType::Float32),
    ]);
    // Null when the track did not come from frames (no sync check ran).
    for (name, dt) in [
        ("sync_offset_ms", DataType::Float32),
        ("sync_correlation", DataType::Float32),
        ("sync_peak_to_sidelobe", DataType::Float32),
        ("sync_resolution_ms", DataType::Float32),
        ("sync_verdict", DataType::Utf8),
    ] {
        let (f, hf) = fixed(name, dt);
        v.push((f.with_nullable(true), hf));
    }
    v.extend([
        fixed("pack_id", DataType::Utf8),
        fixed("pack_version", DataType::Utf8),
        fixed("pack_sha256", DataType::Utf8),
        fixed("seed", DataType::UInt64),
        fixed("window_seeds", list_of(DataType::UInt64)),
        fixed("window_start_samples", list_of(DataType::Int64)),
        fixed("steps_file", DataType::Utf8),
    ]);
    v
}

pub(super) fn step_fixed_fields() -> Vec<(Field, serde_json::Value)> {
    vec![
        fixed("episode_index", DataType::Int64),
        fixed("frame_index", DataType::Int64),
        fixed("index", DataType::Int64),
        fixed("timestamp", DataType::Float64),
        fixed("audio_start", DataType::Int64),
        fixed("audio_end", DataType::Int64),
    ]
}

pub(super) fn schema_with_meta(
    fields: Vec<(Field, serde_json::Value)>,
    meta: serde_json::Value,
) -> std::result::Result<SchemaRef, String> {
    let mut seen = std::collections::BTreeSet::new();
    for (f, _) in &fields {
        if !seen.insert(f.name().clone()) {
            return Err(format!(
                "two features map to the column name {:?}",
                f.name()
            ));
        }
    }
    let hf: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|(f, h)| (f.name().clone(), h.clone()))
        .collect();
    let mut m = std::collections::HashMap::new();
    m.insert(META_KEY.to_string(), meta.to_string());
    m.insert(
        "huggingface".to_string(),
        json!({"info": {"features": hf}}).to_string(),
    );
    Ok(Arc::new(ArrowSchema::new_with_metadata(
        fields.into_iter().map(|(f, _)| f).collect::<Vec<_>>(),
        m,
    )))
}

impl TableSchemas {
    pub fn new(
        schema: &Schema,
        dataset: &str,
        version: &str,
        control: Rate,
    ) -> std::result::Result<TableSchemas, String> {
        let prefix = schema.steps_prefix.clone().unwrap_or_default();
        let step_leaves: Vec<Leaf> = schema.step_leaves().cloned().collect();
        let episode_leaves: Vec<Leaf> = schema
            .leaves
            .iter()
            .filter(|l| !l.per_step)
            .cloned()
            .collect();
        let meta = |table: &str| json!({"schema_version": SCHEMA_VERSION, "table": table, "dataset": dataset, "dataset_version": version, "control_hz": control.to_string(), "sample_rate": crate::time::SAMPLE_RATE});
        let mut steps = step_fixed_fields();
        let names = column_names(&step_leaves, &prefix, &reserved_step_columns());
        steps.extend(
            step_leaves
                .iter()
                .zip(&names)
                .map(|(l, n)| feature_field(l, n)),
        );
        let mut episodes = episode_fixed_fields();
        let names = column_names(&episode_leaves, &prefix, &reserved_episode_columns());
        episodes.extend(
            episode_leaves
                .iter()
                .zip(&names)
                .map(|(l, n)| feature_field(l, n)),
        );
        Ok(TableSchemas {
            steps: schema_with_meta(steps, meta("steps"))?,
            episodes: schema_with_meta(episodes, meta("episodes"))?,
            step_leaves,
            episode_leaves,
        })
    }
}
