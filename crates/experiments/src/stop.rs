//! Ctrl-C and SIGTERM (what `timeout`, Slurm and `kill` send) stop training
//! at the next update boundary, after a checkpoint.
//!
//! std has no signal API and the workspace no signal crate, so on Unix the
//! C library's `signal` (which std links anyway) installs a handler that only
//! sets an atomic flag — async-signal-safe — and restores the signal's
//! default action, so a second one kills at once. Elsewhere they kill the
//! process; a killed run loses at most `train.checkpoint_every` updates and
//! `--resume` continues it.
//!
//! One flag per process, shared by every command that runs a long job
//! (train, collect, sweep and its workers).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

#[cfg(unix)]
mod sys {
    use std::ffi::c_int;

    pub const SIGINT: c_int = 2;
    pub const SIGTERM: c_int = 15;
    pub const SIG_DFL: usize = 0;

    unsafe extern "C" {
        pub fn signal(signum: c_int, handler: usize) -> usize;
    }
}

#[cfg(unix)]
extern "C" fn on_stop_signal(signum: std::ffi::c_int) {
    if let Some(flag) = STOP.get() {
        flag.store(true, Ordering::SeqCst);
    }
    // SAFETY: `signal` is async-signal-safe; SIG_DFL is a valid disposition.
    unsafe {
        sys::signal(signum, sys::SIG_DFL);
    }
}

/// The process's stop flag, cleared, with Ctrl-C and SIGTERM set to raise it.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = STOP
        .get_or_init(|| Arc::new(AtomicBool::new(false)))
        .clone();
    flag.store(false, Ordering::SeqCst);
    #[cfg(unix)]
    for signum in [sys::SIGINT, sys::SIGTERM] {
        // SAFETY: the handler only reads an initialised static, stores to
        // an atomic and calls `signal`, all async-signal-safe.
        unsafe {
            sys::signal(
                signum,
                on_stop_signal as extern "C" fn(std::ffi::c_int) as usize,
            );
        }
    }
    flag
}
