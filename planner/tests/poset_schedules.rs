//! Property tests of the R-poset guarantee: random schedules that respect the poset of random
//! and paper formulas yield traces accepted by every task.
//!
//! Schedules use small integer start times so that equal starts, back-to-back intervals and
//! gaps are frequent. For [`Guarantee::Interleaved`] posets the task's subtasks are also mixed
//! with unrelated "noise" subtasks, as other tasks of a team would be.

use planner::ltl::{BinaryOp, CoSafe, Dfa, Formula, UnaryOp, parse_co_safe};
use planner::poset::{Guarantee, RPoset, TraceEntry, check_trace, check_trace_with};
use proptest::prelude::*;

const NAMES: [&str; 3] = ["a", "b", "c"];

/// Decodes random bytes into a co-safe formula shaped like a task: mostly `F`, `&`, `|`,
/// sequencing `F (x & F y)`, exclusions `x & !y`, some `U` and `X F`.
struct Gen<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Gen<'_> {
    fn byte(&mut self) -> u8 {
        let b = self.bytes.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    fn literal(&mut self) -> Formula {
        let b = self.byte();
        let prop = Formula::prop(NAMES[b as usize % 3]);
        if b % 5 == 4 {
            Formula::unary(UnaryOp::Not, prop)
        } else {
            prop
        }
    }

    fn state(&mut self, depth: usize) -> Formula {
        if depth == 0 {
            return self.literal();
        }
        match self.byte() % 6 {
            0 | 1 => self.literal(),
            2 | 3 => Formula::binary(BinaryOp::And, self.state(depth - 1), self.task(depth - 1)),
            4 => Formula::binary(BinaryOp::Or, self.state(depth - 1), self.state(depth - 1)),
            _ => Formula::binary(BinaryOp::And, self.literal(), self.literal()),
        }
    }

    fn task(&mut self, depth: usize) -> Formula {
        if depth == 0 {
            return Formula::unary(UnaryOp::Eventually, self.literal());
        }
        let d = depth - 1;
        match self.byte() % 8 {
            0..=2 => Formula::unary(UnaryOp::Eventually, self.state(d)),
            3 => Formula::binary(BinaryOp::And, self.task(d), self.task(d)),
            4 => Formula::binary(BinaryOp::Or, self.task(d), self.task(d)),
            5 => Formula::binary(BinaryOp::Until, self.literal(), self.state(d)),
            6 => Formula::unary(
                UnaryOp::Eventually,
                Formula::binary(
                    BinaryOp::And,
                    self.literal(),
                    Formula::unary(UnaryOp::Next, self.task(d)),
                ),
            ),
            _ => Formula::binary(BinaryOp::Until, self.literal(), self.task(d)),
        }
    }
}

fn generate(bytes: &[u8]) -> CoSafe {
    let f = Gen { bytes, pos: 0 }.task(3);
    parse_co_safe(&f.to_string()).unwrap_or_else(|e| panic!("`{f}`: {e}"))
}

/// Places subtasks in index order (predecessors always have smaller indices): wanted start,
/// raised to the latest predecessor start, then pushed past any exclusive subtask it overlaps.
fn schedule(poset: &RPoset, wishes: &[(u8, u8)]) -> Vec<(f64, f64)> {
    let mut times: Vec<(f64, f64)> = Vec::new();
    for j in 0..poset.len() {
        let (start, duration) = wishes.get(j).copied().unwrap_or((0, 1));
        let duration = f64::from(1 + duration % 3);
        let mut start = poset
            .predecessors(j)
            .iter()
            .map(|&i| times[i].0)
            .fold(f64::from(start % 5), f64::max);
        while let Some(end) = times
            .iter()
            .enumerate()
            .filter(|&(i, &(s, e))| poset.excludes(i, j) && s < start + duration && start < e)
            .map(|(_, &(_, e))| e)
            .reduce(f64::max)
        {
            start = end;
        }
        times.push((start, start + duration));
    }
    times
}

fn trace(poset: &RPoset, times: &[(f64, f64)]) -> Vec<TraceEntry> {
    poset
        .subtasks
        .iter()
        .zip(times)
        .map(|(s, &(start, end))| TraceEntry::new(s.props.clone(), start, end))
        .collect()
}

/// Unrelated activity: subtasks of other tasks with propositions this task never mentions.
fn noise(wishes: &[(u8, u8)]) -> Vec<TraceEntry> {
    wishes
        .iter()
        .map(|&(start, d)| {
            let start = f64::from(start % 7) - 1.5;
            TraceEntry::new(
                [format!("noise_{}", d % 2)],
                start,
                start + 0.5 + f64::from(d % 3),
            )
        })
        .collect()
}

fn check_poset(task: &CoSafe, dfa: &Dfa, poset: &RPoset, wishes: &[(u8, u8)], extra: &[(u8, u8)]) {
    let times = schedule(poset, wishes);
    assert!(
        poset.is_respected_by(&times),
        "`{task}`: bad schedule {times:?}\n{poset}"
    );
    let mut entries = trace(poset, &times);
    let automata = [dfa.clone()];
    assert!(
        check_trace_with(&automata, &entries).unwrap(),
        "`{task}`: schedule {times:?} rejected\n{poset}\n{dfa}"
    );
    if poset.guarantee == Guarantee::Interleaved {
        entries.extend(noise(extra));
        assert!(
            check_trace_with(&automata, &entries).unwrap(),
            "`{task}`: interleaved schedule {entries:?} rejected\n{poset}\n{dfa}"
        );
    }
}

fn wishes(n: usize) -> impl Strategy<Value = Vec<(u8, u8)>> {
    prop::collection::vec((any::<u8>(), any::<u8>()), n)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1_500, ..ProptestConfig::default() })]
    /// Random task formulas: every respecting schedule (8 per formula) is accepted.
    #[test]
    fn respecting_schedules_satisfy_random_tasks(
        bytes in prop::collection::vec(any::<u8>(), 40),
        plans in prop::collection::vec((wishes(8), wishes(3)), 8),
    ) {
        let task = generate(&bytes);
        let dfa = task.automaton().unwrap();
        if let Ok(poset) = RPoset::for_formula(&task, 0) {
            prop_assert!(poset.precedence.iter().all(|&(i, j)| i < j));
            for (wish, extra) in &plans {
                check_poset(&task, &dfa, &poset, wish, extra);
            }
        }
    }
}

fn paper_tasks() -> Vec<CoSafe> {
    [
        "F patrol_s1",
        "F (monitor_a & !film_a & F film_a)",
        "F arrest_s3 & F rescue_e",
        "F scout_s1",
        "F (track_f & !intercept_f & F intercept_f)",
    ]
    .iter()
    .map(|src| parse_co_safe(src).unwrap())
    .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1_000, ..ProptestConfig::default() })]
    /// The paper's tasks as one team: respecting schedules satisfy every task.
    #[test]
    fn respecting_schedules_satisfy_the_paper_team(plan in wishes(16), extra in wishes(3)) {
        let tasks = paper_tasks();
        let team = RPoset::team(&tasks).unwrap();
        prop_assert_eq!(team.guarantee, Guarantee::Interleaved);
        let times = schedule(&team, &plan);
        prop_assert!(team.is_respected_by(&times));
        let mut entries = trace(&team, &times);
        prop_assert!(check_trace(&tasks, &entries).unwrap(), "{:?}", entries);
        entries.extend(noise(&extra));
        prop_assert!(check_trace(&tasks, &entries).unwrap(), "{:?}", entries);
    }
}

/// Most generated formulas get a poset, so the property above is not vacuous.
#[test]
fn most_random_tasks_have_a_poset() {
    let mut state = 99u64;
    let mut byte = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 56) as u8
    };
    let (mut interleaved, mut alone, mut refused, mut related) = (0, 0, 0, 0);
    for _ in 0..300 {
        let bytes: Vec<u8> = (0..40).map(|_| byte()).collect();
        match RPoset::for_formula(&generate(&bytes), 0) {
            Ok(p) => {
                match p.guarantee {
                    Guarantee::Interleaved => interleaved += 1,
                    _ => alone += 1,
                }
                related += usize::from(!p.precedence.is_empty() || !p.exclusion.is_empty());
            }
            Err(_) => refused += 1,
        }
    }
    println!(
        "interleaved {interleaved}, alone {alone}, refused {refused}, with relations {related}"
    );
    assert!(interleaved + alone >= 240, "{refused} of 300 refused");
    assert!(related >= 30, "only {related} posets have relations");
}
