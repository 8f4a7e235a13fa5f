//! End-to-end tests of the `umbrella` binary: task language, scenes, planning and online runs.

use std::process::{Command, Output};

use serde_json::Value;

fn umbrella(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args(args)
        .output()
        .expect("the umbrella binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(args: &[&str]) -> Value {
    let o = umbrella(args);
    assert!(o.status.success(), "{args:?} failed: {}", stderr(&o));
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{args:?}: bad JSON ({e}): {}", stdout(&o)))
}

/// A bad input exits with code 2 and a one-line error containing `needle`.
fn assert_bad_input(args: &[&str], needle: &str) {
    let o = umbrella(args);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{args:?} should exit 2; stderr: {}",
        stderr(&o)
    );
    let err = stderr(&o);
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "one-line error expected, got: {err}"
    );
    assert!(
        err.contains(needle),
        "error for {args:?} should contain {needle:?}: {err}"
    );
}

/// Subtask labels, precedence pairs and exclusion pairs (by label).
type PosetView = (Vec<String>, Vec<(String, String)>, Vec<(String, String)>);

fn poset(formula: &str) -> PosetView {
    let v = json(&["ltl", "show", formula, "--json", "--scene", "scene-1"]);
    let p = &v["poset"];
    let names: Vec<String> = p["subtasks"]
        .as_array()
        .expect("subtasks")
        .iter()
        .map(|s| s.as_str().unwrap_or("").to_string())
        .collect();
    let pairs = |key: &str| -> Vec<(String, String)> {
        p[key]
            .as_array()
            .expect("pairs")
            .iter()
            .map(|pair| {
                let a = pair[0].as_u64().expect("index") as usize;
                let b = pair[1].as_u64().expect("index") as usize;
                (names[a].clone(), names[b].clone())
            })
            .collect()
    };
    let (prec, excl) = (pairs("precedence"), pairs("exclusion"));
    (names, prec, excl)
}

#[test]
fn ltl_show_gives_the_paper_posets() {
    let (subtasks, prec, excl) = poset("F (monitor_a & !film_a & F film_a)");
    assert_eq!(subtasks.len(), 2, "{subtasks:?}");
    assert!(
        subtasks[0].contains("monitor_a") && subtasks[1].contains("film_a"),
        "{subtasks:?}"
    );
    assert_eq!(prec, vec![(subtasks[0].clone(), subtasks[1].clone())]);
    assert_eq!(
        excl.len(),
        1,
        "monitor_a and film_a are mutually exclusive: {excl:?}"
    );

    let (subtasks, prec, excl) = poset("F patrol_s1");
    assert_eq!((subtasks.len(), prec.len(), excl.len()), (1, 0, 0));

    let (subtasks, prec, excl) = poset("F arrest_s3 & F rescue_e");
    assert_eq!(subtasks.len(), 2);
    assert!(
        prec.is_empty() && excl.is_empty(),
        "independent subtasks: {prec:?} {excl:?}"
    );

    // Every task formula of the embedded scenes yields a poset; scene-1 has 12 subtasks in all.
    let scene = json(&["scene", "show", "scene-1", "--json"]);
    let mut total = 0;
    let formulas: Vec<String> = scene["tasks"]
        .as_array()
        .expect("tasks")
        .iter()
        .map(|t| t["formula"].as_str().expect("formula").to_string())
        .chain(
            scene["rules"]
                .as_array()
                .expect("rules")
                .iter()
                .map(|r| r["then"].as_str().expect("then").to_string()),
        )
        .collect();
    for f in &formulas {
        total += poset(f).0.len();
    }
    assert_eq!(total, 12, "scene-1 has 12 subtasks");
}

#[test]
fn ltl_check_reads_words_and_files() {
    let f = "F (monitor_a & !film_a & F film_a)";
    let o = umbrella(&["ltl", "check", f, "--word", "{monitor_a}{}{film_a}"]);
    assert_eq!(stdout(&o).trim(), "accept");
    let o = umbrella(&["ltl", "check", f, "--word", "{monitor_a,film_a}"]);
    assert_eq!(stdout(&o).trim(), "reject");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("words.txt");
    std::fs::write(&path, "{film_a}{monitor_a}\n\n{monitor_a}{film_a}\n").expect("write");
    let o = umbrella(&[
        "ltl",
        "check",
        f,
        "--words-file",
        path.to_str().expect("path"),
    ]);
    assert_eq!(
        stdout(&o).lines().collect::<Vec<_>>(),
        vec!["reject", "reject", "accept"]
    );
}

#[test]
fn bad_formulas_are_reported_with_their_column() {
    assert_bad_input(&["ltl", "show", "F (monitor_a &"], "column 15");
    assert_bad_input(&["ltl", "show", "G monitor_a"], "not co-safe");
    assert_bad_input(
        &[
            "ltl",
            "show",
            "F (monitor_a & F patrol_x9)",
            "--scene",
            "scene-1",
        ],
        "column 18",
    );
    assert_bad_input(&["ltl", "check", "F a", "--word", "{a}{b"], "word");
}

fn scene_with(replace: &str, with: &str) -> tempfile::TempPath {
    let src = planner::scene::builtin_source("lab").expect("lab scene");
    assert!(
        src.contains(replace),
        "fixture text {replace:?} not in lab.toml"
    );
    let file = tempfile::Builder::new()
        .suffix(".toml")
        .tempfile()
        .expect("tempfile");
    std::fs::write(file.path(), src.replacen(replace, with, 1)).expect("write");
    file.into_temp_path()
}

#[test]
fn bad_scenes_name_file_line_column_and_field() {
    let p = scene_with("[workspace]", "[workspace\n");
    let path = p.to_str().expect("path");
    assert_bad_input(&["scene", "show", path], path);
    let o = umbrella(&["scene", "show", path]);
    assert!(
        stderr(&o).contains(&format!("{path}:")),
        "file:line:col expected: {}",
        stderr(&o)
    );

    let p = scene_with("type = \"Ut\"", "type = \"Uz\"");
    assert_bad_input(
        &["scene", "show", p.to_str().expect("path")],
        "robots[0].type",
    );
    assert_bad_input(
        &["scene", "show", p.to_str().expect("path")],
        "unknown robot type \"Uz\"",
    );

    let p = scene_with("actions = [\"scout\"]", "actions = [\"dance\"]");
    assert_bad_input(
        &["scene", "show", p.to_str().expect("path")],
        "unknown action \"dance\"",
    );

    // Three interceptors needed, only two robots can intercept.
    let p = scene_with(
        "actions = [\"intercept\"]",
        "actions = [\"intercept\", \"intercept\", \"intercept\"]",
    );
    assert_bad_input(
        &["scene", "show", p.to_str().expect("path")],
        "no team of distinct robots",
    );
    // The error points at the collaboration's own name, not at an earlier mention of it.
    let o = umbrella(&["scene", "show", p.to_str().expect("path")]);
    let line_of_collab = planner::scene::builtin_source("lab")
        .expect("lab")
        .lines()
        .position(|l| l == "name = \"intercept\"")
        .expect("intercept collaboration")
        + 1;
    assert!(
        stderr(&o).contains(&format!(":{line_of_collab}:"))
            && stderr(&o).contains("collaborations[2]"),
        "{}",
        stderr(&o)
    );

    let p = scene_with("formula = \"F scout_s1\"", "formula = \"F scout_s9\"");
    assert_bad_input(
        &["scene", "show", p.to_str().expect("path")],
        "tasks[0].formula",
    );

    assert_bad_input(&["scene", "show", "no-such-scene"], "embedded scenes");
}

#[test]
fn scene_list_names_every_embedded_scene() {
    let o = umbrella(&["scene", "list"]);
    let out = stdout(&o);
    for name in ["scene-1", "scene-2", "city", "lab"] {
        assert!(out.contains(name), "{name} missing from {out}");
    }
}

#[test]
fn plan_respects_the_poset_and_is_deterministic() {
    let args = [
        "plan",
        "--scene",
        "scene-1",
        "--json",
        "--iterations",
        "60",
        "--budget",
        "100",
    ];
    let a = json(&args);
    let b = json(&args);
    assert_eq!(a["robots"], b["robots"], "same seed, same plan");
    assert_eq!(a["respects_poset"], true);
    assert!(a["eta"].as_f64().expect("eta") > 0.0);
    // Slow ground robots (5 m/s) never receive antelope subtasks (6 m/s).
    for r in a["robots"].as_array().expect("robots") {
        if r["robot"].as_str().expect("name").starts_with("Gs") {
            for s in r["steps"].as_array().expect("steps") {
                assert_ne!(
                    s["target"], "a",
                    "a slow robot got an antelope subtask: {r}"
                );
            }
        }
    }
    let c = json(&[
        "plan",
        "--scene",
        "scene-1",
        "--json",
        "--iterations",
        "60",
        "--budget",
        "100",
        "--seed",
        "7",
    ]);
    assert!(c["eta"].as_f64().is_some());
}

#[test]
fn zero_budget_returns_the_first_solution() {
    let v = json(&[
        "plan",
        "--scene",
        "lab",
        "--json",
        "--budget",
        "0",
        "--iterations",
        "0",
    ]);
    let steps: usize = v["robots"]
        .as_array()
        .expect("robots")
        .iter()
        .map(|r| r["steps"].as_array().map_or(0, Vec::len))
        .sum();
    assert!(
        steps >= 6,
        "a complete plan for the 6 static lab subtasks: {v}"
    );
    assert_eq!(v["iterations"], 1);
}

#[test]
fn infeasible_scene_is_rejected_before_the_search() {
    // Make every UAV slower than the UGVs: no group may track them (Remark 1).
    // (Constant velocity: the check needs no trained network, and this changed lab has none.)
    let p = scene_with("speed = 0.08,", "speed = 0.5,");
    assert_bad_input(
        &[
            "plan",
            "--scene",
            p.to_str().expect("path"),
            "--predictor",
            "cv",
        ],
        "infeasible",
    );
}

fn run_json(extra: &[&str]) -> Value {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut args = vec!["run", "--json", "--out", dir.path().to_str().expect("path")];
    args.extend_from_slice(extra);
    let v = json(&args);
    assert!(dir.path().join("gantt.svg").exists(), "gantt.svg written");
    v
}

fn replan_times(v: &Value, reason: &str) -> Vec<f64> {
    v["replans"]
        .as_array()
        .expect("replans")
        .iter()
        .filter(|r| r["reason"] == reason)
        .map(|r| r["time"].as_f64().expect("time"))
        .collect()
}

#[test]
fn scene_1_and_scene_2_complete_online_with_replanning() {
    for scene in ["scene-1", "scene-2"] {
        let v = run_json(&["--scene", scene, "--iterations", "40"]);
        assert_eq!(v["subtasks_completed"], 12, "{scene}: {v}");
        assert_eq!(v["subtasks_total"], 12);
        assert_eq!(v["trace_accepted"], true, "{scene}");
        let releases = replan_times(&v, "new-task");
        assert!(
            releases.contains(&50.0) && releases.contains(&90.0),
            "{scene}: releases at 50 and 90: {releases:?}"
        );
        // Degradation replans happen only when the plan's own metric worsens, which these
        // runs need not do (tested on scripted worlds in planner/tests/online_trigger.rs).
        assert!(v["average_makespan"].as_f64().expect("makespan") > 0.0);
        for key in ["completion_times", "gantt"] {
            assert!(!v[key].is_null(), "{key} present");
        }
    }
}

#[test]
fn robot_failures_are_absorbed_by_the_survivors() {
    let v = run_json(&[
        "--scene",
        "scene-1",
        "--iterations",
        "40",
        "--fail",
        "Gf2@40",
        "--fail",
        "U4@70",
    ]);
    assert_eq!(v["subtasks_completed"], 12, "{v}");
    assert_eq!(v["trace_accepted"], true);
    assert!(replan_times(&v, "robot-failure").contains(&40.0));
    for e in v["executed"].as_array().expect("executed") {
        let robots: Vec<&str> = e["robots"]
            .as_array()
            .expect("robots")
            .iter()
            .map(|r| r.as_str().unwrap_or(""))
            .collect();
        let start = e["start"].as_f64().expect("start");
        let end = e["end"].as_f64().expect("end");
        assert!(
            !(robots.contains(&"Gf2") && end > 40.0),
            "Gf2 worked after failing: {e}"
        );
        assert!(
            !(robots.contains(&"U4") && end > 70.0),
            "U4 worked after failing: {e}"
        );
        assert!(end > start);
    }
}

#[test]
fn bad_run_arguments_are_clear_errors() {
    assert_bad_input(&["run", "--fail", "Zz9@40"], "no robot named `Zz9`");
    assert_bad_input(&["run", "--fail", "Gf2"], "ROBOT@TIME");
    assert_bad_input(
        &["run", "--priority", "nope=0.3"],
        "no task or rule named `nope`",
    );
    assert_bad_input(&["plan", "--epsilon", "2"], "epsilon");
}

#[test]
fn scene_generate_writes_a_scene_that_loads_and_refuses_bad_knobs() {
    let out = umbrella(&["scene", "generate", "--seed", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("model = \"graph\""), "{text}");
    let file = tempfile::Builder::new()
        .suffix(".toml")
        .tempfile()
        .expect("tempfile")
        .into_temp_path();
    let path = file.to_str().expect("path");
    let o = umbrella(&["scene", "generate", "--seed", "3", "-o", path]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(path).expect("written"), text);
    let shown = umbrella(&["scene", "show", path]);
    assert!(shown.status.success(), "{}", stderr(&shown));
    assert!(stdout(&shown).contains("generated-3"), "{}", stdout(&shown));

    assert_bad_input(
        &[
            "scene",
            "generate",
            "--seed",
            "3",
            "--speed-fraction",
            "1.5",
        ],
        "--speed-fraction",
    );
    assert_bad_input(
        &["scene", "generate", "--seed", "3", "--noise=-5"],
        "--noise",
    );
    assert_bad_input(
        &["scene", "generate", "--seed", "3", "--spread", "1"],
        "--spread",
    );
}

#[test]
fn a_scene_with_96_robots_plans_and_uses_robots_past_the_64th() {
    // Scene-1 with 84 more robots along the park's south and north edges (32 per type).
    let mut text = planner::scene::builtin_source("scene-1")
        .unwrap()
        .to_string();
    for (k, ty) in ["Gf", "Gs", "U"]
        .iter()
        .flat_map(|t| std::iter::repeat_n(t, 28))
        .enumerate()
    {
        let (x, y) = (40.0 + 20.0 * (k % 36) as f64, [20.0, 40.0, 760.0][k / 36]);
        text.push_str(&format!(
            "\n[[robots]]\nname = \"{ty}x{k}\"\ntype = \"{ty}\"\nposition = [{x:.1}, {y:.1}]\n"
        ));
    }
    let file = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    std::fs::write(file.path(), text).unwrap();
    let scene = file.path().to_str().unwrap();
    let args = [
        "plan",
        "--scene",
        scene,
        "--iterations",
        "10",
        "--predictor",
        "cv",
    ];
    let plan = json(&[&args[..], &["--json"]].concat());
    assert_eq!(plan["respects_poset"], true, "{plan}");
    let robots = plan["robots"].as_array().expect("robots");
    assert_eq!(robots.len(), 96);
    // Robots past index 64 (the added ones come after scene-1's 12) take part in the plan.
    let busy_late = robots[64..]
        .iter()
        .filter(|r| !r["steps"].as_array().unwrap().is_empty())
        .count();
    assert!(busy_late > 0, "no robot past the 64th is used: {plan}");
}

#[test]
fn a_mission_time_out_of_range_is_refused_with_the_flag_before_any_work() {
    // `inf` and `1e30` once overflowed the world's step count, NaN never stopped, -1 ran
    // nothing; each is now a one-line error naming --max-time.
    for value in ["inf", "nan", "-1", "0", "1e30"] {
        let flag = format!("--max-time={value}");
        assert_bad_input(&["run", "--predictor", "cv", &flag], "--max-time");
    }
    assert_bad_input(
        &["run", "--predictor", "cv", "--max-time=1e30"],
        "a simulated world holds at most",
    );
}
