//! Live capture: a real `rosmaster --core`, ros_comm's C++ recorder (`rosbag record`) and a rospy
//! publisher of PoseStamped and umbrella_msgs/Dispatch (classes genpy generates from our catkin
//! package). The bag the reference C++ writer produces must read with our reader, message for
//! message.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::graph::{Reaper, ros_env, start_rosmaster};
use common::*;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::{BagReader, RosMessage};
use serde_json::Value;

fn rosmaster() -> Option<String> {
    Command::new("rosmaster")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .ok()
        .map(|_| "rosmaster".to_string())
}

/// Drop `t_ns` and sort by (topic, header.seq): the recorder stamps receipt times.
fn by_topic_and_seq(mut v: Vec<Value>) -> Vec<Value> {
    for e in &mut v {
        e.as_object_mut().unwrap().remove("t_ns");
    }
    v.sort_by_key(|e| {
        (
            e["topic"].as_str().unwrap().to_string(),
            e["msg"]["header"]["seq"].as_u64(),
        )
    });
    v
}

#[test]
fn rosbag_record_of_rospy_publisher_reads_with_our_reader() {
    let (Some(py), Some(rec), Some(master)) = (
        require(ros_python(), "Debian ROS 1 Python (rospy, genpy)"),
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
    let gen_dir = dir.path().join("py");
    std::fs::create_dir_all(&gen_dir).unwrap();
    let pkg = msg_dir().join("umbrella_msgs");
    oracle(
        &py,
        "ros_oracle.py",
        &["genpy", pkg.to_str().unwrap(), gen_dir.to_str().unwrap()],
    );

    let (_master, port) = start_rosmaster(&master, &home);

    const N: usize = 25;
    let bag = dir.path().join("recorded.bag");
    let mut recorder = Reaper(
        ros_env(&mut Command::new(&rec), &home, port)
            .arg("-O")
            .arg(&bag)
            .args([
                "-l",
                &N.to_string(),
                "/mocap/uav3/pose",
                "/umbrella/dispatch",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // the publisher waits until the recorder is subscribed to both topics
    let published = run(ros_env(&mut Command::new(&py), &home, port)
        .arg(py_dir().join("ros_publisher.py"))
        .arg(N.to_string())
        .env("PYTHONPATH", &gen_dir));
    let published: Value = serde_json::from_str(&published).unwrap();
    // with -l the recorder stops by itself after N messages on each topic
    let start = Instant::now();
    let status = loop {
        if let Some(s) = recorder.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "recorder did not stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "recorder exited with {status}");

    let reader = BagReader::open(&bag).unwrap();
    assert_eq!(reader.message_count(), 2 * N as u64);
    let disp = reader
        .connections()
        .find(|c| c.topic == "/umbrella/dispatch")
        .unwrap();
    assert_eq!(disp.md5sum, Dispatch::MD5);
    assert_eq!(disp.message_definition, Dispatch::DEFINITION);
    assert!(
        disp.callerid.starts_with("/umbrella_test_publisher"),
        "callerid {:?}",
        disp.callerid
    );
    let ours = by_topic_and_seq(our_entries(&bag));
    let theirs = by_topic_and_seq(published["messages"].as_array().unwrap().clone());
    assert_same_messages(&ours, &theirs, "recorded by rosbag record");
    // record times are receipt times: recent, and within the recorder's chunk info range
    let (t0, t1) = reader.time_range().unwrap();
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    assert!((now - t0.as_secs_f64()).abs() < 300.0 && t0 <= t1);
}
