//! The camera's decoded frames in a file on /dev/shm, so that they outlive the camera process:
//! a restarted camera seeks into it instead of decoding or rendering again (issue 24).
//!
//! Why: a restarted camera re-rendered synthetic:warehouse-drive from frame 101 at SCHED_FIFO
//! (it must keep 30 Hz), which took core 1 from local mapping; no keyframe was inserted after
//! the restart and the run lost its map (47 % tracked, 94.6 ms pose gap, one run here).
//!
//! A ring of slots, frame `i` in slot `i % slots`. Each slot starts with a marker (`i + 1`,
//! written after the frame and cleared before it is overwritten), so a reader takes only a
//! frame that was written whole; anything else (a slot overwritten by a later frame, a write
//! cut short by the kill, a missing file) is `None`, and the caller reads the frame again.
//! Only a restarted camera reads, after the writer died: writer and readers never overlap.

use std::fs::{File, OpenOptions};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use dataset::Frame;
use image::GrayImage;

use crate::RuntimeError;

const MAGIC: &[u8; 8] = b"ES2FRMC1";
/// magic, width, height, slots.
const HEADER_BYTES: u64 = 8 + 4 + 4 + 8;
/// marker, timestamp.
const SLOT_HEADER_BYTES: u64 = 8 + 8;

#[derive(Debug)]
pub struct FrameCache {
    file: File,
    path: PathBuf,
    width: u32,
    height: u32,
    slots: u64,
}

impl FrameCache {
    /// A new, empty cache of `slots` frames of `width`×`height` at `path` (replacing any).
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        slots: usize,
    ) -> Result<Self, RuntimeError> {
        let io = |source| RuntimeError::Io {
            path: path.to_path_buf(),
            source,
        };
        let slots = slots.max(1) as u64;
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .map_err(io)?;
        let cache = Self {
            file,
            path: path.to_path_buf(),
            width,
            height,
            slots,
        };
        // Sparse on tmpfs: pages are taken only as frames are written.
        cache
            .file
            .set_len(HEADER_BYTES + slots * cache.slot_bytes())
            .map_err(io)?;
        let mut header = Vec::with_capacity(HEADER_BYTES as usize);
        header.extend_from_slice(MAGIC);
        header.extend_from_slice(&width.to_le_bytes());
        header.extend_from_slice(&height.to_le_bytes());
        header.extend_from_slice(&slots.to_le_bytes());
        cache.file.write_all_at(&header, 0).map_err(io)?;
        Ok(cache)
    }

    /// The cache at `path` if it holds frames of `width`×`height`; why not otherwise.
    pub fn open(path: &Path, width: u32, height: u32) -> Result<Self, String> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let mut header = [0u8; HEADER_BYTES as usize];
        file.read_exact_at(&mut header, 0)
            .map_err(|e| format!("{}: header: {e}", path.display()))?;
        if &header[..8] != MAGIC {
            return Err(format!("{}: not a frame cache", path.display()));
        }
        let word = |at: usize| {
            u32::from_le_bytes([header[at], header[at + 1], header[at + 2], header[at + 3]])
        };
        let (w, h) = (word(8), word(12));
        let mut slots = [0u8; 8];
        slots.copy_from_slice(&header[16..24]);
        let slots = u64::from_le_bytes(slots);
        if (w, h) != (width, height) || slots == 0 {
            return Err(format!(
                "{}: frames of {w}x{h} in {slots} slots, the sequence's are {width}x{height}",
                path.display()
            ));
        }
        let cache = Self {
            file,
            path: path.to_path_buf(),
            width,
            height,
            slots,
        };
        let len = file_len(&cache.file).map_err(|e| format!("{}: {e}", path.display()))?;
        if len < HEADER_BYTES + slots * cache.slot_bytes() {
            return Err(format!("{}: truncated ({len} bytes)", path.display()));
        }
        Ok(cache)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn slots(&self) -> usize {
        self.slots as usize
    }

    fn slot_bytes(&self) -> u64 {
        SLOT_HEADER_BYTES + u64::from(self.width) * u64::from(self.height)
    }

    fn slot_offset(&self, index: usize) -> u64 {
        HEADER_BYTES + (index as u64 % self.slots) * self.slot_bytes()
    }

    /// Stores `frame` in its slot (a frame of another size is not stored).
    pub fn put(&self, frame: &Frame) -> Result<(), RuntimeError> {
        if frame.image.dimensions() != (self.width, self.height) {
            return Ok(());
        }
        let io = |source| RuntimeError::Io {
            path: self.path.clone(),
            source,
        };
        let at = self.slot_offset(frame.index);
        self.file
            .write_all_at(&0u64.to_le_bytes(), at)
            .map_err(io)?;
        self.file
            .write_all_at(&frame.timestamp.to_le_bytes(), at + 8)
            .map_err(io)?;
        self.file
            .write_all_at(frame.image.as_raw(), at + SLOT_HEADER_BYTES)
            .map_err(io)?;
        let marker = frame.index as u64 + 1;
        self.file
            .write_all_at(&marker.to_le_bytes(), at)
            .map_err(io)
    }

    /// Whether frame `index`'s slot holds it whole (without reading it).
    pub fn holds(&self, index: usize) -> bool {
        let mut marker = [0u8; 8];
        self.file
            .read_exact_at(&mut marker, self.slot_offset(index))
            .is_ok()
            && u64::from_le_bytes(marker) == index as u64 + 1
    }

    /// Frame `index` if its slot holds it whole.
    pub fn get(&self, index: usize) -> Option<Frame> {
        let at = self.slot_offset(index);
        let mut head = [0u8; SLOT_HEADER_BYTES as usize];
        self.file.read_exact_at(&mut head, at).ok()?;
        let mut word = [0u8; 8];
        word.copy_from_slice(&head[..8]);
        if u64::from_le_bytes(word) != index as u64 + 1 {
            return None;
        }
        word.copy_from_slice(&head[8..]);
        let timestamp = f64::from_le_bytes(word);
        let mut pixels = vec![0u8; self.width as usize * self.height as usize];
        self.file
            .read_exact_at(&mut pixels, at + SLOT_HEADER_BYTES)
            .ok()?;
        let image = GrayImage::from_raw(self.width, self.height, pixels)?;
        Some(Frame {
            index,
            timestamp,
            image,
        })
    }
}

fn file_len(file: &File) -> std::io::Result<u64> {
    Ok(file.metadata()?.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(index: usize, value: u8) -> Frame {
        Frame {
            index,
            timestamp: index as f64 / 30.0,
            image: GrayImage::from_pixel(4, 3, image::Luma([value])),
        }
    }

    #[test]
    fn a_frame_comes_back_whole_and_an_overwritten_one_does_not() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frames");
        let cache = FrameCache::create(&path, 4, 3, 2).unwrap();
        cache.put(&frame(0, 7)).unwrap();
        cache.put(&frame(1, 9)).unwrap();
        let reader = FrameCache::open(&path, 4, 3).unwrap();
        let got = reader.get(1).unwrap();
        assert_eq!(got.index, 1);
        assert_eq!(got.timestamp, 1.0 / 30.0);
        assert_eq!(got.image.as_raw(), frame(1, 9).image.as_raw());
        // Frame 2 takes frame 0's slot.
        cache.put(&frame(2, 11)).unwrap();
        assert!(reader.get(0).is_none());
        assert_eq!(reader.get(2).unwrap().image.get_pixel(0, 0).0, [11]);
        assert!(reader.get(5).is_none(), "never written");
        assert!(reader.holds(2) && !reader.holds(0) && !reader.holds(5));
    }

    #[test]
    fn a_write_cut_short_is_not_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frames");
        let cache = FrameCache::create(&path, 4, 3, 4).unwrap();
        cache.put(&frame(3, 1)).unwrap();
        // What a kill between clearing the marker and the last byte leaves.
        cache
            .file
            .write_all_at(&0u64.to_le_bytes(), cache.slot_offset(3))
            .unwrap();
        assert!(FrameCache::open(&path, 4, 3).unwrap().get(3).is_none());
    }

    #[test]
    fn another_size_or_a_foreign_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frames");
        FrameCache::create(&path, 4, 3, 4).unwrap();
        assert!(
            FrameCache::open(&path, 640, 480)
                .unwrap_err()
                .contains("4x3")
        );
        let other = dir.path().join("other");
        std::fs::write(&other, b"hello, this is not a cache at all").unwrap();
        assert!(
            FrameCache::open(&other, 4, 3)
                .unwrap_err()
                .contains("not a frame cache")
        );
        assert!(FrameCache::open(&dir.path().join("none"), 4, 3).is_err());
    }
}
