//! Progress display: indicatif bars on a terminal, nothing (or periodic log lines) otherwise.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

use crate::pipeline::phases::Work;

/// A counter shown as a bar with rate and ETA when stderr is a terminal.
pub struct Progress {
    bar: ProgressBar,
    quiet: bool,
}

impl Progress {
    /// `total` = None for a spinner with a count.
    pub fn new(label: &str, total: Option<u64>, quiet: bool) -> Progress {
        let bar = match total {
            Some(n) => ProgressBar::new(n),
            None => ProgressBar::no_length(),
        };
        if quiet {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        let template = if total.is_some() {
            "{prefix:>10} [{bar:30}] {pos}/{len} {per_sec} eta {eta}"
        } else {
            "{prefix:>10} {spinner} {pos} {per_sec}"
        };
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(label.to_string());
        Progress { bar, quiet }
    }

    pub fn inc(&self) {
        self.bar.inc(1);
    }

    /// A line for the user above the bar (on stderr when no bar is drawn); nothing when quiet.
    pub fn note(&self, line: &str) {
        if self.quiet {
            return;
        }
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Build progress, three bars (episodes, steps, audio seconds) with rate and ETA on a
/// terminal; otherwise a plain log line every 10 seconds and at the end, so batch-engine logs
/// stay readable. Kept shards of a resumed build start the bars part-way, not in the rate.
pub struct BuildProgress {
    multi: MultiProgress,
    /// Finished shards checked against their receipts, before a resume or a finalize.
    checks: ProgressBar,
    episodes: ProgressBar,
    steps: ProgressBar,
    samples: ProgressBar,
    plain: bool,
    last_line: std::sync::Mutex<std::time::Instant>,
}

/// Which count of a `Work` a bar shows.
type Count = fn(&Work) -> u64;

/// Audio positions are counted in samples and shown in seconds.
fn seconds(samples: u64) -> f64 {
    samples as f64 / crate::time::SAMPLE_RATE as f64
}

impl BuildProgress {
    pub fn new(quiet: bool) -> BuildProgress {
        use std::io::IsTerminal as _;
        let tty = std::io::stderr().is_terminal();
        let multi = if quiet || !tty {
            MultiProgress::with_draw_target(ProgressDrawTarget::hidden())
        } else {
            MultiProgress::new()
        };
        // Added to the display in `begin`, once their lengths are known.
        let bar = |prefix: &'static str, style: Option<ProgressStyle>| {
            let b = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::hidden());
            if let Some(style) = style {
                b.set_style(style.progress_chars("=> "));
            }
            b.set_prefix(prefix);
            b
        };
        // Positions shown divided by `scale` (audio is counted in samples, shown in seconds).
        let style = |template: &str, scale: f64, decimals: usize| {
            ProgressStyle::with_template(template).ok().map(|s| {
                s.with_key(
                    "done",
                    move |st: &ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.0}", st.pos() as f64 / scale);
                    },
                )
                .with_key(
                    "total",
                    move |st: &ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.0}", st.len().unwrap_or(0) as f64 / scale);
                    },
                )
                .with_key(
                    "rate",
                    move |st: &ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.decimals$}", st.per_sec() / scale);
                    },
                )
            })
        };
        let template = |unit: &str| {
            format!("{{prefix:>10}} [{{bar:30}}] {{done}}/{{total}} {unit} {{rate}}/s eta {{eta}}")
        };
        let sr = crate::time::SAMPLE_RATE as f64;
        BuildProgress {
            checks: bar("check", style(&template("shards"), 1.0, 1)),
            episodes: bar("build", style(&template("episodes"), 1.0, 1)),
            steps: bar("steps", style(&template("steps"), 1.0, 0)),
            samples: bar("audio", style(&template("s"), sr, 1)),
            multi,
            plain: !quiet && !tty,
            last_line: std::sync::Mutex::new(std::time::Instant::now()),
        }
    }

    fn bars(&self) -> [(&ProgressBar, Count); 3] {
        [
            (&self.episodes, |w| w.episodes),
            (&self.steps, |w| w.steps),
            (&self.samples, |w| w.samples),
        ]
    }

    /// The plain log line: counts, rates and ETA.
    fn line(&self) -> String {
        let (e, s, a) = (&self.episodes, &self.steps, &self.samples);
        format!(
            "build: {}/{} episodes ({:.1}/s), {}/{} steps ({:.0}/s), {:.0}/{:.0} s of audio ({:.1} s/s), eta {}",
            e.position(),
            e.length().unwrap_or(0),
            e.per_sec(),
            s.position(),
            s.length().unwrap_or(0),
            s.per_sec(),
            seconds(a.position()),
            seconds(a.length().unwrap_or(0)),
            a.per_sec() / crate::time::SAMPLE_RATE as f64,
            indicatif::HumanDuration(e.eta()),
        )
    }

    pub fn finish(&self) {
        self.checks.finish_and_clear();
        for (b, _) in self.bars() {
            b.finish_and_clear();
        }
    }
}

impl crate::pipeline::phases::Progress for BuildProgress {
    fn begin(&self, share: Work, kept: Work) {
        for (b, of) in self.bars() {
            b.set_length(of(&share));
            b.set_position(of(&kept));
            b.reset_eta();
            self.multi.add(b.clone());
        }
        if self.plain && kept.episodes > 0 {
            eprintln!(
                "build: resuming, {} of {} episodes are in finished shards",
                kept.episodes, share.episodes
            );
        }
    }

    fn waiting(&self, lock: &std::path::Path) {
        // Even when quiet: it says why nothing moves.
        eprintln!(
            "build: another build of this plan is running in this tree (it holds {}); waiting for it, then keeping what it finished",
            lock.display()
        );
    }

    fn checking(&self, shards: usize) {
        if shards == 0 {
            return;
        }
        self.checks.set_length(shards as u64);
        self.checks.reset_eta();
        self.multi.add(self.checks.clone());
        if self.plain {
            eprintln!("check: {shards} shards against their receipts (sha256 of every file)");
        }
    }

    fn checked(&self) {
        self.checks.inc(1);
        if self.checks.position() == self.checks.length().unwrap_or(0) {
            self.checks.finish_and_clear();
        }
    }

    fn done(&self, work: Work) {
        for (b, of) in self.bars() {
            b.inc(of(&work));
        }
        if self.plain {
            let mut last = self.last_line.lock().unwrap_or_else(|e| e.into_inner());
            let end = self.episodes.position() == self.episodes.length().unwrap_or(0);
            if end || last.elapsed().as_secs() >= 10 {
                eprintln!("{}", self.line());
                *last = std::time::Instant::now();
            }
        }
    }
}
