//! The sync check on its held-out suite (src/sample/eval.rs): six scene kinds, three views,
//! five rates, seven audio variants, thirteen shifts each; tables per scene kind, rate and
//! variant for the held-out half (and, with OXS_SYNC_EVAL_HALF=tune, the tuning half).
//!   cargo bench --bench sync_eval            (OXS_SYNC_EVAL_PER=N seeds per cell, default 8)

use openx_sound::audit::heldout::{self, Selection};
use openx_sound::sample::eval::{Audio, Kind, View, RATES};

fn main() {
    let per = std::env::var("OXS_SYNC_EVAL_PER")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8u64);
    let held_out = std::env::var("OXS_SYNC_EVAL_HALF").map_or(true, |h| h != "tune");
    let jobs = std::thread::available_parallelism().map_or(1, usize::from);
    // OXS_SYNC_EVAL_RATES=10,15 runs those rates only (a quicker look while working).
    let rates: Vec<u64> = std::env::var("OXS_SYNC_EVAL_RATES")
        .ok()
        .map(|v| v.split(',').filter_map(|r| r.trim().parse().ok()).collect())
        .unwrap_or_else(|| RATES.to_vec());
    let started = std::time::Instant::now();
    let trials = heldout::run(
        &Selection {
            per,
            kinds: &Kind::ALL,
            views: &View::ALL,
            rates: &rates,
            audio: &Audio::ALL,
            shifts: &heldout::SHIFTS_MS,
        },
        jobs,
    );
    let half = if held_out { "held-out" } else { "tuning" };
    println!(
        "sync check on the {half} half: {} trials of {} per cell in {:.1} s\n",
        trials.iter().filter(|t| t.held_out == held_out).count(),
        per,
        started.elapsed().as_secs_f64()
    );
    let fast = |t: &heldout::Trial| t.rate_hz >= 10;
    let at_10: Vec<_> = trials.iter().filter(|t| fast(t)).cloned().collect();
    let slow: Vec<_> = trials.iter().filter(|t| !fast(t)).cloned().collect();
    type Key = Box<dyn Fn(&heldout::Trial) -> String>;
    let tables: [(&str, &[heldout::Trial], Key); 5] = [
        (
            "by audio variant, 10 Hz and above",
            &at_10,
            Box::new(|t| t.audio.name()),
        ),
        (
            "by scene kind, 10 Hz and above",
            &at_10,
            Box::new(|t| t.kind.as_str().to_string()),
        ),
        (
            "by view, 10 Hz and above",
            &at_10,
            Box::new(|t| t.view.as_str().to_string()),
        ),
        (
            "by rate (all variants)",
            &trials,
            Box::new(|t| format!("{:>2} Hz", t.rate_hz)),
        ),
        (
            "3 and 5 Hz, by audio variant",
            &slow,
            Box::new(|t| t.audio.name()),
        ),
    ];
    for (title, ts, key) in tables {
        let rows = heldout::table(ts, held_out, key);
        println!("{}", heldout::to_text(title, &rows));
    }
    let rows = heldout::table(&at_10, held_out, |t| {
        format!("{} / {}", t.kind.as_str(), t.audio.name())
    });
    let met = rows.iter().filter(|r| r.figures.meets_targets()).count();
    println!(
        "{}",
        heldout::to_text("by scene kind and audio variant, 10 Hz and above", &rows)
    );
    println!(
        "targets met (10 Hz and above): {met} of {} scene kind x audio variant cells",
        rows.len()
    );
}
