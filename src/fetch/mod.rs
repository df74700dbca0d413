//! What a manifest needs from the OXE bucket: per dataset its bucket URL, the files a build reads (only the selected splits) with their sizes when known, and ready download commands.
//!
//! OXE is published as TFDS version directories under `gs://gresearch/robotics/NAME/VERSION`
//! (anonymously readable, also as `https://storage.googleapis.com/gresearch/robotics/...`).
//! A dataset already on disk is read (its `dataset_info.json` names every shard file); one
//! that is not is named from its manifest path (`.../NAME/VERSION`) or the registry, and
//! its shard files by pattern until its `dataset_info.json` is fetched.

use std::path::{Path, PathBuf};

use serde::Serialize;

mod cost;
pub use cost::{Expected, SKIM_SHARE};

use crate::manifest::{DatasetSpec, Manifest};
use crate::source::{registry, remote, tfds};

pub const BUCKET: &str = "gs://gresearch/robotics";
pub const HTTPS: &str = "https://storage.googleapis.com/gresearch/robotics";

#[derive(Debug, Clone, Serialize)]
pub struct Need {
    pub name: String,
    /// Bytes on disk when present, else as published (a split's `numBytes`) when known.
    pub bytes: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetSources {
    pub line: u64,
    pub name: String,
    pub version: String,
    /// Where the manifest reads it.
    pub path: PathBuf,
    pub present: bool,
    /// Where OXE publishes it (None for a dataset that is not OXE's: nothing to fetch).
    pub bucket: Option<String>,
    pub https: Option<String>,
    /// The splits the selection reads (all when the manifest names none).
    pub splits: Vec<String>,
    pub files: Vec<Need>,
    pub bytes: Option<u64>,
    /// What the build's `dataset_info.json` publishes for the splits read, when the
    /// registry has it for this version: episodes, shards and bytes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub published: Option<PublishedFigures>,
    /// What the selection takes and costs, by the figures of the build on disk or else the
    /// published ones (nothing is read).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected: Option<Expected>,
    /// What does not add up (a sample cap above the published count).
    pub warnings: Vec<String>,
    pub commands: Vec<String>,
    pub note: String,
}

/// Published figures of the splits a manifest entry reads, and where they come from.
#[derive(Debug, Clone, Serialize)]
pub struct PublishedFigures {
    pub episodes: u64,
    pub shards: u64,
    pub bytes: u64,
    pub source: &'static str,
    /// The figures are the build's own `dataset_info.json` (`source` says so at length).
    #[serde(skip)]
    pub from_dataset_info: bool,
}

/// The published figures of `name` at `version`, for `splits` (all when empty).
fn published(name: &str, version: &str, splits: &[String]) -> Option<PublishedFigures> {
    let p = registry::published(name).filter(|p| p.version == version)?;
    let chosen: Vec<_> = p.splits_of(splits).collect();
    (!chosen.is_empty()).then(|| PublishedFigures {
        episodes: chosen.iter().map(|s| s.1).sum(),
        shards: chosen.iter().map(|s| s.2).sum(),
        bytes: chosen
            .iter()
            .filter_map(|s| registry::size_bytes(s.3))
            .sum(),
        source: p.source,
        from_dataset_info: p.from_dataset_info(),
    })
}

fn looks_like_version(s: &str) -> bool {
    let parts: Vec<&str> = s.split('.').collect();
    parts.len() == 3
        && parts
            .iter()
            .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
}

/// The OXE name and version a manifest entry means, without the data.
fn name_version(spec: &DatasetSpec) -> (String, String) {
    let last = spec
        .path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (name, version) = if looks_like_version(&last) {
        let parent = spec
            .path
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        (parent, last)
    } else {
        (last, String::new())
    };
    let name = spec
        .name
        .clone()
        .filter(|n| registry::entry(n).is_some())
        .unwrap_or(name);
    let version = if version.is_empty() {
        registry::entry(&name)
            .and_then(|e| e.versions.last())
            .map(|v| v.to_string())
            .unwrap_or_default()
    } else {
        version
    };
    (name, version)
}

pub fn sources(m: &Manifest) -> Vec<DatasetSources> {
    m.datasets.iter().map(dataset_sources).collect()
}

/// (split, episodes, bytes) of the splits taken: the build's own when it is at hand, else
/// as published.
fn split_figures(
    built: Option<&tfds::Build>,
    (name, version): (&str, &str),
    splits: &[String],
    size_of: &dyn Fn(&Path) -> Option<u64>,
) -> Vec<(String, u64, u64)> {
    match built {
        Some(b) => b
            .splits
            .iter()
            .filter(|s| splits.contains(&s.name))
            .map(|s| {
                let bytes = s.shards.iter().filter_map(|p| size_of(p)).sum();
                (s.name.clone(), s.num_episodes(), bytes)
            })
            .collect(),
        None => cost::published_splits(name, version, splits),
    }
}

/// What one manifest entry needs.
pub fn dataset_sources(spec: &DatasetSpec) -> DatasetSources {
    // Kept with its error: offline, a remote build says what the network said.
    let opened = tfds::resolve_one(&spec.path).and_then(|d| tfds::Build::open(&d));
    let open_error = opened.as_ref().err().map(|e| e.to_string());
    let built = opened.ok();
    let (name, version) = match &built {
        Some(b) => (b.name.clone(), b.version.clone()),
        None => name_version(spec),
    };
    let splits: Vec<String> = match (&built, spec.splits.is_empty()) {
        (Some(b), true) => b.splits.iter().map(|s| s.name.clone()).collect(),
        _ => spec.splits.clone(),
    };
    let remote = remote::is_remote(&spec.path);
    // A remote source's sizes come from the store (one HEAD each).
    let size_of = |p: &Path| {
        if remote {
            remote::head(p).ok().map(|m| m.size)
        } else {
            std::fs::metadata(p).ok().map(|m| m.len())
        }
    };
    let (files, mut note) = files_needed(built.as_ref(), (&name, &version), &splits, &size_of);
    let bytes = files.iter().map(|f| f.bytes).sum::<Option<u64>>();
    let elsewhere = registry::published_elsewhere(&name);
    let in_oxe = registry::entry(&name).is_some() || elsewhere.is_some();
    let (bucket, https) = match elsewhere {
        Some((base, _)) => (
            format!("{base}/{name}/{version}"),
            format!("{base}/{name}/{version}"),
        ),
        None => (
            format!("{BUCKET}/{name}/{version}"),
            format!("{HTTPS}/{name}/{version}"),
        ),
    };
    if let (Some((_, source)), false) = (elsewhere, remote) {
        note = format!(
            "{}{}not in the OXE bucket: published over HTTPS at {bucket} ({source})",
            note,
            if note.is_empty() { "" } else { "; " }
        );
    }
    if remote {
        note = if built.is_some() {
            format!("read straight from object storage: nothing to fetch (`{}=DIR` keeps a local copy of each shard read)", remote::CACHE_ENV)
        } else {
            format!(
                "not readable at this URL: {}",
                open_error.as_deref().unwrap_or("no answer")
            )
        };
    } else if built.is_some() {
        note = "on disk: nothing to fetch".into();
    }
    if !in_oxe && built.is_some() {
        note = format!(
            "{note}; {name:?} is not an OXE dataset, so there is no bucket to fetch it from"
        );
    }
    let figures = split_figures(built.as_ref(), (&name, &version), &splits, &size_of);
    let (expected, warnings) = cost::expected(spec, &name, &figures);
    // No command for what is read in place, is already on disk (a copy would write over the
    // folder), or is not OXE's (there is nothing to copy it from).
    let commands = match (remote || built.is_some() || !in_oxe, elsewhere) {
        (true, _) => Vec::new(),
        (false, Some(_)) => vec![wget_command(spec, &bucket, &name, &splits)],
        (false, None) => fetch_commands(spec, &files, &bucket, &name, &version),
    };
    DatasetSources {
        line: spec.pos.line,
        published: published(&name, &version, &splits),
        expected,
        warnings,
        name,
        version,
        path: spec.path.clone(),
        present: built.is_some(),
        bucket: in_oxe.then_some(bucket),
        https: in_oxe.then_some(https),
        splits,
        files,
        bytes,
        commands,
        note,
    }
}

/// The files a build of `splits` reads, sized where they can be (on disk or by the store),
/// and the note for a build not yet at hand.
fn files_needed(
    built: Option<&tfds::Build>,
    (name, version): (&str, &str),
    splits: &[String],
    size_of: &dyn Fn(&Path) -> Option<u64>,
) -> (Vec<Need>, String) {
    let mut files = vec![
        Need {
            name: "dataset_info.json".into(),
            bytes: None,
        },
        Need {
            name: "features.json".into(),
            bytes: None,
        },
    ];
    let mut note = String::new();
    match built {
        Some(b) => {
            for f in &mut files {
                f.bytes = size_of(&b.dir.join(&f.name));
            }
            for s in b.splits.iter().filter(|s| splits.contains(&s.name)) {
                for p in &s.shards {
                    files.push(Need {
                        name: p
                            .file_name()
                            .map(|n| n.to_string_lossy().into_owned())
                            .unwrap_or_default(),
                        bytes: size_of(p),
                    });
                }
            }
        }
        None => {
            // Sized as published until the files are on disk.
            let published = cost::published_splits(name, version, splits);
            for s in splits {
                files.push(Need {
                    name: format!("{name}-{s}.tfrecord-*"),
                    bytes: published.iter().find(|p| &p.0 == s).map(|p| p.2),
                });
            }
            note = if registry::entry(name).is_some() {
                "not on disk: the shard files are named by pattern; fetch dataset_info.json first and rerun for the exact files and sizes".into()
            } else {
                format!("not on disk, and {name:?} is not an OXE dataset the registry knows: check the path's NAME/VERSION")
            };
        }
    }
    (files, note)
}

/// A `wget` mirror of a build published over plain HTTPS into the manifest's path (the
/// folder's index pages are not kept). A manifest can also name the URL as its path and
/// read it in place.
/// Only the metadata and the shards of the splits taken are kept (`--accept`): a mirror of
/// the folder would fetch the test and val splits too.
fn wget_command(spec: &DatasetSpec, url: &str, name: &str, splits: &[String]) -> String {
    let dest = spec.path.display().to_string();
    let accept: Vec<String> = ["dataset_info.json".to_string(), "features.json".to_string()]
        .into_iter()
        .chain(splits.iter().map(|s| format!("{name}-{s}.tfrecord-*")))
        .collect();
    format!(
        "mkdir -p '{dest}' && wget -r -np -nH -nd -c --accept '{}' --reject 'index.html*' -P '{dest}' '{url}/'",
        accept.join(",")
    )
}

/// Ready `gcloud` / `gsutil` / `rclone` commands that copy what `files` names into the
/// manifest's path: the whole version folder when every split is read.
fn fetch_commands(
    spec: &DatasetSpec,
    files: &[Need],
    bucket: &str,
    name: &str,
    version: &str,
) -> Vec<String> {
    let dest = spec.path.display().to_string();
    // The whole version folder when the splits taken are all it has (as the build on disk
    // or the registry's published figures say): one recursive copy instead of patterns.
    let have: Vec<String> = tfds::resolve_one(&spec.path)
        .ok()
        .and_then(|d| tfds::Build::open(&d).ok())
        .map(|b| b.splits.iter().map(|s| s.name.clone()).collect())
        .or_else(|| {
            registry::published(name)
                .filter(|p| p.version == version)
                .map(|p| p.splits.iter().map(|s| s.0.to_string()).collect())
        })
        .unwrap_or_default();
    let all = !have.is_empty() && have.iter().all(|s| spec.splits.contains(s));
    let objects: Vec<String> = files
        .iter()
        .map(|f| format!("'{bucket}/{}'", f.name))
        .collect();
    if all {
        let parent = spec
            .path
            .parent()
            .map(Path::display)
            .map(|d| d.to_string())
            .unwrap_or_default();
        vec![
            format!("mkdir -p '{parent}' && gcloud storage cp -r '{bucket}' '{parent}/'"),
            format!("mkdir -p '{parent}' && gsutil -m cp -r '{bucket}' '{parent}/'"),
            format!(
                "rclone copy ':gcs:gresearch/robotics/{name}/{version}' '{dest}' --gcs-anonymous"
            ),
        ]
    } else {
        let includes: Vec<String> = files
            .iter()
            .map(|f| format!("--include '{}'", f.name))
            .collect();
        vec![
            format!("mkdir -p '{dest}' && gcloud storage cp {} '{dest}/'", objects.join(" ")),
            format!("mkdir -p '{dest}' && gsutil -m cp {} '{dest}/'", objects.join(" ")),
            format!("rclone copy ':gcs:gresearch/robotics/{name}/{version}' '{dest}' --gcs-anonymous {}", includes.join(" ")),
        ]
    }
}

/// What `m` is expected to select, from the registry's published figures alone (no file or
/// object is opened, so planning can say it before it reads): one line per dataset with
/// figures, the total, and the warnings (caps above the published counts).
pub fn expected_selection(m: &Manifest) -> (Vec<String>, Vec<String>) {
    let mut lines = Vec::new();
    let mut warnings = Vec::new();
    let (mut at_most, mut published, mut without) = (0u64, 0u64, Vec::new());
    for spec in &m.datasets {
        let (name, version) = name_version(spec);
        let figures = cost::published_splits(&name, &version, &spec.splits);
        let (e, w) = cost::expected(spec, &name, &figures);
        warnings.extend(w);
        match e {
            Some(e) => {
                at_most += e.at_most;
                published += e.published;
                lines.push(format!("{name} {version}: {}", e.selection_line()));
            }
            None => without.push(name),
        }
    }
    if !lines.is_empty() {
        lines.push(format!(
            "expected: at most {at_most} of {published} published episodes{}",
            if without.is_empty() {
                String::new()
            } else {
                format!(
                    ", and those of {} (no published figures)",
                    without.join(", ")
                )
            }
        ));
    }
    (lines, warnings)
}

/// The manifest's totals: datasets by where they are, episodes at most, and the bytes each
/// way of getting them moves (entries without figures named apart, not counted).
#[derive(Debug, Clone, Serialize)]
pub struct Totals {
    pub datasets: usize,
    pub on_disk: usize,
    pub read_in_place: usize,
    pub missing: usize,
    pub episodes_at_most: u64,
    pub episodes_published: u64,
    pub full_download_bytes: u64,
    pub read_in_place_bytes: u64,
    pub recommended_bytes: u64,
    pub without_figures: Vec<String>,
}

/// Every entry's figures added up.
pub fn totals(all: &[DatasetSources]) -> Totals {
    let known: Vec<(&DatasetSources, &Expected)> = all
        .iter()
        .filter_map(|d| d.expected.as_ref().map(|e| (d, e)))
        .collect();
    let sum = |f: &dyn Fn(&DatasetSources, &Expected) -> u64| -> u64 {
        known.iter().map(|(d, e)| f(d, e)).sum()
    };
    let in_place = |d: &DatasetSources| remote::is_remote(&d.path);
    Totals {
        datasets: all.len(),
        on_disk: all.iter().filter(|d| d.present && !in_place(d)).count(),
        read_in_place: all.iter().filter(|d| d.present && in_place(d)).count(),
        missing: all.iter().filter(|d| !d.present).count(),
        episodes_at_most: sum(&|_, e| e.at_most),
        episodes_published: sum(&|_, e| e.published),
        full_download_bytes: sum(&|_, e| e.full_bytes),
        read_in_place_bytes: sum(&|_, e| e.direct_bytes),
        // Each entry the better way: in place where recommended (or already so), else downloaded.
        recommended_bytes: sum(&|d, e| {
            if e.direct_recommended || in_place(d) {
                e.direct_bytes
            } else {
                e.full_bytes
            }
        }),
        without_figures: all
            .iter()
            .filter(|d| d.expected.is_none())
            .map(|d| d.name.clone())
            .collect(),
    }
}

/// [`totals`] as the closing line of `sources`.
pub fn totals_line(all: &[DatasetSources]) -> String {
    let t = totals(all);
    let gb = |b: u64| b as f64 / 1e9;
    format!(
        "total: at most {} of {} episodes; published size {:.1} GB; downloading everything moves {:.1} GB, reading everything in place about {:.1} GB, each entry the recommended way about {:.1} GB{}",
        t.episodes_at_most,
        t.episodes_published,
        gb(t.full_download_bytes),
        gb(t.full_download_bytes),
        gb(t.read_in_place_bytes),
        gb(t.recommended_bytes),
        if t.without_figures.is_empty() {
            String::new()
        } else {
            format!(
                "; without figures (not counted): {}",
                t.without_figures.join(", ")
            )
        }
    )
}

impl DatasetSources {
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let size = |b: Option<u64>| {
            b.map_or("size unknown".to_string(), |b| {
                format!("{:.1} MB", b as f64 / 1e6)
            })
        };
        let _ = writeln!(
            s,
            "{} {} (manifest line {}): {} {}",
            self.name,
            self.version,
            self.line,
            match (self.present, remote::is_remote(&self.path)) {
                (true, true) => "read from",
                (true, false) => "on disk at",
                (false, _) => "missing at",
            },
            self.path.display()
        );
        if let (Some(b), Some(h)) = (&self.bucket, &self.https) {
            let _ = writeln!(s, "  bucket: {b}\n  https:  {h}");
        }
        // Sizes once: the total when every file has one, else what is known of it.
        let known: u64 = self.files.iter().filter_map(|f| f.bytes).sum();
        let unknown = self.files.iter().filter(|f| f.bytes.is_none()).count();
        let total = match (self.bytes, unknown) {
            (Some(b), _) => size(Some(b)),
            (None, n) if n == self.files.len() => {
                "sizes unknown until dataset_info.json is fetched".into()
            }
            (None, n) => format!("at least {} ({n} of them not sized yet)", size(Some(known))),
        };
        let _ = writeln!(
            s,
            "  splits: {}; {} files, {total}",
            if self.splits.is_empty() {
                "all".to_string()
            } else {
                self.splits.join(", ")
            },
            self.files.len(),
        );
        if let Some(p) = &self.published {
            let _ = writeln!(
                s,
                "  published: {} episodes in {} shards, {:.1} GB ({})",
                p.episodes,
                p.shards,
                p.bytes as f64 / 1e9,
                if p.from_dataset_info {
                    "from the build's dataset_info.json"
                } else {
                    p.source
                }
            );
        }
        if let Some(e) = &self.expected {
            let _ = writeln!(s, "  {}", e.selection_line());
            let _ = writeln!(
                s,
                "  {}",
                e.cost_line(
                    remote::is_remote(&self.path),
                    self.bucket.as_deref().unwrap_or("")
                )
            );
        }
        for w in &self.warnings {
            let _ = writeln!(s, "  warning: {w}");
        }
        for f in &self.files {
            match f.bytes {
                Some(_) => {
                    let _ = writeln!(s, "    {}  {}", f.name, size(f.bytes));
                }
                None => {
                    let _ = writeln!(s, "    {}", f.name);
                }
            }
        }
        if !self.note.is_empty() {
            let _ = writeln!(s, "  note: {}", self.note);
        }
        for c in &self.commands {
            let _ = writeln!(s, "  $ {c}");
        }
        s
    }
}
