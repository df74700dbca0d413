//! Where source bytes come from: regular local files, or objects in storage (`gs://`, `s3://`,
//! `http(s)://`) through ranged reads with retries, an ETag-keyed local cache, and the
//! `Read + Seek` shard input with bounded read-ahead.
//!
//! A remote dataset keeps its URL as its path (`Path::new("s3://bucket/bridge/0.1.0")`), so
//! the plan, receipts and error messages name it as the user wrote it; only the functions
//! here, called where a file would be opened, know it is not a file. `object_store` is async:
//! one small tokio runtime runs on its own threads and the pipeline's threads block on it, so
//! the stages stay threads.
//!
//! - `gs://B/K` reads `https://storage.googleapis.com/B/K` anonymously: OXE's bucket is
//!   public, and the HTTP store needs no credentials or listing (TFDS names every shard in
//!   `dataset_info.json`). `OPENX_SOUND_GCS_ENDPOINT` points it elsewhere (tests).
//! - `s3://B/K` uses the usual `AWS_*` environment (keys, region, `AWS_ENDPOINT_URL`).
//! - `http(s)://H/K` does plain ranged GETs.
//!
//! Every ranged read names the ETag the object had when the process first asked for it
//! (`If-Match`): an object replaced mid-build fails the read instead of mixing two versions
//! in one episode.

use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::io::{self, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use bytes::Bytes;

mod cache;
mod get;
mod store;

use cache::{cache_file, fetch_to_cache, open_verified, sweep_once};
pub use cache::{record_accepts, record_for};
use get::fetch_async;
pub use get::{bytes_fetched, exists, head, read_range, STALL_ENV};
use store::{runtime, target, Target};
pub use store::{ALLOW_REDIRECTS_ENV, GCS_ENDPOINT_ENV};

/// Environment variable naming the local cache folder for remote objects (off when unset).
pub const CACHE_ENV: &str = "OPENX_SOUND_CACHE";
/// Environment variable setting the ranged-read size in bytes (tests make it small).
pub const CHUNK_ENV: &str = "OPENX_SOUND_REMOTE_CHUNK";

const DEFAULT_CHUNK: u64 = 8 << 20;
/// Chunk of a sparse read: a record's small features sit between frame lists that are
/// skipped, so a chunk should hold them and little of what follows.
const SPARSE_CHUNK: u64 = 4 << 10;
/// Chunks fetched ahead of the reader: memory per open shard is `(AHEAD + 1) × chunk`.
const AHEAD: usize = 2;

/// Whether `path` names an object in a store rather than a local file.
pub fn is_remote(path: &Path) -> bool {
    url_of(path).is_some()
}

pub(super) fn url_of(path: &Path) -> Option<&str> {
    let s = path.to_str()?;
    ["gs://", "s3://", "http://", "https://"]
        .iter()
        .any(|p| s.starts_with(p))
        .then_some(s)
}

/// A manifest path as a remote location: its URL without trailing slashes.
pub fn normalize(s: &str) -> Option<PathBuf> {
    is_remote(Path::new(s)).then(|| PathBuf::from(s.trim_end_matches('/')))
}

/// Opens `path` only if it is a regular file: opening a FIFO would wait for a writer
/// forever, and a device or folder is no shard. `stat` first, which never blocks.
pub fn open_regular(path: &Path) -> io::Result<File> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "not a regular file (a FIFO, device or folder)",
        ));
    }
    File::open(path)
}

/// Reads a whole regular file (or remote object) as text (see [`open_regular`]).
pub fn read_regular(path: &Path) -> io::Result<String> {
    if is_remote(path) {
        return read_to_string(path);
    }
    let mut s = String::new();
    std::io::Read::read_to_string(&mut open_regular(path)?, &mut s)?;
    Ok(s)
}

/// Size and ETag of one object.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Meta {
    pub size: u64,
    pub etag: Option<String>,
}

/// A whole small object (`dataset_info.json`, `features.json`) as text.
pub fn read_to_string(path: &Path) -> io::Result<String> {
    let meta = head(path)?;
    if meta.size > 64 << 20 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "{} is {} bytes: too large for metadata",
                path.display(),
                meta.size
            ),
        ));
    }
    let bytes = if meta.size == 0 {
        Bytes::new()
    } else {
        read_range(path, &meta, 0..meta.size)?
    };
    String::from_utf8(bytes.to_vec()).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{} is not UTF-8: {e}", path.display()),
        )
    })
}

fn chunk_size() -> u64 {
    std::env::var(CHUNK_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n: &u64| n >= 1024)
        .unwrap_or(DEFAULT_CHUNK)
}

/// A shard's bytes: a local file, a cached copy of an object, or the object itself.
pub enum Input {
    Local(BufReader<File>),
    Remote(Box<Reader>),
}

/// How a shard will be read, which sets how it is fetched.
#[derive(Clone, Copy)]
enum Access {
    /// Start to end: 8 MiB chunks, two ahead.
    Stream,
    /// A walk that skips most bytes: `SPARSE_CHUNK` chunks, none ahead.
    Sparse,
    /// One record of known length at a known offset: exactly its bytes.
    Range(u64),
}

impl Input {
    /// Opens the shard at `path` and gives its length: a local file (regular files only), a
    /// copy in the cache (fetched whole first when a cache is set), or a streaming reader
    /// over the object.
    pub fn open(path: &Path) -> io::Result<(Input, u64)> {
        Self::open_with(path, Access::Stream)
    }

    /// [`Input::open`] for reads that skip most of the object (planning past frames): small
    /// chunks, and no copy fetched for the cache, since the walk needs little of it.
    pub fn open_sparse(path: &Path) -> io::Result<(Input, u64)> {
        Self::open_with(path, Access::Sparse)
    }

    /// [`Input::open`] for one record: `len` bytes from where the caller seeks to, fetched
    /// in one ranged read (a build reads each planned record this way).
    pub fn open_range(path: &Path, len: u64) -> io::Result<(Input, u64)> {
        Self::open_with(path, Access::Range(len.max(1)))
    }

    fn open_with(path: &Path, access: Access) -> io::Result<(Input, u64)> {
        let buffer = match access {
            Access::Stream => 1 << 20,
            _ => SPARSE_CHUNK as usize,
        };
        let local = |f: File| Input::Local(BufReader::with_capacity(buffer, f));
        let Some(url) = url_of(path) else {
            let file = open_regular(path)?;
            let len = file.metadata()?.len();
            return Ok((local(file), len));
        };
        let meta = shard_meta(path)?;
        if let Some(c) = cache_file(url, &meta) {
            if let Some(dir) = c.parent() {
                sweep_once(dir);
            }
            let copy = || open_verified(&c, url, &meta);
            if let Some(f) = copy() {
                return Ok((local(f), meta.size));
            }
            if !matches!(access, Access::Sparse) {
                fetch_to_cache(url, &meta, &c)?;
                if let Some(f) = copy() {
                    return Ok((local(f), meta.size));
                }
            }
        }
        let mut reader = Reader::new(url, meta.clone())?;
        // Reads that jump: chunks the size of what is read next, nothing fetched ahead.
        let jumps = match access {
            Access::Stream => None,
            Access::Sparse => Some(SPARSE_CHUNK),
            Access::Range(len) => Some(len),
        };
        if let Some(chunk) = jumps {
            reader.chunk = chunk;
            reader.max_ahead = 0;
        }
        Ok((Input::Remote(Box::new(reader)), meta.size))
    }

    /// Moves `by` bytes from the current position, keeping a local file's buffer when the
    /// target is inside it (a walk past small fields would otherwise refill it each time).
    pub fn seek_relative(&mut self, by: i64) -> io::Result<()> {
        match self {
            Input::Local(r) => r.seek_relative(by),
            Input::Remote(r) => r.seek(SeekFrom::Current(by)).map(|_| ()),
        }
    }
}

impl Read for Input {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Input::Local(r) => r.read(buf),
            Input::Remote(r) => r.read(buf),
        }
    }
}

impl Seek for Input {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        match self {
            Input::Local(r) => r.seek(to),
            Input::Remote(r) => r.seek(to),
        }
    }
}

/// Size and ETag of a shard, asked once per process: a build opens each shard once per
/// record it reads, and every read is pinned to this ETag, so a replaced object fails.
fn shard_meta(path: &Path) -> io::Result<Meta> {
    static METAS: OnceLock<Mutex<HashMap<PathBuf, Meta>>> = OnceLock::new();
    let metas = METAS.get_or_init(Default::default);
    if let Some(m) = metas.lock().unwrap_or_else(|e| e.into_inner()).get(path) {
        return Ok(m.clone());
    }
    let m = head(path)?;
    if let Some(limit) = size_limit(path) {
        if m.size > limit.bytes {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: the server says it is {} bytes, but {} allows at most {} for this shard ({}): refusing to read it",
                    path.display(),
                    m.size,
                    limit.source,
                    limit.bytes,
                    limit.why
                ),
            ));
        }
    }
    metas
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(path.to_path_buf(), m.clone());
    Ok(m)
}

/// The most bytes a shard may have by what its dataset publishes, and where that comes from.
#[derive(Debug, Clone)]
pub struct SizeLimit {
    pub bytes: u64,
    /// The file that publishes it (`…/dataset_info.json`).
    pub source: String,
    /// How it follows from what is published.
    pub why: String,
}

fn size_limits() -> &'static Mutex<HashMap<PathBuf, SizeLimit>> {
    static LIMITS: OnceLock<Mutex<HashMap<PathBuf, SizeLimit>>> = OnceLock::new();
    LIMITS.get_or_init(Default::default)
}

/// Records the most bytes the shard at `path` may have (what the metadata that names it
/// publishes): a server saying more fails that shard before any body is read, so a lying
/// or endless server cannot fill the cache or the memory of a read.
pub fn limit_size(path: &Path, limit: SizeLimit) {
    size_limits()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(path.to_path_buf(), limit);
}

fn size_limit(path: &Path) -> Option<SizeLimit> {
    size_limits()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(path)
        .cloned()
}

type Pending = tokio::task::JoinHandle<io::Result<Bytes>>;

/// Reader over one object: chunks are fetched on the runtime, `max_ahead` in advance when
/// read in order, so the decode of one record overlaps the download of the next. A chunk
/// starts where the read is (after a seek, there), so a record read at its offset fetches
/// from its first byte.
pub struct Reader {
    url: String,
    target: Target,
    meta: Meta,
    chunk: u64,
    pos: u64,
    /// The chunk being read from: its start offset and bytes.
    current: Option<(u64, Bytes)>,
    ahead: VecDeque<(u64, Pending)>,
    /// Chunks read in order since the last jump: read-ahead starts with the second, so
    /// reading one record at an offset (a plan's pointer) fetches only what it needs.
    streak: usize,
    /// Most chunks fetched ahead: `AHEAD`, or none for a sparse or one-record read.
    max_ahead: usize,
}

impl Reader {
    pub(super) fn new(url: &str, meta: Meta) -> io::Result<Reader> {
        Ok(Reader {
            url: url.to_string(),
            target: target(url)?,
            meta,
            chunk: chunk_size(),
            pos: 0,
            current: None,
            ahead: VecDeque::new(),
            streak: 0,
            max_ahead: AHEAD,
        })
    }

    fn spawn(&self, start: u64) -> io::Result<Pending> {
        let end = (start + self.chunk).min(self.meta.size);
        Ok(runtime()?.spawn(fetch_async(
            self.url.clone(),
            self.target.store.clone(),
            self.target.key.clone(),
            self.meta.etag.clone(),
            start..end,
        )))
    }

    /// Makes `current` the chunk starting at `pos`, keeping `max_ahead` chunks in flight
    /// after it.
    fn fill(&mut self) -> io::Result<()> {
        let start = self.pos;
        let follows = self
            .current
            .as_ref()
            .is_some_and(|(s, b)| s + b.len() as u64 == start);
        self.streak = if follows { self.streak + 1 } else { 0 };
        if self.ahead.front().is_some_and(|(s, _)| *s != start) {
            // A seek away from the stream: what was fetched ahead is for elsewhere.
            for (_, h) in self.ahead.drain(..) {
                h.abort();
            }
        }
        if self.ahead.is_empty() {
            self.ahead.push_back((start, self.spawn(start)?));
        }
        while self.ahead.len() <= self.streak.min(self.max_ahead) {
            let next = self.ahead.back().map_or(start, |(s, _)| s + self.chunk);
            if next >= self.meta.size {
                break;
            }
            let h = self.spawn(next)?;
            self.ahead.push_back((next, h));
        }
        let Some((s, h)) = self.ahead.pop_front() else {
            return Err(io::Error::other("read-ahead queue is empty"));
        };
        let bytes = runtime()?
            .block_on(h)
            .map_err(|e| io::Error::other(format!("read of {} was cancelled: {e}", self.url)))??;
        self.current = Some((s, bytes));
        Ok(())
    }
}

impl Drop for Reader {
    fn drop(&mut self) {
        for (_, h) in self.ahead.drain(..) {
            h.abort();
        }
    }
}

impl Read for Reader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if buf.is_empty() || self.pos >= self.meta.size {
            return Ok(0);
        }
        let inside = |c: &(u64, Bytes)| self.pos >= c.0 && self.pos < c.0 + c.1.len() as u64;
        if !self.current.as_ref().is_some_and(inside) {
            self.fill()?;
        }
        let Some((s, bytes)) = &self.current else {
            return Ok(0);
        };
        let at = (self.pos - s) as usize;
        let n = buf.len().min(bytes.len() - at);
        buf[..n].copy_from_slice(&bytes[at..at + n]);
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for Reader {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let pos = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => self.meta.size.checked_add_signed(d),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        self.pos = pos.ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                "seek before the start of the object",
            )
        })?;
        Ok(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remote_paths_keep_their_url() {
        let p = normalize("s3://oxe-test/bridge/0.1.0/").unwrap();
        assert!(is_remote(&p));
        assert_eq!(
            p.join("dataset_info.json").to_str(),
            Some("s3://oxe-test/bridge/0.1.0/dataset_info.json")
        );
        assert_eq!(
            p.join("x.tfrecord-00000-of-00001").file_name().unwrap(),
            "x.tfrecord-00000-of-00001"
        );
        assert!(normalize("data/bridge").is_none());
        assert!(!is_remote(Path::new("/data/gs://x")));
    }
}
