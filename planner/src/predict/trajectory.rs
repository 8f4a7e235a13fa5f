//! Target trajectory generators: the generative model behind data sets and the simulated world.
//!
//! A trajectory is the target's position at `k·dt`, `k = 0..steps`, from mission time 0. Before
//! `appears_at` the target waits at its start. Each trajectory draws its start and goal
//! uniformly in discs of `region_radius` around the first and last nominal waypoints, perturbs
//! the inner waypoints with Gaussian noise of `waypoint_noise` (redrawn, up to a few times, when
//! a ground target's waypoint or leg would enter an obstacle; the nominal waypoint is kept
//! otherwise), and draws its speed uniformly in `speed·(1 ± speed_spread)`. Piecewise motion
//! goes straight between waypoints at constant speed (Scene-1); smooth motion follows a
//! centripetal-free uniform Catmull–Rom curve through them at constant speed (Scene-2). After
//! the goal the target rests there.
//!
//! Graph motion ([`Motion::Graph`]) walks a branching waypoint graph: the walk starts in the
//! start region, at each node draws the next edge with probability proportional to its weight,
//! goes straight to that node (perturbed by `waypoint_noise`, or drawn in the goal disc of
//! `region_radius` when the node is terminal) at the trajectory's speed, pauses there with
//! probability `pause_probability` for a duration drawn uniformly in `pause_duration`, and
//! stops at a terminal node. Every drawn point stays inside the workspace; for ground targets
//! a drawn point is kept only when both the leg to it and the way back to its nominal node
//! avoid the obstacles, so when every redraw fails the walk can always fall back to the
//! nominal graph, whose edges validation keeps out of the obstacles.

use nalgebra::{Point2, Vector2};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::geometry::segment_hits_polygon;
use crate::scene::{Mobility, Motion, Route, RouteGraph, Scenario, Target, Workspace};

/// One trajectory: positions at `k·dt`.
pub type Trajectory = Vec<Point2<f64>>;

/// The random generator used for trajectories (portable and reproducible).
pub type TrajectoryRng = rand::rngs::Xoshiro256PlusPlus;

/// A generator of trajectories for one target of a scene.
#[derive(Debug, Clone)]
pub struct TrajectoryModel {
    target: Target,
    obstacles: Vec<Vec<Point2<f64>>>,
    workspace: Workspace,
    dt: f64,
    steps: usize,
    speed_factor: f64,
    /// Where every draw starts, when conditioned on an observed start.
    start: Option<Point2<f64>>,
}

impl TrajectoryModel {
    /// The model of target `m` of `scenario`, sampled at `dt` for `steps` steps.
    pub fn new(scenario: &Scenario, m: usize, dt: f64, steps: usize) -> TrajectoryModel {
        let target = scenario.targets[m].clone();
        let obstacles = if target.mobility == Mobility::Ground {
            scenario
                .obstacles
                .iter()
                .map(|o| o.polygon.clone())
                .collect()
        } else {
            Vec::new()
        };
        TrajectoryModel {
            target,
            obstacles,
            workspace: scenario.workspace,
            dt,
            steps,
            speed_factor: 1.0,
            start: None,
        }
    }

    /// The same model with every drawn speed multiplied by `factor` (a shifted distribution,
    /// e.g. faster targets, for distribution-shift experiments).
    pub fn with_speed_factor(mut self, factor: f64) -> TrajectoryModel {
        self.speed_factor = factor;
        self
    }

    /// The model conditioned on the target starting at `start` (its observed position when it
    /// appears): every draw begins there, and the rest of the route is drawn as before.
    pub fn starting_at(mut self, start: Point2<f64>) -> TrajectoryModel {
        self.start = Some(start);
        self
    }

    /// The time step, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Number of steps of each trajectory.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Draws one trajectory.
    pub fn sample(&self, rng: &mut TrajectoryRng) -> Trajectory {
        match &self.target.motion {
            // Without a model the simulated world holds the target where it is expected.
            Motion::Static { position } | Motion::Unknown { position, .. } => {
                vec![*position; self.steps]
            }
            Motion::Piecewise(route) => {
                let pts = self.perturbed_waypoints(route, rng);
                let speed = draw_speed(route, rng) * self.speed_factor;
                self.walk(&polyline_arclength(&pts), speed)
            }
            Motion::Smooth(route) => {
                let pts = self.perturbed_waypoints(route, rng);
                let speed = draw_speed(route, rng) * self.speed_factor;
                self.walk(&polyline_arclength(&catmull_rom(&pts, 16)), speed)
            }
            Motion::Graph(graph) => {
                let speed = draw_spread(graph.speed, graph.speed_spread, rng) * self.speed_factor;
                self.walk_graph(graph, speed, rng)
            }
        }
    }

    /// Draws `count` trajectories from `seed` (trajectory `i` uses its own derived stream, so
    /// a data set's first trajectories do not depend on its size).
    pub fn sample_many(&self, seed: u64, count: usize) -> Vec<Trajectory> {
        (0..count)
            .map(|i| {
                let mut rng = TrajectoryRng::seed_from_u64(
                    seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                self.sample(&mut rng)
            })
            .collect()
    }

    fn blocked(&self, a: &Point2<f64>, b: &Point2<f64>) -> bool {
        self.obstacles.iter().any(|o| segment_hits_polygon(a, b, o))
    }

    fn perturbed_waypoints(&self, route: &Route, rng: &mut TrajectoryRng) -> Vec<Point2<f64>> {
        let noise = Normal::new(0.0, route.waypoint_noise.max(1e-12)).ok();
        let last = route.waypoints.len() - 1;
        let mut out: Vec<Point2<f64>> = Vec::with_capacity(route.waypoints.len());
        for (i, w) in route.waypoints.iter().enumerate() {
            let mut chosen = *w;
            for _ in 0..8 {
                let candidate = if let (0, Some(start)) = (i, self.start) {
                    start
                } else if i == 0 || i == last {
                    w + disc(rng, route.region_radius)
                } else {
                    match &noise {
                        Some(n) if route.waypoint_noise > 0.0 => {
                            w + Vector2::new(n.sample(rng), n.sample(rng))
                        }
                        _ => *w,
                    }
                };
                let ok = out
                    .last()
                    .is_none_or(|prev| !self.blocked(prev, &candidate));
                if ok {
                    chosen = candidate;
                    break;
                }
            }
            out.push(chosen);
        }
        out
    }

    /// Draws a point near `nominal` (in a disc of `radius` when `radius` is given, else with
    /// Gaussian `noise`) that lies in the workspace and is reachable from `from` and back to
    /// `nominal` without entering an obstacle; `None` when no redraw succeeds.
    fn draw_near(
        &self,
        from: Option<&Point2<f64>>,
        nominal: &Point2<f64>,
        radius: Option<f64>,
        noise: Option<&Normal<f64>>,
        rng: &mut TrajectoryRng,
    ) -> Option<Point2<f64>> {
        (0..8).find_map(|_| {
            let candidate = match (radius, noise) {
                (Some(r), _) => nominal + disc(rng, r),
                (None, Some(n)) => nominal + Vector2::new(n.sample(rng), n.sample(rng)),
                (None, None) => *nominal,
            };
            let ok = self.workspace.contains(&candidate)
                && from.is_none_or(|f| !self.blocked(f, &candidate))
                && !self.blocked(&candidate, nominal);
            ok.then_some(candidate)
        })
    }

    /// Keyframes `(time since appearance, position)` of one walk on `graph`, then positions.
    fn walk_graph(&self, graph: &RouteGraph, speed: f64, rng: &mut TrajectoryRng) -> Trajectory {
        let noise = if graph.waypoint_noise > 0.0 {
            Normal::new(0.0, graph.waypoint_noise).ok()
        } else {
            None
        };
        let limit = self.steps as f64 * self.dt - self.target.appears_at.max(0.0);
        let speed = speed.max(1e-9);
        let mut node = graph.start;
        let start_nominal = graph.nodes[node].position;
        let mut here = match self.start {
            Some(start) => start,
            None => self
                .draw_near(None, &start_nominal, Some(graph.region_radius), None, rng)
                .unwrap_or(start_nominal),
        };
        let mut t = 0.0;
        let mut keys = vec![(0.0, here)];
        let go = |keys: &mut Vec<(f64, Point2<f64>)>, t: &mut f64, to: Point2<f64>| {
            let from = keys.last().map_or(to, |k| k.1);
            *t += (to - from).norm() / speed;
            keys.push((*t, to));
        };
        while t < limit {
            let total: f64 = graph.outgoing(node).map(|e| e.weight).sum();
            if !(total > 0.0) {
                break;
            }
            let mut u = rng.random::<f64>() * total;
            let mut next = None;
            for e in graph.outgoing(node) {
                next = Some(e.to);
                if u < e.weight {
                    break;
                }
                u -= e.weight;
            }
            let Some(next) = next else { break };
            let nominal = graph.nodes[next].position;
            let terminal = graph.is_terminal(next);
            let radius = terminal.then_some(graph.region_radius);
            match self.draw_near(Some(&here), &nominal, radius, noise.as_ref(), rng) {
                Some(p) => go(&mut keys, &mut t, p),
                None if !self.blocked(&here, &nominal) => go(&mut keys, &mut t, nominal),
                None => {
                    // Back to this node's nominal point (always clear), then along the edge.
                    go(&mut keys, &mut t, graph.nodes[node].position);
                    go(&mut keys, &mut t, nominal);
                }
            }
            here = keys.last().map_or(nominal, |k| k.1);
            node = next;
            let pause: f64 = rng.random();
            if !terminal && pause < graph.pause_probability {
                let [lo, hi] = graph.pause_duration;
                t += lo + (hi - lo) * rng.random::<f64>();
                keys.push((t, here));
            }
        }
        let mut seg = 0;
        (0..self.steps)
            .map(|k| {
                let tau = (k as f64 * self.dt - self.target.appears_at).max(0.0);
                while seg + 1 < keys.len() && keys[seg + 1].0 <= tau {
                    seg += 1;
                }
                match keys.get(seg + 1) {
                    None => keys[seg].1,
                    Some(&(t1, p1)) => {
                        let (t0, p0) = keys[seg];
                        let f = if t1 > t0 {
                            ((tau - t0) / (t1 - t0)).clamp(0.0, 1.0)
                        } else {
                            1.0
                        };
                        p0 + (p1 - p0) * f
                    }
                }
            })
            .collect()
    }

    fn walk(&self, curve: &(Vec<Point2<f64>>, Vec<f64>), speed: f64) -> Trajectory {
        let (pts, cum) = curve;
        let total = *cum.last().unwrap_or(&0.0);
        let mut seg = 0;
        (0..self.steps)
            .map(|k| {
                let t = k as f64 * self.dt - self.target.appears_at;
                let s = (t.max(0.0) * speed).min(total);
                while seg + 1 < cum.len() - 1 && cum[seg + 1] < s {
                    seg += 1;
                }
                if pts.len() == 1 {
                    return pts[0];
                }
                let len = cum[seg + 1] - cum[seg];
                let f = if len > 0.0 {
                    ((s - cum[seg]) / len).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                pts[seg] + (pts[seg + 1] - pts[seg]) * f
            })
            .collect()
    }
}

fn draw_speed(route: &Route, rng: &mut TrajectoryRng) -> f64 {
    draw_spread(route.speed, route.speed_spread, rng)
}

/// A speed drawn uniformly in `speed·(1 ± spread)`.
fn draw_spread(speed: f64, spread: f64, rng: &mut TrajectoryRng) -> f64 {
    let u: f64 = rng.random::<f64>() * 2.0 - 1.0;
    speed * (1.0 + spread * u)
}

fn disc(rng: &mut TrajectoryRng, radius: f64) -> Vector2<f64> {
    let r = radius * rng.random::<f64>().sqrt();
    let th = rng.random::<f64>() * std::f64::consts::TAU;
    Vector2::new(r * th.cos(), r * th.sin())
}

/// Points and cumulative arc length of a polyline.
fn polyline_arclength(pts: &[Point2<f64>]) -> (Vec<Point2<f64>>, Vec<f64>) {
    let mut cum = Vec::with_capacity(pts.len());
    let mut acc = 0.0;
    for (i, p) in pts.iter().enumerate() {
        if i > 0 {
            acc += (p - pts[i - 1]).norm();
        }
        cum.push(acc);
    }
    (pts.to_vec(), cum)
}

/// Uniform Catmull–Rom curve through `pts` with `per_segment` samples per segment.
fn catmull_rom(pts: &[Point2<f64>], per_segment: usize) -> Vec<Point2<f64>> {
    let n = pts.len();
    if n < 3 {
        return pts.to_vec();
    }
    let at = |i: isize| pts[i.clamp(0, n as isize - 1) as usize].coords;
    let mut out = Vec::with_capacity((n - 1) * per_segment + 1);
    for i in 0..n - 1 {
        let (p0, p1, p2, p3) = (
            at(i as isize - 1),
            at(i as isize),
            at(i as isize + 1),
            at(i as isize + 2),
        );
        for k in 0..per_segment {
            let t = k as f64 / per_segment as f64;
            let (t2, t3) = (t * t, t * t * t);
            let v = 0.5
                * (2.0 * p1
                    + (p2 - p0) * t
                    + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t2
                    + (3.0 * p1 - p0 - 3.0 * p2 + p3) * t3);
            out.push(Point2::from(v));
        }
    }
    out.push(pts[n - 1]);
    out
}

/// True trajectories of every target of a scene for one simulated run.
pub fn world_trajectories(scenario: &Scenario, seed: u64, steps: usize) -> Vec<Trajectory> {
    world_trajectories_with(scenario, seed, steps, 1.0)
}

/// [`world_trajectories`] with every target's speed multiplied by `speed_factor` (a world whose
/// motion departs from the model the predictors were trained and calibrated on).
pub fn world_trajectories_with(
    scenario: &Scenario,
    seed: u64,
    steps: usize,
    speed_factor: f64,
) -> Vec<Trajectory> {
    world_trajectories_after(scenario, &[], seed, steps, speed_factor)
}

/// [`world_trajectories_with`] conditioned on what was observed at t = 0: every target that
/// has appeared by then (`appears_at ≤ 0`) starts where `observed` was at t = 0, and its
/// route after that is drawn from `seed` (no observation: nothing is conditioned).
pub fn world_trajectories_after(
    scenario: &Scenario,
    observed: &[Trajectory],
    seed: u64,
    steps: usize,
    speed_factor: f64,
) -> Vec<Trajectory> {
    (0..scenario.targets.len())
        .map(|m| {
            let mut model = TrajectoryModel::new(scenario, m, scenario.params.dt, steps)
                .with_speed_factor(speed_factor);
            if scenario.targets[m].appears_at <= 0.0
                && let Some(start) = observed.get(m).and_then(|tr| tr.first())
            {
                model = model.starting_at(*start);
            }
            let mut rng = TrajectoryRng::seed_from_u64(
                seed.wrapping_mul(31).wrapping_add(m as u64 * 1_000_003),
            );
            model.sample(&mut rng)
        })
        .collect()
}
