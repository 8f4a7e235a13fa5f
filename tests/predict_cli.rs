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

#[test]
fn a_scene_without_shipped_weights_trains_its_predictor_once_and_caches_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("park.toml");
    ok(&[
        "scene",
        "generate",
        "--seed",
        "7",
        "-o",
        scene.to_str().unwrap(),
    ]);
    let cache = dir.path().join("cache");
    let plan = |extra: &[&str]| {
        let mut args = vec![
            "plan",
            "--scene",
            scene.to_str().unwrap(),
            "--iterations",
            "10",
            "--json",
        ];
        args.extend(extra);
        let o = Command::new(env!("CARGO_BIN_EXE_umbrella"))
            .args(&args)
            .env("UMBRELLA_CACHE_DIR", &cache)
            .env("UMBRELLA_TRAINING", "tiny")
            .output()
            .expect("runs");
        assert!(o.status.success(), "{}", stderr(&o));
        let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
        assert!(v["eta"].as_f64().is_some_and(f64::is_finite), "{v}");
        stderr(&o)
    };
    let first = plan(&[]);
    assert!(
        first.contains("no weights are shipped for scene `generated-7`"),
        "{first}"
    );
    assert!(
        first.contains("predictor: trained lstm for `generated-7` in"),
        "{first}"
    );
    assert!(first.contains("predictor: lstm ("), "{first}");
    let cached: Vec<_> = walk(&cache);
    assert_eq!(cached.len(), 1, "{cached:?}");
    assert!(
        cached[0].ends_with("generated-7/lstm.safetensors"),
        "{cached:?}"
    );
    let again = plan(&[]);
    assert!(
        !again.contains("training"),
        "the second run loads the cache: {again}"
    );
    assert!(again.contains("calibrated radii loaded"), "{again}");
    let cv = plan(&["--predictor", "cv"]);
    assert!(
        !cv.contains("training") && cv.contains("predictor: cv"),
        "{cv}"
    );
    // Ours-G needs the GRU too: compare trains it and runs (it was an error before).
    let o = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args([
            "compare",
            "--scene",
            scene.to_str().unwrap(),
            "--samples",
            "2",
        ])
        .args(["--methods", "Ours,Ours-G", "--iterations", "10", "--json"])
        .env("UMBRELLA_CACHE_DIR", &cache)
        .env("UMBRELLA_TRAINING", "tiny")
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("trained gru"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("trained lstm"), "{}", stderr(&o));
    assert_eq!(walk(&cache).len(), 2);
    // --weights wins over the cache: an empty directory has no network to load.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = umbrella(&[
        "plan",
        "--scene",
        scene.to_str().unwrap(),
        "--predictor",
        "lstm",
        "--weights",
        empty.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("empty"), "{}", stderr(&o));
}

/// Every file under `dir`.
fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn run_with_adaptive_regions_reports_the_adapted_levels() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let args = [
        "run",
        "--scene",
        "scene-2",
        "--predictor",
        "cv",
        "--iterations",
        "20",
        "--world-speed",
        "1.8",
        "--json",
        "--out",
        out,
    ];
    let fixed: Value = serde_json::from_slice(&ok(&args).stdout).expect("JSON");
    assert_eq!(fixed["adaptive_delta"].as_array().map(Vec::len), Some(0));
    let mut adaptive_args = args.to_vec();
    adaptive_args.extend(["--adaptive-cp", "0.1"]);
    let adaptive: Value = serde_json::from_slice(&ok(&adaptive_args).stdout).expect("JSON");
    assert_eq!(adaptive["trace_accepted"], true);
    let levels = adaptive["adaptive_delta"].as_array().expect("levels");
    let names: Vec<&str> = levels.iter().filter_map(|l| l[0].as_str()).collect();
    assert_eq!(names, ["a", "r", "e", "t"], "one level per moving target");
    // Faster targets than the model: some level fell below the scene's δ = 0.15.
    assert!(
        levels.iter().any(|l| l[1].as_f64().unwrap() < 0.15),
        "{levels:?}"
    );
    assert!(!adaptive["joint_coverage"].as_array().unwrap().is_empty());
    // The recording replays with the same adaptive decisions.
    let replay = umbrella(&[
        "replay",
        &format!("{out}/run.mcap"),
        "--out",
        dir.path().join("replay").to_str().unwrap(),
    ]);
    assert!(replay.status.success(), "replay: {}", stderr(&replay));

    assert_bad_input(
        &["run", "--adaptive-cp", "1.5", "--iterations", "1"],
        "--adaptive-cp 1.5",
    );
    assert_bad_input(
        &["run", "--world-speed", "0", "--iterations", "1"],
        "--world-speed 0",
    );
}

#[test]
fn ctrl_c_stops_training_cleanly_and_leaves_the_weights_alone() {
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("scene-2").join("lstm.safetensors");
    std::fs::create_dir_all(weights.parent().unwrap()).unwrap();
    std::fs::write(&weights, b"previous weights").unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args(["predict", "train", "--scene", "scene-2", "--kind", "lstm"])
        .args(["--epochs", "1000", "--out"])
        .arg(dir.path())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawns");
    // Wait until it says that training is under way (data generation takes a moment), then
    // press Ctrl-C once.
    let mut lines = std::io::BufRead::lines(std::io::BufReader::new(child.stderr.take().unwrap()));
    let mut before = String::new();
    loop {
        match lines.next() {
            Some(Ok(line)) if line.starts_with("training scene-2 lstm:") => break,
            Some(Ok(line)) => {
                before.push_str(&line);
                before.push('\n');
            }
            _ => panic!("training never started; stderr:\n{before}"),
        }
    }
    // The rest of stderr is read on a thread, so that the child never blocks on a full pipe.
    let rest =
        std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>().join("\n"));
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("waits") {
            break status;
        }
        assert!(
            started.elapsed() < std::time::Duration::from_secs(60),
            "training did not stop after Ctrl-C"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let err = rest.join().unwrap();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    assert_eq!(std::fs::read(&weights).unwrap(), b"previous weights");
}

#[test]
fn a_target_without_a_motion_model_is_predicted_by_cv_and_said_once() {
    // The lab with a2's route unknown: only where it starts and its top speed.
    let lab = planner::scene::builtin_source("lab").unwrap();
    let route = lab
        .lines()
        .filter(|l| l.starts_with("motion = { model = \"piecewise\""))
        .nth(1)
        .expect("a2's route");
    let text = lab
        .replacen("name = \"lab\"", "name = \"lab-unknown\"", 1)
        .replacen(
            route,
            "motion = { model = \"unknown\", position = [3.8, 3.0], speed = 0.1 }",
            1,
        );
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("lab-unknown.toml");
    std::fs::write(&scene, text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args([
            "plan",
            "--scene",
            scene.to_str().unwrap(),
            "--iterations",
            "10",
        ])
        .env("UMBRELLA_CACHE_DIR", dir.path().join("cache"))
        .env("UMBRELLA_TRAINING", "tiny")
        .output()
        .expect("runs");
    let all = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(o.status.success(), "{all}");
    // a1 still gets a trained LSTM; a2 falls back to CV, and the run says so once.
    assert!(
        all.contains("predictor: trained lstm for `lab-unknown`"),
        "{all}"
    );
    let said = "constant velocity with worst-case regions for a2 (no motion model in the scene)";
    assert_eq!(all.matches(said).count(), 1, "{all}");
    // A model named `unknown` without its top speed is refused where it is written.
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&scene)
            .unwrap()
            .replace(", speed = 0.1 }", " }"),
    )
    .unwrap();
    let o = umbrella(&["plan", "--scene", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("bad.toml") && e.contains("motion.speed") && e.contains("unknown"),
        "{e}"
    );
}
