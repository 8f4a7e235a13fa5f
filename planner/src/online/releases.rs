//! Releases: which timed tasks and reactive rules have been released, and the observation
//! propositions seen so far.

use std::collections::BTreeSet;

use crate::scene::Scenario;

/// What has been released so far.
#[derive(Debug, Clone, Default)]
pub struct Releases {
    /// Per scene task: released.
    tasks: Vec<bool>,
    /// Per scene rule: fired.
    rules: Vec<bool>,
    /// Observation propositions seen so far.
    observed: BTreeSet<String>,
}

impl Releases {
    /// Nothing released for `scenario`'s tasks and rules.
    pub fn new(scenario: &Scenario) -> Self {
        Releases {
            tasks: vec![false; scenario.tasks.len()],
            rules: vec![false; scenario.rules.len()],
            observed: BTreeSet::new(),
        }
    }

    /// Remembers the observation propositions that hold now.
    pub fn observe(&mut self, events: &[String]) {
        self.observed.extend(events.iter().cloned());
    }

    /// Whether scene task `i` is due at `t` and not released yet; marks it released if so.
    pub fn take_task(&mut self, scenario: &Scenario, i: usize, t: f64) -> bool {
        let due = !self.tasks[i] && scenario.tasks[i].release <= t + 1e-9;
        self.tasks[i] |= due;
        due
    }

    /// Whether every condition of scene rule `i` was observed and it has not fired; marks it
    /// fired if so.
    pub fn take_rule(&mut self, scenario: &Scenario, i: usize) -> bool {
        let due = !self.rules[i]
            && scenario.rules[i]
                .when
                .iter()
                .all(|w| self.observed.contains(w));
        self.rules[i] |= due;
        due
    }

    /// Whether a scene task or event is still to come after `t`.
    pub fn pending(&self, scenario: &Scenario, t: f64) -> bool {
        self.tasks.iter().any(|r| !r) || scenario.events.iter().any(|e| e.at > t)
    }
}
