//! `subset.yaml` → a typed, validated selection of datasets and episodes, with positioned errors.
//!
//! Parsing is serde-saphyr (line:column and a source snippet on every error, duplicate keys
//! included); unknown keys are refused. Relative paths resolve against the manifest's folder.
//! Checks that need the data (does the split exist? is the rate known?) happen in the plan,
//! which reports them with the line of the offending key.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_saphyr::Spanned;

use crate::error::{Error, Result};
use crate::time::Rate;

/// Manifest format version this build reads.
pub const MANIFEST_VERSION: u32 = 1;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    version: Spanned<u32>,
    /// Output directory of the build.
    output: Spanned<String>,
    /// Default camera view (step feature key) fed to the model.
    #[serde(default)]
    camera: Option<Spanned<String>>,
    #[serde(default)]
    pipeline: Option<Spanned<PipelineSpec>>,
    datasets: Vec<Spanned<RawDataset>>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDataset {
    path: Spanned<String>,
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    control_hz: Option<Spanned<Rate>>,
    #[serde(default)]
    splits: Option<Spanned<Vec<String>>>,
    #[serde(default)]
    camera: Option<Spanned<String>>,
    #[serde(default)]
    episodes: Option<Spanned<Selection>>,
}

/// Model and synthesis settings.
#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PipelineSpec {
    /// Model pack directory; the embedded reference pack when absent.
    #[serde(default)]
    pub pack: Option<String>,
    /// Base seed; per-episode seeds derive from it and the episode identity.
    #[serde(default)]
    pub seed: u64,
    /// Target shard size in MB (default 256).
    #[serde(default)]
    pub shard_mb: Option<f64>,
    /// Most episodes per shard (default 128): a shard's writer holds every row group's
    /// metadata until it closes the shard, so this bounds memory however small episodes are.
    #[serde(default)]
    pub shard_episodes: Option<std::num::NonZeroU64>,
    /// How planning reads records; absent: `skim` for datasets in object storage, `full`
    /// for local ones.
    #[serde(default)]
    pub planning: Option<Planning>,
}

/// How planning reads a dataset's records.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Planning {
    /// Every byte: each record's CRC, hash and frames are checked while planning.
    Full,
    /// The small features only, past the frames; the build checks the rest as it reads.
    Skim,
}

/// Which episodes of a dataset to take. Absent or `all` = every episode.
#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// Index ranges within each split, in file order: `"0..10"`, `"20..=25"`, `"7"`.
    #[serde(default)]
    pub ranges: Vec<String>,
    /// Explicit episode identities (`episode_metadata/file_path`, `episode_id`, or `split/<16 hex digits of a sha256 over its small features>`).
    #[serde(default)]
    pub ids: Vec<String>,
    /// Keep episodes whose instruction contains any of these strings.
    #[serde(default)]
    pub instruction: Option<InstructionFilter>,
    /// Keep episodes whose skill (`manifests/skills.yaml`, from the instruction) is one of
    /// these; `other` is the skill of instructions no entry matches.
    #[serde(default)]
    pub skills: Vec<String>,
    /// Seeded random sample of K episodes from what the other rules keep.
    #[serde(default)]
    pub sample: Option<Sample>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InstructionFilter {
    pub contains: Vec<String>,
    #[serde(default = "yes")]
    pub ignore_case: bool,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Sample {
    pub k: usize,
    #[serde(default)]
    pub seed: u64,
}

/// A position in the manifest, for errors found after parsing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Pos {
    pub line: u64,
    pub column: u64,
}

fn pos<T>(s: &Spanned<T>) -> Pos {
    Pos {
        line: s.referenced.line(),
        column: s.referenced.column(),
    }
}

/// The splits a dataset entry without `splits` takes: training data only, so a policy
/// pretrained on the output can still be evaluated on the sources' test and val splits.
pub const DEFAULT_SPLITS: &[&str] = &["train"];

/// One dataset entry, paths resolved.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetSpec {
    pub path: PathBuf,
    pub path_pos: Pos,
    pub name: Option<String>,
    pub control_hz: Option<(Rate, Pos)>,
    /// The splits taken, in order: the manifest's `splits`, else [`DEFAULT_SPLITS`]. Never
    /// every split by default: OXE's test and val splits are what a policy is evaluated on.
    pub splits: Vec<String>,
    pub splits_pos: Option<Pos>,
    pub camera: Option<(String, Pos)>,
    pub episodes: Selection,
    pub episodes_pos: Option<Pos>,
    /// Where the entry starts.
    pub pos: Pos,
}

/// A parsed manifest.
#[derive(Debug, Clone, Serialize)]
pub struct Manifest {
    pub path: PathBuf,
    pub output: PathBuf,
    pub camera: Option<(String, Pos)>,
    pub pipeline: PipelineSpec,
    /// `pipeline.pack` resolved against the manifest's folder; `None` = the embedded reference pack.
    pub pack: Option<PathBuf>,
    pub datasets: Vec<DatasetSpec>,
    /// sha256 of the manifest bytes, for provenance and resume checks.
    pub sha256: String,
}

impl Manifest {
    pub fn load(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::io(e, "cannot read manifest", path))?;
        Manifest::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Manifest> {
        let options = serde_saphyr::options! { strict_booleans: true };
        let raw: RawManifest = serde_saphyr::from_str_with_options(text, options).map_err(|e| {
            let (line, column) = e.location().map_or((0, 0), |l| (l.line(), l.column()));
            let mut message = yaml_message(&e.to_string(), path);
            let more = other_unknown_keys(text, line);
            if !more.is_empty() {
                message = format!("{message}\nalso unknown: {}", more.join(", "));
            }
            Error::Manifest {
                message,
                line,
                column,
                path: path.to_path_buf(),
            }
        })?;
        let err = |p: Pos, message: String| Error::Manifest {
            message,
            line: p.line,
            column: p.column,
            path: path.to_path_buf(),
        };
        if raw.version.value != MANIFEST_VERSION {
            return Err(err(
                pos(&raw.version),
                format!("manifest version {} is not supported (this build reads version {MANIFEST_VERSION})", raw.version.value),
            ));
        }
        let pipeline = raw
            .pipeline
            .as_ref()
            .map(|p| p.value.clone())
            .unwrap_or_default();
        if let Some(p) = &raw.pipeline {
            check_pipeline(&p.value)
                .map_err(|(key, m)| err(key_pos(text, key).unwrap_or(pos(p)), m))?;
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &str| {
            if let Some(url) = crate::source::remote::normalize(p) {
                url
            } else if Path::new(p).is_absolute() {
                PathBuf::from(p)
            } else {
                normalize(&base.join(p))
            }
        };
        if raw.datasets.is_empty() {
            return Err(err(
                Pos { line: 1, column: 1 },
                "`datasets` is empty: name at least one dataset".into(),
            ));
        }
        let mut datasets = Vec::new();
        for d in &raw.datasets {
            let entry_pos = pos(d);
            let d = &d.value;
            if d.path.value.trim().is_empty() {
                return Err(err(pos(&d.path), "`path` is empty".into()));
            }
            let episodes = d
                .episodes
                .as_ref()
                .map(|s| s.value.clone())
                .unwrap_or_default();
            if let Some(s) = &d.episodes {
                for r in &episodes.ranges {
                    parse_range(r).map_err(|m| err(pos(s), m))?;
                }
                if let Some(sample) = &episodes.sample {
                    if sample.k == 0 {
                        return Err(err(pos(s), "`sample.k` must be at least 1".into()));
                    }
                }
                if let Some(f) = &episodes.instruction {
                    if f.contains.is_empty() {
                        return Err(err(pos(s), "`instruction.contains` is empty".into()));
                    }
                }
            }
            if let Some(sp) = d.splits.as_ref().filter(|s| s.value.is_empty()) {
                return Err(err(
                    pos(sp),
                    "`splits` is empty; name the splits to take (without `splits:`, train only)"
                        .into(),
                ));
            }
            datasets.push(DatasetSpec {
                path: resolve(&d.path.value),
                path_pos: pos(&d.path),
                name: d.name.clone(),
                control_hz: d.control_hz.as_ref().map(|r| (r.value, pos(r))),
                splits: d.splits.as_ref().map_or_else(
                    || DEFAULT_SPLITS.iter().map(|s| s.to_string()).collect(),
                    |s| s.value.clone(),
                ),
                splits_pos: d.splits.as_ref().map(pos),
                camera: d.camera.as_ref().map(|c| (c.value.clone(), pos(c))),
                episodes,
                episodes_pos: d.episodes.as_ref().map(pos),
                pos: entry_pos,
            });
        }
        use sha2::Digest as _;
        Ok(Manifest {
            path: path.to_path_buf(),
            output: resolve(&raw.output.value),
            camera: raw.camera.as_ref().map(|c| (c.value.clone(), pos(c))),
            pack: pipeline.pack.as_deref().map(resolve),
            pipeline,
            datasets,
            sha256: hex::encode(sha2::Sha256::digest(text.as_bytes())),
        })
    }

    /// An error at a manifest position.
    pub fn error_at(&self, p: Pos, message: impl Into<String>) -> Error {
        Error::Manifest {
            message: message.into(),
            line: p.line,
            column: p.column,
            path: self.path.clone(),
        }
    }
}

/// Removes `.` and `x/..` lexically (no filesystem access), so paths print as people expect.
fn normalize(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            other => out.push(other.as_os_str()),
        }
    }
    if out.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        out
    }
}

/// `"a..b"` (half open), `"a..=b"` (inclusive) or `"a"` → `[start, end)`.
/// Zero or absurd sizes would plan one shard per record, or none at all. An error names
/// the key it is about, so it points at that key's line.
fn check_pipeline(p: &PipelineSpec) -> std::result::Result<(), (&'static str, String)> {
    if let Some(mb) = p
        .shard_mb
        .filter(|mb| !(mb.is_finite() && (1.0..=100_000.0).contains(mb)))
    {
        return Err((
            "shard_mb",
            format!("pipeline.shard_mb is {mb}; it must be between 1 and 100000 (MB)"),
        ));
    }
    if let Some(n) = p.shard_episodes.filter(|n| n.get() > 1_000_000) {
        return Err((
            "shard_episodes",
            format!("pipeline.shard_episodes is {n}; it must be between 1 and 1000000"),
        ));
    }
    Ok(())
}

/// Where `pipeline.KEY`'s value is: the settings are plain values (no spans, they are
/// serialized into the plan), so on an error the text is read again for that one key.
fn key_pos(text: &str, key: &str) -> Option<Pos> {
    #[derive(Deserialize)]
    struct Keys {
        #[serde(default)]
        shard_mb: Option<Spanned<serde_json::Value>>,
        #[serde(default)]
        shard_episodes: Option<Spanned<serde_json::Value>>,
    }
    #[derive(Deserialize)]
    struct Outer {
        pipeline: Option<Keys>,
    }
    let keys = serde_saphyr::from_str::<Outer>(text).ok()?.pipeline?;
    let at = match key {
        "shard_mb" => keys.shard_mb,
        _ => keys.shard_episodes,
    }?;
    Some(pos(&at))
}

/// The unknown keys after the first (at `first_line`), so one run names them all: the
/// parser stops at the first, so each one found is blanked out (with the block under it)
/// and the text parsed again, up to 20 times. Blanking keeps every line number.
fn other_unknown_keys(text: &str, first_line: u64) -> Vec<String> {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let blank = |lines: &mut Vec<String>, line: u64| -> bool {
        let Some(i) = (line as usize).checked_sub(1).filter(|i| *i < lines.len()) else {
            return false;
        };
        let indent = lines[i].len() - lines[i].trim_start().len();
        // A key that opens a list item carries the item with it: stop there.
        if lines[i].trim_start().starts_with('-') {
            return false;
        }
        lines[i].clear();
        let mut j = i + 1;
        while j < lines.len() {
            let l = &lines[j];
            let deeper = l.len() - l.trim_start().len() > indent;
            if !(l.trim().is_empty() || deeper) {
                break;
            }
            lines[j].clear();
            j += 1;
        }
        true
    };
    let mut found = Vec::new();
    if !blank(&mut lines, first_line) {
        return found;
    }
    for _ in 0..20 {
        let t = lines.join("\n");
        let options = serde_saphyr::options! { strict_booleans: true };
        let Err(e) = serde_saphyr::from_str_with_options::<RawManifest>(&t, options) else {
            break;
        };
        let msg = e.to_string();
        let Some(at) = msg.find("unknown field `") else {
            break;
        };
        let key = msg[at + 15..].split('`').next().unwrap_or("").to_string();
        let line = e.location().map_or(0, |l| l.line());
        found.push(format!("`{key}` (line {line})"));
        if !blank(&mut lines, line) {
            break;
        }
    }
    found
}

/// The YAML library's message in the manifest's terms: the position is printed once (by
/// the error itself), the snippet names the file, and its wording of duplicate keys and
/// bad numbers says what to do.
fn yaml_message(raw: &str, path: &Path) -> String {
    let mut m = raw.to_string();
    // "error: line 3 column 1: " repeats the position the error already leads with.
    if let Some(rest) = m.strip_prefix("error: ") {
        m = match rest.split_once(": ") {
            Some((head, tail)) if head.starts_with("line ") => tail.to_string(),
            _ => rest.to_string(),
        };
    }
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    m = m.replace("<input>", &name);
    if let Some(start) = m.find("duplicate mapping key: ") {
        let rest = &m[start + "duplicate mapping key: ".len()..];
        let key = rest.split(',').next().unwrap_or(rest).trim().to_string();
        m = m.replace(
            &format!(
                "duplicate mapping key: {key}, set DuplicateKeyPolicy in Options if acceptable"
            ),
            &format!("duplicate key `{key}` (each key once)"),
        );
    }
    if let Some(at) = m.find("unknown field `") {
        // "unknown field `episods`, expected one of path, ..., episodes": name the near one.
        let rest = &m[at + 15..];
        let key = rest.split('`').next().unwrap_or("").to_string();
        let options = rest
            .split_once("expected one of ")
            .map(|(_, o)| o.lines().next().unwrap_or(o).to_string())
            .unwrap_or_default();
        let hint = crate::error::did_you_mean(&key, options.split(", ").map(str::trim));
        if let Some(end) = m[at..].find('\n').map(|e| at + e) {
            m.insert_str(end, &hint);
        } else {
            m.push_str(&hint);
        }
    }
    if m.contains("tabs disallowed") {
        let end = m.find('\n').unwrap_or(m.len());
        m.insert_str(end, ": indent with spaces (YAML does not allow tabs)");
    }
    m.replace(
        "invalid u64",
        "expected a whole number from 0 to 18446744073709551615",
    )
}

pub fn parse_range(s: &str) -> std::result::Result<(u64, u64), String> {
    let bad = || format!("episode range {s:?} is not of the form \"3\", \"0..10\" or \"0..=9\"");
    let num = |x: &str| x.trim().parse::<u64>().map_err(|_| bad());
    let (a, b) = if let Some((a, b)) = s.split_once("..=") {
        (num(a)?, num(b)?.checked_add(1).ok_or_else(bad)?)
    } else if let Some((a, b)) = s.split_once("..") {
        (num(a)?, num(b)?)
    } else {
        let a = num(s)?;
        (a, a + 1)
    };
    if b <= a {
        return Err(format!("episode range {s:?} is empty"));
    }
    Ok((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Manifest> {
        Manifest::parse(s, Path::new("/m/subset.yaml"))
    }

    const GOOD: &str = "version: 1\noutput: out\ndatasets:\n  - path: data/ds_a/1.0.0\n    control_hz: 12.5\n    episodes:\n      ranges: [\"0..3\", \"5\"]\n      sample: {k: 2, seed: 9}\n";

    #[test]
    fn parses_and_resolves_paths() {
        let m = parse(GOOD).unwrap();
        assert_eq!(m.output, PathBuf::from("/m/out"));
        assert_eq!(m.datasets[0].path, PathBuf::from("/m/data/ds_a/1.0.0"));
        assert_eq!(
            m.datasets[0].control_hz.unwrap().0,
            Rate::new(25, 2).unwrap()
        );
        assert_eq!(m.datasets[0].control_hz.unwrap().1.line, 5);
        assert_eq!(
            m.datasets[0].episodes.sample,
            Some(Sample { k: 2, seed: 9 })
        );
    }

    #[test]
    fn typo_is_refused_with_its_position() {
        let e = parse(&GOOD.replace("control_hz", "contrl_hz")).unwrap_err();
        let Error::Manifest { line, message, .. } = &e else {
            panic!("{e}")
        };
        assert_eq!(*line, 5, "{message}");
        assert!(message.contains("contrl_hz"), "{message}");
    }

    #[test]
    fn bad_values_are_positioned() {
        let e = parse(&GOOD.replace("12.5", "fast")).unwrap_err();
        assert!(matches!(e, Error::Manifest { line: 5, .. }), "{e}");
        let e = parse(&GOOD.replace("\"5\"", "\"9..2\"")).unwrap_err();
        assert!(matches!(e, Error::Manifest { line: 7, .. }), "{e}");
        let e = parse(&GOOD.replace("version: 1", "version: 7")).unwrap_err();
        assert!(matches!(e, Error::Manifest { line: 1, .. }), "{e}");
        let e = parse("version: 1\noutput: a\noutput: b\ndatasets: []\n").unwrap_err();
        assert!(matches!(e, Error::Manifest { line: 3, .. }), "{e}");
    }

    #[test]
    fn relative_paths_are_normalized() {
        assert_eq!(
            normalize(Path::new("manifests/../out/demo")),
            PathBuf::from("out/demo")
        );
        assert_eq!(normalize(Path::new("../a/./b")), PathBuf::from("../a/b"));
        assert_eq!(normalize(Path::new("/m/x/../../y")), PathBuf::from("/y"));
    }

    #[test]
    fn ranges() {
        assert_eq!(parse_range("0..10"), Ok((0, 10)));
        assert_eq!(parse_range("3..=4"), Ok((3, 5)));
        assert_eq!(parse_range("7"), Ok((7, 8)));
        assert!(parse_range("5..5").is_err());
        assert!(parse_range("x").is_err());
    }
}
