//! `umbrella bridge ros1`: the online loop as a native ROS 1 node.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use planner::bridge_common::BridgeSettings;
use ros1_bridge::link::{BridgeLink, Clock, LinkConfig, Ros1Link};
use ros1_bridge::mapping::{Convention, TopicMap};
use ros1_bridge::node::xmlrpc::Value;
use ros1_bridge::node::{NodeConfig, Ros1Node};

use crate::options::recorded::{RecordedCommand, RunConfig};
use crate::options::{self, LiveViewArgs, SearchArgs};
use crate::session;
use crate::session::bridge::{BridgeHooks, BridgeRun, run_bridge};
use crate::session::recorded_loop::{RUN_BAR, loop_progress_bar, notice};

/// `umbrella bridge ros1`. Settings left out on the command line are read from the node's
/// private parameters (`~clock`, `~stale_after`, …, `~map` as TOML text) when set, else the
/// defaults apply.
#[derive(clap::Args)]
pub(crate) struct Ros1Args {
    #[command(flatten)]
    pub search: SearchArgs,
    #[command(flatten)]
    pub live: LiveViewArgs,
    /// ROS master URI (default: $ROS_MASTER_URI, else http://localhost:11311/).
    #[arg(long)]
    master: Option<String>,
    /// Node name.
    #[arg(long, default_value = "umbrella")]
    name: String,
    /// Topic map (TOML: [[body]] name/topic/type → robot/target, [[robot]] goal topics).
    /// Default: every robot and moving target under its own name (param `~map`: TOML text).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Mocap topic convention for bodies without an explicit topic: `vrpn`
    /// (/vrpn_client_node/NAME/pose) or `optitrack` (/NAME/pose). Param `~convention`.
    #[arg(long)]
    convention: Option<String>,
    /// Time base: `wall`, or `mocap` (pose stamps; lock-step with a simulator). Param `~clock`.
    #[arg(long, value_parser = ["wall", "mocap"])]
    clock: Option<String>,
    /// Seconds without a pose before a body is stale (its robot is held). Default 1.
    #[arg(long)]
    stale_after: Option<f64>,
    /// Re-send every robot's goal and dispatch at least this often, seconds. Default 1.
    #[arg(long)]
    dispatch_period: Option<f64>,
    /// /diagnostics period with the wall clock, seconds (mocap clock: every step). Default 1.
    #[arg(long)]
    status_period: Option<f64>,
    /// Frame id of goals and dispatches (the mocap frame). Default `world`.
    #[arg(long)]
    frame_id: Option<String>,
    /// Goal re-send rate for robots marked `stream = true` or `output = "mavros"` in the map,
    /// Hz. Default 10.
    #[arg(long)]
    stream_hz: Option<f64>,
    /// Mocap clock: once one body reached a step, wait this long for the others, seconds.
    #[arg(long, default_value_t = 0.5)]
    sync_wait: f64,
    /// Mocap clock: give up when no pose arrives for this many seconds.
    #[arg(long, default_value_t = 30.0)]
    idle_timeout: f64,
    /// How long to wait for the master at start, seconds (retrying every second).
    #[arg(long, default_value_t = 60.0)]
    master_timeout: f64,
    /// Stop the mission after this mission time, seconds.
    #[arg(long, default_value_t = 1000.0)]
    pub max_time: f64,
    /// Stay up after every task is done, waiting for new tasks, until --max-time or Ctrl-C
    /// (default: end when the mission is done).
    #[arg(long)]
    pub keep_running: bool,
    /// Output directory for the recording (run.mcap), plots and summary.
    #[arg(long, default_value = "out")]
    out: PathBuf,
}

fn param_f64(node: &Ros1Node, key: &str) -> Result<Option<f64>> {
    match node.get_param(key)? {
        None => Ok(None),
        Some(v) => v
            .as_f64()
            .map(Some)
            .ok_or_else(|| anyhow!("parameter {key} must be a number, not {}", v.describe())),
    }
}

fn param_str(node: &Ros1Node, key: &str) -> Result<Option<String>> {
    match node.get_param(key)? {
        None => Ok(None),
        Some(Value::Str(s)) => Ok(Some(s)),
        Some(v) => bail!("parameter {key} must be a string, not {}", v.describe()),
    }
}

/// Runs `umbrella bridge ros1`.
pub(crate) fn run(args: Ros1Args) -> Result<()> {
    let mut scenario = options::load_scene(&args.search.scene)?;
    let mut opts = args.search.resolve(&mut scenario)?;
    // A live bridge holds its robots on planning failures and retries; it never exits on them.
    opts.on_planning_failure = planner::online::PlanningFailure::Hold;
    for (name, v) in [
        ("--idle-timeout", args.idle_timeout),
        ("--master-timeout", args.master_timeout),
    ] {
        if !(v > 0.0 && v.is_finite()) {
            bail!("{name} must be a positive number of seconds");
        }
    }
    if !(args.sync_wait >= 0.0 && args.sync_wait.is_finite()) {
        bail!("--sync-wait must be a non-negative number of seconds");
    }
    opts.max_time = args.max_time;
    opts.validate().map_err(|e| anyhow::anyhow!("--{e}"))?;
    opts.keep_running = args.keep_running;
    // A bad map file is a usage error: say so before contacting the master.
    let map_text = match &args.map {
        Some(p) => Some((
            std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the map file {}", p.display()))?,
            p.display().to_string(),
        )),
        None => None,
    };
    if let Some((text, origin)) = &map_text {
        let c = args
            .convention
            .as_deref()
            .map(str::parse::<Convention>)
            .transpose()
            .map_err(|e| anyhow!("--convention: {e}"))?
            .unwrap_or_default();
        TopicMap::from_toml_str(text, origin, &scenario, c)?;
    }

    let backend = options::backend(&args.search.backend);
    session::pin_leaf_batch(&mut opts, backend.as_ref());
    let bar = loop_progress_bar(args.search.json, RUN_BAR)?;
    let say: Arc<dyn Fn(&str) + Send + Sync> = {
        let bar = bar.clone();
        Arc::new(move |m: &str| notice(&bar, m))
    };
    let mut ncfg = NodeConfig::from_env(&args.name);
    if let Some(m) = &args.master {
        ncfg.master_uri = m.clone();
    }
    ncfg.master_timeout = Duration::from_secs_f64(args.master_timeout);
    let master_uri = ncfg.master_uri.clone();
    let log = say.clone();
    let (node, rx) = Ros1Node::start(ncfg, Arc::new(move |m| log(&format!("ros1: {m}"))))
        .with_context(|| format!("cannot join the ROS graph at {master_uri}"))?;

    // CLI flags, else private parameters, else defaults.
    let convention = match args.convention.clone() {
        Some(c) => Some(c),
        None => param_str(&node, "~convention")?,
    }
    .map(|c| c.parse::<Convention>())
    .transpose()
    .map_err(|e| anyhow!("convention: {e}"))?
    .unwrap_or_default();
    let (map, map_toml) = match map_text {
        Some((text, origin)) => (
            TopicMap::from_toml_str(&text, &origin, &scenario, convention)?,
            text,
        ),
        None => match param_str(&node, "~map")? {
            Some(text) => {
                let origin = format!("(parameter {}/map)", node.name());
                (
                    TopicMap::from_toml_str(&text, &origin, &scenario, convention)?,
                    text,
                )
            }
            None => (TopicMap::default_for(&scenario, convention), String::new()),
        },
    };
    let defaults = LinkConfig::default();
    let clock = match args.clock.clone() {
        Some(c) => c,
        None => param_str(&node, "~clock")?.unwrap_or_else(|| "wall".into()),
    }
    .parse::<Clock>()
    .map_err(|e| anyhow!("{e}"))?;
    let pick = |flag: Option<f64>, key: &str, default: f64| -> Result<f64> {
        Ok(match flag {
            Some(v) => v,
            None => param_f64(&node, key)?.unwrap_or(default),
        })
    };
    let cfg = LinkConfig {
        bridge: BridgeSettings {
            clock,
            stale_after: pick(
                args.stale_after,
                "~stale_after",
                defaults.bridge.stale_after,
            )?,
            dispatch_period: pick(
                args.dispatch_period,
                "~dispatch_period",
                defaults.bridge.dispatch_period,
            )?,
            status_period: pick(
                args.status_period,
                "~status_period",
                defaults.bridge.status_period,
            )?,
            idle_timeout: Duration::from_secs_f64(args.idle_timeout),
            backend: backend.name(),
            // Ctrl-C also ends a wait for mocap at once.
            stop: Some(session::interrupt::flag()),
        },
        stream_hz: pick(args.stream_hz, "~stream_hz", defaults.stream_hz)?,
        frame_id: match args.frame_id.clone() {
            Some(f) => f,
            None => param_str(&node, "~frame_id")?.unwrap_or(defaults.frame_id),
        },
        sync_wait: Duration::from_secs_f64(args.sync_wait),
    };
    cfg.validate()
        .map_err(|e| anyhow!("--{}", e.to_string().replace('_', "-")))?;

    let metadata = {
        let config = RunConfig::new(
            RecordedCommand::BridgeRos1,
            &scenario,
            &args.search,
            Vec::new(),
            &opts,
        );
        let scene_toml = options::scene_source(&args.search.scene)?;
        let mut m = session::run_metadata(&scene_toml, &session::argv(), &scenario, &config)?;
        m.insert("ros1_map".into(), map_toml.clone());
        m.insert("ros1_master".into(), node.master_uri().to_string());
        m
    };
    let notices = say.clone();
    let link = Ros1Link::new(
        node,
        rx,
        &scenario,
        map,
        cfg.clone(),
        Arc::new(move |m| notices(&format!("note: {m}"))),
    )?;
    say(&format!(
        "bridge ros1: node {} at {} (master {}), scene {}, {:?} clock, stale after {} s, \
         dispatch period {} s, frame {}, {} bodies: {}",
        link.node().name(),
        link.node().uri(),
        link.node().master_uri(),
        scenario.name,
        clock,
        cfg.bridge.stale_after,
        cfg.bridge.dispatch_period,
        cfg.frame_id,
        link.map().bodies.len(),
        link.body_summary().join(", ")
    ));
    let (mut planner, _) = session::online_planner(
        &scenario,
        backend.as_ref(),
        opts,
        args.search.predictor.as_deref(),
        args.search.weights.as_deref(),
    )?;
    // The node's threads hold it too: unregister it from the master however the run ends.
    let mut hooks = NodeHooks {
        node: link.node().clone(),
    };
    run_bridge(
        &mut planner,
        link,
        BridgeRun {
            scenario: &scenario,
            out: &args.out,
            metadata: &metadata,
            foxglove: args.live.foxglove.as_deref(),
            json: args.search.json,
            bar: &bar,
            recording_hint: "open in Foxglove",
        },
        &mut hooks,
    )
}

/// What the ROS node adds to a bridge run: its statistics in the summary, and its shutdown
/// however the run ends (after a grace for latched messages when it ends well).
struct NodeHooks {
    node: Ros1Node,
}

impl BridgeHooks<Ros1Link> for NodeHooks {
    fn failed(&mut self) {
        self.node.shutdown();
    }

    fn extend_summary(&mut self, link: &Ros1Link, summary: &mut serde_json::Value) -> Result<()> {
        summary["node"] = serde_json::to_value(link.node().stats())?;
        Ok(())
    }

    fn written(&mut self, _link: &Ros1Link) {
        // Let the last latched messages and the final status reach slow subscribers.
        std::thread::sleep(Duration::from_millis(200));
        self.node.shutdown();
    }
}
