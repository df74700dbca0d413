//! A model's files (a pack's, a sync model's) read as its manifest names them: confined to its
//! folder, regular files of a size the format allows, each checked against the sha256 the
//! manifest gives; and a graph's external data pinned: every file the graph itself tells ONNX
//! Runtime to load must be the one the manifest hashes, or the model is refused.

use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::paths;

use super::external::external_locations;
use super::manifest::GraphSpec;

/// Largest graph: protobuf cannot serialize a message over 2 GB, so neither can ONNX.
pub const MAX_GRAPH_BYTES: u64 = 2 << 30;
/// Largest external data file: a 64 GB fp32 file holds 16 G weights, far past any V2A model.
pub const MAX_EXTERNAL_BYTES: u64 = 64 << 30;
/// Largest manifest (pack.json, sync-model.json) and tokenizer.json (CLIP's is 3.6 MB).
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;
pub const MAX_TOKENIZER_BYTES: u64 = 64 << 20;

/// Graph files above this size are not held in memory: ONNX Runtime reads them itself.
pub const HELD_GRAPH_BYTES: u64 = 64 << 20;

/// Where a model's files come from.
pub enum Files<'a> {
    /// A folder on disk, described by `manifest` (its file name, for messages).
    Dir { dir: &'a Path, manifest: &'a str },
    /// Files compiled into the binary, by name.
    Embedded(&'a dyn Fn(&str) -> Option<&'static [u8]>),
}

impl Files<'_> {
    fn manifest_path(&self) -> PathBuf {
        match self {
            Files::Dir { dir, manifest } => dir.join(manifest),
            Files::Embedded(_) => PathBuf::from("<embedded>/pack.json"),
        }
    }

    /// The path of a file the manifest names in `field`, confined to the folder.
    pub fn path(&self, field: &str, file: &str) -> Result<PathBuf> {
        match self {
            Files::Dir { dir, manifest } => paths::confined(dir, file).map_err(|why| {
                Error::Invalid(format!(
                    "{}: {field} {file:?} {why}",
                    dir.join(manifest).display()
                ))
            }),
            Files::Embedded(_) => Ok(PathBuf::from("<embedded>").join(file)),
        }
    }

    /// The bytes of `file` (at most `max`), checked against `sha256`.
    pub fn read(&self, field: &str, file: &str, max: u64, sha256: &str) -> Result<Vec<u8>> {
        let path = self.path(field, file)?;
        let data = match self {
            Files::Dir { .. } => paths::read_bounded(&path, max)
                .map_err(|e| Error::io(e, format!("cannot read the model's {field}"), &path))?,
            Files::Embedded(get) => get(file)
                .map(<[u8]>::to_vec)
                .ok_or_else(|| Error::Invalid(format!("the embedded pack has no file {file:?}")))?,
        };
        let sha = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&data));
        check_sha(field, &sha, sha256, &path, self)?;
        Ok(data)
    }

    /// Hashes `file` (at most `max` bytes) as a stream, from the file opened once; gives
    /// its length.
    pub fn hash(&self, field: &str, file: &str, max: u64, sha256: &str) -> Result<u64> {
        let path = self.path(field, file)?;
        if let Files::Embedded(_) = self {
            return self.read(field, file, max, sha256).map(|d| d.len() as u64);
        }
        let (f, len) = paths::open_bounded(&path, max)
            .map_err(|e| Error::io(e, format!("cannot read the model's {field}"), &path))?;
        // Gigabytes of weights are hashed once for a state of the file, not in every process.
        let big = len > HELD_GRAPH_BYTES;
        if big && crate::state::checked(&path).is_some_and(|c| c.sha256 == sha256) {
            return Ok(len);
        }
        let stamp = crate::state::stamp_of(&path).filter(|_| big);
        let (sha, len) = crate::digest::sha256_reader(f)
            .map_err(|e| Error::io(e, format!("cannot read the model's {field}"), &path))?;
        check_sha(field, &sha, sha256, &path, self)?;
        if let Some(s) = stamp {
            s.remember(
                &path,
                &crate::state::Checked {
                    sha256: sha,
                    external: vec![],
                },
            );
        }
        Ok(len)
    }

    /// A graph checked: its sha256, and every external file it names one the manifest
    /// hashes (`external_data`), hashed too. Gives the bytes when the graph is small enough
    /// to hold (a larger one is opened by ONNX Runtime from its path), and the bytes of the
    /// graph and its weights.
    pub fn graph(&self, name: &str, g: &GraphSpec) -> Result<(Option<Arc<[u8]>>, u64)> {
        let field = format!("graph {name:?}");
        let path = self.path(&field, &g.file)?;
        // A graph too large to hold, unchanged since a process checked it: its sha256 and
        // the files it names are that process's findings, and it is not read here at all.
        if let Files::Dir { .. } = self {
            let (_, len) = paths::open_bounded(&path, MAX_GRAPH_BYTES)
                .map_err(|e| Error::io(e, format!("cannot read the model's {field}"), &path))?;
            if len > HELD_GRAPH_BYTES {
                if let Some(c) = crate::state::checked(&path).filter(|c| c.sha256 == g.sha256) {
                    let named = c.external.into_iter().collect();
                    let total = len + self.pinned(name, g, &field, &path, named)?;
                    return Ok((None, total));
                }
            }
        }
        let stamp = crate::state::stamp_of(&path);
        let bytes = self.read(&field, &g.file, MAX_GRAPH_BYTES, &g.sha256)?;
        let named = external_locations(&bytes).map_err(|e| Error::schema(e, &path))?;
        if let (Some(s), Files::Dir { .. }) = (stamp, self) {
            if bytes.len() as u64 > HELD_GRAPH_BYTES {
                s.remember(
                    &path,
                    &crate::state::Checked {
                        sha256: g.sha256.clone(),
                        external: named.iter().cloned().collect(),
                    },
                );
            }
        }
        let total = bytes.len() as u64 + self.pinned(name, g, &field, &path, named)?;
        let held = matches!(self, Files::Embedded(_)) || bytes.len() as u64 <= HELD_GRAPH_BYTES;
        Ok((held.then(|| bytes.into()), total))
    }

    /// Checks that every file in `named` (what graph `name` loads beside it) is the external
    /// data the manifest hashes for it, and hashes that; gives its length.
    fn pinned(
        &self,
        name: &str,
        g: &GraphSpec,
        field: &str,
        path: &Path,
        named: std::collections::BTreeSet<String>,
    ) -> Result<u64> {
        if !named.is_empty() {
            let Some(x) = &g.external_data else {
                return Err(Error::schema(
                    format!(
                        "{field} loads external data from {:?}, which {} does not hash (graphs.{name}.external_data): refusing weights that are not pinned",
                        named.iter().next().map(String::as_str).unwrap_or(""),
                        self.manifest_path().display()
                    ),
                    path,
                ));
            };
            let declared = lexical(Path::new(&x.file));
            // ONNX Runtime resolves a location against the graph's own folder.
            let base = Path::new(&g.file).parent().unwrap_or(Path::new(""));
            for loc in &named {
                let at = lexical(&base.join(loc));
                if loc.is_empty() || Path::new(loc).is_absolute() || at != declared {
                    return Err(Error::schema(
                        format!(
                            "{field} loads external data from {loc:?}; the only file {} pins for it is {:?}: refusing weights that are not pinned",
                            self.manifest_path().display(),
                            x.file
                        ),
                        path,
                    ));
                }
            }
        }
        // Declared but not named is hashed too, so the identity covers it.
        match &g.external_data {
            Some(x) => self.hash(
                &format!("{field}'s external data"),
                &x.file,
                MAX_EXTERNAL_BYTES,
                &x.sha256,
            ),
            None => Ok(0),
        }
    }
}

fn check_sha(field: &str, sha: &str, want: &str, path: &Path, files: &Files) -> Result<()> {
    if sha == want {
        return Ok(());
    }
    let manifest = files.manifest_path();
    let name = manifest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Err(Error::schema(
        format!("{field}: sha256 is {sha}, {name} says {want}"),
        path,
    ))
}

/// `p` with `.` dropped and `..` applied, for comparing two names of one file.
fn lexical(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}
