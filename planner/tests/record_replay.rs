//! Replay determinism: a scene-1 run recorded through `RecordingLink` and replayed through
//! `ReplayLink` (same seed, same options, CPU backend) takes exactly the recorded decisions;
//! a tampered recording is caught. Also: the recording's report draws as PNGs with text.

use std::collections::BTreeMap;
use std::path::Path;

use gpu_rollouts::CpuBackend;
use planner::online::{OnlinePlanner, RunOptions, RunReport, SimWorld};
use planner::predict::ConstantVelocity;
use planner::record::{self, RecordingLink, ReplayLink};
use planner::scene::Scenario;

fn options(s: &Scenario) -> RunOptions {
    let mut opts = RunOptions::for_scenario(s);
    opts.mcts.max_iterations = Some(40);
    opts.mcts.budget = std::time::Duration::from_secs(60);
    opts.calibration_size = 200;
    opts.max_time = 400.0;
    opts
}

fn planner<'a>(s: &'a Scenario, backend: &'a CpuBackend) -> OnlinePlanner<'a> {
    OnlinePlanner::with_predictor(
        s,
        backend,
        Box::new(ConstantVelocity::default()),
        options(s),
    )
    .expect("planner")
}

fn record_run(s: &Scenario, path: &Path, failures: Vec<(usize, f64)>) -> RunReport {
    let backend = CpuBackend;
    let steps = 400 + s.horizon_steps() + 2;
    let world = SimWorld::new(s, s.params.seed, steps, failures);
    let meta = BTreeMap::from([(
        record::meta::SCENE_TOML.to_string(),
        planner::scene::builtin_source("scene-1")
            .unwrap()
            .to_string(),
    )]);
    let mut link = RecordingLink::create(world, path, s, &meta).expect("recording");
    let report = planner(s, &backend)
        .run(&mut link, &mut |_| {})
        .expect("run");
    link.finish(Some(&report)).expect("finish");
    report
}

fn replay(
    s: &Scenario,
    rec: &record::Recording,
) -> (
    Result<RunReport, planner::online::OnlineError>,
    record::ReplayOutcome,
) {
    let backend = CpuBackend;
    let mut link = ReplayLink::new(rec);
    let result = planner(s, &backend).run(&mut link, &mut |_| {});
    (result, link.finish())
}

#[test]
fn replay_reproduces_the_recorded_decisions_and_catches_tampering() {
    let s = Scenario::load("scene-1").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let fail = s.robot_index("Gf2").unwrap();
    let report = record_run(&s, &path, vec![(fail, 40.0)]);
    let rec = record::read(&path).unwrap();
    assert!(
        report
            .replans
            .iter()
            .any(|r| r.reason == planner::online::ReplanReason::RobotFailure)
    );

    let (result, outcome) = replay(&s, &rec);
    let replayed = result.expect("replay runs to the end");
    assert!(
        outcome.identical(),
        "divergences: {:#?}",
        outcome.divergences
    );
    assert_eq!(outcome.steps, rec.observations.len());
    assert_eq!(outcome.replans, report.replans.len());
    assert_eq!(outcome.dispatches, rec.dispatches.len());
    assert_eq!(outcome.forecasts, rec.forecasts.len());
    assert_eq!(replayed.average_makespan, report.average_makespan);
    assert_eq!(replayed.executed.len(), report.executed.len());

    // The recorded report decodes to the live one (tracks included).
    let back = rec.run_report().unwrap();
    assert_eq!(back.average_makespan, report.average_makespan);
    assert_eq!(back.replans.len(), report.replans.len());
    assert_eq!(back.replans[0].eta_current, report.replans[0].eta_current);
    assert_eq!(back.robot_tracks, report.robot_tracks);
    assert_eq!(back.target_tracks, report.target_tracks);

    // A recording whose first replan claims other η values is caught there.
    let mut tampered = rec.clone();
    let i = tampered
        .events
        .iter()
        .position(|e| e["kind"] == "replanned")
        .unwrap();
    tampered.events[i]["eta_new"] = serde_json::json!(1.0);
    let (_, outcome) = replay(&s, &tampered);
    assert_eq!(outcome.divergence_count, 1, "{:#?}", outcome.divergences);
    assert_eq!(outcome.divergences[0].stream, "event");
    assert!(outcome.divergences[0].recorded.contains("\"eta_new\":1.0"));
    assert_eq!(outcome.divergences[0].fields, ["eta_new"]);

    // A recording with a different target observation makes the loop decide otherwise.
    let mut moved = rec.clone();
    for (_, obs) in moved.observations.iter_mut().skip(3) {
        if let Some(p) = obs.targets[0].as_mut() {
            p.x += 150.0;
        }
    }
    let (_, outcome) = replay(&s, &moved);
    assert!(
        !outcome.identical(),
        "moving a target must change some decision"
    );

    // Plots of the recorded report: PNGs with text drawn from the embedded font.
    let files = planner::report::write_plots(&s, &back, dir.path()).unwrap();
    for png in [&files.gantt_png, &files.trajectories_png] {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(png).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        let (w, h) = (info.width as usize, info.height as usize);
        assert!(w >= 800 && h >= 300, "{png:?}: {w}×{h}");
        // The caption band (top 28 rows) holds only the title text: it must have dark pixels.
        let dark = (0..28 * w)
            .filter(|i| buf[i * 3..i * 3 + 3].iter().all(|c| *c < 100))
            .count();
        assert!(
            dark > 50,
            "{png:?}: caption text missing ({dark} dark pixels)"
        );
    }
    for svg in [&files.gantt_svg, &files.trajectories_svg] {
        let text = std::fs::read_to_string(svg).unwrap();
        assert!(text.contains("scene-1") && text.contains("<svg"), "{svg:?}");
    }
}

#[test]
fn a_recording_whose_observations_do_not_fit_the_scene_is_refused_not_a_panic() {
    let s = Scenario::load("scene-1").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    record_run(&s, &path, Vec::new());
    let mut rec = record::read(&path).unwrap();
    // A malformed recording: one step's observation lost a target.
    let (time, obs) = &mut rec.observations[6];
    obs.targets.pop();
    let time = *time;
    let (result, _) = replay(&s, &rec);
    let e = result.unwrap_err().to_string();
    assert!(
        e.contains(&format!("observation at t = {time} s"))
            && e.contains(&format!(
                "target slots, but scene `scene-1` has {} targets",
                s.targets.len()
            )),
        "{e}"
    );
}
