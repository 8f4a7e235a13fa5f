//! R-posets of the paper's tasks and of small general formulas, induced words and traces.

use planner::ltl::{CoSafe, parse_co_safe};
use planner::poset::{
    Guarantee, PosetError, RPoset, TraceEntry, check_trace, split_proposition, trace_word,
};

fn task(src: &str) -> CoSafe {
    parse_co_safe(src).unwrap_or_else(|e| panic!("`{src}`: {e}"))
}

fn poset(src: &str) -> RPoset {
    RPoset::for_formula(&task(src), 0).unwrap_or_else(|e| panic!("`{src}`: {e}"))
}

fn labels(p: &RPoset) -> Vec<String> {
    p.subtasks.iter().map(|s| s.label()).collect()
}

/// Every schedule with integer starts in `0..4` and durations in `1..=3` that respects the
/// poset, checked by brute force (independent of the verifier inside the library).
fn all_small_schedules(n: usize) -> Vec<Vec<(f64, f64)>> {
    let mut schedules = vec![Vec::new()];
    for _ in 0..n {
        schedules = schedules
            .into_iter()
            .flat_map(|s: Vec<(f64, f64)>| {
                (0..4).flat_map(move |start| {
                    let s = s.clone();
                    (1..=3).map(move |d| {
                        let mut s = s.clone();
                        s.push((start as f64, (start + d) as f64));
                        s
                    })
                })
            })
            .collect();
    }
    schedules
}

fn trace_of(p: &RPoset, times: &[(f64, f64)]) -> Vec<TraceEntry> {
    p.subtasks
        .iter()
        .zip(times)
        .map(|(s, &(start, end))| TraceEntry::new(s.props.clone(), start, end))
        .collect()
}

/// Brute force: all small schedules respecting `p` are accepted; and removing any single
/// relation admits a small schedule that is rejected (the relations are all needed).
fn assert_sound_and_minimal(src: &str, p: &RPoset) {
    let formulas = [task(src)];
    let schedules = all_small_schedules(p.len());
    let rejected = |q: &RPoset| {
        schedules
            .iter()
            .find(|t| q.is_respected_by(t) && !check_trace(&formulas, &trace_of(q, t)).unwrap())
            .cloned()
    };
    assert_eq!(
        rejected(p),
        None,
        "`{src}`: a schedule respecting\n{p}is rejected"
    );
    for k in 0..p.precedence.len() {
        let mut weaker = p.clone();
        let (i, j) = weaker.precedence.remove(k);
        // Keep the closure: drop only relations not implied by the others.
        let implied = weaker
            .precedence
            .iter()
            .any(|&(a, b)| a == i && weaker.precedes(b, j));
        if !implied {
            assert!(
                rejected(&weaker).is_some(),
                "`{src}`: {i} <= {j} is not needed"
            );
        }
    }
    for k in 0..p.exclusion.len() {
        let mut weaker = p.clone();
        let (i, j) = weaker.exclusion.remove(k);
        assert!(
            rejected(&weaker).is_some(),
            "`{src}`: {i} != {j} is not needed"
        );
    }
}

#[test]
fn patrol_is_one_subtask() {
    let p = poset("F patrol_s1");
    assert_eq!(labels(&p), ["patrol_s1"]);
    assert!(p.precedence.is_empty() && p.exclusion.is_empty());
    assert_eq!(p.guarantee, Guarantee::Interleaved);
    assert_eq!(p.subtasks[0].proposition(), Some("patrol_s1"));
    assert_eq!(labels(&poset("F scout_s1")), ["scout_s1"]);
}

#[test]
fn monitor_precedes_and_excludes_film() {
    for (src, first, second) in [
        ("F (monitor_a & !film_a & F film_a)", "monitor_a", "film_a"),
        (
            "F (track_f & !intercept_f & F intercept_f)",
            "track_f",
            "intercept_f",
        ),
    ] {
        let p = poset(src);
        assert_eq!(labels(&p), [first, second]);
        assert_eq!(p.precedence, [(0, 1)]);
        assert_eq!(p.exclusion, [(0, 1)]);
        assert_eq!(p.predecessors(1), [0]);
        assert_eq!(p.successors(0), [1]);
        assert!(p.is_ready(0, &|_| false));
        assert!(!p.is_ready(1, &|_| false));
        assert!(p.is_ready(1, &|i| i == 0));
        assert!(p.excludes(1, 0));
        assert_sound_and_minimal(src, &p);
    }
}

#[test]
fn arrest_and_rescue_are_unrelated() {
    let p = poset("F arrest_s3 & F rescue_e");
    assert_eq!(labels(&p), ["arrest_s3", "rescue_e"]);
    assert!(p.precedence.is_empty() && p.exclusion.is_empty());
    assert_sound_and_minimal("F arrest_s3 & F rescue_e", &p);
}

/// Formula, subtask labels, precedence, exclusion.
type Expected = (
    &'static str,
    &'static [&'static str],
    &'static [Pair],
    &'static [Pair],
);
type Pair = (usize, usize);

#[test]
fn general_formulas() {
    let cases: [Expected; 9] = [
        ("!b U a", &["a"], &[], &[]),
        ("F (a & X F b)", &["a", "b"], &[(0, 1)], &[(0, 1)]),
        ("F a & F b & F c", &["a", "b", "c"], &[], &[]),
        ("(F a) | (F b)", &["a"], &[], &[]),
        (
            "F (a & F (b & F c))",
            &["a", "b", "c"],
            &[(0, 1), (0, 2), (1, 2)],
            &[],
        ),
        ("F (a & b)", &["a & b"], &[], &[]),
        ("(!b U a) & F b", &["a", "b"], &[(0, 1)], &[]),
        ("F (a & !b) & F b", &["a", "b"], &[], &[(0, 1)]),
        ("X F a", &["a", "a"], &[], &[(0, 1)]),
    ];
    for (src, subtasks, precedence, exclusion) in cases {
        let p = poset(src);
        assert_eq!(labels(&p), subtasks, "`{src}`");
        assert_eq!(p.precedence, precedence, "`{src}`");
        assert_eq!(p.exclusion, exclusion, "`{src}`");
        assert_eq!(p.guarantee, Guarantee::Interleaved, "`{src}`");
        assert_sound_and_minimal(src, &p);
    }
    assert_eq!(poset("F (a & b)").subtasks[0].props, ["a", "b"]);
    assert_eq!(poset("F (a & b)").subtasks[0].proposition(), None);
}

#[test]
fn equal_start_times_are_allowed_where_safe() {
    // `!b U a` then `b`: starting together is fine because `a` holds in the first letter.
    let formulas = [task("(!b U a) & F b")];
    let trace = [
        TraceEntry::new(["a"], 0.0, 2.0),
        TraceEntry::new(["b"], 0.0, 1.0),
    ];
    assert!(check_trace(&formulas, &trace).unwrap());
    // `monitor_a` and `film_a` starting together is not, which is why they are exclusive.
    let formulas = [task("F (monitor_a & !film_a & F film_a)")];
    let trace = [
        TraceEntry::new(["monitor_a"], 0.0, 2.0),
        TraceEntry::new(["film_a"], 0.0, 1.0),
    ];
    assert!(!check_trace(&formulas, &trace).unwrap());
}

#[test]
fn guarantees_alone_and_refusals() {
    let p = poset("a U b");
    assert_eq!(labels(&p), ["b"]);
    assert_eq!(p.guarantee, Guarantee::Alone);
    assert!(poset("true").is_empty());
    for src in ["X a", "a & X b"] {
        let e = RPoset::for_formula(&task(src), 3).unwrap_err();
        assert!(
            matches!(e, PosetError::NoGuaranteedPoset { task: 3, .. }),
            "{e}"
        );
        assert!(e.to_string().contains(src), "{e}");
    }
    let e = RPoset::for_formula(&task("F false"), 0).unwrap_err();
    assert!(matches!(e, PosetError::Unsatisfiable { .. }), "{e}");
    // Nine independent goals fit in eight subtasks by doing two of them together ...
    let nine = (0..9)
        .map(|i| format!("F p{i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    let p = poset(&nine);
    assert_eq!(p.len(), 8);
    assert_eq!(p.subtasks.iter().map(|s| s.props.len()).sum::<usize>(), 9);
    // ... nine goals in strict sequence do not.
    let chain = (0..9).rev().fold(String::from("true"), |rest, i| {
        format!("F (p{i} & X {rest})")
    });
    let e = RPoset::for_formula(&task(&chain), 0).unwrap_err();
    assert!(
        matches!(e, PosetError::TooManySubtasks { limit: 8, .. }),
        "{e}"
    );
    let eight = (0..8)
        .map(|i| format!("F p{i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    assert_eq!(poset(&eight).len(), 8);
}

#[test]
fn team_poset_concatenates_tasks() {
    let tasks = [
        task("F patrol_s1"),
        task("F (monitor_a & !film_a & F film_a)"),
        task("F arrest_s3 & F rescue_e"),
    ];
    let team = RPoset::team(&tasks).unwrap();
    assert_eq!(
        labels(&team),
        ["patrol_s1", "monitor_a", "film_a", "arrest_s3", "rescue_e"]
    );
    let owners: Vec<usize> = team.subtasks.iter().map(|s| s.task).collect();
    assert_eq!(owners, [0, 1, 1, 2, 2]);
    assert!(team.subtasks.iter().enumerate().all(|(i, s)| s.id == i));
    assert_eq!(team.precedence, [(1, 2)]);
    assert_eq!(team.exclusion, [(1, 2)]);
    assert_eq!(team.guarantee, Guarantee::Interleaved);

    let clash =
        RPoset::team(&[task("F film_a"), task("F (monitor_a & !film_a & F film_a)")]).unwrap();
    assert_eq!(clash.guarantee, Guarantee::NotGuaranteed);
    let alone = RPoset::team(&[task("F a"), task("b U c")]).unwrap();
    assert_eq!(alone.guarantee, Guarantee::NotGuaranteed);
    assert!(RPoset::team(&[]).unwrap().is_empty());
    let e = RPoset::team(&[task("F a"), task("X b")]).unwrap_err();
    assert!(
        matches!(e, PosetError::NoGuaranteedPoset { task: 1, .. }),
        "{e}"
    );
}

#[test]
fn induced_words() {
    let w = trace_word(&[
        TraceEntry::new(["monitor_a"], 0.0, 2.0),
        TraceEntry::new(["patrol_s1"], 1.0, 4.0),
        TraceEntry::new(["film_a"], 3.0, 5.0),
    ])
    .unwrap();
    assert_eq!(
        w.to_string(),
        "{monitor_a}{monitor_a,patrol_s1}{patrol_s1}{film_a,patrol_s1}{film_a}"
    );
    let gap = trace_word(&[
        TraceEntry::new(["a"], 0.0, 1.0),
        TraceEntry::new(["b"], 2.0, 3.0),
    ])
    .unwrap();
    assert_eq!(gap.to_string(), "{a}{}{b}");
    let joint = trace_word(&[TraceEntry::new(["a", "b"], 5.0, 6.0)]).unwrap();
    assert_eq!(joint.to_string(), "{a,b}");
    assert!(trace_word(&[]).unwrap().is_empty());
    for bad in [
        (1.0, 1.0),
        (2.0, 1.0),
        (f64::NAN, 1.0),
        (0.0, f64::INFINITY),
    ] {
        let e = trace_word(&[
            TraceEntry::new(["a"], 0.0, 1.0),
            TraceEntry::new(["b"], bad.0, bad.1),
        ])
        .unwrap_err();
        assert!(
            matches!(e, PosetError::InvalidInterval { index: 1, .. }),
            "{e}"
        );
    }
}

#[test]
fn paper_mission_trace() {
    let tasks = [
        task("F patrol_s1"),
        task("F (monitor_a & !film_a & F film_a)"),
    ];
    let good = [
        TraceEntry::new(["patrol_s1"], 0.0, 3.0),
        TraceEntry::new(["monitor_a"], 0.5, 2.0),
        TraceEntry::new(["film_a"], 2.0, 4.0),
    ];
    assert!(check_trace(&tasks, &good).unwrap());
    let overlapping = [
        TraceEntry::new(["patrol_s1"], 0.0, 3.0),
        TraceEntry::new(["monitor_a"], 0.5, 2.0),
        TraceEntry::new(["film_a"], 0.5, 4.0),
    ];
    assert!(!check_trace(&tasks, &overlapping).unwrap());
}

#[test]
fn schedules_are_checked_against_relations() {
    let p = poset("F (monitor_a & !film_a & F film_a)");
    assert!(p.is_respected_by(&[(0.0, 1.0), (1.0, 2.0)]));
    assert!(!p.is_respected_by(&[(0.0, 1.5), (1.0, 2.0)]));
    assert!(!p.is_respected_by(&[(1.0, 2.0), (0.0, 1.0)]));
    assert!(!p.is_respected_by(&[(0.0, 1.0)]));
    assert!(!p.is_respected_by(&[(0.0, 0.0), (1.0, 2.0)]));
}

#[test]
fn propositions_split_into_collaboration_and_target() {
    let known = ["monitor", "film", "monitor_x", "patrol"];
    assert_eq!(
        split_proposition("monitor_a", &known),
        Some(("monitor", "a"))
    );
    assert_eq!(
        split_proposition("patrol_s1", &known),
        Some(("patrol", "s1"))
    );
    assert_eq!(
        split_proposition("monitor_x_a", &known),
        Some(("monitor_x", "a"))
    );
    assert_eq!(split_proposition("film_", &known), None);
    assert_eq!(split_proposition("filma", &known), None);
    assert_eq!(split_proposition("rescue_e", &known), None);
    assert_eq!(split_proposition("a", &known), None);
}
