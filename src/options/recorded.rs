//! What a run resolved its options to, recorded with it so that `umbrella replay` rebuilds the
//! run from the recording alone, whatever the command line is called today.
//!
//! Version 2 ([`RunConfig`], JSON) holds the scene parameters after every override, the
//! priorities, the predictor, the backend, the planner's [`RunOptions`] and what the command
//! itself needs (robot failures of `run`, the LCM link settings of `bridge lcm`).
//!
//! Version 1 recordings hold only the arguments the run was started with. They are read by
//! [`RunConfig::from_v1_argv`], which knows version 1's flags itself (see [`V1_VALUE_FLAGS`])
//! and never consults the live command line, so renaming a flag breaks no old recording.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use planner::online::{PlanningFailure, RunOptions};
use planner::scene::{Params, Scenario};
use serde::{Deserialize, Serialize};

use super::{PlannerArgs, SearchArgs, apply_priorities, parse_failures, parse_priorities};

/// The version of [`RunConfig`] this build writes (and the newest it reads).
pub(crate) const RUN_CONFIG_VERSION: u32 = 2;

/// A run's resolved options: everything a replay needs besides the scene text.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct RunConfig {
    /// [`RUN_CONFIG_VERSION`] when written.
    pub version: u32,
    /// The command and its own settings.
    pub command: RecordedCommand,
    /// The scene parameters after the command line's overrides (seed, budget, z, δ, α, …).
    pub params: Params,
    /// Task and rule priorities given on the command line.
    #[serde(default)]
    pub priorities: Vec<(String, f64)>,
    /// The predictor asked for (`None`: the scene's default).
    #[serde(default)]
    pub predictor: Option<String>,
    /// The `--weights` directory given (`None`: shipped or cached weights).
    #[serde(default)]
    pub weights: Option<std::path::PathBuf>,
    /// The rollout backend asked for (replays run on the CPU).
    pub backend: String,
    /// The planner's options.
    pub options: RunOptions,
}

/// The command that made a recording, with the settings only it has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub(crate) enum RecordedCommand {
    /// `umbrella run`: the simulated world.
    Run {
        /// Scheduled robot failures (robot name, time s).
        #[serde(default)]
        failures: Vec<(String, f64)>,
    },
    /// `umbrella bridge lcm`.
    BridgeLcm {
        /// Its link settings.
        lcm: LcmSettings,
    },
    /// `umbrella bridge ros1`.
    BridgeRos1,
}

/// The settings of an LCM link that a replay of its log needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct LcmSettings {
    /// `wall` or `mocap`.
    pub clock: String,
    /// Seconds without a pose before a body is stale.
    pub stale_after: f64,
    /// Dispatch re-send period, s.
    pub dispatch_period: f64,
    /// Status period with the wall clock, s.
    pub status_period: f64,
    /// Mocap clock: give up after this long without a mocap message, s.
    pub idle_timeout: f64,
}

impl LcmSettings {
    /// The LCM link configuration, reporting `backend`; names the bad setting as its flag.
    pub(crate) fn link_config(&self, backend: String) -> Result<lcm_bridge::LinkConfig> {
        if !(self.idle_timeout > 0.0 && self.idle_timeout.is_finite()) {
            bail!("--idle-timeout must be a positive number of seconds");
        }
        let cfg = lcm_bridge::LinkConfig {
            clock: self.clock.parse().map_err(anyhow::Error::msg)?,
            stale_after: self.stale_after,
            dispatch_period: self.dispatch_period,
            status_period: self.status_period,
            idle_timeout: Duration::from_secs_f64(self.idle_timeout),
            backend,
            stop: None,
        };
        // "stale_after must be …" → "--stale-after must be …"
        cfg.validate()
            .map_err(|e| anyhow!("--{}", e.to_string().replace('_', "-")))?;
        Ok(cfg)
    }
}

impl RunConfig {
    /// The configuration of a run of `command` on `scenario` (its parameters already carry the
    /// overrides) with `options`.
    pub(crate) fn new(
        command: RecordedCommand,
        scenario: &Scenario,
        search: &SearchArgs,
        priorities: Vec<(String, f64)>,
        options: &RunOptions,
    ) -> RunConfig {
        RunConfig {
            version: RUN_CONFIG_VERSION,
            command,
            params: scenario.params.clone(),
            priorities,
            predictor: search.predictor.clone(),
            weights: search.weights.clone(),
            backend: search.backend.clone(),
            options: options.clone(),
        }
    }

    /// Reads a configuration written by this or an earlier version; `origin` names the
    /// recording in errors.
    pub(crate) fn from_json(text: &str, origin: &str) -> Result<RunConfig> {
        let value: serde_json::Value = serde_json::from_str(text)
            .with_context(|| format!("{origin}: the recorded run configuration is not JSON"))?;
        let version = value
            .get("version")
            .and_then(serde_json::Value::as_u64)
            .ok_or_else(|| anyhow!("{origin}: the recorded run configuration has no version"))?;
        if version > RUN_CONFIG_VERSION as u64 {
            bail!(
                "{origin}: recorded by a newer umbrella (run configuration version {version}; \
                 this one reads up to {RUN_CONFIG_VERSION})"
            );
        }
        serde_json::from_value(value)
            .with_context(|| format!("{origin}: the recorded run configuration is malformed"))
    }

    /// The configuration as recorded (JSON).
    pub(crate) fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a run configuration always serialises")
    }

    /// Applies the recorded parameters and priorities to `scenario` (the scene as recorded)
    /// and gives back the run options.
    pub(crate) fn apply(&self, scenario: &mut Scenario) -> Result<RunOptions> {
        planner::scene::validate_params(&self.params)
            .map_err(|(field, why)| anyhow!("recorded parameter `{field}`: {why}"))?;
        scenario.params = self.params.clone();
        let weighted = apply_priorities(scenario, &self.priorities)?;
        let mut options = self.options.clone();
        options.weighted |= weighted;
        Ok(options)
    }

    /// The recorded failures of a `run`, as robot indices of `scenario`.
    pub(crate) fn failures(&self, scenario: &Scenario) -> Result<Vec<(usize, f64)>> {
        match &self.command {
            RecordedCommand::Run { failures } => failures
                .iter()
                .map(|(name, t)| {
                    scenario
                        .robot_index(name)
                        .map(|n| (n, *t))
                        .ok_or_else(|| anyhow!("recorded failure of `{name}`: no such robot"))
                })
                .collect(),
            _ => Ok(Vec::new()),
        }
    }

    /// Rebuilds the configuration of a version-1 recording from its arguments (`argv`
    /// without the program name) on `scenario`, the scene as recorded, with version 1's
    /// defaults for every flag not given.
    pub(crate) fn from_v1_argv(argv: &[String], scenario: &Scenario) -> Result<RunConfig> {
        let parsed = V1Args::parse(argv)?;
        let mut scenario = scenario.clone();
        let search = parsed.search_args()?;
        let mut options = search.resolve(&mut scenario)?;
        let priorities = parse_priorities(&parsed.all("priority"))?;
        options.weighted = apply_priorities(&mut scenario, &priorities)?;
        options.max_time = parsed.f64_or("max-time", 1000.0)?;
        let command = match parsed.command.as_str() {
            "run" => {
                let failures = parse_failures(&scenario, &parsed.all("fail"))?
                    .into_iter()
                    .map(|(n, t)| (scenario.robots[n].name.clone(), t))
                    .collect();
                RecordedCommand::Run { failures }
            }
            bridge => {
                options.on_planning_failure = PlanningFailure::Hold;
                options.keep_running = parsed.switch("keep-running");
                if bridge == "bridge lcm" {
                    RecordedCommand::BridgeLcm {
                        lcm: LcmSettings {
                            clock: parsed.one("clock").unwrap_or("wall").to_string(),
                            stale_after: parsed.f64_or("stale-after", 1.0)?,
                            dispatch_period: parsed.f64_or("dispatch-period", 1.0)?,
                            status_period: parsed.f64_or("status-period", 1.0)?,
                            idle_timeout: parsed.f64_or("idle-timeout", 30.0)?,
                        },
                    }
                } else {
                    RecordedCommand::BridgeRos1
                }
            }
        };
        Ok(RunConfig {
            version: 1,
            command,
            params: scenario.params.clone(),
            priorities,
            predictor: search.predictor.clone(),
            weights: None,
            backend: search.backend.clone(),
            options,
        })
    }
}

/// Version 1's flags that take a value, for `run`, `bridge lcm` and `bridge ros1`.
pub(crate) const V1_VALUE_FLAGS: &[&str] = &[
    // search
    "scene",
    "seed",
    "budget",
    "iterations",
    "samples",
    "epsilon",
    "delta",
    "exploration",
    "alpha",
    "gamma",
    "region-rule",
    "adaptive-cp",
    "execution",
    "protocol",
    "backend",
    "predictor",
    // run
    "fail",
    "priority",
    "out",
    "max-time",
    "world-speed",
    "pace",
    "bag",
    // bridges
    "url",
    "map",
    "clock",
    "stale-after",
    "dispatch-period",
    "status-period",
    "idle-timeout",
    "master",
    "name",
    "convention",
    "frame-id",
    "stream-hz",
    "sync-wait",
    "master-timeout",
];

/// Version 1's flags without a value.
const V1_SWITCHES: [&str; 3] = ["no-zeta", "json", "keep-running"];

/// A version-1 command line, split into its command and flags.
struct V1Args {
    /// `run`, `bridge lcm` or `bridge ros1`.
    command: String,
    values: BTreeMap<String, Vec<String>>,
    switches: Vec<String>,
}

impl V1Args {
    fn parse(argv: &[String]) -> Result<V1Args> {
        let mut rest = argv.iter().map(String::as_str).peekable();
        let command = match rest.next() {
            None | Some("run") => "run".to_string(),
            Some("bridge") => match rest.next() {
                Some(bus @ ("lcm" | "ros1")) => format!("bridge {bus}"),
                other => bail!(
                    "recorded arguments: `bridge {}` is not a bridge",
                    other.unwrap_or("")
                ),
            },
            Some(other) => bail!(
                "recorded arguments {argv:?}: `{other}` is not `run` or `bridge`; replay rebuilds \
                 those recordings"
            ),
        };
        let mut values: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let mut switches = Vec::new();
        while let Some(token) = rest.next() {
            let Some(flag) = token.strip_prefix("--") else {
                bail!("recorded arguments: unexpected `{token}`");
            };
            let (name, inline) = match flag.split_once('=') {
                Some((n, v)) => (n, Some(v.to_string())),
                None => (flag, None),
            };
            if V1_SWITCHES.contains(&name) {
                switches.push(name.to_string());
            } else if V1_VALUE_FLAGS.contains(&name) {
                let value = match inline {
                    Some(v) => v,
                    None => rest
                        .next()
                        .ok_or_else(|| anyhow!("recorded arguments: `--{name}` has no value"))?
                        .to_string(),
                };
                values.entry(name.to_string()).or_default().push(value);
            } else {
                bail!("recorded arguments: `--{name}` is not a flag of version 1");
            }
        }
        Ok(V1Args {
            command,
            values,
            switches,
        })
    }

    fn one(&self, name: &str) -> Option<&str> {
        self.values
            .get(name)
            .and_then(|v| v.last())
            .map(String::as_str)
    }

    fn all(&self, name: &str) -> Vec<String> {
        self.values.get(name).cloned().unwrap_or_default()
    }

    fn switch(&self, name: &str) -> bool {
        self.switches.iter().any(|s| s == name)
    }

    fn parsed<T: std::str::FromStr>(&self, name: &str) -> Result<Option<T>> {
        self.one(name)
            .map(|v| {
                v.parse::<T>()
                    .map_err(|_| anyhow!("recorded argument --{name} {v}: not a valid value"))
            })
            .transpose()
    }

    fn f64_or(&self, name: &str, default: f64) -> Result<f64> {
        Ok(self.parsed(name)?.unwrap_or(default))
    }

    /// The search arguments version 1 resolved, with its defaults for flags not given.
    fn search_args(&self) -> Result<SearchArgs> {
        let text = |name: &str, default: &str| self.one(name).unwrap_or(default).to_string();
        Ok(SearchArgs {
            scene: text("scene", "scene-1"),
            seed: self.parsed("seed")?,
            budget: self.parsed("budget")?,
            iterations: self.parsed("iterations")?.unwrap_or(200),
            // Version 1 had no --leaf-batch (its replays searched one leaf at a time).
            leaf_batch: None,
            samples: self.parsed("samples")?,
            planner: PlannerArgs {
                epsilon: self.parsed("epsilon")?,
                delta: self.parsed("delta")?,
                exploration: self.parsed("exploration")?,
                alpha: self.parsed("alpha")?,
                gamma: self.parsed("gamma")?,
                // Version 1 had no sensing radius.
                sensing_radius: None,
                no_zeta: self.switch("no-zeta"),
                // Version 1 searched without transpositions.
                no_transpositions: true,
                // nor polish.
                no_polish: true,
                no_kicks: true,
                region_rule: text("region-rule", "normalized"),
                adaptive_cp: self.parsed("adaptive-cp")?,
                execution: text("execution", "rendezvous"),
                // Version 1 sampled disc offsets.
                sampling: "disc".to_string(),
                // and averaged over subtasks, with uniform rollouts.
                objective: "subtasks".to_string(),
                rollout: "uniform".to_string(),
            },
            protocol: text("protocol", "full"),
            backend: text("backend", "cpu"),
            predictor: self.one("predictor").map(str::to_string),
            // Version 1 had no --weights.
            weights: None,
            json: self.switch("json"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn argv(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn version_1_arguments_resolve_like_the_version_1_command_line() {
        let scenario = Scenario::load("scene-1").unwrap();
        let c = RunConfig::from_v1_argv(
            &argv(&[
                "run",
                "--seed",
                "7",
                "--iterations=50",
                "--no-zeta",
                "--fail",
                "Gf2@40",
                "--max-time",
                "300",
                "--samples",
                "64",
            ]),
            &scenario,
        )
        .unwrap();
        assert_eq!(c.version, 1);
        assert_eq!(c.params.seed, 7);
        assert_eq!(c.params.samples, 64);
        assert_eq!(c.options.mcts.max_iterations, Some(50));
        assert!(!c.options.mcts.zeta_filter);
        assert_eq!(c.options.max_time, 300.0);
        assert_eq!(c.options.on_planning_failure, PlanningFailure::Stop);
        assert_eq!(
            c.command,
            RecordedCommand::Run {
                failures: vec![("Gf2".into(), 40.0)]
            }
        );
        let bridge = RunConfig::from_v1_argv(
            &argv(&["bridge", "lcm", "--clock", "mocap", "--keep-running"]),
            &scenario,
        )
        .unwrap();
        assert_eq!(bridge.options.on_planning_failure, PlanningFailure::Hold);
        assert!(bridge.options.keep_running);
        match bridge.command {
            RecordedCommand::BridgeLcm { lcm } => assert_eq!(lcm.clock, "mocap"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn unknown_or_incomplete_version_1_arguments_are_named() {
        let scenario = Scenario::load("scene-1").unwrap();
        let err = |a: &[&str]| {
            RunConfig::from_v1_argv(&argv(a), &scenario)
                .unwrap_err()
                .to_string()
        };
        assert!(err(&["run", "--frobnicate", "1"]).contains("`--frobnicate`"));
        assert!(err(&["run", "--seed"]).contains("`--seed` has no value"));
        assert!(err(&["compare"]).contains("`compare`"));
        assert!(err(&["run", "--seed", "x"]).contains("--seed x"));
    }

    #[test]
    fn a_configuration_round_trips_and_newer_versions_are_refused() {
        let mut scenario = Scenario::load("scene-1").unwrap();
        let search = RunConfig::from_v1_argv(&argv(&["run"]), &scenario).unwrap();
        let config = RunConfig {
            version: RUN_CONFIG_VERSION,
            priorities: vec![("mf-a".into(), 0.5)],
            ..search
        };
        let back = RunConfig::from_json(&config.to_json(), "test").unwrap();
        assert_eq!(back, config);
        let options = back.apply(&mut scenario).unwrap();
        assert!(options.weighted);
        let mut newer: serde_json::Value = serde_json::from_str(&config.to_json()).unwrap();
        newer["version"] = (RUN_CONFIG_VERSION + 1).into();
        let err = RunConfig::from_json(&newer.to_string(), "run.mcap").unwrap_err();
        assert!(err.to_string().contains("newer umbrella"), "{err}");
    }
}
