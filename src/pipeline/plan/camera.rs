//! The camera rule: which view of a dataset feeds the model, and why (named in the
//! manifest, or the first 8-bit RGB view that is not blank in most sampled episodes).

use crate::error::Result;
use crate::manifest::{DatasetSpec, Manifest};
use crate::model::DType;
use crate::source::tfds::{self, Build, RecordStream, Skip};

/// The view fed to the model, and why. A view the manifest names must be an 8-bit RGB
/// image feature of this dataset; without one, the default is the first 8-bit RGB view
/// whose first frame is not blank in most of a few sampled episodes: OXE datasets list
/// depth views (uint16, float32) and black placeholder cameras among their images, and
/// neither is something to make sound from. One blank episode cannot move the choice.
pub(super) fn choose_camera(
    manifest: &Manifest,
    spec: &DatasetSpec,
    build: &Build,
) -> Result<(String, String)> {
    let prefix = build.schema.steps_prefix.as_deref().unwrap_or("");
    let views: Vec<(String, DType)> = build
        .schema
        .views()
        .map(|l| (l.short_key(prefix).to_string(), l.dtype))
        .collect();
    let rgb: Vec<&str> = views
        .iter()
        .filter(|(_, d)| *d == DType::Uint8)
        .map(|(k, _)| k.as_str())
        .collect();
    let list = |v: &[(String, DType)]| {
        v.iter()
            .map(|(k, d)| format!("{k} ({})", d.name()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some((c, p)) = spec.camera.as_ref().or(manifest.camera.as_ref()) {
        let Some((_, dtype)) = views.iter().find(|(k, _)| k == c) else {
            return Err(manifest.error_at(
                *p,
                format!(
                    "camera {c:?} is not an image feature of {}; its views are: {}",
                    build.name,
                    list(&views)
                ),
            ));
        };
        if *dtype != DType::Uint8 {
            return Err(manifest.error_at(
                *p,
                format!(
                    "camera {c:?} of {} is a {} view (depth), not 8-bit RGB; its RGB views are: {}",
                    build.name,
                    dtype.name(),
                    if rgb.is_empty() {
                        "none".to_string()
                    } else {
                        rgb.join(", ")
                    }
                ),
            ));
        }
        return Ok((
            c.clone(),
            format!("named in the manifest (line {})", p.line),
        ));
    }
    if rgb.is_empty() {
        return Err(manifest.error_at(
            spec.pos,
            format!(
                "{} has no 8-bit RGB image feature to generate audio from (its views: {})",
                build.name,
                if views.is_empty() {
                    "none".to_string()
                } else {
                    list(&views)
                }
            ),
        ));
    }
    let blank = blank_views(build, &spec.splits, &rgb);
    let passed: Vec<String> = views
        .iter()
        .take_while(|(k, d)| *d != DType::Uint8 || blank.contains(k))
        .map(|(k, d)| {
            if *d == DType::Uint8 {
                format!("{k} blank")
            } else {
                format!("{k} depth")
            }
        })
        .collect();
    let chosen = rgb.iter().find(|k| !blank.iter().any(|b| b == *k));
    // The registry knows which view is the main third-person one where the first RGB view
    // is not (a wrist camera listed first): that view, when this build has it, not blank.
    let main = crate::source::registry::entry(&build.name).and_then(|e| {
        e.cameras
            .iter()
            .find(|c| rgb.contains(c) && !blank.iter().any(|b| b == *c))
    });
    if let Some(main) = main.filter(|m| chosen.is_none_or(|c| c != *m)) {
        return Ok((
            main.to_string(),
            format!(
                "default: the OXE registry's main third-person view of {}",
                build.name
            ),
        ));
    }
    Ok(match chosen {
        Some(k) => (
            k.to_string(),
            if passed.is_empty() {
                "default: the first 8-bit RGB view".to_string()
            } else {
                format!(
                    "default: the first 8-bit RGB view that is not blank (passed over {})",
                    passed.join(", ")
                )
            },
        ),
        None => (
            rgb[0].to_string(),
            "default: the first 8-bit RGB view (every RGB view is blank in most sampled episodes: name a `camera`)".to_string(),
        ),
    })
}

/// Episodes sampled for the blank rule: a view is blank when its first frame is blank in
/// most of them, so no single episode (a camera that failed once) moves the dataset's view.
const SAMPLED: usize = 3;

/// Which of `views` show a blank frame (every value at most 2, or no frame that decodes)
/// at step 0 of most of the sampled episodes: the first readable episodes of the shards,
/// taken in turn (first of each shard, then second, ...) up to `SAMPLED`.
fn blank_views(build: &Build, splits: &[String], views: &[&str]) -> Vec<String> {
    let Ok(files) = RecordStream::shards(build, splits) else {
        return Vec::new();
    };
    let prefix = build.schema.steps_prefix.as_deref().unwrap_or("");
    let mut shards: Vec<_> = files
        .iter()
        .map(|&(split, shard)| first_records(build, split, shard))
        .collect();
    let mut blank_in = vec![0usize; views.len()];
    let mut sampled = 0;
    while sampled < SAMPLED && !shards.is_empty() {
        // One readable episode from each shard in turn; a shard with none left drops out.
        shards.retain_mut(|records| {
            if sampled >= SAMPLED {
                return true;
            }
            let ep = records.by_ref().find_map(|item| {
                item.and_then(|raw| tfds::decode_episode(&build.schema, raw).map_err(Skip::Episode))
                    .ok()
            });
            let Some(ep) = ep else {
                return false;
            };
            sampled += 1;
            for c in ep.views() {
                let Some(i) = views.iter().position(|v| *v == c.leaf.short_key(prefix)) else {
                    continue;
                };
                let lit = c
                    .bytes_step(0)
                    .and_then(|b| crate::transform::frames::decode(b, c.leaf.dtype).ok())
                    .is_some_and(|f| match f {
                        crate::transform::frames::Frame::Rgb8 { data, .. } => {
                            data.iter().any(|&p| p > 2)
                        }
                        _ => false,
                    });
                if !lit {
                    blank_in[i] += 1;
                }
            }
            true
        });
    }
    views
        .iter()
        .zip(&blank_in)
        .filter(|&(_, &n)| sampled > 0 && 2 * n > sampled)
        .map(|(v, _)| v.to_string())
        .collect()
}

/// The records of a shard one at a time, each fetched alone once its length is known: the
/// first readable one is all [`blank_views`] needs, and a stream would fetch megabytes of
/// a remote shard to give it.
fn first_records<'a>(
    build: &'a Build,
    split: usize,
    shard: usize,
) -> impl Iterator<Item = std::result::Result<tfds::RawEpisode, Skip>> + 'a {
    use crate::source::skim::{Skimmed, Walker};
    let s = &build.splits[split];
    let mut walker = s
        .shards
        .get(shard)
        .and_then(|p| Walker::open(p, crate::source::tfrecord::DEFAULT_MAX_RECORD_LEN).ok());
    std::iter::from_fn(move || {
        let (index, offset, len) = match walker.as_mut()?.next(&|_| false).ok().flatten()? {
            Skimmed::Features(f) => (f.record_index, f.offset, f.record_bytes),
            Skimmed::Whole {
                record_index,
                offset,
                record_bytes,
            } => (record_index, offset, record_bytes),
            Skimmed::RestFrom { .. } => return None,
        };
        Some(tfds::read_record(
            build,
            &s.name,
            shard,
            index,
            offset,
            Some(len),
        ))
    })
}
