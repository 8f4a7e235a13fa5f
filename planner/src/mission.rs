//! The team's mission φ(t): the tasks released so far, their R-posets joined into one team
//! poset (with relations across tasks where one task's subtask could falsify another's
//! formula), and the execution status of every subtask.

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
    /// Parses `formula`, builds its R-poset and appends it to the team poset (φ(t) ∧ φ_new),
    /// with the relations across tasks that keep the tasks from falsifying each other (a task
    /// negating a proposition another makes true). On error nothing is added. Returns the new
    /// task's index.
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
        let mut next = self.clone();
        next.subtasks.extend(added);
        next.precedence
            .extend(poset.precedence.iter().map(|&(a, b)| (a + base, b + base)));
        next.exclusion
            .extend(poset.exclusion.iter().map(|&(a, b)| (a + base, b + base)));
        next.tasks.push(MissionTask {
            name: name.to_string(),
            formula: cosafe,
            text: formula.to_string(),
            release,
            priority,
            cancelled: false,
        });
        next.guard_across_tasks(task)?;
        *self = next;
        Ok(task)
    }

    /// Adds the relations across tasks that keep each task's negated propositions from being
    /// made true too early by another task's pending subtasks, for every pair that the newly
    /// released task `new` takes part in (as the task negating or as the one making true); see
    /// [`crate::poset::guard_candidates`]. Fails, naming the other task, when every candidate
    /// would make the precedence cyclic.
    fn guard_across_tasks(&mut self, new: usize) -> Result<(), TaskError> {
        let name = self.tasks[new].name.clone();
        let refuse = |message: String| TaskError {
            task: name.clone(),
            message,
        };
        let in_new: Vec<usize> = (0..self.subtasks.len())
            .filter(|&i| self.subtasks[i].task == new)
            .collect();
        for host in 0..self.tasks.len() {
            if self.tasks[host].cancelled {
                continue;
            }
            let negated = self.tasks[host].formula.negated_propositions();
            let foreign = |i: usize| {
                let s = &self.subtasks[i];
                s.task != host
                    && !self.tasks[s.task].cancelled
                    && s.status == SubtaskStatus::Pending
                    && negated.contains(&s.proposition)
            };
            let fresh: Vec<usize> = if host == new {
                (0..self.subtasks.len()).filter(|&i| foreign(i)).collect()
            } else {
                in_new.iter().copied().filter(|&i| foreign(i)).collect()
            };
            if fresh.is_empty() {
                continue;
            }
            let older: Vec<usize> = if host == new {
                Vec::new()
            } else {
                (0..self.subtasks.len())
                    .filter(|&i| foreign(i) && !in_new.contains(&i))
                    .collect()
            };
            let own: Vec<usize> = (0..self.subtasks.len())
                .filter(|&i| self.subtasks[i].task == host)
                .collect();
            let local: Vec<usize> = own.iter().chain(&older).chain(&fresh).copied().collect();
            let at = |global: usize| local.iter().position(|&g| g == global);
            let restrict = |pairs: &[(usize, usize)]| -> Vec<(usize, usize)> {
                pairs
                    .iter()
                    .filter_map(|&(a, b)| Some((at(a)?, at(b)?)))
                    .collect()
            };
            let props = |ids: &[usize]| -> Vec<Vec<String>> {
                ids.iter()
                    .map(|&i| vec![self.subtasks[i].proposition.clone()])
                    .collect()
            };
            let problem = crate::poset::GuardProblem {
                formula: &self.tasks[host].formula,
                own: props(&own),
                foreign: props(&local[own.len()..]),
                precedence: restrict(&self.precedence),
                exclusion: restrict(&self.exclusion),
                fresh: (own.len() + older.len()..local.len()).collect(),
                started: local
                    .iter()
                    .map(|&i| self.subtasks[i].status != SubtaskStatus::Pending)
                    .collect(),
            };
            let candidates = crate::poset::guard_candidates(&problem)
                .map_err(|e| refuse(format!("task `{}`: {e}", self.tasks[host].name)))?;
            let chosen = candidates.into_iter().find_map(|guard| {
                let precedence: Vec<(usize, usize)> = guard
                    .precedence
                    .iter()
                    .map(|&(a, b)| (local[a], local[b]))
                    .collect();
                self.stays_acyclic(&precedence)
                    .then_some((precedence, guard.exclusion))
            });
            let Some((precedence, exclusion)) = chosen else {
                let mut forbidden: Vec<&str> = fresh
                    .iter()
                    .map(|&i| self.subtasks[i].proposition.as_str())
                    .collect();
                forbidden.dedup();
                let forbidden = forbidden.join("`, `");
                let why = if host == new {
                    let mut others: Vec<&str> = fresh
                        .iter()
                        .map(|&i| self.tasks[self.subtasks[i].task].name.as_str())
                        .collect();
                    others.dedup();
                    let others = others.join("`, `");
                    format!(
                        "conflicts with task `{others}`: this task forbids `{forbidden}` for a \
                         while, which `{others}` makes true"
                    )
                } else {
                    format!(
                        "conflicts with task `{}`: that task forbids `{forbidden}` for a while, \
                         which this task makes true",
                        self.tasks[host].name
                    )
                };
                return Err(refuse(format!(
                    "{why}, and the planner finds no order of their subtasks that satisfies both"
                )));
            };
            for pair in precedence {
                if !self.precedence.contains(&pair) {
                    self.precedence.push(pair);
                }
            }
            for (a, b) in exclusion {
                let pair = (local[a].min(local[b]), local[a].max(local[b]));
                if !self.exclusion.contains(&pair) {
                    self.exclusion.push(pair);
                }
            }
        }
        Ok(())
    }

    /// Whether the precedence among pending subtasks stays acyclic with `extra` added (a cycle
    /// would leave every subtask on it waiting for another).
    fn stays_acyclic(&self, extra: &[(usize, usize)]) -> bool {
        let n = self.subtasks.len();
        let pending = |i: usize| self.subtasks[i].status == SubtaskStatus::Pending;
        let mut indegree = vec![0usize; n];
        let mut next: Vec<Vec<usize>> = vec![Vec::new(); n];
        for &(a, b) in self.precedence.iter().chain(extra) {
            if a != b && pending(a) && pending(b) {
                indegree[b] += 1;
                next[a].push(b);
            }
        }
        let mut ready: Vec<usize> = (0..n).filter(|&i| indegree[i] == 0).collect();
        let mut seen = 0;
        while let Some(i) = ready.pop() {
            seen += 1;
            for &j in &next[i] {
                indegree[j] -= 1;
                if indegree[j] == 0 {
                    ready.push(j);
                }
            }
        }
        seen == n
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

    /// Predecessors of subtask `j` (not those of a cancelled task that never started, which
    /// no longer hold anything back).
    pub fn predecessors(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        self.precedence
            .iter()
            .filter(move |p| p.1 == j)
            .map(|p| p.0)
            .filter(|&i| {
                let s = &self.subtasks[i];
                !(self.tasks[s.task].cancelled && s.status == SubtaskStatus::Pending)
            })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poset::{TraceEntry, check_released};

    fn scene() -> Scenario {
        let src = crate::scene::builtin_source("scene-1").expect("embedded");
        Scenario::from_toml_str(src, "scene-1").expect("loads")
    }

    fn id(m: &Mission, task: usize, prop: &str) -> usize {
        (0..m.subtasks.len())
            .find(|&i| m.subtasks[i].task == task && m.subtasks[i].proposition == prop)
            .expect("subtask")
    }

    /// Every way to run the subtasks one after another, each for `duration`, in an order that
    /// respects the precedence: schedules the online loop could produce.
    fn sequential_schedules(m: &Mission, duration: f64) -> Vec<Vec<TraceEntry>> {
        fn extend(m: &Mission, placed: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
            if placed.len() == m.subtasks.len() {
                out.push(placed.clone());
                return;
            }
            for j in 0..m.subtasks.len() {
                if !placed.contains(&j) && m.predecessors(j).all(|p| placed.contains(&p)) {
                    placed.push(j);
                    extend(m, placed, out);
                    placed.pop();
                }
            }
        }
        let mut orders = Vec::new();
        extend(m, &mut Vec::new(), &mut orders);
        orders
            .into_iter()
            .map(|order| {
                order
                    .iter()
                    .enumerate()
                    .map(|(k, &i)| {
                        let start = k as f64 * duration;
                        TraceEntry::new(
                            [m.subtasks[i].proposition.clone()],
                            start,
                            start + duration,
                        )
                    })
                    .collect()
            })
            .collect()
    }

    fn accepted(m: &Mission, trace: &[TraceEntry]) -> bool {
        let tasks: Vec<(CoSafe, f64)> = m
            .tasks
            .iter()
            .map(|t| (t.formula.clone(), t.release))
            .collect();
        check_released(&tasks, trace).unwrap()
    }

    #[test]
    fn another_tasks_film_waits_for_the_monitor_that_a_precondition_demands() {
        let s = scene();
        for order in [[0, 1], [1, 0]] {
            let formulas = ["F film_a", "(!film_a U monitor_a) & F film_a"];
            let mut m = Mission::default();
            for k in order {
                m.release(&s, &format!("t{k}"), formulas[k], 0.0, 1.0)
                    .unwrap();
            }
            // Task indices follow release order: the plain `F film_a` is the one released as t0.
            let plain = order.iter().position(|&k| k == 0).unwrap();
            let guarded = 1 - plain;
            let film = id(&m, plain, "film_a");
            let monitor = id(&m, guarded, "monitor_a");
            assert!(
                m.precedence.contains(&(monitor, film)),
                "{order:?}: {:?}",
                m.precedence
            );
            let schedules = sequential_schedules(&m, 5.0);
            assert!(schedules.iter().all(|s| accepted(&m, s)), "{order:?}");
            // Without the relation across tasks some schedule films first.
            let mut bare = m.clone();
            bare.precedence
                .retain(|&(a, b)| m.subtasks[a].task == m.subtasks[b].task);
            let schedules = sequential_schedules(&bare, 5.0);
            assert!(schedules.iter().any(|s| !accepted(&bare, s)), "{order:?}");
        }
    }

    #[test]
    fn a_task_that_no_order_satisfies_with_another_is_refused_and_nothing_is_lost() {
        let s = scene();
        let mut m = Mission::default();
        m.release(&s, "first", "(!film_a U monitor_a) & F film_a", 0.0, 1.0)
            .unwrap();
        let before = (m.subtasks.len(), m.precedence.clone(), m.exclusion.clone());
        let e = m
            .release(
                &s,
                "second",
                "(!monitor_a U film_a) & F monitor_a",
                0.0,
                1.0,
            )
            .unwrap_err();
        assert_eq!(e.task, "second");
        assert!(e.message.contains("`first`"), "{e}");
        assert_eq!(m.tasks.len(), 1);
        assert_eq!(
            (m.subtasks.len(), m.precedence.clone(), m.exclusion.clone()),
            before
        );
    }

    #[test]
    fn a_cancelled_tasks_pending_subtasks_hold_nothing_back() {
        let s = scene();
        let mut m = Mission::default();
        m.release(&s, "pre", "(!film_a U monitor_a) & F film_a", 0.0, 1.0)
            .unwrap();
        m.release(&s, "film", "F film_a", 0.0, 1.0).unwrap();
        let film = id(&m, 1, "film_a");
        assert_eq!(m.predecessors(film).count(), 1);
        m.tasks[0].cancelled = true;
        assert_eq!(m.predecessors(film).count(), 0);
    }

    #[test]
    fn a_task_released_later_is_judged_from_its_release() {
        let s = scene();
        let mut m = Mission::default();
        m.release(&s, "film", "F film_a", 0.0, 1.0).unwrap();
        m.release(&s, "pre", "(!film_a U monitor_a) & F film_a", 30.0, 1.0)
            .unwrap();
        // The first film ended before the second task was released: it is not in its word.
        let trace = [
            TraceEntry::new(["film_a"], 0.0, 10.0),
            TraceEntry::new(["monitor_a"], 30.0, 40.0),
            TraceEntry::new(["film_a"], 40.0, 50.0),
        ];
        assert!(accepted(&m, &trace));
        let from_zero = crate::poset::check_trace(
            &m.tasks
                .iter()
                .map(|t| t.formula.clone())
                .collect::<Vec<_>>(),
            &trace,
        )
        .unwrap();
        assert!(!from_zero);
    }
}
