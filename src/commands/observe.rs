//! `openx-sound observe`: the loader's observation (docs/time.md) for each query, as digests.

use std::collections::{btree_map::Entry, BTreeMap};
use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

use sha2::Digest as _;

use openx_sound::loader::{Dataset, EpisodeData, Observation, Query};
use openx_sound::Error;

pub fn run(dir: &Path, queries: &Path) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    let ds = Dataset::open(dir)?;
    let qs: Vec<serde_json::Value> = serde_json::from_slice(
        &std::fs::read(queries).map_err(|e| Error::io(e, "cannot read queries", queries))?,
    )?;
    // Queries often revisit an episode: read each once.
    let mut episodes: BTreeMap<u64, EpisodeData> = BTreeMap::new();
    for q in qs {
        let index = q["episode"].as_u64().ok_or_else(|| {
            Error::Invalid(format!(
                "query {q} names no episode: give its episode_index, e.g. {{\"episode\": 0, \"t_k\": 10}}"
            ))
        })?;
        let e = match episodes.entry(index) {
            Entry::Occupied(o) => o.into_mut(),
            Entry::Vacant(v) => v.insert(ds.episode(index)?),
        };
        let o = e.observation(&query_of(&q)?)?;
        writeln!(out, "{}", observation_line(e.entry.episode_index, &o))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// One query object; absent fields take the defaults the README documents.
fn query_of(q: &serde_json::Value) -> anyhow::Result<Query> {
    let get = |k: &str| q.get(k).and_then(|v| v.as_u64());
    let t_win = q
        .get("t_win")
        .and_then(|v| {
            v.as_str()
                .map(str::to_string)
                .or_else(|| v.as_f64().map(|f| f.to_string()))
        })
        .unwrap_or_else(|| "4".into())
        .parse()
        .map_err(Error::Invalid)?;
    // A step index is a non-negative integer: -5 or 2.5 is refused, not read as 0.
    // A query without its step is refused, not read as step 0.
    let t_k = match q.get("t_k") {
        None => {
            return Err(Error::Invalid(format!(
                "query {q} has no t_k: give the decision step, e.g. {{\"episode\": 0, \"t_k\": 10}}"
            ))
            .into())
        }
        Some(v) => v
            .as_u64()
            .ok_or_else(|| Error::Invalid(format!("t_k = {v} is not a step index (0 or more)")))?,
    };
    Ok(Query {
        t_k,
        tau_sys: get("tau_sys").unwrap_or(0),
        t_win,
        prev_t_k: get("prev_t_k"),
        next_t_k: get("next_t_k"),
        packet: get("packet").unwrap_or(640) as usize,
        horizon: get("horizon").unwrap_or(32) as usize,
        state_column: None,
        action_column: None,
        augment: None,
    })
}

/// The observation as one JSON line: arrays as sha256 of their little-endian float32
/// bytes (bit-exact, and small), frames as sha256 of their encoded bytes.
fn observation_line(episode: u64, o: &Observation) -> serde_json::Value {
    let frames: Vec<serde_json::Value> = o
        .frames
        .iter()
        .map(|(k, b)| serde_json::json!([k, hex::encode(sha2::Sha256::digest(b))]))
        .collect();
    let digest = |v: &mut dyn Iterator<Item = f32>| {
        let bytes: Vec<u8> = v.flat_map(f32::to_le_bytes).collect();
        serde_json::json!({"len": bytes.len() / 4, "sha256": hex::encode(sha2::Sha256::digest(&bytes))})
    };
    serde_json::json!({
        "episode": episode, "t_k": o.t_k, "tbar": o.tbar, "frames": frames, "state": o.state,
        "instruction": o.instruction, "packet_samples": o.packet_samples, "action_valid": o.action_valid,
        "audio_window": digest(&mut o.audio_window.iter().copied()),
        "packets": digest(&mut o.packets.iter().flatten().copied()),
        "future_audio": digest(&mut o.future_audio.iter().copied()),
        "actions": digest(&mut o.actions.iter().flatten().copied()),
    })
}
