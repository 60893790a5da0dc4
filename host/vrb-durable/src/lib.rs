//! Files that survive a crash or a kill.
//!
//! [`write_atomic`] replaces a file so that a reader, or the next run after
//! a power cut, sees the old content or the new, never half of it: a
//! temporary file in the same folder, `fsync`, rename, `fsync` of the
//! folder (the rename itself is only durable once the folder is synced).
//! [`append_line`] adds one synced line to a log; [`complete_lines`] reads
//! such a log and drops a last line that a kill cut short.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// A file that could not be read or written, or whose content is not what
/// its format says; each names the file. The crates that read and write
/// files wrap it in their own error.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum FileError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    /// The file's content is malformed.
    #[error("{path}: {what}")]
    Format {
        path: PathBuf,
        /// What is wrong, with the entry or field.
        what: String,
    },
}

impl FileError {
    /// `path` could not be read or written.
    pub fn io(path: &Path, source: io::Error) -> Self {
        FileError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// `path`'s content is malformed: `what`.
    pub fn format(path: &Path, what: impl Into<String>) -> Self {
        FileError::Format {
            path: path.to_path_buf(),
            what: what.into(),
        }
    }
}

fn parent(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Makes a folder's entries (creations, renames, removals) durable. A no-op
/// where folders cannot be opened as files (Windows).
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Writes `bytes` to `path` through a temporary file in the same folder
/// (created if missing): the old file survives any failure.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = parent(path);
    std::fs::create_dir_all(dir)?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path)?;
    sync_dir(dir)
}

/// Replaces folder `dest` by the complete folder `staged` (same parent):
/// every file in `staged` and the folder itself are synced first, the old
/// `dest` is kept as `backup` until the new one is in place, and the parent
/// is synced after each rename. A kill at any point leaves `dest` or
/// `backup` complete (see [`pick_complete`]).
pub fn replace_dir(staged: &Path, dest: &Path, backup: &Path) -> io::Result<()> {
    for e in std::fs::read_dir(staged)? {
        let p = e?.path();
        if p.is_file() {
            File::open(&p)?.sync_all()?;
        }
    }
    sync_dir(staged)?;
    let dir = parent(dest);
    // Without `dest`, a `backup` is the only complete copy: keep it until
    // `staged` is in place.
    if dest.exists() {
        if backup.exists() {
            std::fs::remove_dir_all(backup)?;
        }
        std::fs::rename(dest, backup)?;
        sync_dir(dir)?;
    }
    std::fs::rename(staged, dest)?;
    sync_dir(dir)?;
    std::fs::remove_dir_all(backup).or_else(|e| match e.kind() {
        io::ErrorKind::NotFound => Ok(()),
        _ => Err(e),
    })
}

/// The folder [`replace_dir`] left complete: `dest`, or `backup` when a kill
/// came between its two renames (no `dest` then); `None` when neither exists.
pub fn pick_complete<'a>(dest: &'a Path, backup: &'a Path) -> Option<&'a Path> {
    if dest.is_dir() {
        Some(dest)
    } else if backup.is_dir() {
        Some(backup)
    } else {
        None
    }
}

/// Appends `line` and a newline to `path` (created if missing) and syncs
/// it. A last line that an earlier kill cut short is cut off first (see
/// [`cut_torn_tail`]), so every line in the file stays whole.
pub fn append_line(path: &Path, line: &str) -> io::Result<()> {
    let mut f = OpenOptions::new()
        .create(true)
        .read(true)
        .append(true)
        .open(path)?;
    let len = f.metadata()?.len();
    if len > 0 && !ends_with_newline(&mut f, len)? {
        drop(f);
        cut_torn_tail(path)?;
        f = OpenOptions::new().append(true).open(path)?;
    }
    let mut out = String::with_capacity(line.len() + 1);
    out.push_str(line);
    out.push('\n');
    f.write_all(out.as_bytes())?;
    f.sync_data()
}

/// Cuts a log back to its last newline (a line a kill cut short) and syncs
/// it; returns whether anything was cut. A missing file is not an error.
pub fn cut_torn_tail(path: &Path) -> io::Result<bool> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(e),
    };
    let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    if complete == bytes.len() {
        return Ok(false);
    }
    let f = OpenOptions::new().write(true).open(path)?;
    f.set_len(complete as u64)?;
    f.sync_all()?;
    Ok(true)
}

fn ends_with_newline(f: &mut File, len: u64) -> io::Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    f.seek(SeekFrom::Start(len - 1))?;
    let mut b = [0u8; 1];
    f.read_exact(&mut b)?;
    Ok(b[0] == b'\n')
}

/// The lines of a log written by [`append_line`], without a last line that
/// has no newline (a write a kill cut short); empty lines are skipped.
/// Returns the lines with their 1-based numbers, and whether a torn line
/// was dropped.
pub fn complete_lines(text: &str) -> (Vec<(usize, &str)>, bool) {
    let torn = !text.is_empty() && !text.ends_with('\n');
    let mut lines: Vec<(usize, &str)> = text.lines().enumerate().map(|(i, l)| (i + 1, l)).collect();
    if torn {
        lines.pop();
    }
    lines.retain(|(_, l)| !l.trim().is_empty());
    (lines, torn)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_and_leaves_no_temporary_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("sub/a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["a.json"]);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a");
        write_atomic(&p, b"old").unwrap();
        // A folder where the file should go: the rename fails.
        let blocked = d.path().join("b");
        std::fs::create_dir_all(blocked.join("x")).unwrap();
        assert!(write_atomic(&blocked, b"new").is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(blocked.join("x").is_dir());
    }

    #[test]
    fn replace_dir_swaps_and_a_kill_between_renames_leaves_the_backup() {
        let d = tempfile::tempdir().unwrap();
        let (staged, dest, backup) = (d.path().join("s"), d.path().join("c"), d.path().join("o"));
        for (dir, v) in [(&dest, "1"), (&staged, "2")] {
            std::fs::create_dir_all(dir).unwrap();
            std::fs::write(dir.join("f"), v).unwrap();
        }
        replace_dir(&staged, &dest, &backup).unwrap();
        assert_eq!(std::fs::read_to_string(dest.join("f")).unwrap(), "2");
        assert!(!backup.exists() && !staged.exists());
        // What a kill after the first rename leaves: only the backup.
        std::fs::rename(&dest, &backup).unwrap();
        assert_eq!(pick_complete(&dest, &backup), Some(backup.as_path()));
        // The next save replaces it without losing it first.
        std::fs::create_dir_all(&staged).unwrap();
        std::fs::write(staged.join("f"), "3").unwrap();
        replace_dir(&staged, &dest, &backup).unwrap();
        assert_eq!(std::fs::read_to_string(dest.join("f")).unwrap(), "3");
        assert!(!backup.exists());
        assert_eq!(pick_complete(&backup, &staged), None);
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_the_next_append_stays_whole() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("m.jsonl");
        append_line(&p, "{\"a\":1}").unwrap();
        // A kill in the middle of the second line.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&p)
            .unwrap()
            .write_all(b"{\"a\":")
            .unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let (lines, torn) = complete_lines(&text);
        assert!(torn);
        assert_eq!(lines, [(1, "{\"a\":1}")]);
        append_line(&p, "{\"a\":3}").unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(
            text, "{\"a\":1}\n{\"a\":3}\n",
            "the torn line is cut, not kept"
        );
        assert!(!cut_torn_tail(&p).unwrap());
        assert!(!cut_torn_tail(&d.path().join("missing")).unwrap());
    }
}
