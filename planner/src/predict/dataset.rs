//! Trajectory data sets per scene and target: D_tra (training), D_cal (calibration) and fresh
//! test sets, reproducible from seeds, plus a small CSV file format.
//!
//! # Time layout
//!
//! Every data set of a scene shares one [`Layout`]: trajectories are sampled at the scene's
//! `dt` from mission time 0 for `max_history + horizon` steps, so that a prediction made at any
//! step `t < max_history` (history `Y_0..=t`) has its whole horizon `t+1..=t+H` in the data.
//! `max_history` covers [`PREDICTION_RANGE_S`] (the default length of an online run).
//!
//! # Seeds
//!
//! D_tra and D_cal of target `m` of scene `S` use fixed seeds derived from `(S, m, split)` and a
//! base seed ([`DEFAULT_DATA_SEED`] unless given); test sets derive theirs from a user seed
//! through a different domain tag, so no test seed ever reproduces a training or calibration
//! stream.
//!
//! # File format (`umbrella-trajectories v1`)
//!
//! UTF-8 CSV. Lines starting with `#` are comments; the first comment may carry `key=value`
//! pairs (`scene`, `target`, `split`, `seed`, `dt`). Then the header `trajectory,step,x,y` and one
//! row per sample: trajectory index (0, 1, … in order), step index (0, 1, … in order within
//! each trajectory) and the position in scene metres. Trajectories may differ in length.
//!
//! ```text
//! # umbrella-trajectories v1 scene=scene-1 target=a split=tra seed=7 dt=1
//! trajectory,step,x,y
//! 0,0,151.2,228.9
//! 0,1,157.1,229.3
//! ```

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Point2;

use super::{PredictError, Trajectory, TrajectoryModel};
use crate::scene::Scenario;

/// Predictions are supported (trained, calibrated) at every step of this mission-time range, s.
pub const PREDICTION_RANGE_S: f64 = 1000.0;

/// Base seed of D_tra and D_cal unless the caller gives another.
pub const DEFAULT_DATA_SEED: u64 = 7;

/// Size of D_tra and of D_cal per target.
pub const DATASET_SIZE: usize = 1000;

/// Calibration grid spacing within the horizon's first window, s.
const GRID_FINE_S: f64 = 10.0;
/// Calibration grid spacing after that, s (targets of the embedded scenes rest there).
const GRID_COARSE_S: f64 = 100.0;
/// Union-bound block (and RNN output spacing), s.
const BLOCK_S: f64 = 10.0;

/// The shared time layout of a scene's data sets, predictors and regions.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Time step, s.
    pub dt: f64,
    /// Prediction horizon |H|, steps.
    pub horizon: usize,
    /// Fine steps per union-bound block and per RNN output point (10 s).
    pub block: usize,
    /// Longest supported history (steps): predictions at `t ≤ max_history − 1`.
    pub max_history: usize,
    /// Calibration grid of prediction steps: every step in the first 10 s, every 10 s below
    /// the horizon, then every 100 s. The first 10 s are where a predictor's history fills:
    /// constant velocity stands still at step 0 and moves from step 1 on, so the regions and
    /// error paths of step 0 do not describe its forecasts at steps 1–9.
    pub times: Vec<usize>,
}

impl Layout {
    /// The layout of `scenario`.
    pub fn for_scenario(scenario: &Scenario) -> Layout {
        let dt = scenario.params.dt;
        let horizon = scenario.horizon_steps();
        let steps_of = |s: f64| ((s / dt).round() as usize).max(1);
        let max_history = steps_of(PREDICTION_RANGE_S) + 1;
        let fine = steps_of(GRID_FINE_S);
        let mut times: Vec<usize> = (0..fine.min(horizon))
            .chain((fine..horizon).step_by(fine))
            .collect();
        let mut t = horizon;
        while t < max_history {
            times.push(t);
            t += steps_of(GRID_COARSE_S);
        }
        Layout {
            dt,
            horizon,
            block: steps_of(BLOCK_S).min(horizon),
            max_history,
            times,
        }
    }

    /// Steps per data-set trajectory.
    pub fn trajectory_steps(&self) -> usize {
        self.max_history + self.horizon
    }

    /// Grid times inside the first horizon (where the targets of the embedded scenes move),
    /// every 10 s: the prediction times of evaluations and tests.
    pub fn eval_times(&self) -> Vec<usize> {
        self.times
            .iter()
            .copied()
            .filter(|&t| t < self.horizon && t % self.block == 0)
            .collect()
    }
}

/// Which data set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// D_tra: training (and the σ split of normalised regions).
    Train,
    /// D_cal: conformal calibration.
    Calibration,
    /// Fresh test trajectories from a user seed.
    Test(u64),
}

impl Split {
    /// `tra`, `cal` or `test`.
    pub fn tag(&self) -> &'static str {
        match self {
            Split::Train => "tra",
            Split::Calibration => "cal",
            Split::Test(_) => "test",
        }
    }
}

/// FNV-1a over bytes (stable across platforms and Rust versions).
pub(crate) fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The seed of a split of target `target` of scene `scene` (base seed `base` for D_tra/D_cal).
pub fn split_seed(scene: &str, target: &str, split: Split, base: u64) -> u64 {
    let (domain, seed) = match split {
        Split::Train => ("train", base),
        Split::Calibration => ("calibration", base),
        Split::Test(s) => ("fresh-test", s),
    };
    fnv1a(format!("{scene}/{target}/{domain}").as_bytes())
        ^ seed.wrapping_mul(0xA24B_AED4_963E_E407)
}

/// A data set of one target's trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct DataSet {
    /// Scene name.
    pub scene: String,
    /// Target name.
    pub target: String,
    /// Split tag (`tra`, `cal`, `test`, or whatever a file said).
    pub split: String,
    /// Seed the trajectories were drawn from (0 when unknown).
    pub seed: u64,
    /// Time step, s.
    pub dt: f64,
    /// The trajectories.
    pub trajectories: Vec<Trajectory>,
}

impl DataSet {
    /// Draws `count` trajectories of target `m` of `scenario` for `split` (base seed `base`
    /// for D_tra and D_cal), `layout.trajectory_steps()` steps each.
    pub fn generate(
        scenario: &Scenario,
        m: usize,
        split: Split,
        count: usize,
        base: u64,
    ) -> DataSet {
        DataSet::generate_with(scenario, m, split, count, base, 1.0)
    }

    /// Like [`DataSet::generate`] with every speed multiplied by `speed_factor` (shifted data).
    pub fn generate_with(
        scenario: &Scenario,
        m: usize,
        split: Split,
        count: usize,
        base: u64,
        speed_factor: f64,
    ) -> DataSet {
        let layout = Layout::for_scenario(scenario);
        let target = &scenario.targets[m].name;
        let seed = split_seed(&scenario.name, target, split, base);
        let model = TrajectoryModel::new(scenario, m, layout.dt, layout.trajectory_steps())
            .with_speed_factor(speed_factor);
        DataSet {
            scene: scenario.name.clone(),
            target: target.clone(),
            split: split.tag().to_string(),
            seed,
            dt: layout.dt,
            trajectories: model.sample_many(seed, count),
        }
    }

    /// The data set as `umbrella-trajectories v1` CSV text.
    pub fn to_csv(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# umbrella-trajectories v1 scene={} target={} split={} seed={} dt={}",
            self.scene, self.target, self.split, self.seed, self.dt
        );
        out.push_str("trajectory,step,x,y\n");
        for (i, y) in self.trajectories.iter().enumerate() {
            for (k, p) in y.iter().enumerate() {
                let _ = writeln!(out, "{i},{k},{},{}", p.x, p.y);
            }
        }
        out
    }

    /// Parses `umbrella-trajectories v1` CSV text; `origin` names the source in errors.
    pub fn from_csv(text: &str, origin: &str) -> Result<DataSet, PredictError> {
        let bad = |line: usize, why: String| PredictError::Data {
            origin: origin.to_string(),
            line,
            why,
        };
        let mut set = DataSet {
            scene: String::new(),
            target: String::new(),
            split: String::new(),
            seed: 0,
            dt: 0.0,
            trajectories: Vec::new(),
        };
        let mut header_seen = false;
        for (n, raw) in text.lines().enumerate() {
            let line = n + 1;
            let l = raw.trim();
            if l.is_empty() {
                continue;
            }
            if let Some(comment) = l.strip_prefix('#') {
                for kv in comment.split_whitespace() {
                    let Some((k, v)) = kv.split_once('=') else {
                        continue;
                    };
                    match k {
                        "scene" => set.scene = v.to_string(),
                        "target" => set.target = v.to_string(),
                        "split" => set.split = v.to_string(),
                        "seed" => {
                            set.seed = v
                                .parse()
                                .map_err(|_| bad(line, format!("bad seed `{v}`")))?
                        }
                        "dt" => {
                            set.dt = v
                                .parse()
                                .ok()
                                .filter(|d: &f64| *d > 0.0 && d.is_finite())
                                .ok_or_else(|| bad(line, format!("bad dt `{v}`")))?
                        }
                        _ => {}
                    }
                }
                continue;
            }
            if !header_seen {
                let cols: Vec<&str> = l.split(',').map(str::trim).collect();
                if cols != ["trajectory", "step", "x", "y"] {
                    return Err(bad(
                        line,
                        format!("expected the header `trajectory,step,x,y`, found `{l}`"),
                    ));
                }
                header_seen = true;
                continue;
            }
            let cols: Vec<&str> = l.split(',').map(str::trim).collect();
            if cols.len() != 4 {
                return Err(bad(
                    line,
                    format!("expected 4 columns, found {}", cols.len()),
                ));
            }
            let idx = |s: &str, what: &str| {
                s.parse::<usize>()
                    .map_err(|_| bad(line, format!("bad {what} index `{s}`")))
            };
            let coord = |s: &str, what: &str| {
                s.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| bad(line, format!("{what} `{s}` is not a finite number")))
            };
            let (i, k) = (idx(cols[0], "trajectory")?, idx(cols[1], "step")?);
            let p = Point2::new(coord(cols[2], "x")?, coord(cols[3], "y")?);
            if i == set.trajectories.len() {
                set.trajectories.push(Vec::new());
            } else if i + 1 != set.trajectories.len() {
                return Err(bad(
                    line,
                    format!(
                        "trajectory {i} out of order (expected {} or {})",
                        set.trajectories.len().saturating_sub(1),
                        set.trajectories.len()
                    ),
                ));
            }
            let y = set.trajectories.last_mut().expect("pushed above");
            if k != y.len() {
                return Err(bad(
                    line,
                    format!(
                        "trajectory {i}: step {k} out of order (expected {})",
                        y.len()
                    ),
                ));
            }
            y.push(p);
        }
        if !header_seen {
            return Err(bad(0, "no `trajectory,step,x,y` header".into()));
        }
        if set.trajectories.is_empty() {
            return Err(bad(0, "no trajectories".into()));
        }
        if set.dt == 0.0 {
            return Err(bad(1, "missing `dt=` in the first comment".into()));
        }
        Ok(set)
    }

    /// Writes the CSV file.
    pub fn write(&self, path: &Path) -> Result<(), PredictError> {
        std::fs::write(path, self.to_csv()).map_err(|e| PredictError::Io {
            path: path.display().to_string(),
            why: e.to_string(),
        })
    }

    /// Reads a CSV file.
    pub fn read(path: &Path) -> Result<DataSet, PredictError> {
        let text = std::fs::read_to_string(path).map_err(|e| PredictError::Io {
            path: path.display().to_string(),
            why: e.to_string(),
        })?;
        DataSet::from_csv(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_of_scene_1() {
        let s = Scenario::load("scene-1").expect("scene");
        let l = Layout::for_scenario(&s);
        assert_eq!((l.horizon, l.block, l.max_history), (300, 10, 1001));
        assert_eq!(&l.times[..12], &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 20]);
        assert_eq!(l.times.last(), Some(&1000));
        assert_eq!(l.eval_times().len(), 30);
    }

    #[test]
    fn csv_round_trip_and_errors() {
        let s = Scenario::load("scene-1").expect("scene");
        let mut d = DataSet::generate(&s, 0, Split::Train, 3, DEFAULT_DATA_SEED);
        for y in &mut d.trajectories {
            y.truncate(5);
        }
        let back = DataSet::from_csv(&d.to_csv(), "mem").expect("parses");
        assert_eq!(back, d);
        let text = d.to_csv().replace("0,2,", "0,3,");
        let err = DataSet::from_csv(&text, "f.csv").unwrap_err().to_string();
        assert!(err.contains("f.csv:5") && err.contains("step 3"), "{err}");
        let err = DataSet::from_csv("# dt=1\nx,y\n", "g.csv")
            .unwrap_err()
            .to_string();
        assert!(err.contains("g.csv:2") && err.contains("header"), "{err}");
        let err = DataSet::from_csv("# dt=1\ntrajectory,step,x,y\n0,0,NaN,1\n", "h")
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a finite number"), "{err}");
    }

    #[test]
    fn splits_are_reproducible_and_distinct() {
        let s = Scenario::load("scene-2").expect("scene");
        let a = DataSet::generate(&s, 1, Split::Train, 4, DEFAULT_DATA_SEED);
        let b = DataSet::generate(&s, 1, Split::Train, 4, DEFAULT_DATA_SEED);
        let c = DataSet::generate(&s, 1, Split::Calibration, 4, DEFAULT_DATA_SEED);
        let t = DataSet::generate(&s, 1, Split::Test(DEFAULT_DATA_SEED), 4, 0);
        assert_eq!(a, b);
        assert_ne!(a.trajectories, c.trajectories);
        assert_ne!(a.trajectories, t.trajectories);
    }
}
