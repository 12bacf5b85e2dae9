//! The threads every run's stages share. A run's stages (its worker, localization,
//! loop closing, local BA, the poses hand-off and mapping) are tasks, not threads of
//! their own: each waits for its next input without holding a thread, so a server's
//! thread count is fixed by these pools however many runs are open. Two pools, as the
//! threads were split before: the **tracking** pool (every stage on the path of an
//! ack) and the **background** pool for mapping, loop closing and local BA, below
//! tracking's priority ([`super::priority`]). A task holds its thread until its
//! next wait, so a keyframe's loop search on the tracking pool held up the next
//! frame wherever the two shared a thread; on the background pool the kernel
//! preempts it for tracking. Segmentation has its own pool (`segment::pool`).
//!
//! The pools are tokio runtimes (a work-stealing scheduler that is already a
//! dependency); the stages' work between two inputs is CPU work, which is what these
//! runtimes are for: no I/O driver, nothing else runs on them.

use std::sync::OnceLock;

use tokio::runtime::{Builder, Handle, Runtime};

use crate::{CloudError, CloudResult};

/// Threads per pool at most (`serve --stage-threads`).
pub const MAX_STAGE_THREADS: usize = 64;

/// Threads per pool by default: one per core.
pub fn default_stage_threads() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get().min(MAX_STAGE_THREADS))
}

struct Pools {
    tracking: Runtime,
    background: Runtime,
    threads: usize,
}

static POOLS: OnceLock<Pools> = OnceLock::new();

/// Each pool thread is one core's worth, and the libraries the stages call must not
/// start threads of their own from it: OpenCV's parallel loops (TBB), and the BLAS
/// its solvers call, which libtorch's MKL answers with an OpenMP team per calling
/// thread (seen in `solvePnPRansac`: one more thread for every pool thread that had
/// tracked a frame). OpenMP's thread count is per thread, so it is set on each.
fn one_core() {
    if let Err(e) = crate::localize::features::opencv_on_one_thread() {
        tracing::debug!(error = %e, "cannot keep OpenCV to one thread");
    }
    tch::set_num_threads(1);
}

fn build(threads: usize) -> std::io::Result<Pools> {
    let pool = |name: &str| {
        let mut b = Builder::new_multi_thread();
        b.worker_threads(threads)
            .thread_name(name)
            .enable_time()
            // Nothing here blocks on I/O through tokio: no extra threads for that.
            .max_blocking_threads(1);
        b
    };
    Ok(Pools {
        tracking: pool("stages").on_thread_start(one_core).build()?,
        background: pool("stages-bg")
            .on_thread_start(|| {
                one_core();
                super::priority::background_thread();
            })
            .build()?,
        threads,
    })
}

fn pools() -> &'static Pools {
    POOLS.get_or_init(|| {
        build(default_stage_threads()).unwrap_or_else(|e| {
            // Without its stage threads the process can do none of its work.
            panic!("cannot start the stage threads: {e}")
        })
    })
}

/// Sizes the pools (before any run starts: `serve` at start); an error if they were
/// started already with another size.
pub fn configure(threads: usize) -> CloudResult<()> {
    if !(1..=MAX_STAGE_THREADS).contains(&threads) {
        return Err(CloudError::Internal(format!(
            "--stage-threads must be within 1..={MAX_STAGE_THREADS}"
        )));
    }
    if POOLS.get().is_none() {
        let built = build(threads)
            .map_err(|e| CloudError::Internal(format!("cannot start the stage threads: {e}")))?;
        // Another caller may have won the race: its pools are kept, checked below.
        let _ = POOLS.set(built);
    }
    let started = pools().threads;
    if started != threads {
        return Err(CloudError::Internal(format!(
            "the stage threads were started with {started} per pool, not {threads}"
        )));
    }
    Ok(())
}

/// The ack path and tracking.
pub fn tracking() -> &'static Handle {
    pools().tracking.handle()
}

/// Mapping, loop closing and local BA, below tracking's priority.
pub fn background() -> &'static Handle {
    pools().background.handle()
}

/// Waits for a stage task from a thread outside the pools (the offline commands, a
/// test); a panicked task is an error naming the stage.
pub fn wait<T>(task: tokio::task::JoinHandle<T>, what: &str) -> CloudResult<T> {
    tracking()
        .block_on(task)
        .map_err(|_| CloudError::Internal(format!("the {what} stage panicked")))
}
