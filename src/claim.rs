//! The one claim an output folder carries, whichever command writes it (build, audit,
//! export): `.openx-sound-claim.json`, naming the command and what it is making. It is
//! created exclusively, so of two commands started on one folder at once exactly one owns
//! it and the other is refused; a rerun of the same work finds its own claim and resumes.
//! Once claimed, the folder's entries are created and never followed ([`crate::paths::guard`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The claim file at the top of every output folder.
pub const CLAIM_FILE: &str = ".openx-sound-claim.json";

/// Who owns a folder: the command, and the identity of what it makes there (a build's
/// identity hash, an audit's id, an export's claim hash). The claim keeps one command to a
/// folder; whether the work is the same is each command's own claim to judge (build.json,
/// the audit's key, the export's claim), which says what differs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Owner {
    pub command: String,
    pub identity: String,
}

impl Owner {
    pub fn new(command: &str, identity: impl Into<String>) -> Owner {
        Owner {
            command: command.to_string(),
            identity: identity.into(),
        }
    }
}

/// A claim file is a few hundred bytes; anything larger is not one.
const MAX_CLAIM_BYTES: u64 = 64 << 10;

/// Claims `out` (which exists) for `owner`: created now, or already `owner`'s command's. A
/// folder another command owns is refused, naming it.
pub fn claim(out: &Path, owner: &Owner) -> Result<()> {
    crate::paths::not_a_symlink(&out.join(CLAIM_FILE))
        .map_err(|e| Error::io(e, "cannot claim the folder", out))?;
    let path = out.join(CLAIM_FILE);
    let mut bytes = serde_json::to_vec_pretty(owner).map_err(|e| Error::Invalid(e.to_string()))?;
    bytes.push(b'\n');
    let created = crate::atomic::create_new(&path, &bytes)
        .map_err(|e| Error::io(e, "cannot write", &path))?;
    if !created {
        let have = read(out)?;
        if have.command != owner.command {
            return Err(Error::Invalid(format!(
                "{} is claimed by openx-sound {} ({}); this {} cannot share it: use a new or empty folder",
                out.display(),
                have.command,
                short(&have.identity),
                owner.command
            )));
        }
    }
    crate::paths::guard(out);
    Ok(())
}

/// The owner named by `out`'s claim file.
pub fn read(out: &Path) -> Result<Owner> {
    let path = out.join(CLAIM_FILE);
    let bytes = crate::paths::read_bounded(&path, MAX_CLAIM_BYTES)
        .map_err(|e| Error::io(e, "cannot read the claim", &path))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::json(&e, &path))
}

/// Whether `name`, an entry at the top of an output folder, is the claim (or its temp file).
pub fn is_claim_entry(name: &str) -> bool {
    name == CLAIM_FILE || crate::atomic::is_partial_of(name, CLAIM_FILE)
}

fn short(id: &str) -> &str {
    id.get(..12).unwrap_or(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_owner_per_folder_and_a_rerun_finds_its_own() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path();
        let export = Owner::new("export", "abc");
        claim(out, &export).unwrap();
        claim(out, &export).unwrap();
        let e = claim(out, &Owner::new("audit", "x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("claimed by openx-sound export"), "{e}");
        // Another export's work is the export's own claim to refuse, with what differs.
        claim(out, &Owner::new("export", "def")).unwrap();
        assert!(is_claim_entry(CLAIM_FILE));
    }

    #[test]
    fn of_three_commands_started_at_once_exactly_one_owns_the_folder() {
        for round in 0..20 {
            let tmp = tempfile::tempdir().unwrap();
            let out = tmp.path().to_path_buf();
            let won: Vec<bool> = std::thread::scope(|s| {
                let hs: Vec<_> = ["build", "audit", "export"]
                    .iter()
                    .enumerate()
                    .map(|(i, c)| {
                        let out = out.clone();
                        s.spawn(move || claim(&out, &Owner::new(c, format!("{round}-{i}"))).is_ok())
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().unwrap()).collect()
            });
            assert_eq!(
                won.iter().filter(|&&w| w).count(),
                1,
                "round {round}: {won:?}"
            );
        }
    }
}
