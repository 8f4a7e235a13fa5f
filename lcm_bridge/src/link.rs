//! The planner's [`Link`] over LCM: mocap in, dispatches out, and the task API.
//!
//! [`LcmLink`] reads
//! - `OPTITRACK_FRAMES` (`optitrack.optitrack_frame_t`, Drake's OptiTrack driver) and
//!   `UMBRELLA_BODY_POSE*` (`umbrella.body_pose_t`): poses of the bodies of the [`BodyMap`],
//!   moved into the scene frame by the scene's `mocap_to_scene`; velocities are estimated from
//!   successive poses and used to bring each pose to the loop's step time;
//! - `UMBRELLA_TASK_REQUEST` (`umbrella.task_request_t`): submit, cancel, query;
//! - `UMBRELLA_ROBOT_STATUS_*` (`umbrella.robot_status_t`): `STATE_FAILURE` fails the robot.
//!
//! and publishes
//! - `UMBRELLA_DISPATCH_<robot>` (`umbrella.dispatch_t`) whenever a robot's step changes, and
//!   again every `dispatch_period` seconds; a robot whose body is stale is sent `KIND_HOLD`;
//! - `UMBRELLA_TASK_REPLY` (`umbrella.task_reply_t`): the answer to every request, and for
//!   tasks submitted over the bus every change of status (accepted or rejected with the parse
//!   error, running, done, failed);
//! - `UMBRELLA_TASK_RELEASE` (`umbrella.task_release_t`) for every task entering the mission;
//! - `UMBRELLA_PLAN` (`umbrella.plan_summary_t`) after every replanning;
//! - `UMBRELLA_PLANNER_STATUS` (`umbrella.planner_status_t`): loop rate, backend, plan, and the
//!   staleness of every body; every `status_period` seconds with the wall clock, after every
//!   loop step with the mocap clock;
//! - `UMBRELLA_RUN_INFO` (`umbrella.run_info_t`), when set ([`LcmLink::set_run_info`]): at the
//!   first step and every [`RUN_INFO_PERIOD`] seconds, so that a log can be replayed alone.
//!
//! # Time base ([`Clock`])
//!
//! - [`Clock::Wall`]: mission time is wall time since the first `observe`; the loop steps at
//!   the scene's dt in real time. For live use.
//! - [`Clock::Mocap`]: mission time is the mocap messages' `utime` minus the first one's; the
//!   step at time t waits until a mocap message at or after t − dt/2 arrives. A simulator that
//!   publishes a frame, waits for the `planner_status_t` stamped with that frame's `utime` and
//!   then moves runs the loop in lock-step, as fast as both sides go. For tests and replay.

use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
pub use planner::bridge_common::BridgeLink;
pub use planner::bridge_common::Clock;
use planner::bridge_common::link_core::{BodyInfo, BridgeCore};
pub use planner::bridge_common::task_table::{TaskEntry, TaskState};
use planner::bridge_common::task_table::{TaskRequestError, Transition};
use planner::bridge_common::{BridgeSettings, Step, StepKind};
use planner::online::{Command, Link, LinkError, Observation, RunEvent, RunReport};
use planner::scene::Scenario;

use crate::channels;
use crate::mapping::BodyMap;
use crate::types::optitrack::OptitrackFrame;
use crate::types::umbrella::{
    BodyPose, Dispatch, PlanStep, PlanSummary, PlannerStatus, RobotStatus, RunInfo, TaskRelease,
    TaskReply, TaskRequest,
};
use crate::{Lcm, LcmError};

pub use crate::channels::BODY_POSE_PREFIX;

/// Seconds between two `run_info_t` messages.
pub const RUN_INFO_PERIOD: f64 = 5.0;

/// Settings of an [`LcmLink`]: the settings every bridge has, with no LCM extras.
pub type LinkConfig = BridgeSettings;

/// What can go wrong in the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The LCM transport failed.
    #[error(transparent)]
    Lcm(#[from] LcmError),
    /// The body map is wrong.
    #[error(transparent)]
    Map(#[from] crate::mapping::MapError),
    /// A log could not be read.
    #[error(transparent)]
    Log(#[from] crate::LogError),
    /// A bad setting.
    #[error("{0}")]
    Config(String),
    /// A setting that must be positive is not.
    #[error(transparent)]
    Setting(#[from] planner::bridge_common::SettingError),
    /// The planner failed.
    #[error("planner: {0}")]
    Planner(#[from] planner::online::OnlineError),
    /// A wait for mocap ended: Ctrl-C ([`BridgeSettings::stop`]) or no mocap for
    /// `idle_timeout`.
    #[error(transparent)]
    Link(#[from] LinkError),
}

impl BridgeError {
    /// The error as the planner's loop sees it: a wait's own [`LinkError`] as it is, anything
    /// else a failure of the LCM transport.
    pub fn into_link_error(self) -> LinkError {
        match self {
            BridgeError::Link(e) => e,
            other => LinkError::Transport {
                bus: "lcm",
                source: Box::new(other),
            },
        }
    }
}

/// One message from a [`Bus`].
#[derive(Debug, Clone)]
pub struct BusMessage {
    /// Channel.
    pub channel: String,
    /// Encoded message.
    pub data: Vec<u8>,
}

/// Where an [`LcmLink`] reads and publishes: a live [`Lcm`], or a log for replay.
pub trait Bus {
    /// The next input message, waiting at most `wait`; `None` when none came in time or the
    /// source has ended.
    fn recv(&mut self, wait: Duration) -> Result<Option<BusMessage>, BridgeError>;
    /// Publishes `data` on `channel`.
    fn publish(&mut self, channel: &str, data: &[u8]) -> Result<(), BridgeError>;
    /// Whether no message will ever come again (a log at its end).
    fn ended(&self) -> bool {
        false
    }
    /// Datagrams or messages the bus itself dropped so far, by reason (malformed,
    /// oversized…); summarised in the link's rate-limited notices.
    fn drop_counts(&self) -> Vec<(&'static str, u64)> {
        Vec::new()
    }
}

/// Subscribes `lcm` to the channels an [`LcmLink`] reads.
pub fn subscribe_inputs(lcm: &mut Lcm) -> Result<(), LcmError> {
    lcm.subscribe_exact(channels::OPTITRACK_FRAMES);
    lcm.subscribe_exact(channels::TASK_REQUEST);
    lcm.subscribe(&format!("{BODY_POSE_PREFIX}.*"))?;
    lcm.subscribe(&format!("{}.*", channels::ROBOT_STATUS_PREFIX))?;
    Ok(())
}

/// Whether an [`LcmLink`] reads `channel`.
pub fn is_input(channel: &str) -> bool {
    channel == channels::OPTITRACK_FRAMES
        || channel == channels::TASK_REQUEST
        || channel.starts_with(BODY_POSE_PREFIX)
        || channel.starts_with(channels::ROBOT_STATUS_PREFIX)
}

impl Bus for Lcm {
    fn recv(&mut self, wait: Duration) -> Result<Option<BusMessage>, BridgeError> {
        Ok(self.recv_timeout(wait)?.map(|m| BusMessage {
            channel: m.channel,
            data: m.data,
        }))
    }
    fn publish(&mut self, channel: &str, data: &[u8]) -> Result<(), BridgeError> {
        Ok(Lcm::publish(self, channel, data)?)
    }
    fn drop_counts(&self) -> Vec<(&'static str, u64)> {
        let s = self.stats();
        vec![
            ("malformed datagrams dropped", s.dropped_malformed),
            ("datagrams dropped for size", s.dropped_oversized),
            (
                "messages dropped for a wrong fingerprint",
                s.dropped_fingerprint,
            ),
            ("messages dropped on a full queue", s.dropped_queue_full),
            ("incomplete fragment sets discarded", s.fragments_incomplete),
        ]
    }
}

/// The `task_reply_t` status of a task in `state`.
fn reply_status(state: TaskState) -> i8 {
    match state {
        TaskState::Submitted | TaskState::Pending => TaskReply::STATUS_ACCEPTED,
        TaskState::Rejected => TaskReply::STATUS_REJECTED,
        TaskState::Active => TaskReply::STATUS_RUNNING,
        TaskState::Completed => TaskReply::STATUS_DONE,
        TaskState::Cancelled | TaskState::Failed => TaskReply::STATUS_FAILED,
    }
}

/// Counters of an [`LcmLink`].
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LinkStats {
    /// Mocap frames (`optitrack_frame_t`) used.
    pub frames: u64,
    /// `body_pose_t` messages used.
    pub poses: u64,
    /// Rigid bodies seen that the map does not know.
    pub unmapped_bodies: u64,
    /// Messages on input channels that did not decode.
    pub decode_errors: u64,
    /// Task requests handled.
    pub requests: u64,
    /// Dispatches published.
    pub dispatches: u64,
    /// Status messages published.
    pub statuses: u64,
    /// Loop steps.
    pub steps: u64,
    /// Poses that jumped farther than their body can move (velocity estimate restarted).
    pub jumps: u64,
    /// Poses older than their body's last one (dropped).
    pub out_of_order: u64,
}

enum Input {
    Frame(OptitrackFrame),
    Pose(BodyPose),
    Request(TaskRequest),
    Status(RobotStatus),
}

impl Input {
    fn mocap_utime(&self) -> Option<i64> {
        match self {
            Input::Frame(f) => Some(f.utime),
            Input::Pose(p) => Some(p.utime),
            _ => None,
        }
    }
}

enum Reply {
    Now(TaskReply),
    Query { request_id: i64, task_id: i64 },
}

/// A callback for notices (stale bodies, unknown robots, the end of a log).
pub type Notifier = Box<dyn FnMut(&str) + Send>;

/// The planner's link over an LCM [`Bus`]. See the module docs.
pub struct LcmLink<B: Bus = Lcm> {
    core: BridgeCore,
    map: BodyMap,
    cfg: LinkConfig,
    bus: B,
    origin_utime: Option<i64>,
    origin_wall: Option<Instant>,
    latest_mocap: f64,
    lookahead: Option<Input>,
    ended: bool,
    replies: Vec<Reply>,
    last_status: f64,
    stats: LinkStats,
    run_info: Option<RunInfo>,
    last_run_info: f64,
}

fn now_utime() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as i64)
}

impl LcmLink<Lcm> {
    /// Opens `url` (`""`: `$LCM_DEFAULT_URL` or the default), subscribes to the inputs and
    /// builds the link.
    pub fn connect(
        url: &str,
        scenario: &Scenario,
        map: BodyMap,
        cfg: LinkConfig,
    ) -> Result<Self, BridgeError> {
        let mut lcm = Lcm::new(url)?;
        subscribe_inputs(&mut lcm)?;
        LcmLink::with_bus(lcm, scenario, map, cfg)
    }
}

impl<B: Bus> LcmLink<B> {
    /// A link over `bus` (already subscribed to the inputs).
    pub fn with_bus(
        bus: B,
        scenario: &Scenario,
        map: BodyMap,
        cfg: LinkConfig,
    ) -> Result<Self, BridgeError> {
        cfg.validate()?;
        for r in &scenario.robots {
            if channels::dispatch(&r.name).is_none() {
                return Err(BridgeError::Config(format!(
                    "robot `{}`: name too long for an LCM channel (63 bytes with `{}`)",
                    r.name,
                    channels::DISPATCH_PREFIX
                )));
            }
        }
        let bodies = map
            .bodies
            .iter()
            .map(|b| BodyInfo {
                role: b.role,
                describe: format!("body {} ({})", b.describe(), b.label),
            })
            .collect();
        Ok(LcmLink {
            core: BridgeCore::new(scenario, bodies, cfg.stale_after, "lcm"),
            map,
            cfg,
            bus,
            origin_utime: None,
            origin_wall: None,
            latest_mocap: f64::NEG_INFINITY,
            lookahead: None,
            ended: false,
            replies: Vec::new(),
            last_status: f64::NEG_INFINITY,
            stats: LinkStats::default(),
            run_info: None,
            last_run_info: f64::NEG_INFINITY,
        })
    }

    /// Publishes `info` (its `utime` set on sending) at the first step and every
    /// [`RUN_INFO_PERIOD`] seconds.
    pub fn set_run_info(&mut self, info: RunInfo) {
        self.run_info = Some(info);
    }

    /// Sets where notices go (default: nowhere).
    pub fn set_notifier(&mut self, notifier: Notifier) {
        self.core.set_notice_sink(notifier);
    }

    /// The tasks known to the task API.
    pub fn tasks(&self) -> Vec<TaskEntry> {
        self.core.tasks().tasks().to_vec()
    }

    /// Counters.
    pub fn stats(&self) -> LinkStats {
        let (jumps, out_of_order) = self.core.track_counts();
        LinkStats {
            jumps,
            out_of_order,
            ..self.stats.clone()
        }
    }

    /// The bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The scene.
    pub fn scenario(&self) -> &Scenario {
        self.core.scenario()
    }

    /// The body map.
    pub fn map(&self) -> &BodyMap {
        &self.map
    }

    /// The estimated scene-frame position and velocity of body `b` (map index), if seen.
    pub fn body_state(&self, b: usize) -> Option<(Point3<f64>, Vector3<f64>)> {
        self.core.body_state(b)
    }

    fn notify(&mut self, msg: &str) {
        self.core.notify(msg);
    }

    /// Feeds what the bus dropped since the last step to the core's limiter, and shows the
    /// summary of held-back notices once a period.
    fn summarise_notices(&mut self) {
        let counts = self.bus.drop_counts();
        let detail = "see the transport statistics in the summary";
        self.core.summarise_notices(&counts, detail);
    }

    fn mission_time(&self, utime: i64) -> f64 {
        match self.cfg.clock {
            Clock::Mocap => (utime - self.origin_utime.unwrap_or(utime)) as f64 * 1e-6,
            Clock::Wall => self.origin_wall.map_or(0.0, |o| o.elapsed().as_secs_f64()),
        }
    }

    fn stamp(&self) -> i64 {
        match self.cfg.clock {
            Clock::Mocap => self.origin_utime.unwrap_or(0) + (self.core.now() * 1e6).round() as i64,
            Clock::Wall => now_utime(),
        }
    }

    fn parse(&mut self, m: &BusMessage) -> Option<Input> {
        let r = if m.channel == channels::OPTITRACK_FRAMES {
            OptitrackFrame::decode(&m.data).map(Input::Frame)
        } else if m.channel == channels::TASK_REQUEST {
            TaskRequest::decode(&m.data).map(Input::Request)
        } else if m.channel.starts_with(BODY_POSE_PREFIX) {
            BodyPose::decode(&m.data).map(Input::Pose)
        } else if m.channel.starts_with(channels::ROBOT_STATUS_PREFIX) {
            RobotStatus::decode(&m.data).map(Input::Status)
        } else {
            return None;
        };
        match r {
            Ok(i) => Some(i),
            Err(e) => {
                self.stats.decode_errors += 1;
                let reason = format!("dropped undecodable messages on {}", m.channel);
                self.core.notify_limited(&reason, &e.to_string());
                None
            }
        }
    }

    fn next_input(&mut self, wait: Duration) -> Result<Option<Input>, BridgeError> {
        if let Some(i) = self.lookahead.take() {
            return Ok(Some(i));
        }
        let end = Instant::now() + wait;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.bus.recv(left)? {
                None => return Ok(None),
                Some(m) => {
                    if let Some(i) = self.parse(&m) {
                        return Ok(Some(i));
                    }
                    if left.is_zero() {
                        return Ok(None);
                    }
                }
            }
        }
    }

    fn handle(&mut self, input: Input) {
        if let Some(u) = input.mocap_utime() {
            if self.origin_utime.is_none() {
                self.origin_utime = Some(u);
            }
            let t = self.mission_time(u);
            if self.cfg.clock == Clock::Mocap {
                self.latest_mocap = self.latest_mocap.max(t);
            }
        }
        match input {
            Input::Frame(f) => {
                self.stats.frames += 1;
                let t = self.mission_time(f.utime);
                for rb in &f.rigid_bodies {
                    if rb.params & 1 == 0 {
                        continue; // NatNet: tracking not valid
                    }
                    match self.map.by_id(rb.id) {
                        Some(b) => {
                            let p =
                                Point3::new(rb.xyz[0] as f64, rb.xyz[1] as f64, rb.xyz[2] as f64);
                            self.update_body(b, t, p);
                        }
                        None => self.stats.unmapped_bodies += 1,
                    }
                }
            }
            Input::Pose(p) => {
                self.stats.poses += 1;
                if !p.valid {
                    return;
                }
                let t = self.mission_time(p.utime);
                match self.map.by_name_or_id(&p.name, p.id) {
                    Some(b) => {
                        let q = Point3::new(p.position[0], p.position[1], p.position[2]);
                        self.update_body(b, t, q);
                    }
                    None => self.stats.unmapped_bodies += 1,
                }
            }
            Input::Request(r) => self.request(r),
            Input::Status(s) => {
                if s.state == RobotStatus::STATE_FAILURE && self.core.fail_robot(&s.robot).is_err()
                {
                    let robot = format!("`{}`", s.robot);
                    self.core
                        .notify_limited("robot_status_t for an unknown robot", &robot);
                }
            }
        }
    }

    fn update_body(&mut self, b: usize, t: f64, mocap: Point3<f64>) {
        self.core.update_body(b, t, mocap);
    }

    fn request(&mut self, r: TaskRequest) {
        self.stats.requests += 1;
        let reply = |task_id: i64, status: i8, message: String| {
            Reply::Now(TaskReply {
                utime: 0,
                request_id: r.request_id,
                task_id,
                status,
                message,
            })
        };
        match r.op {
            TaskRequest::OP_SUBMIT => {
                let submitted = self.core.tasks().submit(
                    &r.formula,
                    r.priority,
                    Some(r.task_id),
                    Some(r.request_id),
                );
                self.collect_transitions();
                match submitted {
                    Ok(_) => {}
                    Err(TaskRequestError::Invalid { id, source }) => {
                        let msg = source.to_string();
                        self.replies
                            .push(reply(id, TaskReply::STATUS_REJECTED, msg));
                    }
                    Err(e) => {
                        self.replies
                            .push(reply(-1, TaskReply::STATUS_REJECTED, e.to_string()));
                    }
                }
            }
            TaskRequest::OP_CANCEL => {
                let msg = format!("cancelled by request {}", r.request_id);
                let cancelled = self.core.tasks().cancel(r.task_id, &msg);
                let submitter = self.core.tasks().get(r.task_id).and_then(|t| t.request_id);
                self.collect_transitions();
                match cancelled {
                    // The submitter hears it from the transition; another canceller here.
                    Ok(()) if submitter != Some(r.request_id) => {
                        self.replies
                            .push(reply(r.task_id, TaskReply::STATUS_FAILED, msg));
                    }
                    Ok(()) => {}
                    Err(e @ TaskRequestError::NotOpen { state, .. }) => {
                        let msg = format!("not cancelled: {e}");
                        self.replies
                            .push(reply(r.task_id, reply_status(state), msg));
                    }
                    Err(e) => {
                        self.replies
                            .push(reply(-1, TaskReply::STATUS_REJECTED, e.to_string()));
                    }
                }
            }
            TaskRequest::OP_QUERY => self.replies.push(Reply::Query {
                request_id: r.request_id,
                task_id: r.task_id,
            }),
            op => self.replies.push(reply(
                -1,
                TaskReply::STATUS_REJECTED,
                format!("unknown op {op} (expected OP_SUBMIT, OP_CANCEL or OP_QUERY)"),
            )),
        }
    }

    /// Turns the task table's changes into replies: a task submitted over the bus hears
    /// every change of its state after it entered.
    fn collect_transitions(&mut self) {
        let transitions: Vec<Transition> = self.core.tasks().take_transitions();
        let tasks = self.core.tasks();
        for tr in transitions {
            let Some(request_id) = tasks.tasks()[tr.task].request_id else {
                continue;
            };
            if tr.from.is_some() {
                self.replies.push(Reply::Now(TaskReply {
                    utime: 0,
                    request_id,
                    task_id: tr.id,
                    status: reply_status(tr.to),
                    message: tr.message,
                }));
            }
        }
    }

    fn flush_replies(&mut self) -> Result<(), BridgeError> {
        let utime = self.stamp();
        for r in std::mem::take(&mut self.replies) {
            let mut reply = match r {
                Reply::Now(r) => r,
                Reply::Query {
                    request_id,
                    task_id,
                } => match self.core.tasks().get(task_id) {
                    Some(t) => TaskReply {
                        utime: 0,
                        request_id,
                        task_id,
                        status: reply_status(t.state),
                        message: t.message.clone(),
                    },
                    None => TaskReply {
                        utime: 0,
                        request_id,
                        task_id: -1,
                        status: TaskReply::STATUS_REJECTED,
                        message: format!("no task with id {task_id}"),
                    },
                },
            };
            reply.utime = utime;
            self.bus.publish(channels::TASK_REPLY, &reply.encode())?;
        }
        Ok(())
    }

    fn wait_mocap(&mut self, t: f64) -> Result<(), BridgeError> {
        let tolerance = 0.5 * self.core.scenario().params.dt;
        let mut idle_since = Instant::now();
        loop {
            if self.cfg.stopped() {
                return Err(LinkError::Interrupted.into());
            }
            if self.latest_mocap >= t - tolerance - 1e-9 {
                // Take the rest of this instant's mocap messages; stop at anything else.
                while let Some(i) = self.next_input(Duration::ZERO)? {
                    let same = i
                        .mocap_utime()
                        .is_some_and(|u| self.mission_time(u) <= self.latest_mocap + 1e-6);
                    if same {
                        self.handle(i);
                    } else {
                        self.lookahead = Some(i);
                        break;
                    }
                }
                return Ok(());
            }
            if self.ended {
                return Ok(());
            }
            match self.next_input(Duration::from_millis(50))? {
                Some(i) => {
                    if i.mocap_utime().is_some() {
                        idle_since = Instant::now();
                    }
                    self.handle(i);
                }
                None if self.bus.ended() => {
                    self.ended = true;
                    let msg = format!(
                        "input ended at t = {:.1} s; bodies go stale",
                        self.latest_mocap.max(0.0)
                    );
                    self.notify(&msg);
                }
                None if idle_since.elapsed() > self.cfg.idle_timeout => {
                    return Err(LinkError::MocapSilent {
                        inputs: format!(
                            "mocap message ({} or {BODY_POSE_PREFIX}*)",
                            channels::OPTITRACK_FRAMES
                        ),
                        idle_s: self.cfg.idle_timeout.as_secs_f64(),
                        time: t,
                    }
                    .into());
                }
                None => {}
            }
        }
    }

    fn wait_wall(&mut self, t: f64) -> Result<(), BridgeError> {
        let origin = *self.origin_wall.get_or_insert_with(Instant::now);
        let deadline = origin + Duration::from_secs_f64(t.max(0.0));
        let mut drained = 0;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_input(left)? {
                Some(i) => {
                    self.handle(i);
                    if left.is_zero() {
                        drained += 1;
                        if drained > 10_000 {
                            return Ok(());
                        }
                    }
                }
                None if left.is_zero() || self.bus.ended() => return Ok(()),
                None => {}
            }
        }
    }

    fn dispatch_for(&self, n: usize, step: &Step, seq: i32) -> Dispatch {
        let group = self.core.group_names(step, n);
        let scenario = self.core.scenario();
        Dispatch {
            utime: self.stamp(),
            robot: scenario.robots[n].name.clone(),
            plan_id: self.core.plan().0 as i64,
            seq,
            kind: match step.kind {
                StepKind::Hold => Dispatch::KIND_HOLD,
                StepKind::Idle => Dispatch::KIND_IDLE,
                StepKind::GoTo => Dispatch::KIND_GO_TO,
                StepKind::Wait => Dispatch::KIND_WAIT_FOR_GROUP,
                StepKind::Perform => Dispatch::KIND_PERFORM,
            },
            target: step
                .target
                .map(|m| scenario.targets[m].name.clone())
                .unwrap_or_default(),
            action: step.action.clone(),
            goal: [step.goal.x, step.goal.y, step.goal.z],
            num_group: group.len() as i32,
            group,
            subtask_id: step.subtask.map_or(-1, |s| s as i32),
        }
    }

    fn publish_status(&mut self) -> Result<(), BridgeError> {
        let body_names: Vec<String> = self.map.bodies.iter().map(|b| b.label.clone()).collect();
        let now = self.core.now();
        let bodies = 0..self.core.body_count();
        let staleness_s: Vec<f64> = bodies
            .clone()
            .map(|b| {
                let age = self.core.body(b).track.age(now);
                age.map_or(-1.0, |age| age.max(0.0))
            })
            .collect();
        let stale = bodies.map(|b| !self.core.fresh(b)).collect();
        let (plan_id, eta, _) = self.core.plan();
        let holding = self.core.holding();
        let status = PlannerStatus {
            utime: self.stamp(),
            loop_rate_hz: self.core.loop_hz(),
            backend: self.cfg.backend.clone(),
            plan_id: plan_id as i64,
            eta,
            num_bodies: body_names.len() as i32,
            body_names,
            staleness_s,
            stale,
            planning: if holding.is_some() {
                PlannerStatus::PLANNING_HOLDING
            } else {
                PlannerStatus::PLANNING_OK
            },
            planning_message: holding.unwrap_or_default().to_string(),
        };
        self.bus
            .publish(channels::PLANNER_STATUS, &status.encode())?;
        self.stats.statuses += 1;
        self.last_status = now;
        Ok(())
    }

    fn dispatch_all(&mut self, time: f64, commands: &[Command]) -> Result<(), BridgeError> {
        self.core.set_now(time);
        let robots = self.core.scenario().robots.len();
        for (n, c) in commands.iter().enumerate().take(robots) {
            let step = self.core.step_for(n, c);
            let Some(seq) = self.core.dispatch_due(n, &step, self.cfg.dispatch_period) else {
                continue;
            };
            let d = self.dispatch_for(n, &step, seq);
            let channel = channels::dispatch(&d.robot).unwrap_or_default();
            self.bus.publish(&channel, &d.encode())?;
            self.stats.dispatches += 1;
        }
        self.flush_replies()?;
        if let Some(info) = &mut self.run_info
            && time - self.last_run_info >= RUN_INFO_PERIOD - 1e-9
        {
            info.utime = match self.cfg.clock {
                Clock::Mocap => self.origin_utime.unwrap_or(0) + (time * 1e6).round() as i64,
                Clock::Wall => now_utime(),
            };
            let data = info.encode();
            self.bus.publish(channels::RUN_INFO, &data)?;
            self.last_run_info = time;
        }
        self.summarise_notices();
        self.core.tick();
        self.stats.steps += 1;
        if self
            .cfg
            .clock
            .status_due(time, self.last_status, self.cfg.status_period)
        {
            self.publish_status()?;
        }
        Ok(())
    }

    fn on_event(&mut self, event: &RunEvent<'_>) -> Result<(), BridgeError> {
        self.core.on_event(event);
        self.collect_transitions();
        match *event {
            RunEvent::Released {
                time,
                task,
                formula,
            } => {
                let (task_id, priority) = {
                    let tasks = self.core.tasks();
                    let t = tasks.tasks().iter().rev().find(|t| t.name == task);
                    t.map_or((-1, 1), |t| (t.id, t.priority))
                };
                let release = TaskRelease {
                    utime: self.stamp(),
                    task_id,
                    name: task.to_string(),
                    formula: formula.to_string(),
                    release_time: time,
                    priority,
                    reactive: self.core.scenario().rules.iter().any(|r| r.name == task),
                };
                self.bus
                    .publish(channels::TASK_RELEASE, &release.encode())?;
            }
            RunEvent::Replanned { event, plan } => self.publish_plan(plan, event.search_s)?,
            RunEvent::Holding { .. } => self.publish_status()?,
            _ => {}
        }
        Ok(())
    }

    fn publish_plan(
        &mut self,
        plan: &[(usize, Vec<(usize, String)>)],
        search_time: f64,
    ) -> Result<(), BridgeError> {
        let scenario = self.core.scenario();
        let robots: Vec<String> = scenario.robots.iter().map(|r| r.name.clone()).collect();
        let tasks = self.core.tasks();
        let mut steps = Vec::new();
        let mut per = Vec::new();
        for n in 0..robots.len() {
            let before = steps.len();
            for (s, g) in plan {
                if let Some((_, action)) = g.iter().find(|(r, _)| *r == n) {
                    let target = tasks
                        .mission()
                        .subtasks
                        .get(*s)
                        .map(|st| scenario.targets[st.target].name.clone())
                        .unwrap_or_default();
                    steps.push(PlanStep {
                        subtask_id: *s as i32,
                        kind: Dispatch::KIND_PERFORM,
                        target,
                        action: action.clone(),
                        start: -1.0,
                        end: -1.0,
                    });
                }
            }
            per.push((steps.len() - before) as i32);
        }
        drop(tasks);
        let (plan_id, eta, _) = self.core.plan();
        let summary = PlanSummary {
            utime: self.stamp(),
            plan_id: plan_id as i64,
            eta,
            search_time,
            num_robots: robots.len() as i32,
            robots,
            steps_per_robot: per,
            num_steps: steps.len() as i32,
            steps,
        };
        self.bus.publish(channels::PLAN, &summary.encode())?;
        Ok(())
    }
}

impl<B: Bus> BridgeLink for LcmLink<B> {
    type Stats = LinkStats;

    fn finish(&mut self, report: &RunReport) -> Result<(), LinkError> {
        self.core.finish(report.end_time);
        self.flush_replies()
            .and_then(|()| self.publish_status())
            .map_err(BridgeError::into_link_error)
    }

    fn tasks(&self) -> Vec<TaskEntry> {
        LcmLink::tasks(self)
    }

    fn stats(&self) -> LinkStats {
        LcmLink::stats(self)
    }

    fn body_summary(&self) -> Vec<String> {
        self.map
            .bodies
            .iter()
            .map(|b| format!("{} → {}", b.describe(), b.label))
            .collect()
    }
}

impl<B: Bus> Link for LcmLink<B> {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.dispatch_all(time, commands)
            .map_err(BridgeError::into_link_error)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        match self.cfg.clock {
            Clock::Mocap => self.wait_mocap(time),
            Clock::Wall => self.wait_wall(time),
        }
        .map_err(BridgeError::into_link_error)?;
        self.core.set_now(time);
        Ok(self.core.observation())
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        if let Err(e) = self.on_event(event) {
            let msg = format!("cannot publish: {e}");
            self.notify(&msg);
        }
    }
}
