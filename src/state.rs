//! What the tool keeps about this machine between runs, outside any dataset: pack
//! calibrations and the sha256 of large model files already checked (so a process does not
//! hash 6 GB of weights again when nothing changed). `$OPENX_SOUND_STATE_DIR`, else
//! `$XDG_CACHE_HOME/openx-sound`, else `~/.cache/openx-sound`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The state folder, if one can be named.
pub fn dir() -> Option<PathBuf> {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    var("OPENX_SOUND_STATE_DIR")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("openx-sound")))
        .or_else(|| var("HOME").map(|h| h.join(".cache/openx-sound")))
}

/// What identifies one state of a file: any write changes its size, mtime or ctime (ctime
/// cannot be set back from user space), and a replaced file has another inode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Stamp {
    path: String,
    dev: u64,
    ino: u64,
    size: u64,
    mtime_ns: i128,
    ctime_ns: i128,
}

fn stamp(path: &Path) -> Option<Stamp> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(path).ok()?;
    let canon = std::fs::canonicalize(path).ok()?;
    Some(Stamp {
        path: canon.to_string_lossy().into_owned(),
        dev: m.dev(),
        ino: m.ino(),
        size: m.len(),
        mtime_ns: m.mtime() as i128 * 1_000_000_000 + m.mtime_nsec() as i128,
        ctime_ns: m.ctime() as i128 * 1_000_000_000 + m.ctime_nsec() as i128,
    })
}

/// A file's checked digest and what else was read from it, for one state of the file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Checked {
    pub sha256: String,
    /// The external-data files a graph names (empty for other files).
    pub external: Vec<String>,
}

#[derive(Serialize, Deserialize)]
struct Record {
    stamp: Stamp,
    checked: Checked,
}

fn record_path(state: &Path, path: &Path) -> Option<PathBuf> {
    let canon = std::fs::canonicalize(path).ok()?;
    let key = hex::encode(
        &<sha2::Sha256 as sha2::Digest>::digest(canon.as_os_str().as_encoded_bytes())[..16],
    );
    Some(state.join("checked").join(format!("{key}.json")))
}

/// What an earlier process found in `path`, if the file is still in the state it found.
pub fn checked(path: &Path) -> Option<Checked> {
    checked_in(&dir()?, path)
}

fn checked_in(state: &Path, path: &Path) -> Option<Checked> {
    let rec = record_path(state, path)?;
    let bytes = crate::paths::read_bounded(&rec, 1 << 20).ok()?;
    let r: Record = serde_json::from_slice(&bytes).ok()?;
    (Some(&r.stamp) == stamp(path).as_ref()).then_some(r.checked)
}

/// Records what was found in `path` now (best effort: no state folder, no record). The file
/// is stamped before and after: one that changed while it was read is not recorded.
fn remember_in(state: &Path, path: &Path, before: &Stamp, checked: &Checked) {
    let (Some(rec), Some(after)) = (record_path(state, path), stamp(path)) else {
        return;
    };
    if before != &after {
        return;
    }
    let Some(dir) = rec.parent() else { return };
    if std::fs::create_dir_all(dir).is_err() {
        return;
    }
    if let Ok(bytes) = serde_json::to_vec(&Record {
        stamp: after,
        checked: checked.clone(),
    }) {
        let _ = crate::atomic::write(&rec, &bytes);
    }
}

/// The file's stamp now (taken before it is read, for [`remember`]).
pub fn stamp_of(path: &Path) -> Option<StampHandle> {
    stamp(path).map(StampHandle)
}

/// A file's state as it was before a read.
pub struct StampHandle(Stamp);

impl StampHandle {
    pub fn remember(&self, path: &Path, checked: &Checked) {
        if let Some(state) = dir() {
            remember_in(&state, path, &self.0, checked);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_is_trusted_only_in_the_state_it_was_checked_in() {
        let tmp = tempfile::tempdir().unwrap();
        let state = tmp.path().join("state");
        let f = tmp.path().join("weights.bin");
        std::fs::write(&f, b"aaaa").unwrap();
        let c = Checked {
            sha256: "x".into(),
            external: vec![],
        };
        let remember = |f: &Path| remember_in(&state, f, &stamp(f).unwrap(), &c);
        assert_eq!(checked_in(&state, &f), None);
        remember(&f);
        assert_eq!(checked_in(&state, &f), Some(c.clone()));
        // Same size, other bytes: the write changes mtime and ctime.
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&f, b"bbbb").unwrap();
        assert_eq!(checked_in(&state, &f), None);
        // Replaced by rename: another inode.
        remember(&f);
        assert!(checked_in(&state, &f).is_some());
        let g = tmp.path().join("g");
        std::fs::write(&g, b"bbbb").unwrap();
        std::fs::rename(&g, &f).unwrap();
        assert_eq!(checked_in(&state, &f), None);
    }
}
