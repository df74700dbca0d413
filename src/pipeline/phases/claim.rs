//! The claim phase: what a build is (its identity in `build.json`), and refusing to mix a
//! tree with another build.

use std::path::Path;

use sha2::{Digest as _, Sha256};

use crate::error::{Error, Result};
use crate::pipeline::plan::Plan;
use crate::sink::dataset::{self, BuildIdentity};
use crate::sink::parquet;
use crate::transform::pack::{Pack, Provider};

/// Bumped whenever this code writes different bytes for the same plan and pack (frame
/// preprocessing, resampling, crossfades, the Parquet layout). It is part of the build
/// identity, so a newer binary never resumes a tree an older one started.
/// r2: the box filter at whole-number factors is the exact block mean.
/// r3: the sync check's columns in the episodes table and its results in shard receipts.
/// r4: crossfades adapt to the windows' correlation (equal-gain for alike windows).
/// r5: build.json and dataset.json name the execution provider and ONNX Runtime library.
/// r6: dataset.json lists each dataset's source records that could not be read.
/// r7: the sync check is inconclusive for a track without an audio onset (steady noise).
/// r8: episodes without an identity feature are named by content (split + sha256 prefix),
///     and published files name source files relative to their dataset's root.
/// r9: every episode has a `skill` (episodes table, dataset.json, receipts).
/// r10: the plan hash leaves out what planning observed (record hashes, damaged frames),
/// so a plan that skims past frames builds the same bytes as one that reads them; episodes
/// without an identity feature are named by their small features, not the whole record.
pub const OUTPUT_REVISION: u32 = 10;

/// What a build of `plan` with `pack` on `provider` is; fails when the runtime is missing.
pub fn identity(plan: &Plan, pack: &Pack, provider: Provider) -> Result<BuildIdentity> {
    let (_, runtime_sha256) = crate::transform::runtime::library().map_err(Error::Invalid)?;
    Ok(BuildIdentity {
        provider: provider.name().to_string(),
        runtime_sha256: runtime_sha256.clone(),
        ..identity_of_plan(plan, pack)
    })
}

/// [`identity`] without the provider and runtime (left empty).
pub(super) fn identity_of_plan(plan: &Plan, pack: &Pack) -> BuildIdentity {
    BuildIdentity {
        schema_version: parquet::SCHEMA_VERSION.to_string(),
        plan_hash: plan.hash(),
        manifest_sha256: plan.manifest_sha256.clone(),
        pack_id: pack.manifest.id.clone(),
        pack_version: pack.manifest.version.clone(),
        pack_sha256: pack.sha256.clone(),
        provider: String::new(),
        runtime_sha256: String::new(),
        shards: plan.shards.len(),
        generator: format!(
            "openx-sound {} r{OUTPUT_REVISION}",
            env!("CARGO_PKG_VERSION")
        ),
    }
}

/// Records in `plan`'s output folder that it holds this build (or checks that it does), as
/// a build does before any work: then the plan can be cached there.
pub fn claim(plan: &Plan, pack: &Pack, provider: Provider) -> Result<()> {
    claim_output(plan, &identity(plan, pack, provider)?)
}

/// The tool's own folder in an output tree (plan cache, planning spill).
const OWN_DIR: &str = ".openx-sound";

/// Refuses an output folder that is not this tool's to write: one inside a source dataset
/// (or the source itself), or one that exists and holds anything but an openx-sound build
/// (its `build.json`) or the tool's own folder. Called before planning writes anything
/// there, and again when the build claims the folder.
pub fn check_output(out: &Path, sources: &[&Path]) -> Result<()> {
    // Where the output really lands: `victim/x/..` is `victim`, a symlink its target.
    let real = crate::paths::resolved(out);
    for src in sources {
        if real.starts_with(crate::paths::resolved(src)) {
            return Err(Error::Invalid(format!(
                "the output {} is inside the source dataset {}: a build never writes into its sources; choose another output",
                out.display(),
                src.display()
            )));
        }
    }
    // Not there (or not creatable, which creating it says better): nothing to protect.
    if !real.exists() || real.join(dataset::BUILD_FILE).is_file() {
        return Ok(());
    }
    match std::fs::read_dir(&real) {
        Err(e) => Err(Error::io(e, "cannot read the output folder", out)),
        Ok(entries) => {
            let mut others: Vec<String> = entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                // Workers starting together: another one's planning folder, its build.json a
                // moment before the link makes it visible, or the build.json it linked since
                // the check above (the claim then compares it with this build's).
                .filter(|n| {
                    n != OWN_DIR
                        && !crate::claim::is_claim_entry(n)
                        && n != dataset::BUILD_FILE
                        && !crate::atomic::is_partial_of(n, dataset::BUILD_FILE)
                })
                .collect();
            if others.is_empty() {
                return Ok(());
            }
            others.sort();
            let more = others.len().saturating_sub(5);
            others.truncate(5);
            Err(Error::Invalid(format!(
                "{} is not empty and holds no openx-sound build ({}{}); give build a new or empty folder",
                out.display(),
                others.join(", "),
                if more > 0 { format!(" and {more} more") } else { String::new() }
            )))
        }
    }
}

/// Checks or records what `plan`'s output is a build of. Recording is exclusive: the first
/// build to create `build.json` owns the tree, and a different build that raced it reads
/// the winner's identity and is refused; `build.json` is never replaced.
pub(super) fn claim_output(plan: &Plan, id: &BuildIdentity) -> Result<()> {
    let out = &plan.output;
    let sources: Vec<&Path> = plan.datasets.iter().map(|d| d.dir.as_path()).collect();
    check_output(out, &sources)?;
    crate::paths::create_dirs(out)
        .map_err(|e| Error::io(e, "cannot create the output directory", out))?;
    let path = out.join(dataset::BUILD_FILE);
    let mut bytes = serde_json::to_vec_pretty(id).map_err(|e| Error::Invalid(e.to_string()))?;
    bytes.push(b'\n');
    // The folder's one claim first: an audit or export started on it at the same moment
    // is refused, whichever wrote its own files first.
    let owner = crate::claim::Owner::new("build", hex::encode(Sha256::digest(&bytes)));
    crate::claim::claim(out, &owner)?;
    let created = crate::atomic::create_new(&path, &bytes)
        .map_err(|e| Error::io(e, "cannot write", &path))?;
    if !created {
        let have: BuildIdentity = dataset::read_json(&path)?;
        if &have != id {
            return Err(Error::Invalid(format!(
                "{} already holds a different build ({}); refusing to mix them. \
                 Use a new output directory, or delete this one to rebuild.",
                out.display(),
                mismatch(&have, id)
            )));
        }
    }
    Ok(())
}

/// An exclusive lock on one share of a tree's build (`flock`; over NFS, Linux maps it to
/// a byte-range lock the server holds), released when the process ends however it ends,
/// so a killed build never leaves it stuck. Two builds of the same plan and share do the
/// work once: the second waits here for the first, and then keeps every shard it sealed.
pub(super) struct ShareLock {
    _file: std::fs::File,
}

/// Takes the lock of `share` in `out` (after the claim, so a different build was already
/// refused); `on_wait` is told once if another build holds it.
pub(super) fn lock_share(
    out: &Path,
    (me, of): (usize, usize),
    on_wait: &dyn Fn(&Path),
) -> Result<ShareLock> {
    let dir = out.join(OWN_DIR);
    crate::paths::create_dirs(&dir).map_err(|e| Error::io(e, "cannot create", &dir))?;
    let path = dir.join(format!("build-{me}-of-{of}.lock"));
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| Error::io(e, "cannot open the build lock", &path))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            on_wait(&path);
            file.lock()
                .map_err(|e| Error::io(e, "cannot take the build lock", &path))?;
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(Error::io(e, "cannot take the build lock", &path))
        }
    }
    Ok(ShareLock { _file: file })
}

/// What differs between the build a tree holds and this one, for refusals.
pub(super) fn mismatch(have: &BuildIdentity, id: &BuildIdentity) -> String {
    let what = if have.plan_hash != id.plan_hash {
        let shards = if have.shards == id.shards {
            String::new()
        } else {
            format!("; {} shards now, {} then", id.shards, have.shards)
        };
        if have.manifest_sha256 == id.manifest_sha256 {
            // Same manifest, other plan: what it selects changed on disk.
            format!("the source records the manifest selects changed since this tree was planned: a shard file added, removed or rewritten, or a record now unreadable{shards}")
        } else {
            format!("the manifest's plan (datasets, selection, seed or shard size) changed{shards}")
        }
    } else if have.generator != id.generator {
        let old = if have.generator.is_empty() {
            "an earlier openx-sound"
        } else {
            &have.generator
        };
        format!(
            "it was written by {old}, whose output differs from {}",
            id.generator
        )
    } else if (&have.pack_id, &have.pack_version, &have.pack_sha256)
        != (&id.pack_id, &id.pack_version, &id.pack_sha256)
    {
        "the model pack changed".to_string()
    } else if (&have.provider, &have.runtime_sha256) != (&id.provider, &id.runtime_sha256) {
        let runtime = |i: &BuildIdentity| {
            let sha = i.runtime_sha256.get(..12).unwrap_or(&i.runtime_sha256);
            format!("provider {:?}, runtime {sha}", i.provider)
        };
        format!(
            "it was built on another execution provider or ONNX Runtime ({} vs {}), whose floats differ; a plan job, its workers and reruns must all use the same --provider and library",
            runtime(have),
            runtime(id)
        )
    } else if have.manifest_sha256 != id.manifest_sha256 {
        "the manifest's text changed (its plan did not)".to_string()
    } else {
        format!(
            "its schema or shard count differs ({} with {} shards vs {} with {})",
            have.schema_version, have.shards, id.schema_version, id.shards
        )
    };
    // build.json is read from disk: a short or hand-edited hash must not panic here.
    let short = |h: &str| h.get(..12).unwrap_or(h).to_string();
    let pack = |i: &BuildIdentity| {
        format!(
            "{} {} ({})",
            i.pack_id,
            i.pack_version,
            short(&i.pack_sha256)
        )
    };
    // Only what differs: a pair of equal values says nothing.
    let mut differs = Vec::new();
    if have.plan_hash != id.plan_hash {
        differs.push(format!(
            "plan {} in the tree, {} now",
            short(&have.plan_hash),
            short(&id.plan_hash)
        ));
    }
    if pack(have) != pack(id) {
        differs.push(format!("pack {} in the tree, {} now", pack(have), pack(id)));
    }
    if differs.is_empty() {
        what
    } else {
        format!("{what} ({})", differs.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn identity() -> BuildIdentity {
        BuildIdentity {
            schema_version: "3".into(),
            plan_hash: "a".repeat(64),
            manifest_sha256: "m".repeat(64),
            pack_id: "oxs-reference".into(),
            pack_version: "1.3.0".into(),
            pack_sha256: "8a081d846fc8".repeat(5),
            provider: "cpu".into(),
            runtime_sha256: "r".repeat(64),
            shards: 2,
            generator: "openx-sound 1 r1".into(),
        }
    }

    #[test]
    fn a_refusal_names_only_what_differs() {
        let have = identity();
        let mut now = identity();
        now.plan_hash = "b".repeat(64);
        now.manifest_sha256 = "n".repeat(64);
        let m = mismatch(&have, &now);
        assert!(
            m.contains("plan aaaaaaaaaaaa in the tree, bbbbbbbbbbbb now") && !m.contains("pack"),
            "{m}"
        );
        let mut now = identity();
        now.pack_version = "1.4.0".into();
        let m = mismatch(&have, &now);
        assert!(
            m.starts_with("the model pack changed (pack oxs-reference 1.3.0 (8a081d846fc8) in the tree, oxs-reference 1.4.0 (8a081d846fc8) now)"),
            "{m}"
        );
    }
}
