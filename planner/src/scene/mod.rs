//! The scenario model of paper section II: workspace, obstacles, robots, targets, collaborations,
//! tasks and the planner parameters, plus the embedded scenes.
//!
//! A [`Scenario`] is always validated: every name it references resolves to an index, every
//! collaboration can be performed by some team of distinct robots, and every task formula is
//! syntactically co-safe over the scene's propositions `<collaboration>_<target>`.

mod builtin;
mod file;
mod generate;
mod task_formula;

pub use builtin::{BUILTIN_SCENES, builtin_names, builtin_source};
pub use file::{SceneError, SceneErrorKind, validate_params};
pub use generate::{GenerateError, GeneratedScene, GeneratorParams, generate};
pub use task_formula::{FormulaError, check_propositions, check_task_formula};

use nalgebra::{Isometry3, Point2};
use serde::Serialize;

/// A loaded and validated scenario.
#[derive(Debug, Clone, Serialize)]
pub struct Scenario {
    /// Short name, e.g. `scene-1`.
    pub name: String,
    /// One paragraph for people.
    pub description: String,
    /// Axis-aligned workspace bounds in metres.
    pub workspace: Workspace,
    /// Obstacles: ground robots and ground targets go around them, UAVs fly over.
    pub obstacles: Vec<Obstacle>,
    /// Robot types (capabilities).
    pub robot_types: Vec<RobotType>,
    /// The robots of the team.
    pub robots: Vec<Robot>,
    /// Targets: moving ones and static regions (zero velocity).
    pub targets: Vec<Target>,
    /// Collaborations `C_k`: a list of actions by distinct robots, with a duration.
    pub collaborations: Vec<Collaboration>,
    /// Tasks: the static ones (`release == 0`) and timed releases.
    pub tasks: Vec<TaskSpec>,
    /// Reactive rules `□(φ_obs → ◇φ_rep)`.
    pub rules: Vec<ReactiveRule>,
    /// Scheduled observations of the simulated world (what triggers the rules).
    pub events: Vec<ObservationEvent>,
    /// Transform from the motion-capture frame to the scene frame (bridges use it).
    #[serde(skip)]
    pub mocap_to_scene: Isometry3<f64>,
    /// Planner and simulation parameters.
    pub params: Params,
}

/// Axis-aligned rectangular workspace.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Workspace {
    /// Lower-left corner.
    pub min: Point2<f64>,
    /// Upper-right corner.
    pub max: Point2<f64>,
}

impl Workspace {
    /// Whether `p` lies inside the bounds (inclusive).
    pub fn contains(&self, p: &Point2<f64>) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }
}

/// A polygonal obstacle (a reservoir, a hill, a building block).
#[derive(Debug, Clone, Serialize)]
pub struct Obstacle {
    /// Name for plots and messages.
    pub name: String,
    /// Free-form kind, e.g. `reservoir` or `hill`.
    pub kind: String,
    /// Simple polygon, counter-clockwise or clockwise, not closed (last != first).
    pub polygon: Vec<Point2<f64>>,
}

/// How a robot moves: on the ground (around obstacles) or in the air (over them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mobility {
    /// Ground vehicle: goes around obstacles.
    Ground,
    /// Aerial vehicle: flies over obstacles.
    Air,
}

/// A robot type: speed, capabilities, mobility.
#[derive(Debug, Clone, Serialize)]
pub struct RobotType {
    /// Type name, e.g. `Gf`.
    pub name: String,
    /// Maximum speed in m/s.
    pub max_speed: f64,
    /// Ground or air.
    pub mobility: Mobility,
    /// Actions this type can execute (`A_n`).
    pub actions: Vec<String>,
}

/// One robot of the team.
#[derive(Debug, Clone, Serialize)]
pub struct Robot {
    /// Robot name, e.g. `Gf1`.
    pub name: String,
    /// Index into [`Scenario::robot_types`].
    pub robot_type: usize,
    /// Initial position in the scene frame.
    pub initial: Point2<f64>,
}

/// How a target moves in the simulated world and in its trajectory data sets.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "model", rename_all = "lowercase")]
pub enum Motion {
    /// A static region (zero velocity).
    Static {
        /// Where the region is.
        position: Point2<f64>,
    },
    /// Piecewise uniform linear motion through waypoints (Scene-1).
    Piecewise(Route),
    /// Smooth motion through waypoints (Scene-2): a Catmull–Rom curve at constant speed.
    Smooth(Route),
    /// A walk on a branching waypoint graph with stop-and-go: from the start node the target
    /// draws each next edge by its weight, may pause at the nodes it reaches, and stops at a
    /// terminal node (one without outgoing edges).
    Graph(RouteGraph),
    /// No model: the route is not known (a live lab), only where the target is expected first
    /// and how fast it may move. It is predicted by constant velocity with worst-case regions
    /// (the disc it can reach at its top speed), never trained on; the simulated world and its
    /// data sets hold it at `position`.
    Unknown {
        /// Where it is expected first.
        position: Point2<f64>,
        /// Its top speed, m/s.
        max_speed: f64,
    },
}

/// A nominal route: start region, waypoints, goal region, speed and noise.
#[derive(Debug, Clone, Serialize)]
pub struct Route {
    /// Nominal waypoints; the first is the start region's centre, the last the goal's.
    pub waypoints: Vec<Point2<f64>>,
    /// Nominal speed in m/s.
    pub speed: f64,
    /// Relative spread of the speed between trajectories (e.g. 0.1 = ±10 %).
    pub speed_spread: f64,
    /// Standard deviation (m) of the Gaussian noise added to each sampled waypoint.
    pub waypoint_noise: f64,
    /// Radius (m) of the start and goal regions.
    pub region_radius: f64,
}

/// A junction or end point of a [`RouteGraph`].
#[derive(Debug, Clone, Serialize)]
pub struct GraphNode {
    /// Node name (its index as text when the scene file gave none).
    pub name: String,
    /// Nominal position in the scene frame.
    pub position: Point2<f64>,
}

/// A directed edge of a [`RouteGraph`].
#[derive(Debug, Clone, Serialize)]
pub struct GraphEdge {
    /// Index of the node it leaves, into [`RouteGraph::nodes`].
    pub from: usize,
    /// Index of the node it reaches.
    pub to: usize,
    /// Positive weight: at a junction each outgoing edge is taken with probability
    /// weight / (sum of the junction's outgoing weights).
    pub weight: f64,
}

/// A branching waypoint graph with stop-and-go (see [`Motion::Graph`]).
///
/// A validated graph has at least one edge, positive finite weights, every node reachable from
/// `start`, and a terminal node (no outgoing edges) reachable from every node, so every walk
/// ends with probability one.
#[derive(Debug, Clone, Serialize)]
pub struct RouteGraph {
    /// Junction and end nodes.
    pub nodes: Vec<GraphNode>,
    /// Directed edges.
    pub edges: Vec<GraphEdge>,
    /// Index of the start node (the start region's centre).
    pub start: usize,
    /// Nominal speed in m/s while moving.
    pub speed: f64,
    /// Relative spread of the speed between trajectories (e.g. 0.1 = ±10 %).
    pub speed_spread: f64,
    /// Standard deviation (m) of the Gaussian noise added to each visited inner node.
    pub waypoint_noise: f64,
    /// Radius (m) of the start region and of the terminal nodes' goal regions.
    pub region_radius: f64,
    /// Probability of a pause at each node reached (terminal nodes excepted: the target stops
    /// there anyway).
    pub pause_probability: f64,
    /// Range `[min, max]` (s) a pause's duration is drawn from uniformly.
    pub pause_duration: [f64; 2],
}

impl RouteGraph {
    /// The edges leaving node `node`, in file order.
    pub fn outgoing(&self, node: usize) -> impl Iterator<Item = &GraphEdge> + '_ {
        self.edges.iter().filter(move |e| e.from == node)
    }

    /// Whether `node` has no outgoing edge (the target stops there).
    pub fn is_terminal(&self, node: usize) -> bool {
        self.outgoing(node).next().is_none()
    }

    /// The probability that a walk at `edge.from` continues along edge index `edge`.
    pub fn branch_probability(&self, edge: usize) -> f64 {
        let e = &self.edges[edge];
        let total: f64 = self.outgoing(e.from).map(|o| o.weight).sum();
        if total > 0.0 { e.weight / total } else { 0.0 }
    }
}

impl Motion {
    /// The nominal speed (0 for a static region).
    pub fn nominal_speed(&self) -> f64 {
        match self {
            Motion::Static { .. } => 0.0,
            Motion::Piecewise(r) | Motion::Smooth(r) => r.speed,
            Motion::Graph(g) => g.speed,
            Motion::Unknown { max_speed, .. } => *max_speed,
        }
    }

    /// The range of moving speeds the model draws from, `(speed·(1 − spread), speed·(1 +
    /// spread))` in m/s; `None` for a static region. (A graph walk also pauses: its speed is
    /// then 0, below the range.)
    pub fn speed_bounds(&self) -> Option<(f64, f64)> {
        let (speed, spread) = match self {
            Motion::Static { .. } => return None,
            Motion::Piecewise(r) | Motion::Smooth(r) => (r.speed, r.speed_spread),
            Motion::Graph(g) => (g.speed, g.speed_spread),
            Motion::Unknown { max_speed, .. } => return Some((0.0, *max_speed)),
        };
        Some((speed * (1.0 - spread), speed * (1.0 + spread)))
    }

    /// The nominal initial position.
    pub fn start(&self) -> Point2<f64> {
        match self {
            Motion::Static { position } | Motion::Unknown { position, .. } => *position,
            Motion::Piecewise(r) | Motion::Smooth(r) => r.waypoints[0],
            Motion::Graph(g) => g.nodes[g.start].position,
        }
    }

    /// Every nominal point of the model, mutably: the region's position, a route's waypoints
    /// or a graph's nodes (to move a target as a whole).
    pub fn nominal_points_mut(&mut self) -> Vec<&mut Point2<f64>> {
        match self {
            Motion::Static { position } | Motion::Unknown { position, .. } => vec![position],
            Motion::Piecewise(r) | Motion::Smooth(r) => r.waypoints.iter_mut().collect(),
            Motion::Graph(g) => g.nodes.iter_mut().map(|n| &mut n.position).collect(),
        }
    }
}

/// A target `m`: an animal, a suspect, a UGV, or a static region.
#[derive(Debug, Clone, Serialize)]
pub struct Target {
    /// Target name as used in propositions, e.g. `a` or `s1`.
    pub name: String,
    /// What it is, e.g. `antelope`.
    pub kind: String,
    /// Whether it moves on the ground (and so goes around obstacles).
    pub mobility: Mobility,
    /// Motion model.
    pub motion: Motion,
    /// Time (s) at which the target appears in the workspace.
    pub appears_at: f64,
}

impl Target {
    /// Whether this target is a static region.
    pub fn is_static(&self) -> bool {
        matches!(self.motion, Motion::Static { .. })
    }

    /// Whether the scene gives no motion model for this target ([`Motion::Unknown`]).
    pub fn has_unknown_motion(&self) -> bool {
        matches!(self.motion, Motion::Unknown { .. })
    }

    /// Whether this target moves by a motion model the scene gives (neither static nor
    /// unknown): the targets predictors are trained, evaluated and calibrated on.
    pub fn moves_by_model(&self) -> bool {
        !self.is_static() && !self.has_unknown_motion()
    }
}

/// A collaboration `C_k = [a_1, …, a_ℓ]` with duration `ρ(C_k)`.
#[derive(Debug, Clone, Serialize)]
pub struct Collaboration {
    /// Name used in propositions, e.g. `monitor`.
    pub name: String,
    /// Actions, each performed by a distinct robot.
    pub actions: Vec<String>,
    /// Duration ρ in seconds.
    pub duration: f64,
}

/// A task φ_ℓ: an sc-LTL formula released at a given time.
#[derive(Debug, Clone, Serialize)]
pub struct TaskSpec {
    /// Task name, e.g. `mf-a`.
    pub name: String,
    /// The sc-LTL formula text.
    pub formula: String,
    /// Release time in seconds (0 for static tasks).
    pub release: f64,
    /// Priority weight α_ℓ for the weighted makespan (1 by default).
    pub priority: f64,
}

/// A reactive rule: when the observation condition holds, the response task is released.
#[derive(Debug, Clone, Serialize)]
pub struct ReactiveRule {
    /// Rule name, e.g. `poacher`.
    pub name: String,
    /// Observation propositions that must all be observed at the same time.
    pub when: Vec<String>,
    /// Response task (sc-LTL), released once when the rule first fires.
    pub then: String,
    /// Priority weight of the released task.
    pub priority: f64,
}

/// An observation the simulated world makes at a given time.
#[derive(Debug, Clone, Serialize)]
pub struct ObservationEvent {
    /// Time in seconds.
    pub at: f64,
    /// Observation propositions that become true at that time, e.g. `poacher`.
    pub observe: Vec<String>,
}

/// Planner and simulation parameters (paper defaults; every one can be set in the scene file
/// and overridden on the command line).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Params {
    /// Time step Δt of prediction and simulation, seconds.
    pub dt: f64,
    /// Proximity threshold: a robot is "at" a target within this distance, metres.
    pub proximity: f64,
    /// Prediction horizon, seconds.
    pub horizon: f64,
    /// CP failure probability δ.
    pub delta: f64,
    /// CP-MCTS time budget t_b, seconds.
    pub budget: f64,
    /// UCT exploration factor Q.
    pub exploration: f64,
    /// Rollout random factor ε.
    pub epsilon: f64,
    /// Number of sampled target trajectories z.
    pub samples: u32,
    /// CVaR risk level α.
    pub alpha: f64,
    /// Replanning trigger ratio γ.
    pub gamma: f64,
    /// Random seed of the run.
    pub seed: u64,
    /// Sensing radius, metres: a robot executing a plan heads for the rendezvous its plan
    /// predicts and pursues the actual target as soon as the target is within this distance
    /// (0: once at the rendezvous). See `gpu_rollouts::sim` on execution.
    #[serde(default)]
    pub sensing_radius: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            dt: 1.0,
            proximity: 10.0,
            horizon: 300.0,
            delta: 0.15,
            budget: 10.0,
            exploration: 1.5,
            epsilon: 0.3,
            samples: 50,
            alpha: 0.05,
            gamma: 0.2,
            seed: 0,
            sensing_radius: 0.0,
        }
    }
}

impl Scenario {
    /// The same scene with every target's waypoint noise multiplied by `factor`: a world
    /// noisier (or calmer) than the one its predictors were trained and calibrated on, for
    /// misspecification experiments. Only the worlds are drawn from it; planners keep the scene.
    pub fn with_waypoint_noise_factor(&self, factor: f64) -> Scenario {
        let mut s = self.clone();
        for t in &mut s.targets {
            match &mut t.motion {
                Motion::Piecewise(route) | Motion::Smooth(route) => route.waypoint_noise *= factor,
                Motion::Graph(graph) => graph.waypoint_noise *= factor,
                Motion::Static { .. } | Motion::Unknown { .. } => {}
            }
        }
        s
    }

    /// Loads a scenario by embedded name (`scene-1`, …) or, failing that, as a TOML file path.
    pub fn load(name_or_path: &str) -> Result<Scenario, SceneError> {
        match builtin_source(name_or_path) {
            Some(src) => Scenario::from_toml_str(src, &format!("<builtin {name_or_path}>")),
            None => {
                let text = std::fs::read_to_string(name_or_path).map_err(|e| {
                    SceneError::io(
                        name_or_path,
                        format!(
                            "cannot read scene file ({e}); embedded scenes: {}",
                            builtin_names().join(", ")
                        ),
                    )
                })?;
                Scenario::from_toml_str(&text, name_or_path)
            }
        }
    }

    /// Parses and validates a scenario from TOML text; `origin` names the file in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, SceneError> {
        file::parse(text, origin)
    }

    /// The priority of the scene task or reactive rule named `name`.
    pub fn task_priority(&self, name: &str) -> Option<f64> {
        self.tasks
            .iter()
            .find(|t| t.name == name)
            .map(|t| t.priority)
            .or_else(|| {
                self.rules
                    .iter()
                    .find(|r| r.name == name)
                    .map(|r| r.priority)
            })
    }

    /// The prediction horizon H in steps of dt (at least one).
    pub fn horizon_steps(&self) -> usize {
        ((self.params.horizon / self.params.dt).round() as usize).max(1)
    }

    /// Looks up a robot by name.
    pub fn robot_index(&self, name: &str) -> Option<usize> {
        self.robots.iter().position(|r| r.name == name)
    }

    /// Looks up a target by name.
    pub fn target_index(&self, name: &str) -> Option<usize> {
        self.targets.iter().position(|t| t.name == name)
    }

    /// The type of robot `robot`.
    pub fn robot_type(&self, robot: usize) -> &RobotType {
        &self.robot_types[self.robots[robot].robot_type]
    }

    /// Whether robot `robot` can execute `action`.
    pub fn can_do(&self, robot: usize, action: &str) -> bool {
        self.robot_type(robot).actions.iter().any(|a| a == action)
    }

    /// Splits a proposition `<collaboration>_<target>` into (collaboration, target) indices.
    pub fn resolve_proposition(&self, prop: &str) -> Option<(usize, usize)> {
        self.collaborations.iter().enumerate().find_map(|(k, c)| {
            let rest = prop.strip_prefix(c.name.as_str())?.strip_prefix('_')?;
            self.target_index(rest).map(|m| (k, m))
        })
    }

    /// Every proposition the scene defines, `<collaboration>_<target>`, sorted.
    pub fn propositions(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .collaborations
            .iter()
            .flat_map(|c| {
                self.targets
                    .iter()
                    .map(move |t| format!("{}_{}", c.name, t.name))
            })
            .collect();
        out.sort();
        out
    }
}

/// Whether the robots can field a team of distinct robots for `actions`, each robot doing one
/// action it is capable of (a bipartite matching; `available` filters robots).
pub fn team_exists(
    scenario: &Scenario,
    actions: &[String],
    available: &dyn Fn(usize) -> bool,
) -> bool {
    let n = scenario.robots.len();
    let mut robot_of_robot_slot: Vec<Option<usize>> = vec![None; n];
    for slot in 0..actions.len() {
        let mut seen = vec![false; n];
        if !augment(
            scenario,
            actions,
            available,
            slot,
            &mut seen,
            &mut robot_of_robot_slot,
        ) {
            return false;
        }
    }
    true
}

fn augment(
    scenario: &Scenario,
    actions: &[String],
    available: &dyn Fn(usize) -> bool,
    slot: usize,
    seen: &mut [bool],
    slot_of_robot: &mut [Option<usize>],
) -> bool {
    for robot in 0..scenario.robots.len() {
        if seen[robot] || !available(robot) || !scenario.can_do(robot, &actions[slot]) {
            continue;
        }
        seen[robot] = true;
        let free = match slot_of_robot[robot] {
            None => true,
            Some(other) => augment(scenario, actions, available, other, seen, slot_of_robot),
        };
        if free {
            slot_of_robot[robot] = Some(slot);
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn more_robots_than_the_planner_holds_are_refused_where_the_first_extra_one_is() {
        let base = builtin_source("lab").unwrap();
        let extra: String = (0..gpu_rollouts::MAX_ROBOTS)
            .map(|i| {
                format!("\n[[robots]]\nname = \"X{i}\"\ntype = \"Ut\"\nposition = [1.0, 1.0]\n")
            })
            .collect();
        let text = format!("{base}{extra}");
        let e = Scenario::from_toml_str(&text, "big.toml").unwrap_err();
        let shown = e.to_string();
        // lab has 4 robots: the 257th is X252.
        assert!(
            shown.contains("big.toml")
                && shown.contains(&format!("robots[{}]", gpu_rollouts::MAX_ROBOTS))
                && shown.contains("at most 256 robots"),
            "{shown}"
        );
        // Exactly the limit still loads.
        let fits: String = (0..gpu_rollouts::MAX_ROBOTS - 4)
            .map(|i| {
                format!("\n[[robots]]\nname = \"X{i}\"\ntype = \"Ut\"\nposition = [1.0, 1.0]\n")
            })
            .collect();
        let s = Scenario::from_toml_str(&format!("{base}{fits}"), "fits.toml").unwrap();
        assert_eq!(s.robots.len(), gpu_rollouts::MAX_ROBOTS);
    }

    #[test]
    fn the_sensing_radius_defaults_to_zero_and_a_negative_one_is_located() {
        let base = builtin_source("scene-1").unwrap();
        assert_eq!(
            Scenario::load("scene-1").unwrap().params.sensing_radius,
            0.0
        );
        let with = |value: &str| {
            base.replacen(
                "seed = 1\n",
                &format!("seed = 1\nsensing_radius = {value}\n"),
                1,
            )
        };
        let s = Scenario::from_toml_str(&with("35.0"), "s.toml").unwrap();
        assert_eq!(s.params.sensing_radius, 35.0);
        let e = Scenario::from_toml_str(&with("-1.0"), "s.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("s.toml:") && e.contains("params.sensing_radius"),
            "{e}"
        );
    }
}
