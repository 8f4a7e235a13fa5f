//! The GPU buffers' layout, from one source: the `Params` uniform and the word sizes of the
//! problem buffer's records. The kernels' WGSL declarations of both are generated from the
//! definitions here ([`wgsl_prelude`]) and put before `shaders/rollouts.wgsl`, so the host and
//! the kernels cannot drift apart.

macro_rules! uniform {
    ($(#[$outer:meta])* struct $name:ident { $($(#[$doc:meta])* $field:ident : $ty:ident),* $(,)? }) => {
        $(#[$outer])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, PartialEq, Default, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name {
            $($(#[$doc])* pub $field: $ty,)*
        }

        impl $name {
            /// `(name, WGSL type)` of every field, in order.
            pub const FIELDS: &'static [(&'static str, &'static str)] =
                &[$((stringify!($field), stringify!($ty)),)*];
        }
    };
}

uniform! {
    /// The uniform every kernel reads (`P` in the WGSL): sizes, settings, and where each
    /// segment of the problem buffer starts, in words.
    struct Params {
        /// Planning time t0, s.
        t0: f32,
        /// Step of the target tracks, s.
        dt: f32,
        /// Proximity threshold.
        proximity: f32,
        /// CVaR level α.
        alpha: f32,
        /// ε of the arrival rule.
        epsilon: f32,
        /// Robots.
        n_robots: u32,
        /// Subtasks.
        n_subtasks: u32,
        /// Targets.
        n_targets: u32,
        /// Steps of every target track.
        steps: u32,
        /// Visibility-graph nodes.
        n_nodes: u32,
        /// Obstacle edges.
        n_edges: u32,
        /// Sampled target trajectories z.
        samples: u32,
        /// Offset of the robot records ([`ROBOT_WORDS`] each).
        off_robots: u32,
        /// Offset of the subtask records ([`SUBTASK_WORDS`] each).
        off_subtasks: u32,
        /// Offset of the group records ([`GROUP_WORDS`] each).
        off_groups: u32,
        /// Offset of the group members (robot indices; each group's are ascending).
        off_members: u32,
        /// Offset of the track points ([`TRACK_WORDS`] each, per target and step).
        off_tracks: u32,
        /// Offset of the per-target top speeds.
        off_max_speed: u32,
        /// Offset of the obstacle edges ([`EDGE_WORDS`] each).
        off_edges: u32,
        /// Offset of the graph nodes ([`NODE_WORDS`] each).
        off_nodes: u32,
        /// Offset of the all-pairs node distances (row-major).
        off_dist: u32,
        /// Offset of the samples ([`OFFSET_WORDS`] each, per sample and target).
        off_offsets: u32,
        /// Plans in this chunk (set per chunk).
        n_plans: u32,
        /// Words per plan in the plans buffer (set per chunk).
        in_stride: u32,
        /// Words per plan in the outputs buffer (set per chunk).
        out_stride: u32,
        /// Always 0; see `xmul` in the WGSL.
        zero: u32,
        /// `Execution`: 0 intercept, 1 rendezvous.
        execution: u32,
        /// Iterations of the loop-limit probe that ends every invocation (2 on software
        /// adapters, 0: none; see `cut_short` in the WGSL).
        limit_probe: u32,
        /// Tasks of the per-task objective (0: the objective averages over subtasks).
        n_tasks: u32,
        /// Offset of the task records ([`TASK_WORDS`] each).
        off_tasks: u32,
        /// Sensing radius of rendezvous execution, m (0: at the rendezvous only).
        sensing_radius: f32,
        /// `RolloutOrder`: 0 uniform, 1 earliest.
        rollout: u32,
    }
}

/// Words of a robot record: `x, y, speed, free_at, ground`.
pub const ROBOT_WORDS: usize = 5;
/// Words of a subtask record: `target, duration, weight, earliest_start, pred.lo, pred.hi,
/// excl.lo, excl.hi, group_start, group_count`.
pub const SUBTASK_WORDS: usize = 10;
/// Words of a group record: `first, count` (its robots are `members[first..first + count]`).
pub const GROUP_WORDS: usize = 2;
/// Words of a track point: `x, y, radius`.
pub const TRACK_WORDS: usize = 3;
/// Words of an obstacle edge: `x0, y0, x1, y1`.
pub const EDGE_WORDS: usize = 4;
/// Words of a graph node: `x, y`.
pub const NODE_WORDS: usize = 2;
/// Words of a sample: offset `x, y`, and the word where its residual path starts in the
/// problem buffer (`NO_RESIDUAL`: none; the paths follow the samples, `x, y` per step).
pub const OFFSET_WORDS: usize = 3;

/// Words of a task record: `weight, floor, subtasks.lo, subtasks.hi`.
pub const TASK_WORDS: usize = 4;

/// The record sizes as the WGSL names them.
const RECORD_WORDS: &[(&str, usize)] = &[
    ("ROBOT_WORDS", ROBOT_WORDS),
    ("SUBTASK_WORDS", SUBTASK_WORDS),
    ("GROUP_WORDS", GROUP_WORDS),
    ("TRACK_WORDS", TRACK_WORDS),
    ("EDGE_WORDS", EDGE_WORDS),
    ("NODE_WORDS", NODE_WORDS),
    ("OFFSET_WORDS", OFFSET_WORDS),
    ("TASK_WORDS", TASK_WORDS),
];

/// The problem's size limits as the WGSL names them (they size the kernels' per-thread arrays).
const LIMITS: &[(&str, usize)] = &[
    ("MAX_ROBOTS", crate::problem::MAX_ROBOTS),
    ("MAX_SUBTASKS", crate::problem::MAX_SUBTASKS),
    ("MAX_NODES", crate::obstacle_map::MAX_NODES),
];

/// The WGSL declarations of [`Params`], the record sizes and the size limits, generated from
/// this module.
pub fn wgsl_prelude() -> String {
    let mut s = String::from(
        "// Generated from gpu_rollouts/src/layout.rs at start-up: do not declare these here.\n\
         struct Params {\n",
    );
    for (name, ty) in Params::FIELDS {
        s.push_str(&format!("    {name}: {ty},\n"));
    }
    s.push_str("}\n");
    for (name, value) in RECORD_WORDS.iter().chain(LIMITS) {
        s.push_str(&format!("const {name}: u32 = {value}u;\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_uniform_is_plain_words_in_a_16_byte_multiple() {
        assert_eq!(
            std::mem::size_of::<Params>(),
            Params::FIELDS.len() * 4,
            "every field is one 4-byte word, no padding"
        );
        assert_eq!(std::mem::size_of::<Params>() % 16, 0, "uniform size rule");
        assert!(
            Params::FIELDS
                .iter()
                .all(|(_, ty)| *ty == "u32" || *ty == "f32")
        );
        let p = Params {
            samples: 7,
            ..Params::default()
        };
        let words: &[u32] = bytemuck::cast_slice(std::slice::from_ref(&p));
        let at = Params::FIELDS
            .iter()
            .position(|(n, _)| *n == "samples")
            .unwrap();
        assert_eq!(words[at], 7, "the bytes follow the field order");
    }

    #[test]
    fn the_prelude_declares_every_field_and_record_size() {
        let wgsl = wgsl_prelude();
        assert!(wgsl.contains("struct Params {\n    t0: f32,\n    dt: f32,"));
        assert!(wgsl.contains("    limit_probe: u32,\n"));
        assert!(wgsl.contains("    rollout: u32,\n}\n"));
        assert!(wgsl.contains("const SUBTASK_WORDS: u32 = 10u;"));
        assert!(wgsl.contains("const MAX_ROBOTS: u32 = 256u;"));
    }
}
