//! Ctrl-C for long work: the first press asks it to stop at its next check (work already done
//! is kept and reported, files are left consistent); a second press exits at once.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the handler (once, at start-up). Without a terminal it does nothing harmful.
pub fn install() {
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            eprintln!("\ninterrupted twice: exiting now");
            std::process::exit(130);
        }
        eprintln!("\ninterrupted: stopping cleanly (press Ctrl-C again to exit at once)");
    });
}

/// The flag long work polls.
pub fn flag() -> &'static AtomicBool {
    &STOP
}

/// Whether Ctrl-C was pressed.
pub fn requested() -> bool {
    STOP.load(Ordering::Relaxed)
}
