//! Converts the planner's model (scene, mission, robot states, forecasts) into the flat
//! [`gpu_rollouts::Problem`] that both rollout backends read.

use nalgebra::Point2;
use rand::{RngExt, SeedableRng};

use crate::mission::{Mission, SubtaskStatus};
use crate::predict::Forecast;
use crate::scene::{Mobility, Scenario};
use gpu_rollouts::{ObstacleMap, Problem, RobotState, SubtaskSpec, TargetTrack, TaskTerm};

/// Why a planning problem cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A subtask that no group of live robots can perform.
    #[error("infeasible: subtask `{proposition}` has no feasible robot group ({reason})")]
    Infeasible {
        /// Its proposition.
        proposition: String,
        /// Why.
        reason: String,
    },
    /// Too large for the rollout format.
    #[error("{0}")]
    Format(#[from] gpu_rollouts::ProblemError),
}

/// What the planner knows of a robot at the planning time.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSnapshot {
    /// Whether it is alive (failed robots receive nothing).
    pub alive: bool,
    /// When it is free for new work (now, or the end of its subtask in progress).
    pub free_at: f64,
    /// Where it will be when free.
    pub free_position: Point2<f64>,
}

/// A flat problem plus the maps back to the mission.
#[derive(Debug, Clone)]
pub struct PlanningProblem {
    /// The flat problem.
    pub problem: Problem,
    /// Problem subtask `j` is mission subtask `subtask_ids[j]`.
    pub subtask_ids: Vec<usize>,
    /// Group `g` as `(robot, action)` pairs, one per action of the collaboration.
    pub groups: Vec<Vec<(usize, String)>>,
    /// v*_m per target (max observed speed), for ζ.
    pub vstar: Vec<f32>,
    /// Seed its sample offsets were drawn from ([`BuildOptions::seed`]).
    pub seed: u64,
}

/// Obstacle map of a scene for ground travel (margin: a quarter of the proximity threshold).
pub fn obstacle_map(scenario: &Scenario) -> ObstacleMap {
    let polys: Vec<Vec<[f32; 2]>> = scenario
        .obstacles
        .iter()
        .map(|o| o.polygon.iter().map(|p| [p.x as f32, p.y as f32]).collect())
        .collect();
    ObstacleMap::new(&polys, (scenario.params.proximity * 0.25) as f32)
}

/// Every set of distinct robots that can perform `actions` (one robot per action), as
/// `(robot, action)` lists; `allowed` filters robots. Each set appears once.
pub fn enumerate_groups(
    scenario: &Scenario,
    actions: &[String],
    allowed: &dyn Fn(usize) -> bool,
) -> Vec<Vec<(usize, String)>> {
    let candidates: Vec<usize> = (0..scenario.robots.len())
        .filter(|&n| allowed(n) && actions.iter().any(|a| scenario.can_do(n, a)))
        .collect();
    let mut out = Vec::new();
    let mut chosen = Vec::new();
    combinations(&candidates, actions.len(), 0, &mut chosen, &mut |set| {
        if let Some(slots) = match_slots(scenario, actions, set) {
            out.push(slots);
        }
    });
    out
}

fn combinations(
    items: &[usize],
    k: usize,
    from: usize,
    chosen: &mut Vec<usize>,
    f: &mut dyn FnMut(&[usize]),
) {
    if chosen.len() == k {
        f(chosen);
        return;
    }
    for i in from..items.len() {
        if items.len() - i < k - chosen.len() {
            break;
        }
        chosen.push(items[i]);
        combinations(items, k, i + 1, chosen, f);
        chosen.pop();
    }
}

/// A perfect matching of `robots` to `actions`, if any (small sets: brute force over orders).
fn match_slots(
    scenario: &Scenario,
    actions: &[String],
    robots: &[usize],
) -> Option<Vec<(usize, String)>> {
    fn go(
        scenario: &Scenario,
        actions: &[String],
        robots: &[usize],
        used: &mut Vec<bool>,
        acc: &mut Vec<(usize, String)>,
    ) -> bool {
        let slot = acc.len();
        if slot == actions.len() {
            return true;
        }
        for (i, &n) in robots.iter().enumerate() {
            if !used[i] && scenario.can_do(n, &actions[slot]) {
                used[i] = true;
                acc.push((n, actions[slot].clone()));
                if go(scenario, actions, robots, used, acc) {
                    return true;
                }
                acc.pop();
                used[i] = false;
            }
        }
        false
    }
    let mut acc = Vec::new();
    go(
        scenario,
        actions,
        robots,
        &mut vec![false; robots.len()],
        &mut acc,
    )
    .then_some(acc)
}

/// The fastest a sampled target may move, m/s: its v* (the fastest it was seen to move, at
/// least its motion model's slowest speed) or the fastest speed of its motion model, whichever
/// is higher. Under a world faster than the model, v* follows what is seen.
pub fn sample_speed_cap(scenario: &Scenario, m: usize, forecast: &Forecast) -> f32 {
    let model = scenario.targets[m]
        .motion
        .speed_bounds()
        .map_or(0.0, |bounds| bounds.1);
    forecast.max_speed.max(model) as f32
}

/// Rewrites the deviations `residual` of a sample from the forecast `path` so that the sampled
/// positions `path[h] + residual[h]` never move more than `step` per step: a longer step is
/// shortened toward the uncapped position. Step 0 (now) is kept.
fn cap_sample_speed(path: &[[f32; 2]], residual: &mut [[f32; 2]], step: f32) {
    let at = |h: usize, r: &[[f32; 2]]| [path[h][0] + r[h][0], path[h][1] + r[h][1]];
    for h in 1..residual.len().min(path.len()) {
        let (from, to) = (at(h - 1, residual), at(h, residual));
        let d = [to[0] - from[0], to[1] - from[1]];
        let length = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if length > step {
            let k = step / length;
            let capped = [from[0] + d[0] * k, from[1] + d[1] * k];
            residual[h] = [capped[0] - path[h][0], capped[1] - path[h][1]];
        }
    }
}

/// Draws `samples × targets` offsets uniform in the unit disc from `seed`.
pub fn sample_offsets(seed: u64, samples: usize, targets: usize) -> Vec<[f32; 2]> {
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x5EED_0FF5_E75E_ED00);
    (0..samples * targets)
        .map(|_| {
            let r = rng.random::<f64>().sqrt();
            let th = rng.random::<f64>() * std::f64::consts::TAU;
            [(r * th.cos()) as f32, (r * th.sin()) as f32]
        })
        .collect()
}

/// The residual samples of a problem: for every sample of every target whose forecast
/// carries error paths, one of them drawn uniformly from `seed` (the same draws for every plan
/// of the search: common random numbers) and turned onto the forecast's heading (the paths
/// are kept in their own forecast's track frame). Those samples' disc offsets become zero, the paths
/// are padded to `steps` (step 0, now, deviates by nothing; past the forecast the last error
/// holds), and each target's speed bound is raised to cover its sampled paths. Returns the
/// drawn paths (each once) and the per-sample index, both empty when no forecast has paths.
///
/// A sampled target never moves faster than `speed_caps[m]` (see [`sample_speed_cap`]): an
/// error path measured on another trajectory, added to this forecast, can add up to speeds no
/// target of the scene reaches, and a pursuer that the feasibility rule (Remark 1) deemed fast
/// enough would then chase it to the end of the track. Where a step of the sum is longer than
/// the cap allows, the sample moves the cap's distance toward the summed position instead.
fn draw_residuals(
    seed: u64,
    forecasts: &[Forecast],
    offsets: &mut [[f32; 2]],
    tracks: &mut [TargetTrack],
    dt: f32,
    speed_caps: &[f32],
) -> (Vec<Vec<[f32; 2]>>, Vec<u32>) {
    if forecasts.iter().all(|f| f.residuals.is_empty()) {
        return (Vec::new(), Vec::new());
    }
    let targets = forecasts.len();
    let steps = tracks.first().map_or(0, |t| t.path.len());
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x2E51_D0A1_5A3D_0001);
    let mut index = vec![gpu_rollouts::NO_RESIDUAL; offsets.len()];
    let mut paths: Vec<Vec<[f32; 2]>> = Vec::new();
    let mut drawn: std::collections::BTreeMap<(usize, usize), u32> = Default::default();
    for (i, slot) in index.iter_mut().enumerate() {
        let m = i % targets;
        let choices = &forecasts[m].residuals;
        if choices.is_empty() {
            continue;
        }
        let pick = rng.random_range(0..choices.len());
        *slot = *drawn.entry((m, pick)).or_insert_with(|| {
            let errors = &choices[pick];
            let mut path = Vec::with_capacity(steps);
            path.push([0.0f32, 0.0]);
            let heading = forecasts[m].heading;
            path.extend(errors.iter().map(|e| {
                let e = crate::predict::residuals::to_world(*e, heading);
                [e.x as f32, e.y as f32]
            }));
            path.resize(steps, *path.last().unwrap_or(&[0.0, 0.0]));
            path.truncate(steps);
            cap_sample_speed(&tracks[m].path, &mut path, speed_caps[m] * dt);
            paths.push(path);
            (paths.len() - 1) as u32
        });
        offsets[i] = [0.0, 0.0];
    }
    for (&(m, _), &id) in &drawn {
        let (track, residual) = (&mut tracks[m], &paths[id as usize]);
        let at = |h: usize| {
            [
                track.path[h][0] + residual[h][0],
                track.path[h][1] + residual[h][1],
            ]
        };
        let mut top = track.max_speed;
        for h in 1..steps {
            top = top.max(gpu_rollouts::obstacle_map::distance(at(h - 1), at(h)) / dt);
        }
        track.max_speed = top;
    }
    (paths, index)
}

/// What a plan's makespan averages over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The weighted average over subtasks of their end (the planner's objective since the
    /// start, and what recordings made before this option replay with).
    #[default]
    Subtasks,
    /// The weighted average over tasks of their completion, the last end of their subtasks:
    /// the paper's T̄.
    Tasks,
}

named_variants!(Objective {
    Subtasks => "subtasks",
    Tasks => "tasks",
});

/// The objective's tasks over `pending` (problem subtask `j` is mission subtask
/// `pending[j]`): each mission task with a subtask there, weighted by its priority when
/// `weighted`, not complete before the end of its subtasks in progress (nor before `t0`).
fn task_terms(
    scenario: &Scenario,
    mission: &Mission,
    pending: &[usize],
    t0: f64,
    weighted: bool,
) -> Vec<TaskTerm> {
    let mut terms: std::collections::BTreeMap<usize, TaskTerm> = Default::default();
    for (j, &id) in pending.iter().enumerate() {
        let task = mission.subtasks[id].task;
        let weight = if weighted {
            mission.tasks[task].priority as f32
        } else {
            1.0
        };
        terms
            .entry(task)
            .or_insert(TaskTerm {
                weight,
                floor: t0 as f32,
                subtasks: 0,
            })
            .subtasks |= 1 << j;
    }
    for s in &mission.subtasks {
        if let (SubtaskStatus::InProgress { start, .. }, Some(term)) =
            (&s.status, terms.get_mut(&s.task))
        {
            let end = start + scenario.collaborations[s.collaboration].duration;
            term.floor = term.floor.max(end as f32);
        }
    }
    terms.into_values().collect()
}

/// Options for building a problem.
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// Planning time.
    pub t0: f64,
    /// Seed for the sample offsets (common random numbers of this search).
    pub seed: u64,
    /// Whether to use the CP radii (false: evaluate on Ŷ only, the NU baseline).
    pub use_regions: bool,
    /// Weigh subtasks by their task's priority (weighted makespan) instead of equally.
    pub weighted: bool,
    /// How robots reach their targets in the sampled worlds of Eval.
    pub execution: gpu_rollouts::Execution,
    /// What the makespan averages over.
    pub objective: Objective,
    /// How the search's rollouts pick the next subtask.
    pub rollout: gpu_rollouts::RolloutOrder,
}

/// Builds the flat problem over the mission's pending subtasks.
pub fn build(
    scenario: &Scenario,
    mission: &Mission,
    robots: &[RobotSnapshot],
    forecasts: &[Forecast],
    map: &ObstacleMap,
    opts: &BuildOptions,
) -> Result<PlanningProblem, PlanError> {
    build_for(
        scenario,
        mission,
        mission.pending(),
        robots,
        forecasts,
        map,
        opts,
    )
}

/// Builds the flat problem over `pending`, a subset of the mission's pending subtasks (the
/// online loop leaves out subtasks that wait for a target's first observation). A predecessor
/// outside `pending` that has not started must not precede any subtask of `pending`.
pub fn build_for(
    scenario: &Scenario,
    mission: &Mission,
    pending: Vec<usize>,
    robots: &[RobotSnapshot],
    forecasts: &[Forecast],
    map: &ObstacleMap,
    opts: &BuildOptions,
) -> Result<PlanningProblem, PlanError> {
    // Subtask sets are bit masks and the kernels size per-robot state to a limit: refuse
    // before building a problem past either.
    for (what, count, limit) in [
        ("robots", scenario.robots.len(), gpu_rollouts::MAX_ROBOTS),
        ("subtasks", pending.len(), gpu_rollouts::MAX_SUBTASKS),
    ] {
        if count > limit {
            return Err(gpu_rollouts::ProblemError::TooLarge { what, count, limit }.into());
        }
    }
    let p = &scenario.params;
    let index_of = |id: usize| pending.iter().position(|&x| x == id);
    let diag = (scenario.workspace.max - scenario.workspace.min).norm();
    let steps = forecasts
        .iter()
        .map(|f| f.path.len() + 1)
        .max()
        .unwrap_or(1);

    let vstar: Vec<f32> = forecasts.iter().map(|f| f.max_speed as f32).collect();
    let targets: Vec<TargetTrack> = forecasts
        .iter()
        .map(|f| track(scenario, f, steps, diag, opts.use_regions))
        .collect();

    let mut groups: Vec<Vec<(usize, String)>> = Vec::new();
    let mut masks: Vec<Vec<u32>> = Vec::new();
    let mut subtasks = Vec::with_capacity(pending.len());
    for &id in &pending {
        let st = &mission.subtasks[id];
        let collab = &scenario.collaborations[st.collaboration];
        let vm = vstar[st.target] as f64;
        let allowed = |n: usize| robots[n].alive && scenario.robot_type(n).max_speed > vm;
        let found = enumerate_groups(scenario, &collab.actions, &allowed);
        if found.is_empty() {
            let reason = if enumerate_groups(scenario, &collab.actions, &|n| robots[n].alive)
                .is_empty()
            {
                format!(
                    "no team of live robots can perform [{}]",
                    collab.actions.join(", ")
                )
            } else {
                format!(
                    "every capable team has a robot not faster than the target (v* = {vm:.2} m/s)"
                )
            };
            return Err(PlanError::Infeasible {
                proposition: st.proposition.clone(),
                reason,
            });
        }
        let group_start = groups.len() as u32;
        for g in &found {
            masks.push(gpu_rollouts::group_of(g.iter().map(|(n, _)| *n)));
        }
        let group_count = found.len() as u32;
        groups.extend(found);

        let mut predecessors = 0u64;
        let mut earliest = mission.tasks[st.task]
            .release
            .max(scenario.targets[st.target].appears_at)
            .max(opts.t0);
        for pred in mission.predecessors(id) {
            if let Some(j) = index_of(pred) {
                predecessors |= 1 << j;
            }
        }
        let mut exclusive = 0u64;
        for other in mission.exclusive_with(id) {
            match (&mission.subtasks[other].status, index_of(other)) {
                (_, Some(j)) => exclusive |= 1 << j,
                (SubtaskStatus::InProgress { start, .. }, None) => {
                    let end = start
                        + scenario.collaborations[mission.subtasks[other].collaboration].duration;
                    earliest = earliest.max(end);
                }
                _ => {}
            }
        }
        let weight = if opts.weighted {
            mission.tasks[st.task].priority
        } else {
            1.0
        };
        subtasks.push(SubtaskSpec {
            target: st.target as u32,
            duration: collab.duration as f32,
            weight: weight as f32,
            earliest_start: earliest as f32,
            predecessors,
            exclusive,
            group_start,
            group_count,
        });
    }

    let robot_states = scenario
        .robots
        .iter()
        .enumerate()
        .map(|(n, _)| RobotState {
            speed: scenario.robot_type(n).max_speed as f32,
            ground: scenario.robot_type(n).mobility == Mobility::Ground,
            position: [
                robots[n].free_position.x as f32,
                robots[n].free_position.y as f32,
            ],
            free_at: robots[n].free_at.max(opts.t0) as f32,
        })
        .collect();

    let mut targets = targets;
    let mut offsets = sample_offsets(opts.seed, p.samples as usize, forecasts.len());
    let speed_caps: Vec<f32> = (0..forecasts.len())
        .map(|m| sample_speed_cap(scenario, m, &forecasts[m]))
        .collect();
    let (residual_paths, sample_residuals) = draw_residuals(
        opts.seed,
        forecasts,
        &mut offsets,
        &mut targets,
        p.dt as f32,
        &speed_caps,
    );
    let problem = Problem {
        t0: opts.t0 as f32,
        dt: p.dt as f32,
        proximity: p.proximity as f32,
        robots: robot_states,
        subtasks,
        groups: masks,
        targets,
        obstacles: map.clone(),
        sample_offsets: offsets,
        samples: p.samples,
        alpha: p.alpha as f32,
        epsilon: p.epsilon as f32,
        execution: opts.execution,
        plan_tracks: None,
        sensing_radius: p.sensing_radius as f32,
        rollout: opts.rollout,
        residual_paths,
        sample_residuals,
        tasks: match opts.objective {
            Objective::Subtasks => Vec::new(),
            Objective::Tasks => task_terms(scenario, mission, &pending, opts.t0, opts.weighted),
        },
    };
    problem.validate()?;
    Ok(PlanningProblem {
        problem,
        subtask_ids: pending,
        groups,
        vstar,
        seed: opts.seed,
    })
}

/// The track of target `m`: its current position then the forecast, padded to `steps`.
fn track(
    scenario: &Scenario,
    f: &Forecast,
    steps: usize,
    diag: f64,
    use_regions: bool,
) -> TargetTrack {
    let mut path = Vec::with_capacity(steps);
    let mut radius = Vec::with_capacity(steps);
    // Step 0 is "now": the caller's forecast path starts one step ahead, so prepend its origin.
    path.push([f.origin.x as f32, f.origin.y as f32]);
    radius.push(0.0f32);
    for (h, p) in f.path.iter().enumerate() {
        path.push([p.x as f32, p.y as f32]);
        let g = if use_regions {
            f.radius.get(h).copied().unwrap_or(0.0)
        } else {
            0.0
        };
        radius.push(if g.is_finite() {
            g.min(diag) as f32
        } else {
            diag as f32
        });
    }
    while path.len() < steps {
        path.push(path[path.len() - 1]);
        radius.push(radius[radius.len() - 1]);
    }
    let dt = scenario.params.dt as f32;
    let mut max_speed = f.max_speed as f32;
    for h in 1..path.len() {
        let dp = gpu_rollouts::obstacle_map::distance(path[h - 1], path[h]);
        max_speed = max_speed.max((dp + (radius[h] - radius[h - 1]).abs()) / dt);
    }
    TargetTrack {
        path,
        radius,
        max_speed,
    }
}

#[cfg(test)]
mod tests {
    use super::{cap_sample_speed, draw_residuals};
    use crate::predict::Forecast;
    use gpu_rollouts::TargetTrack;
    use nalgebra::{Point2, Vector2};

    #[test]
    fn error_paths_turn_onto_the_forecast_heading() {
        // A forecast heading north at 1 m per step; the one error path, in its own track frame,
        // says "half a metre per step slower than forecast" (a target that slowed down).
        let steps = 6;
        let path: Vec<Point2<f64>> = (1..steps).map(|h| Point2::new(0.0, h as f64)).collect();
        let slower: Vec<Vector2<f64>> = (1..steps)
            .map(|h| Vector2::new(-0.5 * h as f64, 0.0))
            .collect();
        let forecast = |heading: Vector2<f64>| Forecast {
            origin: Point2::origin(),
            path: path.clone(),
            radius: vec![f64::INFINITY; steps - 1],
            max_speed: 1.0,
            residuals: vec![slower.clone().into()],
            heading,
        };
        let track = || TargetTrack {
            path: (0..steps).map(|h| [0.0, h as f32]).collect(),
            radius: vec![0.0; steps],
            max_speed: 1.0,
        };
        let draw = |f: Forecast| {
            let mut offsets = vec![[0.3f32, 0.3]; 2];
            let mut tracks = vec![track()];
            let (paths, index) = draw_residuals(9, &[f], &mut offsets, &mut tracks, 1.0, &[10.0]);
            assert_eq!(index, vec![0, 0], "both samples draw the only path");
            assert_eq!(
                offsets,
                vec![[0.0, 0.0]; 2],
                "residual samples take no disc offset"
            );
            paths[0].clone()
        };
        // Turned onto north, the slowdown is along the track: the sample stays on the y axis.
        let north = draw(forecast(Vector2::new(0.0, 1.0)));
        for (h, e) in north.iter().enumerate() {
            assert!(
                e[0].abs() < 1e-6 && (e[1] + 0.5 * h as f32).abs() < 1e-5,
                "{h}: {e:?}"
            );
        }
        // Kept in the world's frame (+x), the same path is a drift to the west.
        let world = draw(forecast(Vector2::x()));
        assert!((world[steps - 1][0] + 0.5 * (steps - 1) as f32).abs() < 1e-5);
        assert_eq!(world[steps - 1][1], 0.0);
    }

    fn step(a: [f32; 2], b: [f32; 2]) -> f32 {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
    }

    #[test]
    fn a_sample_never_outruns_the_cap_and_rejoins_its_uncapped_path() {
        // A forecast moving 3 m per step along x; the error path jumps 20 m sideways at step 2
        // and stays there (an error measured on another trajectory).
        let path: Vec<[f32; 2]> = (0..12).map(|h| [3.0 * h as f32, 0.0]).collect();
        let uncapped: Vec<[f32; 2]> = (0..12)
            .map(|h| if h >= 2 { [0.0, 20.0] } else { [0.0, 0.0] })
            .collect();
        let mut residual = uncapped.clone();
        cap_sample_speed(&path, &mut residual, 5.0);
        let at = |r: &[[f32; 2]], h: usize| [path[h][0] + r[h][0], path[h][1] + r[h][1]];
        assert_eq!(residual[0], [0.0, 0.0]);
        assert_eq!(residual[1], uncapped[1], "a step within the cap is kept");
        for h in 1..path.len() {
            assert!(
                step(at(&residual, h - 1), at(&residual, h)) <= 5.0 + 1e-4,
                "step {h}"
            );
        }
        assert!(
            step(at(&residual, 2), at(&uncapped, 2)) > 1.0,
            "the jump was shortened"
        );
        // Moving at the cap toward the uncapped positions, it catches up with them.
        assert!(step(at(&residual, 11), at(&uncapped, 11)) < 1e-3);
    }
}
