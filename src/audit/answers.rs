//! Filled sheets read back for `audit score`: our CSV (quoting, BOMs, CRLF) and Label
//! Studio's JSON export, each checked against the key, bounded by the audit's size.
//!
//! A sheet that is malformed or incomplete is an error naming its file, row and column:
//! never a figure computed from part of it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::audit::key::{Key, CHOICES, QUESTIONS};
use crate::audit::sheets::COLUMNS;
use crate::error::{Error, Result};

/// One annotator's answers to one item.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Answer {
    pub synchronized: String,
    pub relevant: String,
    pub notes: String,
}

/// One annotator's filled sheet.
#[derive(Debug, Clone)]
pub struct Sheet {
    pub annotator: String,
    pub file: PathBuf,
    pub answers: BTreeMap<String, Answer>,
}

fn bad(file: &Path, at: String) -> Error {
    Error::Invalid(format!("{}: {at}", file.display()))
}

/// Checks one answer value: one of the choices, lower-case, trimmed.
fn choice(v: &str) -> Option<String> {
    let v = v.trim().to_ascii_lowercase();
    CHOICES.contains(&v.as_str()).then_some(v)
}

/// Reads the sheets in `paths`: `.json` files as Label Studio exports (one sheet per
/// annotator in them), anything else as our CSV.
pub fn read_sheets(key: &Key, paths: &[PathBuf]) -> Result<Vec<Sheet>> {
    let mut sheets = Vec::new();
    for p in paths {
        if p.extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        {
            sheets.extend(read_label_studio(key, p)?);
        } else {
            sheets.push(read_csv(key, p)?);
        }
    }
    let mut seen = BTreeSet::new();
    for s in &sheets {
        if !seen.insert(s.annotator.clone()) {
            return Err(bad(
                &s.file,
                format!("annotator {:?} has a second sheet", s.annotator),
            ));
        }
    }
    if sheets.is_empty() {
        return Err(Error::Invalid("no sheets to score".into()));
    }
    Ok(sheets)
}

/// Every item must be answered once: names what is missing.
fn check_complete(key: &Key, file: &Path, answers: &BTreeMap<String, Answer>) -> Result<()> {
    let missing: Vec<&str> = key
        .items
        .iter()
        .map(|i| i.item_id.as_str())
        .filter(|id| !answers.contains_key(*id))
        .collect();
    if !missing.is_empty() {
        let shown: Vec<&str> = missing.iter().take(10).copied().collect();
        return Err(bad(
            file,
            format!(
                "incomplete: {} of {} items have no row ({}{})",
                missing.len(),
                key.items.len(),
                shown.join(", "),
                if missing.len() > 10 { ", ..." } else { "" }
            ),
        ));
    }
    Ok(())
}

/// Bytes a sheet or export may hold per item of the audit (a Label Studio task with two
/// annotations and notes is a few KB), beyond a fixed allowance: scoring's memory is bounded
/// by the audit, not by what a file claims.
const BYTES_PER_ITEM: u64 = 64 * 1024;
/// The longest notes field accepted, in characters.
pub const MAX_NOTES_CHARS: usize = 10_000;

/// Refuses a file larger than an audit of `key`'s size can fill, before reading it.
fn bounded_size(key: &Key, path: &Path) -> Result<()> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(e, "cannot read", path))?
        .len();
    let limit = (key.items.len() as u64 + 16) * BYTES_PER_ITEM;
    if len > limit {
        return Err(bad(
            path,
            format!(
                "{len} bytes is more than an audit of {} items can fill (at most {limit}): not this audit's sheet or export",
                key.items.len()
            ),
        ));
    }
    Ok(())
}

/// Refuses notes longer than [`MAX_NOTES_CHARS`].
fn bounded_notes(notes: String, at: &dyn Fn(String) -> Error) -> Result<String> {
    let n = notes.chars().count();
    if n > MAX_NOTES_CHARS {
        return Err(at(format!(
            "notes of {n} characters (at most {MAX_NOTES_CHARS})"
        )));
    }
    Ok(notes)
}

/// Our CSV sheet: exactly [`COLUMNS`], every row this audit's, every answer a choice.
pub fn read_csv(key: &Key, path: &Path) -> Result<Sheet> {
    bounded_size(key, path)?;
    let mut r = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_path(path)
        .map_err(|e| bad(path, format!("cannot read ({e})")))?;
    let header: Vec<String> = r
        .headers()
        .map_err(|e| bad(path, format!("row 1: {e}")))?
        .iter()
        .map(|h| h.trim_start_matches('\u{feff}').trim().to_string())
        .collect();
    if header != COLUMNS {
        let first_wrong = COLUMNS
            .iter()
            .enumerate()
            .find(|(i, c)| header.get(*i).map(String::as_str) != Some(**c));
        return Err(bad(
            path,
            match first_wrong {
                Some((i, c)) => format!(
                    "row 1, column {}: expected {c:?}, found {:?} (the header must be {})",
                    i + 1,
                    header.get(i).map_or("nothing", String::as_str),
                    COLUMNS.join(",")
                ),
                None => format!(
                    "row 1: {} columns, the sheet has {} (the header must be {})",
                    COLUMNS.len(),
                    header.len(),
                    COLUMNS.join(",")
                ),
            },
        ));
    }
    let mut annotator: Option<String> = None;
    let mut answers = BTreeMap::new();
    for (i, rec) in r.records().enumerate() {
        let row = i + 2;
        let rec = rec.map_err(|e| bad(path, format!("row {row}: {e}")))?;
        let field = |c: usize| {
            crate::audit::sheets::cell_value(rec.get(c).unwrap_or(""))
                .trim()
                .to_string()
        };
        let at = |c: usize, m: String| bad(path, format!("row {row}, column {}: {m}", COLUMNS[c]));
        if field(0) != key.audit_id {
            return Err(at(
                0,
                format!(
                    "audit {:?}, but the key is audit {:?}: this sheet belongs to another audit",
                    field(0),
                    key.audit_id
                ),
            ));
        }
        let name = field(1);
        if name.is_empty() {
            return Err(at(1, "empty".into()));
        }
        match &annotator {
            None => annotator = Some(name),
            Some(a) if *a != name => {
                return Err(at(1, format!("{name:?}, but the rows above are {a:?}")))
            }
            Some(_) => {}
        }
        let id = field(2);
        let Some(item) = key.item(&id) else {
            return Err(at(2, format!("{id:?} is not an item of this audit")));
        };
        if field(3) != item.dataset {
            return Err(at(
                3,
                format!("{:?}, but item {id} is from {:?}", field(3), item.dataset),
            ));
        }
        let pick = |c: usize| -> Result<String> {
            let v = field(c);
            if v.is_empty() {
                return Err(at(
                    c,
                    format!("no answer for item {id} (the sheet is incomplete)"),
                ));
            }
            choice(&v).ok_or_else(|| at(c, format!("{v:?} is not one of {}", CHOICES.join(", "))))
        };
        let a = Answer {
            synchronized: pick(4)?,
            relevant: pick(5)?,
            notes: bounded_notes(field(6), &|m| at(6, m))?,
        };
        if answers.insert(id.clone(), a).is_some() {
            return Err(at(2, format!("item {id} has a second row")));
        }
    }
    let annotator = annotator.ok_or_else(|| bad(path, "no rows".into()))?;
    check_complete(key, path, &answers)?;
    Ok(Sheet {
        annotator,
        file: path.to_path_buf(),
        answers,
    })
}

/// A Label Studio JSON export of this audit's project: one sheet per annotator in it.
pub fn read_label_studio(key: &Key, path: &Path) -> Result<Vec<Sheet>> {
    bounded_size(key, path)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(e, "cannot read", path))?;
    let tasks: Vec<serde_json::Value> = serde_json::from_slice(&bytes)
        .map_err(|e| bad(path, format!("not a Label Studio JSON export ({e})")))?;
    if tasks.len() > key.items.len() {
        return Err(bad(
            path,
            format!(
                "{} tasks, but the audit has {} items (one task each)",
                tasks.len(),
                key.items.len()
            ),
        ));
    }
    let mut by: BTreeMap<String, BTreeMap<String, Answer>> = BTreeMap::new();
    for (t, task) in tasks.iter().enumerate() {
        let at = |m: String| bad(path, format!("task {} : {m}", t + 1).replace(" :", ":"));
        let data = &task["data"];
        if data["audit_id"].as_str() != Some(key.audit_id.as_str()) {
            return Err(at(format!(
                "data.audit_id {}, but the key is audit {:?}: this export belongs to another audit",
                data["audit_id"], key.audit_id
            )));
        }
        let id = data["item_id"].as_str().unwrap_or_default().to_string();
        if key.item(&id).is_none() {
            return Err(at(format!(
                "data.item_id {id:?} is not an item of this audit"
            )));
        }
        for (k, ann) in task["annotations"]
            .as_array()
            .into_iter()
            .flatten()
            .enumerate()
        {
            if ann["was_cancelled"].as_bool() == Some(true) {
                continue;
            }
            let who = match &ann["completed_by"] {
                serde_json::Value::Object(o) => o
                    .get("email")
                    .and_then(|v| v.as_str())
                    .map(str::to_string)
                    .or_else(|| o.get("id").map(|v| v.to_string())),
                serde_json::Value::Null => None,
                v => Some(v.to_string()),
            }
            .ok_or_else(|| at(format!("annotation {} has no completed_by", k + 1)))?;
            let mut values: BTreeMap<String, String> = BTreeMap::new();
            for r in ann["result"].as_array().into_iter().flatten() {
                let name = r["from_name"].as_str().unwrap_or_default();
                let v = &r["value"];
                let text = v["choices"]
                    .get(0)
                    .or_else(|| v["text"].get(0))
                    .and_then(|x| x.as_str())
                    .unwrap_or_default();
                // Two answers to one question: which one the annotator meant is unknown.
                if values.insert(name.to_string(), text.to_string()).is_some() {
                    return Err(at(format!(
                        "item {id}, annotation {} by {who}: two answers to {name:?}",
                        k + 1
                    )));
                }
            }
            let pick = |q: &str| -> Result<String> {
                let v = values.get(q).cloned().unwrap_or_default();
                if v.is_empty() {
                    return Err(at(format!(
                        "item {id}, annotation {} by {who}: no answer to {q:?} (incomplete)",
                        k + 1
                    )));
                }
                choice(&v).ok_or_else(|| {
                    at(format!(
                        "item {id}, {q}: {v:?} is not one of {}",
                        CHOICES.join(", ")
                    ))
                })
            };
            let answer = Answer {
                synchronized: pick(QUESTIONS[0])?,
                relevant: pick(QUESTIONS[1])?,
                notes: bounded_notes(values.get("notes").cloned().unwrap_or_default(), &at)?,
            };
            if by
                .entry(format!("label-studio:{who}"))
                .or_default()
                .insert(id.clone(), answer)
                .is_some()
            {
                return Err(at(format!("item {id} is annotated twice by {who}")));
            }
        }
    }
    if by.is_empty() {
        return Err(bad(path, "no annotations".into()));
    }
    by.into_iter()
        .map(|(annotator, answers)| {
            check_complete(key, path, &answers)
                .map_err(|e| Error::Invalid(format!("{e} (annotator {annotator})")))?;
            Ok(Sheet {
                annotator,
                file: path.to_path_buf(),
                answers,
            })
        })
        .collect()
}
