//! Expansion of a node (Alg. 1): per ready subtask, the children worth simulating and their
//! CP metric ζ (eq. 5), without scheduling each group on its own.
//!
//! A robot's arrival at a subtask's target depends on the robot and the parent's schedule, not
//! on the group it joins, so each capable robot's arrival is computed once per target. A
//! group's start is then the latest arrival of its members pushed by precedence and exclusion,
//! and its ζ is the parent's terms plus the child's own: adding a subtask changes no other
//! subtask's end time, nor whether it is a key subtask. The arithmetic is the same, in the same
//! order, as [`super::zeta`] on the child's nominal schedule, so the kept children are exactly
//! those of scheduling every group (a test below checks it against that enumeration).

use gpu_rollouts::sim::{Sample, SimState, arrival, start_time};
use gpu_rollouts::{Assignment, Problem};

use super::{key_subtasks, key_term, ready_subtasks};

/// What a child's ζ takes from its parent's assignment.
struct ParentTerms {
    /// Σ (end − t0) over the parent's subtasks, summed in assignment order.
    end_sum: f32,
    /// The uncertainty term of each key subtask of the parent, in assignment order.
    key_terms: Vec<f32>,
    /// Some key subtask of the parent has a slowest robot not faster than v* (ζ = ∞).
    infinite: bool,
    /// Robots that already have a subtask in the parent's assignment.
    busy: Vec<bool>,
    /// Subtasks in the parent's assignment.
    count: usize,
}

impl ParentTerms {
    fn new(problem: &Problem, vstar: &[f32], assigned: &[Assignment], state: &SimState) -> Self {
        let mut end_sum = 0.0f32;
        for a in assigned {
            end_sum += state.end[a.subtask as usize] - problem.t0;
        }
        let (keys, busy) = key_subtasks(problem, assigned);
        let mut key_terms = Vec::new();
        let mut infinite = false;
        for a in assigned {
            if keys & (1 << a.subtask) != 0 {
                match key_term(problem, vstar, *a, state.end[a.subtask as usize]) {
                    Some(term) => key_terms.push(term),
                    None => infinite = true,
                }
            }
        }
        ParentTerms {
            end_sum,
            key_terms,
            infinite,
            busy,
            count: assigned.len(),
        }
    }

    /// ζ of the parent's assignment plus `a`, which ends at `end`.
    fn child_zeta(&self, problem: &Problem, vstar: &[f32], a: Assignment, end: f32) -> f32 {
        if self.infinite {
            return f32::INFINITY;
        }
        let mut sum = self.end_sum + (end - problem.t0);
        for term in &self.key_terms {
            sum += term;
        }
        // The child is a key subtask when it is the first of every robot of its group.
        if problem.group_members(a.group).all(|n| !self.busy[n]) {
            match key_term(problem, vstar, a, end) {
                Some(term) => sum += term,
                None => return f32::INFINITY,
            }
        }
        sum / (self.count + 1) as f32
    }
}

/// The children of a node whose assignment is `assigned` and nominal schedule `state`: per
/// ready subtask, the group with the smallest finite ζ (the first on ties), or with
/// `zeta_filter` off every group with a finite ζ. Appends `(edge, ζ)` to `out`.
pub(super) fn scored_children(
    problem: &Problem,
    vstar: &[f32],
    assigned: &[Assignment],
    state: &SimState,
    zeta_filter: bool,
    out: &mut Vec<(Assignment, f32)>,
) {
    let terms = ParentTerms::new(problem, vstar, assigned, state);
    let robots = problem.robots.len();
    // Each robot's arrival at each target, computed when first needed.
    let mut arrivals = vec![f32::NAN; robots * problem.targets.len()];
    for j in ready_subtasks(problem, state.scheduled) {
        let s = &problem.subtasks[j];
        let m = s.target as usize;
        let at_target = &mut arrivals[m * robots..(m + 1) * robots];
        let mut best: Option<(Assignment, f32)> = None;
        for g in s.group_start..s.group_start + s.group_count {
            let mut latest = problem.t0;
            for n in problem.group_members(g) {
                if at_target[n].is_nan() {
                    at_target[n] = arrival(
                        problem,
                        n,
                        state.position[n],
                        state.free_at[n],
                        m,
                        Sample::NONE,
                    );
                }
                latest = latest.max(at_target[n]);
            }
            let end = start_time(problem, state, j, latest) + s.duration;
            let a = Assignment {
                subtask: j as u16,
                group: g,
            };
            let z = terms.child_zeta(problem, vstar, a, end);
            if !z.is_finite() {
                continue; // Remark 1: never simulated
            }
            if !zeta_filter {
                out.push((a, z));
            } else if best.is_none_or(|b| z < b.1) {
                best = Some((a, z));
            }
        }
        out.extend(best);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcts::zeta;
    use gpu_rollouts::sim::{apply, nominal_schedule};
    use gpu_rollouts::testgen;

    /// Expansion as first written: every group scheduled on a copy of the parent's state, ζ
    /// computed on the child's schedule.
    fn every_group_scheduled(
        problem: &Problem,
        vstar: &[f32],
        assigned: &[Assignment],
        zeta_filter: bool,
    ) -> Vec<(Assignment, f32)> {
        let parent = nominal_schedule(problem, assigned);
        let mut kept = Vec::new();
        for j in ready_subtasks(problem, parent.scheduled) {
            let s = &problem.subtasks[j];
            let mut best: Option<(Assignment, f32)> = None;
            for g in s.group_start..s.group_start + s.group_count {
                let a = Assignment {
                    subtask: j as u16,
                    group: g,
                };
                let mut state = parent.clone();
                apply(problem, &mut state, a);
                let mut child = assigned.to_vec();
                child.push(a);
                let z = zeta(problem, vstar, &child, &state);
                if !z.is_finite() {
                    continue;
                }
                if !zeta_filter {
                    kept.push((a, z));
                } else if best.is_none_or(|b| z < b.1) {
                    best = Some((a, z));
                }
            }
            kept.extend(best);
        }
        kept
    }

    #[test]
    fn cached_arrivals_keep_exactly_the_children_of_scheduling_every_group() {
        let mut compared = 0;
        for seed in 0..40u32 {
            let problem = if seed % 2 == 0 {
                testgen::random_problem(seed, 4)
            } else {
                testgen::wide_problem(seed, 4)
            };
            // v* per target: some groups become too slow (ζ = ∞), others stay.
            let vstar: Vec<f32> = problem
                .targets
                .iter()
                .enumerate()
                .map(|(m, t)| t.max_speed * if m % 3 == 0 { 1.5 } else { 0.5 })
                .collect();
            for plan in testgen::random_plans(&problem, seed, 6) {
                for zeta_filter in [true, false] {
                    let want = every_group_scheduled(&problem, &vstar, &plan.assigned, zeta_filter);
                    let state = nominal_schedule(&problem, &plan.assigned);
                    let mut got = Vec::new();
                    scored_children(
                        &problem,
                        &vstar,
                        &plan.assigned,
                        &state,
                        zeta_filter,
                        &mut got,
                    );
                    let bits = |v: &[(Assignment, f32)]| -> Vec<(Assignment, u32)> {
                        v.iter().map(|(a, z)| (*a, z.to_bits())).collect()
                    };
                    assert_eq!(bits(&got), bits(&want), "seed {seed}, plan {plan:?}");
                    compared += want.len();
                }
            }
        }
        assert!(compared > 500, "too few children compared: {compared}");
    }
}
