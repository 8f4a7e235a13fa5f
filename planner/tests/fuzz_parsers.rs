//! Property-based fuzzing of the planner's parsers of untrusted text and files: LTL formulas
//! and words (task submissions arrive over the bridges), scene TOML files and MCAP recordings.
//! None may panic on any input; a parsed formula or word prints to text that parses back to it.
//!
//! Each target runs a few thousand cases by default; `PROPTEST_CASES` sets the count of every
//! target for long runs (`PROPTEST_CASES=1000000 cargo test --workspace --features milp --test
//! fuzz_parsers -- <target>`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::Point2;
use planner::ltl::{self, Word};
use planner::online::{ExecutedSubtask, Observation, ReplanEvent, ReplanReason, RunReport};
use planner::record::{self, Recorder};
use planner::scene::{BUILTIN_SCENES, Scenario};
use proptest::prelude::*;
use proptest::sample::Index;

/// Cases per target: `PROPTEST_CASES` when set, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(default)
}

fn config(default: u32) -> ProptestConfig {
    ProptestConfig {
        cases: cases(default),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

// ---------------------------------------------------------------------------------------------
// LTL

/// Formula-ish text: operators, propositions, constants, parentheses and stray characters.
fn formula_text() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        4 => prop_oneof![
            Just("monitor_a"),
            Just("film_b"),
            Just("a"),
            Just("p_1"),
            Just("true"),
            Just("false"),
        ],
        4 => prop_oneof![
            Just("F"),
            Just("G"),
            Just("X"),
            Just("!"),
            Just("<>"),
            Just("[]"),
        ],
        3 => prop_oneof![
            Just("U"),
            Just("R"),
            Just("&"),
            Just("&&"),
            Just("|"),
            Just("||"),
            Just("->"),
            Just("<->"),
        ],
        3 => prop_oneof![Just("("), Just(")")],
        2 => prop_oneof![Just(" "), Just("\t"), Just("\n")],
        1 => prop_oneof![
            Just("Fa"),
            Just("monitor_"),
            Just("é"),
            Just("🦀"),
            Just("-"),
            Just("<"),
            Just("0"),
            Just("A"),
            Just("_"),
        ],
    ];
    prop::collection::vec(token, 0..14).prop_map(|t| t.concat())
}

/// Parse; a parsed formula prints to text that parses back to the same formula (and the same
/// text), and the co-safe pipeline and its automaton never panic.
fn check_formula(src: &str) {
    let f = match ltl::parse(src) {
        Ok(f) => f,
        Err(e) => {
            assert!(e.column() <= src.chars().count() + 1, "{e} in {src:?}");
            let _ = e.to_string();
            return;
        }
    };
    let printed = f.to_string();
    let back =
        ltl::parse(&printed).unwrap_or_else(|e| panic!("{src:?} printed as {printed:?}: {e}"));
    assert_eq!(back, f, "{src:?} printed as {printed:?}");
    assert_eq!(back.to_string(), printed);
    let _ = f.to_nnf();
    let Ok(cs) = ltl::parse_co_safe(src) else {
        return;
    };
    let _ = cs.to_string();
    if let Ok(dfa) = cs.automaton() {
        let _ = dfa.to_string();
        let n = cs.propositions().len();
        let word: Vec<ltl::Letter> = (0..4u64)
            .map(|i| ltl::Letter::from_bits((i * 0x5bd1_e995) & ((1u64 << n.min(63)) - 1)))
            .collect();
        let end = dfa.run(&word);
        assert!(end < dfa.states().len());
    }
}

fn word_text() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("{"),
        Just("}"),
        Just(","),
        Just(" "),
        Just("a"),
        Just("film_b"),
        Just("monitor_a"),
        Just("{}"),
        Just("é"),
        Just("1"),
    ];
    prop::collection::vec(token, 0..16).prop_map(|t| t.concat())
}

// ---------------------------------------------------------------------------------------------
// Scenes

/// One edit of a scene file, at the line or token level.
#[derive(Debug, Clone)]
enum SceneEdit {
    DeleteLine(Index),
    DuplicateLine(Index),
    SwapLines(Index, Index),
    /// Replace the `nth` number of the file.
    Number(Index, &'static str),
    /// Replace the `nth` quoted string of the file.
    Text(Index, &'static str),
    Truncate(Index),
    Insert(Index, &'static str),
}

fn scene_edits() -> impl Strategy<Value = Vec<SceneEdit>> {
    let number = prop_oneof![
        Just("nan"),
        Just("inf"),
        Just("-inf"),
        Just("-1"),
        Just("0"),
        Just("0.0"),
        Just("1e308"),
        Just("-1e308"),
        Just("5e-324"),
        Just("9223372036854775807"),
        Just("-9223372036854775808"),
        Just("18446744073709551616"),
        Just("2.5"),
        Just("1e400"),
        Just("[]"),
        Just("\"x\""),
    ];
    let text = prop_oneof![
        Just(""),
        Just("a"),
        Just("Ut1"),
        Just("a1"),
        Just("scout"),
        Just("F scout_s1"),
        Just("F (monitor_a & !film_a & F film_a)"),
        Just("(((((((("),
        Just("ß"),
        Just("piecewise"),
        Just("smooth"),
        Just("static"),
        Just("air"),
        Just("ground"),
    ];
    let insert = prop_oneof![
        Just("[[robots]]\nname = \"Z\"\ntype = \"Ut\"\nposition = [1.0, 1.0]\n"),
        Just("[[tasks]]\nname = \"t\"\nformula = \"F monitor_a1\"\n"),
        Just("[params]\n"),
        Just("x = 1\n"),
        Just("]]"),
        Just("\""),
        Just("\"\"\""),
        Just("#"),
        Just("{"),
    ];
    let edit = prop_oneof![
        1 => any::<Index>().prop_map(SceneEdit::DeleteLine),
        1 => any::<Index>().prop_map(SceneEdit::DuplicateLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| SceneEdit::SwapLines(a, b)),
        3 => (any::<Index>(), number).prop_map(|(i, n)| SceneEdit::Number(i, n)),
        2 => (any::<Index>(), text).prop_map(|(i, t)| SceneEdit::Text(i, t)),
        1 => any::<Index>().prop_map(SceneEdit::Truncate),
        1 => (any::<Index>(), insert).prop_map(|(i, t)| SceneEdit::Insert(i, t)),
    ];
    prop::collection::vec(edit, 1..5)
}

/// A byte range `start..end` of a text.
type Span = (usize, usize);

/// Byte ranges of the numbers and of the quoted strings (contents) of a TOML text.
fn tokens(text: &str) -> (Vec<Span>, Vec<Span>) {
    let b = text.as_bytes();
    let (mut numbers, mut strings) = (Vec::new(), Vec::new());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'#' => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'"' => {
                let start = i + 1;
                i += 1;
                while i < b.len() && b[i] != b'"' && b[i] != b'\n' {
                    i += 1;
                }
                strings.push((start, i));
                i += 1;
            }
            c if c.is_ascii_digit()
                || (c == b'-' && b.get(i + 1).is_some_and(u8::is_ascii_digit)) =>
            {
                let start = i;
                i += 1;
                while i < b.len() && (b[i].is_ascii_alphanumeric() || b"._+-".contains(&b[i])) {
                    i += 1;
                }
                numbers.push((start, i));
            }
            _ => i += 1,
        }
    }
    (numbers, strings)
}

fn edit_scene(text: &str, edits: &[SceneEdit]) -> String {
    let mut s = text.to_string();
    for e in edits {
        let lines: Vec<&str> = s.split_inclusive('\n').collect();
        let n = lines.len().max(1);
        let (numbers, strings) = tokens(&s);
        s = match e {
            SceneEdit::DeleteLine(i) => {
                let k = i.index(n);
                lines
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != k)
                    .map(|(_, l)| *l)
                    .collect()
            }
            SceneEdit::DuplicateLine(i) => {
                let k = i.index(n);
                let mut out = String::new();
                for (j, l) in lines.iter().enumerate() {
                    out.push_str(l);
                    if j == k {
                        out.push_str(l);
                    }
                }
                out
            }
            SceneEdit::SwapLines(a, b) => {
                let mut l = lines.clone();
                if !l.is_empty() {
                    l.swap(a.index(n), b.index(n));
                }
                l.concat()
            }
            SceneEdit::Number(i, v) | SceneEdit::Text(i, v) => {
                let list = if matches!(e, SceneEdit::Number(..)) {
                    &numbers
                } else {
                    &strings
                };
                if list.is_empty() {
                    continue;
                }
                let (a, b) = list[i.index(list.len())];
                format!("{}{v}{}", &s[..a], &s[b..])
            }
            SceneEdit::Truncate(i) => {
                let mut k = i.index(s.len() + 1);
                while !s.is_char_boundary(k) {
                    k -= 1;
                }
                s[..k].to_string()
            }
            SceneEdit::Insert(i, t) => {
                let k = i.index(n);
                let mut l: Vec<&str> = lines.clone();
                l.insert(k.min(l.len()), t);
                l.concat()
            }
        };
    }
    s
}

fn check_scene(text: &str) {
    match Scenario::from_toml_str(text, "fuzz.toml") {
        Ok(s) => {
            // A scene that parses is usable: its lookups and its display.
            let _ = format!("{s:?}");
            for r in &s.robots {
                assert!(s.robot_index(&r.name).is_some());
            }
        }
        Err(e) => assert!(e.to_string().starts_with("fuzz.toml"), "{e}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Recordings

/// A file of this test's own, one per test thread (the targets run in parallel), removed after
/// each use: in memory under `/dev/shm` where there is one (rewriting a file on disk costs a
/// flush per case), else under cargo's scratch directory for integration tests.
fn scratch(name: &str) -> PathBuf {
    let shm = Path::new("/dev/shm");
    let dir = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
    };
    let id = format!("{:?}", std::thread::current().id());
    let id: String = id.chars().filter(char::is_ascii_alphanumeric).collect();
    dir.join(format!(
        "umbrella-fuzz-parsers-{}-{name}-{id}.mcap",
        std::process::id()
    ))
}

fn report() -> RunReport {
    RunReport {
        scene: "lab".into(),
        average_makespan: 12.5,
        task_average_makespan: 12.5,
        subtasks_completed: 1,
        subtasks_total: 2,
        trace_accepted: false,
        replans: vec![ReplanEvent {
            time: 0.0,
            reason: ReplanReason::Initial,
            adopted: true,
            nodes: 40,
            eta_new: 20.0,
            mean_new: 18.0,
            eta_current: f64::INFINITY,
            mean_current: f64::INFINITY,
            pending: 2,
            search_s: 0.01,
        }],
        completion_times: BTreeMap::from([("t".to_string(), 12.5)]),
        executed: vec![ExecutedSubtask {
            proposition: "scout_s1".into(),
            task: "t".into(),
            start: 3.0,
            end: 12.5,
            robots: vec!["Ut1".into()],
        }],
        end_time: 20.0,
        failures: vec![("Ui2".into(), 7.5)],
        held: Vec::new(),
        coverage: vec![("a1".into(), 0.9)],
        joint_coverage: vec![],
        adaptive_delta: vec![],
        robot_tracks: vec![],
        target_tracks: vec![],
    }
}

/// A short recording of the `lab` scene as the recorder writes it.
fn valid_recording() -> &'static [u8] {
    static REC: OnceLock<Vec<u8>> = OnceLock::new();
    REC.get_or_init(|| {
        let s = Scenario::load("lab").unwrap();
        let path = scratch("base");
        let meta = BTreeMap::from([(
            record::meta::SCENE_TOML.to_string(),
            planner::scene::builtin_source("lab").unwrap().to_string(),
        )]);
        let mut r = Recorder::create(&path, &s, &meta).unwrap();
        for k in 0..3 {
            let t = k as f64 * s.params.dt;
            let obs = Observation {
                robots: s.robots.iter().map(|r| Some(r.initial)).collect(),
                targets: vec![Some(Point2::new(1.0, 2.0)), None],
                events: vec![],
                failures: if k == 2 { vec![3] } else { vec![] },
                submissions: vec![("x".into(), "F scout_s1".into(), 1.0)],
                cancellations: vec![],
            };
            r.observation(t, &obs).unwrap();
            r.dispatch(t, &vec![planner::online::Command::Idle; s.robots.len()])
                .unwrap();
            r.log(t, 1, "step").unwrap();
        }
        r.finish(Some(&report())).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        bytes
    })
}

#[derive(Debug, Clone)]
struct Edit {
    kind: u8,
    at: Index,
    value: u64,
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(
        (any::<u8>(), any::<Index>(), any::<u64>()).prop_map(|(kind, at, value)| Edit {
            kind,
            at,
            value,
        }),
        1..6,
    )
}

/// Bit flips, overwrites, truncation, insertion, deletion and little-endian boundary values
/// (MCAP lengths are u32/u64 LE).
fn mutate(input: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut v = input.to_vec();
    for e in edits {
        if v.is_empty() {
            v.push(e.value as u8);
            continue;
        }
        let i = e.at.index(v.len());
        match e.kind % 8 {
            0 => v[i] ^= 1 << (e.value % 8),
            1 => v[i] = e.value as u8,
            2 => v.truncate(i),
            3 => {
                let bytes = e.value.to_le_bytes();
                for k in 0..(e.value % 16) as usize {
                    v.insert(i, bytes[k % 8]);
                }
            }
            4 => {
                let n = ((e.value % 16) as usize).min(v.len() - i);
                v.drain(i..i + n);
            }
            _ => {
                let w = [1usize, 2, 4, 8][(e.value % 4) as usize];
                if v.len() >= w {
                    let i = i.min(v.len() - w);
                    let val: u64 = match (e.value >> 2) % 5 {
                        0 => 0,
                        1 => u64::MAX,
                        2 => 1 << (w * 8 - 1),
                        3 => (e.value >> 8) % 300,
                        _ => e.value >> 5,
                    };
                    v[i..i + w].copy_from_slice(&val.to_le_bytes()[..w]);
                }
            }
        }
    }
    v
}

/// Read a recording from bytes: never panics; errors name the file; what reads is usable.
fn check_recording(path: &Path, bytes: &[u8]) {
    /// Removes the file however the check ends (a failing case panics).
    struct Remove<'a>(&'a Path);
    impl Drop for Remove<'_> {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(self.0);
        }
    }
    std::fs::write(path, bytes).unwrap();
    let _remove = Remove(path);
    let name = path.display().to_string();
    let (rec, err) = record::read_lenient(path).expect("the file exists");
    if let Some(e) = err {
        assert!(e.to_string().contains(&name), "{e}");
    }
    // The scene text is fuzzed on its own; parse it here only when the damage reached it.
    let scene = rec
        .metadata
        .get(record::meta::SCENE_TOML)
        .map(String::as_str);
    if scene.is_some_and(|t| Some(t) != planner::scene::builtin_source("lab")) {
        let _ = rec.scenario();
    }
    if let Err(e) = rec.run_report() {
        assert!(e.to_string().contains(&name), "{e}");
    }
    let _ = rec.meta(record::meta::SCENE);
}

/// Arbitrary JSON (shallow), for the message payloads of a well-formed file.
fn json() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::{Value, json};
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(|i| json!(i)),
        any::<f64>().prop_map(|f| json!(f)),
        Just(json!(u64::MAX)),
        "[a-z_]{0,6}".prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        let key = prop_oneof![
            Just("time"),
            Just("robots"),
            Just("targets"),
            Just("events"),
            Just("failures"),
            Just("submissions"),
            Just("cancellations"),
            Just("poses"),
            Just("position"),
            Just("x"),
            Just("y"),
            Just("name"),
            Just("formula"),
            Just("priority"),
            Just("replans"),
            Just("executed"),
            Just("completion_times"),
            Just("reason"),
            Just("scene"),
        ];
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::btree_map(key, inner, 0..5).prop_map(|m| {
                Value::Object(m.into_iter().map(|(k, v)| (k.to_string(), v)).collect())
            }),
        ]
    })
}

/// A well-formed MCAP file whose messages on the recorder's topics hold `payloads`.
fn recording_with(payloads: &[(usize, serde_json::Value)]) -> Vec<u8> {
    use record::topics;
    let all = [
        topics::OBSERVATION,
        topics::DISPATCH,
        topics::EVENT,
        topics::FORECAST,
        topics::PLAN,
        topics::REPORT,
        topics::ROBOTS,
        topics::TARGETS,
    ];
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(&mut out)
            .unwrap();
        let meta = mcap::records::Metadata {
            name: record::METADATA_NAME.into(),
            metadata: BTreeMap::from([
                ("scene".to_string(), "lab".to_string()),
                (
                    record::meta::SCENE_TOML.to_string(),
                    planner::scene::builtin_source("lab").unwrap().to_string(),
                ),
            ]),
        };
        w.write_metadata(&meta).unwrap();
        let ids: Vec<u16> = all
            .iter()
            .map(|t| w.add_channel(0, t, "json", &BTreeMap::new()).unwrap())
            .collect();
        for (seq, (topic, v)) in payloads.iter().enumerate() {
            let header = mcap::records::MessageHeader {
                channel_id: ids[topic % ids.len()],
                sequence: seq as u32,
                log_time: seq as u64,
                publish_time: seq as u64,
            };
            w.write_to_known_channel(&header, v.to_string().as_bytes())
                .unwrap();
        }
        w.finish().unwrap();
    }
    out.into_inner()
}

proptest! {
    #![proptest_config(config(5_000))]

    /// Formula-ish token soup through the parser, the printer and the automaton construction.
    #[test]
    fn ltl_formulas_never_panic_and_print_back(src in formula_text()) {
        check_formula(&src);
    }

    /// Arbitrary text through the formula parser.
    #[test]
    fn ltl_arbitrary_text_never_panics(src in "\\PC{0,24}") {
        check_formula(&src);
    }

    /// Words (`{a}{b,c}`) parse or fail cleanly; a parsed word prints back to itself.
    #[test]
    fn ltl_words_never_panic_and_print_back(src in word_text()) {
        if let Ok(w) = Word::parse(&src) {
            let printed = w.to_string();
            let back = Word::parse(&printed).expect("a printed word parses");
            assert_eq!(back.to_string(), printed);
            assert_eq!(back.len(), w.len());
        }
    }

    /// Edited embedded scenes: parse into a scene or fail with an error that names the file.
    #[test]
    fn edited_scenes_never_panic(which in any::<Index>(), e in scene_edits()) {
        let (_, text) = BUILTIN_SCENES[which.index(BUILTIN_SCENES.len())];
        check_scene(&edit_scene(text, &e));
    }

    /// Arbitrary bytes as a scene file.
    #[test]
    fn arbitrary_scene_text_never_panics(data in prop::collection::vec(any::<u8>(), 0..200)) {
        check_scene(&String::from_utf8_lossy(&data));
    }

}

proptest! {
    // Each case writes and reads a file: fewer cases by default.
    #![proptest_config(config(2_000))]

    /// Mutated recordings: read up to the damage, or fail naming the file.
    #[test]
    fn mutated_recordings_never_panic(e in edits()) {
        check_recording(&scratch("mutated"), &mutate(valid_recording(), &e));
    }

    /// Recordings truncated anywhere.
    #[test]
    fn truncated_recordings_never_panic(at in any::<Index>()) {
        let rec = valid_recording();
        check_recording(&scratch("truncated"), &rec[..at.index(rec.len())]);
    }

    /// Well-formed files whose messages carry arbitrary JSON.
    #[test]
    fn recordings_with_odd_messages_never_panic(
        payloads in prop::collection::vec((any::<usize>(), json()), 0..6)
    ) {
        check_recording(&scratch("json"), &recording_with(&payloads));
    }
}

#[test]
fn the_valid_inputs_are_valid() {
    // The mutation bases must parse, or the mutated targets test nothing.
    for (name, text) in BUILTIN_SCENES {
        Scenario::from_toml_str(text, name).unwrap();
    }
    let path = scratch("check");
    std::fs::write(&path, valid_recording()).unwrap();
    let rec = record::read(&path);
    let _ = std::fs::remove_file(&path);
    let rec = rec.unwrap();
    assert_eq!(rec.observations.len(), 3);
    assert_eq!(rec.run_report().unwrap().average_makespan, 12.5);
    check_formula("F (monitor_a & !film_a & F film_a)");
    assert!(ltl::parse("F (monitor_a & !film_a & F film_a)").is_ok());
    let (numbers, strings) = tokens(BUILTIN_SCENES[0].1);
    assert!(numbers.len() > 20 && strings.len() > 20);
}
