//! Replaying a bag's mocap poses into the online loop: [`BagLink`] is a [`Link`] that steps
//! through the bag on its stamps, and [`TopicMap`] says which topic carries which robot or
//! target.
//!
//! # Topic map
//!
//! Bodies and their topics come from a [`crate::mapping::TopicMap`], the map file of the live
//! node (`umbrella bridge ros1 --map`), so one file serves both; without one every robot and
//! moving target is on its vrpn_client_ros topic `/vrpn_client_node/<name>/pose`. Topics may
//! carry `geometry_msgs/PoseStamped` or `nav_msgs/Odometry` (whatever the bag's connection
//! says); positions are in the mocap frame and go through the scene's `mocap_to_scene`.
//!
//! # Clock
//!
//! Mission time is the pose stamp (`header.stamp`, or the record time when the publisher left it
//! zero) minus the origin: the run info's `epoch_ns` for bags written by
//! [`BagRecorder`](super::BagRecorder), else the earliest mapped pose. The step at time t takes
//! every pose stamped at or before t; each body's position is brought to t with its velocity
//! estimated from its last two poses (as the LCM link does), and a body without a pose for
//! `stale_after` seconds is stale (robots are then held, targets unobserved). A static target
//! with no topic in the bag is observed at its scene position. The scene's scripted observation
//! events fire at their times, as in the simulated world.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Point3};
use planner::online::{Command, Link, LinkError, Observation};
use planner::scene::Scenario;
use planner::tracking::BodyTrack;

use super::recording::{DispatchStep, RUN_INFO_TOPIC, StringMsg, step_of};
use super::{BagError, BagReader};
use crate::mapping::{Role, TopicMap};
use crate::msgs::geometry_msgs::PoseStamped;
use crate::msgs::nav_msgs::Odometry;
use crate::msgs::umbrella_msgs::Dispatch;
use crate::wire::{RosMessage, RosTime};

/// Errors of bag replay and data-set import.
#[derive(Debug, thiserror::Error)]
pub enum BagRunError {
    /// Reading the bag failed.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// The bag cannot be used for what was asked.
    #[error("{path}: {reason}")]
    Unusable {
        /// The bag.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Run metadata found in a bag written by [`BagRecorder`](super::BagRecorder).
pub fn read_run_info(path: &Path) -> Result<Option<serde_json::Value>, BagRunError> {
    let reader = BagReader::open(path)?;
    if !reader.topics().contains(&RUN_INFO_TOPIC) {
        return Ok(None);
    }
    for msg in reader.messages() {
        let msg = msg?;
        if msg.topic() != RUN_INFO_TOPIC || !msg.is::<StringMsg>() {
            continue;
        }
        let s: StringMsg = msg.decode()?;
        let v: serde_json::Value =
            serde_json::from_str(&s.data).map_err(|e| BagRunError::Unusable {
                path: path.to_path_buf(),
                reason: format!("{RUN_INFO_TOPIC} is not JSON: {e}"),
            })?;
        return Ok(Some(v));
    }
    Ok(None)
}

/// The `umbrella_msgs/Dispatch` messages of a bag (any topic), in record-time order, as each
/// robot's distinct steps; and the number of messages.
pub fn read_dispatch_steps(
    path: &Path,
) -> Result<(BTreeMap<String, Vec<DispatchStep>>, usize), BagRunError> {
    let reader = BagReader::open(path)?;
    let mut steps: BTreeMap<String, Vec<DispatchStep>> = BTreeMap::new();
    let mut count = 0;
    if !reader.connections().any(|c| c.msg_type == Dispatch::TYPE) {
        return Ok((steps, 0));
    }
    for msg in reader.read_all_sorted()? {
        if msg.msg_type() != Dispatch::TYPE {
            continue;
        }
        let d: Dispatch = msg.decode()?;
        count += 1;
        let s = step_of(&d);
        let v = steps.entry(d.robot.clone()).or_default();
        if v.last() != Some(&s) {
            v.push(s);
        }
    }
    Ok((steps, count))
}

/// How a replay's dispatches compare with a bag's, per robot.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct BagReplayCheck {
    /// Per robot: (name, steps in the bag, steps in the replay, identical).
    pub robots: Vec<(String, usize, usize, bool)>,
    /// Dispatch messages in the bag.
    pub recorded_dispatches: usize,
}

impl BagReplayCheck {
    /// Compares `replayed` (scene robot order) with the bag's steps per robot.
    pub fn new(
        robot_names: &[String],
        recorded: &BTreeMap<String, Vec<DispatchStep>>,
        recorded_dispatches: usize,
        replayed: &[Vec<DispatchStep>],
    ) -> Self {
        let empty = Vec::new();
        let robots = robot_names
            .iter()
            .enumerate()
            .map(|(n, name)| {
                let a = recorded.get(name).unwrap_or(&empty);
                let b = replayed.get(n).unwrap_or(&empty);
                (name.clone(), a.len(), b.len(), a == b)
            })
            .collect();
        Self {
            robots,
            recorded_dispatches,
        }
    }

    /// Whether the bag held dispatches and every robot's steps are the same in the replay.
    pub fn identical(&self) -> bool {
        self.recorded_dispatches > 0 && self.robots.iter().all(|r| r.3)
    }
}

/// Options of a [`BagLink`].
#[derive(Debug, Clone)]
pub struct BagLinkConfig {
    /// Seconds without a pose before a body is stale.
    pub stale_after: f64,
    /// Scheduled robot failures `(robot, mission time)`, as `umbrella run --fail` gives them.
    pub failures: Vec<(usize, f64)>,
    /// Mission time 0 in ns since the Unix epoch (default: the run info's `epoch_ns`, else the
    /// earliest mapped pose).
    pub origin_ns: Option<u64>,
}

impl Default for BagLinkConfig {
    fn default() -> Self {
        Self {
            stale_after: 1.0,
            failures: Vec::new(),
            origin_ns: None,
        }
    }
}

/// A [`Link`] replaying a bag's mocap poses (see the module docs).
pub struct BagLink {
    scenario: Scenario,
    /// (mission time ns, body index (robots then targets), mocap position), by time.
    samples: Vec<(i128, usize, Point3<f64>)>,
    next: usize,
    bodies: Vec<BodyTrack>,
    /// Whether body has a topic in the bag.
    tracked: Vec<bool>,
    origin_ns: u64,
    duration: f64,
    now: f64,
    cfg: BagLinkConfig,
    failed: Vec<bool>,
    notes: Vec<String>,
    commands: Vec<Vec<Command>>,
}

impl std::fmt::Debug for BagLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagLink")
            .field("samples", &self.samples.len())
            .field("origin_ns", &self.origin_ns)
            .field("duration", &self.duration)
            .finish()
    }
}

impl BagLink {
    /// Reads the poses of the mapped topics of the bag at `path`.
    ///
    /// A mapped topic missing from the bag is a note ([`BagLink::notes`]); a mapped topic of
    /// another type than PoseStamped/Odometry, or a bag with none of the mapped topics, is an
    /// error.
    pub fn open(
        path: &Path,
        scenario: &Scenario,
        map: &TopicMap,
        cfg: BagLinkConfig,
    ) -> Result<BagLink, BagRunError> {
        let reader = BagReader::open(path)?;
        let n_robots = scenario.robots.len();
        // body index: robots then targets; "" for bodies the map does not track
        let topics: Vec<String> = (0..n_robots)
            .map(Role::Robot)
            .chain((0..scenario.targets.len()).map(Role::Target))
            .map(|role| {
                map.of(role)
                    .map_or(String::new(), |b| map.bodies[b].topic.clone())
            })
            .collect();
        let mut tracked = vec![false; topics.len()];
        let mut notes = Vec::new();
        for (b, topic) in topics.iter().enumerate() {
            let what = if b < n_robots {
                format!("robot {}", scenario.robots[b].name)
            } else {
                format!("target {}", scenario.targets[b - n_robots].name)
            };
            if topic.is_empty() {
                if b < n_robots || !scenario.targets[b - n_robots].is_static() {
                    notes.push(format!("{what}: not in the topic map"));
                }
                continue;
            }
            let conns: Vec<_> = reader.connections().filter(|c| &c.topic == topic).collect();
            if conns.is_empty() {
                notes.push(format!("{what}: topic {topic} is not in the bag"));
                continue;
            }
            if let Some(c) = conns
                .iter()
                .find(|c| c.msg_type != PoseStamped::TYPE && c.msg_type != Odometry::TYPE)
            {
                return Err(BagError::NotAPoseTopic {
                    path: path.to_path_buf(),
                    topic: topic.to_string(),
                    msg_type: c.msg_type.clone(),
                }
                .into());
            }
            tracked[b] = true;
        }
        if !tracked.iter().any(|&t| t) {
            return Err(BagRunError::Unusable {
                path: path.to_path_buf(),
                reason: format!(
                    "none of the mapped pose topics is in the bag (looked for {}; the bag has: \
                     {}); pass a topic map with --map",
                    topics
                        .iter()
                        .filter(|t| !t.is_empty())
                        .map(|t| t.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                    reader.topics().join(", ")
                ),
            });
        }
        let mut raw: Vec<(u64, usize, Point3<f64>)> = Vec::new();
        for msg in reader.messages() {
            let msg = msg?;
            let Some(b) = topics
                .iter()
                .position(|t| t == msg.topic())
                .filter(|&b| tracked[b])
            else {
                continue;
            };
            let (stamp, p) = if msg.is::<PoseStamped>() {
                let m: PoseStamped = msg.decode()?;
                (m.header.stamp, m.pose.position)
            } else if msg.is::<Odometry>() {
                let m: Odometry = msg.decode()?;
                (m.header.stamp, m.pose.pose.position)
            } else {
                // same type name with another md5sum: decode reports the mismatch
                msg.decode::<PoseStamped>()?;
                continue;
            };
            let t: RosTime = if stamp.is_zero() { msg.time } else { stamp };
            raw.push((t.as_nanos(), b, Point3::new(p.x, p.y, p.z)));
        }
        if raw.is_empty() {
            return Err(BagRunError::Unusable {
                path: path.to_path_buf(),
                reason: "the mapped pose topics hold no messages".into(),
            });
        }
        let origin_ns = match cfg.origin_ns {
            Some(o) => o,
            None => match read_run_info(path)?
                .as_ref()
                .and_then(|v| v.get("epoch_ns"))
                .and_then(|v| v.as_u64())
            {
                Some(e) => e,
                None => raw.iter().map(|s| s.0).min().unwrap_or(0),
            },
        };
        let mut samples: Vec<(i128, usize, Point3<f64>)> = raw
            .into_iter()
            .map(|(t, b, p)| (t as i128 - origin_ns as i128, b, p))
            .collect();
        samples.sort_by_key(|s| s.0);
        let duration = samples.last().map_or(0.0, |s| s.0.max(0) as f64 * 1e-9);
        Ok(BagLink {
            scenario: scenario.clone(),
            samples,
            next: 0,
            bodies: vec![BodyTrack::new(); topics.len()],
            tracked,
            origin_ns,
            duration,
            now: 0.0,
            failed: vec![false; n_robots],
            cfg,
            notes,
            commands: Vec::new(),
        })
    }

    /// Notes about the mapping (topics not in the bag).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Mission time of the last pose, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Mission time 0, ns since the Unix epoch.
    pub fn origin_ns(&self) -> u64 {
        self.origin_ns
    }

    /// Pose messages read from the mapped topics.
    pub fn sample_count(&self) -> usize {
        self.samples.len()
    }

    /// Every command list the loop dispatched, one per step.
    pub fn commands(&self) -> &[Vec<Command>] {
        &self.commands
    }

    /// Non-finite and out-of-order samples are dropped; a jump restarts the velocity.
    fn update(&mut self, b: usize, t: f64, mocap: Point3<f64>) {
        // Body index: robots, then targets.
        let n_robots = self.scenario.robots.len();
        let role = if b < n_robots {
            Role::Robot(b)
        } else {
            Role::Target(b - n_robots)
        };
        self.bodies[b].update_limited(
            t,
            mocap,
            &self.scenario.mocap_to_scene,
            self.cfg.stale_after,
            planner::tracking::MotionLimit::for_role(&self.scenario, role),
        );
    }

    /// Body `b`'s position at the current step, if it is fresh.
    fn position(&self, b: usize) -> Option<Point2<f64>> {
        let q = self.bodies[b].fresh_position_at(self.now, self.cfg.stale_after)?;
        Some(Point2::new(q.x, q.y))
    }
}

impl Link for BagLink {
    fn dispatch(&mut self, _time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.commands.push(commands.to_vec());
        Ok(())
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.now = time;
        // every pose stamped at or before t (1 µs of slack for float step times)
        let limit = (time * 1e9).round() as i128 + 1_000;
        while let Some(&(t, b, p)) = self.samples.get(self.next) {
            if t > limit {
                break;
            }
            self.next += 1;
            self.update(b, t as f64 * 1e-9, p);
        }
        let n_robots = self.scenario.robots.len();
        let mut failures = Vec::new();
        for &(n, at) in &self.cfg.failures {
            if n < n_robots && !self.failed[n] && at <= time {
                self.failed[n] = true;
                failures.push(n);
            }
        }
        let robots = (0..n_robots)
            .map(|n| {
                if self.failed[n] {
                    None
                } else {
                    self.position(n)
                }
            })
            .collect();
        let targets = (0..self.scenario.targets.len())
            .map(|m| {
                let b = n_robots + m;
                let t = &self.scenario.targets[m];
                if !self.tracked[b] && t.is_static() {
                    Some(t.motion.start())
                } else {
                    self.position(b)
                }
            })
            .collect();
        let dt = self.scenario.params.dt;
        let events = self
            .scenario
            .events
            .iter()
            .filter(|e| (e.at - time).abs() < 0.5 * dt)
            .flat_map(|e| e.observe.iter().cloned())
            .collect();
        Ok(Observation {
            robots,
            targets,
            events,
            failures,
            submissions: Vec::new(),
            cancellations: Vec::new(),
        })
    }
}
