//! Predictor training data from bags: per-target trajectory data sets (D_tra, D_cal) cut from
//! the pose topics of the scene's moving targets.
//!
//! For each moving target (topic from the [`TopicMap`], the live node's map file format):
//!
//! 1. its poses (PoseStamped or Odometry; `header.stamp`, or the record time when zero) go
//!    through the scene's `mocap_to_scene` and are sorted by time;
//! 2. they are resampled at the scene's `dt` by linear interpolation on the grid
//!    `t_first + k·dt`; a gap between two poses longer than [`ImportOptions::max_gap_s`] is not
//!    bridged: the series is split there into segments;
//! 3. the grid is split in time: points before `t_first + (1 − cal_fraction)·(t_last − t_first)`
//!    are for D_tra, the rest for D_cal (a temporal split, so that no calibration trajectory
//!    shares samples with a training one);
//! 4. each part of each segment is cut into windows of `window_s` seconds starting every
//!    `stride_s` seconds (a part shorter than one window gives none); every window is one
//!    trajectory, step 0 at its start.
//!
//! Trajectories shorter than the prediction horizon are fine: training and calibration hold a
//! trajectory at its last position after its end.

use std::path::Path;

use nalgebra::{Point2, Point3};
use planner::predict::DataSet;
use planner::scene::Scenario;

use super::poses::read_pose_samples;
use super::replay::BagRunError;
use crate::mapping::{Role, TopicMap};

/// How bag poses become trajectories (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// Window (trajectory) length, s.
    pub window_s: f64,
    /// Start-to-start spacing of windows, s.
    pub stride_s: f64,
    /// Fraction of each target's time span used for D_cal (the end of the recording).
    pub cal_fraction: f64,
    /// Longest gap between two poses that is interpolated over, s.
    pub max_gap_s: f64,
}

impl Default for ImportOptions {
    fn default() -> Self {
        Self {
            window_s: 60.0,
            stride_s: 60.0,
            cal_fraction: 0.3,
            max_gap_s: 1.0,
        }
    }
}

/// The data sets imported for one target.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetData {
    /// Target index in the scene.
    pub target: usize,
    /// Topic read.
    pub topic: String,
    /// Poses read.
    pub poses: usize,
    /// Seconds covered by the poses.
    pub span_s: f64,
    /// D_tra.
    pub train: DataSet,
    /// D_cal.
    pub calibration: DataSet,
}

/// Imports D_tra and D_cal of every moving target of `scenario` from the bag at `path`.
/// A moving target whose topic is not in the bag, or whose data give no D_tra or no D_cal
/// window, is an error.
pub fn import_datasets(
    path: &Path,
    scenario: &Scenario,
    map: &TopicMap,
    opts: &ImportOptions,
) -> Result<Vec<TargetData>, BagRunError> {
    let dt = scenario.params.dt;
    let bad = |reason: String| BagRunError::Unusable {
        path: path.to_path_buf(),
        reason,
    };
    if !(opts.window_s >= 2.0 * dt && opts.window_s.is_finite()) {
        return Err(bad(format!(
            "window {} s: must be at least two steps ({} s)",
            opts.window_s,
            2.0 * dt
        )));
    }
    if !(opts.stride_s > 0.0 && opts.stride_s.is_finite()) {
        return Err(bad(format!("stride {} s: must be positive", opts.stride_s)));
    }
    if !(opts.cal_fraction > 0.0 && opts.cal_fraction < 1.0) {
        return Err(bad(format!(
            "calibration fraction {}: must be in (0, 1)",
            opts.cal_fraction
        )));
    }
    if !(opts.max_gap_s > 0.0) {
        return Err(bad(format!(
            "max gap {} s: must be positive",
            opts.max_gap_s
        )));
    }
    let moving: Vec<usize> = (0..scenario.targets.len())
        .filter(|&m| !scenario.targets[m].is_static())
        .collect();
    if moving.is_empty() {
        return Err(bad(format!(
            "scene `{}` has no moving target to train for",
            scenario.name
        )));
    }
    let mut topics: Vec<&str> = Vec::new();
    for &m in &moving {
        let b = map.of(Role::Target(m)).ok_or_else(|| {
            bad(format!(
                "moving target {} has no topic in the topic map",
                scenario.targets[m].name
            ))
        })?;
        topics.push(map.bodies[b].topic.as_str());
    }
    // one pass checks every topic (missing ones are named with the bag's topics)
    let all = read_pose_samples(path, &topics)?;
    let window = ((opts.window_s / dt).round() as usize).max(2);
    let stride = ((opts.stride_s / dt).round() as usize).max(1);
    let mut out = Vec::new();
    for (&m, &topic) in moving.iter().zip(&topics) {
        let name = &scenario.targets[m].name;
        let pts: Vec<(f64, Point2<f64>)> = all
            .iter()
            .filter(|s| &*s.topic == topic)
            .filter(|s| s.x.is_finite() && s.y.is_finite() && s.z.is_finite())
            .map(|s| {
                let p = scenario.mocap_to_scene * Point3::new(s.x, s.y, s.z);
                (s.time_s, Point2::new(p.x, p.y))
            })
            .collect();
        if pts.len() < 2 {
            return Err(bad(format!(
                "target {name}: topic {topic} has {} pose(s); need at least two",
                pts.len()
            )));
        }
        let (t0, t1) = (pts[0].0, pts[pts.len() - 1].0);
        let t_split = t0 + (1.0 - opts.cal_fraction) * (t1 - t0);
        // resample: runs of grid points with no gap, each tagged tra/cal
        let mut runs: Vec<(bool, Vec<Point2<f64>>)> = Vec::new();
        let mut j = 0;
        let steps = ((t1 - t0) / dt).floor() as usize;
        for k in 0..=steps {
            let t = t0 + k as f64 * dt;
            while j + 1 < pts.len() && pts[j + 1].0 < t {
                j += 1;
            }
            let Some(&(tb, pb)) = pts.get(j + 1) else {
                break;
            };
            let (ta, pa) = pts[j];
            let gap = tb - ta;
            let cal = t >= t_split;
            if gap > opts.max_gap_s {
                runs.push((cal, Vec::new())); // break the run
                continue;
            }
            let w = if gap > 0.0 {
                ((t - ta) / gap).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let p = pa + (pb - pa) * w;
            match runs.last_mut() {
                Some((c, run)) if *c == cal => run.push(p),
                _ => runs.push((cal, vec![p])),
            }
        }
        let mut train = Vec::new();
        let mut calibration = Vec::new();
        for (cal, run) in runs {
            let mut s = 0;
            while s + window <= run.len() {
                let tr = run[s..s + window].to_vec();
                if cal {
                    calibration.push(tr);
                } else {
                    train.push(tr);
                }
                s += stride;
            }
        }
        for (set, what) in [(&train, "D_tra"), (&calibration, "D_cal")] {
            if set.is_empty() {
                return Err(bad(format!(
                    "target {name}: the {:.1} s of poses on {topic} give no {what} window of {} \
                     s (calibration fraction {}); use a shorter window or a longer bag",
                    t1 - t0,
                    opts.window_s,
                    opts.cal_fraction
                )));
            }
        }
        let set = |split: &str, trajectories| DataSet {
            scene: scenario.name.clone(),
            target: name.clone(),
            split: split.to_string(),
            seed: 0,
            dt,
            trajectories,
        };
        out.push(TargetData {
            target: m,
            topic: topic.to_string(),
            poses: pts.len(),
            span_s: t1 - t0,
            train: set("tra", train),
            calibration: set("cal", calibration),
        });
    }
    Ok(out)
}
