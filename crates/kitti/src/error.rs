//! The error type of the KITTI I/O crate.

use std::path::PathBuf;

/// Everything that can be wrong with KITTI-format input or output; each variant names the file.
// A cause that the message prints is a plain field, not a `#[source]`: an error-chain printer
// (`{:#}`) would otherwise say it twice.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KittiError {
    /// An operating-system error while reading or writing a file.
    #[error("{}: {cause}", .path.display())]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// A file that must exist does not.
    #[error("{}: missing {what}", .path.display())]
    Missing {
        /// The path that was looked for.
        path: PathBuf,
        /// What it should have been (e.g. "velodyne scan of frame 12").
        what: String,
    },
    /// A line of a text file could not be parsed.
    #[error("{}:{line}: {message}", .path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A calibration key is absent.
    #[error("{}: calibration key `{key}` is missing", .path.display())]
    MissingKey {
        /// The calibration file.
        path: PathBuf,
        /// The key that was looked for.
        key: String,
    },
    /// A calibration key has the wrong number of values.
    #[error("{}:{line}: key `{key}` has {found} values, expected {expected}", .path.display())]
    CalibShape {
        /// The calibration file.
        path: PathBuf,
        /// The key's 1-based line number.
        line: usize,
        /// The key.
        key: String,
        /// Values found.
        found: usize,
        /// Values expected.
        expected: usize,
    },
    /// A piece of text (a split line, a drive folder, a time stamp) is not what it must be; for
    /// text without a file of its own (a file's lines are reported as [`KittiError::Parse`]).
    #[error("{problem}")]
    InvalidText {
        /// What the text should have been: "split line", "drive folder", "time stamp".
        what: &'static str,
        /// What is wrong, quoting the text.
        problem: String,
    },
    /// A file's content is malformed (wrong length, bad header, corrupt image, ...).
    #[error("{}: {message}", .path.display())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Another running process writes this output folder.
    #[error("{} is being written by another run ({holder}); wait for it to end or write elsewhere (if that run is gone, delete {})", .dir.display(), .lock.display())]
    Locked {
        /// The output folder.
        dir: PathBuf,
        /// Who holds it.
        holder: String,
        /// The lock file.
        lock: PathBuf,
    },
    /// A split-file line whose frame fails a check against the dataset (e.g. a missing file).
    // Not `#[source]`: the message already includes the problem, and a chain printer (`{:#}`)
    // would repeat it.
    #[error("{}:{line}: `{entry}`: {problem}", .path.display())]
    InSplit {
        /// The split file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The line's sample, as `<folder> <frame> <side>`.
        entry: String,
        /// What is wrong with it (usually [`KittiError::Missing`] naming the absent file).
        problem: Box<KittiError>,
    },
}

impl KittiError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            cause: source,
        }
    }

    /// An [`KittiError::InvalidText`] about a `what`.
    pub(crate) fn invalid_text(what: &'static str, problem: String) -> Self {
        Self::InvalidText { what, problem }
    }

    /// A malformed-content error for `path`.
    pub fn malformed(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Malformed {
            path: path.into(),
            message: message.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_io_cause_is_said_once() {
        let e = KittiError::io("scan.bin", std::io::Error::other("disk on fire"));
        assert_eq!(e.to_string(), "scan.bin: disk on fire");
        // A chain printer (anyhow's `{:#}`) adds the sources: there are none to repeat.
        assert!(std::error::Error::source(&e).is_none());
    }
}
