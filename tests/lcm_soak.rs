//! A hostile lab over the official LCM: `umbrella bridge lcm --keep-running` runs the `lab`
//! scene for 10 simulated minutes against the Python world (PyPI `lcm`, types from the
//! official lcm-gen) streaming optitrack frames at 100 Hz, lock-stepped on the mocap clock,
//! with dropped, duplicated and jittered frames, bodies that vanish and reappear, a UGV
//! carried across the arena, random garbage on the input channels and malformed datagrams on
//! the group, a robot failure, and tasks submitted over the bus all along. The bridge must not
//! exit or panic, finish every task with the trace accepted, keep its log rate-limited and
//! its memory bounded, and its `run.mcap` must replay with the same decisions.
//!
//! Missing peers fail under `CI` and are skipped otherwise.

#[path = "../lcm_bridge/tests/common/mod.rs"]
mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{Peer, multicast_ok, python, python_types, udpm_url, unique_port};
use serde_json::{Value, json};

const T0: i64 = 1_750_000_000_000_000;
const MISSION_S: f64 = 600.0;

const MAP: &str = r#"[[body]]
id = 101
robot = "Ut1"
[[body]]
id = 102
robot = "Ut2"
[[body]]
id = 103
robot = "Ui1"
[[body]]
id = 104
robot = "Ui2"
[[body]]
id = 201
target = "a1"
[[body]]
id = 202
target = "a2"
"#;

/// Tasks submitted over `UMBRELLA_TASK_REQUEST` every 50 s from 100 s to 500 s, and one
/// malformed formula.
fn requests() -> Vec<Value> {
    let formulas = [
        "F scout_s1",
        "F (scout_s2 & F scout_s3)",
        "F (track_a1 & !intercept_a1 & F intercept_a1)",
        "F (track_a2 & !intercept_a2 & F intercept_a2)",
    ];
    let mut out: Vec<Value> = (0..9)
        .map(|i| {
            json!({"at": 100.0 + 50.0 * i as f64, "op": 1, "request_id": 10 + i, "task_id": 0,
                "formula": formulas[i % formulas.len()], "priority": 1})
        })
        .collect();
    out.push(json!({"at": 130.0, "op": 1, "request_id": 99, "task_id": 0,
        "formula": "F (scout_s1 &", "priority": 1}));
    out
}

fn wait_exit(child: &mut std::process::Child, limit: Duration, what: &str) {
    let end = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() >= end {
            let _ = child.kill();
            panic!("{what} did not finish in {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn hostile_lab_soak_over_lcm_for_ten_simulated_minutes() {
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let url = udpm_url(unique_port());
    if multicast_ok(&url).is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.toml");
    std::fs::write(&map, MAP).unwrap();
    let out = dir.path().join("out");
    let started = Instant::now();
    let mut bridge = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args([
            "bridge", "lcm", "--scene", "lab", "--url", &url, "--clock", "mocap",
        ])
        .arg("--map")
        .arg(&map)
        .args(["--iterations", "20", "--budget", "30", "--keep-running"])
        .args(["--idle-timeout", "60", "--max-time", &MISSION_S.to_string()])
        .arg("--json")
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn umbrella bridge lcm");
    let bodies: BTreeMap<String, &str> = [
        (101, "Ut1"),
        (102, "Ut2"),
        (103, "Ui1"),
        (104, "Ui2"),
        (201, "a1"),
        (202, "a2"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let config = json!({
        "url": url,
        "scene": Path::new(env!("CARGO_MANIFEST_DIR")).join("planner/scenes/lab.toml"),
        "bodies": bodies,
        "t0_utime": T0,
        "requests": requests(),
        "first_wait": 60.0,
        "step_wait": 2.0,
        "retries": 3,
        "max_steps": (MISSION_S / 0.5) as usize + 20,
        "seed": 7,
        "mocap_hz": 100.0,
        "drop": 0.05,
        "duplicate": 0.02,
        "jitter_s": 0.006,
        "vanish": [
            // The trackers are switched on late: planning is infeasible until then.
            {"body": "Ut1", "from": 0.0, "to": 5.0},
            {"body": "Ut2", "from": 0.0, "to": 5.0},
            {"body": "Ut2", "from": 40.0, "to": 43.0},
            {"body": "a2", "from": 150.0, "to": 154.0},
            {"body": "Ui1", "from": 320.0, "to": 321.5},
        ],
        "teleport": [{"target": "a1", "at": 260.0, "waypoint": "farthest"}],
        "garbage": 2,
        "failures": [{"robot": "Ui2", "at": 210.0}],
    });
    // The world's stdout is its event log; the bridge's stderr is read after it exits.
    let world = Peer::spawn({
        let mut c = Command::new(py);
        c.arg(common::manifest_dir().join("tests/py/lcm_world.py"))
            .arg(config.to_string())
            .env("PYTHONPATH", types)
            .env("PYTHONUNBUFFERED", "1");
        c
    });
    wait_exit(&mut bridge, Duration::from_secs(900), "umbrella bridge lcm");
    let output = bridge.wait_with_output().unwrap();
    let wall = started.elapsed();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "bridge failed: {stderr}\nworld stderr: {}",
        world.stderr()
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    let summary: Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| panic!("bridge JSON: {e}; stderr: {stderr}"));
    let lines = world.until("DONE", Duration::from_secs(60));
    let of = |ev: &str| -> Vec<&Value> { lines.iter().filter(|l| l["ev"] == ev).collect() };
    let world_summary = of("summary")[0];
    let faults = &world_summary["faults"];

    // Ran to the end, did everything, accepted the trace.
    assert!(summary["end_time"].as_f64().unwrap() >= MISSION_S - 1e-6);
    assert_eq!(summary["trace_accepted"], true, "{summary:#}");
    assert_eq!(summary["subtasks_completed"], summary["subtasks_total"]);
    let tasks = summary["tasks"].as_array().unwrap();
    let done = tasks.iter().filter(|t| t["state"] == "completed").count();
    let rejected: Vec<&Value> = tasks.iter().filter(|t| t["state"] == "rejected").collect();
    assert_eq!(done + rejected.len(), tasks.len(), "{tasks:#?}");
    assert_eq!(
        rejected.len(),
        1,
        "only the malformed formula: {rejected:?}"
    );
    assert!(done >= 5 + 9, "scene tasks and every submission: {done}");
    assert!(
        summary["failures"]
            .as_array()
            .unwrap()
            .iter()
            .any(|f| f[0] == "Ui2"),
        "{summary:#}"
    );
    assert!(faults["dropped"].as_u64().unwrap() > 1000, "{faults}");
    assert!(faults["teleports"] == 1 && faults["failures"] == 1);

    // Bad input was counted, not logged per packet; the jump was caught.
    let link = &summary["link"];
    let junk = faults["garbage"].as_u64().unwrap();
    assert!(link["decode_errors"].as_u64().unwrap() > junk / 4, "{link}");
    assert!(link["jumps"].as_u64().unwrap() >= 1, "{link}");
    assert!(
        link["out_of_order"].as_u64().unwrap() > 0,
        "jitter reorders: {link}"
    );
    let per_reason_cap = 2 * (MISSION_S / 10.0) as usize + 2;
    for reason in [
        "dropped undecodable messages on OPTITRACK_FRAMES",
        "dropped undecodable messages on UMBRELLA_TASK_REQUEST",
        "malformed datagrams dropped",
    ] {
        let n = stderr.lines().filter(|l| l.contains(reason)).count();
        assert!(
            n > 0 && n <= per_reason_cap,
            "{reason}: {n} lines (cap {per_reason_cap}) for {junk} bad messages"
        );
    }
    assert!(
        stderr.lines().count() < (junk as usize) / 4,
        "the log is rate-limited: {} lines for {junk} bad messages",
        stderr.lines().count()
    );
    assert!(
        world_summary["holding_statuses"].as_u64().unwrap() > 0,
        "the world saw the bridge hold while no tracker was observed: {world_summary}"
    );
    let rss = summary["peak_rss_kib"].as_u64().expect("peak RSS reported");
    assert!(rss < 1024 * 1024, "peak RSS {rss} KiB");
    assert_eq!(world_summary["decode_errors"], 0, "{world_summary}");

    // The recording replays with the same decisions.
    let replay_out = dir.path().join("replay");
    let o = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .arg("replay")
        .arg(out.join("run.mcap"))
        .arg("--json")
        .arg("--out")
        .arg(&replay_out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "replay of the soak's run.mcap: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let replayed: Value =
        serde_json::from_slice(&std::fs::read(replay_out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(replayed["executed"], summary["executed"]);
    let decisions = |s: &Value| -> Vec<(Value, Value, Value, Value)> {
        s["replans"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["time"].clone(),
                    r["reason"].clone(),
                    r["adopted"].clone(),
                    r["eta_new"].clone(),
                )
            })
            .collect()
    };
    assert_eq!(decisions(&replayed), decisions(&summary));

    eprintln!(
        "LCM soak: {:.0} simulated s in {:.1} s wall, {} frames sent ({} dropped, {} duplicated), \
         {} garbage messages + {} bad datagrams, {} decode errors and {} jumps counted, {} \
         stderr lines, {} replans, {} tasks done, peak RSS {} KiB",
        summary["end_time"].as_f64().unwrap(),
        wall.as_secs_f64(),
        faults["frames"],
        faults["dropped"],
        faults["duplicated"],
        junk,
        faults["raw_garbage"],
        link["decode_errors"],
        link["jumps"],
        stderr.lines().count(),
        summary["replans"].as_array().map_or(0, |r| r.len()),
        done,
        rss
    );
}
