//! Run recording to MCAP: every run (simulated, live over a bridge, or replayed) leaves one
//! `run.mcap` that Foxglove opens and that [`read`] and [`ReplayLink`] read back.
//!
//! The recorder is a [`Link`](crate::online::Link) decorator, [`RecordingLink`]: it forwards to
//! the link it wraps and streams everything the loop sees and decides into the file. Channels
//! (all JSON with `jsonschema` schemas):
//!
//! | topic | schema | when |
//! |---|---|---|
//! | [`topics::MAP`] | `foxglove.SceneUpdate` | once: workspace, obstacles, static regions |
//! | [`topics::SCENE`] | `foxglove.SceneUpdate` | each step: robots and targets |
//! | [`topics::ROBOTS`], [`topics::TARGETS`] | `foxglove.PosesInFrame` | each step |
//! | [`topics::FORECASTS`] | `foxglove.SceneUpdate` | each search: predicted paths, CP regions |
//! | [`topics::LOG`] | `foxglove.Log` | every event, in words |
//! | [`topics::OBSERVATION`] | `umbrella.Observation` | each step, exactly as observed |
//! | [`topics::DISPATCH`] | `umbrella.Dispatch` | each step: every robot's command |
//! | [`topics::EVENT`] | `umbrella.Event` | releases, rejections, replans (η, nodes, plan), starts, completions, failures |
//! | [`topics::PLAN`] | `umbrella.Plan` | each replan: the plan in force as per-robot sequences |
//! | [`topics::FORECAST`] | `umbrella.Forecast` | each search: forecasts and radii as numbers |
//! | [`topics::REPORT`] | `umbrella.RunReport` | once, at the end |
//!
//! A metadata record `umbrella.run` carries what a replay needs to rebuild the planner: the
//! seed, the command-line arguments and the scene text (keys in [`meta`]).
//!
//! Recording streams with bounded memory: messages go into uncompressed chunks of
//! [`CHUNK_SIZE`] bytes written straight to the file; only one chunk's message index is held.
//! Chunks are also closed every [`FLUSH_INTERVAL`] of wall time, so a crash leaves a file
//! readable (with [`read_lenient`] or any MCAP tool's recovery) up to the last closed chunk.

mod encode;
mod reader;
mod replay;
pub mod schema;
mod writer;

pub use reader::{Recording, read, read_lenient};
pub use replay::{Divergence, ReplayLink, ReplayOutcome};
pub use writer::{LiveSink, RecordStats, Recorder, RecordingLink};

use std::time::Duration;

/// Target uncompressed chunk size, bytes: what the recorder holds before it hits the file.
pub const CHUNK_SIZE: u64 = 256 * 1024;

/// Wall time after which the recorder closes the current chunk even when it is not full.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(2);

/// The name of the metadata record that describes the run.
pub const METADATA_NAME: &str = "umbrella.run";

/// The recording format version written under [`meta::FORMAT`].
pub const FORMAT: &str = "umbrella-record/1";

/// Channel topics.
pub mod topics {
    /// Workspace, obstacles and static regions (`foxglove.SceneUpdate`, once).
    pub const MAP: &str = "/map";
    /// Robots and targets as 3D entities (`foxglove.SceneUpdate`, each step).
    pub const SCENE: &str = "/scene";
    /// Robot poses (`foxglove.PosesInFrame`, each step, in scene robot order).
    pub const ROBOTS: &str = "/robots";
    /// Target poses (`foxglove.PosesInFrame`, each step, in scene target order).
    pub const TARGETS: &str = "/targets";
    /// Predicted target paths and CP regions (`foxglove.SceneUpdate`, each search).
    pub const FORECASTS: &str = "/forecasts";
    /// Human-readable log (`foxglove.Log`).
    pub const LOG: &str = "/log";
    /// Raw observations (`umbrella.Observation`), what replay feeds back.
    pub const OBSERVATION: &str = "/umbrella/observation";
    /// Robot commands (`umbrella.Dispatch`).
    pub const DISPATCH: &str = "/umbrella/dispatch";
    /// Loop events (`umbrella.Event`).
    pub const EVENT: &str = "/umbrella/event";
    /// Plan in force after each replan (`umbrella.Plan`).
    pub const PLAN: &str = "/umbrella/plan";
    /// Forecast numbers of each search (`umbrella.Forecast`).
    pub const FORECAST: &str = "/umbrella/forecast";
    /// Final run report (`umbrella.RunReport`).
    pub const REPORT: &str = "/umbrella/report";

    /// Every topic with its schema name, in channel order.
    pub const ALL: [(&str, &str); 12] = [
        (MAP, "foxglove.SceneUpdate"),
        (SCENE, "foxglove.SceneUpdate"),
        (ROBOTS, "foxglove.PosesInFrame"),
        (TARGETS, "foxglove.PosesInFrame"),
        (FORECASTS, "foxglove.SceneUpdate"),
        (LOG, "foxglove.Log"),
        (OBSERVATION, "umbrella.Observation"),
        (DISPATCH, "umbrella.Dispatch"),
        (EVENT, "umbrella.Event"),
        (PLAN, "umbrella.Plan"),
        (FORECAST, "umbrella.Forecast"),
        (REPORT, "umbrella.RunReport"),
    ];
}

/// Keys of the `umbrella.run` metadata record.
pub mod meta {
    /// Recording format version ([`FORMAT`](super::FORMAT)).
    pub const FORMAT: &str = "format";
    /// Scene name.
    pub const SCENE: &str = "scene";
    /// The scene's TOML text, so a replay does not depend on files that may have changed.
    pub const SCENE_TOML: &str = "scene_toml";
    /// The world seed (scene seed after overrides).
    pub const SEED: &str = "seed";
    /// The search seed (CP-MCTS).
    pub const SEARCH_SEED: &str = "search_seed";
    /// The command-line arguments after the program name, as a JSON array of strings (for
    /// people; version-1 recordings, which have no [`CONFIG`], are replayed from it).
    pub const ARGV: &str = "argv";
    /// The effective search options, as a JSON object (for people).
    pub const SEARCH: &str = "search";
    /// The run's resolved options as versioned JSON (the CLI's `RunConfig`): what replay
    /// rebuilds the run from.
    pub const CONFIG: &str = "config";
    /// Robot names in index order, JSON array.
    pub const ROBOTS: &str = "robots";
    /// Target names in index order, JSON array.
    pub const TARGETS: &str = "targets";
}

/// A recording or reading failure. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be opened, created or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed (disk full, closed file…).
    #[error("{path}: cannot write the MCAP recording: {source}")]
    Write {
        /// The file.
        path: String,
        /// The writer's error.
        source: mcap::McapError,
    },
    /// The file is not a readable MCAP file (bad magic, corrupt record, truncated).
    #[error("{path}: {why}")]
    Corrupt {
        /// The file.
        path: String,
        /// What is wrong, with the byte offset and what was read before.
        why: String,
    },
    /// The file is valid MCAP but not a usable UMBRELLA recording.
    #[error("{path}: {why}")]
    Content {
        /// The file.
        path: String,
        /// What is missing or malformed.
        why: String,
    },
}
