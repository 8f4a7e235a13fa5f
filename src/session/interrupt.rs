//! Ctrl-C for long work: the first press asks it to stop at its next check (work already done
//! is kept and reported, files are left consistent); a second press exits at once.
//!
//! The handler is installed by the first call of [`flag`], so only commands that poll it
//! change Ctrl-C's meaning; every other command keeps the default (immediate exit).

use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};

use planner::online::{Command, Link, LinkError, Observation, RunEvent};

static STOP: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

/// The flag long work polls (installs the Ctrl-C handler on first use).
pub fn flag() -> &'static AtomicBool {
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

/// Whether Ctrl-C was pressed.
pub fn requested() -> bool {
    flag().load(Ordering::Relaxed)
}

/// A link that ends the online loop at its next step once Ctrl-C was pressed: the loop stops
/// with an "interrupted" error and a recording around it keeps everything up to that step.
pub struct Interruptible<L>(pub L);

impl<L> Interruptible<L> {
    /// Wraps `inner` (and installs the handler).
    pub fn new(inner: L) -> Self {
        flag();
        Interruptible(inner)
    }

    fn check(&self) -> Result<(), LinkError> {
        if requested() {
            Err(LinkError("interrupted by Ctrl-C".into()))
        } else {
            Ok(())
        }
    }
}

impl<L: Link> Link for Interruptible<L> {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.check()?;
        self.0.dispatch(time, commands)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.check()?;
        self.0.observe(time)
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        self.0.report(event);
    }
}
