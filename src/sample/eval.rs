//! The sync check's held-out evaluation: scenes beyond the tabletop drop, in continuous time
//! and sampled at any control rate, with the exact time of every sound-making event; and
//! the audio a V2A model makes of them (clean knocks, noise, hum, missed and invented sounds,
//! an ambient bed with varied events). The suite and its seeds are fixed here, before any
//! tuning: episodes with an even seed are the tuning half, odd ones the held-out half.

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::time::{Rate, SAMPLE_RATE};

/// Image side of every view (the visual detector's own size).
pub const SIDE: i32 = 128;
const TABLE_Y: f64 = 100.0;
/// Gravity in px/s² at this scene's scale (a 128 px view is about half a metre).
const G: f64 = 2600.0;

/// What happens in an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// Pick, lift, drop onto the hard table; a small bounce.
    Drop,
    /// Drop onto a soft pad: the block sinks in over 60 ms, no bounce, a dull thud.
    SoftDrop,
    /// The gripper rushes to the block and stops hard on it (a silent arrest) 0.7-0.9 s
    /// before the drop's impact.
    FastGrasp,
    /// The block is pushed along the table (long contact, a sliding sound, no impact), then
    /// dropped.
    PushSlide,
    /// The arm sweeps in front of the landing spot as the block lands.
    Occluded,
    /// A block the colour of the table.
    LowContrast,
}

impl Kind {
    pub const ALL: [Kind; 6] = [
        Kind::Drop,
        Kind::SoftDrop,
        Kind::FastGrasp,
        Kind::PushSlide,
        Kind::Occluded,
        Kind::LowContrast,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Drop => "drop",
            Kind::SoftDrop => "soft_drop",
            Kind::FastGrasp => "fast_grasp",
            Kind::PushSlide => "push_slide",
            Kind::Occluded => "occluded",
            Kind::LowContrast => "low_contrast",
        }
    }
}

/// Which camera the check is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    Exterior,
    /// The second exterior camera, facing the other way (the scene mirrored, shifted).
    Mirrored,
    /// The wrist camera: it moves with the gripper.
    Wrist,
}

impl View {
    pub const ALL: [View; 3] = [View::Exterior, View::Mirrored, View::Wrist];
    pub fn as_str(self) -> &'static str {
        match self {
            View::Exterior => "exterior",
            View::Mirrored => "mirrored",
            View::Wrist => "wrist",
        }
    }
}

/// A sound-making event of the scene, at its true time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sound {
    pub kind: SoundKind,
    pub t_s: f64,
    /// How long it lasts (a push's slide), s; 0 for a knock.
    pub length_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SoundKind {
    /// A block landing on the table (the events the check must line up).
    Impact,
    Bounce,
    /// Landing on the soft pad.
    Thud,
    /// Fingers closing on a block: quiet, and only in the V2A-like mix.
    Grasp,
    /// A block sliding under a push.
    Slide,
}

impl SoundKind {
    /// Whether the visual detector is meant to find this event (an arrested fall).
    pub fn is_landing(self) -> bool {
        matches!(
            self,
            SoundKind::Impact | SoundKind::Bounce | SoundKind::Thud
        )
    }
}

/// One generated episode.
pub struct Episode {
    pub kind: Kind,
    pub view: View,
    pub control: Rate,
    pub seed: u64,
    /// Frames at the control rate (packed RGB, [`SIDE`]²).
    pub frames: Vec<Vec<u8>>,
    pub sounds: Vec<Sound>,
}

impl Episode {
    pub fn steps(&self) -> usize {
        self.frames.len()
    }
    /// Exact track length: floor(T * 16000 / f_c).
    pub fn samples(&self) -> usize {
        self.control.track_len(self.frames.len() as u64) as usize
    }
    /// Whether it is in the held-out half.
    pub fn held_out(&self) -> bool {
        self.seed % 2 == 1
    }
}

/// The scene at one instant.
#[derive(Clone)]
struct State {
    gx: f64,
    gz: f64,
    open: f64,
    bx: f64,
    /// Bottom of the block.
    by: f64,
    /// The arm's sweep across the landing spot (Occluded): its x, when in view.
    sweep: Option<f64>,
}

/// A piece of the script: over `[t0, t1)` the scene goes from `from` to `to` by `ease`.
#[derive(Clone)]
struct Segment {
    t0: f64,
    t1: f64,
    from: State,
    to: State,
    ease: Ease,
    /// The block falls freely from `from.by` (released at t0), ignoring `to.by`.
    fall: Option<Fall>,
    held: bool,
}

#[derive(Clone, Copy)]
enum Ease {
    /// Smooth start and stop (the arm's controlled moves).
    Smooth,
    /// Faster and faster to the end, then an abrupt stop (a rushed approach).
    Rush,
    Linear,
}

#[derive(Clone, Copy)]
struct Fall {
    /// Where it lands (the table, or the pad's surface), and how: bounce height (px) for a
    /// hard table, or sink depth for the pad.
    floor: f64,
    bounce: f64,
    soft: bool,
}

fn ease(e: Ease, f: f64) -> f64 {
    let f = f.clamp(0.0, 1.0);
    match e {
        Ease::Smooth => f * f * (3.0 - 2.0 * f),
        // Speeding up all the way into the stop: the arrest a landing also is, but silent.
        Ease::Rush => f * f,
        Ease::Linear => f,
    }
}

fn lerp(a: f64, b: f64, f: f64) -> f64 {
    a + (b - a) * f
}

/// The scripted episode: its segments, sounds and duration.
struct Script {
    segments: Vec<Segment>,
    sounds: Vec<Sound>,
    duration: f64,
    color: [u8; 3],
    pad: Option<(f64, f64)>,
}

/// Builds the script of `kind` with `seed`: one or two drops, 2 to 5 s.
fn script(kind: Kind, seed: u64) -> Script {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x005e_ed0f_e7a1);
    let cycles = if rng.random_bool(0.5) { 1 } else { 2 };
    let mut t = rng.random_range(0.15..0.45);
    let mut s = State {
        gx: 64.0,
        gz: 28.0,
        open: 22.0,
        bx: rng.random_range(30.0..98.0),
        by: TABLE_Y,
        sweep: None,
    };
    let mut segments: Vec<Segment> = Vec::new();
    let mut sounds = Vec::new();
    let go = |segments: &mut Vec<Segment>,
              s: &mut State,
              t: &mut f64,
              to: State,
              d: f64,
              e: Ease,
              held: bool| {
        segments.push(Segment {
            t0: *t,
            t1: *t + d,
            from: s.clone(),
            to: to.clone(),
            ease: e,
            fall: None,
            held,
        });
        *s = to;
        *t += d;
    };
    let pad = (kind == Kind::SoftDrop).then(|| (rng.random_range(28.0..100.0), 6.0));
    for c in 0..cycles {
        // Approach the block: smooth, or rushed to an abrupt stop on it.
        let above = State {
            gx: s.bx,
            gz: s.by - 22.0,
            ..s.clone()
        };
        if kind == Kind::FastGrasp {
            let at = State {
                gz: s.by - 4.0,
                ..above.clone()
            };
            go(
                &mut segments,
                &mut s,
                &mut t,
                at,
                rng.random_range(0.18..0.26),
                Ease::Rush,
                false,
            );
        } else {
            go(
                &mut segments,
                &mut s,
                &mut t,
                above,
                rng.random_range(0.35..0.6),
                Ease::Smooth,
                false,
            );
            let at = State {
                gz: s.by - 4.0,
                ..s.clone()
            };
            go(
                &mut segments,
                &mut s,
                &mut t,
                at,
                rng.random_range(0.2..0.3),
                Ease::Smooth,
                false,
            );
        }
        let grasp_t = t;
        sounds.push(Sound {
            kind: SoundKind::Grasp,
            t_s: grasp_t,
            length_s: 0.0,
        });
        if kind == Kind::PushSlide && c == 0 {
            // Push along the table: fingers stay open beside the block, which slides with it.
            let dx = if s.bx < 64.0 { 1.0 } else { -1.0 } * rng.random_range(24.0..40.0);
            let d = rng.random_range(0.7..1.1);
            let to = State {
                gx: s.gx + dx,
                bx: s.bx + dx,
                ..s.clone()
            };
            sounds.push(Sound {
                kind: SoundKind::Slide,
                t_s: t,
                length_s: d,
            });
            go(&mut segments, &mut s, &mut t, to, d, Ease::Smooth, true);
        }
        let closed = State {
            open: 15.0,
            ..s.clone()
        };
        go(
            &mut segments,
            &mut s,
            &mut t,
            closed,
            0.12,
            Ease::Linear,
            false,
        );
        // Lift and carry to the drop point, then release.
        let height = rng.random_range(28.0..52.0);
        let target = match pad {
            Some((px, _)) => px,
            None => rng.random_range(26.0..102.0),
        };
        // After a rushed grasp the drop follows quickly: its impact lands 0.7-0.9 s later.
        let quick = kind == Kind::FastGrasp;
        let lift = State {
            gz: s.by - 4.0 - height,
            by: s.by - height,
            ..s.clone()
        };
        let d = if quick {
            rng.random_range(0.2..0.28)
        } else {
            rng.random_range(0.3..0.45)
        };
        go(&mut segments, &mut s, &mut t, lift, d, Ease::Smooth, true);
        let carry = State {
            gx: target,
            bx: target,
            ..s.clone()
        };
        let d = if quick {
            rng.random_range(0.16..0.26)
        } else {
            rng.random_range(0.3..0.5)
        };
        go(&mut segments, &mut s, &mut t, carry, d, Ease::Smooth, true);
        // Free fall from the release to the floor: t = sqrt(2 h / g).
        let floor = TABLE_Y - pad.map_or(0.0, |p| p.1);
        let fall_t = (2.0 * (floor - s.by) / G).sqrt();
        let released = State {
            open: 22.0,
            ..s.clone()
        };
        let landed = State {
            by: floor,
            ..released.clone()
        };
        let soft = pad.is_some();
        let bounce = if soft {
            0.0
        } else {
            rng.random_range(3.0..6.0)
        };
        segments.push(Segment {
            t0: t,
            t1: t
                + fall_t
                + if soft {
                    0.06
                } else {
                    2.0 * (2.0 * bounce / G).sqrt()
                },
            from: released.clone(),
            to: landed.clone(),
            ease: Ease::Linear,
            fall: Some(Fall {
                floor,
                bounce,
                soft,
            }),
            held: false,
        });
        let impact_t = t + fall_t;
        sounds.push(Sound {
            kind: if soft {
                SoundKind::Thud
            } else {
                SoundKind::Impact
            },
            t_s: impact_t,
            length_s: 0.0,
        });
        if !soft {
            sounds.push(Sound {
                kind: SoundKind::Bounce,
                t_s: impact_t + 2.0 * (2.0 * bounce / G).sqrt(),
                length_s: 0.0,
            });
        }
        t = segments.last().map_or(t, |g| g.t1);
        s = State {
            by: floor + if soft { 6.0 } else { 0.0 },
            ..landed
        };
        if kind == Kind::Occluded {
            // The arm sweeps across the landing spot around the impact.
            segments.push(Segment {
                t0: impact_t - 0.2,
                t1: impact_t + 0.25,
                from: State {
                    sweep: Some(s.bx - 40.0),
                    ..s.clone()
                },
                to: State {
                    sweep: Some(s.bx + 40.0),
                    ..s.clone()
                },
                ease: Ease::Linear,
                fall: None,
                held: false,
            });
        }
        // Rise, and (for a second cycle) a new block to pick.
        let up = State {
            gz: 28.0,
            sweep: None,
            ..s.clone()
        };
        go(
            &mut segments,
            &mut s,
            &mut t,
            up,
            rng.random_range(0.25..0.4),
            Ease::Smooth,
            false,
        );
        // A second cycle picks the same block up from where it landed.
        let _ = c;
    }
    let duration = (t + rng.random_range(0.1..0.4)).clamp(2.0, 5.0);
    let color = if kind == Kind::LowContrast {
        [150, 104, 62]
    } else {
        [[200, 40, 40], [40, 160, 60], [40, 70, 200], [220, 180, 30]][rng.random_range(0..4)]
    };
    Script {
        segments,
        sounds: sounds.into_iter().filter(|x| x.t_s < duration).collect(),
        duration,
        color,
        pad,
    }
}

/// The scene at time `t`.
fn state_at(sc: &Script, t: f64) -> State {
    let mut s = sc.segments[0].from.clone();
    let mut sweep = None;
    // Segments apply in order (a later one holds the scene from its start); the arm's sweep
    // overlaps them and is kept apart.
    for g in &sc.segments {
        if t < g.t0 {
            continue;
        }
        let f = ((t - g.t0) / (g.t1 - g.t0).max(1e-9)).clamp(0.0, 1.0);
        let e = ease(g.ease, f);
        if g.from.sweep.is_some() {
            // A sweep only moves the arm's second link; the rest of the scene goes on.
            if t < g.t1 {
                sweep = Some(lerp(
                    g.from.sweep.unwrap_or(0.0),
                    g.to.sweep.unwrap_or(0.0),
                    e,
                ));
            }
            continue;
        }
        s.gx = lerp(g.from.gx, g.to.gx, e);
        s.gz = lerp(g.from.gz, g.to.gz, e);
        s.open = lerp(g.from.open, g.to.open, e);
        s.bx = lerp(g.from.bx, g.to.bx, e);
        s.by = match g.fall {
            None => lerp(g.from.by, g.to.by, e),
            Some(fall) => {
                let dt = t - g.t0;
                let land = (2.0 * (fall.floor - g.from.by) / G).sqrt();
                if dt < land {
                    g.from.by + 0.5 * G * dt * dt
                } else if fall.soft {
                    // Sinks 6 px into the pad over 60 ms, slowing to rest.
                    let f = ((dt - land) / 0.06).min(1.0);
                    fall.floor + 6.0 * (1.0 - (1.0 - f) * (1.0 - f))
                } else {
                    // One bounce of `bounce` px, landing again at the table.
                    let v = (2.0 * G * fall.bounce).sqrt();
                    let u = dt - land;
                    (fall.floor - (v * u - 0.5 * G * u * u)).min(fall.floor)
                }
            }
        };
        let _ = g.held;
    }
    s.sweep = sweep;
    s
}

fn texture(x: i32, y: i32) -> i32 {
    let mut h = (x as u32).wrapping_mul(374_761_393) ^ (y as u32).wrapping_mul(668_265_263);
    h = (h ^ (h >> 13)).wrapping_mul(1_274_126_177);
    ((h >> 24) & 15) as i32 - 8
}

/// The exterior view at `s` (packed RGB, [`SIDE`]²).
fn render(sc: &Script, s: &State) -> Vec<u8> {
    let n = SIDE as usize;
    let mut img = vec![0u8; n * n * 3];
    let put = |img: &mut Vec<u8>, x: i32, y: i32, c: [u8; 3]| {
        if (0..SIDE).contains(&x) && (0..SIDE).contains(&y) {
            let i = (y as usize * n + x as usize) * 3;
            img[i..i + 3].copy_from_slice(&c);
        }
    };
    for y in 0..SIDE {
        for x in 0..SIDE {
            let t = texture(x, y);
            let c = if (y as f64) < TABLE_Y {
                let g = 150 + y / 3 + t / 2;
                [g as u8, (g + 10) as u8, (g + 25).min(255) as u8]
            } else {
                let stripe = if (x + y / 3) % 11 < 2 { -18 } else { 0 };
                [
                    (140 + t + stripe) as u8,
                    (95 + t + stripe) as u8,
                    (55 + t / 2 + stripe) as u8,
                ]
            };
            put(&mut img, x, y, c);
        }
    }
    let rect = |img: &mut Vec<u8>, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3]| {
        for y in y0.round() as i32..y1.round() as i32 {
            for x in x0.round() as i32..x1.round() as i32 {
                put(img, x, y, c);
            }
        }
    };
    if let Some((px, depth)) = sc.pad {
        rect(
            &mut img,
            px - 14.0,
            TABLE_Y - depth,
            px + 14.0,
            TABLE_Y,
            [90, 110, 150],
        );
    }
    rect(
        &mut img,
        s.bx - 7.0,
        s.by - 14.0,
        s.bx + 7.0,
        s.by,
        sc.color,
    );
    let (arm, dark) = ([90, 92, 100], [60, 62, 70]);
    rect(&mut img, s.gx - 3.0, 0.0, s.gx + 3.0, s.gz - 16.0, arm);
    rect(
        &mut img,
        s.gx - s.open / 2.0 - 4.0,
        s.gz - 18.0,
        s.gx + s.open / 2.0 + 4.0,
        s.gz - 13.0,
        dark,
    );
    rect(
        &mut img,
        s.gx - s.open / 2.0 - 4.0,
        s.gz - 13.0,
        s.gx - s.open / 2.0,
        s.gz,
        dark,
    );
    rect(
        &mut img,
        s.gx + s.open / 2.0,
        s.gz - 13.0,
        s.gx + s.open / 2.0 + 4.0,
        s.gz,
        dark,
    );
    if let Some(x) = s.sweep {
        // A second link of the arm, low across the table, in front of everything.
        rect(
            &mut img,
            x - 10.0,
            TABLE_Y - 30.0,
            x + 10.0,
            TABLE_Y + 6.0,
            [110, 112, 120],
        );
    }
    img
}

/// The frame of `view` from the exterior frame `ext` at state `s`.
fn view_of(view: View, ext: &[u8], s: &State) -> Vec<u8> {
    let n = SIDE as usize;
    match view {
        View::Exterior => ext.to_vec(),
        View::Mirrored => {
            // Flipped left to right and seen from 6 px further along.
            let mut out = vec![0u8; ext.len()];
            for y in 0..n {
                for x in 0..n {
                    let sx = (n - 1 - x).saturating_sub(6);
                    let (i, j) = ((y * n + x) * 3, (y * n + sx) * 3);
                    out[i..i + 3].copy_from_slice(&ext[j..j + 3]);
                }
            }
            out
        }
        View::Wrist => {
            // 48 px around the fingers, scaled up: the camera travels with the gripper.
            let (cx, cy) = (s.gx, s.gz + 8.0);
            let mut out = vec![0u8; ext.len()];
            for y in 0..n {
                for x in 0..n {
                    let sx = (cx - 24.0 + x as f64 * 48.0 / n as f64).clamp(0.0, (n - 1) as f64)
                        as usize;
                    let sy = (cy - 24.0 + y as f64 * 48.0 / n as f64).clamp(0.0, (n - 1) as f64)
                        as usize;
                    let (i, j) = ((y * n + x) * 3, (sy * n + sx) * 3);
                    out[i..i + 3].copy_from_slice(&ext[j..j + 3]);
                }
            }
            out
        }
    }
}

/// Episode `seed` of `kind`, seen from `view`, sampled at `control`.
pub fn episode(kind: Kind, view: View, control: Rate, seed: u64) -> Episode {
    let sc = script(kind, seed);
    let fc = control.as_f64();
    let steps = (sc.duration * fc).floor() as usize + 1;
    let frames = (0..steps)
        .map(|k| {
            let s = state_at(&sc, k as f64 / fc);
            view_of(view, &render(&sc, &s), &s)
        })
        .collect();
    let end = steps as f64 / fc;
    Episode {
        kind,
        view,
        control,
        seed,
        frames,
        sounds: sc.sounds.into_iter().filter(|x| x.t_s < end).collect(),
    }
}

/// The rates the suite samples every scene at.
pub const RATES: [u64; 5] = [3, 5, 10, 15, 30];

/// The whole suite: every kind, view and rate, `per` seeds each (seeds 0..per; odd ones are
/// held out). 6 kinds x 3 views x 5 rates x 4 = 360 episodes at `per` 4.
pub fn suite(per: u64) -> impl Iterator<Item = (Kind, View, Rate, u64)> {
    Kind::ALL.into_iter().flat_map(move |k| {
        View::ALL.into_iter().flat_map(move |v| {
            RATES
                .into_iter()
                .flat_map(move |r| (0..per).map(move |s| (k, v, Rate::hz(r), s + 1000 * r)))
        })
    })
}

/// How the audio is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Audio {
    /// Knocks at the true landings on a floor 40 dB down.
    Clean,
    /// Knocks plus broadband noise at this event SNR (dB: noise power against each knock's
    /// power over its own 20 ms).
    Noise(i32),
    /// Knocks plus a steady 120 Hz hum (and harmonics) as loud as the knocks.
    Hum,
    /// 30% of the knocks dropped and 2 spurious ones added.
    MissedAndInvented,
    /// An ambient bed at 0 dB, events of varied timbre and length, quiet grasps and slides.
    V2aLike,
}

impl Audio {
    pub const ALL: [Audio; 7] = [
        Audio::Clean,
        Audio::Noise(10),
        Audio::Noise(3),
        Audio::Noise(0),
        Audio::Hum,
        Audio::MissedAndInvented,
        Audio::V2aLike,
    ];
    pub fn name(self) -> String {
        match self {
            Audio::Clean => "clean".into(),
            Audio::Noise(db) => format!("noise_{db}db"),
            Audio::Hum => "hum".into(),
            Audio::MissedAndInvented => "missed_invented".into(),
            Audio::V2aLike => "v2a_like".into(),
        }
    }
}

/// A decaying tone with a click: a knock, `len` samples.
fn knock(freq: f64, decay_s: f64, click: bool) -> Vec<f32> {
    let fs = f64::from(SAMPLE_RATE);
    let len = (decay_s * 6.0 * fs) as usize;
    (0..len)
        .map(|i| {
            let s = i as f64 / fs;
            let env = (-s / decay_s).exp();
            let c = if click && i < 16 { 0.5 } else { 0.0 };
            (0.6 * env * (2.0 * std::f64::consts::PI * freq * s).sin() + c * env) as f32
        })
        .collect()
}

/// Power of `x` over its first 20 ms.
fn power20(x: &[f32]) -> f64 {
    let n = (SAMPLE_RATE / 50) as usize;
    let w = &x[..n.min(x.len())];
    w.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>() / w.len().max(1) as f64
}

/// The episode's track with `audio`, its sounds `shift_ms` late (early when negative): the
/// timing is the only thing a shift changes. `rep` draws another noise for the same shift.
pub fn track(ep: &Episode, audio: Audio, shift_ms: f64, rep: u64) -> Vec<f32> {
    let fs = f64::from(SAMPLE_RATE);
    let n = ep.samples();
    let mut rng = ChaCha8Rng::seed_from_u64(
        ep.seed.wrapping_mul(31)
            ^ (shift_ms.to_bits() >> 3)
            ^ rep.wrapping_mul(0x9e37_79b9)
            ^ 0xa0d10,
    );
    // The same choices (dropped knocks, invented ones, timbres) at every shift.
    let mut fixed = ChaCha8Rng::seed_from_u64(ep.seed.wrapping_mul(977) ^ 0xa0d11);
    let mut out = vec![0f32; n];
    let place = |out: &mut Vec<f32>, at_s: f64, x: &[f32], gain: f64| {
        let start = ((at_s + shift_ms / 1000.0) * fs).round();
        if start < 0.0 {
            return;
        }
        for (i, v) in x.iter().enumerate() {
            if let Some(o) = out.get_mut(start as usize + i) {
                *o += (f64::from(*v) * gain) as f32;
            }
        }
    };
    // (time, sound, gain, whether it is a landing the SNR is measured against)
    let mut knocks: Vec<(f64, Vec<f32>, f64, bool)> = Vec::new();
    for s in &ep.sounds {
        let (x, gain) = match (s.kind, audio) {
            (SoundKind::Impact, Audio::V2aLike) => (
                knock(
                    fixed.random_range(300.0..4000.0),
                    fixed.random_range(0.015..0.15),
                    fixed.random_bool(0.5),
                ),
                10f64.powf(fixed.random_range(-6.0..6.0) / 20.0),
            ),
            (SoundKind::Impact, _) => (knock(1800.0, 0.025, true), 1.0),
            (SoundKind::Bounce, Audio::V2aLike) => {
                (knock(fixed.random_range(300.0..4000.0), 0.02, false), 0.4)
            }
            (SoundKind::Bounce, _) => (knock(1800.0, 0.02, true), 0.4),
            (SoundKind::Thud, _) => (knock(fixed.random_range(180.0..320.0), 0.07, false), 0.9),
            (SoundKind::Grasp, Audio::V2aLike) => (knock(3000.0, 0.008, true), 0.25),
            (SoundKind::Slide, Audio::V2aLike) => {
                let len = (s.length_s * fs) as usize;
                let mut noise: Vec<f32> = (0..len)
                    .map(|_| fixed.random_range(-0.15f32..0.15))
                    .collect();
                // A slide: a band of noise that swells in and out.
                for (i, v) in noise.iter_mut().enumerate() {
                    let f = i as f64 / len.max(1) as f64;
                    *v *= (std::f64::consts::PI * f).sin() as f32;
                }
                (noise, 1.0)
            }
            _ => continue,
        };
        knocks.push((
            s.t_s,
            x,
            gain,
            matches!(s.kind, SoundKind::Impact | SoundKind::Thud),
        ));
    }
    if audio == Audio::MissedAndInvented {
        let before = knocks.len();
        knocks.retain(|_| !fixed.random_bool(0.3));
        let _ = before;
        let end = n as f64 / fs;
        for _ in 0..2 {
            knocks.push((
                fixed.random_range(0.1..end.max(0.2) - 0.05),
                knock(1800.0, 0.025, true),
                1.0,
                false,
            ));
        }
    }
    let mut knock_power = Vec::new();
    for (t, x, g, landing) in &knocks {
        place(&mut out, *t, x, *g);
        if *landing {
            knock_power.push(power20(x) * g * g);
        }
    }
    // A knock's power: the mean over the episode's landings (a fixed reference without any).
    let p = if knock_power.is_empty() {
        power20(&knock(1800.0, 0.025, true))
    } else {
        knock_power.iter().sum::<f64>() / knock_power.len() as f64
    };
    let white = |rng: &mut ChaCha8Rng, sigma: f64| -> f32 {
        // Sum of uniforms: close enough to Gaussian, and fast.
        let u: f64 =
            (0..4).map(|_| rng.random_range(-1.0..1.0)).sum::<f64>() * (3.0f64 / 4.0).sqrt();
        (u * sigma) as f32
    };
    match audio {
        Audio::Noise(db) => {
            let sigma = (p / 10f64.powf(f64::from(db) / 10.0)).sqrt();
            for o in out.iter_mut() {
                *o += white(&mut rng, sigma);
            }
        }
        Audio::Hum => {
            // Equal power: amplitudes sqrt(2 p) spread over the fundamental and 2 harmonics.
            let a = (2.0 * p).sqrt();
            for (i, o) in out.iter_mut().enumerate() {
                let s = i as f64 / fs;
                let w = 2.0 * std::f64::consts::PI * 120.0 * s;
                *o += (a * (0.8 * w.sin() + 0.5 * (2.0 * w).sin() + 0.33 * (3.0 * w).sin()) / 1.0)
                    as f32;
            }
        }
        Audio::V2aLike => {
            // A room-tone bed at 0 dB (noise lowpassed by a one-pole filter, plus a faint hum).
            // One-pole lowpass (0.9, 0.1) keeps 1/19 of white noise's power: 0 dB bed.
            let sigma = (19.0 * p).sqrt();
            let mut lp = 0f64;
            for (i, o) in out.iter_mut().enumerate() {
                lp = 0.9 * lp + 0.1 * f64::from(white(&mut rng, sigma));
                let s = i as f64 / fs;
                *o += (lp + 0.1 * p.sqrt() * (2.0 * std::f64::consts::PI * 60.0 * s).sin()) as f32;
            }
        }
        _ => {}
    }
    // The floor every track has, 40 dB down.
    for o in out.iter_mut() {
        *o += white(&mut rng, 0.01 * p.sqrt());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scene_is_two_to_five_seconds_with_its_landings_inside() {
        for (kind, view, rate, seed) in suite(2) {
            let ep = episode(kind, view, rate, seed);
            let secs = ep.steps() as f64 / rate.as_f64();
            assert!((2.0..=5.4).contains(&secs), "{kind:?} {secs}");
            let landings: Vec<&Sound> = ep.sounds.iter().filter(|s| s.kind.is_landing()).collect();
            assert!(!landings.is_empty(), "{kind:?} seed {seed}: no landing");
            assert!(landings.iter().all(|s| s.t_s > 0.0 && s.t_s < secs));
            assert_eq!(ep.frames[0].len(), (SIDE * SIDE * 3) as usize);
        }
        // A rushed grasp stops 0.7 to 0.9 s (about) before its drop lands.
        for seed in 0..6 {
            let ep = episode(Kind::FastGrasp, View::Exterior, Rate::hz(10), seed);
            let g = ep
                .sounds
                .iter()
                .find(|s| s.kind == SoundKind::Grasp)
                .unwrap()
                .t_s;
            let i = ep
                .sounds
                .iter()
                .find(|s| s.kind == SoundKind::Impact)
                .unwrap()
                .t_s;
            assert!((0.6..=1.0).contains(&(i - g)), "{}", i - g);
        }
    }

    #[test]
    fn a_shift_moves_the_sounds_and_nothing_else() {
        let ep = episode(Kind::Drop, View::Exterior, Rate::hz(10), 1);
        let (a, b) = (
            track(&ep, Audio::Clean, 0.0, 0),
            track(&ep, Audio::Clean, 200.0, 0),
        );
        assert_eq!(a.len(), ep.samples());
        let peak = |x: &[f32]| {
            x.iter()
                .enumerate()
                .max_by(|p, q| p.1.abs().total_cmp(&q.1.abs()))
                .unwrap()
                .0
        };
        let d = peak(&b) as i64 - peak(&a) as i64;
        assert!((d - 3200).abs() <= 2, "{d}");
        // Noise at 0 dB: the noise power is the knocks' 20 ms power.
        let n = track(&ep, Audio::Noise(0), 0.0, 0);
        let noise: Vec<f32> = n.iter().zip(&a).map(|(x, y)| x - y).collect();
        let pn = noise.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / noise.len() as f64;
        let pk = power20(&knock(1800.0, 0.025, true));
        assert!((pn / pk - 1.0).abs() < 0.1, "{pn} {pk}");
    }
}
