//! The ROS 1 outputs a robot can be driven with, against real peers on a real rosmaster: the
//! `move_base` action (a rospy `SimpleActionServer` that reaches every goal, and one that aborts
//! every goal, as a robot stuck behind a door would) and a MAVROS setpoint stream (a rospy
//! listener). An aborted goal must fail its robot in the loop's observation.

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{py_dir, require};
use planner::bridge_common::BridgeSettings;
use planner::online::{Command as Cmd, Link};
use planner::scene::Scenario;
use ros1_bridge::link::{Clock, LinkConfig, Ros1Link};
use ros1_bridge::mapping::{Convention, GoalOutput, TopicMap};
use ros1_bridge::msgs::geometry_msgs::PoseStamped;
use ros1_bridge::node::{NodeConfig, Publisher, Ros1Node, call};
use ros1_bridge::wire::RosTime;
use serde_json::Value;

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

const MAP: &str = r#"
[[robot]]
name = "Ut1"
output = "move_base"

[[robot]]
name = "Ut2"
output = "move_base"
action = "/Ut2/blocked_base"

[[robot]]
name = "Ui1"
output = "mavros"
"#;

fn node(name: &str, uri: &str) -> (Ros1Node, mpsc::Receiver<ros1_bridge::node::Incoming>) {
    let mut cfg = NodeConfig::from_env(name);
    cfg.master_uri = uri.into();
    cfg.host = "127.0.0.1".into();
    Ros1Node::start(cfg, Arc::new(|m: &str| eprintln!("{m}"))).unwrap()
}

#[test]
fn move_base_goals_are_followed_and_an_aborted_one_fails_its_robot() {
    let peers = Path::new("/usr/bin/rosmaster").exists()
        && Command::new("/usr/bin/python3")
            .args(["-c", "import actionlib, move_base_msgs.msg"])
            .output()
            .is_ok_and(|o| o.status.success());
    if require(
        peers.then_some(()),
        "rosmaster, rospy actionlib and move_base_msgs",
    )
    .is_none()
    {
        return;
    }
    let scenario = Scenario::load("lab").unwrap();
    let map = TopicMap::from_toml_str(MAP, "outputs.toml", &scenario, Convention::Vrpn).unwrap();
    assert_eq!(
        map.robots[0].output,
        GoalOutput::MoveBase("/Ut1/move_base".into())
    );
    assert_eq!(
        map.robots[2].goal_topic,
        "/Ui1/mavros/setpoint_position/local"
    );
    assert!(map.robots[2].stream, "a MAVROS setpoint is streamed");

    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let uri = format!("http://127.0.0.1:{port}/");
    let _master = Killed(
        Command::new("/usr/bin/rosmaster")
            .args(["--core", "-p", &port.to_string()])
            .env("ROS_HOME", dir.path())
            .env("ROS_LOG_DIR", dir.path().join("log"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let end = Instant::now() + Duration::from_secs(20);
    while call(&uri, "getPid", &["/t".into()], Duration::from_secs(1)).is_err() {
        assert!(Instant::now() < end, "rosmaster did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut world_py = Killed(
        Command::new("/usr/bin/python3")
            .arg(py_dir().join("ros1_outputs_world.py"))
            .args([
                "/Ut1/move_base",
                "/Ut2/blocked_base",
                "/Ui1/mavros/setpoint_position/local",
            ])
            .env("ROS_MASTER_URI", &uri)
            .env("ROS_HOME", dir.path())
            .env("ROS_LOG_DIR", dir.path().join("log"))
            .env("ROS_HOSTNAME", "127.0.0.1")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    let (tx, events) = mpsc::channel::<Value>();
    let out = world_py.0.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str(&line) {
                let _ = tx.send(v);
            }
        }
    });
    let first = events
        .recv_timeout(Duration::from_secs(30))
        .expect("the stand-ins start");
    assert_eq!(first["event"], "ready", "{first}");

    let (bridge_node, rx) = node("umbrella", &uri);
    let notices = Arc::new(Mutex::new(Vec::<String>::new()));
    let sink = notices.clone();
    let cfg = LinkConfig {
        bridge: BridgeSettings {
            clock: Clock::Mocap,
            ..BridgeSettings::default()
        },
        sync_wait: Duration::from_millis(100),
        stream_hz: 20.0,
        ..LinkConfig::default()
    };
    let mut link = Ros1Link::new(
        bridge_node,
        rx,
        &scenario,
        map.clone(),
        cfg,
        Arc::new(move |m: &str| sink.lock().unwrap().push(m.to_string())),
    )
    .unwrap();
    let (world, _world_rx) = node("mocap", &uri);
    let pubs: Vec<Publisher<PoseStamped>> = map
        .bodies
        .iter()
        .map(|b| world.advertise::<PoseStamped>(&b.topic, false).unwrap())
        .collect();
    let end = Instant::now() + Duration::from_secs(20);
    while pubs.iter().any(|p| p.subscriber_count() == 0) {
        assert!(
            Instant::now() < end,
            "the link did not connect to the poses"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let t0 = 1_700_000_000u64 * 1_000_000_000;
    let go = Cmd::GoTo {
        target: 0,
        subtask: 0,
    };
    let mut goals: Vec<String> = Vec::new();
    let mut setpoints = 0;
    let mut failed = Vec::new();
    let end = Instant::now() + Duration::from_secs(60);
    let mut k = 0u64;
    while (failed.is_empty() || setpoints < 10 || goals.len() < 2) && Instant::now() < end {
        for (b, p) in pubs.iter().enumerate() {
            let mut m = PoseStamped::default();
            m.header.stamp = RosTime::from_nanos(t0 + k * 500_000_000);
            m.pose.position.x = 0.2 * b as f64;
            m.pose.position.y = 0.3;
            m.pose.position.z = if b == 2 { 1.2 } else { 0.0 };
            m.pose.orientation.w = 1.0;
            p.publish(&m);
        }
        let obs = link.observe(k as f64 * 0.5).unwrap();
        failed.extend(obs.failures);
        link.dispatch(
            k as f64 * 0.5,
            &[go.clone(), go.clone(), go.clone(), Cmd::Idle],
        )
        .unwrap();
        while let Ok(e) = events.try_recv() {
            match e["event"].as_str() {
                Some("goal") => {
                    let ns = e["ns"].as_str().unwrap().to_string();
                    assert_eq!(e["frame"], "world", "{e}");
                    if !goals.contains(&ns) {
                        goals.push(ns);
                    }
                }
                Some("setpoint") => setpoints = e["n"].as_u64().unwrap(),
                _ => {}
            }
        }
        k += 1;
        std::thread::sleep(Duration::from_millis(100));
    }
    goals.sort();
    assert_eq!(
        goals,
        ["/Ut1/move_base", "/Ut2/blocked_base"],
        "both servers got goals"
    );
    assert_eq!(
        setpoints, 10,
        "the MAVROS setpoint stream reached its listener"
    );
    assert_eq!(
        failed,
        vec![1],
        "the aborted goal failed Ut2 (once), and only Ut2"
    );
    let stats = link.stats();
    assert!(stats.goals_reached >= 1, "{stats:?}");
    // Every aborted result is counted: goals already on their way (re-sent each step) when the
    // first abort was seen are aborted too, however many the timing let through.
    assert!(
        stats.goals_failed >= 1 && stats.goals_failed < stats.goals,
        "{stats:?}"
    );
    let notices = notices.lock().unwrap();
    assert!(
        notices
            .iter()
            .any(|n| n.contains("aborted") && n.contains("Ut2") && n.contains("blocked by a door")),
        "{notices:?}"
    );
}
