//! Command-line definitions (clap derive) only; behaviour lives in the library.

use std::path::PathBuf;

use clap::{Parser, Subcommand};

use openx_sound::time::Rate;

#[derive(Debug, Parser)]
#[command(
    name = "openx-sound",
    version,
    about = "Build OpenX-Sound: OXE RLDS episodes with a generated, synchronized 16 kHz audio track."
)]
pub struct Cli {
    /// No progress bars.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Describe a TFDS/RLDS download: datasets, splits, episodes, steps, features, control rate.
    #[command(
        after_help = "Example:\n  openx-sound inspect ~/tensorflow_datasets/bridge_dataset/1.0.0"
    )]
    Inspect {
        /// A TFDS version directory, or a folder holding several.
        path: PathBuf,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        /// Control rate to use when the dataset is not in the OXE registry (e.g. 12.5).
        #[arg(long)]
        control_hz: Option<Rate>,
        /// Stop reading after this many episodes per dataset.
        #[arg(long)]
        max_episodes: Option<u64>,
    },
    /// Dump every episode's decoded values (hashes and heads) as JSON lines, for cross-checks with TFDS.
    #[command(
        after_help = "Example:\n  openx-sound dump sample/oxs_tabletop/1.0.0 > out/dump.jsonl"
    )]
    Dump {
        /// A TFDS version directory, or a folder holding several.
        path: PathBuf,
        /// Only these splits (default: all).
        #[arg(long)]
        split: Vec<String>,
    },
    /// Resolve a manifest into the ordered list of episodes a build would run.
    #[command(after_help = "Example:\n  openx-sound plan -m manifests/demo.yaml")]
    Plan {
        /// The subset manifest (YAML; see schemas/manifest.schema.json).
        #[arg(long, short)]
        manifest: PathBuf,
        /// The plan as JSON (every unit) instead of text.
        #[arg(long)]
        json: bool,
        /// Model pack whose cost to estimate (default: the manifest's pipeline.pack, else the
        /// embedded reference pack).
        #[arg(long)]
        pack: Option<PathBuf>,
    },
    /// Measure what a worker costs here: a few planned episodes of each dataset through the
    /// pack on one worker (memory before and after it loads and at its peak, CPU and model
    /// seconds per audio-second); `plan` and `build` then state the cost and size --jobs by it.
    #[command(
        after_help = "Example:\n  openx-sound calibrate -m manifests/demo.yaml --episodes 2"
    )]
    Calibrate {
        /// The subset manifest (YAML; see schemas/manifest.schema.json).
        #[arg(long, short)]
        manifest: PathBuf,
        /// Model pack folder (default: the manifest's pipeline.pack, else the embedded reference pack).
        #[arg(long)]
        pack: Option<PathBuf>,
        /// Episodes of each dataset to run.
        #[arg(long, default_value_t = 2)]
        episodes: usize,
        /// Execution provider.
        #[arg(long, value_enum, default_value_t = openx_sound::transform::runtime::Provider::Cpu)]
        provider: openx_sound::transform::runtime::Provider,
    },
    /// Generate the audio of a manifest's episodes and write one 16 kHz WAV per episode (plus synth.jsonl).
    #[command(
        after_help = "Example:\n  openx-sound synth -m manifests/demo.yaml --wav-dir out/wavs"
    )]
    Synth {
        /// The subset manifest (YAML; see schemas/manifest.schema.json).
        #[arg(long, short)]
        manifest: PathBuf,
        /// Folder for the WAV files and synth.jsonl.
        #[arg(long)]
        wav_dir: PathBuf,
        /// Model pack folder (default: the manifest's pipeline.pack, else the embedded reference pack).
        #[arg(long)]
        pack: Option<PathBuf>,
        /// Only the first N episodes of the plan.
        #[arg(long)]
        limit: Option<usize>,
        /// Execution provider (cuda needs a `--features cuda` build and ONNX Runtime's GPU library).
        #[arg(long, value_enum, default_value_t = openx_sound::transform::runtime::Provider::Cpu)]
        provider: openx_sound::transform::runtime::Provider,
        /// Also write the first model run's inputs and audio here as raw tensors with
        /// tensors.json, for a parity check against the model's own code (pipelines/mmaudio).
        #[arg(long)]
        model_inputs: Option<PathBuf>,
    },
    /// Build the dataset a manifest describes: audio for every episode, Parquet shards, dataset.json.
    ///
    /// Resumable: rerun the same command after a crash; finished shards are verified and kept.
    #[command(after_help = "Example:\n  openx-sound build -m manifests/demo.yaml")]
    Build {
        /// The subset manifest (YAML; see schemas/manifest.schema.json).
        #[arg(long, short)]
        manifest: PathBuf,
        /// Worker threads, each with its own model session [default: every core].
        #[arg(long, short)]
        jobs: Option<usize>,
        /// Print the plan instead of building.
        #[arg(long)]
        dry_run: bool,
        /// With --dry-run: the plan as JSON.
        #[arg(long)]
        json: bool,
        /// Model pack folder (default: the manifest's pipeline.pack, else the embedded reference pack).
        #[arg(long)]
        pack: Option<PathBuf>,
        /// Execution provider (cuda needs a `--features cuda` build and ONNX Runtime's GPU
        /// library); a plan job, its workers and reruns must all use the same one.
        #[arg(long, value_enum, default_value_t = openx_sound::transform::runtime::Provider::Cpu)]
        provider: openx_sound::transform::runtime::Provider,
        /// With --provider cuda: the GPUs to use, e.g. `0,1` (worker threads take them in
        /// turn, one session each); default: the first CUDA_VISIBLE_DEVICES device.
        #[arg(long, value_delimiter = ',')]
        devices: Vec<u32>,
        /// This worker's index (0-based) when several machines share the build.
        #[arg(long)]
        worker: Option<usize>,
        /// Number of workers sharing the build.
        #[arg(long)]
        workers: Option<usize>,
        /// Only verify every worker's shards and write dataset.json.
        #[arg(long)]
        finalize: bool,
        /// Plan, claim the output folder and cache the plan there, then stop: run it once
        /// before starting many workers, so they read the plan instead of every record.
        #[arg(long, conflicts_with_all = ["dry_run", "finalize"])]
        plan_only: bool,
        /// Once the dataset is finalized, also run this sync model (a folder with
        /// sync-model.json, from pipelines/synchformer) on every episode: its offsets go to
        /// sync-model.json beside dataset.json and into the report's sync section.
        #[arg(long, conflicts_with_all = ["dry_run", "plan_only"])]
        sync_model: Option<PathBuf>,
    },
    /// The OXE registry: every dataset's versions, control rate (and its source), main
    /// camera, state and action keys, and known quirks.
    #[command(
        after_help = "Examples:\n  openx-sound datasets\n  openx-sound datasets --wide | less -S\n  openx-sound datasets --json | jq '.[] | select(.name == \"bridge\")'"
    )]
    Datasets {
        /// The registry as JSON (one object per dataset, every field), for scripts.
        #[arg(long)]
        json: bool,
        /// Every column (version, robot, state and action keys, quirks), lines as long as
        /// they need; the default table fits the terminal's width.
        #[arg(long, conflicts_with = "json")]
        wide: bool,
    },
    /// What a manifest needs from the OXE bucket (gs://gresearch/robotics): per dataset the
    /// URLs, the files a build reads (only the selected splits) with sizes when known, and
    /// ready gcloud / gsutil / rclone commands.
    #[command(after_help = "Example:\n  openx-sound sources -m manifests/openx-sound.yaml")]
    Sources {
        /// The subset manifest (YAML; see schemas/manifest.schema.json).
        #[arg(long, short)]
        manifest: PathBuf,
        /// The same as JSON (per dataset: URLs, files, sizes, commands), for scripts.
        #[arg(long)]
        json: bool,
    },
    /// Check a built dataset: checksums, schema, and the time invariants of every episode.
    #[command(after_help = "Example:\n  openx-sound validate out/demo")]
    Validate {
        /// A built dataset (the folder with dataset.json).
        dir: PathBuf,
    },
    /// Print loader observations (docs/time.md) for queries in a JSON file, one JSON line each.
    #[command(after_help = "Example:\n  openx-sound observe out/demo --queries queries.json")]
    Observe {
        /// A built dataset (the folder with dataset.json).
        dir: PathBuf,
        /// JSON list of {"episode", "t_k", "tau_sys", "t_win", "prev_t_k", "next_t_k", "packet", "horizon"}.
        #[arg(long)]
        queries: PathBuf,
    },
    /// Regenerate the embedded sample dataset (rendered scenes with known contact events).
    #[command(after_help = "Example:\n  openx-sound make-sample --out out/sample")]
    MakeSample {
        /// Output folder; the build lands in OUT/oxs_tabletop/1.0.0.
        #[arg(long)]
        out: PathBuf,
        /// Write a larger synthetic set of the same scenes instead (one train split, shards of 50),
        /// for benchmarks and load tests.
        #[arg(long)]
        episodes: Option<usize>,
        /// With --episodes: main camera size in pixels (the scenes are rendered at 128 and resized).
        #[arg(long, default_value_t = 128, requires = "episodes")]
        side: u32,
        /// Write one of the generated test sets instead: ds_a (Bridge-like, two JPEG views,
        /// 10 Hz) or ds_b (RT-1-like, PNG, float64 state, 3 Hz); the tests build them this way.
        #[arg(long, value_name = "NAME", conflicts_with = "episodes")]
        test_set: Option<String>,
    },
    /// The audit (docs/audit-protocol.md): a seeded sample of a built dataset with a playable preview and a
    /// picture per episode, hidden controls, one sheet and page per annotator, a Label Studio
    /// project and the key. `audit score` scores the filled sheets.
    Audit(AuditArgs),
    /// Measure the automatic sync check as a detector: each built track as it is, shifted by
    /// known offsets, swapped, and against negative controls.
    #[command(
        after_help = "Example:\n  openx-sound sync-check --dataset out/demo --shifts=-500..500:100"
    )]
    SyncCheck {
        /// A built dataset (the folder with dataset.json).
        #[arg(long)]
        dataset: PathBuf,
        /// Injected offsets in ms, FROM..TO:STEP.
        #[arg(long, default_value = "-1000..1000:50", allow_hyphen_values = true)]
        shifts: String,
        /// Check knocks placed at the impact steps of this events.json instead of the built
        /// tracks (audio the reference model did not make).
        #[arg(long)]
        impulses: Option<PathBuf>,
        /// With --impulses: move each knock by up to this many ms either way (seeded).
        #[arg(long, default_value_t = 0.0, requires = "impulses")]
        jitter_ms: f64,
        /// Check the audio in this folder instead of the built tracks (audio another V2A tool
        /// made): one 16 kHz mono WAV or FLAC per episode, named episode-EEEEEE.wav or .flac
        /// by its episode_index, each exactly the episode's samples. Shards are not touched.
        #[arg(long, value_name = "DIR", conflicts_with = "impulses")]
        tracks: Option<PathBuf>,
        /// Worker threads [default: every core].
        #[arg(long, short)]
        jobs: Option<usize>,
        /// Also run this sync model (a folder with sync-model.json, from
        /// pipelines/synchformer) on each track and report its offsets beside the check.
        #[arg(long)]
        model: Option<PathBuf>,
        /// The whole report, per episode too, as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write a built dataset in another tool's format: LeRobot v3.0 (with a per-frame audio
    /// window), RLDS (a TFDS build per source dataset, with audio features) or one MCAP file
    /// per episode for Foxglove.
    /// Streamed, resumable, atomic per file.
    #[command(
        after_help = "Example:\n  openx-sound export --dataset out/demo --format lerobot --out out/lerobot"
    )]
    Export {
        /// A built dataset (the folder with dataset.json).
        #[arg(long)]
        dataset: PathBuf,
        /// lerobot (LeRobot v3.0), rlds (a TFDS build TFDS loads) or mcap (Foxglove).
        #[arg(long, value_enum)]
        format: ExportFormat,
        /// The export folder: new, empty, or an earlier run of the same export (resumed).
        #[arg(long)]
        out: PathBuf,
        /// Worker threads [default: every core].
        #[arg(long, short)]
        jobs: Option<usize>,
        /// LeRobot: seconds of audio in each frame's `observation.audio` (the causal window:
        /// the last W samples up to the frame's boundary, zero-padded at the start).
        #[arg(long, default_value_t = 1.0)]
        audio_window_s: f64,
        /// LeRobot needs an integer fps: skip (and report) datasets at a fractional rate
        /// instead of refusing the export.
        #[arg(long)]
        skip_fractional_fps: bool,
    },
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ExportFormat {
    Lerobot,
    Rlds,
    Mcap,
}

#[derive(Debug, clap::Args)]
#[command(
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true,
    after_help = "Examples:\n  openx-sound audit --dataset out/demo --sample 500 --out out/audit\n  openx-sound audit score --key out/audit/key.json annotator-1.csv annotator-2.csv"
)]
pub struct AuditArgs {
    #[command(subcommand)]
    pub command: Option<AuditCommand>,
    /// A built dataset (the folder with dataset.json).
    #[arg(long, required = true)]
    pub dataset: Option<PathBuf>,
    /// Episodes to audit (all of them when the dataset has fewer).
    #[arg(long, default_value_t = 500)]
    pub sample: usize,
    /// The audit folder: new, empty, or an earlier run of the same audit (kept previews).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Seed of the sample, the controls and the annotators' orders.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// One sheet and page each.
    #[arg(long, default_value_t = 2)]
    pub annotators: usize,
    /// Hidden controls (shifted or swapped tracks) [default: about 5% of the sample].
    #[arg(long)]
    pub controls: Option<usize>,
    /// At most this many episodes from one source dataset.
    #[arg(long)]
    pub per_dataset: Option<usize>,
    /// Also audit every episode the sync check flagged (kept out of the headline figure).
    #[arg(long)]
    pub include_flagged: bool,
    /// Prefix of the video URLs in label-studio/tasks.json.
    #[arg(long, default_value = "/data/local-files/?d=media/")]
    pub media_url: String,
    /// Draw the detector's visual events and audio onsets on the annotators' pictures too
    /// (by default only review/ has them: marks prime a human to agree with the detector).
    #[arg(long)]
    pub show_detector: bool,
    /// Items made at once, each on its own thread [default: every core].
    #[arg(long, short)]
    pub jobs: Option<usize>,
}

#[derive(Debug, Subcommand)]
pub enum AuditCommand {
    /// Score filled sheets (CSV, or Label Studio JSON exports) against the audit's key.
    Score {
        /// The audit's key.json.
        #[arg(long)]
        key: PathBuf,
        /// Filled sheets: annotator CSVs and/or Label Studio JSON exports.
        #[arg(required = true)]
        sheets: Vec<PathBuf>,
        /// The scores as JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Also write the scores as an HTML page here (nothing is written unless asked).
        #[arg(long)]
        html: Option<PathBuf>,
    },
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory as _;

    use super::*;

    /// Every subcommand (and `audit score`), with its path of names.
    fn commands() -> Vec<(Vec<String>, clap::Command)> {
        let mut out = Vec::new();
        let mut stack = vec![(vec![], Cli::command())];
        while let Some((path, c)) = stack.pop() {
            for s in c.get_subcommands() {
                let mut p = path.clone();
                p.push(s.get_name().to_string());
                stack.push((p.clone(), s.clone()));
                out.push((p, s.clone()));
            }
        }
        out
    }

    #[test]
    fn every_option_has_help_and_every_command_an_example_that_parses() {
        for (path, c) in commands() {
            for a in c.get_arguments() {
                let id = a.get_id().as_str();
                if matches!(id, "help" | "version" | "quiet") {
                    continue;
                }
                assert!(a.get_help().is_some(), "{path:?} --{id} has no help text");
            }
            if path == ["audit", "score"] {
                continue; // shown in audit's examples
            }
            let after = c
                .get_after_help()
                .map(|h| h.to_string())
                .unwrap_or_default();
            let examples: Vec<&str> = after
                .lines()
                .filter_map(|l| l.trim().strip_prefix("openx-sound "))
                .collect();
            assert!(!examples.is_empty(), "{path:?} shows no example");
            for e in examples {
                // What a shell would pass, up to a pipe or a redirection.
                let words: Vec<&str> = std::iter::once("openx-sound")
                    .chain(
                        e.split_whitespace()
                            .take_while(|w| !matches!(*w, "|" | ">")),
                    )
                    .collect();
                if let Err(err) = Cli::try_parse_from(&words) {
                    panic!("{path:?}: example {e:?} does not parse: {err}");
                }
                // Pasted as it stands, an example writes under out/ (ignored by git), never
                // into the tree or elsewhere.
                let all: Vec<&str> = e.split_whitespace().collect();
                for w in all.windows(2) {
                    if matches!(w[0], ">" | "--out" | "--wav-dir") {
                        assert!(
                            w[1].starts_with("out/"),
                            "{path:?}: example {e:?} writes {}",
                            w[1]
                        );
                    }
                }
            }
        }
    }
}
