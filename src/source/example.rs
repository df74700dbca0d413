//! `tf.train.Example` wire format (hand-transcribed prost messages) and Example + schema → columns.
//!
//! The map of features is a `BTreeMap`, so encoding is byte-reproducible (TensorFlow's own
//! writer emits map entries in arbitrary order). prost accepts both packed and unpacked
//! repeated scalars when decoding, as the protobuf spec requires.

use std::collections::BTreeMap;
use std::io::Read as _;

use prost::Message;

use crate::error::EpisodeErrorKind;
use crate::model::{Column, DType, Encoding, Leaf, LeafKind, Values};

#[derive(Clone, PartialEq, Message)]
pub struct Example {
    #[prost(message, optional, tag = "1")]
    pub features: Option<Features>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Features {
    #[prost(btree_map = "string, message", tag = "1")]
    pub feature: BTreeMap<String, Feature>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Feature {
    #[prost(oneof = "Kind", tags = "1, 2, 3")]
    pub kind: Option<Kind>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum Kind {
    #[prost(message, tag = "1")]
    BytesList(BytesList),
    #[prost(message, tag = "2")]
    FloatList(FloatList),
    #[prost(message, tag = "3")]
    Int64List(Int64List),
}

#[derive(Clone, PartialEq, Message)]
pub struct BytesList {
    /// Slices of the record's buffer when decoded from `bytes::Bytes`: frames are not copied.
    #[prost(bytes = "bytes", repeated, tag = "1")]
    pub value: Vec<bytes::Bytes>,
}

#[derive(Clone, PartialEq, Message)]
pub struct FloatList {
    #[prost(float, repeated, tag = "1")]
    pub value: Vec<f32>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Int64List {
    #[prost(int64, repeated, tag = "1")]
    pub value: Vec<i64>,
}

impl Feature {
    pub fn bytes(v: Vec<Vec<u8>>) -> Feature {
        Feature {
            kind: Some(Kind::BytesList(BytesList {
                value: v.into_iter().map(bytes::Bytes::from).collect(),
            })),
        }
    }
    pub fn floats(v: Vec<f32>) -> Feature {
        Feature {
            kind: Some(Kind::FloatList(FloatList { value: v })),
        }
    }
    pub fn ints(v: Vec<i64>) -> Feature {
        Feature {
            kind: Some(Kind::Int64List(Int64List { value: v })),
        }
    }
}

fn kind_name(k: &Option<Kind>) -> &'static str {
    match k {
        Some(Kind::BytesList(_)) => "bytes_list",
        Some(Kind::FloatList(_)) => "float_list",
        Some(Kind::Int64List(_)) => "int64_list",
        None => "empty feature",
    }
}

/// Parses a serialized Example into its feature map; byte-list values share `data`'s buffer.
pub fn parse(data: bytes::Bytes) -> Result<BTreeMap<String, Feature>, EpisodeErrorKind> {
    let ex = Example::decode(data).map_err(|e| EpisodeErrorKind::Proto(e.to_string()))?;
    Ok(ex.features.map(|f| f.feature).unwrap_or_default())
}

/// Serializes a feature map (deterministically: keys in sorted order).
pub fn serialize(features: BTreeMap<String, Feature>) -> Vec<u8> {
    Example {
        features: Some(Features { feature: features }),
    }
    .encode_to_vec()
}

/// Turns the record's value list for `leaf` into a column. Step features get their step
/// offsets from the per-step element count; `steps` is `None` while the step count is still
/// unknown (it is checked across features by the caller).
pub fn decode_leaf(leaf: &Leaf, feature: Feature) -> Result<Column, EpisodeErrorKind> {
    let key = &leaf.key;
    let wrong = |expected, found: &Option<Kind>| EpisodeErrorKind::WrongList {
        key: key.clone(),
        expected,
        found: kind_name(found),
    };
    let bytes_entries = matches!(leaf.kind, LeafKind::Image | LeafKind::Text)
        || leaf.dtype == DType::String
        || leaf.encoding != Encoding::None;
    if bytes_entries {
        let list = match feature.kind {
            Some(Kind::BytesList(b)) => b.value,
            None => Vec::new(),
            ref other => return Err(wrong("bytes_list", other)),
        };
        if leaf.kind == LeafKind::Tensor && leaf.encoding != Encoding::None {
            return decode_encoded(leaf, list);
        }
        let offsets = if leaf.per_step {
            (0..=list.len()).collect()
        } else {
            let want = leaf.known_len().unwrap_or(list.len());
            if want != list.len() {
                return Err(EpisodeErrorKind::WrongCount {
                    key: key.clone(),
                    expected: want,
                    found: list.len(),
                });
            }
            vec![0, list.len()]
        };
        return Ok(Column {
            leaf: leaf.clone(),
            values: Values::Bytes(list),
            offsets,
        });
    }
    let values = if leaf.dtype.is_float() {
        match feature.kind {
            Some(Kind::FloatList(f)) => Values::F32(f.value),
            None => Values::F32(Vec::new()),
            ref other => return Err(wrong("float_list", other)),
        }
    } else {
        let ints = match feature.kind {
            Some(Kind::Int64List(i)) => i.value,
            None => Vec::new(),
            ref other => return Err(wrong("int64_list", other)),
        };
        if leaf.dtype == DType::Uint64 {
            // TFDS bitcasts uint64 into int64.
            Values::U64(ints.into_iter().map(|v| v as u64).collect())
        } else {
            Values::I64(ints)
        }
    };
    let per = leaf.known_len().unwrap_or(0);
    let n = values.len();
    let offsets = if leaf.per_step {
        if per == 0 {
            // A zero-size element carries no step count; the caller fills offsets in.
            if n != 0 {
                return Err(EpisodeErrorKind::Ragged {
                    key: key.clone(),
                    len: n,
                    per_step: 0,
                });
            }
            vec![0]
        } else {
            if n % per != 0 {
                return Err(EpisodeErrorKind::Ragged {
                    key: key.clone(),
                    len: n,
                    per_step: per,
                });
            }
            (0..=n / per).map(|t| t * per).collect()
        }
    } else {
        match leaf.known_len() {
            Some(want) if want != n => {
                return Err(EpisodeErrorKind::WrongCount {
                    key: key.clone(),
                    expected: want,
                    found: n,
                });
            }
            _ => vec![0, n],
        }
    };
    Ok(Column {
        leaf: leaf.clone(),
        values,
        offsets,
    })
}

/// `encoding: bytes|zlib`: each list entry is one element's `ndarray.tobytes()` (little-endian,
/// C order), optionally zlib-compressed. Decoded to the declared dtype exactly.
fn decode_encoded(leaf: &Leaf, list: Vec<bytes::Bytes>) -> Result<Column, EpisodeErrorKind> {
    let key = &leaf.key;
    let size = leaf
        .dtype
        .size()
        .ok_or_else(|| EpisodeErrorKind::Unsupported {
            key: key.clone(),
            message: "string tensors cannot use bytes/zlib encoding".into(),
        })?;
    let mut raw_all: Vec<u8> = Vec::new();
    let mut offsets = Vec::with_capacity(list.len() + 1);
    offsets.push(0usize);
    for (step, entry) in list.iter().enumerate() {
        let raw: std::borrow::Cow<[u8]> = if leaf.encoding == Encoding::Zlib {
            let mut out = Vec::new();
            // Bound the inflated size so a zlib bomb cannot exhaust memory: by the declared
            // shape when it is known (one byte past it tells a wrong count), else 2 GiB.
            let bound = leaf.known_len().map_or(1u64 << 31, |n| {
                (n as u64).saturating_mul(size as u64).saturating_add(1)
            });
            flate2::read::ZlibDecoder::new(entry.as_ref())
                .take(bound)
                .read_to_end(&mut out)
                .map_err(|e| EpisodeErrorKind::BadEncoded {
                    key: key.clone(),
                    step,
                    message: format!("zlib: {e}"),
                })?;
            out.into()
        } else {
            entry.as_ref().into()
        };
        if !raw.len().is_multiple_of(size) {
            return Err(EpisodeErrorKind::BadEncoded {
                key: key.clone(),
                step,
                message: format!(
                    "{} bytes is not a whole number of {} values",
                    raw.len(),
                    leaf.dtype.name()
                ),
            });
        }
        let count = raw.len() / size;
        if let Some(want) = leaf.known_len() {
            if count != want {
                return Err(EpisodeErrorKind::BadEncoded {
                    key: key.clone(),
                    step,
                    message: format!(
                        "{count} values where shape {} needs {want}",
                        leaf.shape_string()
                    ),
                });
            }
        }
        raw_all.extend_from_slice(&raw);
        offsets.push(offsets[step] + count);
    }
    let values = values_from_le(leaf.dtype, &raw_all);
    Ok(Column {
        leaf: leaf.clone(),
        values,
        offsets,
    })
}

fn values_from_le(dtype: DType, raw: &[u8]) -> Values {
    macro_rules! conv {
        ($n:literal, $t:ty, $into:expr) => {
            raw.chunks_exact($n)
                .map(|c| {
                    let mut a = [0u8; $n];
                    a.copy_from_slice(c);
                    $into(<$t>::from_le_bytes(a))
                })
                .collect()
        };
    }
    match dtype {
        DType::Bool => Values::I64(raw.iter().map(|&b| (b != 0) as i64).collect()),
        DType::Int8 => Values::I64(raw.iter().map(|&b| b as i8 as i64).collect()),
        DType::Uint8 => Values::I64(raw.iter().map(|&b| b as i64).collect()),
        DType::Int16 => Values::I64(conv!(2, i16, i64::from)),
        DType::Uint16 => Values::I64(conv!(2, u16, i64::from)),
        DType::Int32 => Values::I64(conv!(4, i32, i64::from)),
        DType::Uint32 => Values::I64(conv!(4, u32, i64::from)),
        DType::Int64 => Values::I64(conv!(8, i64, |v| v)),
        DType::Uint64 => Values::U64(conv!(8, u64, |v| v)),
        DType::Float16 => Values::F32(conv!(2, u16, |b| half::f16::from_bits(b).to_f32())),
        DType::Float32 => Values::F32(conv!(4, f32, |v| v)),
        DType::Float64 => Values::F64(conv!(8, f64, |v| v)),
        DType::String => Values::Bytes(Vec::new()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leaf(key: &str, dtype: DType, shape: Vec<Option<usize>>, encoding: Encoding) -> Leaf {
        Leaf {
            key: key.into(),
            per_step: true,
            kind: LeafKind::Tensor,
            dtype,
            shape,
            encoding,
            image_format: None,
            optional: false,
            description: None,
        }
    }

    #[test]
    fn stacked_values_split_row_major() {
        let l = leaf(
            "steps/action",
            DType::Float32,
            vec![Some(2)],
            Encoding::None,
        );
        let c = decode_leaf(&l, Feature::floats(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])).unwrap();
        assert_eq!(c.steps(), 3);
        assert_eq!(c.f32_step(1), Some(&[3.0, 4.0][..]));
        let e = decode_leaf(&l, Feature::floats(vec![1.0, 2.0, 3.0])).unwrap_err();
        assert!(matches!(
            e,
            EpisodeErrorKind::Ragged {
                len: 3,
                per_step: 2,
                ..
            }
        ));
    }

    #[test]
    fn wrong_list_type_is_named() {
        let l = leaf("steps/is_first", DType::Bool, vec![], Encoding::None);
        let e = decode_leaf(&l, Feature::floats(vec![1.0])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "feature \"steps/is_first\": expected a int64_list but the record holds a float_list"
        );
    }

    #[test]
    fn bytes_and_zlib_tensors_are_exact() {
        use std::io::Write as _;
        let vals = [1.0f64 / 3.0, -2.5, 1e300];
        let raw: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let l = leaf("steps/pose", DType::Float64, vec![Some(3)], Encoding::Bytes);
        let c = decode_leaf(&l, Feature::bytes(vec![raw.clone(), raw.clone()])).unwrap();
        assert_eq!(c.values, Values::F64([vals, vals].concat()));
        assert_eq!(c.steps(), 2);
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&raw).unwrap();
        let l = leaf("steps/pose", DType::Float64, vec![Some(3)], Encoding::Zlib);
        let c = decode_leaf(&l, Feature::bytes(vec![z.finish().unwrap()])).unwrap();
        assert_eq!(c.values, Values::F64(vals.to_vec()));
        let bad = decode_leaf(&l, Feature::bytes(vec![vec![1, 2, 3]])).unwrap_err();
        assert!(matches!(bad, EpisodeErrorKind::BadEncoded { step: 0, .. }));
    }

    #[test]
    fn serialization_is_deterministic_and_round_trips() {
        let mut m = BTreeMap::new();
        m.insert("b".to_string(), Feature::ints(vec![-1, 2, i64::MIN]));
        m.insert("a".to_string(), Feature::bytes(vec![b"x".to_vec()]));
        let bytes = serialize(m.clone());
        assert_eq!(bytes, serialize(m.clone()));
        assert_eq!(parse(bytes.clone().into()).unwrap(), m);
        assert!(parse(bytes::Bytes::from_static(&[0xff, 0xff, 0xff])).is_err());
    }

    #[test]
    fn accepts_unpacked_repeated_floats() {
        // FloatList{value: [1.5, 2.5]} written unpacked: tag 1 wire type 5 per value.
        let mut fl = vec![];
        for v in [1.5f32, 2.5] {
            fl.push(0x0d);
            fl.extend_from_slice(&v.to_le_bytes());
        }
        let mut feat = vec![0x12, fl.len() as u8];
        feat.extend_from_slice(&fl);
        let key = b"k";
        let mut entry = vec![0x0a, key.len() as u8];
        entry.extend_from_slice(key);
        entry.push(0x12);
        entry.push(feat.len() as u8);
        entry.extend_from_slice(&feat);
        let mut features = vec![0x0a, entry.len() as u8];
        features.extend_from_slice(&entry);
        let mut example = vec![0x0a, features.len() as u8];
        example.extend_from_slice(&features);
        let m = parse(example.clone().into()).unwrap();
        assert_eq!(m["k"], Feature::floats(vec![1.5, 2.5]));
    }
}
