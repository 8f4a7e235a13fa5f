//! Good-prefix automata of the paper's formulas and of corner cases.

use planner::ltl::{AutomatonError, Dfa, Letter, StateKind, Word, parse_co_safe};

fn dfa(src: &str) -> Dfa {
    parse_co_safe(src)
        .unwrap_or_else(|e| panic!("`{src}`: {e}"))
        .automaton()
        .unwrap_or_else(|e| panic!("`{src}`: {e}"))
}

fn accepts(dfa: &Dfa, word: &str) -> bool {
    dfa.accepts_word(&Word::parse(word).unwrap_or_else(|e| panic!("{word}: {e}")))
}

fn check(src: &str, good: &[&str], bad: &[&str]) {
    let dfa = dfa(src);
    for w in good {
        assert!(accepts(&dfa, w), "`{src}` should accept {w}\n{dfa}");
    }
    for w in bad {
        assert!(!accepts(&dfa, w), "`{src}` should reject {w}\n{dfa}");
    }
}

#[test]
fn patrol_and_scout() {
    check(
        "F patrol_s1",
        &["{patrol_s1}", "{}{}{patrol_s1}", "{x}{patrol_s1,y}"],
        &["", "{}", "{patrol_s2}"],
    );
    check("F scout_s1", &["{scout_s1}{}"], &["{scout_s2}{}"]);
}

#[test]
fn monitor_then_film() {
    check(
        "F (monitor_a & !film_a & F film_a)",
        &[
            "{monitor_a}{film_a}",
            "{monitor_a}{monitor_a,film_a}",
            "{monitor_a}{}{}{film_a}",
            "{film_a}{monitor_a}{film_a}",
        ],
        &[
            "{monitor_a,film_a}",
            "{monitor_a,film_a}{monitor_a}",
            "{film_a}{monitor_a}",
            "{monitor_a}",
            "",
        ],
    );
    check(
        "F (track_f & !intercept_f & F intercept_f)",
        &["{track_f}{intercept_f}"],
        &["{intercept_f}{track_f}", "{track_f,intercept_f}"],
    );
}

#[test]
fn arrest_and_rescue_in_any_order() {
    check(
        "F arrest_s3 & F rescue_e",
        &[
            "{arrest_s3}{rescue_e}",
            "{rescue_e}{arrest_s3}",
            "{arrest_s3,rescue_e}",
            "{}{rescue_e}{}{arrest_s3}",
        ],
        &["{arrest_s3}", "{rescue_e}{rescue_e}", ""],
    );
}

#[test]
fn general_formulas() {
    check(
        "!b U a",
        &["{a}", "{}{a}", "{a,b}", "{}{}{a}{b}"],
        &["{b}{a}", "{}", ""],
    );
    check(
        "F (a & X F b)",
        &["{a}{b}", "{a}{}{b}", "{a,b}{a,b}"],
        &["{a,b}", "{b}{a}", "{a,b}{a}"],
    );
    check("F a & F b & F c", &["{c}{b}{a}", "{a,b,c}"], &["{a}{b}"]);
    check("(F a) | (F b)", &["{a}", "{b}"], &["{c}", ""]);
    check(
        "F (a & F (b & F c))",
        &["{a}{b}{c}", "{a,b,c}", "{a}{b,c}", "{a}{c}{b}{c}"],
        &["{c}{b}{a}", "{a}{c}{b}"],
    );
    check("F (a & b)", &["{a,b}"], &["{a}{b}"]);
    check("a U b", &["{b}", "{a}{a}{b}"], &["{}{b}", "{a}{}{b}"]);
    check("X a", &["{}{a}", "{b}{a,b}"], &["{a}", "{a}{}"]);
}

#[test]
fn valid_residuals_accept_without_being_syntactically_true() {
    // After one letter the residual `a | !a` is valid; so is `F a | F !a` from the start.
    check("X (a | !a)", &["", "{a}"], &[]);
    check("F a | F !a", &[""], &[]);
    check("X X (a | !a) | F b", &["", "{}"], &[]);
    check("X (a | !a) & F b", &["{b}", "{}{b}"], &["", "{}"]);
    check("true", &[""], &[]);
    check("F false", &[], &["", "{a}{b}"]);
    check("false", &[], &[""]);
    check("a & !a", &[], &["{a}"]);
}

#[test]
fn states_edges_and_sinks() {
    let d = dfa("F (monitor_a & !film_a & F film_a)");
    assert_eq!(d.initial(), 0);
    assert_eq!(d.propositions(), ["film_a", "monitor_a"]);
    assert_eq!(d.states().len(), 3);
    assert_eq!(
        d.states()[0].residual().to_string(),
        "F (monitor_a & !film_a & F film_a)"
    );
    assert_eq!(d.states()[0].kind(), StateKind::Open);
    let accepting = d.accepting_state().expect("reachable");
    assert_eq!(d.states()[accepting].residual().to_string(), "true");
    let edges = d.edges();
    let label = |from: usize, to: usize| {
        edges
            .iter()
            .find(|e| e.from == from && e.to == to)
            .map(|e| e.guard.to_string())
    };
    assert_eq!(label(0, 1).as_deref(), Some("!film_a & monitor_a"));
    assert_eq!(label(0, 0).as_deref(), Some("film_a | !monitor_a"));
    assert_eq!(label(1, accepting).as_deref(), Some("film_a"));
    assert_eq!(label(accepting, accepting).as_deref(), Some("true"));
    for edge in &edges {
        let letters = d.letters_between(edge.from, edge.to);
        assert!(!letters.is_empty());
        for letter in letters {
            let names = letter
                .indices()
                .map(|i| d.propositions()[i].clone())
                .collect();
            assert!(edge.guard.holds(&names), "{} on {names:?}", edge.guard);
            assert_eq!(d.step(edge.from, letter), edge.to);
        }
    }
    let text = d.to_string();
    assert!(
        text.contains(">  s0: F (monitor_a & !film_a & F film_a)"),
        "{text}"
    );

    let until = dfa("!b U a");
    let rejecting = (0..until.states().len())
        .find(|&s| until.is_rejecting(s))
        .expect("sink");
    assert_eq!(until.states()[rejecting].residual().to_string(), "false");
    assert_eq!(until.step(0, Letter::from_indices([1])), rejecting);
}

#[test]
fn letters_ignore_unknown_propositions() {
    let d = dfa("F a");
    let letter = d.letter(&["zz".to_owned(), "a".to_owned()].into_iter().collect());
    assert_eq!(letter, Letter::from_indices([0]));
    assert!(d.accepts(&[Letter::from_bits(u64::MAX)]));
    assert_eq!(d.step(99, Letter::EMPTY), 99);
}

#[test]
fn blow_up_is_refused_clearly() {
    let wide = (0..17)
        .map(|i| format!("F p{i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    let e = parse_co_safe(&wide).unwrap().automaton().unwrap_err();
    assert!(
        matches!(e, AutomatonError::TooManyLetters { count: 17, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("17 propositions"), "{e}");

    let huge = (0..65)
        .map(|i| format!("p{i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    let e = parse_co_safe(&huge).unwrap().automaton().unwrap_err();
    assert!(
        matches!(e, AutomatonError::TooManyPropositions { count: 65, .. }),
        "{e}"
    );

    // Many propositions are fine as long as each state reads few of them at once.
    let chain = (0..40)
        .map(|i| format!("{}p{i}", "X ".repeat(i + 1)))
        .collect::<Vec<_>>()
        .join(" & ");
    let d = parse_co_safe(&chain).unwrap().automaton().unwrap();
    assert_eq!(d.propositions().len(), 40);
    let index = |i: usize| {
        d.propositions()
            .iter()
            .position(|p| *p == format!("p{i}"))
            .unwrap()
    };
    let mut letters: Vec<Letter> = std::iter::once(Letter::EMPTY)
        .chain((0..40).map(|i| Letter::from_indices([index(i)])))
        .collect();
    assert!(d.accepts(&letters));
    letters[7] = Letter::EMPTY;
    assert!(!d.accepts(&letters));
}
