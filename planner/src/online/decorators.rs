//! Links around links: [`Paced`] holds a fast world back to a chosen rate, [`Interruptible`]
//! ends the loop cleanly when a stop flag is raised (Ctrl-C in the CLI).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::{Command, Link, LinkError, Observation, RunEvent};

/// A pace that is not a positive, finite factor.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "pace {0}: expected a positive factor of simulated seconds per wall second (1 = real time)"
)]
pub struct PaceError(pub f64);

/// A link that holds each `observe(time)` back until `time / pace` wall seconds after the
/// first observation, so a simulated run can be watched live or interrupted by hand.
/// Planning time counts against the step's wall budget.
pub struct Paced<L> {
    inner: L,
    pace: Option<f64>,
    start: Option<(Instant, f64)>,
}

impl<L> Paced<L> {
    /// Wraps `inner`; `pace` is simulated seconds per wall second, `None` = as fast as possible.
    pub fn new(inner: L, pace: Option<f64>) -> Result<Self, PaceError> {
        if let Some(p) = pace
            && !(p > 0.0 && p.is_finite())
        {
            return Err(PaceError(p));
        }
        Ok(Paced {
            inner,
            pace,
            start: None,
        })
    }

    /// The wrapped link.
    pub fn into_inner(self) -> L {
        self.inner
    }

    fn wait_for(&mut self, time: f64) {
        let Some(pace) = self.pace else { return };
        let (wall0, sim0) = *self.start.get_or_insert((Instant::now(), time));
        let due = wall0 + Duration::from_secs_f64(((time - sim0) / pace).max(0.0));
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

impl<L: Link> Link for Paced<L> {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.inner.dispatch(time, commands)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.wait_for(time);
        self.inner.observe(time)
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        self.inner.report(event);
    }
}

/// A link that ends the online loop at its next step once `stop` is raised: the loop stops
/// with an "interrupted" link error, and a recording around it keeps everything up to that
/// step.
pub struct Interruptible<L> {
    inner: L,
    stop: &'static AtomicBool,
}

impl<L> Interruptible<L> {
    /// Wraps `inner`, watching `stop`.
    pub fn new(inner: L, stop: &'static AtomicBool) -> Self {
        Interruptible { inner, stop }
    }

    /// The wrapped link.
    pub fn into_inner(self) -> L {
        self.inner
    }

    fn check(&self) -> Result<(), LinkError> {
        if self.stop.load(Ordering::Relaxed) {
            Err(LinkError::Interrupted)
        } else {
            Ok(())
        }
    }
}

impl<L: Link> Link for Interruptible<L> {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.check()?;
        self.inner.dispatch(time, commands)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.check()?;
        self.inner.observe(time)
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        self.inner.report(event);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Clockless;
    impl Link for Clockless {
        fn dispatch(&mut self, _: f64, _: &[Command]) -> Result<(), LinkError> {
            Ok(())
        }
        fn observe(&mut self, _: f64) -> Result<Observation, LinkError> {
            Err(LinkError::Disconnected { bus: "test world" })
        }
    }

    #[test]
    fn pacing_holds_observations_back_to_the_requested_rate() {
        let mut link = Paced::new(Clockless, Some(100.0)).unwrap();
        let started = Instant::now();
        for k in 0..=5 {
            let _ = link.observe(k as f64 * 2.0);
        }
        // 10 simulated seconds at 100× take at least 0.1 s of wall time.
        assert!(started.elapsed() >= Duration::from_millis(100));
        let mut fast = Paced::new(Clockless, None).unwrap();
        let started = Instant::now();
        let _ = fast.observe(1e6);
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no pace, no wait"
        );
    }

    #[test]
    fn bad_paces_are_refused_with_their_value() {
        let err = Paced::new(Clockless, Some(0.0)).err().unwrap();
        assert_eq!(err, PaceError(0.0));
        assert!(err.to_string().starts_with("pace 0:"), "{err}");
        assert!(Paced::new(Clockless, Some(f64::NAN)).is_err());
        assert!(Paced::new(Clockless, Some(-1.0)).is_err());
        assert!(Paced::new(Clockless, Some(2.0)).is_ok());
    }

    #[test]
    fn a_raised_stop_flag_ends_the_loop_at_the_next_call() {
        static STOP: AtomicBool = AtomicBool::new(false);
        struct Still;
        impl Link for Still {
            fn dispatch(&mut self, _: f64, _: &[Command]) -> Result<(), LinkError> {
                Ok(())
            }
            fn observe(&mut self, _: f64) -> Result<Observation, LinkError> {
                Ok(Observation::default())
            }
        }
        let mut link = Interruptible::new(Still, &STOP);
        assert!(link.observe(0.0).is_ok() && link.dispatch(0.0, &[]).is_ok());
        STOP.store(true, Ordering::SeqCst);
        let err = link.observe(1.0).unwrap_err();
        assert!(err.to_string().contains("interrupted"), "{err}");
        assert!(link.dispatch(1.0, &[]).is_err());
    }
}
