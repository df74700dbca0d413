//! What the loaders' integrity check costs: every episode of a built set read in a shuffled
//! order through the Rust loader, verifying each shard's sha256 before its first episode is
//! returned (the default) and not verifying; then a second pass over the same open dataset,
//! where every shard is already checked. Prints episodes/s, the bytes hashed and the
//! difference. The Python loader's figure: `python python/bench_loader.py OUT` (both ways).
//! `cargo bench --bench loader`

use std::time::Instant;

#[path = "common/mod.rs"]
mod common;

use openx_sound::loader::Dataset;

/// A fixed shuffle of 0..n (a multiplicative permutation), as a training loader's sampler.
fn shuffled(n: usize) -> Vec<usize> {
    let step = (1..n)
        .rev()
        .find(|s| gcd(*s, n) == 1 && *s > n / 2)
        .unwrap_or(1);
    (0..n).map(|i| (i * step + 7) % n.max(1)).collect()
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Seconds to read every episode in `order`, and the audio samples read.
fn pass(ds: &Dataset, order: &[usize]) -> (f64, u64) {
    let t = Instant::now();
    let mut samples = 0u64;
    for &i in order {
        let e = ds.episodes()[i].episode_index;
        samples += ds.episode(e).expect("episode").audio.len() as u64;
    }
    (t.elapsed().as_secs_f64(), samples)
}

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    let dir = common::built_set(bin, "loader", 200, 128);
    let root = dir.join("built");
    let bytes: u64 = openx_sound::sink::dataset::DatasetManifest::read(&root)
        .expect("dataset.json")
        .shards
        .iter()
        .map(|s| s.steps.bytes + s.episodes.bytes)
        .sum();
    println!("openx-sound loader integrity benchmark (release, one thread, page cache warm)");
    // Warm the page cache so both ways read from memory.
    pass(
        &Dataset::open_unverified(&root).expect("open"),
        &shuffled(200),
    );
    let order = shuffled(
        Dataset::open_unverified(&root)
            .expect("open")
            .episodes()
            .len(),
    );
    for (name, verified) in [("verified (default)", true), ("unverified", false)] {
        let mut best = (f64::INFINITY, f64::INFINITY);
        for _ in 0..3 {
            let ds = if verified {
                Dataset::open(&root)
            } else {
                Dataset::open_unverified(&root)
            }
            .expect("open");
            let (first, _) = pass(&ds, &order);
            let (second, _) = pass(&ds, &order);
            best = (best.0.min(first), best.1.min(second));
        }
        println!(
            "  {name:<19} first pass {:.3} s ({:.0} episodes/s), second pass {:.3} s ({:.0} episodes/s)",
            best.0,
            order.len() as f64 / best.0,
            best.1,
            order.len() as f64 / best.1
        );
    }
    println!(
        "  {} episodes in {:.1} MB of shards: the check hashes each shard once per open dataset",
        order.len(),
        bytes as f64 / 1e6
    );
}
