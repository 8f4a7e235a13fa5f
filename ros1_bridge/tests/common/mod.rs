//! Shared helpers of the ros1_bridge integration tests: peer discovery (skip locally, fail under
//! CI), running the Python oracles, JSON views of decoded messages, and a sample bag; and, in
//! [`graph`], the harness of the tests that run a live ROS graph. The root crate's bag CLI,
//! bridge end-to-end and soak tests include this module too (`#[path]`), so paths are found
//! from either manifest.
#![allow(dead_code)]

pub(crate) mod graph;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use ros1_bridge::bag::BagMessage;
use ros1_bridge::msgs::geometry_msgs::{
    Point, Pose, PoseStamped, PoseWithCovariance, Quaternion, Twist, TwistWithCovariance, Vector3,
};
use ros1_bridge::msgs::nav_msgs::Odometry;
use ros1_bridge::msgs::std_msgs::Header;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::{BagWriter, RosMessage, RosTime};
use serde_json::{Value, json};

/// How to install every ROS 1 peer of these tests.
pub(crate) const INSTALL_ROS1_PEERS: &str =
    "bash ros1_bridge/scripts/install-test-peers.sh (or scripts/install-test-deps.sh)";

/// Returns `peer`, or reports it missing (`test_support::require_peer`: fails under CI, prints
/// "skipped: ..." otherwise) with the ROS 1 install instructions.
#[track_caller]
pub(crate) fn require<T>(peer: Option<T>, what: &str) -> Option<T> {
    test_support::require_peer(peer, what, INSTALL_ROS1_PEERS)
}

/// The `ros1_bridge` crate directory, from its own manifest or the workspace root's.
fn bridge_dir() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    if manifest.ends_with("ros1_bridge") {
        manifest.to_path_buf()
    } else {
        manifest.join("ros1_bridge")
    }
}

/// `ros1_bridge/tests/py`.
pub(crate) fn py_dir() -> PathBuf {
    bridge_dir().join("tests/py")
}

/// `ros1_bridge/msg`.
pub(crate) fn msg_dir() -> PathBuf {
    bridge_dir().join("msg")
}

fn probe(python: &str, script: &str) -> bool {
    Command::new(python)
        .arg(py_dir().join(script))
        .arg("probe")
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// Debian's Python with genmsg/genpy/rosbag/geometry_msgs/nav_msgs (`ROS_PYTHON` overrides).
pub(crate) fn ros_python() -> Option<String> {
    static P: OnceLock<Option<String>> = OnceLock::new();
    P.get_or_init(|| {
        let py = std::env::var("ROS_PYTHON").unwrap_or_else(|_| "/usr/bin/python3".into());
        probe(&py, "ros_oracle.py").then_some(py)
    })
    .clone()
}

/// A Python with PyPI `rosbags` (`ROSBAGS_PYTHON` overrides; else `python3`, then
/// `/usr/bin/python3`).
pub(crate) fn rosbags_python() -> Option<String> {
    static P: OnceLock<Option<String>> = OnceLock::new();
    P.get_or_init(|| {
        let candidates = match std::env::var("ROSBAGS_PYTHON") {
            Ok(p) => vec![p],
            Err(_) => vec!["python3".to_string(), "/usr/bin/python3".to_string()],
        };
        candidates
            .into_iter()
            .find(|py| probe(py, "rosbags_oracle.py"))
    })
    .clone()
}

/// The `rosbag` command-line tool.
pub(crate) fn rosbag_cli() -> Option<String> {
    static P: OnceLock<Option<String>> = OnceLock::new();
    P.get_or_init(|| {
        Command::new("rosbag")
            .arg("help")
            .output()
            .ok()
            .map(|_| "rosbag".to_string())
    })
    .clone()
}

/// ros_comm's C++ recorder (`rosbag record`; `ROSBAG_RECORD` overrides the path).
pub(crate) fn recorder() -> Option<String> {
    let p = std::env::var("ROSBAG_RECORD").unwrap_or_else(|_| "/usr/lib/rosbag/record".into());
    Path::new(&p).exists().then_some(p)
}

/// Run a command, panic with its stderr on failure, return stdout.
pub(crate) fn run(cmd: &mut Command) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("running {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Run a Python oracle script and parse its JSON output.
pub(crate) fn oracle(python: &str, script: &str, args: &[&str]) -> Value {
    let stdout = run(Command::new(python).arg(py_dir().join(script)).args(args));
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{script} {args:?}: bad JSON: {e}"))
}

pub(crate) fn time_json(t: RosTime) -> Value {
    json!({"secs": t.sec, "nsecs": t.nsec})
}

pub(crate) fn header_json(h: &Header) -> Value {
    json!({"seq": h.seq, "stamp": time_json(h.stamp), "frame_id": h.frame_id})
}

pub(crate) fn point_json(p: &Point) -> Value {
    json!({"x": p.x, "y": p.y, "z": p.z})
}

pub(crate) fn vector3_json(p: &Vector3) -> Value {
    json!({"x": p.x, "y": p.y, "z": p.z})
}

pub(crate) fn quat_json(q: &Quaternion) -> Value {
    json!({"x": q.x, "y": q.y, "z": q.z, "w": q.w})
}

pub(crate) fn pose_json(p: &Pose) -> Value {
    json!({"position": point_json(&p.position), "orientation": quat_json(&p.orientation)})
}

pub(crate) fn twist_json(t: &Twist) -> Value {
    json!({"linear": vector3_json(&t.linear), "angular": vector3_json(&t.angular)})
}

pub(crate) fn pose_stamped_json(m: &PoseStamped) -> Value {
    json!({"header": header_json(&m.header), "pose": pose_json(&m.pose)})
}

pub(crate) fn odometry_json(m: &Odometry) -> Value {
    json!({
        "header": header_json(&m.header),
        "child_frame_id": m.child_frame_id,
        "pose": {"pose": pose_json(&m.pose.pose), "covariance": m.pose.covariance.to_vec()},
        "twist": {"twist": twist_json(&m.twist.twist), "covariance": m.twist.covariance.to_vec()},
    })
}

pub(crate) fn dispatch_json(m: &Dispatch) -> Value {
    json!({
        "header": header_json(&m.header), "robot": m.robot, "plan_id": m.plan_id, "kind": m.kind,
        "target": m.target, "action": m.action, "goal": point_json(&m.goal), "group": m.group,
        "subtask_id": m.subtask_id,
    })
}

/// Decode a bag message with our typed decoder and view it as JSON.
pub(crate) fn decoded_json(m: &BagMessage) -> Value {
    match m.msg_type() {
        "geometry_msgs/PoseStamped" => pose_stamped_json(&m.decode().unwrap()),
        "nav_msgs/Odometry" => odometry_json(&m.decode().unwrap()),
        "umbrella_msgs/Dispatch" => dispatch_json(&m.decode().unwrap()),
        "std_msgs/String" => {
            let s: ros1_bridge::bag::StringMsg = m.decode().unwrap();
            json!({"data": s.data})
        }
        other => panic!("no typed decoder for {other}"),
    }
}

/// A message entry as the oracles print them: topic, type, t_ns, msg.
pub(crate) fn entry(topic: &str, ty: &str, t: RosTime, msg: Value) -> Value {
    json!({"topic": topic, "type": ty, "t_ns": t.as_nanos(), "msg": msg})
}

/// Our reader's view of a bag: sorted entries.
pub(crate) fn our_entries(path: &Path) -> Vec<Value> {
    let reader = ros1_bridge::BagReader::open(path).unwrap();
    let mut v: Vec<Value> = reader
        .messages()
        .map(|m| {
            let m = m.unwrap();
            entry(m.topic(), m.msg_type(), m.time, decoded_json(&m))
        })
        .collect();
    sort_entries(&mut v);
    v
}

/// Sort entries by (t_ns, topic).
pub(crate) fn sort_entries(v: &mut [Value]) {
    v.sort_by(|a, b| {
        (a["t_ns"].as_u64(), a["topic"].as_str()).cmp(&(b["t_ns"].as_u64(), b["topic"].as_str()))
    });
}

/// Compare two JSON values; numbers within a relative 1e-12 (JSON float printing differs).
pub(crate) fn assert_json_close(a: &Value, b: &Value, at: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            if let (Some(x), Some(y)) = (x.as_u64(), y.as_u64()) {
                assert_eq!(x, y, "at {at}");
                return;
            }
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1.0),
                "at {at}: {x} != {y}"
            );
        }
        (Value::Object(x), Value::Object(y)) => {
            let mut kx: Vec<_> = x.keys().collect();
            let mut ky: Vec<_> = y.keys().collect();
            kx.sort();
            ky.sort();
            assert_eq!(kx, ky, "keys at {at}");
            for k in kx {
                assert_json_close(&x[k], &y[k], &format!("{at}.{k}"));
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "length at {at}");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert_json_close(p, q, &format!("{at}[{i}]"));
            }
        }
        _ => assert_eq!(a, b, "at {at}"),
    }
}

/// Compare message lists entry by entry (both sorted by time, then topic).
pub(crate) fn assert_same_messages(ours: &[Value], theirs: &[Value], what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}: message count");
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        assert_json_close(a, b, &format!("{what}: message {i}"));
    }
}

/// Topics of the sample bag.
pub(crate) const UAV1: &str = "/vrpn_client_node/uav1/pose";
pub(crate) const UAV2: &str = "/vrpn_client_node/uav2/pose";
pub(crate) const UGV: &str = "/ugv1/odom";
pub(crate) const DISPATCH: &str = "/umbrella/dispatch";

/// Write the sample bag (PoseStamped on two topics, Odometry, Dispatch; several chunks) and
/// return what was written as sorted entries.
pub(crate) fn write_sample_bag(path: &Path, n: u32, chunk_threshold: usize) -> Vec<Value> {
    let mut w = BagWriter::create(path)
        .unwrap()
        .with_chunk_threshold(chunk_threshold);
    let c_uav1 = w.add_connection_for::<PoseStamped>(UAV1, false).unwrap();
    let c_uav2 = w.add_connection_for::<PoseStamped>(UAV2, false).unwrap();
    let c_ugv = w.add_connection_for::<Odometry>(UGV, false).unwrap();
    let c_disp = w.add_connection_for::<Dispatch>(DISPATCH, true).unwrap();
    let mut out = Vec::new();
    for i in 0..n {
        let t = RosTime::new(1_650_000_000 + i / 10, (i % 10) * 100_000_000 + 123);
        let fi = f64::from(i);
        let header = Header {
            seq: i,
            stamp: t,
            frame_id: "world".into(),
        };
        let pose = Pose {
            position: Point {
                x: fi * 0.1,
                y: -fi / 3.0,
                z: 1.5 + (fi / 9.0).sin(),
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: (fi / 20.0).sin(),
                w: (fi / 20.0).cos(),
            },
        };
        match i % 4 {
            0 | 1 => {
                let (topic, conn) = if i % 4 == 0 {
                    (UAV1, c_uav1)
                } else {
                    (UAV2, c_uav2)
                };
                let m = PoseStamped { header, pose };
                w.write_message(conn, t, &m).unwrap();
                out.push(entry(topic, PoseStamped::TYPE, t, pose_stamped_json(&m)));
            }
            2 => {
                let mut cov = [0.0; 36];
                for (j, c) in cov.iter_mut().enumerate() {
                    *c = fi + j as f64 / 64.0;
                }
                let m = Odometry {
                    header,
                    child_frame_id: "ugv1/base_link".into(),
                    pose: PoseWithCovariance {
                        pose,
                        covariance: cov,
                    },
                    twist: TwistWithCovariance {
                        twist: Twist {
                            linear: Vector3 {
                                x: 0.75,
                                y: -0.25,
                                z: fi,
                            },
                            angular: Vector3 {
                                x: 0.0,
                                y: 0.0,
                                z: 0.1,
                            },
                        },
                        covariance: cov.map(|c| -c),
                    },
                };
                w.write_message(c_ugv, t, &m).unwrap();
                out.push(entry(UGV, Odometry::TYPE, t, odometry_json(&m)));
            }
            _ => {
                let m = Dispatch {
                    header,
                    robot: format!("uav{}", i % 3),
                    plan_id: i / 8,
                    kind: (i % 5) as u8,
                    target: format!("zebra_{i}"),
                    action: if i % 2 == 1 {
                        "photo".into()
                    } else {
                        String::new()
                    },
                    goal: Point {
                        x: fi,
                        y: 800.0 - fi,
                        z: 30.0,
                    },
                    group: (0..i % 4).map(|j| format!("uav{j}")).collect(),
                    subtask_id: 10_000 + i,
                };
                w.write_message(c_disp, t, &m).unwrap();
                out.push(entry(DISPATCH, Dispatch::TYPE, t, dispatch_json(&m)));
            }
        }
    }
    w.finish().unwrap();
    sort_entries(&mut out);
    out
}
