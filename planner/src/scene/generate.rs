//! A seeded scenario generator: layouts nobody tuned the planner for (issue #14).
//!
//! [`generate`] draws one wildlife-park layout from [`GeneratorParams::seed`] and writes it as
//! scene TOML in the ordinary format (so it can be saved, read and edited), then loads that text
//! back with [`Scenario::from_toml_str`], so the result is always a valid scene. One seed gives:
//!
//! - a square workspace of 800–1200 m;
//! - 2–4 convex obstacles that overlap neither each other nor the robots' bases;
//! - the robot types of the embedded scenes (fast ground `Gf`, slow ground `Gs`, UAV `U`, with
//!   their actions and collaborations), 8–14 robots with bases in 2–4 random clusters;
//! - 3–6 moving targets (ground or air) on branching waypoint graphs with stop-and-go
//!   ([`super::Motion::Graph`]) and 1–3 static patrol regions;
//! - tasks whose R-posets hold 8–24 subtasks in all (counted on the mission the planner builds,
//!   reactive responses included), with at least one timed release and one reactive rule whose
//!   observation event both fall off the 10 s grid.
//!
//! Only the knobs other than the seed change the motion numbers: a target's nominal speed is
//! `speed_fraction` times the top speed of the slowest robot type able to perform an action on
//! it (so every capable robot is faster, the paper's Remark 1), and every graph gets the given
//! `waypoint_noise` and `speed_spread`. The layout itself depends on the seed alone, so the
//! cells of a sweep over the knobs share their layouts.

use std::fmt::Write as _;

use nalgebra::{Point2, Rotation2, Vector2};
use rand::{RngExt, SeedableRng};

use super::{Scenario, SceneError};
use crate::geometry::{point_in_polygon, segments_cross};
use crate::mission::{Mission, TaskError};

/// The generator's random source (portable and reproducible, as the trajectories' is).
type GeneratorRng = rand::rngs::Xoshiro256PlusPlus;

/// Knobs of one generated layout (the sweep axes of the quality benchmark).
#[derive(Debug, Clone, PartialEq)]
pub struct GeneratorParams {
    /// Seed of every random choice of the layout.
    pub seed: u64,
    /// Target nominal speed as a fraction of the slowest capable robot type's top speed, in
    /// (0, 1).
    pub speed_fraction: f64,
    /// Standard deviation (m) of the Gaussian noise on every visited graph node, >= 0.
    pub waypoint_noise: f64,
    /// Relative spread of a trajectory's speed (e.g. 0.25 = ±25 %), in [0, 1).
    pub speed_spread: f64,
}

impl Default for GeneratorParams {
    fn default() -> Self {
        GeneratorParams {
            seed: 0,
            speed_fraction: 0.6,
            waypoint_noise: 40.0,
            speed_spread: 0.25,
        }
    }
}

impl GeneratorParams {
    /// Checks the knobs' ranges.
    pub fn validate(&self) -> Result<(), GenerateError> {
        if !(self.speed_fraction > 0.0 && self.speed_fraction < 1.0) {
            return Err(GenerateError::SpeedFraction(self.speed_fraction));
        }
        if !(self.waypoint_noise >= 0.0 && self.waypoint_noise.is_finite()) {
            return Err(GenerateError::WaypointNoise(self.waypoint_noise));
        }
        if !(0.0..1.0).contains(&self.speed_spread) {
            return Err(GenerateError::SpeedSpread(self.speed_spread));
        }
        Ok(())
    }
}

/// A generated layout: its scene TOML and the scenario loaded from it.
#[derive(Debug, Clone)]
pub struct GeneratedScene {
    /// The scene in the ordinary TOML format.
    pub toml: String,
    /// `toml`, loaded and validated.
    pub scenario: Scenario,
}

/// Why no scene was generated.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GenerateError {
    /// The speed fraction is outside (0, 1).
    #[error("speed_fraction must be in (0, 1), got {0}")]
    SpeedFraction(f64),
    /// The waypoint noise is negative or not finite.
    #[error("waypoint_noise must be a finite number >= 0 (m), got {0}")]
    WaypointNoise(f64),
    /// The speed spread is outside [0, 1).
    #[error("speed_spread must be in [0, 1), got {0}")]
    SpeedSpread(f64),
    /// The emitted TOML does not load (a generator bug).
    #[error("generator bug: the scene generated for seed {seed} does not load: {source}")]
    Invalid {
        /// The seed.
        seed: u64,
        /// The loading error.
        #[source]
        source: SceneError,
    },
    /// A generated task has no R-poset (a generator bug).
    #[error("generator bug: a task generated for seed {seed} is refused: {source}")]
    Task {
        /// The seed.
        seed: u64,
        /// The mission's error.
        #[source]
        source: TaskError,
    },
    /// No acceptable layout was drawn within the attempts allowed (a generator bug).
    #[error("generator bug: seed {seed}: {what}")]
    Exhausted {
        /// The seed.
        seed: u64,
        /// What could not be drawn.
        what: &'static str,
    },
}

/// Smallest and largest number of subtasks of a generated mission.
pub(super) const SUBTASKS: std::ops::RangeInclusive<usize> = 8..=24;

/// Robot types: name, top speed (m/s), mobility, actions (as in the embedded scenes).
const ROBOT_TYPES: [(&str, f64, &str, &[&str]); 3] = [
    ("Gf", 10.0, "ground", &["monitor", "patrol", "arrest"]),
    ("Gs", 5.0, "ground", &["monitor", "patrol", "rescue"]),
    ("U", 15.0, "air", &["monitor", "film"]),
];

/// Collaborations: name, actions, duration (s) (as in the embedded scenes).
const COLLABORATIONS: [(&str, &[&str], f64); 5] = [
    ("monitor", &["monitor", "monitor"], 10.0),
    ("film", &["film", "film"], 8.0),
    ("patrol", &["patrol"], 10.0),
    ("arrest", &["arrest", "arrest"], 10.0),
    ("rescue", &["rescue", "rescue"], 12.0),
];

/// Moving target kinds, with distinct initials (the target's name) and their mobility.
const KINDS: [(&str, bool); 11] = [
    ("antelope", true),
    ("buffalo", true),
    ("cheetah", true),
    ("deer", true),
    ("elephant", true),
    ("giraffe", true),
    ("hyena", true),
    ("rhino", true),
    ("zebra", true),
    ("owl", false),
    ("vulture", false),
];

const OBSTACLE_KINDS: [&str; 4] = ["reservoir", "hill", "forest", "rocks"];

/// Clearance (m) kept between a ground target's graph edges and the obstacles.
const EDGE_CLEARANCE: f64 = 15.0;

/// Draws one layout; see the module documentation.
pub fn generate(params: &GeneratorParams) -> Result<GeneratedScene, GenerateError> {
    params.validate()?;
    let seed = params.seed;
    // A fixed salt keeps the layout stream apart from other users of the same seed.
    let mut rng = GeneratorRng::seed_from_u64(seed ^ 0x6765_6e65_7261_7465);
    let layout = Layout::draw(&mut rng).ok_or(GenerateError::Exhausted {
        seed,
        what: "no layout of obstacles, bases and target graphs fits the workspace",
    })?;
    let origin = format!("<generated seed {seed}>");
    for _ in 0..200 {
        let tasks = TaskSet::draw(&mut rng, &layout);
        let toml = emit(&layout, &tasks, params);
        let scenario = Scenario::from_toml_str(&toml, &origin)
            .map_err(|source| GenerateError::Invalid { seed, source })?;
        let n = count_subtasks(&scenario).map_err(|source| GenerateError::Task { seed, source })?;
        if SUBTASKS.contains(&n) {
            return Ok(GeneratedScene { toml, scenario });
        }
    }
    Err(GenerateError::Exhausted {
        seed,
        what: "no task set with 8-24 subtasks",
    })
}

/// The number of subtasks of the whole mission: every task, and the response of every rule
/// whose observations the scene's events make (the way the online planner releases them).
pub(super) fn count_subtasks(scenario: &Scenario) -> Result<usize, TaskError> {
    let mut mission = Mission::default();
    for t in &scenario.tasks {
        mission.release(scenario, &t.name, &t.formula, t.release, t.priority)?;
    }
    let observed: Vec<&String> = scenario
        .events
        .iter()
        .flat_map(|e| e.observe.iter())
        .collect();
    for r in &scenario.rules {
        if r.when.iter().all(|w| observed.contains(&w)) {
            mission.release(scenario, &r.name, &r.then, 0.0, r.priority)?;
        }
    }
    Ok(mission.subtasks.len())
}

type P = Point2<f64>;

/// A robot of a layout: name, index into `ROBOT_TYPES`, base position.
type RobotAt = (String, usize, P);

/// One decimal place (what the TOML holds, so checks run on the written numbers).
fn round1(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

fn round_pt(p: P) -> P {
    P::new(round1(p.x), round1(p.y))
}

/// A time off the 10 s grid (and off the 1 s grid): `10·k + i + d/10` with `i` in 1..=8 and
/// `d` in 1..=9, between `lo` and about `hi`.
fn off_grid(rng: &mut GeneratorRng, lo: u32, hi: u32) -> f64 {
    let tens = rng.random_range(lo / 10..hi.div_ceil(10).max(lo / 10 + 1));
    let units = rng.random_range(1..=8u32);
    let tenths = rng.random_range(1..=9u32);
    f64::from(tens * 10 + units) + f64::from(tenths) / 10.0
}

fn dist_point_segment(p: &P, a: &P, b: &P) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// Distance from `p` to the polygon (0 inside).
fn dist_point_polygon(p: &P, poly: &[P]) -> f64 {
    if point_in_polygon(p, poly) {
        return 0.0;
    }
    (0..poly.len())
        .map(|i| dist_point_segment(p, &poly[i], &poly[(i + 1) % poly.len()]))
        .fold(f64::INFINITY, f64::min)
}

/// Distance from the segment `ab` to the polygon (0 when it enters it).
fn dist_segment_polygon(a: &P, b: &P, poly: &[P]) -> f64 {
    let n = poly.len();
    let mut best = dist_point_polygon(a, poly).min(dist_point_polygon(b, poly));
    for i in 0..n {
        let (c, d) = (&poly[i], &poly[(i + 1) % n]);
        if segments_cross(a, b, c, d) {
            return 0.0;
        }
        best = best
            .min(dist_point_segment(c, a, b))
            .min(dist_point_segment(d, a, b));
    }
    best
}

/// A target's branching graph, before speeds are known.
struct GraphGeometry {
    nodes: Vec<P>,
    /// (from, to, weight).
    edges: Vec<(usize, usize, f64)>,
    region_radius: f64,
    pause_probability: f64,
    pause_duration: [f64; 2],
}

struct MovingTarget {
    name: String,
    kind: &'static str,
    ground: bool,
    graph: GraphGeometry,
}

struct Obstacle {
    name: String,
    kind: &'static str,
    polygon: Vec<P>,
    /// Bounding circle.
    centre: P,
    radius: f64,
}

/// Everything of a layout but the tasks.
struct Layout {
    size: f64,
    obstacles: Vec<Obstacle>,
    robots: Vec<RobotAt>,
    clusters: usize,
    moving: Vec<MovingTarget>,
    /// (name, position).
    statics: Vec<(String, P)>,
}

impl Layout {
    fn draw(rng: &mut GeneratorRng) -> Option<Layout> {
        let size = 800.0 + 10.0 * f64::from(rng.random_range(0..=40u32));
        let obstacles = draw_obstacles(rng, size);
        let (robots, clusters) = draw_robots(rng, size, &obstacles)?;
        let statics = draw_statics(rng, size, &obstacles, &robots);
        let count = rng.random_range(3..=6usize);
        let mut pool: Vec<usize> = (0..KINDS.len()).collect();
        let mut moving = Vec::new();
        for _ in 0..count {
            let (kind, ground) = KINDS[pool.swap_remove(rng.random_range(0..pool.len()))];
            let graph = (0..200).find_map(|_| draw_graph(rng, size, &obstacles, ground))?;
            moving.push(MovingTarget {
                name: kind[..1].to_string(),
                kind,
                ground,
                graph,
            });
        }
        Some(Layout {
            size,
            obstacles,
            robots,
            clusters,
            moving,
            statics,
        })
    }
}

fn clear_of(obstacles: &[Obstacle], p: &P, margin: f64) -> bool {
    obstacles
        .iter()
        .all(|o| dist_point_polygon(p, &o.polygon) >= margin)
}

/// 2–4 convex polygons (vertices on an ellipse, in angular order), apart from each other.
fn draw_obstacles(rng: &mut GeneratorRng, size: f64) -> Vec<Obstacle> {
    let want = rng.random_range(2..=4usize);
    let mut out: Vec<Obstacle> = Vec::new();
    for _ in 0..400 {
        if out.len() == want {
            break;
        }
        let a = rng.random_range(50.0..110.0);
        let b = a * rng.random_range(0.5..1.0);
        let centre = P::new(
            rng.random_range(0.15 * size..0.85 * size),
            rng.random_range(0.15 * size..0.85 * size),
        );
        let rotation = Rotation2::new(rng.random_range(0.0..std::f64::consts::TAU));
        let k = rng.random_range(5..=8usize);
        let step = std::f64::consts::TAU / k as f64;
        let polygon: Vec<P> = (0..k)
            .map(|j| {
                let phi = step * j as f64 + rng.random_range(-0.25 * step..0.25 * step);
                round_pt(centre + rotation * Vector2::new(a * phi.cos(), b * phi.sin()))
            })
            .collect();
        if out
            .iter()
            .any(|o| (o.centre - centre).norm() < o.radius + a + 60.0)
        {
            continue;
        }
        let kind = OBSTACLE_KINDS[rng.random_range(0..OBSTACLE_KINDS.len())];
        out.push(Obstacle {
            name: format!("{kind}-{}", out.len() + 1),
            kind,
            polygon,
            centre,
            radius: a,
        });
    }
    out
}

/// 8–14 robots (at least two of each type) at bases in 2–4 clusters clear of the obstacles.
fn draw_robots(
    rng: &mut GeneratorRng,
    size: f64,
    obstacles: &[Obstacle],
) -> Option<(Vec<RobotAt>, usize)> {
    let total = rng.random_range(8..=14usize);
    let mut counts = [2usize; 3];
    for _ in 6..total {
        counts[rng.random_range(0..3usize)] += 1;
    }
    let clusters = rng.random_range(2..=4usize);
    let mut centres: Vec<P> = Vec::new();
    for attempt in 0..2000 {
        if centres.len() == clusters {
            break;
        }
        // A cluster's robots sit on a 20 m grid, 4 to a row, up and right of its centre.
        let c = P::new(
            rng.random_range(40.0..size - 120.0),
            rng.random_range(40.0..size - 100.0),
        );
        let apart = if attempt < 1500 { 250.0 } else { 120.0 };
        let footprint = c + Vector2::new(30.0, 30.0);
        if clear_of(obstacles, &footprint, 110.0) && centres.iter().all(|o| (o - c).norm() >= apart)
        {
            centres.push(c);
        }
    }
    if centres.len() < 2 {
        return None;
    }
    let clusters = centres.len();
    let mut order: Vec<usize> = (0..total).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let mut filled = vec![0usize; clusters];
    let mut robots = Vec::with_capacity(total);
    let mut index = 0;
    for (ty, &count) in counts.iter().enumerate() {
        for k in 0..count {
            let cluster = order[index] % clusters;
            index += 1;
            let slot = filled[cluster];
            filled[cluster] += 1;
            let p =
                centres[cluster] + Vector2::new(20.0 * (slot % 4) as f64, 20.0 * (slot / 4) as f64);
            robots.push((format!("{}{}", ROBOT_TYPES[ty].0, k + 1), ty, round_pt(p)));
        }
    }
    Some((robots, clusters))
}

/// 1–3 static patrol regions clear of the obstacles and of each other.
fn draw_statics(
    rng: &mut GeneratorRng,
    size: f64,
    obstacles: &[Obstacle],
    robots: &[RobotAt],
) -> Vec<(String, P)> {
    let want = rng.random_range(1..=3usize);
    let mut out: Vec<(String, P)> = Vec::new();
    for _ in 0..2000 {
        if out.len() == want {
            break;
        }
        let p = round_pt(P::new(
            rng.random_range(40.0..size - 40.0),
            rng.random_range(40.0..size - 40.0),
        ));
        if clear_of(obstacles, &p, 30.0)
            && out.iter().all(|(_, o)| (o - p).norm() >= 150.0)
            && robots.iter().all(|(_, _, r)| (r - p).norm() >= 80.0)
        {
            out.push((format!("s{}", out.len() + 1), p));
        }
    }
    if out.is_empty() {
        // The centre of the largest gap is not worth searching for: a corner region works.
        out.push(("s1".to_string(), P::new(40.0, size - 40.0)));
    }
    out
}

/// A tree of 3–4 levels from a start node, with at least one junction of 2–3 continuations.
fn draw_graph(
    rng: &mut GeneratorRng,
    size: f64,
    obstacles: &[Obstacle],
    ground: bool,
) -> Option<GraphGeometry> {
    let inside = |p: &P| p.x >= 40.0 && p.x <= size - 40.0 && p.y >= 40.0 && p.y <= size - 40.0;
    let no_obstacles: &[Obstacle] = &[];
    let obstacles = if ground { obstacles } else { no_obstacles };
    let start = round_pt(P::new(
        rng.random_range(60.0..size - 60.0),
        rng.random_range(60.0..size - 60.0),
    ));
    if !clear_of(obstacles, &start, 40.0) {
        return None;
    }
    // Head roughly towards the middle of the park, so the branches have room.
    let middle = P::new(size / 2.0, size / 2.0);
    let to_middle = (middle - start).y.atan2((middle - start).x);
    let heading = to_middle + rng.random_range(-1.2..1.2);
    let depth = rng.random_range(3..=4usize);
    let mut nodes = vec![start];
    let mut edges: Vec<(usize, usize, f64)> = Vec::new();
    let mut frontier = vec![(0usize, heading, 0usize)];
    while let Some((v, theta, level)) = frontier.pop() {
        if level == depth {
            continue;
        }
        let room = 14usize.saturating_sub(nodes.len());
        let wanted = match rng.random_range(0..10u32) {
            0..=3 => 1,
            4..=7 => 2,
            _ => 3,
        };
        let count = wanted.min(room.max(usize::from(level == 0)));
        let spread = rng.random_range(0.45..0.8);
        for c in 0..count {
            let offset = if count == 1 {
                0.0
            } else {
                spread * (2.0 * c as f64 / (count - 1) as f64 - 1.0)
            };
            let found = (0..12).find_map(|_| {
                let angle = theta + offset + rng.random_range(-0.25..0.25);
                let length = rng.random_range(110.0..220.0);
                let q = round_pt(nodes[v] + Vector2::new(angle.cos(), angle.sin()) * length);
                let ok = inside(&q)
                    && nodes.iter().all(|n| (n - q).norm() >= 60.0)
                    && clear_of(obstacles, &q, 25.0)
                    && obstacles
                        .iter()
                        .all(|o| dist_segment_polygon(&nodes[v], &q, &o.polygon) >= EDGE_CLEARANCE);
                ok.then_some((q, angle))
            });
            if let Some((q, angle)) = found {
                nodes.push(q);
                let weight = round1(rng.random_range(0.5..3.0));
                edges.push((v, nodes.len() - 1, weight));
                frontier.push((nodes.len() - 1, angle, level + 1));
            }
        }
    }
    let branches = |v: usize| edges.iter().filter(|e| e.0 == v).count();
    if edges.is_empty() || !(0..nodes.len()).any(|v| branches(v) >= 2) {
        return None;
    }
    let lo = round1(rng.random_range(3.0..8.0));
    Some(GraphGeometry {
        nodes,
        edges,
        region_radius: f64::from(rng.random_range(15..=25u32)),
        pause_probability: (rng.random_range(0.15..0.45) * 100.0_f64).round() / 100.0,
        pause_duration: [lo, round1(lo + rng.random_range(5.0..20.0))],
    })
}

/// A generated mission: tasks (name, formula, release), rules (name, when, then), the time of
/// the observation event, and the target that appears late (with its tasks' release time).
struct TaskSet {
    tasks: Vec<(String, String, f64)>,
    rules: Vec<(String, Vec<&'static str>, String)>,
    event_at: f64,
    late: usize,
    release: f64,
}

impl TaskSet {
    fn draw(rng: &mut GeneratorRng, layout: &Layout) -> TaskSet {
        let late = rng.random_range(0..layout.moving.len());
        let release = off_grid(rng, 20, 110);
        let event_at = off_grid(rng, 40, 150);
        let mut tasks = Vec::new();
        for (s, _) in &layout.statics {
            tasks.push((format!("p-{s}"), format!("F patrol_{s}"), 0.0));
        }
        for (i, t) in layout.moving.iter().enumerate() {
            let x = &t.name;
            let at = if i == late { release } else { 0.0 };
            let extra = usize::from(rng.random_range(0..10u32) < 3);
            for k in 0..=extra {
                let (tag, formula) = match rng.random_range(0..6u32) {
                    0 => ("mf", format!("F (monitor_{x} & !film_{x} & F film_{x})")),
                    1 => ("seq", format!("F (monitor_{x} & F film_{x})")),
                    2 => ("m", format!("F monitor_{x}")),
                    3 => ("pre", format!("(!film_{x} U monitor_{x}) & F film_{x}")),
                    4 => ("f", format!("F film_{x}")),
                    _ => {
                        let (s, _) = &layout.statics[rng.random_range(0..layout.statics.len())];
                        ("mp", format!("F (monitor_{x} & F patrol_{s})"))
                    }
                };
                let suffix = if k > 0 { "-2" } else { "" };
                tasks.push((format!("{tag}-{x}{suffix}"), formula, at));
            }
        }
        // Precedence across targets present from the start: x is monitored before y.
        let early: Vec<&String> = (0..layout.moving.len())
            .filter(|&i| i != late)
            .map(|i| &layout.moving[i].name)
            .collect();
        if early.len() >= 2 && rng.random_range(0..2u32) == 0 {
            let a = rng.random_range(0..early.len());
            let b = (a + rng.random_range(1..early.len())) % early.len();
            let (x, y) = (early[a], early[b]);
            tasks.push((
                format!("order-{x}-{y}"),
                format!("(!monitor_{y} U monitor_{x}) & F monitor_{y}"),
                0.0,
            ));
        }
        let (s, _) = &layout.statics[rng.random_range(0..layout.statics.len())];
        let mut rules = vec![(
            "poacher".to_string(),
            vec!["poacher"],
            format!("F arrest_{s}"),
        )];
        let ground: Vec<&String> = layout
            .moving
            .iter()
            .enumerate()
            .filter(|(i, t)| t.ground && *i != late)
            .map(|(_, t)| &t.name)
            .collect();
        if !ground.is_empty() && rng.random_range(0..10u32) < 6 {
            let x = ground[rng.random_range(0..ground.len())];
            rules.push((
                "trapped-animal".to_string(),
                vec!["trap", "animal"],
                format!("F rescue_{x}"),
            ));
        }
        TaskSet {
            tasks,
            rules,
            event_at,
            late,
            release,
        }
    }

    /// Every formula of the mission, responses included.
    fn formulas(&self) -> impl Iterator<Item = &str> {
        self.tasks
            .iter()
            .map(|t| t.1.as_str())
            .chain(self.rules.iter().map(|r| r.2.as_str()))
    }

    /// The top speed of the slowest robot type able to perform an action on target `name`.
    fn slowest_capable(&self, name: &str) -> f64 {
        let mut slowest = f64::INFINITY;
        for formula in self.formulas() {
            for (collab, actions, _) in COLLABORATIONS {
                if !mentions(formula, &format!("{collab}_{name}")) {
                    continue;
                }
                for (_, speed, _, can) in ROBOT_TYPES {
                    if actions.iter().any(|a| can.contains(a)) {
                        slowest = slowest.min(speed);
                    }
                }
            }
        }
        if slowest.is_finite() {
            slowest
        } else {
            // A target no task names: as fast as the slowest robot type could catch.
            ROBOT_TYPES
                .iter()
                .map(|t| t.1)
                .fold(f64::INFINITY, f64::min)
        }
    }
}

/// Whether `formula` uses proposition `prop` as a whole word.
fn mentions(formula: &str, prop: &str) -> bool {
    formula
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .any(|w| w == prop)
}

/// Writes the layout and tasks as scene TOML.
fn emit(layout: &Layout, tasks: &TaskSet, params: &GeneratorParams) -> String {
    let mut o = String::new();
    let size = layout.size;
    let slowest_speed = ROBOT_TYPES
        .iter()
        .map(|t| t.1)
        .fold(f64::INFINITY, f64::min);
    // Long enough for a slow ground robot to cross the park diagonal one and a half times.
    let horizon = (1.5 * size * std::f64::consts::SQRT_2 / slowest_speed / 50.0).ceil() * 50.0;
    let seed = params.seed;
    let _ = writeln!(
        o,
        "# Generated by `umbrella scene generate --seed {seed} --speed-fraction {:?} --noise {:?} \
         --spread {:?}`.\n# Every number below comes from the seed; edit freely.",
        params.speed_fraction, params.waypoint_noise, params.speed_spread
    );
    let _ = writeln!(o, "name = \"generated-{seed}\"");
    let _ = writeln!(
        o,
        "description = \"Generated wildlife park (seed {seed}): {size} m x {size} m, {} obstacles, \
         {} robots at {} bases, {} moving targets on branching graphs with stop-and-go, {} patrol \
         regions; target speed {:?} of the slowest capable robot, waypoint noise {:?} m, speed \
         spread {:?}.\"",
        layout.obstacles.len(),
        layout.robots.len(),
        layout.clusters,
        layout.moving.len(),
        layout.statics.len(),
        params.speed_fraction,
        params.waypoint_noise,
        params.speed_spread
    );
    let _ = writeln!(
        o,
        "\n[workspace]\nmin = [0.0, 0.0]\nmax = [{size:.1}, {size:.1}]\n"
    );
    let _ = writeln!(
        o,
        "[params]\ndt = 1.0\nproximity = 10.0\nhorizon = {horizon:.1}\ndelta = 0.15\nbudget = \
         10.0\nexploration = 1.5\nepsilon = 0.3\nsamples = 50\nalpha = 0.05\ngamma = 0.2\nseed = \
         {seed}"
    );
    for ob in &layout.obstacles {
        let poly: Vec<String> = ob
            .polygon
            .iter()
            .map(|p| format!("[{:.1}, {:.1}]", p.x, p.y))
            .collect();
        let _ = writeln!(
            o,
            "\n[[obstacles]]\nname = \"{}\"\nkind = \"{}\"\npolygon = [{}]",
            ob.name,
            ob.kind,
            poly.join(", ")
        );
    }
    for (name, speed, mobility, actions) in ROBOT_TYPES {
        let actions: Vec<String> = actions.iter().map(|a| format!("\"{a}\"")).collect();
        let _ = writeln!(
            o,
            "\n[[robot_types]]\nname = \"{name}\"\nmax_speed = {speed:.1}\nmobility = \
             \"{mobility}\"\nactions = [{}]",
            actions.join(", ")
        );
    }
    o.push('\n');
    for (name, ty, p) in &layout.robots {
        let _ = writeln!(
            o,
            "[[robots]]\nname = \"{name}\"\ntype = \"{}\"\nposition = [{:.1}, {:.1}]",
            ROBOT_TYPES[*ty].0, p.x, p.y
        );
    }
    for (i, t) in layout.moving.iter().enumerate() {
        let g = &t.graph;
        // Floored to the millisecond, so the written speed stays below the robots'.
        let speed =
            (params.speed_fraction * tasks.slowest_capable(&t.name) * 1000.0).floor() / 1000.0;
        let appears = if i == tasks.late { tasks.release } else { 0.0 };
        let _ = writeln!(
            o,
            "\n[[targets]]\nname = \"{}\"\nkind = \"{}\"\nmobility = \"{}\"\nappears_at = \
             {appears:.1}\n\n[targets.motion]\nmodel = \"graph\"\nspeed = {:.3}\nspeed_spread = \
             {:?}\nwaypoint_noise = {:?}\nregion_radius = {:.1}\npause_probability = {:.2}\n\
             pause_duration = [{:.1}, {:.1}]\nstart = \"n0\"\nnodes = [",
            t.name,
            t.kind,
            if t.ground { "ground" } else { "air" },
            speed.max(0.001),
            params.speed_spread,
            params.waypoint_noise,
            g.region_radius,
            g.pause_probability,
            g.pause_duration[0],
            g.pause_duration[1]
        );
        for (k, p) in g.nodes.iter().enumerate() {
            let _ = writeln!(
                o,
                "    {{ name = \"n{k}\", position = [{:.1}, {:.1}] }},",
                p.x, p.y
            );
        }
        o.push_str("]\nedges = [\n");
        for (a, b, w) in &g.edges {
            let _ = writeln!(
                o,
                "    {{ from = \"n{a}\", to = \"n{b}\", weight = {w:.1} }},"
            );
        }
        o.push_str("]\n");
    }
    for (name, p) in &layout.statics {
        let _ = writeln!(
            o,
            "\n[[targets]]\nname = \"{name}\"\nkind = \"region\"\nmobility = \"ground\"\nmotion = \
             {{ model = \"static\", position = [{:.1}, {:.1}] }}",
            p.x, p.y
        );
    }
    for (name, actions, duration) in COLLABORATIONS {
        let actions: Vec<String> = actions.iter().map(|a| format!("\"{a}\"")).collect();
        let _ = writeln!(
            o,
            "\n[[collaborations]]\nname = \"{name}\"\nactions = [{}]\nduration = {duration:.1}",
            actions.join(", ")
        );
    }
    for (name, formula, release) in &tasks.tasks {
        let _ = writeln!(
            o,
            "\n[[tasks]]\nname = \"{name}\"\nformula = \"{formula}\"\nrelease = {release:.1}"
        );
    }
    let mut observed: Vec<&str> = Vec::new();
    for (name, when, then) in &tasks.rules {
        let when_list: Vec<String> = when.iter().map(|w| format!("\"{w}\"")).collect();
        observed.extend(when.iter());
        let _ = writeln!(
            o,
            "\n[[rules]]\nname = \"{name}\"\nwhen = [{}]\nthen = \"{then}\"",
            when_list.join(", ")
        );
    }
    let observe: Vec<String> = observed.iter().map(|w| format!("\"{w}\"")).collect();
    let _ = writeln!(
        o,
        "\n[[events]]\nat = {:.1}\nobserve = [{}]",
        tasks.event_at,
        observe.join(", ")
    );
    o
}
