//! The TOML scenario format and its validation.
//!
//! Every error names the file, the line and column, and the field (`robots[3].type`), so a
//! person can go straight to the mistake.

use std::ops::Range;

use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion};
use serde::Deserialize;
use toml::Spanned;

use super::{
    Collaboration, GraphEdge, GraphNode, Mobility, Motion, ObservationEvent, Obstacle, Params,
    ReactiveRule, Robot, RobotType, Route, RouteGraph, Scenario, Target, TaskSpec, Workspace,
    team_exists,
};

/// What went wrong while loading a scene.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SceneErrorKind {
    /// The file could not be read.
    Io,
    /// The text is not valid TOML, or a value has the wrong type.
    Syntax,
    /// The TOML is well-formed but the scene is inconsistent.
    Invalid,
}

/// A scene loading error with its location.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{origin}{}: {}{message}", location(*.line, *.column), field_prefix(.field))]
pub struct SceneError {
    /// The kind of error.
    pub kind: SceneErrorKind,
    /// The file (or `<builtin NAME>`).
    pub origin: String,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// 1-based column, when known.
    pub column: Option<usize>,
    /// The offending field path, e.g. `robots[3].type`.
    pub field: Option<String>,
    /// What is wrong.
    pub message: String,
}

fn location(line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(":{l}:{c}"),
        (Some(l), None) => format!(":{l}"),
        _ => String::new(),
    }
}

fn field_prefix(field: &Option<String>) -> String {
    field
        .as_ref()
        .map(|f| format!("field `{f}`: "))
        .unwrap_or_default()
}

impl SceneError {
    pub(crate) fn io(origin: &str, message: String) -> SceneError {
        SceneError {
            kind: SceneErrorKind::Io,
            origin: origin.to_string(),
            line: None,
            column: None,
            field: None,
            message,
        }
    }
}

/// Converts a byte offset into a 1-based (line, column), counting columns in characters.
pub(crate) fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
    (line, before[line_start..].chars().count() + 1)
}

/// Collects errors with locations while converting the raw file.
struct Ctx<'a> {
    text: &'a str,
    origin: &'a str,
}

impl Ctx<'_> {
    fn err(
        &self,
        span: Range<usize>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> SceneError {
        let (line, column) = line_column(self.text, span.start);
        SceneError {
            kind: SceneErrorKind::Invalid,
            origin: self.origin.to_string(),
            line: Some(line),
            column: Some(column),
            field: Some(field.into()),
            message: message.into(),
        }
    }
}

type Xy = [f64; 2];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScene {
    name: String,
    #[serde(default)]
    description: String,
    workspace: Spanned<RawWorkspace>,
    #[serde(default)]
    params: RawParams,
    #[serde(default)]
    mocap: Option<RawMocap>,
    #[serde(default)]
    obstacles: Vec<Spanned<RawObstacle>>,
    robot_types: Vec<Spanned<RawRobotType>>,
    robots: Vec<Spanned<RawRobot>>,
    targets: Vec<Spanned<RawTarget>>,
    collaborations: Vec<Spanned<RawCollaboration>>,
    #[serde(default)]
    tasks: Vec<Spanned<RawTask>>,
    #[serde(default)]
    rules: Vec<Spanned<RawRule>>,
    #[serde(default)]
    events: Vec<Spanned<RawEvent>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorkspace {
    min: Xy,
    max: Xy,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawParams {
    dt: Option<f64>,
    proximity: Option<f64>,
    horizon: Option<f64>,
    delta: Option<f64>,
    budget: Option<f64>,
    exploration: Option<f64>,
    epsilon: Option<f64>,
    samples: Option<u32>,
    alpha: Option<f64>,
    gamma: Option<f64>,
    seed: Option<u64>,
    sensing_radius: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMocap {
    /// Translation of the mocap origin in the scene frame, metres.
    translation: [f64; 3],
    /// Rotation about the vertical axis, degrees.
    #[serde(default)]
    yaw_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObstacle {
    name: String,
    #[serde(default)]
    kind: String,
    polygon: Spanned<Vec<Xy>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobotType {
    name: Spanned<String>,
    max_speed: Spanned<f64>,
    mobility: Mobility,
    actions: Vec<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: Spanned<String>,
    #[serde(rename = "type")]
    robot_type: Spanned<String>,
    position: Spanned<Xy>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTarget {
    name: Spanned<String>,
    kind: String,
    mobility: Mobility,
    #[serde(default)]
    appears_at: f64,
    motion: Spanned<RawMotion>,
}

/// Every field any motion model may have; `model` says which apply. (A flat struct rather than
/// a tagged enum: serde buffers tagged enums, which loses the spans errors point at.)
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMotion {
    model: Spanned<String>,
    position: Option<Spanned<Xy>>,
    waypoints: Option<Spanned<Vec<Xy>>>,
    speed: Option<Spanned<f64>>,
    speed_spread: Option<Spanned<f64>>,
    waypoint_noise: Option<Spanned<f64>>,
    region_radius: Option<Spanned<f64>>,
    start: Option<Spanned<RawNodeRef>>,
    nodes: Option<Spanned<Vec<Spanned<RawNode>>>>,
    edges: Option<Spanned<Vec<Spanned<RawEdge>>>>,
    pause_probability: Option<Spanned<f64>>,
    pause_duration: Option<Spanned<[f64; 2]>>,
}

/// A graph node named in an edge or as the start: its name, or its 0-based index.
#[derive(Deserialize)]
#[serde(
    untagged,
    expecting = "a node name (string) or a 0-based node index (integer)"
)]
enum RawNodeRef {
    Index(i64),
    Name(String),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNode {
    name: Option<Spanned<String>>,
    position: Spanned<Xy>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEdge {
    from: Spanned<RawNodeRef>,
    to: Spanned<RawNodeRef>,
    weight: Option<Spanned<f64>>,
}

/// The motion models and the fields each one takes (`model` aside).
const MODEL_FIELDS: [(&str, &[&str]); 5] = [
    ("static", &["position"]),
    ("unknown", &["position", "speed"]),
    (
        "piecewise",
        &[
            "waypoints",
            "speed",
            "speed_spread",
            "waypoint_noise",
            "region_radius",
        ],
    ),
    (
        "smooth",
        &[
            "waypoints",
            "speed",
            "speed_spread",
            "waypoint_noise",
            "region_radius",
        ],
    ),
    (
        "graph",
        &[
            "nodes",
            "edges",
            "start",
            "speed",
            "speed_spread",
            "waypoint_noise",
            "region_radius",
            "pause_probability",
            "pause_duration",
        ],
    ),
];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCollaboration {
    name: Spanned<String>,
    actions: Vec<Spanned<String>>,
    duration: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTask {
    name: String,
    formula: Spanned<String>,
    #[serde(default)]
    release: f64,
    #[serde(default = "one")]
    priority: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRule {
    name: String,
    when: Vec<String>,
    then: Spanned<String>,
    #[serde(default = "one")]
    priority: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvent {
    at: f64,
    observe: Vec<String>,
}

fn one() -> f64 {
    1.0
}

fn pt(xy: Xy) -> Point2<f64> {
    Point2::new(xy[0], xy[1])
}

/// Parses and validates a scene.
pub(crate) fn parse(text: &str, origin: &str) -> Result<Scenario, SceneError> {
    let raw: RawScene = toml::from_str(text).map_err(|e| {
        let (line, column) = e
            .span()
            .map(|s| line_column(text, s.start))
            .map_or((None, None), |(l, c)| (Some(l), Some(c)));
        SceneError {
            kind: SceneErrorKind::Syntax,
            origin: origin.to_string(),
            line,
            column,
            field: None,
            message: e.message().trim().to_string(),
        }
    })?;
    let cx = Ctx { text, origin };
    convert(raw, &cx)
}

fn convert(raw: RawScene, cx: &Ctx) -> Result<Scenario, SceneError> {
    let ws_span = raw.workspace.span();
    let ws = raw.workspace.into_inner();
    let workspace = Workspace {
        min: pt(ws.min),
        max: pt(ws.max),
    };
    if !(workspace.min.x < workspace.max.x && workspace.min.y < workspace.max.y) {
        return Err(cx.err(ws_span, "workspace", "min must be below max on both axes"));
    }
    let params = convert_params(&raw.params, cx, ws_span.clone())?;
    let mocap_to_scene = raw.mocap.map_or(Isometry3::identity(), |m| {
        Isometry3::from_parts(
            Translation3::new(m.translation[0], m.translation[1], m.translation[2]),
            UnitQuaternion::from_euler_angles(0.0, 0.0, m.yaw_deg.to_radians()),
        )
    });

    let obstacles = convert_obstacles(raw.obstacles, cx)?;
    let robot_types = convert_robot_types(raw.robot_types, cx)?;
    let robots = convert_robots(raw.robots, &robot_types, &workspace, cx)?;
    let targets = convert_targets(raw.targets, &workspace, &obstacles, cx)?;
    let collab_spans: Vec<Range<usize>> = raw
        .collaborations
        .iter()
        .map(|c| c.get_ref().name.span())
        .collect();
    let collaborations = convert_collaborations(raw.collaborations, &robot_types, cx)?;

    let mut scenario = Scenario {
        name: raw.name,
        description: raw.description,
        workspace,
        obstacles,
        robot_types,
        robots,
        targets,
        collaborations,
        tasks: Vec::new(),
        rules: Vec::new(),
        events: raw
            .events
            .into_iter()
            .map(|e| {
                let e = e.into_inner();
                ObservationEvent {
                    at: e.at,
                    observe: e.observe,
                }
            })
            .collect(),
        mocap_to_scene,
        params,
    };
    check_teams(&scenario, cx, &collab_spans)?;
    let tasks = convert_tasks(raw.tasks, &scenario, cx)?;
    let rules = convert_rules(raw.rules, &scenario, cx)?;
    scenario.tasks = tasks;
    scenario.rules = rules;
    Ok(scenario)
}

fn convert_params(p: &RawParams, cx: &Ctx, span: Range<usize>) -> Result<Params, SceneError> {
    let d = Params::default();
    let params = Params {
        dt: p.dt.unwrap_or(d.dt),
        proximity: p.proximity.unwrap_or(d.proximity),
        horizon: p.horizon.unwrap_or(d.horizon),
        delta: p.delta.unwrap_or(d.delta),
        budget: p.budget.unwrap_or(d.budget),
        exploration: p.exploration.unwrap_or(d.exploration),
        epsilon: p.epsilon.unwrap_or(d.epsilon),
        samples: p.samples.unwrap_or(d.samples),
        alpha: p.alpha.unwrap_or(d.alpha),
        gamma: p.gamma.unwrap_or(d.gamma),
        seed: p.seed.unwrap_or(d.seed),
        sensing_radius: p.sensing_radius.unwrap_or(d.sensing_radius),
    };
    validate_params(&params)
        .map_err(|(field, msg)| cx.err(span, format!("params.{field}"), msg))?;
    Ok(params)
}

/// Checks parameter ranges; returns the offending field and why.
pub fn validate_params(p: &Params) -> Result<(), (&'static str, String)> {
    let checks: [(&'static str, bool, &str); 11] = [
        (
            "sensing_radius",
            p.sensing_radius >= 0.0 && p.sensing_radius.is_finite(),
            "must be zero or positive",
        ),
        ("dt", p.dt > 0.0 && p.dt.is_finite(), "must be positive"),
        ("proximity", p.proximity > 0.0, "must be positive"),
        ("horizon", p.horizon >= p.dt, "must be at least dt"),
        ("delta", p.delta > 0.0 && p.delta < 1.0, "must be in (0, 1)"),
        ("budget", p.budget >= 0.0, "must be >= 0"),
        ("exploration", p.exploration > 0.0, "must be positive"),
        (
            "epsilon",
            (0.0..=1.0).contains(&p.epsilon),
            "must be in [0, 1]",
        ),
        ("samples", p.samples >= 1, "must be at least 1"),
        (
            "alpha",
            p.alpha > 0.0 && p.alpha <= 1.0,
            "must be in (0, 1]",
        ),
        ("gamma", p.gamma > 0.0, "must be positive"),
    ];
    for (field, ok, why) in checks {
        if !ok {
            return Err((field, why.to_string()));
        }
    }
    Ok(())
}

fn convert_obstacles(
    raw: Vec<Spanned<RawObstacle>>,
    cx: &Ctx,
) -> Result<Vec<Obstacle>, SceneError> {
    raw.into_iter()
        .enumerate()
        .map(|(i, o)| {
            let o = o.into_inner();
            if o.polygon.get_ref().len() < 3 {
                return Err(cx.err(
                    o.polygon.span(),
                    format!("obstacles[{i}].polygon"),
                    "a polygon needs at least 3 vertices",
                ));
            }
            Ok(Obstacle {
                name: o.name,
                kind: o.kind,
                polygon: o.polygon.into_inner().into_iter().map(pt).collect(),
            })
        })
        .collect()
}

fn convert_robot_types(
    raw: Vec<Spanned<RawRobotType>>,
    cx: &Ctx,
) -> Result<Vec<RobotType>, SceneError> {
    let mut out: Vec<RobotType> = Vec::new();
    for (i, t) in raw.into_iter().enumerate() {
        let t = t.into_inner();
        if out.iter().any(|o| o.name == *t.name.get_ref()) {
            return Err(cx.err(
                t.name.span(),
                format!("robot_types[{i}].name"),
                "duplicate robot type",
            ));
        }
        if !(*t.max_speed.get_ref() > 0.0) {
            return Err(cx.err(
                t.max_speed.span(),
                format!("robot_types[{i}].max_speed"),
                "must be positive",
            ));
        }
        out.push(RobotType {
            name: t.name.into_inner(),
            max_speed: t.max_speed.into_inner(),
            mobility: t.mobility,
            actions: t.actions.into_iter().map(Spanned::into_inner).collect(),
        });
    }
    Ok(out)
}

fn convert_robots(
    raw: Vec<Spanned<RawRobot>>,
    types: &[RobotType],
    ws: &Workspace,
    cx: &Ctx,
) -> Result<Vec<Robot>, SceneError> {
    let mut out: Vec<Robot> = Vec::new();
    for (i, r) in raw.into_iter().enumerate() {
        let r = r.into_inner();
        if i >= gpu_rollouts::MAX_ROBOTS {
            // The rollout kernels size per-robot state to this limit: refuse before planning.
            return Err(cx.err(
                r.name.span(),
                format!("robots[{i}]"),
                format!(
                    "a scene may have at most {} robots (the rollout kernels' per-robot state)",
                    gpu_rollouts::MAX_ROBOTS
                ),
            ));
        }
        if out.iter().any(|o| o.name == *r.name.get_ref()) {
            return Err(cx.err(
                r.name.span(),
                format!("robots[{i}].name"),
                "duplicate robot name",
            ));
        }
        let Some(robot_type) = types.iter().position(|t| t.name == *r.robot_type.get_ref()) else {
            let known: Vec<&str> = types.iter().map(|t| t.name.as_str()).collect();
            return Err(cx.err(
                r.robot_type.span(),
                format!("robots[{i}].type"),
                format!(
                    "unknown robot type \"{}\" (known: {})",
                    r.robot_type.get_ref(),
                    known.join(", ")
                ),
            ));
        };
        let initial = pt(*r.position.get_ref());
        if !ws.contains(&initial) {
            return Err(cx.err(
                r.position.span(),
                format!("robots[{i}].position"),
                "outside the workspace",
            ));
        }
        out.push(Robot {
            name: r.name.into_inner(),
            robot_type,
            initial,
        });
    }
    Ok(out)
}

fn convert_targets(
    raw: Vec<Spanned<RawTarget>>,
    ws: &Workspace,
    obstacles: &[Obstacle],
    cx: &Ctx,
) -> Result<Vec<Target>, SceneError> {
    let mut out: Vec<Target> = Vec::new();
    for (i, t) in raw.into_iter().enumerate() {
        let t = t.into_inner();
        let name = t.name.get_ref();
        if out.iter().any(|o| o.name == *name) {
            return Err(cx.err(
                t.name.span(),
                format!("targets[{i}].name"),
                "duplicate target name",
            ));
        }
        if !is_identifier(name) {
            return Err(cx.err(
                t.name.span(),
                format!("targets[{i}].name"),
                "target names must match [a-z][a-z0-9]* (they form propositions like monitor_a)",
            ));
        }
        let motion_span = t.motion.span();
        let field = format!("targets[{i}].motion");
        let place = Place {
            ws,
            obstacles: match t.mobility {
                Mobility::Ground => obstacles,
                Mobility::Air => &[],
            },
        };
        let motion = convert_motion(t.motion.into_inner(), &place, cx, &field)?;
        if !ws.contains(&motion.start()) {
            return Err(cx.err(
                motion_span,
                field,
                "the start position lies outside the workspace",
            ));
        }
        out.push(Target {
            name: t.name.into_inner(),
            kind: t.kind,
            mobility: t.mobility,
            motion,
            appears_at: t.appears_at,
        });
    }
    Ok(out)
}

/// Where a target may be: the workspace, and the obstacles it must keep out of (none in the air).
struct Place<'a> {
    ws: &'a Workspace,
    obstacles: &'a [Obstacle],
}

impl Place<'_> {
    /// The obstacle that `p` lies in, if any.
    fn obstacle_at(&self, p: &Point2<f64>) -> Option<&Obstacle> {
        self.obstacles
            .iter()
            .find(|o| crate::geometry::point_in_polygon(p, &o.polygon))
    }

    /// The obstacle that the segment `ab` enters, if any (the midpoint test catches a segment
    /// that runs through two vertices, which crosses no edge properly).
    fn obstacle_on(&self, a: &Point2<f64>, b: &Point2<f64>) -> Option<&Obstacle> {
        let mid = Point2::from((a.coords + b.coords) / 2.0);
        self.obstacles.iter().find(|o| {
            crate::geometry::segment_hits_polygon(a, b, &o.polygon)
                || crate::geometry::point_in_polygon(&mid, &o.polygon)
        })
    }
}

fn convert_motion(
    m: RawMotion,
    place: &Place,
    cx: &Ctx,
    field: &str,
) -> Result<Motion, SceneError> {
    let model = m.model.get_ref().as_str();
    let Some((_, allowed)) = MODEL_FIELDS.iter().find(|(name, _)| *name == model) else {
        let known: Vec<&str> = MODEL_FIELDS.iter().map(|(name, _)| *name).collect();
        return Err(cx.err(
            m.model.span(),
            format!("{field}.model"),
            format!(
                "unknown motion model \"{model}\" (known: {})",
                known.join(", ")
            ),
        ));
    };
    let present: [(&str, Option<Range<usize>>); 11] = [
        ("position", m.position.as_ref().map(Spanned::span)),
        ("waypoints", m.waypoints.as_ref().map(Spanned::span)),
        ("speed", m.speed.as_ref().map(Spanned::span)),
        ("speed_spread", m.speed_spread.as_ref().map(Spanned::span)),
        (
            "waypoint_noise",
            m.waypoint_noise.as_ref().map(Spanned::span),
        ),
        ("region_radius", m.region_radius.as_ref().map(Spanned::span)),
        ("start", m.start.as_ref().map(Spanned::span)),
        ("nodes", m.nodes.as_ref().map(Spanned::span)),
        ("edges", m.edges.as_ref().map(Spanned::span)),
        (
            "pause_probability",
            m.pause_probability.as_ref().map(Spanned::span),
        ),
        (
            "pause_duration",
            m.pause_duration.as_ref().map(Spanned::span),
        ),
    ];
    for (name, span) in present {
        if let Some(span) = span.filter(|_| !allowed.contains(&name)) {
            return Err(cx.err(
                span,
                format!("{field}.{name}"),
                format!(
                    "not a field of motion model \"{model}\" (its fields: {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let missing = |name: &str| {
        cx.err(
            m.model.span(),
            format!("{field}.{name}"),
            format!("required by motion model \"{model}\""),
        )
    };
    let motion = match model {
        "static" => {
            let position = m.position.as_ref().ok_or_else(|| missing("position"))?;
            Motion::Static {
                position: pt(*position.get_ref()),
            }
        }
        "unknown" => {
            let position = m.position.as_ref().ok_or_else(|| missing("position"))?;
            let speed = m.speed.as_ref().ok_or_else(|| missing("speed"))?;
            Motion::Unknown {
                position: pt(*position.get_ref()),
                max_speed: kinematics(&m, speed, cx, field)?.speed,
            }
        }
        "piecewise" | "smooth" => {
            let waypoints = m.waypoints.as_ref().ok_or_else(|| missing("waypoints"))?;
            if waypoints.get_ref().len() < 2 {
                return Err(cx.err(
                    waypoints.span(),
                    format!("{field}.waypoints"),
                    "a route needs at least 2 waypoints",
                ));
            }
            let speed = m.speed.as_ref().ok_or_else(|| missing("speed"))?;
            let k = kinematics(&m, speed, cx, field)?;
            let route = Route {
                waypoints: waypoints.get_ref().iter().copied().map(pt).collect(),
                speed: k.speed,
                speed_spread: k.speed_spread,
                waypoint_noise: k.waypoint_noise,
                region_radius: k.region_radius,
            };
            if model == "piecewise" {
                Motion::Piecewise(route)
            } else {
                Motion::Smooth(route)
            }
        }
        _ => {
            let speed = m.speed.as_ref().ok_or_else(|| missing("speed"))?;
            let nodes = m.nodes.as_ref().ok_or_else(|| missing("nodes"))?;
            let edges = m.edges.as_ref().ok_or_else(|| missing("edges"))?;
            let k = kinematics(&m, speed, cx, field)?;
            Motion::Graph(convert_graph(&m, nodes, edges, k, place, cx, field)?)
        }
    };
    Ok(motion)
}

/// Speed, spread, noise and region radius, checked (shared by routes and graphs).
struct Kinematics {
    speed: f64,
    speed_spread: f64,
    waypoint_noise: f64,
    region_radius: f64,
}

fn kinematics(
    m: &RawMotion,
    speed: &Spanned<f64>,
    cx: &Ctx,
    field: &str,
) -> Result<Kinematics, SceneError> {
    let value = |v: &Option<Spanned<f64>>| v.as_ref().map_or(0.0, |s| *s.get_ref());
    let checks: [(&str, Option<Range<usize>>, bool, &str); 4] = [
        (
            "speed",
            Some(speed.span()),
            *speed.get_ref() > 0.0 && speed.get_ref().is_finite(),
            "must be a positive finite number (m/s)",
        ),
        (
            "speed_spread",
            m.speed_spread.as_ref().map(Spanned::span),
            (0.0..1.0).contains(&value(&m.speed_spread)),
            "must be in [0, 1)",
        ),
        (
            "waypoint_noise",
            m.waypoint_noise.as_ref().map(Spanned::span),
            value(&m.waypoint_noise) >= 0.0 && value(&m.waypoint_noise).is_finite(),
            "must be a finite number >= 0 (m)",
        ),
        (
            "region_radius",
            m.region_radius.as_ref().map(Spanned::span),
            value(&m.region_radius) >= 0.0 && value(&m.region_radius).is_finite(),
            "must be a finite number >= 0 (m)",
        ),
    ];
    for (name, span, ok, why) in checks {
        if let (false, Some(span)) = (ok, span) {
            return Err(cx.err(span, format!("{field}.{name}"), why));
        }
    }
    Ok(Kinematics {
        speed: *speed.get_ref(),
        speed_spread: value(&m.speed_spread),
        waypoint_noise: value(&m.waypoint_noise),
        region_radius: value(&m.region_radius),
    })
}

fn convert_graph(
    m: &RawMotion,
    raw_nodes: &Spanned<Vec<Spanned<RawNode>>>,
    raw_edges: &Spanned<Vec<Spanned<RawEdge>>>,
    k: Kinematics,
    place: &Place,
    cx: &Ctx,
    field: &str,
) -> Result<RouteGraph, SceneError> {
    if raw_nodes.get_ref().is_empty() {
        return Err(cx.err(
            raw_nodes.span(),
            format!("{field}.nodes"),
            "a graph needs at least one node",
        ));
    }
    let mut nodes: Vec<GraphNode> = Vec::new();
    for (i, n) in raw_nodes.get_ref().iter().enumerate() {
        let n = n.get_ref();
        let name = n
            .name
            .as_ref()
            .map_or(i.to_string(), |s| s.get_ref().clone());
        let name_span = n.name.as_ref().map_or(n.position.span(), Spanned::span);
        if name.is_empty() || nodes.iter().any(|o| o.name == name) {
            return Err(cx.err(
                name_span,
                format!("{field}.nodes[{i}].name"),
                format!(
                    "node names must be unique and non-empty (\"{name}\"; an unnamed node is \
                     named by its index)"
                ),
            ));
        }
        let position = pt(*n.position.get_ref());
        let at = format!("{field}.nodes[{i}].position");
        // NaN compares false, so it lies outside too.
        if !place.ws.contains(&position) {
            return Err(cx.err(n.position.span(), at, "outside the workspace"));
        }
        if let Some(o) = place.obstacle_at(&position) {
            return Err(cx.err(
                n.position.span(),
                at,
                format!(
                    "inside obstacle \"{}\" (ground targets go around obstacles)",
                    o.name
                ),
            ));
        }
        nodes.push(GraphNode { name, position });
    }
    let resolve = |r: &Spanned<RawNodeRef>, at: String| -> Result<usize, SceneError> {
        match r.get_ref() {
            RawNodeRef::Index(i) => usize::try_from(*i)
                .ok()
                .filter(|&i| i < nodes.len())
                .ok_or_else(|| {
                    cx.err(
                        r.span(),
                        at,
                        format!(
                            "node index {i} is out of range (the graph has {} nodes)",
                            nodes.len()
                        ),
                    )
                }),
            RawNodeRef::Name(name) => nodes.iter().position(|n| n.name == *name).ok_or_else(|| {
                let known: Vec<&str> = nodes.iter().map(|n| n.name.as_str()).collect();
                cx.err(
                    r.span(),
                    at,
                    format!("unknown node \"{name}\" (nodes: {})", known.join(", ")),
                )
            }),
        }
    };
    if raw_edges.get_ref().is_empty() {
        return Err(cx.err(
            raw_edges.span(),
            format!("{field}.edges"),
            "a graph needs at least one edge",
        ));
    }
    let mut edges: Vec<GraphEdge> = Vec::new();
    for (j, e) in raw_edges.get_ref().iter().enumerate() {
        let span = e.span();
        let e = e.get_ref();
        let at = format!("{field}.edges[{j}]");
        let from = resolve(&e.from, format!("{at}.from"))?;
        let to = resolve(&e.to, format!("{at}.to"))?;
        let weight = e.weight.as_ref().map_or(1.0, |w| *w.get_ref());
        if !(weight > 0.0 && weight.is_finite()) {
            let wspan = e.weight.as_ref().map_or(span.clone(), Spanned::span);
            return Err(cx.err(
                wspan,
                format!("{at}.weight"),
                "must be a positive finite number (branch weights are normalised per node)",
            ));
        }
        let (a, b) = (&nodes[from].name, &nodes[to].name);
        if from == to {
            return Err(cx.err(
                span,
                at,
                format!("the edge loops on node \"{a}\" (use pause_probability for stops)"),
            ));
        }
        if edges.iter().any(|o| o.from == from && o.to == to) {
            return Err(cx.err(span, at, format!("duplicate edge \"{a}\" -> \"{b}\"")));
        }
        if let Some(o) = place.obstacle_on(&nodes[from].position, &nodes[to].position) {
            return Err(cx.err(
                span,
                at,
                format!(
                    "the edge \"{a}\" -> \"{b}\" crosses obstacle \"{}\" (ground targets go \
                     around obstacles: add a node beside it)",
                    o.name
                ),
            ));
        }
        edges.push(GraphEdge { from, to, weight });
    }
    let start = match &m.start {
        Some(r) => resolve(r, format!("{field}.start"))?,
        None => 0,
    };
    let pause_probability = m.pause_probability.as_ref().map_or(0.0, |p| *p.get_ref());
    if let Some(p) = m
        .pause_probability
        .as_ref()
        .filter(|_| !(0.0..=1.0).contains(&pause_probability))
    {
        return Err(cx.err(
            p.span(),
            format!("{field}.pause_probability"),
            "must be in [0, 1]",
        ));
    }
    let pause_duration = m
        .pause_duration
        .as_ref()
        .map_or([0.0, 0.0], |d| *d.get_ref());
    if let Some(d) = &m.pause_duration {
        let [lo, hi] = pause_duration;
        if !(lo >= 0.0 && hi >= lo && hi.is_finite()) {
            return Err(cx.err(
                d.span(),
                format!("{field}.pause_duration"),
                "must be [min, max] seconds with 0 <= min <= max",
            ));
        }
    }
    let graph = RouteGraph {
        nodes,
        edges,
        start,
        speed: k.speed,
        speed_spread: k.speed_spread,
        waypoint_noise: k.waypoint_noise,
        region_radius: k.region_radius,
        pause_probability,
        pause_duration,
    };
    check_reachability(&graph, raw_nodes, cx, field)?;
    Ok(graph)
}

/// Every node is reachable from the start, and a terminal node from every node.
fn check_reachability(
    g: &RouteGraph,
    raw_nodes: &Spanned<Vec<Spanned<RawNode>>>,
    cx: &Ctx,
    field: &str,
) -> Result<(), SceneError> {
    let n = g.nodes.len();
    let closure = |seeds: Vec<usize>, forward: bool| {
        let mut seen = vec![false; n];
        let mut stack = seeds;
        while let Some(v) = stack.pop() {
            if std::mem::replace(&mut seen[v], true) {
                continue;
            }
            for e in &g.edges {
                let (a, b) = if forward {
                    (e.from, e.to)
                } else {
                    (e.to, e.from)
                };
                if a == v && !seen[b] {
                    stack.push(b);
                }
            }
        }
        seen
    };
    let reachable = closure(vec![g.start], true);
    let terminals: Vec<usize> = (0..n).filter(|&v| g.is_terminal(v)).collect();
    let stops = closure(terminals, false);
    let node_err = |i: usize, message: String| {
        cx.err(
            raw_nodes.get_ref()[i].span(),
            format!("{field}.nodes[{i}]"),
            message,
        )
    };
    if let Some(i) = (0..n).find(|&i| reachable[i] && !stops[i]) {
        return Err(node_err(
            i,
            format!(
                "no terminal node (one without outgoing edges) can be reached from node \"{}\": \
                 the target would never stop",
                g.nodes[i].name
            ),
        ));
    }
    if let Some(i) = (0..n).find(|&i| !reachable[i]) {
        return Err(node_err(
            i,
            format!(
                "node \"{}\" cannot be reached from the start node \"{}\"",
                g.nodes[i].name, g.nodes[g.start].name
            ),
        ));
    }
    Ok(())
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    chars.next().is_some_and(|c| c.is_ascii_lowercase())
        && chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit())
}

fn convert_collaborations(
    raw: Vec<Spanned<RawCollaboration>>,
    types: &[RobotType],
    cx: &Ctx,
) -> Result<Vec<Collaboration>, SceneError> {
    let mut out: Vec<Collaboration> = Vec::new();
    for (i, c) in raw.into_iter().enumerate() {
        let c = c.into_inner();
        if out.iter().any(|o| o.name == *c.name.get_ref()) || !is_identifier(c.name.get_ref()) {
            return Err(cx.err(
                c.name.span(),
                format!("collaborations[{i}].name"),
                "collaboration names must be unique and match [a-z][a-z0-9]*",
            ));
        }
        if c.actions.is_empty() {
            return Err(cx.err(
                c.name.span(),
                format!("collaborations[{i}].actions"),
                "needs at least one action",
            ));
        }
        for (j, a) in c.actions.iter().enumerate() {
            if !types.iter().any(|t| t.actions.contains(a.get_ref())) {
                return Err(cx.err(
                    a.span(),
                    format!("collaborations[{i}].actions[{j}]"),
                    format!("unknown action \"{}\": no robot type lists it", a.get_ref()),
                ));
            }
        }
        if !(*c.duration.get_ref() > 0.0) {
            return Err(cx.err(
                c.duration.span(),
                format!("collaborations[{i}].duration"),
                "must be positive",
            ));
        }
        out.push(Collaboration {
            name: c.name.into_inner(),
            actions: c.actions.into_iter().map(Spanned::into_inner).collect(),
            duration: c.duration.into_inner(),
        });
    }
    Ok(out)
}

fn check_teams(scenario: &Scenario, cx: &Ctx, spans: &[Range<usize>]) -> Result<(), SceneError> {
    for (i, c) in scenario.collaborations.iter().enumerate() {
        if !team_exists(scenario, &c.actions, &|_| true) {
            return Err(cx.err(
                spans[i].clone(),
                format!("collaborations[{i}]"),
                format!(
                    "no team of distinct robots can perform \"{}\" = [{}]",
                    c.name,
                    c.actions.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

fn convert_tasks(
    raw: Vec<Spanned<RawTask>>,
    scenario: &Scenario,
    cx: &Ctx,
) -> Result<Vec<TaskSpec>, SceneError> {
    let mut out = Vec::new();
    for (i, t) in raw.into_iter().enumerate() {
        let t = t.into_inner();
        let field = format!("tasks[{i}].formula");
        check_formula(scenario, &t.formula, cx, &field)?;
        if t.release < 0.0 || !(t.priority > 0.0) {
            return Err(cx.err(
                t.formula.span(),
                format!("tasks[{i}]"),
                "release must be >= 0 and priority > 0",
            ));
        }
        out.push(TaskSpec {
            name: t.name,
            formula: t.formula.into_inner(),
            release: t.release,
            priority: t.priority,
        });
    }
    Ok(out)
}

fn convert_rules(
    raw: Vec<Spanned<RawRule>>,
    scenario: &Scenario,
    cx: &Ctx,
) -> Result<Vec<ReactiveRule>, SceneError> {
    let mut out = Vec::new();
    for (i, r) in raw.into_iter().enumerate() {
        let r = r.into_inner();
        check_formula(scenario, &r.then, cx, &format!("rules[{i}].then"))?;
        out.push(ReactiveRule {
            name: r.name,
            when: r.when,
            then: r.then.into_inner(),
            priority: r.priority,
        });
    }
    Ok(out)
}

/// Parses a task formula and checks its propositions against the scene.
fn check_formula(
    scenario: &Scenario,
    formula: &Spanned<String>,
    cx: &Ctx,
    field: &str,
) -> Result<(), SceneError> {
    // The formula text starts one character after the opening quote of the TOML string.
    let base = formula.span().start + 1;
    super::check_task_formula(scenario, formula.get_ref())
        .map(|_| ())
        .map_err(|e| {
            let offset = base + e.column.saturating_sub(1);
            cx.err(offset..offset, field.to_string(), e.message)
        })
}
