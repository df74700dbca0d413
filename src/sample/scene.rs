//! The rendered tabletop scene: a scripted gripper picks up blocks and drops them, with every
//! contact event recorded at the step whose frame first shows it. Integer arithmetic only, so
//! every machine renders the same pixels.

use std::io::Cursor;

pub const W: i32 = 128;
pub const H: i32 = 128;
pub const WRIST: u32 = 64;
const TABLE_Y: i32 = 100;
pub const BLOCK: i32 = 14;
const GRAVITY: i32 = 2;

#[derive(Clone, Copy)]
pub struct Block {
    pub x: i32,
    /// y of the block's bottom edge.
    pub y: i32,
    pub color: [u8; 3],
}

#[derive(Clone)]
pub struct State {
    pub gx: i32,
    /// y of the finger tips.
    pub gz: i32,
    /// Finger gap in pixels.
    pub open: i32,
    pub blocks: Vec<Block>,
    pub held: Option<usize>,
}

#[derive(Clone, serde::Serialize)]
pub struct Event {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub step: usize,
    pub block: usize,
}

/// One rendered episode: per-step states plus the events.
pub struct Script {
    pub states: Vec<State>,
    pub events: Vec<Event>,
    pub instruction: String,
}

const COLORS: [([u8; 3], &str); 4] = [
    ([200, 40, 40], "red"),
    ([40, 160, 60], "green"),
    ([40, 70, 200], "blue"),
    ([220, 180, 30], "yellow"),
];

/// Scripted episode `i`: which blocks, where they start and where they are dropped from.
pub fn script(i: usize) -> Script {
    let n_blocks = 1 + i % 2;
    let mut blocks = Vec::new();
    for b in 0..n_blocks {
        let (color, _) = COLORS[(i + b) % COLORS.len()];
        blocks.push(Block {
            x: 24 + ((i * 37 + b * 53) % 70) as i32,
            y: TABLE_Y,
            color,
        });
    }
    let names: Vec<&str> = (0..n_blocks)
        .map(|b| COLORS[(i + b) % COLORS.len()].1)
        .collect();
    let instruction = if n_blocks == 1 {
        format!("pick up the {} block and drop it", names[0])
    } else {
        format!(
            "pick up the {} and the {} blocks and drop them one by one",
            names[0], names[1]
        )
    };
    let mut s = State {
        gx: 64,
        gz: 30,
        open: BLOCK + 8,
        blocks,
        held: None,
    };
    let mut states = vec![s.clone()];
    let mut events = Vec::new();
    let push = |s: &State, states: &mut Vec<State>| states.push(s.clone());
    for b in 0..n_blocks {
        let target_x = 20 + ((i * 29 + b * 41 + 30) % 88) as i32;
        // Falls of n(n+1) px take n steps with the speed growing 2 px/step, so the block
        // reaches the table at full speed on the impact frame and rests on the next one.
        let n_fall = 4 + ((i + b) % 3) as i32;
        let drop_from = TABLE_Y - n_fall * (n_fall + 1) - 2;
        // Move above the block, then descend to it.
        let (bx, by, gz) = (s.blocks[b].x, s.blocks[b].y, s.gz);
        move_to(&mut s, &mut states, bx, gz, 6);
        move_to(&mut s, &mut states, bx, by - 2, 7);
        mark(&mut events, "grasp_contact", &states, b);
        // Close on the block.
        while s.open > BLOCK {
            s.open = (s.open - 4).max(BLOCK);
            push(&s, &mut states);
        }
        s.held = Some(b);
        let gx = s.gx;
        move_to(&mut s, &mut states, gx, drop_from, 6);
        move_to(&mut s, &mut states, target_x, drop_from, 6);
        // Release: fingers open; the block falls from the next frame on.
        s.open = BLOCK + 8;
        s.held = None;
        push(&s, &mut states);
        mark(&mut events, "release", &states, b);
        for v in (1..=n_fall).map(|k| GRAVITY * k) {
            s.blocks[b].y += v;
            push(&s, &mut states);
        }
        mark(&mut events, "impact", &states, b);
        // At rest for a step, then a small bounce that lands at 4 px/step.
        push(&s, &mut states);
        for v in [-4, -2, 2, 4] {
            s.blocks[b].y += v;
            push(&s, &mut states);
        }
        mark(&mut events, "bounce_impact", &states, b);
        // Settle for a moment, gripper rising.
        for _ in 0..4 {
            s.gz = (s.gz - 3).max(20);
            push(&s, &mut states);
        }
    }
    Script {
        states,
        events,
        instruction,
    }
}

/// Records that the latest frame shows event `kind` of block `b`.
fn mark(events: &mut Vec<Event>, kind: &'static str, states: &[State], b: usize) {
    events.push(Event {
        kind,
        step: states.len() - 1,
        block: b,
    });
}

fn move_to(s: &mut State, states: &mut Vec<State>, x: i32, z: i32, speed: i32) {
    while s.gx != x || s.gz != z {
        s.gx += (x - s.gx).clamp(-speed, speed);
        s.gz += (z - s.gz).clamp(-speed, speed);
        if let Some(b) = s.held {
            s.blocks[b].x = s.gx;
            s.blocks[b].y = s.gz + 2;
        }
        states.push(s.clone());
    }
}

/// Integer hash for procedural texture (not a random number generator: a fixed function of the pixel).
fn texture(x: i32, y: i32) -> i32 {
    let mut h = (x as u32).wrapping_mul(374_761_393) ^ (y as u32).wrapping_mul(668_265_263);
    h = (h ^ (h >> 13)).wrapping_mul(1_274_126_177);
    ((h >> 24) & 15) as i32 - 8
}

pub fn render(s: &State) -> image::RgbImage {
    let mut img = image::RgbImage::new(W as u32, H as u32);
    for y in 0..H {
        for x in 0..W {
            let t = texture(x, y);
            let px = if y < TABLE_Y {
                // Wall: a vertical gradient.
                let g = 150 + y / 3 + t / 2;
                [g as u8, (g + 10) as u8, (g + 25).min(255) as u8]
            } else {
                // Table: wood with stripes.
                let stripe = if (x + y / 3) % 11 < 2 { -18 } else { 0 };
                [
                    (140 + t + stripe) as u8,
                    (95 + t + stripe) as u8,
                    (55 + t / 2 + stripe) as u8,
                ]
            };
            img.put_pixel(x as u32, y as u32, image::Rgb(px));
        }
    }
    let mut rect = |x0: i32, y0: i32, x1: i32, y1: i32, c: [u8; 3], shade: bool| {
        for y in y0.max(0)..y1.min(H) {
            for x in x0.max(0)..x1.min(W) {
                let d = if shade {
                    (x - x0) * 30 / (x1 - x0).max(1)
                } else {
                    0
                };
                let px = [
                    c[0].saturating_sub(d as u8),
                    c[1].saturating_sub(d as u8),
                    c[2].saturating_sub(d as u8),
                ];
                img.put_pixel(x as u32, y as u32, image::Rgb(px));
            }
        }
    };
    for b in &s.blocks {
        // Shadow on the table, then the block.
        rect(
            b.x - BLOCK / 2 + 2,
            TABLE_Y,
            b.x + BLOCK / 2 + 2,
            TABLE_Y + 3,
            [70, 45, 25],
            false,
        );
        rect(
            b.x - BLOCK / 2,
            b.y - BLOCK,
            b.x + BLOCK / 2,
            b.y,
            b.color,
            true,
        );
    }
    let dark = [60, 62, 70];
    rect(s.gx - 3, 0, s.gx + 3, s.gz - 16, [90, 92, 100], true);
    rect(
        s.gx - s.open / 2 - 4,
        s.gz - 18,
        s.gx + s.open / 2 + 4,
        s.gz - 13,
        dark,
        false,
    );
    rect(
        s.gx - s.open / 2 - 4,
        s.gz - 13,
        s.gx - s.open / 2,
        s.gz,
        dark,
        false,
    );
    rect(
        s.gx + s.open / 2,
        s.gz - 13,
        s.gx + s.open / 2 + 4,
        s.gz,
        dark,
        false,
    );
    img
}

/// The wrist camera: a 48×48 window below the gripper, scaled to `side`×`side`.
pub fn render_wrist(main: &image::RgbImage, s: &State, side: u32) -> image::RgbImage {
    let (cx, cy) = (s.gx, s.gz + 8);
    image::RgbImage::from_fn(side, side, |x, y| {
        let sx = (cx - 24 + x as i32 * 48 / side as i32).clamp(0, W - 1);
        let sy = (cy - 24 + y as i32 * 48 / side as i32).clamp(0, H - 1);
        *main.get_pixel(sx as u32, sy as u32)
    })
}

pub fn jpeg(img: &image::RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(Cursor::new(&mut out), 90);
    img.write_with_encoder(enc).ok();
    out
}
