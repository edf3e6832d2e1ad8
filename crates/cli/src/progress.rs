//! Progress bars on a terminal, silence otherwise; a summary line at the end of long work.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over a known or unknown number of points, hidden when stderr is not a terminal.
pub struct Progress {
    bar: ProgressBar,
    start: Instant,
}

impl Progress {
    pub fn new(what: &str, total: Option<u64>) -> Progress {
        let bar = if std::io::stderr().is_terminal() {
            match total {
                Some(n) => ProgressBar::new(n),
                None => ProgressBar::new_spinner(),
            }
        } else {
            ProgressBar::hidden()
        };
        let template = if total.is_some() {
            "{msg} [{bar:30}] {human_pos}/{human_len} points ({per_sec}, eta {eta})"
        } else {
            "{msg} {spinner} {human_pos} points ({per_sec})"
        };
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message(what.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        Progress {
            bar,
            start: Instant::now(),
        }
    }

    pub fn inc(&self, n: u64) {
        self.bar.inc(n);
    }

    /// Clears the bar and returns the elapsed time.
    pub fn finish(self) -> Duration {
        self.bar.finish_and_clear();
        self.start.elapsed()
    }
}
