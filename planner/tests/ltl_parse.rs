//! Parser, printer, negation normal form, co-safety errors and word syntax.

use planner::ltl::{
    BinaryOp, Formula, FormulaKind, LtlError, MAX_DEPTH, UnaryOp, Word, parse, parse_co_safe,
};
use proptest::prelude::*;

fn p(src: &str) -> Formula {
    parse(src).unwrap_or_else(|e| panic!("`{src}`: {e}"))
}

fn err(src: &str) -> LtlError {
    match parse_co_safe(src) {
        Ok(f) => panic!("`{src}` was accepted as `{f}`"),
        Err(e) => e,
    }
}

fn prop(name: &str) -> Formula {
    Formula::prop(name)
}

fn bin(op: BinaryOp, l: Formula, r: Formula) -> Formula {
    Formula::binary(op, l, r)
}

#[test]
fn paper_formulas_print_canonically() {
    for src in [
        "F patrol_s1",
        "F (monitor_a & !film_a & F film_a)",
        "F arrest_s3 & F rescue_e",
        "F scout_s1",
        "F (track_f & !intercept_f & F intercept_f)",
        "!b U a",
        "F (a & X F b)",
        "F a | F b",
        "F (a & F (b & F c))",
    ] {
        assert_eq!(p(src).to_string(), src);
    }
}

#[test]
fn alternative_spellings_and_spacing() {
    assert_eq!(p("<>(a&&b)").to_string(), "F (a & b)");
    assert_eq!(p("[] a || b").to_string(), "G a | b");
    assert_eq!(p("Fa").to_string(), "F a");
    assert_eq!(p("FGXa").to_string(), "F G X a");
    assert_eq!(p("!!a").to_string(), "!!a");
    assert_eq!(p("  ( ( a ) )  ").to_string(), "a");
    assert_eq!(p("true_x & false1").to_string(), "true_x & false1");
    assert_eq!(p("_p0 | a_1_b").to_string(), "_p0 | a_1_b");
}

#[test]
fn precedence_and_associativity() {
    let (a, b, c) = (prop("a"), prop("b"), prop("c"));
    assert_eq!(
        p("a & b | c"),
        bin(
            BinaryOp::Or,
            bin(BinaryOp::And, a.clone(), b.clone()),
            c.clone()
        )
    );
    assert_eq!(
        p("a | b & c"),
        bin(
            BinaryOp::Or,
            a.clone(),
            bin(BinaryOp::And, b.clone(), c.clone())
        )
    );
    assert_eq!(
        p("a -> b -> c"),
        bin(
            BinaryOp::Implies,
            a.clone(),
            bin(BinaryOp::Implies, b.clone(), c.clone())
        )
    );
    assert_eq!(
        p("a U b U c"),
        bin(
            BinaryOp::Until,
            a.clone(),
            bin(BinaryOp::Until, b.clone(), c.clone())
        )
    );
    assert_eq!(
        p("a U b R c"),
        bin(
            BinaryOp::Until,
            a.clone(),
            bin(BinaryOp::Release, b.clone(), c.clone())
        )
    );
    assert_eq!(
        p("a <-> b <-> c"),
        bin(
            BinaryOp::Iff,
            bin(BinaryOp::Iff, a.clone(), b.clone()),
            c.clone()
        )
    );
    assert_eq!(
        p("a & b & c"),
        bin(
            BinaryOp::And,
            bin(BinaryOp::And, a.clone(), b.clone()),
            c.clone()
        )
    );
    assert_eq!(
        p("a U b & c"),
        bin(
            BinaryOp::And,
            bin(BinaryOp::Until, a.clone(), b.clone()),
            c.clone()
        )
    );
    assert_eq!(
        p("a -> b <-> c"),
        bin(
            BinaryOp::Iff,
            bin(BinaryOp::Implies, a.clone(), b.clone()),
            c.clone()
        )
    );
    let not_b = Formula::unary(UnaryOp::Not, b.clone());
    assert_eq!(p("!b U a"), bin(BinaryOp::Until, not_b, a.clone()));
    let fa = Formula::unary(UnaryOp::Eventually, a.clone());
    assert_eq!(p("F a U b"), bin(BinaryOp::Until, fa, b.clone()));
    assert_eq!(p("(a & b) & c").to_string(), "a & b & c");
    assert_eq!(p("a & (b & c)").to_string(), "a & (b & c)");
    assert_eq!(p("(a U b) U c").to_string(), "(a U b) U c");
    assert_eq!(p("(a -> b) -> c").to_string(), "(a -> b) -> c");
    assert_eq!(p("!(a & b)").to_string(), "!(a & b)");
    assert_eq!(p("X (a U b)").to_string(), "X (a U b)");
}

#[test]
fn spans_point_into_the_source() {
    let src = "F (monitor_a & !film_a)";
    let f = p(src);
    assert_eq!((f.span.start, f.span.end, f.span.column), (0, src.len(), 1));
    let FormulaKind::Unary(UnaryOp::Eventually, inner) = &f.kind else {
        panic!("expected F");
    };
    assert_eq!(
        &src[inner.span.start..inner.span.end],
        "(monitor_a & !film_a)"
    );
    assert_eq!(inner.span.column, 3);
    assert_eq!(inner.op_span.column, 14);
    let FormulaKind::Binary(_, _, rhs) = &inner.kind else {
        panic!("expected &");
    };
    assert_eq!(rhs.span.column, 16);
}

fn syntax_error(src: &str) -> (usize, String) {
    let e = parse(src).expect_err(src);
    assert!(matches!(e, LtlError::Syntax { .. }), "{e:?}");
    let text = e.to_string();
    assert!(!text.contains('\n'), "one line: {text}");
    assert!(
        text.starts_with(&format!("column {}: ", e.column())),
        "{text}"
    );
    (e.column(), text)
}

#[test]
fn syntax_errors_name_the_column() {
    assert_eq!(
        syntax_error("a & ").1,
        "column 5: expected a formula after '&', found end of input"
    );
    assert_eq!(
        syntax_error("a & & b").1,
        "column 5: expected a formula after '&', found '&'"
    );
    assert_eq!(
        syntax_error("F (a &)").1,
        "column 7: expected a formula after '&', found ')'"
    );
    assert_eq!(
        syntax_error("").1,
        "column 1: expected a formula, found end of input"
    );
    assert_eq!(
        syntax_error("   ").1,
        "column 4: expected a formula, found end of input"
    );
    assert_eq!(
        syntax_error("(a | b").1,
        "column 7: expected ')' to close the '(' at column 1, found end of input"
    );
    assert_eq!(syntax_error("a)").1, "column 2: unmatched ')'");
    assert_eq!(syntax_error("a b").0, 3);
    assert_eq!(
        syntax_error("a @ b").1,
        "column 3: unexpected character '@'"
    );
    assert!(syntax_error("a - b").1.contains("'->'"));
    assert!(syntax_error("a < b").1.starts_with("column 3:"));
    assert!(syntax_error("Foo & A").1.contains("lowercase"));
    assert_eq!(
        syntax_error("F").1,
        "column 2: expected a formula after 'F', found end of input"
    );
    assert_eq!(syntax_error("a U").0, 4);
    // Columns count characters, not bytes.
    assert_eq!(syntax_error("F (é)").0, 4);
    assert_eq!(syntax_error("(a) é").0, 5);
}

#[test]
fn deep_nesting_is_an_error_not_a_crash() {
    let deep =
        |open: &str, close: &str, n: usize| format!("{}a{}", open.repeat(n), close.repeat(n));
    assert!(parse(&deep("(", ")", MAX_DEPTH)).is_ok());
    for src in [
        deep("(", ")", 100_000),
        deep("!", "", 100_000),
        deep("F ", "", MAX_DEPTH + 1),
        format!("a{}", " U a".repeat(100_000)),
        format!("a{}", " & a".repeat(100_000)),
        format!("a{}", " -> a".repeat(100_000)),
    ] {
        let e = parse(&src).expect_err("too deep");
        assert!(e.to_string().contains("deep"), "{e}");
    }
    // The tallest accepted tree goes through every later (recursive) pass.
    let tallest = format!("{}a", "X ".repeat(MAX_DEPTH - 1));
    let task = parse_co_safe(&tallest).unwrap();
    assert_eq!(task.to_string(), tallest);
    let dfa = task.automaton().unwrap();
    assert_eq!(dfa.states().len(), MAX_DEPTH + 2);
    let mixed = format!(
        "{}a{}",
        "!G !(b U ".repeat(MAX_DEPTH / 4 - 1),
        ")".repeat(MAX_DEPTH / 4 - 1)
    );
    let task = parse_co_safe(&mixed).unwrap();
    assert!(task.nnf().to_string().starts_with("F (b U F (b U"));
    assert!(task.automaton().is_ok());
}

#[test]
fn negation_normal_form() {
    let nnf = |src: &str| p(src).to_nnf().to_string();
    assert_eq!(nnf("!(a U b)"), "!a R !b");
    assert_eq!(nnf("!(a R b)"), "!a U !b");
    assert_eq!(nnf("!G a"), "F !a");
    assert_eq!(nnf("!F a"), "G !a");
    assert_eq!(nnf("!X !a"), "X a");
    assert_eq!(nnf("!(a & !b)"), "!a | b");
    assert_eq!(nnf("a -> F b"), "!a | F b");
    assert_eq!(nnf("!(a -> b)"), "a & !b");
    assert_eq!(nnf("a <-> b"), "a & b | !a & !b");
    assert_eq!(nnf("!(a <-> b)"), "a & !b | !a & b");
    assert_eq!(nnf("!true | !!false"), "false | false");
}

#[test]
fn co_safe_formulas_are_accepted() {
    for src in [
        "F patrol_s1",
        "F (monitor_a & !film_a & F film_a)",
        "!G a",
        "!(a R b)",
        "!(!F a)",
        "a -> F b",
        "!X !F a",
        "G a -> F b",
        "(a <-> b) U c",
        "true",
        "X (a | !a)",
    ] {
        let task = parse_co_safe(src).unwrap_or_else(|e| panic!("`{src}`: {e}"));
        assert_eq!(task.to_string(), p(src).to_string());
        assert!(!task.nnf().to_string().contains('G'), "{}", task.nnf());
        assert!(!task.nnf().to_string().contains('R'), "{}", task.nnf());
    }
    let task = parse_co_safe("F (monitor_a & !film_a & F film_a)").unwrap();
    assert_eq!(task.propositions(), ["film_a", "monitor_a"]);
    assert_eq!(task.negated_propositions(), ["film_a"]);
}

#[test]
fn non_co_safe_formulas_say_why_and_where() {
    let e = err("G a");
    assert_eq!(e.column(), 1);
    assert!(
        e.to_string().starts_with("column 1: 'G' is not co-safe: "),
        "{e}"
    );
    assert!(e.to_string().contains("always"), "{e}");

    let e = err("!F a");
    assert_eq!(e.column(), 2);
    assert!(
        e.to_string().starts_with("column 2: 'F' is not co-safe: "),
        "{e}"
    );
    assert!(e.to_string().contains("'!' at column 1"), "{e}");
    assert!(e.to_string().contains("'G'"), "{e}");

    let e = err("a R b");
    assert_eq!(e.column(), 3);
    assert!(
        e.to_string().starts_with("column 3: 'R' is not co-safe: "),
        "{e}"
    );

    let e = err("!(a U b)");
    assert_eq!(e.column(), 5);
    assert!(e.to_string().contains("'R'"), "{e}");

    let e = err("F a -> b");
    assert_eq!(e.column(), 1);
    assert!(e.to_string().contains("'->' at column 5"), "{e}");

    let e = err("a <-> F b");
    assert_eq!(e.column(), 7);
    assert!(e.to_string().contains("'<->' at column 3"), "{e}");

    assert_eq!(err("F patrol_s1 & [] safe").column(), 15);
    assert_eq!(err("F (a & X G b)").column(), 10);
    assert_eq!(err("!!G a").column(), 3);
    for e in [err("G a"), err("!F a"), err("a R b")] {
        assert!(matches!(e, LtlError::NotCoSafe { .. }));
        assert!(!e.to_string().contains('\n'));
    }
}

#[test]
fn huge_iff_nests_are_refused() {
    let src = format!("{}a{}", "(a <-> ".repeat(40), ")".repeat(40));
    let e = err(&src);
    assert!(matches!(e, LtlError::TooLarge { .. }), "{e}");
}

#[test]
fn words_parse_and_print() {
    let w = Word::parse("{a}{b,c}{}").unwrap();
    assert_eq!(w.len(), 3);
    assert_eq!(w.to_string(), "{a}{b,c}{}");
    assert!(w.letters()[2].is_empty());
    assert_eq!(
        Word::parse(" { c , b }\n{ }{a,a} ").unwrap().to_string(),
        "{b,c}{}{a}"
    );
    assert!(Word::parse("").unwrap().is_empty());
    assert!(Word::parse("  ").unwrap().is_empty());
    let w: Word = "{patrol_s1}".parse().unwrap();
    assert_eq!(w.to_string(), "{patrol_s1}");
}

#[test]
fn word_errors_name_the_column() {
    let e = |src: &str| Word::parse(src).expect_err(src);
    assert_eq!(
        e("a").to_string(),
        "column 1: expected '{' to start a letter, found 'a'"
    );
    assert_eq!(e("{a}{b").column(), 6);
    assert!(e("{a}{b").to_string().contains("opened at column 4"));
    assert_eq!(e("{a b}").column(), 4);
    assert_eq!(e("{a,}").column(), 4);
    assert_eq!(e("{A}").column(), 2);
    assert_eq!(e("{true}").column(), 2);
    assert_eq!(e("{a}}").column(), 4);
    assert_eq!(e("{é}").column(), 2);
}

fn formula_strategy() -> impl Strategy<Value = Formula> {
    let leaf = prop_oneof![
        Just(Formula::constant(true)),
        Just(Formula::constant(false)),
        "[a-c_][a-z0-9_]{0,3}"
            .prop_filter("not a constant", |s| s != "true" && s != "false")
            .prop_map(Formula::prop),
    ];
    leaf.prop_recursive(5, 40, 2, |inner| {
        let unary = prop_oneof![
            Just(UnaryOp::Not),
            Just(UnaryOp::Next),
            Just(UnaryOp::Eventually),
            Just(UnaryOp::Always),
        ];
        let binary = prop_oneof![
            Just(BinaryOp::And),
            Just(BinaryOp::Or),
            Just(BinaryOp::Implies),
            Just(BinaryOp::Iff),
            Just(BinaryOp::Until),
            Just(BinaryOp::Release),
        ];
        prop_oneof![
            (unary, inner.clone()).prop_map(|(op, x)| Formula::unary(op, x)),
            (binary, inner.clone(), inner).prop_map(|(op, l, r)| Formula::binary(op, l, r)),
        ]
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2_000, ..ProptestConfig::default() })]
    /// Printing then parsing gives the same tree, and printing is idempotent.
    #[test]
    fn display_round_trips(f in formula_strategy()) {
        let text = f.to_string();
        let back = parse(&text).map_err(|e| TestCaseError::fail(format!("`{text}`: {e}")))?;
        prop_assert_eq!(&back, &f);
        prop_assert_eq!(back.to_string(), text);
    }

    /// No input makes the parser or the word parser panic.
    #[test]
    fn arbitrary_text_never_panics(src in "[a-cFGXUR!&|()<>\\[\\]{},\\- é]{0,40}") {
        if let Ok(f) = parse(&src) {
            let _ = parse_co_safe(&f.to_string());
        }
        let _ = Word::parse(&src);
    }
}
