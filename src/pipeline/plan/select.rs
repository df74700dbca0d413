//! Which episodes a dataset's selection keeps: splits, ranges, ids, skills, instructions,
//! and how a seeded sample is drawn (the K smallest keys, in one pass, holding K units).

use crate::error::Result;
use crate::manifest::{parse_range, DatasetSpec, Manifest, Selection};
use crate::source::tfds::Build;
use sha2::{Digest, Sha256};

use super::data::WorkUnit;

/// Candidate facts gathered while scanning.
pub(super) struct Candidate {
    pub(super) unit: WorkUnit,
    pub(super) instruction: Option<String>,
    /// Features in the record that `features.json` does not declare.
    pub(super) undeclared: Vec<String>,
}

/// Ids the selection named that no readable record had: an error, unless records were
/// unreadable (an id may be one of theirs), when they are reported beside them and the
/// build goes on: a corrupt record costs its episode, not the build.
pub(super) fn missing_ids(
    missing: &[String],
    unreadable: &mut Vec<String>,
) -> std::result::Result<(), String> {
    if missing.is_empty() {
        return Ok(());
    }
    let shown: Vec<&str> = missing.iter().take(5).map(String::as_str).collect();
    let more = missing.len().saturating_sub(5);
    let list = format!(
        "{}{}",
        shown.join(", "),
        if more > 0 {
            format!(" and {more} more")
        } else {
            String::new()
        }
    );
    if unreadable.is_empty() {
        return Err(format!("episode ids not found: {list}"));
    }
    unreadable.push(format!(
        "episode ids not found among the readable records (an unreadable one may hold them): {list}"
    ));
    Ok(())
}

/// A selection must keep something, and no range may start past the end of every split.
pub(super) fn check_selection(
    past_end: &[(u64, u64)],
    longest_split: u64,
    selected: u64,
    available: u64,
    name: &str,
) -> std::result::Result<(), String> {
    if !past_end.is_empty() {
        let ranges: Vec<String> = past_end
            .iter()
            .map(|(lo, hi)| format!("{lo}..{hi}"))
            .collect();
        return Err(format!(
            "episode range {} starts past the end of {name} (its splits hold at most {longest_split} episodes)",
            ranges.join(", ")
        ));
    }
    // A selection that keeps nothing would build an empty dataset and call it done.
    if selected == 0 && available > 0 {
        return Err(format!(
            "the selection keeps none of the {available} episodes of {name}; widen it or leave the dataset out"
        ));
    }
    Ok(())
}

/// Every split the manifest names exists in the build.
pub(super) fn check_splits(manifest: &Manifest, spec: &DatasetSpec, build: &Build) -> Result<()> {
    let p = spec.splits_pos.unwrap_or(spec.pos);
    for (i, s) in spec.splits.iter().enumerate() {
        if spec.splits[..i].contains(s) {
            return Err(manifest.error_at(
                p,
                format!("split {s:?} is listed twice: its episodes would be written twice"),
            ));
        }
    }
    for s in &spec.splits {
        if build.split(s).is_none() {
            let have: Vec<&str> = build.splits.iter().map(|x| x.name.as_str()).collect();
            let p = spec.splits_pos.unwrap_or(spec.pos);
            let why = if spec.splits_pos.is_none() {
                " (an entry without `splits:` takes train only; name the splits to take)"
            } else {
                ""
            };
            return Err(manifest.error_at(
                p,
                format!(
                    "split {s:?} is not in {} (it has: {}){why}",
                    build.name,
                    have.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

/// Applies a selection to candidates one at a time, in file order; what it keeps stays in
/// file order.
pub(super) struct Selector<'a> {
    sel: &'a Selection,
    pub(super) ranges: Vec<(u64, u64)>,
    /// Sets, not scans: a manifest may list thousands of ids over a 100k-episode dataset.
    ids: std::collections::HashSet<&'a str>,
    found: std::collections::HashSet<&'a str>,
    /// For `sample`: the K kept candidates with the smallest keys so far (a max-heap, so the
    /// largest is the one to drop). It holds at most K units, the size of the selection.
    sampled: std::collections::BinaryHeap<Sampled>,
    /// Candidates kept under `sample` so far: the next one's `seq`.
    kept: u64,
    /// Units handed on by `offer` (the sampled ones come from `finish`).
    pub(super) passed: u64,
}

/// A kept candidate under `sample`: its key, then its position among the kept ones.
struct Sampled {
    key: [u8; 32],
    seq: u64,
    pub(super) unit: WorkUnit,
}

impl PartialEq for Sampled {
    fn eq(&self, other: &Sampled) -> bool {
        (self.key, self.seq) == (other.key, other.seq)
    }
}
impl Eq for Sampled {}
impl PartialOrd for Sampled {
    fn partial_cmp(&self, other: &Sampled) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Sampled {
    fn cmp(&self, other: &Sampled) -> std::cmp::Ordering {
        (self.key, self.seq).cmp(&(other.key, other.seq))
    }
}

impl<'a> Selector<'a> {
    pub(super) fn new(sel: &'a Selection) -> std::result::Result<Selector<'a>, String> {
        if let Some(bad) = sel.skills.iter().find(|s| {
            *s != crate::skills::OTHER && !crate::skills::taxonomy().iter().any(|k| &k.name == *s)
        }) {
            let hint = crate::error::did_you_mean(
                bad,
                crate::skills::taxonomy().iter().map(|k| k.name.as_str()),
            );
            return Err(format!(
                "skill {bad:?} is not in manifests/skills.yaml (its skills are listed there, and `other`){hint}"
            ));
        }
        let ranges = sel
            .ranges
            .iter()
            .map(|r| parse_range(r))
            .collect::<std::result::Result<_, _>>()?;
        Ok(Selector {
            sel,
            ranges,
            ids: sel.ids.iter().map(String::as_str).collect(),
            found: Default::default(),
            sampled: Default::default(),
            kept: 0,
            passed: 0,
        })
    }

    /// The candidate's unit when it is selected and can be handed on now.
    pub(super) fn offer(&mut self, c: Candidate) -> Option<WorkUnit> {
        let sel = self.sel;
        let id = self.ids.get(c.unit.identity.as_str()).copied();
        if let Some(id) = id {
            self.found.insert(id);
        }
        let by_index_or_id = !self.ranges.is_empty() || !sel.ids.is_empty();
        let in_ranges = self
            .ranges
            .iter()
            .any(|&(a, b)| (a..b).contains(&c.unit.index_in_split));
        if by_index_or_id && !in_ranges && id.is_none() {
            return None;
        }
        if !sel.skills.is_empty() && !sel.skills.contains(&c.unit.skill) {
            return None;
        }
        if let Some(f) = &sel.instruction {
            let text = c.instruction.as_deref().unwrap_or("");
            let hit = f.contains.iter().any(|needle| {
                if f.ignore_case {
                    text.to_lowercase().contains(&needle.to_lowercase())
                } else {
                    text.contains(needle.as_str())
                }
            });
            if !hit {
                return None;
            }
        }
        let Some(sample) = &sel.sample else {
            self.passed += 1;
            return Some(c.unit);
        };
        // The K episodes with the smallest sha256(seed, split, identity): reproducible, and
        // independent of file order and of the crate versions that built the tool.
        let mut h = Sha256::new();
        h.update(sample.seed.to_le_bytes());
        h.update(c.unit.split.as_bytes());
        h.update([0]);
        h.update(c.unit.identity.as_bytes());
        let seq = self.kept;
        self.kept += 1;
        self.sampled.push(Sampled {
            key: h.finalize().into(),
            seq,
            unit: c.unit,
        });
        if self.sampled.len() > sample.k {
            self.sampled.pop();
        }
        None
    }

    /// After the last candidate: the sampled units in file order, or the ids that were not
    /// found.
    /// The sampled units, in file order, and the ids the selection named that no readable
    /// record had (sorted).
    pub(super) fn finish(self) -> (Vec<WorkUnit>, Vec<String>) {
        let mut missing: Vec<String> = self
            .sel
            .ids
            .iter()
            .filter(|id| !self.found.contains(id.as_str()))
            .cloned()
            .collect();
        missing.sort();
        let mut chosen = self.sampled.into_vec();
        chosen.sort_unstable_by_key(|s| s.seq);
        (chosen.into_iter().map(|s| s.unit).collect(), missing)
    }
}
