//! Media files through FFmpeg: the one process-wide initialisation, moving an
//! encoder's packets into a file, and reading audio files (audio_file.rs). Below every stage that writes video (the audit's
//! previews, LeRobot's videos), so that none of them imports another.

use ffmpeg::{encoder, format, Packet, Rational};
use ffmpeg_next as ffmpeg;

pub mod audio_file;
pub mod video;

/// FFmpeg initialised once per process, its log kept to errors.
pub fn init() -> Result<(), String> {
    // Kept: a second caller gets the first one's failure too, not a silent Ok.
    static INIT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    INIT.get_or_init(|| {
        let result = ffmpeg::init().map_err(|e| format!("cannot initialise FFmpeg: {e}"));
        // Encoder chatter (x264's statistics) would drown the progress bars.
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Error);
        result
    })
    .clone()
}

/// Moves every packet the encoder has ready into the file.
pub fn drain(
    enc: &mut encoder::Encoder,
    octx: &mut format::context::Output,
    stream: usize,
    from: Rational,
    to: Rational,
    one_frame_packets: bool,
) -> Result<(), String> {
    let mut pkt = Packet::empty();
    while enc.receive_packet(&mut pkt).is_ok() {
        if one_frame_packets && pkt.duration() == 0 {
            pkt.set_duration(1);
        }
        pkt.set_stream(stream);
        pkt.rescale_ts(from, to);
        pkt.write_interleaved(octx)
            .map_err(|e| format!("cannot write a packet: {e}"))?;
    }
    Ok(())
}
