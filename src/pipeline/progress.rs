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
