//! LSTM and GRU trajectory predictors (candle, CPU), trained by MSE on D_tra.
//!
//! # Representation
//!
//! One small network per moving target. A prediction at step `t` reads `window` samples of the
//! history spaced `input_stride` steps apart (the latest is `Y_t`; samples before step 0 repeat
//! `Y_0`, i.e. the target waited there). Each sample gives 5 features:
//!
//! - its position, centred on the workspace and divided by its half-extent;
//! - its displacement over the previous `input_stride` steps, divided by `v·input_stride·dt`
//!   (`v` = the target's nominal speed × (1 + spread), so features stay within ±1);
//! - its mission time `min(k, H)/H` (targets may appear late; past the horizon nothing moves).
//!
//! The recurrent layer (one layer, `hidden` units) runs over the window; a linear head maps its
//! last hidden state to `2·⌈H/block⌉` numbers: the average velocity from `Y_t` to each output
//! point `t + h_j` (`h_j = min(j·block, H)`, 10 s apart), divided by `v`. Positions between
//! output points are linear interpolations (from `Y_t` at `h = 0`). The loss is the MSE of
//! these normalised velocities, so every output point weighs the same.
//!
//! Training draws `samples_per_trajectory` prediction times per D_tra trajectory, uniformly in
//! `[0, H]`, shuffles with its own seeded generator and initialises weights from the same seed,
//! so a seed reproduces the weights bit for bit on one machine.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::rnn::{GRU, GRUConfig, LSTM, LSTMConfig, RNN};
use candle_nn::{Linear, Module, Optimizer, VarBuilder, VarMap};
use nalgebra::Point2;
use rand::{RngExt, SeedableRng};

use super::dataset::{DATASET_SIZE, DEFAULT_DATA_SEED, DataSet, Layout, Split, fnv1a};
use super::{Calibration, PredictError, Predictor, check_history};
pub use super::{RnnKind, ShippedCalibration};
use crate::scene::Scenario;

/// Features per history sample.
pub const FEATURES: usize = 5;

/// Gates per cell: 4 for an LSTM, 3 for a GRU.
fn gates(kind: RnnKind) -> usize {
    match kind {
        RnnKind::Lstm => 4,
        RnnKind::Gru => 3,
    }
}

/// Architecture and time layout shared by every target network of a scene.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RnnConfig {
    /// Cell type.
    pub kind: RnnKind,
    /// Hidden units.
    pub hidden: usize,
    /// History samples read.
    pub window: usize,
    /// Steps between history samples.
    pub input_stride: usize,
    /// Steps between output points (the union-bound block).
    pub block: usize,
    /// Horizon |H|, steps.
    pub horizon: usize,
    /// Longest accepted history, steps.
    pub max_history: usize,
    /// Time step, s.
    pub dt: f64,
}

impl RnnConfig {
    /// Output points per prediction.
    pub fn outputs(&self) -> usize {
        self.horizon.div_ceil(self.block)
    }

    /// Horizon step of output point `j` (0-based).
    fn output_step(&self, j: usize) -> usize {
        ((j + 1) * self.block).min(self.horizon)
    }
}

/// Per-target input/output scaling.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scaling {
    /// Workspace centre.
    pub centre: [f64; 2],
    /// Workspace half-extent, m.
    pub extent: f64,
    /// Speed scale v, m/s.
    pub speed: f64,
}

impl Scaling {
    fn for_target(scenario: &Scenario, m: usize) -> Option<Scaling> {
        let w = &scenario.workspace;
        let (_, speed) = scenario.targets[m].motion.speed_bounds()?;
        Some(Scaling {
            centre: [(w.min.x + w.max.x) / 2.0, (w.min.y + w.max.y) / 2.0],
            extent: ((w.max.x - w.min.x).max(w.max.y - w.min.y) / 2.0).max(1e-9),
            speed: speed.max(1e-9),
        })
    }
}

/// A hash of everything in a scene that shapes its targets' motion (names, motion models,
/// obstacles, workspace, dt, horizon): weights trained for one scene refuse another.
pub fn scene_fingerprint(scenario: &Scenario) -> u64 {
    let key = serde_json::json!({
        "targets": scenario.targets,
        "obstacles": scenario.obstacles,
        "workspace": scenario.workspace,
        "dt": scenario.params.dt,
        "horizon": scenario.params.horizon,
    });
    fnv1a(key.to_string().as_bytes())
}

enum Cell {
    Lstm(LSTM),
    Gru(GRU),
}

struct TargetNet {
    cell: Cell,
    head: Linear,
    scaling: Scaling,
    /// The weights by name (`rnn.weight_ih_l0`, …, `head.bias`), for saving.
    tensors: HashMap<String, Tensor>,
}

impl TargetNet {
    /// A network over fixed (detached) weights.
    fn from_tensors(
        cfg: &RnnConfig,
        tensors: HashMap<String, Tensor>,
        scaling: Scaling,
    ) -> candle_core::Result<Self> {
        let vb = VarBuilder::from_tensors(tensors.clone(), DType::F32, &Device::Cpu);
        let mut net = TargetNet::build(cfg, vb, scaling)?;
        net.tensors = tensors;
        Ok(net)
    }

    fn build(cfg: &RnnConfig, vb: VarBuilder, scaling: Scaling) -> candle_core::Result<Self> {
        let cell = match cfg.kind {
            RnnKind::Lstm => Cell::Lstm(LSTM::new(
                FEATURES,
                cfg.hidden,
                LSTMConfig::default(),
                vb.pp("rnn"),
            )?),
            RnnKind::Gru => Cell::Gru(GRU::new(
                FEATURES,
                cfg.hidden,
                GRUConfig::default(),
                vb.pp("rnn"),
            )?),
        };
        let head = candle_nn::linear(cfg.hidden, 2 * cfg.outputs(), vb.pp("head"))?;
        Ok(TargetNet {
            cell,
            head,
            scaling,
            tensors: HashMap::new(),
        })
    }

    /// `x`: (batch, window, FEATURES) → (batch, 2·outputs).
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = match &self.cell {
            Cell::Lstm(l) => l.seq(x)?.pop().map(|s| s.h),
            Cell::Gru(g) => g.seq(x)?.pop().map(|s| s.h),
        }
        .ok_or_else(|| candle_core::Error::Msg("empty input window".into()))?;
        self.head.forward(&h)
    }
}

/// Names and shapes of one target network's tensors (without the `<target>/` prefix).
fn tensor_shapes(cfg: &RnnConfig) -> Vec<(String, Vec<usize>)> {
    let g = gates(cfg.kind) * cfg.hidden;
    vec![
        ("rnn.weight_ih_l0".into(), vec![g, FEATURES]),
        ("rnn.weight_hh_l0".into(), vec![g, cfg.hidden]),
        ("rnn.bias_ih_l0".into(), vec![g]),
        ("rnn.bias_hh_l0".into(), vec![g]),
        ("head.weight".into(), vec![2 * cfg.outputs(), cfg.hidden]),
        ("head.bias".into(), vec![2 * cfg.outputs()]),
    ]
}

/// Input features of one history (`window × FEATURES`, oldest sample first).
fn features(cfg: &RnnConfig, s: &Scaling, history: &[Point2<f64>], out: &mut Vec<f32>) {
    let t = history.len() as isize - 1;
    let stride = cfg.input_stride as isize;
    let at = |k: isize| history[k.clamp(0, t) as usize];
    let disp_scale = s.speed * cfg.input_stride as f64 * cfg.dt;
    for i in 0..cfg.window as isize {
        let k = (t - (cfg.window as isize - 1 - i) * stride).max(0);
        let (p, prev) = (at(k), at(k - stride));
        out.extend_from_slice(&[
            ((p.x - s.centre[0]) / s.extent) as f32,
            ((p.y - s.centre[1]) / s.extent) as f32,
            ((p.x - prev.x) / disp_scale) as f32,
            ((p.y - prev.y) / disp_scale) as f32,
            (k.min(cfg.horizon as isize) as f64 / cfg.horizon as f64) as f32,
        ]);
    }
}

/// Training targets of a prediction at `t` on trajectory `y` (normalised average velocities).
fn targets(cfg: &RnnConfig, s: &Scaling, y: &[Point2<f64>], t: usize, out: &mut Vec<f32>) {
    let last = y[y.len() - 1];
    for j in 0..cfg.outputs() {
        let h = cfg.output_step(j);
        let d = y.get(t + h).copied().unwrap_or(last) - y[t];
        let scale = s.speed * h as f64 * cfg.dt;
        out.extend_from_slice(&[(d.x / scale) as f32, (d.y / scale) as f32]);
    }
}

/// Fine-step path `Y_{t+1..t+horizon}` from the network output.
fn decode(
    cfg: &RnnConfig,
    s: &Scaling,
    origin: Point2<f64>,
    raw: &[f32],
    horizon: usize,
) -> Vec<Point2<f64>> {
    let point = |j: usize| {
        let h = cfg.output_step(j) as f64;
        let scale = s.speed * h * cfg.dt;
        origin + nalgebra::Vector2::new(raw[2 * j] as f64, raw[2 * j + 1] as f64) * scale
    };
    let mut out = Vec::with_capacity(horizon);
    let (mut j, mut prev_h, mut prev_p) = (0usize, 0usize, origin);
    let mut next_p = point(0);
    for h in 1..=horizon {
        while h > cfg.output_step(j) {
            prev_h = cfg.output_step(j);
            prev_p = next_p;
            j += 1;
            next_p = point(j);
        }
        let span = (cfg.output_step(j) - prev_h) as f64;
        let f = (h - prev_h) as f64 / span;
        out.push(prev_p + (next_p - prev_p) * f);
    }
    out
}

/// LSTM or GRU predictor for every target of one scene (static targets stay put).
pub struct RnnPredictor {
    config: RnnConfig,
    nets: Vec<Option<TargetNet>>,
    names: Vec<String>,
    fingerprint: u64,
    seed: u64,
    calibration: Option<ShippedCalibration>,
}

impl std::fmt::Debug for RnnPredictor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RnnPredictor")
            .field("config", &self.config)
            .field("targets", &self.names)
            .finish_non_exhaustive()
    }
}

fn model_err(e: candle_core::Error) -> PredictError {
    PredictError::Model(format!("network: {e}"))
}

impl RnnPredictor {
    /// The configuration.
    pub fn config(&self) -> &RnnConfig {
        &self.config
    }

    /// The training seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The calibration stored with the weights, if any.
    pub fn shipped_calibration(&self) -> Option<&ShippedCalibration> {
        self.calibration.as_ref()
    }

    /// Attaches a calibration (saved with the weights).
    pub fn set_calibration(&mut self, calibration: ShippedCalibration) {
        self.calibration = Some(calibration);
    }

    /// Whether these weights were trained for `scenario`.
    pub fn fits(&self, scenario: &Scenario) -> bool {
        self.fingerprint == scene_fingerprint(scenario)
    }

    fn net(&self, target: usize) -> Result<Option<&TargetNet>, PredictError> {
        self.nets
            .get(target)
            .map(Option::as_ref)
            .ok_or_else(|| PredictError::Model(format!("no target {target} in this model")))
    }

    fn check(
        &self,
        target: usize,
        history: &[Point2<f64>],
        horizon: usize,
    ) -> Result<(), PredictError> {
        check_history(target, history)?;
        if history.len() > self.config.max_history {
            return Err(PredictError::TooLong {
                target,
                len: history.len(),
                max: self.config.max_history,
            });
        }
        if horizon > self.config.horizon {
            return Err(PredictError::Model(format!(
                "target {target}: horizon of {horizon} steps exceeds the trained {}",
                self.config.horizon
            )));
        }
        Ok(())
    }
}

impl Predictor for RnnPredictor {
    fn name(&self) -> &str {
        self.config.kind.name()
    }

    fn predict(
        &self,
        target: usize,
        history: &[Point2<f64>],
        horizon: usize,
    ) -> Result<Vec<Point2<f64>>, PredictError> {
        let mut out = self.predict_batch(target, &[history], horizon)?;
        Ok(out.pop().unwrap_or_default())
    }

    fn predict_batch(
        &self,
        target: usize,
        histories: &[&[Point2<f64>]],
        horizon: usize,
    ) -> Result<Vec<Vec<Point2<f64>>>, PredictError> {
        for h in histories {
            self.check(target, h, horizon)?;
        }
        let Some(net) = self.net(target)? else {
            return Ok(histories
                .iter()
                .map(|h| vec![h[h.len() - 1]; horizon])
                .collect());
        };
        if histories.is_empty() {
            return Ok(Vec::new());
        }
        let cfg = &self.config;
        let mut x = Vec::with_capacity(histories.len() * cfg.window * FEATURES);
        for h in histories {
            features(cfg, &net.scaling, h, &mut x);
        }
        let x = Tensor::from_vec(x, (histories.len(), cfg.window, FEATURES), &Device::Cpu)
            .map_err(model_err)?;
        let raw: Vec<Vec<f32>> = net
            .forward(&x)
            .and_then(|y| y.to_vec2())
            .map_err(model_err)?;
        Ok(histories
            .iter()
            .zip(&raw)
            .map(|(h, r)| decode(cfg, &net.scaling, h[h.len() - 1], r, horizon))
            .collect())
    }
}

/// Training options.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// Cell type.
    pub kind: RnnKind,
    /// Hidden units.
    pub hidden: usize,
    /// History samples read.
    pub window: usize,
    /// Seconds between history samples.
    pub input_stride_s: f64,
    /// Passes over the training windows.
    pub epochs: usize,
    /// Windows per optimiser step.
    pub batch: usize,
    /// Prediction times drawn per training trajectory.
    pub samples_per_trajectory: usize,
    /// D_tra trajectories used (at most [`DATASET_SIZE`] make sense).
    pub trajectories: usize,
    /// AdamW learning rate (decays linearly to a tenth).
    pub learning_rate: f64,
    /// Seed of initialisation, sampling and shuffling.
    pub seed: u64,
    /// Base seed of the data sets.
    pub data_seed: u64,
}

impl TrainOptions {
    /// The shipped models' settings.
    pub fn shipped(kind: RnnKind) -> TrainOptions {
        TrainOptions {
            kind,
            hidden: 32,
            window: 8,
            input_stride_s: 4.0,
            epochs: 12,
            batch: 128,
            samples_per_trajectory: 16,
            trajectories: DATASET_SIZE,
            learning_rate: 4e-3,
            seed: 1,
            data_seed: DEFAULT_DATA_SEED,
        }
    }

    /// A tiny model for tests (seconds to train).
    pub fn tiny(kind: RnnKind) -> TrainOptions {
        TrainOptions {
            hidden: 8,
            window: 4,
            epochs: 2,
            batch: 64,
            samples_per_trajectory: 4,
            trajectories: 100,
            ..TrainOptions::shipped(kind)
        }
    }
}

/// Progress of training, reported after every optimiser step.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainProgress {
    /// Target being trained.
    pub target: String,
    /// Its index among the scene's moving targets, and their count.
    pub target_index: usize,
    /// Moving targets in the scene.
    pub targets: usize,
    /// Epoch (1-based) and number of epochs.
    pub epoch: usize,
    /// Epochs in all.
    pub epochs: usize,
    /// Steps done in this target's training, and in all.
    pub step: usize,
    /// Steps per target.
    pub steps: usize,
    /// Mean loss of the current epoch so far (normalised velocity MSE).
    pub loss: f64,
}

fn uniform(rng: &mut super::trajectory::TrajectoryRng, n: usize, bound: f64) -> Vec<f32> {
    (0..n)
        .map(|_| ((rng.random::<f64>() * 2.0 - 1.0) * bound) as f32)
        .collect()
}

/// Trains one network per moving target of `scenario` on its D_tra. `stop` interrupts
/// (checked every step: returns [`PredictError::Interrupted`]); `progress` sees every step.
pub fn train_scene(
    scenario: &Scenario,
    opts: &TrainOptions,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<RnnPredictor, PredictError> {
    train_scene_with(
        scenario,
        opts,
        &mut |m| {
            Ok(DataSet::generate(
                scenario,
                m,
                Split::Train,
                opts.trajectories,
                opts.data_seed,
            ))
        },
        stop,
        progress,
    )
}

/// Like [`train_scene`] on given training sets: `data[m]` is D_tra of target `m` (e.g.
/// imported from recorded trajectories); every moving target needs one, static targets are
/// ignored. At most `opts.trajectories` of each are used.
pub fn train_scene_on(
    scenario: &Scenario,
    opts: &TrainOptions,
    data: &[Option<DataSet>],
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<RnnPredictor, PredictError> {
    train_scene_with(
        scenario,
        opts,
        &mut |m| {
            let name = &scenario.targets[m].name;
            let mut d = data.get(m).cloned().flatten().ok_or_else(|| {
                PredictError::Model(format!("no training data for target {name}"))
            })?;
            d.trajectories.retain(|y| !y.is_empty());
            d.trajectories.truncate(opts.trajectories);
            if d.trajectories.is_empty() {
                return Err(PredictError::Model(format!(
                    "the training data of target {name} has no trajectory"
                )));
            }
            Ok(d)
        },
        stop,
        progress,
    )
}

fn train_scene_with(
    scenario: &Scenario,
    opts: &TrainOptions,
    data_for: &mut dyn FnMut(usize) -> Result<DataSet, PredictError>,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<RnnPredictor, PredictError> {
    if opts.hidden == 0 || opts.window == 0 || opts.batch == 0 || opts.epochs == 0 {
        return Err(PredictError::Model(
            "training needs hidden, window, batch and epochs ≥ 1".into(),
        ));
    }
    let layout = Layout::for_scenario(scenario);
    let config = RnnConfig {
        kind: opts.kind,
        hidden: opts.hidden,
        window: opts.window,
        input_stride: ((opts.input_stride_s / layout.dt).round() as usize).max(1),
        block: layout.block,
        horizon: layout.horizon,
        max_history: layout.max_history,
        dt: layout.dt,
    };
    // Targets with a motion model to learn from (one without is predicted by CV).
    let moving: Vec<usize> = (0..scenario.targets.len())
        .filter(|&m| scenario.targets[m].moves_by_model())
        .collect();
    let mut nets = Vec::with_capacity(scenario.targets.len());
    for m in 0..scenario.targets.len() {
        let scaling = Scaling::for_target(scenario, m).filter(|_| moving.contains(&m));
        let Some(scaling) = scaling else {
            nets.push(None);
            continue;
        };
        let index = moving.iter().position(|&x| x == m).unwrap_or(0);
        let data = data_for(m)?;
        let net = train_target(
            &config,
            scaling,
            &data,
            opts,
            opts.seed ^ fnv1a(scenario.targets[m].name.as_bytes()),
            stop,
            &mut |step, steps, epoch, loss| {
                progress(&TrainProgress {
                    target: scenario.targets[m].name.clone(),
                    target_index: index,
                    targets: moving.len(),
                    epoch,
                    epochs: opts.epochs,
                    step,
                    steps,
                    loss,
                })
            },
        )?;
        nets.push(Some(net));
    }
    Ok(RnnPredictor {
        config,
        nets,
        names: scenario.targets.iter().map(|t| t.name.clone()).collect(),
        fingerprint: scene_fingerprint(scenario),
        seed: opts.seed,
        calibration: None,
    })
}

fn train_target(
    cfg: &RnnConfig,
    scaling: Scaling,
    data: &DataSet,
    opts: &TrainOptions,
    seed: u64,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(usize, usize, usize, f64),
) -> Result<TargetNet, PredictError> {
    let mut rng = super::trajectory::TrajectoryRng::seed_from_u64(seed);
    // Windows: (trajectory, prediction time) pairs, t uniform in [0, H].
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for y in &data.trajectories {
        for _ in 0..opts.samples_per_trajectory {
            let t = rng.random_range(0..=cfg.horizon.min(y.len() - 1));
            features(cfg, &scaling, &y[..=t], &mut xs);
            targets(cfg, &scaling, y, t, &mut ys);
        }
    }
    let n = xs.len() / (cfg.window * FEATURES);
    let out_dim = 2 * cfg.outputs();
    // Seeded initialisation (PyTorch's uniform ±1/√hidden for the cell and the head).
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let bound = 1.0 / (cfg.hidden as f64).sqrt();
    {
        let mut data = varmap
            .data()
            .lock()
            .map_err(|_| PredictError::Model("poisoned".into()))?;
        for (name, shape) in tensor_shapes(cfg) {
            let count = shape.iter().product();
            let init = if name == "head.bias" {
                vec![0.0; count]
            } else {
                uniform(&mut rng, count, bound)
            };
            let var = Var::from_vec(init, shape, &dev).map_err(model_err)?;
            data.insert(name, var);
        }
    }
    let net = TargetNet::build(
        cfg,
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
        scaling,
    )
    .map_err(model_err)?;
    let mut opt = candle_nn::AdamW::new(
        varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: opts.learning_rate,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .map_err(model_err)?;
    let per_epoch = n.div_ceil(opts.batch);
    let steps = per_epoch * opts.epochs;
    let mut order: Vec<usize> = (0..n).collect();
    let mut step = 0;
    let row = cfg.window * FEATURES;
    for epoch in 1..=opts.epochs {
        // Fisher–Yates with the seeded generator.
        for i in (1..order.len()).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        let (mut sum, mut count) = (0.0, 0usize);
        for chunk in order.chunks(opts.batch) {
            if stop.load(Ordering::Relaxed) {
                return Err(PredictError::Interrupted);
            }
            let mut bx = Vec::with_capacity(chunk.len() * row);
            let mut by = Vec::with_capacity(chunk.len() * out_dim);
            for &i in chunk {
                bx.extend_from_slice(&xs[i * row..(i + 1) * row]);
                by.extend_from_slice(&ys[i * out_dim..(i + 1) * out_dim]);
            }
            let bx = Tensor::from_vec(bx, (chunk.len(), cfg.window, FEATURES), &dev)
                .map_err(model_err)?;
            let by = Tensor::from_vec(by, (chunk.len(), out_dim), &dev).map_err(model_err)?;
            let loss = net
                .forward(&bx)
                .and_then(|p| candle_nn::loss::mse(&p, &by))
                .map_err(model_err)?;
            opt.backward_step(&loss).map_err(model_err)?;
            let l = loss.to_scalar::<f32>().map_err(model_err)? as f64;
            sum += l * chunk.len() as f64;
            count += chunk.len();
            step += 1;
            let frac = step as f64 / steps as f64;
            opt.set_learning_rate(opts.learning_rate * (1.0 - 0.9 * frac));
            progress(step, steps, epoch, sum / count as f64);
        }
    }
    // Detach the trained weights from the optimiser's variables.
    let tensors: HashMap<String, Tensor> = varmap
        .data()
        .lock()
        .map_err(|_| PredictError::Model("poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    TargetNet::from_tensors(cfg, tensors, scaling).map_err(model_err)
}

// ---------------------------------------------------------------------------------------------
// Safetensors files.

/// Metadata stored in the safetensors header under the key `umbrella`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Meta {
    format: u32,
    scene: String,
    fingerprint: String,
    seed: u64,
    config: RnnConfig,
    /// `(name, scaling)` per target, `None` for static targets.
    targets: Vec<(String, Option<Scaling>)>,
    calibration: Option<CalMeta>,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct CalMeta {
    rule: super::RegionRule,
    delta: f64,
    size: usize,
    times: Vec<usize>,
}

const FORMAT: u32 = 1;

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl RnnPredictor {
    /// The model (and its calibration, if attached) as a safetensors file: tensors
    /// `<target>/rnn.*`, `<target>/head.*`, `<target>/radii` ([grid, H], f32) and the
    /// configuration as JSON metadata under `umbrella`.
    pub fn to_safetensors(&self, scene: &str) -> Result<Vec<u8>, PredictError> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        let shapes = tensor_shapes(&self.config);
        for (name, net) in self.names.iter().zip(&self.nets) {
            let Some(net) = net else { continue };
            for (tname, shape) in &shapes {
                let t = net
                    .tensors
                    .get(tname)
                    .ok_or_else(|| PredictError::Model(format!("{name}: no tensor {tname}")))?;
                let v: Vec<f32> = t
                    .flatten_all()
                    .and_then(|t| t.to_vec1())
                    .map_err(model_err)?;
                owned.push((format!("{name}/{tname}"), shape.clone(), f32_bytes(&v)));
            }
        }
        let mut cal_meta = None;
        if let Some(c) = &self.calibration {
            for ((name, cal), net) in self.names.iter().zip(&c.targets).zip(&self.nets) {
                if net.is_none() {
                    continue; // static: zero radii
                }
                let flat: Vec<f32> = cal.radii.iter().flatten().map(|&r| r as f32).collect();
                owned.push((
                    format!("{name}/radii"),
                    vec![cal.times.len(), cal.horizon],
                    f32_bytes(&flat),
                ));
            }
            cal_meta = Some(CalMeta {
                rule: c.rule,
                delta: c.delta,
                size: c.size,
                times: c
                    .targets
                    .first()
                    .map(|t| t.times.clone())
                    .unwrap_or_default(),
            });
        }
        let meta = Meta {
            format: FORMAT,
            scene: scene.to_string(),
            fingerprint: format!("{:016x}", self.fingerprint),
            seed: self.seed,
            config: self.config.clone(),
            targets: self
                .names
                .iter()
                .zip(&self.nets)
                .map(|(n, net)| (n.clone(), net.as_ref().map(|x| x.scaling)))
                .collect(),
            calibration: cal_meta,
        };
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
            .iter()
            .map(|(n, shape, bytes)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| PredictError::Model(format!("tensor {n}: {e}")))
            })
            .collect::<Result<_, _>>()?;
        let info = HashMap::from([(
            "umbrella".to_string(),
            serde_json::to_string(&meta).map_err(|e| PredictError::Model(e.to_string()))?,
        )]);
        safetensors::serialize(views, Some(info)).map_err(|e| PredictError::Model(e.to_string()))
    }

    /// Loads a model saved by [`RnnPredictor::to_safetensors`] for `scenario`; `origin` names
    /// the file in errors. Refuses weights of another scene, missing tensors and wrong shapes.
    pub fn from_safetensors(
        bytes: &[u8],
        origin: &str,
        scenario: &Scenario,
    ) -> Result<RnnPredictor, PredictError> {
        let bad = |why: String| PredictError::Weights {
            path: origin.to_string(),
            why,
        };
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("not a safetensors file ({e})")))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(format!("unreadable header ({e})")))?;
        let meta_json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("umbrella"))
            .ok_or_else(|| bad("no `umbrella` metadata (not an umbrella predictor)".into()))?;
        let meta: Meta =
            serde_json::from_str(meta_json).map_err(|e| bad(format!("bad metadata: {e}")))?;
        if meta.format != FORMAT {
            return Err(bad(format!("format {} (expected {FORMAT})", meta.format)));
        }
        let fingerprint = scene_fingerprint(scenario);
        if meta.fingerprint != format!("{fingerprint:016x}") {
            return Err(bad(format!(
                "trained for scene `{}` with other targets or timing than `{}` (retrain with \
                 `umbrella predict train --scene {}`)",
                meta.scene, scenario.name, scenario.name
            )));
        }
        let names: Vec<String> = scenario.targets.iter().map(|t| t.name.clone()).collect();
        if meta.targets.iter().map(|t| &t.0).ne(names.iter()) {
            return Err(bad("target list differs from the scene's".into()));
        }
        let cfg = meta.config.clone();
        if cfg.hidden == 0 || cfg.window == 0 || cfg.block == 0 || cfg.horizon == 0 {
            return Err(bad("degenerate configuration".into()));
        }
        let read = |name: &str, shape: &[usize]| -> Result<Vec<f32>, PredictError> {
            let v = st
                .tensor(name)
                .map_err(|_| bad(format!("missing tensor `{name}`")))?;
            if v.shape() != shape {
                return Err(bad(format!(
                    "tensor `{name}` has shape {:?}, expected {shape:?}",
                    v.shape()
                )));
            }
            if v.dtype() != safetensors::Dtype::F32 {
                return Err(bad(format!(
                    "tensor `{name}` is {:?}, expected F32",
                    v.dtype()
                )));
            }
            Ok(v.data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        let dev = Device::Cpu;
        let mut nets = Vec::new();
        for (name, scaling) in &meta.targets {
            let Some(scaling) = scaling else {
                nets.push(None);
                continue;
            };
            let mut map = HashMap::new();
            for (tname, shape) in tensor_shapes(&cfg) {
                let full = format!("{name}/{tname}");
                let v = read(&full, &shape)?;
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(bad(format!("tensor `{full}` holds NaN or inf")));
                }
                map.insert(tname, Tensor::from_vec(v, shape, &dev).map_err(model_err)?);
            }
            let net =
                TargetNet::from_tensors(&cfg, map, *scaling).map_err(|e| bad(e.to_string()))?;
            nets.push(Some(net));
        }
        let calibration = match &meta.calibration {
            None => None,
            Some(c) => {
                let mut targets = Vec::new();
                for (name, scaling) in &meta.targets {
                    let v = if scaling.is_some() {
                        read(&format!("{name}/radii"), &[c.times.len(), cfg.horizon])?
                    } else {
                        vec![0.0; c.times.len() * cfg.horizon]
                    };
                    targets.push(Calibration {
                        rule: c.rule,
                        delta: c.delta,
                        horizon: cfg.horizon,
                        times: c.times.clone(),
                        radii: v
                            .chunks(cfg.horizon)
                            .map(|r| r.iter().map(|&x| x as f64).collect())
                            .collect(),
                    });
                }
                Some(ShippedCalibration {
                    rule: c.rule,
                    delta: c.delta,
                    size: c.size,
                    targets,
                })
            }
        };
        Ok(RnnPredictor {
            config: cfg,
            nets,
            names,
            fingerprint,
            seed: meta.seed,
            calibration,
        })
    }

    /// Reads a weights file (see [`RnnPredictor::from_safetensors`]).
    pub fn load(path: &std::path::Path, scenario: &Scenario) -> Result<RnnPredictor, PredictError> {
        let bytes = std::fs::read(path).map_err(|e| PredictError::Weights {
            path: path.display().to_string(),
            why: if e.kind() == std::io::ErrorKind::NotFound {
                format!(
                    "file not found (train it with `umbrella predict train --scene {}`)",
                    scenario.name
                )
            } else {
                e.to_string()
            },
        })?;
        RnnPredictor::from_safetensors(&bytes, &path.display().to_string(), scenario)
    }

    /// Writes the weights file atomically (a temporary file renamed into place).
    pub fn save(&self, path: &std::path::Path, scene: &str) -> Result<(), PredictError> {
        let bytes = self.to_safetensors(scene)?;
        let io = |e: std::io::Error| PredictError::Io {
            path: path.display().to_string(),
            why: e.to_string(),
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let tmp = path.with_extension("safetensors.tmp");
        std::fs::write(&tmp, bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }
}
