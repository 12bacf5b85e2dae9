//! What one cloud process takes on at most. Beyond a limit a client is refused with
//! RESOURCE_EXHAUSTED and the limit named, so that the edge's operator knows which
//! flag to raise; the defaults fit a small server (two cores: each live run's
//! tracker wants most of a core at 30 fps).

/// `serve --max-sessions`: streams open at once.
pub const DEFAULT_MAX_SESSIONS: usize = 64;
/// `serve --max-runs`: runs with a worker (and their stage threads) at once.
pub const DEFAULT_MAX_RUNS: usize = 16;
/// `serve --max-runs-per-robot`.
pub const DEFAULT_MAX_RUNS_PER_ROBOT: usize = 4;
/// Ended sessions `/sessions` still shows; older ones are forgotten.
pub const ENDED_SESSIONS_KEPT: usize = 256;
/// Bytes a frame message may exceed its raw size by (headers, protobuf framing).
pub const FRAME_OVERHEAD_BYTES: u64 = 64 << 10;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    pub max_sessions: usize,
    pub max_runs: usize,
    pub max_runs_per_robot: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_sessions: DEFAULT_MAX_SESSIONS,
            max_runs: DEFAULT_MAX_RUNS,
            max_runs_per_robot: DEFAULT_MAX_RUNS_PER_ROBOT,
        }
    }
}

/// The largest frame message a session of this size may send: raw 8-bit RGB plus
/// 16-bit depth (no codec expands a frame beyond that) and [`FRAME_OVERHEAD_BYTES`].
pub fn max_frame_bytes(width: u32, height: u32) -> u64 {
    u64::from(width) * u64::from(height) * 5 + FRAME_OVERHEAD_BYTES
}
