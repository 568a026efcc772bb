//! File checksums: XXH3-64 and the length of every file a dataset or a
//! checkpoint is made of, recorded when it is written and checked when it is
//! read, so a flipped byte or a file copied over another is an error rather
//! than silently different data.
//!
//! XXH3 is not cryptographic — it guards against accidents (bit rot, a bad
//! copy, a truncated transfer), not against tampering — and hashes at memory
//! speed, so verification costs nothing next to decoding. Python's `xxhash`
//! package gives the same digests (`xxhash.xxh3_64_hexdigest`).

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};

/// What is recorded of one file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    /// Length in bytes.
    pub bytes: u64,
    /// XXH3-64 of the content, 16 lowercase hex digits.
    pub xxh3: String,
}

impl FileDigest {
    /// The digest of `content`.
    pub fn of(content: &[u8]) -> Self {
        Self {
            bytes: content.len() as u64,
            xxh3: format!("{:016x}", xxhash_rust::xxh3::xxh3_64(content)),
        }
    }

    /// Reads `path` and returns its digest.
    pub fn of_file(path: &Path) -> Result<Self> {
        let content = std::fs::read(path).map_err(|e| DataError::io("cannot read", path, e))?;
        Ok(Self::of(&content))
    }

    /// Why `content` (read from `path`) is not the file this digest records.
    ///
    /// # Errors
    /// [`DataError::Invalid`] naming the file, what was found and how to read
    /// it anyway.
    pub fn check(&self, path: &Path, content: &[u8]) -> Result<()> {
        let found = Self::of(content);
        if found == *self {
            return Ok(());
        }
        Err(DataError::invalid(path, self.mismatch(&found)))
    }

    /// The sentence for a file whose digest is `found` instead of this.
    pub fn mismatch(&self, found: &FileDigest) -> String {
        if found.bytes != self.bytes {
            format!(
                "checksum mismatch: {} bytes, but {} were written (truncated or replaced since); \
                 --no-verify reads it anyway",
                found.bytes, self.bytes
            )
        } else {
            format!(
                "checksum mismatch: XXH3 {}, but {} was written (the content changed since); \
                 --no-verify reads it anyway",
                found.xxh3, self.xxh3
            )
        }
    }
}

impl fmt::Display for FileDigest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} bytes, xxh3 {}", self.bytes, self.xxh3)
    }
}

/// Digests by path relative to the folder they describe (`/`-separated).
pub type Checksums = BTreeMap<String, FileDigest>;

/// How one recorded file stands, for `equirl data info --verify`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileStatus {
    /// Content and length as written.
    Intact,
    /// Present but different: the sentence says how.
    Changed(String),
    /// Recorded but absent (or unreadable: the reason).
    Missing(String),
}

impl FileStatus {
    /// Whether the file is as written.
    pub fn is_intact(&self) -> bool {
        matches!(self, FileStatus::Intact)
    }
}

impl fmt::Display for FileStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FileStatus::Intact => f.write_str("ok"),
            FileStatus::Changed(why) => write!(f, "CHANGED: {why}"),
            FileStatus::Missing(why) => write!(f, "MISSING: {why}"),
        }
    }
}

/// Checks every file of `checksums` under `root`, in path order.
pub fn verify_files(root: &Path, checksums: &Checksums) -> Vec<(String, FileStatus)> {
    checksums
        .iter()
        .map(|(name, digest)| {
            let path = root.join(name);
            let status = match std::fs::read(&path) {
                Ok(content) => {
                    let found = FileDigest::of(&content);
                    if found == *digest {
                        FileStatus::Intact
                    } else {
                        FileStatus::Changed(digest.mismatch(&found))
                    }
                }
                Err(e) => FileStatus::Missing(e.to_string()),
            };
            (name.clone(), status)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The published XXH3-64 of the empty input, and a flipped byte or a
    /// cut file caught with a sentence saying which.
    #[test]
    fn digests_match_xxh3_and_catch_changes() {
        assert_eq!(FileDigest::of(b"").xxh3, "2d06800538d394c2");
        let d = FileDigest::of(b"hello world");
        assert_eq!(d.bytes, 11);
        let path = Path::new("x.arrow");
        assert!(d.check(path, b"hello world").is_ok());
        let e = d.check(path, b"hello worle").unwrap_err().to_string();
        assert!(
            e.contains("x.arrow") && e.contains("content changed"),
            "{e}"
        );
        let e = d.check(path, b"hello").unwrap_err().to_string();
        assert!(
            e.contains("5 bytes") && e.contains("11 were written"),
            "{e}"
        );
    }

    #[test]
    fn verifying_a_folder_reports_each_file() {
        let dir = std::env::temp_dir().join(format!("equirl-sum-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("a"), b"aaa").unwrap();
        std::fs::write(dir.join("b"), b"bbb").unwrap();
        let mut sums = Checksums::new();
        for name in ["a", "b", "c"] {
            sums.insert(name.into(), FileDigest::of(name.repeat(3).as_bytes()));
        }
        std::fs::write(dir.join("b"), b"bbc").unwrap();
        let report = verify_files(&dir, &sums);
        assert!(report[0].1.is_intact());
        assert!(matches!(report[1].1, FileStatus::Changed(_)));
        assert!(matches!(report[2].1, FileStatus::Missing(_)));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
