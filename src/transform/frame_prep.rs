//! Frame preparation for a pack's video input: pixels resized as the pack declares (an exact
//! whole-factor box, or a convolution through fast_image_resize), cropped, and normalized
//! into planar floats, or kept as 16-bit levels with the affine map that gives those floats.

use crate::transform::frames::{Frame, FrameError};
use crate::transform::pack::{Filter, Resize, VideoSpec};

/// Resizes an RGB frame per the video spec and appends it to `out` as normalized planar CHW floats.
pub fn prepare(frame: &Frame, spec: &VideoSpec, out: &mut Vec<f32>) -> Result<(), FrameError> {
    let Frame::Rgb8 {
        width,
        height,
        data,
    } = frame
    else {
        return Err(FrameError::Decode(
            "a model's video input needs an 8-bit RGB camera view, not depth".into(),
        ));
    };
    prepare_rgb8(*width, *height, data, spec, out)
}

/// [`prepare`] for packed RGB pixels.
pub fn prepare_rgb8(
    width: u32,
    height: u32,
    data: &[u8],
    spec: &VideoSpec,
    out: &mut Vec<f32>,
) -> Result<(), FrameError> {
    prepare_as(width, height, data, spec, out).map(|_| ())
}

/// [`prepare_rgb8`] kept as integer levels (a block sum or a resized 8-bit value per
/// output value) with the map that makes them the model's floats: half the memory of the
/// floats, and [`Affine::extend`] gives their very bits. `None`, appending nothing, when a
/// level would not fit 16 bits (box blocks of more than 257 pixels).
pub fn prepare_rgb8_levels(
    width: u32,
    height: u32,
    data: &[u8],
    spec: &VideoSpec,
    out: &mut Vec<u16>,
) -> Result<Option<Affine>, FrameError> {
    let px = Pixels {
        width: width as usize,
        height: height as usize,
        data,
    };
    if box_factors(px, spec).is_some_and(|(fx, fy)| fx * fy * 255 > u16::MAX as usize) {
        return Ok(None);
    }
    prepare_as(width, height, data, spec, out).map(Some)
}

/// The map from a frame's stored levels to its model values: `level * k + bias` per channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    k: [f32; 3],
    bias: [f32; 3],
}

impl Affine {
    /// Appends the model values of one frame's `levels` (its three planes back to back).
    pub fn extend(&self, levels: &[u16], out: &mut Vec<f32>) {
        let plane = levels.len() / 3;
        for (c, p) in levels.chunks_exact(plane.max(1)).take(3).enumerate() {
            out.extend(
                p.iter()
                    .map(|&q| f32::of(q as u32, self.k[c], self.bias[c])),
            );
        }
    }
}

/// What a prepared value is kept as: the model's float, or the level it is computed from.
/// Both kernels compute `level as f32 * k + bias` in exactly one place, here.
trait Level: Copy + Default {
    fn of(level: u32, k: f32, bias: f32) -> Self;
}

impl Level for f32 {
    #[inline(always)]
    fn of(level: u32, k: f32, bias: f32) -> f32 {
        level as f32 * k + bias
    }
}

impl Level for u16 {
    #[inline(always)]
    fn of(level: u32, _: f32, _: f32) -> u16 {
        level as u16
    }
}

fn prepare_as<T: Level>(
    width: u32,
    height: u32,
    data: &[u8],
    spec: &VideoSpec,
    out: &mut Vec<T>,
) -> Result<Affine, FrameError> {
    let px = Pixels {
        width: width as usize,
        height: height as usize,
        data,
    };
    let norm = Normalize::of(spec);
    if let Some(k) = box_whole_factor(px, spec, &norm, out) {
        return Ok(Affine { k, bias: norm.bias });
    }
    resize_convolution(px, spec, &norm, out)?;
    Ok(Affine {
        k: norm.scale,
        bias: norm.bias,
    })
}

/// Packed 8-bit RGB pixels of one decoded frame.
#[derive(Clone, Copy)]
struct Pixels<'a> {
    width: usize,
    height: usize,
    data: &'a [u8],
}

/// v = (p / 255 * (hi - lo) + lo - mean) / std, folded into one multiply-add per channel.
struct Normalize {
    scale: [f32; 3],
    bias: [f32; 3],
}

impl Normalize {
    fn of(spec: &VideoSpec) -> Normalize {
        let (lo, hi) = (spec.range[0], spec.range[1]);
        Normalize {
            scale: std::array::from_fn(|c| (hi - lo) / 255.0 / spec.std[c]),
            bias: std::array::from_fn(|c| (lo - spec.mean[c]) / spec.std[c]),
        }
    }
}

/// Appends the three channel planes of one frame (`plane` values each) and returns them.
fn append_planes<T: Level>(out: &mut Vec<T>, plane: usize) -> (&mut [T], &mut [T], &mut [T]) {
    let base = out.len();
    out.resize(base + 3 * plane, T::default());
    let (r, gb) = out[base..].split_at_mut(plane);
    let (g, b) = gb.split_at_mut(plane);
    (r, g, b)
}

/// The box filter at whole-number factors (256 -> 64, 128 -> 64, the common OXE cases): each
/// output pixel is the exact mean of its fx x fy block, summed in integers and normalized
/// once, straight into the planar output. The same kernel as the general path, without its
/// per-call coefficient tables and intermediate 8-bit image (2.8x faster per 128px frame,
/// 1.6x at 256px, where reading the pixels dominates).
/// Returns the per-block-sum scale, or `None`, doing nothing, when the sizes are not whole
/// multiples.
fn box_whole_factor<T: Level>(
    px: Pixels,
    spec: &VideoSpec,
    norm: &Normalize,
    out: &mut Vec<T>,
) -> Option<[f32; 3]> {
    let (fx, fy) = box_factors(px, spec)?;
    let [th, tw] = spec.size.map(|v| v as usize);
    let n = (fx * fy) as f32;
    let k: [f32; 3] = std::array::from_fn(|c| norm.scale[c] / n);
    let bias = norm.bias;
    let (r, g, b) = append_planes(out, tw * th);
    let job = BoxJob {
        data: px.data,
        w3: px.width * 3,
        fx,
        fy,
        k,
        bias,
        planes: Planes { r, g, b, tw },
    };
    // The same integer sums whatever the vector width, so the same bytes on every CPU.
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { box_blocks_avx2(job) };
        return Some(k);
    }
    box_blocks(job);
    Some(k)
}

/// The block sizes of [`box_whole_factor`] when it applies to `px`.
fn box_factors(px: Pixels, spec: &VideoSpec) -> Option<(usize, usize)> {
    let [th, tw] = spec.size.map(|v| v as usize);
    let Pixels {
        width: w,
        height: h,
        data,
    } = px;
    if spec.filter != Filter::Box || tw == 0 || th == 0 || w % tw != 0 || h % th != 0 {
        return None;
    }
    let (fx, fy) = (w / tw, h / th);
    // A centre crop is a no-op only when the aspect ratio already matches.
    if spec.resize == Resize::ShortSideCenterCrop && fx != fy {
        return None;
    }
    // Column sums stay exact in u16 (8 lanes per SSE2 add), block sums in u32 and f32.
    if fy > 257 || (fx * fy) as u64 * 255 >= 1 << 24 || data.len() != w * h * 3 {
        return None;
    }
    Some((fx, fy))
}

/// The output planes of one frame, `tw` values per row.
struct Planes<'a, T> {
    r: &'a mut [T],
    g: &'a mut [T],
    b: &'a mut [T],
    tw: usize,
}

/// One frame's block means: packed RGB rows of `w3` bytes, `fx` x `fy` blocks, the
/// normalization folded into `k` (per block sum) and `bias`.
struct BoxJob<'a, T> {
    data: &'a [u8],
    w3: usize,
    fx: usize,
    fy: usize,
    k: [f32; 3],
    bias: [f32; 3],
    planes: Planes<'a, T>,
}

/// [`box_blocks`] compiled for AVX2: column sums twice as wide (frame prep of 200 episodes
/// of 256px frames: 3.2 -> 3.0 thread-s, with the decode).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn box_blocks_avx2<T: Level>(job: BoxJob<T>) {
    box_blocks(job)
}

/// The block means of [`box_whole_factor`], row of blocks by row of blocks.
#[inline(always)]
fn box_blocks<T: Level>(job: BoxJob<T>) {
    let BoxJob {
        data,
        w3,
        fx,
        fy,
        k,
        bias,
        planes: Planes { r, g, b, tw },
    } = job;
    let mut acc = vec![0u16; w3];
    let rows_out = r
        .chunks_exact_mut(tw)
        .zip(g.chunks_exact_mut(tw))
        .zip(b.chunks_exact_mut(tw));
    for (oy, ((r, g), b)) in rows_out.enumerate() {
        // Column sums over the block's fy rows (widening adds the compiler vectorizes) ...
        let rows = &data[oy * fy * w3..][..fy * w3];
        let (first, rest) = rows.split_at(w3);
        for (a, &p) in acc.iter_mut().zip(first) {
            *a = p as u16;
        }
        for row in rest.chunks_exact(w3) {
            for (a, &p) in acc.iter_mut().zip(row) {
                *a += p as u16;
            }
        }
        // ... then fx neighbouring columns per channel, specialized for the usual factors.
        let out_row = (r, g, b);
        match fx {
            1 => block_row(&acc, 1, k, bias, out_row),
            2 => block_row(&acc, 2, k, bias, out_row),
            4 => block_row(&acc, 4, k, bias, out_row),
            f => block_row(&acc, f, k, bias, out_row),
        }
    }
}

/// One output row of [`box_whole_factor`]: sums of `fx` packed RGB column sums per channel.
#[inline(always)]
fn block_row<T: Level>(
    acc: &[u16],
    fx: usize,
    k: [f32; 3],
    bias: [f32; 3],
    (r, g, b): (&mut [T], &mut [T], &mut [T]),
) {
    let blocks = acc.chunks_exact(3 * fx);
    for (((block, r), g), b) in blocks.zip(r).zip(g).zip(b) {
        let mut s = [0u32; 3];
        for px in block.chunks_exact(3) {
            s[0] += px[0] as u32;
            s[1] += px[1] as u32;
            s[2] += px[2] as u32;
        }
        *r = T::of(s[0], k[0], bias[0]);
        *g = T::of(s[1], k[1], bias[1]);
        *b = T::of(s[2], k[2], bias[2]);
    }
}

/// Any size, any kernel: fast_image_resize to 8-bit, then normalized to planar floats.
fn resize_convolution<T: Level>(
    px: Pixels,
    spec: &VideoSpec,
    norm: &Normalize,
    out: &mut Vec<T>,
) -> Result<(), FrameError> {
    let [th, tw] = spec.size;
    let (width, height, data) = (px.width as u32, px.height as u32, px.data);
    // fast_image_resize: SIMD convolution, several times faster than image's generic filters
    // on this hot path (every frame of every episode). Bilinear = a triangle kernel.
    let src = fast_image_resize::images::ImageRef::new(
        width,
        height,
        data,
        fast_image_resize::PixelType::U8x3,
    )
    .map_err(|e| FrameError::Decode(format!("frame buffer: {e}")))?;
    // A centre crop as MMAudio's data path makes it (torchvision's `Resize(short)` then
    // `CenterCrop`): the whole frame resized to cover the target, then the centre cut out.
    // Cropping the source first and resizing that would weigh other pixels at the edges.
    let cover = (spec.resize == Resize::ShortSideCenterCrop)
        .then(|| cover_size(width, height, tw, th))
        .filter(|&(w, h)| (w, h) != (tw, th));
    let (rw, rh) = cover.unwrap_or((tw, th));
    let mut dst = fast_image_resize::images::Image::new(rw, rh, fast_image_resize::PixelType::U8x3);
    use fast_image_resize::FilterType;
    let filter = match spec.filter {
        Filter::Bilinear => FilterType::Bilinear,
        Filter::Box => FilterType::Box,
        Filter::Bicubic => FilterType::CatmullRom,
        Filter::Lanczos3 => FilterType::Lanczos3,
    };
    let options = fast_image_resize::ResizeOptions::new()
        .resize_alg(fast_image_resize::ResizeAlg::Convolution(filter));
    thread_local! {
        // A resizer keeps its coefficient tables and scratch buffers between frames.
        static RESIZER: std::cell::RefCell<fast_image_resize::Resizer> = std::cell::RefCell::new(fast_image_resize::Resizer::new());
    }
    RESIZER
        .with(|r| r.borrow_mut().resize(&src, &mut dst, &options))
        .map_err(|e| FrameError::Decode(format!("resize: {e}")))?;
    let (scale, bias) = (norm.scale, norm.bias);
    let (r, g, b) = append_planes(out, (tw * th) as usize);
    // torchvision's CenterCrop offsets: Python's round, halves to even.
    let offset = |have: u32, want: u32| ((have - want) as f64 / 2.0).round_ties_even() as usize;
    let (left, top) = (offset(rw, tw), offset(rh, th));
    let buf = dst.buffer();
    let mut i = 0;
    for y in top..top + th as usize {
        let row = &buf[(y * rw as usize + left) * 3..(y * rw as usize + left + tw as usize) * 3];
        for p in row.chunks_exact(3) {
            r[i] = T::of(p[0] as u32, scale[0], bias[0]);
            g[i] = T::of(p[1] as u32, scale[1], bias[1]);
            b[i] = T::of(p[2] as u32, scale[2], bias[2]);
            i += 1;
        }
    }
    Ok(())
}

/// The size a `w` x `h` frame is resized to before a centre crop to `tw` x `th`, as
/// torchvision's `Resize(int)` computes it for a square target (the short side to the
/// target, the long side truncated); for another target, the smallest cover of it.
fn cover_size(w: u32, h: u32, tw: u32, th: u32) -> (u32, u32) {
    if tw == th {
        let side = tw as u64;
        return if w <= h {
            (tw, ((side * h as u64) / w.max(1) as u64).max(side) as u32)
        } else {
            (((side * w as u64) / h.max(1) as u64).max(side) as u32, th)
        };
    }
    let scale = (tw as f64 / w.max(1) as f64).max(th as f64 / h.max(1) as f64);
    let cw = ((w as f64 * scale) as u32).max(tw);
    let ch = ((h as f64 * scale) as u32).max(th);
    (cw, ch)
}

// The tests find their RLDS data where the integration tests do.
#[cfg(test)]
#[path = "../../tests/shared/test_data.rs"]
mod test_data;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Rate;
    use crate::transform::frames::decode_rgb8_into;

    /// A 2x2 stretched video input with the given kernel and value mapping.
    fn spec_2x2(filter: Filter, range: [f32; 2], mean: [f32; 3], std: [f32; 3]) -> VideoSpec {
        VideoSpec {
            input: "frames".into(),
            fps: Rate::hz(25),
            window_frames: 1,
            size: [2, 2],
            resize: Resize::Stretch,
            filter,
            range,
            mean,
            std,
            layout: "NTCHW".into(),
        }
    }

    #[test]
    fn levels_that_would_not_fit_16_bits_are_refused_and_nothing_is_kept() {
        // 34x34 blocks: sums up to 294 780, past u16; 16x16 blocks fit (65 280).
        let spec = spec_2x2(Filter::Box, [0.0, 1.0], [0.0; 3], [1.0; 3]);
        let (wide, fits) = (vec![255u8; 68 * 68 * 3], vec![255u8; 32 * 32 * 3]);
        let mut levels = Vec::new();
        assert_eq!(
            prepare_rgb8_levels(68, 68, &wide, &spec, &mut levels).unwrap(),
            None
        );
        assert!(levels.is_empty());
        let map = prepare_rgb8_levels(32, 32, &fits, &spec, &mut levels)
            .unwrap()
            .unwrap();
        assert_eq!(levels, vec![65280u16; 12]);
        let (mut floats, mut direct) = (Vec::new(), Vec::new());
        map.extend(&levels, &mut floats);
        prepare_rgb8(32, 32, &fits, &spec, &mut direct).unwrap();
        assert_eq!(bits(&floats), bits(&direct));
        assert!(floats.iter().all(|v| (v - 1.0).abs() < 1e-6));
    }

    #[test]
    fn the_declared_filter_is_the_one_applied() {
        // 8x8, left half black, right half white, shrunk 4x: an area average keeps the edge
        // between the two output columns; a triangle kernel (8 px wide here) blurs across it.
        let data: Vec<u8> = (0..64)
            .flat_map(|i| [if i % 8 < 4 { 0u8 } else { 255 }; 3])
            .collect();
        let shrink = |filter| {
            let spec = spec_2x2(filter, [0.0, 1.0], [0.0; 3], [1.0; 3]);
            let mut out = Vec::new();
            prepare_rgb8(8, 8, &data, &spec, &mut out).unwrap();
            out[..2].to_vec() // first row of the red plane
        };
        assert_eq!(shrink(Filter::Box), vec![0.0, 1.0]);
        let tri = shrink(Filter::Bilinear);
        assert!(tri[0] > 0.05 && tri[1] < 0.95, "{tri:?}");
        assert_ne!(shrink(Filter::Bicubic), tri);
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// [`box_whole_factor`] without the AVX2 dispatch.
    fn portable_box(px: Pixels, spec: &VideoSpec) -> Vec<f32> {
        let norm = Normalize::of(spec);
        let [th, tw] = spec.size.map(|v| v as usize);
        let (fx, fy) = (px.width / tw, px.height / th);
        let n = (fx * fy) as f32;
        let k: [f32; 3] = std::array::from_fn(|c| norm.scale[c] / n);
        let mut out = Vec::new();
        let (r, g, b) = append_planes(&mut out, tw * th);
        box_blocks(BoxJob {
            data: px.data,
            w3: px.width * 3,
            fx,
            fy,
            k,
            bias: norm.bias,
            planes: Planes { r, g, b, tw },
        });
        out
    }

    #[test]
    fn whole_factor_box_matches_the_general_resize_on_real_frames() {
        use crate::source::tfds::{self, Build, RecordStream};
        let fixtures = super::test_data::rlds_fixtures(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
            crate::sample::write_fixture,
        );
        // (build, view, target [h, w], resize, whether the sizes are whole multiples)
        let cases = [
            ("ds_a/1.0.0", "image", [64, 64], Resize::Stretch, true), // 256 -> 64
            ("ds_a/1.0.0", "wrist_image", [64, 64], Resize::Stretch, true), // 128 -> 64
            ("ds_a/1.0.0", "wrist_image", [32, 64], Resize::Stretch, true), // 2 x 4
            (
                "ds_a/1.0.0",
                "wrist_image",
                [32, 64],
                Resize::ShortSideCenterCrop,
                false,
            ),
            ("ds_b/1.0.0", "image", [48, 64], Resize::Stretch, true), // 320x240 PNG, 5x
            (
                "octo_bridge_debug/bridge_dataset/1.0.0",
                "image_0",
                [64, 64],
                Resize::Stretch,
                true,
            ),
            (
                "tfds_bridge_dummy/bridge/1.0.0",
                "image",
                [48, 64],
                Resize::ShortSideCenterCrop,
                true,
            ),
            (
                "tfds_bridge_dummy/bridge/1.0.0",
                "image",
                [64, 64],
                Resize::Stretch,
                false,
            ),
        ];
        for (dir, view, size, resize, whole) in cases {
            let build = Build::open(&fixtures.join(dir)).unwrap();
            let raw = RecordStream::new(&build, &[])
                .unwrap()
                .next()
                .unwrap()
                .unwrap();
            let ep = tfds::decode_episode(&build.schema, raw).unwrap();
            let col = ep
                .views()
                .find(|c| c.leaf.key.ends_with(&format!("/{view}")))
                .unwrap();
            let mut spec = spec_2x2(Filter::Box, [0.0, 1.0], [0.0; 3], [1.0; 3]);
            (spec.size, spec.resize) = (size, resize);
            let norm = Normalize::of(&spec);
            for k in [0, ep.num_steps / 2, ep.num_steps - 1] {
                let mut px = Vec::new();
                let (w, h) = decode_rgb8_into(col.bytes_step(k).unwrap(), &mut px).unwrap();
                let (mut fast, mut general) = (Vec::<f32>::new(), Vec::<f32>::new());
                let pixels = Pixels {
                    width: w as usize,
                    height: h as usize,
                    data: &px,
                };
                let took = box_whole_factor(pixels, &spec, &norm, &mut fast).is_some();
                assert_eq!(took, whole, "{dir} {view} {size:?}");
                // Kept as levels, the frame gives the floats' very bits back, either path.
                let mut levels = Vec::new();
                let map = prepare_rgb8_levels(w, h, &px, &spec, &mut levels)
                    .unwrap()
                    .unwrap();
                let (mut floats, mut direct) = (Vec::new(), Vec::new());
                map.extend(&levels, &mut floats);
                prepare_rgb8(w, h, &px, &spec, &mut direct).unwrap();
                assert_eq!(bits(&floats), bits(&direct), "{dir} {view} {size:?}");
                if took {
                    assert_eq!(
                        bits(&fast),
                        bits(&portable_box(pixels, &spec)),
                        "{dir} {view}"
                    );
                }
                resize_convolution(pixels, &spec, &norm, &mut general).unwrap();
                if !took {
                    assert!(fast.is_empty());
                    continue;
                }
                assert_eq!(fast.len(), general.len());
                // The general path rounds to 8 bits after each of its two passes: at most a
                // level apart, and no systematic offset (a bias would show in the mean).
                let diff: Vec<f32> = fast
                    .iter()
                    .zip(&general)
                    .map(|(a, b)| (a - b).abs())
                    .collect();
                let worst = diff.iter().fold(0.0f32, |a, &b| a.max(b)) * 255.0;
                let mean = diff.iter().sum::<f32>() / diff.len() as f32 * 255.0;
                let at =
                    format!("{dir} {view} {size:?} step {k}: worst {worst} levels, mean {mean}");
                assert!(worst <= 1.0 + 1e-4 && mean <= 0.5, "{at}");
            }
        }
    }

    #[test]
    fn prepare_normalizes_planar() {
        let spec = spec_2x2(
            Filter::Bilinear,
            [-1.0, 1.0],
            [0.0, 0.5, 0.0],
            [1.0, 0.5, 2.0],
        );
        let f = Frame::Rgb8 {
            width: 2,
            height: 2,
            data: vec![255, 0, 255, 255, 0, 255, 255, 0, 255, 255, 0, 255],
        };
        let mut out = Vec::new();
        prepare(&f, &spec, &mut out).unwrap();
        assert_eq!(out.len(), 12);
        assert_eq!(&out[0..4], &[1.0; 4]);
        assert_eq!(&out[4..8], &[-3.0; 4]);
        assert_eq!(&out[8..12], &[0.5; 4]);
    }

    #[test]
    fn a_centre_crop_is_made_as_torchvision_makes_it_resize_then_cut() {
        // torchvision's Resize(224) then CenterCrop(224), as MMAudio's load_video does.
        assert_eq!(cover_size(640, 480, 224, 224), (298, 224));
        assert_eq!(cover_size(480, 640, 224, 224), (224, 298));
        assert_eq!(cover_size(320, 180, 224, 224), (398, 224));
        assert_eq!(cover_size(256, 256, 224, 224), (224, 224));
        // A 640x480 frame whose left and right thirds differ: the cut keeps the middle of
        // the resized frame, so its first column is the resized frame's column 37 (of 298).
        let (w, h) = (640u32, 480u32);
        let data: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let x = i % w;
                [(x * 255 / (w - 1)) as u8, 0, 0]
            })
            .collect();
        let spec = VideoSpec {
            input: "sync_frames".into(),
            fps: Rate::hz(25),
            window_frames: 1,
            size: [224, 224],
            resize: Resize::ShortSideCenterCrop,
            filter: Filter::Bicubic,
            range: [0.0, 255.0],
            mean: [0.0; 3],
            std: [1.0; 3],
            layout: "NTCHW".into(),
        };
        let mut out = Vec::new();
        prepare_rgb8(w, h, &data, &spec, &mut out).unwrap();
        // A horizontal ramp resized to 298 columns: column c is near 255 * c / 297.
        let first = out[0];
        let want = 255.0 * 37.0 / 297.0;
        assert!((first - want).abs() <= 2.0, "{first} vs {want}");
        let last = out[223];
        let want = 255.0 * 260.0 / 297.0;
        assert!((last - want).abs() <= 2.0, "{last} vs {want}");
    }
}
