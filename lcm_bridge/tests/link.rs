//! The planner `Link` over LCM, in process (`memq://NAME`): body mapping and the mocap frame
//! transform, velocity estimates, staleness and holding, dispatch publication, the task API,
//! and a whole `lab` mission run by the planner against a simulated world on the bus, with a
//! run-time submission, a rejected formula and a cancellation.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use lcm_bridge::types::optitrack::{OptitrackFrame, OptitrackRigidBody};
use lcm_bridge::types::umbrella::{
    BodyPose, Dispatch, PlannerStatus, RobotStatus, TaskRelease, TaskReply, TaskRequest,
};
use lcm_bridge::{BodyMap, BridgeLink, Clock, Lcm, LcmLink, LcmMessage, LinkConfig, channels};
use planner::online::{Command, Link, RunEvent};
use planner::scene::Scenario;

const MAP: &str = r#"
[[body]]
id = 101
robot = "Ut1"
[[body]]
id = 102
robot = "Ut2"
[[body]]
id = 103
robot = "Ui1"
[[body]]
id = 104
robot = "Ui2"
[[body]]
id = 201
name = "ugv-a1"
target = "a1"
[[body]]
id = 202
target = "a2"
"#;

fn lab() -> Scenario {
    Scenario::load("lab").unwrap()
}

fn bus(name: &str) -> String {
    format!("memq://lcm-link-test-{name}")
}

/// A link on the mocap clock and a peer endpoint subscribed to everything.
fn setup(name: &str, cfg: LinkConfig) -> (LcmLink, Lcm, Scenario) {
    let s = lab();
    let map = BodyMap::from_toml_str(MAP, "map.toml", &s).unwrap();
    let link = LcmLink::connect(&bus(name), &s, map, cfg).unwrap();
    let mut peer = Lcm::new(&bus(name)).unwrap();
    peer.subscribe(".*").unwrap();
    (link, peer, s)
}

fn mocap_cfg() -> LinkConfig {
    LinkConfig {
        clock: Clock::Mocap,
        idle_timeout: Duration::from_secs(5),
        ..LinkConfig::default()
    }
}

fn body(id: i32, xyz: [f32; 3]) -> OptitrackRigidBody {
    OptitrackRigidBody {
        id,
        xyz,
        quat: [0.0, 0.0, 0.0, 1.0],
        params: 1,
        ..Default::default()
    }
}

fn frame(utime: i64, bodies: Vec<OptitrackRigidBody>) -> Vec<u8> {
    OptitrackFrame {
        utime,
        num_rigid_bodies: bodies.len() as i32,
        rigid_bodies: bodies,
        ..Default::default()
    }
    .encode()
}

/// Everything the peer has received so far, decoded by channel.
fn drain(peer: &mut Lcm) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    while let Some(m) = peer.recv_timeout(Duration::from_millis(5)).unwrap() {
        v.push((m.channel, m.data));
    }
    v
}

fn of<T: LcmMessage>(msgs: &[(String, Vec<u8>)], channel: &str) -> Vec<T> {
    msgs.iter()
        .filter(|(c, _)| c == channel)
        .map(|(_, d)| T::decode(d).unwrap())
        .collect()
}

const T0: i64 = 1_700_000_000_000_000;

#[test]
fn frames_are_mapped_transformed_and_differentiated() {
    let (mut link, mut peer, s) = setup("frames", mocap_cfg());
    // Mocap origin is the arena centre (2.475, 2.475) in the scene frame.
    let f0 = frame(
        T0,
        vec![
            body(101, [-1.0, -2.0, 1.0]),
            body(201, [0.0, 0.0, 0.0]),
            body(999, [0.0, 0.0, 0.0]), // not in the map
            OptitrackRigidBody {
                params: 0, // tracking not valid: ignored
                ..body(102, [1.0, 1.0, 1.0])
            },
        ],
    );
    peer.publish(channels::OPTITRACK_FRAMES, &f0).unwrap();
    let o = link.observe(0.0).unwrap();
    let p = o.robots[0].expect("Ut1 tracked");
    assert!(
        (p.x - 1.475).abs() < 1e-6 && (p.y - 0.475).abs() < 1e-6,
        "{p}"
    );
    assert!(o.robots[1].is_none(), "invalid body must not be used");
    assert!(o.robots[2].is_none(), "no pose yet");
    let a1 = o.targets[s.target_index("a1").unwrap()].expect("a1 tracked");
    assert!((a1.x - 2.475).abs() < 1e-6);
    assert!(o.targets[s.target_index("s1").unwrap()].is_none());
    assert_eq!(link.stats().unmapped_bodies, 1);
    // Half a second later Ut1 has moved 0.1 m in x: 0.2 m/s.
    let f1 = frame(T0 + 500_000, vec![body(101, [-0.9, -2.0, 1.0])]);
    peer.publish(channels::OPTITRACK_FRAMES, &f1).unwrap();
    let o = link.observe(0.5).unwrap();
    assert!((o.robots[0].unwrap().x - 1.575).abs() < 1e-5);
    let (_, v) = link.body_state(0).unwrap();
    assert!((v.x - 0.2).abs() < 1e-4 && v.y.abs() < 1e-6, "{v}");
}

#[test]
fn body_pose_messages_match_by_name_then_id() {
    let (mut link, mut peer, s) = setup("poses", mocap_cfg());
    let pose = |name: &str, id: i32, x: f64| BodyPose {
        utime: T0,
        name: name.into(),
        id,
        position: [x, 0.0, 0.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
        valid: true,
    };
    peer.publish("UMBRELLA_BODY_POSE", &pose("ugv-a1", -1, 0.5).encode())
        .unwrap();
    peer.publish("UMBRELLA_BODY_POSE_x", &pose("", 104, 1.0).encode())
        .unwrap();
    peer.publish(
        "UMBRELLA_BODY_POSE",
        &BodyPose {
            valid: false,
            ..pose("", 101, 1.0)
        }
        .encode(),
    )
    .unwrap();
    let o = link.observe(0.0).unwrap();
    let a1 = o.targets[s.target_index("a1").unwrap()].unwrap();
    assert!((a1.x - 2.975).abs() < 1e-9);
    assert!((o.robots[3].unwrap().x - 3.475).abs() < 1e-9);
    assert!(o.robots[0].is_none());
    assert_eq!(link.stats().poses, 3);
}

#[test]
fn stale_robot_is_reported_and_held_then_resumes() {
    let cfg = LinkConfig {
        stale_after: 1.0,
        ..mocap_cfg()
    };
    let (mut link, mut peer, _) = setup("stale", cfg);
    let notes = Arc::new(Mutex::new(Vec::<String>::new()));
    let sink = notes.clone();
    link.set_notifier(Box::new(move |m| sink.lock().unwrap().push(m.to_string())));
    let all = |t: i64, with_ut1: bool| {
        let mut b = vec![
            body(102, [0.0; 3]),
            body(103, [0.0; 3]),
            body(104, [0.0; 3]),
        ];
        if with_ut1 {
            b.push(body(101, [0.0; 3]));
        }
        frame(T0 + t, b)
    };
    let go = vec![
        Command::GoTo {
            target: 2,
            subtask: 0,
        };
        4
    ];
    let mut held_at = Vec::new();
    for k in 0..10 {
        let t = k as f64 * 0.5;
        // Ut1 disappears from t = 1.0 to t = 3.0 (stale from 2.5 on), back at 3.5.
        let with = !(2..7).contains(&k);
        peer.publish(channels::OPTITRACK_FRAMES, &all(k * 500_000, with))
            .unwrap();
        let o = link.observe(t).unwrap();
        link.dispatch(t, &go).unwrap();
        let msgs = drain(&mut peer);
        let d: Vec<Dispatch> = of(&msgs, "UMBRELLA_DISPATCH_Ut1");
        let st: Vec<PlannerStatus> = of(&msgs, channels::PLANNER_STATUS);
        assert_eq!(st.len(), 1, "mocap clock: one status per step");
        assert_eq!(st[0].utime, T0 + k * 500_000);
        assert_eq!(st[0].body_names[0], "Ut1");
        if o.robots[0].is_none() {
            if held_at.is_empty() {
                // Published at once: the step changed from go-to to hold.
                assert_eq!(
                    d.last().map(|d| d.kind),
                    Some(Dispatch::KIND_HOLD),
                    "t = {t}"
                );
            }
            held_at.push(t);
            assert!(st[0].stale[0]);
            assert!(st[0].staleness_s[0] > 1.0);
            assert!(d.iter().all(|d| d.kind == Dispatch::KIND_HOLD));
        } else {
            assert!(!st[0].stale[0]);
        }
        if k == 7 {
            assert_eq!(d.last().map(|d| d.kind), Some(Dispatch::KIND_GO_TO));
        }
    }
    // Last seen at 0.5 s: stale once older than 1 s, until it is back at 3.5 s.
    assert_eq!(held_at, vec![2.0, 2.5, 3.0]);
    let notes = notes.lock().unwrap();
    assert!(
        notes
            .iter()
            .any(|n| n.contains("Ut1") && n.contains("stale") && n.contains("holding")),
        "{notes:?}"
    );
    assert!(
        notes
            .iter()
            .any(|n| n.contains("Ut1") && n.contains("tracked"))
    );
}

#[test]
fn dispatches_go_out_on_change_and_at_the_steady_rate() {
    let cfg = LinkConfig {
        dispatch_period: 2.0,
        stale_after: 100.0,
        ..mocap_cfg()
    };
    let (mut link, mut peer, s) = setup("rate", cfg);
    let a1 = s.target_index("a1").unwrap();
    let mut seqs = Vec::new();
    for k in 0..12i64 {
        let t = k as f64 * 0.5;
        peer.publish(
            channels::OPTITRACK_FRAMES,
            &frame(
                T0 + k * 500_000,
                vec![body(101, [0.0; 3]), body(201, [0.1 * k as f32, 0.0, 0.0])],
            ),
        )
        .unwrap();
        link.observe(t).unwrap();
        let c = if k < 6 {
            Command::GoTo {
                target: a1,
                subtask: 3,
            }
        } else {
            Command::Perform {
                target: a1,
                subtask: 3,
                action: "track".into(),
            }
        };
        let mut cmds = vec![Command::Idle; 4];
        cmds[0] = c;
        link.dispatch(t, &cmds).unwrap();
        for d in of::<Dispatch>(&drain(&mut peer), "UMBRELLA_DISPATCH_Ut1") {
            assert_eq!(d.robot, "Ut1");
            assert_eq!(d.target, "a1");
            assert_eq!(d.subtask_id, 3);
            // The goal is a1's latest position in the scene frame.
            assert!((d.goal[0] - (2.475 + 0.1 * k as f64)).abs() < 1e-5);
            seqs.push((t, d.seq, d.kind));
        }
    }
    assert_eq!(
        seqs,
        vec![
            (0.0, 0, Dispatch::KIND_GO_TO),
            (2.0, 0, Dispatch::KIND_GO_TO),
            (3.0, 1, Dispatch::KIND_PERFORM),
            (5.0, 1, Dispatch::KIND_PERFORM),
        ]
    );
}

#[test]
fn task_api_submits_cancels_queries_and_rejects() {
    let (mut link, mut peer, s) = setup("tasks", mocap_cfg());
    let req = |request_id: i64, op: i8, task_id: i64, formula: &str, priority: i32| {
        TaskRequest {
            utime: 0,
            request_id,
            op,
            task_id,
            formula: formula.into(),
            priority,
        }
        .encode()
    };
    let idle = vec![Command::Idle; 4];
    fn step(
        link: &mut LcmLink,
        peer: &mut Lcm,
        k: i64,
        reqs: Vec<Vec<u8>>,
    ) -> planner::online::Observation {
        for r in reqs {
            peer.publish(channels::TASK_REQUEST, &r).unwrap();
        }
        peer.publish(channels::OPTITRACK_FRAMES, &frame(T0 + k * 500_000, vec![]))
            .unwrap();
        link.observe(k as f64 * 0.5).unwrap()
    }
    let o = step(
        &mut link,
        &mut peer,
        0,
        vec![
            req(1, TaskRequest::OP_SUBMIT, 0, "F scout_s1", 3),
            req(2, TaskRequest::OP_SUBMIT, 42, "F (scout_s2", 0),
            req(3, TaskRequest::OP_SUBMIT, 42, "F scout_s2", 0),
            req(4, TaskRequest::OP_SUBMIT, 0, "  ", 0),
            req(5, 9, 0, "", 0),
        ],
    );
    // The formula that does not parse is rejected at once and never reaches the loop.
    assert_eq!(
        o.submissions,
        vec![("lcm-1".to_string(), "F scout_s1".to_string(), 3.0)]
    );
    // The planner's own check gives the same error (and a late rejection changes nothing).
    let mut mission = planner::mission::Mission::default();
    mission
        .release(&s, "lcm-1", "F scout_s1", 0.0, 3.0)
        .unwrap();
    let err = mission
        .release(&s, "lcm-42", "F (scout_s2", 0.0, 1.0)
        .unwrap_err()
        .to_string();
    link.report(&RunEvent::Released {
        time: 0.0,
        task: "lcm-1",
        formula: "F scout_s1",
    });
    link.report(&RunEvent::Rejected {
        time: 0.0,
        task: "lcm-42",
        error: &err,
    });
    link.dispatch(0.0, &idle).unwrap();
    let msgs = drain(&mut peer);
    let mut replies: Vec<TaskReply> = of(&msgs, channels::TASK_REPLY);
    replies.sort_by_key(|r| r.request_id);
    let got: Vec<(i64, i64, i8)> = replies
        .iter()
        .map(|r| (r.request_id, r.task_id, r.status))
        .collect();
    assert_eq!(
        got,
        vec![
            (1, 1, TaskReply::STATUS_ACCEPTED),
            (2, 42, TaskReply::STATUS_REJECTED),
            (3, -1, TaskReply::STATUS_REJECTED),
            (4, -1, TaskReply::STATUS_REJECTED),
            (5, -1, TaskReply::STATUS_REJECTED),
        ]
    );
    assert_eq!(replies[1].message, err);
    assert!(err.contains("column") || err.contains("col"), "{err}");
    assert!(replies[2].message.contains("already in use"));
    assert!(replies[3].message.contains("empty formula"));
    assert!(replies[4].message.contains("unknown op 9"));
    let rel: Vec<TaskRelease> = of(&msgs, channels::TASK_RELEASE);
    assert_eq!(rel.len(), 1);
    assert_eq!((rel[0].task_id, rel[0].priority), (1, 3));
    assert!(!rel[0].reactive);

    // A scene task released by the planner gets an id too; it runs and completes.
    link.report(&RunEvent::Released {
        time: 0.5,
        task: "s-s2",
        formula: "F scout_s2",
    });
    step(&mut link, &mut peer, 1, vec![]);
    link.report(&RunEvent::Started {
        time: 0.5,
        subtask: 0,
        proposition: "scout_s1",
        robots: &[0],
    });
    link.dispatch(0.5, &idle).unwrap();
    let replies: Vec<TaskReply> = of(&drain(&mut peer), channels::TASK_REPLY);
    assert_eq!(
        replies
            .iter()
            .map(|r| (r.request_id, r.status))
            .collect::<Vec<_>>(),
        vec![(1, TaskReply::STATUS_RUNNING)]
    );
    let o = step(
        &mut link,
        &mut peer,
        2,
        vec![
            req(6, TaskRequest::OP_QUERY, 1, "", 0),
            req(7, TaskRequest::OP_QUERY, 42, "", 0),
            req(8, TaskRequest::OP_CANCEL, 99, "", 0),
            req(9, TaskRequest::OP_QUERY, 43, "", 0),
            req(10, TaskRequest::OP_QUERY, 7, "", 0),
        ],
    );
    assert!(o.cancellations.is_empty());
    link.report(&RunEvent::Completed {
        time: 1.0,
        subtask: 0,
        proposition: "scout_s1",
        robots: &[0],
    });
    link.dispatch(1.0, &idle).unwrap();
    let mut replies: Vec<TaskReply> = of(&drain(&mut peer), channels::TASK_REPLY);
    replies.sort_by_key(|r| r.request_id);
    let got: Vec<(i64, i8)> = replies.iter().map(|r| (r.request_id, r.status)).collect();
    assert_eq!(
        got,
        vec![
            (1, TaskReply::STATUS_DONE),
            (6, TaskReply::STATUS_DONE),
            (7, TaskReply::STATUS_REJECTED),
            (8, TaskReply::STATUS_REJECTED),
            (9, TaskReply::STATUS_ACCEPTED),
            (10, TaskReply::STATUS_REJECTED),
        ]
    );
    assert_eq!(replies[2].message, err, "a query repeats the parse error");
    assert!(replies[3].message.contains("no task with id 99"));
    assert!(replies[5].message.contains("no task with id 7"));
    // The scene task s-s2 has id 43 (ids continue after the client's 42): cancel it.
    let sid = link.tasks().iter().find(|t| t.name == "s-s2").unwrap().id;
    assert_eq!(sid, 43);
    let o = step(
        &mut link,
        &mut peer,
        3,
        vec![
            req(11, TaskRequest::OP_CANCEL, sid, "", 0),
            req(12, TaskRequest::OP_CANCEL, 1, "", 0),
        ],
    );
    assert_eq!(o.cancellations, vec!["s-s2".to_string()]);
    link.dispatch(1.5, &idle).unwrap();
    let mut replies: Vec<TaskReply> = of(&drain(&mut peer), channels::TASK_REPLY);
    replies.sort_by_key(|r| r.request_id);
    assert_eq!(replies[0].status, TaskReply::STATUS_FAILED);
    assert!(replies[0].message.contains("cancelled"));
    assert_eq!(
        replies[1].status,
        TaskReply::STATUS_DONE,
        "done tasks stay done"
    );
}

#[test]
fn robot_failure_reports_reach_the_planner_once() {
    let (mut link, mut peer, _) = setup("failure", mocap_cfg());
    let status = RobotStatus {
        robot: "Ui1".into(),
        state: RobotStatus::STATE_FAILURE,
        message: "motor".into(),
        ..Default::default()
    };
    for k in 0..2 {
        peer.publish("UMBRELLA_ROBOT_STATUS_Ui1", &status.encode())
            .unwrap();
        peer.publish(channels::OPTITRACK_FRAMES, &frame(T0 + k * 500_000, vec![]))
            .unwrap();
        let o = link.observe(k as f64 * 0.5).unwrap();
        assert_eq!(o.failures, if k == 0 { vec![2] } else { vec![] });
    }
}

#[test]
fn mocap_clock_times_out_without_frames_and_bad_settings_are_named() {
    let cfg = LinkConfig {
        idle_timeout: Duration::from_millis(200),
        ..mocap_cfg()
    };
    let (mut link, _peer, s) = setup("idle", cfg);
    let e = link.observe(0.0).unwrap_err().to_string();
    assert!(
        e.contains("no mocap message") && e.contains("OPTITRACK_FRAMES"),
        "{e}"
    );
    let bad = LinkConfig {
        stale_after: 0.0,
        ..LinkConfig::default()
    };
    let e = LcmLink::connect(&bus("bad"), &s, BodyMap::default(), bad)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("stale_after"), "{e}");
    assert!("sometimes".parse::<Clock>().is_err());
}

/// A simulated lab on the bus: publishes frames, waits for the planner's status of each step,
/// moves the robots toward their dispatch goals and the UGVs along their loops.
fn world(url: String, scenario: Scenario, requests: Vec<(f64, Vec<u8>)>, steps: usize) {
    let mut lcm = Lcm::new(&url).unwrap();
    lcm.subscribe("UMBRELLA_DISPATCH_.*").unwrap();
    lcm.subscribe(channels::PLANNER_STATUS).unwrap();
    let dt = scenario.params.dt;
    let truth = planner::predict::world_trajectories(&scenario, 5, steps + 10);
    let mut robots: Vec<[f64; 2]> = scenario
        .robots
        .iter()
        .map(|r| [r.initial.x, r.initial.y])
        .collect();
    let mut goals: Vec<Option<[f64; 2]>> = vec![None; robots.len()];
    let inv = scenario.mocap_to_scene.inverse();
    let mut sent = 0;
    for k in 0..steps {
        let utime = T0 + (k as f64 * dt * 1e6).round() as i64;
        let mut bodies = Vec::new();
        for (n, p) in robots.iter().enumerate() {
            let q = inv * nalgebra::Point3::new(p[0], p[1], 1.0);
            bodies.push(body(101 + n as i32, [q.x as f32, q.y as f32, q.z as f32]));
        }
        for (m, id) in [(0usize, 201), (1, 202)] {
            let p = truth[m][k.min(truth[m].len() - 1)];
            let q = inv * nalgebra::Point3::new(p.x, p.y, 0.0);
            bodies.push(body(id, [q.x as f32, q.y as f32, q.z as f32]));
        }
        let data = frame(utime, bodies);
        let mut acked = false;
        for _ in 0..40 {
            lcm.publish(channels::OPTITRACK_FRAMES, &data).unwrap();
            let end = std::time::Instant::now() + Duration::from_millis(250);
            while let Some(m) = lcm
                .recv_timeout(end.saturating_duration_since(std::time::Instant::now()))
                .unwrap()
            {
                if m.channel == channels::PLANNER_STATUS {
                    if PlannerStatus::decode(&m.data).unwrap().utime == utime {
                        acked = true;
                        break;
                    }
                } else {
                    let d = Dispatch::decode(&m.data).unwrap();
                    let n = scenario.robot_index(&d.robot).unwrap();
                    goals[n] = matches!(
                        d.kind,
                        Dispatch::KIND_GO_TO
                            | Dispatch::KIND_WAIT_FOR_GROUP
                            | Dispatch::KIND_PERFORM
                    )
                    .then_some([d.goal[0], d.goal[1]]);
                }
            }
            if acked {
                break;
            }
        }
        if !acked {
            return; // the planner is done
        }
        while sent < requests.len() && requests[sent].0 <= k as f64 * dt + 1e-9 {
            lcm.publish(channels::TASK_REQUEST, &requests[sent].1)
                .unwrap();
            sent += 1;
        }
        for (n, p) in robots.iter_mut().enumerate() {
            if let Some(g) = goals[n] {
                let speed = scenario.robot_type(n).max_speed * dt;
                let (dx, dy) = (g[0] - p[0], g[1] - p[1]);
                let d = dx.hypot(dy);
                *p = if d <= speed {
                    g
                } else {
                    [p[0] + dx * speed / d, p[1] + dy * speed / d]
                };
            }
        }
    }
}

#[test]
fn lab_mission_over_the_bus_with_submission_rejection_and_cancellation() {
    let s = lab();
    let url = bus("mission");
    let map = BodyMap::from_toml_str(MAP, "map.toml", &s).unwrap();
    let mut link = LcmLink::connect(&url, &s, map, mocap_cfg()).unwrap();
    let mut client = Lcm::new(&url).unwrap();
    client.subscribe(channels::TASK_REPLY).unwrap();
    let req = |request_id: i64, op: i8, task_id: i64, formula: &str| TaskRequest {
        utime: 0,
        request_id,
        op,
        task_id,
        formula: formula.into(),
        priority: 0,
    };
    let requests = vec![
        (
            2.0,
            req(1, TaskRequest::OP_SUBMIT, 0, "F (scout_s2 & F scout_s1)").encode(),
        ),
        (
            2.0,
            req(2, TaskRequest::OP_SUBMIT, 0, "F scout_s1 &").encode(),
        ),
        (
            2.5,
            req(3, TaskRequest::OP_SUBMIT, 77, "F scout_s3").encode(),
        ),
        (3.0, req(4, TaskRequest::OP_CANCEL, 77, "").encode()),
    ];
    let world = {
        let (url, s) = (url.clone(), s.clone());
        std::thread::spawn(move || world(url, s, requests, 600))
    };
    let mut opts = planner::online::RunOptions::for_scenario(&s);
    opts.mcts.max_iterations = Some(30);
    opts.mcts.budget = Duration::from_secs(30);
    opts.calibration_size = 100;
    opts.max_time = 290.0;
    let backend = gpu_rollouts::CpuBackend;
    let mut planner = planner::online::OnlinePlanner::new(&s, &backend, opts).unwrap();
    let report = planner.run(&mut link, &mut |_| {}).unwrap();
    link.finish(&report).unwrap();
    world.join().unwrap();

    assert!(report.trace_accepted, "{report:?}");
    // Scene tasks take ids 1-4 at t = 0, so the first submission is task 5.
    let names: Vec<&str> = report.executed.iter().map(|e| e.task.as_str()).collect();
    assert!(names.contains(&"lcm-5"), "{names:?}");
    assert!(
        !names.contains(&"lcm-77"),
        "the cancelled task must not run: {names:?}"
    );
    let state = |name: &str| link.tasks().iter().find(|t| t.name == name).unwrap().state;
    use lcm_bridge::link::TaskState;
    assert_eq!(state("lcm-5"), TaskState::Completed);
    assert_eq!(state("lcm-6"), TaskState::Rejected);
    assert_eq!(state("lcm-77"), TaskState::Cancelled);
    for t in ["s-s1", "s-s2", "ti-a1", "ti-a2", "s-s3"] {
        assert_eq!(state(t), TaskState::Completed, "{t}");
    }
    let mut replies = Vec::new();
    while let Some(m) = client.recv_timeout(Duration::from_millis(5)).unwrap() {
        replies.push(TaskReply::decode(&m.data).unwrap());
    }
    let of = |id: i64| -> Vec<i8> {
        replies
            .iter()
            .filter(|r| r.request_id == id)
            .map(|r| r.status)
            .collect()
    };
    assert_eq!(
        of(1),
        vec![
            TaskReply::STATUS_ACCEPTED,
            TaskReply::STATUS_RUNNING,
            TaskReply::STATUS_DONE
        ]
    );
    assert_eq!(of(2), vec![TaskReply::STATUS_REJECTED]);
    let rejected = replies.iter().find(|r| r.request_id == 2).unwrap();
    assert!(
        rejected.message.contains("lcm-6") && rejected.message.contains("column"),
        "{}",
        rejected.message
    );
    assert_eq!(
        of(3),
        vec![TaskReply::STATUS_ACCEPTED, TaskReply::STATUS_FAILED]
    );
    assert_eq!(of(4), vec![TaskReply::STATUS_FAILED]);
    assert!(link.stats().dispatches > 0);
}
