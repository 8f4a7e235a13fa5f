//! Ctrl-C for long work: the first press asks it to stop at its next check (work already done
//! is kept and reported, files are left consistent); a second press exits at once.
//!
//! The handler is installed by the first call of [`flag`], so only commands that poll it
//! change Ctrl-C's meaning; every other command keeps the default (immediate exit).

use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};

use planner::online::Interruptible;

static STOP: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

/// The flag long work polls (installs the Ctrl-C handler on first use).
pub(crate) fn flag() -> &'static AtomicBool {
    INSTALL.call_once(|| {
        let _ = ctrlc::set_handler(|| {
            if STOP.swap(true, Ordering::SeqCst) {
                eprintln!("\ninterrupted twice: exiting now");
                std::process::exit(130);
            }
            eprintln!("\ninterrupted: stopping cleanly (press Ctrl-C again to exit at once)");
        });
    });
    &STOP
}

/// Whether Ctrl-C was pressed, without installing the handler.
pub(crate) fn was_pressed() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Whether Ctrl-C was pressed.
pub(crate) fn requested() -> bool {
    flag().load(Ordering::Relaxed)
}

/// `inner`, ended cleanly at its next step once Ctrl-C was pressed (installs the handler).
pub(crate) fn interruptible<L>(inner: L) -> Interruptible<L> {
    Interruptible::new(inner, flag())
}
