//! `umbrella bench quality`: plan quality against the baselines on generated layouts, per
//! uncertainty cell, with paired bootstrap intervals (see `planner::quality`).

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, bail};
use gpu_rollouts::CpuBackend;
use indicatif::{ProgressBar, ProgressStyle};
use planner::baselines::Method;
use planner::experiments;
use planner::experiments::Shard;
use planner::quality::{self, Cell, CellReport, CellRuns, QualityOptions};
use planner::scene::Scenario;

/// Options of `bench quality`.
#[derive(clap::Args)]
pub(crate) struct QualityArgs {
    /// Generated layouts per cell.
    #[arg(long, default_value_t = 20)]
    layouts: usize,
    /// Sampled worlds per layout.
    #[arg(long, default_value_t = 100)]
    worlds: usize,
    /// First generator seed (layouts use this seed and the next ones, in every cell).
    #[arg(long, default_value_t = 1000)]
    layout_seed: u64,
    /// Methods (comma-separated), the first compared with each other one. CS plans per
    /// world (see --cs-worlds); MILP is skipped in builds without `--features milp`.
    #[arg(long, value_delimiter = ',', default_value = "Ours,NTP,NU,BnB,MILP,CS")]
    methods: Vec<String>,
    /// Cells SPEED:NOISE:SPREAD (comma-separated), e.g. 0.6:40:0.25; default: speed
    /// fractions 0.3, 0.6, 0.9 × (noise, spread) levels (10, 0.1), (40, 0.25), (80, 0.4).
    #[arg(long, value_delimiter = ',')]
    cells: Vec<String>,
    /// Iterations per search (0 = time budget only).
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// Search budget per planning call, seconds.
    #[arg(long, default_value_t = 10.0)]
    budget: f64,
    /// Worlds per layout in which CS plans (it searches once per world).
    #[arg(long, default_value_t = 10)]
    cs_worlds: usize,
    /// Bootstrap resamples per interval.
    #[arg(long, default_value_t = 2000)]
    bootstrap: usize,
    /// Sampled target trajectories per plan evaluation, z (overrides the generated scene's).
    #[arg(long)]
    z: Option<u32>,
    #[command(flatten)]
    planner: crate::options::PlannerArgs,
    /// Output directory for quality.json and quality.svg (rewritten after every cell).
    #[arg(long, default_value = "out/quality")]
    out: PathBuf,
    #[command(flatten)]
    world: crate::options::WorldShiftArgs,
    /// `t0`: every method plans once and its plan is judged open loop in each world (in the
    /// simulated world, step by step); `online`: every method runs the whole online loop
    /// (Alg. 2) in each world.
    #[arg(long, default_value = "t0", value_parser = ["t0", "online"])]
    mode: String,
    /// Print the JSON report on stdout instead of the tables.
    #[arg(long)]
    json: bool,
    /// Run only part K of N of the layouts of every cell (the layouts l with l mod N = K - 1)
    /// and write the raw results to `--partial`; `umbrella merge` combines the N parts into
    /// the whole benchmark's report.
    #[arg(long, requires = "partial")]
    shard: Option<Shard>,
    /// Where a `--shard` run writes its part (JSON).
    #[arg(long, requires = "shard")]
    partial: Option<PathBuf>,
}

/// A part of a sharded benchmark: the raw runs of its layouts in every cell, and what the
/// report needs besides.
#[derive(serde::Serialize, serde::Deserialize)]
struct QualityPart {
    header: serde_json::Value,
    methods: Vec<String>,
    bootstrap: usize,
    bootstrap_seed: u64,
    cells: Vec<CellRuns>,
}

fn parse_cells(specs: &[String]) -> Result<Vec<Cell>> {
    if specs.is_empty() {
        return Ok(Cell::grid());
    }
    specs
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            let parts: Vec<&str> = spec.split(':').collect();
            let nums: Option<Vec<f64>> = parts.iter().map(|p| p.trim().parse().ok()).collect();
            match nums.as_deref() {
                Some([speed, noise, spread]) => Ok(Cell::new(i + 1, *speed, *noise, *spread)),
                _ => bail!("--cells {spec}: expected SPEED:NOISE:SPREAD, e.g. 0.6:40:0.25"),
            }
        })
        .collect()
}

/// Runs `bench quality`.
pub(super) fn run(args: QualityArgs) -> Result<()> {
    let requested = args
        .methods
        .iter()
        .map(|m| Method::parse(m).ok_or_else(|| anyhow!("--methods: unknown method `{m}`")))
        .collect::<Result<Vec<_>>>()?;
    let (methods, skipped) = experiments::available_methods(&requested);
    for s in &skipped {
        eprintln!("bench quality: skipping {}: {}", s.name, s.reason);
    }
    let cells = parse_cells(&args.cells)?;
    if args.z == Some(0) {
        bail!("--z must be at least 1");
    }
    // Check the overrides once, on a scene every build has, before hours of work.
    let mut probe = Scenario::load("scene-1")?;
    args.planner.apply_to_scene(&mut probe)?;
    let mut probe_opts = experiments::search_options(&probe, args.budget, None);
    args.planner.apply_to_options(&mut probe_opts)?;
    let opts = QualityOptions {
        layouts: args.layouts,
        worlds: args.worlds,
        layout_seed: args.layout_seed,
        methods,
        cs_worlds: args.cs_worlds.min(args.worlds),
        bootstrap: args.bootstrap,
        bootstrap_seed: args.layout_seed,
        world: args.world.resolve()?,
        mode: if args.mode == "online" {
            experiments::Mode::Online
        } else {
            experiments::Mode::T0
        },
    };
    let prepare = |scenario: &mut Scenario| {
        if let Some(z) = args.z {
            scenario.params.samples = z;
        }
        // Validated above on scene-1; the generator emits parameters in the same ranges.
        let _ = args.planner.apply_to_scene(scenario);
        let mut run = experiments::search_options(
            scenario,
            args.budget,
            (args.iterations > 0).then_some(args.iterations),
        );
        let _ = args.planner.apply_to_options(&mut run);
        run
    };
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let layouts = (0..args.layouts).filter(|&l| shard.owns(l)).count();
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new((cells.len() * layouts) as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{msg:22} [{bar:30}] {pos}/{len} layouts ({eta})")
            .map_err(|e| anyhow!("{e}"))?,
    );
    let stop = crate::session::interrupt::flag();
    if let Some(path) = &args.partial {
        let mut runs = Vec::new();
        for cell in &cells {
            if crate::session::interrupt::requested() {
                break;
            }
            bar.set_message(cell.name.clone());
            let tick = || bar.inc(1);
            let part =
                quality::run_cell_part(cell, &opts, &CpuBackend, &prepare, shard, stop, &tick);
            runs.push(part?);
        }
        bar.finish_and_clear();
        let part = QualityPart {
            header: header(&args),
            methods: opts.methods.iter().map(|m| m.name().to_string()).collect(),
            bootstrap: opts.bootstrap,
            bootstrap_seed: opts.bootstrap_seed,
            cells: runs,
        };
        return crate::session::parts::write(path, "quality", shard, &part);
    }
    std::fs::create_dir_all(&args.out)?;
    let header = header(&args);
    let mut reports: Vec<CellReport> = Vec::new();
    for cell in &cells {
        if crate::session::interrupt::requested() {
            break;
        }
        bar.set_message(cell.name.clone());
        let report = quality::run_cell(cell, &opts, &CpuBackend, &prepare, stop, &|| bar.inc(1))?;
        reports.push(report);
        write_outputs(&args.out, &header, &reports)?;
    }
    bar.finish_and_clear();
    if crate::session::interrupt::requested() {
        eprintln!(
            "interrupted: {} of {} cells finished (the last may be partial, see `complete`); \
             results so far are in {}",
            reports.len(),
            cells.len(),
            args.out.display()
        );
    }
    show(&args.out, &header, &reports, args.json)
}

/// Prints the report (JSON or tables) written to `out`.
fn show(out: &Path, header: &serde_json::Value, reports: &[CellReport], json: bool) -> Result<()> {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report_json(header, reports))?
        );
    } else {
        print_tables(reports);
        println!(
            "wrote {} and {}",
            out.join("quality.json").display(),
            out.join("quality.svg").display()
        );
    }
    Ok(())
}

/// `umbrella merge` of `bench quality` parts: writes and prints what the whole benchmark
/// writes and prints.
pub(crate) fn merge(args: crate::options::MergeArgs) -> Result<()> {
    let parts: Vec<QualityPart> = crate::session::parts::read_all(&args.parts, "quality")?;
    let first = &parts[0];
    let methods = first
        .methods
        .iter()
        .map(|m| Method::parse(m).ok_or_else(|| anyhow!("part: unknown method `{m}`")))
        .collect::<Result<Vec<_>>>()?;
    let opts = QualityOptions {
        layouts: 0,
        worlds: 0,
        layout_seed: 0,
        methods,
        cs_worlds: 0,
        bootstrap: first.bootstrap,
        bootstrap_seed: first.bootstrap_seed,
        // The worlds are in the parts already; the summary does not draw any.
        world: planner::experiments::WorldShift::NONE,
        mode: planner::experiments::Mode::T0,
    };
    // A part stopped by Ctrl-C may hold fewer cells; the merged report has those all hold.
    let cells = parts.iter().map(|p| p.cells.len()).min().unwrap_or(0);
    let reports: Vec<CellReport> = (0..cells)
        .filter_map(|c| CellRuns::merge(parts.iter().map(|p| p.cells[c].clone()).collect()))
        .map(|runs| quality::summarise_cell(&runs, &opts))
        .collect();
    std::fs::create_dir_all(&args.out)?;
    write_outputs(&args.out, &first.header, &reports)?;
    show(&args.out, &first.header, &reports, args.json)
}

/// The report's settings (everything but the cells).
fn header(args: &QualityArgs) -> serde_json::Value {
    serde_json::json!({
        "layouts": args.layouts,
        "worlds": args.worlds,
        "layout_seed": args.layout_seed,
        "iterations": args.iterations,
        "budget_s": args.budget,
        "cs_worlds": args.cs_worlds,
        "region_rule": args.planner.region_rule,
        "mode": args.mode,
        "execution": args.planner.execution,
        "sampling": args.planner.sampling,
        "objective": args.planner.objective,
        "rollout": args.planner.rollout,
        "polish": !args.planner.no_polish,
        "world_speed": args.world.world_speed,
        "world_noise": args.world.world_noise,
        "protocol": if args.mode == "online" {
            "online: each method runs the online loop (Alg. 2) in each world"
        } else {
            "t0: each method plans once; its plan is judged open loop in the simulated world"
        },
    })
}

/// The whole report: the settings with the cells.
fn report_json(header: &serde_json::Value, reports: &[CellReport]) -> serde_json::Value {
    let mut v = header.clone();
    v["cells"] = serde_json::to_value(reports).unwrap_or_default();
    v
}

fn write_outputs(out: &Path, header: &serde_json::Value, reports: &[CellReport]) -> Result<()> {
    std::fs::write(
        out.join("quality.json"),
        serde_json::to_string_pretty(&report_json(header, reports))?,
    )?;
    Ok(planner::report::quality_svg(
        reports,
        &out.join("quality.svg"),
    )?)
}

fn print_tables(reports: &[CellReport]) {
    for r in reports {
        println!(
            "\n{} (speed ×{}, noise {} m, spread {}): {} layouts{}{}",
            r.cell.name,
            r.cell.speed_fraction,
            r.cell.waypoint_noise,
            r.cell.speed_spread,
            r.layouts,
            if r.complete { "" } else { ", partial" },
            if r.skipped.is_empty() {
                String::new()
            } else {
                format!(", {} skipped", r.skipped.len())
            }
        );
        println!(
            "  {:8} {:>9} {:>10} {:>9} {:>7} {:>9} {:>8} {:>6}",
            "method", "mean [s]", "var [s²]", "CVaR.05", "worlds", "last [s]", "nodes", "exh."
        );
        for m in &r.methods {
            println!(
                "  {:8} {:9.2} {:10.2} {:9.2} {:7} {:9.3} {:8.0} {:5.0}%",
                m.name,
                m.mean,
                m.variance,
                m.cvar05,
                m.worlds,
                m.last_improvement_s,
                m.nodes,
                100.0 * m.exhausted
            );
        }
        let first = r.methods.first().map_or("", |m| m.name.as_str());
        println!(
            "  {first} − baseline: Δmean [s] (95 % CI)   Δvar [s²] (95 % CI)   reduction mean/var   plans differ"
        );
        for d in &r.differences {
            println!(
                "  {:8} {:7.2} [{:7.2}, {:7.2}]  {:8.2} [{:8.2}, {:8.2}]  {:6.1}% / {:6.1}%   {:4.0}%",
                d.baseline,
                d.mean.estimate,
                d.mean.lo,
                d.mean.hi,
                d.variance.estimate,
                d.variance.lo,
                d.variance.hi,
                d.mean_reduction_pct,
                d.variance_reduction_pct,
                100.0 * d.plans_differ
            );
        }
    }
}
