//! The edge's on-disk spool: what a live source's send queue would drop while the
//! link is down or slow (oldest first) goes to disk instead, within a size and an
//! age limit, and is sent after reconnecting, oldest first, marked late. Frames
//! leave it in sequence order with the queue's (the queue asks whose front is
//! older), so the cloud still sees every run gapless.
//!
//! One spool belongs to one stream: files left by an earlier process are removed
//! at start (its run is over; its frames would no longer be in order).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use prost::Message;
use semlink_proto::pb;

use crate::queue::Overflow;
use crate::{EdgeError, EdgeResult};

/// `[uplink] spool_max_mb`: disk the spool may use.
pub const DEFAULT_SPOOL_MAX_MB: u64 = 256;
/// `[uplink] spool_max_age_s`: older spooled frames are dropped (counted).
pub const DEFAULT_SPOOL_MAX_AGE_S: u64 = 600;

struct Entry {
    sequence: u64,
    path: PathBuf,
    bytes: u64,
    at: Instant,
}

pub struct Spool {
    dir: PathBuf,
    max_bytes: u64,
    max_age: Duration,
    entries: VecDeque<Entry>,
    bytes: u64,
    dropped: u64,
    spooled: u64,
}

impl Spool {
    pub fn new(dir: &Path, max_bytes: u64, max_age: Duration) -> EdgeResult<Self> {
        let bad = |e: std::io::Error| EdgeError::Config(format!("spool {}: {e}", dir.display()));
        std::fs::create_dir_all(dir).map_err(bad)?;
        for e in std::fs::read_dir(dir).map_err(bad)? {
            let path = e.map_err(bad)?.path();
            if path.extension().is_some_and(|x| x == "frame") {
                std::fs::remove_file(&path).map_err(bad)?;
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            max_bytes,
            max_age,
            entries: VecDeque::new(),
            bytes: 0,
            dropped: 0,
            spooled: 0,
        })
    }

    fn drop_front(&mut self) {
        if let Some(e) = self.entries.pop_front() {
            let _ = std::fs::remove_file(&e.path);
            self.bytes -= e.bytes;
            self.dropped += 1;
        }
    }

    fn expire(&mut self) {
        while self
            .entries
            .front()
            .is_some_and(|e| e.at.elapsed() > self.max_age)
        {
            self.drop_front();
        }
    }
}

fn sequence(frame: &pb::Frame) -> u64 {
    frame.header.as_ref().map_or(0, |h| h.sequence)
}

impl Overflow<pb::Frame> for Spool {
    fn put(&mut self, frame: pb::Frame) -> bool {
        self.expire();
        let bytes = frame.encode_to_vec();
        let len = bytes.len() as u64;
        if len > self.max_bytes {
            self.dropped += 1;
            return false;
        }
        while self.bytes + len > self.max_bytes {
            self.drop_front();
        }
        let seq = sequence(&frame);
        let path = self.dir.join(format!("{seq:020}.frame"));
        if let Err(e) = std::fs::write(&path, &bytes) {
            tracing::warn!(path = %path.display(), error = %e, "cannot spool a frame: dropped");
            self.dropped += 1;
            return false;
        }
        self.entries.push_back(Entry {
            sequence: seq,
            path,
            bytes: len,
            at: Instant::now(),
        });
        self.bytes += len;
        self.spooled += 1;
        true
    }

    fn front_key(&mut self) -> Option<u64> {
        self.expire();
        self.entries.front().map(|e| e.sequence)
    }

    fn take(&mut self) -> Option<pb::Frame> {
        while let Some(e) = self.entries.pop_front() {
            self.bytes -= e.bytes;
            let read = std::fs::read(&e.path);
            let _ = std::fs::remove_file(&e.path);
            match read.map(|b| pb::Frame::decode(b.as_slice())) {
                Ok(Ok(mut frame)) => {
                    if let Some(h) = frame.header.as_mut() {
                        h.late = true;
                    }
                    return Some(frame);
                }
                Ok(Err(err)) => {
                    tracing::warn!(path = %e.path.display(), error = %err, "spooled frame unreadable: dropped")
                }
                Err(err) => {
                    tracing::warn!(path = %e.path.display(), error = %err, "spooled frame lost: dropped")
                }
            }
            self.dropped += 1;
        }
        None
    }

    fn len(&self) -> usize {
        self.entries.len()
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }

    fn stored(&self) -> u64 {
        self.spooled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u64, bytes: usize) -> pb::Frame {
        pb::Frame {
            header: Some(pb::FrameHeader {
                sequence: seq,
                ..Default::default()
            }),
            color: Some(pb::ColorPayload {
                codec: 0,
                data: vec![7; bytes],
            }),
            ..Default::default()
        }
    }

    #[test]
    fn frames_come_back_in_order_marked_late_within_the_size_limit() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("00000000000000000001.frame"), b"old").unwrap();
        let mut spool = Spool::new(dir.path(), 3_000, Duration::from_secs(60)).unwrap();
        assert_eq!(spool.len(), 0, "an earlier process's files are removed");
        for seq in 1..=5 {
            assert!(spool.put(frame(seq, 900)));
        }
        // 5 x ~910 bytes do not fit in 3000: the two oldest were dropped.
        assert_eq!(spool.dropped(), 2);
        assert_eq!(spool.front_key(), Some(3));
        let got: Vec<(u64, bool)> = std::iter::from_fn(|| spool.take())
            .map(|f| {
                let h = f.header.unwrap();
                (h.sequence, h.late)
            })
            .collect();
        assert_eq!(got, [(3, true), (4, true), (5, true)]);
        assert!(!spool.put(frame(9, 5_000)), "a frame bigger than the spool");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
