//! `openx-sound inspect` and `dump`: what a dataset holds, for people (text) and scripts (JSON).
//!
//! Inspect streams every record once (bounded by `max_episodes`), so step counts, sniffed
//! image formats, frame sizes and blank camera views come from the data, not from metadata
//! that real OXE builds often get wrong.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::json;
use sha2::{Digest, Sha256};

use crate::error::Result;
use crate::model::{Episode, ImageFormat, LeafKind, Values};
use crate::source::registry::{self, RateSource};
use crate::source::tfds::{self, Build, RecordStream};
use crate::time::Rate;
use crate::transform::frames::{self, Frame};

#[derive(Debug, Serialize)]
pub struct Inspection {
    pub path: PathBuf,
    pub builds: Vec<BuildReport>,
}

#[derive(Debug, Serialize)]
pub struct BuildReport {
    pub dir: PathBuf,
    pub name: String,
    pub version: String,
    pub version_in_info: String,
    pub config: Option<String>,
    pub control_hz: Option<Rate>,
    pub control_hz_source: Option<RateSource>,
    pub control_hz_error: Option<String>,
    pub splits: Vec<SplitReport>,
    pub features: Vec<FeatureReport>,
    /// A few distinct instructions, in file order.
    pub instructions: Vec<String>,
    /// Everything that could not be read, one line each.
    pub problems: Vec<String>,
    /// True when the scan stopped at `max_episodes`.
    pub truncated: bool,
}

#[derive(Debug, Serialize, Default)]
pub struct SplitReport {
    pub name: String,
    pub shards: usize,
    pub episodes_declared: u64,
    pub episodes_read: u64,
    pub episodes_skipped: u64,
    pub steps_total: u64,
    pub steps_min: Option<u64>,
    pub steps_max: Option<u64>,
    pub num_bytes: Option<u64>,
}

#[derive(Debug, Serialize)]
pub struct FeatureReport {
    pub key: String,
    pub level: &'static str,
    pub kind: LeafKind,
    pub dtype: String,
    pub shape: String,
    pub encoding: String,
    pub declared_format: Option<String>,
    /// Formats sniffed from the bytes, with counts of frames.
    pub sniffed: BTreeMap<String, u64>,
    /// Distinct decoded frame sizes `WxH` (first frame of each episode).
    pub frame_sizes: BTreeSet<String>,
    /// Episodes whose first frame of this view is all black (placeholder camera).
    pub blank_episodes: u64,
    pub description: Option<String>,
}

/// Resolves a control rate: an explicit rate wins, then the registry by dataset name.
pub fn resolve_rate(
    name: &str,
    explicit: Option<(Rate, RateSource)>,
) -> std::result::Result<(Rate, RateSource), String> {
    if let Some(r) = explicit {
        return Ok(r);
    }
    registry::lookup(name).ok_or_else(|| {
        format!(
            "the control rate of dataset {name:?} is not recorded in its files and not in the OXE registry; \
             set `control_hz` for it in the manifest (`inspect` takes --control-hz)"
        )
    })
}

pub fn inspect(
    path: &Path,
    control_hz: Option<Rate>,
    max_episodes: Option<u64>,
    mut on_episode: impl FnMut(),
) -> Result<Inspection> {
    let mut builds = Vec::new();
    for dir in tfds::discover(path)? {
        let build = Build::open(&dir)?;
        builds.push(inspect_build(
            &build,
            control_hz,
            max_episodes,
            &mut on_episode,
        )?);
    }
    Ok(Inspection {
        path: path.to_path_buf(),
        builds,
    })
}

fn inspect_build(
    build: &Build,
    control_hz: Option<Rate>,
    max_episodes: Option<u64>,
    on_episode: &mut impl FnMut(),
) -> Result<BuildReport> {
    let explicit = control_hz.map(|r| (r, RateSource::Manifest { line: None }));
    let (rate, rate_source, rate_error) = match resolve_rate(&build.name, explicit) {
        Ok((r, s)) => (Some(r), Some(s), None),
        Err(e) => (None, None, Some(e)),
    };
    let mut features: Vec<FeatureReport> = build
        .schema
        .leaves
        .iter()
        .map(|l| FeatureReport {
            key: l.key.clone(),
            level: if l.per_step { "step" } else { "episode" },
            kind: l.kind,
            dtype: l.dtype.name().to_string(),
            shape: l.shape_string(),
            encoding: format!("{:?}", l.encoding).to_lowercase(),
            declared_format: l.image_format.clone(),
            sniffed: BTreeMap::new(),
            frame_sizes: BTreeSet::new(),
            blank_episodes: 0,
            description: l.description.clone(),
        })
        .collect();
    let mut splits: Vec<SplitReport> = build
        .splits
        .iter()
        .map(|s| SplitReport {
            name: s.name.clone(),
            shards: s.shards.len(),
            episodes_declared: s.num_episodes(),
            num_bytes: s.num_bytes,
            ..Default::default()
        })
        .collect();
    let mut problems = Vec::new();
    let mut instructions: Vec<String> = Vec::new();
    let mut seen = 0u64;
    let mut truncated = false;
    for item in RecordStream::new(build, &[])? {
        if max_episodes.is_some_and(|m| seen >= m) {
            truncated = true;
            break;
        }
        let ep = match item
            .and_then(|raw| tfds::decode_episode(&build.schema, raw).map_err(tfds::Skip::Episode))
        {
            Ok(ep) => ep,
            Err(skip) => {
                if let tfds::Skip::Episode(e) = &skip {
                    if let Some(s) = splits.iter_mut().find(|s| s.name == e.split) {
                        s.episodes_skipped += 1;
                    }
                }
                problems.push(skip.to_string());
                continue;
            }
        };
        seen += 1;
        on_episode();
        if let Some(s) = splits.iter_mut().find(|s| s.name == ep.source.split) {
            let t = ep.num_steps as u64;
            s.episodes_read += 1;
            s.steps_total += t;
            s.steps_min = Some(s.steps_min.map_or(t, |m| m.min(t)));
            s.steps_max = Some(s.steps_max.map_or(t, |m| m.max(t)));
        }
        if let Some(i) = ep.instruction() {
            if instructions.len() < 5 && !instructions.contains(&i) {
                instructions.push(i);
            }
        }
        sniff_views(&ep, &mut features, &mut problems);
        if !ep.undeclared_keys.is_empty() {
            problems.push(format!(
                "{}: keys not declared in features.json: {}",
                ep.source,
                ep.undeclared_keys.join(", ")
            ));
        }
    }
    Ok(BuildReport {
        dir: build.dir.clone(),
        name: build.name.clone(),
        version: build.version_label().to_string(),
        version_in_info: build.version.clone(),
        config: build.config.clone(),
        control_hz: rate,
        control_hz_source: rate_source,
        control_hz_error: rate_error,
        splits,
        features,
        instructions,
        problems,
        truncated,
    })
}

/// Per camera view of one episode: the formats its frames sniff as, the size of its first
/// frame, and whether that frame is blank (a placeholder camera).
fn sniff_views(ep: &Episode, features: &mut [FeatureReport], problems: &mut Vec<String>) {
    for col in ep.views() {
        let Some(f) = features.iter_mut().find(|f| f.key == col.leaf.key) else {
            continue;
        };
        if let Values::Bytes(frames) = &col.values {
            for b in frames {
                *f.sniffed
                    .entry(ImageFormat::sniff(b).name().to_string())
                    .or_default() += 1;
            }
        }
        if let Some(first) = col.bytes_step(0) {
            match frames::decode(first, col.leaf.dtype) {
                Ok(frame) => {
                    let (w, h) = frame.dims();
                    f.frame_sizes.insert(format!("{w}x{h}"));
                    if let Frame::Rgb8 { data, .. } = &frame {
                        if data.iter().all(|&p| p <= 2) {
                            f.blank_episodes += 1;
                        }
                    }
                }
                Err(e) => problems.push(format!("{}: {} step 0: {e}", ep.source, col.leaf.key)),
            }
        }
    }
}

impl Inspection {
    /// Human-readable report.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        for b in &self.builds {
            let _ = writeln!(
                s,
                "{} {}{}  ({})",
                b.name,
                b.version,
                b.config
                    .as_ref()
                    .map(|c| format!(" config {c}"))
                    .unwrap_or_default(),
                b.dir.display()
            );
            if b.version_in_info != b.version {
                let _ = writeln!(
                    s,
                    "  note: dataset_info.json says version {:?}",
                    b.version_in_info
                );
            }
            match (&b.control_hz, &b.control_hz_source, &b.control_hz_error) {
                (Some(r), Some(src), _) => {
                    let _ = writeln!(s, "  control rate: {r} Hz  (from {src})");
                }
                (_, _, Some(e)) => {
                    let _ = writeln!(s, "  control rate: unknown — {e}");
                }
                _ => {}
            }
            let _ = writeln!(s, "  splits:");
            for sp in &b.splits {
                let steps = match (sp.steps_min, sp.steps_max) {
                    (Some(a), Some(z)) => {
                        format!("{} steps ({a}..{z} per episode)", sp.steps_total)
                    }
                    _ => "no steps read".into(),
                };
                let skipped = if sp.episodes_skipped > 0 {
                    format!(", {} SKIPPED", sp.episodes_skipped)
                } else {
                    String::new()
                };
                let _ = writeln!(
                    s,
                    "    {:<8} {} shards, {} episodes declared, {} read{skipped}, {steps}",
                    sp.name, sp.shards, sp.episodes_declared, sp.episodes_read
                );
            }
            let _ = writeln!(s, "  features:");
            for f in &b.features {
                let mut extra = String::new();
                if f.kind == LeafKind::Image {
                    let sniffed: Vec<String> =
                        f.sniffed.iter().map(|(k, v)| format!("{k}×{v}")).collect();
                    let sizes: Vec<&str> = f.frame_sizes.iter().map(String::as_str).collect();
                    let _ = write!(
                        extra,
                        "  declared format {}, sniffed {}, frames {}",
                        f.declared_format.as_deref().unwrap_or("(none)"),
                        if sniffed.is_empty() {
                            "-".into()
                        } else {
                            sniffed.join(" ")
                        },
                        if sizes.is_empty() {
                            "-".into()
                        } else {
                            sizes.join(" ")
                        }
                    );
                    if f.blank_episodes > 0 {
                        let _ = write!(extra, ", all-black in {} episodes", f.blank_episodes);
                    }
                } else if f.encoding != "none" {
                    let _ = write!(extra, "  encoding {}", f.encoding);
                }
                let _ = writeln!(
                    s,
                    "    {:<7} {:<52} {:<11} {:<8} {:<12}{extra}",
                    f.level,
                    f.key,
                    format!("{:?}", f.kind).to_lowercase(),
                    f.dtype,
                    f.shape
                );
            }
            if !b.instructions.is_empty() {
                let _ = writeln!(s, "  instructions (first distinct):");
                for i in &b.instructions {
                    let _ = writeln!(s, "    {i:?}");
                }
            }
            if b.truncated {
                let _ = writeln!(
                    s,
                    "  (scan stopped at --max-episodes; counts cover the episodes read)"
                );
            }
            if !b.problems.is_empty() {
                let _ = writeln!(s, "  problems ({}):", b.problems.len());
                for p in &b.problems {
                    let _ = writeln!(s, "    {}", p.replace('\n', "\n      "));
                }
            }
        }
        s
    }
}

/// Canonical, hash-based dump of one episode, comparable value by value with the dump that
/// `tests/tfds/dump_tfds.py` makes from TensorFlow Datasets for the same files.
pub fn dump_episode(ep: &Episode) -> serde_json::Value {
    let mut features = serde_json::Map::new();
    for col in ep.steps.iter().chain(ep.meta.iter()) {
        let canonical = col.values.canonical_bytes();
        let mut entry = json!({
            "count": col.values.len(),
            "storage": col.values.storage(),
            "sha256": hex::encode(Sha256::digest(&canonical)),
        });
        match &col.values {
            Values::Bytes(b) => {
                if col.leaf.kind == LeafKind::Image {
                    if let Some(first) = b.first() {
                        if let Ok(Frame::Rgb8 {
                            width,
                            height,
                            data,
                        }) = frames::decode(first, col.leaf.dtype)
                        {
                            let mean = data.iter().map(|&p| p as f64).sum::<f64>()
                                / data.len().max(1) as f64;
                            entry["first_frame"] =
                                json!({"width": width, "height": height, "mean": mean});
                        }
                    }
                } else if let Some(first) = b.first() {
                    entry["first"] = json!(String::from_utf8_lossy(first));
                }
            }
            Values::F32(v) => {
                entry["head"] = json!(v.iter().take(8).map(|&x| x as f64).collect::<Vec<_>>())
            }
            Values::F64(v) => entry["head"] = json!(v.iter().take(8).collect::<Vec<_>>()),
            Values::I64(v) => entry["head"] = json!(v.iter().take(8).collect::<Vec<_>>()),
            Values::U64(v) => entry["head"] = json!(v.iter().take(8).collect::<Vec<_>>()),
        }
        features.insert(col.leaf.key.clone(), entry);
    }
    json!({
        "split": ep.source.split,
        "index": ep.source.index_in_split,
        "identity": ep.identity,
        "num_steps": ep.num_steps,
        "features": features,
    })
}
