//! The picture of one audited episode (PNG, drawn with plotters): the track's waveform and
//! spectrogram and the visual motion, all on one time axis, under the instruction. The
//! reviewer's variant adds the detector's visual events and audio onsets and the sync check's
//! offset, confidence and verdict; the annotators' variant leaves them out (the audit is
//! blind), marks included unless `--show-detector` asks for them.

use std::path::Path;

use plotters::prelude::*;
use realfft::RealFftPlanner;

use crate::time::SAMPLE_RATE;
use crate::transform::synccheck::SyncCheck;

const W: u32 = 960;
const H: u32 = 620;
const FAMILY: &str = crate::fonts::PICTURE;
/// Tick label size in pixels of the picture: the page shows it about 0.8 times its width
/// at 1440 px, where 16 px labels read at about 12 px (11 px ones read at 7).
pub const TICK_PX: u32 = 16;
/// Panel captions and the subtitle.
const CAPTION_PX: u32 = 16;

/// Everything a picture shows.
pub struct Scene<'a> {
    pub title: &'a str,
    pub subtitle: String,
    pub audio: &'a [f32],
    /// One value per control interval (see `visual::Motion`).
    pub motion: &'a [f32],
    /// Step indices of visual events.
    pub visual_events: &'a [u64],
    /// Sample indices of audio onsets.
    pub onsets: &'a [u64],
    pub control_hz: f64,
    /// Draw the detector's visual events and audio onsets. The annotators' variant leaves
    /// them out unless asked: marks prime a human to agree with the detector being measured.
    pub marks: bool,
    /// Shown only in the reviewer's variant.
    pub sync: Option<&'a SyncCheck>,
}

/// Renders `scene` and writes it as PNG bytes.
pub fn render_png(scene: &Scene) -> Result<Vec<u8>, String> {
    crate::fonts::register()?;
    let mut buf = vec![255u8; (W * H * 3) as usize];
    draw(scene, &mut buf).map_err(|e| format!("cannot draw the picture: {e}"))?;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&buf, W, H, image::ExtendedColorType::Rgb8)
        .map_err(|e| format!("cannot encode the picture: {e}"))?;
    Ok(padded(png))
}

/// Pictures are padded to a multiple of this many bytes.
const SIZE_STEP: usize = 16 * 1024;

/// `png` with a private ancillary chunk (`oxPd`, zeros) before IEND, so that its size is a
/// multiple of [`SIZE_STEP`]: a control's picture compresses a little differently from its
/// twin's, and a file size must not tell them apart. Viewers skip unknown ancillary chunks.
fn padded(mut png: Vec<u8>) -> Vec<u8> {
    const IEND: usize = 12;
    let Some(at) = png.len().checked_sub(IEND) else {
        return png;
    };
    let n = (SIZE_STEP - (png.len() + IEND) % SIZE_STEP) % SIZE_STEP;
    let mut chunk = Vec::with_capacity(IEND + n);
    chunk.extend_from_slice(&(n as u32).to_be_bytes());
    chunk.extend_from_slice(b"oxPd");
    chunk.resize(8 + n, 0);
    let crc = crc32fast::hash(&chunk[4..]);
    chunk.extend_from_slice(&crc.to_be_bytes());
    png.splice(at..at, chunk);
    png
}

use image::ImageEncoder as _;

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw(s: &Scene, buf: &mut [u8]) -> DrawResult {
    let root = BitMapBackend::with_buffer(buf, (W, H)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = (FAMILY, 20).into_font();
    let small = (FAMILY, CAPTION_PX).into_font();
    root.draw(&Text::new(ellipsize(s.title, 76), (14, 8), title))?;
    root.draw(&Text::new(s.subtitle.clone(), (14, 34), small.clone()))?;
    let footer = if s.sync.is_some() { 46 } else { 0 };
    let body = root.margin(62, 8 + footer, 6, 14);
    let panels = body.split_evenly((3, 1));
    let seconds = s.audio.len() as f64 / f64::from(SAMPLE_RATE);
    let x_max = seconds.max(1e-3);
    waveform(&panels[0], s, x_max)?;
    spectrogram(&panels[1], s, x_max)?;
    motion(&panels[2], s, x_max)?;
    if let Some(c) = s.sync {
        let first = format!(
            "sync check: offset {:+.0} ms (audio later than video is +), resolution {:.0} ms",
            c.offset_ms, c.resolution_ms
        );
        let second = format!(
            "correlation {:.2}, peak-to-sidelobe {:.1}: {}",
            c.correlation,
            c.peak_to_sidelobe,
            c.verdict.as_str()
        );
        root.draw(&Text::new(first, (14, H as i32 - 44), small.clone()))?;
        root.draw(&Text::new(second, (14, H as i32 - 24), small))?;
    }
    root.present()?;
    Ok(())
}

fn ellipsize(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(n - 1).collect();
        t.push('…');
        t
    }
}

fn waveform<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    s: &Scene,
    x_max: f64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let peak = s.audio.iter().fold(0f32, |m, &v| m.max(v.abs())).max(1e-3) as f64;
    let mut chart = ChartBuilder::on(area)
        .caption("waveform", (FAMILY, CAPTION_PX))
        .x_label_area_size(24)
        .y_label_area_size(62)
        .build_cartesian_2d(0f64..x_max, -peak..peak)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style((FAMILY, TICK_PX))
        .x_labels(10)
        .y_labels(3)
        .draw()?;
    // One vertical stroke per pixel column: the min and max of the samples it covers.
    let cols = area.dim_in_pixel().0.max(1) as usize;
    let per = s.audio.len().div_ceil(cols).max(1);
    let strokes = s.audio.chunks(per).enumerate().map(|(i, c)| {
        let t = (i * per) as f64 / f64::from(SAMPLE_RATE);
        let lo = c.iter().fold(f32::MAX, |m, &v| m.min(v)) as f64;
        let hi = c.iter().fold(f32::MIN, |m, &v| m.max(v)) as f64;
        PathElement::new(vec![(t, lo), (t, hi)], RGBColor(40, 90, 160))
    });
    chart.draw_series(strokes)?;
    onset_marks(&mut chart, s, -peak, peak)?;
    Ok(())
}

/// Log-power spectrogram, 0 to 8 kHz: STFT of 512 samples (32 ms), hop 160 (10 ms).
fn spectrogram<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    s: &Scene,
    x_max: f64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .caption("spectrogram (dB)", (FAMILY, CAPTION_PX))
        .x_label_area_size(24)
        .y_label_area_size(62)
        .build_cartesian_2d(0f64..x_max, 0f64..8.0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style((FAMILY, TICK_PX))
        .x_labels(10)
        .y_labels(3)
        .y_desc("kHz")
        .draw()?;
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let raster = spectrogram_raster(s.audio, pw as usize, ph as usize);
    if let Some(img) = BitMapElement::with_owned_buffer((0.0, 8.0), (pw, ph), raster) {
        chart.draw_series(std::iter::once(img))?;
    }
    Ok(())
}

fn spectrogram_raster(audio: &[f32], w: usize, h: usize) -> Vec<u8> {
    const N: usize = 512;
    const HOP: usize = 160;
    let mut planner = RealFftPlanner::<f32>::new();
    let fft = planner.plan_fft_forward(N);
    let window: Vec<f32> = (0..N)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f32::consts::PI * i as f32 / N as f32).cos())
        .collect();
    let frames = (audio.len() / HOP).max(1);
    let mut input = fft.make_input_vec();
    let mut spectrum = fft.make_output_vec();
    let bins = N / 2;
    let mut db = vec![-100f32; frames * bins];
    for f in 0..frames {
        let start = (f * HOP) as isize - (N / 2) as isize;
        for (i, x) in input.iter_mut().enumerate() {
            let n = start + i as isize;
            let v = usize::try_from(n)
                .ok()
                .and_then(|n| audio.get(n))
                .copied()
                .unwrap_or(0.0);
            *x = v * window[i];
        }
        if fft.process(&mut input, &mut spectrum).is_ok() {
            for b in 0..bins {
                let p = spectrum[b].norm_sqr().max(1e-12);
                db[f * bins + b] = 10.0 * p.log10();
            }
        }
    }
    let top = db.iter().copied().fold(f32::MIN, f32::max);
    let mut out = vec![0u8; w * h * 3];
    for x in 0..w {
        let f = (x * frames / w.max(1)).min(frames - 1);
        for y in 0..h {
            // Row 0 is the top of the picture: the highest frequency.
            let b = ((h - 1 - y) * bins / h.max(1)).min(bins - 1);
            // An 80 dB range below the loudest cell.
            let v = ((db[f * bins + b] - top + 80.0) / 80.0).clamp(0.0, 1.0);
            let (r, g, bl) = heat(v);
            let i = (y * w + x) * 3;
            out[i] = r;
            out[i + 1] = g;
            out[i + 2] = bl;
        }
    }
    out
}

/// Dark blue through magenta to yellow.
fn heat(v: f32) -> (u8, u8, u8) {
    let c = |a: f32, b: f32, t: f32| (a + (b - a) * t).round() as u8;
    if v < 0.5 {
        let t = v * 2.0;
        (c(10.0, 180.0, t), c(10.0, 30.0, t), c(40.0, 120.0, t))
    } else {
        let t = (v - 0.5) * 2.0;
        (c(180.0, 255.0, t), c(30.0, 230.0, t), c(120.0, 40.0, t))
    }
}

fn motion<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    s: &Scene,
    x_max: f64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let top = s.motion.iter().fold(0f32, |m, &v| m.max(v)).max(1e-6) as f64 * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(
            if s.marks {
                "visual motion (line), visual events (red), audio onsets (green); seconds"
            } else {
                "visual motion; seconds"
            },
            (FAMILY, CAPTION_PX),
        )
        .x_label_area_size(24)
        .y_label_area_size(62)
        .build_cartesian_2d(0f64..x_max, 0f64..top)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style((FAMILY, TICK_PX))
        .x_labels(10)
        .y_labels(3)
        .draw()?;
    let fc = s.control_hz.max(1e-9);
    // motion[k] spans frames k -> k+1: drawn at the middle of that interval.
    chart.draw_series(LineSeries::new(
        s.motion
            .iter()
            .enumerate()
            .map(|(k, &m)| ((k as f64 + 0.5) / fc, f64::from(m))),
        RGBColor(60, 60, 60).stroke_width(2),
    ))?;
    if !s.marks {
        return Ok(());
    }
    chart.draw_series(s.visual_events.iter().map(|&k| {
        let t = k as f64 / fc;
        PathElement::new(vec![(t, 0.0), (t, top)], RED.stroke_width(2))
    }))?;
    onset_marks(&mut chart, s, 0.0, top)?;
    Ok(())
}

fn onset_marks<DB: DrawingBackend>(
    chart: &mut ChartContext<
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    s: &Scene,
    lo: f64,
    hi: f64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    if !s.marks {
        return Ok(());
    }
    chart.draw_series(s.onsets.iter().map(|&n| {
        let t = n as f64 / f64::from(SAMPLE_RATE);
        PathElement::new(vec![(t, lo), (t, hi)], RGBColor(30, 150, 60))
    }))?;
    Ok(())
}

/// Writes the picture atomically.
pub fn write(path: &Path, scene: &Scene) -> Result<(), String> {
    let png = render_png(scene)?;
    crate::atomic::write(path, &png).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_padded_picture_is_a_multiple_of_the_step_and_decodes_to_the_same_pixels() {
        let pixels: Vec<u8> = (0..64 * 48 * 3).map(|i| (i * 7 % 251) as u8).collect();
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&pixels, 64, 48, image::ExtendedColorType::Rgb8)
            .unwrap();
        let p = padded(png.clone());
        assert_eq!(p.len() % SIZE_STEP, 0);
        assert!(p.len() > png.len());
        assert!(p.ends_with(&png[png.len() - 12..]), "IEND stays last");
        // image's PNG decoder checks each chunk's CRC.
        let back = image::load_from_memory(&p).unwrap().to_rgb8();
        assert_eq!(back.into_raw(), pixels);
    }
}
