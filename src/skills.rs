//! The skill taxonomy (`manifests/skills.yaml`, embedded): an episode's skill from its instruction, by a fixed, documented rule.
//!
//! The instruction is lowercased and cut into words (runs of letters and digits); the skill
//! is the first entry, in file order, with a verb pattern matching a word and, when the
//! entry has objects, an object pattern matching a word. A pattern matches a whole word,
//! or every word it begins when it ends in `*`. No match, or no instruction: [`OTHER`].

use std::sync::OnceLock;

use serde::Deserialize;

/// The skill of an instruction no entry matches.
pub const OTHER: &str = "other";

const TAXONOMY: &str = include_str!("../manifests/skills.yaml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Skill {
    pub name: String,
    pub verbs: Vec<String>,
    #[serde(default)]
    pub objects: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    version: u32,
    skills: Vec<Skill>,
}

/// Every skill, in match order. The file is the project's own, checked by a test.
pub fn taxonomy() -> &'static [Skill] {
    static SKILLS: OnceLock<Vec<Skill>> = OnceLock::new();
    SKILLS.get_or_init(|| {
        serde_saphyr::from_str::<File>(TAXONOMY)
            .ok()
            .filter(|f| f.version == 1)
            .map(|f| f.skills)
            .unwrap_or_default()
    })
}

fn matches(pattern: &str, word: &str) -> bool {
    match pattern.strip_suffix('*') {
        Some(prefix) => word.starts_with(prefix),
        None => word == pattern,
    }
}

/// The skill of an instruction.
pub fn classify(instruction: Option<&str>) -> &'static str {
    let Some(text) = instruction else {
        return OTHER;
    };
    let lower = text.to_lowercase();
    let words: Vec<&str> = lower
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .collect();
    let any = |patterns: &[String]| patterns.iter().any(|p| words.iter().any(|w| matches(p, w)));
    taxonomy()
        .iter()
        .find(|s| any(&s.verbs) && (s.objects.is_empty() || any(&s.objects)))
        .map_or(OTHER, |s| s.name.as_str())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_taxonomy_parses_with_about_a_hundred_unique_skills() {
        let t = taxonomy();
        assert!((90..=130).contains(&t.len()), "{}", t.len());
        let mut names: Vec<&str> = t.iter().map(|s| s.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), t.len(), "names are unique");
        assert!(!names.contains(&OTHER));
        assert!(t.iter().all(|s| !s.verbs.is_empty()));
    }

    #[test]
    fn instructions_get_the_first_matching_skill() {
        assert_eq!(classify(Some("Open the top drawer")), "open_drawer");
        assert_eq!(classify(Some("close the microwave door")), "close_door");
        assert_eq!(
            classify(Some("pick up the spoon and put it in the pot")),
            "pick_utensil"
        );
        assert_eq!(classify(Some("put the carrot in the sink")), "place_sink");
        assert_eq!(classify(Some("pour the water into the bowl")), "pour_bowl");
        assert_eq!(classify(Some("knock over the can")), "knock_bottle");
        assert_eq!(classify(Some("move the cloth to the left")), "move");
        assert_eq!(
            classify(Some("stack the red block on the blue block")),
            "stack_block"
        );
        assert_eq!(classify(Some("")), OTHER);
        assert_eq!(classify(Some("look at the camera")), OTHER);
        assert_eq!(classify(None), OTHER);
        // Whole words: "opener" is not "open", but "open*" is written to match it.
        assert_eq!(classify(Some("use the carrot")), OTHER);
    }
}
