//! `umbrella compare|scale|convergence` end to end, on small budgets.

use std::process::Command;

use serde_json::Value;

fn umbrella(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args(args)
        .output()
        .expect("umbrella runs")
}

fn json(args: &[&str]) -> Value {
    let o = umbrella(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("JSON")
}

#[test]
fn compare_t0_reports_every_requested_method() {
    let v = json(&[
        "compare",
        "--scene",
        "lab",
        "--samples",
        "6",
        "--methods",
        "Ours,NU,NTP,BnB",
        "--iterations",
        "20",
        "--json",
    ]);
    let methods = v["methods"].as_array().expect("methods");
    let names: Vec<&str> = methods
        .iter()
        .map(|m| m["name"].as_str().expect("name"))
        .collect();
    assert_eq!(names, vec!["Ours", "NU", "NTP", "BnB"]);
    for m in methods {
        for key in ["mean", "variance", "first_solution_s", "convergence_s"] {
            assert!(m[key].as_f64().is_some_and(f64::is_finite), "{key} in {m}");
        }
        assert_eq!(m["completed"], 6);
        assert!(m["mean"].as_f64().expect("mean") > 0.0);
    }
    // Same seed, same table.
    let again = json(&[
        "compare",
        "--scene",
        "lab",
        "--samples",
        "6",
        "--methods",
        "Ours,NU,NTP,BnB",
        "--iterations",
        "20",
        "--json",
    ]);
    for (a, b) in methods
        .iter()
        .zip(again["methods"].as_array().expect("methods"))
    {
        assert_eq!(a["mean"], b["mean"]);
        assert_eq!(a["variance"], b["variance"]);
    }
}

#[test]
fn compare_online_runs_the_loop_per_sample() {
    let v = json(&[
        "compare",
        "--scene",
        "lab",
        "--samples",
        "2",
        "--methods",
        "Ours,Ours-P10,CS",
        "--mode",
        "online",
        "--iterations",
        "10",
        "--json",
    ]);
    let methods = v["methods"].as_array().expect("methods");
    assert_eq!(methods.len(), 3);
    for m in methods {
        assert_eq!(m["completed"], 2, "{m}");
    }
}

#[test]
fn unknown_methods_are_rejected() {
    let o = umbrella(&["compare", "--methods", "Ours,Magic"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown method `Magic`"));
}

/// The smallest `compare` on the lab scene, with the default methods unless `methods` is given.
fn tiny_compare(methods: Option<&str>) -> std::process::Output {
    let mut args = vec![
        "compare",
        "--scene",
        "lab",
        "--samples",
        "2",
        "--iterations",
        "5",
        "--budget",
        "0.2",
        "--json",
    ];
    if let Some(m) = methods {
        args.extend(["--methods", m]);
    }
    umbrella(&args)
}

/// Whatever features the binary was built with, the default `compare` runs: without `milp` it
/// leaves MILP out and says why (stderr and the JSON's `skipped`), with `milp` MILP runs.
#[test]
fn compare_runs_without_milp_and_says_how_to_build_it() {
    let o = tiny_compare(None);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let names: Vec<&str> = v["methods"]
        .as_array()
        .expect("methods")
        .iter()
        .map(|m| m["name"].as_str().expect("name"))
        .collect();
    let skipped = v["skipped"].as_array().expect("skipped is always present");
    let milp_ran = names.contains(&"MILP");
    // The integration tests are built with the package's features, like the binary.
    assert_eq!(milp_ran, cfg!(feature = "milp"), "{names:?} {skipped:?}");
    // t0 mode: every default method but the online-only Ours-P10 and CS.
    let others = ["Ours", "NU", "NTP", "BnB", "Ours-G"];
    if milp_ran {
        assert!(skipped.is_empty(), "{skipped:?}");
        assert_eq!(names, ["Ours", "NU", "NTP", "MILP", "BnB", "Ours-G"]);
    } else {
        assert_eq!(names, others);
        assert_eq!(skipped.len(), 1, "{skipped:?}");
        assert_eq!(skipped[0]["name"], "MILP");
        let reason = skipped[0]["reason"].as_str().expect("reason");
        for needle in ["--features milp", "cmake", "libclang-dev"] {
            assert!(reason.contains(needle), "{reason}");
        }
        assert!(
            err.contains("skipping MILP") && err.contains(reason),
            "{err}"
        );
    }
    for m in v["methods"].as_array().expect("methods") {
        assert_eq!(m["completed"], 2, "{m}");
    }
}

/// Asking for MILP alone is an error in a build without it (with how to build it), and runs it
/// in a build with it.
#[test]
fn compare_of_only_milp_needs_the_milp_feature() {
    let o = tiny_compare(Some("MILP"));
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    if cfg!(feature = "milp") {
        assert!(o.status.success(), "{err}");
        let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
        assert_eq!(v["methods"][0]["name"], "MILP", "{v}");
        assert_eq!(v["skipped"], serde_json::json!([]));
    } else {
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains("MILP") && err.contains("--features milp") && err.contains("cmake"),
            "{err}"
        );
        assert!(o.stdout.is_empty(), "no table without a method");
    }
}

#[test]
fn convergence_writes_svg_and_csv() {
    let dir = tempfile::tempdir().expect("tempdir");
    let o = umbrella(&[
        "convergence",
        "--scene",
        "lab",
        "--budget",
        "0.2",
        "--out",
        dir.path().to_str().expect("path"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("convergence.csv")).expect("csv");
    assert!(csv.starts_with("epsilon,zeta,time_s,eta\n"));
    for eps in ["0,", "0.3,", "0.6,", "1,"] {
        assert!(
            csv.lines().any(|l| l.starts_with(eps)),
            "curve for ε = {eps} missing"
        );
    }
    assert!(
        std::fs::read_to_string(dir.path().join("convergence.svg"))
            .expect("svg")
            .contains("<svg")
    );
}

#[test]
fn scale_runs_a_scaled_scene() {
    let v = json(&["scale", "--robots", "4", "--budget", "0.3", "--json"]);
    let rows = v["rows"].as_array().expect("rows");
    assert_eq!(
        rows.len(),
        5,
        "F ∈ {{8, 12, 16}} with M = 3, and M ∈ {{6, 9}} with F = 16"
    );
    for r in rows {
        assert!(
            r["first_solution_s"].as_f64().expect("first")
                <= r["convergence_s"].as_f64().expect("conv") + 1e-9
        );
        assert!(r["subtasks"].as_u64().expect("subtasks") >= r["tasks"].as_u64().expect("tasks"));
    }
    // Two parts, merged: every configuration once, in the whole table's order.
    let dir = tempfile::tempdir().unwrap();
    let parts: Vec<String> = (1..=2)
        .map(|k| {
            let path = dir.path().join(format!("s{k}.json"));
            let shard = format!("{k}/2");
            let a = [
                "scale",
                "--robots",
                "4",
                "--budget",
                "0.3",
                "--shard",
                &shard,
                "--partial",
                path.to_str().unwrap(),
            ];
            assert!(umbrella(&a).status.success());
            path.to_str().unwrap().to_string()
        })
        .collect();
    let merged = json(&["merge", &parts[0], &parts[1], "--json"]);
    let shape = |v: &Value| -> Vec<Value> {
        v["rows"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| serde_json::json!([r["per_type"], r["tasks"], r["targets"], r["subtasks"]]))
            .collect()
    };
    assert_eq!(shape(&merged), shape(&v));
}

#[test]
fn region_rule_sampling_objective_and_protocol_reach_the_planner() {
    // `plan`'s (η, mean) on the lab scene with one flag set. Rendezvous legs end at
    // continuous times, so every change of the sampled worlds shows in the mean over them
    // (η, the CVaR of a few worst samples, may sit on a deterministic end); a pursuit's
    // arrivals fall on the lab's steps, which slow targets' small differences may not move.
    let eta_with = |flag: &str, value: &str| {
        let v = json(&[
            "plan",
            "--scene",
            "lab",
            "--iterations",
            "20",
            "--execution",
            "rendezvous",
            flag,
            value,
            "--json",
        ]);
        (
            v["eta"].as_f64().expect("eta"),
            v["mean"].as_f64().expect("mean"),
        )
    };
    // The union-bound rule gives other radii than the normalized one, so other values.
    let eta = |rule: &str| eta_with("--region-rule", rule);
    assert_ne!(eta("normalized"), eta("union-bound"));
    // Residual and disc samples are other sampled worlds, so other values; the per-task
    // objective (the lab's tasks have several subtasks) is another number again.
    let residual = eta_with("--sampling", "residual");
    assert_eq!(
        residual,
        eta("normalized"),
        "residual samples are the default"
    );
    assert_ne!(residual, eta_with("--sampling", "disc"));
    assert_ne!(
        eta_with("--objective", "subtasks"),
        eta_with("--objective", "tasks")
    );
    let o = umbrella(&["plan", "--objective", "robots"]);
    assert_eq!(o.status.code(), Some(2));
    // The paper's protocol: Ours runs Alg. 2, the static baselines replan on events only.
    let protocols = |choice: &str| {
        let v = json(&[
            "compare",
            "--scene",
            "lab",
            "--samples",
            "1",
            "--methods",
            "Ours,NTP",
            "--mode",
            "online",
            "--iterations",
            "10",
            "--region-rule",
            "union-bound",
            "--protocol",
            choice,
            "--json",
        ]);
        assert_eq!(v["protocol"], choice);
        assert_eq!(v["region_rule"], "union-bound");
        assert_eq!(v["sampling"], "residual");
        assert_eq!(v["objective"], "subtasks");
        v["methods"]
            .as_array()
            .expect("methods")
            .iter()
            .map(|m| m["protocol"].as_str().expect("protocol").to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(protocols("paper"), ["full", "event-only"]);
    assert_eq!(protocols("full"), ["full", "full"]);
    let o = umbrella(&["compare", "--protocol", "sometimes"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn bench_quality_pairs_methods_on_generated_layouts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8 path");
    let v = json(&[
        "bench",
        "quality",
        "--layouts",
        "2",
        "--worlds",
        "3",
        "--cells",
        "0.6:40:0.25",
        "--methods",
        "Ours,NTP,NU",
        "--iterations",
        "10",
        "--bootstrap",
        "200",
        "--out",
        out,
        "--json",
    ]);
    let cell = &v["cells"][0];
    assert_eq!(cell["layouts"], 2, "{cell}");
    assert_eq!(cell["complete"], true);
    assert_eq!(v["execution"], "pursuit");
    let names: Vec<&str> = cell["methods"]
        .as_array()
        .expect("methods")
        .iter()
        .map(|m| m["name"].as_str().expect("name"))
        .collect();
    assert_eq!(names, ["Ours", "NTP", "NU"]);
    for m in cell["methods"].as_array().expect("methods") {
        assert_eq!(m["worlds"], 6, "{m}");
        let (mean, cvar) = (m["mean"].as_f64().unwrap(), m["cvar05"].as_f64().unwrap());
        assert!(mean > 0.0 && cvar >= mean - 1e-9, "{m}");
    }
    for d in cell["differences"].as_array().expect("differences") {
        assert_eq!(d["pairs"], 6, "{d}");
        let (lo, est, hi) = (
            d["mean"]["lo"].as_f64().unwrap(),
            d["mean"]["estimate"].as_f64().unwrap(),
            d["mean"]["hi"].as_f64().unwrap(),
        );
        assert!(lo <= est + 1e-9 && est <= hi + 1e-9, "{d}");
        let differ = d["plans_differ"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&differ), "{d}");
    }
    assert!(dir.path().join("quality.svg").exists());
    let saved: Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("quality.json")).expect("quality.json"),
    )
    .expect("JSON");
    assert_eq!(saved["cells"], v["cells"]);

    // The benchmark in two parts (layout 0, layout 1), merged: the same cells, bootstrap
    // intervals included (the search times are wall-clock and left out of the check).
    let args = [
        "bench",
        "quality",
        "--layouts",
        "2",
        "--worlds",
        "3",
        "--cells",
        "0.6:40:0.25",
        "--methods",
        "Ours,NTP,NU",
        "--iterations",
        "10",
        "--bootstrap",
        "200",
    ];
    let parts: Vec<String> = (1..=2)
        .map(|k| {
            let path = dir.path().join(format!("q{k}.json"));
            let shard = format!("{k}/2");
            let mut a: Vec<&str> = args.to_vec();
            a.extend(["--shard", &shard, "--partial", path.to_str().unwrap()]);
            let o = umbrella(&a);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            path.to_str().unwrap().to_string()
        })
        .collect();
    let merged_dir = dir.path().join("merged");
    let merged = json(&[
        "merge",
        &parts[1],
        &parts[0],
        "--out",
        merged_dir.to_str().unwrap(),
        "--json",
    ]);
    let strip = |v: &Value| {
        let mut cells = v["cells"].clone();
        for c in cells.as_array_mut().unwrap() {
            for m in c["methods"].as_array_mut().unwrap() {
                for key in ["first_solution_s", "last_improvement_s", "exhausted"] {
                    m.as_object_mut().unwrap().remove(key);
                }
            }
        }
        cells
    };
    assert_eq!(strip(&merged), strip(&v));
    assert!(merged_dir.join("quality.svg").exists());
    let bad = umbrella(&["bench", "quality", "--cells", "fast"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("SPEED:NOISE:SPREAD"));
}

#[test]
fn bench_quality_online_runs_the_loop_in_every_world() {
    // One layout, two worlds: online, every method runs Alg. 2 in each world, which a t = 0
    // plan judged open loop in the same cell does not reproduce.
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().to_str().expect("utf-8 path");
    let run = |mode: &str| {
        json(&[
            "bench",
            "quality",
            "--mode",
            mode,
            "--layouts",
            "1",
            "--worlds",
            "2",
            "--cells",
            "0.6:40:0.25",
            "--methods",
            "Ours,NTP",
            "--iterations",
            "10",
            "--bootstrap",
            "100",
            "--out",
            out,
            "--json",
        ])
    };
    let online = run("online");
    assert_eq!(online["mode"], "online");
    // Per method: the worlds it completed (an online run whose trace the tasks reject is left
    // out, as in `compare --mode online`) and their mean.
    let means = |v: &Value| -> Vec<(u64, Option<f64>)> {
        let cell = &v["cells"][0];
        assert_eq!(cell["complete"], true, "{cell}");
        cell["methods"]
            .as_array()
            .expect("methods")
            .iter()
            .map(|m| {
                assert!(
                    m["first_solution_s"].as_f64().expect("search ran") > 0.0,
                    "{m}"
                );
                (m["worlds"].as_u64().expect("worlds"), m["mean"].as_f64())
            })
            .collect()
    };
    let (online_means, t0_means) = (means(&online), means(&run("t0")));
    assert_eq!(t0_means.iter().map(|m| m.0).collect::<Vec<_>>(), [2, 2]);
    assert!(online_means.iter().all(|m| m.0 <= 2), "{online_means:?}");
    assert_ne!(online_means, t0_means, "online and t0 gave the same values");
}

#[test]
fn sharded_comparisons_merge_into_the_whole() {
    let dir = tempfile::tempdir().unwrap();
    let base = [
        "compare",
        "--scene",
        "lab",
        "--samples",
        "7",
        "--methods",
        "Ours,NTP",
        "--iterations",
        "20",
    ];
    let with = |extra: &[&str]| -> Vec<String> {
        base.iter()
            .chain(extra)
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
    };
    let whole = json(
        &with(&["--json"])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let part = |k: usize, n: usize| {
        let path = dir.path().join(format!("part-{k}-of-{n}.json"));
        let shard = format!("{k}/{n}");
        let args = with(&["--shard", &shard, "--partial", path.to_str().unwrap()]);
        let o = umbrella(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        path.to_str().unwrap().to_string()
    };
    let parts: Vec<String> = (1..=3).map(|k| part(k, 3)).collect();
    // Any order of the parts gives the whole comparison's numbers, to the bit.
    let merged = json(&["merge", &parts[2], &parts[0], &parts[1], "--json"]);
    let deterministic = |v: &Value| -> Vec<Value> {
        v["methods"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| {
                serde_json::json!([
                    m["name"],
                    m["mean"],
                    m["variance"],
                    m["completed"],
                    m["samples"],
                    m["protocol"]
                ])
            })
            .collect()
    };
    assert_eq!(deterministic(&merged), deterministic(&whole));
    assert_eq!(merged["samples"], 7);
    assert_eq!(merged["scene"], whole["scene"]);
    assert_eq!(whole["methods"][0]["samples"], 7);

    // A missing part, a part given twice and a part of another comparison are refused.
    let o = umbrella(&["merge", &parts[0], &parts[1]]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing parts: 3/3"));
    let o = umbrella(&["merge", &parts[0], &parts[1], &parts[1]]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("given twice"));
    let other = dir.path().join("other.json");
    let args = [
        "compare",
        "--scene",
        "lab",
        "--samples",
        "7",
        "--methods",
        "Ours,NTP",
        "--iterations",
        "20",
        "--seed",
        "9",
        "--shard",
        "3/3",
        "--partial",
        other.to_str().unwrap(),
    ];
    assert!(umbrella(&args).status.success());
    let o = umbrella(&["merge", &parts[0], &parts[1], other.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("different sweeps"));
    let o = umbrella(&["compare", "--shard", "4/3", "--partial", "x.json"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected K/N"));
}

#[test]
fn bench_search_reports_time_to_plan_and_throughput_per_case() {
    // A scene and a scaled Table II case, on the CPU, with transpositions and the polish and
    // without either.
    let run = |extra: &[&str]| -> Vec<Value> {
        let args = [
            &[
                "bench",
                "search",
                "--cases",
                "scene-1,table2-2-6-2",
                "--backends",
                "cpu",
                "--budget",
                "0.3",
                "--json",
            ][..],
            extra,
        ]
        .concat();
        json(&args).as_array().expect("rows").clone()
    };
    let (on, off) = (
        run(&[]),
        run(&["--no-transpositions", "--no-polish", "--no-kicks"]),
    );
    for rows in [&on, &off] {
        let cases: Vec<&str> = rows.iter().map(|r| r["case"].as_str().unwrap()).collect();
        assert_eq!(cases, ["scene-1", "table2-2-6-2"]);
        for r in rows {
            let first = r["first_plan_s"].as_f64().unwrap();
            let within = r["within_1pct_s"].as_f64().unwrap();
            assert!(first > 0.0 && first <= within, "{r}");
            assert!(r["eta"].as_f64().unwrap() > 0.0, "{r}");
            assert!(r["simulations_per_s"].as_f64().unwrap() > 0.0, "{r}");
            assert!(r["mean_batch"].as_f64().unwrap() >= 1.0, "{r}");
        }
    }
    assert_eq!(on[1]["robots"], 6);
    assert_eq!(on[0]["transpositions"], true);
    assert_eq!(off[0]["transpositions"], false);
    for r in &on {
        assert_eq!(r["polish"], true);
        let polished = r["polish_simulations"].as_u64().unwrap();
        let all = r["simulations"].as_u64().unwrap();
        assert!(polished > 0 && polished < all, "{r}");
        // Eight polish plans per tree plan by default, each screened: z samples at most.
        assert_eq!(r["polish_share"], 8, "{r}");
        assert!(polished <= 8 * (all - polished) + 32, "{r}");
        let samples = r["polish_samples"].as_u64().unwrap();
        assert!(
            samples > 0 && samples <= polished * r["samples"].as_u64().unwrap(),
            "{r}"
        );
        assert!(r["samples_per_s"].as_f64().unwrap() > 0.0, "{r}");
        // Both small cases reach local optima well within the budget, and the polish kicks
        // its way on from them.
        assert!(r["polish_kicks"].as_u64().unwrap() > 0, "{r}");
    }
    for r in &off {
        assert_eq!(
            (&r["polish"], r["polish_simulations"].as_u64()),
            (&Value::Bool(false), Some(0)),
            "{r}"
        );
        assert_eq!(r["polish_kicks"], 0, "{r}");
    }
    let bad = umbrella(&[
        "bench",
        "search",
        "--cases",
        "table2-4-x",
        "--backends",
        "cpu",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("table2-K-F-M"));
}

/// GNU parallel, as the README's recipe runs it: `parallel umbrella compare … --shard {}/3
/// --partial part-{}.json ::: $(seq 3)`, `umbrella` found on PATH.
fn gnu_parallel() -> Option<&'static str> {
    let found = Command::new("parallel")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    test_support::require_peer(
        found.then_some("parallel"),
        "GNU parallel",
        "apt-get install parallel (scripts/install-test-deps.sh)",
    )
}

#[test]
fn gnu_parallel_and_a_slurm_array_shard_a_comparison_bit_identically() {
    let Some(parallel) = gnu_parallel() else {
        return;
    };
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let bin = std::path::Path::new(env!("CARGO_BIN_EXE_umbrella"));
    let path = format!(
        "{}:{}",
        bin.parent().unwrap().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let dir = tempfile::tempdir().unwrap();
    let flags = [
        "--scene",
        "lab",
        "--samples",
        "7",
        "--methods",
        "Ours,NTP",
        "--iterations",
        "20",
    ];
    let whole = json(&[&["compare"][..], &flags, &["--json"]].concat());
    // The sweep's output, less the wall-clock search times each machine measures itself.
    let numbers = |v: &Value| -> Value {
        let mut v = v.clone();
        for m in v["methods"].as_array_mut().unwrap() {
            for key in ["first_solution_s", "convergence_s"] {
                m.as_object_mut().unwrap().remove(key);
            }
        }
        v
    };

    // GNU parallel, three jobs at once on this machine.
    let jobs = dir.path().join("parallel");
    std::fs::create_dir(&jobs).unwrap();
    let o = Command::new(parallel)
        .args(["--will-cite", "--halt", "now,fail=1", "umbrella", "compare"])
        .args(flags)
        .args([
            "--shard",
            "{}/3",
            "--partial",
            "part-{}.json",
            ":::",
            "1",
            "2",
            "3",
        ])
        .current_dir(&jobs)
        .env("PATH", &path)
        .output()
        .expect("parallel runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let parts = |dir: &std::path::Path| -> Vec<String> {
        (1..=3)
            .map(|k| dir.join(format!("part-{k}.json")).display().to_string())
            .collect()
    };
    let merged = json(
        &[
            &["merge"][..],
            &parts(&jobs).iter().map(String::as_str).collect::<Vec<_>>(),
            &["--json"],
        ]
        .concat(),
    );
    assert_eq!(numbers(&merged), numbers(&whole));

    // The Slurm array script, its three tasks run by hand as Slurm would (a 0-based array, to
    // check that K counts from the range's first index).
    let script = root.join("scripts/sweep/compare.sbatch");
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(&script)
        .output()
        .unwrap();
    assert!(
        syntax.status.success(),
        "{}",
        String::from_utf8_lossy(&syntax.stderr)
    );
    let text = std::fs::read_to_string(&script).unwrap();
    assert!(text.contains("#SBATCH --array="), "a job array script");
    let slurm = dir.path().join("slurm");
    for id in 0..3 {
        let o = Command::new("bash")
            .arg(&script)
            .args(flags)
            .env("SLURM_ARRAY_TASK_ID", id.to_string())
            .env("SLURM_ARRAY_TASK_MIN", "0")
            .env("SLURM_ARRAY_TASK_MAX", "2")
            .env("SLURM_ARRAY_TASK_COUNT", "3")
            .env("SWEEP_DIR", &slurm)
            .env("UMBRELLA", bin)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "task {id}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let merged = json(
        &[
            &["merge"][..],
            &parts(&slurm).iter().map(String::as_str).collect::<Vec<_>>(),
            &["--json"],
        ]
        .concat(),
    );
    assert_eq!(numbers(&merged), numbers(&whole));
    // Outside Slurm, and for a task outside the array, the script says so and runs nothing.
    let o = Command::new("bash")
        .arg(&script)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a Slurm array task"));
    let o = Command::new("bash")
        .arg(&script)
        .env("SLURM_ARRAY_TASK_ID", "7")
        .env("SLURM_ARRAY_TASK_COUNT", "3")
        .env("SWEEP_DIR", &slurm)
        .env("UMBRELLA", bin)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("outside the array"));
}

#[test]
fn misspecified_worlds_hold_and_count_infeasible_moments_instead_of_aborting() {
    // Lab targets 4× as fast as the scene's model says (0.32 m/s) outrun the tracking UAVs
    // (0.25 m/s) once the planner has seen them move: no team can track them then. The loop
    // holds the robots and retries every step, as a live bridge does, and the comparison
    // counts those worlds instead of stopping at the first.
    let base = [
        "compare",
        "--scene",
        "lab",
        "--mode",
        "online",
        "--samples",
        "3",
        "--methods",
        "NTP,Ours",
        "--iterations",
        "10",
        "--json",
    ];
    let fast = json(&[&base[..], &["--world-speed", "4"]].concat());
    assert_eq!(fast["world"]["speed"], 4.0, "{fast}");
    for m in fast["methods"].as_array().unwrap() {
        assert_eq!(m["samples"], 3, "{m}");
        assert!(m["held_worlds"].as_u64().unwrap() >= 1, "{m}");
        assert!(m["held_s"].as_f64().unwrap() > 0.0, "{m}");
    }
    // In the scene's own worlds nothing is held.
    let calm = json(&base);
    for m in calm["methods"].as_array().unwrap() {
        assert_eq!(m["held_worlds"], 0, "{m}");
        assert_eq!(m["completed"], 3, "{m}");
    }
    // Noisier worlds are other worlds (t0: the same plans, other outcomes).
    let t0 = [
        "compare",
        "--scene",
        "lab",
        "--samples",
        "6",
        "--methods",
        "NTP",
        "--iterations",
        "10",
        "--json",
    ];
    let mean = |v: &Value| v["methods"][0]["mean"].as_f64().unwrap();
    let plain = json(&t0);
    let noisy = json(&[&t0[..], &["--world-noise", "20"]].concat());
    assert_ne!(mean(&plain), mean(&noisy));
    assert_eq!(noisy["world"]["noise"], 20.0);
    // bench quality's worlds shift alike.
    let dir = tempfile::tempdir().unwrap();
    let quality = |extra: &[&str]| {
        let out = dir.path().join(format!("q{}", extra.len()));
        let args = [
            "bench",
            "quality",
            "--layouts",
            "1",
            "--worlds",
            "2",
            "--cells",
            "0.6:40:0.25",
            "--methods",
            "Ours,NTP",
            "--iterations",
            "5",
            "--bootstrap",
            "20",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ];
        json(&[&args[..], extra].concat())
    };
    let ntp_mean = |v: &Value| v["cells"][0]["methods"][1]["mean"].as_f64().unwrap();
    let (calm, fast) = (quality(&[]), quality(&["--world-speed", "1.5"]));
    assert_eq!(fast["world_speed"], 1.5);
    assert_ne!(ntp_mean(&calm), ntp_mean(&fast));
    for (flag, value) in [("--world-speed", "0"), ("--world-noise", "-1")] {
        let arg = format!("{flag}={value}");
        let o = umbrella(&["compare", "--scene", "lab", "--samples", "1", &arg]);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}");
        assert!(String::from_utf8_lossy(&o.stderr).contains(flag));
    }
}
