//! `openx-sound datasets`: the OXE registry (every dataset's versions, rate, main camera, state and action keys, quirks).

use std::io::Write as _;
use std::process::ExitCode;

use openx_sound::source::registry;

pub fn run(json: bool) -> anyhow::Result<ExitCode> {
    let entries = registry::entries();
    let mut out = std::io::stdout().lock();
    if json {
        let list: Vec<serde_json::Value> = entries
            .iter()
            .map(|e| {
                let mut v = serde_json::to_value(e).unwrap_or_default();
                // The rate as an exact fraction too, as the build uses it.
                if let Ok(r) = e.hz.parse::<openx_sound::time::Rate>() {
                    v["hz_fraction"] = serde_json::json!([r.num(), r.den()]);
                }
                v["bucket"] = serde_json::json!(e
                    .versions
                    .iter()
                    .map(|ver| format!("gs://gresearch/robotics/{}/{ver}", e.name))
                    .collect::<Vec<_>>());
                v
            })
            .collect();
        serde_json::to_writer_pretty(&mut out, &list)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(
        out,
        "{:<64} {:<7} {:>6}  {:<34} state | action | quirks",
        "dataset", "version", "Hz", "main camera"
    )?;
    for e in entries {
        let or_dash = |v: &[&str]| {
            if v.is_empty() {
                "-".to_string()
            } else {
                v.join(", ")
            }
        };
        writeln!(
            out,
            "{:<64} {:<7} {:>6}  {:<34} {} | {}{}",
            e.name,
            e.versions.first().copied().unwrap_or("-"),
            e.hz,
            e.cameras.first().copied().unwrap_or("-"),
            or_dash(e.state),
            or_dash(e.action),
            if e.quirks.is_empty() {
                String::new()
            } else {
                format!(" | {}", e.quirks)
            }
        )?;
    }
    writeln!(
        out,
        "{} datasets; rates from RDT's and LeRobot's OXE tables (--json for every field and its source)",
        entries.len()
    )?;
    Ok(ExitCode::SUCCESS)
}
