//! `umbrella predict train|eval|plot|data|shift`: the target predictors, trained on the
//! scene's generated data sets or on a ROS 1 bag's poses, and their conformal regions.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use planner::predict::dataset::{DATASET_SIZE, DEFAULT_DATA_SEED};
use planner::predict::eval::{
    EvalOptions, SIGMA_SPLIT, evaluate_scene, score_table, shift_experiment, shift_times,
};
use planner::predict::shipped::{Selected, WEIGHTS_DIR, select, weights_path};
use planner::predict::{
    Calibration, CalibrationSpec, DataSet, Layout, PredictError, RegionRule, RnnKind, ScoreTable,
    Split, TrainOptions,
    rnn::{RnnPredictor, ShippedCalibration, TrainProgress},
};
use planner::scene::{Scenario, builtin_names};
use ros1_bridge::bag::{ImportOptions, import_datasets};

use crate::session::predictor_choice;

#[derive(Subcommand)]
pub(crate) enum PredictCmd {
    /// Train LSTM and GRU predictors for every moving target of a scene on D_tra, calibrate
    /// normalised radii at the scene's δ on D_cal, and write `<out>/<scene>/<kind>.safetensors`.
    Train {
        /// Scene name or TOML file (`all`: every embedded scene).
        #[arg(long, default_value = "scene-1")]
        scene: String,
        /// Which networks.
        #[arg(long, default_value = "both", value_parser = ["lstm", "gru", "both"])]
        kind: String,
        /// Output directory.
        #[arg(long, default_value = WEIGHTS_DIR)]
        out: PathBuf,
        /// Write into the predictor cache entry that `run`, `plan`, the bridges and `compare`
        /// read for this scene (instead of --out): e.g. a network trained on a bag of the
        /// lab's own trajectories.
        #[arg(long, conflicts_with = "out")]
        cache: bool,
        /// Training seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Epochs (overrides the shipped setting).
        #[arg(long)]
        epochs: Option<usize>,
        /// Hidden units (overrides the shipped setting).
        #[arg(long)]
        hidden: Option<usize>,
        /// D_tra trajectories used (at most 1000).
        #[arg(long)]
        trajectories: Option<usize>,
        /// Train on trajectories imported from this ROS 1 bag's pose topics instead of the
        /// scene's generated D_tra/D_cal: resampled at the scene's dt, the first part of the
        /// recording cut into D_tra windows, its end (--cal-fraction) into D_cal windows.
        #[arg(long)]
        from_bag: Option<PathBuf>,
        /// --from-bag: topic map, the map file of `bridge ros1 --map` ([[body]] target, topic,
        /// type); default /vrpn_client_node/<target>/pose.
        #[arg(long, requires = "from_bag")]
        topic_map: Option<PathBuf>,
        /// --from-bag: trajectory window, s.
        #[arg(long, default_value_t = 60.0, requires = "from_bag")]
        window: f64,
        /// --from-bag: start-to-start window spacing, s (default: the window).
        #[arg(long, requires = "from_bag")]
        stride: Option<f64>,
        /// --from-bag: fraction of each target's recording (its end) used for D_cal.
        #[arg(long, default_value_t = 0.3, requires = "from_bag")]
        cal_fraction: f64,
    },
    /// Evaluate a predictor on fresh test trajectories: ADE, FDE, mean radius and joint
    /// coverage of both region rules, per target.
    Eval {
        #[command(flatten)]
        model: ModelArgs,
        /// Failure probability δ.
        #[arg(long, default_value_t = 0.15)]
        delta: f64,
        /// Seed of the fresh test trajectories.
        #[arg(long, default_value_t = 1)]
        test_seed: u64,
        /// Test trajectories per target.
        #[arg(long, default_value_t = 500)]
        test_count: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Draw predicted and true trajectories with their regions (SVG).
    Plot {
        #[command(flatten)]
        model: ModelArgs,
        /// Prediction time, s.
        #[arg(long, default_value_t = 30.0)]
        time: f64,
        /// Test trajectories per target.
        #[arg(long, default_value_t = 3)]
        count: usize,
        /// Seed of the test trajectories.
        #[arg(long, default_value_t = 1)]
        test_seed: u64,
        /// Output SVG (default out/predict-<scene>.svg).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Write D_tra and D_cal of every moving target as CSV (format in planner::predict::dataset).
    Data {
        /// Scene name or TOML file.
        #[arg(long, default_value = "scene-1")]
        scene: String,
        /// Output directory.
        #[arg(long, default_value = "out/datasets")]
        out: PathBuf,
        /// Base seed.
        #[arg(long, default_value_t = DEFAULT_DATA_SEED)]
        seed: u64,
        /// Trajectories per set (D_tra and D_cal have 1000; a prefix of fewer is the same).
        #[arg(long, default_value_t = DATASET_SIZE)]
        count: usize,
    },
    /// Distribution shift: realised coverage of fixed vs adaptive (ACI) regions on targets
    /// faster than in training.
    Shift {
        #[command(flatten)]
        model: ModelArgs,
        /// Failure probability δ.
        #[arg(long, default_value_t = 0.15)]
        delta: f64,
        /// ACI step size γ.
        #[arg(long, default_value_t = 0.05)]
        gamma: f64,
        /// Speed multiplier of the test targets.
        #[arg(long, default_value_t = 1.1)]
        speed_factor: f64,
        /// Test trajectories per target.
        #[arg(long, default_value_t = 600)]
        count: usize,
        /// Region rule.
        #[arg(long, default_value = "normalized", value_parser = ["normalized", "union-bound"])]
        rule: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Scene and predictor options.
#[derive(clap::Args)]
pub(crate) struct ModelArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Predictor.
    #[arg(long, default_value = "lstm", value_parser = ["lstm", "gru", "cv"])]
    predictor: String,
    /// Load weights from this directory (`<dir>/<scene>/<kind>.safetensors`) instead of the
    /// shipped ones.
    #[arg(long)]
    weights: Option<PathBuf>,
}

impl ModelArgs {
    fn load(&self) -> Result<(Scenario, Selected)> {
        let scenario = Scenario::load(&self.scene)?;
        let sel = select(
            &scenario,
            Some(predictor_choice(&self.predictor)?),
            self.weights.as_deref(),
        )?;
        Ok((scenario, sel))
    }
}

pub(crate) fn run(cmd: PredictCmd) -> Result<()> {
    match cmd {
        PredictCmd::Train {
            scene,
            kind,
            out,
            cache,
            seed,
            epochs,
            hidden,
            trajectories,
            from_bag,
            topic_map,
            window,
            stride,
            cal_fraction,
        } => {
            let from_bag = from_bag.map(|bag| FromBag {
                bag,
                topic_map,
                import: ros1_bridge::bag::ImportOptions {
                    window_s: window,
                    stride_s: stride.unwrap_or(window),
                    cal_fraction,
                    ..ros1_bridge::bag::ImportOptions::default()
                },
            });
            if from_bag.is_some() && scene == "all" {
                bail!("--from-bag trains one scene: name it with --scene");
            }
            let scenes: Vec<String> = if scene == "all" {
                builtin_names().into_iter().map(String::from).collect()
            } else {
                vec![scene]
            };
            let kinds = match kind.as_str() {
                "lstm" => vec![RnnKind::Lstm],
                "gru" => vec![RnnKind::Gru],
                _ => vec![RnnKind::Lstm, RnnKind::Gru],
            };
            for name in &scenes {
                let scenario = Scenario::load(name)?;
                let out = if cache {
                    crate::session::predictor_cache::cache_entry(&scenario)?
                } else {
                    out.clone()
                };
                for &k in &kinds {
                    let mut opts = TrainOptions::shipped(k);
                    opts.seed = seed;
                    if let Some(e) = epochs {
                        opts.epochs = e;
                    }
                    if let Some(h) = hidden {
                        opts.hidden = h;
                    }
                    if let Some(n) = trajectories {
                        opts.trajectories = n;
                    }
                    match &from_bag {
                        Some(f) => train_from_bag(&scenario, &opts, &out, f)?,
                        None => train(&scenario, &opts, &out)?,
                    }
                }
            }
            Ok(())
        }
        PredictCmd::Eval {
            model,
            delta,
            test_seed,
            test_count,
            json,
        } => {
            if !(delta > 0.0 && delta < 1.0) {
                bail!("--delta {delta}: must be in (0, 1)");
            }
            if test_count == 0 {
                bail!("--test-count: must be at least 1");
            }
            let (scenario, sel) = model.load()?;
            eprintln!("{}", sel.description);
            let opts = EvalOptions {
                delta,
                test_seed,
                test_count,
                ..EvalOptions::default()
            };
            let bar = spinner(json);
            let rows = evaluate_scene(&scenario, sel.predictor.as_ref(), &opts, &mut |name| {
                bar.set_message(format!("calibrating and testing target {name}"));
            })?;
            bar.finish_and_clear();
            if json {
                let v = serde_json::json!({
                    "scene": scenario.name,
                    "predictor": sel.predictor.name(),
                    "delta": delta,
                    "test_seed": test_seed,
                    "test_count": test_count,
                    "calibration_size": DATASET_SIZE,
                    "targets": rows,
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!(
                    "{} / {}: δ = {delta}, {test_count} test trajectories per target (seed \
                     {test_seed}), K = {DATASET_SIZE}, prediction every 10 s over the first horizon",
                    scenario.name,
                    sel.predictor.name()
                );
                println!(
                    "target      ADE [m]   FDE [m]  cov(union) cov(norm)  radius(union) radius(norm)"
                );
                for r in &rows {
                    println!(
                        "{:8} {:9.2} {:9.2} {:10.3} {:9.3} {:14} {:12.2}",
                        r.name,
                        r.ade,
                        r.fde,
                        r.coverage,
                        r.coverage_normalized,
                        fmt_radius(r.mean_radius),
                        r.mean_radius_normalized
                    );
                }
            }
            Ok(())
        }
        PredictCmd::Plot {
            model,
            time,
            count,
            test_seed,
            out,
        } => {
            let (scenario, sel) = model.load()?;
            let layout = Layout::for_scenario(&scenario);
            if !(time >= 0.0) || (time / layout.dt).round() as usize >= layout.max_history {
                bail!(
                    "--time {time}: must be in [0, {}] s",
                    (layout.max_history - 1) as f64 * layout.dt
                );
            }
            eprintln!("{}", sel.description);
            let out =
                out.unwrap_or_else(|| PathBuf::from(format!("out/predict-{}.svg", scenario.name)));
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
            }
            planner::report::predictions_svg(
                &scenario,
                sel.predictor.as_ref(),
                time,
                count,
                test_seed,
                &out,
            )?;
            println!("plot: {}", out.display());
            Ok(())
        }
        PredictCmd::Data {
            scene,
            out,
            seed,
            count,
        } => {
            let scenario = Scenario::load(&scene)?;
            let dir = out.join(&scenario.name);
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            for m in 0..scenario.targets.len() {
                if scenario.targets[m].is_static() {
                    continue;
                }
                for split in [Split::Train, Split::Calibration] {
                    let d = DataSet::generate(&scenario, m, split, count, seed);
                    let path = dir.join(format!("{}-{}.csv", d.target, split.tag()));
                    d.write(&path)?;
                    println!("{}: {} trajectories", path.display(), d.trajectories.len());
                }
            }
            Ok(())
        }
        PredictCmd::Shift {
            model,
            delta,
            gamma,
            speed_factor,
            count,
            rule,
            json,
        } => {
            let valid =
                delta > 0.0 && delta < 1.0 && gamma > 0.0 && speed_factor > 0.0 && count > 0;
            if !valid {
                bail!("need 0 < --delta < 1, --gamma > 0, --speed-factor > 0, --count ≥ 1");
            }
            let rule = if rule == "union-bound" {
                RegionRule::UnionBound
            } else {
                RegionRule::Normalized
            };
            let (scenario, sel) = model.load()?;
            eprintln!("{}", sel.description);
            let layout = Layout::for_scenario(&scenario);
            let times = shift_times(&layout);
            let mut rows = Vec::new();
            for m in (0..scenario.targets.len()).filter(|&m| !scenario.targets[m].is_static()) {
                let r = shift_experiment(
                    &scenario,
                    sel.predictor.as_ref(),
                    m,
                    rule,
                    delta,
                    gamma,
                    speed_factor,
                    count,
                    1,
                    &times,
                )?;
                rows.push(serde_json::json!({
                    "name": scenario.targets[m].name,
                    "fixed": r.fixed,
                    "adaptive": r.adaptive,
                    "final_delta": r.final_delta,
                }));
                if !json {
                    println!(
                        "{:6} fixed {:.3}  adaptive {:.3}  (target {:.3}, final δ_t {:.3})",
                        scenario.targets[m].name,
                        r.fixed,
                        r.adaptive,
                        1.0 - delta,
                        r.final_delta
                    );
                }
            }
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&serde_json::json!({
                        "scene": scenario.name, "predictor": sel.predictor.name(),
                        "rule": rule.name(), "delta": delta, "gamma": gamma,
                        "speed_factor": speed_factor, "targets": rows,
                    }))?
                );
            }
            Ok(())
        }
    }
}

fn fmt_radius(r: f64) -> String {
    if r.is_finite() {
        format!("{r:.2}")
    } else {
        "∞".into()
    }
}

fn spinner(hidden: bool) -> ProgressBar {
    let bar = if hidden {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar
}

fn train(scenario: &Scenario, opts: &TrainOptions, out: &Path) -> Result<()> {
    let (mut model, started, trained) = train_with_progress(scenario, opts, out, |stop, p| {
        planner::predict::rnn::train_scene(scenario, opts, stop, p)
    })?;
    // Calibrate normalised radii at the scene's δ on D_cal for the online loop.
    let layout = Layout::for_scenario(scenario);
    let delta = scenario.params.delta;
    let mut targets = Vec::new();
    for m in 0..scenario.targets.len() {
        if scenario.targets[m].is_static() {
            targets.push(Calibration::zero(
                RegionRule::Normalized,
                delta,
                layout.horizon,
                layout.times.clone(),
            ));
            continue;
        }
        let table = score_table(
            scenario,
            &model,
            m,
            DATASET_SIZE,
            opts.data_seed,
            &layout.times,
        )?;
        targets.push(table.calibration(RegionRule::Normalized, delta));
    }
    save_calibrated(
        &mut model,
        scenario,
        opts,
        out,
        (targets, DATASET_SIZE),
        (started, trained),
        "",
    )
}

/// Runs `train` (given the Ctrl-C flag and a progress callback) under a progress bar. Ctrl-C
/// stops it at the next step with an error saying the weights under `out` were left as they
/// were. Returns the model, when training started and how long it took (s).
fn train_with_progress(
    scenario: &Scenario,
    opts: &TrainOptions,
    out: &Path,
    train: impl FnOnce(
        &AtomicBool,
        &mut dyn FnMut(&TrainProgress),
    ) -> Result<RnnPredictor, PredictError>,
) -> Result<(RnnPredictor, Instant, f64)> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} steps, {msg} ({elapsed}, eta {eta})",
        )
        .map_err(|e| anyhow!("{e}"))?,
    );
    // Weights are written only at the end, so an interrupted run leaves the previous files
    // intact.
    let started = Instant::now();
    let mut said = false;
    let trained = train(crate::session::interrupt::flag(), &mut |p| {
        if !said {
            // Also for logs and scripts, where the bar is hidden: training is under way.
            said = true;
            eprintln!(
                "training {} {}: {} targets, {} epochs (Ctrl-C stops it and keeps the previous \
                 weights)",
                scenario.name,
                opts.kind.name(),
                p.targets,
                p.epochs
            );
        }
        bar.set_length(p.steps as u64);
        bar.set_position(p.step as u64);
        bar.set_prefix(format!(
            "{} {} target {} ({}/{})",
            scenario.name,
            opts.kind.name(),
            p.target,
            p.target_index + 1,
            p.targets
        ));
        bar.set_message(format!(
            "epoch {}/{}, loss {:.4}",
            p.epoch, p.epochs, p.loss
        ));
    });
    bar.finish_and_clear();
    let model = match trained {
        Err(PredictError::Interrupted) => bail!(
            "interrupted after {:.1} s: {} was left as it was",
            started.elapsed().as_secs_f64(),
            weights_path(out, &scenario.name, opts.kind).display()
        ),
        other => other?,
    };
    Ok((model, started, started.elapsed().as_secs_f64()))
}

/// Stores the per-target normalised `calibration` (targets, calibration size) in `model`,
/// saves it under `out` and says so; `source` names the training data (empty: the scene's
/// own data sets).
fn save_calibrated(
    model: &mut RnnPredictor,
    scenario: &Scenario,
    opts: &TrainOptions,
    out: &Path,
    calibration: (Vec<Calibration>, usize),
    (started, trained): (Instant, f64),
    source: &str,
) -> Result<()> {
    let (targets, size) = calibration;
    model.set_calibration(ShippedCalibration {
        rule: RegionRule::Normalized,
        delta: scenario.params.delta,
        size,
        targets,
    });
    let path = weights_path(out, &scenario.name, opts.kind);
    model.save(&path, &scenario.name)?;
    println!(
        "{} {}: trained{source} in {trained:.1} s, calibrated in {:.1} s → {}",
        scenario.name,
        opts.kind.name(),
        started.elapsed().as_secs_f64() - trained,
        path.display()
    );
    Ok(())
}

/// Options of `predict train --from-bag`.
pub(crate) struct FromBag {
    /// The bag.
    pub bag: PathBuf,
    /// Topic map file.
    pub topic_map: Option<PathBuf>,
    /// How poses become trajectories.
    pub import: ImportOptions,
}

/// `umbrella predict train --from-bag`: D_tra and D_cal of every moving target from the bag,
/// then training and normalised-region calibration as `predict train` does on generated data.
pub(crate) fn train_from_bag(
    scenario: &Scenario,
    opts: &TrainOptions,
    out: &Path,
    from: &FromBag,
) -> Result<()> {
    let map = crate::options::topic_map(from.topic_map.as_deref(), scenario)?;
    let data = import_datasets(&from.bag, scenario, &map, &from.import)?;
    let mut train_sets = vec![None; scenario.targets.len()];
    for d in &data {
        println!(
            "{} target {}: {} poses on {} over {:.1} s → D_tra {} and D_cal {} trajectories of \
             {} steps",
            from.bag.display(),
            d.train.target,
            d.poses,
            d.topic,
            d.span_s,
            d.train.trajectories.len(),
            d.calibration.trajectories.len(),
            d.train.trajectories[0].len()
        );
        train_sets[d.target] = Some(d.train.clone());
    }
    let (mut model, started, trained) =
        train_with_progress(scenario, opts, out, |stop, progress| {
            planner::predict::rnn::train_scene_on(scenario, opts, &train_sets, stop, progress)
        })?;
    let layout = Layout::for_scenario(scenario);
    let delta = scenario.params.delta;
    let spec = CalibrationSpec {
        times: layout.times.clone(),
        horizon: layout.horizon,
        block: layout.block,
    };
    let mut targets = Vec::new();
    let mut size = usize::MAX;
    for m in 0..scenario.targets.len() {
        let Some(d) = data.iter().find(|d| d.target == m) else {
            targets.push(planner::predict::Calibration::zero(
                RegionRule::Normalized,
                delta,
                layout.horizon,
                layout.times.clone(),
            ));
            continue;
        };
        let sigma = &d.train.trajectories[..d.train.trajectories.len().min(SIGMA_SPLIT)];
        let table = ScoreTable::fit(&model, m, &d.calibration.trajectories, sigma, &spec)?;
        let k = table.size();
        size = size.min(k);
        if ((k + 1) as f64 * (1.0 - delta)).ceil() as usize > k {
            eprintln!(
                "warning: target {}: K = {k} calibration trajectories are too few for δ = {delta}: \
                 its regions are unbounded (record longer or use a shorter --window)",
                d.train.target
            );
        }
        targets.push(table.calibration(RegionRule::Normalized, delta));
    }
    save_calibrated(
        &mut model,
        scenario,
        opts,
        out,
        (targets, size),
        (started, trained),
        &format!(" on {}", from.bag.display()),
    )
}
