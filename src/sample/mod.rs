//! The embedded sample dataset: rendered tabletop episodes with known contact events, written as a TFDS build.
//!
//! A gripper picks up blocks and drops them; each drop ends in an impact (and a small
//! bounce) on the table. Every event step is known exactly and written to `events.json`
//! beside the build, so later stages (synthesis, sync checks) have ground truth. Rendering
//! uses integer arithmetic only, so the output is byte-identical on every machine.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::json;

use crate::atomic;
use crate::model::{DType, LeafKind};
use crate::sink::rlds;
use crate::source::example::Feature;

pub const NAME: &str = "oxs_tabletop";
pub const VERSION: &str = "1.0.0";
/// Control rate of the sample (not stored in the files, as with real OXE data).
pub const CONTROL_HZ: u32 = 10;

pub mod eval;
mod fixtures;
mod scene;

pub use scene::Event;
use scene::{jpeg, render, render_wrist, script, Script, BLOCK, W, WRIST};

fn episode_features(i: usize, split: &str, sc: &Script, side: u32) -> BTreeMap<String, Feature> {
    let t = sc.states.len();
    let mut image = Vec::with_capacity(t);
    let mut wrist = Vec::with_capacity(t);
    let mut state = Vec::with_capacity(t * 8);
    let mut action = Vec::with_capacity(t * 7);
    for (k, s) in sc.states.iter().enumerate() {
        let main = render(s);
        wrist.push(jpeg(&render_wrist(&main, s, WRIST)));
        if side == W as u32 {
            image.push(jpeg(&main));
        } else {
            let big = image::imageops::resize(&main, side, side, image::imageops::Triangle);
            image.push(jpeg(&big));
        }
        let b0 = s.blocks[0];
        let b1 = s.blocks.get(1).copied().unwrap_or(b0);
        let f = |v: i32| v as f32 / W as f32;
        state.extend([
            f(s.gx),
            f(s.gz),
            f(s.open),
            f(b0.x),
            f(b0.y),
            f(b1.x),
            f(b1.y),
            s.held.map_or(0.0, |_| 1.0),
        ]);
        let next = sc.states.get(k + 1).unwrap_or(s);
        action.extend([
            f(next.gx - s.gx),
            f(next.gz - s.gz),
            0.0,
            0.0,
            0.0,
            0.0,
            if next.open <= BLOCK { 1.0 } else { 0.0 },
        ]);
    }
    let mut m = two_view_steps(sc, image, wrist, state, action);
    m.insert(
        "episode_metadata/file_path".into(),
        Feature::bytes(vec![format!("sample/{split}/episode_{i:03}").into_bytes()]),
    );
    m
}

/// The RLDS step flags of a `t`-step episode.
fn flags(t: usize) -> [(&'static str, Feature); 3] {
    let flag = |p: &dyn Fn(usize) -> bool| Feature::ints((0..t).map(|k| p(k) as i64).collect());
    [
        ("steps/is_first", flag(&|k| k == 0)),
        ("steps/is_last", flag(&|k| k + 1 == t)),
        ("steps/is_terminal", flag(&|k| k + 1 == t)),
    ]
}

/// The step features the sample and `ds_a` share: two views, state, action, a reward at
/// the last step, discount, the flags and the instruction. The rest is each build's own.
fn two_view_steps(
    sc: &Script,
    image: Vec<Vec<u8>>,
    wrist: Vec<Vec<u8>>,
    state: Vec<f32>,
    action: Vec<f32>,
) -> BTreeMap<String, Feature> {
    let t = sc.states.len();
    let mut m: BTreeMap<String, Feature> = flags(t)
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    m.insert("steps/observation/image".into(), Feature::bytes(image));
    m.insert(
        "steps/observation/wrist_image".into(),
        Feature::bytes(wrist),
    );
    m.insert("steps/observation/state".into(), Feature::floats(state));
    m.insert("steps/action".into(), Feature::floats(action));
    m.insert(
        "steps/reward".into(),
        Feature::floats((0..t).map(|k| (k + 1 == t) as i32 as f32).collect()),
    );
    m.insert("steps/discount".into(), Feature::floats(vec![1.0; t]));
    m.insert(
        "steps/language_instruction".into(),
        Feature::bytes(vec![sc.instruction.clone().into_bytes(); t]),
    );
    m
}

fn leaves(side: u32) -> (Vec<crate::model::Leaf>, Vec<crate::model::Leaf>) {
    use rlds::leaf;
    let steps = vec![
        leaf(
            "observation/image",
            LeafKind::Image,
            DType::Uint8,
            &[side as usize, side as usize, 3],
            if side == W as u32 {
                "Main camera, 128x128 RGB."
            } else {
                "Main camera, RGB (the 128x128 render, resized)."
            },
        ),
        leaf(
            "observation/wrist_image",
            LeafKind::Image,
            DType::Uint8,
            &[WRIST as usize, WRIST as usize, 3],
            "Wrist camera, 64x64 RGB.",
        ),
        leaf(
            "observation/state",
            LeafKind::Tensor,
            DType::Float32,
            &[8],
            "Gripper x, z, opening; block 0 x, y; block 1 x, y; holding.",
        ),
        leaf(
            "action",
            LeafKind::Tensor,
            DType::Float32,
            &[7],
            "Gripper delta x, delta z, 4 zeros, close command.",
        ),
        leaf(
            "reward",
            LeafKind::Tensor,
            DType::Float32,
            &[],
            "1 on the last step.",
        ),
        leaf(
            "discount",
            LeafKind::Tensor,
            DType::Float32,
            &[],
            "Always 1.",
        ),
        leaf("is_first", LeafKind::Tensor, DType::Bool, &[], ""),
        leaf("is_last", LeafKind::Tensor, DType::Bool, &[], ""),
        leaf("is_terminal", LeafKind::Tensor, DType::Bool, &[], ""),
        leaf(
            "language_instruction",
            LeafKind::Text,
            DType::String,
            &[],
            "Instruction.",
        ),
    ];
    let episode = vec![leaf(
        "episode_metadata/file_path",
        LeafKind::Text,
        DType::String,
        &[],
        "Identity of the episode.",
    )];
    (steps, episode)
}

/// Split layout of the sample: (split, episodes per shard).
fn sample_layout() -> Vec<(&'static str, Vec<usize>)> {
    vec![("train", vec![3, 2]), ("val", vec![1])]
}

/// What one generated build is: its name, rate, splits and shards, scenes and features.
pub(crate) struct Build<'a> {
    name: &'a str,
    version: &'a str,
    control_hz: u32,
    description: &'a str,
    /// (split, episodes per shard).
    layout: Vec<(&'a str, Vec<usize>)>,
    /// Episode k renders scene `first_scene + k * scene_stride` (odd scenes hold two blocks).
    first_scene: usize,
    scene_stride: usize,
    /// Steps the robot stands still before episode k's script starts (`lead_in[k % len]`;
    /// empty: none), so episodes do not share one timeline of events.
    lead_in: &'a [usize],
    /// Features of episode `i` (numbered within the build) of a split.
    features: &'a dyn Fn(usize, &str, &Script) -> BTreeMap<String, Feature>,
    /// (step leaves, episode leaves) for features.json.
    leaves: (Vec<crate::model::Leaf>, Vec<crate::model::Leaf>),
    /// The identity feature's value of episode `i`, when the layout has one.
    identity: Option<&'a IdentityFn>,
}

/// The identity of episode `i` of a split.
type IdentityFn = dyn Fn(usize, &str) -> String;

fn sample_identity(i: usize, split: &str) -> String {
    format!("sample/{split}/episode_{i:03}")
}

fn sample_build<'a>(
    layout: Vec<(&'a str, Vec<usize>)>,
    side: u32,
    features: &'a dyn Fn(usize, &str, &Script) -> BTreeMap<String, Feature>,
) -> Build<'a> {
    Build {
        name: NAME,
        version: VERSION,
        control_hz: CONTROL_HZ,
        description:
            "openx-sound embedded sample: rendered pick-and-drop scenes with exact contact events.",
        layout,
        first_scene: 0,
        scene_stride: 1,
        lead_in: &[],
        features,
        leaves: leaves(side),
        identity: Some(&sample_identity),
    }
}

/// Writes the sample build to `out/oxs_tabletop/1.0.0/` plus `out/oxs_tabletop/events.json`.
pub fn write(out: &Path) -> std::io::Result<()> {
    let features = |i: usize, split: &str, sc: &Script| episode_features(i, split, sc, W as u32);
    write_build(out, &sample_build(sample_layout(), W as u32, &features))
}

/// A larger synthetic set of the same scenes for benchmarks: `episodes` training episodes
/// in shards of 50.
pub fn write_synthetic(out: &Path, episodes: usize) -> std::io::Result<()> {
    write_synthetic_sized(out, episodes, W as u32)
}

/// [`write_synthetic`] with the main camera at `side`×`side` (e.g. 256, Bridge V2's size):
/// the same scenes, resized before JPEG encoding.
pub fn write_synthetic_sized(out: &Path, episodes: usize, side: u32) -> std::io::Result<()> {
    let mut shards: Vec<usize> = vec![50; episodes / 50];
    if !episodes.is_multiple_of(50) {
        shards.push(episodes % 50);
    }
    let side = side.clamp(16, 4096);
    let features = |i: usize, split: &str, sc: &Script| episode_features(i, split, sc, side);
    write_build(out, &sample_build(vec![("train", shards)], side, &features))
}

/// The generated test sets, by name: `ds_a` (Bridge-like, 10 Hz) and `ds_b` (RT-1-like, 3 Hz).
pub const FIXTURES: [&str; 2] = ["ds_a", "ds_b"];

/// Writes the test set `name` (one of [`FIXTURES`]) to `out/NAME/1.0.0/` plus
/// `out/NAME/events.json`. The same bytes on every machine.
pub fn write_fixture(out: &Path, name: &str) -> std::io::Result<()> {
    let build = match name {
        "ds_a" => fixtures::ds_a(),
        "ds_b" => fixtures::ds_b(),
        other => {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "no generated test set {other:?} (there are: {})",
                    FIXTURES.join(", ")
                ),
            ))
        }
    };
    write_build(out, &build)
}

fn write_build(out: &Path, b: &Build) -> std::io::Result<()> {
    let dir = out.join(b.name).join(b.version);
    std::fs::create_dir_all(&dir)?;
    let mut splits = Vec::new();
    let mut ep_events = Vec::new();
    let mut episode_no = 0usize;
    for (split, shards) in &b.layout {
        let split = *split;
        let mut w = rlds::SplitWriter::new(&dir, b.name, split, shards.len());
        let mut index_in_split = 0;
        for (shard, &n) in shards.iter().enumerate() {
            w.new_shard()?;
            for record in 0..n {
                let mut sc = script(b.first_scene + episode_no * b.scene_stride);
                if !b.lead_in.is_empty() {
                    let lead = b.lead_in[episode_no % b.lead_in.len()];
                    let first = sc.states[0].clone();
                    sc.states.splice(0..0, std::iter::repeat_n(first, lead));
                    sc.events.iter_mut().for_each(|e| e.step += lead);
                }
                w.push((b.features)(episode_no, split, &sc))?;
                let count = shards.len();
                let mut entry = json!({
                    "split": split,
                    "shard_file": crate::source::tfds::shard_file_name("{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}", b.name, split, "tfrecord", shard, count),
                    "record_index_in_shard": record,
                    "index_in_split": index_in_split,
                    "num_steps": sc.states.len(),
                    "language_instruction": sc.instruction,
                    "events": sc.events.iter().map(|e| json!({"type": e.kind, "step": e.step, "block": e.block})).collect::<Vec<_>>(),
                });
                if let Some(identity) = b.identity {
                    entry["identity"] = json!(identity(episode_no, split));
                }
                ep_events.push(entry);
                index_in_split += 1;
                episode_no += 1;
            }
        }
        splits.push(w.finish()?);
    }
    let features = rlds::features_json(&b.leaves.0, &b.leaves.1);
    rlds::write_metadata(&dir, b.name, b.version, b.description, splits, &features)?;
    let events = json!({
        "dataset": b.name,
        "version": b.version,
        "control_hz": b.control_hz,
        "semantics": {
            "step": "0-based step index; the frame of step i shows the new contact state first",
            "grasp_contact": "finger tips reach the block; descent stops",
            "release": "fingers open; the block falls from the next frame on",
            "impact": "first frame where the falling block rests on the table",
            "bounce_impact": "the block lands again after a small bounce",
        },
        "episodes": ep_events,
    });
    let mut bytes = serde_json::to_vec_pretty(&events)?;
    bytes.push(b'\n');
    atomic::write(&out.join(b.name).join("events.json"), &bytes)
}
