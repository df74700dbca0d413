//! H.264 video streams in MP4: packed RGB frames copied (cut to a crop), converted to 4:2:0,
//! encoded by libx264 with a closed GOP and muxed as they come; and the video-only MP4
//! writer LeRobot's videos are (frames appended episode after episode, constant frame rate).
//!
//! H.264 (libx264, yuv420p, CRF 23) because every reader LeRobot uses (torchcodec,
//! pyav, decord) and every browser decodes it; LeRobot's own default, AV1, would cost
//! several times the encode time on CPU for smaller files. Frame k has pts k in a time
//! base of 1/fps, so an episode starting at frame s starts at exactly s / fps seconds.
//! Output bytes are deterministic: x264 runs single-threaded (parallelism is across
//! episodes), and nothing time- or host-dependent goes into the file.

use std::path::Path;

use ffmpeg::{codec, encoder, format, frame, software::scaling, Dictionary, Rational};
use ffmpeg_next as ffmpeg;

use super::{drain, init};

/// Frames per closed GOP. LeRobot samples frames at random, and each read decodes from the
/// keyframe before it: measured on the Bridge fixture and the sample (README, LeRobot), a
/// GOP of 10 keeps the files at the size x264's default made (2 left them 2.2-3.6 times
/// larger) and a shuffled epoch within 12% of a GOP of 2.
pub const KEYINT: u32 = 10;

pub struct VideoWriter {
    octx: format::context::Output,
    video: VideoStream,
    /// Source frame size, and the encoded (even) size.
    pub width: u32,
    pub height: u32,
    pub out_width: u32,
    pub out_height: u32,
}

impl VideoWriter {
    /// An MP4 at `path` for `width` x `height` RGB frames at `fps` frames per second. Odd
    /// sides are cut to even (4:2:0 needs them), by one row or column.
    pub fn create(path: &Path, width: u32, height: u32, fps: u32) -> Result<VideoWriter, String> {
        init()?;
        let (ow, oh) = ((width & !1).max(2), (height & !1).max(2));
        let mut octx =
            format::output_as(path, "mp4").map_err(|e| format!("cannot create the MP4: {e}"))?;
        let global = octx.format().flags().contains(format::Flags::GLOBAL_HEADER);
        let tb = Rational(1, fps as i32);
        let enc = open_video(&mut octx, ow, oh, tb, global, KEYINT)?;
        octx.write_header_with(Dictionary::new())
            .map_err(|e| format!("cannot write the MP4 header: {e}"))?;
        let stream_tb = octx
            .stream(0)
            .map(|s| s.time_base())
            .ok_or("no video stream")?;
        let video = VideoStream::new(enc, (width, height), (ow, oh), (ow, oh), tb, stream_tb)?;
        Ok(VideoWriter {
            octx,
            video,
            width,
            height,
            out_width: ow,
            out_height: oh,
        })
    }

    /// Appends one packed RGB frame of the writer's source size.
    pub fn push(&mut self, px: &[u8]) -> Result<(), String> {
        self.video.push(&mut self.octx, px)
    }

    /// Flushes the encoder and writes the index.
    pub fn finish(mut self) -> Result<u64, String> {
        self.video.finish(&mut self.octx)?;
        self.octx
            .write_trailer()
            .map_err(|e| format!("cannot finish the MP4: {e}"))?;
        Ok(self.video.frames)
    }
}

/// Stream 0 of an MP4 being written: packed RGB frames copied into FFmpeg's frame (cut to
/// `crop`), converted to the encoder's 4:2:0 size, encoded and muxed as they come.
/// Previews and LeRobot's videos share it; they differ in sizes and what else the file holds.
pub struct VideoStream {
    enc: encoder::Video,
    scaler: scaling::Context,
    rgb: frame::Video,
    yuv: frame::Video,
    frame_tb: Rational,
    stream_tb: Rational,
    /// The size of the frames pushed.
    pub width: u32,
    pub height: u32,
    pub frames: u64,
}

impl VideoStream {
    /// `enc` encodes `out`-sized frames in `frame_tb`; the muxer gave stream 0 `stream_tb`.
    /// Frames of `width` x `height` are cut to `crop` (at most their size), then scaled.
    pub fn new(
        enc: encoder::Video,
        (width, height): (u32, u32),
        crop: (u32, u32),
        out: (u32, u32),
        frame_tb: Rational,
        stream_tb: Rational,
    ) -> Result<VideoStream, String> {
        // Checked, not assumed: each push copies `crop` out of every frame.
        if crop.0 > width || crop.1 > height {
            return Err(format!(
                "a {width}x{height} frame cannot be cut to {}x{} for H.264",
                crop.0, crop.1
            ));
        }
        let scaler = scaling::Context::get(
            format::Pixel::RGB24,
            crop.0,
            crop.1,
            format::Pixel::YUV420P,
            out.0,
            out.1,
            scaling::Flags::POINT,
        )
        .map_err(|e| format!("cannot set up the conversion: {e}"))?;
        Ok(VideoStream {
            enc,
            scaler,
            rgb: frame::Video::new(format::Pixel::RGB24, crop.0, crop.1),
            yuv: frame::Video::new(format::Pixel::YUV420P, out.0, out.1),
            frame_tb,
            stream_tb,
            width,
            height,
            frames: 0,
        })
    }

    /// Encodes the next frame (packed RGB24 of the stream's size).
    pub fn push(&mut self, octx: &mut format::context::Output, px: &[u8]) -> Result<(), String> {
        let row = self.width as usize * 3;
        if px.len() != row * self.height as usize {
            return Err(format!(
                "frame {} has {} bytes, not those of a {}x{} RGB frame",
                self.frames,
                px.len(),
                self.width,
                self.height
            ));
        }
        let (crop_row, stride) = (self.rgb.width() as usize * 3, self.rgb.stride(0));
        let rows = self.rgb.height() as usize;
        let data = self.rgb.data_mut(0);
        for y in 0..rows {
            data[y * stride..y * stride + crop_row]
                .copy_from_slice(&px[y * row..y * row + crop_row]);
        }
        self.scaler
            .run(&self.rgb, &mut self.yuv)
            .map_err(|e| format!("cannot convert a frame: {e}"))?;
        self.yuv.set_pts(Some(self.frames as i64));
        self.enc
            .send_frame(&self.yuv)
            .map_err(|e| format!("cannot encode a frame: {e}"))?;
        self.frames += 1;
        drain(&mut self.enc, octx, 0, self.frame_tb, self.stream_tb, true)
    }

    /// Flushes the encoder into the file.
    pub fn finish(&mut self, octx: &mut format::context::Output) -> Result<(), String> {
        self.enc
            .send_eof()
            .map_err(|e| format!("cannot flush the video encoder: {e}"))?;
        drain(&mut self.enc, octx, 0, self.frame_tb, self.stream_tb, true)
    }

    /// The encoded size.
    pub fn out_size(&self) -> (u32, u32) {
        (self.yuv.width(), self.yuv.height())
    }
}

/// Opens libx264 for `w` x `h` frames in time base `tb`, with a closed GOP of `keyint`
/// frames: every keyframe is an IDR no frame before it references, so a seek lands on the
/// frame asked for (open GOPs with B-frames gave readers seeking by approximation, as
/// torchcodec does under LeRobot, the neighbouring frame).
pub fn open_video(
    octx: &mut format::context::Output,
    w: u32,
    h: u32,
    tb: Rational,
    global: bool,
    keyint: u32,
) -> Result<encoder::Video, String> {
    let codec = encoder::find_by_name("libx264")
        .ok_or("FFmpeg has no libx264 encoder (Debian's libavcodec59 has it)")?;
    let mut ost = octx
        .add_stream(codec)
        .map_err(|e| format!("cannot add the video stream: {e}"))?;
    let mut enc = codec::context::Context::new_with_codec(codec)
        .encoder()
        .video()
        .map_err(|e| format!("cannot create the video encoder: {e}"))?;
    enc.set_width(w);
    enc.set_height(h);
    enc.set_format(format::Pixel::YUV420P);
    enc.set_time_base(tb);
    // Constant frame rate: f_c exactly, as the inverse of the time base.
    enc.set_frame_rate(Some(Rational(tb.denominator(), tb.numerator())));
    if global {
        enc.set_flags(codec::Flags::GLOBAL_HEADER);
    }
    let mut opts = Dictionary::new();
    // One thread: identical bytes whatever the machine; the audit runs episodes in parallel.
    opts.set("threads", "1");
    opts.set("preset", "veryfast");
    opts.set("crf", "23");
    // MB-tree off: with it, the second and later encoders in one process gave small frames
    // (64x64 views) different bytes from run to run, by heap layout alone (the input planes
    // hashed the same); off, every environment and --jobs tried gives the same file.
    opts.set("mbtree", "0");
    let k = keyint.max(1);
    opts.set(
        "x264-params",
        &format!("keyint={k}:min-keyint={k}:scenecut=0:open-gop=0"),
    );
    let enc = enc
        .open_with(opts)
        .map_err(|e| format!("cannot open libx264: {e}"))?;
    ost.set_parameters(&enc);
    ost.set_time_base(tb);
    Ok(enc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_odd_side_is_cut_to_even_and_a_one_pixel_side_is_refused_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let mut v = VideoWriter::create(&dir.path().join("odd.mp4"), 5, 3, 10).unwrap();
        assert_eq!((v.out_width, v.out_height), (4, 2));
        v.push(&[128u8; 5 * 3 * 3]).unwrap();
        assert!(v
            .push(&[0u8; 7])
            .unwrap_err()
            .contains("not those of a 5x3 RGB frame"));
        assert_eq!(v.finish().unwrap(), 1);
        // Even sides need two pixels; a camera one pixel wide cannot give them.
        let err = VideoWriter::create(&dir.path().join("thin.mp4"), 1, 8, 10)
            .err()
            .unwrap();
        assert!(err.contains("cannot be cut to 2x8"), "{err}");
    }
}
