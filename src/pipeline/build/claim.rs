//! The claim phase: what a build is (its identity in `build.json`), and refusing to mix a
//! tree with another build.

use std::path::Path;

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
pub const OUTPUT_REVISION: u32 = 7;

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
    claim_output(&plan.output, &identity(plan, pack, provider)?)
}

/// Checks or records what `out` is a build of.
pub(super) fn claim_output(out: &Path, id: &BuildIdentity) -> Result<()> {
    std::fs::create_dir_all(out)
        .map_err(|e| Error::io(e, "cannot create the output directory", out))?;
    let path = out.join(dataset::BUILD_FILE);
    if path.exists() {
        let have: BuildIdentity = dataset::read_json(&path)?;
        if &have != id {
            return Err(Error::Invalid(format!(
                "{} already holds a different build ({}); refusing to mix them. \
                 Use a new output directory, or delete this one to rebuild.",
                out.display(),
                mismatch(&have, id)
            )));
        }
        return Ok(());
    }
    dataset::write_json(&path, id)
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
    format!(
        "{what}: plan {} vs {}, pack {} vs {}",
        short(&have.plan_hash),
        short(&id.plan_hash),
        short(&have.pack_sha256),
        short(&id.pack_sha256)
    )
}
