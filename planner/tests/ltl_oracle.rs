//! Property tests of the good-prefix automaton against independent oracles.
//!
//! The main oracle never touches the automaton or progression: it evaluates the *parsed*
//! formula (with `!`, `->`, `<->`, `G`, `R` as written) by its textbook semantics on
//! ultimately periodic words `w·u·v^ω`, and calls `w` a good prefix when every continuation
//! `u·v^ω` with `|u| + |v| ≤ K` satisfies the formula.
//!
//! Why a bounded `K` is trustworthy here:
//! * A *reject* verdict of the oracle is always backed by a concrete counterexample lasso, so
//!   whenever the automaton accepts, the oracle either agrees or exhibits a continuation that
//!   violates the formula — an automaton that accepts too eagerly cannot pass.
//! * When the automaton rejects `w`, some continuation violates the formula; it is a safety
//!   violation (the negation of a co-safe formula is a safety property), so it lies on an
//!   infinite path through non-accepting states of the minimal automaton of the residual, and
//!   the shortest such lasso has at most as many letters as that automaton has non-accepting
//!   states. For the formulas generated here (operator depth ≤ 3 over 2 propositions with
//!   `K = 4`, or over 3 propositions with `K = 3`) the `#[ignore]`d test
//!   `oracle_bound_is_saturated` checks on 3,000 random formula/word pairs that raising `K` by
//!   two never changes a verdict; run it with `cargo test --test ltl_oracle -- --ignored`.
//! * The `lbt` cross-check below uses a complete method (emptiness of a Büchi automaton for
//!   the negation), with no bound at all.

use std::io::Write;
use std::process::{Command, Stdio};

use planner::ltl::{BinaryOp, Formula, FormulaKind, PropSet, UnaryOp, Word, parse, parse_co_safe};
use proptest::prelude::*;

const NAMES: [&str; 3] = ["a", "b", "c"];

// ---------------------------------------------------------------------------------------------
// Formula generator: decodes random bytes into a formula that is co-safe by construction but
// uses the whole syntax (negated safety formulas, implications, `<->` between literals).
// ---------------------------------------------------------------------------------------------

struct Gen<'a> {
    bytes: &'a [u8],
    pos: usize,
    props: usize,
}

impl Gen<'_> {
    fn byte(&mut self) -> u8 {
        let b = self.bytes.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    fn leaf(&mut self) -> Formula {
        let b = self.byte();
        let prop = Formula::prop(NAMES[b as usize / 16 % self.props]);
        match b % 8 {
            0..=4 => prop,
            5 | 6 => Formula::unary(UnaryOp::Not, prop),
            _ => Formula::constant(b % 16 < 8),
        }
    }

    /// A formula that is co-safe where it occurs positively.
    fn co_safe(&mut self, depth: usize) -> Formula {
        if depth == 0 {
            return self.leaf();
        }
        let d = depth - 1;
        match self.byte() % 11 {
            0 => self.leaf(),
            1 | 2 => Formula::binary(BinaryOp::And, self.co_safe(d), self.co_safe(d)),
            3 => Formula::binary(BinaryOp::Or, self.co_safe(d), self.co_safe(d)),
            4 => Formula::unary(UnaryOp::Next, self.co_safe(d)),
            5 | 6 => Formula::unary(UnaryOp::Eventually, self.co_safe(d)),
            7 => Formula::binary(BinaryOp::Until, self.co_safe(d), self.co_safe(d)),
            8 => Formula::unary(UnaryOp::Not, self.safety(d)),
            9 => Formula::binary(BinaryOp::Implies, self.safety(d), self.co_safe(d)),
            _ => Formula::binary(BinaryOp::Iff, self.leaf(), self.leaf()),
        }
    }

    /// A formula whose negation is co-safe.
    fn safety(&mut self, depth: usize) -> Formula {
        if depth == 0 {
            return self.leaf();
        }
        let d = depth - 1;
        match self.byte() % 8 {
            0 => self.leaf(),
            1 => Formula::binary(BinaryOp::And, self.safety(d), self.safety(d)),
            2 => Formula::binary(BinaryOp::Or, self.safety(d), self.safety(d)),
            3 => Formula::unary(UnaryOp::Next, self.safety(d)),
            4 => Formula::unary(UnaryOp::Always, self.safety(d)),
            5 => Formula::binary(BinaryOp::Release, self.safety(d), self.safety(d)),
            _ => Formula::unary(UnaryOp::Not, self.co_safe(d)),
        }
    }
}

fn generate(bytes: &[u8], props: usize, depth: usize) -> Formula {
    Gen {
        bytes,
        pos: 0,
        props,
    }
    .co_safe(depth)
}

// ---------------------------------------------------------------------------------------------
// Lasso semantics: truth values as bitmasks over positions (bit i = position i).
// ---------------------------------------------------------------------------------------------

/// The word `letters[0] letters[1] …` where position `len - 1` is followed by `loop_start`.
struct Lasso {
    letters: Vec<u8>,
    loop_start: usize,
}

impl Lasso {
    fn all(&self) -> u32 {
        (1u32 << self.letters.len()) - 1
    }

    /// Bit i of the result is bit succ(i) of `v`.
    fn next(&self, v: u32) -> u32 {
        let last = self.letters.len() - 1;
        (v >> 1) | (((v >> self.loop_start) & 1) << last)
    }

    fn least_fixpoint(&self, step: impl Fn(u32) -> u32) -> u32 {
        let mut v = 0;
        loop {
            let next = step(v);
            if next == v {
                return v;
            }
            v = next;
        }
    }

    fn greatest_fixpoint(&self, step: impl Fn(u32) -> u32) -> u32 {
        let mut v = self.all();
        loop {
            let next = step(v);
            if next == v {
                return v;
            }
            v = next;
        }
    }

    fn eval(&self, f: &Formula) -> u32 {
        let all = self.all();
        match &f.kind {
            FormulaKind::True => all,
            FormulaKind::False => 0,
            FormulaKind::Prop(name) => {
                let bit = NAMES
                    .iter()
                    .position(|n| n == name)
                    .expect("generated name");
                (0..self.letters.len())
                    .filter(|&i| self.letters[i] & (1 << bit) != 0)
                    .fold(0, |acc, i| acc | 1 << i)
            }
            FormulaKind::Unary(op, x) => {
                let x = self.eval(x);
                match op {
                    UnaryOp::Not => all & !x,
                    UnaryOp::Next => self.next(x),
                    UnaryOp::Eventually => self.least_fixpoint(|v| x | self.next(v)),
                    UnaryOp::Always => self.greatest_fixpoint(|v| x & self.next(v)),
                }
            }
            FormulaKind::Binary(op, l, r) => {
                let (l, r) = (self.eval(l), self.eval(r));
                match op {
                    BinaryOp::And => l & r,
                    BinaryOp::Or => l | r,
                    BinaryOp::Implies => (all & !l) | r,
                    BinaryOp::Iff => all & !(l ^ r),
                    BinaryOp::Until => self.least_fixpoint(|v| r | (l & self.next(v))),
                    BinaryOp::Release => self.greatest_fixpoint(|v| r & (l | self.next(v))),
                }
            }
        }
    }
}

/// Whether `v` is a power of a shorter word (then a shorter lasso denotes the same word).
fn is_power(v: &[u8]) -> bool {
    (1..v.len()).any(|p| v.len().is_multiple_of(p) && (p..v.len()).all(|i| v[i] == v[i - p]))
}

/// Every continuation `u·v^ω` with `1 ≤ |v|`, `|u| + |v| ≤ k` over `letters` symbols, in a
/// canonical form (v primitive, u not ending with v's last letter).
fn continuations(letters: u8, k: usize) -> Vec<(Vec<u8>, Vec<u8>)> {
    let words = |len: usize| -> Vec<Vec<u8>> {
        (0..(letters as usize).pow(len as u32))
            .map(|mut code| {
                (0..len)
                    .map(|_| {
                        let l = (code % letters as usize) as u8;
                        code /= letters as usize;
                        l
                    })
                    .collect()
            })
            .collect()
    };
    let mut out = Vec::new();
    for total in 1..=k {
        for v_len in 1..=total {
            for u in words(total - v_len) {
                for v in words(v_len) {
                    let canonical = !is_power(&v) && u.last() != v.last();
                    if canonical {
                        out.push((u.clone(), v));
                    }
                }
            }
        }
    }
    out
}

/// Whether every listed continuation of `w` satisfies `f`.
fn oracle_good_prefix(f: &Formula, w: &[u8], conts: &[(Vec<u8>, Vec<u8>)]) -> bool {
    conts.iter().all(|(u, v)| {
        let letters = [w, u, v].concat();
        let lasso = Lasso {
            loop_start: w.len() + u.len(),
            letters,
        };
        lasso.eval(f) & 1 == 1
    })
}

fn word_of(letters: &[u8], with_stranger: bool) -> Word {
    let mut word = Word::default();
    for (i, &l) in letters.iter().enumerate() {
        let mut set: PropSet = (0..3)
            .filter(|b| l & (1 << b) != 0)
            .map(|b| NAMES[b].to_owned())
            .collect();
        if with_stranger && i % 2 == 0 {
            set.insert("zebra_z".to_owned());
        }
        word.push(set);
    }
    word
}

/// Parses the generated formula back from its text (checking the round trip) and compares
/// the automaton with the oracle on the word and all its prefixes.
fn check_case(bytes: &[u8], props: usize, letters: &[u8], conts: &[(Vec<u8>, Vec<u8>)]) {
    let generated = generate(bytes, props, 3);
    let text = generated.to_string();
    let task = parse_co_safe(&text).unwrap_or_else(|e| panic!("`{text}`: {e}"));
    assert_eq!(task.formula(), &generated, "round trip of `{text}`");
    let dfa = task.automaton().unwrap_or_else(|e| panic!("`{text}`: {e}"));
    for len in 0..=letters.len() {
        let w = &letters[..len];
        let expected = oracle_good_prefix(task.formula(), w, conts);
        let word = word_of(w, bytes.first().is_some_and(|b| b % 2 == 0));
        assert_eq!(
            dfa.accepts_word(&word),
            expected,
            "`{text}` on {word}: automaton vs oracle\n{dfa}"
        );
    }
}

fn letters_strategy(props: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(0u8..(1 << props), 0..=5)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 8_000, ..ProptestConfig::default() })]
    #[test]
    fn automaton_matches_lasso_oracle_two_props(
        bytes in prop::collection::vec(any::<u8>(), 48),
        letters in letters_strategy(2),
    ) {
        thread_local!(static CONTS: Vec<(Vec<u8>, Vec<u8>)> = continuations(4, 4));
        CONTS.with(|conts| check_case(&bytes, 2, &letters, conts));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2_000, ..ProptestConfig::default() })]
    #[test]
    fn automaton_matches_lasso_oracle_three_props(
        bytes in prop::collection::vec(any::<u8>(), 48),
        letters in letters_strategy(3),
    ) {
        thread_local!(static CONTS: Vec<(Vec<u8>, Vec<u8>)> = continuations(8, 3));
        CONTS.with(|conts| check_case(&bytes, 3, &letters, conts));
    }
}

/// Raising the lasso bound by two changes no verdict (evidence that `K` is large enough).
#[test]
#[ignore = "slow: evidence for the oracle's bound, run on demand"]
fn oracle_bound_is_saturated() {
    let mut rng = Lcg(7);
    for (props, k) in [(2usize, 4usize), (3, 3)] {
        let letters = 1u8 << props;
        let small = continuations(letters, k);
        let large = continuations(letters, k + 2);
        for _ in 0..1_500 {
            let bytes: Vec<u8> = (0..48).map(|_| rng.byte()).collect();
            let f = generate(&bytes, props, 3);
            let w: Vec<u8> = (0..rng.byte() % 6).map(|_| rng.byte() % letters).collect();
            assert_eq!(
                oracle_good_prefix(&f, &w, &small),
                oracle_good_prefix(&f, &w, &large),
                "`{f}` on {w:?}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Cross-check with Debian's `lbt` (LTL → generalized Büchi automaton, lbtt format).
// ---------------------------------------------------------------------------------------------

struct Lcg(u64);

impl Lcg {
    fn byte(&mut self) -> u8 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 56) as u8
    }
}

/// lbtt prefix syntax; propositions are `p<index>` into the sorted proposition list.
fn lbt_syntax(f: &Formula, props: &[String]) -> String {
    let sub = |x: &Formula| lbt_syntax(x, props);
    match &f.kind {
        FormulaKind::True => "t".into(),
        FormulaKind::False => "f".into(),
        FormulaKind::Prop(name) => format!("p{}", props.iter().position(|p| p == name).unwrap()),
        FormulaKind::Unary(op, x) => {
            let op = match op {
                UnaryOp::Not => "!",
                UnaryOp::Next => "X",
                UnaryOp::Eventually => "F",
                UnaryOp::Always => "G",
            };
            format!("{op} {}", sub(x))
        }
        FormulaKind::Binary(op, l, r) => {
            let op = match op {
                BinaryOp::And => "&",
                BinaryOp::Or => "|",
                BinaryOp::Implies => "i",
                BinaryOp::Iff => "e",
                BinaryOp::Until => "U",
                BinaryOp::Release => "V",
            };
            format!("{op} {} {}", sub(l), sub(r))
        }
    }
}

/// A generalized Büchi automaton with state-based acceptance and transition guards.
struct Gba {
    initial: Vec<usize>,
    accepting: Vec<Vec<usize>>,
    sets: usize,
    edges: Vec<Vec<(usize, Vec<String>)>>,
}

fn eval_guard(tokens: &[String], pos: &mut usize, letter: u32) -> bool {
    let token = tokens[*pos].clone();
    *pos += 1;
    match token.as_str() {
        "t" => true,
        "f" => false,
        "!" => !eval_guard(tokens, pos, letter),
        "&" | "|" => {
            let l = eval_guard(tokens, pos, letter);
            let r = eval_guard(tokens, pos, letter);
            if token == "&" { l && r } else { l || r }
        }
        p => {
            let index: u32 = p.trim_start_matches('p').parse().expect("lbt proposition");
            letter & (1 << index) != 0
        }
    }
}

fn parse_lbtt(text: &str) -> Gba {
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    let header: Vec<usize> = lines
        .next()
        .expect("header")
        .split_whitespace()
        .map(|t| t.parse().expect("number"))
        .collect();
    let (states, sets) = (header[0], header[1]);
    let mut gba = Gba {
        initial: Vec::new(),
        accepting: vec![Vec::new(); states],
        sets,
        edges: vec![Vec::new(); states],
    };
    for _ in 0..states {
        let fields: Vec<i64> = lines
            .next()
            .expect("state line")
            .split_whitespace()
            .map(|t| t.parse().expect("number"))
            .collect();
        let id = fields[0] as usize;
        if fields[1] == 1 {
            gba.initial.push(id);
        }
        gba.accepting[id] = fields[2..fields.len() - 1]
            .iter()
            .map(|&s| s as usize)
            .collect();
        for line in lines.by_ref() {
            if line == "-1" {
                break;
            }
            let mut tokens = line.split_whitespace().map(str::to_owned);
            let target: usize = tokens.next().expect("target").parse().expect("number");
            gba.edges[id].push((target, tokens.collect()));
        }
    }
    gba
}

impl Gba {
    fn holds(guard: &[String], letter: u32) -> bool {
        eval_guard(guard, &mut 0, letter)
    }

    fn read(&self, from: &[usize], letter: u32) -> Vec<usize> {
        let mut next: Vec<usize> = from
            .iter()
            .flat_map(|&s| self.edges[s].iter())
            .filter(|(_, guard)| Self::holds(guard, letter))
            .map(|&(t, _)| t)
            .collect();
        next.sort_unstable();
        next.dedup();
        next
    }

    /// States reachable from `from` in one or more steps on some letter.
    fn reach(&self, from: &[usize], letters: u32) -> Vec<bool> {
        let mut seen = vec![false; self.edges.len()];
        let mut stack: Vec<usize> = (0..letters).flat_map(|l| self.read(from, l)).collect();
        while let Some(s) = stack.pop() {
            if !seen[s] {
                seen[s] = true;
                stack.extend((0..letters).flat_map(|l| self.read(&[s], l)));
            }
        }
        seen
    }

    /// Whether some infinite accepting run starts in `from` (a reachable cycle-closed set
    /// meeting every acceptance set).
    fn nonempty_from(&self, from: &[usize], letters: u32) -> bool {
        let mut candidates: Vec<usize> = from.to_vec();
        let reachable = self.reach(from, letters);
        candidates.extend((0..self.edges.len()).filter(|&s| reachable[s]));
        let forward: Vec<Vec<bool>> = (0..self.edges.len())
            .map(|s| self.reach(&[s], letters))
            .collect();
        candidates.iter().any(|&s| {
            if !forward[s][s] {
                return false;
            }
            let scc: Vec<usize> = (0..self.edges.len())
                .filter(|&t| forward[s][t] && forward[t][s])
                .collect();
            (0..self.sets).all(|set| scc.iter().any(|&t| self.accepting[t].contains(&set)))
        })
    }
}

fn lbt_available() -> bool {
    Command::new("lbt")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}

fn lbt_negation(f: &Formula, props: &[String]) -> Gba {
    let mut child = Command::new("lbt")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn lbt");
    let input = format!("! {}\n", lbt_syntax(f, props));
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes())
        .expect("write");
    let output = child.wait_with_output().expect("lbt output");
    parse_lbtt(&String::from_utf8_lossy(&output.stdout))
}

/// For the paper's formulas and 60 random ones, every word of length ≤ 3 over the formula's
/// propositions gets the same verdict from the automaton and from emptiness of `lbt`'s
/// automaton for the negation.
#[test]
fn automaton_matches_lbt() {
    let lbt = lbt_available().then_some(());
    if test_support::require_peer(lbt, "lbt (LTL to Büchi translator)", "apt-get install lbt")
        .is_none()
    {
        return;
    }
    let mut formulas: Vec<Formula> = [
        "F patrol_s1",
        "F (monitor_a & !film_a & F film_a)",
        "F arrest_s3 & F rescue_e",
        "F (track_f & !intercept_f & F intercept_f)",
        "!b U a",
        "F (a & X F b)",
        "X (a | !a)",
        "F (a & X a) | F (!a & X !a)",
        "!(a R b) & (c -> F a)",
    ]
    .iter()
    .map(|src| parse(src).unwrap())
    .collect();
    let mut rng = Lcg(2024);
    for _ in 0..60 {
        let bytes: Vec<u8> = (0..48).map(|_| rng.byte()).collect();
        formulas.push(generate(&bytes, 2, 3));
    }
    for f in formulas {
        let task = parse_co_safe(&f.to_string()).unwrap();
        let dfa = task.automaton().unwrap();
        let props = task.propositions().to_vec();
        let gba = lbt_negation(task.formula(), &props);
        let letters = 1u32 << props.len();
        let mut words: Vec<Vec<u32>> = vec![Vec::new()];
        for len in 1..=3 {
            let longer: Vec<Vec<u32>> = words
                .iter()
                .filter(|w| w.len() == len - 1)
                .flat_map(|w| (0..letters).map(move |l| [w.clone(), vec![l]].concat()))
                .collect();
            words.extend(longer);
        }
        for w in words {
            let states = w.iter().fold(gba.initial.clone(), |s, &l| gba.read(&s, l));
            let good = !gba.nonempty_from(&states, letters);
            let letters: Vec<_> = w
                .iter()
                .map(|&l| planner::ltl::Letter::from_bits(l.into()))
                .collect();
            assert_eq!(dfa.accepts(&letters), good, "`{f}` on {w:?}\n{dfa}");
        }
    }
}
