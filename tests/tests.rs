//! One integration-test binary; each module covers one area.

// Shared helpers: fixture paths, temp copies, running the CLI.
mod util;

// The source stage on the real RLDS fixtures: completeness and parity with TFDS.
mod source;
// Bad input: corrupt records, truncation, missing shards, broken schemas, manifest typos.
mod bad_input;
// The embedded sample: reproducible bytes and ground-truth events that match the frames.
mod sample;
// The command line: inspect, plan, exit codes.
mod cli;
// Audio generation: packs, the ODE loop, alignment, synchronization with the video.
mod synth;
// The build: shards, determinism across --jobs, resume after kills, workers, validate.
mod build;
// The audit: sample, previews (ffprobe), sheets, Label Studio, scoring, the page in Chromium.
mod audit;
mod audit_page;
// The house: ARCHITECTURE.md names every module, no import circles, stages import downward.
mod docs;
