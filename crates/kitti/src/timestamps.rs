//! KITTI `timestamps.txt` files: one `YYYY-MM-DD HH:MM:SS.fffffffff` line per frame (nanoseconds,
//! local time, no zone), as written beside every sensor folder of a raw drive
//! (`image_0X/`, `oxts/`, `velodyne_points/` with its `timestamps_start.txt`/`timestamps_end.txt`).

use crate::atomic::write_atomic;
use crate::KittiError;
use std::path::Path;

/// One KITTI time stamp: a civil date and time of day with nanosecond resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Timestamp {
    /// Calendar year, e.g. 2011.
    pub year: i32,
    /// Month 1..=12.
    pub month: u32,
    /// Day of the month 1..=31.
    pub day: u32,
    /// Hour 0..=23.
    pub hour: u32,
    /// Minute 0..=59.
    pub minute: u32,
    /// Second 0..=60 (60 only for a leap second).
    pub second: u32,
    /// Nanoseconds 0..1e9.
    pub nanos: u32,
}

/// Days from 1970-01-01 to a proleptic-Gregorian civil date (H. Hinnant's `days_from_civil`).
fn days_from_civil(year: i32, month: u32, day: u32) -> i64 {
    let y = i64::from(year) - i64::from(month <= 2);
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = i64::from(month);
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The civil date of a day count from 1970-01-01 (inverse of [`days_from_civil`]).
fn civil_from_days(days: i64) -> (i32, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
    (year, month, day)
}

fn days_in_month(year: i32, month: u32) -> u32 {
    match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        _ => {
            let leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
            if leap {
                29
            } else {
                28
            }
        }
    }
}

impl Timestamp {
    /// Parses `YYYY-MM-DD HH:MM:SS[.f…]` with 0 to 9 fractional digits; the error says what is
    /// wrong.
    pub fn parse(text: &str) -> Result<Self, KittiError> {
        let text = text.trim();
        let bad = || {
            KittiError::invalid_text(
                "time stamp",
                format!("`{text}` is not a time stamp `YYYY-MM-DD HH:MM:SS.fffffffff`"),
            )
        };
        let (date, time) = text.split_once(' ').ok_or_else(bad)?;
        let time = time.trim_start();
        let mut d = date.split('-');
        let (Some(y), Some(mo), Some(dd), None) = (d.next(), d.next(), d.next(), d.next()) else {
            return Err(bad());
        };
        let (hms, frac) = match time.split_once('.') {
            Some((hms, frac)) => (hms, frac),
            None => (time, ""),
        };
        let mut t = hms.split(':');
        let (Some(h), Some(mi), Some(s), None) = (t.next(), t.next(), t.next(), t.next()) else {
            return Err(bad());
        };
        let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        if ![y, mo, dd, h, mi, s].iter().all(|p| digits(p)) {
            return Err(bad());
        }
        if frac.len() > 9 || !(frac.is_empty() || digits(frac)) {
            return Err(KittiError::invalid_text(
                "time stamp",
                format!("`{text}`: the fraction of a second must be 1 to 9 digits"),
            ));
        }
        let num = |s: &str| s.parse::<u32>().map_err(|_| bad());
        let year = y.parse::<i32>().map_err(|_| bad())?;
        let (month, day, hour, minute, second) = (num(mo)?, num(dd)?, num(h)?, num(mi)?, num(s)?);
        let nanos = if frac.is_empty() {
            0
        } else {
            num(frac)? * 10u32.pow(9 - frac.len() as u32)
        };
        if !(1..=12).contains(&month)
            || day < 1
            || day > days_in_month(year, month)
            || hour > 23
            || minute > 59
            || second > 60
        {
            return Err(KittiError::invalid_text(
                "time stamp",
                format!("`{text}`: date or time field out of range"),
            ));
        }
        Ok(Self {
            year,
            month,
            day,
            hour,
            minute,
            second,
            nanos,
        })
    }

    /// Nanoseconds since 1970-01-01 00:00:00 of the same (unspecified) time zone.
    pub fn nanos_since_epoch(&self) -> i128 {
        let days = days_from_civil(self.year, self.month, self.day);
        let secs = days * 86_400
            + i64::from(self.hour) * 3600
            + i64::from(self.minute) * 60
            + i64::from(self.second);
        i128::from(secs) * 1_000_000_000 + i128::from(self.nanos)
    }

    /// The time stamp at `nanos` nanoseconds since 1970-01-01 (inverse of
    /// [`Timestamp::nanos_since_epoch`]; a leap second is not reproduced).
    pub fn from_nanos_since_epoch(nanos: i128) -> Self {
        let secs = nanos.div_euclid(1_000_000_000);
        let sub = nanos.rem_euclid(1_000_000_000) as u32;
        let days = secs.div_euclid(86_400) as i64;
        let sod = secs.rem_euclid(86_400) as u32;
        let (year, month, day) = civil_from_days(days);
        Self {
            year,
            month,
            day,
            hour: sod / 3600,
            minute: sod / 60 % 60,
            second: sod % 60,
            nanos: sub,
        }
    }

    /// This time stamp shifted by `seconds` (rounded to the nearest nanosecond).
    pub fn plus_seconds(&self, seconds: f64) -> Self {
        let delta = (seconds * 1e9).round() as i128;
        Self::from_nanos_since_epoch(self.nanos_since_epoch() + delta)
    }

    /// Seconds from `earlier` to `self` (negative when `self` is earlier).
    pub fn seconds_since(&self, earlier: &Timestamp) -> f64 {
        let d = self.nanos_since_epoch() - earlier.nanos_since_epoch();
        // Split so that the f64 conversion keeps nanosecond precision for long spans.
        let whole = d.div_euclid(1_000_000_000);
        let frac = d.rem_euclid(1_000_000_000);
        whole as f64 + frac as f64 * 1e-9
    }
}

impl std::fmt::Display for Timestamp {
    /// KITTI's form, `2011-09-26 13:02:25.964389445` (always 9 fractional digits).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:09}",
            self.year, self.month, self.day, self.hour, self.minute, self.second, self.nanos
        )
    }
}

/// The contents of a `timestamps.txt`.
#[derive(Debug, Clone, PartialEq)]
pub struct Timestamps {
    /// The parsed stamps, one per frame, in file order.
    pub stamps: Vec<Timestamp>,
    /// The lines as written in the file (trimmed), one per frame.
    pub raw: Vec<String>,
    /// Seconds since the first stamp, one per frame (the first is 0.0).
    pub seconds_since_first: Vec<f64>,
}

impl Timestamps {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    /// True when the file had no stamps.
    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }
}

/// Reads a `timestamps.txt`. Blank lines (a trailing newline, CRLF endings) are ignored; a line
/// that is not a time stamp is an error naming the file and line. An empty file gives an empty
/// list.
pub fn read_timestamps(path: &Path) -> Result<Timestamps, KittiError> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: path.to_path_buf(),
            what: "timestamps file".into(),
        },
        _ => KittiError::io(path, e),
    })?;
    parse_timestamps(path, &text)
}

/// Parses the text of a `timestamps.txt`; `path` is only used in error messages.
pub fn parse_timestamps(path: &Path, text: &str) -> Result<Timestamps, KittiError> {
    let mut stamps = Vec::new();
    let mut raw = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let stamp = Timestamp::parse(line).map_err(|e| KittiError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            message: e.to_string(),
        })?;
        stamps.push(stamp);
        raw.push(line.to_string());
    }
    let seconds_since_first = match stamps.first() {
        Some(first) => stamps.iter().map(|s| s.seconds_since(first)).collect(),
        None => Vec::new(),
    };
    Ok(Timestamps {
        stamps,
        raw,
        seconds_since_first,
    })
}

/// Writes a `timestamps.txt` with one line per entry of `seconds`, each `start + seconds[i]`
/// (rounded to the nanosecond) in KITTI's 9-digit form, atomically.
pub fn write_timestamps(path: &Path, seconds: &[f64], start: &Timestamp) -> Result<(), KittiError> {
    if let Some((i, s)) = seconds.iter().enumerate().find(|(_, s)| !s.is_finite()) {
        return Err(KittiError::malformed(
            path,
            format!("refusing to write time stamp {i}: offset {s} s is not finite"),
        ));
    }
    let stamps: Vec<Timestamp> = seconds.iter().map(|&s| start.plus_seconds(s)).collect();
    write_stamps(path, &stamps)
}

/// Writes the given stamps, one per line, atomically.
pub fn write_stamps(path: &Path, stamps: &[Timestamp]) -> Result<(), KittiError> {
    write_atomic(path, |w| {
        for s in stamps {
            writeln!(w, "{s}")?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_kitti_lines_and_differences() {
        let text = "2011-09-26 13:02:25.964389445\r\n2011-09-26 13:02:26.074933571\r\n\r\n";
        let t = parse_timestamps(Path::new("timestamps.txt"), text).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.raw[1], "2011-09-26 13:02:26.074933571");
        assert_eq!(t.seconds_since_first[0], 0.0);
        assert!((t.seconds_since_first[1] - 0.110544126).abs() < 1e-12);
        assert_eq!(t.stamps[0].to_string(), "2011-09-26 13:02:25.964389445");
    }

    #[test]
    fn crosses_midnight_and_month_end() {
        let a = Timestamp::parse("2011-09-30 23:59:59.9").unwrap();
        let b = Timestamp::parse("2011-10-01 00:00:00.1").unwrap();
        assert!((b.seconds_since(&a) - 0.2).abs() < 1e-12);
        assert_eq!(a.plus_seconds(0.2), b);
        let leap = Timestamp::parse("2012-02-29 00:00:00").unwrap();
        assert_eq!(
            leap.plus_seconds(86_400.0).to_string(),
            "2012-03-01 00:00:00.000000000"
        );
    }

    #[test]
    fn bad_lines_name_file_and_line() {
        let text = "2011-09-26 13:02:25.964389445\n2011-09-26 25:00:00.0\n";
        let e = parse_timestamps(Path::new("oxts/timestamps.txt"), text).unwrap_err();
        assert!(e.to_string().starts_with("oxts/timestamps.txt:2:"), "{e}");
        for bad in [
            "2011-09-26",
            "2011-13-01 00:00:00",
            "2011-02-30 00:00:00",
            "a-b-c d:e:f",
            "2011-09-26 13:02:25.1234567890",
        ] {
            assert!(Timestamp::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn write_read_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("timestamps.txt");
        let start = Timestamp::parse("2011-09-26 23:59:59.950000000").unwrap();
        let secs: Vec<f64> = (0..5)
            .map(|i| f64::from(i) * 0.1 + 1e-9 * f64::from(i))
            .collect();
        write_timestamps(&p, &secs, &start).unwrap();
        let back = read_timestamps(&p).unwrap();
        assert_eq!(back.len(), 5);
        for (a, b) in back.seconds_since_first.iter().zip(&secs) {
            assert!((a - b).abs() < 1e-12, "{a} {b}");
        }
        assert_eq!(back.raw[1], "2011-09-27 00:00:00.050000001");
        assert!(write_timestamps(&p, &[f64::NAN], &start).is_err());
        let e = read_timestamps(&dir.path().join("nope.txt")).unwrap_err();
        assert!(e.to_string().contains("nope.txt"), "{e}");
    }
}
