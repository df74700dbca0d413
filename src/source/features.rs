//! `features.json` → the flat list of leaf features the reader is driven by.
//!
//! The schema is a tree of FeaturesDict / Dataset / Sequence / Tensor / Image / Text /
//! ClassLabel nodes (TFDS `feature.proto` in proto3-JSON). Example keys are the tree paths
//! joined by `/`; field names may themselves contain `/`, so the key set is built from the
//! tree and keys are never split.

use std::path::Path;

use serde_json::Value as Json;

use crate::error::{Error, Result};
use crate::model::{DType, Encoding, Leaf, LeafKind};

/// The decoded schema of a dataset.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Schema {
    /// Every leaf, sorted by key.
    pub leaves: Vec<Leaf>,
    /// Key of the step sequence (`steps` in RLDS); `None` if the dataset has no sequence.
    pub steps_prefix: Option<String>,
}

impl Schema {
    pub fn read(path: &Path) -> Result<Schema> {
        let text = crate::source::remote::read_regular(path)
            .map_err(|e| Error::io(e, "cannot read features.json", path))?;
        let json: Json = serde_json::from_str(&text).map_err(|e| Error::json(&e, path))?;
        Schema::from_json(&json).map_err(|m| Error::schema(m, path))
    }

    pub fn from_json(json: &Json) -> std::result::Result<Schema, String> {
        let mut walker = Walker {
            leaves: Vec::new(),
            steps_prefix: None,
        };
        walker.node(json, "", false)?;
        let mut leaves = walker.leaves;
        leaves.sort_by(|a, b| a.key.cmp(&b.key));
        if let Some(w) = leaves.windows(2).find(|w| w[0].key == w[1].key) {
            return Err(format!("feature key {:?} is declared twice", w[0].key));
        }
        Ok(Schema {
            leaves,
            steps_prefix: walker.steps_prefix,
        })
    }

    pub fn step_leaves(&self) -> impl Iterator<Item = &Leaf> {
        self.leaves.iter().filter(|l| l.per_step)
    }

    pub fn leaf(&self, key: &str) -> Option<&Leaf> {
        self.leaves.iter().find(|l| l.key == key)
    }

    /// Image features that are camera views (step-level), in key order.
    pub fn views(&self) -> impl Iterator<Item = &Leaf> {
        self.leaves
            .iter()
            .filter(|l| l.per_step && l.kind == LeafKind::Image)
    }
}

struct Walker {
    leaves: Vec<Leaf>,
    steps_prefix: Option<String>,
}

fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}/{name}")
    }
}

impl Walker {
    fn node(&mut self, node: &Json, key: &str, per_step: bool) -> std::result::Result<(), String> {
        let at = if key.is_empty() {
            "the root".to_string()
        } else {
            format!("{key:?}")
        };
        let obj = node
            .as_object()
            .ok_or_else(|| format!("feature {at} is not a JSON object"))?;
        let class = obj
            .get("pythonClassName")
            .and_then(Json::as_str)
            .unwrap_or("");
        let description = obj
            .get("description")
            .and_then(Json::as_str)
            .map(str::to_string);
        if let Some(dict) = obj.get("featuresDict") {
            let features = dict
                .get("features")
                .and_then(Json::as_object)
                .ok_or_else(|| format!("FeaturesDict {at} has no \"features\" object"))?;
            for (name, child) in features {
                self.node(child, &join(key, name), per_step)?;
            }
            return Ok(());
        }
        if let Some(seq) = obj.get("sequence") {
            if per_step {
                return Err(format!(
                    "feature {at}: a sequence nested inside the step sequence is not supported (ragged RLDS)"
                ));
            }
            if let Some(prev) = &self.steps_prefix {
                return Err(format!(
                    "feature {at}: a second step sequence (first is {prev:?}) is not supported"
                ));
            }
            if key.is_empty() {
                return Err("the root feature is a sequence, not an RLDS episode dict".to_string());
            }
            self.steps_prefix = Some(key.to_string());
            let inner = seq
                .get("feature")
                .ok_or_else(|| format!("sequence {at} has no \"feature\""))?;
            return self.node(inner, key, true);
        }
        if key.is_empty() {
            return Err("the root feature is not a FeaturesDict".to_string());
        }
        self.leaf_node(obj, key, per_step, &at, class, description)
    }

    /// A leaf feature (tensor, audio, image, text, class label) at `key`.
    fn leaf_node(
        &mut self,
        obj: &serde_json::Map<String, Json>,
        key: &str,
        per_step: bool,
        at: &str,
        class: &str,
        description: Option<String>,
    ) -> std::result::Result<(), String> {
        let leaf = |kind, dtype, shape, encoding, image_format, optional| Leaf {
            key: key.to_string(),
            per_step,
            kind,
            dtype,
            shape,
            encoding,
            image_format,
            optional,
            description: description.clone(),
        };
        // TFDS `Audio` with `encoding: none` is a plain tensor of samples (FloatList for
        // float32); its `sampleRate` is metadata only (audio_feature.py).
        if let Some(t) = obj.get("tensor").or_else(|| obj.get("audio")) {
            let (dtype, shape, encoding, optional) = tensor_spec(t, at, per_step)?;
            self.leaves.push(leaf(
                LeafKind::Tensor,
                dtype,
                shape,
                encoding,
                None,
                optional,
            ));
        } else if let Some(img) = obj.get("image") {
            let (dtype, shape, format) = image_spec(img, at)?;
            self.leaves.push(leaf(
                LeafKind::Image,
                dtype,
                shape,
                Encoding::None,
                format,
                false,
            ));
        } else if obj.get("text").is_some() {
            self.leaves.push(leaf(
                LeafKind::Text,
                DType::String,
                vec![],
                Encoding::None,
                None,
                false,
            ));
        } else if obj.get("classLabel").is_some() {
            self.leaves.push(leaf(
                LeafKind::ClassLabel,
                DType::Int64,
                vec![],
                Encoding::None,
                None,
                false,
            ));
        } else {
            let kind = obj
                .keys()
                .find(|k| *k != "pythonClassName" && *k != "description");
            return Err(format!(
                "feature {at}: unsupported feature type {} ({})",
                kind.map_or("<none>", |k| k.as_str()),
                if class.is_empty() {
                    "no pythonClassName"
                } else {
                    class
                }
            ));
        }
        Ok(())
    }
}

/// dtype, shape (`None`: unknown dimension), encoding, optional.
type TensorSpec = (DType, Vec<Option<usize>>, Encoding, bool);
/// dtype, shape, declared encoding format.
type ImageSpec = (DType, Vec<Option<usize>>, Option<String>);

/// A `tensor` feature's dtype, shape, encoding and optionality, refusing what TFDS would
/// store ragged.
fn tensor_spec(t: &Json, at: &str, per_step: bool) -> std::result::Result<TensorSpec, String> {
    let dtype = dtype_of(t, at)?;
    let shape = shape_of(t, at)?;
    let encoding = match t.get("encoding").and_then(Json::as_str).unwrap_or("none") {
        "none" | "" => Encoding::None,
        "bytes" => Encoding::Bytes,
        "zlib" => Encoding::Zlib,
        other => return Err(format!("feature {at}: unknown tensor encoding {other:?}")),
    };
    let optional = t.get("optional").and_then(Json::as_bool).unwrap_or(false);
    if encoding == Encoding::None && shape.iter().filter(|d| d.is_none()).count() > 1 {
        return Err(format!(
            "feature {at}: more than one unknown dimension needs encoding bytes or zlib"
        ));
    }
    if per_step && encoding == Encoding::None && shape.iter().any(|d| d.is_none()) {
        return Err(format!(
            "feature {at}: a step tensor with an unknown dimension and encoding none is stored ragged, which is not supported"
        ));
    }
    Ok((dtype, shape, encoding, optional))
}

/// An `image` feature's dtype (one TFDS images use), shape and declared encoding format.
fn image_spec(img: &Json, at: &str) -> std::result::Result<ImageSpec, String> {
    let dtype = dtype_of(img, at)?;
    if !matches!(dtype, DType::Uint8 | DType::Uint16 | DType::Float32) {
        return Err(format!(
            "image {at}: dtype {} is not one TFDS images use",
            dtype.name()
        ));
    }
    let shape = shape_of(img, at)?;
    let format = img
        .get("encodingFormat")
        .and_then(Json::as_str)
        .filter(|s| !s.is_empty())
        .map(str::to_string);
    Ok((dtype, shape, format))
}

fn dtype_of(node: &Json, at: &str) -> std::result::Result<DType, String> {
    let s = node
        .get("dtype")
        .and_then(Json::as_str)
        .ok_or_else(|| format!("feature {at} has no dtype"))?;
    DType::parse(s).ok_or_else(|| format!("feature {at}: unknown dtype {s:?}"))
}

fn shape_of(node: &Json, at: &str) -> std::result::Result<Vec<Option<usize>>, String> {
    let Some(shape) = node.get("shape") else {
        return Ok(vec![]);
    };
    let Some(dims) = shape.get("dimensions") else {
        return Ok(vec![]);
    };
    let dims = dims
        .as_array()
        .ok_or_else(|| format!("feature {at}: shape.dimensions is not a list"))?;
    dims.iter()
        .map(|d| {
            // int64 dims are JSON strings in proto3-JSON; accept numbers too.
            let v: i64 = match d {
                Json::String(s) => s
                    .parse()
                    .map_err(|_| format!("feature {at}: bad dimension {s:?}"))?,
                Json::Number(n) => n
                    .as_i64()
                    .ok_or_else(|| format!("feature {at}: bad dimension {n}"))?,
                other => return Err(format!("feature {at}: bad dimension {other}")),
            };
            match v {
                -1 => Ok(None),
                v if v >= 0 => Ok(Some(v as usize)),
                v => Err(format!("feature {at}: bad dimension {v}")),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn keys_with_slashes_are_kept_whole() {
        let j = json!({"featuresDict": {"features": {
            "steps": {"sequence": {"feature": {"featuresDict": {"features": {
                "observation": {"featuresDict": {"features": {
                    "clip_function_input/base_pose_tool_reached": {"tensor": {"shape": {"dimensions": ["7"]}, "dtype": "float32", "encoding": "none"}}
                }}}
            }}}, "length": "-1"}}
        }}});
        let s = Schema::from_json(&j).unwrap();
        assert_eq!(
            s.leaves[0].key,
            "steps/observation/clip_function_input/base_pose_tool_reached"
        );
        assert_eq!(s.leaves[0].shape, vec![Some(7)]);
        assert_eq!(s.steps_prefix.as_deref(), Some("steps"));
    }

    #[test]
    fn unsupported_kinds_are_named() {
        let j = json!({"featuresDict": {"features": {"bbox": {"pythonClassName": "x.BBoxFeature", "bboxFeature": {}}}}});
        let e = Schema::from_json(&j).unwrap_err();
        assert!(e.contains("\"bbox\"") && e.contains("bboxFeature"), "{e}");
        let j = json!({"featuresDict": {"features": {"x": {"tensor": {"shape": {}, "dtype": "complex64"}}}}});
        assert!(Schema::from_json(&j).unwrap_err().contains("complex64"));
    }
}
