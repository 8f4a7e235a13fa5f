//! Baselines of the paper's comparison (section IV-B), behind the same search interface as
//! CP-MCTS so that the online loop and the experiment harness run them all through one path.
//!
//! - [`SearchMethod::CpMcts`]: ours (Alg. 1).
//! - [`SearchMethod::BranchAndBound`]: depth-first branch and bound over assignments in the
//!   style of Liu et al. 2024, scoring plans on the predicted tracks without samples.
//! - [`SearchMethod::Milp`]: task assignment and scheduling as a mixed-integer program in the
//!   style of Luo & Zavlanos 2022, solved with HiGHS (cargo feature `milp`).
//!
//! The prediction side of the baselines (NTP: targets frozen at their last position; NU: no
//! regions; CS: the true future) is chosen with the predictor and `use_regions`, see
//! [`Method`].

mod bnb;
#[cfg(feature = "milp")]
mod milp;

pub use bnb::branch_and_bound;

use gpu_rollouts::{Assignment, Backend, PlanRequest, Problem};

use crate::mcts::{self, MctsParams, SearchError, SearchResult};

/// Whether this build has the MILP baseline (cargo feature `milp`).
pub const MILP_AVAILABLE: bool = cfg!(feature = "milp");

/// Why a build without the `milp` feature has no MILP baseline, and how to get one.
pub const MILP_UNAVAILABLE: &str = "the MILP baseline needs HiGHS: build with `--features milp` \
     (needs cmake and libclang-dev)";

/// Which assignment search a planner runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SearchMethod {
    /// CP-MCTS (ours).
    #[default]
    CpMcts,
    /// Branch and bound on the predicted tracks.
    BranchAndBound,
    /// Mixed-integer program on static targets (HiGHS).
    Milp,
}

/// Runs the chosen search on `problem`.
pub fn search(
    method: SearchMethod,
    problem: &Problem,
    vstar: &[f32],
    backend: &dyn Backend,
    params: &MctsParams,
) -> Result<SearchResult, SearchError> {
    match method {
        SearchMethod::CpMcts => mcts::search(problem, vstar, backend, params),
        SearchMethod::BranchAndBound => branch_and_bound(problem, backend, params),
        SearchMethod::Milp => milp_search(problem, backend, params),
    }
}

#[cfg(feature = "milp")]
fn milp_search(
    problem: &Problem,
    backend: &dyn Backend,
    params: &MctsParams,
) -> Result<SearchResult, SearchError> {
    milp::solve(problem, backend, params)
}

#[cfg(not(feature = "milp"))]
fn milp_search(_: &Problem, _: &dyn Backend, _: &MctsParams) -> Result<SearchResult, SearchError> {
    Err(SearchError::Unavailable(MILP_UNAVAILABLE.into()))
}

/// Scores a complete assignment with the backend (its CVaR and mean over the problem's samples).
pub(crate) fn evaluate(
    problem: &Problem,
    backend: &dyn Backend,
    assigned: Vec<Assignment>,
) -> Result<(f32, f32), SearchError> {
    let out = backend.run(problem, &[PlanRequest { assigned, seed: 0 }])?;
    Ok((out[0].cvar, out[0].mean))
}

/// The methods of the paper's Table I.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Method {
    /// CP-MCTS with the LSTM predictor (or the scene's default predictor) and CP regions.
    Ours,
    /// Ours with the GRU predictor.
    OursG,
    /// Ours with periodic replanning every 10 s instead of event-triggered.
    OursP10,
    /// Prediction without uncertainty: Eval on Ŷ only.
    Nu,
    /// No prediction: targets stay at their last observed position.
    Ntp,
    /// MILP on static targets.
    Milp,
    /// Branch and bound on static targets.
    Bnb,
    /// Clairvoyant: the true future, planned as NU.
    Cs,
}

impl Method {
    /// Every method, in the paper's table order.
    pub const ALL: [Method; 8] = [
        Method::Ours,
        Method::Nu,
        Method::Ntp,
        Method::Milp,
        Method::Bnb,
        Method::OursG,
        Method::OursP10,
        Method::Cs,
    ];

    /// The name used in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Ours => "Ours",
            Method::OursG => "Ours-G",
            Method::OursP10 => "Ours-P10",
            Method::Nu => "NU",
            Method::Ntp => "NTP",
            Method::Milp => "MILP",
            Method::Bnb => "BnB",
            Method::Cs => "CS",
        }
    }

    /// Parses a name (case-insensitive).
    pub fn parse(name: &str) -> Option<Method> {
        Method::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(name))
    }

    /// The assignment search of this method.
    pub fn search(self) -> SearchMethod {
        match self {
            Method::Milp => SearchMethod::Milp,
            Method::Bnb => SearchMethod::BranchAndBound,
            _ => SearchMethod::CpMcts,
        }
    }

    /// Whether Eval uses the CP regions.
    pub fn uses_regions(self) -> bool {
        matches!(self, Method::Ours | Method::OursG | Method::OursP10)
    }

    /// Why this build cannot run the method (`None`: it can); only MILP can be missing.
    pub fn unavailable(self) -> Option<&'static str> {
        (self == Method::Milp && !MILP_AVAILABLE).then_some(MILP_UNAVAILABLE)
    }

    /// Whether the method is only meaningful online (periodic replanning, clairvoyance).
    pub fn online_only(self) -> bool {
        matches!(self, Method::OursP10 | Method::Cs)
    }
}
