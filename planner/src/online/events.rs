//! What one step of the loop decided or saw, owned: [`StepEvent`] is what
//! [`super::OnlinePlanner::step`] returns, and [`StepEvent::as_run_event`] lends it to a
//! link as today's [`RunEvent`].

use super::{Plan, ReplanEvent, RunEvent};
use crate::predict::Forecast;

/// An owned [`RunEvent`]: the same variants and fields.
#[derive(Debug, Clone)]
pub enum StepEvent {
    /// A task was released (timed, by a rule, or submitted at run time).
    Released {
        /// Mission time.
        time: f64,
        /// Task name.
        task: String,
        /// Formula text.
        formula: String,
    },
    /// A task submitted at run time was rejected.
    Rejected {
        /// Mission time.
        time: f64,
        /// Task name.
        task: String,
        /// Why.
        error: String,
    },
    /// Forecasts used by a search.
    Forecasts {
        /// Mission time.
        time: f64,
        /// One per target.
        forecasts: Vec<Forecast>,
    },
    /// A replanning happened; `plan` is the plan in force afterwards.
    Replanned {
        /// The event.
        event: ReplanEvent,
        /// The plan in force.
        plan: Plan,
    },
    /// A subtask started.
    Started {
        /// Mission time.
        time: f64,
        /// Mission subtask index.
        subtask: usize,
        /// Its proposition.
        proposition: String,
        /// Its robots.
        robots: Vec<usize>,
    },
    /// A subtask finished.
    Completed {
        /// Mission time (its end).
        time: f64,
        /// Mission subtask index.
        subtask: usize,
        /// Its proposition.
        proposition: String,
        /// Its robots.
        robots: Vec<usize>,
    },
    /// A robot failed.
    Failed {
        /// Mission time.
        time: f64,
        /// Robot index.
        robot: usize,
    },
    /// Planning failed and the robots are held.
    Holding {
        /// Mission time.
        time: f64,
        /// Why planning failed.
        reason: String,
    },
    /// Planning succeeded again after [`StepEvent::Holding`].
    Resumed {
        /// Mission time.
        time: f64,
        /// How long the robots were held, s.
        held_for: f64,
    },
    /// A moving target's first real position arrived.
    TargetAcquired {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
    },
    /// Subtasks wait because their target has not been observed yet.
    TargetAwaited {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
        /// Pending subtasks on it.
        subtasks: usize,
    },
    /// A target moved faster than its plausible top speed allows.
    TargetJumped {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
        /// The implied speed, m/s.
        speed: f64,
        /// The plausible top speed, m/s.
        limit: f64,
    },
}

impl StepEvent {
    /// The event as a link hears it.
    pub fn as_run_event(&self) -> RunEvent<'_> {
        match self {
            StepEvent::Released {
                time,
                task,
                formula,
            } => RunEvent::Released {
                time: *time,
                task,
                formula,
            },
            StepEvent::Rejected { time, task, error } => RunEvent::Rejected {
                time: *time,
                task,
                error,
            },
            StepEvent::Forecasts { time, forecasts } => RunEvent::Forecasts {
                time: *time,
                forecasts,
            },
            StepEvent::Replanned { event, plan } => RunEvent::Replanned { event, plan },
            StepEvent::Started {
                time,
                subtask,
                proposition,
                robots,
            } => RunEvent::Started {
                time: *time,
                subtask: *subtask,
                proposition,
                robots,
            },
            StepEvent::Completed {
                time,
                subtask,
                proposition,
                robots,
            } => RunEvent::Completed {
                time: *time,
                subtask: *subtask,
                proposition,
                robots,
            },
            StepEvent::Failed { time, robot } => RunEvent::Failed {
                time: *time,
                robot: *robot,
            },
            StepEvent::Holding { time, reason } => RunEvent::Holding {
                time: *time,
                reason,
            },
            StepEvent::Resumed { time, held_for } => RunEvent::Resumed {
                time: *time,
                held_for: *held_for,
            },
            StepEvent::TargetAcquired { time, target } => RunEvent::TargetAcquired {
                time: *time,
                target: *target,
            },
            StepEvent::TargetAwaited {
                time,
                target,
                subtasks,
            } => RunEvent::TargetAwaited {
                time: *time,
                target: *target,
                subtasks: *subtasks,
            },
            StepEvent::TargetJumped {
                time,
                target,
                speed,
                limit,
            } => RunEvent::TargetJumped {
                time: *time,
                target: *target,
                speed: *speed,
                limit: *limit,
            },
        }
    }
}
