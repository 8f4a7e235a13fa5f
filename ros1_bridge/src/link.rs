//! The planner's [`Link`] over ROS 1: mocap in, goals and dispatches out, the task API as
//! services, plan and events on latched topics, rviz markers and `/diagnostics`.
//!
//! [`Ros1Link`] subscribes to
//! - each mapped body's pose topic ([`TopicMap`]): `geometry_msgs/PoseStamped`
//!   (vrpn_client_ros, mocap_optitrack) or `nav_msgs/Odometry`, moved into the scene frame by
//!   the scene's `mocap_to_scene`; velocities are estimated from successive poses and bring each
//!   pose to the loop's step time; a body silent for `stale_after` seconds is stale (its robot
//!   is held);
//! - `~task_release` (`std_msgs/String`, a formula) and `~robot_failure` (`std_msgs/String`, a
//!   robot name);
//!
//! offers the services `~submit_task`, `~cancel_task` and `~list_tasks` (`umbrella_msgs`), and
//! publishes
//! - per robot, `geometry_msgs/PoseStamped` goals (`/<robot>/move_base_simple/goal`) and
//!   `umbrella_msgs/Dispatch` (`/<robot>/umbrella/dispatch`) whenever its step changes and
//!   every `dispatch_period` seconds; robots marked `stream` get their goal re-sent at
//!   `stream_hz` from a thread (MAVROS setpoints);
//! - latched `~plan` (`umbrella_msgs/PlanSummary`), `~events` (`umbrella_msgs/TaskEvent`) and
//!   `~markers` (`visualization_msgs/MarkerArray`: targets, predicted paths, CP regions);
//! - `/diagnostics` (`diagnostic_msgs/DiagnosticArray`): loop rate, backend, plan, heartbeat,
//!   and the staleness of every body.
//!
//! Goals and dispatches are in the mocap frame (`frame_id`, default `world`), the frame the
//! robots are tracked in.
//!
//! # Time base ([`Clock`])
//! - [`Clock::Wall`]: mission time is wall time since the first `observe`.
//! - [`Clock::Mocap`]: mission time is the pose stamps minus the first one. The step at time
//!   t waits until every body has a pose stamped at or after t − dt/2 (or, once one has,
//!   `sync_wait` of wall time passed), then `/diagnostics` goes out stamped with t after the
//!   step: a simulator that publishes poses, waits for that status and then moves runs the loop
//!   in lock-step, faster than real time. Its `dispatches_sent`/`goals_sent` values say how
//!   many messages the simulator should have received by then.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
pub use planner::bridge_common::BridgeLink;
pub use planner::bridge_common::Clock;
use planner::bridge_common::link_core::{BodyInfo, BridgeCore, lock};
pub use planner::bridge_common::task_table::{TaskEntry, TaskState};
use planner::bridge_common::task_table::{TaskTable, Transition};
use planner::bridge_common::{BridgeSettings, Step, StepKind, check_positive};
use planner::online::{Command, Link, LinkError, Observation, RunEvent, RunReport};
use planner::predict::Forecast;
use planner::scene::Scenario;
use planner::tracking::TrackUpdate;

use crate::mapping::{GoalOutput, PoseType, Role, TopicMap};
use crate::msgs::actionlib_msgs::{GoalID, GoalStatus};
use crate::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::msgs::geometry_msgs::{Point, Pose, PoseStamped, Quaternion, Vector3 as RosVector3};
use crate::msgs::move_base_msgs::{MoveBaseActionGoal, MoveBaseActionResult, MoveBaseGoal};
use crate::msgs::nav_msgs::Odometry;
use crate::msgs::std_msgs::Header;
use crate::msgs::std_msgs_extra::{ColorRGBA, StringMsg};
use crate::msgs::umbrella_msgs::{self, Dispatch, PlanSummary, TaskEvent};
use crate::msgs::umbrella_srvs::{self as srvs, decode_all, encode};
use crate::msgs::visualization_msgs::{Marker, MarkerArray};
use crate::node::{Incoming, NodeError, Publisher, Ros1Node, ServiceHandler};
use crate::wire::{RosMessage, RosTime};

/// Settings of a [`Ros1Link`]: the settings every bridge has, and ROS's own.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// Clock, staleness, periods, idle timeout, backend, Ctrl-C flag (the status messages are
    /// `/diagnostics`; the dispatch period also re-sends goals).
    pub bridge: BridgeSettings,
    /// Mocap clock: once one body reached the step, how long to wait for the others.
    pub sync_wait: Duration,
    /// Frame of goals and dispatches (the mocap frame).
    pub frame_id: String,
    /// Goal re-send rate for robots marked `stream`, Hz.
    pub stream_hz: f64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            bridge: BridgeSettings::default(),
            sync_wait: Duration::from_millis(500),
            frame_id: "world".into(),
            stream_hz: 10.0,
        }
    }
}

impl LinkConfig {
    /// Checks the settings, naming the bad one.
    pub fn validate(&self) -> Result<(), LinkSetupError> {
        self.bridge.validate()?;
        check_positive(&[("stream_hz", self.stream_hz)])?;
        if self.frame_id.trim().is_empty() {
            return Err(LinkSetupError::EmptyFrameId);
        }
        Ok(())
    }
}

/// Why a [`Ros1Link`] could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LinkSetupError {
    /// The node failed (master, names).
    #[error(transparent)]
    Node(#[from] NodeError),
    /// A setting that must be positive is not.
    #[error(transparent)]
    Setting(#[from] planner::bridge_common::SettingError),
    /// The frame id is blank.
    #[error("frame_id must not be empty")]
    EmptyFrameId,
}

/// The `~events` kind announcing `transition`, or `None` for a change the topic does not
/// carry (a submission entering the mission).
fn event_kind(transition: &Transition) -> Option<u8> {
    Some(match (transition.from, transition.to) {
        (None, TaskState::Submitted | TaskState::Pending) => TaskEvent::SUBMITTED,
        (Some(_), TaskState::Submitted | TaskState::Pending) => return None,
        (_, TaskState::Active) => TaskEvent::STARTED,
        (_, TaskState::Completed) => TaskEvent::COMPLETED,
        (_, TaskState::Cancelled) => TaskEvent::CANCELLED,
        (_, TaskState::Failed | TaskState::Rejected) => TaskEvent::FAILED,
    })
}

/// Counters of a [`Ros1Link`].
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LinkStats {
    /// Poses used.
    pub poses: u64,
    /// Messages on subscribed topics that did not decode.
    pub decode_errors: u64,
    /// Poses without a stamp (mocap clock: dropped).
    pub unstamped: u64,
    /// Poses older than the body's last one.
    pub out_of_order: u64,
    /// Poses that jumped farther than their body can move (velocity estimate restarted).
    pub jumps: u64,
    /// Service calls and topic requests handled by the task API.
    pub requests: u64,
    /// Dispatches published.
    pub dispatches: u64,
    /// Goals published (streaming excluded).
    pub goals: u64,
    /// `move_base` goals the server reported reached.
    pub goals_reached: u64,
    /// `move_base` goals the server aborted or rejected (each failed its robot).
    pub goals_failed: u64,
    /// `/diagnostics` messages published.
    pub statuses: u64,
    /// Loop steps.
    pub steps: u64,
}

/// Where one robot's goals go (see [`GoalOutput`]).
enum GoalOut {
    /// `PoseStamped` on a topic (streamed for MAVROS).
    Pose(Publisher<PoseStamped>),
    /// The `move_base` action.
    Action {
        goal: Publisher<MoveBaseActionGoal>,
        cancel: Publisher<GoalID>,
        /// The resolved `<ns>/result` topic.
        result_topic: String,
        /// The id of the goal in force.
        current: Option<String>,
        /// Goals sent so far (for unique ids).
        sent: u64,
    },
}

struct Sample {
    body: usize,
    t: f64,
    p: Point3<f64>,
}

/// A callback for notices.
pub type Notifier = Arc<dyn Fn(&str) + Send + Sync>;

const FAILURE_TOPIC: &str = "~robot_failure";
const RELEASE_TOPIC: &str = "~task_release";

/// The planner's link over a [`Ros1Node`]. See the module docs.
pub struct Ros1Link {
    core: BridgeCore,
    map: TopicMap,
    cfg: LinkConfig,
    node: Ros1Node,
    rx: Receiver<Incoming>,
    /// Per robot, where its goals go.
    outputs: Vec<GoalOut>,
    dispatch_pubs: Vec<Publisher<Dispatch>>,
    plan_pub: Publisher<PlanSummary>,
    event_pub: Publisher<TaskEvent>,
    marker_pub: Publisher<MarkerArray>,
    diag_pub: Publisher<DiagnosticArray>,
    failure_topic: String,
    release_topic: String,
    /// Service calls and topic requests handled by the task API (counted on service threads).
    requests: Arc<AtomicU64>,
    future: VecDeque<Sample>,
    origin_ns: Option<u64>,
    origin_wall: Option<Instant>,
    latest_mocap: f64,
    streamed: Arc<Mutex<Vec<Option<PoseStamped>>>>,
    last_status: f64,
    heartbeat: u64,
    stats: LinkStats,
}

fn service<Req: crate::RosWire, Resp: crate::RosWire>(
    what: &'static str,
    f: impl Fn(Req) -> Resp + Send + Sync + 'static,
) -> ServiceHandler {
    Arc::new(move |bytes: &[u8]| {
        let req: Req = decode_all(bytes, what).map_err(|e| e.to_string())?;
        Ok(encode(&f(req)))
    })
}

impl Ros1Link {
    /// Builds the link on a started `node` (whose receiver is `rx`): subscribes, advertises
    /// and offers the services.
    pub fn new(
        node: Ros1Node,
        rx: Receiver<Incoming>,
        scenario: &Scenario,
        map: TopicMap,
        cfg: LinkConfig,
        notifier: Notifier,
    ) -> Result<Ros1Link, LinkSetupError> {
        cfg.validate()?;
        for b in &map.bodies {
            match b.pose_type {
                PoseType::Pose => node.subscribe::<PoseStamped>(&b.topic)?,
                PoseType::Odometry => node.subscribe::<Odometry>(&b.topic)?,
            };
        }
        let failure_topic = node.subscribe::<StringMsg>(FAILURE_TOPIC)?;
        let release_topic = node.subscribe::<StringMsg>(RELEASE_TOPIC)?;
        let mut outputs = Vec::new();
        let mut dispatch_pubs = Vec::new();
        for r in &map.robots {
            outputs.push(match &r.output {
                GoalOutput::Pose | GoalOutput::Mavros => {
                    GoalOut::Pose(node.advertise::<PoseStamped>(&r.goal_topic, false)?)
                }
                GoalOutput::MoveBase(ns) => GoalOut::Action {
                    goal: node.advertise::<MoveBaseActionGoal>(&format!("{ns}/goal"), false)?,
                    cancel: node.advertise::<GoalID>(&format!("{ns}/cancel"), false)?,
                    result_topic: node
                        .subscribe::<MoveBaseActionResult>(&format!("{ns}/result"))?,
                    current: None,
                    sent: 0,
                },
            });
            dispatch_pubs.push(node.advertise::<Dispatch>(&r.dispatch_topic, false)?);
        }
        let plan_pub = node.advertise::<PlanSummary>("~plan", true)?;
        let event_pub = node.advertise::<TaskEvent>("~events", true)?;
        let marker_pub = node.advertise::<MarkerArray>("~markers", true)?;
        let diag_pub = node.advertise::<DiagnosticArray>("/diagnostics", false)?;
        let bodies = map
            .bodies
            .iter()
            .map(|b| BodyInfo {
                role: b.role,
                describe: format!("{} ({})", b.topic, b.label),
            })
            .collect();
        let mut core = BridgeCore::new(scenario, bodies, cfg.bridge.stale_after, "ros");
        let sink = notifier.clone();
        core.set_notice_sink(Box::new(move |msg| sink(msg)));
        let requests = Arc::new(AtomicU64::new(0));
        let served = |table: &Arc<Mutex<TaskTable>>| {
            let count = requests.clone();
            let table = table.clone();
            move || {
                count.fetch_add(1, Ordering::Relaxed);
                table.clone()
            }
        };
        let table = served(&core.task_table());
        node.advertise_service(
            "~submit_task",
            "umbrella_msgs/SubmitTask",
            umbrella_msgs::SUBMIT_TASK_SRV_MD5,
            service(
                "umbrella_msgs/SubmitTaskRequest",
                move |r: srvs::SubmitTaskRequest| match lock(&table())
                    .submit(&r.formula, r.priority, None, None)
                {
                    Ok(id) => srvs::SubmitTaskResponse {
                        accepted: true,
                        task_id: id as u32,
                        error: String::new(),
                    },
                    Err(e) => srvs::SubmitTaskResponse {
                        accepted: false,
                        task_id: 0,
                        error: e.to_string(),
                    },
                },
            ),
        )?;
        let table = served(&core.task_table());
        node.advertise_service(
            "~cancel_task",
            "umbrella_msgs/CancelTask",
            umbrella_msgs::CANCEL_TASK_SRV_MD5,
            service(
                "umbrella_msgs/CancelTaskRequest",
                move |r: srvs::CancelTaskRequest| {
                    let reason = "cancelled through ~cancel_task";
                    match lock(&table()).cancel(i64::from(r.task_id), reason) {
                        Ok(()) => srvs::CancelTaskResponse {
                            cancelled: true,
                            error: String::new(),
                        },
                        Err(e) => srvs::CancelTaskResponse {
                            cancelled: false,
                            error: e.to_string(),
                        },
                    }
                },
            ),
        )?;
        let table = served(&core.task_table());
        node.advertise_service(
            "~list_tasks",
            "umbrella_msgs/ListTasks",
            umbrella_msgs::LIST_TASKS_SRV_MD5,
            service(
                "umbrella_msgs/ListTasksRequest",
                move |_: srvs::ListTasksRequest| {
                    let table = table();
                    let tasks = lock(&table);
                    let t = tasks.tasks();
                    srvs::ListTasksResponse {
                        task_ids: t.iter().map(|t| t.id as u32).collect(),
                        formulas: t.iter().map(|t| t.formula.clone()).collect(),
                        priorities: t.iter().map(|t| t.priority).collect(),
                        states: t.iter().map(|t| t.state.as_str().to_string()).collect(),
                    }
                },
            ),
        )?;
        let n = scenario.robots.len();
        let streamed: Arc<Mutex<Vec<Option<PoseStamped>>>> = Arc::new(Mutex::new(vec![None; n]));
        if map.robots.iter().any(|r| r.stream) {
            let pubs: Vec<Option<Publisher<PoseStamped>>> = map
                .robots
                .iter()
                .zip(&outputs)
                .map(|(r, out)| match out {
                    GoalOut::Pose(p) if r.stream => Some(p.clone()),
                    _ => None,
                })
                .collect();
            let goals = Arc::downgrade(&streamed);
            let period = Duration::from_secs_f64(1.0 / cfg.stream_hz);
            std::thread::spawn(move || {
                while let Some(goals) = goals.upgrade() {
                    {
                        // Publish under the lock: a new goal is never overtaken by an old one.
                        let now = lock(&goals);
                        for (p, g) in pubs.iter().zip(now.iter()) {
                            if let (Some(p), Some(g)) = (p, g) {
                                let mut g = g.clone();
                                g.header.stamp = wall_stamp();
                                p.publish(&g);
                            }
                        }
                    }
                    drop(goals);
                    std::thread::sleep(period);
                }
            });
        }
        Ok(Ros1Link {
            core,
            map,
            cfg,
            node,
            rx,
            outputs,
            dispatch_pubs,
            plan_pub,
            event_pub,
            marker_pub,
            diag_pub,
            failure_topic,
            release_topic,
            requests,
            future: VecDeque::new(),
            origin_ns: None,
            origin_wall: None,
            latest_mocap: f64::NEG_INFINITY,
            streamed,
            last_status: f64::NEG_INFINITY,
            heartbeat: 0,
            stats: LinkStats::default(),
        })
    }

    /// The node.
    pub fn node(&self) -> &Ros1Node {
        &self.node
    }

    /// The topic map.
    pub fn map(&self) -> &TopicMap {
        &self.map
    }

    /// Counters.
    pub fn stats(&self) -> LinkStats {
        let (jumps, out_of_order) = self.core.track_counts();
        LinkStats {
            jumps,
            out_of_order,
            requests: self.requests.load(Ordering::Relaxed),
            ..self.stats.clone()
        }
    }

    /// The tasks known to the task API.
    pub fn tasks(&self) -> Vec<TaskEntry> {
        self.core.tasks().tasks().to_vec()
    }

    /// The estimated scene-frame position and velocity of body `b`, if seen.
    pub fn body_state(&self, b: usize) -> Option<(Point3<f64>, Vector3<f64>)> {
        self.core.body_state(b)
    }

    fn notify(&mut self, msg: &str) {
        self.core.notify(msg);
    }

    fn notify_limited(&mut self, reason: &str, detail: &str) {
        self.core.notify_limited(reason, detail);
    }

    /// Feeds what the node dropped since the last step to the core's limiter, and shows the
    /// summary of held-back notices once a period.
    fn summarise_notices(&mut self) {
        let s = self.node.stats();
        let counts = [
            ("malformed message frames", s.malformed_frames),
            ("outgoing messages dropped on a full queue", s.dropped_out),
        ];
        self.core
            .summarise_notices(&counts, "see the node statistics in the summary");
    }

    fn stamp(&self) -> RosTime {
        match self.cfg.bridge.clock {
            Clock::Mocap => RosTime::from_nanos(
                self.origin_ns.unwrap_or(0) + (self.core.now().max(0.0) * 1e9).round() as u64,
            ),
            Clock::Wall => wall_stamp(),
        }
    }

    fn header(&self) -> Header {
        Header {
            seq: 0,
            stamp: self.stamp(),
            frame_id: self.cfg.frame_id.clone(),
        }
    }

    fn wall_time(&self) -> f64 {
        self.origin_wall.map_or(0.0, |o| o.elapsed().as_secs_f64())
    }

    /// Decodes and applies one incoming message.
    fn handle(&mut self, m: Incoming) {
        let decode_err = |link: &mut Ros1Link, e: &dyn std::fmt::Display| {
            link.stats.decode_errors += 1;
            let reason = format!("dropped undecodable messages on {}", m.topic);
            link.notify_limited(&reason, &format!("from {}: {e}", m.publisher));
        };
        if m.topic == self.failure_topic || m.topic == self.release_topic {
            let s = match StringMsg::deserialize(&m.data) {
                Ok(s) => s.data,
                Err(e) => return decode_err(self, &e),
            };
            if m.topic == self.failure_topic {
                if self.core.fail_robot(s.trim()).is_err() {
                    let reason = format!("{}: unknown robots", m.topic);
                    let detail = format!("`{s}` (scene `{}`)", self.core.scenario().name);
                    self.notify_limited(&reason, &detail);
                }
            } else {
                self.requests.fetch_add(1, Ordering::Relaxed);
                let submitted = self.core.tasks().submit(&s, 1, None, None);
                if let Err(e) = submitted {
                    let reason = format!("{}: tasks not accepted", m.topic);
                    self.notify_limited(&reason, &e.to_string());
                }
            }
            return;
        }
        if let Some(n) = self.outputs.iter().position(
            |o| matches!(o, GoalOut::Action { result_topic, .. } if *result_topic == m.topic),
        ) {
            match MoveBaseActionResult::deserialize(&m.data) {
                Ok(r) => self.action_result(n, &r.status),
                Err(e) => decode_err(self, &e),
            }
            return;
        }
        let Some(b) = self.map.by_topic(&m.topic) else {
            return;
        };
        let (stamp, pos) = match self.map.bodies[b].pose_type {
            PoseType::Pose => match PoseStamped::deserialize(&m.data) {
                Ok(p) => (p.header.stamp, p.pose.position),
                Err(e) => return decode_err(self, &e),
            },
            PoseType::Odometry => match Odometry::deserialize(&m.data) {
                Ok(o) => (o.header.stamp, o.pose.pose.position),
                Err(e) => return decode_err(self, &e),
            },
        };
        let t = match self.cfg.bridge.clock {
            Clock::Wall => self.wall_time(),
            Clock::Mocap => {
                if stamp.is_zero() {
                    self.stats.unstamped += 1;
                    if self.stats.unstamped == 1 {
                        self.notify(&format!(
                            "{}: pose without a header stamp; the mocap clock needs stamps \
                             (dropped)",
                            m.topic
                        ));
                    }
                    return;
                }
                let ns = stamp.as_nanos();
                let origin = *self.origin_ns.get_or_insert(ns);
                (ns as f64 - origin as f64) * 1e-9
            }
        };
        self.stats.poses += 1;
        let p = Point3::new(pos.x, pos.y, pos.z);
        let tolerance = 0.5 * self.core.scenario().params.dt;
        if self.cfg.bridge.clock == Clock::Mocap && t > self.core.now() + tolerance + 1e-9 {
            self.future.push_back(Sample { body: b, t, p });
        } else {
            self.update_body(b, t, p);
        }
    }

    /// A `move_base` result for robot `n`: the server aborting or rejecting the goal in force
    /// fails the robot (the loop replans without it, as for a reported failure).
    fn action_result(&mut self, n: usize, status: &GoalStatus) {
        let GoalOut::Action { current, .. } = &mut self.outputs[n] else {
            return;
        };
        if current.as_deref() != Some(status.goal_id.id.as_str()) {
            return; // a goal we replaced since
        }
        if !matches!(status.status, GoalStatus::ABORTED | GoalStatus::REJECTED) {
            if status.status == GoalStatus::SUCCEEDED {
                self.stats.goals_reached += 1;
            }
            return;
        }
        *current = None;
        self.stats.goals_failed += 1;
        let robot = self.core.scenario().robots[n].name.clone();
        let how = if status.status == GoalStatus::ABORTED {
            "aborted"
        } else {
            "rejected"
        };
        let _ = self.core.fail_robot(&robot);
        self.notify(&format!(
            "move_base {how} the goal {} of robot {robot} ({}): it cannot reach its goal; \
             replanning without it",
            status.goal_id.id,
            if status.text.is_empty() {
                "no reason given"
            } else {
                &status.text
            }
        ));
    }

    fn update_body(&mut self, b: usize, t: f64, mocap: Point3<f64>) {
        if self.core.update_body(b, t, mocap) == TrackUpdate::NonFinite {
            return;
        }
        // Any finite sample, in order or not, advances the mocap clock.
        if self.cfg.bridge.clock == Clock::Mocap {
            self.latest_mocap = self.latest_mocap.max(t);
        }
    }

    fn recv(&mut self, wait: Duration) -> Result<bool, LinkError> {
        match self.rx.recv_timeout(wait) {
            Ok(m) => {
                self.handle(m);
                Ok(true)
            }
            Err(RecvTimeoutError::Timeout) => Ok(false),
            Err(RecvTimeoutError::Disconnected) => Err(LinkError::Disconnected { bus: "ROS node" }),
        }
    }

    fn wait_mocap(&mut self, t: f64) -> Result<(), LinkError> {
        let tol = 0.5 * self.core.scenario().params.dt;
        self.core.set_now(t);
        // Samples that arrived early for this step.
        let mut later = VecDeque::new();
        while let Some(s) = self.future.pop_front() {
            if s.t <= t + tol + 1e-9 {
                self.update_body(s.body, s.t, s.p);
            } else {
                later.push_back(s);
            }
        }
        self.future = later;
        let reached = |link: &Ros1Link| {
            (0..link.core.body_count()).all(|b| {
                link.core
                    .body(b)
                    .track
                    .last_seen()
                    .is_some_and(|seen| seen >= t - tol - 1e-9)
            })
        };
        let mut idle_since = Instant::now();
        let mut first_at: Option<Instant> = None;
        loop {
            if self.cfg.bridge.stopped() {
                return Err(LinkError::Interrupted);
            }
            while let Ok(m) = self.rx.try_recv() {
                self.handle(m);
                idle_since = Instant::now();
            }
            if reached(self) {
                return Ok(());
            }
            if self.latest_mocap >= t - tol - 1e-9 {
                let at = *first_at.get_or_insert_with(Instant::now);
                if at.elapsed() >= self.cfg.sync_wait {
                    return Ok(());
                }
            }
            if self.recv(Duration::from_millis(20))? {
                idle_since = Instant::now();
            } else if idle_since.elapsed() > self.cfg.bridge.idle_timeout {
                return Err(LinkError::MocapSilent {
                    inputs: "message on the pose topics".into(),
                    idle_s: self.cfg.bridge.idle_timeout.as_secs_f64(),
                    time: t,
                });
            }
        }
    }

    fn wait_wall(&mut self, t: f64) -> Result<(), LinkError> {
        let origin = *self.origin_wall.get_or_insert_with(Instant::now);
        let deadline = origin + Duration::from_secs_f64(t.max(0.0));
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let mut n = 0;
                while let Ok(m) = self.rx.try_recv() {
                    self.handle(m);
                    n += 1;
                    if n > 10_000 {
                        break;
                    }
                }
                self.core.set_now(t);
                return Ok(());
            }
            self.recv(left)?;
        }
    }

    fn to_mocap(&self, p: Point3<f64>) -> Point {
        let q = self.core.scenario().mocap_to_scene.inverse() * p;
        Point {
            x: q.x,
            y: q.y,
            z: q.z,
        }
    }

    fn dispatch_for(&self, n: usize, step: &Step) -> Dispatch {
        Dispatch {
            header: self.header(),
            robot: self.core.scenario().robots[n].name.clone(),
            plan_id: self.core.plan().0,
            kind: match step.kind {
                StepKind::Hold => Dispatch::HOLD,
                StepKind::Idle => Dispatch::IDLE,
                StepKind::GoTo => Dispatch::GO_TO,
                StepKind::Wait => Dispatch::WAIT_FOR_GROUP,
                StepKind::Perform => Dispatch::PERFORM,
            },
            target: step
                .target
                .map(|m| self.core.scenario().targets[m].name.clone())
                .unwrap_or_default(),
            action: step.action.clone(),
            goal: self.to_mocap(step.goal),
            group: self.core.group_names(step, n),
            subtask_id: step.subtask.map_or(u32::MAX, |s| s as u32),
        }
    }

    fn publish_status(&mut self) {
        self.heartbeat += 1;
        let kv = |k: &str, v: String| KeyValue {
            key: k.into(),
            value: v,
        };
        let (plan_id, eta, _) = self.core.plan();
        let holding = self.core.holding().map(str::to_string);
        let now = self.core.now();
        let mut status = vec![DiagnosticStatus {
            level: if holding.is_some() {
                DiagnosticStatus::WARN
            } else {
                DiagnosticStatus::OK
            },
            name: format!("umbrella: planner ({})", self.node.name()),
            message: match &holding {
                Some(why) => format!("planning failed, robots held, retrying: {why}"),
                None => format!("plan {plan_id} running on {}", self.cfg.bridge.backend),
            },
            hardware_id: self.node.name().to_string(),
            values: vec![
                kv("loop_rate_hz", format!("{:.3}", self.core.loop_hz())),
                kv("backend", self.cfg.bridge.backend.clone()),
                kv("plan_id", plan_id.to_string()),
                kv("eta", format!("{eta:.3}")),
                kv("mission_time", format!("{now:.3}")),
                kv("heartbeat", self.heartbeat.to_string()),
                kv("steps", self.stats.steps.to_string()),
                kv("dispatches_sent", self.stats.dispatches.to_string()),
                kv("goals_sent", self.stats.goals.to_string()),
                kv("master_up", self.node.master_up().to_string()),
                kv(
                    "planning",
                    if holding.is_some() { "holding" } else { "ok" }.into(),
                ),
                kv("planning_message", holding.clone().unwrap_or_default()),
            ],
        }];
        for (b, body) in self.map.bodies.iter().enumerate() {
            let s = self.core.body(b);
            let fresh = self.core.fresh(b);
            let staleness = s.track.age(now).map_or(-1.0, |age| age.max(0.0));
            status.push(DiagnosticStatus {
                level: if fresh {
                    DiagnosticStatus::OK
                } else {
                    DiagnosticStatus::STALE
                },
                name: format!("umbrella: mocap {}", body.label),
                message: if fresh {
                    "tracked".into()
                } else if s.track.position().is_none() {
                    "no pose yet".into()
                } else {
                    format!("stale for {staleness:.1} s")
                },
                hardware_id: body.topic.clone(),
                values: vec![
                    kv("staleness_s", format!("{staleness:.3}")),
                    kv("stale", (!fresh).to_string()),
                    kv("topic", body.topic.clone()),
                ],
            });
        }
        let msg = DiagnosticArray {
            header: self.header(),
            status,
        };
        self.diag_pub.publish(&msg);
        self.stats.statuses += 1;
        self.last_status = now;
    }

    /// Announces the task table's changes on `~events`.
    fn flush_events(&mut self) {
        let transitions = self.core.tasks().take_transitions();
        for tr in transitions {
            let Some(kind) = event_kind(&tr) else {
                continue;
            };
            self.event_pub.publish(&TaskEvent {
                header: self.header(),
                task_id: tr.id as u32,
                kind,
                subtask_id: 0,
                robot: String::new(),
                detail: tr.message,
            });
        }
    }

    fn dispatch_all(&mut self, time: f64, commands: &[Command]) {
        self.core.set_now(time);
        let robots = self.core.scenario().robots.len();
        for (n, c) in commands.iter().enumerate().take(robots) {
            let step = self.core.step_for(n, c);
            if self
                .core
                .dispatch_due(n, &step, self.cfg.bridge.dispatch_period)
                .is_none()
            {
                continue;
            }
            let d = self.dispatch_for(n, &step);
            let g = PoseStamped {
                header: d.header.clone(),
                pose: Pose {
                    position: d.goal,
                    orientation: Quaternion::IDENTITY,
                },
            };
            let robot = &self.core.scenario().robots[n].name;
            match &mut self.outputs[n] {
                GoalOut::Pose(p) if self.map.robots[n].stream => {
                    let mut streamed = lock(&self.streamed);
                    streamed[n] = Some(g.clone());
                    p.publish(&g);
                }
                GoalOut::Pose(p) => p.publish(&g),
                GoalOut::Action {
                    goal,
                    cancel,
                    current,
                    sent,
                    ..
                } => {
                    if matches!(step.kind, StepKind::Hold | StepKind::Idle) {
                        // Nothing to reach: stop the goal in progress.
                        if let Some(id) = current.take() {
                            cancel.publish(&GoalID {
                                stamp: g.header.stamp,
                                id,
                            });
                        }
                    } else {
                        *sent += 1;
                        let id = format!("umbrella/{robot}/{sent}");
                        goal.publish(&MoveBaseActionGoal {
                            header: g.header.clone(),
                            goal_id: GoalID {
                                stamp: g.header.stamp,
                                id: id.clone(),
                            },
                            goal: MoveBaseGoal { target_pose: g },
                        });
                        *current = Some(id);
                    }
                }
            }
            self.stats.goals += 1;
            self.dispatch_pubs[n].publish(&d);
            self.stats.dispatches += 1;
        }
        self.flush_events();
        self.summarise_notices();
        self.core.tick();
        self.stats.steps += 1;
        if self
            .cfg
            .bridge
            .clock
            .status_due(time, self.last_status, self.cfg.bridge.status_period)
        {
            self.publish_status();
        }
    }

    fn publish_markers(&mut self, forecasts: &[Forecast]) {
        let mut markers = vec![Marker {
            header: self.header(),
            action: i32::from(Marker::DELETEALL),
            ..Default::default()
        }];
        let color = |r, g, b, a| ColorRGBA { r, g, b, a };
        let mut id = 0;
        let mut add = |mut m: Marker| {
            m.header = self.header();
            m.id = id;
            id += 1;
            markers.push(m);
        };
        let pose_at = |p: Point| Pose {
            position: p,
            orientation: Quaternion::IDENTITY,
        };
        for (m, t) in self.core.scenario().targets.iter().enumerate() {
            let here = self.core.role_position(Role::Target(m)).unwrap_or_else(|| {
                let p = t.motion.start();
                Point3::new(p.x, p.y, 0.0)
            });
            let at = self.to_mocap(here);
            add(Marker {
                ns: "targets".into(),
                type_: if t.is_static() {
                    i32::from(Marker::CUBE)
                } else {
                    i32::from(Marker::SPHERE)
                },
                pose: pose_at(at),
                scale: RosVector3 {
                    x: 0.2,
                    y: 0.2,
                    z: 0.2,
                },
                color: if t.is_static() {
                    color(0.2, 0.6, 1.0, 0.8)
                } else {
                    color(1.0, 0.4, 0.1, 0.9)
                },
                ..Default::default()
            });
            add(Marker {
                ns: "labels".into(),
                type_: i32::from(Marker::TEXT_VIEW_FACING),
                pose: pose_at(Point {
                    z: at.z + 0.3,
                    ..at
                }),
                scale: RosVector3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.15,
                },
                color: color(1.0, 1.0, 1.0, 1.0),
                text: t.name.clone(),
                ..Default::default()
            });
            let Some(f) = forecasts.get(m) else { continue };
            if t.is_static() || f.path.is_empty() {
                continue;
            }
            let points: Vec<Point> = std::iter::once(f.origin)
                .chain(f.path.iter().copied())
                .map(|p| self.to_mocap(Point3::new(p.x, p.y, 0.0)))
                .collect();
            add(Marker {
                ns: "predictions".into(),
                type_: i32::from(Marker::LINE_STRIP),
                pose: pose_at(Point::default()),
                scale: RosVector3 {
                    x: 0.03,
                    ..Default::default()
                },
                color: color(1.0, 0.8, 0.0, 0.9),
                points,
                ..Default::default()
            });
            // CP regions: a disc at every 5th predicted step with a finite radius.
            for (k, (p, r)) in f.path.iter().zip(&f.radius).enumerate() {
                if k % 5 != 4 || !r.is_finite() {
                    continue;
                }
                add(Marker {
                    ns: "cp_regions".into(),
                    type_: i32::from(Marker::CYLINDER),
                    pose: pose_at(self.to_mocap(Point3::new(p.x, p.y, 0.0))),
                    scale: RosVector3 {
                        x: 2.0 * r,
                        y: 2.0 * r,
                        z: 0.01,
                    },
                    color: color(1.0, 0.8, 0.0, 0.15),
                    ..Default::default()
                });
            }
        }
        self.marker_pub.publish(&MarkerArray { markers });
    }

    fn on_event(&mut self, event: &RunEvent<'_>) {
        self.core.on_event(event);
        match *event {
            RunEvent::Replanned { event, plan } => {
                // Task changes so far go out before the plan that follows them.
                self.flush_events();
                let (plan_id, eta, mean) = self.core.plan();
                let mut task_ids: Vec<u32> = {
                    let tasks = self.core.tasks();
                    plan.iter()
                        .filter_map(|(s, _)| tasks.task_of_subtask(*s).map(|t| t.id as u32))
                        .collect()
                };
                task_ids.sort_unstable();
                task_ids.dedup();
                let mut robots: Vec<usize> = plan
                    .iter()
                    .flat_map(|(_, g)| g.iter().map(|(r, _)| *r))
                    .collect();
                robots.sort_unstable();
                robots.dedup();
                let scenario = self.core.scenario();
                let summary = PlanSummary {
                    header: self.header(),
                    plan_id,
                    planner: "cp-mcts".into(),
                    task_ids,
                    subtask_count: plan.len() as u32,
                    robots: robots
                        .iter()
                        .map(|&r| scenario.robots[r].name.clone())
                        .collect(),
                    alpha: scenario.params.alpha,
                    cvar_makespan: eta,
                    mean_makespan: mean,
                    samples: scenario.params.samples,
                    planning_time: event.search_s,
                };
                self.plan_pub.publish(&summary);
                if event.adopted && plan_id > 1 {
                    for &id in &summary.task_ids {
                        self.task_event(id, TaskEvent::REPLANNED, format!("plan {plan_id}"));
                    }
                }
            }
            RunEvent::Completed {
                subtask,
                proposition,
                robots,
                ..
            } => {
                let scenario = self.core.scenario();
                let names: Vec<String> = robots
                    .iter()
                    .map(|&r| scenario.robots[r].name.clone())
                    .collect();
                let task = self.core.tasks().task_of_subtask(subtask).map(|t| t.id);
                if let Some(id) = task {
                    self.event_pub.publish(&TaskEvent {
                        header: self.header(),
                        task_id: id as u32,
                        kind: TaskEvent::SUBTASK_DONE,
                        subtask_id: subtask as u32,
                        robot: names.join(","),
                        detail: proposition.into(),
                    });
                }
            }
            RunEvent::Forecasts { forecasts, .. } => self.publish_markers(forecasts),
            RunEvent::Holding { reason, .. } => {
                self.planner_event(TaskEvent::HOLDING, reason.to_string());
                self.publish_status();
            }
            RunEvent::Resumed { held_for, .. } => {
                self.planner_event(TaskEvent::RESUMED, format!("held for {held_for:.1} s"));
            }
            RunEvent::TargetAwaited { target, .. } => {
                let name = self.core.scenario().targets[target].name.clone();
                self.planner_event(TaskEvent::TARGET_AWAITED, name);
            }
            RunEvent::TargetJumped { target, .. } => {
                let name = self.core.scenario().targets[target].name.clone();
                self.planner_event(TaskEvent::TARGET_JUMPED, name);
            }
            RunEvent::Released { .. }
            | RunEvent::Rejected { .. }
            | RunEvent::Started { .. }
            | RunEvent::Failed { .. }
            | RunEvent::TargetAcquired { .. } => {}
        }
        self.flush_events();
    }

    /// Publishes `kind` for task `id` on `~events`.
    fn task_event(&self, id: u32, kind: u8, detail: String) {
        self.event_pub.publish(&TaskEvent {
            header: self.header(),
            task_id: id,
            kind,
            subtask_id: 0,
            robot: String::new(),
            detail,
        });
    }

    /// Publishes a planner-wide event (task id 0) on `~events`.
    fn planner_event(&self, kind: u8, detail: String) {
        self.task_event(0, kind, detail);
    }
}

fn wall_stamp() -> RosTime {
    let ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    RosTime::from_nanos(ns)
}

impl BridgeLink for Ros1Link {
    type Stats = LinkStats;

    /// Unfinished tasks fail; a last status goes out (publishing never fails: the node's
    /// queues drop what they cannot send).
    fn finish(&mut self, report: &RunReport) -> Result<(), LinkError> {
        self.core.finish(report.end_time);
        self.flush_events();
        self.publish_status();
        Ok(())
    }

    fn tasks(&self) -> Vec<TaskEntry> {
        Ros1Link::tasks(self)
    }

    fn stats(&self) -> LinkStats {
        Ros1Link::stats(self)
    }

    fn body_summary(&self) -> Vec<String> {
        self.map
            .bodies
            .iter()
            .map(|b| format!("{} → {}", b.topic, b.label))
            .collect()
    }
}

impl Link for Ros1Link {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.dispatch_all(time, commands);
        Ok(())
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        match self.cfg.bridge.clock {
            Clock::Mocap => self.wait_mocap(time)?,
            Clock::Wall => self.wait_wall(time)?,
        }
        self.core.set_now(time);
        Ok(self.core.observation())
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        self.on_event(event);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_changes_map_onto_event_kinds() {
        let mut t = TaskTable::new(&Scenario::load("lab").unwrap(), "ros");
        assert_eq!(t.submit("F scout_s1", 3, None, None), Ok(1));
        let e = t.submit("F (scout_s1 & ", 0, None, None).unwrap_err();
        assert!(e.to_string().contains("ros-2") && e.to_string().contains("column"));
        t.released("ros-1", "F scout_s1", 0.0);
        t.cancel(1, "cancelled through ~cancel_task").unwrap();
        assert_eq!(
            t.cancel(1, "again").unwrap_err().to_string(),
            "task 1 is already cancelled"
        );
        let events: Vec<(i64, Option<u8>, String)> = t
            .take_transitions()
            .iter()
            .map(|tr| (tr.id, event_kind(tr), tr.message.clone()))
            .collect();
        assert_eq!(
            events[0],
            (1, Some(TaskEvent::SUBMITTED), "F scout_s1".into())
        );
        assert_eq!((events[1].0, events[1].1), (2, Some(TaskEvent::FAILED)));
        assert_eq!(
            events[2],
            (1, None, "accepted".into()),
            "entering the mission is quiet"
        );
        assert_eq!(
            events[3],
            (
                1,
                Some(TaskEvent::CANCELLED),
                "cancelled through ~cancel_task".into()
            )
        );
        assert_eq!(events.len(), 4);
    }

    #[test]
    fn generated_types_carry_the_definitions_constants() {
        use crate::msgs::umbrella_msgs::DispatchKind;
        // Values as written in the .msg files.
        assert_eq!((TaskEvent::SUBMITTED, TaskEvent::TARGET_JUMPED), (0, 10));
        assert_eq!(
            (Marker::SPHERE, Marker::TEXT_VIEW_FACING, Marker::DELETEALL),
            (2, 9, 3)
        );
        assert_eq!((DiagnosticStatus::OK, DiagnosticStatus::STALE), (0, 3));
        for raw in 0..=Dispatch::IDLE {
            assert_eq!(DispatchKind::try_from(raw).map(|k| k as u8), Ok(raw));
        }
        assert_eq!(
            DispatchKind::try_from(Dispatch::IDLE + 1),
            Err(Dispatch::IDLE + 1)
        );
        let odom = crate::msgs::nav_msgs::Odometry::default();
        assert_eq!(
            odom.pose.covariance, [0.0; 36],
            "a 36-element array defaults to zeros"
        );
    }

    #[test]
    fn vendored_md5s_match_genpy() {
        // Values printed by Debian's genpy (python3-visualization-msgs & co., 1.13.1).
        assert_eq!(Marker::MD5, "4048c9de2a16f4ae8e0538085ebf1b97");
        assert_eq!(MarkerArray::MD5, "d155b9ce5188fbaf89745847fd5882d7");
        assert_eq!(DiagnosticArray::MD5, "60810da900de1dd6ddd437c3503511da");
        assert_eq!(StringMsg::MD5, "992ce8a1687cec8c8bd883ec73ca41d1");
        assert_eq!(Dispatch::MD5, "18aed2366ec43dc3677ab376e1a98223");
        assert_eq!(
            umbrella_msgs::SUBMIT_TASK_SRV_MD5,
            "3bd2f9ea91dcfabbf184c5dfd670cc7b"
        );
    }

    #[test]
    fn config_is_checked() {
        let cfg = LinkConfig {
            bridge: BridgeSettings {
                stale_after: 0.0,
                ..BridgeSettings::default()
            },
            ..LinkConfig::default()
        };
        assert!(
            cfg.validate()
                .unwrap_err()
                .to_string()
                .contains("stale_after")
        );
        let cfg = LinkConfig {
            frame_id: " ".into(),
            ..LinkConfig::default()
        };
        assert!(cfg.validate().is_err());
    }
}
