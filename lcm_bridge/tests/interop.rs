//! Interoperability with the official LCM implementation: lcm-gen's
//! fingerprints and Python coders, the PyPI `lcm` bindings over UDP
//! multicast (short and fragmented, both directions), lcm-logger's logs and
//! `lcm.EventLog`.
//!
//! Missing peers fail under `CI`, and are skipped with a message otherwise
//! (see `common`).

mod common;

use common::*;
use lcm_bridge::Lcm;
use lcm_bridge::codec::SampleRng;
use lcm_bridge::log::{LogError, LogReader, LogWriter};
use lcm_bridge::types::optitrack::{OptitrackFrame, OptitrackRigidBody};
use lcm_bridge::types::umbrella::{Dispatch, PlanStep, PlanSummary};
use lcm_bridge::types::umbrella_test::AllTypes;
use lcm_bridge::types::{self, ALL_TYPES};
use serde_json::Value;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::process::Command;
use std::time::{Duration, Instant};

fn s(v: &Value, k: &str) -> String {
    v[k].as_str().unwrap_or_default().to_string()
}

/// A message with known field values, checked field by field on the other side.
fn known_dispatch() -> Dispatch {
    Dispatch {
        utime: 1_700_000_000_123_456,
        robot: "uav_2".into(),
        plan_id: 42,
        seq: 3,
        kind: Dispatch::KIND_WAIT_FOR_GROUP,
        target: "zebra_herd_1".into(),
        action: "photograph ✓".into(),
        goal: [1.5, -2.25, 30.0],
        num_group: 2,
        group: vec!["uav_2".into(), "ugv_1".into()],
        subtask_id: 7,
    }
}

fn big_all_types(size: usize) -> AllTypes {
    AllTypes {
        n: size as i32,
        blob: (0..size).map(|i| ((i * 7 + 3) % 256) as u8).collect(),
        fixed_bytes: [1, 2, 3, 4],
        ..Default::default()
    }
}

/// Sample messages of every type, channel per message.
fn rust_messages(prefix: &str, per_type: usize, big: usize) -> Vec<(String, Vec<u8>)> {
    let mut rng = SampleRng::new(0x5eed);
    let mut v = Vec::new();
    for t in ALL_TYPES {
        for i in 0..per_type {
            let short = t.lcm_name.split('.').nth(1).unwrap();
            v.push((format!("{prefix}{short}_{i}"), (t.sample_encoded)(&mut rng)));
        }
    }
    v.push((format!("{prefix}KNOWN"), known_dispatch().encode()));
    if big > 0 {
        v.push((format!("{prefix}BIG"), big_all_types(big).encode()));
    }
    v
}

#[test]
fn fingerprints_match_official_lcm_gen() {
    let Some(py) = python() else { return };
    let gens = lcm_gens();
    if gens.is_empty() {
        test_support::missing_peer("official lcm-gen", INSTALL_LCM_GEN);
        return;
    }
    for lcmgen in gens {
        let dir = generate_python(&lcmgen);
        let got = run_peer(peer_command(py, dir.path(), &["fingerprints"]), "");
        let official: BTreeMap<String, u64> = got
            .iter()
            .map(|v| (s(v, "type"), v["fingerprint"].as_u64().unwrap()))
            .collect();
        let ours: BTreeMap<String, u64> = ALL_TYPES
            .iter()
            .map(|t| (t.lcm_name.to_string(), t.fingerprint))
            .collect();
        assert_eq!(ours.len(), 20, "expected 20 generated types");
        for (name, fp) in &ours {
            assert_eq!(
                official.get(name),
                Some(fp),
                "{lcmgen}: fingerprint of {name}: ours {fp:#018x}, official {:?}",
                official.get(name).map(|f| format!("{f:#018x}"))
            );
        }
        assert_eq!(official.len(), ours.len(), "{lcmgen}: type sets differ");
        eprintln!("{lcmgen}: {} fingerprints equal", ours.len());
    }
}

#[test]
fn codec_python_encodes_rust_decodes() {
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let got = run_peer(peer_command(py, types, &["gen", "11", "25"]), "");
    assert_eq!(got.len(), 25 * ALL_TYPES.len());
    for v in &got {
        let name = s(v, "type");
        let bytes = unhex(&s(v, "hex"));
        let t = types::by_name(&name).unwrap_or_else(|| panic!("no Rust type {name}"));
        let re = (t.reencode)(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(
            re, bytes,
            "{name}: Rust re-encoding differs from Python's bytes"
        );
        // Every other type rejects it by fingerprint.
        for other in ALL_TYPES.iter().filter(|o| o.lcm_name != name) {
            assert!((other.reencode)(&bytes).is_err());
        }
    }
}

#[test]
fn codec_rust_encodes_python_decodes() {
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let mut rng = SampleRng::new(99);
    let mut input = String::new();
    let mut sent = Vec::new();
    for t in ALL_TYPES {
        for _ in 0..25 {
            let bytes = (t.sample_encoded)(&mut rng);
            input.push_str(&format!(
                "{{\"type\": \"{}\", \"hex\": \"{}\"}}\n",
                t.lcm_name,
                hex(&bytes)
            ));
            sent.push(t.lcm_name);
        }
    }
    let got = run_peer(peer_command(py, types, &["check"]), &input);
    assert_eq!(got.len(), sent.len());
    for (v, name) in got.iter().zip(sent) {
        assert_eq!(s(v, "type"), name);
        assert!(
            v["ok"].as_bool().unwrap(),
            "{name}: Python failed to decode: {}",
            v["error"]
        );
        assert!(
            v["same"].as_bool().unwrap(),
            "{name}: Python re-encoding differs"
        );
    }
}

/// Python → Rust over udpm; `big` adds one fragmented message.
fn python_to_rust(per_type: usize, big: usize) {
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let url = udpm_url(unique_port());
    if multicast_ok(&url).is_none() {
        return;
    }
    let mut lcm = Lcm::new(&url).unwrap();
    let sub = lcm.subscribe("PY_TX_.*").unwrap();
    let big_s = big.to_string();
    let per = per_type.to_string();
    let peer = Peer::spawn(peer_command(
        py,
        types,
        &["publish", &url, "PY_TX_", "5", &per, &big_s, "0.1", "20"],
    ));
    let expected: HashMap<String, (String, Vec<u8>)> = peer
        .until("PUBLISHING", Duration::from_secs(20))
        .iter()
        .map(|v| (s(v, "channel"), (s(v, "type"), unhex(&s(v, "hex")))))
        .collect();
    assert_eq!(
        expected.len(),
        per_type * ALL_TYPES.len() + usize::from(big > 0)
    );
    let mut seen = HashSet::new();
    let end = Instant::now() + Duration::from_secs(15);
    while seen.len() < expected.len() && Instant::now() < end {
        let Some(msg) = lcm.recv_timeout(Duration::from_millis(100)).unwrap() else {
            continue;
        };
        assert!(msg.matches(sub));
        let (name, bytes) = expected
            .get(&msg.channel)
            .unwrap_or_else(|| panic!("unexpected channel {}", msg.channel));
        assert_eq!(
            &msg.data, bytes,
            "{}: payload differs from what Python sent",
            msg.channel
        );
        let t = types::by_fingerprint(msg.fingerprint().unwrap()).unwrap();
        assert_eq!(t.lcm_name, name);
        assert_eq!(&(t.reencode)(&msg.data).unwrap(), bytes);
        seen.insert(msg.channel.clone());
    }
    let st = lcm.stats();
    assert_eq!(
        seen.len(),
        expected.len(),
        "received {} of {} messages; stats {st:?}; missing {:?}",
        seen.len(),
        expected.len(),
        expected
            .keys()
            .filter(|k| !seen.contains(*k))
            .collect::<Vec<_>>()
    );
    assert_eq!(
        (st.dropped_malformed, st.dropped_fingerprint),
        (0, 0),
        "{st:?}"
    );
    if big > 0 {
        assert!(st.fragments >= 3, "expected fragments: {st:?}");
        let m = &expected["PY_TX_BIG"].1;
        let d = AllTypes::decode(m).unwrap();
        assert_eq!(
            d,
            big_all_types(big),
            "fragmented message decoded to other values"
        );
    }
    eprintln!("python -> rust over {url}: {} messages, {st:?}", seen.len());
}

/// Rust → Python over udpm; `big` adds one fragmented message.
fn rust_to_python(per_type: usize, big: usize) {
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let url = udpm_url(unique_port());
    if multicast_ok(&url).is_none() {
        return;
    }
    let msgs = rust_messages("RUST_TX_", per_type, big);
    let n = msgs.len().to_string();
    let peer = Peer::spawn(peer_command(
        py,
        types,
        &["subscribe", &url, "RUST_TX_.*", &n, "20"],
    ));
    peer.until("READY", Duration::from_secs(20));
    let mut lcm = Lcm::new(&url).unwrap();
    let mut got: HashMap<String, Value> = HashMap::new();
    let end = Instant::now() + Duration::from_secs(15);
    'outer: while Instant::now() < end {
        for (c, d) in &msgs {
            lcm.publish(c, d).unwrap();
        }
        let round = Instant::now() + Duration::from_millis(150);
        while Instant::now() < round {
            match peer.line(Duration::from_millis(20)) {
                Some(l) if l.starts_with('{') => {
                    let v: Value = serde_json::from_str(&l).unwrap();
                    got.insert(s(&v, "channel"), v);
                    if got.len() == msgs.len() {
                        break 'outer;
                    }
                }
                _ => {}
            }
        }
    }
    assert_eq!(
        got.len(),
        msgs.len(),
        "Python received {} of {}; stderr: {}",
        got.len(),
        msgs.len(),
        peer.stderr()
    );
    for (c, d) in &msgs {
        let v = &got[c];
        assert_eq!(unhex(&s(v, "hex")), *d, "{c}: Python received other bytes");
        assert!(
            v["error"].is_null(),
            "{c}: Python could not decode: {}",
            v["error"]
        );
        assert!(
            v["same"].as_bool().unwrap(),
            "{c}: Python re-encoding differs"
        );
    }
    eprintln!(
        "rust -> python over {url}: {} messages, {:?}",
        msgs.len(),
        lcm.stats()
    );
}

#[test]
fn udpm_python_to_rust() {
    python_to_rust(2, 0);
}

#[test]
fn udpm_rust_to_python() {
    rust_to_python(2, 0);
}

#[test]
fn fragmented_python_to_rust() {
    python_to_rust(0, 300_000);
}

#[test]
fn fragmented_rust_to_python() {
    rust_to_python(0, 300_000);
}

#[test]
fn known_values_cross_both_ways() {
    // Field-level check (byte equality alone would not catch two fields of
    // one type swapped consistently on both sides).
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let script = r#"
import sys, json, umbrella
d = umbrella.dispatch_t.decode(bytes.fromhex(sys.stdin.read().strip()))
print(json.dumps({"utime": d.utime, "robot": d.robot, "plan_id": d.plan_id, "seq": d.seq,
  "kind": d.kind, "target": d.target, "action": d.action, "goal": list(d.goal),
  "group": d.group, "subtask_id": d.subtask_id, "wait": umbrella.dispatch_t.KIND_WAIT_FOR_GROUP}))
e = umbrella.plan_summary_t()
e.utime = 5; e.plan_id = 6; e.eta = 12.5; e.search_time = 0.25
e.num_robots = 2; e.robots = ["a", "b"]; e.steps_per_robot = [1, 0]
st = umbrella.plan_step_t(); st.subtask_id = 9; st.kind = 2; st.target = "t"; st.action = "x"; st.start = 1.0; st.end = 2.0
e.num_steps = 1; e.steps = [st]
print(e.encode().hex())
"#;
    let mut cmd = Command::new(py);
    cmd.args(["-c", script]).env("PYTHONPATH", types);
    let out = {
        use std::io::Write;
        let mut child = cmd
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(hex(&known_dispatch().encode()).as_bytes())
            .unwrap();
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success());
        String::from_utf8(o.stdout).unwrap()
    };
    let mut lines = out.lines();
    let v: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    let d = known_dispatch();
    assert_eq!(v["utime"].as_i64(), Some(d.utime));
    assert_eq!(s(&v, "robot"), d.robot);
    assert_eq!(v["plan_id"].as_i64(), Some(d.plan_id));
    assert_eq!(v["seq"].as_i64(), Some(d.seq as i64));
    assert_eq!(v["kind"].as_i64(), Some(d.kind as i64));
    assert_eq!(
        v["wait"].as_i64(),
        Some(Dispatch::KIND_WAIT_FOR_GROUP as i64)
    );
    assert_eq!(s(&v, "target"), d.target);
    assert_eq!(s(&v, "action"), d.action);
    let goal: Vec<f64> = v["goal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(goal, d.goal);
    assert_eq!(v["group"], serde_json::json!(["uav_2", "ugv_1"]));
    assert_eq!(v["subtask_id"].as_i64(), Some(7));
    let p = PlanSummary::decode(&unhex(lines.next().unwrap().trim())).unwrap();
    assert_eq!(
        p,
        PlanSummary {
            utime: 5,
            plan_id: 6,
            eta: 12.5,
            search_time: 0.25,
            num_robots: 2,
            robots: vec!["a".into(), "b".into()],
            steps_per_robot: vec![1, 0],
            num_steps: 1,
            steps: vec![PlanStep {
                subtask_id: 9,
                kind: 2,
                target: "t".into(),
                action: "x".into(),
                start: 1.0,
                end: 2.0
            }],
        }
    );
}

fn logger_binary() -> Option<String> {
    for cand in ["/usr/bin/lcm-logger", "lcm-logger"] {
        if Command::new(cand)
            .arg("-h")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok()
        {
            return Some(cand.to_string());
        }
    }
    test_support::require_peer(None, "official lcm-logger", INSTALL_LCM_LOGGER)
}

/// Read a log that may still be growing: complete events, and whether the
/// only problem was a truncated tail.
fn read_live(path: &std::path::Path) -> Vec<lcm_bridge::LogEvent> {
    let mut v = Vec::new();
    let Ok(r) = LogReader::open(path) else {
        return v;
    };
    for item in r {
        match item {
            Ok(e) => v.push(e),
            Err(LogError::Truncated { .. }) => break,
            Err(e) => panic!("{}: {e}", path.display()),
        }
    }
    v
}

#[test]
fn official_logger_log_reads_with_our_reader() {
    let (Some(py), Some(types), Some(logger)) = (python(), python_types(), logger_binary()) else {
        return;
    };
    let url = udpm_url(unique_port());
    if multicast_ok(&url).is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("official.lcmlog");
    let mut log_cmd = Command::new(&logger);
    log_cmd
        .arg(format!("--lcm-url={url}"))
        .arg("--flush-interval=20")
        .arg("-f")
        .arg("-q")
        .arg(&path);
    let mut logger_peer = Peer::spawn(log_cmd);
    let publisher = Peer::spawn(peer_command(
        py,
        types,
        &["publish", &url, "LOG_", "3", "1", "100000", "0.05", "20"],
    ));
    let expected: HashMap<String, Vec<u8>> = publisher
        .until("PUBLISHING", Duration::from_secs(20))
        .iter()
        .map(|v| (s(v, "channel"), unhex(&s(v, "hex"))))
        .collect();
    let end = Instant::now() + Duration::from_secs(15);
    loop {
        let events = read_live(&path);
        let found: HashSet<&str> = events.iter().map(|e| e.channel.as_str()).collect();
        if expected.keys().all(|k| found.contains(k.as_str())) {
            break;
        }
        assert!(
            Instant::now() < end,
            "lcm-logger logged {} events, not every channel",
            events.len()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(publisher);
    // Stop the logger the way a user does (SIGINT), so it closes the file.
    let pid = logger_peer.child.id().to_string();
    let _ = Command::new("kill").args(["-INT", &pid]).status();
    let stop = Instant::now() + Duration::from_secs(5);
    while logger_peer.child.try_wait().unwrap().is_none() && Instant::now() < stop {
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = logger_peer.child.kill();
    let _ = logger_peer.child.wait();

    let events: Vec<_> = LogReader::open(&path)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap_or_else(|e| panic!("reading lcm-logger's log: {e}"));
    assert!(events.len() >= expected.len());
    let mut last_utime = i64::MIN;
    for (i, e) in events.iter().enumerate() {
        assert_eq!(
            e.event_number, i as u64,
            "event numbers are consecutive from 0"
        );
        assert!(e.utime >= last_utime, "timestamps do not go back");
        last_utime = e.utime;
        let want = expected
            .get(&e.channel)
            .unwrap_or_else(|| panic!("unexpected channel {}", e.channel));
        assert_eq!(&e.data, want, "{}: logged data differs", e.channel);
        let t = types::by_fingerprint(lcm_bridge::codec::fingerprint_of(&e.data).unwrap()).unwrap();
        assert_eq!(&(t.reencode)(&e.data).unwrap(), want);
    }
    let big = events.iter().find(|e| e.channel == "LOG_BIG").unwrap();
    assert_eq!(AllTypes::decode(&big.data).unwrap(), big_all_types(100_000));
    eprintln!(
        "lcm-logger ({logger}) wrote {} events, all read",
        events.len()
    );
}

#[test]
fn our_log_reads_with_python_eventlog() {
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ours.lcmlog");
    let mut msgs = rust_messages("OURS_", 2, 200_000);
    msgs.push(("RAW_EMPTY".into(), Vec::new()));
    msgs.push(("RAW_BYTES".into(), b"not an lcm type".to_vec()));
    let mut w = LogWriter::create(&path).unwrap();
    for (i, (c, d)) in msgs.iter().enumerate() {
        assert_eq!(
            w.write_event(1_000_000 + 10 * i as i64, c, d).unwrap(),
            i as u64
        );
    }
    w.flush().unwrap();
    drop(w);
    // readlog takes the path before the package list.
    let mut cmd = Command::new(py);
    cmd.arg(peer_script())
        .arg("readlog")
        .arg(&path)
        .args(PACKAGES)
        .env("PYTHONPATH", types);
    let got = run_peer(cmd, "");
    assert_eq!(got.len(), msgs.len());
    for (i, (v, (c, d))) in got.iter().zip(&msgs).enumerate() {
        assert_eq!(v["eventnum"].as_u64(), Some(i as u64));
        assert_eq!(v["timestamp"].as_i64(), Some(1_000_000 + 10 * i as i64));
        assert_eq!(&s(v, "channel"), c);
        assert_eq!(&unhex(&s(v, "hex")), d);
        if !c.starts_with("RAW_") {
            assert!(v["same"].as_bool().unwrap(), "{c}: {}", v["error"]);
        }
    }
    // And our reader agrees with what we wrote.
    let back: Vec<_> = LogReader::open(&path)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(back.len(), msgs.len());
}

#[test]
fn mocap_frame_from_python_decodes_to_fields() {
    // Drake's optitrack_frame_t, built by the official Python coder.
    let (Some(py), Some(types)) = (python(), python_types()) else {
        return;
    };
    let script = r#"
import optitrack
f = optitrack.optitrack_frame_t()
f.utime = 123; f.frame = 9
b = optitrack.optitrack_rigid_body_t()
b.id = 4; b.xyz = [1.0, 2.0, 3.0]; b.quat = [0.0, 0.0, 0.0, 1.0]
b.num_markers = 1; b.marker_xyz = [[0.5, 0.25, 0.125]]; b.marker_ids = [11]; b.marker_sizes = [0.01]
b.mean_error = 0.002; b.params = 1
f.num_rigid_bodies = 1; f.rigid_bodies = [b]
f.latency = 0.004; f.timestamp = 77.5
print(f.encode().hex())
"#;
    let o = Command::new(py)
        .args(["-c", script])
        .env("PYTHONPATH", types)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let f = OptitrackFrame::decode(&unhex(String::from_utf8(o.stdout).unwrap().trim())).unwrap();
    assert_eq!((f.utime, f.frame, f.num_rigid_bodies), (123, 9, 1));
    let b: &OptitrackRigidBody = &f.rigid_bodies[0];
    assert_eq!(
        (b.id, b.xyz, b.quat),
        (4, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])
    );
    assert_eq!(
        (b.marker_xyz.clone(), b.marker_ids.clone()),
        (vec![[0.5, 0.25, 0.125]], vec![11])
    );
    assert_eq!((b.mean_error, b.params), (0.002f32, 1));
    assert_eq!((f.latency, f.timestamp), (0.004f32, 77.5));
}
