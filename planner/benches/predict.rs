//! Inference cost of the predictors: every target of a scene at one time step (what the online
//! loop does per forecast), with a 100-step history and the scene's full horizon.

use criterion::{Criterion, criterion_group, criterion_main};
use planner::predict::shipped::shipped_predictor;
use planner::predict::{ConstantVelocity, Predictor, RnnKind, world_trajectories};
use planner::scene::Scenario;

fn bench(c: &mut Criterion) {
    for scene in ["scene-1", "scene-2"] {
        let s = Scenario::load(scene).expect("scene");
        let horizon = s.horizon_steps();
        let truth = world_trajectories(&s, 1, 101);
        let mut predictors: Vec<Box<dyn Predictor>> = vec![Box::new(ConstantVelocity::default())];
        for kind in [RnnKind::Lstm, RnnKind::Gru] {
            predictors.push(Box::new(
                shipped_predictor(&s, kind).expect("shipped").expect("fits"),
            ));
        }
        for p in &predictors {
            c.bench_function(&format!("{scene}_{}_all_targets_one_step", p.name()), |b| {
                b.iter(|| {
                    for (m, y) in truth.iter().enumerate() {
                        std::hint::black_box(p.predict(m, y, horizon).expect("predicts"));
                    }
                })
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
