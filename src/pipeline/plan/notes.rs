//! What a dataset's episodes carry that is not written as the source holds it: features
//! `features.json` does not declare, frames cut short.

use super::data::WorkUnit;

/// What a dataset's episodes carry that is not written as the source holds it.
#[derive(Default)]
pub(super) struct Notes {
    damaged: DamagedFrames,
}

impl Notes {
    pub(super) fn unit(&mut self, u: &WorkUnit) {
        self.damaged.add(&u.identity, u.damaged_frames);
    }

    /// The warnings, given the undeclared feature keys with the readable episodes holding
    /// each.
    pub(super) fn lines(
        self,
        undeclared: &std::collections::BTreeMap<String, u64>,
        available: u64,
    ) -> Vec<String> {
        let mut out = Vec::new();
        if !undeclared.is_empty() {
            let keys: Vec<String> = undeclared
                .iter()
                .map(|(k, n)| format!("{k} (in {n} of {available} episodes)"))
                .collect();
            out.push(format!(
                "features in the records that features.json does not declare, so not in the output: {}",
                keys.join(", ")
            ));
        }
        out.extend(self.damaged.line());
        out
    }
}

/// Frames cut short across a dataset's episodes, in episode order: a full plan counts them
/// as it reads, a build as it writes (the only count a skimming plan has).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct DamagedFrames {
    pub frames: u64,
    pub episodes: u64,
    /// The first episode with any, and how many it has.
    pub first: Option<(String, u64)>,
}

impl DamagedFrames {
    /// What the line says after its counts, so finalize can tell it from the others.
    const WHAT: &'static str = "cut short (a JPEG without its end-of-image marker, a PNG without IEND), written as the decoder fills them (the missing part gray)";

    pub fn add(&mut self, identity: &str, frames: u64) {
        if frames > 0 {
            self.frames += frames;
            self.episodes += 1;
            self.first
                .get_or_insert_with(|| (identity.to_string(), frames));
        }
    }

    /// Appends `later`'s episodes after these.
    pub fn extend(&mut self, later: DamagedFrames) {
        self.frames += later.frames;
        self.episodes += later.episodes;
        if self.first.is_none() {
            self.first = later.first;
        }
    }

    /// The warning, when there are any.
    pub fn line(&self) -> Option<String> {
        let (id, n) = self.first.as_ref()?;
        Some(format!(
            "{} of {} {}; first: episode {id} ({})",
            count(self.frames, "frame"),
            count(self.episodes, "episode"),
            Self::WHAT,
            count(*n, "frame"),
        ))
    }

    /// Whether `line` is such a warning.
    pub fn is_line(line: &str) -> bool {
        line.contains(Self::WHAT)
    }
}

/// Episodes whose camera is blank in every frame, in episode order (counted by the build,
/// which decodes every frame).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct BlankCameras {
    pub episodes: u64,
    pub first: Option<String>,
}

impl BlankCameras {
    pub fn add(&mut self, identity: &str, blank: bool) {
        if blank {
            self.episodes += 1;
            self.first.get_or_insert_with(|| identity.to_string());
        }
    }

    /// Appends `later`'s episodes after these.
    pub fn extend(&mut self, later: BlankCameras) {
        self.episodes += later.episodes;
        if self.first.is_none() {
            self.first = later.first;
        }
    }

    /// The warning for a dataset whose camera is `camera`, when some of its `written`
    /// episodes are blank and others are not. A camera blank in every episode is the
    /// dataset's, which planning's camera rule already says (a placeholder view).
    pub fn line(&self, camera: &str, written: u64) -> Option<String> {
        let id = self.first.as_ref()?;
        if self.episodes >= written {
            return None;
        }
        Some(format!(
            "{} {} a blank {camera} {}: its audio is made from black frames, and the dataset's camera stays {camera}; first: episode {id}",
            count(self.episodes, "episode"),
            if self.episodes == 1 { "shows" } else { "show" },
            BLANK,
        ))
    }
}

/// "1 frame", "3 frames".
fn count(n: u64, what: &str) -> String {
    format!("{n} {what}{}", if n == 1 { "" } else { "s" })
}

/// The words a rate note says between the manifest's rate and the registry's.
pub const RATE_DIFFERS: &str = "differs from";

/// The words a blank-camera note says after the camera's name.
pub const BLANK: &str = "(every frame black)";

/// The words a range note says when a range ends past its split.
pub const REACHES_PAST: &str = "reaches past the split's";

/// Whether a plan's warning line lost nothing (a column renamed but kept, a manifest rate
/// that differs from the registry's, a range that ends past its split, episodes whose
/// camera is black, written as the source holds them): said, but no reason for a non-zero
/// exit, which is kept for what was skipped or lost.
pub fn loses_nothing(line: &str) -> bool {
    // Lines may open with their dataset's name.
    line.contains(" is written as column ")
        || (line.contains("control_hz ") && line.contains(RATE_DIFFERS))
        || (line.contains("episodes range ") && line.contains(REACHES_PAST))
        || line.contains(BLANK)
}
