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
//! Layout: an 8-byte magic naming the view (`EQRLBUF1` top-down, `EQRLBUFS`
//! side), H as u32 LE, then fixed-size records: the obs image and the
//! next-obs image (f32 LE: top-down the H² depth values; side the 3·H²
//! colour values, R, G, B planes, then the H² depth values), the action
//! (5 f32), the reward (f32), and one flag byte (bit 0 obs holding, 1 next
//! holding, 2 terminated, 3 truncated, 4 expert): `8·H² + 25` bytes each
//! top-down, `32·H² + 25` side.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use equirl_sim::ObsView;

use crate::buffer::ReplayBuffer;
use crate::episode::{ACTION_DIM, Frame, Transition};
use crate::error::{DataError, Result};

/// The magic of a log of `view` frames (top-down logs predate the side view).
fn magic(view: ObsView) -> &'static [u8; 8] {
    match view {
        ObsView::TopDown => b"EQRLBUF1",
        ObsView::Side => b"EQRLBUFS",
    }
}

/// Bytes before the first record: the magic and H.
pub const HEADER_LEN: u64 = 12;

/// f32 values of one stored image (all channels but the holding flag).
fn image_len(view: ObsView, obs_size: usize) -> usize {
    (view.channels() - 1) * obs_size * obs_size
}

/// The frame of a stored image: its first `colour` values are the colour
/// planes (side view), the rest depth.
fn stored_frame(view: ObsView, colour: usize, image: &[f32], holding: bool) -> Frame<'_> {
    let (rgb, depth) = image.split_at(colour);
    Frame {
        depth,
        holding,
        rgb: (view == ObsView::Side).then_some(rgb),
    }
}

/// The log file being appended to.
#[derive(Debug)]
pub struct ReplayLog {
    path: PathBuf,
    writer: BufWriter<File>,
    obs_size: usize,
    view: ObsView,
    records: u64,
}

impl ReplayLog {
    /// Bytes of one record of `obs_size` px top-down observations.
    pub fn record_len(obs_size: usize) -> u64 {
        Self::record_len_of(ObsView::TopDown, obs_size)
    }

    /// Bytes of one record of `obs_size` px observations of `view`.
    pub fn record_len_of(view: ObsView, obs_size: usize) -> u64 {
        (8 * image_len(view, obs_size) + 4 * (ACTION_DIM + 1) + 1) as u64
    }

    /// A new, empty log of top-down frames at `path` (replacing a file there).
    ///
    /// # Errors
    /// [`DataError::Io`] if the file cannot be created or written.
    pub fn create(path: &Path, obs_size: usize) -> Result<Self> {
        Self::create_for(path, ObsView::TopDown, obs_size)
    }

    /// A new, empty log of `view` frames at `path` (replacing a file there).
    ///
    /// # Errors
    /// [`DataError::Io`] if the file cannot be created or written.
    pub fn create_for(path: &Path, view: ObsView, obs_size: usize) -> Result<Self> {
        let mut file = File::create(path).map_err(|e| DataError::io("cannot create", path, e))?;
        let mut header = magic(view).to_vec();
        header.extend_from_slice(&(obs_size as u32).to_le_bytes());
        file.write_all(&header)
            .map_err(|e| DataError::io("cannot write", path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            obs_size,
            view,
            records: 0,
        })
    }

    /// Reopens the log at `path` at its first `records` records, pushing
    /// them into `buffer` in order, and cuts what follows.
    ///
    /// # Errors
    /// [`DataError::Invalid`] if the file is shorter than `records` records,
    /// is not a log of `buffer`'s observation size and view, or holds a
    /// record the buffer refuses; [`DataError::Io`] if it cannot be read or cut.
    pub fn resume(path: &Path, records: u64, buffer: &mut ReplayBuffer) -> Result<Self> {
        let obs_size = buffer.obs_size();
        let view = buffer.view();
        let file = File::open(path).map_err(|e| DataError::io("cannot open", path, e))?;
        let len = file
            .metadata()
            .map_err(|e| DataError::io("cannot inspect", path, e))?
            .len();
        let rec = Self::record_len_of(view, obs_size);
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
        if &header[..8] != magic(view) || h != obs_size {
            let views = ObsView::ALL
                .into_iter()
                .find(|&v| &header[..8] == magic(v))
                .map_or("no view".to_string(), |v| format!("{v} view"));
            return Err(DataError::invalid(
                path,
                format!(
                    "not a buffer log of {obs_size} px observations of the {view} view (header \
                     {:?}: {views}, H {h})",
                    &header[..8]
                ),
            ));
        }
        let image = image_len(view, obs_size);
        let colour = image - obs_size * obs_size;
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
            let obs = floats(&bytes[..4 * image]);
            let next_obs = floats(&bytes[4 * image..8 * image]);
            let tail = floats(&bytes[8 * image..8 * image + 4 * (ACTION_DIM + 1)]);
            let flags = bytes[rec as usize - 1];
            let bit = |k: u8| flags & (1 << k) != 0;
            let mut action = [0.0; ACTION_DIM];
            action.copy_from_slice(&tail[..ACTION_DIM]);
            let t = Transition {
                obs: stored_frame(view, colour, &obs, bit(0)),
                action,
                reward: tail[ACTION_DIM],
                next_obs: stored_frame(view, colour, &next_obs, bit(1)),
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
            view,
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
    /// [`DataError::Usage`] for observations of another size or view than
    /// the log's; [`DataError::Io`] if writing fails.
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
        let colour = image_len(self.view, self.obs_size) - hh;
        let rgb_len = |f: &Frame<'_>| f.rgb.map(<[f32]>::len);
        let expected = (self.view == ObsView::Side).then_some(colour);
        if rgb_len(&t.obs) != expected || rgb_len(&t.next_obs) != expected {
            return Err(DataError::Usage(format!(
                "a transition of {} / {} frames ({:?} / {:?} colour values) for a log of {} \
                 frames ({expected:?})",
                t.obs.view(),
                t.next_obs.view(),
                rgb_len(&t.obs),
                rgb_len(&t.next_obs),
                self.view
            )));
        }
        let mut bytes = Vec::with_capacity(Self::record_len_of(self.view, self.obs_size) as usize);
        for f in [&t.obs, &t.next_obs] {
            for v in f.rgb.unwrap_or_default().iter().chain(f.depth) {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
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
    fn a_side_view_log_restores_colour_too() {
        use crate::testutil::random_dataset_of;
        let ds = random_dataset_of(5, ObsView::Side, TaskKind::BlockStacking, 4, 2);
        let source = ReplayBuffer::from_dataset(&ds, true);
        let path = temp_path("side");
        let mut log = ReplayLog::create_for(&path, ObsView::Side, 4).unwrap();
        for i in 0..source.len() {
            log.append(&source.get(i).0, true).unwrap();
        }
        log.sync().unwrap();
        // A top-down transition does not go into a side-view log.
        let depth = [0.1f32; 16];
        let top = Transition {
            obs: Frame::top_down(&depth, false),
            next_obs: Frame::top_down(&depth, false),
            ..source.get(0).0
        };
        let err = log.append(&top, false).unwrap_err().to_string();
        assert!(err.contains("top-down / top-down frames"), "{err}");
        let records = log.records();
        drop(log);
        let len = std::fs::metadata(&path).unwrap().len();
        assert_eq!(len, HEADER_LEN + records * (32 * 16 + 25));
        let mut restored = ReplayBuffer::for_view(ObsView::Side, 4);
        ReplayLog::resume(&path, records, &mut restored).unwrap();
        assert_eq!(restored, source);
        // Neither view reads the other's log.
        let err = ReplayLog::resume(&path, 0, &mut ReplayBuffer::new(4))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("of the top-down view") && err.contains("side view, H 4"),
            "{err}"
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
