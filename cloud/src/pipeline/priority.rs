//! The live service's background stages yield the CPU to tracking: on a small
//! server tracking has to see every frame at the stream's rate, while segmentation
//! and fusion take what is left (and skip frames by their policy when that is not
//! enough). The offline tools' replay of a dump (the sensor's and the edge's
//! work) runs at the same lower priority.

/// The nice value of segmentation and mapping threads in `serve`, and of a
/// replayed dump's reader (0 is normal).
pub const BACKGROUND_NICE: i32 = 10;

/// Lowers the calling thread's priority to [`BACKGROUND_NICE`]; logs if the system
/// refuses (the service works the same, tracking just competes for the CPU).
pub fn background_thread() {
    // On Linux a thread id is a valid `PRIO_PROCESS` target and affects that thread only.
    let tid = rustix::thread::gettid();
    if let Err(e) = rustix::process::setpriority_process(Some(tid), BACKGROUND_NICE) {
        tracing::debug!(error = %e, "cannot lower this thread's priority");
    }
}
