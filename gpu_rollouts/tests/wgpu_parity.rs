//! The wgpu backend against the CPU reference on randomized problems.
//!
//! Needs a Vulkan (or Metal/DX12) adapter; on Debian, Mesa lavapipe (`mesa-vulkan-drivers`,
//! installed by `scripts/install-test-deps.sh`) is enough. Without one these tests fail under
//! CI and print "skipped: …" otherwise (`test_support::require_peer`).
//!
//! Tolerance (`sim::ETA_TOLERANCE`, ARCHITECTURE.md "GPU parity"): completed assignments must
//! be identical; CVaR, mean and nominal makespans must agree within 1e-4 relative. In the
//! exact build on a software adapter (lavapipe rounds like the CPU) they must be
//! bit-identical; in the lossy build (`Arithmetic::Lossy`, division and sqrt off by up to 2
//! ulp, a stand-in for hardware) and on hardware only the tolerance holds.

use std::sync::OnceLock;

use gpu_rollouts::testgen::{
    Rng, cluttered_map, grid_problem, random_plans, random_problem, wide_problem,
};
use gpu_rollouts::{
    Arithmetic, ArrivalQuery, Assignment, Backend, CpuBackend, PlanOutcome, PlanRequest, Problem,
    WgpuBackend, WgpuOptions,
};

/// Relative tolerance on CVaR and makespans.
const TOLERANCE: f32 = gpu_rollouts::sim::ETA_TOLERANCE;

/// Whether `gpu` must give the CPU's results bit for bit: the exact build on a software
/// adapter, which rounds every operation as the CPU does.
fn bit_exact(gpu: &WgpuBackend) -> bool {
    gpu.is_software() && gpu.arithmetic() == Arithmetic::Exact
}

/// Asserts that no batch of `gpu` left the device: no plan ran on the CPU (a software
/// adapter's loop limit included: the evaluation goes on from saved states), no spot check
/// disputed a plan, and the device was not given up.
fn assert_on_device(gpu: &WgpuBackend) {
    let stats = gpu.stats();
    assert_eq!(gpu.failure(), None, "the device was given up: {stats:?}");
    assert_eq!(stats.disputed_plans, 0, "{stats:?}");
    assert_eq!(stats.cut_short_batches, 0, "{stats:?}");
    assert_eq!(
        stats.cpu_plans, 0,
        "a batch fell back to the CPU: {stats:?}"
    );
}

fn gpu() -> Option<&'static WgpuBackend> {
    static GPU: OnceLock<Option<WgpuBackend>> = OnceLock::new();
    GPU.get_or_init(|| match WgpuBackend::new() {
        Ok(g) => Some(g),
        Err(e) => missing_gpu(&e),
    })
    .as_ref()
}

/// A fresh backend with options (for tests that change or break it).
fn gpu_with(options: WgpuOptions) -> Option<WgpuBackend> {
    match WgpuBackend::with_options(options) {
        Ok(g) => Some(g),
        Err(e) => missing_gpu(&e),
    }
}

/// Reports the missing adapter (fails under CI, else prints "skipped: ...").
fn missing_gpu<T>(e: &dyn std::fmt::Display) -> Option<T> {
    test_support::require_peer(
        None,
        &format!("a GPU adapter for wgpu ({e})"),
        test_support::install::GPU,
    )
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
    let (mut with_residuals, mut per_task, mut sensing, mut earliest) = (0, 0, 0, 0);
    for seed in 0..40u32 {
        let samples = [1u32, 7, 50, 64, 100][seed as usize % 5];
        let mut problem = random_problem(seed, samples);
        if seed % 2 == 1 {
            problem.obstacles = cluttered_map(seed);
        }
        problem.validate().expect("generator makes valid problems");
        with_residuals += usize::from(!problem.residual_paths.is_empty());
        per_task += usize::from(!problem.tasks.is_empty());
        sensing += usize::from(problem.sensing_radius > 0.0);
        earliest += usize::from(problem.rollout == gpu_rollouts::RolloutOrder::Earliest);
        let plans = random_plans(&problem, seed, 24);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = gpu.run(&problem, &plans).expect("gpu");
        let (t, e) = assert_parity(&format!("problem {seed}"), &cpu, &g);
        total += t;
        exact += e;
    }
    eprintln!(
        "{exact}/{total} plans bit-identical on {} ({with_residuals} problems with residual \
         paths, {per_task} with the per-task objective, {sensing} with a sensing radius, \
         {earliest} with earliest-start rollouts)",
        gpu.adapter_name()
    );
    assert!(
        with_residuals >= 8,
        "only {with_residuals} problems drew residual paths"
    );
    assert!(per_task >= 8, "only {per_task} problems are per task");
    assert!(sensing >= 8, "only {sensing} problems sense on the way");
    assert!(
        earliest >= 8,
        "only {earliest} problems roll out earliest-first"
    );
    if bit_exact(gpu) {
        assert_eq!(
            exact, total,
            "the exact build on a software adapter is bit-exact"
        );
    }
    assert_on_device(gpu);
}

#[test]
fn problems_beyond_64_robots_with_many_groups_match_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    let (mut total, mut exact) = (0, 0);
    for seed in 0..6u32 {
        let samples = [16u32, 100][seed as usize % 2];
        let mut problem = wide_problem(seed, samples);
        if seed % 2 == 1 {
            problem.obstacles = cluttered_map(seed);
        }
        problem.validate().expect("generator makes valid problems");
        assert!(problem.robots.len() > 64, "{} robots", problem.robots.len());
        assert!(
            problem.subtasks[0].group_count >= 60,
            "{} groups",
            problem.subtasks[0].group_count
        );
        // Some groups hold robots past index 64 (the old masks' high word and beyond).
        assert!(problem.groups.iter().flatten().any(|&n| n >= 64));
        let plans = random_plans(&problem, seed, 16);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = gpu.run(&problem, &plans).expect("gpu");
        let (t, e) = assert_parity(&format!("wide problem {seed}"), &cpu, &g);
        total += t;
        exact += e;
    }
    eprintln!(
        "{exact}/{total} wide plans bit-identical on {}",
        gpu.adapter_name()
    );
    if bit_exact(gpu) {
        assert_eq!(
            exact, total,
            "the exact build on a software adapter is bit-exact"
        );
    }
    assert_on_device(gpu);
}

#[test]
fn under_a_perfect_forecast_the_device_eval_is_the_realised_makespan() {
    // No regions: every sample is the forecast, and the forecast is the world. The device's
    // Eval must then equal the CPU's execution of the completed plan in that world, under
    // every execution model.
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    for seed in 0..8u32 {
        let mut problem = random_problem(seed, 4);
        for t in &mut problem.targets {
            t.radius.iter_mut().for_each(|r| *r = 0.0);
        }
        problem.residual_paths.clear();
        problem.sample_residuals.clear();
        for execution in [
            gpu_rollouts::Execution::Rendezvous,
            gpu_rollouts::Execution::Intercept,
            gpu_rollouts::Execution::Pursuit,
        ] {
            problem.execution = execution;
            let plans = random_plans(&problem, seed, 6);
            for o in gpu.run(&problem, &plans).expect("gpu") {
                let mut world = problem.clone();
                world.plan_tracks = Some(problem.targets.clone());
                let realised = gpu_rollouts::sim::average_makespan(
                    &world,
                    &gpu_rollouts::sim::executed_schedule(&world, &o.assignment),
                );
                assert!(
                    close(o.cvar, realised) && close(o.mean, realised),
                    "problem {seed} {execution:?}: device Eval {} / {} vs realised {realised}",
                    o.cvar,
                    o.mean
                );
            }
        }
    }
    assert_on_device(&gpu);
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
    assert_on_device(&gpu);
}

#[test]
fn timestamps_measure_kernel_time_when_supported() {
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    let problem = random_problem(77, 50);
    let plans = random_plans(&problem, 1, 64);
    gpu.run(&problem, &plans).expect("gpu");
    assert_on_device(&gpu);
    let stats = gpu.take_stats();
    assert_eq!(stats.batches, 1);
    assert!(stats.wall_ms > 0.0);
    // The host's part of the call and its waits for the device split the call's time.
    assert!(stats.host_ms > 0.0 && stats.wait_ms > 0.0, "{stats:?}");
    assert!(stats.wait_ms <= stats.wall_ms, "{stats:?}");
    assert_eq!(stats.max_in_flight, 1, "{stats:?}");
    if gpu.has_timestamps() {
        let ms = stats.gpu_ms.expect("timestamps were requested");
        assert!(ms > 0.0 && ms <= stats.wall_ms * 1.5, "{stats:?}");
        // Each kernel is timed on its own, and together they are the whole.
        let rollout = stats.rollout_ms.expect("rollout time");
        let evaluate = stats.evaluate_ms.expect("evaluation time");
        assert!(rollout > 0.0 && evaluate > 0.0, "{stats:?}");
        assert!(
            (rollout + evaluate - ms).abs() <= 1e-9 * ms.max(1.0),
            "{stats:?}"
        );
    } else {
        assert_eq!(stats.gpu_ms, None);
        assert_eq!((stats.rollout_ms, stats.evaluate_ms), (None, None));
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
    let problem = random_problem(3, gpu_rollouts::MAX_GPU_SAMPLES + 1);
    let plans = random_plans(&problem, 2, 3);
    let out = gpu.run(&problem, &plans).expect("cpu path");
    assert_eq!(out, CpuBackend.run(&problem, &plans).expect("cpu"));
    assert_eq!(gpu.take_stats().cpu_plans, 3);
}

#[test]
fn thousands_of_samples_run_on_the_device_with_a_top_k_cvar() {
    // Up to the kernels' z = 4096: only the CVaR's tail is ranked and kept sorted. Every
    // batch must run on the device (none past a software adapter's loop limit).
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    let (mut total, mut exact) = (0, 0);
    for (seed, samples) in [(0u32, 1000u32), (1, 4096), (2, 2500)] {
        let mut problem = random_problem(900 + seed, samples);
        problem.alpha = [0.05, 0.1, 0.3][seed as usize];
        if seed == 1 {
            problem.obstacles = cluttered_map(seed);
        }
        let plans = random_plans(&problem, seed, 6);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = gpu.run(&problem, &plans).expect("gpu");
        let (t, e) = assert_parity(&format!("z = {samples}"), &cpu, &g);
        total += t;
        exact += e;
    }
    assert_on_device(&gpu);
    eprintln!(
        "{exact}/{total} plans bit-identical at z up to 4096 on {}",
        gpu.adapter_name()
    );
    if bit_exact(&gpu) {
        assert_eq!(
            exact, total,
            "the exact build on a software adapter is bit-exact"
        );
    }
}

#[test]
fn the_wide_evaluation_shares_workgroups_among_plans_when_z_is_small() {
    // z ≤ 32 puts 64 / next_pow2(z) plans in one `evaluate` workgroup; plan counts that are
    // not a multiple of that leave lanes with no plan, which must write nothing.
    let Some(wide) = gpu_with(WgpuOptions {
        kernels: gpu_rollouts::Kernels::Wide,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    if wide.kernels() != "wide" {
        eprintln!(
            "{}: the wide kernels were replaced ({})",
            wide.adapter_name(),
            wide.self_check()
        );
        return;
    }
    for (seed, samples, count) in [
        (0u32, 1u32, 70usize),
        (1, 3, 23),
        (2, 16, 9),
        (3, 32, 5),
        (4, 50, 3),
    ] {
        let mut problem = random_problem(700 + seed, samples);
        if seed % 2 == 1 {
            problem.obstacles = cluttered_map(seed);
            // Ground pursuit steps through a cluttered map past lavapipe's loop limit per
            // invocation (its batches then run on the CPU, counted): this test is about the
            // workgroup layout, which every execution model shares.
            if problem.execution == gpu_rollouts::Execution::Pursuit {
                problem.execution = gpu_rollouts::Execution::Intercept;
            }
        }
        let plans = random_plans(&problem, seed, count);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = wide.run(&problem, &plans).expect("gpu");
        assert_parity(&format!("wide, z = {samples}, {count} plans"), &cpu, &g);
    }
    assert_on_device(&wide);
}

#[test]
fn single_arrivals_and_ground_distances_match_bit_for_bit() {
    let Some(gpu) = gpu() else { return };
    let mut mismatches = Vec::new();
    let mut total = 0;
    for seed in 0..30u32 {
        let mut problem = random_problem(100 + seed, 8);
        problem.obstacles = cluttered_map(seed);
        let mut r = Rng::new(seed);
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
            let offset = q.sample.map_or(gpu_rollouts::Sample::NONE, |s| {
                problem.sample(s as usize, q.target as usize)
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

#[test]
fn the_start_up_self_check_guards_the_kernel_choice() {
    // Default: the kernels chosen for the adapter pass the check against the CPU reference.
    let Some(gpu) = gpu() else { return };
    assert!(gpu.self_check().contains("passed"), "{}", gpu.self_check());
    assert_ne!(gpu.kernels(), "none");
    // Forced onto the wide kernels: on a software adapter (lavapipe, bit-identical to the
    // CPU) they must pass the check and be kept. A hardware GPU may round differently (see
    // the README on the tolerance), so there the backend either keeps them or replaces them
    // after a mismatch; either way what it then computes matches the CPU reference.
    let Some(wide) = gpu_with(WgpuOptions {
        kernels: gpu_rollouts::Kernels::Wide,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    let note = wide.self_check().to_string();
    if wide.is_software() {
        assert_eq!(wide.kernels(), "wide", "{note}");
        assert!(note.starts_with("wide kernels passed"), "{note}");
    }
    match wide.kernels() {
        "wide" => assert!(note.starts_with("wide kernels passed"), "{note}"),
        "single-lane" => assert!(note.contains("wide kernels failed"), "{note}"),
        other => assert!(note.contains("run on the CPU"), "{other}: {note}"),
    }
    eprintln!(
        "{}: forced wide → {} ({note})",
        wide.adapter_name(),
        wide.kernels()
    );
    for seed in 0..6u32 {
        let mut problem = random_problem(500 + seed, 32);
        problem.obstacles = cluttered_map(seed);
        let plans = random_plans(&problem, seed, 24);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = wide.run(&problem, &plans).expect("gpu");
        assert_parity(&format!("forced wide, problem {seed}"), &cpu, &g);
    }
    if wide.kernels() != "none" {
        assert_on_device(&wide);
    }
    // Without the check, the requested kernels are kept as they are.
    let Some(unchecked) = gpu_with(WgpuOptions {
        kernels: gpu_rollouts::Kernels::SingleLane,
        self_check: false,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    assert_eq!(unchecked.kernels(), "single-lane");
    assert_eq!(unchecked.self_check(), "not run");
}

#[test]
fn calls_from_two_threads_at_once_are_both_in_flight_and_match_the_cpu() {
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    let mut problem = random_problem(91, 16);
    problem.execution = gpu_rollouts::Execution::Intercept;
    let batches = [random_plans(&problem, 1, 24), random_plans(&problem, 2, 24)];
    let start = std::sync::Barrier::new(2);
    let results: Vec<Vec<PlanOutcome>> = std::thread::scope(|scope| {
        let calls: Vec<_> = batches
            .iter()
            .map(|plans| {
                let (gpu, problem, start) = (&gpu, &problem, &start);
                scope.spawn(move || {
                    start.wait();
                    gpu.run(problem, plans).expect("gpu")
                })
            })
            .collect();
        calls.into_iter().map(|c| c.join().expect("call")).collect()
    });
    for (i, (plans, got)) in batches.iter().zip(&results).enumerate() {
        let cpu = CpuBackend.run(&problem, plans).expect("cpu");
        assert_parity(&format!("thread {i}"), &cpu, got);
    }
    assert_on_device(&gpu);
    let stats = gpu.take_stats();
    assert_eq!(stats.batches, 2, "{stats:?}");
    // Each call takes a few hundred ms on lavapipe, so the second enters while the first runs.
    assert_eq!(stats.max_in_flight, 2, "{stats:?}");
}

#[test]
fn first_legs_follow_every_change_of_the_problem_between_batches() {
    // The backend keeps the uploaded problem (and its first legs) while its fingerprint stays
    // the same. Batches that change only what the legs depend on besides the problem's words
    // (the proximity, the sensing radius, the planning time), then change back, must each
    // match the CPU.
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    for seed in 0..6u32 {
        let mut base = random_problem(4200 + seed, 16);
        base.execution = gpu_rollouts::Execution::Rendezvous;
        if seed % 2 == 1 {
            base.obstacles = cluttered_map(seed);
        }
        let plans = random_plans(&base, seed, 12);
        let variants = [
            base.clone(),
            Problem {
                proximity: base.proximity + 12.0,
                ..base.clone()
            },
            Problem {
                sensing_radius: 60.0,
                ..base.clone()
            },
            Problem {
                t0: base.t0 + 3.0,
                ..base.clone()
            },
            base.clone(),
        ];
        for (i, problem) in variants.iter().enumerate() {
            let cpu = CpuBackend.run(problem, &plans).expect("cpu");
            let g = gpu.run(problem, &plans).expect("gpu");
            assert_parity(&format!("seed {seed}, variant {i}"), &cpu, &g);
        }
    }
    assert_on_device(&gpu);
}

#[test]
fn a_device_slower_than_one_wait_is_waited_for_not_dropped() {
    // Every wait lasts 1 µs, far less than any chunk takes: the backend waits again each time
    // (as it would on a busy machine, where a chunk outlasts the default 120 s wait) and keeps
    // the device. Before, the first such wait failed the start-up self-check and every batch
    // went to the CPU.
    let Some(gpu) = gpu_with(WgpuOptions {
        timeout: std::time::Duration::from_micros(1),
        ..WgpuOptions::default()
    }) else {
        return;
    };
    assert!(
        gpu.self_check().contains("passed"),
        "self-check: {}",
        gpu.self_check()
    );
    assert_eq!(gpu.failure(), None);
    let problem = random_problem(2026, 30);
    let plans = random_plans(&problem, 5, 48);
    let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
    assert_parity("slow waits", &cpu, &gpu.run(&problem, &plans).expect("gpu"));
    assert_on_device(&gpu);
    let stats = gpu.take_stats();
    assert_eq!(stats.plans, 48, "{stats:?}");
    if gpu.is_software() {
        // A software adapter never finishes a chunk within 1 µs.
        assert!(stats.slow_waits > 0, "{stats:?}");
    }
}

#[test]
fn pursuit_runs_on_the_device_as_on_the_cpu() {
    // Every robot pursues what it sees, step by step (`sim::pursuit_step`), on random problems
    // with and without obstacles: the device's outcomes are the CPU's, and every batch ran
    // on the device (on a software adapter, samples its loop limit cuts short go on from
    // their saved states). Its own backend: its statistics are its batches' alone.
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    for seed in 0..6u32 {
        let mut problem = random_problem(900 + seed, 8);
        problem.execution = gpu_rollouts::Execution::Pursuit;
        let plans = random_plans(&problem, seed, 8);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = gpu.run(&problem, &plans).expect("gpu");
        assert_parity(&format!("pursuit, problem {seed}"), &cpu, &g);
    }
    assert_on_device(&gpu);
}

#[test]
fn an_evaluation_stopped_anywhere_goes_on_to_the_cpus_outcomes() {
    // Each invocation of the resumable evaluation stops after a few of its limit checks, as
    // if llvmpipe's loop limit were reached there: mid-pursuit, between the members of a
    // group, between subtasks, before the loss. The samples go on from their saved states
    // over many dispatches and rounds, and every plan still comes out as on the CPU.
    let Some(gpu) = gpu_with(WgpuOptions {
        checks_per_invocation: Some(6),
        ..WgpuOptions::default()
    }) else {
        return;
    };
    if !gpu.is_software() {
        eprintln!(
            "{}: the resumable evaluation is for software adapters",
            gpu.adapter_name()
        );
        return;
    }
    for seed in 0..4u32 {
        let mut problem = random_problem(940 + seed, 6);
        problem.execution = [
            gpu_rollouts::Execution::Pursuit,
            gpu_rollouts::Execution::Rendezvous,
        ][seed as usize % 2];
        if seed < 2 {
            problem.obstacles = cluttered_map(seed);
        }
        let plans = random_plans(&problem, seed, 5);
        let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
        let g = gpu.run(&problem, &plans).expect("gpu");
        let (total, exact) =
            assert_parity(&format!("stopped evaluation, problem {seed}"), &cpu, &g);
        if bit_exact(&gpu) {
            assert_eq!(
                exact, total,
                "problem {seed}: the resumed evaluation is bit-exact"
            );
        }
    }
    assert_on_device(&gpu);
    let stats = gpu.take_stats();
    assert!(stats.extra_rounds > 0, "no round was needed: {stats:?}");
}

/// The plans of `problems` on `gpu` against the CPU: assignments identical, values within the
/// tolerance (bit for bit where [`bit_exact`]); returns (plans, bit-identical plans).
fn parity_on(
    gpu: &WgpuBackend,
    what: &str,
    problems: &[(Problem, Vec<PlanRequest>)],
) -> (usize, usize) {
    let (mut total, mut exact, mut worst) = (0, 0, 0.0f32);
    for (k, (problem, plans)) in problems.iter().enumerate() {
        let cpu = CpuBackend.run(problem, plans).expect("cpu");
        let g = gpu.run(problem, plans).expect("gpu");
        let (t, e) = assert_parity(&format!("{what} {k} ({:?})", problem.execution), &cpu, &g);
        total += t;
        exact += e;
        for (c, d) in cpu.iter().zip(&g) {
            for (x, y) in [(c.cvar, d.cvar), (c.mean, d.mean), (c.nominal, d.nominal)] {
                worst = worst.max((x - y).abs() / x.abs().max(y.abs()).max(1.0));
            }
        }
    }
    eprintln!("{what}: largest relative difference {worst:e} (tolerance {TOLERANCE:e})");
    if bit_exact(gpu) {
        assert_eq!(
            exact, total,
            "{what}: the exact build on a software adapter is bit-exact"
        );
    }
    (total, exact)
}

/// Problems on round numbers (`testgen::grid_problem`), where exact geometric ties are the rule:
/// under every execution model, with and without a cluttered map (no pursuit there: it steps
/// past llvmpipe's loop limit), small z.
fn grid_cases() -> Vec<(Problem, Vec<PlanRequest>)> {
    (0..9u32)
        .map(|seed| {
            let mut problem = grid_problem(3100 + seed, [4u32, 16, 33][seed as usize % 3]);
            problem.execution = [
                gpu_rollouts::Execution::Pursuit,
                gpu_rollouts::Execution::Rendezvous,
                gpu_rollouts::Execution::Intercept,
            ][seed as usize % 3];
            if seed % 3 != 0 && seed % 2 == 1 {
                problem.obstacles = cluttered_map(seed);
            }
            problem.validate().expect("grid problems are valid");
            let plans = random_plans(&problem, seed, 12);
            (problem, plans)
        })
        .collect()
}

#[test]
fn ties_on_round_numbers_are_decided_alike_in_the_exact_build() {
    let Some(gpu) = gpu_with(WgpuOptions {
        arithmetic: Arithmetic::Exact,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    let (total, exact) = parity_on(&gpu, "grid problem", &grid_cases());
    eprintln!(
        "exact build: {exact}/{total} grid plans bit-identical on {}",
        gpu.adapter_name()
    );
    assert_on_device(&gpu);
}

#[test]
fn the_lossy_build_keeps_the_device_and_the_cpus_decisions() {
    // Division and sqrt off by up to 2 ulp (as Vulkan allows a device): on problems where
    // exact ties are the rule and on random ones, the device stays on (self-check passed,
    // no spot-check dispute, no plan on the CPU), every completed assignment is the CPU's and
    // every η within the tolerance; and the perturbation shows (results not all bit-equal).
    let Some(gpu) = gpu_with(WgpuOptions {
        arithmetic: Arithmetic::Lossy,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    assert_eq!(gpu.arithmetic(), Arithmetic::Lossy);
    assert!(gpu.self_check().contains("passed"), "{}", gpu.self_check());
    let mut cases = grid_cases();
    for seed in 0..6u32 {
        let mut problem = random_problem(3200 + seed, [7u32, 50][seed as usize % 2]);
        if seed % 2 == 1 && problem.execution != gpu_rollouts::Execution::Pursuit {
            problem.obstacles = cluttered_map(seed);
        }
        let plans = random_plans(&problem, seed, 12);
        cases.push((problem, plans));
    }
    let (total, exact) = parity_on(&gpu, "lossy", &cases);
    eprintln!(
        "lossy build: {exact}/{total} plans bit-identical on {}",
        gpu.adapter_name()
    );
    assert!(exact < total, "the lossy build changed no result");
    assert_on_device(&gpu);
    // Single arrivals from grid points at step times: the same step, every time.
    let (problem, _) = &grid_cases()[1];
    let mut r = Rng::new(7);
    let queries: Vec<ArrivalQuery> = (0..400)
        .map(|_| ArrivalQuery {
            robot: r.below(problem.robots.len() as u32),
            position: [20.0 * r.below(11) as f32, 20.0 * r.below(11) as f32],
            free: problem.t0 + problem.dt * r.below(20) as f32,
            target: r.below(problem.targets.len() as u32),
            sample: (r.f() < 0.5).then(|| r.below(problem.samples)),
        })
        .collect();
    let got = gpu.probe_arrivals(problem, &queries).expect("probe");
    for (q, (arrival, _)) in queries.iter().zip(got) {
        let sample = q.sample.map_or(gpu_rollouts::Sample::NONE, |s| {
            problem.sample(s as usize, q.target as usize)
        });
        let (n, m) = (q.robot as usize, q.target as usize);
        let want = gpu_rollouts::sim::arrival(problem, n, q.position, q.free, m, sample);
        assert!(
            close(want, arrival),
            "{q:?}: arrival cpu {want} gpu {arrival}"
        );
    }
}

#[test]
fn a_disputed_spot_check_keeps_the_device_until_it_is_wrong_repeatedly() {
    // A device 0.1 % off in every division and sqrt (`Arithmetic::Skewed`, far beyond the
    // tolerance), its start-up self-check off. The first batch's spot check disputes its two
    // checked plans: they come back with the CPU's results, are counted and said, and the
    // device stays. The next batch of the problem is checked again; the third dispute in a row
    // gives the device up, and that batch and every later one run on the CPU.
    let Some(gpu) = gpu_with(WgpuOptions {
        arithmetic: Arithmetic::Skewed,
        self_check: false,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    let mut problem = random_problem(4711, 16);
    problem.execution = gpu_rollouts::Execution::Intercept;
    let plans = random_plans(&problem, 9, 6);
    let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
    for round in 1..=2u64 {
        let g = gpu.run(&problem, &plans).expect("gpu");
        assert_eq!(
            g[..2],
            cpu[..2],
            "round {round}: the disputed plans are the CPU's"
        );
        assert!(
            g[2..].iter().zip(&cpu[2..]).any(|(d, c)| d != c),
            "round {round}: the unchecked plans are the device's"
        );
        let stats = gpu.stats();
        assert_eq!(stats.disputed_plans, 2 * round, "{stats:?}");
        assert_eq!(stats.cpu_plans, 0, "{stats:?}");
        assert_eq!(
            gpu.failure(),
            None,
            "round {round}: one dispute keeps the device"
        );
    }
    assert_eq!(gpu.run(&problem, &plans).expect("falls back"), cpu);
    let why = gpu
        .failure()
        .expect("three disputes in a row give the device up");
    assert!(why.contains("spot checks in a row"), "{why}");
    assert_eq!(gpu.take_stats().cpu_plans, 6);
    assert_eq!(gpu.run(&problem, &plans).expect("cpu"), cpu);
}
