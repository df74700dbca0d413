//! Synthesis throughput of the reference pack: audio-seconds generated per second, and time per stage
//! (frame decode + preparation, model, crossfade, resample/align).
//! `cargo bench --bench synth`

use std::time::Instant;

use openx_sound::source::tfds::{self, Build};
use openx_sound::time::Rate;
use openx_sound::transform::pack::Pack;
use openx_sound::transform::runtime::Provider;
use openx_sound::transform::synth::{Prepared, Synth};

fn main() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let build = Build::open(&repo.join("sample/oxs_tabletop/1.0.0")).expect("sample");
    let (episodes, _) = tfds::read_all(&build, &[]).expect("read");
    let mut synth = Synth::load(Pack::embedded().expect("pack"), Provider::Cpu).expect("load");
    println!(
        "openx-sound synthesis benchmark: reference pack, 1 thread, batch up to {}",
        synth.pack.manifest.batch.max
    );
    // Warm-up (session initialisation, allocator growth).
    let p = Prepared::from_episode(
        &episodes[0],
        "observation/image",
        Rate::hz(10),
        0,
        &synth.pack,
    )
    .expect("prep");
    synth.generate(&[p]);
    synth.times = Default::default();

    // 1. The embedded sample, repeated to 60 episodes.
    let reps = 10;
    let t = Instant::now();
    let mut prepared = Vec::new();
    for r in 0..reps {
        for (i, ep) in episodes.iter().enumerate() {
            prepared.push(
                Prepared::from_episode(
                    ep,
                    "observation/image",
                    Rate::hz(10),
                    (r * 100 + i) as u64,
                    &synth.pack,
                )
                .expect("prep"),
            );
        }
    }
    let prep_s = t.elapsed().as_secs_f64();
    let audio_s: f64 = prepared.iter().map(|p| p.steps as f64 / 10.0).sum();
    let frames: u64 = prepared.iter().map(|p| p.steps).sum();
    let t = Instant::now();
    let tracks: Vec<_> = prepared
        .chunks(synth.pack.manifest.batch.max)
        .flat_map(|c| synth.generate(c))
        .collect();
    let gen_s = t.elapsed().as_secs_f64();
    assert!(tracks.iter().all(|t| t.is_ok()));
    let st = synth.times;
    println!(
        "sample x{reps}: {} episodes, {audio_s:.0} s of audio, {frames} frames | {:.1} audio-s/s overall ({:.1} audio-s/s excluding frame prep)",
        prepared.len(),
        audio_s / (prep_s + gen_s),
        audio_s / gen_s
    );
    println!(
        "  per stage: frame decode+prep {prep_s:.2} s ({:.0} frames/s) | inputs+noise {:.2} s | model {:.2} s | crossfade {:.3} s | resample+align {:.2} s",
        frames as f64 / prep_s,
        st.inputs_s,
        st.model_s,
        st.assemble_s,
        st.align_s
    );

    // 2. One long episode (2 minutes at 10 Hz: 20 overlapping windows).
    synth.times = Default::default();
    let steps = 1200;
    let plane = 64 * 64;
    let frames: Vec<Vec<f32>> = (0..steps)
        .map(|t| {
            (0..3 * plane)
                .map(|i| ((i + t * 7) % 97) as f32 / 97.0)
                .collect()
        })
        .collect();
    let p = Prepared::from_frames(vec![frames], Rate::hz(10), 1).expect("frames");
    let t = Instant::now();
    let track = synth.generate(&[p]).pop().expect("one").expect("ok");
    let s = t.elapsed().as_secs_f64();
    println!(
        "long episode: {} s of audio in {} windows, {:.1} audio-s/s | model {:.2} s, resample+align {:.3} s",
        steps / 10,
        track.windows.len(),
        (steps / 10) as f64 / s,
        synth.times.model_s,
        synth.times.align_s
    );
}
