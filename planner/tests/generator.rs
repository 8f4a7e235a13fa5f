//! The seeded scenario generator and the branching, stop-and-go graph motion it uses: every
//! generated scene loads and meets its promises at the corners of the sweep, plans can be built
//! on a few of them, graph walks branch with their weights, pause as told and avoid obstacles,
//! and bad graphs in a scene file are located errors.

use gpu_rollouts::CpuBackend;
use nalgebra::Point2;
use planner::geometry::{point_in_polygon, segment_hits_polygon, segments_cross};
use planner::mission::Mission;
use planner::online::RunOptions;
use planner::predict::TrajectoryModel;
use planner::predict::trajectory::Trajectory;
use planner::scene::{
    GenerateError, GeneratorParams, Mobility, Motion, RouteGraph, Scenario, generate,
};

fn params(
    seed: u64,
    speed_fraction: f64,
    waypoint_noise: f64,
    speed_spread: f64,
) -> GeneratorParams {
    GeneratorParams {
        seed,
        speed_fraction,
        waypoint_noise,
        speed_spread,
    }
}

fn graph(s: &Scenario, m: usize) -> &RouteGraph {
    match &s.targets[m].motion {
        Motion::Graph(g) => g,
        other => panic!("target {m} is not on a graph: {other:?}"),
    }
}

/// Subtasks of the whole mission, built the way the online planner builds it.
fn subtasks(s: &Scenario) -> usize {
    let mut mission = Mission::default();
    for t in &s.tasks {
        mission
            .release(s, &t.name, &t.formula, t.release, t.priority)
            .expect("task releases");
    }
    let observed: Vec<&String> = s.events.iter().flat_map(|e| &e.observe).collect();
    for r in &s.rules {
        if r.when.iter().all(|w| observed.contains(&w)) {
            mission
                .release(s, &r.name, &r.then, 0.0, r.priority)
                .expect("response releases");
        }
    }
    mission.subtasks.len()
}

fn off_the_grid(t: f64) -> bool {
    (t / 10.0 - (t / 10.0).round()).abs() > 1e-6
}

/// Whether two convex polygons overlap (a vertex inside the other, or crossing edges).
fn overlap(a: &[Point2<f64>], b: &[Point2<f64>]) -> bool {
    a.iter().any(|p| point_in_polygon(p, b))
        || b.iter().any(|p| point_in_polygon(p, a))
        || (0..a.len()).any(|i| {
            (0..b.len())
                .any(|j| segments_cross(&a[i], &a[(i + 1) % a.len()], &b[j], &b[(j + 1) % b.len()]))
        })
}

fn convex(poly: &[Point2<f64>]) -> bool {
    let n = poly.len();
    let turns: Vec<f64> = (0..n)
        .map(|i| {
            let (a, b, c) = (poly[i], poly[(i + 1) % n], poly[(i + 2) % n]);
            (b - a).perp(&(c - b))
        })
        .collect();
    turns.iter().all(|&t| t > 0.0) || turns.iter().all(|&t| t < 0.0)
}

/// Every promise of the generator about one scene.
fn check_scene(p: &GeneratorParams, s: &Scenario) {
    let ctx = format!("seed {} {p:?}", p.seed);
    let size = s.workspace.max - s.workspace.min;
    assert!(
        (800.0..=1200.0).contains(&size.x) && size.x == size.y,
        "{ctx}: workspace {size:?}"
    );
    assert!((2..=4).contains(&s.obstacles.len()), "{ctx}");
    for (i, o) in s.obstacles.iter().enumerate() {
        assert!(convex(&o.polygon), "{ctx}: obstacle {i} is not convex");
        for other in &s.obstacles[i + 1..] {
            assert!(
                !overlap(&o.polygon, &other.polygon),
                "{ctx}: obstacles overlap"
            );
        }
        for r in &s.robots {
            assert!(
                !point_in_polygon(&r.initial, &o.polygon),
                "{ctx}: {}",
                r.name
            );
        }
    }
    assert!((8..=14).contains(&s.robots.len()), "{ctx}");
    let moving: Vec<usize> = (0..s.targets.len())
        .filter(|&m| !s.targets[m].is_static())
        .collect();
    assert!((3..=6).contains(&moving.len()), "{ctx}");
    assert!((1..=3).contains(&(s.targets.len() - moving.len())), "{ctx}");
    let n = subtasks(s);
    assert!((8..=24).contains(&n), "{ctx}: {n} subtasks");
    assert!(
        s.tasks
            .iter()
            .any(|t| t.release > 0.0 && off_the_grid(t.release)),
        "{ctx}: no timed release off the 10 s grid"
    );
    assert!(
        !s.rules.is_empty() && s.events.iter().all(|e| off_the_grid(e.at)),
        "{ctx}: no reactive rule with an event off the grid"
    );
    let formulas: Vec<&str> = s
        .tasks
        .iter()
        .map(|t| t.formula.as_str())
        .chain(s.rules.iter().map(|r| r.then.as_str()))
        .collect();
    for &m in &moving {
        let t = &s.targets[m];
        let g = graph(s, m);
        assert!(
            (0..g.nodes.len()).any(|v| (2..=3).contains(&g.outgoing(v).count())),
            "{ctx}: target {} never branches",
            t.name
        );
        assert!(g.pause_probability > 0.0, "{ctx}: no stop-and-go");
        assert_eq!(g.waypoint_noise, p.waypoint_noise, "{ctx}");
        assert_eq!(g.speed_spread, p.speed_spread, "{ctx}");
        // Every robot type able to act on the target is faster, and the slowest sets the speed.
        let mut slowest = f64::INFINITY;
        for c in &s.collaborations {
            let prop = format!("{}_{}", c.name, t.name);
            let used = formulas.iter().any(|f| {
                f.split(|ch: char| !(ch.is_ascii_alphanumeric() || ch == '_'))
                    .any(|w| w == prop)
            });
            if !used {
                continue;
            }
            for ty in &s.robot_types {
                if c.actions.iter().any(|a| ty.actions.contains(a)) {
                    assert!(
                        g.speed < ty.max_speed,
                        "{ctx}: {} at {} m/s is not slower than {}",
                        t.name,
                        g.speed,
                        ty.name
                    );
                    slowest = slowest.min(ty.max_speed);
                }
            }
        }
        assert!(slowest.is_finite(), "{ctx}: no task names {}", t.name);
        assert!(
            (g.speed - p.speed_fraction * slowest).abs() <= 1.1e-3,
            "{ctx}: {} speed {} vs {} x {slowest}",
            t.name,
            g.speed,
            p.speed_fraction
        );
    }
}

#[test]
fn generated_scenes_keep_their_promises_at_the_sweep_corners() {
    for seed in 0..40 {
        for fraction in [0.3, 0.9] {
            for noise in [10.0, 80.0] {
                for spread in [0.1, 0.4] {
                    let p = params(seed, fraction, noise, spread);
                    let g = generate(&p).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
                    check_scene(&p, &g.scenario);
                }
            }
        }
    }
}

#[test]
fn generation_is_deterministic_and_seeds_differ() {
    let a = generate(&params(7, 0.5, 30.0, 0.2)).expect("generates");
    let b = generate(&params(7, 0.5, 30.0, 0.2)).expect("generates");
    assert_eq!(a.toml, b.toml);
    let layouts: Vec<String> = (0..20)
        .map(|seed| {
            generate(&GeneratorParams {
                seed,
                ..GeneratorParams::default()
            })
            .expect("generates")
            .toml
        })
        .collect();
    for i in 0..layouts.len() {
        for j in i + 1..layouts.len() {
            assert_ne!(layouts[i], layouts[j], "seeds {i} and {j} give one layout");
        }
    }
    // The knobs change the motion numbers only: the layout stays the seed's.
    let c = generate(&params(7, 0.8, 70.0, 0.35)).expect("generates");
    let nodes = |s: &Scenario| -> Vec<Point2<f64>> {
        s.targets
            .iter()
            .flat_map(|t| match &t.motion {
                Motion::Graph(g) => g.nodes.iter().map(|n| n.position).collect(),
                _ => Vec::new(),
            })
            .collect()
    };
    assert_eq!(nodes(&a.scenario), nodes(&c.scenario));
    // The TOML is the scene: it loads on its own.
    let again = Scenario::from_toml_str(&a.toml, "saved.toml").expect("loads");
    assert_eq!(again.targets.len(), a.scenario.targets.len());
}

#[test]
fn bad_knobs_are_typed_errors() {
    let base = GeneratorParams::default();
    for (p, want) in [
        (
            GeneratorParams {
                speed_fraction: 1.0,
                ..base.clone()
            },
            "speed_fraction",
        ),
        (
            GeneratorParams {
                speed_fraction: 0.0,
                ..base.clone()
            },
            "speed_fraction",
        ),
        (
            GeneratorParams {
                speed_fraction: f64::NAN,
                ..base.clone()
            },
            "speed_fraction",
        ),
        (
            GeneratorParams {
                waypoint_noise: -1.0,
                ..base.clone()
            },
            "waypoint_noise",
        ),
        (
            GeneratorParams {
                waypoint_noise: f64::INFINITY,
                ..base.clone()
            },
            "waypoint_noise",
        ),
        (
            GeneratorParams {
                speed_spread: 1.0,
                ..base.clone()
            },
            "speed_spread",
        ),
        (
            GeneratorParams {
                speed_spread: -0.1,
                ..base.clone()
            },
            "speed_spread",
        ),
    ] {
        let e = generate(&p).expect_err("refused");
        assert!(
            matches!(
                e,
                GenerateError::SpeedFraction(_)
                    | GenerateError::WaypointNoise(_)
                    | GenerateError::SpeedSpread(_)
            ) && e.to_string().contains(want),
            "{p:?}: {e}"
        );
    }
}

#[test]
fn a_plan_can_be_built_at_t0_on_generated_scenes() {
    for seed in [0, 1, 2] {
        let s = generate(&GeneratorParams {
            seed,
            ..GeneratorParams::default()
        })
        .expect("generates")
        .scenario;
        let mut opts = RunOptions::for_scenario(&s);
        opts.mcts.max_iterations = Some(20);
        opts.calibration_size = 60;
        let plan = planner::online::OnlinePlanner::new(&s, &CpuBackend, opts)
            .and_then(|mut p| p.initial_plan())
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(
            plan.eta.is_finite() && plan.respects_poset,
            "seed {seed}: {plan:?}"
        );
    }
}

/// Samples `count` trajectories of target `m`.
fn walks(s: &Scenario, m: usize, steps: usize, count: usize) -> Vec<Trajectory> {
    TrajectoryModel::new(s, m, s.params.dt, steps).sample_many(11, count)
}

fn in_workspace(s: &Scenario, tr: &Trajectory) -> bool {
    tr.iter().all(|p| s.workspace.contains(p))
}

fn avoids_obstacles(s: &Scenario, tr: &Trajectory) -> bool {
    tr.windows(2).all(|w| {
        s.obstacles
            .iter()
            .all(|o| !segment_hits_polygon(&w[0], &w[1], &o.polygon))
    })
}

#[test]
fn generated_ground_walks_stay_in_the_park_and_off_the_obstacles() {
    for seed in 0..6 {
        let s = generate(&params(seed, 0.9, 80.0, 0.4))
            .expect("generates")
            .scenario;
        for m in 0..s.targets.len() {
            if s.targets[m].is_static() {
                continue;
            }
            for tr in walks(&s, m, 400, 25) {
                assert!(in_workspace(&s, &tr), "seed {seed} target {m}");
                if s.targets[m].mobility == Mobility::Ground {
                    assert!(avoids_obstacles(&s, &tr), "seed {seed} target {m}");
                }
            }
        }
    }
}

/// A scene around one graph target: `motion` is the target's motion table body.
fn graph_scene(mobility: &str, motion: &str) -> String {
    format!(
        r#"name = "graph-test"
[workspace]
min = [0.0, 0.0]
max = [600.0, 600.0]

[[obstacles]]
name = "block"
polygon = [[260.0, 260.0], [340.0, 260.0], [340.0, 340.0], [260.0, 340.0]]

[[robot_types]]
name = "G"
max_speed = 10.0
mobility = "ground"
actions = ["look"]

[[robots]]
name = "G1"
type = "G"
position = [20.0, 20.0]

[[targets]]
name = "a"
kind = "antelope"
mobility = "{mobility}"

[targets.motion]
{motion}

[[collaborations]]
name = "watch"
actions = ["look"]
duration = 5.0

[[tasks]]
name = "w"
formula = "F watch_a"
"#
    )
}

/// From (100, 300) to a junction west of the block, then north (weight 1), east below the
/// block (weight 2, two edges) or south (weight 1).
const BRANCHES: &str = r#"model = "graph"
speed = 8.0
speed_spread = 0.2
waypoint_noise = WAYPOINT_NOISE
region_radius = 5.0
pause_probability = PAUSE
pause_duration = [4.0, 8.0]
start = "home"
nodes = [
    { name = "home", position = [100.0, 300.0] },
    { name = "junction", position = [200.0, 300.0] },
    { name = "north", position = [200.0, 500.0] },
    { name = "corner", position = [200.0, 200.0] },
    { name = "east", position = [500.0, 200.0] },
    { name = "south", position = [200.0, 60.0] },
]
edges = [
    { from = "home", to = "junction" },
    { from = "junction", to = "north", weight = 1.0 },
    { from = "junction", to = "corner", weight = 2.0 },
    { from = "corner", to = "east" },
    { from = "junction", to = "south", weight = 1.0 },
]"#;

fn branches(noise: f64, pause: f64) -> Scenario {
    let motion = BRANCHES
        .replace("WAYPOINT_NOISE", &format!("{noise:?}"))
        .replace("PAUSE", &format!("{pause:?}"));
    Scenario::from_toml_str(&graph_scene("ground", &motion), "branches.toml").expect("loads")
}

#[test]
fn walks_take_each_branch_with_its_probability() {
    let s = branches(5.0, 0.0);
    let g = graph(&s, 0);
    let ends = ["north", "east", "south"].map(|name| {
        g.nodes
            .iter()
            .find(|n| n.name == name)
            .map(|n| n.position)
            .expect("node")
    });
    let count = 1200;
    let mut hits = [0usize; 3];
    for tr in walks(&s, 0, 200, count) {
        let last = tr.last().expect("steps");
        let (k, d) = ends
            .iter()
            .enumerate()
            .map(|(k, e)| (k, (e - last).norm()))
            .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
        assert!(
            d < 40.0,
            "walk ended at {last:?}, far from every terminal node"
        );
        hits[k] += 1;
    }
    for (k, want) in [0.25, 0.5, 0.25].into_iter().enumerate() {
        let share = hits[k] as f64 / count as f64;
        assert!(
            (share - want).abs() < 0.08,
            "branch {k}: {share} vs {want} ({hits:?})"
        );
    }
}

/// The longest run of equal consecutive positions before the walk's final rest.
fn longest_pause(tr: &Trajectory) -> usize {
    let last = *tr.last().expect("steps");
    let arrive = tr
        .iter()
        .position(|p| (p - last).norm() < 1e-9)
        .unwrap_or(tr.len());
    let mut best = 0;
    let mut run = 0;
    for w in tr[..arrive].windows(2) {
        run = if (w[1] - w[0]).norm() < 1e-9 {
            run + 1
        } else {
            0
        };
        best = best.max(run);
    }
    best
}

#[test]
fn walks_pause_only_when_told_and_keep_clear_of_obstacles() {
    let never = branches(30.0, 0.0);
    for tr in walks(&never, 0, 200, 200) {
        assert_eq!(longest_pause(&tr), 0, "paused with pause_probability = 0");
        assert!(in_workspace(&never, &tr) && avoids_obstacles(&never, &tr));
    }
    let always = branches(30.0, 1.0);
    for tr in walks(&always, 0, 200, 200) {
        // Pauses of 4-8 s at 1 s steps: at least 3 repeated positions.
        assert!(
            longest_pause(&tr) >= 3,
            "no pause with pause_probability = 1"
        );
        assert!(in_workspace(&always, &tr) && avoids_obstacles(&always, &tr));
    }
    // Heavy noise around the block: every leg still avoids it.
    let noisy = branches(120.0, 0.3);
    for tr in walks(&noisy, 0, 200, 300) {
        assert!(in_workspace(&noisy, &tr) && avoids_obstacles(&noisy, &tr));
    }
}

/// Loads `text` and returns the error's text, with the 1-based line of `needle` in `text`.
fn error_at(text: &str, needle: &str) -> (String, usize) {
    let e = Scenario::from_toml_str(text, "bad.toml").expect_err("refused");
    let line = text
        .lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("{needle:?} not in the scene"))
        + 1;
    (e.to_string(), line)
}

#[test]
fn bad_graphs_are_located_errors() {
    let good = BRANCHES
        .replace("WAYPOINT_NOISE", "5.0")
        .replace("PAUSE", "0.2");
    Scenario::from_toml_str(&graph_scene("ground", &good), "good.toml").expect("the base loads");

    // (text to replace, replacement, the line the error points at, field, message)
    let cases = [
        (
            "{ from = \"corner\", to = \"east\" }",
            "{ from = \"corner\", to = \"est\" }",
            "to = \"est\"",
            "targets[0].motion.edges[3].to",
            "unknown node \"est\"",
        ),
        (
            "{ from = \"junction\", to = \"north\", weight = 1.0 }",
            "{ from = \"junction\", to = \"north\", weight = 0.0 }",
            "weight = 0.0",
            "targets[0].motion.edges[1].weight",
            "positive",
        ),
        (
            "{ from = \"junction\", to = \"south\", weight = 1.0 }",
            "{ from = \"junction\", to = 9, weight = 1.0 }",
            "to = 9",
            "targets[0].motion.edges[4].to",
            "out of range",
        ),
        // The block lies between the corner and a node moved behind it.
        (
            "{ name = \"east\", position = [500.0, 200.0] }",
            "{ name = \"east\", position = [420.0, 380.0] }",
            "{ from = \"corner\", to = \"east\" }",
            "targets[0].motion.edges[3]",
            "crosses obstacle \"block\"",
        ),
        (
            "pause_probability = 0.2",
            "pause_probability = nan",
            "pause_probability = nan",
            "targets[0].motion.pause_probability",
            "[0, 1]",
        ),
        (
            "pause_duration = [4.0, 8.0]",
            "pause_duration = [4.0, 8.0]\nwaypoints = [[1.0, 1.0], [2.0, 2.0]]",
            "waypoints =",
            "targets[0].motion.waypoints",
            "not a field of motion model \"graph\"",
        ),
    ];
    for (from, to, needle, field, message) in cases {
        assert!(good.contains(from), "{from}");
        let text = graph_scene("ground", &good.replacen(from, to, 1));
        let (e, line) = error_at(&text, needle);
        assert!(
            e.contains("bad.toml")
                && e.contains(&format!(":{line}:"))
                && e.contains(field)
                && e.contains(message),
            "want {field} at line {line} ({message}): {e}"
        );
    }

    // A terminal that cannot be reached: the walk from the start cycles for ever.
    let cyclic = r#"model = "graph"
speed = 5.0
nodes = [
    { name = "p", position = [100.0, 100.0] },
    { name = "q", position = [150.0, 100.0] },
    { name = "end", position = [500.0, 500.0] },
]
edges = [
    { from = "p", to = "q" },
    { from = "q", to = "p" },
]"#;
    let (e, line) = error_at(&graph_scene("air", cyclic), "{ name = \"p\"");
    assert!(
        e.contains(&format!(":{line}:"))
            && e.contains("targets[0].motion.nodes[0]")
            && e.contains("no terminal node"),
        "{e}"
    );
    // A terminal off the walk: no node leads to it.
    let stray = cyclic.replace("{ from = \"q\", to = \"p\" },", "");
    let (e, line) = error_at(&graph_scene("air", &stray), "{ name = \"end\"");
    assert!(
        e.contains(&format!(":{line}:"))
            && e.contains("targets[0].motion.nodes[2]")
            && e.contains("cannot be reached from the start"),
        "{e}"
    );
}

/// The generator's missions put a proposition that one task negates into another task
/// (`order-x-y` forbids `monitor_y` that `m-y` makes true; `pre-x` forbids `film_x` that
/// `f-x` makes true). The tasks share one word, so the planner must order such subtasks across
/// tasks: every online run in the simulated world completes with every task, each judged from
/// its release on, accepted.
#[test]
fn online_runs_on_generated_scenes_satisfy_every_task_on_the_one_word() {
    let mut clashing = 0;
    for seed in [3, 4, 5, 6] {
        let s = generate(&GeneratorParams {
            seed,
            ..GeneratorParams::default()
        })
        .expect("generates")
        .scenario;
        let mut mission = Mission::default();
        for task in &s.tasks {
            mission
                .release(&s, &task.name, &task.formula, task.release, task.priority)
                .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        }
        let across = mission
            .precedence
            .iter()
            .filter(|&&(a, b)| mission.subtasks[a].task != mission.subtasks[b].task)
            .count();
        clashing += usize::from(across > 0);
        let mut opts = RunOptions::for_scenario(&s);
        opts.mcts.max_iterations = Some(20);
        opts.calibration_size = 60;
        let steps = planner::experiments::world_steps(&s, &opts);
        let mut world = planner::online::SimWorld::new(&s, seed, steps, Vec::new())
            .with_execution(opts.execution);
        let report = planner::online::OnlinePlanner::new(&s, &CpuBackend, opts)
            .and_then(|mut p| p.run(&mut world, &mut |_| {}))
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(
            report.subtasks_completed, report.subtasks_total,
            "seed {seed}"
        );
        assert!(report.trace_accepted, "seed {seed}: {:?}", report.executed);
    }
    assert!(
        clashing >= 2,
        "only {clashing} of the scenes have tasks that clash"
    );
}
