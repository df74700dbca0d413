//! The `openx-sound` binary: parse arguments, run the command, map outcomes to exit codes.
//!
//! Exit codes: 0 clean, 1 finished but some episodes were skipped (reported), 2 error.

mod cli;
mod commands;

use std::process::ExitCode;

use clap::Parser as _;

fn main() -> ExitCode {
    // ONNX Runtime (1.31+) keeps a device id and a telemetry store under ~/.cache unless this
    // is set before it loads; a build writes nothing outside its output tree. Set here, while
    // the process has one thread (setting the environment later races with getenv).
    if std::env::var_os(openx_sound::transform::runtime::TELEMETRY_ENV).is_none() {
        std::env::set_var(openx_sound::transform::runtime::TELEMETRY_ENV, "1");
    }
    let cli = cli::Cli::parse();
    match commands::run(cli) {
        Ok(code) => code,
        Err(err) => {
            // A closed pipe (`| head`) is not an error.
            if let Some(io) = err.downcast_ref::<std::io::Error>() {
                if io.kind() == std::io::ErrorKind::BrokenPipe {
                    return ExitCode::SUCCESS;
                }
            }
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
