//! What a run produced: executed subtasks, makespans, the trace check, coverage.

use nalgebra::Point2;

use super::{OnlinePlanner, ReplanEvent};
use crate::mission::SubtaskStatus;

/// An executed subtask for the trace and the Gantt chart.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExecutedSubtask {
    /// Proposition.
    pub proposition: String,
    /// Task name.
    pub task: String,
    /// Start, s.
    pub start: f64,
    /// End, s.
    pub end: f64,
    /// Robot names.
    pub robots: Vec<String>,
}

/// A time the robots were held because planning failed ([`super::PlanningFailure::Hold`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HeldSpan {
    /// When holding began, s.
    pub from: f64,
    /// How long it lasted, s (up to the end of the run if it never resumed).
    pub seconds: f64,
    /// Why planning failed (the last reason the hold gave).
    pub reason: String,
}

/// What a run produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunReport {
    /// Scene name.
    pub scene: String,
    /// Mean over subtasks of their completion time from mission start (weighted by priority
    /// when the run optimised the weighted makespan).
    pub average_makespan: f64,
    /// The paper's T̄: mean over the tasks completed of their completion time from mission
    /// start (the planner optimises the average over subtasks, `average_makespan`).
    #[serde(default)]
    pub task_average_makespan: f64,
    /// Subtasks done.
    pub subtasks_completed: usize,
    /// Subtasks released.
    pub subtasks_total: usize,
    /// Whether every task formula accepts the executed trace, each from its release time on
    /// ([`crate::poset::check_released`]).
    pub trace_accepted: bool,
    /// Replanning events.
    pub replans: Vec<ReplanEvent>,
    /// Completion time per task name.
    pub completion_times: std::collections::BTreeMap<String, f64>,
    /// Executed subtasks.
    pub executed: Vec<ExecutedSubtask>,
    /// Mission time at the end, s.
    pub end_time: f64,
    /// Robots that failed, with the time.
    pub failures: Vec<(String, f64)>,
    /// Every time the robots were held because planning failed, in order.
    pub held: Vec<HeldSpan>,
    /// Realised coverage of the CP regions per target (fraction of checked steps inside).
    pub coverage: Vec<(String, f64)>,
    /// Realised *joint* coverage per target: the fraction of checked predictions whose every
    /// checked step stayed inside the region.
    #[serde(default)]
    pub joint_coverage: Vec<(String, f64)>,
    /// With adaptive regions ([`RunOptions::adaptive`]): each moving target's final working
    /// failure level δ_t.
    #[serde(default)]
    pub adaptive_delta: Vec<(String, f64)>,
    /// Robot positions per step (for plots).
    #[serde(skip)]
    pub robot_tracks: Vec<Vec<Point2<f64>>>,
    /// Target positions per step (for plots).
    #[serde(skip)]
    pub target_tracks: Vec<Vec<Point2<f64>>>,
}

/// The mean of the task completion times (0 when none completed).
pub fn task_average(completion_times: &std::collections::BTreeMap<String, f64>) -> f64 {
    if completion_times.is_empty() {
        0.0
    } else {
        completion_times.values().sum::<f64>() / completion_times.len() as f64
    }
}

impl OnlinePlanner<'_> {
    /// The report of the run so far, ending at `t`.
    pub fn report(&self, t: f64) -> RunReport {
        let target_names: Vec<String> = self
            .ctx
            .scenario
            .targets
            .iter()
            .map(|t| t.name.clone())
            .collect();
        let names = |robots: &[usize]| {
            robots
                .iter()
                .map(|&n| self.ctx.scenario.robots[n].name.clone())
                .collect()
        };
        let mut executed = Vec::new();
        for s in &self.mission.subtasks {
            if let SubtaskStatus::Done { start, end, robots } = &s.status {
                executed.push(ExecutedSubtask {
                    proposition: s.proposition.clone(),
                    task: self.mission.tasks[s.task].name.clone(),
                    start: *start,
                    end: *end,
                    robots: names(robots),
                });
            }
        }
        let (mut sum, mut weights) = (0.0, 0.0);
        for (id, s) in self.mission.subtasks.iter().enumerate() {
            if let SubtaskStatus::Done { end, .. } = s.status {
                let w = self.weight_of(id);
                sum += w * end;
                weights += w;
            }
        }
        let completion_times: std::collections::BTreeMap<String, f64> =
            (0..self.mission.tasks.len())
                .filter_map(|k| {
                    self.mission
                        .task_completion(k)
                        .map(|c| (self.mission.tasks[k].name.clone(), c))
                })
                .collect();
        let task_average_makespan = task_average(&completion_times);
        let trace: Vec<crate::poset::TraceEntry> = executed
            .iter()
            .map(|e| crate::poset::TraceEntry::new([e.proposition.clone()], e.start, e.end))
            .collect();
        let released: Vec<(crate::ltl::CoSafe, f64)> = self
            .mission
            .tasks
            .iter()
            .filter(|t| !t.cancelled)
            .map(|t| (t.formula.clone(), t.release))
            .collect();
        let trace_accepted = self.mission.complete()
            && crate::poset::check_released(&released, &trace).unwrap_or(false);
        RunReport {
            scene: self.ctx.scenario.name.clone(),
            average_makespan: if weights > 0.0 { sum / weights } else { 0.0 },
            task_average_makespan,
            subtasks_completed: executed.len(),
            subtasks_total: self.mission.subtasks.len(),
            trace_accepted,
            replans: self.plan.replans.clone(),
            completion_times,
            executed,
            end_time: t,
            failures: self.fleet.failures().to_vec(),
            held: self.plan.held_spans(t),
            coverage: self.forecaster.coverage().step_coverage(&target_names),
            joint_coverage: self.forecaster.coverage().joint_coverage(&target_names),
            adaptive_delta: self.forecaster.coverage().adaptive_delta(&target_names),
            robot_tracks: self.fleet.tracks(),
            target_tracks: self.targets.tracks(),
        }
    }
}
