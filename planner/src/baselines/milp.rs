//! Task assignment and scheduling as a mixed-integer program (after Luo & Zavlanos 2022),
//! solved with HiGHS.
//!
//! Targets are taken where the problem's tracks start (the baselines freeze them at their last
//! observed position), so travel times are constants: `τ_n(a → b) = max(0, d(a, b) − prox)/v_n`
//! with `d` obstacle-aware for ground robots. Variables and constraints:
//!
//! - `y[j,g] ∈ {0,1}`: group `g` performs subtask `j`; `Σ_g y[j,g] = 1`;
//! - `S_j ≥ 0`: start of `j` relative to `t0`; `z[n,j] = Σ_{g ∋ n} y[j,g]`;
//! - first leg: `S_j ≥ (free_n − t0 + τ_n(start_n → j))·z[n,j]` and `S_j ≥ earliest_j − t0`;
//! - per robot order, for subtasks `i < j` a robot may share: `o[i,j] ∈ {0,1}` and
//!   `S_j ≥ S_i + ρ_i + τ_n(i → j) − M(1 − o) − M(2 − z[n,i] − z[n,j])`, and symmetrically;
//! - precedence `S_j ≥ S_i`; exclusion with `e[i,j]`: `S_j ≥ S_i + ρ_i − M(1 − e)`,
//!   `S_i ≥ S_j + ρ_j − M·e`;
//! - objective: minimise `Σ_j w_j (S_j + ρ_j)`, the weighted average makespan (Luo & Zavlanos
//!   mix travel and completion times; we use the completion times, our objective); with the
//!   per-task objective, `Σ_k w_k C_k` with `C_k ≥ S_j + ρ_j` for the subtasks j of task k
//!   and `C_k ≥ floor_k − t0`.
//!
//! The solution is turned into an assignment order by start time (predecessors first on ties).

use std::time::Instant;

use gpu_rollouts::{Assignment, Backend, Problem};
use highs::{HighsModelStatus, RowProblem, Sense};

use super::evaluate;
use crate::mcts::{MctsParams, SearchError, SearchResult};

fn travel(problem: &Problem, n: usize, from: [f32; 2], to: [f32; 2]) -> f64 {
    let r = &problem.robots[n];
    let d = if r.ground && !problem.obstacles.edges.is_empty() {
        problem
            .obstacles
            .distance_from(&problem.obstacles.from_source(from), to)
    } else {
        gpu_rollouts::obstacle_map::distance(from, to)
    };
    ((d - problem.proximity).max(0.0) / r.speed) as f64
}

fn target_position(problem: &Problem, j: usize) -> [f32; 2] {
    problem.targets[problem.subtasks[j].target as usize].path[0]
}

/// Solves the MILP within the budget.
pub(super) fn solve(
    problem: &Problem,
    backend: &dyn Backend,
    params: &MctsParams,
) -> Result<SearchResult, SearchError> {
    problem
        .validate()
        .map_err(gpu_rollouts::BackendError::from)?;
    let started = Instant::now();
    let (jn, rn) = (problem.subtasks.len(), problem.robots.len());
    let members = |g: usize| problem.group_members(g as u32);

    // Big-M: longer than any schedule this problem can have.
    let mut big_m = 0.0f64;
    for (j, s) in problem.subtasks.iter().enumerate() {
        let worst_leg = (0..rn)
            .map(|n| {
                travel(
                    problem,
                    n,
                    problem.robots[n].position,
                    target_position(problem, j),
                )
            })
            .chain(
                (0..jn)
                    .flat_map(|i| (0..rn).map(move |n| (i, n)))
                    .map(|(i, n)| {
                        travel(
                            problem,
                            n,
                            target_position(problem, i),
                            target_position(problem, j),
                        )
                    }),
            )
            .fold(0.0, f64::max);
        big_m += s.duration as f64 + worst_leg + (s.earliest_start - problem.t0).max(0.0) as f64;
    }
    big_m += problem
        .robots
        .iter()
        .map(|r| (r.free_at - problem.t0).max(0.0) as f64)
        .fold(0.0, f64::max)
        + 1.0;

    let mut pb = RowProblem::default();
    // HiGHS returns column values in creation order: S_j are columns 0..J, then the y's.
    let start: Vec<_> = problem
        .subtasks
        .iter()
        .map(|s| {
            // Per task, the objective is on the tasks' completion columns (added last).
            let cost = if problem.tasks.is_empty() {
                s.weight as f64
            } else {
                0.0
            };
            pb.add_column(cost, ((s.earliest_start - problem.t0).max(0.0) as f64)..)
        })
        .collect();
    let mut next_col = jn;
    let mut y: Vec<Vec<(usize, highs::Col)>> = Vec::with_capacity(jn);
    let mut y_index: Vec<Vec<(usize, usize)>> = Vec::with_capacity(jn);
    for s in &problem.subtasks {
        let cols = (s.group_start..s.group_start + s.group_count)
            .map(|g| (g as usize, pb.add_integer_column(0.0, 0..=1)))
            .collect::<Vec<_>>();
        y_index.push(
            cols.iter()
                .enumerate()
                .map(|(k, (g, _))| (*g, next_col + k))
                .collect(),
        );
        next_col += cols.len();
        pb.add_row(
            1.0..=1.0,
            cols.iter().map(|(_, c)| (*c, 1.0)).collect::<Vec<_>>(),
        );
        y.push(cols);
    }
    // z[n][j] as (column, coefficient) lists.
    let z = |n: usize, j: usize| -> Vec<(highs::Col, f64)> {
        y[j].iter()
            .filter(|(g, _)| members(*g).any(|m| m == n))
            .map(|(_, c)| (*c, 1.0))
            .collect()
    };
    for (j, &start_j) in start.iter().enumerate() {
        for n in 0..rn {
            let zj = z(n, j);
            if zj.is_empty() {
                continue;
            }
            let r = &problem.robots[n];
            let lead = (r.free_at - problem.t0).max(0.0) as f64
                + travel(problem, n, r.position, target_position(problem, j));
            let mut row = vec![(start_j, 1.0)];
            row.extend(zj.iter().map(|(c, _)| (*c, -lead)));
            pb.add_row(0.0.., row);
        }
    }
    for j in 0..jn {
        for i in 0..jn {
            if problem.subtasks[j].predecessors & (1 << i) != 0 {
                pb.add_row(0.0.., [(start[j], 1.0), (start[i], -1.0)]);
            }
        }
    }
    for i in 0..jn {
        for j in (i + 1)..jn {
            let (si, sj) = (&problem.subtasks[i], &problem.subtasks[j]);
            let (ri, rj) = (si.duration as f64, sj.duration as f64);
            let shared: Vec<usize> = (0..rn)
                .filter(|&n| !z(n, i).is_empty() && !z(n, j).is_empty())
                .collect();
            if !shared.is_empty() {
                let o = pb.add_integer_column(0.0, 0..=1);
                for n in shared {
                    let (pi, pj) = (target_position(problem, i), target_position(problem, j));
                    let (tij, tji) = (travel(problem, n, pi, pj), travel(problem, n, pj, pi));
                    // i before j: S_j − S_i − M·o − M·z_i − M·z_j ≥ ρ_i + τ − 3M
                    let mut row = vec![(start[j], 1.0), (start[i], -1.0), (o, -big_m)];
                    row.extend(z(n, i).into_iter().map(|(c, _)| (c, -big_m)));
                    row.extend(z(n, j).into_iter().map(|(c, _)| (c, -big_m)));
                    pb.add_row((ri + tij - 3.0 * big_m).., row);
                    // j before i: S_i − S_j + M·o − M·z_i − M·z_j ≥ ρ_j + τ − 2M
                    let mut row = vec![(start[i], 1.0), (start[j], -1.0), (o, big_m)];
                    row.extend(z(n, i).into_iter().map(|(c, _)| (c, -big_m)));
                    row.extend(z(n, j).into_iter().map(|(c, _)| (c, -big_m)));
                    pb.add_row((rj + tji - 2.0 * big_m).., row);
                }
            }
            if si.exclusive & (1 << j) != 0 {
                let e = pb.add_integer_column(0.0, 0..=1);
                pb.add_row(
                    (ri - big_m)..,
                    [(start[j], 1.0), (start[i], -1.0), (e, -big_m)],
                );
                pb.add_row(rj.., [(start[i], 1.0), (start[j], -1.0), (e, big_m)]);
            }
        }
    }

    // The per-task objective: C_k ≥ S_j + ρ_j for every subtask j of task k, C_k ≥ its floor,
    // and Σ_k w_k C_k minimised. These columns come after every other one.
    for task in &problem.tasks {
        let c = pb.add_column(
            task.weight as f64,
            ((task.floor - problem.t0).max(0.0) as f64)..,
        );
        for (j, s) in problem.subtasks.iter().enumerate() {
            if task.subtasks & (1 << j) != 0 {
                pb.add_row((s.duration as f64).., [(c, 1.0), (start[j], -1.0)]);
            }
        }
    }

    let mut model = pb.optimise(Sense::Minimise);
    model.make_quiet();
    model.set_option("threads", 1);
    model.set_option("time_limit", params.budget.as_secs_f64().max(0.05));
    let solved = model.solve();
    let status = solved.status();
    if !matches!(
        status,
        HighsModelStatus::Optimal | HighsModelStatus::ReachedTimeLimit
    ) {
        return Err(SearchError::Unavailable(format!(
            "HiGHS found no plan: {status:?}"
        )));
    }
    let solution = solved.get_solution();
    let cols = solution.columns();
    if cols.is_empty() {
        return Err(SearchError::NoPlan);
    }
    let first_solution = started.elapsed();
    let best = order(problem, &cols[..jn], &y_index, cols);
    let (eta, mean) = evaluate(problem, backend, best.clone())?;
    let elapsed = started.elapsed();
    Ok(SearchResult {
        best,
        eta,
        mean,
        nodes: 0,
        iterations: 1,
        simulations: 1,
        polish_simulations: 0,
        polish_samples: 0,
        polish_improvements: 0,
        polish_kicks: 0,
        first_solution,
        last_improvement: elapsed,
        elapsed,
        history: vec![(elapsed, eta)],
    })
}

/// The assignment implied by a MILP solution: each subtask's chosen group, in order of start
/// time, predecessors first on ties.
fn order(
    problem: &Problem,
    starts: &[f64],
    y_index: &[Vec<(usize, usize)>],
    cols: &[f64],
) -> Vec<Assignment> {
    let jn = problem.subtasks.len();
    let group_of = |j: usize| {
        y_index[j]
            .iter()
            .max_by(|a, b| cols[a.1].total_cmp(&cols[b.1]))
            .map_or(problem.subtasks[j].group_start, |(g, _)| *g as u32)
    };
    let mut out = Vec::with_capacity(jn);
    let mut done = 0u64;
    while out.len() < jn {
        let next = (0..jn)
            .filter(|&j| done & (1 << j) == 0 && problem.subtasks[j].predecessors & !done == 0)
            .min_by(|&a, &b| starts[a].total_cmp(&starts[b]).then(a.cmp(&b)));
        let Some(j) = next else { break };
        done |= 1 << j;
        out.push(Assignment {
            subtask: j as u16,
            group: group_of(j),
        });
    }
    out
}
