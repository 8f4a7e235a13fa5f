//! Checks of the device against the CPU reference: the start-up self-check of the kernels
//! ([`checked_kernels`]), the spot check of each new problem's first plans ([`spot_check`],
//! [`Strikes`]) and the check that every result completes its request ([`complete_plans`]).

use std::sync::Mutex;

use super::device::{DeviceError, Gpu, failure_of};
use crate::problem::{PlanRequest, Problem};
use crate::sim::PlanOutcome;
use crate::{Backend, BackendError, CpuBackend};

/// Why a check gave the device (or a kernel set) up.
#[derive(Debug, thiserror::Error)]
pub(super) enum CheckError {
    /// The CPU reference itself refused the batch.
    #[error("the CPU reference failed: {0}")]
    Reference(#[source] BackendError),
    /// The device call failed.
    #[error(transparent)]
    Device(#[from] DeviceError),
    /// A result is not a complete plan extending its request.
    #[error(
        "the device returned an incomplete or invalid plan for request {request} \
         ({subtasks} subtasks, {steps} steps given)"
    )]
    IncompletePlan {
        /// The request's index in the batch.
        request: usize,
        /// Subtasks of the problem.
        subtasks: usize,
        /// Steps the request gave.
        steps: usize,
    },
    /// [`SPOT_CHECK_STRIKES`] spot checks in a row found disputes.
    #[error(
        "{SPOT_CHECK_STRIKES} spot checks in a row found results off the CPU reference beyond \
         the tolerance ({first})"
    )]
    Strikes {
        /// The last check's first dispute.
        first: String,
    },
    /// More plans of the start-up self-check differ than [`SELF_CHECK_DISPUTES_ALLOWED`].
    #[error("{count} plans differ from the CPU reference, the first: {first}")]
    SelfCheck {
        /// Plans that differ.
        count: usize,
        /// The first difference.
        first: String,
    },
}

/// The first plans' results against the CPU reference (assignments equal, values within
/// [`crate::sim::ETA_TOLERANCE`]), run on the first batch of every new problem: a kernel that
/// is wrong on this problem's shape is caught before its plans steer a search. Returns the
/// disputed plans (index in the batch, the CPU's outcome) and a description of the first.
pub(super) fn spot_check(
    problem: &Problem,
    plans: &[PlanRequest],
    outcomes: &[PlanOutcome],
) -> Result<(Vec<(usize, PlanOutcome)>, String), CheckError> {
    let n = plans.len().min(SPOT_CHECK_PLANS);
    let want = CpuBackend
        .run(problem, &plans[..n])
        .map_err(CheckError::Reference)?;
    let mut disputed = Vec::new();
    let mut first = String::new();
    for (i, (w, g)) in want.into_iter().zip(outcomes).enumerate() {
        if let Some(d) = crate::testgen::outcome_difference(&w, g, crate::sim::ETA_TOLERANCE) {
            if first.is_empty() {
                first = format!("plan {i}: {d}");
            }
            disputed.push((i, w));
        }
    }
    Ok((disputed, first))
}

/// Plans of a new problem's first batch checked against the CPU reference.
const SPOT_CHECK_PLANS: usize = 2;

/// Spot checks in a row (each on a new problem, or on the next batch of a problem whose check
/// found a dispute) that must find a dispute before the device counts as wrong and is given
/// up. One dispute is what a rounding at the edge of a margin gives (see `sim::TIE`); a wrong
/// kernel disputes every check.
pub(super) const SPOT_CHECK_STRIKES: u32 = 3;

/// Plans of the start-up self-check whose results may differ from the CPU reference (a
/// rounding at the edge of a margin on hardware) before the kernels count as failed.
const SELF_CHECK_DISPUTES_ALLOWED: usize = 1;

/// What a spot check's finding means for the device (see [`SPOT_CHECK_STRIKES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Verdict {
    /// No dispute: the problem is checked.
    Checked,
    /// A dispute: the disputed plans take the CPU's results, the device stays, and the next
    /// batch of the problem is checked again.
    Disputed,
    /// The last [`SPOT_CHECK_STRIKES`] checks all found disputes: the device is given up.
    Wrong,
}

/// Consecutive spot checks that found a dispute.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Strikes(u32);

impl Strikes {
    /// Records a spot check that found `disputes` plans off.
    pub(super) fn record(&mut self, disputes: usize) -> Verdict {
        if disputes == 0 {
            self.0 = 0;
            return Verdict::Checked;
        }
        self.0 += 1;
        if self.0 >= SPOT_CHECK_STRIKES {
            Verdict::Wrong
        } else {
            Verdict::Disputed
        }
    }
}

/// Problems in the start-up self-check: odd seeds use a cluttered obstacle map, and the last
/// is a wide one (more than 64 robots, a two-robot subtask with 66 groups, z = 80 > 64).
const SELF_CHECK_PROBLEMS: u32 = 5;

/// Runs the self-check and falls back from wide to single-lane kernels when it fails; returns
/// whether the device is usable and what happened.
pub(super) fn checked_kernels(gpu: &mut Gpu, failure: &Mutex<Option<String>>) -> (bool, String) {
    let first = if gpu.single_lane {
        "single-lane"
    } else {
        "wide"
    };
    match self_check_kernels(gpu, failure) {
        Ok(n) => (
            true,
            format!("{first} kernels passed the start-up self-check ({n} plans)"),
        ),
        Err(why) if !gpu.single_lane && failure_of(failure).is_none() => {
            gpu.single_lane = true;
            match self_check_kernels(gpu, failure) {
                Ok(n) => (
                    true,
                    format!(
                        "wide kernels failed the start-up self-check ({why}); the single-lane \
                         kernels passed ({n} plans) and are used"
                    ),
                ),
                Err(why2) => (
                    false,
                    format!(
                        "the start-up self-check failed for the wide kernels ({why}) and the \
                         single-lane ones ({why2}); batches run on the CPU backend"
                    ),
                ),
            }
        }
        Err(why) => (
            false,
            format!(
                "{first} kernels failed the start-up self-check ({why}); batches run on the \
                 CPU backend"
            ),
        ),
    }
}

/// The kernels against the CPU reference on [`SELF_CHECK_PROBLEMS`] small random batches;
/// returns the plans checked or the first difference.
fn self_check_kernels(gpu: &mut Gpu, failure: &Mutex<Option<String>>) -> Result<usize, CheckError> {
    let mut plans_checked = 0;
    let mut differences = Vec::new();
    for seed in 0..SELF_CHECK_PROBLEMS {
        let wide = seed + 1 == SELF_CHECK_PROBLEMS;
        let mut problem = if wide {
            crate::testgen::wide_problem(0x5e1f_0000 + seed, 80)
        } else {
            crate::testgen::random_problem(0x5e1f_0000 + seed, 16)
        };
        if seed % 2 == 1 || wide {
            problem.obstacles = crate::testgen::cluttered_map(seed);
        }
        let plans = crate::testgen::random_plans(&problem, seed, if wide { 4 } else { 16 });
        let want = CpuBackend
            .run(&problem, &plans)
            .map_err(CheckError::Reference)?;
        let (got, _, _) = gpu.run(&problem, problem.fingerprint(), &plans, failure)?;
        for (w, g) in want.iter().zip(&got) {
            let (w, g) = (std::slice::from_ref(w), std::slice::from_ref(g));
            if let Some(d) = crate::testgen::first_difference(w, g, crate::sim::ETA_TOLERANCE) {
                differences.push(format!("problem {seed}: {d}"));
            }
        }
        if differences.len() > SELF_CHECK_DISPUTES_ALLOWED {
            return Err(CheckError::SelfCheck {
                count: differences.len(),
                first: differences[0].clone(),
            });
        }
        plans_checked += plans.len();
    }
    if let Some(d) = differences.first() {
        eprintln!(
            "note: GPU self-check: 1 of {plans_checked} plans differs from the CPU reference \
             ({d}), as a rounding at the edge of a margin may; the kernels pass"
        );
    }
    Ok(plans_checked)
}

/// Checks that every outcome completes its request: the request's steps first, then every
/// other subtask once, in an order and with groups the problem allows.
pub(super) fn complete_plans(
    problem: &Problem,
    plans: &[PlanRequest],
    outcomes: &[PlanOutcome],
) -> Result<(), CheckError> {
    for (i, (plan, outcome)) in plans.iter().zip(outcomes).enumerate() {
        let done = PlanRequest {
            assigned: outcome.assignment.clone(),
            seed: plan.seed,
        };
        let complete = done.assigned.len() == problem.subtasks.len()
            && done.assigned.starts_with(&plan.assigned)
            && problem.validate_plan(i, &done).is_ok();
        if !complete {
            return Err(CheckError::IncompletePlan {
                request: i,
                subtasks: problem.subtasks.len(),
                steps: plan.assigned.len(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_disputes_in_a_row_make_a_device_wrong() {
        let mut s = Strikes::default();
        assert_eq!(s.record(0), Verdict::Checked);
        assert_eq!(s.record(2), Verdict::Disputed);
        assert_eq!(s.record(1), Verdict::Disputed);
        // A clean check in between starts the count again.
        assert_eq!(s.record(0), Verdict::Checked);
        for _ in 1..SPOT_CHECK_STRIKES {
            assert_eq!(s.record(1), Verdict::Disputed);
        }
        assert_eq!(s.record(1), Verdict::Wrong);
    }
}
