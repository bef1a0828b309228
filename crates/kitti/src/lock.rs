//! One writer per output folder: a lock file naming the process that writes the folder (PID,
//! host, start time, command line). Two runs into one `--out` would otherwise interleave their
//! checkpoints, logs and frames and both report success.
//!
//! The lock file is written completely under a temporary name and hard-linked into place, so
//! another process never reads a half-written one, and exactly one of two racing writers wins.
//! A lock left by a process that is gone (same host, PID no longer running) is taken over with
//! a warning; one from another host cannot be checked and is never taken over.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::shard::Shard;
use crate::KittiError;

/// The lock file's name inside the folder it guards.
pub const LOCK_FILE: &str = ".fusiondepth.lock";

/// Who holds a lock, as written in the lock file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LockHolder {
    /// Process id.
    pub pid: u32,
    /// Host name.
    pub host: String,
    /// Start time, seconds since the Unix epoch.
    pub started_unix_s: u64,
    /// The command line of the holder.
    pub command: String,
}

impl LockHolder {
    /// This process.
    fn current() -> Self {
        Self {
            pid: std::process::id(),
            host: host_name(),
            started_unix_s: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            command: std::env::args().collect::<Vec<_>>().join(" "),
        }
    }

    fn to_text(&self) -> String {
        format!(
            "pid: {}\nhost: {}\nstarted_unix_s: {}\ncommand: {}\n",
            self.pid, self.host, self.started_unix_s, self.command
        )
    }

    /// Parses a lock file's text; `None` when a field is missing or malformed.
    fn parse(text: &str) -> Option<Self> {
        let field = |key: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(key)?.strip_prefix(": "))
                .map(str::to_owned)
        };
        Some(Self {
            pid: field("pid")?.parse().ok()?,
            host: field("host")?,
            started_unix_s: field("started_unix_s")?.parse().ok()?,
            command: field("command").unwrap_or_default(),
        })
    }

    /// Whether the holder may still be running: always for another host, whose processes this
    /// one cannot see; on this host, whether its PID exists (where `/proc` tells).
    fn may_be_running(&self) -> bool {
        if self.host != host_name() {
            return true;
        }
        let proc = Path::new("/proc");
        !proc.is_dir() || proc.join(self.pid.to_string()).exists()
    }

    /// "pid 1234 on host h, started 5 min ago: `fusiondepth train ...`".
    fn describe(&self) -> String {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let age_s = now.saturating_sub(self.started_unix_s);
        let age = match age_s {
            0..=119 => format!("{age_s} s"),
            120..=7199 => format!("{} min", age_s / 60),
            _ => format!("{} h", age_s / 3600),
        };
        format!(
            "pid {} on host {}, started {age} ago: `{}`",
            self.pid, self.host, self.command
        )
    }
}

/// The host name (Linux `/proc`, else `$HOSTNAME`), or `unknown`.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into())
}

/// Holds a folder's lock until dropped (the lock file is then removed).
#[derive(Debug)]
pub struct FolderLock {
    path: PathBuf,
    text: String,
}

impl FolderLock {
    /// Creates `dir` if needed and takes its lock; fails with [`KittiError::Locked`] naming the
    /// holder when another running process has it.
    pub fn acquire(dir: &Path) -> Result<Self, KittiError> {
        Self::acquire_file(dir, LOCK_FILE)
    }

    /// As [`FolderLock::acquire`] for one part of a split job: the parts of one split (K/N for
    /// every K) write disjoint files, so each takes a lock of its own and they run side by
    /// side; the whole job ([`Shard::ALL`]) takes the folder's lock.
    pub fn acquire_shard(dir: &Path, shard: Shard) -> Result<Self, KittiError> {
        if !shard.is_partial() {
            return Self::acquire(dir);
        }
        Self::acquire_file(
            dir,
            &format!(".fusiondepth.shard-{}-of-{}.lock", shard.index, shard.count),
        )
    }

    fn acquire_file(dir: &Path, name: &str) -> Result<Self, KittiError> {
        std::fs::create_dir_all(dir).map_err(|e| KittiError::io(dir, e))?;
        let path = dir.join(name);
        let text = LockHolder::current().to_text();
        // A few rounds: each lost race re-reads the winner's lock.
        for _ in 0..4 {
            if link_new(&path, &text)? {
                return Ok(Self { path, text });
            }
            let held = match std::fs::read_to_string(&path) {
                Ok(t) => t,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Err(KittiError::io(&path, e)),
            };
            let holder = LockHolder::parse(&held).ok_or_else(|| {
                KittiError::malformed(
                    &path,
                    "unreadable lock file; if no other run writes this folder, delete it",
                )
            })?;
            if holder.may_be_running() {
                return Err(KittiError::Locked {
                    dir: dir.to_path_buf(),
                    holder: holder.describe(),
                    lock: path,
                });
            }
            take_over_stale(&path, &held)?;
            tracing::warn!(
                "{}: took over the lock of a run that is no longer running ({})",
                dir.display(),
                holder.describe()
            );
        }
        Err(KittiError::malformed(
            &path,
            "the lock kept changing hands; is another run starting in this folder?",
        ))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // Only our own lock: a stale-lock takeover elsewhere must not be undone.
        if std::fs::read_to_string(&self.path).is_ok_and(|t| t == self.text) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Writes `text` to a temp file beside `path` and hard-links it to `path`; `false` when
/// `path` already exists.
fn link_new(path: &Path, text: &str) -> Result<bool, KittiError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut tmp = tempfile::Builder::new()
        .prefix(".fusiondepth.lock.tmp-")
        .tempfile_in(dir)
        .map_err(|e| KittiError::io(dir, e))?;
    tmp.write_all(text.as_bytes())
        .and_then(|()| tmp.as_file().sync_all())
        .map_err(|e| KittiError::io(tmp.path(), e))?;
    match std::fs::hard_link(tmp.path(), path) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(KittiError::io(path, e)),
    }
}

/// Moves the stale lock `path` (whose text was `stale`) out of the way. If another process
/// replaced it in between, its lock is put back and left alone.
fn take_over_stale(path: &Path, stale: &str) -> Result<(), KittiError> {
    let aside = path.with_extension(format!("stale-{}", std::process::id()));
    match std::fs::rename(path, &aside) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(KittiError::io(path, e)),
    }
    let moved = std::fs::read_to_string(&aside).unwrap_or_default();
    if moved != stale {
        let _ = std::fs::hard_link(&aside, path);
    }
    std::fs::remove_file(&aside).map_err(|e| KittiError::io(&aside, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_naming_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let lock = FolderLock::acquire(&out).unwrap();
        assert!(lock.path().is_file());
        let err = FolderLock::acquire(&out).unwrap_err().to_string();
        let pid = std::process::id().to_string();
        assert!(err.contains("run") && err.contains(&pid), "{err}");
        drop(lock);
        assert!(!out.join(LOCK_FILE).exists());
        FolderLock::acquire(&out).unwrap();
    }

    #[test]
    fn a_lock_whose_process_is_gone_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        // A PID that existed and has exited: a child we waited for.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let stale = LockHolder {
            pid: dead,
            host: host_name(),
            started_unix_s: 0,
            command: "fusiondepth train".into(),
        };
        std::fs::write(dir.path().join(LOCK_FILE), stale.to_text()).unwrap();
        let lock = FolderLock::acquire(dir.path()).unwrap();
        let now = std::fs::read_to_string(lock.path()).unwrap();
        assert_eq!(
            LockHolder::parse(&now).unwrap().pid,
            std::process::id(),
            "{now}"
        );
    }

    #[test]
    fn a_lock_from_another_host_is_never_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let other = LockHolder {
            pid: 1,
            host: "some-other-host".into(),
            started_unix_s: 0,
            command: "fusiondepth gdc".into(),
        };
        std::fs::write(dir.path().join(LOCK_FILE), other.to_text()).unwrap();
        let err = FolderLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(err.contains("some-other-host"), "{err}");
        let junk = tempfile::tempdir().unwrap();
        std::fs::write(junk.path().join(LOCK_FILE), "garbage").unwrap();
        let err = FolderLock::acquire(junk.path()).unwrap_err().to_string();
        assert!(err.contains("unreadable lock file"), "{err}");
    }
}
