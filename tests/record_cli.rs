//! End-to-end tests of run recording: `umbrella run` writes `run.mcap`, plots and a summary;
//! Python's official `mcap` reader decodes every channel and agrees with the summary;
//! `umbrella replay` reproduces the run (and exits non-zero on a tampered copy);
//! `umbrella report` regenerates the outputs; damaged input gives a clear error.
//!
//! The Python peer (`mcap`, from scripts/install-test-deps.sh) is required under CI; without
//! it the Python checks print "skipped: …" elsewhere (`test_support::require_peer`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn umbrella(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args(args)
        .output()
        .expect("the umbrella binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn ok(args: &[&str]) -> Output {
    let o = umbrella(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    o
}

/// A scene-1 run into `dir` (iteration cap 40: fast and machine-independent).
fn recorded_run(dir: &Path, extra: &[&str]) -> Value {
    let out = dir.to_str().unwrap();
    let mut args = vec![
        "run",
        "--iterations",
        "40",
        "--predictor",
        "cv",
        "--json",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    let o = ok(&args);
    serde_json::from_slice(&o.stdout).expect("summary JSON on stdout")
}

fn python_mcap() -> Option<PathBuf> {
    let found = Command::new("python3")
        .args(["-c", "import mcap.reader, mcap.writer"])
        .output()
        .is_ok_and(|o| o.status.success());
    test_support::require_peer(
        found.then(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py")),
        "python3 with the PyPI `mcap` package",
        "pip install mcap (scripts/install-test-deps.sh)",
    )
}

fn python(script: &Path, args: &[&Path]) -> Output {
    Command::new("python3")
        .arg(script)
        .args(args)
        .output()
        .expect("python3 runs")
}

#[test]
fn run_records_every_channel_and_python_mcap_agrees_with_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let summary = recorded_run(dir.path(), &["--fail", "Gf2@40"]);
    for f in [
        "run.mcap",
        "gantt.svg",
        "gantt.png",
        "trajectories.svg",
        "trajectories.png",
        "summary.json",
    ] {
        let p = dir.path().join(f);
        assert!(p.metadata().is_ok_and(|m| m.len() > 100), "{f} written");
    }
    let on_disk: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(on_disk, summary, "stdout and summary.json agree");
    let messages = summary["recording"]["messages"].as_object().unwrap();
    assert_eq!(messages.len(), 12, "every channel listed: {messages:?}");
    assert_eq!(summary["recording"]["messages"]["/umbrella/report"], 1);
    assert_eq!(summary["failures"][0][0], "Gf2");

    let Some(py) = python_mcap() else { return };
    let o = python(
        &py.join("check_mcap.py"),
        &[
            &dir.path().join("run.mcap"),
            &dir.path().join("summary.json"),
        ],
    );
    assert!(
        o.status.success(),
        "Python check failed: {}{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    assert!(text(&o.stdout).starts_with("ok: "), "{}", text(&o.stdout));
}

#[test]
fn replay_reproduces_a_recorded_run_of_either_version_and_fails_on_a_tampered_copy() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let summary = recorded_run(&run_dir, &["--fail", "U4@70"]);
    let file = run_dir.join("run.mcap");
    let replay_dir = dir.path().join("replay");
    let o = ok(&[
        "replay",
        file.to_str().unwrap(),
        "--out",
        replay_dir.to_str().unwrap(),
        "--json",
    ]);
    let outcome: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(outcome["divergence_count"], 0, "{outcome:#}");
    assert_eq!(
        outcome["replans"].as_u64().unwrap() as usize,
        summary["replans"].as_array().unwrap().len()
    );
    assert_eq!(
        outcome["steps"],
        summary["recording"]["messages"]["/umbrella/observation"]
    );
    // The replay leaves its own recording and the same plan outcome.
    let replayed: Value =
        serde_json::from_slice(&std::fs::read(replay_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(replayed["average_makespan"], summary["average_makespan"]);
    assert_eq!(replayed["executed"], summary["executed"]);
    assert!(replay_dir.join("run.mcap").exists());

    let Some(py) = python_mcap() else { return };
    let tampered = dir.path().join("tampered.mcap");
    let o = python(&py.join("tamper_mcap.py"), &[&file, &tampered]);
    assert!(o.status.success(), "tamper: {}", text(&o.stderr));
    let o = umbrella(&[
        "replay",
        tampered.to_str().unwrap(),
        "--out",
        dir.path().join("replay2").to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "a divergence is a failure at run time"
    );
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(
        out.contains("1 DIFFERENCES") && out.contains("event differs in nodes"),
        "{out}"
    );
    assert!(err.contains("diverged"), "{err}");

    // The replay rebuilds the run from the recorded configuration, never from the arguments:
    // arguments no command line accepts (a flag renamed since) change nothing…
    // …and a version-1 recording, which has only its arguments, is rebuilt from those. Version
    // 1 searched without transpositions or polish, sampled disc offsets, rolled out
    // uniformly and executed rendezvous legs, so its stand-in is a run that did.
    let v1_dir = dir.path().join("run-v1");
    let v1_summary = recorded_run(
        &v1_dir,
        &[
            "--fail",
            "U4@70",
            "--no-transpositions",
            "--no-polish",
            "--sampling",
            "disc",
            "--rollout",
            "uniform",
            "--execution",
            "rendezvous",
        ],
    );
    let v1_file = v1_dir.join("run.mcap");
    for (mode, name, source, replans) in [
        (
            "--foreign-argv",
            "foreign",
            &file,
            outcome["replans"].clone(),
        ),
        (
            "--as-version-1",
            "v1",
            &v1_file,
            v1_summary["replans"].as_array().unwrap().len().into(),
        ),
    ] {
        let copy = dir.path().join(format!("{name}.mcap"));
        let o = python(
            &py.join("tamper_mcap.py"),
            &[source, &copy, Path::new(mode)],
        );
        assert!(o.status.success(), "{mode}: {}", text(&o.stderr));
        let o = ok(&[
            "replay",
            copy.to_str().unwrap(),
            "--out",
            dir.path().join(format!("replay-{name}")).to_str().unwrap(),
            "--json",
        ]);
        let again: Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(again["divergence_count"], 0, "{mode}: {again:#}");
        assert_eq!(again["replans"], replans, "{mode}");
    }
}

#[test]
fn report_regenerates_plots_and_summary_from_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    recorded_run(dir.path(), &[]);
    let original = std::fs::read(dir.path().join("summary.json")).unwrap();
    for f in [
        "gantt.svg",
        "gantt.png",
        "trajectories.svg",
        "trajectories.png",
        "summary.json",
    ] {
        std::fs::remove_file(dir.path().join(f)).unwrap();
    }
    ok(&["report", dir.path().to_str().unwrap()]);
    let again = std::fs::read(dir.path().join("summary.json")).unwrap();
    let (a, b): (Value, Value) = (
        serde_json::from_slice(&original).unwrap(),
        serde_json::from_slice(&again).unwrap(),
    );
    assert_eq!(a, b, "the regenerated summary equals the run's");
    for f in [
        "gantt.svg",
        "gantt.png",
        "trajectories.svg",
        "trajectories.png",
    ] {
        assert!(dir.path().join(f).exists(), "{f} regenerated");
    }
}

/// Exit code 2, one line on stderr containing every needle, no panic.
fn assert_clear_error(args: &[&str], needles: &[&str]) {
    let o = umbrella(args);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
}

#[test]
fn damaged_or_foreign_input_gives_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    recorded_run(dir.path(), &[]);
    let bytes = std::fs::read(dir.path().join("run.mcap")).unwrap();

    let cut_dir = dir.path().join("cut");
    std::fs::create_dir_all(&cut_dir).unwrap();
    let cut = cut_dir.join("run.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let cut_s = cut.to_str().unwrap();
    let out = dir.path().join("o").to_str().unwrap().to_string();
    assert_clear_error(&["replay", cut_s, "--out", &out], &[cut_s, "truncated"]);
    assert_clear_error(
        &["report", cut_dir.to_str().unwrap()],
        &[cut_s, "truncated"],
    );

    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap at all").unwrap();
    let junk_s = junk.to_str().unwrap();
    assert_clear_error(
        &["replay", junk_s, "--out", &out],
        &[junk_s, "not an MCAP file"],
    );
    assert_clear_error(&["report", junk_s], &[junk_s, "not an MCAP file"]);

    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    for b in &mut flipped[mid..mid + 64] {
        *b ^= 0xA5;
    }
    let bad = dir.path().join("flipped.mcap");
    std::fs::write(&bad, &flipped).unwrap();
    let bad_s = bad.to_str().unwrap();
    assert_clear_error(&["report", bad_s], &[bad_s]);

    for other in ["run.txt", "run.csv", "run"] {
        let p = dir.path().join(other);
        std::fs::write(&p, b"x").unwrap();
        assert_clear_error(
            &["replay", p.to_str().unwrap()],
            &["unsupported recording format"],
        );
    }
    assert_clear_error(
        &["report", dir.path().join("nowhere").to_str().unwrap()],
        &["nowhere"],
    );
}

#[test]
fn ctrl_c_ends_a_run_cleanly_and_keeps_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    // At 10× real time scene-1's mission (about 160 s) takes about 16 s of wall time, far
    // longer than the second or two before Ctrl-C.
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args([
            "run",
            "--iterations",
            "50",
            "--pace",
            "10",
            "--json",
            "--out",
        ])
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawns");
    // Wait until the run is under way (its recording exists and has grown since first seen:
    // the recorder is writing), then press Ctrl-C while the paced mission still runs.
    let recording = dir.path().join("run.mcap");
    let started = std::time::Instant::now();
    let size = || std::fs::metadata(&recording).map(|m| m.len()).ok();
    let mut first = None;
    loop {
        match (first, size()) {
            (None, Some(now)) => first = Some(now),
            (Some(at_first), Some(now)) if now > at_first => break,
            _ => {}
        }
        assert!(
            started.elapsed() < std::time::Duration::from_secs(60),
            "the run never recorded a step (recording size {:?})",
            size()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let kill = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(kill.success());
    let out = child.wait_with_output().expect("exits");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted by Ctrl-C"), "{err}");
    // The recording holds the steps before the interruption and is a readable MCAP file.
    let bytes = std::fs::read(dir.path().join("run.mcap")).expect("run.mcap is kept");
    assert!(bytes.len() > 1000, "{} bytes", bytes.len());
    assert_eq!(&bytes[..8], b"\x89MCAP0\r\n");
    assert_eq!(
        &bytes[bytes.len() - 8..],
        b"\x89MCAP0\r\n",
        "closed with a footer"
    );
}

fn python_foxglove_client() -> Option<PathBuf> {
    let found = Command::new("python3")
        .args([
            "-c",
            "import websockets.sync.client, jsonschema, mcap.reader",
        ])
        .output()
        .is_ok_and(|o| o.status.success());
    test_support::require_peer(
        found.then(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/foxglove_client.py")),
        "python3 with the PyPI `websockets`, `jsonschema` and `mcap` packages",
        "pip install websockets jsonschema mcap (scripts/install-test-deps.sh)",
    )
}

/// The official client of the original Foxglove WebSocket protocol (`foxglove.websocket.v1`,
/// npm `@foxglove/ws-protocol`) under node, installed in tests/js by the test command.
fn node_foxglove_client() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/js");
    let found = dir.join("node_modules/@foxglove/ws-protocol").is_dir()
        && dir.join("node_modules/ws").is_dir()
        && Command::new("node")
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success());
    test_support::require_peer(
        found.then(|| dir.join("foxglove_ws_client.mjs")),
        "node with the npm packages `@foxglove/ws-protocol` and `ws` in tests/js",
        "cd tests/js && npm ci (scripts/install-test-deps.sh)",
    )
}

/// Checks what one live-view client saw (`seen`, its `listen` JSON) against the run and its
/// recording.
fn check_live_view(who: &str, seen: &Value, checker: &Path, live: &Path, mcap: &Path) {
    assert_eq!(seen["errors"], serde_json::json!([]), "{who}: {seen}");
    let info = &seen["server_info"];
    assert!(
        info["name"].as_str().unwrap().contains("scene-1"),
        "{who}: {info}"
    );
    assert!(
        info["capabilities"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c == "time"),
        "{who}: {info}"
    );
    // The server's clock is mission time, moving forward.
    let times = &seen["times"];
    assert_eq!(times["monotonic"], true, "{who}: {times}");
    assert!(times["count"].as_u64().unwrap() > 10, "{who}: {times}");
    assert!(
        times["last"].as_u64().unwrap() > 10_000_000_000,
        "{who}: {times}"
    );
    // Robots, targets, forecasts, the plan and the scene map arrive live; the robots' poses
    // hold every robot of the scene.
    for topic in [
        "/robots",
        "/targets",
        "/forecasts",
        "/scene",
        "/umbrella/plan",
        "/map",
    ] {
        assert!(
            seen["seen"][topic]["count"].as_u64().unwrap_or(0) > 0,
            "{who}: no {topic} live: {seen}"
        );
    }
    // The static map is sent again every 2 s of wall time (for viewers that join late).
    assert!(
        seen["seen"]["/map"]["count"].as_u64().unwrap() >= 2,
        "{who}: {seen}"
    );
    let scene = ok(&["scene", "show", "scene-1", "--json"]);
    let scene: Value = serde_json::from_slice(&scene.stdout).expect("scene JSON");
    let robots = scene["robots"].as_array().expect("robots").len();
    assert_eq!(seen["seen"]["/robots"]["first_robots"], robots, "{who}");
    // The same channels as run.mcap, and every live message is one the recording holds.
    let checked = Command::new("python3")
        .arg(checker)
        .arg("check")
        .arg(live)
        .arg(mcap)
        .output()
        .expect("python3 runs");
    assert!(checked.status.success(), "{who}: {}", text(&checked.stderr));
    let verdict: Value = serde_json::from_slice(&checked.stdout).unwrap();
    assert_eq!(
        verdict["problems"],
        serde_json::json!([]),
        "{who}: {verdict}"
    );
    let advertised = verdict["advertised_topics"].as_array().unwrap();
    for topic in verdict["recorded_topics"].as_array().unwrap() {
        assert!(
            advertised.contains(topic),
            "{who}: {topic} is not advertised: {verdict}"
        );
    }
    eprintln!(
        "{who}: live view rates per mission second: {}",
        seen["rates_per_mission_s"]
    );
}

#[test]
fn foxglove_live_view_serves_both_protocol_generations_the_recordings_channels() {
    let Some(py_client) = python_foxglove_client() else {
        return;
    };
    let Some(js_client) = node_foxglove_client() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // At 20× real time scene-1's mission (about 160 s) lasts about 8 s: time for the clients to
    // connect and watch most of it. Port 0: a free port, printed on stderr.
    let mut run = Command::new(env!("CARGO_BIN_EXE_umbrella"))
        .args([
            "run",
            "--iterations",
            "40",
            "--predictor",
            "cv",
            "--pace",
            "20",
        ])
        .args(["--foxglove", ":0", "--json", "--out"])
        .arg(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawns");
    let stderr = run.stderr.take().unwrap();
    let (url_tx, url_rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(rest) = line.strip_prefix("live view: ") {
                let url = rest.split_whitespace().next().unwrap_or("").to_string();
                let _ = url_tx.send(url);
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let url = url_rx
        .recv_timeout(std::time::Duration::from_secs(120))
        .expect("the run prints the live view's URL");
    assert!(
        url.starts_with("ws://127.0.0.1:"),
        "binds to localhost: {url}"
    );
    // Both clients watch the same run at once: the SDK's subprotocol (Python `websockets`,
    // `foxglove.sdk.v1`) and the original one (the official JavaScript client,
    // `foxglove.websocket.v1`, as Lichtblick and older Foxglove Studio speak it).
    let py_live = dir.path().join("live-sdk.json");
    let js_live = dir.path().join("live-ws-protocol.json");
    let py = Command::new("python3")
        .arg(&py_client)
        .arg("listen")
        .arg(&url)
        .arg(&py_live)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let js = Command::new("node")
        .arg(&js_client)
        .arg(&url)
        .arg(&js_live)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("node runs");
    let py = py.wait_with_output().expect("the Python client exits");
    let js = js.wait_with_output().expect("the node client exits");
    let out = run.wait_with_output().expect("the run exits");
    let err = reader.join().unwrap();
    assert!(out.status.success(), "run failed: {err}");
    for (who, listened) in [
        ("python foxglove.sdk.v1", &py),
        ("node foxglove.websocket.v1", &js),
    ] {
        assert!(
            listened.status.success(),
            "{who} client failed: {}{}",
            text(&listened.stdout),
            text(&listened.stderr)
        );
    }
    let mcap = dir.path().join("run.mcap");
    let py_seen: Value = serde_json::from_slice(&std::fs::read(&py_live).unwrap()).unwrap();
    check_live_view(
        "python foxglove.sdk.v1",
        &py_seen,
        &py_client,
        &py_live,
        &mcap,
    );
    let js_seen: Value = serde_json::from_slice(&std::fs::read(&js_live).unwrap()).unwrap();
    assert_eq!(js_seen["subprotocol"], "foxglove.websocket.v1", "{js_seen}");
    check_live_view(
        "node foxglove.websocket.v1",
        &js_seen,
        &py_client,
        &js_live,
        &mcap,
    );
    // One server, two generations: the same channels and schemas for both.
    assert_eq!(py_seen["channels"], js_seen["channels"]);
}
