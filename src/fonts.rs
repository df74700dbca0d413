//! The one font every drawn figure uses, embedded, so pictures and plots are the same bytes on
//! every machine (DejaVu fonts licence beside the file).

use std::sync::OnceLock;

use plotters::style::FontStyle;

static FONT: &[u8] = include_bytes!("../audit/fonts/DejaVuSansMono.ttf");

/// The family the audit's PNG pictures draw with.
pub const PICTURE: &str = "oxs-mono";
/// The family the report's SVG plots name: a browser shows its own monospace font, and the
/// layout (label widths) is measured with the embedded one, whose metrics are monospace too.
pub const SVG: &str = "monospace";

/// Registers the embedded font under both families, once per process.
pub fn register() -> Result<(), String> {
    static OK: OnceLock<bool> = OnceLock::new();
    let ok = *OK.get_or_init(|| {
        [PICTURE, SVG]
            .iter()
            .all(|f| plotters::style::register_font(f, FontStyle::Normal, FONT).is_ok())
    });
    if ok {
        Ok(())
    } else {
        Err("the embedded font does not parse".to_string())
    }
}
