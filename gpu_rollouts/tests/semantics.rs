//! The simulation semantics the planner relies on, on tiny hand-made problems.

use gpu_rollouts::Sample;
use gpu_rollouts::sim::{self, nominal_schedule};
use gpu_rollouts::{
    Assignment, Backend, CpuBackend, ObstacleMap, PlanRequest, Problem, RobotState, SubtaskSpec,
    TargetTrack,
};

fn robot(x: f32, y: f32, speed: f32, ground: bool) -> RobotState {
    RobotState {
        speed,
        ground,
        position: [x, y],
        free_at: 0.0,
    }
}

fn static_target(x: f32, y: f32, steps: usize) -> TargetTrack {
    TargetTrack {
        path: vec![[x, y]; steps],
        radius: vec![0.0; steps],
        max_speed: 0.0,
    }
}

fn subtask(target: u32, duration: f32, groups: (u32, u32)) -> SubtaskSpec {
    SubtaskSpec {
        target,
        duration,
        weight: 1.0,
        earliest_start: 0.0,
        predecessors: 0,
        exclusive: 0,
        group_start: groups.0,
        group_count: groups.1,
    }
}

/// The robots of a group written as a bit mask (bit n: robot n).
fn members(mask: u64) -> Vec<u32> {
    (0..64).filter(|n| mask >> n & 1 == 1).collect()
}

/// A problem with groups written as bit masks.
fn problem(
    robots: Vec<RobotState>,
    subtasks: Vec<SubtaskSpec>,
    groups: Vec<u64>,
    targets: Vec<TargetTrack>,
) -> Problem {
    let m = targets.len();
    Problem {
        t0: 0.0,
        dt: 1.0,
        proximity: 1.0,
        robots,
        subtasks,
        groups: groups.into_iter().map(members).collect(),
        targets,
        obstacles: ObstacleMap::default(),
        sample_offsets: vec![[0.0, 0.0]; m],
        samples: 1,
        alpha: 1.0,
        epsilon: 0.0,
        execution: gpu_rollouts::Execution::Intercept,
        plan_tracks: None,
        sensing_radius: 0.0,
        rollout: gpu_rollouts::RolloutOrder::Uniform,
        residual_paths: Vec::new(),
        sample_residuals: Vec::new(),
        tasks: Vec::new(),
    }
}

fn a(subtask: u16, group: u32) -> Assignment {
    Assignment { subtask, group }
}

#[test]
fn collaborators_wait_for_each_other_solo_robots_do_not() {
    // Robot 0 is 10 m from target 0, robot 1 is 50 m away; both speed 1, proximity 1.
    // Subtask 0 needs both robots (group 0 = {0,1}); subtask 1 is a solo job of robot 2.
    let p = problem(
        vec![
            robot(10.0, 0.0, 1.0, false),
            robot(50.0, 0.0, 1.0, false),
            robot(0.0, 20.0, 1.0, false),
        ],
        vec![subtask(0, 5.0, (0, 1)), subtask(1, 5.0, (1, 1))],
        vec![0b011, 0b100],
        vec![static_target(0.0, 0.0, 200), static_target(0.0, 25.0, 200)],
    );
    let s = nominal_schedule(&p, &[a(0, 0), a(1, 1)]);
    // The near robot arrives at t = 9 but the subtask starts only when the far one arrives (49).
    assert_eq!(s.start[0], 49.0);
    assert_eq!(s.end[0], 54.0);
    // The solo robot starts as soon as it is there (5 m away → t = 4) and waits for nobody.
    assert_eq!(s.start[1], 4.0);
}

#[test]
fn the_per_task_objective_averages_each_task_s_last_end() {
    // Three solo subtasks at 5, 20 and 35 m (speed 1, proximity 1, 5 s each): they end at
    // 9, 24 and 39. Per subtask the average is 24; per task, with task A = {0, 2} and task
    // B = {1} (weight 3, not complete before 30: work in progress), it is (39 + 3·30) / 4.
    let mut p = problem(
        vec![robot(0.0, 0.0, 1.0, false); 3],
        vec![
            subtask(0, 5.0, (0, 1)),
            subtask(1, 5.0, (1, 1)),
            subtask(2, 5.0, (2, 1)),
        ],
        vec![0b001, 0b010, 0b100],
        vec![
            static_target(5.0, 0.0, 100),
            static_target(20.0, 0.0, 100),
            static_target(35.0, 0.0, 100),
        ],
    );
    let plan = [a(0, 0), a(1, 1), a(2, 2)];
    let ends: Vec<f32> = (0..3).map(|j| nominal_schedule(&p, &plan).end[j]).collect();
    assert_eq!(ends, [9.0, 24.0, 39.0]);
    assert_eq!(
        sim::average_makespan(&p, &nominal_schedule(&p, &plan)),
        24.0
    );
    p.tasks = vec![
        gpu_rollouts::TaskTerm {
            weight: 1.0,
            floor: 0.0,
            subtasks: 0b101,
        },
        gpu_rollouts::TaskTerm {
            weight: 3.0,
            floor: 30.0,
            subtasks: 0b010,
        },
    ];
    p.validate().expect("valid");
    let value = sim::average_makespan(&p, &nominal_schedule(&p, &plan));
    assert_eq!(value, (39.0 + 3.0 * 30.0) / 4.0);
    // Eval over samples uses the same objective.
    let out = sim::simulate_plan(
        &p,
        &gpu_rollouts::PlanRequest {
            assigned: plan.to_vec(),
            seed: 1,
        },
    );
    assert_eq!((out.cvar, out.mean, out.nominal), (value, value, value));
    // A subtask in two tasks, or in none, is refused.
    p.tasks[1].subtasks = 0b011;
    assert!(p.validate().is_err());
    p.tasks[1].subtasks = 0b000;
    assert!(p.validate().is_err());
}

#[test]
fn precedence_is_honoured() {
    // Subtask 1 (close to its robot) must not start before subtask 0 (far away) starts.
    let mut st = vec![subtask(0, 5.0, (0, 1)), subtask(1, 5.0, (1, 1))];
    st[1].predecessors = 0b01;
    let p = problem(
        vec![robot(30.0, 0.0, 1.0, false), robot(0.0, 3.0, 1.0, false)],
        st,
        vec![0b01, 0b10],
        vec![static_target(0.0, 0.0, 200), static_target(0.0, 0.0, 200)],
    );
    let s = nominal_schedule(&p, &[a(0, 0), a(1, 1)]);
    assert_eq!(s.start[0], 29.0);
    assert!(s.start[1] >= s.start[0], "{} < {}", s.start[1], s.start[0]);
    assert_eq!(s.start[1], 29.0);
}

#[test]
fn exclusive_subtasks_never_overlap() {
    let mut st = vec![subtask(0, 10.0, (0, 1)), subtask(0, 10.0, (1, 1))];
    st[0].exclusive = 0b10;
    st[1].exclusive = 0b01;
    let p = problem(
        vec![robot(5.0, 0.0, 1.0, false), robot(0.0, 6.0, 1.0, false)],
        st,
        vec![0b01, 0b10],
        vec![static_target(0.0, 0.0, 200)],
    );
    let s = nominal_schedule(&p, &[a(0, 0), a(1, 1)]);
    assert_eq!(s.start[0], 4.0);
    // Robot 1 arrives at t = 5 but must wait until subtask 0 ends at 14.
    assert_eq!(s.start[1], 14.0);
    assert!(s.start[1] >= s.end[0]);
}

#[test]
fn ground_robots_go_around_obstacles_uavs_fly_over() {
    // A wall between the robots and the target.
    let wall = vec![[10.0, -20.0], [12.0, -20.0], [12.0, 20.0], [10.0, 20.0]];
    let mut p = problem(
        vec![robot(0.0, 0.0, 1.0, true), robot(0.0, 0.0, 1.0, false)],
        vec![subtask(0, 1.0, (0, 1)), subtask(0, 1.0, (1, 1))],
        vec![0b01, 0b10],
        vec![static_target(22.0, 0.0, 400)],
    );
    p.obstacles = ObstacleMap::new(&[wall], 0.5);
    let ground = sim::arrival(&p, 0, [0.0, 0.0], 0.0, 0, Sample::NONE);
    let air = sim::arrival(&p, 1, [0.0, 0.0], 0.0, 0, Sample::NONE);
    assert_eq!(air, 21.0);
    // Around the wall's end: 2·sqrt(10.5² + 20.5²) + 2 ≈ 48.07, minus proximity 1 → step 48.
    assert!((47.0..=49.0).contains(&ground), "ground arrival {ground}");
}

#[test]
fn robots_intercept_moving_targets() {
    // Target moves +x at 1 m/s from x = 10; a robot at the origin with speed 2 meets it when
    // 2t + 1 ≥ 10 + t → t = 9.
    let path: Vec<[f32; 2]> = (0..100).map(|h| [10.0 + h as f32, 0.0]).collect();
    let track = TargetTrack {
        path,
        radius: vec![0.0; 100],
        max_speed: 1.0,
    };
    let p = problem(
        vec![robot(0.0, 0.0, 2.0, false)],
        vec![subtask(0, 1.0, (0, 1))],
        vec![0b1],
        vec![track],
    );
    assert_eq!(sim::arrival(&p, 0, [0.0, 0.0], 0.0, 0, Sample::NONE), 9.0);
}

/// Three solo UAVs and two static targets, for the subtasks `st` (each with groups 0..3).
fn three_robots_two_targets(st: Vec<SubtaskSpec>) -> Problem {
    problem(
        vec![
            robot(0.0, 0.0, 1.0, false),
            robot(5.0, 5.0, 1.5, false),
            robot(9.0, 1.0, 1.0, false),
        ],
        st,
        vec![0b001, 0b010, 0b100],
        vec![static_target(3.0, 3.0, 100), static_target(8.0, 2.0, 100)],
    )
}

#[test]
fn rollout_completes_every_plan_in_a_feasible_order_and_is_deterministic() {
    let mut st: Vec<SubtaskSpec> = (0..4).map(|j| subtask(j % 2, 3.0, (0, 3))).collect();
    st[2].predecessors = 0b0001;
    st[3].predecessors = 0b0110;
    let mut p = three_robots_two_targets(st);
    p.epsilon = 0.5;
    let plans: Vec<PlanRequest> = (0..64)
        .map(|seed| PlanRequest {
            assigned: vec![],
            seed,
        })
        .collect();
    let out = CpuBackend.run(&p, &plans).expect("valid batch");
    let again = CpuBackend.run(&p, &plans).expect("valid batch");
    assert_eq!(out, again);
    for o in &out {
        let mut done = 0u64;
        for step in &o.assignment {
            let s = &p.subtasks[step.subtask as usize];
            assert_eq!(s.predecessors & !done, 0, "predecessor missing");
            done |= 1 << step.subtask;
        }
        assert_eq!(done, 0b1111);
        assert!(o.cvar >= o.mean - 1e-4);
    }
    let distinct: std::collections::HashSet<_> = out.iter().map(|o| o.assignment.clone()).collect();
    assert!(distinct.len() > 1, "ε = 0.5 should diversify rollouts");
}

#[test]
fn greedy_rollout_picks_the_group_that_starts_earliest() {
    // Two candidate robots for one subtask: the near one must be chosen with ε = 0.
    let p = problem(
        vec![robot(100.0, 0.0, 1.0, false), robot(2.0, 0.0, 1.0, false)],
        vec![subtask(0, 1.0, (0, 2))],
        vec![0b01, 0b10],
        vec![static_target(0.0, 0.0, 200)],
    );
    let out = CpuBackend
        .run(
            &p,
            &[PlanRequest {
                assigned: vec![],
                seed: 1,
            }],
        )
        .expect("valid");
    assert_eq!(out[0].assignment, vec![a(0, 1)]);
}

/// The earliest-start rollout by its definition: at every step, schedule each ready subtask
/// with each of its groups on a copy of the nominal state and keep the earliest finite start
/// (the lowest subtask, then the first group, on ties); when no group of any ready subtask can
/// start, the first ready subtask's first group.
fn greedy_by_definition(p: &Problem, assigned: &[Assignment]) -> Vec<Assignment> {
    let mut state = nominal_schedule(p, assigned);
    let mut out = assigned.to_vec();
    while out.len() < p.subtasks.len() {
        let (mut best, mut fallback) = (None::<(f32, Assignment)>, None);
        for (j, s) in p.subtasks.iter().enumerate() {
            if state.scheduled & (1 << j) != 0 || s.predecessors & !state.scheduled != 0 {
                continue;
            }
            fallback.get_or_insert(a(j as u16, s.group_start));
            for group in s.group_start..s.group_start + s.group_count {
                let mut trial = state.clone();
                sim::apply(p, &mut trial, a(j as u16, group));
                if trial.start[j] < best.map_or(f32::INFINITY, |b| b.0) {
                    best = Some((trial.start[j], a(j as u16, group)));
                }
            }
        }
        let step = best.map(|b| b.1).or(fallback).expect("a ready subtask");
        sim::apply(p, &mut state, step);
        out.push(step);
    }
    out
}

#[test]
fn earliest_rollouts_are_greedy_list_scheduling() {
    let mut checked = 0;
    for seed in 0..30u32 {
        let mut p = gpu_rollouts::testgen::random_problem(seed, 4);
        if seed % 3 == 0 {
            p.obstacles = gpu_rollouts::testgen::cluttered_map(seed);
        }
        p.rollout = gpu_rollouts::RolloutOrder::Earliest;
        p.epsilon = 0.0;
        for plan in gpu_rollouts::testgen::random_plans(&p, seed, 6) {
            let out = CpuBackend
                .run(&p, std::slice::from_ref(&plan))
                .expect("valid");
            assert_eq!(
                out[0].assignment,
                greedy_by_definition(&p, &plan.assigned),
                "seed {seed}, prefix {:?}",
                plan.assigned
            );
            checked += 1;
        }
    }
    assert!(checked >= 150, "{checked}");
}

#[test]
fn earliest_rollouts_draw_a_random_step_with_probability_epsilon() {
    let mut st: Vec<SubtaskSpec> = (0..4).map(|j| subtask(j % 2, 3.0, (0, 3))).collect();
    st[3].predecessors = 0b0001;
    let mut p = three_robots_two_targets(st);
    p.rollout = gpu_rollouts::RolloutOrder::Earliest;
    let plans: Vec<PlanRequest> = (0..64)
        .map(|seed| PlanRequest {
            assigned: vec![],
            seed,
        })
        .collect();
    let distinct = |p: &Problem| {
        let out = CpuBackend.run(p, &plans).expect("valid batch");
        for o in &out {
            let done = o.assignment.iter().fold(0u64, |d, s| {
                assert_eq!(p.subtasks[s.subtask as usize].predecessors & !d, 0);
                d | 1 << s.subtask
            });
            assert_eq!(done, 0b1111);
        }
        out.iter()
            .map(|o| o.assignment.clone())
            .collect::<std::collections::HashSet<_>>()
            .len()
    };
    p.epsilon = 0.0;
    assert_eq!(distinct(&p), 1, "ε = 0 is deterministic");
    p.epsilon = 0.5;
    assert!(distinct(&p) > 4, "ε = 0.5 should diversify rollouts");
}

#[test]
fn malformed_batches_are_rejected_with_a_reason() {
    let p = problem(
        vec![robot(0.0, 0.0, 1.0, false)],
        vec![subtask(0, 1.0, (0, 1))],
        vec![0b1],
        vec![static_target(0.0, 0.0, 10)],
    );
    let bad = PlanRequest {
        assigned: vec![a(0, 0), a(0, 0)],
        seed: 0,
    };
    let err = CpuBackend
        .run(&p, &[bad])
        .expect_err("repeat must be rejected");
    assert!(err.to_string().contains("assigned twice"), "{err}");
    let wrong_group = PlanRequest {
        assigned: vec![a(0, 5)],
        seed: 0,
    };
    assert!(CpuBackend.run(&p, &[wrong_group]).is_err());
}

/// A target the forecast says stays at (100, 0) while it really moves up at 5 m/s.
fn mispredicted() -> (Problem, TargetTrack) {
    let mut p = problem(
        vec![robot(0.0, 0.0, 10.0, false)],
        vec![subtask(0, 0.0, (0, 1))],
        vec![0b1],
        vec![static_target(100.0, 0.0, 60)],
    );
    p.execution = gpu_rollouts::Execution::Rendezvous;
    let truth = TargetTrack {
        path: (0..60).map(|h| [100.0, 5.0 * h as f32]).collect(),
        radius: vec![0.0; 60],
        max_speed: 5.0,
    };
    (p, truth)
}

/// The forecast problem of [`mispredicted`] and its world: the true path, with the forecast
/// kept for the rendezvous point.
fn mispredicted_world() -> (Problem, Problem) {
    let (forecast, truth) = mispredicted();
    let mut world = forecast.clone();
    world.targets = vec![truth];
    world.plan_tracks = Some(forecast.targets.clone());
    (forecast, world)
}

#[test]
fn rendezvous_execution_pays_for_prediction_error_and_intercept_does_not() {
    let (forecast, mut world) = mispredicted_world();
    let plan = [a(0, 0)];
    // Rendezvous: the plan meets the forecast at t = 10 (100 ≤ 10·t + 1), so the robot flies
    // to (100, 0), within proximity at 9.9 s, and chases from there: 5·t ≤ 10·(t − 9.9) + 1
    // first holds at t = 20.
    assert_eq!(sim::executed_schedule(&world, &plan).start[0], 20.0);
    // Intercept: the robot flies straight to where the target will be:
    // √(100² + 25 t²) ≤ 10 t + 1 first holds at t = 12.
    world.execution = gpu_rollouts::Execution::Intercept;
    assert_eq!(sim::executed_schedule(&world, &plan).start[0], 12.0);
    // The plan model itself (rollout, nominal schedule) meets the forecast at 10 s.
    assert_eq!(nominal_schedule(&forecast, &plan).start[0], 10.0);
}

#[test]
fn a_sensing_radius_starts_the_pursuit_on_the_way_to_the_rendezvous() {
    let (_, mut world) = mispredicted_world();
    let plan = [a(0, 0)];
    // On its way from (0, 0) to the rendezvous (100, 0) the robot is at (10 t, 0) and the
    // target at (100, 5 t): 55.9 m apart at t = 5, 50 m at t = 6. With a 52 m radius it
    // pursues from (60, 0) at 6 s: √(40² + 25 t²) ≤ 10 (t − 6) + 1 first holds at t = 14,
    // between the rendezvous model's 20 s and clairvoyant interception's 12 s.
    world.sensing_radius = 52.0;
    assert_eq!(sim::executed_schedule(&world, &plan).start[0], 14.0);
    // A radius the target never comes within before the rendezvous changes nothing.
    world.sensing_radius = 40.0;
    assert_eq!(sim::executed_schedule(&world, &plan).start[0], 20.0);
    // A ground robot behind an obstacle senses only at the rendezvous.
    world.sensing_radius = 52.0;
    world.robots[0].ground = true;
    world.obstacles = gpu_rollouts::ObstacleMap::new(
        &[vec![[40.0, -5.0], [45.0, -5.0], [45.0, 5.0], [40.0, 5.0]]],
        0.5,
    );
    assert!(sim::executed_schedule(&world, &plan).start[0] > 14.0);
}

#[test]
fn under_a_perfect_forecast_eval_is_the_realised_makespan() {
    // Forecast = truth, no regions: Eval's samples and an executed world agree for every
    // execution model, and the nominal schedule (the plan model, optimal interception) too
    // for the two that intercept.
    let (_, truth) = mispredicted();
    for execution in [
        gpu_rollouts::Execution::Rendezvous,
        gpu_rollouts::Execution::Intercept,
        gpu_rollouts::Execution::Pursuit,
    ] {
        let mut p = problem(
            vec![robot(0.0, 0.0, 10.0, false), robot(0.0, 50.0, 10.0, false)],
            vec![subtask(0, 5.0, (0, 2)), subtask(1, 3.0, (2, 1))],
            vec![0b01, 0b10, 0b11],
            vec![truth.clone(), static_target(40.0, 60.0, 60)],
        );
        p.execution = execution;
        let plan = PlanRequest {
            assigned: vec![a(1, 2), a(0, 1)],
            seed: 0,
        };
        let eval = CpuBackend.run(&p, std::slice::from_ref(&plan)).unwrap()[0].clone();
        let mut world = p.clone();
        world.plan_tracks = Some(p.targets.clone());
        let realised =
            sim::average_makespan(&world, &sim::executed_schedule(&world, &plan.assigned));
        assert_eq!(eval.cvar, realised, "{execution:?}");
        assert_eq!(eval.mean, realised, "{execution:?}");
        if execution == gpu_rollouts::Execution::Pursuit {
            // Pursuing what it sees, a robot is never earlier than one that intercepts.
            assert!(eval.nominal <= realised, "{execution:?}");
        } else {
            assert_eq!(eval.nominal, realised, "{execution:?}");
        }
    }
}

/// The arrival rule as the module documents it, step by step with no shortcut: the first step
/// `t_h ≥ free` at which the target is within `v·(t_h − free) + proximity` by the travel
/// distance (both comparisons with the margin of `sim::TIE`: `free` taken `slack(free)` early,
/// the reach widened by TIE of `1 + |p.x| + |p.y| + reach`), else the rest past the track's end.
fn arrival_by_definition(
    problem: &Problem,
    n: usize,
    p: [f32; 2],
    free: f32,
    m: usize,
    offset: Sample,
) -> f32 {
    let r = &problem.robots[n];
    let ground = r.ground && !problem.obstacles.edges.is_empty();
    let src = problem.obstacles.from_source(p);
    let travel = |q: [f32; 2]| {
        if ground {
            problem.obstacles.distance_from(&src, q)
        } else {
            gpu_rollouts::obstacle_map::distance(p, q)
        }
    };
    let (t0, dt, prox, v) = (problem.t0, problem.dt, problem.proximity, r.speed);
    let steps = problem.steps();
    let first = (((free - sim::slack(free)) - t0) / dt).ceil().max(0.0) as usize;
    for h in first..steps {
        let t = t0 + h as f32 * dt;
        let q = sim::target_at(problem, m, h, offset);
        let reach = v * (t - free) + prox;
        let reach = reach + sim::TIE * (((1.0 + p[0].abs()) + p[1].abs()) + reach);
        if gpu_rollouts::obstacle_map::distance(p, q) <= reach && travel(q) <= reach {
            return t;
        }
    }
    let last = steps - 1;
    let q = sim::target_at(problem, m, last, offset);
    let t_last = t0 + last as f32 * dt;
    (free + (travel(q) - prox).max(0.0) / v)
        .max(t_last)
        .max(free)
}

#[test]
fn the_arrival_rule_s_shortcuts_change_no_arrival() {
    // Random robots, start points, free times, targets and sample offsets, on open and
    // cluttered maps: the arrival with its jumps, lazy distances and reach tests is the one
    // the definition gives, bit for bit.
    let mut checked = 0;
    for seed in 0..30u32 {
        let mut problem = gpu_rollouts::testgen::random_problem(seed, 4);
        if seed % 2 == 1 {
            problem.obstacles = gpu_rollouts::testgen::cluttered_map(seed);
        }
        let mut r = gpu_rollouts::testgen::Rng::new(seed ^ 0xa11);
        for _ in 0..60 {
            let n = r.below(problem.robots.len() as u32) as usize;
            let m = r.below(problem.targets.len() as u32) as usize;
            let p = [r.range(-20.0, 220.0), r.range(-20.0, 220.0)];
            let free = problem.t0 + r.range(-5.0, 80.0);
            let a = r.range(0.0, std::f32::consts::TAU);
            let rho = r.f().sqrt();
            // Half the queries take one of the problem's samples (residual paths included,
            // whose speed bound the jumps rely on), half a fresh disc offset.
            let offset = if r.f() < 0.5 {
                problem.sample(r.below(problem.samples) as usize, m)
            } else {
                Sample::disc([rho * a.cos(), rho * a.sin()])
            };
            let want = arrival_by_definition(&problem, n, p, free, m, offset);
            let got = sim::arrival(&problem, n, p, free, m, offset);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "seed {seed}: robot {n}, target {m}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 1800);
}

#[test]
fn sharing_rendezvous_legs_across_samples_changes_no_loss() {
    // A plan's samples share each robot's first leg to its rendezvous (it depends on the
    // forecast alone). Against the samples executed one by one with no sharing, from the
    // start and from the states a prefix leaves, on open and cluttered maps, with and without
    // sensing on the way and a forecast that differs from the sampled targets: the same
    // CVaR and mean, bit for bit.
    let mut checked = 0;
    for seed in 0..24u32 {
        let mut problem = gpu_rollouts::testgen::random_problem(seed, 24);
        problem.execution = gpu_rollouts::Execution::Rendezvous;
        if seed % 2 == 1 {
            problem.obstacles = gpu_rollouts::testgen::cluttered_map(seed);
        }
        if seed % 3 != 0 {
            problem.sensing_radius = [8.0, 30.0][seed as usize % 2];
        }
        if seed % 4 == 3 {
            let shifted = (problem.targets.iter())
                .map(|t| TargetTrack {
                    path: t.path.iter().map(|p| [p[0] + 6.0, p[1] - 4.0]).collect(),
                    ..t.clone()
                })
                .collect();
            problem.plan_tracks = Some(shifted);
        }
        let runs = sim::GroupRuns::new(&problem);
        for plan in gpu_rollouts::testgen::random_plans(&problem, seed, 6) {
            let prefix = sim::PrefixStates::new(&problem, &plan.assigned);
            let got = sim::simulate_plan_after(&problem, &plan, &prefix, &runs);
            let mut losses: Vec<f32> = (0..problem.samples as usize)
                .map(|s| {
                    let mut state = sim::SimState::initial(&problem);
                    for &a in &got.assignment {
                        sim::apply_executed(&problem, &mut state, a, &|m| problem.sample(s, m));
                    }
                    sim::average_makespan(&problem, &state)
                })
                .collect();
            let mean = losses.iter().sum::<f32>() / losses.len() as f32;
            let cvar = sim::cvar(&mut losses, problem.alpha);
            assert_eq!(got.cvar.to_bits(), cvar.to_bits(), "seed {seed}: CVaR");
            assert_eq!(got.mean.to_bits(), mean.to_bits(), "seed {seed}: mean");
            checked += 1;
        }
    }
    assert_eq!(checked, 24 * 6);
}

/// Pursuit by its definition, for a UAV, in f64: every step the robot moves `speed·dt` toward
/// where the target is at the start of the step (stopping on it), and it has arrived at the
/// first step at which it is within proximity.
fn pursuit_by_definition(p: &Problem, n: usize, m: usize) -> f32 {
    let r = &p.robots[n];
    let track = &p.targets[m].path;
    let (mut x, mut y) = (r.position[0] as f64, r.position[1] as f64);
    for h in 0.. {
        let q = track[h.min(track.len() - 1)];
        let (dx, dy) = (q[0] as f64 - x, q[1] as f64 - y);
        let d = dx.hypot(dy);
        if d <= p.proximity as f64 {
            return p.t0 + h as f32 * p.dt;
        }
        let step = (r.speed * p.dt) as f64;
        if d <= step {
            (x, y) = (q[0] as f64, q[1] as f64);
        } else {
            (x, y) = (x + dx * step / d, y + dy * step / d);
        }
    }
    unreachable!()
}

#[test]
fn pursuit_chases_what_it_sees_and_is_never_earlier_than_interception() {
    let (_, mut world) = mispredicted_world();
    // A pursuer lags one step behind what it sees: it closes only on a target that moves
    // less than the proximity in a step (here 5 m).
    world.proximity = 6.0;
    let plan = [a(0, 0)];
    let start_under = |world: &mut Problem, execution| {
        world.execution = execution;
        sim::executed_schedule(world, &plan).start[0]
    };
    let intercepted = start_under(&mut world, gpu_rollouts::Execution::Intercept);
    let blind = start_under(&mut world, gpu_rollouts::Execution::Rendezvous);
    let pursued = start_under(&mut world, gpu_rollouts::Execution::Pursuit);
    assert_eq!(pursued, pursuit_by_definition(&world, 0, 0));
    // Chasing the seen position costs time against flying to where the target will be, and
    // gains against flying blind to the forecast's rendezvous.
    assert_eq!((intercepted, blind), (11.0, 18.0));
    assert!(
        pursued > intercepted && pursued < blind,
        "pursued arrival {pursued}"
    );
    // Moving farther than the proximity in a step, the target is caught only once it rests
    // at the end of its track.
    world.proximity = 1.0;
    let never = start_under(&mut world, gpu_rollouts::Execution::Pursuit);
    assert!(never >= 60.0, "pursued arrival {never}");
    // A target at rest: pursuit is the straight flight, the arrival rule's answer.
    let mut still = world.clone();
    still.targets = vec![static_target(100.0, 0.0, 60)];
    assert_eq!(sim::executed_schedule(&still, &plan).start[0], 10.0);
}

#[test]
fn a_pursuing_ground_robot_follows_the_shortest_path_around_a_wall() {
    // The wall of `ground_robots_go_around_obstacles_uavs_fly_over`: a ground robot pursuing
    // a target at rest behind it turns the wall's corners within its steps, so it arrives when
    // the shortest path allows, as the arrival rule says; the UAV flies over.
    let wall = vec![[10.0, -20.0], [12.0, -20.0], [12.0, 20.0], [10.0, 20.0]];
    let mut p = problem(
        vec![robot(0.0, 0.0, 1.0, true), robot(0.0, 0.0, 1.0, false)],
        vec![subtask(0, 1.0, (0, 1)), subtask(0, 1.0, (1, 1))],
        vec![0b01, 0b10],
        vec![static_target(22.0, 0.0, 400)],
    );
    p.obstacles = ObstacleMap::new(&[wall], 0.5);
    p.execution = gpu_rollouts::Execution::Pursuit;
    let pursued = sim::executed_schedule(&p, &[a(0, 0), a(1, 1)]);
    let rule = |n| sim::arrival(&p, n, [0.0, 0.0], 0.0, 0, Sample::NONE);
    assert_eq!(pursued.start[0], rule(0));
    assert_eq!(pursued.start[1], rule(1));
    // Every step of the way stays clear of the wall.
    let mut x = [0.0f32, 0.0];
    for _ in 0..60 {
        let next = sim::pursuit_step(&p.obstacles, true, 1.0, 1.0, x, [22.0, 0.0]);
        assert!(
            p.obstacles.visible(x, next),
            "{x:?} → {next:?} crosses the wall"
        );
        x = next;
    }
    assert!(gpu_rollouts::obstacle_map::distance(x, [22.0, 0.0]) < 1e-3);
}
