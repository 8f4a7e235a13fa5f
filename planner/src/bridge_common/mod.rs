//! What the middleware links (`lcm_bridge::LcmLink`, `ros1_bridge::Ros1Link`) share: the
//! bridge core ([`link_core::BridgeCore`]: bodies, failures, dispatch schedules, the plan in
//! force, notices), the task table with its one state machine ([`task_table::TaskTable`]), the
//! settings every bridge has ([`BridgeSettings`]), what a bridge link offers the command that
//! ran it ([`BridgeLink`]), and their parts: the loop's time base, the check of their
//! settings, the step each robot is sent, when a dispatch is (re)published, the loop-rate
//! meter, staleness notices.
//!
//! Each bridge keeps only its bus: decoding, publishing and its sync policy. A [`Step`] is
//! mapped onto the bridge's dispatch message, with its own constants for [`StepKind`]; a
//! [`task_table::Transition`] onto its task reply or event.

pub mod link_core;
pub mod task_table;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::Point3;

use crate::online::{Command, Link, LinkError, RunEvent, RunReport};
use crate::scene::Scenario;
use crate::tracking::BodyTrack;
use task_table::TaskEntry;

/// Slack on period comparisons, s.
const PERIOD_SLACK: f64 = 1e-9;

/// The loop's time base.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Real time: the loop steps at the scene's dt of wall-clock time.
    Wall,
    /// Mocap time: the loop steps as mocap messages with later stamps arrive (lock-step with
    /// a simulator, or replay).
    Mocap,
}

/// A clock name that is neither `wall` nor `mocap`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("clock `{0}`: expected `wall` or `mocap`")]
pub struct UnknownClock(pub String);

impl std::str::FromStr for Clock {
    type Err = UnknownClock;
    /// `wall`, or `mocap` (alias `sim`).
    fn from_str(s: &str) -> Result<Clock, UnknownClock> {
        match s {
            "wall" => Ok(Clock::Wall),
            "mocap" | "sim" => Ok(Clock::Mocap),
            _ => Err(UnknownClock(s.to_string())),
        }
    }
}

impl Clock {
    /// Whether a status message is due at `time` when the last went out at `last` and the
    /// wall clock sends one every `period` seconds (the mocap clock sends one every step).
    pub fn status_due(self, time: f64, last: f64, period: f64) -> bool {
        match self {
            Clock::Mocap => true,
            Clock::Wall => time - last >= period - PERIOD_SLACK,
        }
    }
}

/// A bridge setting that must be a positive, finite number and is not.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} must be a positive number, not {value}")]
pub struct SettingError {
    /// The setting's name.
    pub name: String,
    /// Its value.
    pub value: f64,
}

/// Checks that every named setting is a positive, finite number, naming the first bad one.
pub fn check_positive(settings: &[(&str, f64)]) -> Result<(), SettingError> {
    match settings.iter().find(|(_, v)| !(*v > 0.0 && v.is_finite())) {
        Some((name, v)) => Err(SettingError {
            name: name.to_string(),
            value: *v,
        }),
        None => Ok(()),
    }
}

/// The settings every bridge link has (`lcm_bridge::LinkConfig`, `ros1_bridge::LinkConfig`).
#[derive(Debug, Clone)]
pub struct BridgeSettings {
    /// Time base.
    pub clock: Clock,
    /// A body with no pose for this long (s) is stale: reported, and its robot held.
    pub stale_after: f64,
    /// Each robot's dispatch (and goal) is re-sent at least this often (s), changed or not.
    pub dispatch_period: f64,
    /// Status period (s) with the wall clock (the mocap clock sends one per step).
    pub status_period: f64,
    /// Mocap clock: fail when no mocap message arrives for this long (wall time).
    pub idle_timeout: Duration,
    /// The rollout backend in use, as the status messages report it.
    pub backend: String,
    /// Raised on Ctrl-C: a wait for mocap ends at once with [`LinkError::Interrupted`]
    /// instead of waiting out `idle_timeout` (the loop itself checks it between steps).
    pub stop: Option<&'static AtomicBool>,
}

impl Default for BridgeSettings {
    fn default() -> BridgeSettings {
        BridgeSettings {
            clock: Clock::Wall,
            stale_after: 1.0,
            dispatch_period: 1.0,
            status_period: 1.0,
            idle_timeout: Duration::from_secs(30),
            backend: "cpu".into(),
            stop: None,
        }
    }
}

impl BridgeSettings {
    /// Checks the periods, naming the first that is not a positive number.
    pub fn validate(&self) -> Result<(), SettingError> {
        check_positive(&[
            ("stale_after", self.stale_after),
            ("dispatch_period", self.dispatch_period),
            ("status_period", self.status_period),
        ])
    }

    /// Whether Ctrl-C was pressed ([`BridgeSettings::stop`]).
    pub fn stopped(&self) -> bool {
        self.stop.is_some_and(|s| s.load(Ordering::Relaxed))
    }
}

/// What both bridge links offer the command that ran them, once the loop is over.
pub trait BridgeLink: Link {
    /// The link's counters, as written into `summary.json` under `link`.
    type Stats: serde::Serialize;

    /// Ends the run: tasks not finished fail, and a last status goes out.
    fn finish(&mut self, report: &RunReport) -> Result<(), LinkError>;
    /// The tasks known to the task API.
    fn tasks(&self) -> Vec<TaskEntry>;
    /// The counters.
    fn stats(&self) -> Self::Stats;
    /// One line per mapped body: its source (body id, topic) → its robot or target.
    fn body_summary(&self) -> Vec<String>;
}

/// What a robot is told to do for a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepKind {
    /// Its body is stale: stay where it is.
    Hold,
    /// Nothing to do.
    Idle,
    /// Travel to a target.
    GoTo,
    /// At the target, waiting for the rest of its group.
    Wait,
    /// Perform an action on the target with its group.
    Perform,
}

/// One robot's step, as a bridge publishes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// What to do.
    pub kind: StepKind,
    /// Target index, if any.
    pub target: Option<usize>,
    /// Action name (`Perform` only).
    pub action: String,
    /// Mission subtask index, if any.
    pub subtask: Option<usize>,
    /// Where to go, in the scene frame.
    pub goal: Point3<f64>,
}

impl Step {
    /// The step for `command`: `Hold` at `here` when the robot's body is stale (`held`), else
    /// the command with `target_position(m)` as the goal of a target `m` (`here` when idle).
    pub fn for_command(
        command: &Command,
        held: bool,
        here: Point3<f64>,
        target_position: impl Fn(usize) -> Point3<f64>,
    ) -> Step {
        let on_target = |kind, target: usize, subtask: usize, action: &str| Step {
            kind,
            target: Some(target),
            action: action.to_string(),
            subtask: Some(subtask),
            goal: target_position(target),
        };
        let stay = |kind| Step {
            kind,
            target: None,
            action: String::new(),
            subtask: None,
            goal: here,
        };
        if held {
            return stay(StepKind::Hold);
        }
        match command {
            Command::Idle => stay(StepKind::Idle),
            Command::GoTo { target, subtask } => on_target(StepKind::GoTo, *target, *subtask, ""),
            Command::Wait { target, subtask } => on_target(StepKind::Wait, *target, *subtask, ""),
            Command::Perform {
                target,
                subtask,
                action,
            } => on_target(StepKind::Perform, *target, *subtask, action),
        }
    }

    /// Whether `other` tells the robot the same thing (the goal may have moved).
    pub fn same_instruction(&self, other: &Step) -> bool {
        self.kind == other.kind
            && self.target == other.target
            && self.action == other.action
            && self.subtask == other.subtask
    }

    /// The names of the robots doing this step's subtask: its group in `groups` (subtask →
    /// robots), else `robot` alone; empty without a subtask.
    pub fn group_names(
        &self,
        scenario: &Scenario,
        groups: &HashMap<usize, Vec<usize>>,
        robot: usize,
    ) -> Vec<String> {
        let Some(s) = self.subtask else {
            return Vec::new();
        };
        match groups.get(&s) {
            Some(g) => g.iter().map(|&r| scenario.robots[r].name.clone()).collect(),
            None => vec![scenario.robots[robot].name.clone()],
        }
    }
}

/// When one robot's dispatch goes out: whenever its instruction changes, and again every
/// `period` seconds unchanged. Counts the changes (the dispatch's sequence number).
#[derive(Debug, Clone, Default)]
pub struct DispatchSchedule {
    last: Option<Step>,
    last_sent: f64,
    seq: i32,
}

impl DispatchSchedule {
    /// Whether `step` is to be published at `time`; if so, the schedule records it.
    pub fn due(&mut self, step: &Step, time: f64, period: f64) -> bool {
        let changed = !self.last.as_ref().is_some_and(|l| l.same_instruction(step));
        if changed {
            if self.last.is_some() {
                self.seq += 1;
            }
            self.last = Some(step.clone());
        } else if time - self.last_sent < period - PERIOD_SLACK {
            return false;
        }
        self.last_sent = time;
        true
    }

    /// The number of instruction changes so far (0 for the first instruction).
    pub fn seq(&self) -> i32 {
        self.seq
    }
}

/// The loop rate, Hz: an exponential moving average over the wall time between steps.
#[derive(Debug, Clone, Default)]
pub struct LoopRate {
    last: Option<Instant>,
    hz: f64,
}

impl LoopRate {
    /// Records a step now.
    pub fn tick(&mut self) {
        let now = Instant::now();
        if let Some(prev) = self.last {
            let dt = now.duration_since(prev).as_secs_f64().max(1e-9);
            self.hz = if self.hz > 0.0 {
                0.8 * self.hz + 0.2 / dt
            } else {
                1.0 / dt
            };
        }
        self.last = Some(now);
    }

    /// The current rate, Hz (0 before the second step).
    pub fn hz(&self) -> f64 {
        self.hz
    }
}

/// A mapped body's track, and whether it was last reported stale.
#[derive(Debug, Clone, Default)]
pub struct TrackedBody {
    /// Position, velocity and when it was last seen.
    pub track: BodyTrack,
    /// Reported stale (so that a change is noticed once).
    pub stale: bool,
}

/// The notices for the bodies whose freshness changed at `now`; `describe(b)` names body `b`
/// for its notice and says whether it is a robot.
pub fn staleness_notices(
    bodies: &mut [TrackedBody],
    now: f64,
    stale_after: f64,
    describe: impl Fn(usize) -> (String, bool),
) -> Vec<String> {
    let mut notices = Vec::new();
    for (b, body) in bodies.iter_mut().enumerate() {
        let fresh = body.track.is_fresh(now, stale_after);
        let age = body.track.age(now);
        if fresh != body.stale {
            continue;
        }
        let (who, robot) = describe(b);
        notices.extend(staleness_notice(&mut body.stale, fresh, age, robot, &who));
    }
    notices
}

/// The notice for a body whose freshness changed, or `None`. `stale` is the body's reported
/// state, updated here; `age` is how old its last pose is (`None`: no pose yet); `who` names
/// the body in the notice; a robot's notice says that it is being held.
pub fn staleness_notice(
    stale: &mut bool,
    fresh: bool,
    age: Option<f64>,
    robot: bool,
    who: &str,
) -> Option<String> {
    let holding = if robot { "; holding the robot" } else { "" };
    if !fresh && !*stale {
        *stale = true;
        Some(match age {
            None => format!("{who}: no pose yet{holding}"),
            Some(age) => format!("{who}: stale, no pose for {age:.1} s{holding}"),
        })
    } else if fresh && *stale {
        *stale = false;
        Some(format!("{who}: tracked"))
    } else {
        None
    }
}

/// The operator notice a bridge prints for what the loop reports about planning and
/// tracking trouble ([`RunEvent::Holding`], `Resumed`, `TargetAwaited`, `TargetJumped`);
/// `None` for every other event.
pub fn trouble_notice(scenario: &Scenario, event: &RunEvent<'_>) -> Option<String> {
    let target = |m: usize| &scenario.targets[m].name;
    Some(match *event {
        RunEvent::Holding { time, reason } => format!(
            "t = {time:.1} s: planning failed, holding the robots and retrying every step: {reason}"
        ),
        RunEvent::Resumed { time, held_for } => {
            format!("t = {time:.1} s: planning resumed after {held_for:.1} s of holding")
        }
        RunEvent::TargetAwaited {
            time,
            target: m,
            subtasks,
        } => format!(
            "t = {time:.1} s: target {} not observed yet; its {subtasks} subtask(s) wait",
            target(m)
        ),
        RunEvent::TargetJumped {
            time,
            target: m,
            speed,
            limit,
        } => format!(
            "t = {time:.1} s: target {} jumped ({speed:.2} m/s, plausible at most {limit:.2} \
             m/s); its track restarts",
            target(m)
        ),
        _ => return None,
    })
}

/// How often held-back notices are summarised, s of mission time.
pub const NOTICE_SUMMARY_PERIOD: f64 = 10.0;

/// Rate-limited notices for input the bridges do not control (malformed packets, unknown
/// names): the first notice of each reason in a period is shown in full, the rest are counted
/// and summarised once per period, so a flood of bad input gives two lines per reason every
/// period, never a line per packet.
#[derive(Debug, Clone)]
pub struct NoticeLimiter {
    period: f64,
    period_start: Option<f64>,
    /// Per reason: (shown this period, held back this period, the last held-back detail).
    reasons: std::collections::BTreeMap<String, (bool, u64, String)>,
    /// Counters fed with [`NoticeLimiter::note_counters`], as last seen.
    counters: std::collections::BTreeMap<String, u64>,
    total: u64,
}

impl NoticeLimiter {
    /// A limiter summarising every `period` seconds.
    pub fn new(period: f64) -> NoticeLimiter {
        NoticeLimiter {
            period,
            period_start: None,
            reasons: Default::default(),
            counters: Default::default(),
            total: 0,
        }
    }

    /// Records a notice under `reason` at `now` with its `detail`; returns the line to show
    /// now (the first of its reason in this period), or `None` when it is held back.
    pub fn note(&mut self, now: f64, reason: &str, detail: &str) -> Option<String> {
        self.note_many(now, reason, 1, detail)
    }

    /// Records `count` notices under `reason` at once (see [`NoticeLimiter::note`]).
    fn note_many(&mut self, now: f64, reason: &str, count: u64, detail: &str) -> Option<String> {
        if count == 0 {
            return None;
        }
        self.period_start.get_or_insert(now);
        self.total += count;
        let entry = self
            .reasons
            .entry(reason.to_string())
            .or_insert((false, 0, String::new()));
        let held = if entry.0 { count } else { count - 1 };
        if held > 0 {
            entry.1 += held;
            entry.2 = detail.to_string();
        }
        if entry.0 {
            None
        } else {
            entry.0 = true;
            Some(format!("{reason}: {detail}"))
        }
    }

    /// Records what each of `counters` (statistics that only grow, such as a transport's
    /// drop counts, by reason) grew by since the last call, with `detail`; returns the lines
    /// to show now.
    pub fn note_counters(
        &mut self,
        now: f64,
        counters: &[(&str, u64)],
        detail: &str,
    ) -> Vec<String> {
        let mut lines = Vec::new();
        for &(reason, value) in counters {
            let last = self.counters.insert(reason.to_string(), value).unwrap_or(0);
            lines.extend(self.note_many(now, reason, value.saturating_sub(last), detail));
        }
        lines
    }

    /// Once `period` has passed since the period began: one line per reason with held-back
    /// notices (how many, and the last one), and a new period. Empty otherwise.
    pub fn summary(&mut self, now: f64) -> Vec<String> {
        let Some(start) = self.period_start else {
            return Vec::new();
        };
        if now - start < self.period - PERIOD_SLACK {
            return Vec::new();
        }
        let span = now - start;
        let lines = self
            .reasons
            .iter()
            .filter(|(_, (_, held, _))| *held > 0)
            .map(|(reason, (_, held, last))| {
                format!("{reason}: {held} more in the last {span:.0} s (last: {last})")
            })
            .collect();
        self.reasons.clear();
        self.period_start = None;
        lines
    }

    /// Notices recorded so far, shown or not.
    pub fn total(&self) -> u64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clocks_parse_with_the_sim_alias_and_name_bad_input() {
        assert_eq!("wall".parse::<Clock>(), Ok(Clock::Wall));
        assert_eq!("mocap".parse::<Clock>(), Ok(Clock::Mocap));
        assert_eq!("sim".parse::<Clock>(), Ok(Clock::Mocap));
        assert!(
            "gps"
                .parse::<Clock>()
                .unwrap_err()
                .to_string()
                .contains("`gps`")
        );
        assert!(Clock::Mocap.status_due(1.0, 1.0, 5.0));
        assert!(!Clock::Wall.status_due(1.0, 0.5, 1.0));
        assert!(Clock::Wall.status_due(1.5, 0.5, 1.0));
    }

    #[test]
    fn settings_must_be_positive_and_the_bad_one_is_named() {
        assert!(check_positive(&[("a", 1.0), ("b", 0.5)]).is_ok());
        let e = check_positive(&[("a", 1.0), ("stale_after", 0.0), ("c", -1.0)]).unwrap_err();
        assert_eq!((e.name.as_str(), e.value), ("stale_after", 0.0));
        assert!(
            e.to_string()
                .contains("stale_after must be a positive number"),
            "{e}"
        );
        assert_eq!(check_positive(&[("x", f64::NAN)]).unwrap_err().name, "x");
    }

    #[test]
    fn steps_follow_the_command_and_stale_robots_hold() {
        let here = Point3::new(1.0, 2.0, 3.0);
        let at = |m: usize| Point3::new(10.0 * m as f64, 0.0, 0.0);
        let perform = Command::Perform {
            target: 2,
            subtask: 7,
            action: "film".into(),
        };
        let s = Step::for_command(&perform, false, here, at);
        assert_eq!(
            (s.kind, s.target, s.subtask, s.action.as_str()),
            (StepKind::Perform, Some(2), Some(7), "film")
        );
        assert_eq!(s.goal, at(2));
        let held = Step::for_command(&perform, true, here, at);
        assert_eq!(
            (held.kind, held.target, held.goal),
            (StepKind::Hold, None, here)
        );
        let idle = Step::for_command(&Command::Idle, false, here, at);
        assert_eq!((idle.kind, idle.goal), (StepKind::Idle, here));
        let go = Step::for_command(
            &Command::GoTo {
                target: 1,
                subtask: 3,
            },
            false,
            here,
            at,
        );
        assert_eq!(
            (go.kind, go.goal, go.action.as_str()),
            (StepKind::GoTo, at(1), "")
        );
        let wait = Step::for_command(
            &Command::Wait {
                target: 1,
                subtask: 3,
            },
            false,
            here,
            at,
        );
        assert_eq!(wait.kind, StepKind::Wait);
        // A moved goal is the same instruction; another kind is not.
        let mut moved = go.clone();
        moved.goal.x += 5.0;
        assert!(go.same_instruction(&moved) && !go.same_instruction(&wait));
    }

    #[test]
    fn groups_name_the_robots_of_the_subtask() {
        let scenario = Scenario::load("scene-1").unwrap();
        let go = Step::for_command(
            &Command::GoTo {
                target: 0,
                subtask: 4,
            },
            false,
            Point3::origin(),
            |_| Point3::origin(),
        );
        let mut groups = HashMap::new();
        assert_eq!(
            go.group_names(&scenario, &groups, 1),
            vec![scenario.robots[1].name.clone()]
        );
        groups.insert(4, vec![0, 2]);
        assert_eq!(
            go.group_names(&scenario, &groups, 1),
            vec![
                scenario.robots[0].name.clone(),
                scenario.robots[2].name.clone()
            ]
        );
        let idle = Step::for_command(&Command::Idle, false, Point3::origin(), |_| {
            Point3::origin()
        });
        assert!(idle.group_names(&scenario, &groups, 1).is_empty());
    }

    #[test]
    fn dispatches_go_out_on_change_and_every_period() {
        let here = Point3::origin();
        let go = |t| {
            Step::for_command(
                &Command::GoTo {
                    target: t,
                    subtask: 0,
                },
                false,
                here,
                |_| here,
            )
        };
        let mut s = DispatchSchedule::default();
        assert!(s.due(&go(0), 0.0, 1.0) && s.seq() == 0);
        assert!(!s.due(&go(0), 0.5, 1.0), "unchanged within the period");
        assert!(
            s.due(&go(0), 1.0, 1.0) && s.seq() == 0,
            "re-sent after a period"
        );
        assert!(
            s.due(&go(1), 1.2, 1.0) && s.seq() == 1,
            "a change goes out at once"
        );
        assert!(!s.due(&go(1), 1.7, 1.0));
    }

    #[test]
    fn staleness_is_noticed_once_per_change() {
        let mut stale = false;
        assert_eq!(
            staleness_notice(&mut stale, false, None, true, "body 3 (U1)").as_deref(),
            Some("body 3 (U1): no pose yet; holding the robot")
        );
        assert_eq!(
            staleness_notice(&mut stale, false, Some(2.0), true, "x"),
            None
        );
        assert_eq!(
            staleness_notice(&mut stale, true, Some(0.0), true, "b").as_deref(),
            Some("b: tracked")
        );
        assert_eq!(
            staleness_notice(&mut stale, false, Some(1.31), false, "t").as_deref(),
            Some("t: stale, no pose for 1.3 s")
        );
    }

    #[test]
    fn notices_name_the_bodies_that_changed() {
        let iso = nalgebra::Isometry3::identity();
        let mut bodies = vec![TrackedBody::default(), TrackedBody::default()];
        bodies[1].track.update(0.0, Point3::origin(), &iso, 1.0);
        let describe = |b: usize| (format!("body {b}"), b == 0);
        let n = staleness_notices(&mut bodies, 0.5, 1.0, describe);
        assert_eq!(n, vec!["body 0: no pose yet; holding the robot"]);
        assert!(staleness_notices(&mut bodies, 0.5, 1.0, describe).is_empty());
        let n = staleness_notices(&mut bodies, 3.0, 1.0, describe);
        assert_eq!(n, vec!["body 1: stale, no pose for 3.0 s"]);
    }

    #[test]
    fn rates_are_measured_between_steps() {
        let mut r = LoopRate::default();
        r.tick();
        assert_eq!(r.hz(), 0.0);
        std::thread::sleep(std::time::Duration::from_millis(20));
        r.tick();
        assert!(r.hz() > 0.0 && r.hz() <= 50.0 + 1e-6, "{}", r.hz());
    }

    #[test]
    fn trouble_notices_say_when_and_what() {
        let s = Scenario::load("lab").unwrap();
        let holding = RunEvent::Holding {
            time: 2.0,
            reason: "infeasible",
        };
        assert_eq!(
            trouble_notice(&s, &holding).as_deref(),
            Some(
                "t = 2.0 s: planning failed, holding the robots and retrying every step: infeasible"
            )
        );
        let jumped = RunEvent::TargetJumped {
            time: 260.0,
            target: 0,
            speed: 3.61,
            limit: 0.26,
        };
        let n = trouble_notice(&s, &jumped).unwrap();
        assert!(
            n.contains("target a1 jumped (3.61 m/s") && n.contains("0.26 m/s"),
            "{n}"
        );
        let failed = RunEvent::Failed {
            time: 1.0,
            robot: 0,
        };
        assert_eq!(trouble_notice(&s, &failed), None);
    }

    #[test]
    fn floods_of_notices_are_summarised_per_period() {
        let mut l = NoticeLimiter::new(10.0);
        let shown: Vec<String> = (0..3000)
            .filter_map(|i| l.note(i as f64 * 0.001, "decode error on X", &format!("#{i}")))
            .collect();
        assert_eq!(shown, vec!["decode error on X: #0"]);
        assert_eq!(
            l.note(1.0, "unknown robot", "Q").as_deref(),
            Some("unknown robot: Q")
        );
        assert!(l.summary(5.0).is_empty(), "not before the period ends");
        assert_eq!(
            l.summary(10.0),
            vec!["decode error on X: 2999 more in the last 10 s (last: #2999)"]
        );
        assert!(l.summary(30.0).is_empty(), "nothing held back since");
        // A new period shows the first notice of a reason again.
        assert!(l.note(31.0, "decode error on X", "again").is_some());
        assert_eq!(l.total(), 3002);
        // Growing counters count what they grew by.
        let stats = "see the statistics";
        assert_eq!(
            l.note_counters(32.0, &[("bad datagrams", 5)], stats),
            vec!["bad datagrams: see the statistics"]
        );
        assert!(
            l.note_counters(33.0, &[("bad datagrams", 5)], stats)
                .is_empty()
        );
        assert!(
            l.note_counters(34.0, &[("bad datagrams", 12)], stats)
                .is_empty()
        );
        assert_eq!(
            l.summary(41.0),
            vec!["bad datagrams: 11 more in the last 10 s (last: see the statistics)"]
        );
    }
}
