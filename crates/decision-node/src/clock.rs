//! The node's clock: CLOCK_MONOTONIC, the clock of every `stamp_ns` and of
//! the log's `timing` fields (the only run-varying values of a log).

/// CLOCK_MONOTONIC in nanoseconds (the clock of every `stamp_ns`).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the valid timespec it is given.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
