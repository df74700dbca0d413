//! Playable previews: an episode's camera view at its true control-time timing, with a 16 kHz
//! track muxed in, as H.264 + AAC in MP4 (constant frame rate, `+faststart`) through FFmpeg.
//!
//! Time is exact: the video time base is 1/f_c as a fraction (4/15 s at 3.75 Hz, 2/25 s at
//! 12.5 Hz), one frame per control step, so frame t starts at t/f_c and never drifts; the
//! audio time base is 1/16000 and sample 0 starts with frame 0. Bookworm's libx264 leaves
//! packet durations at 0, which would make the last frame vanish from the file's duration,
//! so every video packet gets its one-frame duration here. AAC's 1024 priming samples are
//! covered by the MP4 edit list the muxer writes.
//!
//! Output bytes are deterministic: x264 runs single-threaded (parallelism is across
//! episodes), and nothing time- or host-dependent goes into the file.

use std::path::Path;

use ffmpeg::{codec, encoder, format, frame, Dictionary, Rational};
use ffmpeg_next as ffmpeg;

use crate::media::video::{open_video, VideoStream};
use crate::media::{drain, init};
use crate::time::{Rate, SAMPLE_RATE};

/// Smallest side a preview is shown at: small camera views are scaled up by a whole factor
/// (nearest neighbour, so no detail is invented).
const MIN_SIDE: u32 = 256;

/// What a preview holds, for receipts and checks.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PreviewInfo {
    pub width: u32,
    pub height: u32,
    pub frames: u64,
    pub audio_samples: u64,
}

/// The whole-factor upscale and even dimensions H.264 4:2:0 needs.
fn output_size(w: u32, h: u32) -> (u32, u32) {
    let factor = MIN_SIDE.div_ceil(w.max(h).max(1)).max(1);
    let even = |v: u32| (v * factor).max(2) & !1;
    (even(w), even(h))
}

/// Writes `path` (MP4): `frames` are packed RGB24 images of `width` x `height`, one per
/// control step at `control`; `audio` is the 16 kHz track to mux with it.
pub fn write_mp4(
    path: &Path,
    width: u32,
    height: u32,
    frames: &[Vec<u8>],
    control: Rate,
    audio: &[f32],
) -> Result<PreviewInfo, String> {
    if frames.is_empty() {
        return Err("no frames".into());
    }
    let mut w = Mp4Writer::create(path, width, height, control)?;
    for px in frames {
        w.push(px)?;
    }
    w.finish(audio)
}

/// A preview written a frame at a time (what it holds is one frame and the encoder's
/// look-ahead, whatever the episode's length), then its track.
pub struct Mp4Writer {
    octx: format::context::Output,
    video: VideoStream,
    audio: encoder::Audio,
    audio_tb: Rational,
}

impl Mp4Writer {
    /// An MP4 at `path` for frames of `width` x `height` at `control`.
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        control: Rate,
    ) -> Result<Mp4Writer, String> {
        init()?;
        let fail = |what: &str, e: ffmpeg::Error| format!("{what}: {e}");
        let (ow, oh) = output_size(width, height);
        let mut octx =
            format::output_as(path, "mp4").map_err(|e| fail("cannot create the MP4 file", e))?;
        let global = octx.format().flags().contains(format::Flags::GLOBAL_HEADER);
        // 1/f_c exactly: f_c = num/den, so a frame lasts den/num seconds.
        let frame_tb = Rational(control.den() as i32, control.num() as i32);
        // A keyframe every second: an annotator scrubbing lands on the frame at once.
        let keyint = control.as_f64().round().max(1.0) as u32;
        let video = open_video(&mut octx, ow, oh, frame_tb, global, keyint)?;
        let audio = open_audio(&mut octx, global)?;
        let mut opts = Dictionary::new();
        // The index up front, so a browser can start playing before the whole file arrives.
        opts.set("movflags", "+faststart");
        octx.write_header_with(opts)
            .map_err(|e| fail("cannot write the MP4 header", e))?;
        // Stream time bases are the muxer's choice, known only after the header.
        let video_tb = octx
            .stream(0)
            .map(|s| s.time_base())
            .ok_or("no video stream")?;
        let audio_tb = octx
            .stream(1)
            .map(|s| s.time_base())
            .ok_or("no audio stream")?;
        let video = VideoStream::new(
            video,
            (width, height),
            (width, height),
            (ow, oh),
            frame_tb,
            video_tb,
        )?;
        Ok(Mp4Writer {
            octx,
            video,
            audio,
            audio_tb,
        })
    }

    /// Encodes the next control step's frame (packed RGB24 of the writer's size).
    pub fn push(&mut self, px: &[u8]) -> Result<(), String> {
        self.video.push(&mut self.octx, px)
    }

    /// Flushes the video, muxes `audio` (the 16 kHz track) and finishes the file.
    pub fn finish(mut self, audio: &[f32]) -> Result<PreviewInfo, String> {
        let fail = |what: &str, e: ffmpeg::Error| format!("{what}: {e}");
        if self.video.frames == 0 {
            return Err("no frames".into());
        }
        self.video.finish(&mut self.octx)?;
        let audio_tb = self.audio_tb;
        let samples_tb = Rational(1, SAMPLE_RATE as i32);
        let chunk = self.audio.frame_size().max(1) as usize;
        for (i, part) in audio.chunks(chunk).enumerate() {
            let mut f = frame::Audio::new(
                format::Sample::F32(format::sample::Type::Planar),
                part.len(),
                ffmpeg::ChannelLayout::MONO,
            );
            f.set_rate(SAMPLE_RATE);
            f.plane_mut::<f32>(0)[..part.len()].copy_from_slice(part);
            f.set_pts(Some((i * chunk) as i64));
            self.audio
                .send_frame(&f)
                .map_err(|e| fail("cannot encode audio", e))?;
            drain(
                &mut self.audio,
                &mut self.octx,
                1,
                samples_tb,
                audio_tb,
                false,
            )?;
        }
        self.audio
            .send_eof()
            .map_err(|e| fail("cannot flush the audio encoder", e))?;
        drain(
            &mut self.audio,
            &mut self.octx,
            1,
            samples_tb,
            audio_tb,
            false,
        )?;
        self.octx
            .write_trailer()
            .map_err(|e| fail("cannot finish the MP4 file", e))?;
        let (width, height) = self.video.out_size();
        Ok(PreviewInfo {
            width,
            height,
            frames: self.video.frames,
            audio_samples: audio.len() as u64,
        })
    }
}

fn open_audio(octx: &mut format::context::Output, global: bool) -> Result<encoder::Audio, String> {
    let codec = encoder::find(codec::Id::AAC).ok_or("FFmpeg has no AAC encoder")?;
    let mut ost = octx
        .add_stream(codec)
        .map_err(|e| format!("cannot add the audio stream: {e}"))?;
    let mut enc = codec::context::Context::new_with_codec(codec)
        .encoder()
        .audio()
        .map_err(|e| format!("cannot create the audio encoder: {e}"))?;
    enc.set_rate(SAMPLE_RATE as i32);
    enc.set_channel_layout(ffmpeg::ChannelLayout::MONO);
    enc.set_channels(1);
    enc.set_format(format::Sample::F32(format::sample::Type::Planar));
    enc.set_bit_rate(64_000);
    enc.set_time_base(Rational(1, SAMPLE_RATE as i32));
    if global {
        enc.set_flags(codec::Flags::GLOBAL_HEADER);
    }
    let enc = enc
        .open_as(codec)
        .map_err(|e| format!("cannot open the AAC encoder: {e}"))?;
    ost.set_parameters(&enc);
    ost.set_time_base(Rational(1, SAMPLE_RATE as i32));
    Ok(enc)
}
