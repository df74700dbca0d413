//! One raw record to an episode: the Example decoded against the schema, its identity, its frames told apart.

use super::*;
use crate::error::{EpisodeError, EpisodeErrorKind, Result};
use crate::model::{Column, Episode, SourceRef};
use crate::source::example;
use crate::source::features::Schema;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Identity keys, most specific first (docs/registry.md).
pub(super) const IDENTITY_KEYS: [&str; 3] = [
    "episode_metadata/file_path",
    "episode_metadata/episode_id",
    "episode_id",
];

/// Decodes one record into an episode, driven by the schema. Pure: safe to run on any thread.
pub fn decode_episode(schema: &Schema, raw: RawEpisode) -> Result<Episode, Box<EpisodeError>> {
    let sha256: [u8; 32] = Sha256::digest(&raw.data).into();
    decode_episode_hashed(schema, raw, sha256)
}

/// [`decode_episode`] for a record whose sha256 is already known: one hashed when planned and
/// matched to the plan since by its verified CRC and length. Hashing every record twice cost
/// ~2% of a build.
pub fn decode_episode_hashed(
    schema: &Schema,
    raw: RawEpisode,
    sha256: [u8; 32],
) -> Result<Episode, Box<EpisodeError>> {
    let RawEpisode {
        source, file, data, ..
    } = raw;
    let fail = |kind, identity| failure(&source, &file, kind, identity);
    // Byte lists (frames) become slices of the record: it stays in memory while they do.
    let map = example::parse(bytes::Bytes::from(data)).map_err(|k| fail(k, None))?;
    let identity =
        identity_of(&map).unwrap_or_else(|| features_identity(schema, &map, &source.split));
    decode_map(schema, source, file, map, identity, sha256)
}

/// A record's small features, read past its frames while planning, decoded by `schema` (the
/// leaves that were kept; `naming` when they include all that [`names_episode`]):
/// `None` when the record has no identity feature and not all it takes to name it by its
/// features was kept. The episode's `sha256` is zero: nobody read the whole record.
pub fn decode_skimmed(
    schema: &Schema,
    source: SourceRef,
    file: PathBuf,
    kept: std::collections::BTreeMap<String, example::Feature>,
    naming: bool,
) -> Result<Option<Episode>, Box<EpisodeError>> {
    let identity = match identity_of(&kept) {
        Some(id) => id,
        // `schema` kept every feature that names the episode.
        None if naming => features_identity(schema, &kept, &source.split),
        None => return Ok(None),
    };
    decode_map(schema, source, file, kept, identity, [0; 32]).map(Some)
}

/// Frames: images and encoded tensors (depth maps), the bulk of a record.
pub fn is_frame(leaf: &crate::model::Leaf) -> bool {
    leaf.kind == crate::model::LeafKind::Image || leaf.encoding != crate::model::Encoding::None
}

/// Whether a feature is one of those that name an episode without an identity feature:
/// not a frame, and at most 64 values per step (actions, states, flags, text; not a
/// 512-float language embedding, which repeats one instruction, nor a depth map).
pub fn names_episode(leaf: &crate::model::Leaf) -> bool {
    !is_frame(leaf) && leaf.known_len().is_some_and(|n| n <= 64)
}

/// The identity of an episode without an identity feature: its split and the first 64 bits
/// of a sha256 over its declared features that [`names_episode`] (key, then the feature as
/// encoded), in key order. A position (shard, record index) would shift after stray bytes
/// earlier in the shard, handing an intact record another episode's identity, seed and
/// audio; its own trajectory names it whatever damage precedes it, and whatever the
/// sharding, and a plan can read it without the frames.
pub fn features_identity(
    schema: &Schema,
    map: &std::collections::BTreeMap<String, example::Feature>,
    split: &str,
) -> String {
    use prost::Message as _;
    let mut h = Sha256::new();
    for leaf in schema.leaves.iter().filter(|l| names_episode(l)) {
        if let Some(f) = map.get(&leaf.key) {
            let bytes = f.encode_to_vec();
            h.update(leaf.key.as_bytes());
            h.update([0]);
            h.update((bytes.len() as u64).to_le_bytes());
            h.update(&bytes);
        }
    }
    let sha: [u8; 32] = h.finalize().into();
    format!("{split}/{}", hex::encode(&sha[..8]))
}

/// The identity feature keys, most specific first.
pub fn identity_keys() -> &'static [&'static str] {
    &IDENTITY_KEYS
}

/// The error of the record at `source` in `file`.
pub(super) fn failure(
    source: &SourceRef,
    file: &Path,
    kind: EpisodeErrorKind,
    identity: Option<String>,
) -> Box<EpisodeError> {
    Box::new(EpisodeError {
        split: source.split.clone(),
        shard: source.shard.clone(),
        record_index: source.record_index,
        offset: source.offset,
        identity,
        kind,
        file: file.to_path_buf(),
    })
}

pub(super) fn decode_map(
    schema: &Schema,
    source: SourceRef,
    file: PathBuf,
    mut map: std::collections::BTreeMap<String, example::Feature>,
    identity: String,
    sha256: [u8; 32],
) -> Result<Episode, Box<EpisodeError>> {
    let fail = |kind| failure(&source, &file, kind, Some(identity.clone()));
    let steps_prefix = schema.steps_prefix.clone().unwrap_or_default();
    let mut steps: Vec<Column> = Vec::new();
    let mut meta: Vec<Column> = Vec::new();
    for leaf in &schema.leaves {
        let Some(feature) = map.remove(&leaf.key) else {
            if leaf.optional {
                continue;
            }
            return Err(fail(EpisodeErrorKind::MissingFeature {
                key: leaf.key.clone(),
            }));
        };
        let col = example::decode_leaf(leaf, feature).map_err(fail)?;
        if leaf.per_step {
            steps.push(col);
        } else {
            meta.push(col);
        }
    }
    // T comes from the stacked lengths (real Bridge data never sets is_last).
    let mut num_steps: Option<(usize, &str)> = None;
    for col in &steps {
        let zero_size = col.leaf.known_len() == Some(0) && col.values.is_empty();
        if zero_size {
            continue;
        }
        match num_steps {
            None => num_steps = Some((col.steps(), &col.leaf.key)),
            Some((t, key)) if t != col.steps() => {
                let kind = EpisodeErrorKind::InconsistentSteps {
                    key_a: key.to_string(),
                    steps_a: t,
                    key_b: col.leaf.key.clone(),
                    steps_b: col.steps(),
                };
                return Err(fail(kind));
            }
            Some(_) => {}
        }
    }
    let num_steps = num_steps.map_or(0, |(t, _)| t);
    for col in &mut steps {
        if col.offsets.len() != num_steps + 1 {
            col.offsets = vec![0; num_steps + 1];
        }
    }
    Ok(Episode {
        source,
        identity,
        sha256,
        num_steps,
        steps,
        meta,
        undeclared_keys: map.into_keys().collect(),
        steps_prefix,
    })
}

pub(super) fn identity_of(
    map: &std::collections::BTreeMap<String, example::Feature>,
) -> Option<String> {
    for key in IDENTITY_KEYS {
        let Some(f) = map.get(key) else { continue };
        match &f.kind {
            Some(example::Kind::BytesList(b)) => {
                if let Some(v) = b.value.first() {
                    return Some(String::from_utf8_lossy(v).into_owned());
                }
            }
            Some(example::Kind::Int64List(i)) => {
                if let Some(v) = i.value.first() {
                    return Some(v.to_string());
                }
            }
            _ => {}
        }
    }
    None
}

/// Convenience for tests and tools: every episode of the given splits, decoded sequentially.
pub fn read_all(build: &Build, splits: &[String]) -> Result<(Vec<Episode>, Vec<Skip>)> {
    let mut episodes = Vec::new();
    let mut skipped = Vec::new();
    for item in RecordStream::new(build, splits)? {
        match item.and_then(|raw| decode_episode(&build.schema, raw).map_err(Skip::Episode)) {
            Ok(ep) => episodes.push(ep),
            Err(s) => skipped.push(s),
        }
    }
    Ok((episodes, skipped))
}
