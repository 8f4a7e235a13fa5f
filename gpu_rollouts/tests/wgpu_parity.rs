//! The wgpu backend against the CPU reference on randomized problems.
//!
//! Needs a Vulkan (or Metal/DX12) adapter; on Debian, Mesa lavapipe (`mesa-vulkan-drivers`,
//! installed by `scripts/install-test-deps.sh`) is enough. Without one these tests fail when
//! the environment variable `CI` is set and print "skipped: …" otherwise.
//!
//! Tolerance: completed assignments must be identical; CVaR, mean and nominal makespans must
//! agree within 1e-4 relative (on lavapipe they are bit-identical, which the tests report).

use std::sync::OnceLock;

use gpu_rollouts::sim::Stream;
use gpu_rollouts::{
    ArrivalQuery, Assignment, Backend, CpuBackend, ObstacleMap, PlanOutcome, PlanRequest, Problem,
    RobotState, SubtaskSpec, TargetTrack, WgpuBackend, WgpuOptions,
};

/// Relative tolerance on CVaR and makespans.
const TOLERANCE: f32 = 1e-4;

fn gpu() -> Option<&'static WgpuBackend> {
    static GPU: OnceLock<Option<WgpuBackend>> = OnceLock::new();
    GPU.get_or_init(|| match WgpuBackend::new() {
        Ok(g) => Some(g),
        Err(e) => {
            if std::env::var_os("CI").is_some() {
                panic!(
                    "CI needs a GPU adapter for the wgpu tests (install mesa-vulkan-drivers): {e}"
                );
            }
            eprintln!("skipped: {e}");
            None
        }
    })
    .as_ref()
}

/// A fresh backend with options (for tests that change or break it).
fn gpu_with(options: WgpuOptions) -> Option<WgpuBackend> {
    match WgpuBackend::with_options(options) {
        Ok(g) => Some(g),
        Err(e) => {
            if std::env::var_os("CI").is_some() {
                panic!("CI needs a GPU adapter for the wgpu tests: {e}");
            }
            eprintln!("skipped: {e}");
            None
        }
    }
}

struct Rng(Stream);

impl Rng {
    fn f(&mut self) -> f32 {
        self.0.next_f32()
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
    fn below(&mut self, n: u32) -> u32 {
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

/// A random problem: moving targets with growing radii, ground robots and UAVs, a random
/// precedence DAG, exclusions, several groups per subtask, obstacles and z samples.
fn random_problem(seed: u32, samples: u32) -> Problem {
    let mut r = Rng(Stream::new(seed));
    let n_robots = 1 + r.below(8) as usize;
    let n_targets = 1 + r.below(4) as usize;
    let n_subtasks = 1 + r.below(12) as usize;
    let steps = 80 + r.below(200) as usize;
    let dt = [0.5f32, 1.0, 2.0][r.below(3) as usize];
    let robots: Vec<RobotState> = (0..n_robots)
        .map(|_| RobotState {
            speed: r.range(1.0, 6.0),
            ground: r.f() < 0.5,
            position: [r.range(0.0, 200.0), r.range(0.0, 200.0)],
            free_at: if r.f() < 0.3 { r.range(0.0, 20.0) } else { 0.0 },
        })
        .collect();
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
            let mut mask = 0u64;
            let size = 1 + r.below(2.min(n_robots as u32));
            for _ in 0..size {
                mask |= 1 << r.below(n_robots as u32);
            }
            groups.push(mask);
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
    Problem {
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
    }
}

/// Random plans: prefixes in a valid (precedence-respecting) order, random groups and seeds.
fn random_plans(problem: &Problem, seed: u32, count: usize) -> Vec<PlanRequest> {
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

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= TOLERANCE * a.abs().max(b.abs()).max(1.0)
}

/// Asserts GPU ≡ CPU on the batch; returns (plans, bit-identical plans).
fn assert_parity(what: &str, cpu: &[PlanOutcome], gpu: &[PlanOutcome]) -> (usize, usize) {
    assert_eq!(cpu.len(), gpu.len(), "{what}: result count");
    let mut exact = 0;
    for (i, (c, g)) in cpu.iter().zip(gpu).enumerate() {
        assert_eq!(
            c.assignment, g.assignment,
            "{what}, plan {i}: assignments differ"
        );
        for (name, x, y) in [
            ("cvar", c.cvar, g.cvar),
            ("mean", c.mean, g.mean),
            ("nominal", c.nominal, g.nominal),
        ] {
            assert!(close(x, y), "{what}, plan {i}: {name} cpu {x} vs gpu {y}");
        }
        exact += usize::from(
            c.cvar.to_bits() == g.cvar.to_bits()
                && c.mean.to_bits() == g.mean.to_bits()
                && c.nominal.to_bits() == g.nominal.to_bits(),
        );
    }
    (cpu.len(), exact)
}

#[test]
fn randomized_problems_match_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    let (mut total, mut exact) = (0, 0);
    for seed in 0..40u32 {
        let samples = [1u32, 7, 50, 64, 100][seed as usize % 5];
        let mut problem = random_problem(seed, samples);
        if seed % 2 == 1 {
            problem.obstacles = cluttered_map(seed);
        }
        problem.validate().expect("generator makes valid problems");
        let plans = random_plans(&problem, seed, 24);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = gpu.run(&problem, &plans).expect("gpu");
        let (t, e) = assert_parity(&format!("problem {seed}"), &cpu, &g);
        total += t;
        exact += e;
    }
    eprintln!(
        "{exact}/{total} plans bit-identical on {}",
        gpu.adapter_name()
    );
    assert_eq!(gpu.failure(), None);
}

#[test]
fn oversize_batches_are_split_and_stay_in_order() {
    // Chunks of 7 plans through a ring of 2 slots: 100 plans take 15 dispatches, each slot
    // reused while the other is in flight.
    let Some(gpu) = gpu_with(WgpuOptions {
        max_chunk: Some(7),
        ring: 2,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    let problem = random_problem(1234, 20);
    let plans = random_plans(&problem, 99, 100);
    let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
    let g = gpu.run(&problem, &plans).expect("gpu");
    assert_parity("split batch", &cpu, &g);
    let stats = gpu.take_stats();
    assert_eq!(stats.chunks, 15, "{stats:?}");
    assert_eq!(stats.plans, 100);
    assert_eq!(stats.cpu_plans, 0);
    // The problem buffer is reused for a second batch; a different problem replaces it.
    let other = random_problem(4321, 5);
    let plans2 = random_plans(&other, 5, 30);
    assert_parity(
        "second problem",
        &CpuBackend.run(&other, &plans2).expect("cpu"),
        &gpu.run(&other, &plans2).expect("gpu"),
    );
    assert_parity(
        "first problem again",
        &cpu,
        &gpu.run(&problem, &plans).expect("gpu"),
    );
}

#[test]
fn timestamps_measure_kernel_time_when_supported() {
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    let problem = random_problem(77, 50);
    let plans = random_plans(&problem, 1, 64);
    gpu.run(&problem, &plans).expect("gpu");
    let stats = gpu.take_stats();
    assert_eq!(stats.batches, 1);
    assert!(stats.wall_ms > 0.0);
    if gpu.has_timestamps() {
        let ms = stats.gpu_ms.expect("timestamps were requested");
        assert!(ms > 0.0 && ms <= stats.wall_ms * 1.5, "{stats:?}");
    } else {
        assert_eq!(stats.gpu_ms, None);
    }
}

#[test]
fn device_loss_falls_back_to_the_cpu_with_the_same_results() {
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    let problem = random_problem(5, 16);
    let plans = random_plans(&problem, 3, 20);
    let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
    assert_parity("before", &cpu, &gpu.run(&problem, &plans).expect("gpu"));
    gpu.simulate_device_loss();
    let after = gpu.run(&problem, &plans).expect("falls back, no error");
    assert_eq!(after, cpu, "the fallback loses nothing");
    assert!(gpu.failure().is_some(), "the loss is recorded");
    assert_eq!(gpu.take_stats().cpu_plans, 20);
    // Later batches keep running on the CPU.
    assert_eq!(gpu.run(&problem, &plans).expect("cpu"), cpu);
}

#[test]
fn invalid_input_is_an_error_not_a_fallback() {
    let Some(gpu) = gpu() else { return };
    let problem = random_problem(11, 4);
    let bad = PlanRequest {
        assigned: vec![Assignment {
            subtask: 60,
            group: 0,
        }],
        seed: 0,
    };
    let err = gpu.run(&problem, &[bad]).expect_err("no subtask 60");
    assert!(err.to_string().contains("no subtask 60"), "{err}");
    // A precedence cycle is rejected before it reaches the device.
    let mut cyclic = random_problem(12, 4);
    if cyclic.subtasks.len() >= 2 {
        cyclic.subtasks[0].predecessors = 0b10;
        cyclic.subtasks[1].predecessors = 0b01;
        let err = gpu
            .run(
                &cyclic,
                &[PlanRequest {
                    assigned: vec![],
                    seed: 0,
                }],
            )
            .expect_err("cycle");
        assert!(err.to_string().contains("cycle"), "{err}");
    }
}

#[test]
fn too_many_samples_for_the_kernel_run_on_the_cpu() {
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    let problem = random_problem(3, 1500);
    let plans = random_plans(&problem, 2, 3);
    let out = gpu.run(&problem, &plans).expect("cpu path");
    assert_eq!(out, CpuBackend.run(&problem, &plans).expect("cpu"));
    assert_eq!(gpu.take_stats().cpu_plans, 3);
}

/// A map like the scenes': several convex and non-convex polygons, 15–40 graph nodes.
fn cluttered_map(seed: u32) -> ObstacleMap {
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

#[test]
fn single_arrivals_and_ground_distances_match_bit_for_bit() {
    let Some(gpu) = gpu() else { return };
    let mut mismatches = Vec::new();
    let mut total = 0;
    for seed in 0..30u32 {
        let mut problem = random_problem(100 + seed, 8);
        problem.obstacles = cluttered_map(seed);
        let mut r = Rng(Stream::new(seed));
        let queries: Vec<ArrivalQuery> = (0..200)
            .map(|_| ArrivalQuery {
                robot: r.below(problem.robots.len() as u32),
                position: [r.range(0.0, 200.0), r.range(0.0, 200.0)],
                free: problem.t0 + r.range(0.0, 40.0),
                target: r.below(problem.targets.len() as u32),
                sample: (r.f() < 0.5).then(|| r.below(problem.samples)),
            })
            .collect();
        let got = gpu.probe_arrivals(&problem, &queries).expect("probe");
        for (q, (arrival, distance)) in queries.iter().zip(got) {
            let offset = q.sample.map_or([0.0, 0.0], |s| {
                problem.sample_offsets[s as usize * problem.targets.len() + q.target as usize]
            });
            let want = gpu_rollouts::sim::arrival(
                &problem,
                q.robot as usize,
                q.position,
                q.free,
                q.target as usize,
                offset,
            );
            let goal = gpu_rollouts::sim::target_at(&problem, q.target as usize, 0, offset);
            let src = problem.obstacles.from_source(q.position);
            let want_d = problem.obstacles.distance_from(&src, goal);
            total += 1;
            if want.to_bits() != arrival.to_bits() || want_d.to_bits() != distance.to_bits() {
                mismatches.push(format!(
                    "map {seed} {q:?}: arrival cpu {want} gpu {arrival}, distance cpu {want_d} gpu {distance}"
                ));
            }
        }
    }
    assert!(
        mismatches.is_empty(),
        "{} of {total} differ:\n{}",
        mismatches.len(),
        mismatches[..mismatches.len().min(10)].join("\n")
    );
}
