//! Executing the plan: subtasks start when their whole group is at the target (partial
//! synchronisation), finish when their duration elapsed, and every robot gets its command.

use super::{Command, OnlinePlanner, RobotId, StepEvent, TargetId};
use crate::mission::SubtaskStatus;

impl OnlinePlanner<'_> {
    /// Finishes subtasks whose duration elapsed; returns those that finished now.
    pub(super) fn advance_execution(&mut self, t: f64) -> Vec<usize> {
        let mut completed = Vec::new();
        for (i, s) in self.mission.subtasks.iter_mut().enumerate() {
            if let SubtaskStatus::InProgress { start, robots, .. } = &s.status {
                let end = start + self.ctx.scenario.collaborations[s.collaboration].duration;
                if end <= t + 1e-9 {
                    let robots = robots.clone();
                    self.events.push(StepEvent::Completed {
                        time: end,
                        subtask: i,
                        proposition: s.proposition.clone(),
                        robots: robots.clone(),
                    });
                    s.status = SubtaskStatus::Done {
                        start: *start,
                        end,
                        robots,
                    };
                    completed.push(i);
                }
            }
        }
        if !completed.is_empty() {
            self.plan
                .steps
                .retain(|(id, _)| self.mission.subtasks[*id].status == SubtaskStatus::Pending);
        }
        completed
    }

    pub(super) fn in_progress_of(&self, n: usize) -> Option<usize> {
        self.mission.subtasks.iter().position(|s| matches!(&s.status, SubtaskStatus::InProgress { robots, .. } if robots.contains(&n)))
    }

    pub(super) fn start_ready(&mut self, t: f64) {
        let prox = self.ctx.scenario.params.proximity;
        let mut started = Vec::new();
        for (id, group) in &self.plan.steps {
            let s = &self.mission.subtasks[*id];
            let target_pos = self
                .targets
                .position(TargetId(s.target))
                .unwrap_or(self.ctx.scenario.targets[s.target].motion.start());
            let all_here = group.iter().all(|(n, _)| {
                self.fleet.alive(RobotId(*n))
                    && self.in_progress_of(*n).is_none()
                    && self.plan.current_of(RobotId(*n)).map(|c| c.0) == Some(*id)
                    && (self.fleet.position(RobotId(*n)) - target_pos).norm() <= prox + 1e-9
            });
            let preds_started = self
                .mission
                .predecessors(*id)
                .all(|p| self.mission.subtasks[p].status != SubtaskStatus::Pending);
            let exclusive_free = self.mission.exclusive_with(*id).all(|o| {
                !matches!(
                    self.mission.subtasks[o].status,
                    SubtaskStatus::InProgress { .. }
                )
            }) && !started
                .iter()
                .any(|(o, _)| self.mission.exclusive_with(*id).any(|e| e == *o));
            let appeared = self.ctx.scenario.targets[s.target].appears_at <= t;
            if all_here && preds_started && exclusive_free && appeared {
                started.push((*id, group.clone()));
            }
        }
        for (id, group) in started {
            let (robots, actions): (Vec<usize>, Vec<String>) = group.into_iter().unzip();
            self.events.push(StepEvent::Started {
                time: t,
                subtask: id,
                proposition: self.mission.subtasks[id].proposition.clone(),
                robots: robots.clone(),
            });
            self.mission.subtasks[id].status = SubtaskStatus::InProgress {
                start: t,
                robots,
                actions,
            };
            self.plan.steps.retain(|(p, _)| *p != id);
        }
    }

    pub(super) fn commands(&self, _t: f64) -> Vec<Command> {
        let prox = self.ctx.scenario.params.proximity;
        (0..self.ctx.scenario.robots.len())
            .map(|n| {
                if !self.fleet.alive(RobotId(n)) {
                    return Command::Idle;
                }
                if let Some(id) = self.in_progress_of(n) {
                    let s = &self.mission.subtasks[id];
                    let action = match &s.status {
                        SubtaskStatus::InProgress {
                            robots, actions, ..
                        } => robots
                            .iter()
                            .position(|&r| r == n)
                            .map(|i| actions[i].clone())
                            .unwrap_or_default(),
                        _ => String::new(),
                    };
                    return Command::Perform {
                        target: s.target,
                        subtask: id,
                        action,
                    };
                }
                match self.plan.current_of(RobotId(n)) {
                    None => Command::Idle,
                    Some((id, _)) => {
                        let m = self.mission.subtasks[id].target;
                        let at = self
                            .targets
                            .position(TargetId(m))
                            .is_some_and(|p| (self.fleet.position(RobotId(n)) - p).norm() <= prox);
                        if at {
                            Command::Wait {
                                target: m,
                                subtask: id,
                            }
                        } else {
                            Command::GoTo {
                                target: m,
                                subtask: id,
                            }
                        }
                    }
                }
            })
            .collect()
    }
}
