//! ARCHITECTURE.md stays true: it names every module and only modules that exist, and the
//! import rules it states (no circles between files, the stage layering) hold in the source.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::util;

/// Every `.rs` file under `src/`, relative to the repo (`src/pipeline/run.rs`).
fn source_files() -> BTreeSet<String> {
    fn walk(dir: &Path, root: &Path, out: &mut BTreeSet<String>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, root, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.insert(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(&util::repo().join("src"), &util::repo(), &mut out);
    out
}

/// Backticked `src/...` paths in a text.
fn named_paths(text: &str) -> BTreeSet<String> {
    text.split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| s.starts_with("src/") && s.ends_with(".rs"))
        .map(str::to_string)
        .collect()
}

#[test]
fn architecture_names_every_module_and_only_real_ones() {
    let text = std::fs::read_to_string(util::repo().join("ARCHITECTURE.md")).unwrap();
    let named = named_paths(&text);
    let files = source_files();
    let missing: Vec<_> = named.difference(&files).collect();
    let unnamed: Vec<_> = files.difference(&named).collect();
    assert!(
        missing.is_empty(),
        "ARCHITECTURE.md names modules that do not exist: {missing:?}"
    );
    assert!(
        unnamed.is_empty(),
        "modules ARCHITECTURE.md does not name: {unnamed:?}"
    );
}

/// The library module a file is (`pipeline::phases` for `src/pipeline/phases/mod.rs`), or
/// None for the binary's files.
fn module_of(file: &str) -> Option<String> {
    let rel = file.strip_prefix("src/")?.strip_suffix(".rs")?;
    if rel == "main" || rel == "cli" || rel.starts_with("commands") {
        return None;
    }
    if rel == "lib" {
        return Some(String::new());
    }
    Some(rel.strip_suffix("/mod").unwrap_or(rel).replace('/', "::"))
}

/// Library files each library file imports (`crate::a::b`, `super::x`), by module path.
fn import_graph() -> BTreeMap<String, BTreeSet<String>> {
    let files = source_files();
    let modules: BTreeSet<String> = files.iter().filter_map(|f| module_of(f)).collect();
    // The longest module that is a prefix of `path` (a path may end in an item).
    let resolve = |path: &[String]| -> Option<String> {
        (1..=path.len())
            .rev()
            .map(|k| path[..k].join("::"))
            .find(|m| modules.contains(m))
    };
    let mut graph = BTreeMap::new();
    for f in &files {
        let Some(me) = module_of(f) else { continue };
        let text = std::fs::read_to_string(util::repo().join(f)).unwrap();
        // Comments name modules too; only code counts, and only the module's own: an inline
        // `mod tests` (whose `super` is this file) may use anything.
        let text = text.split("#[cfg(test)]\nmod tests").next().unwrap_or("");
        let code: String = text
            .lines()
            .map(|l| l.split("//").next().unwrap_or(""))
            .collect::<Vec<_>>()
            .join("\n");
        let is_dir_mod = f.ends_with("/mod.rs") || f == "src/lib.rs";
        // `super` is the module above this one, whether this file is a mod.rs or not.
        let mut above: Vec<String> = me.split("::").map(str::to_string).collect();
        above.pop();
        let mut deps = BTreeSet::new();
        for (anchor, base) in [("crate::", Vec::new()), ("super::", above.clone())] {
            for (i, _) in code.match_indices(anchor) {
                // Skip `crate::` inside a longer word (e.g. `openx_sound_crate::`).
                if code[..i].ends_with(|c: char| c.is_alphanumeric() || c == '_') {
                    continue;
                }
                let rest = &code[i + anchor.len()..];
                let mut path = base.clone();
                let mut tail = rest;
                loop {
                    let ident: String = tail
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    if ident.is_empty() {
                        break;
                    }
                    path.push(ident.clone());
                    tail = &tail[ident.len()..];
                    match tail.strip_prefix("::") {
                        Some(t) => tail = t,
                        None => break,
                    }
                }
                // `a::{b, c::d}`: each first segment of the group.
                let mut targets = vec![path.clone()];
                if let Some(group) = tail.strip_prefix('{') {
                    let group = group.split('}').next().unwrap_or("");
                    for item in group.split(',') {
                        let first: String = item
                            .trim()
                            .chars()
                            .take_while(|c| c.is_alphanumeric() || *c == '_')
                            .collect();
                        if !first.is_empty() && first != "self" {
                            let mut p = path.clone();
                            p.push(first);
                            targets.push(p);
                        }
                    }
                }
                for t in targets {
                    if let Some(m) = resolve(&t) {
                        if m != me && !m.is_empty() {
                            deps.insert(m);
                        }
                    }
                }
            }
        }
        // A folder's mod.rs using its own children (`child::item`, with no `crate::` or
        // `super::` before it) is an import too: a circle may run through it.
        if is_dir_mod {
            for (i, _) in code.match_indices("::") {
                let ident: String = code[..i]
                    .chars()
                    .rev()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect::<String>()
                    .chars()
                    .rev()
                    .collect();
                let before = code[..i - ident.len()].chars().next_back();
                if ident.is_empty() || before == Some(':') {
                    continue;
                }
                let child = if me.is_empty() {
                    ident.clone()
                } else {
                    format!("{me}::{ident}")
                };
                if modules.contains(&child) {
                    deps.insert(child);
                }
            }
        }
        graph.insert(me, deps);
    }
    graph
}

/// Whether `a` and `b` are a folder's mod.rs and one of its own files (either way round).
fn parent_and_child(a: &str, b: &str) -> bool {
    let (up, down) = if a.len() < b.len() { (a, b) } else { (b, a) };
    let rest = if up.is_empty() {
        Some(down)
    } else {
        down.strip_prefix(up).and_then(|r| r.strip_prefix("::"))
    };
    rest.is_some_and(|r| !r.contains("::"))
}

/// A shortest path of imports from `from` to `to`, if any.
fn import_path(
    graph: &BTreeMap<String, BTreeSet<String>>,
    from: &str,
    to: &str,
) -> Option<Vec<String>> {
    let mut prev: BTreeMap<String, String> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([from.to_string()]);
    let mut seen = BTreeSet::from([from.to_string()]);
    while let Some(m) = queue.pop_front() {
        if m == to {
            let mut path = vec![m.clone()];
            while let Some(p) = prev.get(path.last().unwrap()) {
                path.push(p.clone());
            }
            path.reverse();
            return Some(path);
        }
        for d in graph.get(&m).into_iter().flatten() {
            if seen.insert(d.clone()) {
                prev.insert(d.clone(), m.clone());
                queue.push_back(d.clone());
            }
        }
    }
    None
}

/// Import circles between files: every edge of one that is not a mod.rs and its own child
/// using each other (the one circle a folder is allowed: it composes its files, they use
/// its types).
fn import_circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let mut circles = Vec::new();
    for (m, deps) in graph {
        for d in deps {
            if parent_and_child(m, d) {
                continue;
            }
            if let Some(back) = import_path(graph, d, m) {
                circles.push(format!("{m} -> {}", back.join(" -> ")));
            }
        }
    }
    circles
}

#[test]
fn no_import_circles_between_files() {
    let graph = import_graph();
    // The graph must see the imports it checks, or this test proves nothing: `crate::`,
    // `super::` and a mod.rs's use of its own files.
    assert!(graph["transform::runtime"].contains("transform::pack"));
    assert!(graph["pipeline::phases::finalize"].contains("pipeline::phases::claim"));
    assert!(graph["source::remote"].contains("source::remote::cache"));
    assert!(graph["source::shard"].contains("source::tfrecord"));
    // The rule finds a circle through a folder (the one the remote cache once made) and
    // allows a folder and its own file using each other.
    let mut planted = graph.clone();
    planted
        .get_mut("source::tfrecord")
        .unwrap()
        .insert("source::remote".into());
    let found = import_circles(&planted);
    assert!(
        found
            .iter()
            .any(|c| c.starts_with("source::tfrecord -> source::remote")),
        "{found:?}"
    );
    assert!(graph["source::remote::cache"].contains("source::remote"));
    let circles = import_circles(&graph);
    assert!(circles.is_empty(), "import circles: {circles:#?}");
}

#[test]
fn stages_import_only_downward() {
    let graph = import_graph();
    let rules: [(&str, &[&str]); 7] = [
        (
            "source",
            &["transform", "sink", "pipeline", "loader", "report"],
        ),
        // Encoding serves the audit and the exports, and knows neither.
        (
            "media",
            &["audit", "export", "sink", "pipeline", "loader", "report"],
        ),
        // Neither the exports nor the audit may break the other.
        ("export", &["audit"]),
        ("audit", &["export"]),
        ("transform", &["sink", "pipeline", "loader", "report"]),
        ("loader", &["pipeline", "transform", "source", "report"]),
        (
            "time",
            &["source", "transform", "sink", "pipeline", "loader"],
        ),
    ];
    let mut broken = Vec::new();
    for (m, deps) in &graph {
        for (layer, forbidden) in &rules {
            if m == layer || m.starts_with(&format!("{layer}::")) {
                for d in deps {
                    let top = d.split("::").next().unwrap_or("");
                    if forbidden.contains(&top) {
                        broken.push(format!("{m} imports {d}"));
                    }
                }
            }
        }
    }
    assert!(broken.is_empty(), "layering broken: {broken:?}");
}

#[test]
fn the_plans_rooms_import_only_downward() {
    let graph = import_graph();
    // Bottom up: each room may import only rooms before it in this list.
    let order = [
        "data", "limits", "seed", "notes", "shards", "select", "camera", "read",
    ];
    let rooms: BTreeSet<String> = graph
        .keys()
        .filter_map(|m| m.strip_prefix("pipeline::plan::"))
        .map(str::to_string)
        .collect();
    assert_eq!(
        rooms,
        order.iter().map(|r| r.to_string()).collect(),
        "a room of src/pipeline/plan/ is missing from this test's order"
    );
    assert!(graph["pipeline::plan::read"].contains("pipeline::plan::select"));
    let mut broken = Vec::new();
    for (i, room) in order.iter().enumerate() {
        for d in &graph[&format!("pipeline::plan::{room}")] {
            let Some(other) = d.strip_prefix("pipeline::plan") else {
                continue;
            };
            let other = other.trim_start_matches("::");
            let below = order[..i].contains(&other);
            if !below {
                broken.push(format!("plan::{room} imports plan::{other}"));
            }
        }
    }
    assert!(
        broken.is_empty(),
        "upward imports in src/pipeline/plan/: {broken:?}"
    );
}

/// Backticked paths under `dir/` ending in `ext` in a text.
fn named_under(text: &str, dir: &str, ext: &str) -> BTreeSet<String> {
    text.split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| s.starts_with(dir) && s.ends_with(ext))
        .map(str::to_string)
        .collect()
}

/// Files in one folder of the repo (one level, or `dir/x/mod.rs` for a bench's helpers).
fn files_under(dir: &str, ext: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for e in std::fs::read_dir(util::repo().join(dir)).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if e.path().is_dir() {
            if e.path().join("mod.rs").is_file() {
                out.insert(format!("{dir}{name}/mod.rs"));
            }
        } else if name.ends_with(ext) {
            out.insert(format!("{dir}{name}"));
        }
    }
    out
}

#[test]
fn architecture_names_every_bench_and_manifest_and_only_real_ones() {
    let text = std::fs::read_to_string(util::repo().join("ARCHITECTURE.md")).unwrap();
    for (dir, ext) in [("benches/", ".rs"), ("manifests/", ".yaml")] {
        let named = named_under(&text, dir, ext);
        let files = files_under(dir, ext);
        let missing: Vec<_> = named.difference(&files).collect();
        let unnamed: Vec<_> = files.difference(&named).collect();
        assert!(
            missing.is_empty(),
            "ARCHITECTURE.md names {dir} files that do not exist: {missing:?}"
        );
        assert!(
            unnamed.is_empty(),
            "{dir} files ARCHITECTURE.md does not name: {unnamed:?}"
        );
    }
    // Every bench is one Cargo.toml declares, so `cargo bench --bench NAME` works as named.
    let cargo = std::fs::read_to_string(util::repo().join("Cargo.toml")).unwrap();
    for bench in files_under("benches/", ".rs") {
        let Some(name) = bench
            .strip_prefix("benches/")
            .and_then(|b| b.strip_suffix(".rs"))
            .filter(|b| !b.contains('/'))
        else {
            continue;
        };
        assert!(
            cargo.contains(&format!("name = \"{name}\"")),
            "benches/{name}.rs has no [[bench]] in Cargo.toml"
        );
    }
}

#[test]
fn installing_the_python_loader_leaves_nothing_untracked() {
    // `pip install ./python` builds in the tree: git must ignore what it leaves there.
    for path in [
        "python/build/lib/x.py",
        "python/openx_sound.egg-info/PKG-INFO",
    ] {
        let ignored = std::process::Command::new("git")
            .args(["check-ignore", "-q", "--no-index", path])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .status()
            .unwrap();
        assert!(ignored.success(), "{path} is not ignored by git");
    }
}

#[test]
fn user_facing_text_cites_only_documents_the_repo_holds() {
    // The documents the project was planned from are not in a user's clone: user-facing text
    // (help, messages, README, the Python package, audit pages) points to docs/ instead.
    let repo = util::repo();
    let mut texts: Vec<(String, String)> = source_files()
        .into_iter()
        .map(|f| (f.clone(), std::fs::read_to_string(repo.join(&f)).unwrap()))
        .collect();
    for f in [
        "README.md",
        "python/openx_sound/loader.py",
        "python/openx_sound/__init__.py",
        "audit/GUIDE.md",
        "audit/annotator.html",
    ] {
        if let Ok(t) = std::fs::read_to_string(repo.join(f)) {
            texts.push((f.to_string(), t));
        }
    }
    let foreign = [
        "spec §",
        "spec.md",
        "models.md",
        "formats-rlds.md",
        "formats-consumers.md",
        "deps.md",
        "engines.md",
        "style.md",
        "../shared",
    ];
    let mut cited = BTreeSet::new();
    for (file, text) in &texts {
        for f in foreign {
            assert!(!text.contains(f), "{file} cites {f:?}, which no clone has");
        }
        // docs/NAME.md as this repo's path (not a path inside another project's name).
        for (i, _) in text.match_indices("docs/") {
            let before = text[..i].chars().next_back().unwrap_or(' ');
            let rest = &text[i..];
            let end = rest.find(".md").map(|e| e + 3);
            if let (true, Some(end)) = (matches!(before, ' ' | '(' | '`' | '[' | '\n'), end) {
                let path = &rest[..end];
                if path[5..end - 3]
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
                    && !text[..i].ends_with("high-level-robot-planner ")
                {
                    cited.insert((file.clone(), path.to_string()));
                }
            }
        }
    }
    assert!(cited.len() >= 5, "{cited:?}");
    for (file, path) in &cited {
        assert!(
            repo.join(path).is_file(),
            "{file} cites {path}, which does not exist"
        );
    }
}

#[test]
fn the_readme_is_short_shows_its_pictures_and_links_every_docs_page() {
    // A researcher reads it in a minute: what it is, the two commands, pictures, the flow,
    // the commands, links; the reference lives in docs/, every page of it linked here.
    let repo = util::repo();
    let readme = std::fs::read_to_string(repo.join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(lines <= 200, "README.md is {lines} lines");
    for section in [
        "## Two commands",
        "## What it makes",
        "## How data flows",
        "## Commands",
        "## Documentation",
    ] {
        assert!(readme.contains(section), "README.md has no {section:?}");
    }
    let pictures: Vec<&str> = readme
        .match_indices("](")
        .filter(|(i, _)| {
            readme[..*i]
                .rfind("![")
                .is_some_and(|b| !readme[b..*i].contains('\n'))
        })
        .filter_map(|(i, _)| readme[i + 2..].split(')').next())
        .collect();
    assert!(pictures.len() >= 2, "{pictures:?}");
    for p in &pictures {
        assert!(
            repo.join(p).is_file(),
            "README.md shows {p}, which does not exist"
        );
    }
    assert!(readme.contains("```mermaid"), "no data-flow picture");
    for e in std::fs::read_dir(repo.join("docs")).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if name.ends_with(".md") {
            assert!(
                readme.contains(&format!("(docs/{name})")),
                "README.md does not link docs/{name}"
            );
        }
    }
}

/// Every key a schema's object `node` allows, dotted (`datasets[].episodes.ids`).
fn schema_keys(node: &serde_json::Value, prefix: &str, out: &mut BTreeSet<String>) {
    for (k, v) in node["properties"].as_object().into_iter().flatten() {
        let key = format!("{prefix}{k}");
        out.insert(key.clone());
        schema_keys(v, &format!("{key}."), out);
        if v["type"] == "array" {
            schema_keys(&v["items"], &format!("{key}[]."), out);
        }
    }
}

/// Every key a YAML document uses, dotted the same way.
fn yaml_keys(v: &serde_json::Value, prefix: &str, out: &mut BTreeSet<String>) {
    match v {
        serde_json::Value::Object(o) => {
            for (k, x) in o {
                let key = format!("{prefix}{k}");
                out.insert(key.clone());
                yaml_keys(x, &format!("{key}."), out);
            }
        }
        serde_json::Value::Array(a) => {
            let p = format!("{}[].", prefix.trim_end_matches('.'));
            for x in a {
                yaml_keys(x, &p, out);
            }
        }
        _ => {}
    }
}

#[test]
fn the_example_manifest_has_every_key_and_the_schema_says_the_parsers_defaults() {
    let schema: serde_json::Value = serde_json::from_slice(
        &std::fs::read(util::repo().join("schemas/manifest.schema.json")).unwrap(),
    )
    .unwrap();
    let mut want = BTreeSet::new();
    schema_keys(&schema, "", &mut want);
    let text =
        std::fs::read_to_string(util::repo().join("manifests/oxe_subset.example.yaml")).unwrap();
    let doc: serde_json::Value = serde_saphyr::from_str(&text).unwrap();
    let mut have = BTreeSet::new();
    yaml_keys(&doc, "", &mut have);
    let missing: Vec<&String> = want.difference(&have).collect();
    assert!(missing.is_empty(), "the example manifest lacks {missing:?}");
    // The default the parser takes for `splits` (train only: tests/build.rs builds it).
    let splits = &schema["properties"]["datasets"]["items"]["properties"]["splits"]["description"];
    assert!(splits.as_str().unwrap().contains("train only"), "{splits}");
}

#[test]
fn the_readme_command_table_names_every_option_of_every_command() {
    let readme = std::fs::read_to_string(util::repo().join("README.md")).unwrap();
    let commands = [
        "inspect",
        "plan",
        "calibrate",
        "build",
        "validate",
        "observe",
        "synth",
        "dump",
        "make-sample",
        "audit",
        "sync-check",
        "datasets",
        "sources",
        "export",
    ];
    let mut missing = Vec::new();
    for c in commands {
        let (_, help, _) = util::run(&[c, "--help"]);
        let row = readme
            .lines()
            .find(|l| {
                l.starts_with(&format!("| `openx-sound {c} "))
                    || l.starts_with(&format!("| `openx-sound {c}`"))
            })
            .unwrap_or_else(|| panic!("README has no row for {c}"));
        for opt in help
            .lines()
            // Option lines only ("  -j, --jobs <N>", "      --pack <DIR>"), not prose
            // that mentions a flag of another command or of cargo.
            .filter(|l| {
                let t = l.trim_start().as_bytes();
                t.starts_with(b"--") || (t.len() > 2 && t[0] == b'-' && t[2] == b',')
            })
            .filter_map(|l| l.trim_start().split_once("--").map(|(_, r)| r))
            .map(|r| {
                r.split(|ch: char| !(ch.is_ascii_alphanumeric() || ch == '-'))
                    .next()
                    .unwrap_or("")
            })
            .filter(|o| !o.is_empty() && *o != "help" && *o != "quiet")
        {
            if !row.contains(&format!("--{opt}")) {
                missing.push(format!("{c} --{opt}"));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "README's command table lacks {missing:?}"
    );
}

/// docs/quickstart.md's first real build: a manifest the tool reads, ten episodes of an OXE
/// dataset in the public bucket, at a rate the registry knows (no control_hz to look up).
#[test]
fn the_quickstart_manifest_reads_ten_episodes_in_place() {
    let path = util::repo().join("manifests/quickstart.yaml");
    let m = openx_sound::manifest::Manifest::load(&path).unwrap();
    assert_eq!(m.datasets.len(), 1);
    let d = &m.datasets[0];
    let url = d.path.to_string_lossy().to_string();
    assert!(url.starts_with("gs://gresearch/robotics/"), "{url}");
    let name = url.split('/').nth_back(1).unwrap();
    assert!(
        openx_sound::source::registry::lookup(name).is_some(),
        "{name} has no registry rate"
    );
    assert_eq!(d.episodes.ranges, vec!["0..10".to_string()]);
    let docs = std::fs::read_to_string(util::repo().join("docs/quickstart.md")).unwrap();
    assert!(docs.contains("manifests/quickstart.yaml") && docs.contains(name));
    let readme = std::fs::read_to_string(util::repo().join("README.md")).unwrap();
    let first_screen: String = readme.lines().take(30).collect::<Vec<_>>().join("\n");
    assert!(
        first_screen.contains("(docs/quickstart.md)"),
        "the README's first screen links the quickstart"
    );
}
