//! The UMBRELLA domain: scenario model, the sc-LTL task language, R-posets, target prediction,
//! CP-MCTS and the online receding-horizon loop.
//!
//! Everything here is middleware-free: the bridges (`lcm_bridge`, `ros1_bridge`) and the CLI
//! depend on this crate, never the other way round.

pub mod baselines;
pub mod batch;
pub mod bridge_common;
pub mod experiments;
pub mod geometry;
pub mod ltl;
pub mod mcts;
pub mod mission;
pub mod online;
pub mod plan;
pub mod poset;
pub mod predict;
pub mod quality;
pub mod record;
#[cfg(feature = "plots")]
pub mod report;
pub mod scene;
pub mod tasks;
pub mod tracking;
