//! Readable edge labels: a small disjunctive normal form over literals, found by
//! Quine–McCluskey prime implicants and a greedy cover (Shannon expansion beyond 10 variables).

use std::collections::BTreeSet;
use std::fmt;

use super::letter::PropSet;

/// Above this many variables the guard is built by Shannon expansion instead of prime implicants.
const MAX_PRIME_VARIABLES: usize = 10;

/// A proposition or its negation.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Literal {
    /// The proposition.
    pub prop: String,
    /// `true` for `p`, `false` for `!p`.
    pub positive: bool,
}

/// A transition label in disjunctive normal form: the edge is taken on a letter iff some clause
/// has all its literals true. No clauses is `false`; one empty clause is `true`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Guard {
    clauses: Vec<Vec<Literal>>,
}

/// An implicant over `k` variables: bits in `mask` are free, the others equal `value`.
type Cube = (u32, u32);

impl Guard {
    /// The clauses (a disjunction of conjunctions of literals).
    pub fn clauses(&self) -> &[Vec<Literal>] {
        &self.clauses
    }

    /// Whether the guard holds on every letter.
    pub fn is_true(&self) -> bool {
        self.clauses.first().is_some_and(Vec::is_empty)
    }

    /// Whether the guard holds on no letter.
    pub fn is_false(&self) -> bool {
        self.clauses.is_empty()
    }

    /// Whether the guard holds on a letter given by names.
    pub fn holds(&self, letter: &PropSet) -> bool {
        self.clauses.iter().any(|clause| {
            clause
                .iter()
                .all(|lit| letter.contains(&lit.prop) == lit.positive)
        })
    }

    /// The guard of the letters over `names` whose packed index `i` (bit `j` ↔ `names[j]`) has
    /// `on[i]` set. `on` has `2^names.len()` entries.
    pub(crate) fn from_on_set(names: &[&str], on: &[bool]) -> Guard {
        let cubes = if names.len() <= MAX_PRIME_VARIABLES {
            prime_cover(names.len(), on)
        } else {
            shannon(names.len(), on, 0, 0)
        };
        let mut clauses: Vec<Vec<Literal>> = cubes
            .into_iter()
            .map(|cube| cube_literals(names, cube))
            .collect();
        clauses.sort_by(|a, b| a.len().cmp(&b.len()).then_with(|| a.cmp(b)));
        Guard { clauses }
    }
}

fn cube_literals(names: &[&str], (value, mask): Cube) -> Vec<Literal> {
    (0..names.len())
        .filter(|bit| mask & (1 << bit) == 0)
        .map(|bit| Literal {
            prop: names[bit].to_owned(),
            positive: value & (1 << bit) != 0,
        })
        .collect()
}

fn covers((value, mask): Cube, minterm: u32) -> bool {
    minterm & !mask == value
}

/// All prime implicants of the on-set.
fn prime_implicants(k: usize, on: &[bool]) -> Vec<Cube> {
    let mut current: BTreeSet<Cube> = (0..on.len() as u32)
        .filter(|&m| on[m as usize])
        .map(|m| (m, 0))
        .collect();
    let mut primes = Vec::new();
    while !current.is_empty() {
        let mut next = BTreeSet::new();
        let mut merged = BTreeSet::new();
        for &(value, mask) in &current {
            for bit in (0..k).map(|b| 1u32 << b) {
                let partner = (value | bit, mask);
                if mask & bit == 0 && value & bit == 0 && current.contains(&partner) {
                    next.insert((value, mask | bit));
                    merged.insert((value, mask));
                    merged.insert(partner);
                }
            }
        }
        primes.extend(current.iter().filter(|cube| !merged.contains(cube)));
        current = next;
    }
    primes
}

/// A small cover of the on-set by prime implicants (greedy: most new minterms, then widest).
fn prime_cover(k: usize, on: &[bool]) -> Vec<Cube> {
    let primes = prime_implicants(k, on);
    let mut uncovered: BTreeSet<u32> = (0..on.len() as u32).filter(|&m| on[m as usize]).collect();
    let mut cover = Vec::new();
    while !uncovered.is_empty() {
        let gain = |cube: Cube| uncovered.iter().filter(|&&m| covers(cube, m)).count();
        let best = primes
            .iter()
            .copied()
            .max_by_key(|&cube| (gain(cube), cube.1.count_ones(), std::cmp::Reverse(cube)));
        let Some(best) = best.filter(|&cube| gain(cube) > 0) else {
            break;
        };
        uncovered.retain(|&m| !covers(best, m));
        cover.push(best);
    }
    cover
}

/// Shannon expansion on variable `bit` and up, below the partial assignment `(value, fixed)`.
fn shannon(k: usize, on: &[bool], bit: usize, value: u32) -> Vec<Cube> {
    let free_mask = |from: usize| ((1u32 << k) - 1) & !((1u32 << from) - 1);
    let minterms = || {
        let step = 1u32 << bit;
        (0..(1u32 << (k - bit))).map(move |rest| value | (rest * step))
    };
    if minterms().all(|m| on[m as usize]) {
        return vec![(value, free_mask(bit))];
    }
    if minterms().all(|m| !on[m as usize]) || bit >= k {
        return Vec::new();
    }
    let low = shannon(k, on, bit + 1, value);
    let high = shannon(k, on, bit + 1, value | 1 << bit);
    if low
        == high
            .iter()
            .map(|&(v, m)| (v & !(1 << bit), m))
            .collect::<Vec<_>>()
    {
        return low.into_iter().map(|(v, m)| (v, m | 1 << bit)).collect();
    }
    low.into_iter().chain(high).collect()
}

impl fmt::Display for Guard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_false() {
            return f.write_str("false");
        }
        let several = self.clauses.len() > 1;
        for (i, clause) in self.clauses.iter().enumerate() {
            if i > 0 {
                f.write_str(" | ")?;
            }
            if clause.is_empty() {
                f.write_str("true")?;
                continue;
            }
            let wrap = several && clause.len() > 1;
            if wrap {
                f.write_str("(")?;
            }
            for (j, lit) in clause.iter().enumerate() {
                if j > 0 {
                    f.write_str(" & ")?;
                }
                let bang = if lit.positive { "" } else { "!" };
                write!(f, "{bang}{}", lit.prop)?;
            }
            if wrap {
                f.write_str(")")?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn holds_exactly(on: &[bool], cubes: &[Cube]) -> bool {
        (0..on.len() as u32).all(|m| cubes.iter().any(|&c| covers(c, m)) == on[m as usize])
    }

    #[test]
    fn every_function_of_three_variables_is_labelled_exactly() {
        for k in 0..=3usize {
            for function in 0u32..(1 << (1 << k)) {
                let on: Vec<bool> = (0..1 << k).map(|m| function & (1 << m) != 0).collect();
                assert!(
                    holds_exactly(&on, &prime_cover(k, &on)),
                    "k={k} f={function:b}"
                );
                assert!(
                    holds_exactly(&on, &shannon(k, &on, 0, 0)),
                    "k={k} f={function:b}"
                );
            }
        }
    }

    #[test]
    fn labels_are_small_and_readable() {
        let names = ["a", "b"];
        // Everything but a & !b.
        let on = [true, false, true, true];
        assert_eq!(Guard::from_on_set(&names, &on).to_string(), "!a | b");
        assert_eq!(Guard::from_on_set(&names, &[true; 4]).to_string(), "true");
        assert_eq!(Guard::from_on_set(&names, &[false; 4]).to_string(), "false");
        assert_eq!(Guard::from_on_set(&[], &[true]).to_string(), "true");
    }
}
