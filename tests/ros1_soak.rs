//! A hostile lab over real ROS 1 (Debian rosmaster, rospy): `umbrella bridge ros1
//! --keep-running` runs the `lab` scene for 10 simulated minutes against the rospy world
//! (tests/py/ros1_world.py) publishing every body's pose at 100 Hz, lock-stepped on the mocap
//! clock, with dropped, duplicated and jittered poses, bodies that vanish and reappear, a UGV
//! carried across the arena, publishers that break the protocol (a wrong md5sum, an absurd
//! frame), garbage sent to the node's XML-RPC and TCPROS ports, the master killed and
//! restarted mid-run, a robot failure, and tasks submitted through the services all along.
//! The bridge must not exit or panic, finish every task with the trace accepted, keep its log
//! rate-limited and its memory bounded, and its `run.mcap` must replay with the same
//! decisions.
//!
//! Missing peers fail under `CI` and are skipped otherwise.

#[path = "../ros1_bridge/tests/common/mod.rs"]
mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::graph::{
    LAB_MAP, Proc, ROSMASTER, ROSPY, free_port, lab_world_config, master_uri, repo_root, ros_env,
    rosmaster_on, rospy_world, services,
};
use serde_json::{Value, json};

const MISSION_S: f64 = 600.0;
const RESTART_AT: f64 = 230.0;

fn peers_present() -> bool {
    if !Path::new(ROSMASTER).exists() {
        test_support::missing_peer("Debian rosmaster", "apt-get install ros-core");
        return false;
    }
    let ok = Command::new(ROSPY)
        .args([
            "-c",
            "import rospy, genpy, geometry_msgs.msg, nav_msgs.msg, diagnostic_msgs.msg, \
             visualization_msgs.msg",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        test_support::missing_peer(
            "rospy, genpy and the geometry, nav, diagnostic, visualization msgs",
            "bash scripts/install-test-deps.sh",
        );
    }
    ok
}

/// Whether the bridge's three task services are registered with the master on `port`.
fn bridge_services_up(port: u16) -> bool {
    let up = services(port);
    ["submit_task", "cancel_task", "list_tasks"]
        .iter()
        .all(|s| up.contains(&format!("/umbrella/{s}")))
}

#[test]
fn hostile_lab_soak_over_ros1_for_ten_simulated_minutes() {
    if !peers_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("ros_home");
    std::fs::create_dir_all(&home).unwrap();
    let port = free_port();
    let mut master = Some(rosmaster_on(ROSMASTER, port, &home));
    let uri = master_uri(port);

    // Publishers that break the protocol on two mocap topics.
    let mut bad = Proc::spawn({
        let mut c = Command::new(ROSPY);
        c.arg(repo_root().join("tests/py/ros1_bad_publisher.py"))
            .arg(&uri)
            .arg("/vrpn_client_node/Ut1/pose")
            .arg("/vrpn_client_node/ugv_a1/pose");
        c
    });
    bad.until("READY", Duration::from_secs(20));

    let map = dir.path().join("map.toml");
    std::fs::write(&map, LAB_MAP).unwrap();
    let out = dir.path().join("out");
    let mut bridge = Proc::spawn({
        let mut c = Command::new(env!("CARGO_BIN_EXE_umbrella"));
        c.args(["bridge", "ros1", "--scene", "lab", "--clock", "mocap"])
            .args(["--master", &uri, "--map"])
            .arg(&map)
            .args(["--iterations", "20", "--budget", "30", "--keep-running"])
            .args([
                "--idle-timeout",
                "120",
                "--max-time",
                &MISSION_S.to_string(),
            ])
            .args(["--json", "--out"])
            .arg(&out);
        ros_env(&mut c, &home, port);
        c
    });

    let formulas = [
        "F scout_s1",
        "F (scout_s2 & F scout_s3)",
        "F (track_a1 & !intercept_a1 & F intercept_a1)",
        "F (track_a2 & !intercept_a2 & F intercept_a2)",
    ];
    let mut calls: Vec<Value> = (0..9)
        .map(|i| {
            json!({"at": 100.0 + 50.0 * i as f64, "service": "submit_task",
                "formula": formulas[i % formulas.len()], "priority": 1})
        })
        .collect();
    calls.push(json!({"at": 130.0, "service": "submit_task", "formula": "F (scout_s1 &"}));
    let resume = dir.path().join("resume");
    let config = lab_world_config(
        &dir.path().join("py_world"),
        "/umbrella",
        json!({
            "t0": 1_750_000_000.0,
            "calls": calls,
            "topic_msgs": [{"at": 210.0, "topic": "/umbrella/robot_failure", "data": "Ui2"}],
            "pose_subscribers": 1,
            "first_wait": 60.0,
            "step_wait": 2.0,
            "retries": 3,
            "max_steps": (MISSION_S / 0.5) as usize + 20,
            "seed": 11,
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
            ],
            "teleport": [{"target": "a1", "at": 260.0, "waypoint": "farthest"}],
            "junk_every": 40,
            "pause_at": [RESTART_AT],
            "resume_file": resume,
        }),
    );
    let started = Instant::now();
    let mut world = rospy_world(&home, port, &config);

    // The master dies and comes back while the world holds still.
    world.until_matching(
        &format!("pause at t = {RESTART_AT} s"),
        Duration::from_secs(600),
        |l| l.contains("\"pause\""),
    );
    // The reaper kills and waits for the old master, so its port is free.
    drop(master.take());
    master = Some(rosmaster_on(ROSMASTER, port, &home));
    let end = Instant::now() + Duration::from_secs(30);
    while !bridge_services_up(port) {
        assert!(
            Instant::now() < end,
            "the bridge did not register again with the restarted master"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::fs::write(format!("{}.0", resume.display()), "").unwrap();

    world.until("DONE", Duration::from_secs(900));
    let status = bridge.wait(Duration::from_secs(60), "the bridge");
    let stdout = bridge.drain(Duration::from_secs(2));
    let wall = started.elapsed();
    let stderr = bridge.stderr();
    assert!(status.success(), "bridge failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let summary: Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("bridge JSON: {e}; stderr: {stderr}"));
    let lines: Vec<Value> = world
        .seen
        .iter()
        .filter(|l| l.starts_with('{'))
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let of = |ev: &str| -> Vec<&Value> { lines.iter().filter(|l| l["ev"] == ev).collect() };
    let world_summary = of("summary")[0];
    let faults = &world_summary["faults"];
    drop(master);

    assert!(summary["end_time"].as_f64().unwrap() >= MISSION_S - 1e-6);
    assert_eq!(summary["trace_accepted"], true, "{summary:#}");
    assert_eq!(summary["subtasks_completed"], summary["subtasks_total"]);
    let calls = of("call");
    let accepted = calls.iter().filter(|c| c["accepted"] == true).count();
    assert_eq!(
        accepted, 9,
        "every submission went through the restart: {calls:?}"
    );
    assert!(
        calls
            .iter()
            .any(|c| c["accepted"] == false && c["error"].as_str().unwrap().contains("column"))
    );
    assert!(
        summary["failures"]
            .as_array()
            .unwrap()
            .iter()
            .any(|f| f[0] == "Ui2")
    );
    assert!(faults["dropped"].as_u64().unwrap() > 1000, "{faults}");
    assert!(faults["junk"].as_u64().unwrap() >= 2, "{faults}");

    let link = &summary["link"];
    assert!(link["jumps"].as_u64().unwrap() >= 1, "{link}");
    assert!(link["out_of_order"].as_u64().unwrap() > 0, "{link}");
    let node = &summary["node"];
    let count = |k: &str| node[k].as_u64().unwrap_or(0);
    assert!(
        count("md5_mismatches") >= 1 && count("malformed_frames") >= 1,
        "the protocol breakers were counted: {node}"
    );
    assert!(count("bad_headers") >= 1, "the junk connections: {node}");
    assert!(count("reregistrations") >= 1, "the master restart: {node}");
    assert!(
        stderr.lines().count() < 400,
        "the log is rate-limited: {} lines",
        stderr.lines().count()
    );
    // ~events: HOLDING while no tracker was observed, then RESUMED.
    let kinds: Vec<i64> = of("event")
        .iter()
        .filter(|e| e["task_id"] == 0)
        .map(|e| e["kind"].as_i64().unwrap())
        .collect();
    assert!(kinds.contains(&7) && kinds.contains(&8), "{kinds:?}");
    assert!(
        world_summary["holding_statuses"].as_u64().unwrap() > 0,
        "/diagnostics said the bridge was holding: {world_summary}"
    );
    let rss = summary["peak_rss_kib"].as_u64().expect("peak RSS reported");
    assert!(rss < 1024 * 1024, "peak RSS {rss} KiB");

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

    eprintln!(
        "ROS 1 soak: {:.0} simulated s in {:.1} s wall, {} poses sent ({} dropped, {} \
         duplicated), {} junk connections, master restarted at {RESTART_AT} s, {} jumps and {} \
         out-of-order poses counted, node {node}, {} stderr lines, {} replans, peak RSS {} KiB",
        summary["end_time"].as_f64().unwrap(),
        wall.as_secs_f64(),
        faults["poses"],
        faults["dropped"],
        faults["duplicated"],
        faults["junk"],
        link["jumps"],
        link["out_of_order"],
        stderr.lines().count(),
        summary["replans"].as_array().map_or(0, |r| r.len()),
        rss
    );
}
