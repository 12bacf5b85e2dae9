//! Frames waiting for a stage that may fall behind (segmentation in the live service),
//! and which of them it takes next: the newest keyframe waiting first, then the
//! newest frame.
//!
//! Keyframes go first because they are the frames the map is anchored on: the tracker
//! makes one where the view has changed, so a skipped keyframe can leave a part of the
//! scene out of the map, while the frames between keyframes mostly see again what their
//! keyframe saw. The newest keyframe, not the oldest: when even keyframes come faster
//! than the stage (two robots on two cores), the oldest-first order made the map
//! lag by the whole queue (p95 2.9–3.5 s measured, against 0.8 s newest-wins); the
//! newest keeps the lag within the queue's span. Every frame passed over is counted
//! by the caller as skipped; what is taken comes out in frame order, which the
//! mapping stage relies on.
//!
//! Whether a frame is a keyframe is known only once the tracker has seen it, which runs
//! beside this stage: [`SkipQueue::mark_keyframe`] tags a frame still waiting.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};

/// Frames a [`SkipQueue`] holds by default before it drops the oldest non-keyframe.
pub const DEFAULT_SKIP_QUEUE_FRAMES: usize = 8;

struct Waiting<T> {
    stamp_ns: u64,
    keyframe: bool,
    item: T,
}

struct State<T> {
    waiting: VecDeque<Waiting<T>>,
    closed: bool,
    /// Stamps of the frames passed over lately, to count the keyframes among them
    /// when the tracker names one only after it was passed over.
    skipped: VecDeque<u64>,
    skipped_keyframes: u64,
}

/// Passed-over stamps remembered for [`SkipQueue::skipped_keyframes`].
const REMEMBERED_SKIPS: usize = 64;

impl<T> State<T> {
    fn passed_over(&mut self, w: Waiting<T>) {
        if w.keyframe {
            self.skipped_keyframes += 1;
        }
        if self.skipped.len() == REMEMBERED_SKIPS {
            self.skipped.pop_front();
        }
        self.skipped.push_back(w.stamp_ns);
    }
}

pub struct SkipQueue<T> {
    state: Mutex<State<T>>,
    /// A frame arrived or the queue closed (for [`Self::take`]).
    ready: Condvar,
    /// A frame was taken or the queue closed (for [`Self::put_when_empty`], a task: it
    /// waits without holding its thread).
    room: tokio::sync::Notify,
    capacity: usize,
    /// Told when a frame arrives or the queue closes, after its lock is released: a
    /// stage serving several queues ([`SkipQueue::try_take`]) waits on its own signal.
    waker: Mutex<Option<Waker>>,
}

/// See [`SkipQueue::set_waker`].
pub type Waker = Arc<dyn Fn() + Send + Sync>;

/// What [`SkipQueue::try_take`] found.
#[derive(Debug, PartialEq)]
pub enum TryTake<T> {
    /// A frame, and the older ones passed over for it.
    Frame(T, usize),
    Empty,
    /// Closed and empty: no frame will come.
    Closed,
}

impl<T> SkipQueue<T> {
    /// At most `capacity` (≥ 1) frames wait.
    pub fn new(capacity: usize) -> Self {
        Self {
            state: Mutex::new(State {
                waiting: VecDeque::new(),
                closed: false,
                skipped: VecDeque::new(),
                skipped_keyframes: 0,
            }),
            ready: Condvar::new(),
            room: tokio::sync::Notify::new(),
            capacity: capacity.max(1),
            waker: Mutex::new(None),
        }
    }

    /// `wake` is called whenever a frame arrives or the queue closes.
    pub fn set_waker(&self, wake: Waker) {
        *self.waker.lock().unwrap_or_else(PoisonError::into_inner) = Some(wake);
    }

    fn wake(&self) {
        let waker = self
            .waker
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        if let Some(w) = waker {
            w();
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Adds a frame (stamps ascending); returns how many waiting frames it pushed out:
    /// past the capacity the oldest non-keyframe goes (the oldest keyframe when all are).
    /// Once the queue is closed (its stage has ended) the frame is dropped, counted as 1.
    pub fn put(&self, stamp_ns: u64, item: T) -> usize {
        let mut s = self.lock();
        if s.closed {
            return 1;
        }
        s.waiting.push_back(Waiting {
            stamp_ns,
            keyframe: false,
            item,
        });
        let mut dropped = 0;
        while s.waiting.len() > self.capacity {
            let at = s.waiting.iter().position(|w| !w.keyframe).unwrap_or(0);
            if let Some(w) = s.waiting.remove(at) {
                s.passed_over(w);
            }
            dropped += 1;
        }
        self.ready.notify_all();
        drop(s);
        self.wake();
        dropped
    }

    /// Waits until nothing is waiting, then adds the frame: the caller goes at the
    /// stage's pace and nothing is skipped. A closed queue (its stage has ended) drops
    /// the frame at once, so a feeder never waits for a stage that is gone.
    pub async fn put_when_empty(&self, stamp_ns: u64, item: T) {
        loop {
            // Registered before the check, so that a take in between is not missed.
            let room = self.room.notified();
            tokio::pin!(room);
            room.as_mut().enable();
            {
                let s = self.lock();
                if s.waiting.is_empty() || s.closed {
                    self.push_unless_closed(s, stamp_ns, item);
                    return;
                }
            }
            room.await;
        }
    }

    fn push_unless_closed(&self, mut s: MutexGuard<'_, State<T>>, stamp_ns: u64, item: T) {
        if s.closed {
            return;
        }
        s.waiting.push_back(Waiting {
            stamp_ns,
            keyframe: false,
            item,
        });
        self.ready.notify_all();
        drop(s);
        self.wake();
    }

    /// The tracker made this frame a keyframe; no effect once it has been taken (a
    /// frame already passed over counts as a skipped keyframe).
    pub fn mark_keyframe(&self, stamp_ns: u64) {
        let mut s = self.lock();
        if let Some(w) = s.waiting.iter_mut().find(|w| w.stamp_ns == stamp_ns) {
            w.keyframe = true;
        } else if s.skipped.contains(&stamp_ns) {
            s.skipped_keyframes += 1;
        }
    }

    /// Keyframes passed over so far (those the tracker named within the last
    /// `REMEMBERED_SKIPS` frames passed over).
    pub fn skipped_keyframes(&self) -> u64 {
        self.lock().skipped_keyframes
    }

    /// No more frames: `take` returns `None` once none waits, `put` drops what it gets.
    /// The feeder closes it when it is done, the stage when it ends (an error).
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
        self.room.notify_waiters();
        self.wake();
    }

    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }

    pub fn len(&self) -> usize {
        self.lock().waiting.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Waits for a frame: the newest keyframe waiting, else the newest frame; with the
    /// number of older frames passed over (gone for good). `None` when closed and empty.
    pub fn take(&self) -> Option<(T, usize)> {
        let mut s = self.lock();
        loop {
            if let Some(taken) = self.pick(&mut s) {
                return Some(taken);
            }
            if s.closed {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(PoisonError::into_inner);
        }
    }

    /// [`Self::take`] without waiting.
    pub fn try_take(&self) -> TryTake<T> {
        let mut s = self.lock();
        match self.pick(&mut s) {
            Some((item, skipped)) => TryTake::Frame(item, skipped),
            None if s.closed => TryTake::Closed,
            None => TryTake::Empty,
        }
    }

    /// The newest keyframe waiting, else the newest frame, the older ones passed over.
    fn pick(&self, s: &mut State<T>) -> Option<(T, usize)> {
        if s.waiting.is_empty() {
            return None;
        }
        let at = s
            .waiting
            .iter()
            .rposition(|w| w.keyframe)
            .unwrap_or(s.waiting.len() - 1);
        for _ in 0..at {
            if let Some(w) = s.waiting.pop_front() {
                s.passed_over(w);
            }
        }
        let taken = s.waiting.pop_front().map(|w| (w.item, at));
        // A producer may be waiting for the queue to empty.
        self.room.notify_waiters();
        taken
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn the_newest_wins_when_no_keyframe_waits() {
        let q = SkipQueue::new(8);
        for s in 1..=4 {
            assert_eq!(q.put(s, s), 0);
        }
        assert_eq!(q.take(), Some((4, 3)), "1, 2 and 3 passed over");
        assert!(q.is_empty());
        q.mark_keyframe(2);
        assert_eq!(
            q.skipped_keyframes(),
            1,
            "named a keyframe after it was passed over"
        );
    }

    #[test]
    fn the_newest_waiting_keyframe_goes_first_and_frames_come_out_in_order() {
        let q = SkipQueue::new(8);
        for s in 1..=6 {
            q.put(s, s);
        }
        q.mark_keyframe(2);
        q.mark_keyframe(3);
        assert_eq!(
            q.take(),
            Some((3, 2)),
            "the newest keyframe; 1 and 2 skipped"
        );
        assert_eq!(
            q.take(),
            Some((6, 2)),
            "then the newest frame; 4 and 5 skipped"
        );
        q.mark_keyframe(6);
        assert!(q.is_empty(), "marking a taken frame changes nothing");
        q.put(7, 7);
        q.put(8, 8);
        q.mark_keyframe(7);
        assert_eq!(q.take(), Some((7, 0)), "a keyframe before a newer frame");
        assert_eq!(q.take(), Some((8, 0)));
    }

    #[test]
    fn past_capacity_non_keyframes_go_first() {
        let q = SkipQueue::new(3);
        q.put(1, 1);
        q.mark_keyframe(1);
        q.put(2, 2);
        q.put(3, 3);
        assert_eq!(q.put(4, 4), 1, "frame 2 pushed out, not keyframe 1");
        assert_eq!(q.len(), 3);
        assert_eq!(q.take(), Some((1, 0)));
        assert_eq!(q.take(), Some((4, 1)), "3 passed over");
    }

    #[test]
    fn close_ends_the_taker_and_put_when_empty_waits_for_it() {
        let q = Arc::new(SkipQueue::new(4));
        let taker = {
            let q = Arc::clone(&q);
            std::thread::spawn(move || {
                let mut got = Vec::new();
                while let Some((v, skipped)) = q.take() {
                    assert_eq!(skipped, 0);
                    got.push(v);
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                got
            })
        };
        // As an offline feeder waits: on a thread outside the stage pools.
        let put = |s| crate::pipeline::stage_pool::tracking().block_on(q.put_when_empty(s, s));
        for s in 1..=5 {
            put(s);
        }
        put(6);
        q.close();
        assert_eq!(taker.join().expect("taker"), vec![1, 2, 3, 4, 5, 6]);
        // The stage is gone: nothing waits for it, nothing piles up.
        put(7);
        assert_eq!(q.put(8, 8), 1);
        assert!(q.is_empty());
    }
}
