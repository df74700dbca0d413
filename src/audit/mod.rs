//! The audit (docs/audit-protocol.md): a built dataset → a reproducible sample, a playable preview and a
//! picture per item, hidden controls, one sheet and page per annotator, a Label Studio
//! project, and the key that scoring reads. [`score`] turns the filled sheets into figures,
//! [`detector`] measures the automatic sync check itself.
//!
//! Layout of an audit folder:
//! ```text
//! key.json                    the organiser's: items → episodes, controls, verdicts, orders
//! media/<item>.mp4, .png      what annotators see (controls look like any other item)
//! review/<item>.png           the picture with the detector's marks and the check's verdict, for after scoring
//! annotator-K/sheet.csv       blank sheet; annotator-K/index.html its page
//! label-studio/               tasks.json and config.xml
//! .audit/<item>.json          receipts: a rerun keeps previews whose inputs and bytes match
//! ```

pub mod answers;
pub mod detector;
pub mod ground_truth;
pub mod heldout;
pub mod key;
pub mod picture;
pub mod preview;
pub mod sample;
pub mod score;
pub mod second_opinion;
pub mod sheets;
pub mod visual;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sha2::{Digest as _, Sha256};

use crate::error::{Error, Result};
use crate::loader::Dataset;
use crate::sink::dataset::{self, DatasetManifest, ShardReceipt};
use crate::transform::pack::VideoSpec;
use crate::transform::synccheck::{SyncCheck, Verdict};
use key::{AnnotatorOrder, Key, KeyDataset, KeyItem, KeyOptions, Stratum};
use sample::{Item, SampleOptions};
use sheets::ItemView;

/// Everything `audit` needs.
#[derive(Debug, Clone)]
pub struct AuditOptions {
    pub dataset: PathBuf,
    pub out: PathBuf,
    /// `controls` of `None`: [`default_controls`] of the episodes actually sampled.
    pub sample: SampleOptions,
    pub controls: Option<usize>,
    pub jobs: usize,
    /// Prefix of the video URLs in the Label Studio tasks.
    pub media_url: String,
    /// The annotators' pictures carry the detector's marks too (review/'s always do).
    pub show_detector: bool,
}

/// What `audit` did.
#[derive(Debug, Clone)]
pub struct AuditOutcome {
    pub key: Key,
    /// Items whose preview and pictures were made now, and kept from an earlier run.
    pub rendered: usize,
    pub kept: usize,
    /// Items left out because their episode could not be read back: (item, reason).
    pub failed: Vec<(String, String)>,
}

/// The default number of hidden controls: about 5% of the sample, at least one.
pub fn default_controls(sample: usize) -> usize {
    sample.div_ceil(20).max(1)
}

/// The build's sync check of every written episode, from the shard receipts.
fn sync_checks(root: &Path, m: &DatasetManifest) -> Result<BTreeMap<u64, SyncCheck>> {
    let mut out = BTreeMap::new();
    for s in &m.shards {
        let r: ShardReceipt =
            dataset::read_json(&root.join(dataset::receipt_path(&s.dataset, s.index)))?;
        for a in r.audio {
            if let Some(c) = a.sync {
                out.insert(a.episode_index, c);
            }
        }
    }
    Ok(out)
}

fn audit_id(m: &DatasetManifest, o: &SampleOptions, show_detector: bool) -> String {
    let mut h = Sha256::new();
    h.update(m.build.plan_hash.as_bytes());
    h.update(m.build.pack_sha256.as_bytes());
    h.update(
        format!(
            "{}|{}|{:?}|{}|{}|{}",
            o.seed, o.size, o.per_dataset, o.include_flagged, o.controls, o.annotators
        )
        .as_bytes(),
    );
    // Only when set, so that audits made before the option keep their ids.
    if show_detector {
        h.update(b"|show-detector");
    }
    hex::encode(&h.finalize()[..8])
}

/// The claim an audit folder carries from its first write: the audit's id.
const CLAIM_FILE: &str = ".audit/claim";

/// Whether `name`, in the audit folder's `sub`-folder, is a file an audit writes there.
fn audit_owns(sub: &str, name: &str) -> bool {
    let item = |n: &str, ext: &[&str]| {
        n.strip_prefix('i')
            .and_then(|r| r.split_once('.'))
            .is_some_and(|(hex, e)| {
                hex.len() == 12 && hex.bytes().all(|b| b.is_ascii_hexdigit()) && ext.contains(&e)
            })
    };
    let partial = name.starts_with('.') && name.ends_with(".partial");
    match sub {
        "media" => partial || item(name, &["mp4", "png"]),
        "review" => partial || item(name, &["png"]),
        ".audit" => partial || name == "claim" || item(name, &["json"]),
        _ => false,
    }
}

/// The audit folder is new, empty, or holds this same audit (a rerun, finished or not);
/// anything else is refused before a file is written: another audit (even one still
/// running: the claim is taken exclusively), the user's files, or a folder inside the
/// dataset audited.
fn claim(out: &Path, dataset: &Path, id: &str) -> Result<()> {
    if crate::paths::is_within(out, dataset) {
        return Err(Error::Invalid(format!(
            "the audit folder {} is inside the dataset {}: choose another --out",
            out.display(),
            dataset.display()
        )));
    }
    let key_path = out.join(key::KEY_FILE);
    if key_path.exists() {
        let have = Key::read(&key_path)?;
        if have.audit_id != id {
            return Err(Error::Invalid(format!(
                "{} holds another audit ({}; this one is {id}): use a new folder, or delete it to redo the audit",
                out.display(),
                have.audit_id
            )));
        }
        crate::claim::claim(out, &crate::claim::Owner::new("audit", id))?;
        crate::atomic::sweep_dead_partials(out).map_err(|e| Error::io(e, "cannot clean", out))?;
        return Ok(());
    }
    if let Ok(mut entries) = std::fs::read_dir(out) {
        let others: Vec<String> = entries
            .by_ref()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| {
                !matches!(n.as_str(), "media" | "review" | ".audit")
                    && !crate::claim::is_claim_entry(n)
            })
            .take(5)
            .collect();
        if !others.is_empty() {
            return Err(Error::Invalid(format!(
                "{} is not empty and holds no audit ({}); give audit a new or empty folder",
                out.display(),
                others.join(", ")
            )));
        }
        // An audit's own folders hold only what an audit writes there.
        for sub in ["media", "review", ".audit"] {
            let Ok(entries) = std::fs::read_dir(out.join(sub)) else {
                continue;
            };
            let foreign: Vec<String> = entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| !audit_owns(sub, n))
                .take(5)
                .collect();
            if !foreign.is_empty() {
                return Err(Error::Invalid(format!(
                    "{} holds files no audit wrote ({}); give audit a new or empty folder",
                    out.join(sub).display(),
                    foreign.join(", ")
                )));
            }
        }
    }
    crate::paths::create_dirs(out)
        .map_err(|e| Error::io(e, "cannot create the audit folder", out))?;
    crate::claim::claim(out, &crate::claim::Owner::new("audit", id))?;
    for d in ["media", "review", ".audit"] {
        crate::paths::create_dirs(out.join(d))
            .map_err(|e| Error::io(e, "cannot create the audit folder", out.join(d)))?;
    }
    let claim = out.join(CLAIM_FILE);
    let created = crate::atomic::create_new(&claim, format!("{id}\n").as_bytes())
        .map_err(|e| Error::io(e, "cannot write", &claim))?;
    if !created {
        let have =
            std::fs::read_to_string(&claim).map_err(|e| Error::io(e, "cannot read", &claim))?;
        if have.trim() != id {
            return Err(Error::Invalid(format!(
                "{} holds another audit ({}, started and perhaps still running; this one is {id}): use a new folder",
                out.display(),
                have.trim()
            )));
        }
    }
    // A killed run's temp files go now; finished files are checked against receipts.
    crate::atomic::sweep_dead_partials(out).map_err(|e| Error::io(e, "cannot clean", out))?;
    Ok(())
}

/// Runs the audit: sample, previews and pictures (on `jobs` threads, `on_item` after each),
/// sheets, Label Studio project, key.
pub fn run(o: &AuditOptions, on_item: &(dyn Fn() + Sync)) -> Result<AuditOutcome> {
    // Every check and write on the folder the output really is (`victim/x/..` is `victim`).
    let o = &AuditOptions {
        out: crate::paths::resolved(&o.out),
        ..o.clone()
    };
    // Every shard an item reads checked against its sha256 first.
    let ds = Dataset::open(&o.dataset)?;
    let m = &ds.manifest;
    let checks = sync_checks(&o.dataset, m)?;
    let candidates: Vec<sample::Candidate> = m
        .episodes
        .iter()
        .map(|e| sample::Candidate {
            episode_index: e.episode_index,
            dataset: e.dataset.clone(),
            identity: e.identity.clone(),
            flagged: checks
                .get(&e.episode_index)
                .is_some_and(|c| c.verdict == Verdict::OutOfSync),
        })
        .collect();
    let mut options = o.sample.clone();
    options.controls = match o.controls {
        Some(k) => k,
        None => {
            // Controls are a share of what is audited, not of what was asked for.
            let drawn = sample::draw(
                &candidates,
                &SampleOptions {
                    controls: 0,
                    ..options.clone()
                },
            );
            default_controls(drawn.items.len())
        }
    };
    let drawn = sample::draw(&candidates, &options);
    let id = audit_id(m, &options, o.show_detector);
    claim(&o.out, &o.dataset, &id)?;
    let spec = &visual::reference_spec()?;
    let ctx = Render {
        ds: &ds,
        out: &o.out,
        spec,
        audit_id: &id,
        show_detector: o.show_detector,
    };
    let results = crate::pipeline::run::Pool::new(o.jobs).map(&drawn.items, |item| {
        let r = ctx.item(item);
        on_item();
        r
    });
    let (mut views, mut kept, mut failed) = (Vec::new(), 0, Vec::new());
    let mut items = Vec::new();
    for (item, r) in drawn.items.iter().zip(results) {
        match r {
            Ok((view, reused)) => {
                kept += usize::from(reused);
                items.push(key_item(m, item, checks.get(&item.episode_index)));
                views.push(view);
            }
            Err(reason) => failed.push((item.item_id.clone(), reason)),
        }
    }
    let key = build_key(o, m, &options, &drawn, id, items);
    sheets::write_annotator_sheets(&o.out, &key, &views)?;
    sheets::write_label_studio(&o.out, &key, &views, &o.media_url)?;
    // The key last: a folder with a key is a finished audit.
    dataset::write_json(&o.out.join(key::KEY_FILE), &key)?;
    Ok(AuditOutcome {
        rendered: views.len() - kept,
        kept,
        failed,
        key,
    })
}

/// The key of the drawn audit; `items` are the items that were made (in audit order).
fn build_key(
    o: &AuditOptions,
    m: &DatasetManifest,
    options: &SampleOptions,
    drawn: &sample::Drawn,
    id: String,
    items: Vec<KeyItem>,
) -> Key {
    let sampled = drawn
        .items
        .iter()
        .filter(|i| i.selected == sample::Selected::Stratified)
        .count();
    let repeated_videos = repeated_videos(&items);
    let mut notes = Vec::new();
    if sampled < o.sample.size {
        notes.push(format!(
            "{} asked for, the dataset has {} written episodes: all of them are audited",
            o.sample.size, sampled
        ));
    }
    if !repeated_videos.is_empty() {
        notes.push(format!(
            "{} of {} controls reuse a sampled episode (too few episodes outside the sample), so an annotator sees their video twice, with different sound: see repeated_videos",
            repeated_videos.len(),
            items.iter().filter(|i| i.control.is_some()).count()
        ));
    }
    let note = (!notes.is_empty()).then(|| notes.join("; "));
    Key {
        format: key::FORMAT.into(),
        audit_id: id.clone(),
        dataset: KeyDataset {
            path: key::path_from(&o.out, &o.dataset),
            plan_hash: m.build.plan_hash.clone(),
            pack: format!(
                "{} {} {}",
                m.build.pack_id, m.build.pack_version, m.build.pack_sha256
            ),
            episodes: m.episodes.len() as u64,
        },
        options: KeyOptions {
            seed: o.sample.seed,
            sample: o.sample.size,
            per_dataset: o.sample.per_dataset,
            include_flagged: o.sample.include_flagged,
            controls: options.controls,
            annotators: o.sample.annotators,
        },
        note,
        strata: drawn
            .strata
            .iter()
            .map(|(d, (n, k))| Stratum {
                dataset: d.clone(),
                episodes: *n,
                sampled: *k,
            })
            .collect(),
        annotators: drawn
            .orders
            .iter()
            .enumerate()
            .map(|(a, order)| AnnotatorOrder {
                name: format!("annotator-{}", a + 1),
                items: order
                    .iter()
                    .filter(|id| items.iter().any(|i: &KeyItem| &&i.item_id == id))
                    .cloned()
                    .collect(),
            })
            .collect(),
        repeated_videos,
        items,
    }
}

/// Controls whose episode is also shown as a normal item, each with that item.
fn repeated_videos(items: &[KeyItem]) -> Vec<key::RepeatedVideo> {
    items
        .iter()
        .filter(|c| c.control.is_some())
        .filter_map(|c| {
            let twin = items.iter().find(|i| {
                i.control.is_none() && i.dataset == c.dataset && i.episode_index == c.episode_index
            })?;
            Some(key::RepeatedVideo {
                control: c.item_id.clone(),
                twin: twin.item_id.clone(),
            })
        })
        .collect()
}

fn key_item(m: &DatasetManifest, item: &Item, auto: Option<&SyncCheck>) -> KeyItem {
    let entry = m
        .episodes
        .iter()
        .find(|e| e.episode_index == item.episode_index);
    let control_hz = m
        .datasets
        .iter()
        .find(|d| d.name == item.dataset)
        .map(|d| d.control_hz.clone())
        .unwrap_or_default();
    KeyItem {
        item_id: item.item_id.clone(),
        episode_index: item.episode_index,
        dataset: item.dataset.clone(),
        identity: item.identity.clone(),
        selected: item.selected,
        control: item.control.clone(),
        auto: auto.copied(),
        num_steps: entry.map_or(0, |e| e.num_steps),
        control_hz,
    }
}

/// A finished item's receipt: what it was made from and what it wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct ItemReceipt {
    inputs: String,
    files: Vec<(String, String)>,
    view: ItemViewRecord,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct ItemViewRecord {
    instruction: Option<String>,
    steps: u64,
    fps: String,
}

/// What rendering one item needs, shared by the threads.
struct Render<'a> {
    ds: &'a Dataset,
    out: &'a Path,
    spec: &'a VideoSpec,
    audit_id: &'a str,
    show_detector: bool,
}

impl Render<'_> {
    /// The item's files, made now or kept; `true` when kept.
    fn item(&self, item: &Item) -> std::result::Result<(ItemView, bool), String> {
        let id = &item.item_id;
        let files = [
            format!("media/{id}.mp4"),
            format!("media/{id}.png"),
            format!("review/{id}.png"),
        ];
        let entry = self
            .ds
            .episodes()
            .iter()
            .find(|e| e.episode_index == item.episode_index)
            .ok_or("not in dataset.json")?;
        let inputs = hex::encode(Sha256::digest(
            serde_json::to_vec(&(
                self.audit_id,
                item,
                &entry.source_sha256,
                env!("CARGO_PKG_VERSION"),
            ))
            .unwrap_or_default(),
        ));
        let view = |r: &ItemViewRecord| ItemView {
            id: id.clone(),
            dataset: item.dataset.clone(),
            instruction: r.instruction.clone(),
            steps: r.steps,
            fps: r.fps.clone(),
            video: files[0].clone(),
            picture: files[1].clone(),
        };
        let receipt_path = self.out.join(".audit").join(format!("{id}.json"));
        if let Ok(r) = dataset::read_json::<ItemReceipt>(&receipt_path) {
            let intact = r.inputs == inputs
                && r.files.iter().all(|(f, sha)| {
                    dataset::hash_file(&self.out.join(f)).is_ok_and(|(h, _)| &h == sha)
                });
            if intact {
                return Ok((view(&r.view), true));
            }
        }
        let record = self.make(item, &files)?;
        let hashes = files
            .iter()
            .map(|f| {
                dataset::hash_file(&self.out.join(f))
                    .map(|(h, _)| (f.clone(), h))
                    .map_err(|e| format!("{f}: {e}"))
            })
            .collect::<std::result::Result<Vec<_>, String>>()?;
        let receipt = ItemReceipt {
            inputs,
            files: hashes,
            view: record.clone(),
        };
        dataset::write_json(&receipt_path, &receipt).map_err(|e| e.to_string())?;
        Ok((view(&record), false))
    }

    /// Reads the episode, writes the preview and both pictures.
    fn make(
        &self,
        item: &Item,
        files: &[String; 3],
    ) -> std::result::Result<ItemViewRecord, String> {
        let at = |e: String| format!("episode {} ({}): {e}", item.episode_index, item.identity);
        let ep = self
            .ds
            .episode(item.episode_index)
            .map_err(|e| at(e.to_string()))?;
        let audio = match &item.control {
            None => ep.audio.clone(),
            Some(c) => {
                let donor = match c {
                    sample::Control::Swap { donor_episode } => Some(
                        self.ds
                            .episode(*donor_episode)
                            .map_err(|e| at(format!("control donor: {e}")))?
                            .audio,
                    ),
                    sample::Control::Shift { .. } => None,
                };
                sample::control_track(&ep.audio, donor.as_deref(), c)
            }
        };
        // One pass over the frames, one frame held: the preview, the motion the pictures
        // plot and the impacts the check reads.
        let mp4 = self.out.join(&files[0]);
        let f = crate::atomic::AtomicFile::create(&mp4).map_err(|e| at(e.to_string()))?;
        let mut writer = None;
        let mut motion = visual::Motion::new(self.spec);
        let mut tracker = crate::transform::impacts::Tracker::new();
        let camera = visual::camera_of(self.ds, &item.dataset).map_err(at)?;
        visual::each_frame(&ep, camera, |w, h, px| {
            let v = match &mut writer {
                Some(v) => v,
                None => writer.insert(preview::Mp4Writer::create(f.temp_path(), w, h, ep.control)?),
            };
            v.push(px)?;
            motion.push(w, h, px)?;
            tracker.push_rgb8(w, h, px).map_err(|e| e.to_string())
        })
        .map_err(at)?;
        writer
            .ok_or_else(|| at("no frames".into()))?
            .finish(&audio)
            .map_err(at)?;
        f.commit().map_err(|e| at(e.to_string()))?;
        let motion = motion.finish();
        let strength = tracker.finish().0;
        let events = crate::transform::impacts::events(&strength);
        let onsets = crate::transform::onsets::detect(&audio, crate::time::SAMPLE_RATE);
        let fps = ep.control.to_string();
        let subtitle = format!(
            "{} · {} steps at {} Hz · {:.2} s",
            item.dataset,
            ep.num_steps(),
            fps,
            audio.len() as f64 / f64::from(crate::time::SAMPLE_RATE)
        );
        let title = ep
            .instruction
            .clone()
            .unwrap_or_else(|| "(no instruction)".into());
        let mut scene = picture::Scene {
            title: &title,
            subtitle,
            audio: &audio,
            motion: &motion,
            visual_events: &events,
            onsets: &onsets,
            control_hz: ep.control.as_f64(),
            marks: self.show_detector,
            sync: None,
        };
        picture::write(&self.out.join(&files[1]), &scene).map_err(at)?;
        scene.marks = true;
        // The reviewer's copy: the check of the track as previewed (for a control, the
        // shifted or swapped one; otherwise what the build found with the reference pack).
        let shown = crate::transform::synccheck::check(&strength, ep.control, &audio);
        scene.sync = Some(&shown);
        picture::write(&self.out.join(&files[2]), &scene).map_err(at)?;
        Ok(ItemViewRecord {
            instruction: ep.instruction.clone(),
            steps: ep.num_steps(),
            fps,
        })
    }
}
