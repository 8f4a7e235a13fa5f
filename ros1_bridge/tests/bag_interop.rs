//! Bags across implementations: ours → `rosbag info`/`rosbag check`, PyPI rosbags and Debian's
//! Python rosbag; rosbags- and rosbag-written bags (none/bz2/lz4 chunks) → our reader. Message for
//! message: same count, topics, types, timestamps and decoded field values.

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::{BagReader, MsgRegistry, RosMessage};
use serde_json::Value;

fn oracle_entries(dump: &Value) -> Vec<Value> {
    let mut v = dump["messages"].as_array().unwrap().clone();
    sort_entries(&mut v);
    v
}

/// Every connection's md5sum follows from its stored definition by our md5 algorithm.
fn assert_definitions_hash_to_md5(path: &Path) {
    let reader = BagReader::open(path).unwrap();
    for c in reader.connections() {
        let mut reg = MsgRegistry::new();
        reg.add_full_definition(&c.msg_type, &c.message_definition)
            .unwrap_or_else(|e| panic!("{}: {e}", c.topic));
        assert_eq!(reg.md5(&c.msg_type).unwrap(), c.md5sum, "{}", c.topic);
    }
}

#[test]
fn our_bag_passes_rosbag_info_and_check() {
    let Some(rosbag) = require(
        rosbag_cli(),
        "the rosbag command-line tool (python3-rosbag)",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("ours.bag");
    write_sample_bag(&bag, 200, 4096);
    let info = run(Command::new(&rosbag).args(["info", "--yaml"]).arg(&bag));
    for needle in [
        "version: 2.0",
        "messages: 200",
        "compression: none",
        "indexed: True",
        "d3812c3cbc69362b77dc0b19b345f8f5",
        "cd5e73d190d741a2f92e81eda573aca7",
        Dispatch::MD5,
        UAV1,
        UAV2,
        UGV,
        DISPATCH,
    ] {
        assert!(
            info.contains(needle),
            "rosbag info lacks {needle:?}:\n{info}"
        );
    }
    let chunks = BagReader::open(&bag).unwrap().chunks().len();
    assert!(chunks > 5, "expected several chunks, got {chunks}");
    // `rosbag check` resolves each type against the system's message classes: PoseStamped and
    // Odometry are installed; umbrella_msgs comes from rospy modules genpy generates from our
    // catkin package. Every md5 in the bag must match: no migration needed.
    let Some(py) = require(ros_python(), "Debian ROS 1 Python (genpy generators)") else {
        return;
    };
    let gen_dir = dir.path().join("py");
    std::fs::create_dir(&gen_dir).unwrap();
    let pkg = msg_dir().join("umbrella_msgs");
    oracle(
        &py,
        "ros_oracle.py",
        &["genpy", pkg.to_str().unwrap(), gen_dir.to_str().unwrap()],
    );
    let out = Command::new(&rosbag)
        .arg("check")
        .arg(&bag)
        .env("PYTHONPATH", &gen_dir)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "rosbag check failed:\n{text}");
    assert!(
        text.contains("Bag file does not need any migrations."),
        "rosbag check:\n{text}"
    );
}

#[test]
fn our_bag_reads_in_rosbags_message_for_message() {
    let Some(py) = require(rosbags_python(), "PyPI rosbags") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("ours.bag");
    let written = write_sample_bag(&bag, 120, 2048);
    let dump = oracle(&py, "rosbags_oracle.py", &["dump", bag.to_str().unwrap()]);
    assert_same_messages(&written, &oracle_entries(&dump), "rosbags reading our bag");
    let conns = dump["connections"].as_array().unwrap();
    assert_eq!(conns.len(), 4);
    let disp = conns.iter().find(|c| c["topic"] == DISPATCH).unwrap();
    assert_eq!(disp["md5sum"], Dispatch::MD5);
    assert_eq!(disp["count"], 30);
    assert_eq!(disp["latching"], true);
}

#[test]
fn our_bag_reads_in_debian_rosbag_message_for_message() {
    let Some(py) = require(
        ros_python(),
        "Debian ROS 1 Python (/usr/bin/python3 with rosbag)",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("ours.bag");
    let written = write_sample_bag(&bag, 120, 2048);
    let dump = oracle(&py, "ros_oracle.py", &["dump", bag.to_str().unwrap()]);
    // rosbag decodes Dispatch with a class generated from the definition stored in our bag
    assert_same_messages(
        &written,
        &oracle_entries(&dump),
        "Debian rosbag reading our bag",
    );
    let conns = dump["connections"].as_array().unwrap();
    assert_eq!(conns.len(), 4);
    assert!(
        conns
            .iter()
            .all(|c| c["latching"] == (c["topic"] == DISPATCH))
    );
}

#[test]
fn rosbags_written_bag_reads_with_our_reader() {
    let Some(py) = require(rosbags_python(), "PyPI rosbags") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("rosbags.bag");
    let dispatch_msg = msg_dir().join("umbrella_msgs/msg/Dispatch.msg");
    let written = oracle(
        &py,
        "rosbags_oracle.py",
        &[
            "write",
            bag.to_str().unwrap(),
            dispatch_msg.to_str().unwrap(),
        ],
    );
    let ours = our_entries(&bag);
    assert_same_messages(
        &ours,
        &oracle_entries(&written),
        "our reader on a rosbags bag",
    );
    let reader = BagReader::open(&bag).unwrap();
    assert_eq!(reader.message_count(), 60);
    assert!(reader.chunks().len() > 3);
    let disp = reader
        .connections()
        .find(|c| c.topic == "/umbrella/dispatch")
        .unwrap();
    assert!(disp.latching);
    assert_eq!(disp.md5sum, Dispatch::MD5);
    // rosbags stores definitions without comments: the md5 must still follow from them
    assert_definitions_hash_to_md5(&bag);
}

#[test]
fn debian_rosbag_written_bags_read_with_our_reader() {
    let Some(py) = require(
        ros_python(),
        "Debian ROS 1 Python (/usr/bin/python3 with rosbag)",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let def = dir.path().join("dispatch_definition.txt");
    std::fs::write(&def, Dispatch::DEFINITION).unwrap();
    for compression in ["none", "bz2", "lz4"] {
        let bag = dir.path().join(format!("rospy_{compression}.bag"));
        let written = oracle(
            &py,
            "ros_oracle.py",
            &[
                "write",
                bag.to_str().unwrap(),
                compression,
                def.to_str().unwrap(),
            ],
        );
        let ours = our_entries(&bag);
        assert_same_messages(
            &ours,
            &oracle_entries(&written),
            &format!("our reader on a rospy bag ({compression})"),
        );
        let reader = BagReader::open(&bag).unwrap();
        assert_eq!(reader.message_count(), 45, "{compression}");
        let disp = reader
            .connections()
            .find(|c| c.topic == "/umbrella/dispatch")
            .unwrap();
        assert!(disp.latching, "{compression}");
        assert_eq!(disp.callerid, "/umbrella_executor");
        assert_eq!(disp.message_definition, Dispatch::DEFINITION);
        assert_definitions_hash_to_md5(&bag);
    }
}

#[test]
fn corrupted_compressed_bags_never_panic() {
    // bz2 and lz4 chunks go through the rosbag crate's decompressors: damage must be an error
    let Some(py) = require(
        ros_python(),
        "Debian ROS 1 Python (/usr/bin/python3 with rosbag)",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let def = dir.path().join("dispatch_definition.txt");
    std::fs::write(&def, Dispatch::DEFINITION).unwrap();
    let mut seed = 0x2545_F491_4F6C_DD1Du64;
    let mut rand = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for compression in ["bz2", "lz4"] {
        let bag = dir.path().join(format!("{compression}.bag"));
        oracle(
            &py,
            "ros_oracle.py",
            &[
                "write",
                bag.to_str().unwrap(),
                compression,
                def.to_str().unwrap(),
            ],
        );
        let good = std::fs::read(&bag).unwrap();
        let chunks: Vec<u64> = BagReader::open(&bag)
            .unwrap()
            .chunks()
            .iter()
            .map(|c| c.pos)
            .collect();
        let bad = dir.path().join(format!("bad_{compression}.bag"));
        let mut detected = 0;
        for i in 0..150 {
            let mut bytes = good.clone();
            // aim inside a compressed chunk payload half of the time
            let at = if i % 2 == 0 {
                let c = chunks[(rand() as usize) % chunks.len()] as usize;
                (c + 60 + (rand() as usize) % 400).min(bytes.len() - 1)
            } else {
                (rand() as usize) % bytes.len()
            };
            bytes[at] ^= 1 << (rand() % 8);
            std::fs::write(&bad, &bytes).unwrap();
            let result = BagReader::open(&bad).and_then(|r| {
                for m in r.messages() {
                    let m = m?;
                    if m.msg_type() == Dispatch::TYPE {
                        m.decode::<Dispatch>()?;
                    }
                }
                Ok(())
            });
            if let Err(e) = result {
                assert!(e.to_string().contains("bad_"), "{e}");
                detected += 1;
            }
        }
        assert!(
            detected > 10,
            "{compression}: only {detected} of 150 detected"
        );
    }
}
