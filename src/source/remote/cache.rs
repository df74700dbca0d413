//! The local cache of remote objects (`OPENX_SOUND_CACHE`): one whole copy per URL and
//! ETag, each with a record of what it is (URL, ETag, size, sha256) written beside it after
//! the copy, and verified before a copy is first used in a process. A copy without its
//! record, or whose bytes do not hash to it, is fetched again: a same-size file planted or
//! damaged in the cache is never read as the object.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use sha2::{Digest, Sha256};

use super::{Meta, Reader, CACHE_ENV};

/// Where a finished copy of the object would sit in the cache: one file per URL and ETag.
pub(super) fn cache_file(url: &str, meta: &Meta) -> Option<PathBuf> {
    let dir = std::env::var_os(CACHE_ENV).filter(|d| !d.is_empty())?;
    cache_file_in(Path::new(&dir), url, meta)
}

pub(super) fn cache_file_in(dir: &Path, url: &str, meta: &Meta) -> Option<PathBuf> {
    let etag = meta.etag.as_deref()?;
    let h = |s: &str| hex::encode(&Sha256::digest(s.as_bytes())[..8]);
    let name = url.rsplit('/').next().unwrap_or("object");
    let name: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || ".-_".contains(c) {
                c
            } else {
                '_'
            }
        })
        .take(80)
        .collect();
    Some(dir.join(format!("{}-{}-{name}", h(url), h(etag))))
}

/// The record beside a copy: `<copy>.sha256.json`.
fn record_of(copy: &Path) -> PathBuf {
    let mut name = copy.file_name().unwrap_or_default().to_os_string();
    name.push(".sha256.json");
    copy.with_file_name(name)
}

#[derive(serde::Serialize, serde::Deserialize, PartialEq, Eq)]
struct Record {
    url: String,
    etag: String,
    size: u64,
    sha256: String,
}

/// Removes, once per process, the partial copies that killed processes left in the cache
/// (an [`AtomicFile`](crate::atomic::AtomicFile) temp name whose pid is gone); a live
/// writer's are its own to finish. It runs before this process starts any copy.
pub(super) fn sweep_once(dir: &Path) {
    static SWEPT: OnceLock<()> = OnceLock::new();
    SWEPT.get_or_init(|| {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.')
                && name.ends_with(".partial")
                && !crate::atomic::writer_alive(&name)
            {
                let _ = std::fs::remove_file(e.path());
            }
        }
    });
}

/// The copy at `copy` opened, when it is the object: its record names this URL, ETag and
/// size, and (once per process and copy) its bytes hash to the record's sha256. A copy
/// that fails is removed with its record, so the caller fetches it again.
pub(super) fn open_verified(copy: &Path, url: &str, meta: &Meta) -> Option<File> {
    let file = File::open(copy).ok()?;
    if !file.metadata().is_ok_and(|m| m.len() == meta.size) {
        return reject(copy, "its size is not the object's");
    }
    if verified()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .contains(copy)
    {
        return Some(file);
    }
    let Some(record) = std::fs::read(record_of(copy))
        .ok()
        .and_then(|b| serde_json::from_slice::<Record>(&b).ok())
    else {
        return reject(copy, "it has no record of what it is");
    };
    let expected = Record {
        url: url.to_string(),
        etag: meta.etag.clone().unwrap_or_default(),
        size: meta.size,
        sha256: record.sha256.clone(),
    };
    if record != expected {
        return reject(copy, "its record names another object or version");
    }
    match sha256_of(&file) {
        Ok(h) if h == record.sha256 => {}
        _ => return reject(copy, "its bytes do not hash to its record's sha256"),
    }
    verified()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(copy.to_path_buf());
    File::open(copy).ok()
}

/// Copies this process has verified (or written) and may read without hashing again.
fn verified() -> &'static Mutex<HashSet<PathBuf>> {
    static VERIFIED: OnceLock<Mutex<HashSet<PathBuf>>> = OnceLock::new();
    VERIFIED.get_or_init(Default::default)
}

fn reject(copy: &Path, why: &str) -> Option<File> {
    eprintln!(
        "warning: the cached copy {} is not used ({why}); fetching the object again",
        copy.display()
    );
    let _ = std::fs::remove_file(copy);
    let _ = std::fs::remove_file(record_of(copy));
    None
}

fn sha256_of(file: &File) -> io::Result<String> {
    crate::digest::sha256_reader(file).map(|(sha, _)| sha)
}

/// A writer that hashes what passes through it.
struct Hashing<W> {
    inner: W,
    hash: Sha256,
}

impl<W: Write> Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hash.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Downloads the whole object into the cache as `dest`, written atomically
/// ([`AtomicFile`](crate::atomic::AtomicFile)) and then its record, so a copy is whole and
/// recorded, or not used. Threads of one process fetch an object once; another process
/// fetching it too renames an identical copy.
pub(super) fn fetch_to_cache(url: &str, meta: &Meta, dest: &Path) -> io::Result<()> {
    static LOCKS: OnceLock<Mutex<HashMap<PathBuf, Arc<Mutex<()>>>>> = OnceLock::new();
    let lock = LOCKS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .entry(dest.to_path_buf())
        .or_default()
        .clone();
    let _held = lock.lock().unwrap_or_else(|e| e.into_inner());
    if open_verified(dest, url, meta).is_some() {
        return Ok(());
    }
    if let Some(dir) = dest.parent() {
        std::fs::create_dir_all(dir)?;
    }
    // A copy is checked record by record (framing and CRCs) before it is kept: a transfer
    // spoiled on the way would otherwise be recorded as the object and skip its episodes on
    // every run. One spoiled fetch is fetched again; two mean the object itself is damaged,
    // and its copy is kept as served (the reader then skips and reports that episode).
    let mut attempt = 0;
    let out = loop {
        attempt += 1;
        let mut out = Hashing {
            inner: crate::atomic::AtomicFile::create(dest)?,
            hash: Sha256::new(),
        };
        let mut reader = Reader::new(url, meta.clone())?;
        let copied = io::copy(&mut reader, &mut out)?;
        if copied != meta.size {
            // Dropped uncommitted: the temp file goes with it.
            return Err(io::Error::other(format!(
                "{url}: {copied} of {} bytes arrived",
                meta.size
            )));
        }
        out.inner.flush()?;
        match first_bad_record(out.inner.temp_path(), meta.size)? {
            Some(bad) if attempt == 1 => {
                eprintln!(
                    "warning: {url}: the fetched copy fails its check ({bad}); fetching it again"
                );
            }
            Some(bad) => {
                eprintln!(
                    "warning: {url}: two fetches fail the same check ({bad}): the object itself is damaged; its episode is skipped and reported"
                );
                break out;
            }
            None => break out,
        }
    };
    let record = Record {
        url: url.to_string(),
        etag: meta.etag.clone().unwrap_or_default(),
        size: meta.size,
        sha256: hex::encode(out.hash.finalize()),
    };
    out.inner.commit()?;
    let mut r = crate::atomic::AtomicFile::create(&record_of(dest))?;
    r.write_all(&serde_json::to_vec(&record).map_err(io::Error::other)?)?;
    r.commit()?;
    verified()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(dest.to_path_buf());
    Ok(())
}

/// The first record of the TFRecord file at `path` whose framing or CRC fails, described.
fn first_bad_record(path: &Path, len: u64) -> io::Result<Option<String>> {
    use crate::source::tfrecord::{Item, RecordReader};
    let file = io::BufReader::with_capacity(1 << 20, File::open(path)?);
    let mut r = RecordReader::new(file, len, path.to_path_buf());
    while let Some(item) = r.next_item()? {
        if let Item::Bad { index, error, .. } = item {
            return Ok(Some(format!("record {index}: {error}")));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cache_names_depend_on_url_and_etag() {
        let m = |e: &str| Meta {
            size: 1,
            etag: Some(e.into()),
        };
        let a = cache_file_in(Path::new("/c"), "s3://b/x/f", &m("1")).unwrap();
        assert_ne!(
            a,
            cache_file_in(Path::new("/c"), "s3://b/x/f", &m("2")).unwrap()
        );
        assert_ne!(
            a,
            cache_file_in(Path::new("/c"), "s3://b/y/f", &m("1")).unwrap()
        );
        assert!(a.to_string_lossy().ends_with("-f"));
        assert!(cache_file_in(
            Path::new("/c"),
            "s3://b/x/f",
            &Meta {
                size: 1,
                etag: None
            }
        )
        .is_none());
    }
}
