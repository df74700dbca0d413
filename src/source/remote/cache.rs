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
    /// HMAC-SHA256 of the fields above under this cache's key ([`cache_key`]): whoever can
    /// write into the cache but not read the key cannot make a copy pass as the object.
    #[serde(default)]
    mac: String,
}

/// A record is a few hundred bytes; anything larger is not one.
const MAX_RECORD_BYTES: u64 = 64 << 10;

/// The key file in a cache folder: 32 random bytes, readable by its owner only.
const KEY_FILE: &str = ".openx-sound-cache.key";

/// This cache's key: made on first use; `None` (no record is trusted, every copy is fetched
/// again) when it is not a regular file of 32 bytes that this user owns and only this user
/// can read or write.
fn cache_key(dir: &Path) -> Option<Vec<u8>> {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    let path = dir.join(KEY_FILE);
    if std::fs::symlink_metadata(&path).is_err() {
        let mut key = [0u8; 32];
        File::open("/dev/urandom")
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut key))
            .ok()?;
        // Created exclusively: of two processes racing, the second reads the first's key.
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&path)
        {
            f.write_all(&key).ok()?;
            f.sync_all().ok()?;
        }
    }
    let meta = std::fs::symlink_metadata(&path).ok()?;
    let own = meta.file_type().is_file()
        && meta.len() == 32
        && meta.uid() == unsafe { libc::geteuid() }
        && meta.mode() & 0o077 == 0;
    if !own {
        static SAID: OnceLock<()> = OnceLock::new();
        SAID.get_or_init(|| {
            eprintln!(
                "warning: {} is not a 32-byte key only you can read and write: no cached copy is trusted, every object is fetched again",
                path.display()
            );
        });
        return None;
    }
    std::fs::read(&path).ok().filter(|k| k.len() == 32)
}

/// The record of a copy of the object at `url` whose bytes hash to `sha256`, keyed by `key`.
pub fn record_for(url: &str, meta: &Meta, sha256: &str, key: &[u8]) -> Vec<u8> {
    let mut record = Record {
        url: url.to_string(),
        etag: meta.etag.clone().unwrap_or_default(),
        size: meta.size,
        sha256: sha256.to_string(),
        mac: String::new(),
    };
    record.mac = mac_of(key, &record);
    serde_json::to_vec(&record).unwrap_or_default()
}

/// The sha256 a copy must hash to, when the record `bytes` is one this cache (holding `key`)
/// wrote for this URL and version; `None` for anything else, malformed records included.
pub fn record_accepts(bytes: &[u8], url: &str, meta: &Meta, key: &[u8]) -> Option<String> {
    let record: Record = serde_json::from_slice(bytes).ok()?;
    let mut expected = Record {
        url: url.to_string(),
        etag: meta.etag.clone().unwrap_or_default(),
        size: meta.size,
        sha256: record.sha256.clone(),
        mac: String::new(),
    };
    expected.mac = mac_of(key, &expected);
    (record == expected).then_some(record.sha256)
}

/// The record's MAC under `key`.
fn mac_of(key: &[u8], r: &Record) -> String {
    use hmac::{KeyInit, Mac};
    let Ok(mut m) = hmac::Hmac::<Sha256>::new_from_slice(key) else {
        return String::new();
    };
    for field in [r.url.as_bytes(), r.etag.as_bytes(), r.sha256.as_bytes()] {
        m.update(&(field.len() as u64).to_le_bytes());
        m.update(field);
    }
    m.update(&r.size.to_le_bytes());
    hex::encode(m.finalize().into_bytes())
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
    // A regular file of the object's size, opened without waiting (a FIFO planted at a
    // copy's name would hang the build).
    let file = match crate::paths::open_bounded(copy, meta.size) {
        Ok((f, len)) if len == meta.size => f,
        Ok(_) => return reject(copy, "its size is not the object's"),
        Err(e) if e.kind() == io::ErrorKind::NotFound => return None,
        Err(e) => return reject(copy, &e.to_string()),
    };
    if verified()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .contains(copy)
    {
        return Some(file);
    }
    let Ok(bytes) = crate::paths::read_bounded(&record_of(copy), MAX_RECORD_BYTES) else {
        return reject(copy, "it has no record of what it is");
    };
    let Some(key) = copy.parent().and_then(cache_key) else {
        return reject(copy, "the cache has no key to check its record with");
    };
    let Some(sha256) = record_accepts(&bytes, url, meta, &key) else {
        return reject(
            copy,
            "its record is unreadable, names another object or version, or was not written by this cache",
        );
    };
    match sha256_of(&file) {
        Ok(h) if h == sha256 => {}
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
    let sha256 = hex::encode(out.hash.finalize());
    // Without a key no record is trusted: one is still written, and the copy fetched again.
    let key = dest.parent().and_then(cache_key).unwrap_or_default();
    out.inner.commit()?;
    let mut r = crate::atomic::AtomicFile::create(&record_of(dest))?;
    r.write_all(&record_for(url, meta, &sha256, &key))?;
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
