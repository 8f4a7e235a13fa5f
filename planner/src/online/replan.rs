//! Planning inside the loop: forecasts and robot snapshots become a flat problem, the current
//! plan is re-evaluated on it (η*_t), and a search replaces the plan when Alg. 2 says so.

use super::{
    OnlineError, OnlinePlanner, ReplanEvent, ReplanProtocol, ReplanReason, RobotId, StepEvent,
    TargetId,
};
use crate::batch::{self, BuildOptions, Objective, PlanningProblem, RobotSnapshot};
use crate::mcts::SearchResult;
use crate::mission::SubtaskStatus;
use crate::predict::Forecast;
use gpu_rollouts::{Assignment, PlanRequest};

impl OnlinePlanner<'_> {
    /// Forecasts of every target at step `k` from the histories.
    pub(super) fn forecasts(&self, k: usize) -> Vec<Forecast> {
        self.forecaster
            .forecasts(self.ctx.scenario, k, &self.targets)
    }

    pub(super) fn snapshots(&self, t: f64, forecasts: &[Forecast]) -> Vec<RobotSnapshot> {
        let dt = self.ctx.scenario.params.dt;
        let mut snaps: Vec<RobotSnapshot> = (0..self.ctx.scenario.robots.len())
            .map(|n| RobotSnapshot {
                alive: self.fleet.alive(RobotId(n)) && self.fleet.seen(RobotId(n)),
                free_at: t,
                free_position: self.fleet.position(RobotId(n)),
            })
            .collect();
        for s in &self.mission.subtasks {
            if let SubtaskStatus::InProgress { start, robots, .. } = &s.status {
                let end = start + self.ctx.scenario.collaborations[s.collaboration].duration;
                let h = ((end - t) / dt).round().max(1.0) as usize;
                let f = &forecasts[s.target];
                let pos = f
                    .path
                    .get(h - 1)
                    .or(f.path.last())
                    .copied()
                    .unwrap_or(f.origin);
                for &n in robots {
                    snaps[n].free_at = end;
                    snaps[n].free_position = pos;
                }
            }
        }
        snaps
    }

    /// Whether target `m` is a moving target not observed yet (its subtasks wait).
    pub(super) fn unseen(&self, m: usize) -> bool {
        !self.ctx.scenario.targets[m].is_static() && self.targets.history(TargetId(m)).is_empty()
    }

    /// The pending subtasks that can be planned now: not those on a target not observed yet,
    /// nor those after them in the precedence order.
    pub(super) fn plannable(&self) -> Vec<usize> {
        let pending = self.mission.pending();
        let mut waiting: std::collections::BTreeSet<usize> = pending
            .iter()
            .copied()
            .filter(|&id| self.unseen(self.mission.subtasks[id].target))
            .collect();
        loop {
            let before = waiting.len();
            for &id in &pending {
                if !waiting.contains(&id)
                    && self.mission.predecessors(id).any(|p| waiting.contains(&p))
                {
                    waiting.insert(id);
                }
            }
            if waiting.len() == before {
                break;
            }
        }
        pending
            .into_iter()
            .filter(|id| !waiting.contains(id))
            .collect()
    }

    /// Reports, once per target, that pending subtasks wait for its first observation.
    pub(super) fn report_awaited(&mut self, t: f64) {
        for m in 0..self.ctx.scenario.targets.len() {
            if self.targets.get(TargetId(m)).awaited || !self.unseen(m) {
                continue;
            }
            let subtasks = self
                .mission
                .pending()
                .into_iter()
                .filter(|&id| self.mission.subtasks[id].target == m)
                .count();
            if subtasks > 0 {
                self.targets.mark_awaited(TargetId(m));
                self.events.push(StepEvent::TargetAwaited {
                    time: t,
                    target: m,
                    subtasks,
                });
            }
        }
    }

    /// Builds the problem at `t` on fresh sample offsets (a new plan will be searched).
    pub(super) fn build(
        &mut self,
        t: f64,
        forecasts: &[Forecast],
    ) -> Result<PlanningProblem, OnlineError> {
        let seed = self.plan.next_search_seed(self.ctx.opts.mcts.seed);
        self.build_with_seed(t, forecasts, seed)
    }

    /// Builds the problem at `t` on the current plan's sample offsets when it has a plan
    /// (common random numbers), else on fresh ones.
    pub(super) fn build_for_current(
        &mut self,
        t: f64,
        forecasts: &[Forecast],
    ) -> Result<PlanningProblem, OnlineError> {
        match self.plan.seed {
            Some(seed) if !self.plan.steps.is_empty() => self.build_with_seed(t, forecasts, seed),
            _ => self.build(t, forecasts),
        }
    }

    pub(super) fn build_with_seed(
        &mut self,
        t: f64,
        forecasts: &[Forecast],
        seed: u64,
    ) -> Result<PlanningProblem, OnlineError> {
        let snaps = self.snapshots(t, forecasts);
        let opts = BuildOptions {
            t0: t,
            seed,
            use_regions: self.ctx.opts.use_regions,
            weighted: self.ctx.opts.weighted,
            execution: self.ctx.opts.execution,
            objective: self.ctx.opts.objective,
            rollout: self.ctx.opts.rollout,
        };
        batch::build_for(
            self.ctx.scenario,
            &self.mission,
            self.plannable(),
            &snaps,
            forecasts,
            &self.ctx.map,
            &opts,
        )
        .map_err(OnlineError::from)
    }

    /// The current plan as assignments of `pp`, if every step is still feasible.
    pub(super) fn current_assignments(&self, pp: &PlanningProblem) -> Option<Vec<Assignment>> {
        let mut out = Vec::new();
        for (id, group) in &self.plan.steps {
            let Some(j) = pp.subtask_ids.iter().position(|x| x == id) else {
                continue; // started or done since
            };
            let s = &pp.problem.subtasks[j];
            let members = gpu_rollouts::group_of(group.iter().map(|(n, _)| *n));
            let g = (s.group_start..s.group_start + s.group_count)
                .find(|&g| pp.problem.groups[g as usize] == members)?;
            out.push(Assignment {
                subtask: j as u16,
                group: g,
            });
        }
        (out.len() == pp.subtask_ids.len()).then_some(out)
    }

    /// The current plan's (η*_t, mean) on `pp`, over every subtask not done
    /// ([`OnlinePlanner::whole_plan_value`]).
    pub(super) fn evaluate(
        &self,
        pp: &PlanningProblem,
        assigned: Vec<Assignment>,
    ) -> Result<(f64, f64), OnlineError> {
        let out = self
            .ctx
            .backend
            .run(&pp.problem, &[PlanRequest { assigned, seed: 0 }])?;
        Ok((
            self.whole_plan_value(pp, out[0].cvar as f64),
            self.whole_plan_value(pp, out[0].mean as f64),
        ))
    }

    /// Weight of a mission subtask in the objective (its task's priority when the run
    /// optimises the weighted makespan).
    pub(super) fn weight_of(&self, id: usize) -> f64 {
        if self.ctx.opts.weighted {
            self.mission.tasks[self.mission.subtasks[id].task].priority
        } else {
            1.0
        }
    }

    /// The objective's units that are not done but have no work in `planned` (the mission
    /// subtasks of a problem), as fixed remaining terms at `t`: (Σ w·(end − t)⁺, Σ w). Per
    /// subtask, those in progress; per task, the tasks whose only work left is in progress (a
    /// task with a subtask in `planned` carries its work in progress as the problem's floor).
    pub(super) fn fixed_terms(&self, t: f64, planned: &[usize]) -> (f64, f64) {
        let mut ends: std::collections::BTreeMap<usize, (f64, f64)> = Default::default();
        for (id, s) in self.mission.subtasks.iter().enumerate() {
            if let SubtaskStatus::InProgress { start, .. } = &s.status {
                if self.mission.tasks[s.task].cancelled {
                    continue;
                }
                let end = start + self.ctx.scenario.collaborations[s.collaboration].duration;
                let (unit, w) = match self.ctx.opts.objective {
                    Objective::Subtasks => (id, self.weight_of(id)),
                    Objective::Tasks => (s.task, self.weight_of(id)),
                };
                let slot = ends.entry(unit).or_insert((end, w));
                slot.0 = slot.0.max(end);
            }
        }
        if self.ctx.opts.objective == Objective::Tasks {
            for &id in planned {
                ends.remove(&self.mission.subtasks[id].task);
            }
        }
        ends.values().fold((0.0, 0.0), |(sum, weight), &(end, w)| {
            (sum + w * (end - t).max(0.0), weight + w)
        })
    }

    /// Weight of the objective's units not done that have work in progress or plannable:
    /// what eq. (8) rescales over.
    fn live_weight(&self) -> f64 {
        let plannable = self.plannable();
        let live = |id: usize| {
            matches!(
                self.mission.subtasks[id].status,
                SubtaskStatus::InProgress { .. }
            ) && !self.mission.tasks[self.mission.subtasks[id].task].cancelled
                || plannable.contains(&id)
        };
        match self.ctx.opts.objective {
            Objective::Subtasks => (0..self.mission.subtasks.len())
                .filter(|&id| live(id))
                .map(|id| self.weight_of(id))
                .sum(),
            Objective::Tasks => {
                let tasks: std::collections::BTreeMap<usize, f64> =
                    (0..self.mission.subtasks.len())
                        .filter(|&id| live(id))
                        .map(|id| (self.mission.subtasks[id].task, self.weight_of(id)))
                        .collect();
                tasks.values().sum()
            }
        }
    }

    /// Turns a value of `pp`'s objective (the weighted average over its pending subtasks, or
    /// over the tasks they belong to, of the remaining time to their end) into the same
    /// average over every unit not done, the work in progress entering as fixed remaining
    /// terms. The map is affine and increasing, so it carries CVaR and mean over exactly, and
    /// η* (which eq. (8) rescales over the units not done) and η*_t always average over the
    /// same set: a subtask that starts moves from the pending terms to the fixed ones without
    /// changing the value.
    pub(super) fn whole_plan_value(&self, pp: &PlanningProblem, pending_value: f64) -> f64 {
        let pending: f64 = if pp.problem.tasks.is_empty() {
            pp.problem.subtasks.iter().map(|s| s.weight as f64).sum()
        } else {
            pp.problem.tasks.iter().map(|t| t.weight as f64).sum()
        };
        let (fixed, fixed_weight) = self.fixed_terms(pp.problem.t0 as f64, &pp.subtask_ids);
        if pending + fixed_weight <= 0.0 {
            return pending_value;
        }
        (pending * pending_value + fixed) / (pending + fixed_weight)
    }

    pub(super) fn adopt(&mut self, pp: &PlanningProblem, result: &SearchResult) {
        self.plan.seed = Some(pp.seed);
        self.plan.steps = result
            .best
            .iter()
            .map(|a| {
                (
                    pp.subtask_ids[a.subtask as usize],
                    pp.groups[a.group as usize].clone(),
                )
            })
            .collect();
        self.plan.eta_star = self.whole_plan_value(pp, result.eta as f64);
    }

    pub(super) fn replan(
        &mut self,
        t: f64,
        k: usize,
        reason: ReplanReason,
        force: bool,
    ) -> Result<(), OnlineError> {
        if self.plannable().is_empty() {
            self.plan.steps.clear();
            return Ok(());
        }
        let forecasts = self.forecasts(k);
        let pp = self.build(t, &forecasts)?;
        let current = self.current_assignments(&pp);
        let scored_current = match &current {
            Some(a) => self.evaluate(&pp, a.clone())?,
            None => (f64::INFINITY, f64::INFINITY),
        };
        self.search_and_adopt(
            t,
            reason,
            force || current.is_none(),
            &pp,
            &forecasts,
            scored_current,
        )
    }

    /// Searches on `pp` and adopts the result when `force`d or better than the current plan's
    /// η*_t on the same problem (`current` = its (η*_t, mean), ∞ when there is none).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn search_and_adopt(
        &mut self,
        t: f64,
        reason: ReplanReason,
        force: bool,
        pp: &PlanningProblem,
        forecasts: &[Forecast],
        current: (f64, f64),
    ) -> Result<(), OnlineError> {
        let (eta_current, mean_current) = current;
        self.events.push(StepEvent::Forecasts {
            time: t,
            forecasts: forecasts.to_vec(),
        });
        let mut params = self.ctx.opts.mcts.clone();
        params.seed ^= self.plan.searches;
        let started = std::time::Instant::now();
        let result = crate::baselines::search(
            self.ctx.opts.search,
            &pp.problem,
            &pp.vstar,
            self.ctx.backend,
            &params,
        )?;
        let eta_new = self.whole_plan_value(pp, result.eta as f64);
        let adopted = force || eta_new < eta_current;
        if adopted {
            self.adopt(pp, &result);
        }
        // Rejected: the current plan and its η* stay (Alg. 2); η* keeps decreasing with time.
        self.plan.replans.push(ReplanEvent {
            time: t,
            reason,
            adopted,
            nodes: result.nodes,
            eta_new,
            mean_new: self.whole_plan_value(pp, result.mean as f64),
            eta_current,
            mean_current,
            pending: pp.subtask_ids.len(),
            search_s: started.elapsed().as_secs_f64(),
        });
        if let Some(event) = self.plan.replans.last() {
            self.events.push(StepEvent::Replanned {
                event: event.clone(),
                plan: self.plan.steps.clone(),
            });
        }
        Ok(())
    }

    pub(super) fn maybe_replan(&mut self, t: f64, k: usize) -> Result<(), OnlineError> {
        if self.plannable().is_empty() {
            return Ok(());
        }
        if let Some(period) = self.ctx.opts.periodic {
            if t - self.plan.last_periodic >= period - 1e-9 {
                self.plan.last_periodic = t;
                return self.replan(t, k, ReplanReason::Periodic, false);
            }
            return Ok(());
        }
        let forecasts = self.forecasts(k);
        let pp = self.build_for_current(t, &forecasts)?;
        let Some(current) = self.current_assignments(&pp) else {
            return self.search_and_adopt(
                t,
                ReplanReason::RobotFailure,
                true,
                &pp,
                &forecasts,
                (f64::INFINITY, f64::INFINITY),
            );
        };
        if self.ctx.opts.protocol == ReplanProtocol::EventOnly {
            return Ok(());
        }
        let scored = self.evaluate(&pp, current)?;
        if scored.0 > (1.0 + self.ctx.scenario.params.gamma) * self.plan.eta_star {
            // Search on the problem just evaluated: same forecasts, same samples as η*_t.
            self.search_and_adopt(t, ReplanReason::Degradation, false, &pp, &forecasts, scored)?;
        }
        Ok(())
    }

    /// η* −= dt each step; on completions, eq. (8) with Ω_ι already including Ω_c:
    /// η ← η·r/(r − c), r the (weight of the) subtasks counted before. The subtasks counted
    /// are those η*_t averages over: in progress, or pending and plannable.
    pub(super) fn update_eta(&mut self, completed: &[usize], dt: f64, k: usize) {
        if k == 0 || !self.plan.eta_star.is_finite() {
            return;
        }
        self.plan.eta_star = (self.plan.eta_star - dt).max(0.0);
        if completed.is_empty() {
            return;
        }
        let after = self.live_weight();
        let done: f64 = match self.ctx.opts.objective {
            Objective::Subtasks => completed.iter().map(|&id| self.weight_of(id)).sum(),
            // The tasks this step completed: those of the completed subtasks with nothing
            // left to do.
            Objective::Tasks => {
                let finished: std::collections::BTreeMap<usize, f64> = completed
                    .iter()
                    .map(|&id| (self.mission.subtasks[id].task, self.weight_of(id)))
                    .filter(|&(task, _)| {
                        self.mission.subtasks.iter().all(|s| {
                            s.task != task || matches!(s.status, SubtaskStatus::Done { .. })
                        })
                    })
                    .collect();
                finished.values().sum()
            }
        };
        if after > 0.0 {
            self.plan.eta_star *= (after + done) / after;
        }
    }
}
