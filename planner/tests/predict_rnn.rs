//! LSTM/GRU predictors: tiny models train reproducibly from a seed, report progress, stop on
//! request, round-trip through safetensors, and refuse bad inputs with clear errors.

use std::sync::atomic::AtomicBool;

use nalgebra::Point2;
use planner::predict::rnn::train_scene;
use planner::predict::{
    PredictError, Predictor, RnnKind, RnnPredictor, TrainOptions, shipped::shipped_predictor,
};
use planner::scene::Scenario;

fn tiny(scene: &Scenario, kind: RnnKind) -> (RnnPredictor, Vec<f64>) {
    let stop = AtomicBool::new(false);
    let mut losses = Vec::new();
    let model = train_scene(scene, &TrainOptions::tiny(kind), &stop, &mut |p| {
        if p.step == p.steps {
            losses.push(p.loss);
        }
        assert!(p.epoch >= 1 && p.epoch <= p.epochs && p.step <= p.steps);
    })
    .expect("trains");
    (model, losses)
}

fn history(scene: &Scenario, m: usize, len: usize) -> Vec<Point2<f64>> {
    planner::predict::world_trajectories(scene, 3, len)[m].clone()
}

#[test]
fn tiny_training_is_reproducible_and_round_trips() {
    let s = Scenario::load("lab").expect("scene");
    for kind in [RnnKind::Lstm, RnnKind::Gru] {
        let (a, losses) = tiny(&s, kind);
        let (b, _) = tiny(&s, kind);
        assert_eq!(losses.len(), 2, "one final report per moving target");
        assert!(losses.iter().all(|l| l.is_finite()));
        let bytes = a.to_safetensors("lab").expect("serialises");
        assert_eq!(
            bytes,
            b.to_safetensors("lab").expect("serialises"),
            "{kind:?}: same seed, same weights"
        );
        let back = RnnPredictor::from_safetensors(&bytes, "mem", &s).expect("loads");
        let h = history(&s, 0, 60);
        assert_eq!(
            a.predict(0, &h, 40).expect("predicts"),
            back.predict(0, &h, 40).expect("predicts")
        );
        let mut other = TrainOptions::tiny(kind);
        other.seed = 99;
        let c = train_scene(&s, &other, &AtomicBool::new(false), &mut |_| {}).expect("trains");
        assert_ne!(bytes, c.to_safetensors("lab").expect("serialises"));
    }
}

#[test]
fn training_stops_when_asked() {
    let s = Scenario::load("lab").expect("scene");
    let stop = AtomicBool::new(true);
    let err = train_scene(&s, &TrainOptions::tiny(RnnKind::Lstm), &stop, &mut |_| {})
        .expect_err("interrupted");
    assert_eq!(err, PredictError::Interrupted);
}

#[test]
fn bad_histories_are_clear_errors() {
    let s = Scenario::load("scene-2").expect("scene");
    let model = shipped_predictor(&s, RnnKind::Lstm)
        .expect("shipped")
        .expect("fits");
    assert_eq!(
        model.predict(1, &[], 10),
        Err(PredictError::EmptyHistory { target: 1 })
    );
    let mut h = history(&s, 0, 20);
    h[7].y = f64::INFINITY;
    let err = model.predict(0, &h, 10).unwrap_err().to_string();
    assert!(err.contains("observation 7 is not finite"), "{err}");
    let max = model.config().max_history;
    let long = vec![Point2::new(100.0, 100.0); max + 1];
    assert_eq!(
        model.predict(0, &long, 10),
        Err(PredictError::TooLong {
            target: 0,
            len: max + 1,
            max
        })
    );
    assert!(model.predict(0, &long[..max], 10).is_ok());
    let err = model.predict(0, &h[..5], 10_000).unwrap_err().to_string();
    assert!(err.contains("exceeds the trained"), "{err}");
    let err = model.predict(42, &h[..5], 10).unwrap_err().to_string();
    assert!(err.contains("no target 42"), "{err}");
}

#[test]
fn missing_foreign_and_wrong_shaped_weights_are_clear_errors() {
    let s = Scenario::load("lab").expect("scene");
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.safetensors");
    let err = RnnPredictor::load(&missing, &s).unwrap_err().to_string();
    assert!(
        err.contains("nope.safetensors") && err.contains("file not found"),
        "{err}"
    );

    let (model, _) = tiny(&s, RnnKind::Gru);
    let bytes = model.to_safetensors("lab").expect("serialises");
    // Another scene refuses these weights.
    let other = Scenario::load("city").expect("scene");
    let err = RnnPredictor::from_safetensors(&bytes, "lab.st", &other)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("lab.st") && err.contains("trained for scene `lab`"),
        "{err}"
    );

    // Same file with one tensor reshaped.
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("valid");
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).expect("header");
    let owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            let shape = if n == "a1/head.weight" {
                vec![v.shape()[0] * v.shape()[1]]
            } else {
                v.shape().to_vec()
            };
            (n, shape, v.data().to_vec())
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(n, shape, d)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), d)
                    .expect("view"),
            )
        })
        .collect();
    let bad = safetensors::serialize(views, header.metadata().clone()).expect("serialises");
    let path = dir.path().join("bad.safetensors");
    std::fs::write(&path, bad).expect("writes");
    let err = RnnPredictor::load(&path, &s).unwrap_err().to_string();
    assert!(
        err.contains("bad.safetensors") && err.contains("`a1/head.weight` has shape"),
        "{err}"
    );
    std::fs::write(&path, b"not a model").expect("writes");
    let err = RnnPredictor::load(&path, &s).unwrap_err().to_string();
    assert!(err.contains("not a safetensors file"), "{err}");
}

#[test]
fn static_targets_stay_put() {
    let s = Scenario::load("scene-1").expect("scene");
    let model = shipped_predictor(&s, RnnKind::Gru)
        .expect("shipped")
        .expect("fits");
    let m = s
        .targets
        .iter()
        .position(|t| t.is_static())
        .expect("a region");
    let p = Point2::new(3.0, 4.0);
    assert_eq!(model.predict(m, &[p, p], 5).expect("predicts"), vec![p; 5]);
}
