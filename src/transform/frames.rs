//! Camera frames: encoded bytes → pixels (bounded allocation), control time → a model's frame timeline, pixels → model input.
//!
//! Decoding is on demand: episodes keep their original encoded bytes, and a stage that needs
//! pixels decodes the frames it needs. Besides 8-bit RGB this handles the two depth layouts
//! OXE uses: 16-bit grayscale PNG, and float32 depth bit-cast into an 8-bit RGBA PNG.
//!
//! Timeline rule (hold-last): model frame `j` at time `j / fps` shows the latest control step
//! at or before that time, `k = floor(j * f_c / fps)`, computed exactly. A visual change at
//! step `k` (time `k / f_c`) therefore first appears at the first model frame at or after it:
//! never early, at most one model frame (`1 / fps`) late. (Picking the *next* frame, as
//! MMAudio's reader does, shows changes up to one control period early: 333 ms at 3 Hz.)

use std::io::Cursor;

use image::{ImageDecoder, ImageReader, Limits};

use crate::model::{DType, ImageFormat};
use crate::time::Rate;

/// Largest frame accepted, in pixels (a 16k × 4k frame). Checked from the header, before the
/// decoder allocates anything.
pub const MAX_PIXELS: u64 = 64 << 20;
/// Largest side accepted, in pixels.
pub const MAX_SIDE: u32 = 16_384;

/// Decoded pixels of one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    Rgb8 {
        width: u32,
        height: u32,
        data: Vec<u8>,
    },
    Gray16 {
        width: u32,
        height: u32,
        data: Vec<u16>,
    },
    DepthF32 {
        width: u32,
        height: u32,
        data: Vec<f32>,
    },
}

impl Frame {
    pub fn dims(&self) -> (u32, u32) {
        match self {
            Frame::Rgb8 { width, height, .. }
            | Frame::Gray16 { width, height, .. }
            | Frame::DepthF32 { width, height, .. } => (*width, *height),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("not a JPEG or PNG image (first bytes {0})")]
    UnknownFormat(String),
    #[error("image header claims {width}x{height} pixels, above the limit of {MAX_SIDE} per side / {MAX_PIXELS} in all")]
    TooLarge { width: u32, height: u32 },
    #[error("cannot decode image: {0}")]
    Decode(String),
    #[error("float32 depth image must decode to RGBA8 (4 bytes per pixel), got {0:?}")]
    BadDepthLayout(String),
}

fn limits(max_alloc: u64) -> Limits {
    let mut l = Limits::default();
    l.max_image_width = Some(MAX_SIDE);
    l.max_image_height = Some(MAX_SIDE);
    l.max_alloc = Some(max_alloc);
    l
}

fn reader(bytes: &[u8]) -> Result<ImageReader<Cursor<&[u8]>>, FrameError> {
    let format = match ImageFormat::sniff(bytes) {
        ImageFormat::Jpeg => image::ImageFormat::Jpeg,
        ImageFormat::Png => image::ImageFormat::Png,
        ImageFormat::Unknown => {
            let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
            return Err(FrameError::UnknownFormat(head.join(" ")));
        }
    };
    Ok(ImageReader::with_format(Cursor::new(bytes), format))
}

/// Width and height from the header alone.
pub fn dimensions(bytes: &[u8]) -> Result<(u32, u32), FrameError> {
    let mut r = reader(bytes)?;
    r.limits(limits(1 << 20));
    let dec = r
        .into_decoder()
        .map_err(|e| FrameError::Decode(e.to_string()))?;
    Ok(dec.dimensions())
}

fn check_size(width: u32, height: u32) -> Result<(), FrameError> {
    if width > MAX_SIDE || height > MAX_SIDE || width as u64 * height as u64 > MAX_PIXELS {
        return Err(FrameError::TooLarge { width, height });
    }
    Ok(())
}

/// Decodes an 8-bit camera frame as packed RGB into `out` (its allocation is reused, so a
/// worker decoding frame after frame allocates once). Returns width and height.
///
/// JPEG goes to zune-jpeg directly: through `image`, every frame's headers and Huffman
/// tables were parsed three times and its bytes copied once, a fifth of the decode time on
/// small frames. The pixels are the same (tested against `image` on the fixtures).
pub fn decode_rgb8_into(bytes: &[u8], out: &mut Vec<u8>) -> Result<(u32, u32), FrameError> {
    use zune_jpeg::zune_core::{bytestream::ZCursor, colorspace::ColorSpace, options};
    if ImageFormat::sniff(bytes) != ImageFormat::Jpeg {
        let Frame::Rgb8 {
            width,
            height,
            data,
        } = decode(bytes, DType::Uint8)?
        else {
            return Err(FrameError::Decode("not an RGB frame".into()));
        };
        // image allocates PNG pixels itself: take them rather than copy them.
        *out = data;
        return Ok((width, height));
    }
    let decode_err = |e: zune_jpeg::errors::DecodeErrors| FrameError::Decode(e.to_string());
    let opts = options::DecoderOptions::default()
        .set_strict_mode(false)
        .set_max_width(MAX_SIDE as usize)
        .set_max_height(MAX_SIDE as usize)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), opts);
    dec.decode_headers().map_err(decode_err)?;
    let (w, h) = dec
        .dimensions()
        .ok_or_else(|| FrameError::Decode("no dimensions after the JPEG header".into()))?;
    let (width, height) = (w as u32, h as u32);
    check_size(width, height)?;
    let len = dec
        .output_buffer_size()
        .ok_or_else(|| FrameError::Decode("no output size after the JPEG header".into()))?;
    if len != width as usize * height as usize * 3 {
        return Err(FrameError::Decode(format!(
            "JPEG decoder output of {len} bytes for {width}x{height} RGB"
        )));
    }
    out.resize(len, 0);
    dec.decode_into(out).map_err(decode_err)?;
    Ok((width, height))
}

/// Decodes one frame. `dtype` is the feature's declared dtype: uint8 → RGB, uint16 → 16-bit
/// gray, float32 → depth from RGBA bits.
pub fn decode(bytes: &[u8], dtype: DType) -> Result<Frame, FrameError> {
    if dtype == DType::Uint8 && ImageFormat::sniff(bytes) == ImageFormat::Jpeg {
        let mut data = Vec::new();
        let (width, height) = decode_rgb8_into(bytes, &mut data)?;
        return Ok(Frame::Rgb8 {
            width,
            height,
            data,
        });
    }
    let (width, height) = dimensions(bytes)?;
    check_size(width, height)?;
    // Room for the decoded frame at 8 bytes per pixel plus decoder scratch.
    let budget = width as u64 * height as u64 * 8 + (16 << 20);
    let mut r = reader(bytes)?;
    r.limits(limits(budget));
    let img = r.decode().map_err(|e| FrameError::Decode(e.to_string()))?;
    Ok(match dtype {
        DType::Uint16 => Frame::Gray16 {
            width,
            height,
            data: img.into_luma16().into_raw(),
        },
        DType::Float32 => {
            let color = img.color();
            if color != image::ColorType::Rgba8 {
                return Err(FrameError::BadDepthLayout(format!("{color:?}")));
            }
            let raw = img.into_rgba8().into_raw();
            let data = raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            Frame::DepthF32 {
                width,
                height,
                data,
            }
        }
        _ => Frame::Rgb8 {
            width,
            height,
            data: img.into_rgb8().into_raw(),
        },
    })
}

/// Control step shown at model frame `j` (hold-last), not clamped to the episode.
pub fn source_index(j: u64, fps: Rate, control: Rate) -> u64 {
    let n = j as u128 * control.num() as u128 * fps.den() as u128;
    let d = control.den() as u128 * fps.num() as u128;
    u64::try_from(n / d).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_last_never_shows_a_change_early() {
        for control in ["3", "3.75", "5", "10", "12.5", "15", "30"] {
            let c: Rate = control.parse().unwrap();
            for fps in ["25", "8", "30000/1001"] {
                let f: Rate = fps.parse().unwrap();
                for j in 0..500u64 {
                    let k = source_index(j, f, c);
                    // Step k happens at or before model frame j ...
                    assert!(
                        k as f64 / c.as_f64() <= j as f64 / f.as_f64() + 1e-12,
                        "{control} {fps} {j}"
                    );
                    // ... and step k + 1 after it (so k is the latest one).
                    assert!((k + 1) as f64 / c.as_f64() > j as f64 / f.as_f64() - 1e-12);
                }
            }
        }
    }

    fn png(img: image::DynamicImage) -> Vec<u8> {
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    #[test]
    fn decodes_16bit_depth_and_float_depth() {
        let g = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(3, 2, |x, y| {
            image::Luma([(x * 1000 + y) as u16])
        });
        let f = decode(&png(image::DynamicImage::ImageLuma16(g)), DType::Uint16).unwrap();
        assert_eq!(
            f,
            Frame::Gray16 {
                width: 3,
                height: 2,
                data: vec![0, 1000, 2000, 1, 1001, 2001]
            }
        );
        let depths = [0.5f32, 1.25, -3.0, f32::MAX];
        let raw: Vec<u8> = depths.iter().flat_map(|d| d.to_le_bytes()).collect();
        let rgba = image::RgbaImage::from_raw(2, 2, raw).unwrap();
        let f = decode(&png(image::DynamicImage::ImageRgba8(rgba)), DType::Float32).unwrap();
        assert_eq!(
            f,
            Frame::DepthF32 {
                width: 2,
                height: 2,
                data: depths.to_vec()
            }
        );
    }

    #[test]
    fn hostile_header_is_refused_before_allocating() {
        // A valid PNG header claiming 100000 x 100000 pixels, with no pixel data behind it.
        let mut bytes = png(image::DynamicImage::ImageRgb8(image::RgbImage::new(1, 1)));
        bytes[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        bytes[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let e = decode(&bytes, DType::Uint8).unwrap_err();
        assert!(
            matches!(e, FrameError::TooLarge { .. } | FrameError::Decode(_)),
            "{e:?}"
        );
        assert!(matches!(
            decode(b"GIF89a....", DType::Uint8),
            Err(FrameError::UnknownFormat(_))
        ));
        assert!(decode(&[0xFF, 0xD8, 0xFF, 0x00, 0x01], DType::Uint8).is_err());
        // The direct JPEG path checks the header too: a valid JPEG whose SOF0 claims
        // 16000 x 16000 pixels (256 Mpx) is refused without decoding.
        let mut jpg = Vec::new();
        image::DynamicImage::ImageRgb8(image::RgbImage::new(8, 8))
            .write_to(&mut Cursor::new(&mut jpg), image::ImageFormat::Jpeg)
            .unwrap();
        let sof = jpg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
        jpg[sof + 5..sof + 7].copy_from_slice(&16_000u16.to_be_bytes());
        jpg[sof + 7..sof + 9].copy_from_slice(&16_000u16.to_be_bytes());
        let mut buf = Vec::new();
        let e = decode_rgb8_into(&jpg, &mut buf).unwrap_err();
        assert_eq!(
            e,
            FrameError::TooLarge {
                width: 16_000,
                height: 16_000
            }
        );
        assert!(buf.capacity() < 1 << 20);
    }
}
