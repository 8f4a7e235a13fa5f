//! Scratch exploration (to be deleted).
use planner::ltl::*;
#[test]
fn show() {
    for src in ["F patrol_s1", "F (monitor_a & !film_a & F film_a)", "F arrest_s3 & F rescue_e", "!b U a", "F (a & X F b)", "X (a | !a)", "(F a) | (F b)", "F (a & F (b & F c))", "a U b", "F false", "true", "G a", "!F a", "a R b", "F a -> b", "a <-> F b", "a & & b", "(a", "a b", "F (a & X a) | F (!a & X !a)"] {
        match parse_co_safe(src) {
            Ok(c) => { println!("== {src}\nnnf: {}", c.nnf()); match c.automaton() { Ok(d) => println!("{d}"), Err(e) => println!("dfa err {e}") } }
            Err(e) => println!("== {src}\nerr: {e}"),
        }
    }
}
#[test]
fn posets() {
    use planner::poset::*;
    for src in ["F patrol_s1", "F (monitor_a & !film_a & F film_a)", "F arrest_s3 & F rescue_e", "F scout_s1", "F (track_f & !intercept_f & F intercept_f)", "!b U a", "F (a & X F b)", "F a & F b & F c", "(F a) | (F b)", "F (a & F (b & F c))", "F (a & b)", "a U b", "X a", "a & X b", "X F a", "F false", "true", "a", "(!b U a) & F b", "F (a & !b) & F b"] {
        let c = parse_co_safe(src).unwrap();
        match RPoset::for_formula(&c, 0) { Ok(p) => println!("== {src}\n{p}"), Err(e) => println!("== {src}\nERR {e}") }
    }
}
