//! Model-seconds against audio kept, before and after windows sized to the episode: each set
//! built with the reference pack declared fixed (every window padded to 8 s, as before) and
//! with its dynamic declaration (the default), at `--jobs 1` and `2`, each a fresh process.
//! Prints model-seconds / audio-seconds, model CPU time (ONNX Runtime, and the inputs:
//! noise and tensors), wall time and peak RSS.
//! Sets: the real Bridge V2 fixture (2 s episodes at 5 Hz), the embedded sample, and a
//! synthetic mix of 1.4 to 28 s episodes (one 60-episode set planned at 25, 10 and 3 Hz).
//! `cargo bench --bench windows`.

use std::path::{Path, PathBuf};

#[path = "common/mod.rs"]
// Only `run`: these sets are built here, once per pack declaration.
#[allow(dead_code)]
mod common;
use common::run;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[path = "../tests/shared/fixed_pack.rs"]
mod fixed_pack;
#[path = "../tests/shared/test_data.rs"]
mod test_data;

/// The reference pack with its `window` section removed and the time dims pinned: windows
/// of 8 s whatever the episode, which is how every pack ran before dynamic windows.
fn fixed_pack(dir: &Path) -> PathBuf {
    fixed_pack::fixed_reference_pack(&repo(), dir)
}

#[derive(Default)]
struct Figures {
    model_s_kept: (f64, f64),
    model_cpu: f64,
    inputs_cpu: f64,
}

/// Sums every worker's run report of a build.
fn figures(out: &Path) -> Figures {
    let mut f = Figures::default();
    for e in std::fs::read_dir(out.join("reports"))
        .expect("reports")
        .flatten()
    {
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(e.path()).expect("report")).expect("json");
        for w in r["model_work"].as_array().into_iter().flatten() {
            f.model_s_kept.0 += w["model_seconds"].as_f64().unwrap_or(0.0);
            f.model_s_kept.1 += w["audio_seconds"].as_f64().unwrap_or(0.0);
        }
        f.model_cpu += r["model_s"].as_f64().unwrap_or(0.0);
        f.inputs_cpu += r["inputs_s"].as_f64().unwrap_or(0.0);
    }
    f
}

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-windows");
    std::fs::create_dir_all(&dir).expect("bench dir");
    let fixed = fixed_pack(&dir);
    if !dir
        .join("mix/oxs_tabletop/1.0.0/dataset_info.json")
        .exists()
    {
        run(
            bin,
            &["make-sample", "--out", "mix", "--episodes", "60", "--quiet"],
            &dir,
        );
    }
    let bridge = test_data::rlds_fixtures(&repo(), openx_sound::sample::write_fixture)
        .join("octo_bridge_debug/bridge_dataset/1.0.0");
    let sample = repo().join("sample/oxs_tabletop/1.0.0");
    let mix = dir.join("mix/oxs_tabletop/1.0.0");
    let sets = [
        ("bridge", vec![(bridge.clone(), "5", "bridge")]),
        ("sample", vec![(sample, "10", "sample")]),
        (
            "mix",
            vec![
                (mix.clone(), "25", "short"),
                (mix.clone(), "10", "medium"),
                (mix, "3", "long"),
            ],
        ),
    ];
    println!("openx-sound window benchmark (reference pack, CPU, fresh process per build)");
    println!(
        "  {:<7} {:<8} {:>4} {:>13} {:>10} {:>10} {:>8} {:>9}",
        "set", "windows", "jobs", "model/kept s", "ratio", "model CPU", "inputs", "wall, RSS"
    );
    for (name, datasets) in &sets {
        let mut manifest = String::from("version: 1\noutput: out\ndatasets:\n");
        for (path, hz, ds) in datasets {
            manifest += &format!(
                "  - path: {}\n    name: {ds}\n    control_hz: {hz}\n",
                path.display()
            );
        }
        let set_dir = dir.join(name);
        std::fs::create_dir_all(&set_dir).expect("set dir");
        std::fs::write(set_dir.join("m.yaml"), manifest).expect("manifest");
        for (label, pack) in [("fixed", Some(&fixed)), ("dynamic", None)] {
            for jobs in ["1", "2"] {
                std::fs::remove_dir_all(set_dir.join("out")).ok();
                let mut args = vec!["build", "--manifest", "m.yaml", "--quiet", "--jobs", jobs];
                let pack_arg;
                if let Some(p) = pack {
                    pack_arg = p.display().to_string();
                    args.extend(["--pack", pack_arg.as_str()]);
                }
                let (wall, rss) = run(bin, &args, &set_dir);
                let f = figures(&set_dir.join("out"));
                println!(
                    "  {:<7} {:<8} {:>4} {:>6.0}/{:<6.0} {:>10.2} {:>9.2}s {:>7.2}s {:>5.1}s {:>3.0} MB",
                    name,
                    label,
                    jobs,
                    f.model_s_kept.0,
                    f.model_s_kept.1,
                    f.model_s_kept.0 / f.model_s_kept.1.max(1e-9),
                    f.model_cpu,
                    f.inputs_cpu,
                    wall,
                    rss
                );
            }
        }
    }
}
