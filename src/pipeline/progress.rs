//! Progress display: indicatif bars on a terminal, nothing (or periodic log lines) otherwise.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A counter shown as a bar with rate and ETA when stderr is a terminal.
pub struct Progress {
    bar: ProgressBar,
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
        Progress { bar }
    }

    pub fn inc(&self) {
        self.bar.inc(1);
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Build progress: a bar with rate and ETA on a terminal; otherwise a plain log line every
/// 10 seconds (and at the end), so batch-engine logs stay readable.
pub struct BuildProgress {
    bar: ProgressBar,
    plain: bool,
    state: std::sync::Mutex<(u64, f64, std::time::Instant)>,
    total: u64,
}

impl BuildProgress {
    pub fn new(total: u64, quiet: bool) -> BuildProgress {
        use std::io::IsTerminal as _;
        let tty = std::io::stderr().is_terminal();
        let bar = ProgressBar::new(total);
        if quiet || !tty {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        } else if let Ok(style) = ProgressStyle::with_template(
            "{prefix:>10} [{bar:30}] {pos}/{len} episodes {per_sec} eta {eta} {msg}",
        ) {
            bar.set_style(style.progress_chars("=> "));
            bar.set_prefix("build");
        }
        BuildProgress {
            bar,
            plain: !quiet && !tty,
            state: std::sync::Mutex::new((0, 0.0, std::time::Instant::now())),
            total,
        }
    }

    fn tick(&self, episodes: u64, seconds: f64) {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        s.0 += episodes;
        s.1 += seconds;
        self.bar.inc(episodes);
        self.bar.set_message(format!("{:.0} s of audio", s.1));
        if self.plain && (s.2.elapsed().as_secs() >= 10 || s.0 == self.total) {
            eprintln!(
                "build: {}/{} episodes, {:.0} s of audio",
                s.0, self.total, s.1
            );
            s.2 = std::time::Instant::now();
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl crate::pipeline::build::Progress for BuildProgress {
    fn episode(&self, audio_seconds: f64) {
        self.tick(1, audio_seconds);
    }
    fn shard_kept(&self, episodes: u64) {
        self.tick(episodes, 0.0);
    }
}
