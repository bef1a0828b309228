//! Progress of long work on stderr: on a terminal a bar with count, rate and ETA; elsewhere
//! (nohup, a batch scheduler, CI, a pipe) one plain line every 30 s, or every
//! `$FUSIONDEPTH_PROGRESS_SECS` seconds, so a log shows that the run is alive and how far it is.
//! Lines printed "above the bar" (validation results, frame errors) appear in both modes.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// The environment variable with the seconds between plain progress lines.
pub const PROGRESS_SECS_ENV: &str = "FUSIONDEPTH_PROGRESS_SECS";

/// Seconds between plain progress lines when the variable is unset.
const DEFAULT_PROGRESS_SECS: f64 = 30.0;

/// True in a data-parallel rank other than rank 0 (`WORLD_SIZE` > 1 and `RANK` not 0, as
/// torchrun sets them): such a rank prints errors only, rank 0 speaks for the run.
pub fn is_secondary_rank() -> bool {
    let var = |k: &str| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
    };
    var("WORLD_SIZE").is_some_and(|w| w > 1) && var("RANK").is_some_and(|r| r != 0)
}

/// A bar over `len` items labelled `what` (e.g. "frames").
pub fn bar(len: u64, what: &str) -> Progress {
    Progress::new(
        len,
        what,
        &format!(
            "{{spinner}} {{msg}} [{{bar:30}}] {{pos}}/{{len}} {what} ({{per_sec}}, ETA {{eta}})"
        ),
    )
}

/// Progress of one piece of work: an indicatif bar on a terminal, plain lines elsewhere.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
    plain: Mutex<Plain>,
    /// Nothing is printed (a secondary data-parallel rank).
    quiet: bool,
}

/// The state behind the plain lines.
#[derive(Debug)]
struct Plain {
    what: String,
    len: u64,
    pos: u64,
    /// The position when counting started (a resumed run starts past 0).
    base: Option<u64>,
    msg: String,
    started: Instant,
    last_line: Option<Instant>,
    /// The position the last line showed.
    printed_pos: Option<u64>,
    every: Duration,
}

impl Progress {
    /// A bar drawn with the indicatif `template` on a terminal; plain lines start with `what`.
    pub fn new(len: u64, what: &str, template: &str) -> Self {
        let quiet = is_secondary_rank();
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let pb = ProgressBar::new(len);
            pb.set_style(
                ProgressStyle::with_template(template)
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            pb
        });
        Self {
            bar,
            plain: Mutex::new(Plain {
                what: what.to_owned(),
                len,
                pos: 0,
                base: None,
                msg: String::new(),
                started: Instant::now(),
                last_line: None,
                printed_pos: None,
                every: plain_interval(),
            }),
            quiet,
        }
    }

    /// Runs `f` on the plain state, then prints a line if one is due.
    fn update(&self, f: impl FnOnce(&mut Plain)) {
        let Ok(mut p) = self.plain.lock() else {
            return;
        };
        f(&mut p);
        if !self.quiet && self.bar.is_none() && p.last_line.is_none_or(|t| t.elapsed() >= p.every) {
            eprintln!("{}", p.line());
            p.last_line = Some(Instant::now());
            p.printed_pos = Some(p.pos);
        }
    }

    /// Advances by `n` items.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
        self.update(|p| {
            p.base.get_or_insert(p.pos);
            p.pos += n;
        });
    }

    /// Sets the position.
    pub fn set_position(&self, pos: u64) {
        if let Some(b) = &self.bar {
            b.set_position(pos);
        }
        self.update(|p| {
            p.base.get_or_insert(pos.saturating_sub(1));
            p.pos = pos;
        });
    }

    #[cfg_attr(not(feature = "nn"), allow(dead_code))] // used by the network commands
    /// The total, if known.
    pub fn length(&self) -> Option<u64> {
        self.plain.lock().ok().map(|p| p.len)
    }

    /// Changes the total.
    pub fn set_length(&self, len: u64) {
        if let Some(b) = &self.bar {
            b.set_length(len);
        }
        if let Ok(mut p) = self.plain.lock() {
            p.len = len;
        }
    }

    #[cfg_attr(not(feature = "nn"), allow(dead_code))] // used by the network commands
    /// Sets the message shown with the count (e.g. the loss).
    pub fn set_message(&self, msg: String) {
        if let Ok(mut p) = self.plain.lock() {
            p.msg.clone_from(&msg);
        }
        if let Some(b) = &self.bar {
            b.set_message(msg);
        }
    }

    #[cfg_attr(not(feature = "nn"), allow(dead_code))] // used by the network commands
    /// Prints a line above the bar, or as it is without one.
    pub fn println(&self, line: impl AsRef<str>) {
        match &self.bar {
            Some(b) => b.println(line.as_ref()),
            None if !self.quiet => eprintln!("{}", line.as_ref()),
            None => {}
        }
    }

    /// Removes the bar; without one, prints the final count if it was not the last line.
    pub fn finish_and_clear(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
            return;
        }
        if let Ok(p) = self.plain.lock() {
            if !self.quiet && p.pos > 0 && p.printed_pos != Some(p.pos) {
                eprintln!("{}", p.line());
            }
        }
    }
}

impl Plain {
    /// "frames 12/100 (3.40 frames/s, elapsed 4 s, ETA 26 s)", the message after the count.
    fn line(&self) -> String {
        let elapsed = self.started.elapsed().as_secs_f64();
        let done = self.pos.saturating_sub(self.base.unwrap_or(0)) as f64;
        let rate = if elapsed > 0.0 { done / elapsed } else { 0.0 };
        let eta = if rate > 0.0 && self.len >= self.pos {
            format!(", ETA {}", human_s((self.len - self.pos) as f64 / rate))
        } else {
            String::new()
        };
        let msg = if self.msg.is_empty() {
            String::new()
        } else {
            format!(" {}", self.msg)
        };
        format!(
            "{} {}/{}{msg} ({rate:.2} {}/s, elapsed {}{eta})",
            self.what,
            self.pos,
            self.len,
            self.what,
            human_s(elapsed)
        )
    }
}

/// Seconds as `42 s`, `12 min`, `3.5 h`.
fn human_s(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// `$FUSIONDEPTH_PROGRESS_SECS` (a bad value falls back to the default with a warning).
fn plain_interval() -> Duration {
    let secs = match std::env::var(PROGRESS_SECS_ENV) {
        Ok(v) => match v.trim().parse::<f64>() {
            Ok(s) if s.is_finite() && s >= 0.0 => s,
            _ => {
                tracing::warn!(
                    "{PROGRESS_SECS_ENV}={v} is not a number of seconds; using {DEFAULT_PROGRESS_SECS}"
                );
                DEFAULT_PROGRESS_SECS
            }
        },
        Err(_) => DEFAULT_PROGRESS_SECS,
    };
    Duration::from_secs_f64(secs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_lines_give_count_rate_and_eta() {
        let p = Plain {
            what: "step".into(),
            len: 100,
            pos: 30,
            base: Some(10),
            msg: "loss 0.5".into(),
            started: Instant::now() - Duration::from_secs(10),
            last_line: None,
            printed_pos: None,
            every: Duration::ZERO,
        };
        let line = p.line();
        assert!(
            line.starts_with("step 30/100 loss 0.5 (2.00 step/s"),
            "{line}"
        );
        assert!(line.contains("ETA 35 s"), "{line}");
        assert_eq!(human_s(7300.0), "2.0 h");
    }
}
