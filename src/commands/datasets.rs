//! `openx-sound datasets`: the OXE registry (every dataset's versions, rate, main camera, state and action keys, quirks).

use std::io::Write as _;
use std::process::ExitCode;

use openx_sound::source::registry;

pub fn run(json: bool, wide: bool) -> anyhow::Result<ExitCode> {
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
                if let Some(p) = registry::published(e.name) {
                    v["published"] = p.to_json();
                }
                if let Some(r) = registry::robot(e.name) {
                    v["robot"] = robot_json(r);
                }
                v
            })
            .chain(unrated().map(|p| {
                let robot = registry::robot(p.name).map(robot_json);
                serde_json::json!({"name": p.name, "versions": [p.version], "hz": null, "hz_source": registry::no_rate(p.name), "published": p.to_json(), "robot": robot})
            }))
            .collect();
        serde_json::to_writer_pretty(&mut out, &list)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    let width = terminal_width();
    if wide {
        write_wide(&mut out, entries)?;
    } else {
        write_table(&mut out, entries, width)?;
    }
    let sources = format!(
        "{} datasets with rates, {} more builds published without; rates from RDT's and LeRobot's OXE tables and the OXE spreadsheet, episodes and sizes from each build's dataset_info.json (Berkeley's Bridge from public counts of it, named in --json), robots from OpenVLA's OXE configs as annotated by openx2lerobot, masses summed from published robot descriptions (--wide for every column, --json for every field and its source)",
        entries.len(),
        unrated().count()
    );
    writeln!(out, "\n{}", wrap(&sources, width.unwrap_or(PROSE), ""))?;
    Ok(ExitCode::SUCCESS)
}

/// Published episodes and size of a dataset, or dashes.
fn figures(name: &str) -> (String, String) {
    match registry::published(name) {
        Some(p) => (p.episodes().to_string(), gb(p.bytes())),
        None => ("-".to_string(), "-".to_string()),
    }
}

/// The default table: name, rate, episodes, size and main camera, sized to its content and
/// fitted to `width` (a name longer than its column on a line of its own, never cut). Builds
/// without a rate follow, each with its reason on its own line.
fn write_table(
    out: &mut impl std::io::Write,
    entries: &[registry::Entry],
    width: Option<usize>,
) -> std::io::Result<()> {
    let unrated: Vec<_> = unrated().collect();
    let names = entries
        .iter()
        .map(|e| e.name)
        .chain(unrated.iter().map(|p| p.name));
    let longest = names.map(|n| n.chars().count()).max().unwrap_or(7).max(7);
    let camera = entries
        .iter()
        .filter_map(|e| e.cameras.first())
        .map(|c| c.len())
        .max()
        .unwrap_or(11)
        .max(11);
    // Everything but the name: "  Hz(6) episodes(9) size(10)  camera".
    let rest = 1 + 6 + 1 + 9 + 1 + 10 + 2 + camera;
    let name_w = width.map_or(longest, |w| w.saturating_sub(rest).clamp(12, longest));
    // A name is typed into manifests, so it is never cut: one longer than its column
    // stands on its own line, its figures on the next.
    let row = |name: &str, hz: &str, episodes: &str, size: &str, cam: &str| {
        let (alone, name) = if name.chars().count() > name_w {
            (format!("{name}\n"), "")
        } else {
            (String::new(), name)
        };
        format!("{alone}{name:<name_w$} {hz:>6} {episodes:>9} {size:>10}  {cam}")
    };
    writeln!(
        out,
        "{}",
        row("dataset", "Hz", "episodes", "size", "main camera").trim_end()
    )?;
    for e in entries {
        let (episodes, size) = figures(e.name);
        let cam = e.cameras.first().copied().unwrap_or("-");
        writeln!(
            out,
            "{}",
            row(e.name, e.hz, &episodes, &size, cam).trim_end()
        )?;
    }
    for p in &unrated {
        let line = row(p.name, "-", &p.episodes().to_string(), &gb(p.bytes()), "-");
        writeln!(out, "{}", line.trim_end())?;
    }
    if !unrated.is_empty() {
        writeln!(
            out,
            "\nno control rate (set control_hz and camera in the manifest):"
        )?;
        for p in &unrated {
            let why = registry::no_rate(p.name).unwrap_or("no source gives one");
            let line = format!("  {}: {why}", p.name);
            writeln!(out, "{}", wrap(&line, width.unwrap_or(PROSE), "    "))?;
        }
    }
    Ok(())
}

/// Width prose lines are wrapped at when there is no terminal to fit.
const PROSE: usize = 100;

/// `text` wrapped at spaces to lines of at most `width` characters (a longer word stands
/// alone), continuation lines starting with `indent`.
fn wrap(text: &str, width: usize, indent: &str) -> String {
    let body = text.trim_start();
    let mut lines = Vec::new();
    let mut line = text[..text.len() - body.len()].to_string();
    let mut empty = true;
    for word in body.split_whitespace() {
        if !empty && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::replace(&mut line, indent.to_string()));
            empty = true;
        }
        if !empty {
            line.push(' ');
        }
        line.push_str(word);
        empty = false;
    }
    lines.push(line);
    lines.join("\n")
}

/// The terminal's width: `COLUMNS` when set, else the width of the terminal stdout is;
/// `None` when it is not a terminal (a pipe or a file gets whole names).
fn terminal_width() -> Option<usize> {
    if let Some(c) = std::env::var("COLUMNS").ok().and_then(|v| v.parse().ok()) {
        return Some(c);
    }
    // SAFETY: TIOCGWINSZ writes a winsize into the struct we own, on our stdout.
    let mut ws: libc::winsize = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::ioctl(libc::STDOUT_FILENO, libc::TIOCGWINSZ, &mut ws) } == 0;
    (ok && ws.ws_col > 0).then_some(ws.ws_col as usize)
}

/// Every column, unwrapped: the table before `--wide` existed.
fn write_wide(out: &mut impl std::io::Write, entries: &[registry::Entry]) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<64} {:<7} {:>6} {:>9} {:>10}  {:<22} {:<34} state | action | quirks",
        "dataset", "version", "Hz", "episodes", "size", "robot", "main camera"
    )?;
    for e in entries {
        let or_dash = |v: &[&str]| {
            if v.is_empty() {
                "-".to_string()
            } else {
                v.join(", ")
            }
        };
        let (episodes, size) = figures(e.name);
        writeln!(
            out,
            "{:<64} {:<7} {:>6} {episodes:>9} {size:>10}  {:<22} {:<34} {} | {}{}",
            e.name,
            e.versions.first().copied().unwrap_or("-"),
            e.hz,
            robot_cell(e.name),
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
    for p in unrated() {
        writeln!(
            out,
            "{:<64} {:<7} {:>6} {:>9} {:>10}  {:<22} {:<34} no rate: {}",
            p.name,
            p.version,
            "-",
            p.episodes(),
            gb(p.bytes()),
            robot_cell(p.name),
            "-",
            registry::no_rate(p.name).unwrap_or("no source gives one")
        )?;
    }
    Ok(())
}

/// A dataset's robot with its mass and both sources, for `--json`.
fn robot_json(robot: &str) -> serde_json::Value {
    serde_json::json!({"name": robot, "source": registry::ROBOT_SOURCE, "mass": registry::robot_mass(robot)})
}

/// "Franka (17.45 kg)", the robot alone when it has no recorded mass, "-" when unknown.
fn robot_cell(dataset: &str) -> String {
    match registry::robot(dataset) {
        Some(r) => match registry::robot_mass(r) {
            Some(m) => format!("{r} ({:.2} kg)", m.kg),
            None => r.to_string(),
        },
        None => "-".to_string(),
    }
}

/// Published builds of datasets the registry has no entry (no rate) for.
fn unrated() -> impl Iterator<Item = &'static registry::Published> {
    registry::published_builds()
        .iter()
        .filter(|p| registry::entry(p.name).is_none())
}

/// "340.9 GB", "0.7 GB".
fn gb(bytes: u64) -> String {
    format!("{:.1} GB", bytes as f64 / 1e9)
}
