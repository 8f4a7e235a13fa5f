//! The UMBRELLA domain: scenario model, the sc-LTL task language, R-posets, target prediction,
//! CP-MCTS and the online receding-horizon loop.
//!
//! Everything here is middleware-free: the bridges (`lcm_bridge`, `ros1_bridge`) and the CLI
//! depend on this crate, never the other way round.

/// `name()` and `parse()` of a fieldless enum from its table of `Variant => "name"`: the names
/// used on the command line, in scene files and in results.
macro_rules! named_variants {
    ($ty:ident { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $ty {
            /// The name used on the command line and in results.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name,)+
                }
            }

            /// Parses [`Self::name`].
            pub fn parse(name: &str) -> Option<$ty> {
                match name {
                    $($name => Some($ty::$variant),)+
                    _ => None,
                }
            }
        }
    };
}

pub mod baselines;
pub mod batch;
pub mod bridge_common;
pub mod experiments;
pub mod geometry;
pub mod judge;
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
pub mod tracking;
