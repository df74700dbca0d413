//! Where a path really leads: output folders resolved before any check, so `x/..`, relative
//! forms and symlinks cannot slip a write past the rules about what an output may be.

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
}
