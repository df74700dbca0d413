//! The report's plots, drawn with plotters' SVG backend (inline in report.html): histograms
//! of per-episode figures and bars of stage times, each with axes, ticks and labels.

use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;

use crate::fonts;

const W: u32 = 440;
const BLUE: RGBColor = RGBColor(0x4a, 0x78, 0xb5);
const GREEN: RGBColor = RGBColor(0x5b, 0x9a, 0x5b);

/// A histogram of the finite `values` in `bins` equal bins between their least and greatest,
/// with the count of episodes on the y-axis. No values, or all equal, is a sentence instead
/// of a chart: a lone bar on an invented axis says less than the value does.
pub fn histogram(title: &str, unit: &str, values: &[f64], bins: usize) -> String {
    let vals: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    let bins = bins.max(1);
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if vals.is_empty() {
        return format!(
            "<p class=\"plot-note\"><b>{}</b>: none of the episodes has a value.</p>",
            esc(title)
        );
    }
    if hi <= lo {
        return format!(
            "<p class=\"plot-note\"><b>{}</b>: {} in {}.</p>",
            esc(title),
            esc(&format!(
                "{}{}",
                short(lo),
                if unit.is_empty() {
                    String::new()
                } else {
                    format!(" {unit}")
                }
            )),
            if vals.len() == 1 {
                "the one episode".to_string()
            } else {
                format!("all {} episodes", vals.len())
            }
        );
    }
    let (lo, span) = (lo, hi - lo);
    let mut counts = vec![0u64; bins];
    for v in &vals {
        let b = (((v - lo) / span) * bins as f64).floor() as usize;
        counts[b.min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(0).max(1);
    let width = span / bins as f64;
    let x_desc = if unit.is_empty() {
        title.to_lowercase()
    } else {
        unit.to_string()
    };
    svg(title, (W, 210), |area| {
        let mut chart = ChartBuilder::on(area)
            .caption(title, (fonts::SVG, 13))
            .margin(6)
            .x_label_area_size(32)
            .y_label_area_size(44)
            .build_cartesian_2d(lo..lo + span, 0u64..top + top.div_ceil(10))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(6)
            .y_labels(5)
            .x_desc(x_desc)
            .y_desc("episodes")
            .x_label_formatter(&|x| short(*x))
            .label_style((fonts::SVG, 10))
            .axis_desc_style((fonts::SVG, 11))
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c > 0)
                    .map(|(i, &c)| {
                        let x0 = lo + i as f64 * width;
                        Rectangle::new([(x0, 0), (x0 + width * 0.95, c)], BLUE.filled())
                    }),
            )
            .map_err(|e| e.to_string())?;
        Ok(())
    })
}

/// Horizontal bars, one per item, in seconds.
pub fn bars(title: &str, items: &[(String, f64)]) -> String {
    let n = items.len().max(1);
    let top = items.iter().map(|(_, v)| *v).fold(0.0, f64::max).max(1e-9);
    let h = 60 + 22 * n as u32;
    svg(title, (W, h), |area| {
        let mut chart = ChartBuilder::on(area)
            .caption(title, (fonts::SVG, 13))
            .margin(6)
            .x_label_area_size(30)
            .y_label_area_size(120)
            .build_cartesian_2d(0.0..top * 1.15, (0..n - 1).into_segmented())
            .map_err(|e| e.to_string())?;
        let label = |v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => (n - 1)
                .checked_sub(*i)
                .and_then(|k| items.get(k))
                .map(|(k, _)| k.clone())
                .unwrap_or_default(),
            SegmentValue::Last => String::new(),
        };
        chart
            .configure_mesh()
            .disable_y_mesh()
            .light_line_style(WHITE)
            .x_labels(5)
            .y_labels(n)
            .x_desc("seconds")
            .y_label_formatter(&label)
            .x_label_formatter(&|x| short(*x))
            .label_style((fonts::SVG, 10))
            .axis_desc_style((fonts::SVG, 11))
            .draw()
            .map_err(|e| e.to_string())?;
        // First item on top.
        chart
            .draw_series(items.iter().enumerate().map(|(i, (_, v))| {
                let row = n - 1 - i;
                let mut r = Rectangle::new(
                    [
                        (0.0, SegmentValue::Exact(row)),
                        (*v, SegmentValue::Exact(row + 1)),
                    ],
                    GREEN.filled(),
                );
                // A gap between rows, so each bar sits on its own label.
                r.set_margin(3, 3, 0, 0);
                r
            }))
            .map_err(|e| e.to_string())?;
        Ok(())
    })
}

/// Draws with `f` onto a white SVG of `size`; a plot that cannot be drawn says so in place
/// (the rest of the report still renders).
fn svg(
    title: &str,
    size: (u32, u32),
    f: impl FnOnce(&DrawingArea<SVGBackend, plotters::coord::Shift>) -> Result<(), String>,
) -> String {
    let mut s = String::new();
    let drawn = fonts::register().and_then(|()| {
        let area = SVGBackend::with_string(&mut s, size).into_drawing_area();
        area.fill(&WHITE).map_err(|e| e.to_string())?;
        f(&area)?;
        area.present().map_err(|e| e.to_string())
    });
    match drawn {
        // Screen readers and tests find a plot by its title, as on a figure with a caption.
        Ok(()) => s.replacen(
            "<svg ",
            &format!("<svg role=\"img\" aria-label=\"{}\" ", esc(title)),
            1,
        ),
        Err(e) => format!(
            "<p>plot {:?} could not be drawn: {}</p>",
            esc(title),
            esc(&e)
        ),
    }
}

/// A tick label without trailing zeros: "0.25", "12", "1.5e4".
fn short(x: f64) -> String {
    // A tick computed as lo + k * step lands a rounding error away from zero.
    let x = if x.abs() < 1e-12 { 0.0 } else { x };
    if x != 0.0 && (x.abs() >= 1e5 || x.abs() < 1e-3) {
        return format!("{x:.1e}");
    }
    let s = format!("{x:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

/// Text escaped for HTML and SVG (the page's tables, the plots' titles): everything the
/// report shows is read back from files.
pub(super) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The y coordinate of the text element showing `t`, if `svg` has one.
    fn text_y(svg: &str, t: &str) -> Option<f64> {
        let end = svg.find(&format!(">\n{t}\n</text>"))?;
        let open = svg[..end].rfind("<text ")?;
        let y = svg[open..end].split(" y=\"").nth(1)?.split('"').next()?;
        y.parse().ok()
    }

    fn shows(svg: &str, t: &str) -> bool {
        text_y(svg, t).is_some()
    }

    #[test]
    fn a_histogram_has_both_axes_with_ticks_and_its_bars() {
        let values = [-30.0, -29.0, -20.0, -10.0];
        let svg = histogram("Loudness (RMS)", "dBFS", &values, 4);
        assert!(
            svg.starts_with("<svg role=\"img\" aria-label=\"Loudness (RMS)\""),
            "{svg}"
        );
        assert!(shows(&svg, "episodes") && shows(&svg, "dBFS"), "{svg}");
        // Tick labels on the y-axis (counts) and the x-axis (values).
        assert!(
            shows(&svg, "-30") && shows(&svg, "-10") && shows(&svg, "2"),
            "{svg}"
        );
        // Three non-empty bins drawn as filled rectangles.
        assert_eq!(svg.matches("fill=\"#4A78B5\"").count(), 3, "{svg}");
        // The same input draws the same bytes.
        assert_eq!(svg, histogram("Loudness (RMS)", "dBFS", &values, 4));
    }

    #[test]
    fn empty_and_constant_inputs_are_a_sentence_not_a_chart() {
        let empty = histogram("Peak", "", &[f64::NAN], 10);
        assert!(
            !empty.contains("<svg") && empty.contains("none of the episodes"),
            "{empty}"
        );
        let same = histogram("Clipped sample fraction", "", &[0.0, 0.0, 0.0], 10);
        assert!(
            !same.contains("<svg") && same.contains(": 0 in all 3 episodes"),
            "{same}"
        );
        let one = histogram("Episode duration", "s", &[2.5], 10);
        assert!(one.contains(": 2.5 s in the one episode"), "{one}");
        let two = histogram("Peak", "", &[0.5, 0.6], 10);
        assert_eq!(two.matches("fill=\"#4A78B5\"").count(), 2, "{two}");
    }

    #[test]
    fn bars_name_every_stage_first_on_top() {
        let items = [
            ("read".to_string(), 2.0),
            ("model".to_string(), 8.0),
            ("write".to_string(), 1.0),
        ];
        let svg = bars("CPU time", &items);
        let ys: Vec<Option<f64>> = ["read", "model", "write"]
            .iter()
            .map(|t| text_y(&svg, t))
            .collect();
        assert!(
            ys.iter().all(Option::is_some) && shows(&svg, "seconds"),
            "{svg}"
        );
        assert!(ys[0] < ys[1] && ys[1] < ys[2], "{ys:?}\n{svg}");
        // No row without a name.
        assert!(!svg.contains(">\n\n</text>"), "{svg}");
        assert_eq!(svg.matches("fill=\"#5B9A5B\"").count(), 3, "{svg}");
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(short(0.25), "0.25");
        assert_eq!(short(12.0), "12");
        assert_eq!(short(-0.0), "0");
        assert_eq!(short(-5.6e-17), "0");
        assert_eq!(short(150000.0), "1.5e5");
    }
}
