//! Deterministic random problems and plans for parity checks: the wgpu parity tests and the
//! [`WgpuBackend`](crate::WgpuBackend) start-up self-check draw from here, so both exercise
//! the same shapes (moving targets with growing radii, ground robots and UAVs, precedence
//! DAGs, exclusions, several groups per subtask, cluttered obstacle maps).

use crate::sim::{PlanOutcome, Stream};
use crate::{Assignment, ObstacleMap, PlanRequest, Problem, RobotState, SubtaskSpec, TargetTrack};

/// Uniform draws from the counter-based stream of [`crate::sim`].
pub struct Rng(pub Stream);

impl Rng {
    /// A stream from `seed`.
    pub fn new(seed: u32) -> Rng {
        Rng(Stream::new(seed))
    }
    /// Uniform in [0, 1).
    pub fn f(&mut self) -> f32 {
        self.0.next_f32()
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
    /// Uniform integer in 0..n.
    pub fn below(&mut self, n: u32) -> u32 {
        self.0.below(n)
    }
}

fn square(cx: f32, cy: f32, h: f32) -> Vec<[f32; 2]> {
    vec![
        [cx - h, cy - h],
        [cx + h, cy - h],
        [cx + h, cy + h],
        [cx - h, cy + h],
    ]
}

/// A robot with a random speed, mobility, position in the 200 m square and free time.
fn random_robot(r: &mut Rng) -> RobotState {
    RobotState {
        speed: r.range(1.0, 6.0),
        ground: r.f() < 0.5,
        position: [r.range(0.0, 200.0), r.range(0.0, 200.0)],
        free_at: if r.f() < 0.3 { r.range(0.0, 20.0) } else { 0.0 },
    }
}

/// A random problem: moving targets with growing radii, ground robots and UAVs, a random
/// precedence DAG, exclusions, several groups per subtask, obstacles and z samples.
pub fn random_problem(seed: u32, samples: u32) -> Problem {
    let mut r = Rng(Stream::new(seed));
    let n_robots = 1 + r.below(8) as usize;
    let n_targets = 1 + r.below(4) as usize;
    let n_subtasks = 1 + r.below(12) as usize;
    let steps = 80 + r.below(200) as usize;
    let dt = [0.5f32, 1.0, 2.0][r.below(3) as usize];
    let robots: Vec<RobotState> = (0..n_robots).map(|_| random_robot(&mut r)).collect();
    let targets: Vec<TargetTrack> = (0..n_targets)
        .map(|_| {
            let speed = if r.f() < 0.3 { 0.0 } else { r.range(0.2, 2.0) };
            let heading = r.range(0.0, std::f32::consts::TAU);
            let mut p = [r.range(0.0, 200.0), r.range(0.0, 200.0)];
            let mut path = Vec::with_capacity(steps);
            let mut radius = Vec::with_capacity(steps);
            for h in 0..steps {
                path.push(p);
                radius.push(if speed > 0.0 {
                    0.5 + 0.05 * h as f32
                } else {
                    0.0
                });
                let turn = heading + 0.3 * (h as f32 * 0.05).sin();
                p = [
                    p[0] + speed * dt * turn.cos(),
                    p[1] + speed * dt * turn.sin(),
                ];
            }
            TargetTrack {
                path,
                radius,
                max_speed: speed * 1.5,
            }
        })
        .collect();
    let mut groups = Vec::new();
    let mut subtasks = Vec::new();
    for j in 0..n_subtasks {
        let count = 1 + r.below(4);
        let start = groups.len() as u32;
        for _ in 0..count {
            let size = 1 + r.below(2.min(n_robots as u32));
            let mut members: Vec<u32> = (0..size).map(|_| r.below(n_robots as u32)).collect();
            members.sort_unstable();
            members.dedup();
            groups.push(members);
        }
        let mut predecessors = 0u64;
        for i in 0..j {
            if r.f() < 0.2 {
                predecessors |= 1 << i;
            }
        }
        subtasks.push(SubtaskSpec {
            target: r.below(n_targets as u32),
            duration: r.range(1.0, 15.0),
            weight: r.range(0.5, 2.0),
            earliest_start: if r.f() < 0.2 { r.range(0.0, 30.0) } else { 0.0 },
            predecessors,
            exclusive: 0,
            group_start: start,
            group_count: count,
        });
    }
    for i in 0..n_subtasks {
        for j in (i + 1)..n_subtasks {
            if r.f() < 0.15 {
                subtasks[i].exclusive |= 1 << j;
                subtasks[j].exclusive |= 1 << i;
            }
        }
    }
    let polygons: Vec<Vec<[f32; 2]>> = (0..r.below(4))
        .map(|_| {
            square(
                r.range(30.0, 170.0),
                r.range(30.0, 170.0),
                r.range(3.0, 20.0),
            )
        })
        .collect();
    let sample_offsets = (0..samples as usize * n_targets)
        .map(|_| {
            loop {
                let o = [r.range(-1.0, 1.0), r.range(-1.0, 1.0)];
                if o[0] * o[0] + o[1] * o[1] <= 1.0 {
                    break o;
                }
            }
        })
        .collect();
    let mut problem = Problem {
        t0: if r.f() < 0.5 {
            0.0
        } else {
            r.range(0.0, 100.0)
        },
        dt,
        proximity: r.range(0.5, 3.0),
        robots,
        subtasks,
        groups,
        targets,
        obstacles: ObstacleMap::new(&polygons, 0.5),
        sample_offsets,
        samples,
        alpha: [0.05f32, 0.1, 0.25, 1.0][r.below(4) as usize],
        epsilon: [0.0f32, 0.1, 0.3, 1.0][r.below(4) as usize],
        execution: [
            crate::problem::Execution::Rendezvous,
            crate::problem::Execution::Intercept,
            crate::problem::Execution::Pursuit,
        ][r.below(3) as usize],
        plan_tracks: None,
        sensing_radius: 0.0,
        rollout: crate::problem::RolloutOrder::Uniform,
        residual_paths: Vec::new(),
        sample_residuals: Vec::new(),
        tasks: Vec::new(),
    };
    if r.f() < 0.5 {
        add_residual_paths(&mut problem, &mut r);
    }
    if r.f() < 0.4 {
        add_tasks(&mut problem, &mut r);
    }
    if r.f() < 0.4 {
        problem.sensing_radius = r.range(5.0, 80.0);
    }
    if r.f() < 0.5 {
        problem.rollout = crate::problem::RolloutOrder::Earliest;
    }
    problem
}

/// Makes the objective per task: the subtasks split into 1–4 random tasks with random
/// weights, some not complete before a floor past `t0` (work in progress).
fn add_tasks(p: &mut Problem, r: &mut Rng) {
    let count = 1 + r.below(4.min(p.subtasks.len() as u32));
    p.tasks = (0..count)
        .map(|_| crate::TaskTerm {
            weight: r.range(0.5, 2.0),
            floor: p.t0 + if r.f() < 0.3 { r.range(0.0, 40.0) } else { 0.0 },
            subtasks: 0,
        })
        .collect();
    for j in 0..p.subtasks.len() {
        // Task j first, so that no task is left without a subtask.
        let k = if j < count as usize {
            j
        } else {
            r.below(count) as usize
        };
        p.tasks[k].subtasks |= 1 << j;
    }
}

/// Gives about half the samples of every moving target a residual path (deviations that
/// swing along and across the track within its radius, as calibration errors would), sets
/// those samples' disc offsets to zero, and raises each target's speed bound to cover them.
fn add_residual_paths(p: &mut Problem, r: &mut Rng) {
    let steps = p.steps();
    let targets = p.targets.len();
    p.sample_residuals = vec![crate::NO_RESIDUAL; p.sample_offsets.len()];
    for m in 0..targets {
        if p.targets[m].radius.iter().all(|&g| g == 0.0) {
            continue;
        }
        let first = p.residual_paths.len();
        for _ in 0..1 + r.below(6) {
            let (along, across, wave) =
                (r.range(-0.95, 0.95), r.range(-0.3, 0.3), r.range(0.0, 0.2));
            let track = &p.targets[m];
            let path: Vec<[f32; 2]> = (0..steps)
                .map(|h| {
                    let g = track.radius[h] * if h == 0 { 0.0 } else { 1.0 };
                    let swing = (wave * h as f32).sin();
                    [g * (along + 0.05 * swing), g * (across * swing)]
                })
                .collect();
            p.residual_paths.push(path);
        }
        let count = (p.residual_paths.len() - first) as u32;
        for s in 0..p.samples as usize {
            if r.f() < 0.5 {
                p.sample_residuals[s * targets + m] = first as u32 + r.below(count);
                p.sample_offsets[s * targets + m] = [0.0, 0.0];
            }
        }
        let dt = p.dt;
        let track = &mut p.targets[m];
        for res in &p.residual_paths[first..] {
            for h in 1..steps {
                let moved = |k: usize| [track.path[k][0] + res[k][0], track.path[k][1] + res[k][1]];
                let step = crate::obstacle_map::distance(moved(h - 1), moved(h))
                    + (track.radius[h] - track.radius[h - 1]).abs();
                track.max_speed = track.max_speed.max(step / dt);
            }
        }
    }
}

/// A random problem beyond 64 robots (65–200): the robots of [`random_problem`]'s shapes, one
/// two-robot subtask whose groups are every pair among 12 robots spread over the whole index
/// range (66 groups), and the other subtasks' groups drawn over all robots. It exercises the
/// kernels' per-robot arrays past 64 and subtasks with many groups.
pub fn wide_problem(seed: u32, samples: u32) -> Problem {
    let mut p = random_problem(seed, samples);
    let mut r = Rng(Stream::new(seed ^ 0x9e37_79b9));
    let n_robots = 65 + r.below(136) as usize;
    p.robots = (0..n_robots).map(|_| random_robot(&mut r)).collect();
    let stride = (n_robots / 12) as u32;
    let mut pool: Vec<u32> = (0..12).map(|k| k * stride + r.below(stride)).collect();
    // The last robot is always in the pool: indices past 64 take part in every problem.
    pool[11] = n_robots as u32 - 1;
    p.groups.clear();
    for j in 0..p.subtasks.len() {
        let start = p.groups.len() as u32;
        if j == 0 {
            for a in 0..pool.len() {
                for b in a + 1..pool.len() {
                    p.groups.push(vec![pool[a], pool[b]]);
                }
            }
        } else {
            for _ in 0..1 + r.below(4) {
                let mut members: Vec<u32> = (0..1 + r.below(2))
                    .map(|_| r.below(n_robots as u32))
                    .collect();
                members.sort_unstable();
                members.dedup();
                p.groups.push(members);
            }
        }
        p.subtasks[j].group_start = start;
        p.subtasks[j].group_count = p.groups.len() as u32 - start;
    }
    p
}

/// A problem on round numbers, as a scene written by hand is: [`random_problem`]'s shapes with
/// positions on a 20 m grid, integer speeds, the planning time, free times, durations and
/// earliest starts on the step grid, integer proximity and sensing radius, targets at rest or
/// moving along an axis by a whole number of metres a step (no residual paths). Exact ties
/// abound: a robot within proximity at exactly a step (`d = v·(t − free) + proximity`, as
/// Gs2 to s2 in scene-1: 680 = 5·134 + 10), free exactly at a step, groups starting at the
/// same time. A device whose division or sqrt is off in the last bit must still decide them
/// as the CPU does.
pub fn grid_problem(seed: u32, samples: u32) -> Problem {
    let mut p = random_problem(seed, samples);
    let mut r = Rng(Stream::new(seed ^ 0x6a09_e667));
    let dt = p.dt;
    let on_grid = |x: f32| (x / 20.0).round() * 20.0;
    let steps_of = |r: &mut Rng, most: u32| dt * r.below(most) as f32;
    p.t0 = steps_of(&mut r, 40);
    p.proximity = (1 + r.below(10)) as f32;
    for robot in &mut p.robots {
        robot.position = robot.position.map(on_grid);
        robot.speed = (1 + r.below(6)) as f32;
        robot.free_at = if r.f() < 0.3 {
            p.t0 + steps_of(&mut r, 10)
        } else {
            0.0
        };
    }
    for s in &mut p.subtasks {
        s.duration = dt * (1 + r.below(12)) as f32;
        if s.earliest_start > 0.0 {
            s.earliest_start = p.t0 + steps_of(&mut r, 30);
        }
    }
    let steps = p.steps();
    for track in &mut p.targets {
        let start = track.path[0].map(on_grid);
        let moving = r.f() < 0.5;
        let (step, axis) = (r.below(3) as f32, r.below(2) as usize);
        track.path = (0..steps)
            .map(|h| {
                let mut q = start;
                if moving {
                    q[axis] += step * h as f32;
                }
                q
            })
            .collect();
        track.radius = (0..steps)
            .map(|h| if moving { 0.5 * (h / 10) as f32 } else { 0.0 })
            .collect();
        track.max_speed = (step + 0.5) / dt;
    }
    p.residual_paths.clear();
    p.sample_residuals.clear();
    if p.sensing_radius > 0.0 {
        p.sensing_radius = 10.0 * (1 + r.below(6)) as f32;
    }
    p
}

/// Random plans: prefixes in a valid (precedence-respecting) order, random groups and seeds.
pub fn random_plans(problem: &Problem, seed: u32, count: usize) -> Vec<PlanRequest> {
    let mut r = Rng(Stream::new(seed ^ 0x9e37_79b9));
    (0..count)
        .map(|i| {
            let len = r.below(problem.subtasks.len() as u32 + 1) as usize;
            let mut assigned = Vec::new();
            let mut done = 0u64;
            while assigned.len() < len {
                let ready: Vec<usize> = (0..problem.subtasks.len())
                    .filter(|&j| {
                        done & (1 << j) == 0 && problem.subtasks[j].predecessors & !done == 0
                    })
                    .collect();
                let j = ready[r.below(ready.len() as u32) as usize];
                let s = &problem.subtasks[j];
                assigned.push(Assignment {
                    subtask: j as u16,
                    group: s.group_start + r.below(s.group_count),
                });
                done |= 1 << j;
            }
            PlanRequest {
                assigned,
                seed: seed.wrapping_mul(7919).wrapping_add(i as u32),
            }
        })
        .collect()
}

/// A map like the scenes': several convex and non-convex polygons, 15–40 graph nodes.
pub fn cluttered_map(seed: u32) -> ObstacleMap {
    let mut r = Rng(Stream::new(seed ^ 0x51ed));
    let polygons: Vec<Vec<[f32; 2]>> = (0..3 + r.below(5))
        .map(|_| {
            let (cx, cy) = (r.range(20.0, 180.0), r.range(20.0, 180.0));
            let n = 3 + r.below(5);
            (0..n)
                .map(|i| {
                    let a = i as f32 / n as f32 * std::f32::consts::TAU;
                    let rad = r.range(4.0, 18.0);
                    [cx + rad * a.cos(), cy + rad * a.sin()]
                })
                .collect()
        })
        .collect();
    ObstacleMap::new(&polygons, 0.5)
}

/// The first difference between reference outcomes `want` and `got`: a different completed
/// assignment, or a CVaR / mean / nominal makespan off by more than `tolerance` relative.
pub fn first_difference(
    want: &[PlanOutcome],
    got: &[PlanOutcome],
    tolerance: f32,
) -> Option<String> {
    if want.len() != got.len() {
        return Some(format!("{} outcomes instead of {}", got.len(), want.len()));
    }
    want.iter().zip(got).enumerate().find_map(|(i, (c, g))| {
        outcome_difference(c, g, tolerance).map(|d| format!("plan {i}: {d}"))
    })
}

/// How one outcome `got` differs from the reference `want` (as [`first_difference`], for one
/// plan): a different completed assignment, or a value off by more than `tolerance` relative.
pub fn outcome_difference(want: &PlanOutcome, got: &PlanOutcome, tolerance: f32) -> Option<String> {
    if want.assignment != got.assignment {
        return Some("completed assignments differ".to_string());
    }
    let close = |a: f32, b: f32| (a - b).abs() <= tolerance * a.abs().max(b.abs()).max(1.0);
    [
        ("cvar", want.cvar, got.cvar),
        ("mean", want.mean, got.mean),
        ("nominal", want.nominal, got.nominal),
    ]
    .into_iter()
    .find(|&(_, x, y)| !close(x, y))
    .map(|(name, x, y)| format!("{name} {y} instead of {x}"))
}

/// The CPU backend with only [`Backend::run`](crate::Backend::run): screened batches run in
/// full, as on a backend that does not screen (the trait's default `run_screened`, the GPU's).
pub struct RunsInFull;

impl crate::Backend for RunsInFull {
    fn name(&self) -> String {
        "cpu, screened batches in full".into()
    }
    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, crate::BackendError> {
        crate::Backend::run(&crate::CpuBackend, problem, plans)
    }
}
