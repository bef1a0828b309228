//! The CSV loss log of a run (`log.csv`) and the appended JSONL lines (`val.jsonl`).

use std::path::{Path, PathBuf};

use crate::run::checkpoint::write_file_atomic;
use crate::run::plot::plot_loss_curve;
use crate::run::steps::StepTiming;
use crate::TrainError;

/// The CSV loss log (`log.csv`: step, epoch, lr, total, the named terms, then where the step's
/// time went: data_ms, forward_ms, backward_ms, optimiser_ms, comm_ms) and the loss curve. Rows are appended as they are written, so a long run does not rewrite its whole log;
/// on resume the file is rewritten once without the rows past the resumed step (those steps are
/// redone), and a last line cut off by a crash is dropped.
#[derive(Debug)]
pub(crate) struct LossLog {
    path: PathBuf,
    rows: Vec<String>,
    curve: Vec<(u64, f64)>,
    /// Rows already in the file (a header counts as a row).
    written: usize,
    /// Which timing columns the header has (a log begun by an older version has fewer, and its
    /// rows go on with those).
    timing_columns: TimingColumns,
}

/// The timing columns at the end of each row.
const TIMING_HEADER: &str = "data_ms,forward_ms,backward_ms,optimiser_ms,comm_ms";

/// The timing columns of logs begun before the collectives were timed.
const TIMING_HEADER_WITHOUT_COMM: &str = "data_ms,forward_ms,backward_ms,optimiser_ms";

/// Timing columns of a log, by the version that began it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TimingColumns {
    None,
    WithoutComm,
    All,
}

impl LossLog {
    /// Reads `out_dir/log.csv` if there is one, keeping the rows up to `step`.
    pub(crate) fn open(out_dir: &Path, step: u64) -> Result<Self, TrainError> {
        let path = out_dir.join("log.csv");
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let mut rows: Vec<String> = text.lines().map(str::to_owned).collect();
        let cut_off = !text.is_empty() && !text.ends_with('\n');
        if cut_off {
            rows.pop();
        }
        let before = rows.len();
        rows.retain(|r| {
            r.split(',')
                .next()
                .and_then(|s| s.parse::<u64>().ok())
                .is_none_or(|s| s <= step)
        });
        if cut_off || rows.len() != before {
            write_lines(&path, &rows)?;
        }
        let curve = rows
            .iter()
            .filter_map(|r| {
                let mut it = r.split(',');
                let s = it.next()?.parse().ok()?;
                let _epoch = it.next()?;
                let _lr = it.next()?;
                Some((s, it.next()?.parse().ok()?))
            })
            .collect();
        let timing_columns = match rows.first() {
            None => TimingColumns::All,
            Some(h) if h.ends_with(TIMING_HEADER) => TimingColumns::All,
            Some(h) if h.ends_with(TIMING_HEADER_WITHOUT_COMM) => TimingColumns::WithoutComm,
            Some(_) => TimingColumns::None,
        };
        Ok(Self {
            path,
            written: rows.len(),
            rows,
            curve,
            timing_columns,
        })
    }

    /// Adds the row of one step; `terms[0]` is the total (already in `loss`).
    pub(crate) fn push(
        &mut self,
        step: u64,
        epoch: u64,
        lr: f64,
        loss: f64,
        terms: &[(String, f64)],
        timing: &StepTiming,
    ) {
        if self.rows.is_empty() {
            let mut header = "step,epoch,lr,total".to_owned();
            for (k, _) in terms.iter().skip(1) {
                header.push(',');
                header.push_str(k);
            }
            header.push(',');
            header.push_str(TIMING_HEADER);
            self.rows.push(header);
            self.timing_columns = TimingColumns::All;
        }
        let mut row = format!("{step},{epoch},{lr:e},{loss}");
        for (_, v) in terms.iter().skip(1) {
            row.push_str(&format!(",{v}"));
        }
        let ms = |s: f64| s * 1e3;
        if self.timing_columns != TimingColumns::None {
            row.push_str(&format!(
                ",{:.2},{:.2},{:.2},{:.2}",
                ms(timing.data_s),
                ms(timing.forward_s),
                ms(timing.backward_s),
                ms(timing.optimiser_s)
            ));
        }
        if self.timing_columns == TimingColumns::All {
            row.push_str(&format!(",{:.2}", ms(timing.comm_s)));
        }
        self.rows.push(row);
        self.curve.push((step, loss));
    }

    /// Appends the rows not yet in the file, in one write.
    pub(crate) fn write(&mut self) -> Result<(), TrainError> {
        if self.written == self.rows.len() {
            return Ok(());
        }
        let mut text = String::new();
        for r in &self.rows[self.written..] {
            text.push_str(r);
            text.push('\n');
        }
        append_text(&self.path, &text)?;
        self.written = self.rows.len();
        Ok(())
    }

    /// Final write of the CSV and the loss-curve PNG in `out_dir`.
    pub(crate) fn finish(&mut self, out_dir: &Path) -> Result<(), TrainError> {
        self.write()?;
        if let Err(e) = plot_loss_curve(&self.curve, &out_dir.join("loss_curve.png")) {
            tracing::warn!("loss curve: {e}");
        }
        Ok(())
    }
}

/// Appends `line` and a newline to `path` (created if absent).
pub(crate) fn append_line(path: &Path, line: &str) -> Result<(), TrainError> {
    append_text(path, &format!("{line}\n"))
}

/// Appends `text` to `path` (created if absent) in one write.
fn append_text(path: &Path, text: &str) -> Result<(), TrainError> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| TrainError::io(path, e))?;
    f.write_all(text.as_bytes())
        .map_err(|e| TrainError::io(path, e))
}

/// Replaces `path` atomically with `rows`, one per line.
fn write_lines(path: &Path, rows: &[String]) -> Result<(), TrainError> {
    let mut text = String::new();
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    write_file_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loss_log_appends_and_a_resume_drops_later_and_cut_off_rows() {
        let dir = tempfile::tempdir().unwrap();
        let terms = |v: f64| vec![("total".to_owned(), v), ("smooth/0".to_owned(), v / 10.0)];
        let timing = StepTiming {
            data_s: 0.004,
            forward_s: 0.02,
            backward_s: 0.03,
            optimiser_s: 0.001,
            comm_s: 0.0025,
        };
        let mut log = LossLog::open(dir.path(), 0).unwrap();
        for step in 1..=3 {
            log.push(step, 0, 1e-4, step as f64, &terms(step as f64), &timing);
            log.write().unwrap();
        }
        let path = dir.path().join("log.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(
            text.starts_with(
                "step,epoch,lr,total,smooth/0,data_ms,forward_ms,backward_ms,optimiser_ms,comm_ms\n1,0,"
            ),
            "{text}"
        );
        assert!(
            text.lines()
                .nth(1)
                .unwrap()
                .ends_with(",4.00,20.00,30.00,1.00,2.50"),
            "{text}"
        );
        // A crash in the middle of appending step 4's row, then a resume from step 2.
        std::fs::write(&path, format!("{text}4,0,1e-4,4.")).unwrap();
        let mut log = LossLog::open(dir.path(), 2).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 3, "{text}");
        log.push(3, 0, 1e-4, 30.0, &terms(30.0), &timing);
        log.finish(dir.path()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let last = text.lines().last().unwrap();
        assert!(last.starts_with("3,0,") && last.contains(",30,"), "{text}");
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(dir.path().join("loss_curve.png").is_file());
    }
}
