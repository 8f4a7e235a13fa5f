//! End to end over real ROS 1 (Debian ros-core): `umbrella bridge ros1` joins a graph run by
//! Debian's rosmaster and plays the `lab` scene against a rospy world (tests/py/ros1_world.py)
//! that publishes mocap poses (vrpn PoseStamped and an Odometry), flies the robots toward the
//! goals it receives and calls the task services; `rostopic echo` decodes a dispatch topic.
//! A second test starts the bridge before the master, restarts the master, and feeds it
//! misbehaving publishers (wrong md5sum, an absurd frame length).
//!
//! The bridge runs on the mocap clock, lock-stepped with the world, so the ~100 s mission takes
//! seconds. Missing peers fail under `CI` and are skipped otherwise.

#[path = "../ros1_bridge/tests/common/mod.rs"]
mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::graph::{
    LAB_MAP, Proc, ROSMASTER, ROSPY, free_port, lab_world_config, lookup_node, master_uri,
    repo_root, ros_env, rosmaster_on, rospy_world, services, subscribers, world_script,
};
use ros1_bridge::node::call;
use ros1_bridge::node::xmlrpc::Value;
use serde_json::{Value as Json, json};

fn peers_present() -> bool {
    let ok = |c: &mut Command| {
        c.stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    for tool in ["rosmaster", "rostopic", "rosbag"] {
        if !Path::new("/usr/bin").join(tool).exists() {
            test_support::missing_peer(
                &format!("Debian {tool}"),
                "apt-get install ros-core python3-rosbag",
            );
            return false;
        }
    }
    if !ok(Command::new(ROSPY).args([
        "-c",
        "import rospy, rostopic, genpy, geometry_msgs.msg, nav_msgs.msg, \
         diagnostic_msgs.msg, visualization_msgs.msg",
    ])) {
        test_support::missing_peer(
            "rospy/rostopic/genpy and geometry, nav, diagnostic, visualization msgs for \
             /usr/bin/python3",
            "bash scripts/install-test-deps.sh",
        );
        return false;
    }
    true
}

#[test]
fn lab_over_ros1_with_rospy_world_services_and_rostopic() {
    if !peers_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("ros_home");
    std::fs::create_dir_all(&home).unwrap();
    let port = free_port();
    let _master = rosmaster_on(ROSMASTER, port, &home);
    let uri = master_uri(port);
    // A private parameter the CLI does not override.
    call(
        &uri,
        "setParam",
        &[
            "/test".into(),
            "/umbrella/stale_after".into(),
            Value::Double(2.0),
        ],
        Duration::from_secs(2),
    )
    .unwrap();

    let gen_dir = dir.path().join("py");
    let msg_dir = repo_root().join("ros1_bridge/msg/umbrella_msgs");
    let st = Command::new(ROSPY)
        .arg(world_script())
        .arg("--gen")
        .arg(&msg_dir)
        .arg(&gen_dir)
        .status()
        .unwrap();
    assert!(st.success(), "genpy could not generate umbrella_msgs");

    let map = dir.path().join("map.toml");
    std::fs::write(&map, LAB_MAP).unwrap();
    let out = dir.path().join("out");
    let mut bridge = Proc::spawn({
        let mut c = Command::new(env!("CARGO_BIN_EXE_umbrella"));
        c.args(["bridge", "ros1", "--scene", "lab", "--clock", "mocap"])
            .args(["--master", &uri, "--map"])
            .arg(&map)
            .args([
                "--iterations",
                "30",
                "--budget",
                "30",
                "--idle-timeout",
                "60",
            ])
            .args(["--max-time", "400", "--json", "--out"])
            .arg(&out)
            // The live view on a free port (its protocol is tested in record_cli).
            .args(["--foxglove", ":0"]);
        ros_env(&mut c, &home, port);
        c
    });

    let config = lab_world_config(
        &dir.path().join("py_world"),
        "/umbrella",
        json!({
            "t0": 1_700_000_000.0,
            "calls": [
                {"at": 5.0, "service": "submit_task", "formula": "F (scout_s2 & F scout_s1)", "priority": 2},
                {"at": 5.0, "service": "submit_task", "formula": "F (scout_s1 & ", "priority": 0},
                {"at": 6.0, "service": "list_tasks"},
                {"at": 6.0, "service": "cancel_task", "task_id": 99},
            ],
            "topic_msgs": [
                {"at": 8.0, "topic": "/umbrella/task_release", "data": "F scout_s3"},
                {"at": 30.0, "topic": "/umbrella/robot_failure", "data": "Ut2"},
            ],
            "pose_subscribers": 2,
            "first_wait": 60.0,
            "step_wait": 1.0,
            "retries": 1,
            "max_steps": 1000,
        }),
    );
    // Debian's rosbag record captures our topics.
    let bag = dir.path().join("run.bag");
    let mut recorder = Proc::spawn({
        let mut c = Command::new("/usr/bin/rosbag");
        std::os::unix::process::CommandExt::process_group(&mut c, 0);
        c.args(["record", "-O"]).arg(&bag).args([
            "/Ut1/umbrella/dispatch",
            "/Ut1/move_base_simple/goal",
            "/umbrella/plan",
            "/diagnostics",
            "/vrpn_client_node/Ut1/pose",
            "/vrpn_client_node/Ut2/pose",
            "/vrpn_client_node/Ui1/pose",
            "/vrpn_client_node/Ui2/pose",
            "/vrpn_client_node/ugv_a1/pose",
            "/a2_ugv/odom",
        ]);
        ros_env(&mut c, &home, port);
        c
    });
    let end = Instant::now() + Duration::from_secs(20);
    while !subscribers(port, "/Ut1/umbrella/dispatch")
        .iter()
        .any(|n| n.starts_with("/record"))
    {
        assert!(
            Instant::now() < end,
            "rosbag record did not subscribe: {}",
            recorder.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut world = rospy_world(&home, port, &config);
    // rostopic (rospy) decodes our dispatches with the genpy-generated umbrella_msgs.
    let mut echo = Proc::spawn({
        let mut c = Command::new("/usr/bin/rostopic");
        c.args(["echo", "-n", "1", "/Ut1/umbrella/dispatch"])
            .env("PYTHONPATH", &gen_dir);
        ros_env(&mut c, &home, port);
        c
    });

    let started = Instant::now();
    let status = bridge.wait(Duration::from_secs(300), "umbrella bridge ros1");
    let stdout = bridge.drain(Duration::from_secs(2));
    assert!(status.success(), "bridge failed: {}", bridge.stderr());
    let summary: Json = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("bridge JSON: {e}: {stdout}\nstderr: {}", bridge.stderr()));
    let elapsed = started.elapsed();
    let lines: Vec<Json> = world
        .until("DONE", Duration::from_secs(30))
        .iter()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    echo.wait(Duration::from_secs(20), "rostopic echo");
    let echoed = echo.drain(Duration::from_secs(2));
    // `rosbag record` is a wrapper around the recorder: interrupt its whole process group,
    // then wait for the recorder to close the bag (it renames run.bag.active).
    let _ = Command::new("kill")
        .args(["-INT", "--", &format!("-{}", recorder.id())])
        .status();
    recorder.wait(Duration::from_secs(20), "rosbag record");
    let end = Instant::now() + Duration::from_secs(20);
    while !bag.exists() {
        assert!(
            Instant::now() < end,
            "rosbag record left no {}",
            bag.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let stderr = bridge.stderr();
    if std::env::var_os("ROS1_E2E_VERBOSE").is_some() {
        eprintln!("bridge stderr:\n{stderr}");
    }

    // Settings: the private parameter was read (stale_after 2), CLI flags applied.
    assert!(stderr.contains("stale after 2 s"), "{stderr}");
    assert!(stderr.contains("live view: ws://127.0.0.1:"), "{stderr}");

    // Every task done, the submitted one included; the trace is accepted.
    assert_eq!(summary["trace_accepted"], true, "{summary:#}");
    assert_eq!(summary["subtasks_completed"], summary["subtasks_total"]);
    let tasks = summary["tasks"].as_array().unwrap();
    let task = |name: &str| {
        tasks
            .iter()
            .find(|t| t["name"] == name)
            .unwrap_or_else(|| panic!("no task {name}: {summary:#}"))
            .clone()
    };
    for t in ["s-s1", "s-s2", "ti-a1", "ti-a2", "s-s3"] {
        assert_eq!(task(t)["state"], "completed", "{t}: {summary:#}");
    }
    let of = |ev: &str| -> Vec<&Json> { lines.iter().filter(|l| l["ev"] == ev).collect() };
    let calls = of("call");
    assert_eq!(calls.len(), 4, "{calls:?}");
    let submitted = calls[0];
    assert_eq!(submitted["accepted"], true, "{submitted}");
    let id = submitted["task_id"].as_u64().unwrap();
    let name = format!("ros-{id}");
    assert_eq!(task(&name)["state"], "completed", "{summary:#}");
    assert!(
        summary["executed"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["task"] == name.as_str()),
        "the submitted task was executed"
    );
    let bad = calls[1];
    assert_eq!(bad["accepted"], false, "{bad}");
    let err = bad["error"].as_str().unwrap();
    assert!(err.contains("column"), "parse error with its column: {err}");
    assert_eq!(task(&format!("ros-{}", id + 1))["state"], "rejected");
    // A task released on ~task_release (after the two submissions: id + 2) and a robot
    // failure on ~robot_failure.
    assert_eq!(
        task(&format!("ros-{}", id + 2))["state"],
        "completed",
        "{summary:#}"
    );
    assert!(
        summary["failures"].to_string().contains("Ut2"),
        "{}",
        summary["failures"]
    );
    let listed = calls[2];
    let states = listed["states"].as_array().unwrap();
    assert!(listed["task_ids"].as_array().unwrap().contains(&json!(id)));
    assert!(
        states.iter().all(|s| s.is_string()) && states.len() >= 5,
        "{listed}"
    );
    assert_eq!(calls[3]["cancelled"], false);
    assert!(
        calls[3]["error"]
            .as_str()
            .unwrap()
            .contains("no task with id 99")
    );

    // The world received every dispatch and goal the bridge sent, and decoded them.
    let ws = of("summary")[0];
    let link = &summary["link"];
    assert_eq!(ws["dispatches"], link["dispatches"], "{ws} vs {link}");
    assert_eq!(ws["goals"], link["goals"], "{ws} vs {link}");
    let dispatches = of("dispatch");
    assert!(dispatches.iter().all(|d| d["topic"]
        == format!("/{}/umbrella/dispatch", d["robot"].as_str().unwrap()).as_str()
        && d["frame"] == "world"));
    assert!(
        dispatches
            .iter()
            .any(|d| d["kind"] == 1 && d["action"] == "intercept"),
        "an intercept was dispatched"
    );
    assert!(ws["plans"].as_u64().unwrap() >= 1, "{ws}");
    assert!(ws["markers"].as_u64().unwrap() >= 1, "{ws}");
    let ns = ws["marker_ns"].as_array().unwrap();
    for want in ["targets", "predictions", "cp_regions"] {
        assert!(ns.contains(&json!(want)), "markers {ns:?}");
    }
    let status = &ws["last_status"];
    assert!(
        status["values"]["backend"]
            .as_str()
            .unwrap()
            .starts_with("cpu")
    );
    assert!(
        status["values"]["heartbeat"]
            .as_str()
            .unwrap()
            .parse::<u64>()
            .unwrap()
            > 10
    );
    assert_eq!(status["bodies"].as_array().unwrap().len(), 6, "{status}");
    let events = of("event");
    assert!(
        events.iter().any(|e| e["kind"] == 3 && e["task_id"] == id),
        "completed event"
    );
    assert_eq!(summary["link"]["decode_errors"], 0);
    assert_eq!(summary["node"]["md5_mismatches"], 0);

    // rostopic decoded a dispatch.
    assert!(
        echoed.contains("robot: \"Ut1\"")
            && echoed.contains("plan_id:")
            && echoed.contains("goal:"),
        "rostopic echo: {echoed}"
    );
    // The recorded bag holds our messages, which decode with our types.
    let reader = ros1_bridge::BagReader::open(&bag).unwrap();
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    for m in reader.messages() {
        let m = m.unwrap();
        match m.topic() {
            "/Ut1/umbrella/dispatch" => {
                let d: ros1_bridge::msgs::umbrella_msgs::Dispatch = m.decode().unwrap();
                assert_eq!(d.robot, "Ut1");
            }
            "/umbrella/plan" => {
                let p: ros1_bridge::msgs::umbrella_msgs::PlanSummary = m.decode().unwrap();
                // Scored with the scene's CVaR level and sample count; the mean of the sampled
                // average makespans is at most their upper-tail CVaR.
                let lab = planner::scene::Scenario::load("lab").unwrap();
                assert_eq!(p.alpha, lab.params.alpha);
                assert_eq!(p.samples, lab.params.samples);
                assert!(
                    p.mean_makespan.is_finite() && p.mean_makespan <= p.cvar_makespan + 1e-6,
                    "mean {} vs CVaR {}",
                    p.mean_makespan,
                    p.cvar_makespan
                );
            }
            "/diagnostics" => {
                let _: ros1_bridge::msgs::diagnostic_msgs::DiagnosticArray = m.decode().unwrap();
            }
            _ => {}
        }
        *counts.entry(m.topic().to_string()).or_default() += 1;
    }
    for t in [
        "/Ut1/umbrella/dispatch",
        "/Ut1/move_base_simple/goal",
        "/diagnostics",
        "/umbrella/plan",
    ] {
        assert!(
            counts.get(t).is_some_and(|&n| n > 0),
            "rosbag record missed {t}: {counts:?}"
        );
    }
    // The recorded bag replays through `umbrella replay` (mocap clock, the same map).
    let o = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .arg("replay")
        .arg(&bag)
        .args(["--scene", "lab", "--iterations", "30", "--json", "--map"])
        .arg(&map)
        .arg("--out")
        .arg(dir.path().join("replay"))
        .output()
        .unwrap();
    let replay_err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "umbrella replay of the rosbag: {replay_err}"
    );
    let replayed: Json = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(replayed["trace_accepted"], true, "{replayed:#}");
    for t in ["s-s1", "s-s2", "ti-a1", "ti-a2", "s-s3"] {
        assert!(
            replayed["completion_times"][t].is_number(),
            "{t}: {replayed:#}"
        );
    }
    // The bridge's own run.mcap replays with the same decisions (observations, submitted and
    // released tasks and the robot failure come from the recording).
    let o = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .arg("replay")
        .arg(out.join("run.mcap"))
        .arg("--out")
        .arg(dir.path().join("mcap-replay"))
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "umbrella replay of the bridge's run.mcap: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let from_mcap: Json = serde_json::from_slice(
        &std::fs::read(dir.path().join("mcap-replay/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(from_mcap["executed"], summary["executed"]);

    eprintln!(
        "lab over ROS 1: mission {:.1} s in {} lock-step steps ({:.1} s wall), {} dispatches and \
         {} goals decoded by rospy, submitted task {name} completed; rosbag record: {counts:?}",
        summary["end_time"].as_f64().unwrap(),
        ws["steps"],
        elapsed.as_secs_f64(),
        ws["dispatches"],
        ws["goals"],
    );
}

#[test]
fn waits_for_the_master_reregisters_after_a_restart_and_drops_bad_publishers() {
    if !peers_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("ros_home");
    std::fs::create_dir_all(&home).unwrap();
    let port = free_port();
    let out = dir.path().join("out");
    let map = dir.path().join("map.toml");
    std::fs::write(
        &map,
        "[[robot]]\nname = \"Ut1\"\ngoal_topic = \"/Ut1/mavros/setpoint_position/local\"\n\
         stream = true\n",
    )
    .unwrap();
    // The bridge starts first: no master yet.
    let mut bridge = Proc::spawn({
        let mut c = Command::new(env!("CARGO_BIN_EXE_umbrella"));
        c.args([
            "bridge",
            "ros1",
            "--scene",
            "lab",
            "--master",
            &master_uri(port),
        ])
        .arg("--map")
        .arg(&map)
        .args(["--iterations", "5", "--max-time", "60", "--json", "--out"])
        .arg(&out);
        ros_env(&mut c, &home, port);
        c
    });
    let end = Instant::now() + Duration::from_secs(20);
    while !bridge.stderr().contains("not reachable") {
        assert!(
            Instant::now() < end,
            "no retry message: {}",
            bridge.stderr()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let wait_service = |what: &str| {
        let end = Instant::now() + Duration::from_secs(20);
        while !services(port).contains(&"/umbrella/submit_task".to_string()) {
            assert!(Instant::now() < end, "{what}: {}", bridge.stderr());
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let master = rosmaster_on(ROSMASTER, port, &home);
    wait_service("registered once the master is up");
    assert!(bridge.stderr().contains("is up"), "{}", bridge.stderr());

    // Restart the master: the bridge registers everything again. Dropping the master kills it
    // and waits for it, so its port is free.
    drop(master);
    let _master = rosmaster_on(ROSMASTER, port, &home);
    wait_service("registered again after the master restarted");
    let end = Instant::now() + Duration::from_secs(10);
    while !bridge.stderr().contains("registered") {
        assert!(Instant::now() < end, "{}", bridge.stderr());
        std::thread::sleep(Duration::from_millis(100));
    }

    // MAVROS-style streaming: Ut1's goal is re-sent at 10 Hz (its dispatch period is 1 s), and
    // rostopic finds the publisher through the restarted master.
    let mut echo = Proc::spawn({
        let mut c = Command::new("/usr/bin/rostopic");
        c.args(["echo", "-n", "6", "/Ut1/mavros/setpoint_position/local"]);
        ros_env(&mut c, &home, port);
        c
    });
    let t0 = Instant::now();
    let st = echo.wait(
        Duration::from_secs(20),
        "rostopic echo of the streamed goal",
    );
    let echoed = echo.drain(Duration::from_secs(2));
    assert!(st.success(), "{echoed} {}", echo.stderr());
    assert_eq!(echoed.matches("frame_id: \"world\"").count(), 6, "{echoed}");
    // Their stamps span well under the 5 s six unstreamed goals would need.
    let field = |name: &str| -> Vec<f64> {
        echoed
            .lines()
            .filter_map(|l| l.trim().strip_prefix(name)?.trim().parse().ok())
            .collect()
    };
    let stamps: Vec<f64> = field("secs:")
        .iter()
        .zip(field("nsecs:"))
        .map(|(s, n)| s + n * 1e-9)
        .collect();
    assert_eq!(stamps.len(), 6, "{echoed}");
    let span = stamps[5] - stamps[0];
    assert!(
        span > 0.0 && span < 2.5,
        "streamed goal stamps span {span} s"
    );
    eprintln!(
        "6 streamed goals echoed in {:.1} s (stamps span {span:.2} s)",
        t0.elapsed().as_secs_f64()
    );

    // Publishers with a wrong md5sum and a malformed frame are dropped with a clear line.
    let mut bad = Proc::spawn({
        let mut c = Command::new(ROSPY);
        c.arg(repo_root().join("tests/py/ros1_bad_publisher.py"))
            .arg(master_uri(port))
            .arg("/vrpn_client_node/Ut1/pose")
            .arg("/vrpn_client_node/a1/pose");
        c
    });
    bad.until("READY", Duration::from_secs(20));
    let end = Instant::now() + Duration::from_secs(20);
    loop {
        let e = bridge.stderr();
        if e.contains("md5 00000000000000000000000000000000") && e.contains("message frame of") {
            break;
        }
        assert!(Instant::now() < end, "no drop messages: {e}");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        bridge.try_wait().is_none(),
        "the bridge survived: {}",
        bridge.stderr()
    );
    let e = bridge.stderr();
    assert!(!e.contains("panicked"), "{e}");
}

/// Whether process `pid` is gone (or a zombie nobody reaped).
fn process_gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(s) => s
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
    }
}

/// Kills process `pid` on drop (roslaunch starts its nodes in their own session, so killing
/// roslaunch alone would leave the bridge behind when a check fails).
struct KillOnDrop(Option<u32>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(pid) = self.0 {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .stderr(Stdio::null())
                .status();
        }
    }
}

#[test]
fn roslaunch_starts_runs_and_stops_the_bridge() {
    if !peers_present() {
        return;
    }
    let roslaunch = Path::new("/usr/bin/roslaunch");
    if !roslaunch.exists() {
        test_support::missing_peer("Debian roslaunch", "apt-get install python3-roslaunch");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("ros_home");
    std::fs::create_dir_all(&home).unwrap();
    let port = free_port();
    let _master = rosmaster_on(ROSMASTER, port, &home);
    let map = dir.path().join("map.toml");
    std::fs::write(&map, LAB_MAP).unwrap();
    let out = dir.path().join("out");
    // Options from rosparam: the wrapper turns each into its flag (`~stale_after` the bridge
    // would also read itself; `~foxglove`, `~keep_running` and `~out` only the wrapper).
    let config = dir.path().join("umbrella.yaml");
    std::fs::write(
        &config,
        format!(
            "clock: mocap\niterations: 30\nbudget: 30.0\nidle_timeout: 60.0\nstale_after: 2.0\n\
             keep_running: true\nfoxglove: \":0\"\njson: false\nout: {}\n",
            out.display()
        ),
    )
    .unwrap();
    let node = "/lab_planner";

    // The wrapper's errors name what is wrong and exit 2: no binary, a parameter that is no
    // flag (a namespace).
    let wrapper = repo_root().join("ros1_bridge/msg/umbrella_msgs/scripts/umbrella_bridge");
    call(
        &master_uri(port),
        "setParam",
        &["/test".into(), "/bad/sub/a".into(), Value::Int(1)],
        Duration::from_secs(2),
    )
    .unwrap();
    for (bin, want) in [
        ("/nonexistent/umbrella", "'/nonexistent/umbrella'"),
        (
            env!("CARGO_BIN_EXE_umbrella"),
            "parameter /bad/sub is a dict",
        ),
    ] {
        let args = [format!("--bin={bin}"), "__name:=bad".into()];
        let mut c = Command::new(ROSPY);
        c.arg(&wrapper).args(&args);
        ros_env(&mut c, &home, port);
        let o = c.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.starts_with("umbrella_bridge: ") && err.contains(want),
            "{err}"
        );
    }

    let launched = Instant::now();
    let mut launch = Proc::spawn({
        let mut c = Command::new(roslaunch);
        c.args([
            "umbrella_msgs",
            "bridge.launch",
            "scene:=lab",
            "node:=lab_planner",
        ])
        .arg(format!("map:={}", map.display()))
        .arg(format!("config:={}", config.display()))
        .arg(format!("bin:={}", env!("CARGO_BIN_EXE_umbrella")))
        .env("ROS_PACKAGE_PATH", repo_root().join("ros1_bridge/msg"));
        ros_env(&mut c, &home, port);
        c
    });

    // The node registers under the launch file's name, and it is umbrella itself (the wrapper
    // exec'd it), so roslaunch's SIGINT reaches it.
    let end = Instant::now() + Duration::from_secs(60);
    let uri = loop {
        if let Some(uri) = lookup_node(port, node) {
            break uri;
        }
        assert!(
            Instant::now() < end && launch.try_wait().is_none(),
            "{node} did not register; roslaunch stderr:\n{}\nstdout:\n{}",
            launch.stderr(),
            launch.drain(Duration::ZERO)
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let registered = launched.elapsed();
    let pid = match call(&uri, "getPid", &["/test".into()], Duration::from_secs(2)) {
        Ok((1, _, Value::Int(pid))) => u32::try_from(pid).unwrap(),
        other => panic!("getPid on {uri}: {other:?}"),
    };
    let _bridge = KillOnDrop(Some(pid));
    let exe = std::fs::read_link(format!("/proc/{pid}/exe")).unwrap();
    assert_eq!(
        exe.canonicalize().unwrap(),
        Path::new(env!("CARGO_BIN_EXE_umbrella"))
            .canonicalize()
            .unwrap(),
        "the node's process is the umbrella binary"
    );
    let end = Instant::now() + Duration::from_secs(20);
    while !services(port).contains(&format!("{node}/submit_task")) {
        assert!(Instant::now() < end, "no {node}/submit_task");
        std::thread::sleep(Duration::from_millis(100));
    }

    // The rospy world plays the robots, lock-stepped with the node's /diagnostics.
    let world_cfg = lab_world_config(
        &dir.path().join("py_world"),
        node,
        json!({
            "t0": 1_700_000_000.0,
            "pose_subscribers": 1,
            "first_wait": 60.0,
            "step_wait": 1.0,
            "retries": 1,
            "max_steps": 100_000,
        }),
    );
    let mut world = rospy_world(&home, port, &world_cfg);
    // Mid-mission (keep_running: the node would not end by itself): every robot has had a
    // dispatch, and the world has been stepping on the node's /diagnostics.
    let mut seen = std::collections::BTreeSet::new();
    let end = Instant::now() + Duration::from_secs(120);
    while seen.len() < 4 {
        match world.next_line(end) {
            Some(l) => {
                if let Ok(d) = serde_json::from_str::<Json>(&l)
                    && d["ev"] == "dispatch"
                {
                    seen.insert(d["robot"].as_str().unwrap().to_string());
                }
            }
            None => panic!(
                "dispatches reached only {seen:?}; world stderr:\n{}\nroslaunch stderr:\n{}",
                world.stderr(),
                launch.stderr()
            ),
        }
    }

    // Ctrl-C on roslaunch: it sends SIGINT to the node, which stops at its next step,
    // unregisters and exits; roslaunch then exits (it would escalate to SIGTERM after 15 s).
    let interrupted = Instant::now();
    let st = Command::new("kill")
        .args(["-INT", &launch.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let status = launch.wait(Duration::from_secs(30), "roslaunch after SIGINT");
    let stopped = interrupted.elapsed();
    assert!(
        process_gone(pid),
        "the bridge (pid {pid}) outlived roslaunch"
    );
    assert!(
        stopped < Duration::from_secs(12),
        "roslaunch took {stopped:?} to stop the bridge"
    );
    // The output pipes close when roslaunch and the node are gone: read them to the end.
    let end = Instant::now() + Duration::from_secs(10);
    let launch_out = launch.drain(Duration::from_secs(10));
    while !launch.stderr().contains("interrupted: stopping cleanly") && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    let both = format!("{launch_out}\n{}", launch.stderr());
    assert!(status.success(), "roslaunch exited {status}:\n{both}");
    assert!(!both.contains("escalating"), "{both}");
    assert!(both.contains("interrupted: stopping cleanly"), "{both}");
    // The process is gone, and so is its registration at the master: a bridge stopped by
    // Ctrl-C unregisters its node.
    assert!(
        lookup_node(port, node).is_none(),
        "{node} is still registered at the master after Ctrl-C:\n{both}"
    );

    // The rosparam options took effect: the wrapper passed them as flags, the node used them.
    let wrapper = both
        .lines()
        .find(|l| l.starts_with("umbrella_bridge: "))
        .unwrap_or_else(|| panic!("no wrapper line:\n{both}"));
    for flag in [
        "--name /lab_planner",
        "--clock mocap",
        "--keep-running",
        "--foxglove :0",
    ] {
        assert!(wrapper.contains(flag), "{flag}: {wrapper}");
    }
    assert!(!wrapper.contains("--json"), "false is left out: {wrapper}");
    assert!(both.contains("stale after 2 s"), "{both}");
    assert!(both.contains("live view: ws://127.0.0.1:"), "{both}");
    assert!(out.join("run.mcap").exists(), "~out: {}", out.display());

    // The world stepped on /diagnostics and received goals and markers.
    let lines: Vec<Json> = world
        .until("DONE", Duration::from_secs(30))
        .iter()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let ws = lines
        .iter()
        .find(|l| l["ev"] == "summary")
        .unwrap_or_else(|| panic!("no world summary: {lines:?}"));
    assert!(ws["steps"].as_u64().unwrap() >= 1, "{ws}");
    assert!(ws["goals"].as_u64().unwrap() >= 4, "{ws}");
    assert!(ws["markers"].as_u64().unwrap() >= 1, "{ws}");
    assert_eq!(
        ws["last_status"]["bodies"].as_array().unwrap().len(),
        6,
        "{ws}"
    );
    eprintln!(
        "roslaunch: {node} registered in {:.1} s, {} lock-step steps, {} goals and {} \
         dispatches to the rospy world; SIGINT to roslaunch stopped and unregistered it in {:.1} s",
        registered.as_secs_f64(),
        ws["steps"],
        ws["goals"],
        ws["dispatches"],
        stopped.as_secs_f64()
    );
}

#[test]
fn ctrl_c_while_waiting_for_mocap_stops_the_bridge_at_once_and_unregisters_it() {
    // A mocap-clock bridge whose mocap never comes waits up to --idle-timeout (60 s here) for
    // the first poses. Ctrl-C then ends it at once, with the node gone from the master.
    if !peers_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("ros_home");
    std::fs::create_dir_all(&home).unwrap();
    let port = free_port();
    let _master = rosmaster_on(ROSMASTER, port, &home);
    let map = dir.path().join("map.toml");
    std::fs::write(&map, LAB_MAP).unwrap();
    let mut bridge = Proc::spawn({
        let mut c = Command::new(env!("CARGO_BIN_EXE_umbrella"));
        c.args(["bridge", "ros1", "--scene", "lab", "--clock", "mocap"])
            .args(["--master", &master_uri(port), "--map"])
            .arg(&map)
            .args(["--name", "/waiting", "--iterations", "5"])
            .args(["--idle-timeout", "60", "--out"])
            .arg(dir.path().join("out"));
        ros_env(&mut c, &home, port);
        c
    });
    let end = Instant::now() + Duration::from_secs(60);
    while lookup_node(port, "/waiting").is_none() {
        assert!(
            Instant::now() < end,
            "the bridge never registered:\n{}",
            bridge.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let pressed = Instant::now();
    let kill = Command::new("kill")
        .args(["-INT", &bridge.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = bridge.wait(Duration::from_secs(10), "the interrupted bridge");
    let stopped = pressed.elapsed();
    assert_eq!(status.code(), Some(130), "{}", bridge.stderr());
    assert!(
        bridge.stderr().contains("interrupted by Ctrl-C"),
        "{}",
        bridge.stderr()
    );
    assert!(
        lookup_node(port, "/waiting").is_none(),
        "still registered after Ctrl-C:\n{}",
        bridge.stderr()
    );
    eprintln!(
        "Ctrl-C while waiting for mocap: stopped in {:.2} s",
        stopped.as_secs_f64()
    );
}
