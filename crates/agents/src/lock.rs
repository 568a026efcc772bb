//! One writer per directory: an advisory lock file held for the life of the
//! process that writes a run (or a sweep root).
//!
//! The lock is the operating system's (`flock` on Unix, `LockFileEx` on
//! Windows, through `std::fs::File::try_lock`), so it is released when the
//! holder exits however it exits — a kill -9 never leaves a stale lock. The
//! file itself stays behind holding the last holder's PID, which is what the
//! error of a second writer names; the next holder overwrites it.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::AgentError;
use crate::run::RunError;

/// The lock file inside a locked directory.
pub const LOCK_FILE: &str = ".equirl.lock";

/// A held lock on a directory; released on drop (or when the process dies).
#[derive(Debug)]
pub struct DirLock {
    /// Kept open: closing the file releases the lock.
    _file: File,
    dir: PathBuf,
}

impl DirLock {
    /// Locks `dir` (created if absent) for this process, or fails at once
    /// with [`RunError::Locked`] naming the holder's PID when another
    /// process (or another handle in this one) holds it.
    pub fn acquire(dir: &Path) -> Result<Self, RunError> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::io("create", dir, e))?;
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| AgentError::io("open", &path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                // Best effort: the holder may be writing its PID right now.
                let _ = file.read_to_string(&mut holder);
                return Err(RunError::Locked {
                    path: dir.to_path_buf(),
                    holder: holder_text(&holder),
                });
            }
            Err(TryLockError::Error(e)) => return Err(AgentError::io("lock", &path, e).into()),
        }
        let pid = std::process::id();
        let write = |file: &mut File| -> std::io::Result<()> {
            file.set_len(0)?;
            file.seek(SeekFrom::Start(0))?;
            writeln!(file, "{pid}")?;
            file.sync_data()
        };
        write(&mut file).map_err(|e| AgentError::io("write", &path, e))?;
        Ok(Self {
            _file: file,
            dir: dir.to_path_buf(),
        })
    }

    /// The locked directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// "process 1234" from the lock file's text, or a note that it is unknown.
fn holder_text(text: &str) -> String {
    match text.trim().parse::<u32>() {
        Ok(pid) => format!("process {pid}"),
        Err(_) => "another process (its PID was not yet written)".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("equirl-lock-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// A second lock on a held directory fails naming this process's PID;
    /// dropping the first releases it; the directory is created if absent.
    #[test]
    fn a_held_directory_refuses_a_second_writer_until_released() {
        let dir = scratch("second");
        let first = DirLock::acquire(&dir).unwrap();
        assert!(dir.join(LOCK_FILE).is_file());
        assert_eq!(first.dir(), dir.as_path());
        let e = DirLock::acquire(&dir).unwrap_err().to_string();
        let pid = std::process::id().to_string();
        assert!(
            e.contains(&pid) && e.contains(&dir.display().to_string()),
            "{e}"
        );
        drop(first);
        let again = DirLock::acquire(&dir).unwrap();
        drop(again);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_holder_is_named_from_the_lock_file() {
        assert_eq!(holder_text("123\n"), "process 123");
        assert!(holder_text("").contains("not yet written"));
    }
}
