//! One request to a store and what it may take: a HEAD, or a ranged GET whose body must be
//! exactly the bytes asked, must keep arriving, and is retried a bounded number of times.

use std::io;
use std::ops::Range;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use bytes::{Bytes, BytesMut};
use futures_util::StreamExt as _;
use object_store::{GetOptions, GetRange, ObjectStore, ObjectStoreExt as _};

use super::store::{io_error, refused_redirect, runtime, target};
use super::{url_of, Meta};

/// Environment variable setting the stall window in seconds (default 20): a read that
/// receives less than `MIN_RATE` bytes a second over a window is abandoned.
pub const STALL_ENV: &str = "OPENX_SOUND_REMOTE_STALL_SECS";
const DEFAULT_STALL_SECS: u64 = 20;
/// Bytes a second below which a read counts as stalled: a link this slow would take days
/// over one OXE dataset, so waiting on it only hides the fault.
const MIN_RATE: u64 = 1024;
/// Attempts per ranged read on top of the store's own retries, for what those do not cover
/// (a body that ends short, a connection dropped mid-body).
const ATTEMPTS: u32 = 5;
/// Attempts of a read that stalled: a stalled server rarely recovers within seconds, and
/// each attempt costs a whole window.
const STALL_ATTEMPTS: u32 = 2;

/// Size and ETag of the object at `path`.
pub fn head(path: &Path) -> io::Result<Meta> {
    let url = url_of(path).ok_or_else(|| io::Error::other("not a remote path"))?;
    let t = target(url)?;
    let window = stall_window();
    let meta = runtime()?
        .block_on(async { tokio::time::timeout(window, t.store.head(&t.key)).await })
        .map_err(|_| {
            io::Error::new(
                io::ErrorKind::TimedOut,
                format!("cannot stat {url}: no answer in {} s", window.as_secs()),
            )
        })?
        .map_err(|e| match refused_redirect(&e) {
            Some(why) => io::Error::new(
                io::ErrorKind::PermissionDenied,
                format!("cannot stat {url}: {why}"),
            ),
            None => io_error(url, "cannot stat", e),
        })?;
    Ok(Meta {
        size: meta.size,
        etag: meta.e_tag,
    })
}

/// Whether an object exists at `path` (any other failure is reported as an error).
pub fn exists(path: &Path) -> io::Result<bool> {
    match head(path) {
        Ok(_) => Ok(true),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e),
    }
}

/// Reads `range` of the object, checking the ETag and that every byte came: a short body or
/// a dropped connection is retried with backoff, then reported with the range.
pub fn read_range(path: &Path, meta: &Meta, range: Range<u64>) -> io::Result<Bytes> {
    let url = url_of(path).ok_or_else(|| io::Error::other("not a remote path"))?;
    let t = target(url)?;
    runtime()?.block_on(fetch_async(
        url.to_string(),
        t.store,
        t.key,
        meta.etag.clone(),
        range,
    ))
}

/// Bytes asked of stores by this process (every ranged read, retries not counted again):
/// what planning reports it downloaded.
static FETCHED: AtomicU64 = AtomicU64::new(0);

/// Bytes this process has read from object stores so far.
pub fn bytes_fetched() -> u64 {
    FETCHED.load(Ordering::Relaxed)
}

/// Longest stall window accepted: an hour without 1 KB/s is no link worth waiting on, and a
/// larger value would overflow the runtime's timer.
const MAX_STALL_SECS: u64 = 3600;

fn stall_window() -> Duration {
    let value = std::env::var(STALL_ENV).ok();
    let secs = match value.as_deref().map(str::parse::<u64>) {
        None => DEFAULT_STALL_SECS,
        Some(Ok(s)) if (1..=MAX_STALL_SECS).contains(&s) => s,
        Some(_) => {
            static SAID: AtomicBool = AtomicBool::new(false);
            if !SAID.swap(true, Ordering::Relaxed) {
                eprintln!(
                    "warning: {STALL_ENV}={:?} is not a number of seconds from 1 to {MAX_STALL_SECS}; using {DEFAULT_STALL_SECS}",
                    value.unwrap_or_default()
                );
            }
            DEFAULT_STALL_SECS
        }
    };
    Duration::from_secs(secs)
}

/// How often a read that is still going says how far it got: a slow link shows as progress,
/// not as a build that does nothing.
const PROGRESS_EVERY: Duration = Duration::from_secs(30);

/// How one attempt at a ranged read failed.
enum Failed {
    /// Worth another attempt (a short body, a dropped connection, a 5xx).
    Again(String),
    /// Too slow to be worth more than one more attempt.
    Stalled(String),
    /// No attempt will do better (missing, replaced, more bytes than asked, a redirect).
    Final(io::Error),
}

pub(super) async fn fetch_async(
    url: String,
    store: Arc<dyn ObjectStore>,
    key: object_store::path::Path,
    etag: Option<String>,
    range: Range<u64>,
) -> io::Result<Bytes> {
    let want = range.end - range.start;
    FETCHED.fetch_add(want, Ordering::Relaxed);
    let what = || format!("bytes {}..{} of {url}", range.start, range.end);
    let mut last = String::new();
    let (mut stalls, mut failures) = (0, 0);
    // Bytes already received survive a failed attempt: the next one asks for the rest, so a
    // slow but steady link finishes instead of starting over at byte 0 each time.
    let mut got = BytesMut::with_capacity(want.min(64 << 20) as usize);
    let started = tokio::time::Instant::now();
    while failures < ATTEMPTS {
        if failures > 0 {
            tokio::time::sleep(Duration::from_millis(100 << failures)).await;
        }
        let from = range.start + got.len() as u64;
        let opts = GetOptions {
            if_match: etag.clone(),
            range: Some(GetRange::Bounded(from..range.end)),
            ..Default::default()
        };
        let before = got.len();
        let progress = Progress {
            what: &what,
            want,
            started,
        };
        match attempt_once(&*store, &key, opts, &mut got, &progress).await {
            Ok(()) => return Ok(got.freeze()),
            Err(Failed::Final(e)) => {
                return Err(io::Error::new(
                    e.kind(),
                    format!("cannot read {}: {e}", what()),
                ))
            }
            Err(Failed::Again(m)) => last = m,
            Err(Failed::Stalled(m)) => {
                stalls += 1;
                note_first_stall(&what(), &m);
                last = m;
                if stalls >= STALL_ATTEMPTS {
                    return Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!(
                            "cannot read {} after {stalls} stalled attempts: {last}",
                            what()
                        ),
                    ));
                }
            }
        }
        // An attempt that moved the read on is not a failure of the link.
        if got.len() == before {
            failures += 1;
        }
    }
    Err(io::Error::other(format!(
        "cannot read {} after {ATTEMPTS} attempts: {last}",
        what()
    )))
}

/// What a long read says of itself every [`PROGRESS_EVERY`].
struct Progress<'a> {
    what: &'a (dyn Fn() -> String + Sync),
    want: u64,
    started: tokio::time::Instant,
}

impl Progress<'_> {
    fn say(&self, got: usize) {
        let secs = self.started.elapsed().as_secs_f64().max(1e-3);
        eprintln!(
            "reading {}: {:.1} of {:.1} MiB after {:.0} s ({:.1} KB/s)",
            (self.what)(),
            got as f64 / (1 << 20) as f64,
            self.want as f64 / (1 << 20) as f64,
            secs,
            got as f64 / secs / 1000.0
        );
    }
}

/// Says on stderr, once per process and even when quiet, that a read stalled: otherwise a
/// dripping server shows as a build that does nothing.
fn note_first_stall(what: &str, why: &str) {
    static SAID: AtomicBool = AtomicBool::new(false);
    if !SAID.swap(true, Ordering::Relaxed) {
        eprintln!(
            "warning: reading {what} stalled ({why}); trying once more, then failing its shard"
        );
    }
}

/// One ranged GET, its body streamed: it may not exceed `want` bytes (a server ignoring the
/// range, or one that never ends), and must bring `MIN_RATE` bytes a second over each
/// stall window, headers included.
async fn attempt_once(
    store: &dyn ObjectStore,
    key: &object_store::path::Path,
    opts: GetOptions,
    got: &mut BytesMut,
    progress: &Progress<'_>,
) -> Result<(), Failed> {
    let want = progress.want;
    let window = stall_window();
    let classify = |e: object_store::Error| match e {
        object_store::Error::NotFound { .. } => {
            Failed::Final(io::Error::new(io::ErrorKind::NotFound, e.to_string()))
        }
        object_store::Error::Precondition { .. } => {
            Failed::Final(io::Error::new(io::ErrorKind::InvalidData, e.to_string()))
        }
        e => match refused_redirect(&e) {
            Some(why) => Failed::Final(io::Error::new(io::ErrorKind::PermissionDenied, why)),
            None => Failed::Again(e.to_string()),
        },
    };
    let answer = match tokio::time::timeout(window, store.get_opts(key, opts)).await {
        Err(_) => {
            return Err(Failed::Stalled(format!(
                "no answer in {} s",
                window.as_secs()
            )))
        }
        Ok(r) => r.map_err(classify)?,
    };
    let mut body = answer.into_stream();
    let mut since = tokio::time::Instant::now();
    let mut in_window = 0u64;
    let mut said = tokio::time::Instant::now();
    loop {
        if said.elapsed() >= PROGRESS_EVERY {
            progress.say(got.len());
            said = tokio::time::Instant::now();
        }
        let deadline = since + window;
        let next = tokio::time::timeout_at(deadline, body.next()).await;
        let now = tokio::time::Instant::now();
        if now >= deadline {
            let floor = MIN_RATE * window.as_secs();
            if in_window < floor {
                return Err(Failed::Stalled(format!(
                    "{in_window} bytes in {} s, below {MIN_RATE} bytes a second",
                    window.as_secs()
                )));
            }
            since = now;
            in_window = 0;
        }
        let piece = match next {
            Err(_) => continue,
            Ok(None) => break,
            Ok(Some(p)) => p.map_err(classify)?,
        };
        in_window += piece.len() as u64;
        if (got.len() + piece.len()) as u64 > want {
            return Err(Failed::Final(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "the server sent more than the {want} bytes asked (it ignored the range, or its body does not end)"
                ),
            )));
        }
        got.extend_from_slice(&piece);
    }
    if got.len() as u64 == want {
        Ok(())
    } else {
        Err(Failed::Again(format!(
            "{} of {want} bytes arrived",
            got.len()
        )))
    }
}
