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
                self.mission
                    .release(scenario, &task.name, &task.formula, t, task.priority)?;
                self.events.push(StepEvent::Released {
                    time: t,
                    task: task.name.clone(),
                    formula: task.formula.clone(),
                });
                any = true;
            }
        }
        for (i, rule) in scenario.rules.iter().enumerate() {
            if self.releases.take_rule(scenario, i) {
                self.mission
                    .release(scenario, &rule.name, &rule.then, t, rule.priority)?;
                self.events.push(StepEvent::Released {
                    time: t,
                    task: rule.name.clone(),
                    formula: rule.then.clone(),
                });
                any = true;
            }
        }
        for (name, formula, priority) in &obs.submissions {
            // A rejected submission loses nothing already accepted; the link hears why.
            match self.mission.release(scenario, name, formula, t, *priority) {
                Ok(_) => {
                    self.events.push(StepEvent::Released {
                        time: t,
                        task: name.clone(),
                        formula: formula.clone(),
                    });
                    any = true;
                }
                Err(e) => self.events.push(StepEvent::Rejected {
                    time: t,
                    task: name.clone(),
                    error: e.to_string(),
                }),
            }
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
}
