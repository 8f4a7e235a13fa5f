//! The plan in force: its steps, η*, the seed of its sample offsets, the replanning
//! history and clocks, and whether the robots are held after a planning failure.

use super::report::HeldSpan;
use super::{ReplanEvent, RobotId};

/// A plan: ordered (mission subtask, robots with their actions).
pub type Plan = Vec<(usize, Vec<(usize, String)>)>;

/// The plan the robots follow and what the loop keeps about replanning.
#[derive(Debug, Clone)]
pub struct PlanInForce {
    /// Current plan: ordered (mission subtask, robots with actions).
    pub steps: Plan,
    /// η* of the current plan over every subtask not done (those in progress as fixed terms).
    pub eta_star: f64,
    /// Seed of the sample offsets of the current plan's problem: the plan is re-evaluated on
    /// the same offsets for its whole life (common random numbers).
    pub seed: Option<u64>,
    /// Since when, and why, planning has failed and the robots are held.
    holding: Option<(f64, String)>,
    /// The holds that ended (for the report).
    held: Vec<HeldSpan>,
    /// Replanning events so far.
    pub replans: Vec<ReplanEvent>,
    /// When the last periodic replanning happened, s.
    pub last_periodic: f64,
    /// Searches started so far (each draws its own sample offsets).
    pub searches: u64,
}

impl Default for PlanInForce {
    fn default() -> Self {
        PlanInForce {
            steps: Vec::new(),
            eta_star: f64::INFINITY,
            seed: None,
            holding: None,
            held: Vec::new(),
            replans: Vec::new(),
            last_periodic: 0.0,
            searches: 0,
        }
    }
}

impl PlanInForce {
    /// The first not-yet-started subtask of robot `n`'s local plan, with its action.
    pub fn current_of(&self, n: RobotId) -> Option<(usize, String)> {
        let n = n.0;
        self.steps
            .iter()
            .find(|(_, g)| g.iter().any(|(r, _)| *r == n))
            .map(|(id, g)| {
                (
                    *id,
                    g.iter()
                        .find(|(r, _)| *r == n)
                        .map(|(_, a)| a.clone())
                        .unwrap_or_default(),
                )
            })
    }

    /// Counts a new search and returns the seed of its sample offsets.
    pub fn next_search_seed(&mut self, base: u64) -> u64 {
        self.searches += 1;
        base ^ self.searches.wrapping_mul(0x9E37_79B9)
    }

    /// Why the robots are held, if they are.
    pub fn holding(&self) -> Option<&str> {
        self.holding.as_ref().map(|(_, why)| why.as_str())
    }

    /// Drops the plan and holds the robots from `t` for `reason`; returns whether holding
    /// started or its reason changed (and so is to be reported).
    pub fn hold(&mut self, t: f64, reason: String) -> bool {
        self.steps.clear();
        self.eta_star = f64::INFINITY;
        let changed = self.holding.as_ref().is_none_or(|(_, why)| *why != reason);
        let since = self.holding.as_ref().map_or(t, |(since, _)| *since);
        self.holding = Some((since, reason));
        changed
    }

    /// Ends a hold at `t`, if there is one; returns how long it lasted.
    pub fn resume(&mut self, t: f64) -> Option<f64> {
        let (since, reason) = self.holding.take()?;
        self.held.push(HeldSpan {
            from: since,
            seconds: t - since,
            reason,
        });
        Some(t - since)
    }

    /// Every hold, ended or not, up to `t`.
    pub fn held_spans(&self, t: f64) -> Vec<HeldSpan> {
        self.held
            .iter()
            .cloned()
            .chain(self.holding.as_ref().map(|(since, why)| HeldSpan {
                from: *since,
                seconds: t - since,
                reason: why.clone(),
            }))
            .collect()
    }
}
