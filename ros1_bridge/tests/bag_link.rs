//! Runs through bags at the library level: [`BagRecordingLink`] around the simulated world
//! writes what the loop sees; [`BagLink`] gives the same observations back on the bag's stamps;
//! data-set import windows.

use planner::online::{Command, Link, SimWorld};
use planner::scene::Scenario;
use ros1_bridge::bag::{
    BagLinkConfig, BagRecordOptions, ImportOptions, import_datasets, read_dispatch_steps,
    read_run_info,
};
use ros1_bridge::mapping::{Convention, TopicMap};
use ros1_bridge::msgs::geometry_msgs::PoseStamped;
use ros1_bridge::{BagLink, BagRecorder, BagRecordingLink, BagWriter, RosTime};

#[test]
fn recorded_sim_observations_replay_on_the_stamps() {
    let scenario = Scenario::load("lab").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sim.bag");
    let world = SimWorld::new(&scenario, 3, 200, vec![(1, 5.0)]);
    let opts = BagRecordOptions {
        metadata: vec![("note".into(), "test".into())],
        ..BagRecordOptions::default()
    };
    let mut link =
        BagRecordingLink::new(world, BagRecorder::create(&path, &scenario, opts).unwrap());
    let dt = scenario.params.dt;
    let commands: Vec<Command> = (0..scenario.robots.len())
        .map(|n| Command::GoTo {
            target: n % 2,
            subtask: n,
        })
        .collect();
    let mut seen = Vec::new();
    for k in 0..40 {
        let t = k as f64 * dt;
        seen.push(link.observe(t).unwrap());
        link.dispatch(t, &commands).unwrap();
    }
    let steps = link.recorder().unwrap().dispatch_steps().to_vec();
    let (_, stats) = link.finish().unwrap();
    let stats = stats.unwrap();
    assert!(stats.messages > 40 * 9);

    let info = read_run_info(&path).unwrap().unwrap();
    assert_eq!(info["scene"], "lab");
    assert_eq!(info["note"], "test");
    assert_eq!(info["epoch_ns"], 1_700_000_000_000_000_000u64);
    // robot 1 failed at 5 s: GO_TO, then HOLD once its pose stops
    let (recorded, count) = read_dispatch_steps(&path).unwrap();
    assert_eq!(count as u64, stats.dispatches);
    assert_eq!(recorded["Ut2"].len(), 2, "{recorded:?}");
    assert_eq!(recorded["Ut2"][1].0, 3, "HOLD");
    assert_eq!(recorded["Ut1"], steps[0]);

    let cfg = BagLinkConfig {
        failures: vec![(1, 5.0)],
        ..BagLinkConfig::default()
    };
    let mut replay = BagLink::open(
        &path,
        &scenario,
        &TopicMap::default_for(&scenario, Convention::Vrpn),
        cfg,
    )
    .unwrap();
    assert!(replay.notes().is_empty(), "{:?}", replay.notes());
    assert!((replay.duration() - 39.0 * dt).abs() < 1e-9);
    for (k, want) in seen.iter().enumerate() {
        let got = replay.observe(k as f64 * dt).unwrap();
        assert_eq!(got.failures, want.failures, "step {k}");
        for (a, b) in got
            .robots
            .iter()
            .chain(&got.targets)
            .zip(want.robots.iter().chain(&want.targets))
        {
            match (a, b) {
                (Some(a), Some(b)) => assert!((a - b).norm() < 1e-9, "step {k}: {a} vs {b}"),
                _ => assert_eq!(a.is_some(), b.is_some(), "step {k}"),
            }
        }
    }
}

#[test]
fn import_cuts_temporal_splits_into_windows_and_skips_gaps() {
    let scenario = Scenario::load("lab").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.bag");
    let mut w = BagWriter::create(&path).unwrap();
    let a1 = w
        .add_connection_for::<PoseStamped>("/vrpn_client_node/a1/pose", false)
        .unwrap();
    let a2 = w
        .add_connection_for::<PoseStamped>("/vrpn_client_node/a2/pose", false)
        .unwrap();
    // 100 s at 10 Hz, with a 5 s dropout of a1 at 20..25 s
    for i in 0..1000u32 {
        let t = RosTime::from_nanos(1_600_000_000_000_000_000 + u64::from(i) * 100_000_000);
        let mut p = PoseStamped::default();
        p.header.stamp = t;
        p.pose.position.x = f64::from(i) * 0.01 - 2.475; // scene x = 0.01 i
        p.pose.position.y = 0.0;
        if !(200..250).contains(&i) {
            w.write_message(a1, t, &p).unwrap();
        }
        w.write_message(a2, t, &p).unwrap();
    }
    w.finish().unwrap();
    let opts = ImportOptions {
        window_s: 10.0,
        stride_s: 10.0,
        cal_fraction: 0.2,
        max_gap_s: 1.0,
    };
    let data = import_datasets(
        &path,
        &scenario,
        &TopicMap::default_for(&scenario, Convention::Vrpn),
        &opts,
    )
    .unwrap();
    assert_eq!(data.len(), 2, "a1 and a2 move; s1..s3 are static");
    let a2d = &data[1];
    // 99.9 s: D_tra is t < 79.92 s (160 steps: 8 windows), D_cal the rest (40 steps: 2)
    assert_eq!(a2d.train.trajectories.len(), 8);
    assert_eq!(a2d.calibration.trajectories.len(), 2);
    assert!(a2d.train.trajectories.iter().all(|y| y.len() == 20));
    let y = &a2d.train.trajectories[1];
    // the second window starts at 10 s (scene x = 1.0), steps 0.5 s apart
    assert!(
        (y[0].x - 1.0).abs() < 1e-6 && (y[1].x - 1.05).abs() < 1e-6,
        "{y:?}"
    );
    // a1: the dropout breaks 0..20 s and 25..80 s apart: 2 + 5 windows
    assert_eq!(data[0].train.trajectories.len(), 7);

    let bad = ImportOptions {
        window_s: 0.5,
        ..opts
    };
    let e = import_datasets(
        &path,
        &scenario,
        &TopicMap::default_for(&scenario, Convention::Vrpn),
        &bad,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("at least two steps"), "{e}");
}
