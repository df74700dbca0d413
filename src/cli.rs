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
    Dump {
        path: PathBuf,
        /// Only these splits (default: all).
        #[arg(long)]
        split: Vec<String>,
    },
    /// Resolve a manifest into the ordered list of episodes a build would run.
    Plan {
        #[arg(long, short)]
        manifest: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Regenerate the embedded sample dataset (rendered scenes with known contact events).
    MakeSample {
        /// Output folder; the build lands in OUT/oxs_tabletop/1.0.0.
        #[arg(long)]
        out: PathBuf,
    },
}
