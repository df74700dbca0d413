//! Audio files read through FFmpeg: a mono track from a WAV or FLAC file, as 32-bit floats,
//! with its rate, for checking audio a V2A tool made elsewhere.

use std::path::Path;

use ffmpeg::format::Sample;
use ffmpeg::{codec, frame, media};
use ffmpeg_next as ffmpeg;

/// A decoded file: its samples (mono) and its rate.
pub struct Track {
    pub samples: Vec<f32>,
    pub sample_rate: u32,
}

/// The containers read: what `sync-check --tracks` documents.
const CONTAINERS: [&str; 2] = ["wav", "flac"];

/// The one audio stream of `path`, which must be a mono WAV or FLAC file, decoded. Any other
/// container, a second channel or a sample format other than 8/16/24/32-bit integers or
/// 32/64-bit floats is refused with the reason. `max_samples` bounds what is decoded, so a
/// file far longer than its episode fails early instead of filling memory.
pub fn read_mono(path: &Path, max_samples: usize) -> Result<Track, String> {
    super::init()?;
    let mut ictx =
        ffmpeg::format::input(&path).map_err(|e| format!("not an audio file FFmpeg reads: {e}"))?;
    let container = ictx.format().name().to_string();
    if !container.split(',').any(|c| CONTAINERS.contains(&c)) {
        return Err(format!("a {container} file: give WAV or FLAC"));
    }
    let stream = ictx
        .streams()
        .best(media::Type::Audio)
        .ok_or("no audio stream")?;
    let index = stream.index();
    let mut dec = codec::context::Context::from_parameters(stream.parameters())
        .and_then(|c| c.decoder().audio())
        .map_err(|e| format!("cannot open its decoder: {e}"))?;
    if dec.channels() != 1 {
        return Err(format!("{} channels: give one (mono)", dec.channels()));
    }
    let sample_rate = dec.rate();
    let mut samples = Vec::new();
    let mut f = frame::Audio::empty();
    let mut take =
        |dec: &mut ffmpeg::decoder::Audio, samples: &mut Vec<f32>| -> Result<(), String> {
            while dec.receive_frame(&mut f).is_ok() {
                append(&f, samples)?;
                if samples.len() > max_samples {
                    return Err(format!("longer than the {max_samples} samples it may hold"));
                }
            }
            Ok(())
        };
    for (s, packet) in ictx.packets() {
        if s.index() != index {
            continue;
        }
        dec.send_packet(&packet)
            .map_err(|e| format!("a packet does not decode: {e}"))?;
        take(&mut dec, &mut samples)?;
    }
    dec.send_eof()
        .map_err(|e| format!("cannot finish decoding: {e}"))?;
    take(&mut dec, &mut samples)?;
    Ok(Track {
        samples,
        sample_rate,
    })
}

/// One decoded mono frame appended as floats in [-1, 1) (integers divided by 2^(bits-1),
/// as WAV and FLAC define them).
fn append(f: &frame::Audio, out: &mut Vec<f32>) -> Result<(), String> {
    let n = f.samples();
    let data = f.data(0);
    let read = |width: usize| -> Result<&[u8], String> {
        data.get(..n * width)
            .ok_or_else(|| "a frame shorter than its sample count".to_string())
    };
    match f.format() {
        Sample::U8(_) => out.extend(read(1)?.iter().map(|&b| (f32::from(b) - 128.0) / 128.0)),
        Sample::I16(_) => out.extend(
            read(2)?
                .chunks_exact(2)
                .map(|c| f32::from(i16::from_ne_bytes([c[0], c[1]])) / 32768.0),
        ),
        Sample::I32(_) => out.extend(read(4)?.chunks_exact(4).map(|c| {
            (f64::from(i32::from_ne_bytes([c[0], c[1], c[2], c[3]])) / 2_147_483_648.0) as f32
        })),
        Sample::F32(_) => out.extend(
            read(4)?
                .chunks_exact(4)
                .map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]])),
        ),
        Sample::F64(_) => {
            out.extend(read(8)?.chunks_exact(8).map(|c| {
                f64::from_ne_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
            }))
        }
        other => return Err(format!("sample format {other:?} is not read")),
    }
    // Mono: planar and packed hold the same bytes, so the layout does not matter.
    Ok(())
}
