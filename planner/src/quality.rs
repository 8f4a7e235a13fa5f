//! The plan-quality benchmark: does planning with prediction and its uncertainty beat the
//! baselines on layouts nobody tuned for?
//!
//! A *cell* fixes the uncertainty knobs of the scenario generator ([`crate::scene::generate`]):
//! target speed as a fraction of the slowest capable robot, waypoint noise and speed spread.
//! Each cell runs `layouts` generated layouts (seeds fixed up front, the same in every cell) and
//! `worlds` sampled worlds per layout. Every method plans once at t = 0 on the same
//! observation and is executed open-loop in the same worlds, so differences are paired per
//! world. Statistics per method are pooled over layouts: the mean realised average makespan,
//! and the within-layout variance and CVaR₀.₀₅ over worlds (averaged over layouts; the spread
//! between layouts says nothing about a planner). Differences Ours − baseline get 95 % cluster
//! bootstrap intervals (layouts resampled with replacement; worlds stay with their layout).

use std::sync::atomic::{AtomicBool, Ordering};

use rand::{RngExt, SeedableRng};

use crate::baselines::Method;
use crate::experiments::{self, CompareOptions, Mode, Shard, T0Outcome};
use crate::online::RunOptions;
use crate::scene::{GeneratorParams, Scenario};
use gpu_rollouts::Backend;

/// One point of the uncertainty sweep.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cell {
    /// Short name, e.g. `v0.6-n40-s0.25`.
    pub name: String,
    /// Uncertainty level for plots (1 = least uncertain).
    pub level: usize,
    /// Target speed as a fraction of the slowest robot able to serve it.
    pub speed_fraction: f64,
    /// Waypoint noise σ, m.
    pub waypoint_noise: f64,
    /// Relative speed spread between trajectories.
    pub speed_spread: f64,
}

impl Cell {
    /// A cell with its derived name.
    pub fn new(level: usize, speed_fraction: f64, waypoint_noise: f64, speed_spread: f64) -> Cell {
        Cell {
            name: format!("v{speed_fraction}-n{waypoint_noise}-s{speed_spread}"),
            level,
            speed_fraction,
            waypoint_noise,
            speed_spread,
        }
    }

    /// The default sweep: speed fractions 0.3, 0.6 and 0.9 crossed with three uncertainty
    /// levels of (waypoint noise, speed spread): (10 m, 0.1), (40 m, 0.25), (80 m, 0.4).
    pub fn grid() -> Vec<Cell> {
        let mut cells = Vec::new();
        for speed in [0.3, 0.6, 0.9] {
            for (level, (noise, spread)) in [(10.0, 0.1), (40.0, 0.25), (80.0, 0.4)]
                .into_iter()
                .enumerate()
            {
                cells.push(Cell::new(level + 1, speed, noise, spread));
            }
        }
        cells
    }
}

/// How a benchmark runs.
#[derive(Debug, Clone)]
pub struct QualityOptions {
    /// Layouts per cell (generator seeds `layout_seed`, `layout_seed + 1`, …).
    pub layouts: usize,
    /// Sampled worlds per layout.
    pub worlds: usize,
    /// First generator seed.
    pub layout_seed: u64,
    /// Methods; the first is the one compared against the others (normally Ours).
    pub methods: Vec<Method>,
    /// CS plans once per world (it sees that world's future): only the first this many
    /// worlds of each layout, and its differences are paired on those.
    pub cs_worlds: usize,
    /// Bootstrap resamples.
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    pub bootstrap_seed: u64,
    /// How the sampled worlds depart from the generated scenes' models.
    pub world: experiments::WorldShift,
    /// `T0`: every method plans once and its plan is judged open loop in each world;
    /// `Online`: every method runs the whole online loop (Alg. 2) in each world.
    pub mode: Mode,
}

/// Why a benchmark stopped.
#[derive(Debug, thiserror::Error)]
pub enum QualityError {
    /// The options cannot run.
    #[error("quality benchmark: {0}")]
    Options(String),
    /// A layout's run failed (skipped layouts record this as their reason).
    #[error(transparent)]
    Experiment(#[from] experiments::ExperimentError),
    /// Stopped while a layout was running.
    #[error("interrupted")]
    Interrupted,
}

/// A point estimate with a 95 % bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Interval {
    /// The estimate.
    pub estimate: f64,
    /// 2.5 % percentile of the bootstrap distribution.
    pub lo: f64,
    /// 97.5 % percentile.
    pub hi: f64,
}

impl Interval {
    /// Whether the whole interval lies below zero.
    pub fn below_zero(&self) -> bool {
        self.hi < 0.0
    }

    /// Whether the whole interval lies above zero.
    pub fn above_zero(&self) -> bool {
        self.lo > 0.0
    }
}

/// One method's statistics in a cell.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MethodSummary {
    /// Method name.
    pub name: String,
    /// Mean realised average makespan over every (layout, world), s.
    pub mean: f64,
    /// Within-layout variance over worlds, averaged over layouts, s².
    pub variance: f64,
    /// Within-layout CVaR₀.₀₅ over worlds, averaged over layouts, s.
    pub cvar05: f64,
    /// (layout, world) pairs run.
    pub worlds: usize,
    /// Mean time to the first plan of the t = 0 search, s.
    pub first_solution_s: f64,
    /// Mean time of the last improvement of the t = 0 search, s.
    pub last_improvement_s: f64,
    /// Mean tree nodes of the t = 0 search.
    pub nodes: f64,
    /// Fraction of searches that ended before their iteration cap and budget (the tree was
    /// exhausted: the search is exact on its model).
    pub exhausted: f64,
}

/// Paired differences of the first method against one baseline.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairedDifference {
    /// Baseline name.
    pub baseline: String,
    /// Mean over (layout, world) of first − baseline, s (negative: the first is better).
    pub mean: Interval,
    /// Mean over layouts of the difference of within-layout variances, s².
    pub variance: Interval,
    /// Mean reduction, % of the baseline's mean (positive: the first is better).
    pub mean_reduction_pct: f64,
    /// Variance reduction, % of the baseline's within-layout variance.
    pub variance_reduction_pct: f64,
    /// Fraction of layouts where the two t = 0 plans differ.
    pub plans_differ: f64,
    /// Paired (layout, world) values.
    pub pairs: usize,
}

/// A layout that could not be run, and why.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SkippedLayout {
    /// Generator seed.
    pub seed: u64,
    /// Why.
    pub reason: String,
}

/// The results of one cell.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CellReport {
    /// The cell.
    pub cell: Cell,
    /// Layouts run to the end.
    pub layouts: usize,
    /// Whether every layout asked for ran (false after Ctrl-C).
    pub complete: bool,
    /// Layouts left out (generation or planning failed), with the reason.
    pub skipped: Vec<SkippedLayout>,
    /// Per method.
    pub methods: Vec<MethodSummary>,
    /// The first method against each other one.
    pub differences: Vec<PairedDifference>,
}

/// What one method did on one layout (the raw results a cell's report summarises).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct LayoutRun {
    /// Realised value per world (`None` where the method did not run that world).
    values: Vec<Option<f64>>,
    /// Per-robot sequences of mission subtasks of the t = 0 plan (CS: of world 0).
    plan: Vec<Vec<usize>>,
    first_solution_s: f64,
    last_improvement_s: f64,
    nodes: usize,
    exhausted: bool,
}

/// The per-robot subtask sequences of a t = 0 plan, comparable across methods.
fn plan_signature(outcome: &T0Outcome, robots: usize) -> Vec<Vec<usize>> {
    let pp = &outcome.problem;
    let mut seq = vec![Vec::new(); robots];
    for a in &outcome.search.best {
        let id = pp.subtask_ids[a.subtask as usize];
        for (n, _) in &pp.groups[a.group as usize] {
            seq[*n].push(id);
        }
    }
    seq
}

fn layout_run(outcome: &T0Outcome, robots: usize, run: &RunOptions) -> LayoutRun {
    let s = &outcome.search;
    let capped = run
        .mcts
        .max_iterations
        .is_some_and(|cap| s.iterations >= cap);
    LayoutRun {
        values: outcome.values.iter().map(|v| v.flatten()).collect(),
        plan: plan_signature(outcome, robots),
        first_solution_s: s.first_solution.as_secs_f64(),
        last_improvement_s: s.last_improvement.as_secs_f64(),
        nodes: s.nodes,
        exhausted: !capped && s.elapsed < run.mcts.budget,
    }
}

/// Runs every method on one generated layout with the run options in `compare`.
fn run_layout(
    scenario: &Scenario,
    backend: &dyn Backend,
    opts: &QualityOptions,
    compare: &CompareOptions,
    stop: &AtomicBool,
) -> Result<Vec<LayoutRun>, QualityError> {
    let steps = experiments::world_steps(scenario, &compare.run);
    if opts.mode == Mode::Online {
        return run_layout_online(scenario, backend, opts, compare, steps, stop);
    }
    // Every method but CS plans on one world and is judged in worlds that continue it.
    let planning_world = crate::predict::world_trajectories(scenario, compare.seed, steps);
    let truths: Vec<_> = (0..opts.worlds)
        .map(|i| {
            experiments::sample_world_after(
                scenario,
                opts.world,
                &planning_world,
                compare.seed,
                i,
                steps,
            )
        })
        .collect();
    let robots = scenario.robots.len();
    let mut runs = Vec::new();
    for &method in &opts.methods {
        if stop.load(Ordering::Relaxed) {
            return Err(QualityError::Interrupted);
        }
        if method == Method::Cs {
            // Clairvoyant: plans in each world knowing that world's future.
            let mut values = vec![None; opts.worlds];
            let mut first: Option<LayoutRun> = None;
            for (i, truth) in truths.iter().enumerate().take(opts.cs_worlds) {
                // Its planning world is world i: it knows that world's future.
                let out = experiments::t0_outcome(
                    scenario,
                    backend,
                    method,
                    compare,
                    truth,
                    std::slice::from_ref(truth),
                    stop,
                    &|| {},
                )?;
                values[i] = out.values[0].flatten();
                if first.is_none() {
                    first = Some(layout_run(&out, robots, &compare.run));
                }
            }
            let mut run = first.ok_or_else(|| {
                QualityError::Options("CS needs at least one world (--cs-worlds)".into())
            })?;
            run.values = values;
            runs.push(run);
            continue;
        }
        let out = experiments::t0_outcome(
            scenario,
            backend,
            method,
            compare,
            &planning_world,
            &truths,
            stop,
            &|| {},
        )?;
        runs.push(layout_run(&out, robots, &compare.run));
    }
    Ok(runs)
}

/// [`run_layout`] in online mode: each method runs the online loop in each world
/// ([`experiments::online_sample`]; CS in the first `cs_worlds`), and its t = 0 search on the
/// planning world gives the plan signature and the search statistics.
fn run_layout_online(
    scenario: &Scenario,
    backend: &dyn Backend,
    opts: &QualityOptions,
    compare: &CompareOptions,
    steps: usize,
    stop: &AtomicBool,
) -> Result<Vec<LayoutRun>, QualityError> {
    use rayon::prelude::*;
    let planning_world = crate::predict::world_trajectories(scenario, compare.seed, steps);
    let robots = scenario.robots.len();
    let mut runs = Vec::new();
    for &method in &opts.methods {
        if stop.load(Ordering::Relaxed) {
            return Err(QualityError::Interrupted);
        }
        let planned = experiments::t0_outcome(
            scenario,
            backend,
            method,
            compare,
            &planning_world,
            &[],
            stop,
            &|| {},
        )?;
        let mut run = layout_run(&planned, robots, &compare.run);
        let worlds = if method == Method::Cs {
            opts.cs_worlds
        } else {
            opts.worlds
        };
        let values: Vec<Option<f64>> = (0..opts.worlds)
            .into_par_iter()
            .map(|i| {
                if i >= worlds || stop.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                let seed = experiments::world_seed(compare.seed, i);
                experiments::online_sample(scenario, backend, method, compare, seed, steps)
                    .map(|(value, _held)| value)
            })
            .collect::<Result<_, experiments::ExperimentError>>()?;
        if stop.load(Ordering::Relaxed) {
            return Err(QualityError::Interrupted);
        }
        run.values = values;
        runs.push(run);
    }
    Ok(runs)
}

/// Runs one cell. `prepare` gives the run options for a generated scene (and may adjust its
/// parameters: the user's overrides); `tick` is called once per finished layout. Once `stop`
/// is set the cell ends after the layout in progress and reports what finished.
pub fn run_cell(
    cell: &Cell,
    opts: &QualityOptions,
    backend: &dyn Backend,
    prepare: &dyn Fn(&mut Scenario) -> RunOptions,
    stop: &AtomicBool,
    tick: &dyn Fn(),
) -> Result<CellReport, QualityError> {
    let runs = run_cell_part(cell, opts, backend, prepare, Shard::WHOLE, stop, tick)?;
    Ok(summarise_cell(&runs, opts))
}

/// The raw results of a cell's layouts (or of the layouts of one shard of it): what
/// [`summarise_cell`] turns into a [`CellReport`]. The parts of a sharded cell, merged with
/// [`CellRuns::merge`], summarise to the whole cell's report.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CellRuns {
    /// The cell.
    pub cell: Cell,
    /// `(layout index, one run per method)` of every layout that ran, in layout order.
    pub layouts: Vec<(usize, Vec<LayoutRun>)>,
    /// `(layout index, why)` of the layouts left out.
    pub skipped: Vec<(usize, SkippedLayout)>,
    /// Whether every layout asked for ran (false after Ctrl-C).
    pub complete: bool,
}

impl CellRuns {
    /// The parts of one cell, in any order, as one.
    pub fn merge(parts: Vec<CellRuns>) -> Option<CellRuns> {
        let mut parts = parts.into_iter();
        let mut all = parts.next()?;
        for p in parts {
            all.layouts.extend(p.layouts);
            all.skipped.extend(p.skipped);
            all.complete &= p.complete;
        }
        all.layouts.sort_by_key(|(l, _)| *l);
        all.skipped.sort_by_key(|(l, _)| *l);
        Some(all)
    }
}

/// Runs the layouts of `cell` that `shard` owns (see [`run_cell`]).
pub fn run_cell_part(
    cell: &Cell,
    opts: &QualityOptions,
    backend: &dyn Backend,
    prepare: &dyn Fn(&mut Scenario) -> RunOptions,
    shard: Shard,
    stop: &AtomicBool,
    tick: &dyn Fn(),
) -> Result<CellRuns, QualityError> {
    if opts.methods.len() < 2 {
        return Err(QualityError::Options(
            "name at least two methods (the first is compared with the rest)".into(),
        ));
    }
    if opts.layouts == 0 || opts.worlds == 0 {
        return Err(QualityError::Options(
            "layouts and worlds must be at least 1".into(),
        ));
    }
    if opts
        .methods
        .iter()
        .any(|m| m.online_only() && *m != Method::Cs)
    {
        return Err(QualityError::Options(
            "Ours-P10 replans periodically and has no t = 0 plan to compare".into(),
        ));
    }
    let mut per_layout: Vec<(usize, Vec<LayoutRun>)> = Vec::new();
    let mut skipped = Vec::new();
    let mut complete = true;
    for l in (0..opts.layouts).filter(|&l| shard.owns(l)) {
        if stop.load(Ordering::Relaxed) {
            complete = false;
            break;
        }
        let seed = opts.layout_seed + l as u64;
        let params = GeneratorParams {
            seed,
            speed_fraction: cell.speed_fraction,
            waypoint_noise: cell.waypoint_noise,
            speed_spread: cell.speed_spread,
        };
        let mut scenario = match crate::scene::generate(&params) {
            Ok(g) => g.scenario,
            Err(e) => {
                let reason = e.to_string();
                skipped.push((l, SkippedLayout { seed, reason }));
                tick();
                continue;
            }
        };
        let run = prepare(&mut scenario);
        let compare = CompareOptions {
            methods: opts.methods.clone(),
            samples: opts.worlds,
            mode: Mode::T0,
            // World seeds differ per layout and never depend on the cell.
            seed: seed.wrapping_mul(1_000_003),
            run,
            protocol: Default::default(),
            predictor: None,
            shard: Shard::WHOLE,
            // Generated layouts are many and used once: their predictors are not trained.
            weights: None,
            world: opts.world,
        };
        match run_layout(&scenario, backend, opts, &compare, stop) {
            Ok(runs) => per_layout.push((l, runs)),
            Err(_) if stop.load(Ordering::Relaxed) => {
                complete = false;
                break;
            }
            Err(reason) => {
                let reason = reason.to_string();
                skipped.push((l, SkippedLayout { seed, reason }));
            }
        }
        tick();
    }
    Ok(CellRuns {
        cell: cell.clone(),
        layouts: per_layout,
        skipped,
        complete,
    })
}

/// The report of a cell from its runs: per-method summaries and the paired differences of
/// the first method against each other one (bootstrap seeded by `opts.bootstrap_seed`).
pub fn summarise_cell(runs: &CellRuns, opts: &QualityOptions) -> CellReport {
    let per_layout: Vec<&Vec<LayoutRun>> = runs.layouts.iter().map(|(_, r)| r).collect();
    let methods = opts
        .methods
        .iter()
        .enumerate()
        .map(|(k, m)| summarise(m.name(), per_layout.iter().map(|runs| &runs[k])))
        .collect();
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(opts.bootstrap_seed);
    let differences = (1..opts.methods.len())
        .map(|k| {
            difference(
                opts.methods[k].name(),
                per_layout.iter().map(|runs| (&runs[0], &runs[k])).collect(),
                opts.bootstrap,
                &mut rng,
            )
        })
        .collect();
    CellReport {
        cell: runs.cell.clone(),
        layouts: per_layout.len(),
        complete: runs.complete,
        skipped: runs.skipped.iter().map(|(_, s)| s.clone()).collect(),
        methods,
        differences,
    }
}

fn values(run: &LayoutRun) -> Vec<f64> {
    run.values.iter().flatten().copied().collect()
}

fn summarise<'a>(name: &str, runs: impl Iterator<Item = &'a LayoutRun>) -> MethodSummary {
    let runs: Vec<&LayoutRun> = runs.collect();
    let all: Vec<f64> = runs.iter().flat_map(|r| values(r)).collect();
    let per_layout = |f: &dyn Fn(&[f64]) -> f64| -> f64 {
        let xs: Vec<f64> = runs
            .iter()
            .map(|r| values(r))
            .filter(|v| !v.is_empty())
            .map(|v| f(&v))
            .collect();
        mean(&xs)
    };
    let n = runs.len().max(1) as f64;
    MethodSummary {
        name: name.to_string(),
        mean: mean(&all),
        variance: per_layout(&|v| experiments::mean_variance(v).1),
        cvar05: per_layout(&|v| cvar(v, 0.05)),
        worlds: all.len(),
        first_solution_s: runs.iter().map(|r| r.first_solution_s).sum::<f64>() / n,
        last_improvement_s: runs.iter().map(|r| r.last_improvement_s).sum::<f64>() / n,
        nodes: runs.iter().map(|r| r.nodes as f64).sum::<f64>() / n,
        exhausted: runs.iter().filter(|r| r.exhausted).count() as f64 / n,
    }
}

fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// CVaR_α of `xs` (the mean of the worst α fraction, fractional tail as in the planner).
pub fn cvar(xs: &[f64], alpha: f64) -> f64 {
    let mut v: Vec<f32> = xs.iter().map(|&x| x as f32).collect();
    gpu_rollouts::sim::cvar(&mut v, alpha as f32) as f64
}

/// Per layout: (Σ paired differences, pairs, variance of the first − variance of the
/// baseline over the paired worlds, means of both over the paired worlds).
struct LayoutPairs {
    diff_sum: f64,
    pairs: usize,
    var_diff: f64,
    first_mean: f64,
    base_mean: f64,
    first_var: f64,
    base_var: f64,
}

fn layout_pairs(first: &LayoutRun, base: &LayoutRun) -> Option<LayoutPairs> {
    let (a, b): (Vec<f64>, Vec<f64>) = first
        .values
        .iter()
        .zip(&base.values)
        .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
        .unzip();
    if a.is_empty() {
        return None;
    }
    let (ma, va) = experiments::mean_variance(&a);
    let (mb, vb) = experiments::mean_variance(&b);
    Some(LayoutPairs {
        diff_sum: a.iter().zip(&b).map(|(x, y)| x - y).sum(),
        pairs: a.len(),
        var_diff: va - vb,
        first_mean: ma,
        base_mean: mb,
        first_var: va,
        base_var: vb,
    })
}

/// Paired differences with cluster-bootstrap intervals over layouts.
fn difference(
    baseline: &str,
    runs: Vec<(&LayoutRun, &LayoutRun)>,
    resamples: usize,
    rng: &mut rand::rngs::Xoshiro256PlusPlus,
) -> PairedDifference {
    let layouts: Vec<LayoutPairs> = runs
        .iter()
        .filter_map(|(a, b)| layout_pairs(a, b))
        .collect();
    let plans_differ = if runs.is_empty() {
        f64::NAN
    } else {
        runs.iter().filter(|(a, b)| a.plan != b.plan).count() as f64 / runs.len() as f64
    };
    let mean_of = |idx: &[usize]| -> f64 {
        let (s, n) = idx.iter().fold((0.0, 0usize), |(s, n), &i| {
            (s + layouts[i].diff_sum, n + layouts[i].pairs)
        });
        if n == 0 { f64::NAN } else { s / n as f64 }
    };
    let var_of = |idx: &[usize]| -> f64 {
        if idx.is_empty() {
            f64::NAN
        } else {
            idx.iter().map(|&i| layouts[i].var_diff).sum::<f64>() / idx.len() as f64
        }
    };
    let all: Vec<usize> = (0..layouts.len()).collect();
    let mut boot_mean = Vec::with_capacity(resamples);
    let mut boot_var = Vec::with_capacity(resamples);
    if !layouts.is_empty() {
        let mut idx = vec![0usize; layouts.len()];
        for _ in 0..resamples {
            for slot in idx.iter_mut() {
                *slot = rng.random_range(0..layouts.len());
            }
            boot_mean.push(mean_of(&idx));
            boot_var.push(var_of(&idx));
        }
    }
    let interval = |estimate: f64, boot: &mut Vec<f64>| -> Interval {
        boot.retain(|x| x.is_finite());
        boot.sort_by(f64::total_cmp);
        let pick = |q: f64| -> f64 {
            if boot.is_empty() {
                f64::NAN
            } else {
                boot[((boot.len() - 1) as f64 * q).round() as usize]
            }
        };
        Interval {
            estimate,
            lo: pick(0.025),
            hi: pick(0.975),
        }
    };
    let weighted = |f: &dyn Fn(&LayoutPairs) -> f64| -> f64 {
        let n: usize = layouts.iter().map(|l| l.pairs).sum();
        layouts.iter().map(|l| f(l) * l.pairs as f64).sum::<f64>() / n.max(1) as f64
    };
    let base_mean = weighted(&|l| l.base_mean);
    let first_mean = weighted(&|l| l.first_mean);
    let base_var = mean(&layouts.iter().map(|l| l.base_var).collect::<Vec<_>>());
    let first_var = mean(&layouts.iter().map(|l| l.first_var).collect::<Vec<_>>());
    PairedDifference {
        baseline: baseline.to_string(),
        mean: interval(mean_of(&all), &mut boot_mean),
        variance: interval(var_of(&all), &mut boot_var),
        mean_reduction_pct: 100.0 * (base_mean - first_mean) / base_mean,
        variance_reduction_pct: if base_var > 0.0 {
            100.0 * (base_var - first_var) / base_var
        } else {
            0.0
        },
        plans_differ,
        pairs: layouts.iter().map(|l| l.pairs).sum(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(values: &[f64], plan: usize) -> LayoutRun {
        LayoutRun {
            values: values.iter().map(|&v| Some(v)).collect(),
            plan: vec![vec![plan]],
            first_solution_s: 0.0,
            last_improvement_s: 0.0,
            nodes: 1,
            exhausted: false,
        }
    }

    #[test]
    fn paired_differences_and_their_intervals() {
        // Layout k: the first method is 2 s better in every world, with half the spread.
        let mut pairs = Vec::new();
        for k in 0..20 {
            let base: Vec<f64> = (0..10).map(|w| 100.0 + k as f64 + 4.0 * w as f64).collect();
            let first: Vec<f64> = (0..10).map(|w| 98.0 + k as f64 + 2.0 * w as f64).collect();
            pairs.push((run(&first, 1), run(&base, if k < 5 { 1 } else { 2 })));
        }
        let refs = pairs.iter().map(|(a, b)| (a, b)).collect();
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(1);
        let d = difference("B", refs, 500, &mut rng);
        // Mean difference: −2 − 2·mean(w) = −2 − 9 = −11 s in every layout.
        assert!((d.mean.estimate + 11.0).abs() < 1e-9, "{d:?}");
        assert!((d.mean.lo + 11.0).abs() < 1e-9 && (d.mean.hi + 11.0).abs() < 1e-9);
        assert!(d.mean.below_zero());
        // Variances: 4·var(w) against 16·var(w), var(w) = 55/6.
        let vw = 55.0 / 6.0;
        assert!(
            (d.variance.estimate - (4.0 - 16.0) * vw).abs() < 1e-9,
            "{d:?}"
        );
        assert!((d.variance_reduction_pct - 75.0).abs() < 1e-9);
        assert!((d.plans_differ - 0.75).abs() < 1e-12);
        assert_eq!(d.pairs, 200);
    }

    #[test]
    fn an_interval_straddles_zero_when_layouts_disagree() {
        let mut pairs = Vec::new();
        for k in 0..20 {
            let base = vec![100.0; 5];
            let shift = if k % 2 == 0 { -3.0 } else { 3.0 };
            let first = vec![100.0 + shift; 5];
            pairs.push((run(&first, 1), run(&base, 1)));
        }
        let refs = pairs.iter().map(|(a, b)| (a, b)).collect();
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(2);
        let d = difference("B", refs, 1000, &mut rng);
        assert!(d.mean.estimate.abs() < 1e-9);
        assert!(d.mean.lo < 0.0 && d.mean.hi > 0.0, "{d:?}");
        assert!(!d.mean.below_zero() && !d.mean.above_zero());
        assert_eq!(d.plans_differ, 0.0);
    }

    #[test]
    fn unpaired_worlds_are_left_out() {
        let mut a = run(&[1.0, 2.0, 3.0], 1);
        a.values[1] = None;
        let b = run(&[2.0, 100.0, 4.0], 1);
        let p = layout_pairs(&a, &b).unwrap();
        assert_eq!(p.pairs, 2);
        assert!((p.diff_sum + 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_default_grid_spans_the_sweep_axes() {
        let g = Cell::grid();
        assert_eq!(g.len(), 9);
        assert!(g.iter().any(|c| c.speed_fraction == 0.3 && c.level == 1));
        assert!(g.iter().any(|c| c.speed_fraction == 0.9 && c.level == 3));
        let names: std::collections::BTreeSet<_> = g.iter().map(|c| &c.name).collect();
        assert_eq!(names.len(), 9);
    }
}
