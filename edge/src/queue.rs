//! The bounded send queue between the encoder thread and the uplink task.
//!
//! A live camera cannot wait for a slow link, so its oldest frames are dropped
//! (and counted); a recorded source is simply held back. Frames that were sent
//! but not acknowledged when the link broke go back to the front.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};

use tokio::sync::Notify;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverflowPolicy {
    DropOldest,
    Block,
}

pub struct SendQueue<T> {
    inner: Mutex<Inner<T>>,
    not_full: Condvar,
    not_empty: Notify,
    capacity: usize,
    policy: OverflowPolicy,
}

struct Inner<T> {
    items: VecDeque<T>,
    dropped: u64,
    closed: bool,
}

impl<T> SendQueue<T> {
    pub fn new(capacity: usize, policy: OverflowPolicy) -> Self {
        Self {
            inner: Mutex::new(Inner {
                items: VecDeque::with_capacity(capacity),
                dropped: 0,
                closed: false,
            }),
            not_full: Condvar::new(),
            not_empty: Notify::new(),
            capacity: capacity.max(1),
            policy,
        }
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
                    g.items.pop_front();
                    g.dropped += 1;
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
        self.lock().dropped
    }

    pub fn len(&self) -> usize {
        self.lock().items.len()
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
