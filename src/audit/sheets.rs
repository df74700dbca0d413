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
        std::fs::create_dir_all(dir).map_err(|e| Error::io(e, "cannot create a folder", dir))?;
    }
    atomic::write(path, bytes).map_err(|e| Error::io(e, "cannot write", path))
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
            csv.write_record([&key.audit_id, &a.name, &v.id, &v.dataset, "", "", ""])
                .map_err(to_invalid)?;
        }
        let csv = csv
            .into_inner()
            .map_err(|e| Error::Invalid(e.to_string()))?;
        write(&dir.join(&a.name).join("sheet.csv"), &csv)?;
        // JSON inside <script>: a "</" in an instruction must not close the element.
        let items = serde_json::to_string(&ordered)
            .map_err(|e| Error::Invalid(e.to_string()))?
            .replace("</", "<\\/");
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
/// video at `media_url` + `<item>.mp4` (by default Label Studio's local-files URL with its
/// document root at the audit folder). No predictions: the audit is blind.
pub fn write_label_studio(
    dir: &Path,
    key: &Key,
    views: &[ItemView],
    media_url: &str,
) -> Result<()> {
    let tasks: Vec<serde_json::Value> = views
        .iter()
        .map(|v| {
            serde_json::json!({"data": {
                "video": format!("{media_url}{}.mp4", v.id),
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
