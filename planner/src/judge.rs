//! The independent judge: a plan executed in a simulated world step by step, open loop.
//!
//! The robots observe and move as the world moves them ([`SimWorld`]); a robot has arrived
//! when it is within proximity of its target; a subtask starts once its whole group is there,
//! its predecessors have started, no exclusive subtask is under way and its earliest start has
//! passed; it ends after its duration, and its robots go on to their next subtask. Nothing is
//! replanned, and none of Eval's functions (`gpu_rollouts::sim`'s schedule) decides a time:
//! what a plan is worth here is what the world made of it.

use gpu_rollouts::Assignment;

use crate::batch::PlanningProblem;
use crate::online::{Command, Link, LinkError, SimWorld};

/// What the world made of a plan. Times are mission times, s; `None`: not reached before
/// the world ended.
#[derive(Debug, Clone, PartialEq)]
pub struct JudgedPlan {
    /// Per assignment of the plan, per member of its group (in the group's order): when the
    /// robot first stood within proximity of the target for it.
    pub arrivals: Vec<Vec<Option<f64>>>,
    /// Per subtask of the problem: when it started.
    pub start: Vec<Option<f64>>,
    /// Per subtask of the problem: when it ended.
    pub end: Vec<Option<f64>>,
    /// The weighted average of `end − t0` over the problem's objective (subtasks, or tasks),
    /// when every subtask ended.
    pub average_makespan: Option<f64>,
}

/// Why a plan could not be judged.
#[derive(Debug, thiserror::Error)]
pub enum JudgeError {
    /// The plan does not fit the problem.
    #[error("assignment {index}: subtask {subtask} or group {group} is not in the problem")]
    NotInProblem {
        /// Position in the plan.
        index: usize,
        /// The subtask named.
        subtask: usize,
        /// The group named.
        group: usize,
    },
    /// The world failed.
    #[error(transparent)]
    World(#[from] LinkError),
}

/// Where a subtask stands in the judged execution.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Pending,
    Running { start: f64 },
    Done,
}

/// Executes `plan` (an assignment order on `pp`) in `world` from `pp.problem.t0`, one world
/// step at a time, for at most `max_steps` steps.
pub fn judge_plan(
    pp: &PlanningProblem,
    plan: &[Assignment],
    world: &mut SimWorld,
    dt: f64,
    max_steps: usize,
) -> Result<JudgedPlan, JudgeError> {
    let problem = &pp.problem;
    let (n_subtasks, robots) = (problem.subtasks.len(), problem.robots.len());
    for (index, a) in plan.iter().enumerate() {
        let (subtask, group) = (a.subtask as usize, a.group as usize);
        if subtask >= n_subtasks || group >= problem.groups.len() || group >= pp.groups.len() {
            return Err(JudgeError::NotInProblem {
                index,
                subtask,
                group,
            });
        }
    }
    let prox = problem.proximity as f64 + 1e-9;
    let members: Vec<Vec<usize>> = plan
        .iter()
        .map(|a| problem.group_members(a.group).collect())
        .collect();
    // Each robot's assignments, in plan order, and how far along it is.
    let queues: Vec<Vec<usize>> = (0..robots)
        .map(|n| {
            (0..plan.len())
                .filter(|&i| members[i].contains(&n))
                .collect()
        })
        .collect();
    let mut next = vec![0usize; robots];
    let mut stage = vec![Stage::Pending; n_subtasks];
    let mut arrivals: Vec<Vec<Option<f64>>> = members.iter().map(|g| vec![None; g.len()]).collect();
    let (mut start, mut end) = (vec![None; n_subtasks], vec![None; n_subtasks]);
    let t0 = problem.t0 as f64;
    let first = (t0 / dt).round() as usize;
    for k in first..=first + max_steps {
        let t = k as f64 * dt;
        let obs = world.observe(t)?;
        // Subtasks whose duration elapsed end; their robots move on.
        for (i, a) in plan.iter().enumerate() {
            let j = a.subtask as usize;
            if let Stage::Running { start: s } = stage[j] {
                let e = s + problem.subtasks[j].duration as f64;
                if e <= t + 1e-9 {
                    stage[j] = Stage::Done;
                    end[j] = Some(e);
                    for &n in &members[i] {
                        next[n] += 1;
                    }
                }
            }
        }
        if stage.iter().all(|s| *s == Stage::Done) {
            break;
        }
        let at = |n: usize, m: usize| match (&obs.robots[n], &obs.targets[m]) {
            (Some(p), Some(q)) => (p - q).norm() <= prox,
            _ => false,
        };
        let head = |n: usize| queues[n].get(next[n]).copied();
        // Arrivals: a robot whose next assignment this is, at its target for the first time.
        for (i, a) in plan.iter().enumerate() {
            let m = problem.subtasks[a.subtask as usize].target as usize;
            for (slot, &n) in members[i].iter().enumerate() {
                if arrivals[i][slot].is_none() && head(n) == Some(i) && at(n, m) {
                    arrivals[i][slot] = Some(t);
                }
            }
        }
        // Starts, in plan order.
        let mut started_now: Vec<usize> = Vec::new();
        for (i, a) in plan.iter().enumerate() {
            let j = a.subtask as usize;
            let s = &problem.subtasks[j];
            let m = s.target as usize;
            let ready = stage[j] == Stage::Pending
                && t + 1e-9 >= s.earliest_start as f64
                && members[i].iter().all(|&n| head(n) == Some(i) && at(n, m))
                && bits(s.predecessors).all(|p| stage[p] != Stage::Pending)
                && bits(s.exclusive).all(|o| {
                    !matches!(stage[o], Stage::Running { .. }) && !started_now.contains(&o)
                });
            if ready {
                stage[j] = Stage::Running { start: t };
                start[j] = Some(t);
                started_now.push(j);
            }
        }
        let commands: Vec<Command> = (0..robots)
            .map(|n| match head(n) {
                None => Command::Idle,
                Some(i) => {
                    let j = plan[i].subtask as usize;
                    let (target, subtask) =
                        (problem.subtasks[j].target as usize, pp.subtask_ids[j]);
                    match stage[j] {
                        Stage::Running { .. } => Command::Perform {
                            target,
                            subtask,
                            action: action_of(pp, plan[i].group as usize, n),
                        },
                        _ if at(n, target) => Command::Wait { target, subtask },
                        _ => Command::GoTo { target, subtask },
                    }
                }
            })
            .collect();
        world.dispatch(t, &commands)?;
    }
    let average_makespan = end.iter().all(Option::is_some).then(|| {
        gpu_rollouts::sim::objective(problem, |j| end[j].unwrap_or(f64::NAN) as f32) as f64
    });
    Ok(JudgedPlan {
        arrivals,
        start,
        end,
        average_makespan,
    })
}

/// The set bits of a subtask mask.
fn bits(mut mask: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let i = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            i
        })
    })
}

/// Robot `n`'s action in group `g`.
fn action_of(pp: &PlanningProblem, g: usize, n: usize) -> String {
    pp.groups[g]
        .iter()
        .find(|(r, _)| *r == n)
        .map(|(_, a)| a.clone())
        .unwrap_or_default()
}
