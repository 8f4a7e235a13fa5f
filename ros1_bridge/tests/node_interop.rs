//! The native node against Debian's ROS 1: rosmaster, rostopic (rospy) and rosparam. A latched
//! topic reaches a late `rostopic echo`; `rostopic pub` reaches our subscription; a publisher of
//! another type is refused and counted; parameters come from the parameter server; the slave
//! API answers; a publisher whose connections close is redialled while it stays registered, and
//! a refused one is not. Missing peers fail under `CI` and are skipped otherwise.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ros1_bridge::RosMessage;
use ros1_bridge::msgs::std_msgs_extra::StringMsg;
use ros1_bridge::node::xmlrpc::Value;
use ros1_bridge::node::{NodeConfig, Ros1Node, call};

fn peers() -> bool {
    ["rosmaster", "rostopic", "rosparam"]
        .into_iter()
        .all(|tool| {
            let found = Path::new("/usr/bin").join(tool).exists().then_some(());
            test_support::require_peer(found, &format!("Debian {tool}"), "apt-get install ros-core")
                .is_some()
        })
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn ros(cmd: &str, uri: &str, home: &Path) -> Command {
    let mut c = Command::new(cmd);
    c.env("ROS_MASTER_URI", uri)
        .env("ROS_HOME", home)
        .env("ROS_LOG_DIR", home.join("log"))
        .env("ROS_HOSTNAME", "127.0.0.1");
    c
}

/// A rosmaster on a free port, with its URI.
fn start_master(home: &Path) -> (Killed, String) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let uri = format!("http://127.0.0.1:{port}/");
    let master = Killed(
        ros("/usr/bin/rosmaster", &uri, home)
            .args(["--core", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    (master, uri)
}

/// A node named `name` on the master at `uri`, its log lines collected.
fn start_node(
    name: &str,
    uri: &str,
    tune: impl FnOnce(&mut NodeConfig),
) -> (
    Ros1Node,
    std::sync::mpsc::Receiver<ros1_bridge::node::Incoming>,
    Arc<std::sync::Mutex<Vec<String>>>,
) {
    let mut cfg = NodeConfig::from_env(name);
    cfg.master_uri = uri.to_string();
    cfg.host = "127.0.0.1".into();
    tune(&mut cfg);
    let logs = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let sink = logs.clone();
    let (node, rx) = Ros1Node::start(
        cfg,
        Arc::new(move |m: &str| {
            if let Ok(mut l) = sink.lock() {
                l.push(m.to_string());
            }
        }),
    )
    .unwrap();
    (node, rx, logs)
}

/// The collected log lines, one per line (the lock is released before any assertion fails).
fn log_text(logs: &std::sync::Mutex<Vec<String>>) -> String {
    logs.lock().map(|l| l.join("\n")).unwrap_or_default()
}

#[test]
fn node_talks_to_rostopic_rosparam_and_the_master() {
    if !peers() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path();
    let (_master, uri) = start_master(home);
    let st = ros("/usr/bin/rosparam", &uri, home)
        .args(["set", "/umbrella_test/answer", "42"])
        .status();
    // rosparam needs the master: retry until it is up.
    let end = Instant::now() + Duration::from_secs(20);
    let mut st = st.unwrap();
    while !st.success() {
        assert!(Instant::now() < end, "rosparam set failed");
        std::thread::sleep(Duration::from_millis(200));
        st = ros("/usr/bin/rosparam", &uri, home)
            .args(["set", "/umbrella_test/answer", "42"])
            .status()
            .unwrap();
    }

    let (node, rx, logs) = start_node("umbrella_test", &uri, |_| {});

    // Parameters.
    assert_eq!(node.get_param("~answer").unwrap(), Some(Value::Int(42)));
    assert_eq!(node.get_param("~missing").unwrap(), None);

    // A latched topic reaches a subscriber that comes later.
    let latched = node.advertise::<StringMsg>("~latched", true).unwrap();
    latched.publish(&StringMsg {
        data: "hello from rust".into(),
    });
    let echo = ros("/usr/bin/rostopic", &uri, home)
        .args(["echo", "-n", "1", "/umbrella_test/latched"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&echo.stdout);
    assert!(text.contains("data: \"hello from rust\""), "{text}");

    // The slave API lists the publication.
    let (code, _, pubs) = call(
        node.uri(),
        "getPublications",
        &["/t".into()],
        Duration::from_secs(2),
    )
    .unwrap();
    assert_eq!(code, 1);
    assert!(
        format!("{pubs:?}").contains("/umbrella_test/latched"),
        "{pubs:?}"
    );

    // rostopic pub reaches our subscription.
    node.subscribe::<StringMsg>("/from_rospy").unwrap();
    let _pub = Killed(
        ros("/usr/bin/rostopic", &uri, home)
            .args([
                "pub",
                "-r",
                "5",
                "/from_rospy",
                "std_msgs/String",
                "data: hi",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let m = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("a message from rostopic pub");
    assert_eq!(m.topic, "/from_rospy");
    assert_eq!(StringMsg::deserialize(&m.data).unwrap().data, "hi");

    // A publisher of another type: rospy refuses our md5sum; counted and logged.
    node.subscribe::<StringMsg>("/typed").unwrap();
    let _other = Killed(
        ros("/usr/bin/rostopic", &uri, home)
            .args(["pub", "-r", "5", "/typed", "std_msgs/Int32", "data: 3"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let end = Instant::now() + Duration::from_secs(20);
    while node.stats().md5_mismatches == 0 {
        assert!(
            Instant::now() < end,
            "no md5 mismatch counted: {}",
            log_text(&logs)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let l = log_text(&logs);
    assert!(
        l.contains("/typed: dropped the connection to publisher"),
        "{l}"
    );
    while let Ok(m) = rx.try_recv() {
        assert_ne!(
            m.topic, "/typed",
            "nothing is delivered from the refused publisher"
        );
    }
    node.shutdown();
    // Unregistered from the master.
    let (_, _, state) = call(
        &uri,
        "getSystemState",
        &["/t".into()],
        Duration::from_secs(2),
    )
    .unwrap();
    let state = format!("{state:?}");
    assert!(!state.contains("/umbrella_test/latched"), "{state}");
}

#[test]
fn closed_publisher_connections_are_redialled_and_refused_ones_are_not() {
    if !peers() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path();
    let (_master, uri) = start_master(home);
    let (node, rx, logs) = start_node("umbrella_redial", &uri, |cfg| {
        cfg.master_timeout = Duration::from_secs(20);
        cfg.watchdog_period = Duration::from_millis(100);
        cfg.resync_period = Duration::from_millis(300);
    });
    node.subscribe::<StringMsg>("/flaky").unwrap();
    node.subscribe::<StringMsg>("/typed").unwrap();

    // A publisher that closes every connection after one message, staying registered: the
    // master never announces it again, so only the resync brings conn-2 and conn-3.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/ros1_flaky_publisher.py");
    let mut flaky = Command::new("python3");
    flaky
        .arg(&script)
        .arg(&uri)
        .arg("/flaky")
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    let _flaky = Killed(flaky.spawn().unwrap());
    // A publisher of another type: refused once, then left alone by the resync.
    let _other = Killed(
        ros("/usr/bin/rostopic", &uri, home)
            .args(["pub", "-r", "5", "/typed", "std_msgs/Int32", "data: 3"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut got = Vec::new();
    let end = Instant::now() + Duration::from_secs(30);
    while !got.contains(&"conn-3".to_string()) {
        let left = end.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "got {got:?}; log: {}", log_text(&logs));
        if let Ok(m) = rx.recv_timeout(left)
            && m.topic == "/flaky"
        {
            got.push(StringMsg::deserialize(&m.data).unwrap().data);
        }
    }
    assert_eq!(&got[..3], ["conn-1", "conn-2", "conn-3"]);
    let stats = node.stats();
    assert!(stats.redials >= 2, "{stats:?}");
    let l = log_text(&logs);
    assert!(l.contains("/flaky: reconnected to publisher"), "{l}");

    // The refused publisher: one mismatch, and none more over several resyncs.
    let end = Instant::now() + Duration::from_secs(20);
    while node.stats().md5_mismatches == 0 {
        assert!(Instant::now() < end, "no md5 mismatch: {}", log_text(&logs));
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(node.stats().md5_mismatches, 1, "{}", log_text(&logs));
    node.shutdown();
}
