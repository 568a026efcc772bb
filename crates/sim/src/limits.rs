//! Upper bounds on what a user may ask for, checked before anything is
//! allocated or spawned.
//!
//! A typo such as `--episodes 1000000000` or `--threads 100000` must be an
//! error naming the limit, not a capacity-overflow panic, an allocation abort
//! or an hour of thread spawning. The limits are generous: they only refuse
//! requests that cannot finish on the machine at hand.

use crate::error::SimError;

/// Threads per logical core that a thread-count option may ask for.
pub const THREADS_PER_CORE: usize = 8;

/// The most threads any thread-count option accepts on this machine:
/// [`THREADS_PER_CORE`] per logical core (oversubscription beyond that only
/// slows a run down), and never fewer than 16 so that tests of
/// thread-count independence run everywhere.
pub fn max_threads() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (cores * THREADS_PER_CORE).max(16)
}

/// Checks a thread count (`0` = one per core) against [`max_threads`].
///
/// # Errors
/// [`SimError::TooLarge`] naming the limit.
pub fn check_threads(threads: usize) -> Result<(), SimError> {
    let limit = max_threads();
    if threads > limit {
        return Err(SimError::TooLarge {
            what: "threads".into(),
            requested: threads.to_string(),
            limit: format!(
                "{limit} ({THREADS_PER_CORE} per logical core of this machine, at least 16)"
            ),
        });
    }
    Ok(())
}

/// A thread-count option resolved (`0`: one per logical core), after
/// [`check_threads`].
///
/// # Errors
/// [`SimError::TooLarge`] beyond [`max_threads`].
pub fn resolve_threads(threads: usize) -> Result<usize, SimError> {
    check_threads(threads)?;
    Ok(match threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    })
}

/// Bytes of memory the operating system says are available now, where it
/// says so (Linux's `MemAvailable`); `None` elsewhere.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    text.lines().find_map(|line| {
        let kib = line
            .strip_prefix("MemAvailable:")?
            .trim()
            .strip_suffix("kB")?;
        kib.trim()
            .parse::<u64>()
            .ok()
            .map(|k| k.saturating_mul(1024))
    })
}

/// Checks that `bytes` (an estimate of what `what` will hold in memory) fit
/// in the memory available now. Where the available memory is unknown only
/// sizes beyond any machine (1 TiB) are refused.
///
/// # Errors
/// [`SimError::TooLarge`] with the estimate and the memory available.
pub fn check_memory(what: &str, bytes: u128) -> Result<(), SimError> {
    const NO_MACHINE: u128 = 1 << 40;
    let (limit, source) = match available_memory() {
        Some(avail) => (u128::from(avail), "available on this machine now"),
        None => (
            NO_MACHINE,
            "the most this build allows without a memory reading",
        ),
    };
    if bytes > limit {
        return Err(SimError::TooLarge {
            what: what.to_string(),
            requested: format!("about {}", gib(bytes)),
            limit: format!("{} ({source})", gib(limit)),
        });
    }
    Ok(())
}

/// `bytes` as GiB with two decimals.
fn gib(bytes: u128) -> String {
    format!("{:.2} GiB", bytes as f64 / f64::from(1u32 << 30))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_counts_above_the_limit_are_refused_naming_it() {
        assert!(check_threads(0).is_ok());
        assert!(check_threads(max_threads()).is_ok());
        let e = check_threads(100_000).unwrap_err().to_string();
        assert!(
            e.contains("100000") && e.contains(&max_threads().to_string()),
            "{e}"
        );
    }

    #[test]
    fn memory_beyond_the_machine_is_refused() {
        assert!(check_memory("a dataset", 1024).is_ok());
        let e = check_memory("a dataset", u128::MAX / 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a dataset") && e.contains("GiB"), "{e}");
        if let Some(avail) = available_memory() {
            assert!(avail > 0);
        }
    }
}
