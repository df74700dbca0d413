//! What the annotators get: per annotator a blank CSV sheet and a self-contained page (the
//! preview, the picture and the questions side by side, answers kept in the browser's
//! localStorage, exported as the same CSV), and the same sample as a Label Studio project.
//! Nothing here names the episode behind an item, the automatic verdict or a control.

use std::path::Path;

use serde::Serialize;

use crate::atomic;
use crate::audit::key::{Key, QUESTIONS};
use crate::error::{Error, Result};

/// The page template (`audit/annotator.html`).
const PAGE: &str = include_str!("../../audit/annotator.html");
/// The annotator guide the page points to, copied beside it (`audit/GUIDE.md`).
const GUIDE: &str = include_str!("../../audit/GUIDE.md");
/// The Label Studio labeling config (`audit/label-studio.xml`).
pub const LABEL_STUDIO_CONFIG: &str = include_str!("../../audit/label-studio.xml");

/// The sheet's columns, in order; `audit score` requires exactly these.
pub const COLUMNS: [&str; 7] = [
    "audit_id",
    "annotator",
    "item_id",
    "dataset",
    QUESTIONS[0],
    QUESTIONS[1],
    "notes",
];

/// What an annotator is shown of one item.
#[derive(Debug, Clone, Serialize)]
pub struct ItemView {
    pub id: String,
    pub dataset: String,
    pub instruction: Option<String>,
    pub steps: u64,
    /// The control rate, as a decimal.
    pub fps: String,
    pub video: String,
    pub picture: String,
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        crate::paths::create_dirs(dir).map_err(|e| Error::io(e, "cannot create a folder", dir))?;
    }
    atomic::write(path, bytes).map_err(|e| Error::io(e, "cannot write", path))
}

/// `value` as JSON that is safe inside an HTML `<script>`: every `<`, `>` and `&` escaped
/// (`\u003c`...), so no text (`</script>`, `<!--`, `<script`, `]]>`) can end the element or
/// switch the parser's state. JSON syntax has none of them outside strings.
pub fn script_json(value: &impl serde::Serialize) -> Result<String> {
    let json = serde_json::to_string(value).map_err(|e| Error::Invalid(e.to_string()))?;
    Ok(json
        .replace('<', "\\u003c")
        .replace('>', "\\u003e")
        .replace('&', "\\u0026"))
}

/// Characters that make a spreadsheet read a cell as a formula when it starts with one.
const FORMULA_START: [char; 6] = ['=', '+', '-', '@', '\t', '\r'];

/// A cell as a sheet holds it: one starting like a formula gets a leading `'`, which
/// spreadsheets show as text (the page's Export CSV does the same; scoring strips it).
pub fn sheet_cell(v: &str) -> std::borrow::Cow<'_, str> {
    if v.starts_with(FORMULA_START) {
        format!("'{v}").into()
    } else {
        v.into()
    }
}

/// The value of a sheet's cell: [`sheet_cell`] undone.
pub fn cell_value(v: &str) -> &str {
    match v.strip_prefix('\'') {
        Some(rest) if rest.starts_with(FORMULA_START) => rest,
        _ => v,
    }
}

/// Writes `annotator-K/sheet.csv`, `annotator-K/index.html` and the guide it cites
/// (`annotator-K/GUIDE.md`) for every annotator of `key`;
/// `views` holds every item, in key order.
pub fn write_annotator_sheets(dir: &Path, key: &Key, views: &[ItemView]) -> Result<()> {
    for a in &key.annotators {
        let ordered: Vec<ItemView> = a
            .items
            .iter()
            .filter_map(|id| views.iter().find(|v| &v.id == id))
            .map(|v| ItemView {
                // The page lives one folder down from the media.
                video: format!("../{}", v.video),
                picture: format!("../{}", v.picture),
                ..v.clone()
            })
            .collect();
        let mut csv = csv::WriterBuilder::new().from_writer(Vec::new());
        let to_invalid = |e: csv::Error| Error::Invalid(e.to_string());
        csv.write_record(COLUMNS).map_err(to_invalid)?;
        for v in &ordered {
            let row = [&key.audit_id, &a.name, &v.id, &v.dataset, "", "", ""];
            csv.write_record(row.map(|c| sheet_cell(c).into_owned()))
                .map_err(to_invalid)?;
        }
        let csv = csv
            .into_inner()
            .map_err(|e| Error::Invalid(e.to_string()))?;
        write(&dir.join(&a.name).join("sheet.csv"), &csv)?;
        let items = script_json(&ordered)?;
        let page = PAGE
            .replace("__AUDIT_ID__", &key.audit_id)
            .replace("__ANNOTATOR__", &a.name)
            .replace("__ITEMS__", &items);
        write(&dir.join(&a.name).join("index.html"), page.as_bytes())?;
        write(&dir.join(&a.name).join("GUIDE.md"), GUIDE.as_bytes())?;
    }
    Ok(())
}

/// Writes `label-studio/config.xml` and `label-studio/tasks.json`: one task per item, the
/// video at `media_url` + `<item>.mp4` and its picture at `<item>.png` (by default Label
/// Studio's local-files URL with its document root at the audit folder and a Local Files
/// storage at `media/`, as `audit/label_studio_project.py` sets up). No predictions: the
/// audit is blind.
pub fn write_label_studio(
    dir: &Path,
    key: &Key,
    views: &[ItemView],
    media_url: &str,
) -> Result<()> {
    // Label Studio lists tasks by ID, that is in file order: sorted by the opaque item ids
    // (seeded digests), controls fall anywhere, never in a block at the end.
    let mut order: Vec<&ItemView> = views.iter().collect();
    order.sort_by(|a, b| a.id.cmp(&b.id));
    let tasks: Vec<serde_json::Value> = order
        .into_iter()
        .map(|v| {
            serde_json::json!({"data": {
                "video": format!("{media_url}{}.mp4", v.id),
                // The picture the page shows beside the clip (waveform, spectrogram, motion).
                "picture": format!("{media_url}{}.png", v.id),
                "item_id": v.id,
                "audit_id": key.audit_id,
                "dataset": v.dataset,
                "fps": v.fps.parse::<f64>().unwrap_or(0.0),
                "instruction": v.instruction.clone().unwrap_or_default(),
            }})
        })
        .collect();
    let mut bytes = serde_json::to_vec_pretty(&tasks).map_err(|e| Error::Invalid(e.to_string()))?;
    bytes.push(b'\n');
    write(&dir.join("label-studio").join("tasks.json"), &bytes)?;
    write(
        &dir.join("label-studio").join("config.xml"),
        LABEL_STUDIO_CONFIG.as_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_that_starts_like_a_formula_is_text_and_reads_back_as_written() {
        for v in ["=HYPERLINK(\"x\")", "+1", "-2", "@SUM(A1)", "\tx", "\rx"] {
            let cell = sheet_cell(v);
            assert_eq!(cell, format!("'{v}"));
            assert_eq!(cell_value(&cell), v);
        }
        for v in ["bridge", "'quoted", "a=b", ""] {
            assert_eq!(sheet_cell(v), v);
            assert_eq!(cell_value(v), v);
        }
    }

    #[test]
    fn json_in_a_script_has_no_angle_bracket_or_ampersand_and_parses_back() {
        let v = serde_json::json!({"a": "</script><!--<script>]]>&"});
        let s = script_json(&v).unwrap();
        assert!(!s.contains(['<', '>', '&']), "{s}");
        assert_eq!(serde_json::from_str::<serde_json::Value>(&s).unwrap(), v);
    }
}
