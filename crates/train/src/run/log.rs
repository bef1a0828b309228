//! The CSV loss log of a run (`log.csv`) and the appended JSONL lines (`val.jsonl`).

use std::path::{Path, PathBuf};

use crate::run::checkpoint::write_file_atomic;
use crate::run::plot::plot_loss_curve;
use crate::TrainError;

/// The CSV loss log (`log.csv`: step, epoch, lr, total, then the named terms) and the loss
/// curve. Rows are appended as they are written, so a long run does not rewrite its whole log;
/// on resume the file is rewritten once without the rows past the resumed step (those steps are
/// redone), and a last line cut off by a crash is dropped.
#[derive(Debug)]
pub(crate) struct LossLog {
    path: PathBuf,
    rows: Vec<String>,
    curve: Vec<(u64, f64)>,
    /// Rows already in the file (a header counts as a row).
    written: usize,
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
        Ok(Self {
            path,
            written: rows.len(),
            rows,
            curve,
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
    ) {
        if self.rows.is_empty() {
            let mut header = "step,epoch,lr,total".to_owned();
            for (k, _) in terms.iter().skip(1) {
                header.push(',');
                header.push_str(k);
            }
            self.rows.push(header);
        }
        let mut row = format!("{step},{epoch},{lr:e},{loss}");
        for (_, v) in terms.iter().skip(1) {
            row.push_str(&format!(",{v}"));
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
        let mut log = LossLog::open(dir.path(), 0).unwrap();
        for step in 1..=3 {
            log.push(step, 0, 1e-4, step as f64, &terms(step as f64));
            log.write().unwrap();
        }
        let path = dir.path().join("log.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(
            text.starts_with("step,epoch,lr,total,smooth/0\n1,0,"),
            "{text}"
        );
        // A crash in the middle of appending step 4's row, then a resume from step 2.
        std::fs::write(&path, format!("{text}4,0,1e-4,4.")).unwrap();
        let mut log = LossLog::open(dir.path(), 2).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 3, "{text}");
        log.push(3, 0, 1e-4, 30.0, &terms(30.0));
        log.finish(dir.path()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let last = text.lines().last().unwrap();
        assert!(last.starts_with("3,0,") && last.contains(",30,"), "{text}");
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(dir.path().join("loss_curve.png").is_file());
    }
}
