//! `umbrella run --pace F`: the simulated world advances at most F simulated seconds per wall
//! second (1 = real time), so a run can be watched live (Foxglove on the recording, rviz on a
//! bridge) or interrupted by hand. Planning time counts against the step's wall budget.

use std::time::{Duration, Instant};

use planner::online::{Command, Link, LinkError, Observation, RunEvent};

/// A link that holds each `observe(time)` back until `time / pace` wall seconds after the
/// first observation.
pub struct Paced<L> {
    inner: L,
    pace: Option<f64>,
    start: Option<(Instant, f64)>,
}

impl<L> Paced<L> {
    /// Wraps `inner`; `pace` is simulated seconds per wall second, `None` = as fast as possible.
    pub fn new(inner: L, pace: Option<f64>) -> Self {
        Paced {
            inner,
            pace,
            start: None,
        }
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

/// Checks a `--pace` value: a positive, finite factor.
pub fn validate(pace: Option<f64>) -> Result<(), String> {
    match pace {
        Some(p) if !(p > 0.0 && p.is_finite()) => Err(format!(
            "--pace {p}: expected a positive factor (1 = real time)"
        )),
        _ => Ok(()),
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

#[cfg(test)]
mod tests {
    use super::*;

    struct Clockless;
    impl Link for Clockless {
        fn dispatch(&mut self, _: f64, _: &[Command]) -> Result<(), LinkError> {
            Ok(())
        }
        fn observe(&mut self, _: f64) -> Result<Observation, LinkError> {
            Err(LinkError("no world".into()))
        }
    }

    #[test]
    fn pacing_holds_observations_back_to_the_requested_rate() {
        let mut link = Paced::new(Clockless, Some(100.0));
        let started = Instant::now();
        for k in 0..=5 {
            let _ = link.observe(k as f64 * 2.0);
        }
        // 10 simulated seconds at 100× take at least 0.1 s of wall time.
        assert!(started.elapsed() >= Duration::from_millis(100));
        let mut fast = Paced::new(Clockless, None);
        let started = Instant::now();
        let _ = fast.observe(1e6);
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no pace, no wait"
        );
    }

    #[test]
    fn bad_paces_are_refused_by_name() {
        assert!(validate(Some(0.0)).unwrap_err().contains("--pace 0"));
        assert!(validate(Some(f64::NAN)).is_err());
        assert!(validate(Some(2.0)).is_ok() && validate(None).is_ok());
    }
}
