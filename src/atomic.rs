//! Atomic file output: write to a temporary name in the same directory, fsync, rename, fsync the directory.
//!
//! A reader therefore sees either the old file or the complete new one, never a partial one,
//! even after a crash or `kill -9` mid-write.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Temp name for `name`: `.{name}.{unique}.partial`. Unique per process (pid and start
/// time), so workers on other processes or machines sharing a directory never write into
/// each other's temp files.
pub fn partial_name(name: &str) -> String {
    use std::sync::OnceLock;
    static UNIQUE: OnceLock<String> = OnceLock::new();
    let unique = UNIQUE.get_or_init(|| {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        format!("{}-{:x}", std::process::id(), nanos)
    });
    format!(".{name}.{unique}.partial")
}

/// Whether `file_name` is a temp file of `name` written by any process.
pub fn is_partial_of(file_name: &str, name: &str) -> bool {
    file_name.starts_with(&format!(".{name}.")) && file_name.ends_with(".partial")
}

/// Whether the process that named temp file `file_name` (`.{name}.{pid}-{time}.partial`)
/// is still running here: its temp file may be in use, not left by a killed run. A
/// process on another machine sharing the folder cannot be seen, so this says no for it.
pub fn writer_alive(file_name: &str) -> bool {
    let Some(stem) = file_name.strip_suffix(".partial") else {
        return false;
    };
    let Some(unique) = stem.rsplit('.').next() else {
        return false;
    };
    let pid = unique.split('-').next().and_then(|p| p.parse::<u32>().ok());
    pid.is_some_and(|p| p != std::process::id() && Path::new(&format!("/proc/{p}")).exists())
}

/// Removes, in `dir` and every folder below it, the temp files (`.{name}.{unique}.partial`)
/// of writers that are no longer running: a killed run's leftovers, which a rerun would
/// otherwise keep forever. Returns how many were removed.
pub fn sweep_dead_partials(dir: &Path) -> io::Result<usize> {
    let mut removed = 0;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            // Not followed through symlinks: only the tree's own folders are swept.
            let Ok(kind) = e.file_type() else { continue };
            if kind.is_dir() {
                stack.push(e.path());
            } else if kind.is_file()
                && name.starts_with('.')
                && name.ends_with(".partial")
                && !writer_alive(&name)
            {
                std::fs::remove_file(e.path())?;
                removed += 1;
            }
        }
    }
    Ok(removed)
}

/// A file being written; becomes visible under its final name only on [`AtomicFile::commit`].
pub struct AtomicFile {
    tmp: PathBuf,
    dest: PathBuf,
    writer: Option<BufWriter<File>>,
    committed: bool,
    /// Bytes written since the kernel was last asked to start writing back.
    unsynced: u64,
}

/// Dirty bytes after which writeback is started, so the fsync at commit has little left.
const WRITEBACK_BYTES: u64 = 16 << 20;

impl AtomicFile {
    pub fn create(dest: &Path) -> io::Result<AtomicFile> {
        let name = dest.file_name().ok_or_else(|| {
            io::Error::new(io::ErrorKind::InvalidInput, "destination has no file name")
        })?;
        crate::paths::check_parents(dest)?;
        let tmp = dest.with_file_name(partial_name(&name.to_string_lossy()));
        let file = create_temp(&tmp)?;
        Ok(AtomicFile {
            tmp,
            dest: dest.to_path_buf(),
            writer: Some(BufWriter::with_capacity(1 << 20, file)),
            committed: false,
            unsynced: 0,
        })
    }

    /// The temp file's path, for a writer that opens files by name (FFmpeg's muxer, whose
    /// `+faststart` pass reads its own output back): it writes there, then [`commit`]
    /// fsyncs and renames it as for bytes written through this handle.
    ///
    /// [`commit`]: AtomicFile::commit
    pub fn temp_path(&self) -> &Path {
        &self.tmp
    }

    pub fn writer(&mut self) -> &mut BufWriter<File> {
        // Only `commit` takes the writer, and it consumes `self`.
        self.writer.as_mut().expect("writer present until commit")
    }

    /// Flushes, fsyncs and renames into place, then fsyncs the directory so the rename is durable.
    pub fn commit(mut self) -> io::Result<()> {
        let w = self.writer.take().expect("writer present until commit");
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&self.tmp, &self.dest)?;
        self.committed = true;
        if let Some(dir) = self.dest.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            File::open(dir)?.sync_all()?;
        }
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        // Not committed (abandoned, or a flush/fsync/rename failed, e.g. disk full): remove
        // the partial file so it is never mistaken for output and frees its space.
        if !self.committed {
            self.writer = None;
            std::fs::remove_file(&self.tmp).ok();
        }
    }
}

impl std::io::Seek for AtomicFile {
    fn seek(&mut self, pos: std::io::SeekFrom) -> io::Result<u64> {
        self.writer().seek(pos)
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.writer().write(buf)?;
        self.unsynced += n as u64;
        if self.unsynced >= WRITEBACK_BYTES {
            self.unsynced = 0;
            start_writeback(self.writer().get_ref());
        }
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.writer().flush()
    }
}

/// Asks the kernel to start writing the file's dirty pages back, without waiting. A shard's
/// commit fsyncs ~100 MB; left to the end, that was ~40 ms per file of a build's serial tail.
/// Only a hint: errors surface at the fsync in `commit`.
#[cfg(target_os = "linux")]
fn start_writeback(file: &File) {
    use std::os::fd::AsRawFd;
    // SAFETY: a plain syscall on an open descriptor; no memory is passed.
    unsafe {
        libc::sync_file_range(file.as_raw_fd(), 0, 0, libc::SYNC_FILE_RANGE_WRITE);
    }
}

#[cfg(not(target_os = "linux"))]
fn start_writeback(_: &File) {}

/// Creates `dest` with `bytes` only if nothing is there, atomically even on NFS-like
/// filesystems: the bytes go to a temp file, which is hard-linked to `dest` (a link never
/// replaces an existing name). `Ok(false)`: `dest` already existed and is untouched.
pub fn create_new(dest: &Path, bytes: &[u8]) -> io::Result<bool> {
    let name = dest.file_name().ok_or_else(|| {
        io::Error::new(io::ErrorKind::InvalidInput, "destination has no file name")
    })?;
    // Unique per call too: two threads of one process may race for the same `dest`.
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let base = partial_name(&name.to_string_lossy());
    let tmp = dest.with_file_name(base.replace(".partial", &format!("-{call}.partial")));
    crate::paths::check_parents(dest)?;
    let result = (|| {
        let mut f = create_temp(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        match std::fs::hard_link(&tmp, dest) {
            Ok(()) => {
                if let Some(dir) = dest.parent().filter(|d| !d.as_os_str().is_empty()) {
                    File::open(dir)?.sync_all()?;
                }
                Ok(true)
            }
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(false),
            Err(e) => Err(e),
        }
    })();
    std::fs::remove_file(&tmp).ok();
    result
}

/// A temp file created for writing, never through a symlink planted at its name.
fn create_temp(tmp: &Path) -> io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(tmp)
}

/// Writes a whole file atomically.
pub fn write(dest: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = AtomicFile::create(dest)?;
    f.write_all(bytes)?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sweep_removes_dead_writers_temp_files_at_every_depth_and_nothing_else() {
        let tmp = tempfile::tempdir().unwrap();
        let deep = tmp.path().join("videos/chunk-000");
        std::fs::create_dir_all(&deep).unwrap();
        // pid 4294967 is no running process here; our own parent (alive) keeps its file.
        let dead = ".file-000.mp4.4294967-1a.partial";
        let alive = format!(
            ".file-001.mp4.{}-1b.partial",
            std::os::unix::process::parent_id()
        );
        for f in [
            tmp.path().join(dead),
            deep.join(dead),
            deep.join(&alive),
            deep.join("file-000.mp4"),
        ] {
            std::fs::write(f, b"x").unwrap();
        }
        assert_eq!(sweep_dead_partials(tmp.path()).unwrap(), 2);
        let mut left: Vec<String> = std::fs::read_dir(&deep)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, vec![alive, "file-000.mp4".to_string()]);
        assert!(!tmp.path().join(dead).exists());
    }

    #[test]
    fn temp_names_are_per_process_and_recognized() {
        let t = partial_name("steps-00001.parquet");
        assert!(
            t.starts_with(".steps-00001.parquet.") && t.ends_with(".partial"),
            "{t}"
        );
        assert!(t.contains(&std::process::id().to_string()));
        assert!(is_partial_of(&t, "steps-00001.parquet"));
        assert!(!is_partial_of(&t, "steps-00000.parquet"));
        assert!(!is_partial_of("steps-00001.parquet", "steps-00001.parquet"));
    }

    #[test]
    fn create_new_never_replaces() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("build.json");
        assert!(create_new(&dest, b"first").unwrap());
        assert!(!create_new(&dest, b"second").unwrap());
        assert_eq!(std::fs::read(&dest).unwrap(), b"first");
        // No temp file is left either way.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn of_two_racing_creators_exactly_one_wins() {
        for _ in 0..50 {
            let dir = tempfile::tempdir().unwrap();
            let dest = dir.path().join("build.json");
            let wins: usize = std::thread::scope(|s| {
                let a = s.spawn(|| create_new(&dest, b"a").unwrap());
                let b = s.spawn(|| create_new(&dest, b"b").unwrap());
                usize::from(a.join().unwrap()) + usize::from(b.join().unwrap())
            });
            assert_eq!(wins, 1);
        }
    }

    #[test]
    fn uncommitted_file_never_appears() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out.bin");
        {
            let mut f = AtomicFile::create(&dest).unwrap();
            f.write_all(b"half").unwrap();
        }
        assert!(!dest.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        write(&dest, b"whole").unwrap();
        assert_eq!(std::fs::read(&dest).unwrap(), b"whole");
    }
}
