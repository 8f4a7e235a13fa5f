//! Recording a run of the online loop into a ROS 1 bag: [`BagRecordingLink`] is a
//! [`Link`] decorator (like `planner::record::RecordingLink`) that forwards to the link it wraps
//! and writes what the loop observes and dispatches with our [`BagWriter`].
//!
//! | topic (default names, see [`TopicNames`]) | type | when |
//! |---|---|---|
//! | [`RUN_INFO_TOPIC`] | `std_msgs/String` (latched) | once, at the start: JSON run metadata |
//! | `/vrpn_client_node/<robot or target>/pose` | `geometry_msgs/PoseStamped` | each step, for every body observed |
//! | `/<robot>/move_base_simple/goal` | `geometry_msgs/PoseStamped` | each step, while the robot has a target |
//! | `/<robot>/umbrella/dispatch` | `umbrella_msgs/Dispatch` | when the robot's step (kind, target, action, subtask) or the plan changes |
//!
//! Everything is in the motion-capture frame (`frame_id` [`BagRecordOptions::frame_id`],
//! `world` as vrpn_client_ros uses): scene positions go through the inverse of the scene's
//! `mocap_to_scene`, so the bag looks like what the lab's mocap system records, and replaying it
//! (which applies `mocap_to_scene`) gives back the scene positions.
//!
//! # Time
//!
//! Header stamps and record times are `epoch + mission time`. The simulated world (`umbrella run
//! --bag`) uses the fixed [`BAG_EPOCH`] (so two runs give identical bags); a live node passes
//! the wall-clock time of its mission start. The epoch is also in the run info (`epoch_ns`), so
//! a replay puts mission time 0 exactly where the run had it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point2, Point3};
use planner::online::{Command, Link, LinkError, Observation, RunEvent};
use planner::scene::Scenario;

use super::{BagError, BagWriter, ConnectionId};
use crate::generated as g;
use crate::msgs::geometry_msgs::{Point, Pose, PoseStamped, Quaternion};
use crate::msgs::std_msgs::Header;
use crate::msgs::umbrella_msgs::Dispatch;
use crate::wire::{RosDecodeError, RosMessage, RosTime, RosWire, WireReader};

/// Epoch of bags from the simulated world: mission time 0 is 2023-11-14T22:13:20Z
/// (1 700 000 000 s after the Unix epoch).
pub const BAG_EPOCH: RosTime = RosTime::new(1_700_000_000, 0);

/// Topic of the run metadata (`std_msgs/String`, latched, JSON).
pub const RUN_INFO_TOPIC: &str = "/umbrella/run_info";

/// `format` of the run-info JSON.
pub const RUN_INFO_FORMAT: &str = "umbrella-bag/1";

/// `std_msgs/String`: the run-info carrier.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

impl RosWire for StringMsg {
    const MIN_WIRE_SIZE: usize = 4;
    fn encode(&self, out: &mut Vec<u8>) {
        self.data.encode(out);
    }
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        Ok(Self {
            data: String::decode(r)?,
        })
    }
}

impl RosMessage for StringMsg {
    const TYPE: &'static str = "std_msgs/String";
    const MD5: &'static str = g::STD_MSGS_STRING_MD5;
    const DEFINITION: &'static str = g::STD_MSGS_STRING_DEFINITION;
}

/// Topic name templates; `{name}` is replaced by the robot or target name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicNames {
    /// Mocap pose of a body (`geometry_msgs/PoseStamped`).
    pub pose: String,
    /// Navigation goal of a robot (`geometry_msgs/PoseStamped`).
    pub goal: String,
    /// Dispatch of a robot (`umbrella_msgs/Dispatch`).
    pub dispatch: String,
}

/// The vrpn_client_ros pose topic of a body: `/vrpn_client_node/<name>/pose`.
pub const VRPN_POSE_TOPIC: &str = "/vrpn_client_node/{name}/pose";

impl Default for TopicNames {
    fn default() -> Self {
        Self {
            pose: VRPN_POSE_TOPIC.into(),
            goal: "/{name}/move_base_simple/goal".into(),
            dispatch: "/{name}/umbrella/dispatch".into(),
        }
    }
}

/// `template` with `{name}` replaced by `name`.
pub fn topic_for(template: &str, name: &str) -> String {
    template.replace("{name}", name)
}

/// Options of a [`BagRecorder`].
#[derive(Debug, Clone)]
pub struct BagRecordOptions {
    /// ROS time of mission time 0.
    pub epoch: RosTime,
    /// `header.frame_id` of every pose, goal and dispatch.
    pub frame_id: String,
    /// Topic names.
    pub topics: TopicNames,
    /// Extra run metadata merged into the run-info JSON (e.g. `argv`, `scene_toml`, `seed`).
    pub metadata: Vec<(String, serde_json::Value)>,
}

impl Default for BagRecordOptions {
    fn default() -> Self {
        Self {
            epoch: BAG_EPOCH,
            frame_id: "world".into(),
            topics: TopicNames::default(),
            metadata: Vec::new(),
        }
    }
}

/// One robot step as the loop decided it, the unit replay comparisons use:
/// `(kind, target name, action, subtask id)` (`subtask_id` as in the message; 0 without one).
pub type DispatchStep = (u8, String, String, u32);

/// The step a [`Dispatch`] message carries.
pub fn step_of(d: &Dispatch) -> DispatchStep {
    (d.kind, d.target.clone(), d.action.clone(), d.subtask_id)
}

/// What a [`BagRecorder`] wrote.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct BagStats {
    /// The bag.
    pub path: String,
    /// Messages written.
    pub messages: u64,
    /// Dispatch messages written.
    pub dispatches: u64,
    /// Connections (topics).
    pub topics: usize,
}

/// Writes a run's poses, goals and dispatches into a bag (see the module docs).
pub struct BagRecorder {
    writer: BagWriter,
    path: PathBuf,
    opts: BagRecordOptions,
    robot_names: Vec<String>,
    target_names: Vec<String>,
    scene_to_mocap: Isometry3<f64>,
    /// Last known scene position per robot / target, and whether the robot's latest
    /// observation was fresh.
    robots: Vec<Point2<f64>>,
    robot_fresh: Vec<bool>,
    targets: Vec<Point2<f64>>,
    robot_pose: Vec<Option<ConnectionId>>,
    target_pose: Vec<Option<ConnectionId>>,
    goal: Vec<Option<ConnectionId>>,
    dispatch: Vec<Option<ConnectionId>>,
    seq: HashMap<u32, u32>,
    groups: HashMap<usize, Vec<usize>>,
    plan_id: u32,
    last: Vec<Option<(DispatchStep, u32)>>,
    steps: Vec<Vec<DispatchStep>>,
    dispatches: u64,
}

impl std::fmt::Debug for BagRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagRecorder")
            .field("path", &self.path)
            .field("messages", &self.writer.message_count())
            .finish()
    }
}

impl BagRecorder {
    /// Creates the bag at `path` for a run of `scenario` and writes the run info.
    pub fn create(
        path: impl AsRef<Path>,
        scenario: &Scenario,
        opts: BagRecordOptions,
    ) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let writer = BagWriter::create(&path)?;
        let n = scenario.robots.len();
        let m = scenario.targets.len();
        let mut rec = Self {
            writer,
            path,
            robot_names: scenario.robots.iter().map(|r| r.name.clone()).collect(),
            target_names: scenario.targets.iter().map(|t| t.name.clone()).collect(),
            scene_to_mocap: scenario.mocap_to_scene.inverse(),
            robots: scenario.robots.iter().map(|r| r.initial).collect(),
            robot_fresh: vec![true; n],
            targets: scenario.targets.iter().map(|t| t.motion.start()).collect(),
            robot_pose: vec![None; n],
            target_pose: vec![None; m],
            goal: vec![None; n],
            dispatch: vec![None; n],
            seq: HashMap::new(),
            groups: HashMap::new(),
            plan_id: 0,
            last: vec![None; n],
            steps: vec![Vec::new(); n],
            dispatches: 0,
            opts,
        };
        let mut info = serde_json::Map::new();
        info.insert("format".into(), RUN_INFO_FORMAT.into());
        info.insert("scene".into(), scenario.name.clone().into());
        info.insert("epoch_ns".into(), rec.opts.epoch.as_nanos().into());
        info.insert("frame_id".into(), rec.opts.frame_id.clone().into());
        info.insert("robots".into(), rec.robot_names.clone().into());
        info.insert("targets".into(), rec.target_names.clone().into());
        for (k, v) in &rec.opts.metadata {
            info.insert(k.clone(), v.clone());
        }
        let conn = rec
            .writer
            .add_connection_for::<StringMsg>(RUN_INFO_TOPIC, true)?;
        let msg = StringMsg {
            data: serde_json::Value::Object(info).to_string(),
        };
        rec.writer.write_message(conn, rec.opts.epoch, &msg)?;
        Ok(rec)
    }

    /// The bag being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every robot's distinct steps so far, in scene robot order.
    pub fn dispatch_steps(&self) -> &[Vec<DispatchStep>] {
        &self.steps
    }

    /// The ROS time of mission time `t`.
    pub fn stamp(&self, t: f64) -> RosTime {
        let ns = (t.max(0.0) * 1e9).round() as u64;
        RosTime::from_nanos(self.opts.epoch.as_nanos().saturating_add(ns))
    }

    fn header(&mut self, conn: ConnectionId, stamp: RosTime) -> Header {
        let seq = self.seq.entry(conn.0).or_insert(0);
        let h = Header {
            seq: *seq,
            stamp,
            frame_id: self.opts.frame_id.clone(),
        };
        *seq = seq.wrapping_add(1);
        h
    }

    fn mocap(&self, p: Point2<f64>) -> Point {
        let q = self.scene_to_mocap * Point3::new(p.x, p.y, 0.0);
        Point {
            x: q.x,
            y: q.y,
            z: q.z,
        }
    }

    fn conn<T: RosMessage>(
        writer: &mut BagWriter,
        slot: &mut Option<ConnectionId>,
        topic: String,
        latching: bool,
    ) -> Result<ConnectionId, BagError> {
        match slot {
            Some(c) => Ok(*c),
            None => {
                let c = writer.add_connection_for::<T>(&topic, latching)?;
                *slot = Some(c);
                Ok(c)
            }
        }
    }

    fn pose(&mut self, conn: ConnectionId, stamp: RosTime, p: Point2<f64>) -> Result<(), BagError> {
        let msg = PoseStamped {
            header: self.header(conn, stamp),
            pose: Pose {
                position: self.mocap(p),
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
        };
        self.writer.write_message(conn, stamp, &msg)
    }

    /// Writes the poses of every body observed at mission time `t`.
    pub fn observation(&mut self, t: f64, obs: &Observation) -> Result<(), BagError> {
        let stamp = self.stamp(t);
        for n in 0..self.robot_names.len() {
            let p = obs.robots.get(n).copied().flatten();
            self.robot_fresh[n] = p.is_some();
            let Some(p) = p else { continue };
            self.robots[n] = p;
            let topic = topic_for(&self.opts.topics.pose, &self.robot_names[n]);
            let c =
                Self::conn::<PoseStamped>(&mut self.writer, &mut self.robot_pose[n], topic, false)?;
            self.pose(c, stamp, p)?;
        }
        for m in 0..self.target_names.len() {
            let Some(p) = obs.targets.get(m).copied().flatten() else {
                continue;
            };
            self.targets[m] = p;
            let topic = topic_for(&self.opts.topics.pose, &self.target_names[m]);
            let c = Self::conn::<PoseStamped>(
                &mut self.writer,
                &mut self.target_pose[m],
                topic,
                false,
            )?;
            self.pose(c, stamp, p)?;
        }
        Ok(())
    }

    /// The [`Dispatch`] robot `n` gets for `command` (a robot without a fresh pose is held).
    fn dispatch_msg(&self, n: usize, command: &Command) -> Dispatch {
        let here = self.robots[n];
        let (kind, target, action, subtask) = if !self.robot_fresh[n] {
            (Dispatch::HOLD, None, String::new(), None)
        } else {
            match command {
                Command::Idle => (Dispatch::IDLE, None, String::new(), None),
                Command::GoTo { target, subtask } => (
                    Dispatch::GO_TO,
                    Some(*target),
                    String::new(),
                    Some(*subtask),
                ),
                Command::Wait { target, subtask } => (
                    Dispatch::WAIT_FOR_GROUP,
                    Some(*target),
                    String::new(),
                    Some(*subtask),
                ),
                Command::Perform {
                    target,
                    subtask,
                    action,
                } => (
                    Dispatch::PERFORM,
                    Some(*target),
                    action.clone(),
                    Some(*subtask),
                ),
            }
        };
        let goal = target.map_or(here, |m| self.targets.get(m).copied().unwrap_or(here));
        let group = subtask
            .map(|s| {
                self.groups
                    .get(&s)
                    .map(|g| g.iter().map(|&r| self.robot_names[r].clone()).collect())
                    .unwrap_or_else(|| vec![self.robot_names[n].clone()])
            })
            .unwrap_or_default();
        Dispatch {
            header: Header::default(),
            robot: self.robot_names[n].clone(),
            plan_id: self.plan_id,
            kind,
            target: target
                .and_then(|m| self.target_names.get(m).cloned())
                .unwrap_or_default(),
            action,
            goal: self.mocap(goal),
            group,
            subtask_id: subtask.map_or(0, |s| s as u32),
        }
    }

    /// Writes the goals of robots with a target, and the dispatches that changed.
    pub fn dispatch(&mut self, t: f64, commands: &[Command]) -> Result<(), BagError> {
        let stamp = self.stamp(t);
        for (n, command) in commands.iter().enumerate().take(self.robot_names.len()) {
            let mut msg = self.dispatch_msg(n, command);
            let step = step_of(&msg);
            if let Some(m) = command.target().filter(|_| self.robot_fresh[n]) {
                let topic = topic_for(&self.opts.topics.goal, &self.robot_names[n]);
                let c =
                    Self::conn::<PoseStamped>(&mut self.writer, &mut self.goal[n], topic, false)?;
                let goal = self.targets.get(m).copied().unwrap_or(self.robots[n]);
                self.pose(c, stamp, goal)?;
            }
            let changed = self.last[n].as_ref() != Some(&(step.clone(), self.plan_id));
            if !changed {
                continue;
            }
            if self.steps[n].last() != Some(&step) {
                self.steps[n].push(step.clone());
            }
            self.last[n] = Some((step, self.plan_id));
            let topic = topic_for(&self.opts.topics.dispatch, &self.robot_names[n]);
            let c = Self::conn::<Dispatch>(&mut self.writer, &mut self.dispatch[n], topic, false)?;
            msg.header = self.header(c, stamp);
            self.writer.write_message(c, stamp, &msg)?;
            self.dispatches += 1;
        }
        Ok(())
    }

    /// Hears a loop event: adopted replans bump the plan id and set the groups.
    pub fn event(&mut self, event: &RunEvent<'_>) {
        match event {
            RunEvent::Replanned { event, plan } => {
                if event.adopted {
                    self.plan_id = self.plan_id.wrapping_add(1);
                }
                for (subtask, robots) in plan.iter() {
                    self.groups
                        .insert(*subtask, robots.iter().map(|(r, _)| *r).collect());
                }
            }
            RunEvent::Started {
                subtask, robots, ..
            } => {
                self.groups.insert(*subtask, robots.to_vec());
            }
            _ => {}
        }
    }

    /// Writes the index and closes the bag.
    pub fn finish(self) -> Result<BagStats, BagError> {
        let stats = BagStats {
            path: self.path.display().to_string(),
            messages: self.writer.message_count(),
            dispatches: self.dispatches,
            topics: self.writer.connections().len(),
        };
        self.writer.finish()?;
        Ok(stats)
    }
}

/// A [`Link`] decorator that also writes the run into a ROS 1 bag (see the module docs); with
/// no recorder ([`BagRecordingLink::passthrough`]) it only forwards.
///
/// A write failure ends the run: `dispatch` or `observe` returns it as a [`LinkError`].
pub struct BagRecordingLink<L: Link> {
    inner: L,
    recorder: Option<BagRecorder>,
}

impl<L: Link> BagRecordingLink<L> {
    /// Records the run through `inner` with `recorder`.
    pub fn new(inner: L, recorder: BagRecorder) -> Self {
        Self {
            inner,
            recorder: Some(recorder),
        }
    }

    /// `inner` with a recorder when one is given, else a plain pass-through.
    pub fn maybe(inner: L, recorder: Option<BagRecorder>) -> Self {
        Self { inner, recorder }
    }

    /// Forwards to `inner` and records nothing.
    pub fn passthrough(inner: L) -> Self {
        Self {
            inner,
            recorder: None,
        }
    }

    /// The wrapped link.
    pub fn inner(&self) -> &L {
        &self.inner
    }

    /// The wrapped link, mutably.
    pub fn inner_mut(&mut self) -> &mut L {
        &mut self.inner
    }

    /// The recorder, if recording.
    pub fn recorder(&self) -> Option<&BagRecorder> {
        self.recorder.as_ref()
    }

    /// Closes the bag (when recording) and hands back the inner link.
    pub fn finish(self) -> Result<(L, Option<BagStats>), BagError> {
        let stats = self.recorder.map(BagRecorder::finish).transpose()?;
        Ok((self.inner, stats))
    }
}

fn link_err(e: BagError) -> LinkError {
    LinkError::Recording {
        file: "bag recording",
        source: Box::new(e),
    }
}

impl<L: Link> Link for BagRecordingLink<L> {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        if let Some(r) = &mut self.recorder {
            r.dispatch(time, commands).map_err(link_err)?;
        }
        self.inner.dispatch(time, commands)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        let obs = self.inner.observe(time)?;
        if let Some(r) = &mut self.recorder {
            r.observation(time, &obs).map_err(link_err)?;
        }
        Ok(obs)
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        if let Some(r) = &mut self.recorder {
            r.event(event);
        }
        self.inner.report(event);
    }
}
