//! Throughput of the CPU rollout backend: complete simulations (ε-greedy rollout + z = 50
//! sampled evaluations + CVaR) per second on scene-1 at t = 0.
//!
//! `cargo bench -p planner --bench rollouts`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gpu_rollouts::{Backend, CpuBackend, PlanRequest};
use planner::online::{OnlinePlanner, RunOptions, SimWorld};
use planner::scene::Scenario;

fn bench(c: &mut Criterion) {
    let scenario = Scenario::load("scene-1").expect("embedded scene");
    let mut world = SimWorld::new(&scenario, 1, scenario.horizon_steps() + 1, Vec::new());
    let opts = RunOptions::for_scenario(&scenario);
    let mut planner = OnlinePlanner::new(&scenario, &CpuBackend, opts).expect("planner");
    let pp = planner.initial_problem(&mut world).expect("problem");
    let mut group = c.benchmark_group("cpu_backend_scene1_t0");
    for batch in [64usize, 1024] {
        let plans: Vec<PlanRequest> = (0..batch as u32)
            .map(|seed| PlanRequest {
                assigned: vec![],
                seed,
            })
            .collect();
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_function(format!("batch_{batch}_z{}", pp.problem.samples), |b| {
            b.iter(|| CpuBackend.run(&pp.problem, &plans).expect("valid batch"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
