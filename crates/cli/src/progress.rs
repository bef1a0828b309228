//! Progress bars for long work: count, rate and ETA on stderr (hidden when stderr is not a TTY).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` items labelled `what` (e.g. "frames").
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let style = ProgressStyle::with_template(&format!(
        "{{spinner}} {{msg}} [{{bar:30}}] {{pos}}/{{len}} {what} ({{per_sec}}, ETA {{eta}})"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    pb.set_style(style);
    pb
}
