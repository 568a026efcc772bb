//! One writer per directory: a run (or a sweep root) is locked by the
//! process that writes it, with [`equirl_data::lock::FileLock`] on the lock
//! file [`LOCK_FILE`] inside it — released by the OS however the holder
//! exits, so a kill -9 never leaves a stale lock.

use std::path::{Path, PathBuf};

use equirl_data::DataError;
use equirl_data::lock::FileLock;

use crate::error::AgentError;
use crate::run::RunError;

/// The lock file inside a locked directory.
pub const LOCK_FILE: &str = ".equirl.lock";

/// A held lock on a directory; released on drop (or when the process dies).
#[derive(Debug)]
pub struct DirLock {
    /// Dropped last: the directory is removed (if asked) while still held.
    _file: FileLock,
    dir: PathBuf,
    /// Whether [`DirLock::acquire`] created the directory.
    created: bool,
    /// Remove the directory on drop (see [`DirLock::discard_on_drop`]).
    discard: bool,
}

impl DirLock {
    /// Locks `dir` (created if absent) for this process, or fails at once
    /// with [`RunError::Locked`] naming the holder's PID when another
    /// process (or another handle in this one) holds it.
    pub fn acquire(dir: &Path) -> Result<Self, RunError> {
        if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| AgentError::io("create", parent, e))?;
        }
        // Exactly one of several racing processes sees `created`.
        let created = match std::fs::create_dir(dir) {
            Ok(()) => true,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && dir.is_dir() => false,
            Err(e) => return Err(AgentError::io("create", dir, e).into()),
        };
        let file = FileLock::try_acquire(&dir.join(LOCK_FILE), dir).map_err(|e| match e {
            DataError::Locked { path, holder } => RunError::Locked { path, holder },
            DataError::Io { path, source, .. } => AgentError::io("lock", path, source).into(),
            other => RunError::Usage(other.to_string()),
        })?;
        Ok(Self {
            _file: file,
            dir: dir.to_path_buf(),
            created,
            discard: false,
        })
    }

    /// Whether a process holds the lock of `dir` now.
    pub fn is_held(dir: &Path) -> bool {
        FileLock::is_held(&dir.join(LOCK_FILE))
    }

    /// The locked directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether this lock created the directory (it did not exist before).
    pub fn created(&self) -> bool {
        self.created
    }

    /// With `on`, the directory is removed when the lock is dropped — still
    /// held, so no other writer can be in it. A start arms this when it
    /// created the directory and disarms it once the run is set up, so a
    /// start that fails half-way leaves nothing behind that would refuse the
    /// corrected command.
    pub fn discard_on_drop(&mut self, on: bool) {
        self.discard = on;
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        if self.discard {
            // Best effort: the error that caused the drop is what gets reported.
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        crate::testutil::absent_temp_dir(&format!("lock-{name}"))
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

    /// An armed lock removes the directory it created; a disarmed one, or
    /// one on a directory that existed, leaves it.
    #[test]
    fn a_discarded_lock_removes_only_a_directory_it_created() {
        let dir = scratch("discard");
        let mut lock = DirLock::acquire(&dir).unwrap();
        assert!(lock.created());
        std::fs::write(dir.join("config.json"), "{}").unwrap();
        lock.discard_on_drop(lock.created());
        drop(lock);
        assert!(!dir.exists());

        let mut lock = DirLock::acquire(&dir).unwrap();
        lock.discard_on_drop(false);
        drop(lock);
        let again = DirLock::acquire(&dir).unwrap();
        assert!(!again.created());
        drop(again);
        assert!(dir.is_dir());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
