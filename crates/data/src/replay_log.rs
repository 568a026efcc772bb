//! An append-only log of every transition pushed into a [`ReplayBuffer`],
//! in order: what lets an online run restore its buffer exactly.
//!
//! A buffer with a capacity evicts its oldest transitions, so its contents
//! depend on the whole push history. Rather than snapshot the buffer at
//! every checkpoint, the online loop appends each pushed transition here; a
//! checkpoint records how many records it covers, and resuming pushes
//! exactly those into a fresh buffer (the same slots and eviction point) and
//! cuts whatever was written after the checkpoint.
//!
//! Layout: the 8-byte magic `EQRLBUF1`, H as u32 LE, then fixed-size
//! records: obs depth and next-obs depth (H² f32 LE each), the action
//! (5 f32), the reward (f32), and one flag byte (bit 0 obs holding, 1 next
//! holding, 2 terminated, 3 truncated, 4 expert): `8·H² + 25` bytes each.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::buffer::ReplayBuffer;
use crate::episode::{ACTION_DIM, Frame, Transition};
use crate::error::{DataError, Result};

const MAGIC: &[u8; 8] = b"EQRLBUF1";
/// Bytes before the first record: the magic and H.
pub const HEADER_LEN: u64 = 12;

/// The log file being appended to.
#[derive(Debug)]
pub struct ReplayLog {
    path: PathBuf,
    writer: BufWriter<File>,
    obs_size: usize,
    records: u64,
}

impl ReplayLog {
    /// Bytes of one record of `obs_size` px observations.
    pub fn record_len(obs_size: usize) -> u64 {
        (8 * obs_size * obs_size + 4 * (ACTION_DIM + 1) + 1) as u64
    }

    /// A new, empty log at `path` (replacing a file there).
    ///
    /// # Errors
    /// [`DataError::Io`] if the file cannot be created or written.
    pub fn create(path: &Path, obs_size: usize) -> Result<Self> {
        let mut file = File::create(path).map_err(|e| DataError::io("cannot create", path, e))?;
        let mut header = MAGIC.to_vec();
        header.extend_from_slice(&(obs_size as u32).to_le_bytes());
        file.write_all(&header)
            .map_err(|e| DataError::io("cannot write", path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            obs_size,
            records: 0,
        })
    }

    /// Reopens the log at `path` at its first `records` records, pushing
    /// them into `buffer` in order, and cuts what follows.
    ///
    /// # Errors
    /// [`DataError::Invalid`] if the file is shorter than `records` records,
    /// is not a log of `buffer`'s observation size, or holds a record the
    /// buffer refuses; [`DataError::Io`] if it cannot be read or cut.
    pub fn resume(path: &Path, records: u64, buffer: &mut ReplayBuffer) -> Result<Self> {
        let obs_size = buffer.obs_size();
        let file = File::open(path).map_err(|e| DataError::io("cannot open", path, e))?;
        let len = file
            .metadata()
            .map_err(|e| DataError::io("cannot inspect", path, e))?
            .len();
        let rec = Self::record_len(obs_size);
        let needed = HEADER_LEN + records * rec;
        if len < needed {
            return Err(DataError::invalid(
                path,
                format!(
                    "{len} bytes, fewer than the {needed} of the {records} records the \
                     checkpoint covers"
                ),
            ));
        }
        let mut reader = BufReader::new(file);
        let mut header = [0u8; HEADER_LEN as usize];
        reader
            .read_exact(&mut header)
            .map_err(|e| DataError::io("cannot read", path, e))?;
        let h = u32::from_le_bytes([header[8], header[9], header[10], header[11]]) as usize;
        if &header[..8] != MAGIC || h != obs_size {
            return Err(DataError::invalid(
                path,
                format!(
                    "not a buffer log of {obs_size} px observations (header {:?}, H {h})",
                    &header[..8]
                ),
            ));
        }
        let hh = obs_size * obs_size;
        let mut bytes = vec![0u8; rec as usize];
        let floats = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        for i in 0..records {
            reader
                .read_exact(&mut bytes)
                .map_err(|e| DataError::io("cannot read", path, e))?;
            let depth = floats(&bytes[..4 * hh]);
            let next_depth = floats(&bytes[4 * hh..8 * hh]);
            let tail = floats(&bytes[8 * hh..8 * hh + 4 * (ACTION_DIM + 1)]);
            let flags = bytes[rec as usize - 1];
            let bit = |k: u8| flags & (1 << k) != 0;
            let mut action = [0.0; ACTION_DIM];
            action.copy_from_slice(&tail[..ACTION_DIM]);
            let t = Transition {
                obs: Frame {
                    depth: &depth,
                    holding: bit(0),
                },
                action,
                reward: tail[ACTION_DIM],
                next_obs: Frame {
                    depth: &next_depth,
                    holding: bit(1),
                },
                terminated: bit(2),
                truncated: bit(3),
            };
            buffer
                .push(&t, bit(4))
                .map_err(|e| DataError::invalid(path, format!("record {i}: {e}")))?;
        }
        drop(reader);
        let mut file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| DataError::io("cannot open for writing", path, e))?;
        file.set_len(needed)
            .and_then(|()| file.seek(SeekFrom::End(0)).map(|_| ()))
            .map_err(|e| DataError::io("cannot cut", path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            obs_size,
            records,
        })
    }

    /// Records written (or restored) so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Appends one transition (buffered; [`ReplayLog::sync`] makes it durable).
    ///
    /// # Errors
    /// [`DataError::Usage`] for observations of another size than the log's;
    /// [`DataError::Io`] if writing fails.
    pub fn append(&mut self, t: &Transition<'_>, expert: bool) -> Result<()> {
        let hh = self.obs_size * self.obs_size;
        if t.obs.depth.len() != hh || t.next_obs.depth.len() != hh {
            return Err(DataError::Usage(format!(
                "a transition of {} / {} depth values for a log of {} px observations",
                t.obs.depth.len(),
                t.next_obs.depth.len(),
                self.obs_size
            )));
        }
        let mut bytes = Vec::with_capacity(Self::record_len(self.obs_size) as usize);
        for v in t.obs.depth.iter().chain(t.next_obs.depth) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        for v in t.action.iter().chain(std::iter::once(&t.reward)) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let flags = [
            t.obs.holding,
            t.next_obs.holding,
            t.terminated,
            t.truncated,
            expert,
        ]
        .iter()
        .enumerate()
        .fold(0u8, |acc, (k, &b)| acc | (u8::from(b) << k));
        bytes.push(flags);
        self.writer
            .write_all(&bytes)
            .map_err(|e| DataError::io("cannot append to", &self.path, e))?;
        self.records += 1;
        Ok(())
    }

    /// Makes every record so far durable (before a checkpoint refers to them).
    ///
    /// # Errors
    /// [`DataError::Io`] if flushing or syncing fails.
    pub fn sync(&mut self) -> Result<()> {
        self.writer
            .flush()
            .and_then(|()| self.writer.get_ref().sync_data())
            .map_err(|e| DataError::io("cannot flush", &self.path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::random_dataset;
    use equirl_sim::TaskKind;

    fn temp_path(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("equirl-replay-log-{tag}-{}", std::process::id()))
    }

    #[test]
    fn resuming_restores_the_buffer_and_cuts_later_records() {
        let ds = random_dataset(5, TaskKind::BlockStacking, 4, 3);
        let source = ReplayBuffer::from_dataset(&ds, false);
        let path = temp_path("resume");
        let mut log = ReplayLog::create(&path, 4).unwrap();
        // A capacity below the record count: eviction must come out the same.
        let mut live = ReplayBuffer::with_capacity(4, 5).unwrap();
        for i in 0..source.len() {
            let (t, _) = source.get(i);
            let expert = i % 2 == 0;
            live.push(&t, expert).unwrap();
            log.append(&t, expert).unwrap();
        }
        log.sync().unwrap();
        let covered = log.records() - 2;
        drop(log);

        let mut restored = ReplayBuffer::with_capacity(4, 5).unwrap();
        let log = ReplayLog::resume(&path, covered, &mut restored).unwrap();
        assert_eq!(log.records(), covered);
        let len = std::fs::metadata(&path).unwrap().len();
        assert_eq!(len, HEADER_LEN + covered * ReplayLog::record_len(4));
        let mut expected = ReplayBuffer::with_capacity(4, 5).unwrap();
        for i in 0..covered as usize {
            expected.push(&source.get(i).0, i % 2 == 0).unwrap();
        }
        let all: Vec<usize> = (0..expected.len()).collect();
        assert_eq!(
            restored.gather(&all).unwrap(),
            expected.gather(&all).unwrap()
        );
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn a_short_or_foreign_log_is_refused() {
        let path = temp_path("short");
        let mut log = ReplayLog::create(&path, 4).unwrap();
        log.sync().unwrap();
        drop(log);
        let mut buffer = ReplayBuffer::new(4);
        let err = ReplayLog::resume(&path, 1, &mut buffer)
            .unwrap_err()
            .to_string();
        assert!(err.contains("fewer than"), "{err}");
        let mut other = ReplayBuffer::new(8);
        let err = ReplayLog::resume(&path, 0, &mut other)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a buffer log of 8 px"), "{err}");
        std::fs::remove_file(&path).ok();
    }
}
