//! Cooperative cancellation: `SIGINT` / `SIGTERM` set a process-wide flag that
//! the long loops (tracking, evaluation, training, generation) poll between
//! frames or steps. A loop that sees it finishes or discards the current unit
//! of work, writes its outputs complete up to the last finished one, and
//! returns [`Interrupted`]; the CLI then exits with `128 + signal` (130 for
//! `SIGINT`, 143 for `SIGTERM`). A second signal exits at once (temporaries
//! left then are removed by the next run writing into the same folder, see
//! [`crate::files`]).

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

static SIGNAL: AtomicUsize = AtomicUsize::new(0);
static SEEN: AtomicBool = AtomicBool::new(false);

/// The work stopped because of a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("interrupted by {} (signal {signal})", signal_name(*.signal))]
pub struct Interrupted {
    /// The signal number.
    pub signal: i32,
}

impl Interrupted {
    /// The conventional exit status: `128 + signal`.
    pub fn exit_code(&self) -> i32 {
        128 + self.signal
    }
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        2 => "SIGINT",
        15 => "SIGTERM",
        _ => "a signal",
    }
}

/// Installs the `SIGINT` and `SIGTERM` handlers (once per process).
pub fn install_signal_handlers() -> std::io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    static INSTALLED: AtomicBool = AtomicBool::new(false);
    if INSTALLED.swap(true, Ordering::SeqCst) {
        return Ok(());
    }
    for sig in [SIGINT, SIGTERM] {
        // Handlers run in registration order: a second signal, arriving after
        // the first set SEEN, exits at once.
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, &SEEN)?;
        signal_hook::flag::register_usize(sig, &SIGNAL, sig as usize)?;
        signal_hook::flag::register(sig, &SEEN)?;
    }
    Ok(())
}

/// The signal received, if any.
pub fn requested() -> Option<Interrupted> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(Interrupted { signal: s as i32 }),
    }
}

/// `Err(Interrupted)` once a signal was received: the check a loop makes
/// before starting the next frame or step.
pub fn check() -> Result<(), Interrupted> {
    requested().map_or(Ok(()), Err)
}

/// Records `signal` as if it had been received (for callers embedding the
/// library with their own signal handling, and for tests).
pub fn request(signal: i32) {
    SIGNAL.store(signal as usize, Ordering::SeqCst);
}

/// A stop request for one call, beside the process-wide signal flag: an
/// embedding front end (the Python package) that catches `SIGINT` itself asks
/// one piece of work to stop without setting the sticky process-wide flag,
/// which would stop every later call too. A loop polls [`StopFlag::check`]
/// where it would poll [`check`].
#[derive(Debug, Default)]
pub struct StopFlag {
    stop: AtomicBool,
}

impl StopFlag {
    /// A flag with no stop requested.
    pub fn new() -> StopFlag {
        StopFlag::default()
    }

    /// Asks the work polling this flag to stop, as `SIGINT` would.
    pub fn request(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Whether [`StopFlag::request`] was called.
    pub fn is_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// `Err(Interrupted)` once a signal was received (the process-wide flag)
    /// or a stop was requested on this flag (reported as `SIGINT`, the signal
    /// an interactive stop stands for).
    pub fn check(&self) -> Result<(), Interrupted> {
        check()?;
        if self.is_requested() {
            return Err(Interrupted { signal: 2 });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_flag_stops_its_own_work_only() {
        let (a, b) = (StopFlag::new(), StopFlag::new());
        assert_eq!(a.check(), Ok(()));
        a.request();
        assert!(a.is_requested());
        assert_eq!(a.check(), Err(Interrupted { signal: 2 }));
        assert_eq!(a.check().unwrap_err().exit_code(), 130);
        // Neither the other flag nor the process-wide one is touched.
        assert_eq!(b.check(), Ok(()));
        assert_eq!(requested(), None);
    }
}
