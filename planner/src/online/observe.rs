//! Taking an observation in: target histories (first sightings, stale gaps, jumps), robot
//! positions, failures, and the tasks that become released.

use super::{Observation, OnlineError, OnlinePlanner, RobotId, Sighting, StepEvent, TargetId};
use crate::mission::SubtaskStatus;

impl OnlinePlanner<'_> {
    /// Takes the observation of step `t`: target histories (from the first real position on;
    /// a stale target repeats its last position, filled in by interpolation once it is seen
    /// again; a jump restarts its history), robot positions, events and coverage checks.
    /// Returns whether a robot or target was seen for the first time (or jumped) after the
    /// first step, so that work waiting for it can be planned.
    pub(super) fn ingest(&mut self, t: f64, obs: &Observation) -> bool {
        let scenario = self.ctx.scenario;
        let k = (t / scenario.params.dt).round() as usize;
        let mut newly = false;
        for m in 0..self.targets.len() {
            let target = TargetId(m);
            let observed = obs.targets.get(m).copied().flatten();
            match self.targets.observe(scenario, target, k, observed) {
                None => {}
                Some(Sighting::Acquired) => {
                    self.forecaster.forget(target);
                    self.events
                        .push(StepEvent::TargetAcquired { time: t, target: m });
                    newly |= k > 0;
                }
                Some(Sighting::Jumped { speed, limit }) => {
                    self.forecaster.forget(target);
                    self.events.push(StepEvent::TargetJumped {
                        time: t,
                        target: m,
                        speed,
                        limit,
                    });
                    newly = true;
                }
            }
        }
        if self.fleet.observe(&obs.robots) {
            newly |= k > 0;
        }
        self.releases.observe(&obs.events);
        // Online coverage monitoring: was each target inside the region predicted for now?
        self.forecaster.check_coverage(scenario, k, &self.targets);
        newly
    }

    pub(super) fn apply_failures(&mut self, t: f64, obs: &Observation) -> bool {
        let mut any = false;
        for &n in &obs.failures {
            let Some(robot) = self.ctx.scenario.robots.get(n) else {
                continue;
            };
            if !self.fleet.fail(RobotId(n), &robot.name, t) {
                continue;
            }
            any = true;
            self.events.push(StepEvent::Failed { time: t, robot: n });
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

    pub(super) fn release(&mut self, t: f64, obs: &Observation) -> Result<bool, OnlineError> {
        let scenario = self.ctx.scenario;
        let mut any = false;
        for (i, task) in scenario.tasks.iter().enumerate() {
            if self.releases.take_task(scenario, i, t) {
                any |= self.release_one(t, &task.name, &task.formula, task.priority);
            }
        }
        for (i, rule) in scenario.rules.iter().enumerate() {
            if self.releases.take_rule(scenario, i) {
                any |= self.release_one(t, &rule.name, &rule.then, rule.priority);
            }
        }
        for (name, formula, priority) in &obs.submissions {
            any |= self.release_one(t, name, formula, *priority);
        }
        if !obs.cancellations.is_empty() {
            for task in &mut self.mission.tasks {
                task.cancelled |= obs.cancellations.contains(&task.name);
            }
            let mission = &self.mission;
            self.plan
                .steps
                .retain(|(id, _)| !mission.tasks[mission.subtasks[*id].task].cancelled);
        }
        Ok(any)
    }

    /// Adds one task to the mission and reports it: [`StepEvent::Released`], or
    /// [`StepEvent::Rejected`] with the reason when the mission refuses it (a submission with a
    /// bad formula, a task that no order reconciles with one already released). A refused task
    /// loses nothing already accepted and the run goes on. Returns whether it was added.
    fn release_one(&mut self, t: f64, name: &str, formula: &str, priority: f64) -> bool {
        let scenario = self.ctx.scenario;
        match self.mission.release(scenario, name, formula, t, priority) {
            Ok(_) => {
                self.events.push(StepEvent::Released {
                    time: t,
                    task: name.to_string(),
                    formula: formula.to_string(),
                });
                true
            }
            Err(e) => {
                self.events.push(StepEvent::Rejected {
                    time: t,
                    task: name.to_string(),
                    error: e.to_string(),
                });
                false
            }
        }
    }
}
