//! The task table both bridges serve: every task of the mission (scene tasks, reactive rules,
//! submissions over the bus) and every rejected submission, with one life for all of them.
//!
//! ```text
//!            submit (formula checked at once)
//!   ──────► Submitted ──released──► Pending ──a subtask starts──► Active ──all done──► Completed
//!     │          │                     │                            │
//!     │          └────────────── cancel ┴────────────────────────────┴──► Cancelled
//!     │          └────────────── run ends unfinished ────────────────────► Failed
//!     └─ bad formula ─► Rejected          (scene tasks enter at Pending when released)
//! ```
//!
//! The table does no I/O. Each bridge maps its requests onto [`TaskTable::submit`] and
//! [`TaskTable::cancel`], feeds it the loop's events, and turns the [`Transition`]s it drains
//! into its own wire messages (LCM `task_reply_t`, ROS `TaskEvent`).

use crate::mission::{self, Mission};
use crate::scene::Scenario;

/// A task's state. The same states, with the same meaning, on every bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskState {
    /// Submitted over the bus and accepted; the loop has not released it yet.
    Submitted,
    /// In the mission, nothing started.
    Pending,
    /// A subtask has started.
    Active,
    /// Every subtask is done.
    Completed,
    /// Cancelled by a request.
    Cancelled,
    /// Unfinished when the run ended.
    Failed,
    /// A submission that was not accepted (its error is the message).
    Rejected,
}

impl TaskState {
    /// The state's name on the wire (`ListTasks.states`, summaries).
    pub fn as_str(self) -> &'static str {
        match self {
            TaskState::Submitted => "submitted",
            TaskState::Pending => "pending",
            TaskState::Active => "active",
            TaskState::Completed => "completed",
            TaskState::Cancelled => "cancelled",
            TaskState::Failed => "failed",
            TaskState::Rejected => "rejected",
        }
    }

    /// Whether the task can still run (and so be cancelled).
    pub fn is_open(self) -> bool {
        matches!(
            self,
            TaskState::Submitted | TaskState::Pending | TaskState::Active
        )
    }
}

impl std::fmt::Display for TaskState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A task known to the table.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TaskEntry {
    /// Id (the bus's handle).
    pub id: i64,
    /// Name in the mission (`<prefix>-<id>` for submissions).
    pub name: String,
    /// Formula text.
    pub formula: String,
    /// Priority (the request's; the scene's weight, rounded, for scene tasks).
    pub priority: i32,
    /// State.
    pub state: TaskState,
    /// Detail: what the last change was, the error of a rejected task, why a task failed.
    pub message: String,
    /// Whether it came over the bus (not from the scene).
    pub submitted: bool,
    /// The submitting request, where the bus has request ids (LCM).
    pub request_id: Option<i64>,
    #[serde(skip)]
    subtasks: Vec<usize>,
    #[serde(skip)]
    done: Vec<usize>,
}

/// One change of a task's state, for the bus to announce.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Index of the task in [`TaskTable::tasks`].
    pub task: usize,
    /// The task's id.
    pub id: i64,
    /// The state before; `None` when the task entered the table.
    pub from: Option<TaskState>,
    /// The state now.
    pub to: TaskState,
    /// Detail: the formula of a task entering as submitted or pending, else the entry's new
    /// message.
    pub message: String,
}

/// Why a request to the task table was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskRequestError {
    /// The formula is empty.
    #[error("empty formula")]
    EmptyFormula,
    /// The requested id belongs to another task.
    #[error("task id {0} is already in use")]
    IdInUse(i64),
    /// The formula does not parse or names what the scene lacks; the task is kept as
    /// rejected under `id`.
    #[error("{source}")]
    Invalid {
        /// The rejected task's id.
        id: i64,
        /// The mission's error (with the formula position).
        source: mission::TaskError,
    },
    /// No task has this id.
    #[error("no task with id {0}")]
    NoSuchTask(i64),
    /// The task has already ended.
    #[error("task {id} is already {state}")]
    NotOpen {
        /// The task's id.
        id: i64,
        /// Its state.
        state: TaskState,
    },
}

/// The task table: states, the submissions and cancellations waiting for the loop, and the
/// transitions waiting to be announced.
#[derive(Debug, Clone)]
pub struct TaskTable {
    scenario: Scenario,
    prefix: String,
    /// The loop's mission as far as the table follows it (which subtasks are whose).
    shadow: Mission,
    tasks: Vec<TaskEntry>,
    next_id: i64,
    submissions: Vec<(String, String, f64)>,
    cancellations: Vec<String>,
    transitions: Vec<Transition>,
}

impl TaskTable {
    /// An empty table for `scenario`; submissions are named `<prefix>-<id>`, ids start at 1.
    pub fn new(scenario: &Scenario, prefix: &str) -> TaskTable {
        TaskTable {
            scenario: scenario.clone(),
            prefix: prefix.to_string(),
            shadow: Mission::default(),
            tasks: Vec::new(),
            next_id: 1,
            submissions: Vec::new(),
            cancellations: Vec::new(),
            transitions: Vec::new(),
        }
    }

    /// Every task, in the order they entered.
    pub fn tasks(&self) -> &[TaskEntry] {
        &self.tasks
    }

    /// The task with id `id`.
    pub fn get(&self, id: i64) -> Option<&TaskEntry> {
        self.tasks.iter().find(|t| t.id == id)
    }

    /// The mission as the table follows it (its subtasks' targets, for plan summaries).
    pub fn mission(&self) -> &Mission {
        &self.shadow
    }

    /// The task that mission subtask `subtask` belongs to.
    pub fn task_of_subtask(&self, subtask: usize) -> Option<&TaskEntry> {
        self.tasks.iter().find(|t| t.subtasks.contains(&subtask))
    }

    /// Submits `formula` with `priority` (≤ 0: weight 1). `requested_id` > 0 asks for that
    /// id; otherwise the next free one is used. The formula is checked against the scene at
    /// once, the same check the loop makes on release, so that the caller hears its error
    /// now; a rejected submission stays in the table as [`TaskState::Rejected`].
    pub fn submit(
        &mut self,
        formula: &str,
        priority: i32,
        requested_id: Option<i64>,
        request_id: Option<i64>,
    ) -> Result<i64, TaskRequestError> {
        if formula.trim().is_empty() {
            return Err(TaskRequestError::EmptyFormula);
        }
        let id = match requested_id.filter(|&id| id > 0) {
            Some(id) if self.get(id).is_some() => return Err(TaskRequestError::IdInUse(id)),
            Some(id) => id,
            None => self.next_id,
        };
        self.next_id = self.next_id.max(id + 1);
        let name = format!("{}-{id}", self.prefix);
        let weight = if priority > 0 { priority as f64 } else { 1.0 };
        let check = Mission::default().release(&self.scenario, &name, formula, 0.0, weight);
        let (state, message) = match &check {
            Ok(_) => (TaskState::Submitted, "submitted".to_string()),
            Err(e) => (TaskState::Rejected, e.to_string()),
        };
        let detail = if check.is_ok() { formula } else { &message };
        let detail = detail.to_string();
        self.enter(
            TaskEntry {
                id,
                name: name.clone(),
                formula: formula.to_string(),
                priority,
                state,
                message,
                submitted: true,
                request_id,
                subtasks: Vec::new(),
                done: Vec::new(),
            },
            &detail,
        );
        match check {
            Ok(_) => {
                self.submissions.push((name, formula.to_string(), weight));
                Ok(id)
            }
            Err(source) => Err(TaskRequestError::Invalid { id, source }),
        }
    }

    /// Cancels task `id` with `reason` as its message; only an open task can be cancelled.
    pub fn cancel(&mut self, id: i64, reason: &str) -> Result<(), TaskRequestError> {
        let i = self
            .tasks
            .iter()
            .position(|t| t.id == id)
            .ok_or(TaskRequestError::NoSuchTask(id))?;
        let state = self.tasks[i].state;
        if !state.is_open() {
            return Err(TaskRequestError::NotOpen { id, state });
        }
        self.cancellations.push(self.tasks[i].name.clone());
        self.set_state(i, TaskState::Cancelled, reason);
        Ok(())
    }

    /// The loop released `task`: a submission moves to pending (one cancelled in the same
    /// step stays cancelled), a task not seen before (from the scene) enters as pending.
    /// Returns the task's index, and a notice when its subtasks cannot be followed.
    pub fn released(&mut self, task: &str, formula: &str, time: f64) -> (usize, Option<String>) {
        let known = self.tasks.iter().position(|t| {
            t.name == task
                && t.submitted
                && t.subtasks.is_empty()
                && matches!(t.state, TaskState::Submitted | TaskState::Cancelled)
        });
        let i = match known {
            Some(i) => i,
            None => {
                let id = self.next_id;
                self.next_id += 1;
                let priority = self.scenario.task_priority(task).unwrap_or(1.0).round() as i32;
                self.enter(
                    TaskEntry {
                        id,
                        name: task.to_string(),
                        formula: formula.to_string(),
                        priority,
                        state: TaskState::Pending,
                        message: "released".to_string(),
                        submitted: false,
                        request_id: None,
                        subtasks: Vec::new(),
                        done: Vec::new(),
                    },
                    formula,
                );
                self.tasks.len() - 1
            }
        };
        let notice = match follow_release(&mut self.shadow, &self.scenario, task, formula, time) {
            Ok(subtasks) => {
                self.tasks[i].subtasks = subtasks;
                None
            }
            Err(msg) => Some(msg),
        };
        if self.tasks[i].state == TaskState::Submitted {
            self.set_state(i, TaskState::Pending, "accepted");
        }
        (i, notice)
    }

    /// The loop refused to release `task` (`error` says why): the open task of that name that
    /// has not started is rejected.
    pub fn rejected(&mut self, task: &str, error: &str) {
        if let Some(i) = self.tasks.iter().rposition(|t| {
            t.name == task && matches!(t.state, TaskState::Submitted | TaskState::Pending)
        }) {
            self.set_state(i, TaskState::Rejected, error);
        }
    }

    /// Mission subtask `subtask` started: its pending task becomes active.
    pub fn started(&mut self, subtask: usize) {
        if let Some(i) = self.index_of_subtask(subtask)
            && self.tasks[i].state == TaskState::Pending
        {
            self.set_state(i, TaskState::Active, "started");
        }
    }

    /// Mission subtask `subtask` completed; the task completes with its last subtask.
    /// Returns the task's index.
    pub fn completed(&mut self, subtask: usize) -> Option<usize> {
        let i = self.index_of_subtask(subtask)?;
        let t = &mut self.tasks[i];
        if !t.done.contains(&subtask) {
            t.done.push(subtask);
        }
        if t.done.len() == t.subtasks.len()
            && matches!(t.state, TaskState::Pending | TaskState::Active)
        {
            self.set_state(i, TaskState::Completed, "completed");
        }
        Some(i)
    }

    /// The run ended at `end_time`: every open task fails.
    pub fn finish(&mut self, end_time: f64) {
        let msg = format!("unfinished when the run ended at t = {end_time:.1} s");
        for i in 0..self.tasks.len() {
            if self.tasks[i].state.is_open() {
                self.set_state(i, TaskState::Failed, &msg);
            }
        }
    }

    /// The accepted submissions since the last call, for the loop: (name, formula, weight).
    pub fn take_submissions(&mut self) -> Vec<(String, String, f64)> {
        std::mem::take(&mut self.submissions)
    }

    /// The cancelled tasks' names since the last call, for the loop.
    pub fn take_cancellations(&mut self) -> Vec<String> {
        std::mem::take(&mut self.cancellations)
    }

    /// The state changes since the last call, oldest first, for the bus to announce.
    pub fn take_transitions(&mut self) -> Vec<Transition> {
        std::mem::take(&mut self.transitions)
    }

    fn index_of_subtask(&self, subtask: usize) -> Option<usize> {
        self.tasks
            .iter()
            .position(|t| t.subtasks.contains(&subtask))
    }

    /// Adds `entry`; its transition carries `detail` (the formula, or the rejection).
    fn enter(&mut self, entry: TaskEntry, detail: &str) {
        self.transitions.push(Transition {
            task: self.tasks.len(),
            id: entry.id,
            from: None,
            to: entry.state,
            message: detail.to_string(),
        });
        self.tasks.push(entry);
    }

    fn set_state(&mut self, i: usize, state: TaskState, message: &str) {
        let t = &mut self.tasks[i];
        if t.state == state {
            return;
        }
        self.transitions.push(Transition {
            task: i,
            id: t.id,
            from: Some(t.state),
            to: state,
            message: message.to_string(),
        });
        t.state = state;
        t.message = message.to_string();
    }
}

/// Releases `task` into `shadow`, a copy of the mission the table keeps to know which mission
/// subtasks belong to which task, and returns those subtasks' indices.
fn follow_release(
    shadow: &mut Mission,
    scenario: &Scenario,
    task: &str,
    formula: &str,
    time: f64,
) -> Result<Vec<usize>, String> {
    let k = shadow
        .release(scenario, task, formula, time, 1.0)
        .map_err(|e| format!("task `{task}`: cannot follow its subtasks: {e}"))?;
    Ok((0..shadow.subtasks.len())
        .filter(|&s| shadow.subtasks[s].task == k)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> TaskTable {
        TaskTable::new(&Scenario::load("lab").unwrap(), "bus")
    }

    fn states(t: &mut TaskTable) -> Vec<(i64, Option<TaskState>, TaskState)> {
        t.take_transitions()
            .into_iter()
            .map(|tr| (tr.id, tr.from, tr.to))
            .collect()
    }

    #[test]
    fn submissions_are_checked_at_once_and_keep_their_ids() {
        let mut t = table();
        assert_eq!(t.submit("F scout_s1", 3, None, Some(7)), Ok(1));
        assert_eq!(
            t.take_submissions(),
            vec![("bus-1".into(), "F scout_s1".into(), 3.0)]
        );
        let e = t.submit("F (scout_s1 & ", 0, Some(42), None).unwrap_err();
        assert!(
            matches!(e, TaskRequestError::Invalid { id: 42, .. }),
            "{e:?}"
        );
        assert!(e.to_string().contains("bus-42") && e.to_string().contains("column"));
        assert_eq!(t.get(42).unwrap().state, TaskState::Rejected);
        assert_eq!(
            t.submit("F scout_s2", 0, Some(42), None),
            Err(TaskRequestError::IdInUse(42))
        );
        assert_eq!(
            t.submit("  ", 0, None, None),
            Err(TaskRequestError::EmptyFormula)
        );
        let e = t.submit("F photo_nowhere", 0, None, None).unwrap_err();
        assert!(e.to_string().contains("photo_nowhere"), "{e}");
        assert_eq!(
            t.get(43).unwrap().state,
            TaskState::Rejected,
            "ids go on after 42"
        );
        assert!(
            t.take_submissions().is_empty(),
            "rejections never reach the loop"
        );
        assert_eq!(
            states(&mut t),
            vec![
                (1, None, TaskState::Submitted),
                (42, None, TaskState::Rejected),
                (43, None, TaskState::Rejected)
            ]
        );
    }

    #[test]
    fn one_life_from_submission_or_scene_to_the_end() {
        let mut t = table();
        let id = t.submit("F scout_s1", 0, None, None).unwrap();
        t.take_transitions();
        let (i, notice) = t.released("bus-1", "F scout_s1", 0.0);
        assert_eq!((t.tasks()[i].id, notice), (id, None));
        // A scene task enters when the loop releases it.
        let (j, _) = t.released("s-s2", "F scout_s2", 0.0);
        assert!(!t.tasks()[j].submitted);
        assert_eq!(
            states(&mut t),
            vec![
                (1, Some(TaskState::Submitted), TaskState::Pending),
                (2, None, TaskState::Pending)
            ]
        );
        let s1 = (0..4).find(|&s| t.task_of_subtask(s).is_some_and(|e| e.id == 1));
        let s1 = s1.expect("the submission's subtask is followed");
        t.started(s1);
        t.started(s1);
        assert_eq!(t.completed(s1), Some(i));
        assert_eq!(
            states(&mut t),
            vec![
                (1, Some(TaskState::Pending), TaskState::Active),
                (1, Some(TaskState::Active), TaskState::Completed)
            ]
        );
        assert_eq!(
            t.cancel(1, "by request"),
            Err(TaskRequestError::NotOpen {
                id: 1,
                state: TaskState::Completed
            })
        );
        assert_eq!(t.cancel(9, "x"), Err(TaskRequestError::NoSuchTask(9)));
        t.cancel(2, "cancelled by request 5").unwrap();
        assert_eq!(t.take_cancellations(), vec!["s-s2".to_string()]);
        assert_eq!(t.tasks()[j].message, "cancelled by request 5");
        t.submit("F scout_s1", 0, None, None).unwrap();
        t.finish(12.0);
        let end = states(&mut t);
        assert_eq!(
            end.last(),
            Some(&(3, Some(TaskState::Submitted), TaskState::Failed))
        );
        assert!(t.get(3).unwrap().message.contains("t = 12.0 s"));
        assert_eq!(t.get(2).unwrap().state, TaskState::Cancelled);
    }

    #[test]
    fn a_submission_cancelled_before_its_release_stays_cancelled() {
        let mut t = table();
        t.submit("F scout_s1", 0, None, None).unwrap();
        t.cancel(1, "gone").unwrap();
        let (i, _) = t.released("bus-1", "F scout_s1", 0.0);
        assert_eq!(t.tasks()[i].state, TaskState::Cancelled);
        assert_eq!(
            t.tasks().len(),
            1,
            "no second entry for the same submission"
        );
    }

    #[test]
    fn a_released_task_is_followed_to_its_subtasks() {
        let scenario = Scenario::load("scene-1").unwrap();
        let mut shadow = Mission::default();
        let t = &scenario.tasks[0];
        let subtasks = follow_release(&mut shadow, &scenario, &t.name, &t.formula, 0.0).unwrap();
        assert!(!subtasks.is_empty());
        assert!(subtasks.iter().all(|&s| shadow.subtasks[s].task == 0));
        let e = follow_release(&mut shadow, &scenario, "bad", "F (", 0.0).unwrap_err();
        assert!(e.contains("task `bad`"), "{e}");
    }
}
