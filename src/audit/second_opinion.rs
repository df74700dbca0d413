//! The learned sync model's offsets beside the sync check (`sync-check --model DIR`): per
//! episode the model's windows and DeSync, and per dataset and rate how often the two agree.
//!
//! They agree on an episode when the check, at 0 ms and conclusive, calls it in sync and the
//! model's first window says no offset (its 0.0 s class), or the check calls it out of sync
//! and the model says some offset. Synchformer's classes are 0.2 s apart, so it cannot see
//! the check's 100 ms: a disagreement is a reason to look, not a verdict.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::audit::visual;
use crate::error::Result;
use crate::loader::Dataset;
use crate::transform::sync_model::{ModelOffset, SyncModel};
use crate::transform::synccheck::{SyncCheck, Verdict};

/// One episode as the sync model judged it (its track as the check saw it at 0 ms).
pub struct Judged<'a> {
    pub episode_index: u64,
    pub dataset: &'a str,
    pub control_hz: String,
    pub track: &'a [f32],
    pub check: SyncCheck,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeOpinion {
    pub episode_index: u64,
    pub dataset: String,
    /// None: shorter than one window, or the model failed on it (`error`).
    pub model: Option<ModelOffset>,
    /// Why the model gave no offset for this episode (a non-finite output, say).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub check: Verdict,
    /// None when either side has no verdict.
    pub agrees: Option<bool>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GroupOpinion {
    pub dataset: String,
    pub control_hz: String,
    pub episodes: usize,
    /// Shorter than one window: the model could not judge them.
    pub too_short: usize,
    /// Episodes the model failed on (each with its `error`): not judged, not counted short.
    #[serde(default)]
    pub failed: usize,
    /// Mean DeSync (s) of the episodes it judged.
    pub desync_s: Option<f64>,
    pub agree: usize,
    pub disagree: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelReport {
    pub id: String,
    pub model: String,
    /// Random weights (a parity export): its offsets mean nothing.
    pub random_init: bool,
    pub window_s: f64,
    pub groups: Vec<GroupOpinion>,
    pub episodes: Vec<EpisodeOpinion>,
}

/// Runs `model` on every judged episode (one at a time: one session, whose weights are
/// hundreds of MB, serves them all).
pub fn judge(
    ds: &Dataset,
    model: &mut SyncModel,
    judged: &[Judged],
    on_episode: &(dyn Fn() + Sync),
) -> Result<ModelReport> {
    let mut episodes = Vec::new();
    for j in judged {
        let ep = ds.episode(j.episode_index)?;
        let camera = ds
            .manifest
            .datasets
            .iter()
            .find(|d| d.name == j.dataset)
            .map(|d| d.camera.clone())
            .unwrap_or_default();
        let frames = visual::decode_frames(&ep, &camera)
            .map_err(|m| crate::Error::Invalid(format!("episode {}: {m}", j.episode_index)))?;
        // A model that fails on one episode (a non-finite output) fails that episode only.
        let (offset, error) = match model.predict(
            (frames.width, frames.height, &frames.rgb),
            ep.control,
            j.track,
        ) {
            Ok(o) => (o, None),
            Err(e) => (None, Some(e.to_string())),
        };
        let model_in_sync = offset
            .as_ref()
            .and_then(|o| o.windows.first())
            .map(|w| w.offset_s.abs() < 1e-9);
        let agrees = match (j.check.verdict, model_in_sync) {
            (Verdict::Inconclusive, _) | (_, None) => None,
            (v, Some(m)) => Some((v == Verdict::InSync) == m),
        };
        episodes.push((
            j.control_hz.clone(),
            EpisodeOpinion {
                episode_index: j.episode_index,
                dataset: j.dataset.to_string(),
                model: offset,
                error,
                check: j.check.verdict,
                agrees,
            },
        ));
        on_episode();
    }
    let mut groups: BTreeMap<(String, String), Vec<&EpisodeOpinion>> = BTreeMap::new();
    for (hz, e) in &episodes {
        groups
            .entry((e.dataset.clone(), hz.clone()))
            .or_default()
            .push(e);
    }
    let groups = groups
        .into_iter()
        .map(|((dataset, control_hz), eps)| {
            let judged: Vec<f64> = eps
                .iter()
                .filter_map(|e| e.model.as_ref().map(|m| m.desync_s))
                .collect();
            GroupOpinion {
                dataset,
                control_hz,
                episodes: eps.len(),
                failed: eps.iter().filter(|e| e.error.is_some()).count(),
                too_short: eps
                    .iter()
                    .filter(|e| e.model.is_none() && e.error.is_none())
                    .count(),
                desync_s: (!judged.is_empty())
                    .then(|| judged.iter().sum::<f64>() / judged.len() as f64),
                agree: eps.iter().filter(|e| e.agrees == Some(true)).count(),
                disagree: eps.iter().filter(|e| e.agrees == Some(false)).count(),
            }
        })
        .collect();
    Ok(ModelReport {
        id: model.manifest.id.clone(),
        model: model.manifest.model.clone(),
        random_init: model.manifest.random_init,
        window_s: model.window_s(),
        groups,
        episodes: episodes.into_iter().map(|(_, e)| e).collect(),
    })
}

impl ModelReport {
    /// Episodes the model failed on.
    pub fn failed(&self) -> usize {
        self.episodes.iter().filter(|e| e.error.is_some()).count()
    }

    /// The text report's section: per group, DeSync and agreement with the check.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = format!(
            "sync model {} ({}; {:.1} s windows, 0.2 s classes){}\n",
            self.id,
            self.model,
            self.window_s,
            if self.random_init {
                " -- random weights: the offsets mean nothing"
            } else {
                ""
            }
        );
        let _ = writeln!(
            s,
            "{:<22} {:>6} {:>9} {:>9} {:>6} {:>9}",
            "dataset @ Hz", "eps", "too short", "DeSync", "agree", "disagree"
        );
        for g in &self.groups {
            let _ = writeln!(
                s,
                "{:<22} {:>6} {:>9} {:>9} {:>6} {:>9}",
                format!("{} @ {}", g.dataset, g.control_hz),
                g.episodes,
                g.too_short,
                g.desync_s.map_or("n/a".into(), |v| format!("{v:.3} s")),
                g.agree,
                g.disagree
            );
        }
        let disagree: Vec<String> = self
            .episodes
            .iter()
            .filter(|e| e.agrees == Some(false))
            .map(|e| e.episode_index.to_string())
            .collect();
        for e in self.episodes.iter().filter(|e| e.error.is_some()) {
            let _ = writeln!(
                s,
                "episode {}: the model gave no offset: {}",
                e.episode_index,
                e.error.as_deref().unwrap_or("")
            );
        }
        if !disagree.is_empty() {
            let _ = writeln!(
                s,
                "the check and the model disagree on episodes {}",
                disagree.join(", ")
            );
        }
        s
    }
}
