//! The live service's segmentation: a few threads (`serve --seg-threads`, default one
//! per core), each with its own copy of the model, shared by every live
//! run, instead of a thread and a model per run. A pool thread takes the next run, in
//! turn, that has a frame waiting in its skip queue and none in segmentation, labels
//! that frame and hands the scan to the run's mapping thread. So the CPU and memory
//! segmentation takes are set by the pool, not by how many robots stream; a run's frames
//! still come out in order (one at a time per run), and what a busy pool cannot take is
//! skipped by each run's queue policy, as before.
//!
//! A run whose mapping thread is slow does not hold up the others: its scan is parked
//! and delivered when the mapping takes it, and the run gets no new frame until then.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

use std::time::Duration;
use tokio::sync::mpsc::{self, error::TrySendError, Receiver, Sender};

use semlink_nn::classes::ClassList;
use semlink_nn::segment::Segmenter;

use super::stage::{segment_frame, CameraCache, SegmentInput, SegmentedFrame};
use super::SegmenterChoice;
use crate::pipeline::skip_queue::{SkipQueue, TryTake};
use crate::{CloudError, CloudResult};

/// `serve --seg-threads`' default: one per core. The threads run below tracking's
/// priority, so tracking still comes first; fewer threads than cores leave cores idle
/// whenever tracking does not need them (measured with two robots on two cores: one
/// shared thread segmented 9 of each robot's 100 frames, mapping lag p95 2.4–2.8 s;
/// two threads 14–17 frames, p95 0.7–0.9 s).
pub fn default_seg_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(MAX_SEG_THREADS))
}
/// `serve --seg-threads` at most (each thread holds a copy of the model).
pub const MAX_SEG_THREADS: usize = 64;

/// How often a parked scan is offered to its mapping thread again.
const PARKED_RETRY: Duration = Duration::from_millis(10);

pub struct SegmentationPool {
    shared: Arc<Shared>,
    classes: ClassList,
    threads: Vec<JoinHandle<()>>,
}

struct Shared {
    state: Mutex<PoolState>,
    work: Condvar,
}

#[derive(Default)]
struct PoolState {
    runs: Vec<Arc<PoolRun>>,
    /// Where the next search for work starts (round robin over the runs).
    next: usize,
    /// A frame arrived since a pool thread last looked (no wake-up is lost).
    signalled: bool,
    stopping: bool,
}

/// One run's share of the pool.
struct PoolRun {
    queue: Arc<SkipQueue<SegmentInput>>,
    scans: Sender<CloudResult<SegmentedFrame>>,
    on_skip: Arc<dyn Fn(usize) + Send + Sync>,
    max_depth_m: f64,
    voxel_m: f64,
    /// A pool thread is segmenting one of its frames, or its scan is parked.
    busy: AtomicBool,
    camera: Mutex<CameraCache>,
    /// A scan its mapping thread had no room for yet.
    parked: Mutex<Option<CloudResult<SegmentedFrame>>>,
    /// Its mapping thread is gone (ended, or failed): the run leaves the pool.
    gone: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl SegmentationPool {
    /// Loads the model once per thread and starts the threads (below tracking's priority).
    pub fn start(choice: &SegmenterChoice, threads: usize) -> CloudResult<Self> {
        let segmenters = (0..threads.max(1))
            .map(|_| choice.load())
            .collect::<CloudResult<Vec<_>>>()?;
        Self::with_segmenters(segmenters)
    }

    /// A thread for each segmenter (they must label alike: copies of one model).
    pub fn with_segmenters(mut segmenters: Vec<Box<dyn Segmenter>>) -> CloudResult<Self> {
        let threads = segmenters.len();
        let classes = segmenters
            .first()
            .map(|s| s.classes().clone())
            .ok_or_else(|| CloudError::Internal("no segmentation thread".into()))?;
        let shared = Arc::new(Shared {
            state: Mutex::new(PoolState::default()),
            work: Condvar::new(),
        });
        let mut pool = Self {
            shared,
            classes,
            threads: Vec::with_capacity(threads),
        };
        for (i, segmenter) in segmenters.drain(..).enumerate() {
            let shared = Arc::clone(&pool.shared);
            let thread = std::thread::Builder::new()
                .name(format!("segmentation-{i}"))
                .spawn(move || serve_runs(&shared, segmenter))
                // Dropping the pool stops the threads started so far.
                .map_err(crate::pipeline::stages::internal)?;
            pool.threads.push(thread);
        }
        Ok(pool)
    }

    pub fn classes(&self) -> &ClassList {
        &self.classes
    }

    pub fn threads(&self) -> usize {
        self.threads.len()
    }

    /// A run's frames: the pool takes them from `queue` by its policy; their scans come
    /// out of the returned receiver in order. The run leaves the pool once `queue` is
    /// closed and empty (its feeder is done) or the receiver is dropped (its mapping
    /// ended), which closes `queue` so that its feeder never waits for it.
    pub fn join(
        &self,
        queue: Arc<SkipQueue<SegmentInput>>,
        on_skip: Arc<dyn Fn(usize) + Send + Sync>,
        max_depth_m: f64,
        voxel_m: f64,
    ) -> Receiver<CloudResult<SegmentedFrame>> {
        let (scans, output) = mpsc::channel(1);
        let run = Arc::new(PoolRun {
            queue: Arc::clone(&queue),
            scans,
            on_skip,
            max_depth_m,
            voxel_m,
            busy: AtomicBool::new(false),
            camera: Mutex::new(None),
            parked: Mutex::new(None),
            gone: AtomicBool::new(false),
        });
        let shared = Arc::downgrade(&self.shared);
        queue.set_waker(Arc::new(move || {
            if let Some(shared) = shared.upgrade() {
                shared.signal();
            }
        }));
        lock(&self.shared.state).runs.push(run);
        self.shared.signal();
        output
    }

    /// Runs in the pool now.
    pub fn runs(&self) -> usize {
        lock(&self.shared.state).runs.len()
    }
}

impl Drop for SegmentationPool {
    fn drop(&mut self) {
        lock(&self.shared.state).stopping = true;
        self.shared.work.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Shared {
    fn signal(&self) {
        lock(&self.state).signalled = true;
        self.work.notify_one();
    }
}

/// A pool thread: segment whichever run has work, until the pool stops.
fn serve_runs(shared: &Shared, segmenter: Box<dyn Segmenter>) {
    crate::pipeline::priority::background_thread();
    // OpenMP's thread count is per thread: one, or its workers take the tracker's core.
    tch::set_num_threads(1);
    while let Some((run, job)) = next_job(shared) {
        let result = {
            let mut camera = lock(&run.camera);
            segment_frame(
                segmenter.as_ref(),
                &mut camera,
                &job,
                run.max_depth_m,
                run.voxel_m,
            )
        };
        if !matches!(deliver(&run, result), Delivery::Parked) {
            run.busy.store(false, Ordering::Release);
            // The run may have more waiting (a frame arrived while it was busy), or be
            // gone: the next look at the runs serves it or lets it leave.
            shared.signal();
        }
    }
}

enum Delivery {
    Taken,
    /// The mapping thread has no room yet: kept in the run, offered again.
    Parked,
    /// The mapping thread has ended: the run leaves the pool at the next look at the
    /// runs, which closes its queue.
    Gone,
}

/// Hands a scan to the run's mapping thread, or parks it there.
fn deliver(run: &PoolRun, scan: CloudResult<SegmentedFrame>) -> Delivery {
    match run.scans.try_send(scan) {
        Ok(()) => Delivery::Taken,
        Err(TrySendError::Full(scan)) => {
            *lock(&run.parked) = Some(scan);
            Delivery::Parked
        }
        Err(TrySendError::Closed(_)) => {
            run.gone.store(true, Ordering::Release);
            Delivery::Gone
        }
    }
}

/// The next frame to segment, waiting for one; `None` when the pool stops.
fn next_job(shared: &Shared) -> Option<(Arc<PoolRun>, SegmentInput)> {
    loop {
        let mut state = lock(&shared.state);
        if state.stopping {
            return None;
        }
        state.signalled = false;
        let mut any_parked = false;
        let n = state.runs.len();
        let mut found = None;
        for i in 0..n {
            let at = (state.next + i) % n;
            let run = Arc::clone(&state.runs[at]);
            if run.busy.load(Ordering::Acquire) {
                let parked = lock(&run.parked).take();
                let Some(scan) = parked else { continue };
                match deliver(&run, scan) {
                    Delivery::Parked => {
                        any_parked = true;
                        continue;
                    }
                    Delivery::Taken | Delivery::Gone => run.busy.store(false, Ordering::Release),
                }
            }
            if run.gone.load(Ordering::Acquire) {
                continue;
            }
            match run.queue.try_take() {
                TryTake::Frame(job, skipped) => {
                    if skipped > 0 {
                        (run.on_skip)(skipped);
                    }
                    run.busy.store(true, Ordering::Release);
                    state.next = (at + 1) % n;
                    found = Some((run, job));
                    break;
                }
                TryTake::Empty => {}
                TryTake::Closed => run.gone.store(true, Ordering::Release),
            }
        }
        // A run leaves once it is gone and nothing of it is in a pool thread: dropping
        // it drops its scan sender, which ends its mapping thread's input, and its
        // queue is closed (outside the pool's lock: closing wakes the pool), so that
        // its feeder never waits for it.
        let mut left = Vec::new();
        state.runs.retain(|r| {
            let leave = r.gone.load(Ordering::Acquire) && !r.busy.load(Ordering::Acquire);
            if leave {
                left.push(Arc::clone(r));
            }
            !leave
        });
        if found.is_some() || !left.is_empty() || state.signalled {
            drop(state);
            for run in left {
                run.queue.close();
            }
            match found {
                Some(job) => return Some(job),
                None => continue,
            }
        }
        drop(if any_parked {
            shared
                .work
                .wait_timeout(state, PARKED_RETRY)
                .unwrap_or_else(PoisonError::into_inner)
                .0
        } else {
            shared
                .work
                .wait(state)
                .unwrap_or_else(PoisonError::into_inner)
        });
    }
}

#[cfg(test)]
mod tests;
