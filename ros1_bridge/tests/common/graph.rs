//! A live ROS 1 graph, the one harness of the tests that run one: the bridge's end-to-end and
//! soak tests (tests/ros1_e2e.rs, tests/ros1_soak.rs) and the `rosbag record` tests. It starts
//! rosmaster on a free port and waits until it answers, gives every child the same ROS
//! environment ([`ros_env`]), runs children whose output is read line by line with a timeout
//! and which are killed on drop ([`Proc`], [`Reaper`]), asks the master who is registered, and
//! starts the rospy lab world (tests/py/ros1_world.py, on the world of tests/py/sim_world.py).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros1_bridge::node::call;
use ros1_bridge::node::xmlrpc::Value;
use serde_json::{Value as Json, json};

/// Debian's Python, the one rospy, rostopic and genpy are installed for.
pub(crate) const ROSPY: &str = "/usr/bin/python3";

/// Debian's rosmaster.
pub(crate) const ROSMASTER: &str = "/usr/bin/rosmaster";

/// The repository root (the `ros1_bridge` crate's parent).
pub(crate) fn repo_root() -> PathBuf {
    super::bridge_dir().parent().unwrap().to_path_buf()
}

/// Kills (by pid) and reaps a child a test started, when dropped.
pub(crate) struct Reaper(pub(crate) Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// A TCP port free right now (for a rosmaster).
pub(crate) fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The URI of the master listening on `port`.
pub(crate) fn master_uri(port: u16) -> String {
    format!("http://127.0.0.1:{port}/")
}

/// `cmd` as a node of the graph whose master listens on `port`, with its ROS home (and logs) in
/// `home`. Every child of these tests gets this one environment:
///
/// - `ROS_MASTER_URI` = [`master_uri`];
/// - `ROS_HOSTNAME=127.0.0.1`, and no `ROS_IP`: roscpp, rospy and the bridge's own node all
///   take `ROS_HOSTNAME` over `ROS_IP` for the host they put in their URIs, so it is the
///   variable that decides; removing an inherited `ROS_IP` leaves only one name in play,
///   whatever the caller's shell exports. It is also what scripts/render-rviz.sh and the
///   crate's node tests set;
/// - `ROS_HOME` and `ROS_LOG_DIR` in `home`, so nothing is written to the user's `~/.ros`;
/// - `PYTHONUNBUFFERED=1`: most children are Python (rosmaster, rospy, rostopic, roslaunch,
///   the world), and unbuffered their lines reach the test as they are printed, which reading
///   them with a timeout ([`Proc::until`]) relies on. It changes nothing for the others.
pub(crate) fn ros_env<'a>(cmd: &'a mut Command, home: &Path, port: u16) -> &'a mut Command {
    cmd.env("ROS_MASTER_URI", master_uri(port))
        .env("ROS_HOSTNAME", "127.0.0.1")
        .env_remove("ROS_IP")
        .env("ROS_HOME", home)
        .env("ROS_LOG_DIR", home.join("log"))
        .env("PYTHONUNBUFFERED", "1")
}

/// Starts `rosmaster --core` (the binary `bin`) on `port` with its ROS home in `home`, and
/// waits (at most 20 s) until it answers `getPid`.
pub(crate) fn rosmaster_on(bin: &str, port: u16, home: &Path) -> Reaper {
    let mut master = Reaper(
        ros_env(&mut Command::new(bin), home, port)
            .args(["--core", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {bin}: {e}")),
    );
    let end = Instant::now() + Duration::from_secs(20);
    while call(
        &master_uri(port),
        "getPid",
        &["/test".into()],
        Duration::from_secs(1),
    )
    .is_err()
    {
        let exited = master.0.try_wait().unwrap();
        assert!(
            exited.is_none() && Instant::now() < end,
            "rosmaster on port {port} did not come up ({}); its log is in {}",
            exited.map_or("still running".to_string(), |s| s.to_string()),
            home.join("log").display()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    master
}

/// [`rosmaster_on`] a free port; returns the master and its port.
pub(crate) fn start_rosmaster(bin: &str, home: &Path) -> (Reaper, u16) {
    let port = free_port();
    (rosmaster_on(bin, port, home), port)
}

/// The master's `getSystemState`: `[publishers, subscribers, services]`, each a list of
/// `[name, [node, ...]]`; empty when the master does not answer.
fn system_state(port: u16) -> Vec<Value> {
    match call(
        &master_uri(port),
        "getSystemState",
        &["/test".into()],
        Duration::from_secs(2),
    ) {
        Ok((1, _, Value::Array(a))) if a.len() == 3 => a,
        _ => Vec::new(),
    }
}

/// Nodes subscribed to `topic`.
pub(crate) fn subscribers(port: u16, topic: &str) -> Vec<String> {
    let state = system_state(port);
    let Some(subs) = state.get(1).and_then(Value::as_array) else {
        return Vec::new();
    };
    subs.iter()
        .filter_map(|e| {
            let e = e.as_array()?;
            (e.first()?.as_str()? == topic).then(|| {
                e.get(1)
                    .and_then(Value::as_array)
                    .unwrap_or(&[])
                    .iter()
                    .filter_map(|n| n.as_str().map(str::to_string))
                    .collect::<Vec<_>>()
            })
        })
        .flatten()
        .collect()
}

/// Services registered with the master.
pub(crate) fn services(port: u16) -> Vec<String> {
    let state = system_state(port);
    let Some(srvs) = state.get(2).and_then(Value::as_array) else {
        return Vec::new();
    };
    srvs.iter()
        .filter_map(|e| e.as_array()?.first()?.as_str().map(str::to_string))
        .collect()
}

/// The slave API URI of node `node` (`lookupNode`), if it is registered.
pub(crate) fn lookup_node(port: u16, node: &str) -> Option<String> {
    match call(
        &master_uri(port),
        "lookupNode",
        &["/test".into(), node.into()],
        Duration::from_secs(2),
    ) {
        Ok((1, _, Value::Str(uri))) => Some(uri),
        _ => None,
    }
}

/// What a [`Proc`]'s stderr said so far, and whether it is closed.
#[derive(Default)]
struct Stderr {
    text: String,
    closed: bool,
}

/// A child whose stdout is read line by line (with a timeout) and whose stderr is collected;
/// killed on drop.
pub(crate) struct Proc {
    child: Reaper,
    lines: Receiver<String>,
    stderr: Arc<Mutex<Stderr>>,
    /// Every stdout line read so far, in order.
    pub(crate) seen: Vec<String>,
}

impl Proc {
    /// Spawns `cmd` with no stdin, its stdout and stderr piped to the test.
    pub(crate) fn spawn(mut cmd: Command) -> Proc {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {cmd:?}: {e}"));
        let (tx, lines) = mpsc::channel();
        let out = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(Stderr::default()));
        let sink = stderr.clone();
        let mut err = BufReader::new(child.stderr.take().unwrap());
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            while matches!(err.read_until(b'\n', &mut buf), Ok(n) if n > 0) {
                sink.lock()
                    .unwrap()
                    .text
                    .push_str(&String::from_utf8_lossy(&buf));
                buf.clear();
            }
            sink.lock().unwrap().closed = true;
        });
        Proc {
            child: Reaper(child),
            lines,
            stderr,
            seen: Vec::new(),
        }
    }

    /// The child's pid.
    pub(crate) fn id(&self) -> u32 {
        self.child.0.id()
    }

    /// Its exit status, if it has exited.
    pub(crate) fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.0.try_wait().unwrap()
    }

    /// Its stderr so far.
    pub(crate) fn stderr(&self) -> String {
        self.stderr.lock().unwrap().text.clone()
    }

    /// The next stdout line, waiting until `end`; `None` once `end` passes or stdout is closed.
    pub(crate) fn next_line(&mut self, end: Instant) -> Option<String> {
        let l = self
            .lines
            .recv_timeout(end.saturating_duration_since(Instant::now()))
            .ok()?;
        self.seen.push(l.clone());
        Some(l)
    }

    /// Reads stdout until a line equal to `marker`, waiting at most `t`; returns the lines
    /// read, the marker last. Panics, with the last lines and the stderr, if none comes.
    pub(crate) fn until(&mut self, marker: &str, t: Duration) -> Vec<String> {
        self.until_matching(&format!("a line {marker:?}"), t, |l| l == marker)
    }

    /// Reads stdout until a line for which `hit` holds (`what` names it), waiting at most `t`;
    /// returns the lines read, that line last. Panics, with the last lines and the stderr, if
    /// none comes.
    pub(crate) fn until_matching(
        &mut self,
        what: &str,
        t: Duration,
        hit: impl Fn(&str) -> bool,
    ) -> Vec<String> {
        let end = Instant::now() + t;
        let mut read = Vec::new();
        loop {
            let Some(l) = self.next_line(end) else {
                let tail = &self.seen[self.seen.len().saturating_sub(20)..];
                panic!(
                    "no {what} in {t:?}; the last lines: {tail:#?}\nstderr:\n{}",
                    self.stderr()
                );
            };
            let done = hit(&l);
            read.push(l);
            if done {
                return read;
            }
        }
    }

    /// Reads the rest of stdout, until it is closed or `t` passes (`Duration::ZERO`: only what
    /// has arrived); each line ends with a newline.
    pub(crate) fn drain(&mut self, t: Duration) -> String {
        let end = Instant::now() + t;
        let mut s = String::new();
        while let Some(l) = self.next_line(end) {
            s.push_str(&l);
            s.push('\n');
        }
        s
    }

    /// Waits at most `t` for the child (`what`) to exit, panicking with its stderr if it does
    /// not; then gives its stderr a moment to be read to the end.
    pub(crate) fn wait(&mut self, t: Duration, what: &str) -> ExitStatus {
        let end = Instant::now() + t;
        let status = loop {
            if let Some(s) = self.try_wait() {
                break s;
            }
            assert!(
                Instant::now() < end,
                "{what} did not finish in {t:?}; stderr:\n{}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        // A grandchild may hold the pipe open: wait for its end only a little.
        let settle = Instant::now() + Duration::from_secs(2);
        while !self.stderr.lock().unwrap().closed && Instant::now() < settle {
            std::thread::sleep(Duration::from_millis(10));
        }
        status
    }
}

/// The lab scene's bodies as `umbrella bridge ros1 --map` reads them: vrpn_client_ros poses
/// for the UAVs and a1, an Odometry for a2.
pub(crate) const LAB_MAP: &str = r#"# vrpn_client_ros for the UAVs and a1, an Odometry for a2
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

/// The lab world's configuration for tests/py/ros1_world.py: the scene, the message
/// definitions, the bodies (as [`LAB_MAP`] maps them) and each robot's goal and dispatch
/// topics, the bridge's node name `node`, generated modules in `gen_dir`; then every entry of
/// the object `rest` (t0, the lock-step's waits, calls, faults).
pub(crate) fn lab_world_config(gen_dir: &Path, node: &str, rest: Json) -> Json {
    let root = repo_root();
    let robots: serde_json::Map<String, Json> = ["Ut1", "Ut2", "Ui1", "Ui2"]
        .iter()
        .map(|r| {
            (
                r.to_string(),
                json!({"goal": format!("/{r}/move_base_simple/goal"),
                       "dispatch": format!("/{r}/umbrella/dispatch")}),
            )
        })
        .collect();
    let mut config = json!({
        "scene": root.join("planner/scenes/lab.toml"),
        "msg_dir": root.join("ros1_bridge/msg/umbrella_msgs"),
        "gen_dir": gen_dir,
        "bodies": [
            {"topic": "/vrpn_client_node/Ut1/pose", "type": "pose", "name": "Ut1"},
            {"topic": "/vrpn_client_node/Ut2/pose", "type": "pose", "name": "Ut2"},
            {"topic": "/vrpn_client_node/Ui1/pose", "type": "pose", "name": "Ui1"},
            {"topic": "/vrpn_client_node/Ui2/pose", "type": "pose", "name": "Ui2"},
            {"topic": "/vrpn_client_node/ugv_a1/pose", "type": "pose", "name": "a1"},
            {"topic": "/a2_ugv/odom", "type": "odometry", "name": "a2"},
        ],
        "robots": robots,
        "node": node,
    });
    let Json::Object(rest) = rest else {
        panic!("the world's settings are a JSON object: {rest}");
    };
    config.as_object_mut().unwrap().extend(rest);
    config
}

/// tests/py/ros1_world.py.
pub(crate) fn world_script() -> PathBuf {
    repo_root().join("tests/py/ros1_world.py")
}

/// Starts the rospy world with `config` as a node of the graph on `port` (ROS home `home`).
pub(crate) fn rospy_world(home: &Path, port: u16, config: &Json) -> Proc {
    let mut c = Command::new(ROSPY);
    c.arg(world_script()).arg(config.to_string());
    ros_env(&mut c, home, port);
    Proc::spawn(c)
}
