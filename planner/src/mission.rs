//! The team's mission φ(t): the tasks released so far, their R-posets joined into one team
//! poset, and the execution status of every subtask.

use crate::ltl::CoSafe;
use crate::poset::RPoset;
use crate::scene::Scenario;

/// A problem with a task, naming the task and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("task `{task}`: {message}")]
pub struct TaskError {
    /// Task name.
    pub task: String,
    /// What is wrong.
    pub message: String,
}

/// Execution status of one subtask.
#[derive(Debug, Clone, PartialEq)]
pub enum SubtaskStatus {
    /// Not started (it may be assigned in the current plan).
    Pending,
    /// Started at `start` by `robots`; ends at `start + duration`.
    InProgress {
        /// Start time.
        start: f64,
        /// Robots executing it.
        robots: Vec<usize>,
        /// The action of each robot in `robots`, in the same order (from the group's matching).
        actions: Vec<String>,
    },
    /// Finished.
    Done {
        /// Start time.
        start: f64,
        /// End time.
        end: f64,
        /// Robots that executed it.
        robots: Vec<usize>,
    },
}

/// One subtask of the team poset, resolved against the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionSubtask {
    /// The proposition it makes true, e.g. `monitor_a`.
    pub proposition: String,
    /// Index of its task in [`Mission::tasks`].
    pub task: usize,
    /// Collaboration index.
    pub collaboration: usize,
    /// Target index.
    pub target: usize,
    /// Status.
    pub status: SubtaskStatus,
}

/// A released task.
#[derive(Debug, Clone)]
pub struct MissionTask {
    /// Task name.
    pub name: String,
    /// The formula.
    pub formula: CoSafe,
    /// Formula text as given.
    pub text: String,
    /// Release time, s.
    pub release: f64,
    /// Priority weight.
    pub priority: f64,
    /// Whether it was cancelled (its pending subtasks are dropped from planning).
    pub cancelled: bool,
}

/// The mission: tasks, the team poset over all their subtasks, and execution status.
#[derive(Debug, Clone, Default)]
pub struct Mission {
    /// Released tasks, in release order.
    pub tasks: Vec<MissionTask>,
    /// All subtasks of all released tasks.
    pub subtasks: Vec<MissionSubtask>,
    /// Precedence pairs (earlier, later) over subtask indices.
    pub precedence: Vec<(usize, usize)>,
    /// Mutual-exclusion pairs over subtask indices.
    pub exclusion: Vec<(usize, usize)>,
}

impl Mission {
    /// Parses `formula`, builds its R-poset and appends it to the team poset (φ(t) ∧ φ_new).
    /// On error nothing is added. Returns the new task's index.
    pub fn release(
        &mut self,
        scenario: &Scenario,
        name: &str,
        formula: &str,
        release: f64,
        priority: f64,
    ) -> Result<usize, TaskError> {
        let err = |message: String| TaskError {
            task: name.to_string(),
            message,
        };
        let cosafe =
            crate::scene::check_task_formula(scenario, formula).map_err(|e| err(e.to_string()))?;
        let task = self.tasks.len();
        let poset = RPoset::for_formula(&cosafe, task).map_err(|e| err(e.to_string()))?;
        let base = self.subtasks.len();
        let mut added = Vec::new();
        for st in &poset.subtasks {
            let [prop] = st.props.as_slice() else {
                return Err(err(format!(
                    "subtask {{{}}} needs several collaborations at once; each subtask must make \
                     exactly one proposition true",
                    st.props.join(", ")
                )));
            };
            let (collaboration, target) = scenario.resolve_proposition(prop).ok_or_else(|| {
                err(format!(
                    "proposition `{prop}` names no collaboration and target"
                ))
            })?;
            added.push(MissionSubtask {
                proposition: prop.clone(),
                task,
                collaboration,
                target,
                status: SubtaskStatus::Pending,
            });
        }
        self.subtasks.extend(added);
        self.precedence
            .extend(poset.precedence.iter().map(|&(a, b)| (a + base, b + base)));
        self.exclusion
            .extend(poset.exclusion.iter().map(|&(a, b)| (a + base, b + base)));
        self.tasks.push(MissionTask {
            name: name.to_string(),
            formula: cosafe,
            text: formula.to_string(),
            release,
            priority,
            cancelled: false,
        });
        Ok(task)
    }

    /// Indices of subtasks still to be planned (pending, of tasks not cancelled).
    pub fn pending(&self) -> Vec<usize> {
        (0..self.subtasks.len())
            .filter(|&i| {
                self.subtasks[i].status == SubtaskStatus::Pending
                    && !self.tasks[self.subtasks[i].task].cancelled
            })
            .collect()
    }

    /// Whether every subtask of every non-cancelled task is done.
    pub fn complete(&self) -> bool {
        self.subtasks
            .iter()
            .all(|s| matches!(s.status, SubtaskStatus::Done { .. }) || self.tasks[s.task].cancelled)
    }

    /// Predecessors of subtask `j`.
    pub fn predecessors(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        self.precedence
            .iter()
            .filter(move |p| p.1 == j)
            .map(|p| p.0)
    }

    /// Subtasks mutually exclusive with `j`.
    pub fn exclusive_with(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        self.exclusion.iter().filter_map(move |&(a, b)| {
            if a == j {
                Some(b)
            } else if b == j {
                Some(a)
            } else {
                None
            }
        })
    }

    /// Completion time of task `k`: the end of its last subtask, if all are done.
    pub fn task_completion(&self, k: usize) -> Option<f64> {
        let mut last: Option<f64> = None;
        for s in self.subtasks.iter().filter(|s| s.task == k) {
            match s.status {
                SubtaskStatus::Done { end, .. } => {
                    last = Some(last.map_or(end, |l: f64| l.max(end)))
                }
                _ => return None,
            }
        }
        last
    }
}
