//! ROS 1 bags on the command line, end to end:
//! * `umbrella run --bag` writes a bag that passes `rosbag info`/`rosbag check` (Debian
//!   python3-rosbag), reads message for message with PyPI `rosbags`, and replays through
//!   `umbrella replay FILE.bag` with identical dispatches;
//! * a bag recorded by ros_comm's `rosbag record` from a rospy vrpn-style mocap publisher
//!   (PoseStamped and nav_msgs/Odometry, real rosmaster) reads with our reader, replays, and
//!   trains a tiny predictor with `predict train --from-bag`;
//! * `predict train --from-bag` on a bag of our writer (no peer needed) trains quickly and names
//!   a missing topic; truncated or corrupted bags give a clear error, never a panic.
//!
//! Peers: under `CI` a missing peer fails the test; elsewhere the test prints "skipped: …".

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use ros1_bridge::msgs::geometry_msgs::PoseStamped;
use ros1_bridge::msgs::nav_msgs::Odometry;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::{BagReader, BagWriter, RosTime};
use serde_json::Value;

#[path = "../ros1_bridge/tests/common/mod.rs"]
mod common;
use common::graph::{Reaper, ros_env, start_rosmaster};
use common::{
    assert_same_messages, msg_dir, oracle, our_entries, py_dir, recorder, require, rosbag_cli,
    rosbags_python, run as run_cmd, sort_entries,
};

fn umbrella(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args(args)
        .output()
        .expect("the umbrella binary runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn ok(args: &[&str]) -> Output {
    let o = umbrella(args);
    assert!(o.status.success(), "{args:?} failed:\n{}", text(&o));
    o
}

fn json_out(args: &[&str]) -> Value {
    let o = ok(args);
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{args:?}: no JSON on stdout ({e}):\n{}", text(&o)))
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn succeeds(cmd: &mut Command) -> bool {
    cmd.stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Debian's ROS 1 Python (rospy, genpy, rosbag, nav_msgs); `ROS_PYTHON` overrides.
fn ros_python() -> Option<String> {
    let py = std::env::var("ROS_PYTHON").unwrap_or_else(|_| "/usr/bin/python3".into());
    succeeds(Command::new(&py).args([
        "-c",
        "import rospy, rosbag, genpy, geometry_msgs.msg, nav_msgs.msg",
    ]))
    .then_some(py)
}

fn rosmaster() -> Option<String> {
    succeeds(Command::new("rosmaster").arg("--help")).then(|| "rosmaster".to_string())
}

// ---------------------------------------------------------------------------------------------

/// `umbrella run --bag` on the lab scene (iteration cap: fast and machine-independent).
fn lab_run_with_bag(dir: &Path) -> (PathBuf, Value) {
    let bag = dir.join("lab.bag");
    let summary = json_out(&[
        "run",
        "--scene",
        "lab",
        "--iterations",
        "20",
        "--predictor",
        "cv",
        "--max-time",
        "60",
        "--json",
        "--out",
        dir.join("run").to_str().unwrap(),
        "--bag",
        bag.to_str().unwrap(),
    ]);
    (bag, summary)
}

#[test]
fn run_bag_passes_ros_tools_reads_in_rosbags_and_replays_identically() {
    let dir = tempfile::tempdir().unwrap();
    let (bag, summary) = lab_run_with_bag(dir.path());
    assert!(
        summary["bag"]["messages"].as_u64().unwrap() > 100,
        "{summary}"
    );
    assert!(
        summary["bag"]["dispatches"].as_u64().unwrap() > 0,
        "{summary}"
    );
    assert!(
        dir.path().join("run/run.mcap").exists(),
        "run.mcap still written"
    );

    // our reader: the topics and types the docs promise
    let reader = BagReader::open(&bag).unwrap();
    let topics = reader.topics();
    for t in [
        "/umbrella/run_info",
        "/vrpn_client_node/Ut1/pose",
        "/vrpn_client_node/a1/pose",
        "/vrpn_client_node/s1/pose",
    ] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
    assert!(
        topics.iter().any(|t| t.ends_with("/move_base_simple/goal")),
        "{topics:?}"
    );
    assert!(
        topics.iter().any(|t| t.ends_with("/umbrella/dispatch")),
        "{topics:?}"
    );
    // mission time 0 = the fixed epoch; poses are in the mocap frame (lab: centre origin)
    let (t0, _) = reader.time_range().unwrap();
    assert_eq!(t0, RosTime::new(1_700_000_000, 0));
    let first_ut1 = reader
        .messages()
        .map(Result::unwrap)
        .find(|m| m.topic() == "/vrpn_client_node/Ut1/pose")
        .unwrap();
    let p: PoseStamped = first_ut1.decode().unwrap();
    assert_eq!(p.header.frame_id, "world");
    assert!((p.pose.position.x - (0.5 - 2.475)).abs() < 1e-12, "{p:?}");

    // Debian's rosbag: info and check (umbrella_msgs classes generated by genpy)
    if let Some(rosbag) = require(
        rosbag_cli(),
        "the rosbag command-line tool (python3-rosbag)",
    ) {
        let info = run_cmd(Command::new(&rosbag).args(["info", "--yaml"]).arg(&bag));
        for needle in [
            "version: 2.0",
            "indexed: True",
            "/umbrella/run_info",
            "std_msgs/String",
            "umbrella_msgs/Dispatch",
            "/vrpn_client_node/a1/pose",
            &format!("messages: {}", reader.message_count()),
        ] {
            assert!(
                info.contains(needle),
                "rosbag info lacks {needle:?}:\n{info}"
            );
        }
        if let Some(py) = require(ros_python(), "Debian ROS 1 Python (rospy, genpy)") {
            let gen_dir = dir.path().join("py");
            std::fs::create_dir(&gen_dir).unwrap();
            run_cmd(
                Command::new(&py)
                    .arg(py_dir().join("ros_oracle.py"))
                    .arg("genpy")
                    .arg(msg_dir().join("umbrella_msgs"))
                    .arg(&gen_dir),
            );
            let out = Command::new(&rosbag)
                .arg("check")
                .arg(&bag)
                .env("PYTHONPATH", &gen_dir)
                .output()
                .unwrap();
            assert!(out.status.success(), "rosbag check failed:\n{}", text(&out));
            assert!(
                text(&out).contains("Bag file does not need any migrations."),
                "rosbag check:\n{}",
                text(&out)
            );
        }
    }

    // PyPI rosbags: message for message
    if let Some(py) = require(rosbags_python(), "PyPI rosbags") {
        let dump = oracle(&py, "rosbags_oracle.py", &["dump", bag.to_str().unwrap()]);
        let mut theirs = dump["messages"].as_array().unwrap().clone();
        sort_entries(&mut theirs);
        let ours = our_entries(&bag);
        assert_same_messages(&ours, &theirs, "run --bag");
        let info = dump["connections"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == "/umbrella/run_info")
            .unwrap();
        assert_eq!(info["latching"], true);
    }

    // replay: same dispatches, outputs like the other replays
    let out = dir.path().join("replay");
    let replay = json_out(&[
        "replay",
        bag.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(replay["identical"], true, "{}", replay["replay_check"]);
    assert_eq!(replay["subtasks_completed"], summary["subtasks_completed"]);
    assert_eq!(replay["end_time"], summary["end_time"]);
    for f in ["run.mcap", "run.bag", "summary.json", "gantt.svg"] {
        assert!(out.join(f).exists(), "replay wrote no {f}");
    }
    // the replay's own bag holds the same dispatch steps
    let again = json_out(&[
        "replay",
        out.join("run.bag").to_str().unwrap(),
        "--out",
        dir.path().join("replay2").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(again["identical"], true, "{}", again["replay_check"]);

    // a bag whose first Ut1 dispatch was changed: the replay says it diverged and fails
    let tampered = dir.path().join("tampered.bag");
    let mut w = BagWriter::create(&tampered).unwrap();
    let mut ids = std::collections::HashMap::new();
    for c in reader.connections() {
        ids.insert(c.id, w.add_connection_full(c.clone()).unwrap());
    }
    let mut changed = false;
    for m in reader.read_all_sorted().unwrap() {
        let mut data = m.data.clone();
        if m.msg_type() == "umbrella_msgs/Dispatch" && !changed {
            let mut d: Dispatch = m.decode().unwrap();
            if d.robot == "Ut1" {
                d.kind = Dispatch::HOLD;
                data = ros1_bridge::RosMessage::serialize(&d);
                changed = true;
            }
        }
        w.write(ids[&m.connection.id], m.time, &data).unwrap();
    }
    w.finish().unwrap();
    assert!(changed);
    let o = umbrella(&[
        "replay",
        tampered.to_str().unwrap(),
        "--out",
        dir.path().join("replay3").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("DIFFERS"), "{}", text(&o));
    assert!(
        text(&o).contains("diverged from the recorded dispatches"),
        "{}",
        text(&o)
    );
}

/// The lab's moving targets, a2 as nav_msgs/Odometry (the live node's map file format).
const TARGETS_MAP: &str = r#"
[[body]]
target = "a1"

[[body]]
target = "a2"
topic = "/a2/odom"
type = "odometry"
"#;

/// Every robot and moving target of the lab.
fn lab_map() -> String {
    let mut m: String = ["Ut1", "Ut2", "Ui1", "Ui2"]
        .iter()
        .map(|r| format!("[[body]]\nrobot = \"{r}\"\n\n"))
        .collect();
    m.push_str(TARGETS_MAP);
    m
}

#[test]
fn rosbag_record_of_vrpn_mocap_replays_and_trains() {
    let (Some(py), Some(rec), Some(master)) = (
        require(ros_python(), "Debian ROS 1 Python (rospy, nav_msgs)"),
        require(
            recorder(),
            "ros_comm's recorder /usr/lib/rosbag/record (python3-rosbag)",
        ),
        require(rosmaster(), "rosmaster (ros-core)"),
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("ros_home");
    let (_master, port) = start_rosmaster(&master, &home);
    // the lab's bodies in its mocap frame (origin at the arena centre): robots hover at their
    // start, a1 drives along +y (PoseStamped), a2 along -x (Odometry on /a2/odom)
    let bodies = [
        "/vrpn_client_node/Ut1/pose=-1.975,-2.075,0,0",
        "/vrpn_client_node/Ut2/pose=-1.475,-2.075,0,0",
        "/vrpn_client_node/Ui1/pose=1.475,-2.075,0,0",
        "/vrpn_client_node/Ui2/pose=1.975,-2.075,0,0",
        "/vrpn_client_node/a1/pose=-1.275,-0.475,0,0.08",
        "/a2/odom=1.325,0.525,-0.08,0,odom",
    ];
    let topics: Vec<&str> = bodies
        .iter()
        .map(|b| b.split('=').next().unwrap())
        .collect();
    let bag = dir.path().join("mocap.bag");
    let recorder = Reaper(
        ros_env(&mut Command::new(&rec), &home, port)
            .arg("-O")
            .arg(&bag)
            .args(&topics)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let published = run_cmd(
        ros_env(&mut Command::new(&py), &home, port)
            .arg(root().join("tests/py/vrpn_publisher.py"))
            .args(["4", "20"])
            .args(bodies),
    );
    let published: Value = serde_json::from_str(&published).unwrap();
    // SIGINT, as a person stopping `rosbag record` with Ctrl-C: it closes the bag
    let pid = recorder.0.id().to_string();
    assert!(succeeds(Command::new("kill").args(["-INT", &pid])));
    let mut recorder = recorder;
    let start = Instant::now();
    while recorder.0.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "recorder did not stop on SIGINT"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    // our reader: every published message, per topic
    let reader = BagReader::open(&bag).unwrap();
    for t in &topics {
        let n = reader
            .messages()
            .map(Result::unwrap)
            .filter(|m| m.topic() == *t)
            .count() as u64;
        assert_eq!(
            n,
            published["counts"][t].as_u64().unwrap(),
            "messages on {t}"
        );
    }
    let odom = reader
        .connections()
        .find(|c| c.topic == "/a2/odom")
        .unwrap();
    assert_eq!(odom.msg_type, "nav_msgs/Odometry");

    // replay into the loop (stamp clock; no dispatches recorded, so nothing to compare)
    let map = dir.path().join("map.toml");
    std::fs::write(&map, lab_map()).unwrap();
    let out = dir.path().join("replay");
    let replay = json_out(&[
        "replay",
        bag.to_str().unwrap(),
        "--scene",
        "lab",
        "--map",
        map.to_str().unwrap(),
        "--iterations",
        "20",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let total: u64 = topics
        .iter()
        .map(|t| published["counts"][t].as_u64().unwrap())
        .sum();
    assert_eq!(replay["bag_input"]["poses"].as_u64().unwrap(), total);
    assert!(replay["bag_input"]["duration_s"].as_f64().unwrap() > 3.0);
    assert_eq!(replay["replay_check"]["recorded_dispatches"], 0);
    assert!(out.join("run.mcap").exists() && out.join("summary.json").exists());
    // the replay's bag carries the dispatches the loop gave on the recorded mocap
    let (steps, count) = ros1_bridge::bag::read_dispatch_steps(&out.join("run.bag")).unwrap();
    assert!(count > 0 && steps.contains_key("Ut1"), "{steps:?}");

    // a tiny predictor from the recording (1 s windows: the bag is 4 s long)
    let weights = dir.path().join("weights");
    let o = ok(&[
        "predict",
        "train",
        "--scene",
        "lab",
        "--kind",
        "lstm",
        "--epochs",
        "1",
        "--hidden",
        "4",
        "--from-bag",
        bag.to_str().unwrap(),
        "--topic-map",
        map.to_str().unwrap(),
        "--window",
        "1",
        "--out",
        weights.to_str().unwrap(),
    ]);
    assert!(text(&o).contains("/a2/odom"), "{}", text(&o));
    assert!(
        weights.join("lab/lstm.safetensors").exists(),
        "{}",
        text(&o)
    );
}

/// A synthetic mocap bag of the lab's moving targets (our writer; 40 s at 10 Hz).
fn synthetic_lab_bag(path: &Path, odom_a2: bool) {
    let mut w = BagWriter::create(path).unwrap();
    let a1 = w
        .add_connection_for::<PoseStamped>("/vrpn_client_node/a1/pose", false)
        .unwrap();
    let a2 = if odom_a2 {
        w.add_connection_for::<Odometry>("/a2/odom", false).unwrap()
    } else {
        w.add_connection_for::<PoseStamped>("/vrpn_client_node/a2/pose", false)
            .unwrap()
    };
    for i in 0..400u32 {
        let t = RosTime::new(1_600_000_000 + i / 10, (i % 10) * 100_000_000);
        let s = f64::from(i) * 0.1;
        let mut p = PoseStamped::default();
        p.header.seq = i;
        p.header.stamp = t;
        p.pose.position.x = -1.275 + 0.3 * (s / 10.0).sin();
        p.pose.position.y = -0.475 + 0.02 * s;
        p.pose.orientation.w = 1.0;
        w.write_message(a1, t, &p).unwrap();
        if odom_a2 {
            let mut o = Odometry {
                header: p.header.clone(),
                ..Odometry::default()
            };
            o.pose.pose.position.x = 1.3 - 0.02 * s;
            o.pose.pose.position.y = 0.5;
            w.write_message(a2, t, &o).unwrap();
        } else {
            p.pose.position.x = 1.3 - 0.02 * s;
            p.pose.position.y = 0.5;
            w.write_message(a2, t, &p).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn predict_train_from_bag_trains_a_tiny_model_and_names_missing_topics() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("targets.bag");
    synthetic_lab_bag(&bag, true);
    let map = dir.path().join("map.toml");
    std::fs::write(&map, TARGETS_MAP).unwrap();
    let weights = dir.path().join("w");
    let o = ok(&[
        "predict",
        "train",
        "--scene",
        "lab",
        "--kind",
        "gru",
        "--epochs",
        "1",
        "--hidden",
        "4",
        "--from-bag",
        bag.to_str().unwrap(),
        "--topic-map",
        map.to_str().unwrap(),
        "--window",
        "5",
        "--cal-fraction",
        "0.25",
        "--out",
        weights.to_str().unwrap(),
    ]);
    // 40 s: 30 s of D_tra → 6 windows of 5 s, 10 s of D_cal → 2 (temporal split)
    let out = text(&o);
    assert!(
        out.contains("D_tra 6 and D_cal 2 trajectories of 10 steps"),
        "{out}"
    );
    assert!(weights.join("lab/gru.safetensors").exists(), "{out}");

    // without the map, a2's default topic is missing: the error names it and the bag's topics
    let o = umbrella(&[
        "predict",
        "train",
        "--scene",
        "lab",
        "--kind",
        "gru",
        "--epochs",
        "1",
        "--from-bag",
        bag.to_str().unwrap(),
        "--out",
        weights.to_str().unwrap(),
    ]);
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(2), "{msg}");
    assert!(
        msg.contains("topic /vrpn_client_node/a2/pose is not in the bag")
            && msg.contains("/a2/odom"),
        "{msg}"
    );
    assert!(!msg.contains("panicked"), "{msg}");

    // a bag too short for the windows says so
    let o = umbrella(&[
        "predict",
        "train",
        "--scene",
        "lab",
        "--from-bag",
        bag.to_str().unwrap(),
        "--topic-map",
        map.to_str().unwrap(),
        "--window",
        "200",
        "--out",
        weights.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("no D_tra window"), "{}", text(&o));
}

#[test]
fn replay_of_a_foreign_bag_needs_a_scene_and_maps_topics() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("targets.bag");
    synthetic_lab_bag(&bag, true);
    let o = umbrella(&["replay", bag.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("pass --scene"), "{}", text(&o));

    let map = dir.path().join("map.toml");
    std::fs::write(&map, "[[body]]\ntarget = \"zz\"\n").unwrap();
    let o = umbrella(&[
        "replay",
        bag.to_str().unwrap(),
        "--scene",
        "lab",
        "--map",
        map.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("has no target `zz`"), "{}", text(&o));

    // targets only (robots untracked: held); short replay on the stamps
    std::fs::write(&map, TARGETS_MAP).unwrap();
    let out = dir.path().join("replay");
    let o = umbrella(&[
        "replay",
        bag.to_str().unwrap(),
        "--scene",
        "lab",
        "--map",
        map.to_str().unwrap(),
        "--iterations",
        "10",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("robot Ut1: not in the topic map"),
        "{}",
        text(&o)
    );
    let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["bag_input"]["poses"], 800);
    assert!((summary["end_time"].as_f64().unwrap() - 39.9).abs() < 0.5);
}

#[test]
fn truncated_or_corrupted_bags_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.bag");
    synthetic_lab_bag(&good, false);
    let bytes = std::fs::read(&good).unwrap();
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("truncated", bytes[..bytes.len() / 2].to_vec()),
        ("header-only", bytes[..4200.min(bytes.len())].to_vec()),
        ("not-a-bag", b"#ROSBAG V1.2\nhello".to_vec()),
        ("corrupted", {
            // the first chunk record starts right after the 4096-byte bag header record
            let mut b = bytes.clone();
            b[4117..4121].copy_from_slice(&[0xff; 4]);
            b
        }),
        ("empty", Vec::new()),
    ];
    for (name, data) in cases {
        let bag = dir.path().join(format!("{name}.bag"));
        std::fs::write(&bag, data).unwrap();
        let o = umbrella(&[
            "replay",
            bag.to_str().unwrap(),
            "--scene",
            "lab",
            "--out",
            dir.path().join(name).to_str().unwrap(),
        ]);
        let msg = text(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {msg}");
        assert!(msg.contains("error:"), "{name}: {msg}");
        assert!(msg.contains(bag.to_str().unwrap()), "{name}: {msg}");
        assert!(!msg.contains("panicked"), "{name}: {msg}");
    }
}
