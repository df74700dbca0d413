//! MCAP export for Foxglove: one file per episode with every camera, the audio, the step tensors and the provenance.
//!
//! Channels: `/camera/<column>` as `foxglove.CompressedImage` (the original JPEG/PNG bytes,
//! uint16 depth as its 16-bit PNG), a float32 depth view as `foxglove.RawImage` (`32FC1`),
//! `/audio` as `foxglove.RawAudio` (pcm-s16 mono at 16 kHz, one message per control step
//! holding that step's samples `[n_t, n_{t+1})`), `/step` as JSON (every numeric and text
//! step feature, with a JSON schema). Every message is stamped with its control time
//! `t / f_c` (exact nanoseconds). The instruction and provenance are an MCAP metadata
//! record. Chunks are zstd-compressed with the summary section and indexes Foxglove seeks
//! by; compression runs on one thread so the bytes are the same on every machine.

use std::collections::BTreeMap;
use std::io::Write as _;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use super::steps::{self, Kind};
use super::{each_episode, step_ns, tally, Done, ExportOptions, Written};
use crate::atomic::AtomicFile;
use crate::error::{Error, Result};
use crate::loader::{Dataset, EpisodeData};

#[derive(Clone, PartialEq, prost::Message)]
struct Timestamp {
    #[prost(int64, tag = "1")]
    seconds: i64,
    #[prost(int32, tag = "2")]
    nanos: i32,
}

impl Timestamp {
    fn of_ns(ns: u64) -> Timestamp {
        Timestamp {
            seconds: (ns / 1_000_000_000) as i64,
            nanos: (ns % 1_000_000_000) as i32,
        }
    }
}

/// `foxglove.CompressedImage` (foxglove-sdk `schemas/proto/foxglove/CompressedImage.proto`).
#[derive(Clone, PartialEq, prost::Message)]
struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(bytes = "vec", tag = "2")]
    data: Vec<u8>,
    #[prost(string, tag = "3")]
    format: String,
    #[prost(string, tag = "4")]
    frame_id: String,
}

/// `foxglove.RawImage` (foxglove-sdk `schemas/proto/foxglove/RawImage.proto`): a float32
/// depth view as `32FC1`, its values exactly.
#[derive(Clone, PartialEq, prost::Message)]
struct RawImage {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(fixed32, tag = "2")]
    width: u32,
    #[prost(fixed32, tag = "3")]
    height: u32,
    #[prost(string, tag = "4")]
    encoding: String,
    #[prost(fixed32, tag = "5")]
    step: u32,
    #[prost(bytes = "vec", tag = "6")]
    data: Vec<u8>,
    #[prost(string, tag = "7")]
    frame_id: String,
}

/// `foxglove.RawAudio` (foxglove-sdk `schemas/proto/foxglove/RawAudio.proto`).
#[derive(Clone, PartialEq, prost::Message)]
struct RawAudio {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(bytes = "vec", tag = "2")]
    data: Vec<u8>,
    #[prost(string, tag = "3")]
    format: String,
    #[prost(fixed32, tag = "4")]
    sample_rate: u32,
    #[prost(fixed32, tag = "5")]
    number_of_channels: u32,
}

fn field(name: &str, number: i32, ty: Type, type_name: Option<&str>) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(Label::Optional as i32),
        r#type: Some(ty as i32),
        type_name: type_name.map(Into::into),
        json_name: None,
        ..Default::default()
    }
}

/// The schema data MCAP wants for a protobuf channel: a FileDescriptorSet holding the
/// message's file and what it imports (google.protobuf.Timestamp).
fn descriptor(message: &str, fields: Vec<FieldDescriptorProto>) -> Vec<u8> {
    let timestamp = FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![DescriptorProto {
            name: Some("Timestamp".into()),
            field: vec![
                field("seconds", 1, Type::Int64, None),
                field("nanos", 2, Type::Int32, None),
            ],
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    let file = FileDescriptorProto {
        name: Some(format!("foxglove/{message}.proto")),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![DescriptorProto {
            name: Some(message.into()),
            field: fields,
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![timestamp, file],
    }
    .encode_to_vec()
}

fn image_schema() -> Vec<u8> {
    let ts = Some(".google.protobuf.Timestamp");
    descriptor(
        "CompressedImage",
        vec![
            field("timestamp", 1, Type::Message, ts),
            field("frame_id", 4, Type::String, None),
            field("data", 2, Type::Bytes, None),
            field("format", 3, Type::String, None),
        ],
    )
}

fn raw_image_schema() -> Vec<u8> {
    let ts = Some(".google.protobuf.Timestamp");
    descriptor(
        "RawImage",
        vec![
            field("timestamp", 1, Type::Message, ts),
            field("frame_id", 7, Type::String, None),
            field("width", 2, Type::Fixed32, None),
            field("height", 3, Type::Fixed32, None),
            field("encoding", 4, Type::String, None),
            field("step", 5, Type::Fixed32, None),
            field("data", 6, Type::Bytes, None),
        ],
    )
}

fn audio_schema() -> Vec<u8> {
    let ts = Some(".google.protobuf.Timestamp");
    descriptor(
        "RawAudio",
        vec![
            field("timestamp", 1, Type::Message, ts),
            field("data", 2, Type::Bytes, None),
            field("format", 3, Type::String, None),
            field("sample_rate", 4, Type::Fixed32, None),
            field("number_of_channels", 5, Type::Fixed32, None),
        ],
    )
}

/// Where an episode's file goes: one folder per source dataset.
pub fn episode_path(dataset: &str, episode_index: u64) -> String {
    format!("{dataset}/episode-{episode_index:06}.mcap")
}

pub(super) fn export(
    ds: &Dataset,
    o: &ExportOptions,
    on_episode: &(dyn Fn() + Sync),
) -> Result<Done> {
    let results = each_episode(ds, o.jobs, on_episode, |e| {
        let rel = episode_path(&e.dataset, e.episode_index);
        let path = o.out.join(&rel);
        // Files are renamed into place only when whole: one that exists is complete.
        if let Ok(m) = std::fs::metadata(&path) {
            return Ok(Written {
                kept: true,
                files: 1,
                bytes: m.len(),
            });
        }
        let ep = ds.episode(e.episode_index).map_err(|x| x.to_string())?;
        let bytes = write_episode(ds, &ep, &path).map_err(|x| x.to_string())?;
        Ok(Written {
            kept: false,
            files: 1,
            bytes,
        })
    });
    Ok(tally(results).0)
}

fn mcap_err(e: ::mcap::McapError) -> Error {
    Error::Invalid(format!("MCAP: {e}"))
}

/// Writes one episode's MCAP file; returns its size.
pub fn write_episode(ds: &Dataset, ep: &EpisodeData, path: &std::path::Path) -> Result<u64> {
    if let Some(dir) = path.parent() {
        crate::paths::create_dirs(dir).map_err(|e| Error::io(e, "cannot create", dir))?;
    }
    let mut file = AtomicFile::create(path).map_err(|e| Error::io(e, "cannot create", path))?;
    let mut w = ::mcap::WriteOptions::new()
        .compression(Some(::mcap::Compression::Zstd))
        .compression_threads(0)
        .chunk_size(Some(1 << 20))
        .profile("")
        .library(format!("openx-sound {}", env!("CARGO_PKG_VERSION")))
        .create(&mut file)
        .map_err(mcap_err)?;
    let cols = steps::columns(&ep.steps);
    let none = BTreeMap::new();
    let image_id = w
        .add_schema("foxglove.CompressedImage", "protobuf", &image_schema())
        .map_err(mcap_err)?;
    // Added only when a float32 view needs it: other episodes' files stay as they were.
    let raw_id = if cols.iter().any(|c| c.kind == Kind::DepthF32) {
        w.add_schema("foxglove.RawImage", "protobuf", &raw_image_schema())
            .map_err(mcap_err)?
    } else {
        image_id
    };
    // 8-bit views and uint16 depth as their original JPEG/PNG bytes (a 16-bit PNG is
    // lossless), float32 depth decoded to 32FC1: every view, none degraded.
    let cameras: Vec<(u16, &steps::Column)> = cols
        .iter()
        .filter(|c| matches!(c.kind, Kind::Image | Kind::Depth16 | Kind::DepthF32))
        .map(|c| {
            let schema = if c.kind == Kind::DepthF32 {
                raw_id
            } else {
                image_id
            };
            w.add_channel(schema, &format!("/camera/{}", c.name), "protobuf", &none)
                .map(|id| (id, c))
        })
        .collect::<std::result::Result<_, _>>()
        .map_err(mcap_err)?;
    let audio_id = w
        .add_schema("foxglove.RawAudio", "protobuf", &audio_schema())
        .map_err(mcap_err)?;
    let audio = w
        .add_channel(audio_id, "/audio", "protobuf", &none)
        .map_err(mcap_err)?;
    let tensors: Vec<&steps::Column> = cols
        .iter()
        .filter(|c| matches!(c.kind, Kind::Numeric | Kind::Text))
        .collect();
    let step_schema = step_json_schema(&tensors);
    let step_id = w
        .add_schema("openx_sound.Step", "jsonschema", step_schema.as_bytes())
        .map_err(mcap_err)?;
    let step = w
        .add_channel(step_id, "/step", "json", &none)
        .map_err(mcap_err)?;
    let t_count = ep.num_steps() as usize;
    let mut seq = 0u32;
    let mut put =
        |w: &mut ::mcap::Writer<&mut AtomicFile>, channel_id: u16, ns: u64, data: &[u8]| {
            seq += 1;
            w.write_to_known_channel(
                &::mcap::records::MessageHeader {
                    channel_id,
                    sequence: seq,
                    log_time: ns,
                    publish_time: ns,
                },
                data,
            )
        };
    for t in 0..t_count {
        let ns = step_ns(t as u64, ep.control);
        for (id, c) in &cameras {
            let Some(bytes) = steps::frame(&ep.steps, c, t) else {
                continue;
            };
            let msg = if c.kind == Kind::DepthF32 {
                depth_message(&bytes, ns, &c.name)
                    .map_err(|e| Error::Invalid(format!("step {t} of {}: {e}", c.name)))?
            } else {
                CompressedImage {
                    timestamp: Some(Timestamp::of_ns(ns)),
                    format: steps::image_format(&bytes).into(),
                    frame_id: c.name.clone(),
                    data: bytes,
                }
                .encode_to_vec()
            };
            put(&mut w, *id, ns, &msg).map_err(mcap_err)?;
        }
        let (a, b) = (ep.boundaries[t] as usize, ep.boundaries[t + 1] as usize);
        let msg = RawAudio {
            timestamp: Some(Timestamp::of_ns(ns)),
            data: super::pcm16(ep.audio.get(a..b).unwrap_or(&[])),
            format: "pcm-s16".into(),
            sample_rate: crate::time::SAMPLE_RATE,
            number_of_channels: 1,
        };
        put(&mut w, audio, ns, &msg.encode_to_vec()).map_err(mcap_err)?;
        let json = step_json(ep, &tensors, t, ns);
        put(&mut w, step, ns, json.as_bytes()).map_err(mcap_err)?;
    }
    w.write_metadata(&::mcap::records::Metadata {
        name: "openx_sound.episode".into(),
        metadata: provenance(ds, ep),
    })
    .map_err(mcap_err)?;
    w.finish().map_err(mcap_err)?;
    drop(w);
    file.flush()
        .map_err(|e| Error::io(e, "cannot write", path))?;
    file.commit()
        .map_err(|e| Error::io(e, "cannot write", path))?;
    Ok(std::fs::metadata(path).map(|m| m.len()).unwrap_or(0))
}

/// A float32 depth frame (the source's RGBA-bitcast PNG) as a `32FC1` RawImage message.
fn depth_message(png: &[u8], ns: u64, name: &str) -> std::result::Result<Vec<u8>, String> {
    let frame = crate::transform::frames::decode(png, crate::model::DType::Float32)
        .map_err(|e| e.to_string())?;
    let crate::transform::frames::Frame::DepthF32 {
        width,
        height,
        data,
    } = frame
    else {
        return Err("not a float32 depth frame".into());
    };
    Ok(RawImage {
        timestamp: Some(Timestamp::of_ns(ns)),
        width,
        height,
        encoding: "32FC1".into(),
        step: width * 4,
        data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        frame_id: name.to_string(),
    }
    .encode_to_vec())
}

/// The JSON schema of `/step`: a timestamp and one field per step feature.
fn step_json_schema(tensors: &[&steps::Column]) -> String {
    let mut props = serde_json::Map::new();
    props.insert(
        "timestamp".into(),
        serde_json::json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}),
    );
    for c in tensors {
        let v = match c.kind {
            Kind::Text => serde_json::json!({"type": "string", "description": c.source_key}),
            _ => {
                serde_json::json!({"type": "array", "items": {"type": "number"}, "description": c.source_key})
            }
        };
        props.insert(c.name.clone(), v);
    }
    serde_json::json!({"title": "openx_sound.Step", "type": "object", "properties": props})
        .to_string()
}

fn step_json(ep: &EpisodeData, tensors: &[&steps::Column], t: usize, ns: u64) -> String {
    let mut m = serde_json::Map::new();
    m.insert(
        "timestamp".into(),
        serde_json::json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000}),
    );
    for c in tensors {
        let v = match c.kind {
            Kind::Text => steps::text(&ep.steps, c, t).map(serde_json::Value::from),
            _ => step_numbers(&ep.steps, &c.name, t).map(serde_json::Value::Array),
        };
        if let Some(v) = v {
            m.insert(c.name.clone(), v);
        }
    }
    serde_json::Value::Object(m).to_string()
}

/// Step `t` of a numeric column as JSON numbers, each at its own precision: float64 and
/// integers exactly, float32 as the shortest decimal that reads back to the same float32
/// (0.01, not 0.009999999776482582), booleans as 0 and 1.
fn step_numbers(
    batch: &arrow_array::RecordBatch,
    column: &str,
    t: usize,
) -> Option<Vec<serde_json::Value>> {
    use arrow_array::cast::AsArray as _;
    use arrow_array::types::{Float32Type, Float64Type, Int64Type, UInt64Type};
    use arrow_schema::DataType;
    let one = crate::loader::step_cell(batch, column, t)?;
    let float =
        |v: f64| serde_json::Number::from_f64(v).map_or(serde_json::Value::Null, Into::into);
    Some(match one.data_type() {
        DataType::Float32 => one
            .as_primitive::<Float32Type>()
            .values()
            .iter()
            .map(|v| float(v.to_string().parse().unwrap_or(f64::from(*v))))
            .collect(),
        DataType::Float64 => one
            .as_primitive::<Float64Type>()
            .values()
            .iter()
            .map(|&v| float(v))
            .collect(),
        DataType::Int64 => one
            .as_primitive::<Int64Type>()
            .values()
            .iter()
            .map(|&v| v.into())
            .collect(),
        DataType::UInt64 => one
            .as_primitive::<UInt64Type>()
            .values()
            .iter()
            .map(|&v| v.into())
            .collect(),
        DataType::Boolean => one
            .as_boolean()
            .iter()
            .map(|b| u8::from(b.unwrap_or(false)).into())
            .collect(),
        _ => return None,
    })
}

/// The episode's instruction and where it came from, for the metadata record.
fn provenance(ds: &Dataset, ep: &EpisodeData) -> BTreeMap<String, String> {
    let e = &ep.entry;
    let b = &ds.manifest.build;
    let mut m = BTreeMap::new();
    m.insert("dataset".into(), e.dataset.clone());
    m.insert("split".into(), e.split.clone());
    m.insert("identity".into(), e.identity.clone());
    m.insert("episode_index".into(), e.episode_index.to_string());
    m.insert("num_steps".into(), e.num_steps.to_string());
    m.insert("num_samples".into(), e.num_samples.to_string());
    m.insert("control_hz".into(), ep.control.to_string());
    m.insert("sample_rate".into(), crate::time::SAMPLE_RATE.to_string());
    m.insert("source_sha256".into(), e.source_sha256.clone());
    m.insert(
        "instruction".into(),
        ep.instruction.clone().unwrap_or_default(),
    );
    m.insert(
        "pack".into(),
        format!("{} {} {}", b.pack_id, b.pack_version, b.pack_sha256),
    );
    m.insert("plan_hash".into(), b.plan_hash.clone());
    let model = &ds.manifest.model;
    m.insert("model".into(), model.model.clone());
    for (what, licence) in &model.license {
        m.insert(format!("license_{what}"), licence.clone());
    }
    m
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array};
    use arrow_schema::Field;

    use super::*;

    fn list(values: ArrayRef, size: i32) -> ArrayRef {
        let field = Arc::new(Field::new("item", values.data_type().clone(), false));
        Arc::new(FixedSizeListArray::try_new(field, size, values, None).unwrap())
    }

    #[test]
    fn step_numbers_keep_each_columns_precision() {
        let batch = arrow_array::RecordBatch::try_from_iter([
            (
                "f64",
                list(Arc::new(Float64Array::from(vec![0.01, 1.0 / 3.0])), 2),
            ),
            (
                "f32",
                list(Arc::new(Float32Array::from(vec![0.01f32, 0.1])), 2),
            ),
            (
                "i64",
                list(Arc::new(Int64Array::from(vec![(1 << 53) + 1])), 1),
            ),
        ])
        .unwrap();
        let json = |c| serde_json::Value::Array(step_numbers(&batch, c, 0).unwrap()).to_string();
        // float64 exactly (through float32 it was 0.009999999776482582).
        assert_eq!(json("f64"), "[0.01,0.3333333333333333]");
        assert_eq!(json("f32"), "[0.01,0.1]");
        assert_eq!(json("i64"), "[9007199254740993]");
        assert!(step_numbers(&batch, "f64", 1).is_none());
    }
}
