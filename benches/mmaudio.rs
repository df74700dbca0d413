//! MMAudio side by side (opt-in): the exported full-size pack through openx-sound against
//! MMAudio's own `generate()` in PyTorch, one core each, on the same episode, frames, caption
//! and noise (pipelines/mmaudio/parity.sh runs both and checks their audio agree). Prints
//! whole-process and model seconds per audio-second, peak RSS, the ratios, and the pack size.
//! `OXS_MMAUDIO_SRC=DIR cargo bench --bench mmaudio` (DIR: MMAudio's source; see
//! pipelines/mmaudio/README.md). Random-init weights: the speed is the real model's.

use std::path::PathBuf;

fn main() {
    let Some(src) = std::env::var_os("OXS_MMAUDIO_SRC") else {
        println!("mmaudio bench not run: set OXS_MMAUDIO_SRC to MMAudio's source folder");
        return;
    };
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let status = std::process::Command::new("bash")
        .arg(repo.join("pipelines/mmaudio/parity.sh"))
        .env("OXS_MMAUDIO_SRC", src)
        .env("OXS_BIN", env!("CARGO_BIN_EXE_openx-sound"))
        .stdout(std::process::Stdio::null())
        .status()
        .expect("bash");
    let path = repo.join("target/mmaudio/figures.json");
    let f: serde_json::Value = match std::fs::read(&path) {
        Ok(b) => serde_json::from_slice(&b).expect("figures.json"),
        Err(e) => panic!("{}: {e} (parity.sh exited with {status})", path.display()),
    };
    let audio = f["audio_s"].as_f64().unwrap_or(0.0);
    println!(
        "one {audio:.1} s window, pack {:.2} GB, one core each",
        f["pack_bytes"].as_f64().unwrap_or(0.0) / 1e9
    );
    println!(
        "{:<10} {:>10} {:>10} {:>12} {:>14} {:>10}",
        "", "process s", "CPU s", "model s", "model s/aud s", "RSS MB"
    );
    for side in ["pipeline", "mmaudio"] {
        let s = &f[side];
        let g = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{side:<10} {:>10.1} {:>10.1} {:>12.1} {:>14.2} {:>10.0}",
            g("wall_s"),
            g("cpu_s"),
            g("model_s"),
            g("model_s_per_audio_s"),
            g("peak_rss_mb")
        );
    }
    println!(
        "pipeline faster by {:.2}x in model time, {:.2}x whole-process (targets 1.5x, 3x); parity max |diff| {:.2e} of peak ({})",
        f["speedup_model"].as_f64().unwrap_or(f64::NAN),
        f["speedup_process"].as_f64().unwrap_or(f64::NAN),
        f["parity"]["relative"].as_f64().unwrap_or(f64::NAN),
        if f["parity"]["passed"] == true { "passed" } else { "FAILED" }
    );
}
