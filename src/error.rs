//! Typed errors: fatal ones (`Error`) that stop a command, and per-episode ones (`EpisodeError`) that skip one episode.
//!
//! Every error names what a user needs to find the problem: the file, the byte offset or
//! manifest line, the episode and the feature key. File paths go last in messages.

use std::path::{Path, PathBuf};

use crate::source::tfrecord::RecordError;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    #[error("{message}\n  file: {}", path.display())]
    Io {
        message: String,
        #[source]
        source: std::io::Error,
        path: PathBuf,
    },
    #[error("malformed JSON at line {line} column {column}: {message}\n  file: {}", path.display())]
    Json {
        message: String,
        line: usize,
        column: usize,
        path: PathBuf,
    },
    #[error("{message}\n  file: {}", path.display())]
    Schema { message: String, path: PathBuf },
    #[error("{message}\n  path: {}", path.display())]
    Discovery { message: String, path: PathBuf },
    #[error("split {split:?} shard {index} of {count} is missing\n  expected file: {}", path.display())]
    MissingShard {
        split: String,
        index: usize,
        count: usize,
        path: PathBuf,
    },
    #[error("{}:{line}:{column}: {message}", path.display())]
    Manifest {
        message: String,
        line: u64,
        column: u64,
        path: PathBuf,
    },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Episode(#[from] Box<EpisodeError>),
}

impl Error {
    pub fn io(source: std::io::Error, message: impl Into<String>, path: impl AsRef<Path>) -> Error {
        Error::Io {
            message: message.into(),
            source,
            path: path.as_ref().to_path_buf(),
        }
    }

    pub fn json(source: &serde_json::Error, path: impl AsRef<Path>) -> Error {
        Error::Json {
            message: source.to_string(),
            line: source.line(),
            column: source.column(),
            path: path.as_ref().to_path_buf(),
        }
    }

    pub fn schema(message: impl Into<String>, path: impl AsRef<Path>) -> Error {
        Error::Schema {
            message: message.into(),
            path: path.as_ref().to_path_buf(),
        }
    }
}

/// A problem confined to one episode (one record): the episode is skipped and reported.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{split} record {record_index} of shard {shard} (byte offset {offset}{}): {kind}\n  file: {}",
    identity.as_ref().map(|i| format!(", episode {i}")).unwrap_or_default(), file.display())]
pub struct EpisodeError {
    pub split: String,
    pub shard: String,
    pub record_index: u64,
    pub offset: u64,
    pub identity: Option<String>,
    pub kind: EpisodeErrorKind,
    pub file: PathBuf,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeErrorKind {
    #[error("{0}")]
    Record(RecordError),
    #[error("not a tf.train.Example: {0}")]
    Proto(String),
    #[error("feature {key:?} is declared in features.json but absent from the record")]
    MissingFeature { key: String },
    #[error("feature {key:?}: expected a {expected} but the record holds a {found}")]
    WrongList {
        key: String,
        expected: &'static str,
        found: &'static str,
    },
    #[error(
        "feature {key:?}: {len} values is not a whole number of steps of {per_step} values each"
    )]
    Ragged {
        key: String,
        len: usize,
        per_step: usize,
    },
    #[error("episode-level feature {key:?}: expected {expected} values, found {found}")]
    WrongCount {
        key: String,
        expected: usize,
        found: usize,
    },
    #[error("step features disagree on the number of steps: {key_a:?} has {steps_a}, {key_b:?} has {steps_b}")]
    InconsistentSteps {
        key_a: String,
        steps_a: usize,
        key_b: String,
        steps_b: usize,
    },
    #[error("feature {key:?} step {step}: {message}")]
    BadEncoded {
        key: String,
        step: usize,
        message: String,
    },
    #[error("feature {key:?}: {message}")]
    Unsupported { key: String, message: String },
}

/// The option nearest to `word`, when one is close enough to be what was meant (an edit
/// distance of at most a third of its length, at least 1): for "did you mean" hints.
pub fn near_match<'a>(word: &str, options: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    options
        .into_iter()
        .filter(|o| *o != word)
        .map(|o| (strsim::levenshtein(word, o), o))
        .filter(|(d, o)| *d <= (o.chars().count() / 3).max(1))
        .min_by_key(|(d, o)| (*d, *o))
        .map(|(_, o)| o)
}

/// `; did you mean `x`?` for [`near_match`], or nothing.
pub fn did_you_mean<'a>(word: &str, options: impl IntoIterator<Item = &'a str>) -> String {
    near_match(word, options).map_or(String::new(), |o| format!("; did you mean `{o}`?"))
}
