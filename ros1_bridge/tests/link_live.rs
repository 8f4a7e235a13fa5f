//! `Ros1Link` on a real rosmaster, fed by a second native node playing mocap: the mapping into
//! the scene frame, velocity estimation, stale bodies (held robots), and goals in the mocap
//! frame. Needs only Debian's rosmaster (fails under `CI` without it, skips otherwise).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use planner::bridge_common::BridgeSettings;
use planner::online::{Command as Cmd, Link};
use planner::scene::Scenario;
use ros1_bridge::RosMessage;
use ros1_bridge::link::{Clock, LinkConfig, Ros1Link};
use ros1_bridge::mapping::{Convention, TopicMap};
use ros1_bridge::msgs::geometry_msgs::PoseStamped;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::node::{NodeConfig, Publisher, Ros1Node, call};
use ros1_bridge::wire::RosTime;

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn node(
    name: &str,
    uri: &str,
) -> (
    Ros1Node,
    std::sync::mpsc::Receiver<ros1_bridge::node::Incoming>,
) {
    let mut cfg = NodeConfig::from_env(name);
    cfg.master_uri = uri.into();
    cfg.host = "127.0.0.1".into();
    Ros1Node::start(cfg, Arc::new(|m: &str| eprintln!("{m}"))).unwrap()
}

#[test]
fn mapping_velocity_staleness_and_goals_on_a_live_graph() {
    let rosmaster = Path::new("/usr/bin/rosmaster").exists().then_some(());
    if test_support::require_peer(rosmaster, "Debian rosmaster", "apt-get install ros-core")
        .is_none()
    {
        return;
    }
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

    let scenario = Scenario::load("lab").unwrap();
    let map = TopicMap::default_for(&scenario, Convention::Vrpn);
    let (bridge_node, rx) = node("umbrella", &uri);
    let notices = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let sink = notices.clone();
    let cfg = LinkConfig {
        bridge: BridgeSettings {
            clock: Clock::Mocap,
            stale_after: 1.0,
            ..BridgeSettings::default()
        },
        sync_wait: Duration::from_millis(100),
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

    // The world: one publisher per body, and a subscription to Ut1's and Ut2's outputs.
    let (world, world_rx) = node("world", &uri);
    let pubs: Vec<Publisher<PoseStamped>> = map
        .bodies
        .iter()
        .map(|b| world.advertise::<PoseStamped>(&b.topic, false).unwrap())
        .collect();
    world
        .subscribe::<PoseStamped>("/Ut1/move_base_simple/goal")
        .unwrap();
    world
        .subscribe::<Dispatch>("/Ut2/umbrella/dispatch")
        .unwrap();
    let end = Instant::now() + Duration::from_secs(20);
    while pubs.iter().any(|p| p.subscriber_count() == 0) {
        assert!(
            Instant::now() < end,
            "the link did not connect to the poses"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Scene = mocap + (2.475, 2.475): publish mocap coordinates.
    let off = 2.475;
    let t0 = 1_700_000_000u64 * 1_000_000_000;
    let publish = |k: u64, skip: Option<usize>, ut1_x: f64| {
        for (b, p) in pubs.iter().enumerate() {
            if Some(b) == skip {
                continue;
            }
            let mut m = PoseStamped::default();
            m.header.stamp = RosTime::from_nanos(t0 + k * 500_000_000);
            let (x, y) = match b {
                0 => (ut1_x, 0.4),
                _ => (0.5 + b as f64 * 0.5, 1.0),
            };
            m.pose.position.x = x - off;
            m.pose.position.y = y - off;
            m.pose.position.z = 1.0;
            m.pose.orientation.w = 1.0;
            p.publish(&m);
        }
    };

    publish(0, None, 0.5);
    let obs = link.observe(0.0).unwrap();
    let ut1 = obs.robots[0].expect("Ut1 tracked");
    assert!(
        (ut1.x - 0.5).abs() < 1e-9 && (ut1.y - 0.4).abs() < 1e-9,
        "{ut1}"
    );
    assert!(obs.targets[0].is_some(), "a1 tracked");

    publish(1, None, 0.6);
    link.observe(0.5).unwrap();
    let (p, v) = link.body_state(0).unwrap();
    assert!((p.x - 0.6).abs() < 1e-9);
    assert!((v.x - 0.2).abs() < 1e-6 && v.y.abs() < 1e-6, "velocity {v}");

    // Ut2 (body 1) goes silent: stale after 1 s, its robot held.
    let mut k = 2;
    let mut held = false;
    while k < 8 {
        publish(k, Some(1), 0.6);
        let obs = link.observe(k as f64 * 0.5).unwrap();
        if obs.robots[1].is_none() {
            held = true;
            break;
        }
        k += 1;
    }
    assert!(held, "Ut2 never went stale");
    assert_eq!(
        k, 4,
        "fresh at t = 1.5 (1 s after its last pose), stale at t = 2"
    );
    assert!(
        notices
            .lock()
            .unwrap()
            .iter()
            .any(|n| n.contains("Ut2") && n.contains("stale")),
        "{:?}",
        notices.lock().unwrap()
    );

    // Goals: Ut1 to a1 (in the mocap frame, at Ut1's altitude); Ut2 is held.
    link.dispatch(
        k as f64 * 0.5,
        &[
            Cmd::GoTo {
                target: 0,
                subtask: 0,
            },
            Cmd::GoTo {
                target: 0,
                subtask: 0,
            },
            Cmd::Idle,
            Cmd::Idle,
        ],
    )
    .unwrap();
    let mut goal = None;
    let mut dispatch = None;
    let end = Instant::now() + Duration::from_secs(10);
    while (goal.is_none() || dispatch.is_none()) && Instant::now() < end {
        if let Ok(m) = world_rx.recv_timeout(Duration::from_millis(100)) {
            if m.topic == "/Ut1/move_base_simple/goal" {
                goal = Some(PoseStamped::deserialize(&m.data).unwrap());
            } else if m.topic == "/Ut2/umbrella/dispatch" {
                dispatch = Some(Dispatch::deserialize(&m.data).unwrap());
            }
        }
    }
    let goal = goal.expect("a goal for Ut1");
    // a1 is body 4 at scene (2.5, 1.0).
    assert!(
        (goal.pose.position.x - (2.5 - off)).abs() < 1e-9,
        "{goal:?}"
    );
    assert!(
        (goal.pose.position.y - (1.0 - off)).abs() < 1e-9,
        "{goal:?}"
    );
    assert!((goal.pose.position.z - 1.0).abs() < 1e-9, "{goal:?}");
    assert_eq!(goal.header.frame_id, "world");
    assert_eq!(
        goal.header.stamp,
        RosTime::from_nanos(t0 + k * 500_000_000),
        "mocap clock stamps"
    );
    let d = dispatch.expect("a dispatch for Ut2");
    assert_eq!(d.kind, Dispatch::HOLD, "a stale robot is held");
    assert_eq!(link.stats().decode_errors, 0);
    world.shutdown();
    link.node().shutdown();
}
