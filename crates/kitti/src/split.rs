//! monodepth2 / FusionDepth split files: one sample per line,
//! `<date>/<drive>_sync <frame_index> <side>`, e.g. `2011_09_26/2011_09_26_drive_0022_sync 473 r`.
//!
//! Reading tolerates CRLF endings (FusionDepth's copies have them), a UTF-8 byte-order mark,
//! surrounding whitespace, blank lines and zero-padded frame numbers. The side is `l`/`r`
//! (or `2`/`3`, which monodepth2's `side_map` also accepts). Every other deviation is an error
//! naming the file and line. Writing produces monodepth2's form with LF endings.

use crate::atomic::write_atomic;
use crate::calib::Camera;
use crate::raw::{DriveId, FrameNeeds, FrameRef, KittiRaw};
use crate::KittiError;
use std::path::{Path, PathBuf};

/// One line of a split file.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct SplitEntry {
    /// The frame the line names.
    pub frame: FrameRef,
    /// Its 1-based line number in the file.
    pub line: usize,
}

/// A split file's samples, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// The file it was read from.
    pub path: PathBuf,
    /// The samples.
    pub entries: Vec<SplitEntry>,
}

impl Split {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The frames, in file order.
    pub fn frames(&self) -> impl Iterator<Item = &FrameRef> {
        self.entries.iter().map(|e| &e.frame)
    }
}

/// The camera of a split-file side token.
fn camera_of_side(side: &str) -> Option<Camera> {
    match side {
        "l" | "2" => Some(Camera::Left),
        "r" | "3" => Some(Camera::Right),
        _ => None,
    }
}

/// Parses one non-blank split line; the error says what is wrong.
pub fn parse_split_line(line: &str) -> Result<FrameRef, KittiError> {
    let bad = |problem: String| KittiError::invalid_text("split line", problem);
    let fields: Vec<&str> = line.split_whitespace().collect();
    let [folder, frame, side] = fields.as_slice() else {
        return Err(bad(format!(
            "expected 3 fields `<date>/<drive>_sync <frame> <l|r>`, found {}: `{}`",
            fields.len(),
            line.trim()
        )));
    };
    let drive = DriveId::parse(folder)?;
    if frame.is_empty() || !frame.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad(format!(
            "frame index `{frame}` is not a non-negative integer"
        )));
    }
    let frame: u32 = frame
        .parse()
        .map_err(|_| bad(format!("frame index `{frame}` is too large")))?;
    let camera = camera_of_side(side)
        .ok_or_else(|| bad(format!("side `{side}` is not `l` or `r` (or `2`/`3`)")))?;
    Ok(FrameRef::new(drive, frame, camera))
}

/// Reads a split file.
pub fn read_split(path: &Path) -> Result<Split, KittiError> {
    let bytes = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: path.to_path_buf(),
            what: "split file".into(),
        },
        _ => KittiError::io(path, e),
    })?;
    let text = String::from_utf8(bytes)
        .map_err(|_| KittiError::malformed(path, "split file is not UTF-8 text"))?;
    parse_split(path, &text)
}

/// Parses split-file text; `path` is used in errors and stored in the result.
pub fn parse_split(path: &Path, text: &str) -> Result<Split, KittiError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // Universal newlines, as Python's text mode reads these files: CRLF, LF and lone CR.
    let text = text.replace("\r\n", "\n").replace('\r', "\n");
    let mut entries = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let frame = parse_split_line(line).map_err(|e| KittiError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            message: e.to_string(),
        })?;
        entries.push(SplitEntry { frame, line: i + 1 });
    }
    Ok(Split {
        path: path.to_path_buf(),
        entries,
    })
}

/// Writes a split file (`<folder> <frame> <l|r>` per line, LF endings), atomically. Only the
/// colour cameras have a side letter; a grey camera is an error.
pub fn write_split(path: &Path, frames: &[FrameRef]) -> Result<(), KittiError> {
    let mut text = String::with_capacity(frames.len() * 48);
    for (i, f) in frames.iter().enumerate() {
        let side = match f.camera {
            Camera::Left => 'l',
            Camera::Right => 'r',
            other => {
                return Err(KittiError::malformed(
                    path,
                    format!(
                    "entry {}: camera {} has no split-file side (only image_02/l and image_03/r)",
                    i + 1,
                    other.folder()
                ),
                ))
            }
        };
        text.push_str(&format!("{} {} {side}\n", f.drive, f.frame));
    }
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// The first problem with a split against a dataset: a line whose frame lacks a file that
/// `needs` asks for, as [`KittiError::InSplit`] naming the split file, the line and the missing
/// path.
pub fn validate(split: &Split, raw: &KittiRaw, needs: FrameNeeds) -> Result<(), KittiError> {
    for entry in &split.entries {
        check_entry(split, entry, raw, needs)?;
    }
    Ok(())
}

/// Every problem with a split against a dataset (see [`validate`]), in file order.
pub fn problems(split: &Split, raw: &KittiRaw, needs: FrameNeeds) -> Vec<KittiError> {
    split
        .entries
        .iter()
        .filter_map(|e| check_entry(split, e, raw, needs).err())
        .collect()
}

fn check_entry(
    split: &Split,
    entry: &SplitEntry,
    raw: &KittiRaw,
    needs: FrameNeeds,
) -> Result<(), KittiError> {
    raw.check_frame(&entry.frame, needs)
        .map_err(|problem| KittiError::InSplit {
            path: split.path.clone(),
            line: entry.line,
            entry: entry.frame.to_string(),
            problem: Box::new(problem),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_numbers_with_mixed_endings() {
        let text = "a/b_sync 1 l\r\na/b_sync 2 l\n\na/b_sync 3 r\ra/b_sync 4 r";
        let split = parse_split(Path::new("s.txt"), text).unwrap();
        let lines: Vec<usize> = split.entries.iter().map(|e| e.line).collect();
        assert_eq!(lines, vec![1, 2, 4, 5]);
        let e = parse_split(Path::new("s.txt"), "a/b_sync 1 l\r\n\r\nbad\r\n").unwrap_err();
        assert!(e.to_string().starts_with("s.txt:3:"), "{e}");
    }

    #[test]
    fn parses_sides_and_padding() {
        let f = parse_split_line("2011_09_26/2011_09_26_drive_0022_sync 0000000473 3").unwrap();
        assert_eq!(f.frame, 473);
        assert_eq!(f.camera, Camera::Right);
        assert!(parse_split_line("2011_09_26/x_sync -1 l").is_err());
        assert!(parse_split_line("2011_09_26/x_sync 1 s").is_err());
        assert!(parse_split_line("2011_09_26/x_sync 1").is_err());
        assert!(parse_split_line("2011_09_26/x_sync 99999999999 l").is_err());
        // Typed: a bad drive folder inside a line is a drive-folder error, the rest line errors.
        let kind = |line: &str| match parse_split_line(line) {
            Err(KittiError::InvalidText { what, .. }) => what,
            other => panic!("{other:?}"),
        };
        assert_eq!(kind("2011_09_26/x_sync 1 s"), "split line");
        assert_eq!(kind("nodrive 1 l"), "drive folder");
    }
}
