//! End-to-end tests of `umbrella predict …` and of the predictor choice of `plan`.

use std::process::{Command, Output};

use serde_json::Value;

fn umbrella(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args(args)
        .output()
        .expect("the umbrella binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(args: &[&str]) -> Output {
    let o = umbrella(args);
    assert!(o.status.success(), "{args:?} failed: {}", stderr(&o));
    o
}

fn assert_bad_input(args: &[&str], needle: &str) {
    let o = umbrella(args);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "one-line error: {err}");
    assert!(
        err.contains(needle),
        "{args:?}: {err} should contain {needle:?}"
    );
}

#[test]
fn eval_prints_the_issue_json_keys_per_target() {
    let o = ok(&[
        "predict",
        "eval",
        "--scene",
        "scene-2",
        "--predictor",
        "gru",
        "--test-count",
        "30",
        "--delta",
        "0.05",
        "--json",
    ]);
    let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["predictor"], "gru");
    let targets = v["targets"].as_array().expect("targets");
    let names: Vec<&str> = targets.iter().filter_map(|t| t["name"].as_str()).collect();
    assert_eq!(names, ["a", "r", "e", "t"]);
    for t in targets {
        for key in [
            "ade",
            "fde",
            "coverage",
            "coverage_normalized",
            "mean_radius",
            "mean_radius_normalized",
        ] {
            let x = t[key].as_f64().unwrap_or_else(|| panic!("{key} in {t}"));
            assert!(x.is_finite() && x >= 0.0, "{key} = {x}");
        }
        assert!(t["coverage"].as_f64().unwrap_or(2.0) <= 1.0);
    }
    assert!(stderr(&o).contains("predictor: gru (shipped weights"));
}

#[test]
fn predict_bad_inputs_are_one_line_errors() {
    assert_bad_input(
        &[
            "predict",
            "eval",
            "--scene",
            "lab",
            "--weights",
            "/nonexistent-dir",
        ],
        "file not found",
    );
    assert_bad_input(&["predict", "eval", "--delta", "1.5"], "--delta 1.5");
    assert_bad_input(&["predict", "eval", "--scene", "nowhere"], "nowhere");
    assert_bad_input(&["predict", "plot", "--time", "5000"], "--time 5000");
}

#[test]
fn plot_writes_an_svg_and_data_writes_csv() {
    let dir = tempfile::tempdir().expect("tempdir");
    let svg = dir.path().join("p.svg");
    let svg_s = svg.to_str().expect("utf-8");
    ok(&[
        "predict", "plot", "--scene", "scene-2", "--count", "2", "--out", svg_s,
    ]);
    let text = std::fs::read_to_string(&svg).expect("svg written");
    assert!(
        text.contains("<svg") && text.contains("truth"),
        "an SVG with a legend"
    );

    let out = dir.path().join("data");
    ok(&[
        "predict",
        "data",
        "--scene",
        "lab",
        "--count",
        "2",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let csv = std::fs::read_to_string(out.join("lab").join("a1-cal.csv")).expect("csv");
    let mut lines = csv.lines();
    assert!(
        lines
            .next()
            .is_some_and(|l| l.contains("scene=lab target=a1 split=cal"))
    );
    assert_eq!(lines.next(), Some("trajectory,step,x,y"));
    assert!(csv.lines().last().is_some_and(|l| l.starts_with("1,")));
}

#[test]
fn plan_says_which_predictor_it_uses() {
    let o = ok(&["plan", "--scene", "scene-1", "--iterations", "10", "--json"]);
    assert!(
        stderr(&o).contains("predictor: lstm (shipped weights, calibrated radii loaded)"),
        "{}",
        stderr(&o)
    );
    let o = ok(&[
        "plan",
        "--scene",
        "scene-1",
        "--iterations",
        "10",
        "--json",
        "--predictor",
        "cv",
    ]);
    assert!(stderr(&o).contains("predictor: cv"));
    let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!(v["eta"].as_f64().is_some_and(f64::is_finite));
}
