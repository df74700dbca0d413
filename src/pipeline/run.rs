//! Running a plan's episodes through the synthesis stage (sequential for now; the parallel build comes next).
//!
//! Episodes are read one record at a time by the offset the plan recorded, decoded, and
//! handed to the model in groups of the pack's batch size, so memory holds one batch of
//! episodes, whatever the dataset size.

use crate::error::Result;
use crate::model::AudioTrack;
use crate::pipeline::plan::{Plan, WorkUnit};
use crate::source::tfds::{self, Build};
use crate::transform::synth::{Prepared, Synth};

/// What became of one work unit.
pub type Outcome = std::result::Result<AudioTrack, String>;

/// Generates the audio of every unit of `plan` (up to `limit`), calling `done` in plan order.
pub fn synthesize(
    plan: &Plan,
    synth: &mut Synth,
    limit: Option<usize>,
    mut done: impl FnMut(&WorkUnit, Outcome) -> Result<()>,
) -> Result<()> {
    let builds: Vec<Build> = plan
        .datasets
        .iter()
        .map(|d| Build::open(&d.dir))
        .collect::<Result<_>>()?;
    let units: Vec<&WorkUnit> = plan
        .units
        .iter()
        .take(limit.unwrap_or(usize::MAX))
        .collect();
    let batch = synth.pack.manifest.batch.max;
    for group in units.chunks(batch) {
        let mut prepared: Vec<Prepared> = Vec::new();
        let mut slots: Vec<std::result::Result<usize, String>> = Vec::new();
        for unit in group {
            let d = &plan.datasets[unit.dataset];
            let build = &builds[unit.dataset];
            let p = tfds::read_record(
                build,
                &unit.split,
                unit.shard_index,
                unit.record_index,
                unit.offset,
            )
            .map_err(|s| s.to_string())
            .and_then(|raw| tfds::decode_episode(&build.schema, raw).map_err(|e| e.to_string()))
            .and_then(|ep| {
                Prepared::from_episode(&ep, &d.camera, d.control_hz, unit.seed, &synth.pack)
                    .map_err(|e| format!("{}: {e}", ep.source))
            });
            slots.push(p.map(|p| {
                prepared.push(p);
                prepared.len() - 1
            }));
        }
        let mut tracks: Vec<Option<std::result::Result<AudioTrack, String>>> = synth
            .generate(&prepared)
            .into_iter()
            .map(|r| Some(r.map_err(|e| e.to_string())))
            .collect();
        for (unit, slot) in group.iter().zip(slots) {
            let outcome = match slot {
                Ok(i) => tracks[i]
                    .take()
                    .unwrap_or_else(|| Err("missing result".into())),
                Err(e) => Err(e),
            };
            done(unit, outcome)?;
        }
    }
    Ok(())
}
