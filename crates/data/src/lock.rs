//! One writer per output: an advisory lock file held for the life of the
//! process that writes a dataset (or, through `equirl-agents`, a run or a
//! sweep root).
//!
//! The lock is the operating system's (`flock` on Unix, `LockFileEx` on
//! Windows, through `std::fs::File::try_lock`), so it is released when the
//! holder exits however it exits — a kill -9 never leaves a stale lock. The
//! file itself stays behind holding the last holder's PID, which is what the
//! error of a second writer names; the next holder overwrites it.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::{DataError, Result};

/// A held lock; released on drop (or when the process dies).
#[derive(Debug)]
pub struct FileLock {
    /// Kept open: closing the file releases the lock.
    _file: File,
    path: PathBuf,
}

impl FileLock {
    /// Locks the lock file `path` (created if absent) for this process, or
    /// fails at once with [`DataError::Locked`] naming `subject` (what the
    /// lock guards) and the holder's PID.
    pub fn try_acquire(path: &Path, subject: &Path) -> Result<Self> {
        Self::acquire(path, subject, false)
    }

    /// Locks the lock file `path`, waiting for the holder to finish.
    pub fn wait(path: &Path, subject: &Path) -> Result<Self> {
        Self::acquire(path, subject, true)
    }

    fn acquire(path: &Path, subject: &Path, wait: bool) -> Result<Self> {
        let mut file = open(path)?;
        if wait {
            file.lock()
                .map_err(|e| DataError::io("cannot lock", path, e))?;
        } else {
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    return Err(DataError::Locked {
                        path: subject.to_path_buf(),
                        holder: holder_of(&mut file),
                    });
                }
                Err(TryLockError::Error(e)) => return Err(DataError::io("cannot lock", path, e)),
            }
        }
        let pid = std::process::id();
        let write = |file: &mut File| -> std::io::Result<()> {
            file.set_len(0)?;
            file.seek(SeekFrom::Start(0))?;
            writeln!(file, "{pid}")?;
            file.sync_data()
        };
        write(&mut file).map_err(|e| DataError::io("cannot write", path, e))?;
        Ok(Self {
            _file: file,
            path: path.to_path_buf(),
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether some process (this one included, through another handle)
    /// holds the lock file `path` now; `false` when there is no such file.
    pub fn is_held(path: &Path) -> bool {
        let Ok(file) = OpenOptions::new().read(true).write(true).open(path) else {
            return false;
        };
        match file.try_lock() {
            // Released again when `file` closes.
            Ok(()) => false,
            Err(TryLockError::WouldBlock) => true,
            Err(TryLockError::Error(_)) => false,
        }
    }
}

fn open(path: &Path) -> Result<File> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| DataError::io("cannot open", path, e))
}

/// "process 1234" from a held lock file, or a note that it is unknown.
fn holder_of(file: &mut File) -> String {
    let mut text = String::new();
    // Best effort: the holder may be writing its PID right now.
    let _ = file.read_to_string(&mut text);
    holder_text(&text)
}

/// "process 1234" from a lock file's text.
fn holder_text(text: &str) -> String {
    match text.trim().parse::<u32>() {
        Ok(pid) => format!("process {pid}"),
        Err(_) => "another process (its PID was not yet written)".into(),
    }
}

/// The lock file guarding the dataset directory `out`: a hidden sibling
/// `.NAME.lock`, since `out` itself only appears when the dataset is whole.
pub fn dataset_lock_path(out: &Path) -> Result<PathBuf> {
    let name = out
        .file_name()
        .ok_or_else(|| DataError::invalid(out, "a dataset path must end in a directory name"))?;
    let mut lock = std::ffi::OsString::from(".");
    lock.push(name);
    lock.push(".lock");
    Ok(out.with_file_name(lock))
}

/// Locks the dataset output `out` for a collection (its parent directory is
/// created), failing at once — or with `wait`, waiting — if another process
/// collects into it. Then removes the staging folders (`NAME.tmp-PID-…`)
/// that collections killed before their rename left next to it, and
/// returns their paths.
pub fn lock_dataset_output(out: &Path, wait: bool) -> Result<(FileLock, Vec<PathBuf>)> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| DataError::io("cannot create directory", parent, e))?;
    }
    let path = dataset_lock_path(out)?;
    let lock = if wait {
        FileLock::wait(&path, out)?
    } else {
        FileLock::try_acquire(&path, out)?
    };
    let removed = remove_dead_staging(out)?;
    Ok((lock, removed))
}

/// Removes `NAME.tmp-PID-NANOS` siblings of `out` whose PID is no longer a
/// running process (Linux: no `/proc/PID`; elsewhere none are removed).
/// `NAME.old-…` siblings are left alone: one may hold the only copy of a
/// dataset whose replacement was interrupted.
fn remove_dead_staging(out: &Path) -> Result<Vec<PathBuf>> {
    let (Some(parent), Some(name)) = (out.parent(), out.file_name().and_then(|n| n.to_str()))
    else {
        return Ok(Vec::new());
    };
    let parent = if parent.as_os_str().is_empty() {
        Path::new(".")
    } else {
        parent
    };
    let prefix = format!("{name}.tmp-");
    let entries = match std::fs::read_dir(parent) {
        Ok(entries) => entries,
        Err(_) => return Ok(Vec::new()),
    };
    let mut removed = Vec::new();
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(pid) = file_name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if process_is_dead(pid) {
            let path = entry.path();
            std::fs::remove_dir_all(&path)
                .map_err(|e| DataError::io("cannot remove the stale staging folder", &path, e))?;
            removed.push(path);
        }
    }
    removed.sort();
    Ok(removed)
}

/// Whether no process `pid` runs now, where that can be told.
fn process_is_dead(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        pid != std::process::id() && !Path::new("/proc").join(pid.to_string()).exists()
    } else {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("equirl-dlock-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A second lock fails naming the subject and this process's PID;
    /// dropping the first releases it.
    #[test]
    fn a_held_lock_refuses_a_second_holder_until_released() {
        let dir = scratch("second");
        let path = dir.join("x.lock");
        let first = FileLock::try_acquire(&path, &dir.join("x")).unwrap();
        assert!(FileLock::is_held(&path));
        assert_eq!(first.path(), path.as_path());
        let e = FileLock::try_acquire(&path, &dir.join("x"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&std::process::id().to_string()) && e.contains("x"),
            "{e}"
        );
        drop(first);
        assert!(!FileLock::is_held(&path));
        assert!(!FileLock::is_held(&dir.join("absent.lock")));
        drop(FileLock::wait(&path, &dir).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_holder_is_named_from_the_lock_file() {
        assert_eq!(holder_text("123\n"), "process 123");
        assert!(holder_text("").contains("not yet written"));
    }

    /// Staging folders of dead processes go; those of live ones (this one),
    /// `.old` folders and unrelated names stay.
    #[test]
    fn locking_an_output_removes_only_dead_staging_folders() {
        let dir = scratch("staging");
        let out = dir.join("ds");
        // 4194305 is above Linux's largest PID (2^22), so never a live process.
        let dead = dir.join("ds.tmp-4194305-123");
        let live = dir.join(format!("ds.tmp-{}-5", std::process::id()));
        let old = dir.join("ds.old-4194305-9");
        let other = dir.join("ds2.tmp-4194305-1");
        for d in [&dead, &live, &old, &other] {
            std::fs::create_dir_all(d.join("data")).unwrap();
        }
        let (lock, removed) = lock_dataset_output(&out, false).unwrap();
        if cfg!(target_os = "linux") {
            assert_eq!(removed, vec![dead.clone()]);
            assert!(!dead.exists());
        }
        assert!(live.exists() && old.exists() && other.exists());
        let e = lock_dataset_output(&out, false).unwrap_err().to_string();
        assert!(e.contains("ds"), "{e}");
        drop(lock);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
