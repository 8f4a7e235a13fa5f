//! gpu_rollouts
