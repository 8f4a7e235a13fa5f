//! Plans as the paper writes them (eq. (2)): per-robot timed sequences `(t, action, target)`,
//! and the one-shot initial plan of `umbrella plan` (made by
//! [`crate::online::OnlinePlanner::initial_plan`]).

use gpu_rollouts::sim::nominal_schedule;
use serde::Serialize;

use crate::batch::PlanningProblem;
use crate::mcts::SearchResult;
use crate::scene::Scenario;

/// One step of a robot's local plan.
#[derive(Debug, Clone, Serialize)]
pub struct PlanStep {
    /// Predicted start time, s.
    pub time: f64,
    /// Predicted end time, s.
    pub end: f64,
    /// The robot's action.
    pub action: String,
    /// Target name.
    pub target: String,
    /// The subtask's proposition.
    pub proposition: String,
}

/// A robot's local plan π_n.
#[derive(Debug, Clone, Serialize)]
pub struct RobotPlan {
    /// Robot name.
    pub robot: String,
    /// Timed sequence.
    pub steps: Vec<PlanStep>,
}

/// The result of `umbrella plan`.
#[derive(Debug, Clone, Serialize)]
pub struct InitialPlan {
    /// Scene name.
    pub scene: String,
    /// η*: CVaR_α of the sampled average makespan, s.
    pub eta: f64,
    /// Mean sampled average makespan, s.
    pub mean: f64,
    /// Tree nodes.
    pub nodes: usize,
    /// Iterations.
    pub iterations: usize,
    /// Plans simulated.
    pub simulations: usize,
    /// Of those, the plans the polish of the incumbent simulated.
    pub polish_simulations: usize,
    /// Times the polish improved the incumbent.
    pub polish_improvements: usize,
    /// Time to the first solution, s.
    pub first_solution_s: f64,
    /// Time of the last improvement, s.
    pub last_improvement_s: f64,
    /// Total search time, s.
    pub search_s: f64,
    /// Whether the plan respects the R-poset (precedence and exclusion) on its nominal schedule.
    pub respects_poset: bool,
    /// Per-robot timed sequences.
    pub robots: Vec<RobotPlan>,
}

/// Per-robot timed sequences of a search result, on the predicted paths.
pub fn robot_plans(
    scenario: &Scenario,
    pp: &PlanningProblem,
    result: &SearchResult,
    mission: &crate::mission::Mission,
) -> Vec<RobotPlan> {
    let state = nominal_schedule(&pp.problem, &result.best);
    let mut plans: Vec<RobotPlan> = scenario
        .robots
        .iter()
        .map(|r| RobotPlan {
            robot: r.name.clone(),
            steps: Vec::new(),
        })
        .collect();
    for a in &result.best {
        let j = a.subtask as usize;
        let st = &mission.subtasks[pp.subtask_ids[j]];
        for (n, action) in &pp.groups[a.group as usize] {
            plans[*n].steps.push(PlanStep {
                time: state.start[j] as f64,
                end: state.end[j] as f64,
                action: action.clone(),
                target: scenario.targets[st.target].name.clone(),
                proposition: st.proposition.clone(),
            });
        }
    }
    plans
}

/// Whether a schedule respects precedence (successor starts no earlier) and exclusion (no
/// overlap) of the problem.
pub fn respects_poset(pp: &PlanningProblem, result: &SearchResult) -> bool {
    let state = nominal_schedule(&pp.problem, &result.best);
    let p = &pp.problem;
    (0..p.subtasks.len()).all(|j| {
        let s = &p.subtasks[j];
        let preds_ok = (0..p.subtasks.len())
            .all(|i| s.predecessors & (1 << i) == 0 || state.start[i] <= state.start[j]);
        let excl_ok = (0..p.subtasks.len()).all(|i| {
            s.exclusive & (1 << i) == 0
                || state.end[i] <= state.start[j]
                || state.end[j] <= state.start[i]
        });
        preds_ok && excl_ok
    })
}

impl InitialPlan {
    /// The plan of a t = 0 search: its figures, the poset check and the per-robot sequences.
    pub fn from_search(
        scenario: &Scenario,
        pp: &PlanningProblem,
        result: &SearchResult,
        mission: &crate::mission::Mission,
    ) -> InitialPlan {
        InitialPlan {
            scene: scenario.name.clone(),
            eta: result.eta as f64,
            mean: result.mean as f64,
            nodes: result.nodes,
            iterations: result.iterations,
            simulations: result.simulations,
            polish_simulations: result.polish_simulations,
            polish_improvements: result.polish_improvements,
            first_solution_s: result.first_solution.as_secs_f64(),
            last_improvement_s: result.last_improvement.as_secs_f64(),
            search_s: result.elapsed.as_secs_f64(),
            respects_poset: respects_poset(pp, result),
            robots: robot_plans(scenario, pp, result, mission),
        }
    }
}
