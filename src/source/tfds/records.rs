//! The record stream of a build's shards: raw episodes in file order, damaged records reported as skips.

use super::*;
use crate::error::{EpisodeError, EpisodeErrorKind, Error, Result};
use crate::model::SourceRef;
use crate::source::remote;
use crate::source::tfrecord::{Item, RecordReader};
use std::path::{Path, PathBuf};

/// One framed record with everything needed to decode it and to say where it came from.
#[derive(Debug, Clone)]
pub struct RawEpisode {
    pub source: SourceRef,
    pub file: PathBuf,
    pub data: Vec<u8>,
    /// Masked CRC32C of `data` from the TFRecord framing (already verified).
    pub crc: u32,
}

/// A problem that loses more than decoding one record would: a whole shard, or its tail.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{split} shard {index}: {message}\n  file: {}", file.display())]
pub struct ShardError {
    pub split: String,
    pub index: usize,
    pub message: String,
    pub file: PathBuf,
}

/// What the record stream yields besides good records.
#[derive(Debug, Clone)]
pub enum Skip {
    Episode(Box<EpisodeError>),
    Shard(ShardError),
}

impl Skip {
    /// The same skip with its file named relative to `root` (a dataset's folder): what
    /// published files say, so they name no local paths.
    pub fn relative_to(mut self, root: &Path) -> Skip {
        let file = match &mut self {
            Skip::Episode(e) => &mut e.file,
            Skip::Shard(e) => &mut e.file,
        };
        if let Ok(rel) = file.strip_prefix(root) {
            *file = rel.to_path_buf();
        }
        self
    }
}

impl std::fmt::Display for Skip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Skip::Episode(e) => e.fmt(f),
            Skip::Shard(e) => e.fmt(f),
        }
    }
}

/// Streams the raw records of the chosen splits in file order, one record in memory.
pub struct RecordStream<'a> {
    build: &'a Build,
    /// (split, shard) pairs still to read.
    queue: std::collections::VecDeque<(usize, usize)>,
    current: Option<Current>,
    max_record_len: u64,
    /// Where the first shard opened starts: a record offset and index (the rest of a shard
    /// after a walk past frames gave up on its framing).
    start_at: Option<(u64, u64)>,
}

pub(super) struct Current {
    split: usize,
    shard: usize,
    reader: RecordReader<remote::Input>,
    seen: u64,
}

impl<'a> RecordStream<'a> {
    /// Streams `splits` (all splits when empty) in the order given.
    pub fn new(build: &'a Build, splits: &[String]) -> Result<RecordStream<'a>> {
        Ok(RecordStream {
            build,
            queue: Self::shards(build, splits)?.into(),
            current: None,
            max_record_len: crate::source::tfrecord::DEFAULT_MAX_RECORD_LEN,
            start_at: None,
        })
    }

    /// Streams one shard file: (split index, shard index) as [`RecordStream::shards`] lists
    /// them (nothing for indices the build does not have). Files are independent, so a
    /// reader can take several at once.
    pub fn shard(build: &'a Build, split: usize, shard: usize) -> RecordStream<'a> {
        RecordStream {
            build,
            queue: build
                .splits
                .get(split)
                .is_some_and(|s| shard < s.shards.len())
                .then_some((split, shard))
                .into_iter()
                .collect(),
            current: None,
            max_record_len: crate::source::tfrecord::DEFAULT_MAX_RECORD_LEN,
            start_at: None,
        }
    }

    /// [`RecordStream::shard`] from the record at `offset`, the `index`th of the file.
    pub fn shard_from(
        build: &'a Build,
        split: usize,
        shard: usize,
        offset: u64,
        index: u64,
    ) -> RecordStream<'a> {
        RecordStream {
            start_at: Some((offset, index)),
            ..Self::shard(build, split, shard)
        }
    }

    /// The (split index, shard index) files of `splits` (all when empty), in stream order.
    pub fn shards(build: &Build, splits: &[String]) -> Result<Vec<(usize, usize)>> {
        let order: Vec<usize> = if splits.is_empty() {
            (0..build.splits.len()).collect()
        } else {
            splits
                .iter()
                .map(|s| {
                    build
                        .splits
                        .iter()
                        .position(|x| &x.name == s)
                        .ok_or_else(|| Error::Discovery {
                            message: format!(
                                "split {s:?} does not exist; the build has: {}",
                                build
                                    .splits
                                    .iter()
                                    .map(|x| x.name.as_str())
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            ),
                            path: build.dir.clone(),
                        })
                })
                .collect::<Result<_>>()?
        };
        Ok(order
            .into_iter()
            .flat_map(|si| (0..build.splits[si].shards.len()).map(move |shard| (si, shard)))
            .collect())
    }

    pub fn with_max_record_len(mut self, max: u64) -> Self {
        self.max_record_len = max;
        self
    }

    fn source_ref(&self, split: usize, shard: usize, record_index: u64, offset: u64) -> SourceRef {
        self.build.source_ref(split, shard, record_index, offset)
    }
}

impl Iterator for RecordStream<'_> {
    type Item = Result<RawEpisode, Skip>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let Some(cur) = self.current.as_mut() else {
                let (split, shard) = self.queue.pop_front()?;
                let path = &self.build.splits[split].shards[shard];
                let (offset, seen) = self.start_at.take().unwrap_or((0, 0));
                match RecordReader::open_at(path, offset, seen) {
                    Ok(r) => {
                        self.current = Some(Current {
                            split,
                            shard,
                            reader: r.with_max_len(self.max_record_len),
                            seen,
                        });
                        continue;
                    }
                    Err(e) => {
                        let s = &self.build.splits[split];
                        return Some(Err(Skip::Shard(ShardError {
                            split: s.name.clone(),
                            index: shard,
                            message: format!(
                                "cannot open shard {} of {} ({}); its {} episodes are skipped",
                                shard,
                                s.shards.len(),
                                e,
                                s.shard_lengths[shard]
                            ),
                            file: path.clone(),
                        })));
                    }
                }
            };
            let (split, shard) = (cur.split, cur.shard);
            let file = self.build.splits[split].shards[shard].clone();
            match cur.reader.next_item() {
                Ok(Some(Item::Record(rec))) => {
                    cur.seen += 1;
                    let source = self.source_ref(split, shard, rec.index, rec.offset);
                    return Some(Ok(RawEpisode {
                        source,
                        file,
                        data: rec.data,
                        crc: rec.crc,
                    }));
                }
                Ok(Some(Item::Bad { index, error, .. })) => {
                    cur.seen += 1;
                    let offset = error.offset();
                    let source = self.source_ref(split, shard, index, offset);
                    return Some(Err(Skip::Episode(Box::new(EpisodeError {
                        split: source.split,
                        shard: source.shard,
                        record_index: index,
                        offset,
                        identity: None,
                        kind: EpisodeErrorKind::Record(error),
                        file,
                    }))));
                }
                Ok(None) => {
                    let seen = cur.seen;
                    self.current = None;
                    let s = &self.build.splits[split];
                    let want = s.shard_lengths[shard];
                    if seen != want {
                        return Some(Err(Skip::Shard(ShardError {
                            split: s.name.clone(),
                            index: shard,
                            message: format!(
                                "holds {seen} records but dataset_info.json says {want}"
                            ),
                            file,
                        })));
                    }
                }
                Err(e) => {
                    self.current = None;
                    return Some(Err(Skip::Shard(ShardError {
                        split: self.build.splits[split].name.clone(),
                        index: shard,
                        message: format!("read error ({e}); the rest of this shard is skipped"),
                        file,
                    })));
                }
            }
        }
    }
}

/// Reads the one record a plan points at (split, shard, record index, byte offset), of
/// `len` data bytes when known.
pub fn read_record(
    build: &Build,
    split: &str,
    shard: usize,
    record_index: u64,
    offset: u64,
    len: Option<u64>,
) -> Result<RawEpisode, Skip> {
    let s = build.split(split).ok_or_else(|| {
        Skip::Shard(ShardError {
            split: split.into(),
            index: shard,
            message: "no such split".into(),
            file: build.dir.clone(),
        })
    })?;
    let file = s.shards.get(shard).cloned().ok_or_else(|| {
        Skip::Shard(ShardError {
            split: split.into(),
            index: shard,
            message: "no such shard".into(),
            file: build.dir.clone(),
        })
    })?;
    let split_index = build
        .splits
        .iter()
        .position(|x| x.name == split)
        .unwrap_or(0);
    let source = build.source_ref(split_index, shard, record_index, offset);
    let episode_error = |kind: EpisodeErrorKind| {
        Skip::Episode(Box::new(EpisodeError {
            split: split.to_string(),
            shard: source.shard.clone(),
            record_index,
            offset,
            identity: None,
            kind,
            file: file.clone(),
        }))
    };
    let opened = match len {
        Some(len) => RecordReader::open_record(&file, offset, record_index, len),
        None => RecordReader::open_at(&file, offset, record_index),
    };
    let mut reader = opened.map_err(|e| {
        Skip::Shard(ShardError {
            split: split.into(),
            index: shard,
            message: format!("cannot open shard ({e})"),
            file: file.clone(),
        })
    })?;
    match reader.next_item() {
        Ok(Some(Item::Record(rec))) => Ok(RawEpisode {
            source,
            file: file.clone(),
            data: rec.data,
            crc: rec.crc,
        }),
        Ok(Some(Item::Bad { error, .. })) => Err(episode_error(EpisodeErrorKind::Record(error))),
        Ok(None) => Err(episode_error(EpisodeErrorKind::Record(
            crate::source::tfrecord::RecordError::TruncatedHeader { offset, left: 0 },
        ))),
        Err(e) => Err(Skip::Shard(ShardError {
            split: split.into(),
            index: shard,
            message: format!("read error ({e})"),
            file: file.clone(),
        })),
    }
}
