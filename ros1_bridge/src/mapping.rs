//! Which ROS topic is which robot or target, and where each robot's goals go.
//!
//! A map file (TOML):
//!
//! ```toml
//! convention = "vrpn"       # or "optitrack"; names the default topic of a body
//!
//! [[body]]
//! name = "uav1"            # mocap body name: /vrpn_client_node/uav1/pose
//! robot = "Ut1"
//!
//! [[body]]
//! topic = "/ugv_a1/odom"   # an explicit topic
//! type = "odometry"        # "pose" (geometry_msgs/PoseStamped, default) or "odometry"
//! target = "a1"
//!
//! [[robot]]
//! name = "Ui1"
//! goal_topic = "/uav3/mavros/setpoint_position/local"
//! stream = true            # re-send the goal continuously (MAVROS setpoints need > 2 Hz)
//! ```
//!
//! Conventions: `vrpn` (vrpn_client_ros) is `/vrpn_client_node/<name>/pose`; `optitrack`
//! (mocap_optitrack's usual configuration) is `/<name>/pose`, or `/<name>/odom` with
//! `type = "odometry"`. A body without `name` or `topic` is named after its robot or target.
//! Without a map file (or `[[body]]` entries), every robot and every moving target is a body
//! named after itself, under the `vrpn` convention (or the file's). Each robot's goal goes to `/<robot>/move_base_simple/goal` and its
//! dispatch to `/<robot>/umbrella/dispatch` unless a `[[robot]]` entry says otherwise.

use planner::scene::Scenario;
pub use planner::tracking::Role;
use planner::tracking::{default_roles, resolve_role};
use serde::Deserialize;

/// The message type of a pose topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseType {
    /// `geometry_msgs/PoseStamped`.
    Pose,
    /// `nav_msgs/Odometry`.
    Odometry,
}

/// Topic-naming convention of mocap drivers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Convention {
    /// vrpn_client_ros: `/vrpn_client_node/<name>/pose`.
    #[default]
    Vrpn,
    /// mocap_optitrack: `/<name>/pose`, `/<name>/odom`.
    Optitrack,
}

/// A topic convention that is neither `vrpn` nor `optitrack`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("convention `{0}`: expected `vrpn` or `optitrack`")]
pub struct UnknownConvention(pub String);

impl std::str::FromStr for Convention {
    type Err = UnknownConvention;
    fn from_str(s: &str) -> Result<Self, UnknownConvention> {
        match s {
            "vrpn" => Ok(Convention::Vrpn),
            "optitrack" | "mocap_optitrack" => Ok(Convention::Optitrack),
            _ => Err(UnknownConvention(s.to_string())),
        }
    }
}

impl Convention {
    /// The topic of body `name`.
    pub fn topic(self, name: &str, ty: PoseType) -> String {
        match (self, ty) {
            (Convention::Vrpn, _) => format!("/vrpn_client_node/{name}/pose"),
            (Convention::Optitrack, PoseType::Pose) => format!("/{name}/pose"),
            (Convention::Optitrack, PoseType::Odometry) => format!("/{name}/odom"),
        }
    }
}

/// One tracked body.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// Resolved topic.
    pub topic: String,
    /// Its message type.
    pub pose_type: PoseType,
    /// The robot or target.
    pub role: Role,
    /// Scene name of the robot or target.
    pub label: String,
}

/// How a robot's goals reach its stack.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum GoalOutput {
    /// `geometry_msgs/PoseStamped` on the goal topic (`move_base_simple/goal`): nothing
    /// comes back.
    #[default]
    Pose,
    /// The `move_base` action under this namespace (`<ns>/goal`, `<ns>/cancel`, `<ns>/result`):
    /// a goal the server aborts or rejects fails the robot, and the loop replans.
    MoveBase(String),
    /// A MAVROS setpoint stream (`PoseStamped` on the goal topic, by default
    /// `/<robot>/mavros/setpoint_position/local`, re-sent at `stream_hz`).
    Mavros,
}

/// Where one robot's outputs go.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotTopics {
    /// `geometry_msgs/PoseStamped` goals (outputs `pose` and `mavros`).
    pub goal_topic: String,
    /// `umbrella_msgs/Dispatch`.
    pub dispatch_topic: String,
    /// Re-send the goal continuously.
    pub stream: bool,
    /// How goals reach the robot.
    pub output: GoalOutput,
}

/// The topic map.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicMap {
    /// Bodies, in file order.
    pub bodies: Vec<Body>,
    /// One per scene robot.
    pub robots: Vec<RobotTopics>,
}

/// A bad map file, naming the file, the entry and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("map file {origin}{}: {message}", entry.as_ref().map(|e| format!(", {e}")).unwrap_or_default())]
pub struct MapError {
    /// The file.
    pub origin: String,
    /// The entry (`body #2`).
    pub entry: Option<String>,
    /// What is wrong.
    pub message: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMap {
    convention: Option<String>,
    #[serde(default)]
    body: Vec<RawBody>,
    #[serde(default)]
    robot: Vec<RawRobot>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBody {
    name: Option<String>,
    topic: Option<String>,
    #[serde(rename = "type")]
    ty: Option<String>,
    robot: Option<String>,
    target: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: String,
    goal_topic: Option<String>,
    dispatch_topic: Option<String>,
    #[serde(default)]
    stream: bool,
    /// `pose` (default), `move_base` or `mavros`.
    output: Option<String>,
    /// `move_base`: the action's namespace (default `/<robot>/move_base`).
    action: Option<String>,
}

fn valid_topic(t: &str) -> bool {
    crate::node::resolve_name("/umbrella", t).is_ok() && !t.starts_with('~')
}

fn default_robots(scenario: &Scenario) -> Vec<RobotTopics> {
    scenario
        .robots
        .iter()
        .map(|r| RobotTopics {
            goal_topic: format!("/{}/move_base_simple/goal", r.name),
            dispatch_topic: format!("/{}/umbrella/dispatch", r.name),
            stream: false,
            output: GoalOutput::Pose,
        })
        .collect()
}

impl TopicMap {
    /// Every robot and moving target, named after itself, under `convention`.
    pub fn default_for(scenario: &Scenario, convention: Convention) -> TopicMap {
        let bodies = default_roles(scenario)
            .into_iter()
            .map(|(role, label)| Body {
                topic: convention.topic(&label, PoseType::Pose),
                pose_type: PoseType::Pose,
                role,
                label,
            })
            .collect();
        TopicMap {
            bodies,
            robots: default_robots(scenario),
        }
    }

    /// Parses map text; `origin` names it in errors; `convention` applies unless the file
    /// names one.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        scenario: &Scenario,
        convention: Convention,
    ) -> Result<TopicMap, MapError> {
        let err = |entry: Option<String>, message: String| MapError {
            origin: origin.to_string(),
            entry,
            message,
        };
        let raw: RawMap =
            toml::from_str(text).map_err(|e| err(None, e.to_string().trim().replace('\n', " ")))?;
        let convention = match &raw.convention {
            Some(c) => c
                .parse::<Convention>()
                .map_err(|e| err(None, e.to_string()))?,
            None => convention,
        };
        let mut bodies: Vec<Body> = Vec::new();
        for (i, b) in raw.body.into_iter().enumerate() {
            let entry = Some(format!("body #{}", i + 1));
            let e = |m: String| err(entry.clone(), m);
            let (role, label) =
                resolve_role(scenario, b.robot.as_deref(), b.target.as_deref()).map_err(e)?;
            let pose_type = match b.ty.as_deref() {
                None | Some("pose") | Some("geometry_msgs/PoseStamped") => PoseType::Pose,
                Some("odometry") | Some("odom") | Some("nav_msgs/Odometry") => PoseType::Odometry,
                Some(other) => {
                    return Err(e(format!(
                        "type `{other}`: expected `pose` (geometry_msgs/PoseStamped) or \
                         `odometry` (nav_msgs/Odometry)"
                    )));
                }
            };
            let topic = match (&b.topic, &b.name) {
                (Some(t), _) => t.clone(),
                (None, Some(n)) => convention.topic(n, pose_type),
                (None, None) => convention.topic(&label, pose_type),
            };
            if !valid_topic(&topic) {
                return Err(e(format!("`{topic}` is not a valid global topic name")));
            }
            let topic =
                crate::node::resolve_name("/umbrella", &topic).map_err(|x| e(x.to_string()))?;
            if let Some(prev) = bodies.iter().find(|p| p.role == role) {
                return Err(e(format!("`{label}` is already mapped to {}", prev.topic)));
            }
            if bodies.iter().any(|p| p.topic == topic) {
                return Err(e(format!("topic {topic} is used twice")));
            }
            bodies.push(Body {
                topic,
                pose_type,
                role,
                label,
            });
        }
        if bodies.is_empty() {
            // A file that only configures robots keeps the default bodies.
            bodies = TopicMap::default_for(scenario, convention).bodies;
        }
        let mut robots = default_robots(scenario);
        for (i, r) in raw.robot.into_iter().enumerate() {
            let entry = Some(format!("robot #{}", i + 1));
            let e = |m: String| err(entry.clone(), m);
            let n = scenario.robot_index(&r.name).ok_or_else(|| {
                e(format!(
                    "scene `{}` has no robot `{}`",
                    scenario.name, r.name
                ))
            })?;
            for t in [&r.goal_topic, &r.dispatch_topic, &r.action]
                .into_iter()
                .flatten()
            {
                if !valid_topic(t) {
                    return Err(e(format!("`{t}` is not a valid global topic name")));
                }
            }
            let resolve = |t: &str| crate::node::resolve_name("/umbrella", t).unwrap_or_default();
            if let Some(t) = &r.goal_topic {
                robots[n].goal_topic = resolve(t);
            }
            if let Some(t) = &r.dispatch_topic {
                robots[n].dispatch_topic = resolve(t);
            }
            robots[n].stream = r.stream;
            match r.output.as_deref() {
                None | Some("pose") => {
                    if r.action.is_some() {
                        return Err(e("`action` needs output = \"move_base\"".into()));
                    }
                }
                Some("move_base") => {
                    let ns = r
                        .action
                        .as_deref()
                        .map_or_else(|| format!("/{}/move_base", r.name), resolve);
                    robots[n].output = GoalOutput::MoveBase(ns);
                }
                Some("mavros") => {
                    if r.goal_topic.is_none() {
                        robots[n].goal_topic =
                            format!("/{}/mavros/setpoint_position/local", r.name);
                    }
                    // PX4 and ArduPilot leave offboard/guided mode without a steady stream.
                    robots[n].stream = true;
                    robots[n].output = GoalOutput::Mavros;
                }
                Some(other) => {
                    return Err(e(format!(
                        "output `{other}`: expected `pose`, `move_base` or `mavros`"
                    )));
                }
            }
        }
        Ok(TopicMap { bodies, robots })
    }

    /// The body on `topic`.
    pub fn by_topic(&self, topic: &str) -> Option<usize> {
        self.bodies.iter().position(|b| b.topic == topic)
    }

    /// The body standing for `role`.
    pub fn of(&self, role: Role) -> Option<usize> {
        self.bodies.iter().position(|b| b.role == role)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab() -> Scenario {
        Scenario::load("lab").unwrap()
    }

    #[test]
    fn outputs_are_chosen_per_robot_and_bad_ones_named() {
        let s = lab();
        let text = "[[robot]]\nname = \"Ut2\"\noutput = \"move_base\"\naction = \"/base2\"\n\
                    [[robot]]\nname = \"Ui2\"\noutput = \"mavros\"\n";
        let m = TopicMap::from_toml_str(text, "m.toml", &s, Convention::Vrpn).unwrap();
        assert_eq!(m.robots[0].output, GoalOutput::Pose, "the default");
        assert_eq!(m.robots[1].output, GoalOutput::MoveBase("/base2".into()));
        assert_eq!(m.robots[3].output, GoalOutput::Mavros);
        assert_eq!(
            m.robots[3].goal_topic,
            "/Ui2/mavros/setpoint_position/local"
        );
        let bad = "[[robot]]\nname = \"Ut1\"\noutput = \"px4\"\n";
        let e = TopicMap::from_toml_str(bad, "m.toml", &s, Convention::Vrpn).unwrap_err();
        assert!(
            e.to_string().contains("robot #1") && e.to_string().contains("`px4`"),
            "{e}"
        );
        let bad = "[[robot]]\nname = \"Ut1\"\naction = \"/b\"\n";
        let e = TopicMap::from_toml_str(bad, "m.toml", &s, Convention::Vrpn).unwrap_err();
        assert!(e.to_string().contains("move_base"), "{e}");
    }

    #[test]
    fn default_and_file_maps() {
        let s = lab();
        let m = TopicMap::default_for(&s, Convention::Vrpn);
        assert_eq!(m.bodies.len(), 6);
        assert_eq!(m.bodies[0].topic, "/vrpn_client_node/Ut1/pose");
        assert_eq!(m.robots[2].goal_topic, "/Ui1/move_base_simple/goal");
        let m = TopicMap::from_toml_str(
            "convention = \"optitrack\"\n[[body]]\nname = \"uav1\"\nrobot = \"Ut1\"\n\
             [[body]]\ntopic = \"/ugv/odom\"\ntype = \"odometry\"\ntarget = \"a1\"\n\
             [[body]]\nname = \"ugv2\"\ntype = \"odometry\"\ntarget = \"a2\"\n\
             [[robot]]\nname = \"Ui1\"\ngoal_topic = \"/uav3/mavros/setpoint_position/local\"\nstream = true\n",
            "m.toml",
            &s,
            Convention::Vrpn,
        )
        .unwrap();
        assert_eq!(m.bodies[0].topic, "/uav1/pose");
        assert_eq!(m.bodies[1].pose_type, PoseType::Odometry);
        assert_eq!(m.bodies[2].topic, "/ugv2/odom");
        assert_eq!(m.by_topic("/ugv/odom"), Some(1));
        assert!(m.robots[2].stream);
        assert_eq!(
            m.robots[2].goal_topic,
            "/uav3/mavros/setpoint_position/local"
        );
        let m = TopicMap::from_toml_str(
            "convention = \"optitrack\"\n[[robot]]\nname = \"Ut1\"\nstream = true\n",
            "m.toml",
            &s,
            Convention::Vrpn,
        )
        .unwrap();
        assert_eq!(m.bodies.len(), 6, "robots only: default bodies");
        assert_eq!(m.bodies[4].topic, "/a1/pose");
    }

    #[test]
    fn bad_maps_name_the_entry() {
        let s = lab();
        for (text, want) in [
            (
                "[[body]]\nrobot = \"X\"\n",
                "body #1: scene `lab` has no robot `X`",
            ),
            (
                "[[body]]\nrobot = \"Ut1\"\ntarget = \"a1\"\n",
                "exactly one of",
            ),
            (
                "[[body]]\nrobot = \"Ut1\"\n[[body]]\nname = \"x\"\nrobot = \"Ut1\"\n",
                "body #2: `Ut1` is already mapped",
            ),
            (
                "[[body]]\nname = \"a\"\nrobot = \"Ut1\"\n[[body]]\nname = \"a\"\nrobot = \"Ut2\"\n",
                "used twice",
            ),
            (
                "[[body]]\ntopic = \"no spaces allowed\"\nrobot = \"Ut1\"\n",
                "not a valid",
            ),
            (
                "[[body]]\ntype = \"twist\"\nrobot = \"Ut1\"\n",
                "type `twist`",
            ),
            ("convention = \"qualisys\"\n", "convention `qualisys`"),
            (
                "[[robot]]\nname = \"R2\"\n",
                "robot #1: scene `lab` has no robot `R2`",
            ),
            ("[[bodies]]\n", "unknown field"),
        ] {
            let e = TopicMap::from_toml_str(text, "m.toml", &s, Convention::Vrpn)
                .unwrap_err()
                .to_string();
            assert!(e.contains(want) && e.contains("m.toml"), "{text:?}: {e}");
        }
    }
}
