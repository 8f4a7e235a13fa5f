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

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use common::{Reaper, free_port, ros_env};
use serde_json::{Value, json};

const PY: &str = "/usr/bin/python3";
const MISSION_S: f64 = 600.0;
const RESTART_AT: f64 = 230.0;

const MAP: &str = r#"# vrpn_client_ros for the UAVs and a1, an Odometry for a2
convention = "vrpn"
[[body]]
robot = "Ut1"
[[body]]
robot = "Ut2"
[[body]]
robot = "Ui1"
[[body]]
robot = "Ui2"
[[body]]
name = "ugv_a1"
target = "a1"
[[body]]
topic = "/a2_ugv/odom"
type = "odometry"
target = "a2"
"#;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn peers_present() -> bool {
    if !Path::new("/usr/bin/rosmaster").exists() {
        test_support::missing_peer("Debian rosmaster", "apt-get install ros-core");
        return false;
    }
    let ok = Command::new(PY)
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

/// `rosmaster --core` on `port`, accepting connections.
fn rosmaster(port: u16, home: &Path) -> Reaper {
    let reaper = Reaper(
        ros_env(&mut Command::new("/usr/bin/rosmaster"), home, port)
            .args(["--core", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(start.elapsed() < Duration::from_secs(15), "rosmaster down");
        std::thread::sleep(Duration::from_millis(50));
    }
    reaper
}

/// Services registered with the master on `port`.
fn services(port: u16) -> Vec<String> {
    let uri = format!("http://127.0.0.1:{port}");
    let Ok(state) = ros1_bridge::node::call(
        &uri,
        "getSystemState",
        &["/soak".into()],
        Duration::from_secs(2),
    ) else {
        return Vec::new();
    };
    let text = format!("{state:?}");
    ["submit_task", "cancel_task", "list_tasks"]
        .iter()
        .filter(|s| text.contains(&format!("/umbrella/{s}")))
        .map(|s| s.to_string())
        .collect()
}

/// A child whose stdout lines arrive on a channel.
struct Lines {
    child: Reaper,
    rx: Receiver<String>,
    seen: Vec<String>,
}

impl Lines {
    fn spawn(mut cmd: Command, stderr: Stdio) -> Lines {
        let mut child: Child = cmd.stdout(Stdio::piped()).stderr(stderr).spawn().unwrap();
        let (tx, rx) = mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        Lines {
            child: Reaper(child),
            rx,
            seen: Vec::new(),
        }
    }

    /// Collects the remaining lines until stdout closes (or `limit` passes).
    fn drain(&mut self, limit: Duration) {
        let end = Instant::now() + limit;
        while let Ok(l) = self
            .rx
            .recv_timeout(end.saturating_duration_since(Instant::now()))
        {
            self.seen.push(l);
        }
    }

    /// Waits for a line containing `marker`.
    fn until(&mut self, marker: &str, limit: Duration) -> bool {
        let end = Instant::now() + limit;
        while let Ok(l) = self
            .rx
            .recv_timeout(end.saturating_duration_since(Instant::now()))
        {
            let hit = l.contains(marker);
            self.seen.push(l);
            if hit {
                return true;
            }
        }
        false
    }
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
    let mut master = Some(rosmaster(port, &home));
    let uri = format!("http://127.0.0.1:{port}");

    // Publishers that break the protocol on two mocap topics.
    let mut bad = Lines::spawn(
        {
            let mut c = Command::new(PY);
            c.arg(root().join("tests/py/ros1_bad_publisher.py"))
                .arg(&uri)
                .arg("/vrpn_client_node/Ut1/pose")
                .arg("/vrpn_client_node/ugv_a1/pose");
            c
        },
        Stdio::null(),
    );
    assert!(bad.until("READY", Duration::from_secs(20)));

    let map = dir.path().join("map.toml");
    std::fs::write(&map, MAP).unwrap();
    let out = dir.path().join("out");
    let stderr_path = dir.path().join("bridge.stderr");
    let mut bridge = Lines::spawn(
        {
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
        },
        Stdio::from(std::fs::File::create(&stderr_path).unwrap()),
    );

    let bodies = json!([
        {"topic": "/vrpn_client_node/Ut1/pose", "type": "pose", "name": "Ut1"},
        {"topic": "/vrpn_client_node/Ut2/pose", "type": "pose", "name": "Ut2"},
        {"topic": "/vrpn_client_node/Ui1/pose", "type": "pose", "name": "Ui1"},
        {"topic": "/vrpn_client_node/Ui2/pose", "type": "pose", "name": "Ui2"},
        {"topic": "/vrpn_client_node/ugv_a1/pose", "type": "pose", "name": "a1"},
        {"topic": "/a2_ugv/odom", "type": "odometry", "name": "a2"},
    ]);
    let robots: serde_json::Map<String, Value> = ["Ut1", "Ut2", "Ui1", "Ui2"]
        .iter()
        .map(|r| {
            (
                r.to_string(),
                json!({"goal": format!("/{r}/move_base_simple/goal"),
                       "dispatch": format!("/{r}/umbrella/dispatch")}),
            )
        })
        .collect();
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
    let config = json!({
        "scene": root().join("planner/scenes/lab.toml"),
        "msg_dir": root().join("ros1_bridge/msg/umbrella_msgs"),
        "gen_dir": dir.path().join("py_world"),
        "bodies": bodies,
        "robots": robots,
        "node": "/umbrella",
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
    });
    let started = Instant::now();
    let mut world = Lines::spawn(
        {
            let mut c = Command::new(PY);
            c.arg(root().join("tests/py/ros1_world.py"))
                .arg(config.to_string());
            ros_env(&mut c, &home, port);
            c
        },
        Stdio::inherit(),
    );

    // The master dies and comes back while the world holds still.
    assert!(
        world.until("\"pause\"", Duration::from_secs(600)),
        "the world never reached t = {RESTART_AT} s: {:?}",
        world.seen.last()
    );
    // The reaper kills and waits for the old master, so its port is free.
    drop(master.take());
    master = Some(rosmaster(port, &home));
    let end = Instant::now() + Duration::from_secs(30);
    while services(port).len() < 3 {
        assert!(
            Instant::now() < end,
            "the bridge did not register again with the restarted master"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::fs::write(format!("{}.0", resume.display()), "").unwrap();

    assert!(
        world.until("DONE", Duration::from_secs(900)),
        "world did not finish"
    );
    let end = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = bridge.child.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < end, "the bridge did not end");
        std::thread::sleep(Duration::from_millis(50));
    };
    bridge.drain(Duration::from_secs(2));
    let wall = started.elapsed();
    let stderr = std::fs::read_to_string(&stderr_path).unwrap();
    assert!(status.success(), "bridge failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let summary: Value = serde_json::from_str(&bridge.seen.join("\n"))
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
