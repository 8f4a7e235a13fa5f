//! Planner parameters shared by every planning command (`plan`, `run`, the bridges, `compare`,
//! `bench quality`) and how they resolve against a scene: one definition, one meaning.

use anyhow::{Result, anyhow, bail};
use planner::online::{ReplanProtocol, RunOptions};
use planner::predict::RegionRule;
use planner::scene::Scenario;

/// Overrides of the scene's planner parameters (each flag wins over the scene file). The
/// number of samples z is not here: `compare`'s `--samples` counts worlds, so each command
/// names z itself (`--samples` on `plan`/`run`, `--z` on `compare`).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct PlannerArgs {
    /// Rollout random factor ε (overrides the scene's).
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// CP failure probability δ (overrides the scene's).
    #[arg(long)]
    pub delta: Option<f64>,
    /// UCT exploration factor Q (overrides the scene's).
    #[arg(long)]
    pub exploration: Option<f64>,
    /// CVaR risk level α (overrides the scene's).
    #[arg(long)]
    pub alpha: Option<f64>,
    /// Replanning trigger ratio γ (overrides the scene's).
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Disable the ζ filter (simulate every child).
    #[arg(long)]
    pub no_zeta: bool,
    /// Conformal region rule: `normalized` (one score over the horizon, the default) or
    /// `union-bound` (the paper's eq. (5): δ/H per step).
    #[arg(long, default_value = "normalized", value_parser = ["normalized", "union-bound"])]
    pub region_rule: String,
    /// Adaptive conformal regions (ACI) with this step γ, e.g. 0.05: each moving target's
    /// failure level follows its realised coverage during the run. Off: fixed regions at δ.
    #[arg(long, value_name = "GAMMA")]
    pub adaptive_cp: Option<f64>,
    /// How robots reach moving targets in Eval's sampled worlds and in open-loop executions:
    /// `rendezvous` (head for the forecast's meeting point, then meet the actual target) or
    /// `intercept` (meet the actual target as if its future were known; the old model).
    #[arg(long, default_value = "rendezvous", value_parser = ["rendezvous", "intercept"])]
    pub execution: String,
}

impl PlannerArgs {
    /// Writes the scene-level overrides into `scenario.params` and validates them.
    pub fn apply_to_scene(&self, scenario: &mut Scenario) -> Result<()> {
        if let Some(e) = self.epsilon {
            scenario.params.epsilon = e;
        }
        let p = &mut scenario.params;
        for (value, slot) in [
            (self.delta, &mut p.delta),
            (self.exploration, &mut p.exploration),
            (self.alpha, &mut p.alpha),
            (self.gamma, &mut p.gamma),
        ] {
            if let Some(v) = value {
                *slot = v;
            }
        }
        planner::scene::validate_params(&scenario.params)
            .map_err(|(field, why)| anyhow!("--{field}: {why}"))
    }

    /// Writes the run-level overrides (ζ filter, region rule, ACI) into `opts`.
    pub fn apply_to_options(&self, opts: &mut RunOptions) -> Result<()> {
        opts.mcts.zeta_filter = !self.no_zeta;
        opts.region_rule = region_rule(&self.region_rule)?;
        opts.execution = gpu_rollouts::Execution::parse(&self.execution).ok_or_else(|| {
            anyhow!(
                "--execution {}: expected rendezvous or intercept",
                self.execution
            )
        })?;
        if let Some(gamma) = self.adaptive_cp {
            if !(gamma > 0.0 && gamma < 1.0) {
                bail!("--adaptive-cp {gamma}: the ACI step γ must lie in (0, 1), e.g. 0.05");
            }
            opts.adaptive = Some(gamma);
        }
        Ok(())
    }
}

/// Parses a `--region-rule` value.
pub fn region_rule(name: &str) -> Result<RegionRule> {
    match name {
        "normalized" => Ok(RegionRule::Normalized),
        "union-bound" => Ok(RegionRule::UnionBound),
        other => bail!("--region-rule {other}: expected `normalized` or `union-bound`"),
    }
}

/// Parses a `--protocol` value of `plan`, `run` and the bridges.
pub fn protocol(name: &str) -> Result<ReplanProtocol> {
    ReplanProtocol::parse(name)
        .ok_or_else(|| anyhow!("--protocol {name}: expected `full` or `event-only`"))
}
