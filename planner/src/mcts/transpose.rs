//! Transpositions: partial assignments that schedule alike share one search node.
//!
//! A subtask's start depends on its group's robots (their earlier subtasks), on its
//! predecessors' starts, and on the exclusive subtasks scheduled before it. So two
//! assignments with the same subtask sequence per robot and the same order among the subtasks
//! that take part in an exclusion give the same nominal schedule and the same schedule in
//! every sampled world, hence the same children and the same values. Their key is a 128-bit
//! hash of exactly that: per robot its sequence, plus the sequence of exclusive subtasks.

use gpu_rollouts::{Assignment, Problem};

/// The key of a node, with what its children's keys are built from.
pub(super) struct NodeKey {
    /// Hash of each robot's subtask sequence (0: none yet).
    robot: Vec<u128>,
    /// Hash of the sequence of assigned subtasks that take part in an exclusion.
    exclusive: u128,
    /// The node's key.
    pub(super) key: u128,
}

/// A 64-bit finaliser (SplitMix64's).
fn mix64(mut x: u64) -> u64 {
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// `h` extended by `item`, as two independent 64-bit halves.
fn extend(h: u128, item: u64) -> u128 {
    let (hi, lo) = ((h >> 64) as u64, h as u64);
    let hi = mix64(hi ^ mix64(item ^ 0x9e37_79b9_7f4a_7c15));
    let lo = mix64(lo.rotate_left(17) ^ item.wrapping_mul(0xd6e8_feb8_6659_fd93) ^ 0x5851_f42d);
    ((hi as u128) << 64) | lo as u128
}

/// What robot `n` with sequence hash `h` adds to a key (nothing before its first subtask).
fn robot_term(n: usize, h: u128) -> u128 {
    if h == 0 { 0 } else { extend(h, n as u64) }
}

fn exclusive_term(h: u128) -> u128 {
    extend(h, u64::MAX)
}

impl NodeKey {
    /// The key of the node reached by `assigned`.
    pub(super) fn of(problem: &Problem, assigned: &[Assignment]) -> NodeKey {
        let mut k = NodeKey {
            robot: vec![0; problem.robots.len()],
            exclusive: 0,
            key: exclusive_term(0),
        };
        for &a in assigned {
            k.key = k.child(problem, a);
            for n in problem.group_members(a.group) {
                k.robot[n] = extend(k.robot[n], a.subtask as u64 + 1);
            }
            if problem.subtasks[a.subtask as usize].exclusive != 0 {
                k.exclusive = extend(k.exclusive, a.subtask as u64 + 1);
            }
        }
        k
    }

    /// The key of this node's child by edge `a`.
    pub(super) fn child(&self, problem: &Problem, a: Assignment) -> u128 {
        let mut key = self.key;
        for n in problem.group_members(a.group) {
            let h = self.robot[n];
            key = key
                .wrapping_sub(robot_term(n, h))
                .wrapping_add(robot_term(n, extend(h, a.subtask as u64 + 1)));
        }
        if problem.subtasks[a.subtask as usize].exclusive != 0 {
            key = key
                .wrapping_sub(exclusive_term(self.exclusive))
                .wrapping_add(exclusive_term(extend(self.exclusive, a.subtask as u64 + 1)));
        }
        key
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gpu_rollouts::sim::{SimState, nominal_schedule};
    use gpu_rollouts::testgen;

    fn schedule_bits(problem: &Problem, state: &SimState) -> Vec<u32> {
        (0..problem.subtasks.len())
            .flat_map(|j| [state.start[j].to_bits(), state.end[j].to_bits()])
            .collect()
    }

    /// Two orders of the same assignments: `plan` and the same edges with the first two
    /// swapped when that is still a valid order.
    fn swapped(problem: &Problem, plan: &[Assignment]) -> Option<Vec<Assignment>> {
        let (a, b) = (*plan.first()?, *plan.get(1)?);
        let pred_b = problem.subtasks[b.subtask as usize].predecessors;
        (pred_b & (1 << a.subtask) == 0).then(|| {
            let mut p = plan.to_vec();
            p.swap(0, 1);
            p
        })
    }

    #[test]
    fn equal_keys_mean_equal_schedules_and_the_incremental_key_is_the_whole_one() {
        let (mut equal, mut differ) = (0, 0);
        for seed in 0..60u32 {
            let problem = testgen::random_problem(seed, 2);
            for plan in testgen::random_plans(&problem, seed, 8) {
                let p = &plan.assigned;
                // The key built edge by edge is the key built at once.
                if let Some((last, head)) = p.split_last() {
                    let parent = NodeKey::of(&problem, head);
                    assert_eq!(parent.child(&problem, *last), NodeKey::of(&problem, p).key);
                }
                let Some(q) = swapped(&problem, p) else {
                    continue;
                };
                let same_key = NodeKey::of(&problem, p).key == NodeKey::of(&problem, &q).key;
                let (sp, sq) = (
                    nominal_schedule(&problem, p),
                    nominal_schedule(&problem, &q),
                );
                if same_key {
                    equal += 1;
                    assert_eq!(
                        schedule_bits(&problem, &sp),
                        schedule_bits(&problem, &sq),
                        "seed {seed}: {p:?} and {q:?} share a key, not a schedule"
                    );
                } else {
                    differ += 1;
                }
            }
        }
        assert!(
            equal > 20 && differ > 20,
            "{equal} transpositions, {differ} others"
        );
    }
}
