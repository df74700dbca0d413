//! `key.json`: what an audit is and what only its organiser may know (which items are
//! controls and how, the automatic verdicts, which episode each opaque item id is). The
//! sheets carry only the audit id; scoring reads the key.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::audit::sample::{Control, Selected};
use crate::error::{Error, Result};
use crate::transform::synccheck::SyncCheck;

pub const KEY_FILE: &str = "key.json";
pub const FORMAT: &str = "openx-sound-audit/1";

/// The answers a sheet may hold, per question.
pub const CHOICES: [&str; 3] = ["yes", "no", "unsure"];
/// The questions, as CSV columns and Label Studio `<Choices>` names.
pub const QUESTIONS: [&str; 2] = ["synchronized", "relevant"];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Key {
    pub format: String,
    /// Every sheet carries it; a sheet with another id belongs to another audit.
    pub audit_id: String,
    pub dataset: KeyDataset,
    pub options: KeyOptions,
    /// Said plainly when the dataset had fewer episodes than asked.
    pub note: Option<String>,
    /// Per source dataset: episodes written, and drawn by stratification.
    pub strata: Vec<Stratum>,
    pub items: Vec<KeyItem>,
    /// Controls whose video an annotator also sees as a normal item (the dataset had too few
    /// episodes outside the sample): each control with its twin.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub repeated_videos: Vec<RepeatedVideo>,
    /// The annotators' names (`annotator-1`...) and their orders of item ids.
    pub annotators: Vec<AnnotatorOrder>,
}

/// `to` as a path from the folder `from` (`../out`), so the key names no local path; `to`
/// as given when the two share no root.
pub fn path_from(from: &Path, to: &Path) -> String {
    use std::path::Component;
    let (Ok(a), Ok(b)) = (from.canonicalize(), to.canonicalize()) else {
        return to.display().to_string();
    };
    let (a, b): (Vec<Component>, Vec<Component>) =
        (a.components().collect(), b.components().collect());
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    if common == 0 {
        return to.display().to_string();
    }
    let mut rel = std::path::PathBuf::new();
    for _ in common..a.len() {
        rel.push("..");
    }
    for c in &b[common..] {
        rel.push(c.as_os_str());
    }
    if rel.as_os_str().is_empty() {
        ".".into()
    } else {
        rel.display().to_string()
    }
}

/// A control showing the same video as another item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RepeatedVideo {
    pub control: String,
    pub twin: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyDataset {
    /// The dataset's folder, from the audit's folder.
    pub path: String,
    pub plan_hash: String,
    pub pack: String,
    pub episodes: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyOptions {
    pub seed: u64,
    pub sample: usize,
    pub per_dataset: Option<usize>,
    /// Flagged episodes were added on request; they are left out of the headline figure.
    pub include_flagged: bool,
    pub controls: usize,
    pub annotators: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stratum {
    pub dataset: String,
    pub episodes: usize,
    pub sampled: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyItem {
    pub item_id: String,
    pub episode_index: u64,
    pub dataset: String,
    pub identity: String,
    pub selected: Selected,
    pub control: Option<Control>,
    /// The build's automatic check of the episode (of its own track, for controls too).
    pub auto: Option<SyncCheck>,
    pub num_steps: u64,
    pub control_hz: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnnotatorOrder {
    pub name: String,
    pub items: Vec<String>,
}

impl Key {
    pub fn read(path: &Path) -> Result<Key> {
        let key: Key = crate::sink::dataset::read_json(path)?;
        if key.format != FORMAT {
            return Err(Error::Invalid(format!(
                "{}: format {:?} is not {FORMAT:?}",
                path.display(),
                key.format
            )));
        }
        Ok(key)
    }

    pub fn item(&self, id: &str) -> Option<&KeyItem> {
        self.items.iter().find(|i| i.item_id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dataset_is_named_from_the_audit_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let (audit, data) = (tmp.path().join("a/audit"), tmp.path().join("b/out"));
        std::fs::create_dir_all(&audit).unwrap();
        std::fs::create_dir_all(&data).unwrap();
        assert_eq!(path_from(&audit, &data), "../../b/out");
        assert_eq!(path_from(&audit, &audit.join("..")), "..");
        assert_eq!(path_from(&data, &data), ".");
        // A folder that does not exist cannot be resolved: named as given.
        assert_eq!(path_from(&audit, Path::new("/no/such")), "/no/such");
    }
}
