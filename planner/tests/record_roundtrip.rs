//! Recording to MCAP and reading back: exact observations, every channel counted, crash
//! recovery up to the last closed chunk, clear errors (never panics) on damaged files.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Point2;
use planner::online::{Command, Link, Observation, ReplanEvent, ReplanReason, RunEvent};
use planner::predict::Forecast;
use planner::record::{self, RecordError, Recorder, topics};
use planner::scene::Scenario;

fn scene() -> Scenario {
    Scenario::load("scene-1").expect("scene-1 loads")
}

fn metadata(s: &Scenario) -> BTreeMap<String, String> {
    BTreeMap::from([
        (
            record::meta::SCENE_TOML.to_string(),
            planner::scene::builtin_source("scene-1")
                .unwrap()
                .to_string(),
        ),
        (
            record::meta::ARGV.to_string(),
            r#"["run","--iterations","40"]"#.to_string(),
        ),
        (record::meta::SEED.to_string(), s.params.seed.to_string()),
    ])
}

/// Awkward floats that a lossy JSON round trip would change.
fn observation(s: &Scenario, k: usize) -> Observation {
    let x = k as f64;
    Observation {
        robots: (0..s.robots.len())
            .map(|n| {
                (n != 3 || k < 5).then(|| Point2::new(0.1 + 0.2 * x, 1.0 / 3.0 + n as f64 * 1e-13))
            })
            .collect(),
        targets: (0..s.targets.len())
            .map(|m| {
                Some(Point2::new(
                    std::f64::consts::PI * x,
                    700.000_000_000_1 - m as f64 * 1e-300,
                ))
            })
            .collect(),
        events: if k == 2 {
            vec!["poacher".into()]
        } else {
            Vec::new()
        },
        failures: if k == 5 { vec![3] } else { Vec::new() },
        submissions: if k == 7 {
            vec![("extra".into(), "F monitor_a".into(), 0.25)]
        } else {
            Vec::new()
        },
        ..Observation::default()
    }
}

fn write_run(path: &Path, steps: usize) -> (Scenario, record::RecordStats) {
    let s = scene();
    let mut rec = Recorder::create(path, &s, &metadata(&s)).expect("create");
    let forecast = Forecast {
        origin: Point2::new(1.0, 2.0),
        path: vec![Point2::new(1.5, 2.5); 30],
        radius: (0..30)
            .map(|h| {
                if h < 20 {
                    h as f64 * 0.7
                } else {
                    f64::INFINITY
                }
            })
            .collect(),
        max_speed: 6.5,
        residuals: Vec::new(),
        heading: nalgebra::Vector2::x(),
    };
    for k in 0..steps {
        let t = k as f64;
        rec.observation(t, &observation(&s, k)).unwrap();
        if k == 0 {
            rec.event(&RunEvent::Released {
                time: 0.0,
                task: "mf-a",
                formula: "F monitor_a",
            })
            .unwrap();
            rec.event(&RunEvent::Forecasts {
                time: 0.0,
                forecasts: &vec![forecast.clone(); s.targets.len()],
            })
            .unwrap();
            let ev = ReplanEvent {
                time: 0.0,
                reason: ReplanReason::Initial,
                adopted: true,
                nodes: 41,
                eta_new: 82.5,
                mean_new: 80.0,
                eta_current: f64::INFINITY,
                mean_current: f64::INFINITY,
                pending: 2,
                search_s: 0.01,
            };
            let plan = vec![(
                0,
                vec![(0, "monitor".to_string()), (1, "monitor".to_string())],
            )];
            rec.event(&RunEvent::Replanned {
                event: &ev,
                plan: &plan,
            })
            .unwrap();
        }
        if k == 5 {
            rec.event(&RunEvent::Failed { time: t, robot: 3 }).unwrap();
        }
        let mut commands = vec![Command::Idle; s.robots.len()];
        commands[0] = Command::GoTo {
            target: 0,
            subtask: 0,
        };
        commands[1] = Command::Perform {
            target: 0,
            subtask: 0,
            action: "monitor".into(),
        };
        rec.dispatch(t, &commands).unwrap();
    }
    let stats = rec.finish(None).expect("finish");
    (s, stats)
}

#[test]
fn recording_reads_back_exactly_with_every_channel_counted() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let (s, stats) = write_run(&path, 12);
    let rec = record::read(&path).expect("read back");

    assert_eq!(
        rec.counts, stats.messages,
        "reader and writer count the same messages"
    );
    assert_eq!(
        rec.counts.len(),
        topics::ALL.len(),
        "every channel is declared"
    );
    assert_eq!(rec.counts[topics::OBSERVATION], 12);
    assert_eq!(rec.counts[topics::ROBOTS], 12);
    assert_eq!(rec.counts[topics::SCENE], 12);
    assert_eq!(rec.counts[topics::DISPATCH], 12);
    assert_eq!(rec.counts[topics::MAP], 1);
    assert_eq!(rec.counts[topics::FORECAST], 1);
    assert_eq!(rec.counts[topics::FORECASTS], 1);
    assert_eq!(rec.counts[topics::PLAN], 1);
    assert_eq!(rec.counts[topics::EVENT], 3, "released, replanned, failed");
    assert_eq!(rec.counts[topics::REPORT], 0, "no report was given");

    for (k, (t, obs)) in rec.observations.iter().enumerate() {
        assert_eq!(*t, k as f64);
        assert_eq!(*obs, observation(&s, k), "observation {k} is bit-exact");
    }
    assert_eq!(rec.metadata[record::meta::SEED], s.params.seed.to_string());
    assert_eq!(rec.metadata[record::meta::FORMAT], record::FORMAT);
    assert_eq!(rec.scenario().unwrap().robots.len(), s.robots.len());

    let replan = rec
        .events
        .iter()
        .find(|e| e["kind"] == "replanned")
        .unwrap();
    assert_eq!(replan["nodes"], 41);
    assert!(replan["eta_current"].is_null(), "∞ is recorded as null");
    assert_eq!(
        replan["plan"][0]["robots"][1]["robot"],
        s.robots[1].name.as_str()
    );
    let plan = &rec.plans[0];
    assert_eq!(plan["robots"][s.robots[0].name.as_str()][0]["subtask"], 0);
    let failed = rec.events.iter().find(|e| e["kind"] == "failed").unwrap();
    assert_eq!(failed["robot"], s.robots[3].name.as_str());
    // A failed robot's pose is held at its last observation.
    let held = rec.robot_tracks[3][4];
    assert!(rec.robot_tracks[3][5..].iter().all(|p| *p == held));
    assert!(rec.forecasts[0]["targets"][0]["radius"][25].is_null());
    assert!(
        matches!(rec.run_report(), Err(RecordError::Content { ref why, .. }) if why.contains("did not finish")),
        "a run without a final report says so"
    );
}

#[test]
fn crash_leaves_a_file_readable_up_to_the_last_closed_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crash.mcap");
    let s = scene();
    let mut rec = Recorder::create(&path, &s, &metadata(&s)).unwrap();
    let total = 900;
    let flushed_at = 600;
    for k in 0..total {
        rec.observation(k as f64, &observation(&s, k)).unwrap();
        if k + 1 == flushed_at {
            rec.flush().unwrap();
        }
    }
    // The process dies: nothing after the last flush is finished or flushed.
    std::mem::forget(rec);

    let err = record::read(&path).expect_err("an unfinished file is not a complete recording");
    let msg = err.to_string();
    assert!(
        msg.contains("crash.mcap") && msg.contains("truncated"),
        "the error names the file and the likely cause: {msg}"
    );

    let (partial, err) = record::read_lenient(&path).unwrap();
    assert!(err.is_some());
    let n = partial.observations.len();
    assert!(
        n >= flushed_at && n < total,
        "recovered {n} of {total} (flushed {flushed_at})"
    );
    for (k, (_, obs)) in partial.observations.iter().enumerate() {
        assert_eq!(*obs, observation(&s, k));
    }
    assert_eq!(
        partial.metadata[record::meta::SEED],
        s.params.seed.to_string()
    );
}

fn expect_clean_error(path: &Path) -> String {
    let err = record::read(path).expect_err("damaged input must be rejected");
    let msg = err.to_string();
    assert!(
        msg.contains(&path.display().to_string()),
        "the error names the file: {msg}"
    );
    msg
}

#[test]
fn truncated_or_corrupted_files_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    write_run(&good, 30);
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.path().join("bad.mcap");

    // Every cut position class: inside the magic, the header, chunks, the summary, the footer.
    let mut cuts: Vec<usize> = (0..bytes.len()).step_by(bytes.len() / 97 + 1).collect();
    cuts.extend([0, 3, 8, 9, bytes.len() - 9, bytes.len() - 1]);
    for cut in cuts {
        std::fs::write(&bad, &bytes[..cut]).unwrap();
        let msg = expect_clean_error(&bad);
        assert!(
            msg.contains("truncated") || msg.contains("not an MCAP") || msg.contains("corrupt"),
            "cut at {cut}: {msg}"
        );
    }

    // Flipped bytes: rejected with a message, or (when they hit a don't-care byte) read.
    for pos in (0..bytes.len()).step_by(bytes.len() / 211 + 1) {
        let mut b = bytes.clone();
        b[pos] ^= 0x5A;
        std::fs::write(&bad, &b).unwrap();
        if let Err(e) = record::read(&bad) {
            assert!(e.to_string().contains("bad.mcap"), "{e}");
        }
    }

    std::fs::write(&bad, b"this is a ROS bag, honest\n").unwrap();
    assert!(expect_clean_error(&bad).contains("not an MCAP file"));
    let missing = dir.path().join("missing.mcap");
    assert!(matches!(
        record::read(&missing),
        Err(RecordError::Io { .. })
    ));
}

/// The recording link forwards every call to the link it wraps.
#[test]
fn recording_link_forwards_to_the_inner_link() {
    struct Probe {
        dispatched: usize,
        observed: usize,
        reported: usize,
    }
    impl Link for Probe {
        fn dispatch(&mut self, _: f64, _: &[Command]) -> Result<(), planner::online::LinkError> {
            self.dispatched += 1;
            Ok(())
        }
        fn observe(&mut self, _: f64) -> Result<Observation, planner::online::LinkError> {
            self.observed += 1;
            Ok(Observation::default())
        }
        fn report(&mut self, _: &RunEvent<'_>) {
            self.reported += 1;
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let s = scene();
    let path = dir.path().join("probe.mcap");
    let mut link = record::RecordingLink::create(
        Probe {
            dispatched: 0,
            observed: 0,
            reported: 0,
        },
        &path,
        &s,
        &metadata(&s),
    )
    .unwrap();
    link.observe(0.0).unwrap();
    link.report(&RunEvent::Failed {
        time: 0.0,
        robot: 1,
    });
    link.dispatch(0.0, &[]).unwrap();
    let (probe, stats) = link.finish(None).unwrap();
    assert_eq!(
        (probe.observed, probe.reported, probe.dispatched),
        (1, 1, 1)
    );
    assert_eq!(stats.messages[topics::EVENT], 1);
    assert_eq!(record::read(&path).unwrap().counts, stats.messages);
}
