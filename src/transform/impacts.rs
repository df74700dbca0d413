//! Visual impact events: the frames where a moving thing is arrested after speeding up (a
//! dropped block landing, a bounce), found one frame at a time so memory stays four frames.
//!
//! Whole-frame motion cannot see an impact: the arm keeps moving, and the arm's own stops
//! (the end of a transport, fingers closing) are stops too but make no sound. So a candidate
//! is a frame where motion in some region stops (clearly more motion arriving at the frame
//! than leaving it anywhere near), and the candidate is an impact when the content that
//! stopped there was accelerating: its displacement into the frame, found by block matching,
//! is larger than its displacement one interval before (followed back to where it was).
//! Constant-speed or slowing motion that ends (a controlled stop) is not an impact.

use std::collections::VecDeque;

use crate::time::Rate;
use crate::transform::pack::{Filter, Resize, VideoSpec};

/// Frames are compared at this size (square, RGB in [0, 1]).
pub const SIDE: usize = 128;
/// Motion cells: 8 x 8 of 16 px.
const CELL: usize = 16;
const GRID: usize = SIDE / CELL;
/// Summed cell drop below which a frame is no candidate.
const MIN_DROP: f32 = 0.05;
/// A cell stops when its motion exceeds twice the largest next motion around it.
const STOP_RATIO: f32 = 2.0;
/// A pixel changed when some channel moved by more than this.
const CHANGED: f32 = 0.08;
/// Block matching: patch side and search radius (px at [`SIDE`]).
const PATCH: usize = 16;
const RADIUS: isize = 24;
/// An impact: at least this displacement into the frame, and this much faster than before.
const MIN_SPEED: f64 = 3.0;
const SPEED_UP: f64 = 1.15;

/// The frame preparation the detector works on.
pub fn spec() -> VideoSpec {
    VideoSpec {
        input: "impacts".into(),
        fps: Rate::hz(1),
        window_frames: 1,
        size: [SIDE as u32, SIDE as u32],
        resize: Resize::Stretch,
        filter: Filter::Box,
        range: [0.0, 1.0],
        mean: [0.0; 3],
        std: [1.0; 3],
        layout: "NTCHW".into(),
    }
}

/// Floats in one prepared frame.
pub const FRAME_LEN: usize = 3 * SIDE * SIDE;

/// One candidate frame, as the detector judged it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub frame: u64,
    /// Summed motion drop of the cells that stopped.
    pub drop: f32,
    /// Displacement (px at [`SIDE`]) into the frame, and one interval before.
    pub speed: f32,
    pub speed_before: f32,
    pub impact: bool,
}

/// Streams an episode's frames and finds its impacts.
pub struct Tracker {
    spec: VideoSpec,
    /// The last four frames ([`spec`], CHW): k - 2, k - 1, k, k + 1 once full.
    window: VecDeque<Vec<f32>>,
    /// Frames pushed so far.
    pushed: usize,
    /// Cell motion of the newest interval, measured as the last frame's "after": the next
    /// frame's "moving".
    newest: Option<[[f32; GRID]; GRID]>,
    candidates: Vec<Candidate>,
}

impl Default for Tracker {
    fn default() -> Tracker {
        Tracker {
            spec: spec(),
            window: VecDeque::with_capacity(4),
            pushed: 0,
            newest: None,
            candidates: Vec::new(),
        }
    }
}

impl Tracker {
    pub fn new() -> Tracker {
        Tracker::default()
    }

    /// Adds the next decoded frame (packed 8-bit RGB), prepared at [`spec`] into the buffer
    /// of the frame that leaves the window. A frame that fails is not added (its episode is
    /// given up).
    pub fn push_rgb8(
        &mut self,
        width: u32,
        height: u32,
        data: &[u8],
    ) -> Result<(), crate::transform::frames::FrameError> {
        let mut f = self.recycled();
        crate::transform::frame_prep::prepare_rgb8(width, height, data, &self.spec, &mut f)?;
        self.append(f);
        Ok(())
    }

    /// Adds the next prepared frame (ignored unless it is [`FRAME_LEN`] floats).
    pub fn push(&mut self, frame: &[f32]) {
        if frame.len() != FRAME_LEN {
            return;
        }
        let mut f = self.recycled();
        f.extend_from_slice(frame);
        self.append(f);
    }

    /// An empty buffer: the oldest frame's once the window is full.
    fn recycled(&mut self) -> Vec<f32> {
        let mut f = if self.window.len() == 4 {
            self.window.pop_front().unwrap_or_default()
        } else {
            Vec::with_capacity(FRAME_LEN)
        };
        f.clear();
        f
    }

    fn append(&mut self, f: Vec<f32>) {
        self.window.push_back(f);
        self.pushed += 1;
        // Frame k = pushed - 2 now has its successor.
        if self.pushed >= 3 {
            self.judge(self.pushed - 2, true);
        }
    }

    /// The impact strength of every frame (0 where none), and the candidates judged.
    pub fn finish(mut self) -> (Vec<f32>, Vec<Candidate>) {
        if self.pushed >= 2 {
            self.judge(self.pushed - 1, false);
        }
        let mut strength = vec![0f32; self.pushed];
        for c in self.candidates.iter().filter(|c| c.impact) {
            strength[c.frame as usize] = c.drop;
        }
        (strength, self.candidates)
    }

    /// Judges frame `k`: the window ends at k + 1 when `has_next`, else at k.
    fn judge(&mut self, k: usize, has_next: bool) {
        let w: Vec<&[f32]> = self.window.iter().map(Vec::as_slice).collect();
        let end = w.len() - usize::from(has_next);
        // end - 1 is frame k.
        let (cur, prev) = (w[end - 1], w[end - 2]);
        let before = end.checked_sub(3).map(|i| w[i]);
        let next = has_next.then(|| w[end]);
        // Each interval's motion is measured once: as one frame's "after", then as the next
        // frame's "moving".
        let moving = self.newest.take().unwrap_or_else(|| cell_motion(prev, cur));
        let out = next.map(|n| cell_motion(cur, n));
        self.newest = out;
        let after = out.map_or([[0f32; GRID]; GRID], |m| dilate(&m));
        let (mut drop, mut best, mut at) = (0f32, 0f32, (0, 0));
        for i in 0..GRID {
            for j in 0..GRID {
                let d = (moving[i][j] - STOP_RATIO * after[i][j]).max(0.0);
                drop += d;
                if d > best {
                    (best, at) = (d, (i, j));
                }
            }
        }
        if drop < MIN_DROP {
            return;
        }
        let Some((y, x)) = arrived_centre(prev, cur, next, at) else {
            return;
        };
        let (dy, dx) = best_match(prev, cur, y, x);
        let speed = (dy as f64).hypot(dx as f64);
        let speed_before = before.map_or(0.0, |b| {
            let (py, px) = (clamp_patch(y as isize - dy), clamp_patch(x as isize - dx));
            let (ey, ex) = best_match(b, prev, py, px);
            (ey as f64).hypot(ex as f64)
        });
        self.candidates.push(Candidate {
            frame: k as u64,
            drop,
            speed: speed as f32,
            speed_before: speed_before as f32,
            impact: speed >= MIN_SPEED && speed >= SPEED_UP * speed_before,
        });
    }
}

/// The impact strength of every frame of an already prepared episode (`frames`: [`FRAME_LEN`]
/// floats per step).
pub fn strength(frames: &[f32]) -> Vec<f32> {
    let mut t = Tracker::new();
    frames.chunks_exact(FRAME_LEN).for_each(|f| t.push(f));
    t.finish().0
}

/// The frames with an impact.
pub fn events(strength: &[f32]) -> Vec<u64> {
    (0..strength.len() as u64)
        .filter(|&k| strength[k as usize] > 0.0)
        .collect()
}

fn px(f: &[f32], c: usize, y: usize, x: usize) -> f32 {
    f[(c * SIDE + y) * SIDE + x]
}

/// Mean over each cell of the channel-mean absolute difference. Each cell's sum takes its
/// pixels in the order of [`cell_motion_plain`] (channel, row, column), so the same bits,
/// a cell's row at a time without per-pixel indexing.
fn cell_motion(a: &[f32], b: &[f32]) -> [[f32; GRID]; GRID] {
    let mut m = [[0f32; GRID]; GRID];
    let rows = a
        .chunks_exact(SIDE)
        .zip(b.chunks_exact(SIDE))
        .take(3 * SIDE);
    for (i, (ra, rb)) in rows.enumerate() {
        let cells = &mut m[i % SIDE / CELL];
        for (acc, (pa, pb)) in cells
            .iter_mut()
            .zip(ra.chunks_exact(CELL).zip(rb.chunks_exact(CELL)))
        {
            let mut sum = *acc;
            for (p, q) in pa.iter().zip(pb) {
                sum += (p - q).abs();
            }
            *acc = sum;
        }
    }
    let n = (3 * CELL * CELL) as f32;
    m.iter_mut().flatten().for_each(|v| *v /= n);
    m
}

/// [`cell_motion`] pixel by pixel: the order of additions it must keep.
#[cfg(test)]
fn cell_motion_plain(a: &[f32], b: &[f32]) -> [[f32; GRID]; GRID] {
    let mut m = [[0f32; GRID]; GRID];
    for c in 0..3 {
        for y in 0..SIDE {
            let row = (c * SIDE + y) * SIDE;
            for x in 0..SIDE {
                m[y / CELL][x / CELL] += (a[row + x] - b[row + x]).abs();
            }
        }
    }
    let n = (3 * CELL * CELL) as f32;
    m.iter_mut().flatten().for_each(|v| *v /= n);
    m
}

/// Largest value over each cell's 3 x 3 neighbourhood.
fn dilate(m: &[[f32; GRID]; GRID]) -> [[f32; GRID]; GRID] {
    let mut out = [[0f32; GRID]; GRID];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            for row_m in &m[i.saturating_sub(1)..(i + 2).min(GRID)] {
                for &x in &row_m[j.saturating_sub(1)..(j + 2).min(GRID)] {
                    *v = v.max(x);
                }
            }
        }
    }
    out
}

fn changed(a: &[f32], b: &[f32], y: usize, x: usize) -> bool {
    (0..3).any(|c| (px(a, c, y, x) - px(b, c, y, x)).abs() > CHANGED)
}

/// The top-left corner of a patch centred on the pixels around `cell` that changed into
/// frame k and stay (no change to the next frame), if there are a few.
fn arrived_centre(
    prev: &[f32],
    cur: &[f32],
    next: Option<&[f32]>,
    (ci, cj): (usize, usize),
) -> Option<(usize, usize)> {
    let (y0, y1) = (
        (ci * CELL).saturating_sub(CELL),
        (ci * CELL + 2 * CELL).min(SIDE),
    );
    let (x0, x1) = (
        (cj * CELL).saturating_sub(CELL),
        (cj * CELL + 2 * CELL).min(SIDE),
    );
    let (mut n, mut sy, mut sx) = (0usize, 0usize, 0usize);
    for y in y0..y1 {
        for x in x0..x1 {
            if changed(prev, cur, y, x) && next.is_none_or(|f| !changed(cur, f, y, x)) {
                (n, sy, sx) = (n + 1, sy + y, sx + x);
            }
        }
    }
    if n < 4 {
        return None;
    }
    let centre =
        |s: usize| clamp_patch((s as f64 / n as f64 - PATCH as f64 / 2.0).round() as isize);
    Some((centre(sy), centre(sx)))
}

fn clamp_patch(v: isize) -> usize {
    v.clamp(0, (SIDE - PATCH) as isize) as usize
}

/// The displacement (dy, dx) that brought the patch of `b` at (y, x) from `a`: the one with
/// the least mean absolute difference, shorter ones preferred on ties.
///
/// Exactly the exhaustive raster-order search ([`best_match_exhaustive`]), faster: the
/// displacements are tried nearest first, so a good match is found early, and a candidate is
/// dropped as soon as its partial cost exceeds the best (a sum of non-negative terms only
/// grows, rounding included). Equal costs go to the earlier one in raster order, as the
/// exhaustive search's strict `<` does.
fn best_match(a: &[f32], b: &[f32], y: usize, x: usize) -> (isize, isize) {
    let per_px = (3 * PATCH * PATCH) as f64;
    // (cost, raster index, dy, dx)
    let mut best = (f64::INFINITY, usize::MAX, 0, 0);
    for &(dy, dx, raster, penalty) in search_order() {
        let Some(from) = source_corner((y, x), dy, dx) else {
            continue;
        };
        let over = |sad: f32| f64::from(sad) / per_px + penalty > best.0;
        let Some(sad) = patch_sad(a, b, from, (y, x), over) else {
            continue;
        };
        let cost = f64::from(sad) / per_px + penalty;
        if cost < best.0 || (cost == best.0 && raster < best.1) {
            best = (cost, raster, dy, dx);
        }
    }
    (best.2, best.3)
}

/// The corner in the earlier frame that displacement (dy, dx) brings to `at`, if the patch
/// there lies inside the frame.
fn source_corner((y, x): (usize, usize), dy: isize, dx: isize) -> Option<(usize, usize)> {
    let limit = (SIDE - PATCH) as isize;
    let (ay, ax) = (y as isize - dy, x as isize - dx);
    (ay >= 0 && ax >= 0 && ay <= limit && ax <= limit).then_some((ay as usize, ax as usize))
}

/// The sum of absolute differences between the patch of `a` at `from` and that of `b` at
/// `at`, channel by channel and row by row; `None` as soon as `give_up` says so of a
/// partial sum (checked after each row).
#[inline(always)]
fn patch_sad(
    a: &[f32],
    b: &[f32],
    (ay, ax): (usize, usize),
    (y, x): (usize, usize),
    give_up: impl Fn(f32) -> bool,
) -> Option<f32> {
    let mut sad = 0f32;
    for c in 0..3 {
        for r in 0..PATCH {
            let ra = (c * SIDE + ay + r) * SIDE + ax;
            let rb = (c * SIDE + y + r) * SIDE + x;
            sad += a[ra..ra + PATCH]
                .iter()
                .zip(&b[rb..rb + PATCH])
                .map(|(p, q)| (p - q).abs())
                .sum::<f32>();
            if give_up(sad) {
                return None;
            }
        }
    }
    Some(sad)
}

/// Every displacement of the search, nearest first: (dy, dx, raster index, distance penalty).
fn search_order() -> &'static [(isize, isize, usize, f64)] {
    static ORDER: std::sync::OnceLock<Vec<(isize, isize, usize, f64)>> = std::sync::OnceLock::new();
    ORDER.get_or_init(|| {
        let mut order: Vec<_> = (-RADIUS..=RADIUS)
            .flat_map(|dy| (-RADIUS..=RADIUS).map(move |dx| (dy, dx)))
            .enumerate()
            .map(|(i, (dy, dx))| (dy, dx, i, 1e-4 * (dy as f64).hypot(dx as f64)))
            .collect();
        order.sort_by(|p, q| p.3.total_cmp(&q.3).then(p.2.cmp(&q.2)));
        order
    })
}

/// The plain search [`best_match`] must equal: every displacement in raster order, every
/// sum to its end.
#[cfg(test)]
fn best_match_exhaustive(a: &[f32], b: &[f32], y: usize, x: usize) -> (isize, isize) {
    let mut best = (f64::INFINITY, 0, 0);
    for dy in -RADIUS..=RADIUS {
        for dx in -RADIUS..=RADIUS {
            let Some(from) = source_corner((y, x), dy, dx) else {
                continue;
            };
            let sad = patch_sad(a, b, from, (y, x), |_| false).unwrap_or(f32::INFINITY);
            let cost =
                f64::from(sad) / (3 * PATCH * PATCH) as f64 + 1e-4 * (dy as f64).hypot(dx as f64);
            if cost < best.0 {
                best = (cost, dy, dx);
            }
        }
    }
    (best.1, best.2)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grey frame with a red square of side 12 whose top-left is at (y, x).
    fn frame(y: usize, x: usize) -> Vec<f32> {
        let mut f = vec![0.5f32; FRAME_LEN];
        for r in y..(y + 12).min(SIDE) {
            for c in x..(x + 12).min(SIDE) {
                f[r * SIDE + c] = 0.9;
                f[(SIDE + r) * SIDE + c] = 0.1;
                f[(2 * SIDE + r) * SIDE + c] = 0.1;
            }
        }
        f
    }

    #[test]
    fn the_fast_motion_and_search_give_what_the_plain_ones_give() {
        // Noise moved by a known shift (plus noise of its own), a checkerboard whose four
        // nearest matches tie, and flat frames: every patch position kind, the borders too.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let base: Vec<f32> = (0..FRAME_LEN).map(|_| noise()).collect();
        let shifted: Vec<f32> = (0..FRAME_LEN)
            .map(|i| {
                let (c, y, x) = (i / (SIDE * SIDE), i / SIDE % SIDE, i % SIDE);
                let (sy, sx) = ((y + SIDE - 5) % SIDE, (x + 9) % SIDE);
                base[(c * SIDE + sy) * SIDE + sx] + 0.05 * noise()
            })
            .collect();
        let checker = |off: usize| -> Vec<f32> {
            (0..FRAME_LEN)
                .map(|i| (((i / SIDE % SIDE) / 8 + (i % SIDE + off) / 8) % 2) as f32)
                .collect()
        };
        let flat = vec![0.5f32; FRAME_LEN];
        let pairs = [
            (&base, &shifted),
            (&shifted, &base),
            (&checker(0), &checker(8)),
            (&flat, &flat),
            (&base, &flat),
        ];
        let mut moved = 0;
        for (a, b) in pairs {
            for y in [0, 7, 24, 56, SIDE - PATCH] {
                for x in [0, 13, 40, 100, SIDE - PATCH] {
                    let got = best_match(a, b, y, x);
                    assert_eq!(got, best_match_exhaustive(a, b, y, x), "at ({y}, {x})");
                    moved += (got != (0, 0)) as usize;
                }
            }
        }
        assert!(
            moved > 20,
            "the cases must exercise real displacements ({moved})"
        );
        for (a, b) in pairs {
            let bits = |m: [[f32; GRID]; GRID]| m.map(|r| r.map(f32::to_bits));
            assert_eq!(bits(cell_motion(a, b)), bits(cell_motion_plain(a, b)));
        }
        // The checkerboard's tie goes to the first of the four in raster order.
        assert_eq!(best_match(&checker(0), &checker(8), 56, 40), (-8, 0));
    }

    #[test]
    fn a_falling_square_that_lands_is_one_impact_at_the_landing_frame() {
        // Still, then falling 3, 7, 12, 18 px a step, then resting from frame 8 on.
        let ys = [10, 10, 10, 10, 13, 20, 32, 50, 50, 50, 50];
        let frames: Vec<f32> = ys.iter().flat_map(|&y| frame(y, 40)).collect();
        assert_eq!(events(&strength(&frames)), vec![7]);
    }

    #[test]
    fn a_square_moving_steadily_then_stopping_is_no_impact() {
        // 6 px a step sideways for five steps, then still: a controlled stop.
        let xs = [10, 16, 22, 28, 34, 40, 40, 40, 40];
        let frames: Vec<f32> = xs.iter().flat_map(|&x| frame(60, x)).collect();
        let mut t = Tracker::new();
        frames.chunks_exact(FRAME_LEN).for_each(|f| t.push(f));
        let (s, candidates) = t.finish();
        assert!(events(&s).is_empty(), "{candidates:?}");
        // It was seen as a stop, and judged not to be an impact.
        assert!(
            candidates.iter().any(|c| c.frame == 5 && !c.impact),
            "{candidates:?}"
        );
        assert!(strength(&[]).is_empty());
    }
}
