//! Taking an observation in: target histories (first sightings, stale gaps, jumps), robot
//! positions, failures, and the tasks that become released.

use nalgebra::Point2;

use super::{CoverageMonitor, Link, Observation, OnlineError, OnlinePlanner, RunEvent};
use crate::mission::SubtaskStatus;

impl OnlinePlanner<'_> {
    /// Starts target `m`'s history afresh at step `k` with position `p` (first sighting or a
    /// jump): predictions made before it are not checked against the new track.
    pub(super) fn restart_history(&mut self, m: usize, k: usize, p: Point2<f64>) {
        self.histories[m] = vec![p];
        self.history_origin[m] = k;
        self.target_tracks[m].push(p);
        self.coverage.forget(m);
    }

    /// Takes the observation of step `t`: target histories (from the first real position on;
    /// a stale target repeats its last position, filled in by interpolation once it is seen
    /// again; a jump restarts its history), robot positions, events and coverage checks.
    /// Returns whether a robot or target was seen for the first time (or jumped) after the
    /// first step, so that work waiting for it can be planned.
    pub(super) fn ingest(&mut self, t: f64, obs: &Observation, link: &mut dyn Link) -> bool {
        let dt = self.scenario.params.dt;
        let k = (t / dt).round() as usize;
        let mut newly = false;
        for m in 0..self.histories.len() {
            let observed = obs.targets.get(m).copied().flatten();
            if self.scenario.targets[m].is_static() {
                // A static target's position is the scene's: known, not invented.
                let p = observed
                    .or_else(|| self.histories[m].last().copied())
                    .unwrap_or_else(|| self.scenario.targets[m].motion.start());
                if self.histories[m].is_empty() {
                    self.history_origin[m] = k;
                }
                self.histories[m].push(p);
                self.target_tracks[m].push(p);
                continue;
            }
            match (observed, self.last_seen[m]) {
                (None, _) => {
                    // Stale: hold the last known position (nothing while never seen).
                    if let Some(&last) = self.histories[m].last() {
                        self.histories[m].push(last);
                        self.target_tracks[m].push(last);
                    }
                }
                (Some(p), None) => {
                    self.restart_history(m, k, p);
                    link.report(&RunEvent::TargetAcquired { time: t, target: m });
                    newly |= k > 0;
                }
                (Some(p), Some((k0, p0))) => {
                    let gap = k.saturating_sub(k0).max(1);
                    let elapsed = gap as f64 * dt;
                    let distance = (p - p0).norm();
                    let limit = crate::tracking::MotionLimit::for_role(
                        self.scenario,
                        crate::tracking::Role::Target(m),
                    );
                    if limit.is_jump(distance, elapsed) {
                        self.restart_history(m, k, p);
                        link.report(&RunEvent::TargetJumped {
                            time: t,
                            target: m,
                            speed: distance / elapsed,
                            limit: limit.speed,
                        });
                        newly = true;
                    } else {
                        // Steps k0+1 … k−1 repeated p0 while stale: interpolate them.
                        let origin = self.history_origin[m];
                        for j in 1..gap {
                            let at = p0 + (p - p0) * (j as f64 / gap as f64);
                            if let Some(h) = self.histories[m].get_mut(k0 + j - origin) {
                                *h = at;
                            }
                        }
                        self.histories[m].push(p);
                        self.target_tracks[m].push(p);
                    }
                }
            }
            if observed.is_some() {
                self.last_seen[m] = observed.map(|p| (k, p));
            }
        }
        for (n, p) in obs.robots.iter().enumerate().take(self.robot_pos.len()) {
            if let Some(p) = p {
                self.robot_pos[n] = *p;
                if !self.robot_seen[n] {
                    self.robot_seen[n] = true;
                    newly |= k > 0;
                }
            }
            self.robot_tracks[n].push(self.robot_pos[n]);
        }
        self.observed.extend(obs.events.iter().cloned());
        // Online coverage monitoring: was each target inside the region predicted for now?
        self.coverage
            .resolve(k, &self.histories, &self.history_origin);
        if CoverageMonitor::due(k, dt) {
            let forecasts = self.forecasts(k);
            let (scenario, histories) = (self.scenario, &self.histories);
            self.coverage
                .remember(k, dt, scenario.horizon_steps(), &forecasts, |m| {
                    !scenario.targets[m].is_static() && !histories[m].is_empty()
                });
        }
        newly
    }

    pub(super) fn apply_failures(
        &mut self,
        t: f64,
        obs: &Observation,
        link: &mut dyn Link,
    ) -> bool {
        let mut any = false;
        for &n in &obs.failures {
            if n >= self.alive.len() || !self.alive[n] {
                continue;
            }
            self.alive[n] = false;
            any = true;
            link.report(&RunEvent::Failed { time: t, robot: n });
            self.failures
                .push((self.scenario.robots[n].name.clone(), t));
            for s in &mut self.mission.subtasks {
                if let SubtaskStatus::InProgress { robots, .. } = &s.status
                    && robots.contains(&n)
                {
                    s.status = SubtaskStatus::Pending;
                }
            }
        }
        any
    }

    pub(super) fn release(
        &mut self,
        t: f64,
        obs: &Observation,
        link: &mut dyn Link,
    ) -> Result<bool, OnlineError> {
        let mut any = false;
        for (i, task) in self.scenario.tasks.iter().enumerate() {
            if !self.released_tasks[i] && task.release <= t + 1e-9 {
                self.released_tasks[i] = true;
                self.mission
                    .release(self.scenario, &task.name, &task.formula, t, task.priority)?;
                link.report(&RunEvent::Released {
                    time: t,
                    task: &task.name,
                    formula: &task.formula,
                });
                any = true;
            }
        }
        for (i, rule) in self.scenario.rules.iter().enumerate() {
            if !self.fired_rules[i] && rule.when.iter().all(|w| self.observed.contains(w)) {
                self.fired_rules[i] = true;
                self.mission
                    .release(self.scenario, &rule.name, &rule.then, t, rule.priority)?;
                link.report(&RunEvent::Released {
                    time: t,
                    task: &rule.name,
                    formula: &rule.then,
                });
                any = true;
            }
        }
        for (name, formula, priority) in &obs.submissions {
            // A rejected submission loses nothing already accepted; the link hears why.
            match self
                .mission
                .release(self.scenario, name, formula, t, *priority)
            {
                Ok(_) => {
                    link.report(&RunEvent::Released {
                        time: t,
                        task: name,
                        formula,
                    });
                    any = true;
                }
                Err(e) => link.report(&RunEvent::Rejected {
                    time: t,
                    task: name,
                    error: &e.to_string(),
                }),
            }
        }
        if !obs.cancellations.is_empty() {
            for task in &mut self.mission.tasks {
                task.cancelled |= obs.cancellations.contains(&task.name);
            }
            let mission = &self.mission;
            self.plan
                .retain(|(id, _)| !mission.tasks[mission.subtasks[*id].task].cancelled);
        }
        Ok(any)
    }
}
