//! Flattening: a [`Problem`] as the kernels read it, one storage buffer of 32-bit words plus
//! the `Params` uniform ([`FlatProblem`]), and the packing of assignments into words.

use crate::layout::{
    BOX_WORDS, EDGE_WORDS, GROUP_WORDS, LEG_WORDS, NODE_WORDS, OFFSET_WORDS, Params, ROBOT_WORDS,
    SUBTASK_WORDS, TASK_WORDS, TRACK_WORDS,
};
use crate::problem::{Assignment, Problem};

/// The problem as the kernels read it: one array of 32-bit words plus the uniform header.
///
/// Segments (offsets in words are in the header): robots `x, y, speed, free_at, ground` ·
/// subtasks `target, duration, weight, earliest_start, pred.lo, pred.hi, excl.lo, excl.hi,
/// group_start, group_count` · groups `first, count, run_end` · group members (robot indices) · tracks `x, y, radius` per target and step ·
/// `max_speed` per target · edges `x0, y0, x1, y1` · polygon boxes (`BOX_WORDS`) · nodes `x, y` · node distances (row-major)
/// · sample offsets `x, y` per sample and target (then their residual paths) · tasks · under
/// rendezvous execution, the first legs per robot and target ([`LEG_WORDS`] each).
#[derive(Debug, Clone, PartialEq)]
pub struct FlatProblem {
    /// The words of the problem buffer.
    pub words: Vec<u32>,
    /// The `Params` uniform without the per-chunk fields (`n_plans`, strides).
    pub params: Params,
}

impl FlatProblem {
    /// Flattens `problem` (which must be valid).
    pub fn new(problem: &Problem) -> FlatProblem {
        let mut flat = FlatProblem::before_legs(problem);
        flat.add_legs(problem);
        flat
    }

    /// Adds the first legs (`sim::first_legs`, under rendezvous execution) to a problem
    /// flattened up to them, and pads the buffer (a binding may not be empty).
    pub(super) fn add_legs(&mut self, problem: &Problem) {
        let f = |x: f32| x.to_bits();
        if problem.execution == crate::problem::Execution::Rendezvous {
            for (free, leg) in crate::sim::first_legs(problem) {
                let record: [u32; LEG_WORDS] = [
                    f(leg.q[0]),
                    f(leg.q[1]),
                    f(leg.reached),
                    u32::from(leg.senses),
                    f(free),
                ];
                self.words.extend(record);
            }
        }
        self.words.resize(self.words.len().max(4), 0);
    }

    /// `problem` flattened up to the first legs, which depend on nothing else: the words
    /// before them and the uniform.
    pub(super) fn before_legs(problem: &Problem) -> FlatProblem {
        let mut w: Vec<u32> = Vec::new();
        let f = |x: f32| x.to_bits();
        let off_robots = w.len();
        for r in &problem.robots {
            let record: [u32; ROBOT_WORDS] = [
                f(r.position[0]),
                f(r.position[1]),
                f(r.speed),
                f(r.free_at),
                r.ground as u32,
            ];
            w.extend(record);
        }
        let off_subtasks = w.len();
        for s in &problem.subtasks {
            let record: [u32; SUBTASK_WORDS] = [
                s.target,
                f(s.duration),
                f(s.weight),
                f(s.earliest_start),
                s.predecessors as u32,
                (s.predecessors >> 32) as u32,
                s.exclusive as u32,
                (s.exclusive >> 32) as u32,
                s.group_start,
                s.group_count,
            ];
            w.extend(record);
        }
        let off_groups = w.len();
        let mut first = 0;
        let runs = crate::sim::GroupRuns::new(problem);
        for (k, g) in problem.groups.iter().enumerate() {
            let record: [u32; GROUP_WORDS] = [first, g.len() as u32, runs.end(k)];
            w.extend(record);
            first += g.len() as u32;
        }
        let off_members = w.len();
        for g in &problem.groups {
            w.extend(g);
        }
        let off_tracks = w.len();
        for t in &problem.targets {
            for (p, r) in t.path.iter().zip(&t.radius) {
                let record: [u32; TRACK_WORDS] = [f(p[0]), f(p[1]), f(*r)];
                w.extend(record);
            }
        }
        let off_max_speed = w.len();
        w.extend(problem.targets.iter().map(|t| f(t.max_speed)));
        let off_edges = w.len();
        for e in &problem.obstacles.edges {
            let record: [u32; EDGE_WORDS] = e.map(f);
            w.extend(record);
        }
        let off_boxes = w.len();
        let boxes = problem.obstacles.polygon_boxes();
        for (bbox, edges) in &boxes {
            let record: [u32; BOX_WORDS] = [
                f(bbox[0]),
                f(bbox[1]),
                f(bbox[2]),
                f(bbox[3]),
                edges.start as u32,
                edges.len() as u32,
            ];
            w.extend(record);
        }
        let off_nodes = w.len();
        for n in &problem.obstacles.nodes {
            let record: [u32; NODE_WORDS] = [f(n[0]), f(n[1])];
            w.extend(record);
        }
        let off_dist = w.len();
        w.extend(problem.obstacles.dist.iter().map(|x| f(*x)));
        let off_offsets = w.len();
        // The residual paths follow the samples: a sample names its path by the word where it
        // starts (`steps` points of two words each).
        let off_residuals = off_offsets + problem.sample_offsets.len() * OFFSET_WORDS;
        let path_words = problem.steps() * 2;
        for (i, o) in problem.sample_offsets.iter().enumerate() {
            let residual = match problem.sample_residuals.get(i) {
                Some(&r) if r != crate::problem::NO_RESIDUAL => {
                    (off_residuals + r as usize * path_words) as u32
                }
                _ => crate::problem::NO_RESIDUAL,
            };
            let record: [u32; OFFSET_WORDS] = [f(o[0]), f(o[1]), residual];
            w.extend(record);
        }
        debug_assert_eq!(w.len(), off_residuals);
        for path in &problem.residual_paths {
            w.extend(path.iter().flat_map(|p| [f(p[0]), f(p[1])]));
        }
        let off_tasks = w.len();
        for t in &problem.tasks {
            let record: [u32; TASK_WORDS] = [
                f(t.weight),
                f(t.floor),
                t.subtasks as u32,
                (t.subtasks >> 32) as u32,
            ];
            w.extend(record);
        }
        let off_legs = w.len();
        let u = |x: usize| x as u32;
        let params = Params {
            t0: problem.t0,
            dt: problem.dt,
            proximity: problem.proximity,
            alpha: problem.alpha,
            epsilon: problem.epsilon,
            n_robots: u(problem.robots.len()),
            n_subtasks: u(problem.subtasks.len()),
            n_targets: u(problem.targets.len()),
            steps: u(problem.steps()),
            n_nodes: u(problem.obstacles.nodes.len()),
            n_edges: u(problem.obstacles.edges.len()),
            samples: problem.samples,
            off_robots: u(off_robots),
            off_subtasks: u(off_subtasks),
            off_groups: u(off_groups),
            off_members: u(off_members),
            off_tracks: u(off_tracks),
            off_max_speed: u(off_max_speed),
            off_edges: u(off_edges),
            n_boxes: u(boxes.len()),
            off_boxes: u(off_boxes),
            off_nodes: u(off_nodes),
            off_dist: u(off_dist),
            off_offsets: u(off_offsets),
            n_tasks: u(problem.tasks.len()),
            sensing_radius: problem.sensing_radius,
            off_tasks: u(off_tasks),
            execution: match problem.execution {
                crate::problem::Execution::Intercept => 0,
                crate::problem::Execution::Rendezvous => 1,
                crate::problem::Execution::Pursuit => 2,
            },
            rollout: u32::from(problem.rollout == crate::problem::RolloutOrder::Earliest),
            off_legs: u(off_legs),
            ..Params::default()
        };
        FlatProblem { words: w, params }
    }
}

pub(super) fn pack(a: Assignment) -> u32 {
    a.subtask as u32 | (a.group << 6)
}

pub(super) fn unpack(w: u32) -> Assignment {
    Assignment {
        subtask: (w & 63) as u16,
        group: w >> 6,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Problem;

    #[test]
    fn packed_assignments_round_trip() {
        for (subtask, group) in [(0u16, 0u32), (63, 1), (5, (1 << 26) - 1)] {
            let a = Assignment { subtask, group };
            assert_eq!(unpack(pack(a)), a);
        }
    }

    #[test]
    fn flat_problems_lay_out_every_segment_in_order() {
        use crate::{ObstacleMap, RobotState, SubtaskSpec, TargetTrack};
        let p = Problem {
            t0: 1.0,
            dt: 0.5,
            proximity: 2.0,
            robots: vec![RobotState {
                speed: 3.0,
                ground: true,
                position: [4.0, 5.0],
                free_at: 6.0,
            }],
            subtasks: vec![SubtaskSpec {
                target: 0,
                duration: 7.0,
                weight: 1.0,
                earliest_start: 0.0,
                predecessors: 0,
                exclusive: 1 << 40,
                group_start: 0,
                group_count: 1,
            }],
            groups: vec![vec![0, 33]],
            targets: vec![TargetTrack {
                path: vec![[8.0, 9.0]; 3],
                radius: vec![0.25; 3],
                max_speed: 1.5,
            }],
            obstacles: ObstacleMap::default(),
            sample_offsets: vec![[0.1, 0.2], [0.0, 0.0]],
            samples: 2,
            alpha: 0.05,
            epsilon: 0.1,
            execution: crate::problem::Execution::Rendezvous,
            plan_tracks: None,
            sensing_radius: 0.0,
            rollout: crate::problem::RolloutOrder::Uniform,
            residual_paths: vec![vec![[0.0, 0.0], [1.0, 2.0], [3.0, 4.0]]],
            sample_residuals: vec![crate::NO_RESIDUAL, 0],
            tasks: Vec::new(),
        };
        let f = FlatProblem::new(&p);
        let at = |offset: u32| offset as usize;
        let q = f.params;
        assert_eq!(q.t0, 1.0);
        assert_eq!(q.steps, 3, "steps");
        assert_eq!(f32::from_bits(f.words[at(q.off_robots) + 2]), 3.0, "speed");
        assert_eq!(f.words[at(q.off_robots) + 4], 1, "ground");
        assert_eq!(
            f.words[at(q.off_subtasks) + 7],
            1 << 8,
            "exclusive high word"
        );
        assert_eq!(
            f.words[at(q.off_groups)..at(q.off_groups) + 3],
            [0, 2, 1],
            "group record: first member, count, end of its run"
        );
        assert_eq!(
            f.words[at(q.off_members)..at(q.off_members) + 2],
            [0, 33],
            "group members"
        );
        assert_eq!(
            f32::from_bits(f.words[at(q.off_tracks) + 3 * 2 + 2]),
            0.25,
            "radius at step 2"
        );
        assert_eq!(
            f32::from_bits(f.words[at(q.off_max_speed)]),
            1.5,
            "max speed"
        );
        assert_eq!(
            f32::from_bits(f.words[at(q.off_offsets) + 1]),
            0.2,
            "sample offset y"
        );
        let samples = at(q.off_offsets);
        assert_eq!(f.words[samples + 2], crate::NO_RESIDUAL, "no residual path");
        let path = f.words[samples + OFFSET_WORDS + 2] as usize;
        assert_eq!(
            path,
            samples + 2 * OFFSET_WORDS,
            "the paths follow the samples"
        );
        assert_eq!(
            f32::from_bits(f.words[path + 2 * 2 + 1]),
            4.0,
            "residual y at step 2"
        );
        // Under rendezvous execution the first legs follow (one robot, one target).
        assert_eq!(at(q.off_legs), path + 3 * 2, "the legs follow the tasks");
        let (free, leg) = crate::sim::first_legs(&p)[0];
        let record = [
            leg.q[0].to_bits(),
            leg.q[1].to_bits(),
            leg.reached.to_bits(),
            u32::from(leg.senses),
            free.to_bits(),
        ];
        assert_eq!(free, 6.0, "the robot's free time at the planning time");
        assert_eq!(f.words[at(q.off_legs)..], record, "first leg");
        // Under intercept execution there are none.
        let intercept = FlatProblem::new(&Problem {
            execution: crate::problem::Execution::Intercept,
            ..p.clone()
        });
        assert_eq!(intercept.words.len(), at(intercept.params.off_legs));
    }

    #[test]
    fn polygon_boxes_follow_the_edges_with_their_edge_ranges() {
        use crate::ObstacleMap;
        let square = |x: f32, y: f32| vec![[x, y], [x + 2.0, y], [x + 2.0, y + 2.0], [x, y + 2.0]];
        let map = ObstacleMap::new(&[square(0.0, 0.0), square(10.0, 5.0)], 0.5);
        let flat = FlatProblem::new(&Problem {
            obstacles: map.clone(),
            ..crate::testgen::random_problem(1, 2)
        });
        let q = flat.params;
        assert_eq!(q.n_boxes, 2);
        assert_eq!(
            q.off_boxes as usize,
            q.off_edges as usize + EDGE_WORDS * map.edges.len()
        );
        let record = |k: usize| {
            let o = q.off_boxes as usize + k * BOX_WORDS;
            let w = &flat.words[o..o + BOX_WORDS];
            let corners: Vec<f32> = w[..4].iter().map(|&x| f32::from_bits(x)).collect();
            (corners, w[4], w[5])
        };
        assert_eq!(record(0), (vec![0.0, 0.0, 2.0, 2.0], 0, 4));
        assert_eq!(record(1), (vec![10.0, 5.0, 12.0, 7.0], 4, 4));
        // Edges set by hand (no polygons): one box around all of them, which skips nothing.
        let mut by_hand = ObstacleMap::default();
        by_hand.edges = vec![[0.0, 0.0, 1.0, 1.0], [3.0, 0.0, 3.0, 4.0]];
        let flat = FlatProblem::new(&Problem {
            obstacles: by_hand,
            ..crate::testgen::random_problem(1, 2)
        });
        let o = flat.params.off_boxes as usize;
        assert_eq!(flat.params.n_boxes, 1);
        assert_eq!(f32::from_bits(flat.words[o]), f32::NEG_INFINITY);
        assert_eq!(f32::from_bits(flat.words[o + 3]), f32::INFINITY);
        assert_eq!(flat.words[o + 4..o + 6], [0, 2]);
    }
}
