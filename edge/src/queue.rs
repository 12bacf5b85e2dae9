//! The bounded send queue between the encoder thread and the uplink task.
//!
//! A live camera cannot wait for a slow link, so its oldest frames are dropped
//! (and counted), or with an [`Overflow`] store (the on-disk spool) moved there;
//! a recorded source is simply held back. Frames that were sent but not
//! acknowledged when the link broke go back to the front. With an overflow store,
//! `pop` hands out whichever front is older, so the order of sequences holds.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};

use tokio::sync::Notify;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverflowPolicy {
    DropOldest,
    Block,
}

/// Where a full queue's oldest items go instead of being dropped.
pub trait Overflow<T>: Send {
    /// Keeps `item`; `false` when it cannot (the item is then dropped).
    fn put(&mut self, item: T) -> bool;
    /// The key (sequence) of the oldest item held.
    fn front_key(&mut self) -> Option<u64>;
    fn take(&mut self) -> Option<T>;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Items it had to drop itself (over its limits).
    fn dropped(&self) -> u64;
    /// Items it took in so far.
    fn stored(&self) -> u64;
}

pub struct SendQueue<T> {
    inner: Mutex<Inner<T>>,
    not_full: Condvar,
    not_empty: Notify,
    capacity: usize,
    policy: OverflowPolicy,
    /// Orders the queue's items against the overflow store's.
    key: fn(&T) -> u64,
}

struct Inner<T> {
    items: VecDeque<T>,
    dropped: u64,
    closed: bool,
    overflow: Option<Box<dyn Overflow<T>>>,
}

impl<T> SendQueue<T> {
    pub fn new(capacity: usize, policy: OverflowPolicy) -> Self {
        Self {
            inner: Mutex::new(Inner {
                items: VecDeque::with_capacity(capacity),
                dropped: 0,
                closed: false,
                overflow: None,
            }),
            not_full: Condvar::new(),
            not_empty: Notify::new(),
            capacity: capacity.max(1),
            policy,
            key: |_| 0,
        }
    }

    /// Items a full queue would drop go to `overflow`; `key` orders them.
    pub fn with_overflow(self, overflow: Box<dyn Overflow<T>>, key: fn(&T) -> u64) -> Self {
        self.lock().overflow = Some(overflow);
        Self { key, ..self }
    }

    fn lock(&self) -> MutexGuard<'_, Inner<T>> {
        // A panic while holding this lock cannot leave the deque inconsistent.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Called from the (blocking) producer thread.
    pub fn push(&self, item: T) {
        let mut g = self.lock();
        while g.items.len() >= self.capacity && !g.closed {
            match self.policy {
                OverflowPolicy::DropOldest => {
                    let oldest = g.items.pop_front();
                    let kept = match (g.overflow.as_mut(), oldest) {
                        (Some(store), Some(item)) => store.put(item),
                        _ => false,
                    };
                    if !kept {
                        g.dropped += 1;
                    }
                }
                OverflowPolicy::Block => {
                    g = self.not_full.wait(g).unwrap_or_else(|e| e.into_inner());
                }
            }
        }
        g.items.push_back(item);
        drop(g);
        self.not_empty.notify_one();
    }

    /// Puts unacknowledged frames back in front, oldest first; never drops them.
    pub fn requeue_front(&self, items: impl DoubleEndedIterator<Item = T>) {
        let mut g = self.lock();
        for item in items.rev() {
            g.items.push_front(item);
        }
        drop(g);
        self.not_empty.notify_one();
    }

    /// No more pushes: `pop` returns `None` once the queue is drained.
    pub fn close(&self) {
        self.lock().closed = true;
        self.not_full.notify_all();
        self.not_empty.notify_waiters();
        self.not_empty.notify_one();
    }

    /// Cancel-safe: an item leaves the queue only in the poll that returns it.
    pub async fn pop(&self) -> Option<T> {
        loop {
            let notified = self.not_empty.notified();
            {
                let mut g = self.lock();
                let front = g.items.front().map(self.key);
                if let Some(store) = g.overflow.as_mut() {
                    let older = store
                        .front_key()
                        .is_some_and(|k| front.is_none_or(|f| k < f));
                    if older {
                        if let Some(item) = store.take() {
                            return Some(item);
                        }
                    }
                }
                if let Some(item) = g.items.pop_front() {
                    drop(g);
                    self.not_full.notify_one();
                    return Some(item);
                }
                if g.closed {
                    return None;
                }
            }
            notified.await;
        }
    }

    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }

    pub fn dropped(&self) -> u64 {
        let g = self.lock();
        g.dropped + g.overflow.as_ref().map_or(0, |o| o.dropped())
    }

    /// Items that went to the overflow store.
    pub fn overflowed(&self) -> u64 {
        self.lock().overflow.as_ref().map_or(0, |o| o.stored())
    }

    pub fn len(&self) -> usize {
        let g = self.lock();
        g.items.len() + g.overflow.as_ref().map_or(0, |o| o.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[tokio::test]
    async fn drop_oldest_counts_and_keeps_newest() {
        let q = SendQueue::new(3, OverflowPolicy::DropOldest);
        for i in 0..10 {
            q.push(i);
        }
        q.close();
        assert_eq!(q.dropped(), 7);
        let mut got = Vec::new();
        while let Some(i) = q.pop().await {
            got.push(i);
        }
        assert_eq!(got, vec![7, 8, 9]);
    }

    #[tokio::test]
    async fn block_policy_loses_nothing() {
        let q = Arc::new(SendQueue::new(2, OverflowPolicy::Block));
        let producer = {
            let q = Arc::clone(&q);
            std::thread::spawn(move || {
                for i in 0..100 {
                    q.push(i);
                }
                q.close();
            })
        };
        let mut got = Vec::new();
        while let Some(i) = q.pop().await {
            got.push(i);
        }
        producer.join().unwrap();
        assert_eq!(got, (0..100).collect::<Vec<_>>());
        assert_eq!(q.dropped(), 0);
    }

    /// An in-memory overflow store for the test.
    struct Side(VecDeque<u64>, usize);
    impl Overflow<u64> for Side {
        fn put(&mut self, item: u64) -> bool {
            let room = self.0.len() < self.1;
            if room {
                self.0.push_back(item);
            }
            room
        }
        fn front_key(&mut self) -> Option<u64> {
            self.0.front().copied()
        }
        fn take(&mut self) -> Option<u64> {
            self.0.pop_front()
        }
        fn len(&self) -> usize {
            self.0.len()
        }
        fn dropped(&self) -> u64 {
            0
        }
        fn stored(&self) -> u64 {
            0
        }
    }

    #[tokio::test]
    async fn overflow_keeps_what_drop_oldest_would_drop_and_order_holds() {
        let q = SendQueue::new(3, OverflowPolicy::DropOldest)
            .with_overflow(Box::new(Side(VecDeque::new(), 4)), |i| *i);
        for i in 1..=10 {
            q.push(i);
        }
        // 3 in memory (8..10), 4 overflowed (1..4), 5..7 dropped: the store was full.
        assert_eq!(q.dropped(), 3);
        assert_eq!(q.len(), 7);
        q.requeue_front(vec![0].into_iter());
        q.close();
        let mut got = Vec::new();
        while let Some(i) = q.pop().await {
            got.push(i);
        }
        assert_eq!(got, vec![0, 1, 2, 3, 4, 8, 9, 10]);
    }

    #[tokio::test]
    async fn requeued_items_come_first_in_order() {
        let q = SendQueue::new(8, OverflowPolicy::Block);
        q.push(5);
        q.requeue_front(vec![2, 3, 4].into_iter());
        q.close();
        let mut got = Vec::new();
        while let Some(i) = q.pop().await {
            got.push(i);
        }
        assert_eq!(got, vec![2, 3, 4, 5]);
    }
}
