//! `sync-check`: the automatic sync check measured as a detector. Each built episode's
//! track is checked as it is, shifted by known offsets, swapped with another episode's, and
//! against negative controls (silence, steady noise, a static scene); the report gives per
//! source dataset and control rate the detection rate per |shift|, the false alarms at 0, the
//! slope of estimated against true offset, and the inconclusive share.
//!
//! `--impulses EVENTS_JSON` replaces each track with one the reference model did not make:
//! decaying knocks of another timbre at the impact steps `events.json` records, on a noise
//! bed, optionally jittered; the check is then shown to work on audio it was not co-designed
//! with, and the visual impacts it listens for are measured against every event the file
//! lists ([`ground_truth`]).

use std::collections::BTreeMap;
use std::path::Path;

use rand::{Rng as _, SeedableRng as _};
use serde::Serialize;

use crate::audit::ground_truth::{self, EventFigures, Truth};
use crate::audit::sample::{control_track, Control};
use crate::audit::second_opinion;
use crate::audit::visual;
use crate::error::{Error, Result};
use crate::loader::Dataset;
use crate::time::{Rate, SAMPLE_RATE};
use crate::transform::synccheck::{self, SyncCheck, Verdict, TOLERANCE_MS};

/// Where the tracks come from.
#[derive(Debug, Clone)]
pub enum Tracks {
    /// The built tracks.
    Built,
    /// Knocks at the impact steps of an events.json, jittered by up to `jitter_ms` either way.
    Impulses {
        events: std::path::PathBuf,
        jitter_ms: f64,
    },
    /// Audio made elsewhere: `dir/episode-EEEEEE.{wav,flac}` per episode ([`track_file`]).
    Files { dir: std::path::PathBuf },
}

/// The audio file of episode `index` in `dir`: `episode-EEEEEE.wav` or `.flac` (the name
/// synth and the LeRobot export give per-episode files), exactly one of them.
pub fn track_file(
    dir: &std::path::Path,
    index: u64,
) -> std::result::Result<std::path::PathBuf, String> {
    let stem = format!("episode-{index:06}");
    let found: Vec<std::path::PathBuf> = ["wav", "flac"]
        .iter()
        .map(|ext| dir.join(format!("{stem}.{ext}")))
        .filter(|p| p.is_file())
        .collect();
    match found.as_slice() {
        [one] => Ok(one.clone()),
        [] => Err(format!(
            "{}: no {stem}.wav or {stem}.flac for episode {index}",
            dir.display()
        )),
        _ => Err(format!(
            "{}: both {stem}.wav and {stem}.flac: keep one",
            dir.display()
        )),
    }
}

/// Every episode's track from `dir` (read in parallel), or one error naming each file that
/// is missing or is not the episode's 16 kHz mono track of exactly its N samples.
fn read_track_files(
    ds: &Dataset,
    dir: &std::path::Path,
    jobs: usize,
) -> Result<BTreeMap<u64, Vec<f32>>> {
    let read = crate::pipeline::run::Pool::new(jobs)
        .map(ds.episodes(), |e| (e.episode_index, file_track(dir, e)));
    let total = read.len();
    let mut tracks = BTreeMap::new();
    let mut problems = Vec::new();
    for (index, r) in read {
        match r {
            Ok(t) => {
                tracks.insert(index, t);
            }
            Err(m) => problems.push(m),
        }
    }
    if !problems.is_empty() {
        return Err(Error::Invalid(format!(
            "--tracks {}: {} of {total} episodes have no usable track:\n  {}",
            dir.display(),
            problems.len(),
            problems
                .iter()
                .take(20)
                .cloned()
                .collect::<Vec<_>>()
                .join("\n  ")
        )));
    }
    Ok(tracks)
}

/// Episode `e`'s track from `dir`, which must be 16 kHz mono with exactly its N samples.
fn file_track(
    dir: &std::path::Path,
    e: &crate::sink::dataset::EpisodeEntry,
) -> std::result::Result<Vec<f32>, String> {
    let path = track_file(dir, e.episode_index)?;
    let at = |m: String| format!("{}: {m}", path.display());
    let t = crate::media::audio_file::read_mono(&path, e.num_samples as usize).map_err(at)?;
    if t.sample_rate != crate::time::SAMPLE_RATE {
        return Err(at(format!(
            "{} Hz: the check reads {} Hz (resample it first)",
            t.sample_rate,
            crate::time::SAMPLE_RATE
        )));
    }
    if t.samples.len() as u64 != e.num_samples {
        return Err(at(format!(
            "{} samples: episode {} has {} (its exact length, docs/time.md)",
            t.samples.len(),
            e.episode_index,
            e.num_samples
        )));
    }
    Ok(t.samples)
}

#[derive(Debug, Clone)]
pub struct DetectorOptions {
    pub dataset: std::path::PathBuf,
    /// Injected offsets, ms (0 is always checked).
    pub shifts: Vec<i64>,
    pub tracks: Tracks,
    pub jobs: usize,
    /// A sync model (pipelines/synchformer) to run beside the check on each track at 0 ms.
    pub model: Option<std::path::PathBuf>,
}

/// Parses `-1000..1000:50` into the offsets it names.
pub fn parse_shifts(s: &str) -> std::result::Result<Vec<i64>, String> {
    let err = || format!("{s:?} is not FROM..TO:STEP in ms (e.g. -1000..1000:50)");
    let (range, step) = s.split_once(':').ok_or_else(err)?;
    let (a, b) = range.split_once("..").ok_or_else(err)?;
    let (a, b, step): (i64, i64, i64) = (
        a.trim().parse().map_err(|_| err())?,
        b.trim().parse().map_err(|_| err())?,
        step.trim().parse().map_err(|_| err())?,
    );
    if step <= 0 || a > b || (b - a) / step > 10_000 {
        return Err(err());
    }
    Ok((0..=(b - a) / step).map(|i| a + i * step).collect())
}

/// One episode's checks.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeChecks {
    pub episode_index: u64,
    pub dataset: String,
    pub control_hz: String,
    /// One control period, ms.
    pub resolution_ms: f64,
    /// At this rate a 100 ms tolerance is below one frame: shifts under a frame cannot be
    /// told apart from alignment, and the episode's verdicts say so instead of guessing.
    pub resolution_limited: bool,
    /// (injected ms, check) for 0 and every shift.
    pub shifted: Vec<(i64, SyncCheck)>,
    pub swapped: Option<SyncCheck>,
    pub silence: SyncCheck,
    pub noise: SyncCheck,
    pub static_scene: SyncCheck,
}

/// The figures of one group of episodes (a source dataset and control rate, or all).
#[derive(Debug, Clone, Serialize)]
pub struct GroupFigures {
    pub dataset: String,
    pub control_hz: String,
    pub episodes: usize,
    pub resolution_limited: usize,
    /// The longest control period of the group's episodes, ms.
    pub frame_ms: f64,
    /// Per |shift| (ms): checks, conclusive, flagged out of sync.
    pub by_shift: Vec<ShiftFigures>,
    /// Out-of-sync verdicts at 0 over conclusive checks at 0.
    pub false_alarm_rate: Option<f64>,
    /// Least-squares slope and intercept of estimated vs true offset (conclusive, |shift| <= 1 s).
    pub slope: Option<f64>,
    pub intercept_ms: Option<f64>,
    pub inconclusive_share: Option<f64>,
    /// The group's one offset: the median of its built tracks' conclusive checks (no shift)
    /// with its 95% interval.
    pub pooled: Option<crate::transform::sync_pool::PooledOffset>,
    /// Negative controls called in sync (each must be 0).
    pub swapped_in_sync: usize,
    pub silence_in_sync: usize,
    pub noise_in_sync: usize,
    pub static_in_sync: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct ShiftFigures {
    pub abs_shift_ms: i64,
    pub checks: usize,
    pub conclusive: usize,
    pub flagged: usize,
    pub detection_rate: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DetectorReport {
    pub tracks: String,
    pub tolerance_ms: f64,
    /// With `--impulses`: the visual impacts against the events file's every event.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub events: Option<EventFigures>,
    /// With `--model`: the sync model's offsets beside the check.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<second_opinion::ModelReport>,
    pub groups: Vec<GroupFigures>,
    pub all: GroupFigures,
    pub episodes: Vec<EpisodeChecks>,
}

/// [`ground_truth::position_key`] of a read-back episode, from its row's provenance columns.
fn position_of(ep: &crate::loader::EpisodeData) -> Option<String> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::Int64Type;
    use arrow_array::Array;
    let row = &ep.row;
    let file = row
        .column_by_name("source_shard")?
        .as_string_opt::<i32>()
        .filter(|a| !a.is_empty())?
        .value(0)
        .to_string();
    let record = row
        .column_by_name("source_record_index")?
        .as_primitive_opt::<Int64Type>()
        .filter(|a| !a.is_empty())?
        .value(0);
    Some(ground_truth::position_key(
        &ep.entry.split,
        &file,
        u64::try_from(record).ok()?,
    ))
}

/// A track of knocks: a decaying 1.8 kHz tone with a click, 25 ms decay, at each event
/// (frame k at k / f_c), on white noise 40 dB down. Seeded by the episode.
pub fn impulse_track(
    len: usize,
    steps: &[u64],
    control: Rate,
    jitter_ms: f64,
    seed: u64,
) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let fs = f64::from(SAMPLE_RATE);
    let mut out: Vec<f32> = (0..len)
        .map(|_| 0.01 * (rng.random::<f32>() * 2.0 - 1.0))
        .collect();
    for &k in steps {
        let jitter = if jitter_ms > 0.0 {
            rng.random_range(-jitter_ms..=jitter_ms)
        } else {
            0.0
        };
        let t = k as f64 / control.as_f64() + jitter / 1000.0;
        let start = (t * fs).round().max(0.0) as usize;
        for i in 0..(0.2 * fs) as usize {
            let Some(x) = out.get_mut(start + i) else {
                break;
            };
            let s = i as f64 / fs;
            let env = (-s / 0.025).exp();
            let click = if i < 16 { 0.5 } else { 0.0 };
            *x +=
                (0.6 * env * (2.0 * std::f64::consts::PI * 1800.0 * s).sin() + click * env) as f32;
        }
    }
    out
}

/// An episode ready to check.
struct Loaded {
    index: u64,
    /// Visual impact strength per step.
    strength: Vec<f32>,
    track: Vec<f32>,
    control: Rate,
    dataset: String,
    /// Its true events (with `--impulses`; empty otherwise).
    truth: Vec<ground_truth::Event>,
}

/// Every episode of the dataset (of the events' dataset, with knocks) ready to check.
fn load(
    ds: &Dataset,
    o: &DetectorOptions,
    on_episode: &(dyn Fn() + Sync),
) -> Result<(Option<Truth>, Vec<Loaded>)> {
    let truth = match &o.tracks {
        Tracks::Impulses { events, jitter_ms } => {
            // A knock moved by more than a second is no longer the event it stands for.
            if !(0.0..=1000.0).contains(jitter_ms) {
                return Err(Error::Invalid(format!(
                    "--jitter-ms {jitter_ms}: give a number of milliseconds from 0 to 1000"
                )));
            }
            Some(Truth::read(events)?)
        }
        Tracks::Built => None,
        Tracks::Files { .. } => None,
    };
    // Audio made elsewhere: every file read once, all problems named at once, before any
    // frame is decoded; each episode then takes its track from here.
    let files: std::sync::Mutex<BTreeMap<u64, Vec<f32>>> = match &o.tracks {
        Tracks::Files { dir } => std::sync::Mutex::new(read_track_files(ds, dir, o.jobs)?),
        _ => std::sync::Mutex::new(BTreeMap::new()),
    };
    // With knocks, only the episodes of the dataset the events describe.
    let entries: Vec<_> = ds
        .episodes()
        .iter()
        .filter(|e| truth.as_ref().is_none_or(|t| t.dataset == e.dataset))
        .cloned()
        .collect();
    if entries.is_empty() {
        return Err(Error::Invalid(format!(
            "{} has no episodes of the dataset the events describe",
            o.dataset.display()
        )));
    }
    let results = crate::pipeline::run::Pool::new(o.jobs).map(&entries, |e| {
        let r = (|| -> std::result::Result<Loaded, String> {
            let ep = ds.episode(e.episode_index).map_err(|x| x.to_string())?;
            // The check's visual side: the impacts the frames show.
            let strength = visual::episode_impacts(ds, &ep, &e.dataset)?;
            let (track, truth) = match (&o.tracks, &truth) {
                (Tracks::Impulses { jitter_ms, .. }, Some(t)) => {
                    let events = t
                        .of(&e.identity, position_of(&ep))
                        .ok_or_else(|| format!("{} is not in the events file", e.identity))?;
                    // An event past the episode's end is a wrong file, not a missed knock.
                    if let Some(x) = events.iter().find(|x| x.step >= ep.num_steps()) {
                        return Err(format!(
                            "the events file puts a {} at step {}, past the episode's {} steps",
                            x.kind,
                            x.step,
                            ep.num_steps()
                        ));
                    }
                    let track = impulse_track(
                        ep.audio.len(),
                        &ground_truth::knocks(events),
                        ep.control,
                        *jitter_ms,
                        e.episode_index,
                    );
                    (track, events.to_vec())
                }
                _ => match &o.tracks {
                    Tracks::Files { .. } => {
                        let track = files
                            .lock()
                            .map_err(|_| "a worker panicked".to_string())?
                            .remove(&e.episode_index)
                            .ok_or("no track read for it")?;
                        (track, Vec::new())
                    }
                    _ => (ep.audio, Vec::new()),
                },
            };
            Ok(Loaded {
                index: e.episode_index,
                strength,
                track,
                control: ep.control,
                dataset: e.dataset.clone(),
                truth,
            })
        })();
        on_episode();
        r.map_err(|m| format!("episode {} ({}): {m}", e.episode_index, e.identity))
    });
    let loaded: Vec<Loaded> = results
        .into_iter()
        .collect::<std::result::Result<_, String>>()
        .map_err(Error::Invalid)?;
    Ok((truth, loaded))
}

/// Checks every episode of the dataset.
pub fn run(o: &DetectorOptions, on_episode: &(dyn Fn() + Sync)) -> Result<DetectorReport> {
    let ds = Dataset::open(&o.dataset)?;
    // Loaded (and checked) first: a bad model is refused before any work.
    let mut model = match &o.model {
        Some(dir) => Some(crate::transform::sync_model::SyncModel::load(dir)?),
        None => None,
    };
    let (truth, loaded) = load(&ds, o, on_episode)?;
    let positions: Vec<usize> = (0..loaded.len()).collect();
    // Each episode's impact frames: for choosing swap donors, and against the truth.
    let impacts: Vec<Vec<u64>> = loaded
        .iter()
        .map(|l| crate::transform::impacts::events(&l.strength))
        .collect();
    let events = truth.is_some().then(|| {
        ground_truth::measure(
            loaded
                .iter()
                .zip(&impacts)
                .map(|(l, found)| (l.truth.as_slice(), found.as_slice())),
        )
    });
    let episodes: Vec<EpisodeChecks> = crate::pipeline::run::Pool::new(o.jobs)
        .map(&positions, |&pos| {
            checks_of(&loaded, pos, donor(&impacts, pos), &o.shifts)
        });
    let mut groups: BTreeMap<(String, String), Vec<&EpisodeChecks>> = BTreeMap::new();
    for e in &episodes {
        groups
            .entry((e.dataset.clone(), e.control_hz.clone()))
            .or_default()
            .push(e);
    }
    let all: Vec<&EpisodeChecks> = episodes.iter().collect();
    let model = match &mut model {
        Some(m) => Some(second_opinion_of(&ds, m, &loaded, &episodes, on_episode)?),
        None => None,
    };
    Ok(DetectorReport {
        tracks: match &o.tracks {
            Tracks::Built => "built".into(),
            Tracks::Impulses { jitter_ms, .. } => format!("impulses (jitter up to {jitter_ms} ms)"),
            Tracks::Files { dir } => format!("files in {}", dir.display()),
        },
        tolerance_ms: TOLERANCE_MS,
        events,
        model,
        groups: groups
            .iter()
            .map(|((d, hz), eps)| figures(d, hz, eps))
            .collect(),
        all: figures("all", "all", &all),
        episodes,
    })
}

/// The checks of the episode at `pos` of `loaded`, swapped with `donor`'s track.
fn checks_of(loaded: &[Loaded], pos: usize, donor: Option<usize>, shifts: &[i64]) -> EpisodeChecks {
    let Loaded {
        index,
        strength,
        track,
        control,
        dataset,
        ..
    } = &loaded[pos];
    let index = *index;
    let mut offsets: Vec<i64> = std::iter::once(0).chain(shifts.iter().copied()).collect();
    offsets.sort_unstable();
    offsets.dedup();
    let shifted = offsets
        .iter()
        .map(|&d| {
            let t = control_track(track, None, &Control::Shift { shift_ms: d });
            (d, synccheck::check(strength, *control, &t))
        })
        .collect();
    // Another scene's sound: the first following episode (wrapping) whose impacts are not
    // at ours (scripted scenes can share their timing, and then a swap is no negative).
    let swapped = donor.map(|d| {
        let t = control_track(
            track,
            Some(&loaded[d].track),
            &Control::Swap { donor_episode: 0 },
        );
        synccheck::check(strength, *control, &t)
    });
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(index ^ 0x5eed);
    let noise: Vec<f32> = (0..track.len())
        .map(|_| 0.05 * (rng.random::<f32>() * 2.0 - 1.0))
        .collect();
    let resolution_ms = 1000.0 / control.as_f64();
    EpisodeChecks {
        episode_index: index,
        dataset: dataset.clone(),
        control_hz: control.to_string(),
        resolution_ms,
        resolution_limited: resolution_ms > 2.0 * TOLERANCE_MS,
        shifted,
        swapped,
        silence: synccheck::check(strength, *control, &vec![0.0; track.len()]),
        noise: synccheck::check(strength, *control, &noise),
        static_scene: synccheck::check(&vec![0.0; strength.len()], *control, track),
    }
}

/// `build --sync-model`: the model on every built track of the dataset at `dataset`, beside
/// the check at 0 ms.
pub fn second_opinion(
    dataset: &Path,
    model: &mut crate::transform::sync_model::SyncModel,
    jobs: usize,
    on_episode: &(dyn Fn() + Sync),
) -> Result<second_opinion::ModelReport> {
    let o = DetectorOptions {
        dataset: dataset.to_path_buf(),
        shifts: Vec::new(),
        tracks: Tracks::Built,
        jobs,
        model: None,
    };
    let ds = Dataset::open(dataset)?;
    let (_, loaded) = load(&ds, &o, &|| {})?;
    let positions: Vec<usize> = (0..loaded.len()).collect();
    let episodes: Vec<EpisodeChecks> = crate::pipeline::run::Pool::new(jobs)
        .map(&positions, |&pos| checks_of(&loaded, pos, None, &[]));
    second_opinion_of(&ds, model, &loaded, &episodes, on_episode)
}

/// The sync model run on each episode's track as checked at 0 ms.
fn second_opinion_of(
    ds: &Dataset,
    model: &mut crate::transform::sync_model::SyncModel,
    loaded: &[Loaded],
    episodes: &[EpisodeChecks],
    on_episode: &(dyn Fn() + Sync),
) -> Result<second_opinion::ModelReport> {
    let judged: Vec<second_opinion::Judged> = loaded
        .iter()
        .zip(episodes)
        .filter_map(|(l, e)| {
            let at0 = e.shifted.iter().find(|(d, _)| *d == 0)?.1;
            Some(second_opinion::Judged {
                episode_index: l.index,
                dataset: &l.dataset,
                control_hz: e.control_hz.clone(),
                track: &l.track,
                check: at0,
            })
        })
        .collect();
    second_opinion::judge(ds, model, &judged, on_episode)
}

/// The swap donor of the episode at `pos` (`impacts`: every episode's impact frames): the
/// first other episode, in order from the next one, with none of its impact frames within a
/// frame of ours; failing that, the one sharing fewest.
fn donor(impacts: &[Vec<u64>], pos: usize) -> Option<usize> {
    let ours = &impacts[pos];
    let shared = |d: usize| {
        ours.iter()
            .filter(|&&k| impacts[d].iter().any(|&t| t.abs_diff(k) <= 1))
            .count()
    };
    (1..impacts.len())
        .map(|i| (pos + i) % impacts.len())
        .min_by_key(|&d| shared(d))
}

fn figures(dataset: &str, hz: &str, eps: &[&EpisodeChecks]) -> GroupFigures {
    let mut by: BTreeMap<i64, (usize, usize, usize)> = BTreeMap::new();
    let mut points = Vec::new();
    let mut inconclusive = 0;
    let mut total = 0;
    for e in eps {
        for (d, c) in &e.shifted {
            let s = by.entry(d.abs()).or_default();
            s.0 += 1;
            total += 1;
            if c.verdict == Verdict::Inconclusive {
                inconclusive += 1;
                continue;
            }
            s.1 += 1;
            s.2 += usize::from(c.verdict == Verdict::OutOfSync);
            if d.abs() as f64 <= synccheck::MAX_LAG_MS {
                points.push((*d as f64, f64::from(c.offset_ms)));
            }
        }
    }
    let rate = |k: usize, n: usize| (n > 0).then(|| k as f64 / n as f64);
    let (slope, intercept) = fit(&points).map_or((None, None), |(s, i)| (Some(s), Some(i)));
    let at0 = by.get(&0).copied().unwrap_or_default();
    let in_sync = |f: fn(&EpisodeChecks) -> Option<SyncCheck>| {
        eps.iter()
            .filter(|e| f(e).is_some_and(|c| c.verdict == Verdict::InSync))
            .count()
    };
    GroupFigures {
        dataset: dataset.into(),
        control_hz: hz.into(),
        episodes: eps.len(),
        resolution_limited: eps.iter().filter(|e| e.resolution_limited).count(),
        frame_ms: eps.iter().map(|e| e.resolution_ms).fold(0.0, f64::max),
        by_shift: by
            .iter()
            .map(|(d, (n, c, f))| ShiftFigures {
                abs_shift_ms: *d,
                checks: *n,
                conclusive: *c,
                flagged: *f,
                detection_rate: rate(*f, *c),
            })
            .collect(),
        false_alarm_rate: rate(at0.2, at0.1),
        slope,
        intercept_ms: intercept,
        inconclusive_share: rate(inconclusive, total),
        pooled: crate::transform::sync_pool::pool(
            &eps.iter()
                .filter_map(|e| e.shifted.iter().find(|(d, _)| *d == 0))
                .filter(|(_, c)| c.verdict != Verdict::Inconclusive)
                .map(|(_, c)| f64::from(c.offset_ms))
                .collect::<Vec<_>>(),
        ),
        swapped_in_sync: in_sync(|e| e.swapped),
        silence_in_sync: in_sync(|e| Some(e.silence)),
        noise_in_sync: in_sync(|e| Some(e.noise)),
        static_in_sync: in_sync(|e| Some(e.static_scene)),
    }
}

/// Least squares y = a x + b.
fn fit(p: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = p.len() as f64;
    if p.len() < 2 {
        return None;
    }
    let (mx, my) = (
        p.iter().map(|q| q.0).sum::<f64>() / n,
        p.iter().map(|q| q.1).sum::<f64>() / n,
    );
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    let a = sxy / sxx;
    Some((a, my - a * mx))
}

/// "94% 17/18 [74-99]": a share with its count and Wilson 95% interval (in percent).
fn share(k: usize, n: usize) -> String {
    let p = crate::interval::Proportion::of(k as u64, n as u64);
    match (p.p, p.wilson95) {
        (Some(v), Some((lo, hi))) => format!(
            "{:.0}% {k}/{n} [{:.0}-{:.0}]",
            100.0 * v,
            100.0 * lo,
            100.0 * hi
        ),
        _ => format!("n/a 0/{n}"),
    }
}

/// What the table's columns mean, printed under it.
const LEGEND: &str = "\
eps: episodes checked; lim: of them resolution-limited (a frame longer than twice the tolerance)
det >=200, det 100: conclusive checks flagged out of sync where the audio was shifted by 200 ms or more, by 100 ms
false@0: conclusive checks of the track as built (no shift) flagged out of sync
  (each share: percent, count of checks, [Wilson 95% interval])
slope, intercept: least-squares line of the estimated offset against the shift (1 and 0 ms when exact)
inconc: checks without a verdict (inconclusive), of all checks
controls: controls judged in sync, which should be 0: swapped audio / silence / noise / a static scene
";

impl DetectorReport {
    /// Per group: detection at |shift| >= 200 ms, false alarms at 0, slope, negatives, each
    /// share with its count and Wilson 95% interval; a legend under the table.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = format!(
            "sync check as a detector ({} tracks; tolerance {} ms; positive offset = audio later)\n",
            self.tracks, self.tolerance_ms
        );
        let row = |s: &mut String, c: [&str; 10]| {
            let _ = writeln!(
                s,
                "{:<20} {:>4} {:>3} {:>20} {:>20} {:>20} {:>6} {:>9} {:>13} {:>9}",
                c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9]
            );
        };
        row(
            &mut s,
            [
                "dataset @ Hz",
                "eps",
                "lim",
                "det >=200",
                "det 100",
                "false@0",
                "slope",
                "intercept",
                "inconc",
                "controls",
            ],
        );
        for g in self.groups.iter().chain(std::iter::once(&self.all)) {
            let det = |lo: i64, hi: i64| {
                let (k, n) = g
                    .by_shift
                    .iter()
                    .filter(|f| f.abs_shift_ms >= lo && f.abs_shift_ms <= hi)
                    .fold((0, 0), |(k, n), f| (k + f.flagged, n + f.conclusive));
                share(k, n)
            };
            let (at0_k, at0_n) = g
                .by_shift
                .iter()
                .find(|f| f.abs_shift_ms == 0)
                .map_or((0, 0), |f| (f.flagged, f.conclusive));
            let checks: usize = g.by_shift.iter().map(|f| f.checks).sum();
            let conclusive: usize = g.by_shift.iter().map(|f| f.conclusive).sum();
            let inconc =
                crate::interval::Proportion::of((checks - conclusive) as u64, checks as u64);
            row(
                &mut s,
                [
                    &format!("{} @ {}", g.dataset, g.control_hz),
                    &g.episodes.to_string(),
                    &g.resolution_limited.to_string(),
                    &det(200, i64::MAX),
                    &det(100, 100),
                    &share(at0_k, at0_n),
                    &g.slope.map_or("n/a".into(), |v| format!("{v:.3}")),
                    &g.intercept_ms
                        .map_or("n/a".into(), |v| format!("{v:+.0} ms")),
                    &inconc.p.map_or("n/a".into(), |p| {
                        format!("{:.0}% {}/{}", 100.0 * p, inconc.k, inconc.n)
                    }),
                    &format!(
                        "{}/{}/{}/{}",
                        g.swapped_in_sync, g.silence_in_sync, g.noise_in_sync, g.static_in_sync
                    ),
                ],
            );
        }
        s.push_str(LEGEND);
        // The figure to quote per group, and where a frame is longer than the tolerance.
        for g in &self.groups {
            let _ = writeln!(
                s,
                "offset of {} @ {} Hz as built: {}",
                g.dataset,
                g.control_hz,
                g.pooled
                    .map_or_else(|| "no conclusive check".into(), |p| p.to_text())
            );
        }
        let limited: Vec<String> = self
            .groups
            .iter()
            .filter(|g| g.frame_ms > self.tolerance_ms)
            .map(|g| {
                format!(
                    "{} @ {} Hz ({:.0} ms a frame)",
                    g.dataset, g.control_hz, g.frame_ms
                )
            })
            .collect();
        if !limited.is_empty() {
            let _ = writeln!(
                s,
                "frame-limited: one control period is longer than the {} ms tolerance in {}: offsets under a frame are not seen there, so the check judges them by one frame (a shift within it is in sync, and counts against det >=200 there)",
                self.tolerance_ms,
                limited.join(", ")
            );
        }
        if let Some(e) = &self.events {
            let _ = writeln!(s, "{}", e.to_line());
        }
        if let Some(m) = &self.model {
            s.push_str(&m.to_text());
        }
        let limited: Vec<String> = self
            .episodes
            .iter()
            .filter(|e| e.resolution_limited)
            .map(|e| e.episode_index.to_string())
            .collect();
        if !limited.is_empty() {
            let _ = writeln!(
                s,
                "resolution-limited (one frame is longer than twice the tolerance, so shifts under a frame are not seen): episodes {}",
                limited.join(", ")
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifts_parse_and_bad_ones_are_refused() {
        assert_eq!(
            parse_shifts("-100..100:50").unwrap(),
            vec![-100, -50, 0, 50, 100]
        );
        assert!(parse_shifts("100..-100:50").is_err());
        assert!(parse_shifts("0..100:0").is_err());
        assert!(parse_shifts("0..100").is_err());
    }

    #[test]
    fn the_fit_recovers_a_line() {
        let p: Vec<(f64, f64)> = (-5..=5)
            .map(|x| (x as f64 * 100.0, 0.98 * x as f64 * 100.0 + 20.0))
            .collect();
        let (a, b) = fit(&p).unwrap();
        assert!((a - 0.98).abs() < 1e-9 && (b - 20.0).abs() < 1e-9);
    }
}
