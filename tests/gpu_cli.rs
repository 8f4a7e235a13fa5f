//! The `umbrella` binary with the wgpu backend: an online run on scene-1, the rollout
//! benchmark's JSON, the environment override and the CPU fallback without an adapter.
//!
//! Needs a GPU adapter (Mesa lavapipe is enough) for the first two tests: they fail under CI
//! and print "skipped: …" otherwise (`test_support::require_peer`).

use std::process::{Command, Output};

use serde_json::Value;

fn umbrella(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_umbrella"));
    c.args(args).env_remove("UMBRELLA_BACKEND");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("the umbrella binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Whether a GPU adapter exists; fails the test under CI when it does not.
fn have_gpu() -> bool {
    match gpu_adapter() {
        Ok(()) => true,
        Err(e) => test_support::require_peer(
            None::<()>,
            &format!("a GPU adapter for wgpu ({e})"),
            test_support::install::GPU,
        )
        .is_some(),
    }
}

/// Asks the binary itself: the rollout benchmark with `--backend gpu` fails without an adapter.
fn gpu_adapter() -> Result<(), String> {
    let o = umbrella(
        &[
            "bench",
            "rollouts",
            "--backend",
            "gpu",
            "--batch",
            "1",
            "--z",
            "1",
            "--repeat",
            "1",
            "--json",
        ],
        &[],
    );
    if o.status.success() {
        Ok(())
    } else {
        Err(stderr(&o).trim().to_string())
    }
}

#[test]
fn an_online_run_on_the_gpu_completes_with_the_trace_accepted() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().to_str().expect("utf-8 path");
    let o = umbrella(
        &[
            "run",
            "--backend",
            "gpu",
            "--scene",
            "scene-1",
            "--json",
            "--out",
            out,
        ],
        &[],
    );
    assert!(o.status.success(), "run failed: {}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("rollouts on the GPU"),
        "the GPU backend was not used: {err}"
    );
    assert!(
        !err.contains("continuing on the CPU"),
        "the GPU failed: {err}"
    );
    // No batch left the device but those past a software adapter's loop limit (counted):
    // not for a failed self-check, an unsupported problem or a spot-check dispute.
    assert!(
        !err.contains("batches run on the CPU backend") && !err.contains("spot check found"),
        "batches fell back to the CPU: {err}"
    );
    let summary: Value = serde_json::from_slice(&o.stdout).expect("JSON summary");
    assert_eq!(summary["trace_accepted"], true, "{summary}");
    assert_eq!(summary["subtasks_completed"], summary["subtasks_total"]);
    assert!(summary["subtasks_total"].as_u64().unwrap_or(0) > 0);
}

#[test]
fn plan_gives_the_same_plan_on_both_backends_for_the_same_leaf_batch() {
    let bad = umbrella(&["plan", "--leaf-batch", "0"], &[]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    assert!(stderr(&bad).contains("--leaf-batch must be at least 1"));
    if !have_gpu() {
        return;
    }
    let plan = |backend: &str| {
        let args = [
            "plan",
            "--scene",
            "scene-2",
            "--iterations",
            "40",
            // Far beyond what the cap needs (lavapipe takes seconds): the cap ends both.
            "--budget",
            "600",
            "--leaf-batch",
            "8",
            "--predictor",
            "cv",
            "--json",
            "--backend",
            backend,
        ];
        let o = umbrella(&args, &[]);
        assert!(o.status.success(), "{backend}: {}", stderr(&o));
        serde_json::from_slice::<Value>(&o.stdout).expect("plan JSON")
    };
    let (cpu, gpu) = (plan("cpu"), plan("gpu"));
    assert_eq!(
        cpu["robots"], gpu["robots"],
        "same seed, cap and leaf batch: same plan"
    );
    assert_eq!(cpu["nodes"], gpu["nodes"]);
    let (a, b) = (cpu["eta"].as_f64().unwrap(), gpu["eta"].as_f64().unwrap());
    assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "η {a} vs {b}");
}

#[test]
fn the_rollout_benchmark_reports_its_json_keys_on_both_backends() {
    if !have_gpu() {
        return;
    }
    for backend in ["cpu", "gpu"] {
        let o = umbrella(
            &[
                "bench",
                "rollouts",
                "--scene",
                "scene-1",
                "--backend",
                backend,
                "--batch",
                "64,128",
                "--z",
                "50,8",
                "--repeat",
                "1",
                // Scene-1's pursuit passes lavapipe's loop limit, which this benchmark refuses.
                "--execution",
                "rendezvous",
                "--json",
            ],
            &[],
        );
        assert!(o.status.success(), "{backend}: {}", stderr(&o));
        let rows: Vec<Value> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
            .collect();
        // One row per z and batch size; the smaller z keeps the first samples of the larger.
        assert_eq!(rows.len(), 4, "one row per z and batch size");
        for (row, (z, batch)) in rows.iter().zip([(50, 64), (50, 128), (8, 64), (8, 128)]) {
            for key in [
                "backend",
                "adapter",
                "batch",
                "z",
                "simulations_per_second",
                "gpu_ms",
                "rollout_ms",
                "evaluate_ms",
                "wall_ms",
            ] {
                assert!(row.get(key).is_some(), "{backend}: no `{key}` in {row}");
            }
            assert_eq!(row["backend"], backend);
            assert_eq!(row["batch"], batch);
            assert_eq!(row["z"], z);
            assert!(row["simulations_per_second"].as_f64().unwrap_or(0.0) > 0.0);
            assert!(row["wall_ms"].as_f64().unwrap_or(0.0) > 0.0);
            if backend == "cpu" {
                assert!(row["gpu_ms"].is_null(), "the CPU has no kernel time: {row}");
                assert!(row["rollout_ms"].is_null() && row["evaluate_ms"].is_null());
            } else if let Some(total) = row["gpu_ms"].as_f64() {
                // Timestamps: each kernel's time, adding up to the total.
                let parts = row["rollout_ms"].as_f64().unwrap_or(f64::NAN)
                    + row["evaluate_ms"].as_f64().unwrap_or(f64::NAN);
                assert!((parts - total).abs() <= 1e-6 * total.max(1.0), "{row}");
            }
        }
    }
}

#[test]
fn without_an_adapter_gpu_falls_back_to_the_cpu_with_a_message() {
    // No Direct3D 12 exists on Linux: with WGPU_BACKEND=dx12 wgpu sees no adapter at all.
    if cfg!(windows) {
        eprintln!("skipped: Windows has DX12");
        return;
    }
    let o = umbrella(
        &["plan", "--backend", "gpu", "--iterations", "5", "--json"],
        &[("WGPU_BACKEND", "dx12")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("no GPU adapter") && err.contains("falling back to the CPU backend"),
        "{err}"
    );
    let plan: Value = serde_json::from_slice(&o.stdout).expect("plan JSON");
    assert!(plan["eta"].as_f64().is_some_and(f64::is_finite), "{plan}");
    // The benchmark refuses instead: it must not measure the CPU under the GPU's name.
    let o = umbrella(
        &["bench", "rollouts", "--backend", "gpu", "--batch", "1"],
        &[("WGPU_BACKEND", "dx12")],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("no GPU adapter"), "{}", stderr(&o));
}

#[test]
fn the_environment_overrides_the_flag_and_bad_values_are_named() {
    let o = umbrella(
        &["plan", "--backend", "gpu", "--iterations", "5", "--json"],
        &[("UMBRELLA_BACKEND", "cpu")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("UMBRELLA_BACKEND=cpu overrides --backend gpu"),
        "{err}"
    );
    assert!(!err.contains("rollouts on the GPU"), "{err}");
    let o = umbrella(
        &["plan", "--iterations", "5", "--json"],
        &[("UMBRELLA_BACKEND", "tpu")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("UMBRELLA_BACKEND: unknown backend `tpu`"),
        "{}",
        stderr(&o)
    );
}
