//! The octree tests' random numbers: xorshift64, so that each test draws the
//! same points on every run and machine, with no dependency for it.

/// The raw xorshift64 sequence from `seed` (non-zero).
pub(crate) fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

/// Uniform in [0, 1) from `seed` (non-zero).
pub(crate) fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut next = xorshift(seed);
    move || (next() >> 11) as f64 / (1u64 << 53) as f64
}
