//! The bridge core: the state both middleware links keep, with no I/O.
//!
//! A link owns one [`BridgeCore`] and does only what its bus needs: it decodes poses and
//! requests into [`BridgeCore::update_body`], [`BridgeCore::fail_robot`] and the
//! [`TaskTable`], asks the core for the [`Observation`] of a step and for each robot's
//! [`Step`], feeds it the loop's events ([`BridgeCore::on_event`]), and maps the results onto
//! its own wire types. The core holds
//! - the body table: one track per mapped body, its role, freshness and staleness notices;
//! - the task table ([`TaskTable`], shared behind a mutex with service threads);
//! - robot failures reported over the bus, each passed to the loop once;
//! - the dispatch schedule of every robot, the groups of the plan in force, its id and η;
//! - why the robots are held while planning fails;
//! - the notices for the operator, rate-limited where the input is not ours to control.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use nalgebra::{Point3, Vector3};

use super::task_table::TaskTable;
use super::{
    DispatchSchedule, LoopRate, NOTICE_SUMMARY_PERIOD, NoticeLimiter, Step, TrackedBody,
    staleness_notices, trouble_notice,
};
use crate::online::{Command, Observation, RunEvent};
use crate::scene::Scenario;
use crate::tracking::{MotionLimit, Role, TrackUpdate, fresh_positions};

/// Where the core's operator notices go.
pub type NoticeSink = Box<dyn FnMut(&str) + Send>;

/// A mapped body as the core sees it.
#[derive(Debug, Clone)]
pub struct BodyInfo {
    /// What the body is in the scene.
    pub role: Role,
    /// How staleness notices name it (`body id 3 (Ut1)`, `/vrpn/Ut1/pose (Ut1)`).
    pub describe: String,
}

/// A robot name that the scene does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no robot named `{0}` in the scene")]
pub struct UnknownRobot(pub String);

/// The state the two bridges share. See the module docs.
pub struct BridgeCore {
    scenario: Scenario,
    stale_after: f64,
    bodies: Vec<TrackedBody>,
    info: Vec<BodyInfo>,
    now: f64,
    tasks: Arc<Mutex<TaskTable>>,
    failures: Vec<usize>,
    failed: Vec<bool>,
    groups: HashMap<usize, Vec<usize>>,
    plan_id: u32,
    eta: f64,
    mean: f64,
    schedules: Vec<DispatchSchedule>,
    holding: Option<String>,
    loop_rate: LoopRate,
    limiter: NoticeLimiter,
    sink: Option<NoticeSink>,
    jumps: u64,
    out_of_order: u64,
}

/// Locks `m`, taking the data of a poisoned lock (a panicking service thread must not stop
/// the bridge).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl BridgeCore {
    /// A core for `scenario` with `bodies` (in the bus's map order), bodies going stale
    /// `stale_after` seconds after their last pose, and submissions named `<prefix>-<id>`.
    pub fn new(
        scenario: &Scenario,
        bodies: Vec<BodyInfo>,
        stale_after: f64,
        prefix: &str,
    ) -> BridgeCore {
        let n = scenario.robots.len();
        BridgeCore {
            scenario: scenario.clone(),
            stale_after,
            bodies: vec![TrackedBody::default(); bodies.len()],
            info: bodies,
            now: 0.0,
            tasks: Arc::new(Mutex::new(TaskTable::new(scenario, prefix))),
            failures: Vec::new(),
            failed: vec![false; n],
            groups: HashMap::new(),
            plan_id: 0,
            eta: f64::INFINITY,
            mean: f64::INFINITY,
            schedules: vec![DispatchSchedule::default(); n],
            holding: None,
            loop_rate: LoopRate::default(),
            limiter: NoticeLimiter::new(NOTICE_SUMMARY_PERIOD),
            sink: None,
            jumps: 0,
            out_of_order: 0,
        }
    }

    /// The scene.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The current step's time, s.
    pub fn now(&self) -> f64 {
        self.now
    }

    /// Sets the current step's time.
    pub fn set_now(&mut self, time: f64) {
        self.now = time;
    }

    /// Sets where notices go (default: nowhere).
    pub fn set_notice_sink(&mut self, sink: NoticeSink) {
        self.sink = Some(sink);
    }

    /// Shows `msg` to the operator.
    pub fn notify(&mut self, msg: &str) {
        if let Some(sink) = &mut self.sink {
            sink(msg);
        }
    }

    /// A notice about input we do not control: shown once per reason and summary period,
    /// counted otherwise.
    pub fn notify_limited(&mut self, reason: &str, detail: &str) {
        if let Some(line) = self.limiter.note(self.now, reason, detail) {
            self.notify(&line);
        }
    }

    /// Feeds the transport's drop `counters` (by reason, only growing) to the limiter, and
    /// shows the summary of held-back notices once a period.
    pub fn summarise_notices(&mut self, counters: &[(&str, u64)], detail: &str) {
        let mut lines = self.limiter.note_counters(self.now, counters, detail);
        lines.extend(self.limiter.summary(self.now));
        for line in lines {
            self.notify(&line);
        }
    }

    /// Notices recorded so far, shown or held back.
    pub fn notices_total(&self) -> u64 {
        self.limiter.total()
    }

    /// Takes a pose of body `b` at mission time `t`, in the mocap frame. Non-finite and
    /// out-of-order samples are dropped; a jump farther than the body can move restarts its
    /// velocity estimate (and is noticed).
    pub fn update_body(&mut self, b: usize, t: f64, mocap: Point3<f64>) -> TrackUpdate {
        let limit = MotionLimit::for_role(&self.scenario, self.info[b].role);
        let update = self.bodies[b].track.update_limited(
            t,
            mocap,
            &self.scenario.mocap_to_scene,
            self.stale_after,
            limit,
        );
        match update {
            TrackUpdate::Jumped => {
                self.jumps += 1;
                let who = self.info[b].describe.clone();
                self.notify_limited("pose jumps (velocity estimate restarted)", &who);
            }
            TrackUpdate::OutOfOrder => self.out_of_order += 1,
            TrackUpdate::Accepted | TrackUpdate::NonFinite => {}
        }
        update
    }

    /// Poses that jumped (velocity estimate restarted) and poses dropped as out of order.
    pub fn track_counts(&self) -> (u64, u64) {
        (self.jumps, self.out_of_order)
    }

    /// The number of mapped bodies.
    pub fn body_count(&self) -> usize {
        self.bodies.len()
    }

    /// Body `b`'s track.
    pub fn body(&self, b: usize) -> &TrackedBody {
        &self.bodies[b]
    }

    /// Body `b`'s estimated scene-frame position and velocity, if seen.
    pub fn body_state(&self, b: usize) -> Option<(Point3<f64>, Vector3<f64>)> {
        self.bodies.get(b)?.track.state()
    }

    /// Whether body `b` has a pose younger than the staleness limit.
    pub fn fresh(&self, b: usize) -> bool {
        self.bodies[b].track.is_fresh(self.now, self.stale_after)
    }

    /// The body mapped to `role`.
    pub fn body_of(&self, role: Role) -> Option<usize> {
        self.info.iter().position(|b| b.role == role)
    }

    /// Where the body mapped to `role` is now (its last pose brought to the step time with
    /// its velocity), if it was ever seen.
    pub fn role_position(&self, role: Role) -> Option<Point3<f64>> {
        let b = self.body_of(role)?;
        self.bodies[b].track.position_at(self.now, self.stale_after)
    }

    /// Robot `name` failed (reported over the bus): the loop hears it once.
    pub fn fail_robot(&mut self, name: &str) -> Result<(), UnknownRobot> {
        let n = self
            .scenario
            .robot_index(name)
            .ok_or_else(|| UnknownRobot(name.to_string()))?;
        if !self.failed[n] {
            self.failed[n] = true;
            self.failures.push(n);
        }
        Ok(())
    }

    /// The observation of the current step: fresh positions (stale bodies are not
    /// observed, and say so once), failures, submissions and cancellations since the last.
    pub fn observation(&mut self) -> Observation {
        let info = &self.info;
        let notices = staleness_notices(&mut self.bodies, self.now, self.stale_after, |b| {
            (
                info[b].describe.clone(),
                matches!(info[b].role, Role::Robot(_)),
            )
        });
        for n in notices {
            self.notify(&n);
        }
        let (robots, targets) = fresh_positions(
            &self.scenario,
            |role| self.body_of(role).map(|b| &self.bodies[b].track),
            self.now,
            self.stale_after,
        );
        let (submissions, cancellations) = {
            let mut tasks = lock(&self.tasks);
            (tasks.take_submissions(), tasks.take_cancellations())
        };
        Observation {
            robots,
            targets,
            events: Vec::new(),
            failures: std::mem::take(&mut self.failures),
            submissions,
            cancellations,
        }
    }

    /// Robot `n`'s step for `command`: held while its body is stale; a goal on a target keeps
    /// the robot's own altitude (a UAV goes over the target, not onto it). A target not seen
    /// yet is at its scene start.
    pub fn step_for(&self, n: usize, command: &Command) -> Step {
        let robot = &self.scenario.robots[n];
        let here = self
            .role_position(Role::Robot(n))
            .unwrap_or_else(|| Point3::new(robot.initial.x, robot.initial.y, 0.0));
        let held = self.body_of(Role::Robot(n)).is_some_and(|b| !self.fresh(b));
        Step::for_command(command, held, here, |m| {
            let p = self.role_position(Role::Target(m)).unwrap_or_else(|| {
                let p = self.scenario.targets[m].motion.start();
                Point3::new(p.x, p.y, 0.0)
            });
            Point3::new(p.x, p.y, here.z)
        })
    }

    /// Whether robot `n`'s `step` is to be published at the current time: when it changes,
    /// and again every `period` seconds. Returns the step's sequence number if so.
    pub fn dispatch_due(&mut self, n: usize, step: &Step, period: f64) -> Option<i32> {
        let schedule = &mut self.schedules[n];
        schedule.due(step, self.now, period).then(|| schedule.seq())
    }

    /// The names of the robots doing `step`'s subtask (see [`Step::group_names`]).
    pub fn group_names(&self, step: &Step, robot: usize) -> Vec<String> {
        step.group_names(&self.scenario, &self.groups, robot)
    }

    /// The task table.
    pub fn tasks(&self) -> MutexGuard<'_, TaskTable> {
        lock(&self.tasks)
    }

    /// The task table, for service threads.
    pub fn task_table(&self) -> Arc<Mutex<TaskTable>> {
        self.tasks.clone()
    }

    /// The id of the plan in force (0 before the first), its CVaR η and mean makespan.
    pub fn plan(&self) -> (u32, f64, f64) {
        (self.plan_id, self.eta, self.mean)
    }

    /// Why the robots are held while planning fails, if it does.
    pub fn holding(&self) -> Option<&str> {
        self.holding.as_deref()
    }

    /// Records a loop step (for the loop rate).
    pub fn tick(&mut self) {
        self.loop_rate.tick();
    }

    /// The loop rate, Hz.
    pub fn loop_hz(&self) -> f64 {
        self.loop_rate.hz()
    }

    /// Takes one of the loop's events: the task table, the plan in force, groups, holding,
    /// and the operator notices for trouble and failures. The link publishes what its bus
    /// carries for the event afterwards.
    pub fn on_event(&mut self, event: &RunEvent<'_>) {
        if let Some(notice) = trouble_notice(&self.scenario, event) {
            self.notify(&notice);
        }
        match *event {
            RunEvent::Released {
                time,
                task,
                formula,
            } => {
                let (_, notice) = lock(&self.tasks).released(task, formula, time);
                if let Some(msg) = notice {
                    self.notify(&msg);
                }
            }
            RunEvent::Rejected { task, error, .. } => lock(&self.tasks).rejected(task, error),
            RunEvent::Replanned { event, plan } => {
                if event.adopted {
                    self.plan_id += 1;
                    self.eta = event.eta_new;
                    self.mean = event.mean_new;
                } else {
                    self.eta = event.eta_current;
                    self.mean = event.mean_current;
                }
                for (s, g) in plan {
                    self.groups.insert(*s, g.iter().map(|(r, _)| *r).collect());
                }
            }
            RunEvent::Started {
                subtask, robots, ..
            } => {
                self.groups.insert(subtask, robots.to_vec());
                lock(&self.tasks).started(subtask);
            }
            RunEvent::Completed { subtask, .. } => {
                lock(&self.tasks).completed(subtask);
            }
            RunEvent::Failed { robot, time } => {
                let msg = format!(
                    "robot {} failed at t = {time:.1} s",
                    self.scenario.robots[robot].name
                );
                self.notify(&msg);
            }
            RunEvent::Holding { reason, .. } => self.holding = Some(reason.to_string()),
            RunEvent::Resumed { .. } => self.holding = None,
            RunEvent::Forecasts { .. }
            | RunEvent::TargetAwaited { .. }
            | RunEvent::TargetAcquired { .. }
            | RunEvent::TargetJumped { .. } => {}
        }
    }

    /// The run ended at `end_time`: unfinished tasks fail.
    pub fn finish(&mut self, end_time: f64) {
        lock(&self.tasks).finish(end_time);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge_common::StepKind;
    use crate::bridge_common::task_table::TaskState;

    fn core() -> BridgeCore {
        let s = Scenario::load("lab").unwrap();
        let bodies = crate::tracking::default_roles(&s)
            .into_iter()
            .map(|(role, label)| BodyInfo {
                role,
                describe: label,
            })
            .collect();
        BridgeCore::new(&s, bodies, 0.5, "bus")
    }

    #[test]
    fn stale_robots_are_held_and_unseen_targets_unobserved() {
        let mut c = core();
        let notes = Arc::new(Mutex::new(Vec::<String>::new()));
        let n2 = notes.clone();
        c.set_notice_sink(Box::new(move |m| lock(&n2).push(m.to_string())));
        let ut1 = c.body_of(Role::Robot(0)).unwrap();
        assert_eq!(
            c.update_body(ut1, 0.0, Point3::new(1.0, 2.0, 0.0)),
            TrackUpdate::Accepted
        );
        c.set_now(0.1);
        let o = c.observation();
        assert!(o.robots[0].is_some() && o.robots[1].is_none());
        assert!(o.targets.iter().all(Option::is_none), "no invented targets");
        let go = Command::GoTo {
            target: 0,
            subtask: 0,
        };
        assert_eq!(c.step_for(0, &go).kind, StepKind::GoTo);
        assert_eq!(c.step_for(1, &go).kind, StepKind::Hold);
        assert!(
            lock(&notes)
                .iter()
                .any(|n| n.contains("no pose yet; holding"))
        );
        assert_eq!(c.dispatch_due(0, &c.step_for(0, &go), 1.0), Some(0));
        assert_eq!(c.dispatch_due(0, &c.step_for(0, &go), 1.0), None);
    }

    #[test]
    fn failures_reach_the_loop_once_and_unknown_robots_are_named() {
        let mut c = core();
        let name = c.scenario().robots[2].name.clone();
        c.fail_robot(&name).unwrap();
        c.fail_robot(&name).unwrap();
        assert_eq!(c.fail_robot("R9"), Err(UnknownRobot("R9".into())));
        assert_eq!(c.observation().failures, vec![2]);
        assert!(c.observation().failures.is_empty());
    }

    #[test]
    fn loop_events_drive_the_task_table() {
        let mut c = core();
        c.tasks().submit("F scout_s1", 0, None, None).unwrap();
        c.on_event(&RunEvent::Released {
            time: 0.0,
            task: "bus-1",
            formula: "F scout_s1",
        });
        let s = (0..8)
            .find(|&s| c.tasks().task_of_subtask(s).is_some())
            .unwrap();
        c.on_event(&RunEvent::Started {
            time: 1.0,
            subtask: s,
            proposition: "scout_s1",
            robots: &[0],
        });
        assert_eq!(c.tasks().get(1).unwrap().state, TaskState::Active);
        c.finish(5.0);
        assert_eq!(c.tasks().get(1).unwrap().state, TaskState::Failed);
    }
}
