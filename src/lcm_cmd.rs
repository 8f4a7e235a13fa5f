//! `umbrella bridge lcm`: the online loop live on an LCM bus.

use std::path::PathBuf;

use anyhow::{Context, Result};
use lcm_bridge::types::umbrella::RunInfo;
use lcm_bridge::{BodyMap, BridgeLink, LcmLink};
use planner::online::PlanningFailure;

use crate::options::recorded::{LcmSettings, RecordedCommand, RunConfig};
use crate::options::{self, LiveViewArgs, SearchArgs};
use crate::session;
use crate::session::bridge::{BridgeRun, run_bridge};
use crate::session::recorded_loop::{RUN_BAR, loop_progress_bar, notice};

/// `umbrella bridge lcm`.
#[derive(clap::Args)]
pub(crate) struct LcmArgs {
    #[command(flatten)]
    pub search: SearchArgs,
    #[command(flatten)]
    pub live: LiveViewArgs,
    /// LCM URL, e.g. udpm://239.255.76.67:7667?ttl=0 (default: $LCM_DEFAULT_URL, else that).
    #[arg(long, default_value = "")]
    url: String,
    /// Body map (TOML: [[body]] id/name → robot/target). Default: robots are bodies 1..N in
    /// scene order, then the moving targets; each body is also named after its robot/target.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Time base: `wall` steps the loop at the scene's dt in real time; `mocap` steps it by
    /// the mocap messages' utime (a simulator can then run faster than real time, lock-stepped
    /// on the planner_status_t sent after every step).
    #[arg(long, default_value = "wall", value_parser = ["wall", "mocap"])]
    clock: String,
    /// Seconds without a pose before a body is stale (reported; its robot is held).
    #[arg(long, default_value_t = 1.0)]
    stale_after: f64,
    /// Re-send every robot's dispatch at least this often, seconds.
    #[arg(long, default_value_t = 1.0)]
    dispatch_period: f64,
    /// planner_status_t period with the wall clock, seconds (mocap clock: every step).
    #[arg(long, default_value_t = 1.0)]
    status_period: f64,
    /// Mocap clock: give up when no mocap message arrives for this many seconds.
    #[arg(long, default_value_t = 30.0)]
    idle_timeout: f64,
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

impl LcmArgs {
    /// The link settings a replay of this bridge's log needs.
    pub(crate) fn settings(&self) -> LcmSettings {
        LcmSettings {
            clock: self.clock.clone(),
            stale_after: self.stale_after,
            dispatch_period: self.dispatch_period,
            status_period: self.status_period,
            idle_timeout: self.idle_timeout,
        }
    }
}

/// Runs `umbrella bridge lcm`.
pub(crate) fn run(args: LcmArgs) -> Result<()> {
    let mut scenario = options::load_scene(&args.search.scene)?;
    let mut opts = args.search.resolve(&mut scenario)?;
    opts.max_time = args.max_time;
    opts.validate().map_err(|e| anyhow::anyhow!("--{e}"))?;
    opts.keep_running = args.keep_running;
    opts.on_planning_failure = PlanningFailure::Hold;
    let (map, map_toml) = match &args.map {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the map file {}", p.display()))?;
            let map = BodyMap::from_toml_str(&text, &p.display().to_string(), &scenario)?;
            (map, text)
        }
        None => (BodyMap::default_for(&scenario), String::new()),
    };
    let scene_toml = options::scene_source(&args.search.scene)?;
    let backend = options::backend(&args.search.backend);
    session::pin_leaf_batch(&mut opts, backend.as_ref());
    let settings = args.settings();
    let mut cfg = settings.link_config(backend.name())?;
    // Ctrl-C also ends a wait for mocap at once.
    cfg.stop = Some(session::interrupt::flag());
    let clock = cfg.clock;
    let config = RunConfig::new(
        RecordedCommand::BridgeLcm { lcm: settings },
        &scenario,
        &args.search,
        Vec::new(),
        &opts,
    );
    let argv = session::argv();
    let metadata = session::run_metadata(&scene_toml, &argv, &scenario, &config)?;
    let run_info = RunInfo {
        utime: 0,
        scene: scenario.name.clone(),
        scene_toml,
        map_toml,
        argv: serde_json::to_string(&argv)?,
        config: config.to_json(),
    };
    let mut link = LcmLink::connect(&args.url, &scenario, map, cfg)
        .with_context(|| format!("cannot open LCM URL `{}`", args.url))?;
    link.set_run_info(run_info);
    let (mut planner, _) = session::online_planner(
        &scenario,
        backend.as_ref(),
        opts,
        args.search.predictor.as_deref(),
        args.search.weights.as_deref(),
    )?;

    let bar = loop_progress_bar(args.search.json, RUN_BAR)?;
    // Notices go above the bar on a terminal, else (and with --json) to stderr.
    let say = {
        let bar = bar.clone();
        move |m: String| notice(&bar, &m)
    };
    let notices = say.clone();
    link.set_notifier(Box::new(move |m| notices(format!("note: {m}"))));
    say(format!(
        "bridge lcm: scene {}, {:?} clock, {} mapped bodies: {}",
        scenario.name,
        clock,
        link.map().bodies.len(),
        link.body_summary().join(", ")
    ));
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
            recording_hint: "open in Foxglove, replay with `umbrella replay`",
        },
        &mut (),
    )
}
