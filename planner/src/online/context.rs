//! What the loop reads and never changes: the scene, the rollout backend, the options and
//! the obstacle map.

use gpu_rollouts::{Backend, ObstacleMap};

use super::RunOptions;
use crate::scene::Scenario;

/// The loop's fixed inputs.
pub struct Context<'a> {
    /// The scene.
    pub scenario: &'a Scenario,
    /// The rollout backend of searches and evaluations.
    pub backend: &'a dyn Backend,
    /// The run's options (validated).
    pub opts: RunOptions,
    /// The scene's obstacle map.
    pub map: ObstacleMap,
}
