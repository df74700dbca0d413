//! Ground truth from an `events.json` (every visual event of every episode, in steps), and
//! the impact detector measured against it: per event kind, found within one control step or
//! missed, and the detections no true event explains.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};

/// One true event: its kind (`impact`, `bounce_impact`, `grasp_contact`, `release`, ...) and
/// the step whose frame first shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Event {
    pub kind: String,
    pub step: u64,
}

/// The kinds that make a knock: the object hitting the table.
const KNOCKS: [&str; 2] = ["impact", "bounce_impact"];

/// An events.json: the dataset it describes and each episode's events.
pub struct Truth {
    pub dataset: String,
    /// By episode identity, and by source position ([`position_key`]).
    episodes: BTreeMap<String, Vec<Event>>,
}

/// The key of an episode by where its record is: split, shard file name, record index.
pub fn position_key(split: &str, shard_file: &str, record: u64) -> String {
    format!("@{split}/{shard_file}/{record}")
}

impl Truth {
    /// Reads an events.json, strictly: every episode an object, every event a `type` string
    /// and a whole, non-negative `step`, no episode named twice. A malformed file is an
    /// error naming the episode and event, never scored from the part that parsed.
    pub fn read(path: &Path) -> Result<Truth> {
        let v: serde_json::Value = crate::sink::dataset::read_json(path)?;
        let bad = |m: String| Error::Invalid(format!("{}: {m}", path.display()));
        let dataset = v["dataset"]
            .as_str()
            .ok_or_else(|| bad("no \"dataset\" name".into()))?
            .to_string();
        let list = v["episodes"]
            .as_array()
            .ok_or_else(|| bad("\"episodes\" is not a list".into()))?;
        let mut episodes = BTreeMap::new();
        for (i, e) in list.iter().enumerate() {
            let raw = e["events"]
                .as_array()
                .ok_or_else(|| bad(format!("episodes[{i}].events is not a list")))?;
            let mut events = Vec::with_capacity(raw.len());
            for (j, x) in raw.iter().enumerate() {
                let at = || format!("episodes[{i}].events[{j}]");
                let kind = x["type"]
                    .as_str()
                    .ok_or_else(|| bad(format!("{}.type is not a string", at())))?;
                let step = x["step"].as_u64().ok_or_else(|| {
                    bad(format!(
                        "{}.step is {}, not a whole number of steps from 0",
                        at(),
                        x["step"]
                    ))
                })?;
                events.push(Event {
                    kind: kind.to_string(),
                    step,
                });
            }
            // An episode without an identity feature is named by its bytes (content
            // identity), which events.json cannot know: it is matched by its source position.
            let mut keys = Vec::new();
            if let (Some(split), Some(file), Some(record)) = (
                e["split"].as_str(),
                e["shard_file"].as_str(),
                e["record_index_in_shard"].as_u64(),
            ) {
                keys.push(position_key(split, file, record));
            }
            if let Some(id) = e["identity"].as_str() {
                keys.push(id.to_string());
            }
            if keys.is_empty() {
                return Err(bad(format!(
                    "episodes[{i}] has neither an identity nor a source position"
                )));
            }
            for k in keys {
                if episodes.insert(k.clone(), events.clone()).is_some() {
                    return Err(bad(format!("episodes[{i}]: {k:?} is named twice")));
                }
            }
        }
        if episodes.is_empty() {
            return Err(bad("no episodes with events".into()));
        }
        Ok(Truth { dataset, episodes })
    }

    /// The events of the episode with this identity, or at this source position.
    pub fn of(&self, identity: &str, position: Option<String>) -> Option<&[Event]> {
        self.episodes
            .get(identity)
            .or_else(|| position.and_then(|k| self.episodes.get(&k)))
            .map(Vec::as_slice)
    }
}

/// The steps of the events that make a knock.
pub fn knocks(events: &[Event]) -> Vec<u64> {
    events
        .iter()
        .filter(|e| KNOCKS.contains(&e.kind.as_str()))
        .map(|e| e.step)
        .collect()
}

/// True events of one kind, and how many the detector found within one control step.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct KindFigures {
    pub kind: String,
    pub events: usize,
    pub found: usize,
}

/// The detector against the ground truth of a set of episodes.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EventFigures {
    pub by_kind: Vec<KindFigures>,
    pub detections: usize,
    /// Detections with no true event (of any kind) within one control step.
    pub spurious: usize,
}

/// Measures detections (frames) against true events, episode by episode.
pub fn measure<'a>(episodes: impl IntoIterator<Item = (&'a [Event], &'a [u64])>) -> EventFigures {
    let mut kinds: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    let (mut detections, mut spurious) = (0, 0);
    for (truth, found) in episodes {
        for e in truth {
            let k = kinds.entry(e.kind.as_str()).or_default();
            k.0 += 1;
            k.1 += usize::from(found.iter().any(|&d| d.abs_diff(e.step) <= 1));
        }
        detections += found.len();
        spurious += found
            .iter()
            .filter(|&&d| !truth.iter().any(|e| d.abs_diff(e.step) <= 1))
            .count();
    }
    EventFigures {
        by_kind: kinds
            .into_iter()
            .map(|(kind, (events, found))| KindFigures {
                kind: kind.to_string(),
                events,
                found,
            })
            .collect(),
        detections,
        spurious,
    }
}

impl EventFigures {
    /// One line: each kind found of its events, and the spurious detections.
    pub fn to_line(&self) -> String {
        let kinds: Vec<String> = self
            .by_kind
            .iter()
            .map(|k| format!("{} {}/{}", k.kind, k.found, k.events))
            .collect();
        format!(
            "visual impacts vs events.json (within one control step): {}; {} of {} detections spurious",
            kinds.join(", "),
            self.spurious,
            self.detections
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(kind: &str, step: u64) -> Event {
        Event {
            kind: kind.into(),
            step,
        }
    }

    #[test]
    fn events_are_found_within_a_step_and_the_rest_is_spurious() {
        let truth = [
            ev("grasp_contact", 5),
            ev("impact", 18),
            ev("bounce_impact", 23),
        ];
        let f = measure([(&truth[..], &[17u64, 23, 40][..])]);
        let by: Vec<(&str, usize, usize)> = f
            .by_kind
            .iter()
            .map(|k| (k.kind.as_str(), k.events, k.found))
            .collect();
        assert_eq!(
            by,
            vec![
                ("bounce_impact", 1, 1),
                ("grasp_contact", 1, 0),
                ("impact", 1, 1)
            ]
        );
        assert_eq!((f.detections, f.spurious), (3, 1));
        assert_eq!(knocks(&truth), vec![18, 23]);
    }
}
