//! The reference semantics of rollout, stepwise plan simulation and CVaR.
//!
//! Both backends implement exactly this file; the WGSL in `shaders/` mirrors it line by line.
//!
//! **Simulation.** Subtasks are executed in assignment order (each robot does its subtasks in
//! the order they were appended to its local plan). Time is discretised at the problem's `dt`:
//! a robot that is free at `free` at position `p` reaches target `m` at the first step time
//! `t_h ≥ free` with `d(p, Y_m(t_h)) ≤ v·(t_h − free) + proximity`, where `d` is the straight
//! distance for UAVs and the obstacle-aware distance for ground robots (every such comparison
//! with the margin of [`TIE`], so that no decision hangs on the last bit of a division or a
//! square root, which a GPU may round differently); it moves at max speed
//! toward where the target is, and then stays with the target. Past the end of the track the
//! target rests at its last position. A subtask starts when every robot of its group has arrived
//! (collaborators wait, a solo robot never waits for anyone), when its predecessors have
//! started (≼), not before its earliest start, and outside the intervals of exclusive subtasks
//! already scheduled (≠). It lasts its duration; its robots are then free at the target's
//! position at the end time.
//!
//! **Execution.** That is the *plan model*: the rollout, the greedy group choice and the
//! nominal schedule use it on the predicted paths. When a plan is *executed* (in every sampled
//! world of Eval, and in an open-loop execution in a true world) the problem's [`Execution`]
//! decides how robots reach a moving target. Under `Rendezvous` (the default) a robot knows
//! only the forecast: it heads for the rendezvous point of the plan model (the predicted
//! position at the predicted arrival), reaching it `proximity` early, and from there meets
//! the actual target by the arrival rule above, started at that point and time; with a
//! sensing radius, a robot on a straight leg (a UAV, or a ground robot that sees the
//! rendezvous) pursues from the first step at which the actual target is within the radius of
//! where it is on the leg (a ground robot around obstacles senses only at the rendezvous). Under
//! `Intercept` it meets the actual target by the arrival rule from where it is, as if it knew
//! that target's future. Under `Pursuit` (what the simulated world does with a `GoTo`) it
//! pursues the actual target as it is observed: every step it moves at full speed toward
//! where the target is at the start of the step ([`pursuit_step`]: straight, or along the
//! shortest path around obstacles on the ground), and it arrives at the first step at which
//! it is within proximity; a pursuer lags a step behind, so it closes only on a target that
//! moves less than the proximity in a step. The same model runs in both places, so under a
//! perfect forecast a plan's Eval value is its realised makespan.
//!
//! **Samples.** Sample `s` of target `m` is `Ŷ_m(h) + G_m(h)·o[s][m] + r_{s,m}(h)`: one offset
//! `o` per sample and target, uniform in the unit disc, and an optional residual path `r` (a
//! deviation per step; see [`Problem::residual_paths`]). The planner uses one or the other per
//! target: disc offsets keep each sampled path inside the conformal region with a deviation
//! that grows with the region; residual paths are calibration errors of the predictor that
//! stayed inside the region, so samples err the way the predictor does (mostly along track).
//! All plans share the samples (common random numbers).
//!
//! **Sharing.** A robot's leg to its rendezvous depends on the forecast alone, so the CPU
//! computes it once for all samples of a plan where the robot starts it from the same state
//! ([`LegCache`], a pure cache). The WGSL, which replays every plan from the planning time,
//! reads each robot's first leg from a table the host computes once per problem
//! (`first_legs`) and computes the others in every sample, with the same results.
//!
//! **Metric.** Per sample, the weighted average over subtasks of `end − t0` (or, with
//! [`Problem::tasks`], over tasks of their completion: the last end of their subtasks); over
//! samples, CVaR_α by the fractional tail estimator.

use rayon::prelude::*;

use crate::obstacle_map::{FAR, MAX_NODES, ObstacleMap, PathsFrom};
pub use crate::problem::Sample;
use crate::problem::{
    Assignment, Execution, MAX_ROBOTS, MAX_SUBTASKS, PlanRequest, Problem, ProblemError,
    RobotState, RolloutOrder, TargetTrack,
};

/// How far a device's η (CVaR), mean and nominal makespan of a plan may be from the CPU
/// reference's, relative: `|device − cpu| ≤ ETA_TOLERANCE · max(|cpu|, |device|, 1)`, with the
/// same completed assignment. See ARCHITECTURE.md, "GPU parity".
pub const ETA_TOLERANCE: f32 = 1e-4;

/// The relative margin of every decision taken on a value that a division or a square root
/// fed (2^-16, about 1.5e-5): such a decision must not hang on the last bits, since a device
/// may round division to within 2.5 ulp and sqrt loosely (Vulkan), where the CPU rounds
/// correctly. Each comparison moves its boundary by [`slack`] of the magnitudes involved, the
/// same way here and in the WGSL (which reads this constant from `layout::wgsl_prelude`):
///
/// - a step index from a time (`⌈(free − t0)/dt⌉`): `free` counts as `free − slack(free)`, so
///   a free time at (or a few ulp past) a step time starts at that step ([`first_step`]);
///   the step nearest a time rounds `t + slack(t)` ([`step_of`]);
/// - a distance against a bound (`d ≤ reach` in the arrival rule, `d ≤ proximity` in
///   pursuit, `d ≤ sensing radius`): the bound is widened by `TIE` of the magnitudes of the
///   bound and the coordinates measured to or from (what rounding a position can be off by):
///   [`widened`], and in the arrival rule `reach + TIE·(1 + |p.x| + |p.y| + reach)`;
/// - a time before a time (`t < reached` on the way to a rendezvous): `t < reached −
///   slack(reached)`;
/// - the earliest start among groups and ready subtasks: a candidate replaces the best only
///   when it is [`clearly_earlier`] (ties within the margin keep the first);
/// - an exclusive interval is overlapped only by more than [`slack`] of its start;
/// - the next corner of a pursuit: the first node (by index) whose path is within the margin
///   of the shortest.
///
/// The exact ties that hand-written scenes are full of (scene-1: 680 m = 5·134 m + 10 m, a
/// robot within proximity at exactly a step) then sit well inside the margin, and a device
/// and the CPU disagree only where a value falls within a few ulp of a moved boundary, which
/// no round number does.
pub const TIE: f32 = 1.0 / 65536.0;

/// The margin of a decision on a value of magnitude `|x|`: [`TIE`]`·|x|`, at least `TIE` (and
/// finite for an infinite `x`).
pub fn slack(x: f32) -> f32 {
    TIE * x.abs().clamp(1.0, f32::MAX)
}

/// `bound` widened by the margin of a distance to `q` compared with it: [`TIE`] of
/// `1 + |bound| + |q.x| + |q.y|` (at least the bound's and the coordinates' magnitude, what
/// rounding a position can be off by; a sum, not a max, as it is on the arrival rule's hot
/// path). See [`TIE`].
pub fn widened(bound: f32, q: [f32; 2]) -> f32 {
    bound + TIE * (((1.0 + bound.abs()) + q[0].abs()) + q[1].abs())
}

/// Whether `a` is earlier than `b` by more than the margin ([`slack`] of `b`): how the
/// earliest-start scans compare starts (`b` may be +∞: any finite `a` is then earlier).
pub fn clearly_earlier(a: f32, b: f32) -> bool {
    a < b - slack(b)
}

/// The first step index at or after `free` (clamped at 0), with `free` taken `slack(free)`
/// early (see [`TIE`]): `⌈(free − slack(free) − t0)/dt⌉`.
pub fn first_step(problem: &Problem, free: f32) -> usize {
    ceil_index(((free - slack(free)) - problem.t0) / problem.dt)
}

/// One round of the PCG hash (Jarzynski & Olano 2020): a good 32-bit mixer, cheap in WGSL.
pub fn pcg_hash(x: u32) -> u32 {
    let state = x.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Counter-based random stream: the `k`-th draw depends only on the seed and `k`.
#[derive(Debug, Clone, Copy)]
pub struct Stream {
    key: u32,
    counter: u32,
}

impl Stream {
    /// A stream for `seed`.
    pub fn new(seed: u32) -> Stream {
        Stream {
            key: pcg_hash(seed),
            counter: 0,
        }
    }

    /// Next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        let v = pcg_hash(self.key ^ pcg_hash(self.counter));
        self.counter = self.counter.wrapping_add(1);
        v
    }

    /// Uniform in [0, 1) with 24 bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform index in `0..n` (`n ≥ 1`).
    pub fn below(&mut self, n: u32) -> u32 {
        ((self.next_f32() * n as f32) as u32).min(n - 1)
    }
}

/// Execution state while a plan is simulated.
#[derive(Debug, Clone)]
pub struct SimState {
    /// Position of each robot when it is next free.
    pub position: [[f32; 2]; MAX_ROBOTS],
    /// Time each robot is next free.
    pub free_at: [f32; MAX_ROBOTS],
    /// Start time of each scheduled subtask.
    pub start: [f32; MAX_SUBTASKS],
    /// End time of each scheduled subtask.
    pub end: [f32; MAX_SUBTASKS],
    /// Bitset of scheduled subtasks.
    pub scheduled: u64,
}

impl SimState {
    /// The state at the planning time.
    pub fn initial(problem: &Problem) -> SimState {
        let mut s = SimState {
            position: [[0.0; 2]; MAX_ROBOTS],
            free_at: [0.0; MAX_ROBOTS],
            start: [0.0; MAX_SUBTASKS],
            end: [0.0; MAX_SUBTASKS],
            scheduled: 0,
        };
        for (n, r) in problem.robots.iter().enumerate() {
            s.position[n] = r.position;
            s.free_at[n] = r.free_at.max(problem.t0);
        }
        s
    }
}

/// Position of target `m` at step `h` (clamped to the track) in sample `sample`.
pub fn target_at(problem: &Problem, m: usize, h: usize, sample: Sample) -> [f32; 2] {
    track_at(&problem.targets[m], h, sample)
}

fn track_at(track: &TargetTrack, h: usize, sample: Sample) -> [f32; 2] {
    let h = h.min(track.path.len() - 1);
    let (p, g, o) = (track.path[h], track.radius[h], sample.offset);
    let q = [p[0] + g * o[0], p[1] + g * o[1]];
    match sample.residual {
        Some(r) => [q[0] + r[h][0], q[1] + r[h][1]],
        None => q,
    }
}

/// The step index nearest to time `t`, clamped to the track; `t` is taken `slack(t)` late, so
/// that a time halfway between two steps rounds up on every device (see [`TIE`]).
pub fn step_of(problem: &Problem, t: f32) -> usize {
    let h = (((t + slack(t)) - problem.t0) / problem.dt).round();
    if h <= 0.0 {
        0
    } else {
        (h as usize).min(problem.steps().saturating_sub(1))
    }
}

/// Travel distance for robot `r` from `from` to `q` (obstacle-aware for ground robots).
fn travel(r: &RobotState, from: &Option<PathsFrom>, p: [f32; 2], q: [f32; 2]) -> f32 {
    match from {
        Some(paths) if r.ground => paths.distance(q),
        _ => crate::obstacle_map::distance(p, q),
    }
}

/// Whether `travel` to `q` is at most `reach`, once the straight distance is known to be.
fn travel_within(r: &RobotState, from: &Option<PathsFrom>, q: [f32; 2], reach: f32) -> bool {
    match from {
        Some(paths) if r.ground => paths.within(q, reach),
        _ => true,
    }
}

/// Earliest time robot `n` (free at `free` at `p`) reaches target `m` in sample `sample`.
pub fn arrival(
    problem: &Problem,
    n: usize,
    p: [f32; 2],
    free: f32,
    m: usize,
    sample: Sample,
) -> f32 {
    let r = &problem.robots[n];
    arrival_on(
        problem,
        &problem.targets[m],
        r,
        &sources(problem, r, p),
        p,
        free,
        sample,
    )
}

/// Obstacle distances from `p` (built lazily, on the first blocked segment) when robot `r`
/// travels on the ground among obstacles.
fn sources<'a>(problem: &'a Problem, r: &RobotState, p: [f32; 2]) -> Option<PathsFrom<'a>> {
    (r.ground && !problem.obstacles.edges.is_empty()).then(|| problem.obstacles.paths_from(p))
}

/// When robot `n` (free at `free` at `p`) reaches target `m` in an executed world with sample
/// `sample` (see the module notes on execution).
pub fn executed_arrival(
    problem: &Problem,
    n: usize,
    p: [f32; 2],
    free: f32,
    m: usize,
    sample: Sample,
) -> f32 {
    executed_arrival_via(problem, n, p, free, m, sample, || {
        rendezvous(problem, n, p, free, m)
    })
}

/// [`executed_arrival`] with the leg to the rendezvous from `leg` (found, or taken from a
/// cache), asked for under [`Execution::Rendezvous`] only.
#[allow(clippy::too_many_arguments)]
fn executed_arrival_via(
    problem: &Problem,
    n: usize,
    p: [f32; 2],
    free: f32,
    m: usize,
    sample: Sample,
    leg: impl FnOnce() -> Leg,
) -> f32 {
    match problem.execution {
        Execution::Intercept => arrival(problem, n, p, free, m, sample),
        Execution::Rendezvous => meet(problem, n, m, sample, p, free, leg()),
        Execution::Pursuit => pursued_arrival(problem, n, p, free, m, sample),
    }
}

/// Most corners a robot turns within one step of [`pursuit_step`].
pub const MAX_CORNERS_PER_STEP: usize = 4;

/// Where a robot at `x` is `dt` later when it pursues `goal` (the target where it was seen at
/// the start of the step) at `speed`: straight for a UAV or a ground robot that sees `goal`,
/// otherwise along its shortest path around the obstacles, turning at most
/// [`MAX_CORNERS_PER_STEP`] corners in the step; it stops at `goal` when that is nearer
/// than the step. The one motion rule of [`Execution::Pursuit`], for Eval and for the
/// simulated world alike.
pub fn pursuit_step(
    map: &ObstacleMap,
    ground: bool,
    speed: f32,
    dt: f32,
    x: [f32; 2],
    goal: [f32; 2],
) -> [f32; 2] {
    pursuit_step_with(map, ground, speed, dt, x, goal, &mut GoalPaths::default())
}

/// The node distances from the last goal a pursuit went around obstacles to (a pure cache:
/// a target at rest keeps its goal from step to step).
#[derive(Debug, Clone, Default)]
struct GoalPaths(Option<([u32; 2], Box<[f32; MAX_NODES]>)>);

impl GoalPaths {
    /// `map.from_source(goal).to_node`, found once per goal.
    fn distances(&mut self, map: &ObstacleMap, goal: [f32; 2]) -> &[f32; MAX_NODES] {
        let key = [goal[0].to_bits(), goal[1].to_bits()];
        if self.0.as_ref().is_some_and(|(seen, _)| *seen != key) {
            self.0 = None;
        }
        &self
            .0
            .get_or_insert_with(|| (key, Box::new(map.from_source(goal).to_node)))
            .1
    }
}

/// [`pursuit_step`] with the goal's node distances from `paths`.
fn pursuit_step_with(
    map: &ObstacleMap,
    ground: bool,
    speed: f32,
    dt: f32,
    x: [f32; 2],
    goal: [f32; 2],
    paths: &mut GoalPaths,
) -> [f32; 2] {
    let mut left = speed * dt;
    let mut x = x;
    let around = ground && !map.edges.is_empty();
    for _ in 0..MAX_CORNERS_PER_STEP {
        let waypoint = if around && !map.visible(x, goal) {
            next_corner(map, paths.distances(map, goal), x).unwrap_or(goal)
        } else {
            goal
        };
        let d = crate::obstacle_map::distance(x, waypoint);
        if d > left {
            let f = left / d;
            return [
                x[0] + (waypoint[0] - x[0]) * f,
                x[1] + (waypoint[1] - x[1]) * f,
            ];
        }
        left -= d;
        x = waypoint;
        if waypoint == goal {
            break;
        }
    }
    x
}

/// The first corner of the shortest path from `x` to a goal whose node distances are
/// `to_node`: of the nodes `u` that `x` sees (other than where `x` is), the first (by index)
/// whose `|x u| + to_node[u]` is within [`slack`] of the least (symmetric obstacles give
/// paths of equal length, which rounding must not choose between). None: `x` sees no node
/// that leads to the goal. (The WGSL scans the nodes in order; here they are tried by
/// increasing length, so that the first one visible gives the least and few visibility tests
/// are made: the same node.)
fn next_corner(map: &ObstacleMap, to_node: &[f32; MAX_NODES], x: [f32; 2]) -> Option<[f32; 2]> {
    let count = map.nodes.len().min(MAX_NODES);
    let mut total = [FAR; MAX_NODES];
    for (u, &node) in map.nodes.iter().enumerate().take(count) {
        let first = crate::obstacle_map::distance(x, node);
        if first > CORNER_REACHED {
            total[u] = first + to_node[u];
        }
    }
    // The shortest candidate left (the first on ties), until one is visible.
    loop {
        let (u, &best) = total[..count]
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))?;
        if !(best < FAR) {
            return None;
        }
        if map.visible(x, map.nodes[u]) {
            // A node before `u` within the margin of its length, if one is visible (those
            // shorter than `u` are not: they were tried first).
            let limit = best + slack(best);
            let tied = (0..u).find(|&w| total[w] <= limit && map.visible(x, map.nodes[w]));
            return Some(map.nodes[tied.unwrap_or(u)]);
        }
        total[u] = FAR;
    }
}

/// A robot this near a corner is at it (it turns there rather than heading for it again), m.
pub const CORNER_REACHED: f32 = 1e-3;

/// Most steps of a pursuit of a target at rest that Eval takes as one (see
/// [`pursued_arrival`]).
pub const PURSUIT_MAX_JUMP: usize = 8;

/// Most steps a pursuit runs past the end of the target's track (where the target rests) before
/// the robot is taken to have arrived: far more than any reachable rest point needs.
pub const PURSUIT_STEPS_PAST_TRACK: usize = 1 << 16;

/// Under [`Execution::Pursuit`]: the first step time from `free` at which robot `n`, pursuing
/// target `m` of `sample` from `p`, is within proximity of it (see [`pursuit_step`]).
fn pursued_arrival(
    problem: &Problem,
    n: usize,
    p: [f32; 2],
    free: f32,
    m: usize,
    sample: Sample,
) -> f32 {
    let r = &problem.robots[n];
    let track = &problem.targets[m];
    let (t0, dt, prox) = (problem.t0, problem.dt, problem.proximity);
    let end = track.path.len().saturating_add(PURSUIT_STEPS_PAST_TRACK);
    let mut h = first_step(problem, free);
    let mut x = p;
    let mut paths = GoalPaths::default();
    let step = r.speed * dt;
    while h < end {
        let y = track_at(track, h, sample);
        let d = crate::obstacle_map::distance(x, y);
        let prox = widened(prox, y);
        if d <= prox {
            break;
        }
        // While the target stands still the robot heads the same way step after step, so
        // those steps are taken as one, as long as they cannot bring it within proximity
        // (its straight distance shrinks by at most a step's travel per step).
        let mut jump = 1;
        let safe = (d - prox) / step;
        while jump < PURSUIT_MAX_JUMP
            && ((jump + 1) as f32) < safe
            && track_at(track, h + jump, sample) == y
        {
            jump += 1;
        }
        let span = dt * jump as f32;
        x = pursuit_step_with(
            &problem.obstacles,
            r.ground,
            r.speed,
            span,
            x,
            y,
            &mut paths,
        );
        h += jump;
    }
    t0 + h as f32 * dt
}

/// A robot's leg to its rendezvous under [`Execution::Rendezvous`]: it depends on the forecast
/// alone, not on the sampled world, so the samples of one plan can share it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Leg {
    /// The rendezvous point: the planned position at the planned arrival.
    pub(crate) q: [f32; 2],
    /// When the robot is within proximity of `q`.
    pub(crate) reached: f32,
    /// Whether the robot may sense the target on the way: a sensing radius is set and the leg
    /// is straight (a UAV, or a ground robot that sees `q`).
    pub(crate) senses: bool,
}

/// Robot `n`'s leg (free at `free` at `p`) to its rendezvous with target `m`.
fn rendezvous(problem: &Problem, n: usize, p: [f32; 2], free: f32, m: usize) -> Leg {
    let plan = problem
        .plan_tracks
        .as_ref()
        .map_or(&problem.targets[m], |t| &t[m]);
    rendezvous_on(problem, plan, n, p, free)
}

/// Every robot's leg to its rendezvous with every target (robot-major) from its state at the
/// planning time, on the forecast `problem.targets`, with that state's free time: what the
/// first arrival of a robot computes in every sample of every plan. The GPU kernels read
/// these instead of computing them again (the device holds no plan tracks).
#[cfg(feature = "wgpu")]
pub(crate) fn first_legs(problem: &Problem) -> Vec<(f32, Leg)> {
    let initial = SimState::initial(problem);
    (0..problem.robots.len())
        .flat_map(|n| {
            let (p, free) = (initial.position[n], initial.free_at[n]);
            (problem.targets.iter())
                .map(move |track| (free, rendezvous_on(problem, track, n, p, free)))
        })
        .collect()
}

/// [`rendezvous`] on the forecast `plan` of the target.
fn rendezvous_on(problem: &Problem, plan: &TargetTrack, n: usize, p: [f32; 2], free: f32) -> Leg {
    let r = &problem.robots[n];
    let src = sources(problem, r, p);
    let planned = arrival_on(problem, plan, r, &src, p, free, Sample::NONE);
    let q = track_at(plan, step_of(problem, planned), Sample::NONE);
    let reached = free + (travel(r, &src, p, q) - problem.proximity).max(0.0) / r.speed;
    let senses = problem.sensing_radius > 0.0 && (!r.ground || problem.obstacles.visible(p, q));
    Leg { q, reached, senses }
}

/// When robot `n`, on `leg` from `p` (free at `free`), meets the actual target `m` of
/// `sample`: from where it senses it on the way, or else from the rendezvous.
fn meet(
    problem: &Problem,
    n: usize,
    m: usize,
    sample: Sample,
    p: [f32; 2],
    free: f32,
    leg: Leg,
) -> f32 {
    let r = &problem.robots[n];
    let sensed = if leg.senses {
        sensed_on_the_way(problem, r, m, sample, p, leg.q, free, leg.reached)
    } else {
        None
    };
    match sensed {
        Some((x, t)) => arrival(problem, n, x, t, m, sample),
        None => arrival(problem, n, leg.q, leg.reached, m, sample),
    }
}

/// The legs of one plan's robots, shared by its samples: for each robot, the leg of its first
/// arrival in the part of the plan being executed, keyed by that assignment and the robot's
/// state (compared bit for bit). A robot whose state there is the same in every sample (one
/// the prefix left alone) finds its leg once per plan instead of once per sample. A pure
/// cache: what it returns is what [`executed_arrival`] computes. One cache serves the samples
/// of one sequence of assignments from one prefix (the index names the assignment).
#[derive(Debug, Clone)]
pub struct LegCache {
    /// Per robot: the key of its first leg and the leg.
    first: Vec<Option<(LegKey, Leg)>>,
}

/// What a robot's leg depends on besides the forecast: the assignment's index (which names
/// the target), the robot's position and its free time, as bits.
type LegKey = (u32, [u32; 2], u32);

impl LegCache {
    /// An empty cache for `problem`'s robots.
    pub fn new(problem: &Problem) -> LegCache {
        LegCache {
            first: vec![None; problem.robots.len()],
        }
    }

    /// [`executed_arrival`] for robot `n` in assignment `i` of the part being executed.
    #[allow(clippy::too_many_arguments)]
    fn executed_arrival(
        &mut self,
        problem: &Problem,
        i: usize,
        n: usize,
        p: [f32; 2],
        free: f32,
        m: usize,
        sample: Sample,
    ) -> f32 {
        executed_arrival_via(problem, n, p, free, m, sample, || {
            let key: LegKey = (i as u32, [p[0].to_bits(), p[1].to_bits()], free.to_bits());
            match self.first[n] {
                Some((first, leg)) if first == key => leg,
                slot => {
                    let leg = rendezvous(problem, n, p, free, m);
                    if slot.is_none() {
                        self.first[n] = Some((key, leg));
                    }
                    leg
                }
            }
        })
    }
}

/// Where and when a robot heading from `p` (free at `free`) for the rendezvous `q` (within
/// proximity at `reached`) first has the actual target `m` within the sensing radius, at a
/// step before `reached`, on a straight leg (see [`Leg::senses`]) along which it moves at full
/// speed. None: it senses the target at the rendezvous.
#[allow(clippy::too_many_arguments)]
fn sensed_on_the_way(
    problem: &Problem,
    r: &RobotState,
    m: usize,
    sample: Sample,
    p: [f32; 2],
    q: [f32; 2],
    free: f32,
    reached: f32,
) -> Option<([f32; 2], f32)> {
    let radius = problem.sensing_radius;
    let track = &problem.targets[m];
    let (t0, dt, v) = (problem.t0, problem.dt, r.speed);
    let leg = crate::obstacle_map::distance(p, q);
    let mut h = first_step(problem, free);
    let before = reached - slack(reached);
    // Step by step until the rendezvous, jumping while the target is far out of range: the
    // gap closes by at most `(v + max_speed)·dt` a step.
    loop {
        let t = t0 + h as f32 * dt;
        if !(t < before) {
            return None;
        }
        let along = if leg > 0.0 {
            (v * (t - free) / leg).min(1.0)
        } else {
            1.0
        };
        let x = [p[0] + (q[0] - p[0]) * along, p[1] + (q[1] - p[1]) * along];
        let y = track_at(track, h, sample);
        let d = crate::obstacle_map::distance(x, y);
        let radius = widened(radius, y);
        if d <= radius {
            return Some((x, t));
        }
        h = h.saturating_add(steps_to_jump(d - radius, v + track.max_speed, dt));
    }
}

/// How many steps a loop may jump when a gap of `gap` (> 0) closes by at most `closing·dt` a
/// step: the steps it jumps over (with one to spare against rounding) cannot close it.
fn steps_to_jump(gap: f32, closing: f32, dt: f32) -> usize {
    let steps_apart = gap / (closing * dt);
    if steps_apart >= 2.0 {
        steps_apart as usize - 1 // truncation is floor for a positive number
    } else {
        1
    }
}

/// `x.ceil().max(0.0) as usize`, without a call to `ceilf` (the arrival rule's hot path).
fn ceil_index(x: f32) -> usize {
    if !(x > 0.0) {
        return 0;
    }
    let whole = x as usize;
    // Below 2^24 `whole` is exact as an f32; above it every f32 is a whole number.
    if (whole as f32) < x { whole + 1 } else { whole }
}

/// The arrival rule on `track` (`src`: obstacle distances from `p` for a ground robot).
fn arrival_on(
    problem: &Problem,
    track: &TargetTrack,
    r: &RobotState,
    src: &Option<PathsFrom>,
    p: [f32; 2],
    free: f32,
    sample: Sample,
) -> f32 {
    let steps = track.path.len();
    let (t0, dt, prox, v) = (problem.t0, problem.dt, problem.proximity, r.speed);
    let first = first_step(problem, free);
    // Step by step, jumping ahead whenever the target is out of straight reach: the gap can
    // close by at most `(v + max_speed)·dt` a step (the target moves at most `max_speed`), so
    // the steps jumped over (with one step to spare against rounding) cannot be the answer.
    // The reach is widened by the margin of `TIE`: TIE of `1 + |p.x| + |p.y| + reach` (at the
    // boundary `d ≈ reach`, so this covers the rounding of `d` and of the start point; the
    // start point's part is found once).
    let scale = (1.0 + p[0].abs()) + p[1].abs();
    let mut h = first;
    while h < steps {
        let t = t0 + h as f32 * dt;
        let q = track_at(track, h, sample);
        let reach = v * (t - free) + prox;
        let reach = reach + TIE * (scale + reach);
        let d = crate::obstacle_map::distance(p, q);
        if d <= reach {
            if travel_within(r, src, q, reach) {
                return t;
            }
            h += 1;
        } else {
            h = h.saturating_add(steps_to_jump(d - reach, v + track.max_speed, dt));
        }
    }
    // Past the track the target rests at its last position.
    let last = steps.saturating_sub(1);
    let q = track_at(track, last, sample);
    let d = travel(r, src, p, q);
    let t_last = t0 + last as f32 * dt;
    (free + ((d - prox).max(0.0)) / v).max(t_last).max(free)
}

/// Start time of subtask `j` once its group's last robot arrives at `latest_arrival`, given
/// precedence and exclusion against what `state` has scheduled (an exclusive interval counts
/// as overlapped only when the subtask would end more than [`slack`] past its start).
pub fn start_time(problem: &Problem, state: &SimState, j: usize, latest_arrival: f32) -> f32 {
    let s = &problem.subtasks[j];
    let mut start = s.earliest_start.max(latest_arrival);
    let mut preds = s.predecessors;
    while preds != 0 {
        let i = preds.trailing_zeros() as usize;
        start = start.max(state.start[i]);
        preds &= preds - 1;
    }
    // Push past every overlapping exclusive interval until none overlaps.
    let exclusive = s.exclusive & state.scheduled;
    loop {
        let mut moved = false;
        let mut rest = exclusive;
        while rest != 0 {
            let i = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            // Touching within the margin is not overlapping (see `TIE`).
            if start < state.end[i] && start + s.duration > state.start[i] + slack(state.start[i]) {
                start = state.end[i];
                moved = true;
            }
        }
        if !moved {
            return start;
        }
    }
}

/// Schedules assignment `a` by the plan model on the forecast, updating `state`.
pub fn apply(problem: &Problem, state: &mut SimState, a: Assignment) {
    schedule(
        problem,
        state,
        a,
        |_| Sample::NONE,
        |n, p, free, m, sample| arrival(problem, n, p, free, m, sample),
    );
}

/// Schedules assignment `a` as executed (the problem's [`Execution`]) in the sampled world
/// whose target `m` is `sample_of(m)`, updating `state`.
pub fn apply_executed<'p>(
    problem: &'p Problem,
    state: &mut SimState,
    a: Assignment,
    sample_of: &dyn Fn(usize) -> Sample<'p>,
) {
    schedule(problem, state, a, sample_of, |n, p, free, m, sample| {
        executed_arrival(problem, n, p, free, m, sample)
    });
}

/// [`apply_executed`] in sample world `s` for assignment `i` of the part being executed, with
/// the plan's shared legs.
fn apply_executed_sharing(
    problem: &Problem,
    state: &mut SimState,
    i: usize,
    a: Assignment,
    s: usize,
    legs: &mut LegCache,
) {
    schedule(
        problem,
        state,
        a,
        |m| problem.sample(s, m),
        |n, p, free, m, sample| legs.executed_arrival(problem, i, n, p, free, m, sample),
    );
}

/// Schedules `a` with `arrive(n, position, free, target, sample)` as the arrival rule, in the
/// world whose target `m` is `sample_of(m)`.
fn schedule<'p>(
    problem: &'p Problem,
    state: &mut SimState,
    a: Assignment,
    sample_of: impl Fn(usize) -> Sample<'p>,
    mut arrive: impl FnMut(usize, [f32; 2], f32, usize, Sample<'p>) -> f32,
) {
    let j = a.subtask as usize;
    let m = problem.subtasks[j].target as usize;
    let sample = sample_of(m);
    let mut latest = problem.t0;
    for n in problem.group_members(a.group) {
        latest = latest.max(arrive(n, state.position[n], state.free_at[n], m, sample));
    }
    let start = start_time(problem, state, j, latest);
    let end = start + problem.subtasks[j].duration;
    let at_end = target_at(problem, m, step_of(problem, end), sample);
    for n in problem.group_members(a.group) {
        state.position[n] = at_end;
        state.free_at[n] = end;
    }
    state.start[j] = start;
    state.end[j] = end;
    state.scheduled |= 1 << j;
}

/// The objective of a fully scheduled state: the weighted average of `end − t0` over all
/// subtasks, or, when the problem has [`Problem::tasks`], over its tasks of their completion.
pub fn average_makespan(problem: &Problem, state: &SimState) -> f32 {
    objective(problem, |j| state.end[j])
}

/// The objective for subtask ends `end_of(j)`: the weighted average of `end − t0` over the
/// subtasks, or over the problem's tasks of `max(floor, ends of their subtasks) − t0`. It is
/// increasing in every end, so lower bounds on the ends give a lower bound on it.
pub fn objective(problem: &Problem, end_of: impl Fn(usize) -> f32) -> f32 {
    let (mut sum, mut weights) = (0.0f32, 0.0f32);
    if problem.tasks.is_empty() {
        for (j, s) in problem.subtasks.iter().enumerate() {
            sum += s.weight * (end_of(j) - problem.t0);
            weights += s.weight;
        }
    } else {
        for task in &problem.tasks {
            let mut end = task.floor;
            let mut rest = task.subtasks;
            while rest != 0 {
                end = end.max(end_of(rest.trailing_zeros() as usize));
                rest &= rest - 1;
            }
            sum += task.weight * (end - problem.t0);
            weights += task.weight;
        }
    }
    if weights > 0.0 { sum / weights } else { 0.0 }
}

/// Schedule of a (partial) plan on the predicted paths (no sample offset).
pub fn nominal_schedule(problem: &Problem, assigned: &[Assignment]) -> SimState {
    let mut state = SimState::initial(problem);
    for &a in assigned {
        apply(problem, &mut state, a);
    }
    state
}

/// Schedule of a plan as executed in the world `problem.targets` describes (no sample
/// offset): with [`Problem::plan_tracks`] set to the forecast, an open-loop execution.
pub fn executed_schedule(problem: &Problem, assigned: &[Assignment]) -> SimState {
    let mut state = SimState::initial(problem);
    for &a in assigned {
        apply_executed(problem, &mut state, a, &|_| Sample::NONE);
    }
    state
}

/// Completes `plan` with the ε-greedy rollout of [`Problem::rollout`]:
/// - `Uniform`: the next subtask is drawn uniformly among the ready ones; with probability ε
///   its group is drawn uniformly among the feasible groups, otherwise the group that can
///   start it earliest on the predicted paths is taken (the first one on ties, ties within
///   the margin of [`TIE`] included);
/// - `Earliest`: with probability ε a ready subtask and then one of its groups are drawn
///   uniformly; otherwise the ready subtask and group that start earliest on the predicted
///   paths are taken (the lowest subtask, then the first group, on ties within the margin).
pub fn rollout(problem: &Problem, plan: &PlanRequest) -> Vec<Assignment> {
    let mut state = nominal_schedule(problem, &plan.assigned);
    rollout_from(problem, plan, &mut state, &GroupRuns::new(problem))
}

/// Where each run of groups sharing a first robot ends. A subtask's groups are listed as
/// combinations of its capable robots in ascending order (each group's members ascending), so
/// the groups that share their first robot sit together; when that robot alone arrives too
/// late for a group to beat the best start so far, the earliest-start scan skips its whole
/// run. (Any group order is correct: runs are then just shorter.)
#[derive(Debug, Clone)]
pub struct GroupRuns {
    /// Per group g: one past the last group of g's subtask, from g on, whose first member is
    /// g's.
    end: Vec<u32>,
}

impl GroupRuns {
    /// The runs of `problem`'s groups.
    pub fn new(problem: &Problem) -> GroupRuns {
        let mut end = vec![0u32; problem.groups.len()];
        for s in &problem.subtasks {
            let range = s.group_start as usize..(s.group_start + s.group_count) as usize;
            let mut next = range.end as u32;
            for g in range.clone().rev() {
                if g + 1 < range.end && problem.groups[g + 1].first() != problem.groups[g].first() {
                    next = g as u32 + 1;
                }
                end[g] = next;
            }
        }
        GroupRuns { end }
    }

    /// One past the last group of group `g`'s run (see [`GroupRuns`]).
    pub fn end(&self, g: usize) -> u32 {
        self.end[g]
    }
}

/// [`rollout`] from `state`, the nominal schedule of `plan.assigned`; leaves `state` the
/// nominal schedule of the completed assignment.
fn rollout_from(
    problem: &Problem,
    plan: &PlanRequest,
    state: &mut SimState,
    runs: &GroupRuns,
) -> Vec<Assignment> {
    let mut rng = Stream::new(plan.seed);
    let mut out = plan.assigned.clone();
    let mut arrivals = ArrivalCache::new(problem);
    let all = if problem.subtasks.len() == 64 {
        u64::MAX
    } else {
        (1u64 << problem.subtasks.len()) - 1
    };
    while state.scheduled != all {
        let mut ready = 0u64;
        let mut rest = all & !state.scheduled;
        while rest != 0 {
            let j = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            if problem.subtasks[j].predecessors & !state.scheduled == 0 {
                ready |= 1 << j;
            }
        }
        if ready == 0 {
            break; // a precedence cycle (an R-poset has none): stop, never spin
        }
        let uniform_group = |rng: &mut Stream, j: usize| {
            let s = &problem.subtasks[j];
            s.group_start + rng.below(s.group_count)
        };
        let (j, group) = match problem.rollout {
            RolloutOrder::Uniform => {
                let j = nth_set_bit(ready, rng.below(ready.count_ones()));
                let group = if rng.next_f32() < problem.epsilon {
                    uniform_group(&mut rng, j)
                } else {
                    earliest_start(problem, state, j, &mut arrivals, runs).1
                };
                (j, group)
            }
            RolloutOrder::Earliest => {
                if rng.next_f32() < problem.epsilon {
                    let j = nth_set_bit(ready, rng.below(ready.count_ones()));
                    (j, uniform_group(&mut rng, j))
                } else {
                    earliest_ready(problem, state, ready, &mut arrivals, runs)
                }
            }
        };
        let a = Assignment {
            subtask: j as u16,
            group,
        };
        apply(problem, state, a);
        arrivals.forget(problem, a.group);
        out.push(a);
    }
    out
}

fn nth_set_bit(mut mask: u64, n: u32) -> usize {
    for _ in 0..n {
        mask &= mask - 1;
    }
    mask.trailing_zeros() as usize
}

/// Each robot's arrival at each target from its state in a rollout's nominal schedule,
/// computed on first use and forgotten when the robot is assigned (only the members of an
/// assigned group change state).
struct ArrivalCache {
    targets: usize,
    /// `robot × targets + target` → arrival (NaN: not computed).
    at: Vec<f32>,
}

impl ArrivalCache {
    fn new(problem: &Problem) -> ArrivalCache {
        let targets = problem.targets.len();
        ArrivalCache {
            targets,
            at: vec![f32::NAN; problem.robots.len() * targets],
        }
    }

    /// Robot `n`'s arrival at target `m` from its state in `state`.
    fn get(&mut self, problem: &Problem, state: &SimState, n: usize, m: usize) -> f32 {
        let slot = &mut self.at[n * self.targets + m];
        if slot.is_nan() {
            *slot = arrival(
                problem,
                n,
                state.position[n],
                state.free_at[n],
                m,
                Sample::NONE,
            );
        }
        *slot
    }

    /// Forgets the arrivals of group `g`'s members (their state changed).
    fn forget(&mut self, problem: &Problem, g: u32) {
        for n in problem.group_members(g) {
            self.at[n * self.targets..(n + 1) * self.targets].fill(f32::NAN);
        }
    }
}

/// The earliest start of subtask `j` on the predicted paths and the group giving it: the
/// groups in order, each replacing the best so far only when it starts [`clearly_earlier`]
/// (so ties within the margin keep the first); +∞ and the first group when no group can
/// start it. `runs` are `problem`'s group runs.
fn earliest_start(
    problem: &Problem,
    state: &SimState,
    j: usize,
    arrivals: &mut ArrivalCache,
    runs: &GroupRuns,
) -> (f32, u32) {
    let s = &problem.subtasks[j];
    let m = s.target as usize;
    let mut best = (f32::INFINITY, s.group_start);
    // The latest arrival of the best group so far. `start_time` never decreases as the latest
    // arrival grows (it is the earliest conflict-free start from there, see
    // `start_time_is_monotone_in_the_arrival`), so a group whose last robot arrives no earlier
    // cannot start earlier, and its start is not computed.
    // And a group whose first robot alone arrives no earlier is skipped with every group of
    // its run (see `GroupRuns`).
    let mut best_latest = f32::INFINITY;
    let mut g = s.group_start;
    while g < s.group_start + s.group_count {
        let members = &problem.groups[g as usize];
        let first = members.first().map_or(problem.t0, |&n| {
            problem.t0.max(arrivals.get(problem, state, n as usize, m))
        });
        if first >= best_latest {
            g = runs.end[g as usize];
            continue;
        }
        let mut latest = first;
        for &n in members.iter().skip(1) {
            latest = latest.max(arrivals.get(problem, state, n as usize, m));
        }
        if latest < best_latest {
            let start = start_time(problem, state, j, latest);
            if clearly_earlier(start, best.0) {
                best = (start, g);
                best_latest = latest;
            }
        }
        g += 1;
    }
    best
}

/// The ready subtask (of the bitset `ready`, not empty) and group that start earliest on the
/// predicted paths: the lowest such subtask, with its group, where a later subtask replaces
/// the best so far only when it starts [`clearly_earlier`].
fn earliest_ready(
    problem: &Problem,
    state: &SimState,
    ready: u64,
    arrivals: &mut ArrivalCache,
    runs: &GroupRuns,
) -> (usize, u32) {
    let first = ready.trailing_zeros() as usize;
    let (mut start, g) = earliest_start(problem, state, first, arrivals, runs);
    let mut best = (first, g);
    let mut rest = ready & (ready - 1);
    while rest != 0 {
        let j = rest.trailing_zeros() as usize;
        rest &= rest - 1;
        let (s, g) = earliest_start(problem, state, j, arrivals, runs);
        if clearly_earlier(s, start) {
            start = s;
            best = (j, g);
        }
    }
    best
}

/// The CVaR estimator's k = α·z (at least the smallest normal f32) and ⌊k⌋ clamped to z, in the
/// f32 arithmetic the kernels repeat.
pub fn cvar_tail(alpha: f32, z: usize) -> (f32, usize) {
    let k = (alpha * z as f32).max(f32::MIN_POSITIVE);
    (k, (k.floor() as usize).min(z))
}

/// How many of the largest losses the CVaR of z losses reads: the ⌊k⌋ of the tail and, when
/// some are left, the one whose fraction completes it.
pub fn cvar_tail_len(alpha: f32, z: usize) -> usize {
    let (_, whole) = cvar_tail(alpha, z);
    if whole < z { whole + 1 } else { z }
}

/// CVaR_α of `losses` by the fractional tail estimator: with the losses sorted in decreasing
/// order and k = α·z, `[Σ_{i≤⌊k⌋} L_i + (k − ⌊k⌋)·L_{⌊k⌋+1}] / k`, summed largest first.
/// Reorders `losses`: only the tail it reads is sorted (a top-k selection, so large z costs
/// O(z + k log k)).
pub fn cvar(losses: &mut [f32], alpha: f32) -> f32 {
    if losses.is_empty() {
        return 0.0;
    }
    let tail = cvar_tail_len(alpha, losses.len());
    if tail < losses.len() {
        losses.select_nth_unstable_by(tail - 1, |a, b| b.total_cmp(a));
    }
    losses[..tail].sort_by(|a, b| b.total_cmp(a));
    tail_mean(&losses[..tail], alpha, losses.len())
}

/// The fractional-tail estimate over `largest`, the [`cvar_tail_len`] largest of z losses in
/// decreasing order (or as many of any z losses' largest: the result then bounds their CVaR
/// from below, as the sum grows with every term and f32 addition is monotone).
fn tail_mean(largest: &[f32], alpha: f32, z: usize) -> f32 {
    let (k, whole) = cvar_tail(alpha, z);
    let mut sum: f32 = largest[..whole].iter().sum();
    if whole < z {
        sum += (k - whole as f32) * largest[whole];
    }
    sum / k
}

/// The average makespan in sample world `s` of `rest` executed from `start`; `legs` is shared
/// by the samples of one `rest` from one prefix.
fn executed_loss(
    problem: &Problem,
    start: &SimState,
    s: usize,
    rest: &[Assignment],
    legs: &mut LegCache,
) -> f32 {
    let mut state = start.clone();
    for (i, &a) in rest.iter().enumerate() {
        apply_executed_sharing(problem, &mut state, i, a, s, legs);
    }
    average_makespan(problem, &state)
}

/// The result of simulating one plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOutcome {
    /// The completed assignment.
    pub assignment: Vec<Assignment>,
    /// CVaR_α of the sampled average makespan (η).
    pub cvar: f32,
    /// Mean of the sampled average makespan.
    pub mean: f32,
    /// Average makespan on the predicted paths (no offsets).
    pub nominal: f32,
}

/// The schedules after a prefix of assignments that several plans share: the nominal one and
/// one per sample, as executed. Simulating those plans from here gives exactly what
/// simulating each from the start gives, without replaying the prefix for each.
#[derive(Debug, Clone)]
pub struct PrefixStates {
    /// The prefix.
    assigned: Vec<Assignment>,
    nominal: SimState,
    samples: Vec<SimState>,
}

impl PrefixStates {
    /// The schedules after `prefix`.
    pub fn new(problem: &Problem, prefix: &[Assignment]) -> PrefixStates {
        let start = SimState::initial(problem);
        PrefixStates {
            assigned: Vec::new(),
            samples: vec![start.clone(); problem.samples as usize],
            nominal: start,
        }
        .extended(problem, prefix)
    }

    /// The schedules after this prefix followed by `more`: what `new` gives for the longer
    /// prefix, without replaying this one.
    pub fn extended(&self, problem: &Problem, more: &[Assignment]) -> PrefixStates {
        let samples = self
            .samples
            .par_iter()
            .enumerate()
            .map_init(
                || LegCache::new(problem),
                |legs, (s, start)| {
                    let mut state = start.clone();
                    for (i, &a) in more.iter().enumerate() {
                        apply_executed_sharing(problem, &mut state, i, a, s, legs);
                    }
                    state
                },
            )
            .collect();
        let mut nominal = self.nominal.clone();
        for &a in more {
            apply(problem, &mut nominal, a);
        }
        let mut assigned = self.assigned.clone();
        assigned.extend_from_slice(more);
        PrefixStates {
            assigned,
            nominal,
            samples,
        }
    }
}

/// Rollout + z-sample evaluation + CVaR for one plan: the unit of work of every backend.
pub fn simulate_plan(problem: &Problem, plan: &PlanRequest) -> PlanOutcome {
    let runs = GroupRuns::new(problem);
    simulate_plan_after(problem, plan, &PrefixStates::new(problem, &[]), &runs)
}

/// The rollout's completion of `plan` from `prefix` and its nominal schedule (the plan's
/// assignment must start with the prefix; debug builds check).
fn completed_after(
    problem: &Problem,
    plan: &PlanRequest,
    prefix: &PrefixStates,
    runs: &GroupRuns,
) -> (Vec<Assignment>, SimState) {
    debug_assert!(plan.assigned.starts_with(&prefix.assigned));
    let mut nominal_state = prefix.nominal.clone();
    for &a in &plan.assigned[prefix.assigned.len()..] {
        apply(problem, &mut nominal_state, a);
    }
    let assignment = rollout_from(problem, plan, &mut nominal_state, runs);
    (assignment, nominal_state)
}

/// [`simulate_plan`] for a plan whose assignment starts with the prefix of `prefix` (the
/// caller guarantees it; debug builds check), with `problem`'s group runs.
pub fn simulate_plan_after(
    problem: &Problem,
    plan: &PlanRequest,
    prefix: &PrefixStates,
    runs: &GroupRuns,
) -> PlanOutcome {
    let (assignment, nominal_state) = completed_after(problem, plan, prefix, runs);
    let done = prefix.assigned.len();
    let mut legs = LegCache::new(problem);
    let mut losses: Vec<f32> = (prefix.samples.iter().enumerate())
        .map(|(s, start)| executed_loss(problem, start, s, &assignment[done..], &mut legs))
        .collect();
    outcome(problem, assignment, &nominal_state, &mut losses)
}

/// The outcome of a completed `assignment` whose nominal schedule is `nominal_state` and whose
/// losses in the samples, in sample order, are `losses` (reordered in place by the CVaR).
fn outcome(
    problem: &Problem,
    assignment: Vec<Assignment>,
    nominal_state: &SimState,
    losses: &mut [f32],
) -> PlanOutcome {
    let mean = losses.iter().sum::<f32>() / losses.len().max(1) as f32;
    // The rollout left the nominal schedule of the whole assignment.
    let nominal = average_makespan(problem, nominal_state);
    let cvar = cvar(losses, problem.alpha);
    PlanOutcome {
        assignment,
        cvar,
        mean,
        nominal,
    }
}

/// A bar a batch of plans must pass: only whether each plan's CVaR is below `cutoff` matters
/// to the caller (a local search comparing neighbours with the plan it is at), so a plan shown
/// to be at least that may be left unfinished.
#[derive(Debug, Clone, PartialEq)]
pub struct Screen {
    /// Plans whose CVaR is at least this need no exact value.
    pub cutoff: f32,
    /// The order to simulate the samples in, the most telling first (the plan searched from's
    /// worst samples, say); empty: sample order. A permutation of `0..z` otherwise.
    pub order: Vec<u32>,
}

impl Screen {
    /// Checks the order against a problem of `samples` samples: empty, or a permutation.
    pub fn validate(&self, samples: u32) -> Result<(), ProblemError> {
        if self.order.is_empty() {
            return Ok(());
        }
        let mut seen = vec![false; samples as usize];
        let permutation = self.order.len() == seen.len()
            && self.order.iter().all(|&s| {
                seen.get_mut(s as usize)
                    .is_some_and(|x| !std::mem::replace(x, true))
            });
        if permutation {
            Ok(())
        } else {
            Err(ProblemError::Inconsistent(format!(
                "a screen's sample order must be a permutation of the {samples} samples"
            )))
        }
    }
}

/// What a screened simulation found for one plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Screened {
    /// The exact outcome, or None when the plan's CVaR was shown to be at least the cutoff.
    pub outcome: Option<PlanOutcome>,
    /// How many samples were simulated.
    pub samples: u32,
}

/// The average makespan of `assigned` (complete) in every sample world, as executed.
pub fn sample_losses(problem: &Problem, assigned: &[Assignment]) -> Vec<f32> {
    let start = SimState::initial(problem);
    (0..problem.samples as usize)
        .into_par_iter()
        .map_init(
            || LegCache::new(problem),
            |legs, s| executed_loss(problem, &start, s, assigned, legs),
        )
        .collect()
}

/// The samples by decreasing `losses` (ties: lower index first): a [`Screen::order`].
pub fn worst_first(losses: &[f32]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..losses.len() as u32).collect();
    order.sort_by(|&a, &b| losses[b as usize].total_cmp(&losses[a as usize]));
    order
}

/// [`simulate_plan_after`] under `screen`: the samples run in the screen's order, and the plan
/// is left once the losses simulated so far show its CVaR to be at least the cutoff. The CVaR
/// only grows with any loss, so the fractional-tail sum of the largest losses known (summed
/// in the same order, with the same f32 roundings) is a lower bound on it. An outcome that
/// is returned is exactly [`simulate_plan_after`]'s.
pub fn simulate_plan_screened(
    problem: &Problem,
    plan: &PlanRequest,
    prefix: &PrefixStates,
    runs: &GroupRuns,
    screen: &Screen,
) -> Screened {
    let (assignment, nominal_state) = completed_after(problem, plan, prefix, runs);
    let z = prefix.samples.len();
    let done = prefix.assigned.len();
    let tail_len = cvar_tail_len(problem.alpha, z);
    // The largest losses so far, largest first.
    let mut tail: Vec<f32> = Vec::with_capacity(tail_len + 1);
    let mut losses = vec![0.0f32; z];
    let mut legs = LegCache::new(problem);
    for i in 0..z {
        let s = screen.order.get(i).map_or(i, |&s| s as usize);
        let loss = executed_loss(
            problem,
            &prefix.samples[s],
            s,
            &assignment[done..],
            &mut legs,
        );
        losses[s] = loss;
        let at = tail.partition_point(|&l| l >= loss);
        if at < tail_len {
            tail.insert(at, loss);
            tail.truncate(tail_len);
        }
        if tail.len() == tail_len
            && i + 1 < z
            && tail_mean(&tail, problem.alpha, z) >= screen.cutoff
        {
            return Screened {
                outcome: None,
                samples: i as u32 + 1,
            };
        }
    }
    Screened {
        outcome: Some(outcome(problem, assignment, &nominal_state, &mut losses)),
        samples: z as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cvar_matches_the_fractional_tail_formula() {
        // z = 50, α = 0.05 → k = 2.5: (L1 + L2 + 0.5·L3) / 2.5.
        let mut losses: Vec<f32> = (1..=50).map(|i| i as f32).collect();
        let expected = (50.0 + 49.0 + 0.5 * 48.0) / 2.5;
        assert!((cvar(&mut losses, 0.05) - expected).abs() < 1e-4);
        // α = 1 is the mean.
        let mut losses: Vec<f32> = vec![1.0, 2.0, 3.0, 6.0];
        assert!((cvar(&mut losses, 1.0) - 3.0).abs() < 1e-6);
        // α = 0.5 over 4 → k = 2: mean of the two largest.
        let mut losses: Vec<f32> = vec![6.0, 1.0, 3.0, 2.0];
        assert!((cvar(&mut losses, 0.5) - 4.5).abs() < 1e-6);
    }

    #[test]
    fn the_top_k_cvar_equals_the_cvar_of_a_full_sort() {
        // The reference before the top-k selection: sort everything, sum the tail.
        fn full_sort(losses: &[f32], alpha: f32) -> f32 {
            let mut v = losses.to_vec();
            v.sort_by(|a, b| b.total_cmp(a));
            let (k, whole) = cvar_tail(alpha, v.len());
            let mut sum: f32 = v[..whole].iter().sum();
            if whole < v.len() {
                sum += (k - whole as f32) * v[whole];
            }
            sum / k
        }
        let mut r = Stream::new(11);
        for case in 0..400u32 {
            let z = [1usize, 2, 3, 7, 50, 64, 100, 1000, 4096][case as usize % 9];
            let alpha = [0.01f32, 0.05, 0.1, 0.25, 0.5, 0.999, 1.0][case as usize % 7];
            // Coarse values, so that ties are common.
            let losses: Vec<f32> = (0..z)
                .map(|_| (r.next_f32() * 20.0).round() * 0.5)
                .collect();
            let want = full_sort(&losses, alpha);
            let got = cvar(&mut losses.clone(), alpha);
            assert_eq!(got.to_bits(), want.to_bits(), "z {z}, α {alpha}");
            assert!(cvar_tail_len(alpha, z) <= z);
        }
    }

    #[test]
    fn start_time_is_monotone_in_the_arrival() {
        // What lets `earliest_start` skip groups that arrive no earlier than the best one (and
        // runs of groups whose first robot does): on random problems, after random plan
        // prefixes (precedence and exclusion against what is scheduled), a later arrival never
        // gives an earlier start, and the pruned scan picks the group a full scan picks.
        use crate::testgen::{random_plans, random_problem, wide_problem};
        let mut r = Stream::new(5);
        let mut checked = 0;
        for seed in 0..60u32 {
            let mut problem = if seed % 10 == 9 {
                wide_problem(seed, 4)
            } else {
                random_problem(seed, 4)
            };
            if seed % 3 == 0 {
                // Groups out of combination order: the runs are shorter, the pick the same.
                for sub in &problem.subtasks {
                    let (a, n) = (sub.group_start as usize, sub.group_count as usize);
                    problem.groups[a..a + n].reverse();
                }
            }
            for plan in random_plans(&problem, seed, 6) {
                let mut state = SimState::initial(&problem);
                for &a in &plan.assigned {
                    apply(&problem, &mut state, a);
                }
                let runs = GroupRuns::new(&problem);
                let mut arrivals = ArrivalCache::new(&problem);
                for j in 0..problem.subtasks.len() {
                    if state.scheduled & (1 << j) != 0 {
                        continue;
                    }
                    let mut times: Vec<f32> =
                        (0..12).map(|_| problem.t0 + r.next_f32() * 200.0).collect();
                    times.sort_by(f32::total_cmp);
                    let starts: Vec<f32> = times
                        .iter()
                        .map(|&t| start_time(&problem, &state, j, t))
                        .collect();
                    assert!(
                        starts.windows(2).all(|w| w[0] <= w[1]),
                        "{times:?} → {starts:?}"
                    );
                    // The full scan, as `earliest_start` was before the pruning.
                    let sub = &problem.subtasks[j];
                    let mut full = (f32::INFINITY, sub.group_start);
                    for g in sub.group_start..sub.group_start + sub.group_count {
                        let latest = problem
                            .group_members(g)
                            .map(|n| arrivals.get(&problem, &state, n, sub.target as usize))
                            .fold(problem.t0, f32::max);
                        let start = start_time(&problem, &state, j, latest);
                        if clearly_earlier(start, full.0) {
                            full = (start, g);
                        }
                    }
                    let pruned = earliest_start(&problem, &state, j, &mut arrivals, &runs);
                    assert_eq!(pruned.0.to_bits(), full.0.to_bits());
                    assert_eq!(pruned.1, full.1, "seed {seed}, subtask {j}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000, "{checked} subtasks checked");
    }

    #[test]
    fn ceil_index_is_ceil_clamped_at_zero() {
        let mut r = Stream::new(3);
        let mut xs: Vec<f32> = vec![0.0, -0.0, -1.5, 0.5, 1.0, 1.0000001, 2.999_999_8, 3.0];
        xs.extend([
            f32::NAN,
            16_777_215.5,
            16_777_216.0,
            3.0e9,
            f32::MIN_POSITIVE,
        ]);
        xs.extend((0..10_000).map(|_| (r.next_f32() - 0.2) * 600.0));
        for x in xs {
            assert_eq!(ceil_index(x), x.ceil().max(0.0) as usize, "{x}");
        }
    }

    #[test]
    fn stream_is_deterministic_and_roughly_uniform() {
        let mut a = Stream::new(7);
        let mut b = Stream::new(7);
        let xs: Vec<f32> = (0..10_000).map(|_| a.next_f32()).collect();
        let ys: Vec<f32> = (0..10_000).map(|_| b.next_f32()).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f32>() / xs.len() as f32;
        assert!((mean - 0.5).abs() < 0.02, "mean {mean}");
        let mut c = Stream::new(8);
        assert_ne!(c.next_u32(), Stream::new(7).next_u32());
        assert!((0..1000).all(|_| c.below(3) < 3));
    }
}
