//! The one rule for names and paths read from files, and for what is created under an output
//! folder. A dataset, a pack or a sync model is often downloaded, so every name it gives is
//! untrusted: a name becomes one plain folder or file ([`safe_name`]), a path stays inside
//! its folder ([`confined`]), a file is read only if it is a regular file of a size its
//! format allows ([`open_bounded`], [`read_bounded`]), and entries under a claimed output
//! folder are created, never followed through a symlink ([`create_dirs_in`]). Output folders
//! themselves are resolved before any check ([`resolved`]), so `x/..`, relative forms and
//! symlinks cannot slip a write past the rules about what an output may be.

use std::fs::File;
use std::io::{self, Read};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Component, Path, PathBuf};

/// `path` as the folder it names once created: the nearest existing ancestor canonicalized
/// (symlinks followed), then the rest applied lexically (`..` pops, `.` is dropped). A
/// component that does not exist yet cannot be a symlink, so the lexical part is exact:
/// `victim/new/..` resolves to `victim` before `new` is ever created.
pub fn resolved(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        match std::env::current_dir() {
            Ok(d) => d.join(path),
            Err(_) => path.to_path_buf(),
        }
    };
    let parts: Vec<Component> = abs.components().collect();
    for k in (1..=parts.len()).rev() {
        let prefix: PathBuf = parts[..k].iter().collect();
        let Ok(mut out) = std::fs::canonicalize(&prefix) else {
            continue;
        };
        for c in &parts[k..] {
            match c {
                Component::ParentDir => {
                    out.pop();
                }
                Component::CurDir => {}
                other => out.push(other.as_os_str()),
            }
        }
        return out;
    }
    abs
}

/// Whether `inner` (resolved) is `outer` (resolved) or inside it.
pub fn is_within(inner: &Path, outer: &Path) -> bool {
    resolved(inner).starts_with(resolved(outer))
}

/// `root` joined with `rel`, a path that a file read from disk (dataset.json, a receipt)
/// names inside `root`. A dataset is often downloaded, so what it names is untrusted: an
/// absolute path, a `..` or a symlink leading out of `root` is refused, with why.
pub fn confined(root: &Path, rel: &str) -> Result<PathBuf, String> {
    let p = Path::new(rel);
    if rel.is_empty() {
        return Err("is empty".into());
    }
    if p.is_absolute() {
        return Err("is absolute: a dataset's files are named inside its folder".into());
    }
    if p.components()
        .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err("leads out of the dataset's folder (`..`)".into());
    }
    let joined = root.join(p);
    if !resolved(&joined).starts_with(resolved(root)) {
        return Err("leads out of the dataset's folder through a symlink".into());
    }
    Ok(joined)
}

/// Why `name` cannot be one plain file or folder name, if it cannot: a name read from a file
/// (a dataset's, a graph input's) becomes a folder of the output, a file of an export and a
/// cell of every audit sheet, so it must be one path component of ASCII letters, digits,
/// `_`, `-` and `.`, starting with a letter, digit or `_` (so never hidden, never `..`, never
/// a spreadsheet formula's `= + - @`), at most 100 bytes.
pub fn plain_name(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        Some("it is empty")
    } else if name == "." || name == ".." {
        Some("it names a folder above or at the output")
    } else if name.contains(['/', '\\']) {
        Some("it contains a path separator")
    } else if name.chars().any(char::is_control) {
        Some("it contains a control character")
    } else if name.starts_with('.') {
        Some("it starts with a dot (hidden, and the tool's own temp files do)")
    } else if name.starts_with(['=', '+', '-', '@']) {
        Some(
            "it starts like a spreadsheet formula (= + - @), and it is a cell of every audit sheet",
        )
    } else if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b))
    {
        Some("it holds a character other than ASCII letters, digits, '_', '-' and '.'")
    } else if name.len() > 100 {
        Some("it is longer than 100 bytes")
    } else {
        None
    }
}

/// Why `name` cannot be one path component inside a folder, if it cannot: a looser rule than
/// [`plain_name`] for names that are only ever joined as a folder (a build's version):
/// not empty, not `.` or `..`, no separator or control character, at most 255 bytes.
pub fn component(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        Some("it is empty")
    } else if name == "." || name == ".." {
        Some("it names a folder above or at the output")
    } else if name.contains(['/', '\\']) {
        Some("it contains a path separator")
    } else if name.chars().any(char::is_control) {
        Some("it contains a control character")
    } else if name.len() > 255 {
        Some("it is longer than 255 bytes")
    } else {
        None
    }
}

/// A dataset name becomes the folder `data/<name>/` of the output: [`plain_name`]'s rule,
/// whether it came from the manifest, `dataset_info.json` or a downloaded dataset.json.
pub fn safe_name(name: &str) -> std::result::Result<(), String> {
    match plain_name(name) {
        Some(w) => Err(format!(
            "dataset name {name:?} cannot be a folder of the output: {w}; give the entry a `name:` of letters, digits, '_', '-' or '.'"
        )),
        None => Ok(()),
    }
}

/// Opens `path` for reading only if it is a regular file of at most `max` bytes, and gives
/// its size. A FIFO would block the open (and then the read) forever and a device such as
/// `/dev/zero` never ends, so the type and size are checked on the opened file itself: the
/// open never waits (`O_NONBLOCK`), and a file swapped in after a `stat` is still caught.
pub fn open_bounded(path: &Path, max: u64) -> io::Result<(File, u64)> {
    let refuse = |why: String| io::Error::new(io::ErrorKind::InvalidInput, why);
    // stat first: it never blocks, and it keeps a FIFO from being opened at all.
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(refuse(
            "not a regular file (a FIFO, device or folder)".to_string(),
        ));
    }
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(refuse(
            "not a regular file (a FIFO, device or folder)".to_string(),
        ));
    }
    if meta.len() > max {
        return Err(refuse(format!(
            "{} bytes, above the {max} bytes such a file can hold",
            meta.len()
        )));
    }
    Ok((file, meta.len()))
}

/// The whole of a regular file of at most `max` bytes (see [`open_bounded`]); a file that
/// grows past `max` while it is read is refused too.
pub fn read_bounded(path: &Path, max: u64) -> io::Result<Vec<u8>> {
    let (file, len) = open_bounded(path, max)?;
    let mut out = Vec::with_capacity(len as usize);
    file.take(max.saturating_add(1)).read_to_end(&mut out)?;
    if out.len() as u64 > max {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("grew past the {max} bytes such a file can hold while it was read"),
        ));
    }
    Ok(out)
}

/// Creates `dir` and the folders above it up to `root` (a folder that exists, such as a
/// claimed output), never following a symlink: an entry under `root` that is a symlink, or
/// not a folder, is refused, so nothing a downloaded tree (or a planted link) holds can
/// redirect a write outside `root`. `dir` must be `root` or lexically inside it.
pub fn create_dirs_in(root: &Path, dir: &Path) -> io::Result<()> {
    let rel = dir.strip_prefix(root).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} is not inside {}", dir.display(), root.display()),
        )
    })?;
    let mut at = root.to_path_buf();
    for c in rel.components() {
        let Component::Normal(name) = c else {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{} leads out of {}", dir.display(), root.display()),
            ));
        };
        at.push(name);
        match std::fs::symlink_metadata(&at) {
            Ok(m) if m.file_type().is_symlink() => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!(
                    "{} is a symlink: entries under an output folder are created, never followed",
                    at.display()
                ),
                ))
            }
            Ok(m) if m.is_dir() => {}
            Ok(_) => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("{} exists and is not a folder", at.display()),
                ))
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => match std::fs::create_dir(&at) {
                Ok(()) => {}
                // Another worker made it a moment earlier: checked again next time round.
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    if !std::fs::symlink_metadata(&at)?.is_dir() {
                        return Err(io::Error::new(
                            io::ErrorKind::InvalidInput,
                            format!("{} exists and is not a folder", at.display()),
                        ));
                    }
                }
                Err(e) => return Err(e),
            },
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// Output folders this process has claimed: below them, folders are created with
/// [`create_dirs_in`] and files only in folders that are not symlinks ([`check_parents`]).
fn claimed() -> &'static std::sync::Mutex<Vec<PathBuf>> {
    static ROOTS: std::sync::OnceLock<std::sync::Mutex<Vec<PathBuf>>> = std::sync::OnceLock::new();
    ROOTS.get_or_init(Default::default)
}

/// Records `root` as an output folder this process claimed (the claim itself is
/// `claim.rs`'s): from now on what is created under it is created, never followed.
pub fn guard(root: &Path) {
    let mut roots = claimed().lock().unwrap_or_else(|e| e.into_inner());
    if !roots.iter().any(|r| r == root) {
        roots.push(root.to_path_buf());
    }
}

/// The claimed folder `path` lies in, if any (the longest, for one claimed inside another).
fn root_of(path: &Path) -> Option<PathBuf> {
    claimed()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .filter(|r| path.starts_with(r))
        .max_by_key(|r| r.as_os_str().len())
        .cloned()
}

/// Creates `dir` and its parents: under a claimed folder with [`create_dirs_in`] (no
/// symlink followed), elsewhere as `create_dir_all` does.
pub fn create_dirs(dir: impl AsRef<Path>) -> io::Result<()> {
    let dir = dir.as_ref();
    match root_of(dir) {
        Some(root) => create_dirs_in(&root, dir),
        None => std::fs::create_dir_all(dir),
    }
}

/// Refuses a file about to be written under a claimed folder when a folder on its way there
/// is a symlink (a planted `media -> /elsewhere`), or is not a folder.
pub fn check_parents(file: &Path) -> io::Result<()> {
    let (Some(root), Some(parent)) = (root_of(file), file.parent()) else {
        return Ok(());
    };
    let Ok(rel) = parent.strip_prefix(&root) else {
        return Ok(());
    };
    let mut at = root.clone();
    for c in rel.components() {
        at.push(c.as_os_str());
        not_a_symlink(&at)?;
    }
    Ok(())
}

/// Refuses an entry under an output folder that is a symlink (a file about to be replaced,
/// or a folder about to be written into).
pub fn not_a_symlink(path: &Path) -> io::Result<()> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{} is a symlink: entries under an output folder are created, never followed",
                path.display()
            ),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dotdot_relative_and_symlinked_forms_resolve_to_where_they_land() {
        let tmp = tempfile::tempdir().unwrap();
        let root = std::fs::canonicalize(tmp.path()).unwrap();
        let victim = root.join("victim");
        std::fs::create_dir(&victim).unwrap();
        // Not there yet: x/.. is victim itself.
        assert_eq!(resolved(&victim.join("x/..")), victim);
        assert_eq!(resolved(&victim.join("x/./y/../..")), victim);
        assert_eq!(resolved(&victim.join("new/out")), victim.join("new/out"));
        // A symlink is followed to its target.
        let link = root.join("link");
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        assert_eq!(resolved(&link.join("sub")), victim.join("sub"));
        assert!(is_within(&link.join("sub"), &victim));
        assert!(!is_within(&root.join("other"), &victim));
        // Paths a dataset names: inside it, or refused.
        assert_eq!(
            confined(&victim, "data/a.parquet").unwrap(),
            victim.join("data/a.parquet")
        );
        for bad in ["/etc/passwd", "../../../etc/passwd", "data/../../x", ""] {
            assert!(confined(&victim, bad).is_err(), "{bad}");
        }
        std::os::unix::fs::symlink("/etc", victim.join("out")).unwrap();
        assert!(confined(&victim, "out/passwd")
            .unwrap_err()
            .contains("symlink"));
        // Relative forms are taken from the working folder.
        let here = std::env::current_dir().unwrap();
        assert_eq!(resolved(Path::new("a/../b")), resolved(&here).join("b"));
    }

    #[test]
    fn a_name_must_be_one_plain_folder() {
        for bad in [
            "",
            ".",
            "..",
            "../x",
            "a/b",
            "a\\b",
            ".hidden",
            "a\0b",
            "tab\tname",
            "=HYPERLINK(\"x\")",
            "+1",
            "-x",
            "@sum",
            "a b",
            "naïve",
            "a,b",
        ] {
            assert!(safe_name(bad).is_err(), "{bad:?}");
        }
        assert!(safe_name(&"x".repeat(101)).is_err());
        for good in [
            "bridge",
            "fractal20220817_data",
            "ds-a.v2",
            "_private",
            "3d_dataset",
            &"x".repeat(100),
        ] {
            assert!(safe_name(good).is_ok(), "{good:?}");
        }
    }

    #[test]
    fn only_regular_files_within_their_bound_are_read() {
        let tmp = tempfile::tempdir().unwrap();
        let f = tmp.path().join("f");
        std::fs::write(&f, b"12345").unwrap();
        assert_eq!(read_bounded(&f, 5).unwrap(), b"12345");
        assert!(read_bounded(&f, 4)
            .unwrap_err()
            .to_string()
            .contains("above the 4 bytes"));
        assert!(open_bounded(tmp.path(), 1 << 20).is_err());
        assert!(open_bounded(Path::new("/dev/zero"), 1 << 20)
            .unwrap_err()
            .to_string()
            .contains("not a regular file"));
        // A FIFO is refused at once, never opened (which would wait for a writer).
        let fifo = tmp.path().join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
        assert!(read_bounded(&fifo, 1 << 20).is_err());
    }

    #[test]
    fn folders_under_an_output_are_created_never_followed() {
        let tmp = tempfile::tempdir().unwrap();
        let (root, elsewhere) = (tmp.path().join("out"), tmp.path().join("elsewhere"));
        std::fs::create_dir_all(&root).unwrap();
        std::fs::create_dir_all(&elsewhere).unwrap();
        create_dirs_in(&root, &root.join("a/b")).unwrap();
        assert!(root.join("a/b").is_dir());
        create_dirs_in(&root, &root.join("a/b")).unwrap();
        std::os::unix::fs::symlink(&elsewhere, root.join("media")).unwrap();
        let e = create_dirs_in(&root, &root.join("media/x")).unwrap_err();
        assert!(e.to_string().contains("symlink"), "{e}");
        assert!(!elsewhere.join("x").exists());
        assert!(not_a_symlink(&root.join("media")).is_err());
        assert!(not_a_symlink(&root.join("a")).is_ok());
        assert!(create_dirs_in(&root, &tmp.path().join("x")).is_err());
        assert!(create_dirs_in(&root, &root.join("../x")).is_err());
    }
}
