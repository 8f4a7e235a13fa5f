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
        /// `Execution`: 0 intercept, 1 rendezvous, 2 pursuit.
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
        /// Offset of the first legs ([`LEG_WORDS`] each, per robot and target; none under
        /// intercept execution).
        off_legs: u32,
        /// Obstacle polygons (their boxes; one box around every edge for a map built
        /// without polygons).
        n_boxes: u32,
        /// Offset of the polygon boxes ([`BOX_WORDS`] each).
        off_boxes: u32,
        /// Limit checks one invocation of the resumable evaluation passes before it stops as
        /// if the loop limit were reached (0: no such limit; a test of the resumption, see
        /// `WgpuOptions::checks_per_invocation`). Also pads the uniform to 16 bytes.
        check_budget: u32,
    }
}

/// Words of a robot record: `x, y, speed, free_at, ground`.
pub const ROBOT_WORDS: usize = 5;
/// Words of a subtask record: `target, duration, weight, earliest_start, pred.lo, pred.hi,
/// excl.lo, excl.hi, group_start, group_count`.
pub const SUBTASK_WORDS: usize = 10;
/// Words of a group record: `first, count, run_end` (its robots are
/// `members[first..first + count]`; `run_end`: one past the last group of its run, see
/// [`crate::sim::GroupRuns`]).
pub const GROUP_WORDS: usize = 3;
/// Words of a track point: `x, y, radius`.
pub const TRACK_WORDS: usize = 3;
/// Words of an obstacle edge: `x0, y0, x1, y1`.
pub const EDGE_WORDS: usize = 4;
/// Words of a polygon box: `min x, min y, max x, max y` of the polygon's edges, its first edge
/// and its edge count (`ObstacleMap::polygon_boxes`).
pub const BOX_WORDS: usize = 6;
/// Words of a graph node: `x, y`.
pub const NODE_WORDS: usize = 2;
/// Words of a sample: offset `x, y`, and the word where its residual path starts in the
/// problem buffer (`NO_RESIDUAL`: none; the paths follow the samples, `x, y` per step).
pub const OFFSET_WORDS: usize = 3;

/// Words of a task record: `weight, floor, subtasks.lo, subtasks.hi`.
pub const TASK_WORDS: usize = 4;

/// Words of a first leg (`sim::first_legs`): the rendezvous `x, y`, when it is reached,
/// whether the robot senses on the way (0 or 1), and the free time it was computed for.
pub const LEG_WORDS: usize = 5;

/// Words of a sample's progress within a subtask in the resumable evaluation (software
/// adapters): the next member of the group, the latest arrival so far, whether that member's
/// pursuit has begun, its step and its position `x, y` (`save_progress` in the WGSL).
pub const PROGRESS_WORDS: usize = 6;

/// Words of one sample's saved state in the resumable evaluation (`state_words` in the WGSL):
/// the next subtask, two copies of the simulation state (the scheduled mask, `x, y, free_at`
/// per robot, `start, end` per subtask), then the progress within the next subtask.
pub fn sample_state_words(robots: usize, subtasks: usize) -> usize {
    1 + 2 * (2 + 3 * robots + 2 * subtasks) + PROGRESS_WORDS
}

/// The record sizes as the WGSL names them.
const RECORD_WORDS: &[(&str, usize)] = &[
    ("ROBOT_WORDS", ROBOT_WORDS),
    ("SUBTASK_WORDS", SUBTASK_WORDS),
    ("GROUP_WORDS", GROUP_WORDS),
    ("TRACK_WORDS", TRACK_WORDS),
    ("EDGE_WORDS", EDGE_WORDS),
    ("BOX_WORDS", BOX_WORDS),
    ("NODE_WORDS", NODE_WORDS),
    ("OFFSET_WORDS", OFFSET_WORDS),
    ("TASK_WORDS", TASK_WORDS),
    ("LEG_WORDS", LEG_WORDS),
    ("PROGRESS_WORDS", PROGRESS_WORDS),
];

/// What one compiled set of kernels is sized for: the kernels' per-thread arrays (robot and
/// subtask schedules, the node distances of ground travel) and the `evaluate` kernel's
/// workgroup memory (losses and the CVaR tail) are declared with these lengths, so a small
/// problem does not pay for the largest one's registers and shared memory. Each count is
/// rounded up to a power of two (at least [`KernelShape::MIN_ARRAY`]), so that few shapes
/// cover every problem and the compiled kernels can be cached per shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct KernelShape {
    /// Length of the per-robot arrays (`MAX_ROBOTS`).
    pub robots: u32,
    /// Length of the per-subtask arrays (`MAX_SUBTASKS`).
    pub subtasks: u32,
    /// Length of the per-node distance array (`MAX_NODES`).
    pub nodes: u32,
    /// Losses one plan holds in workgroup memory (`SAMPLE_CAP`, at least z).
    pub samples: u32,
    /// Largest losses one plan keeps sorted for the CVaR (`TAIL_CAP`, at least
    /// [`crate::sim::cvar_tail_len`]).
    pub tail: u32,
    /// Lanes of an `evaluate` workgroup per plan (`PLAN_LANES`): the workgroup's 64 lanes hold
    /// 64 / `plan_lanes` plans, so a small z does not leave lanes idle.
    pub plan_lanes: u32,
}

impl KernelShape {
    /// The shortest array a shape declares.
    pub const MIN_ARRAY: u32 = 16;
    /// Lanes of an `evaluate` workgroup (and invocations of a `rollout` workgroup).
    pub const WORKGROUP: u32 = 64;

    /// The one shape of the single-lane kernels (software adapters): the largest arrays; the
    /// single-lane kernels keep their losses in the scratch buffer, so the sample lengths
    /// are unused.
    pub const LARGEST_SINGLE_LANE: KernelShape = KernelShape {
        robots: crate::problem::MAX_ROBOTS as u32,
        subtasks: crate::problem::MAX_SUBTASKS as u32,
        nodes: crate::obstacle_map::MAX_NODES as u32,
        samples: 1,
        tail: 1,
        plan_lanes: 1,
    };

    /// The shape for `robots`, `subtasks`, graph `nodes` and `samples` at CVaR level `alpha`.
    pub fn new(robots: usize, subtasks: usize, nodes: usize, samples: usize, alpha: f32) -> Self {
        let round = |n: usize| (n.max(1) as u32).next_power_of_two().max(Self::MIN_ARRAY);
        let samples_cap = (samples.max(1) as u32).next_power_of_two();
        let tail = (crate::sim::cvar_tail_len(alpha, samples).max(1) as u32)
            .next_power_of_two()
            .min(samples_cap);
        KernelShape {
            robots: round(robots),
            subtasks: round(subtasks),
            nodes: round(nodes),
            samples: samples_cap,
            tail,
            plan_lanes: samples_cap.min(Self::WORKGROUP),
        }
    }

    /// The shape of `problem`.
    pub fn of_problem(problem: &crate::Problem) -> Self {
        KernelShape::new(
            problem.robots.len(),
            problem.subtasks.len(),
            problem.obstacles.nodes.len(),
            problem.samples as usize,
            problem.alpha,
        )
    }

    /// The shape of a flattened problem's uniform.
    pub fn of(params: &Params) -> Self {
        let n = |x: u32| x as usize;
        KernelShape::new(
            n(params.n_robots),
            n(params.n_subtasks),
            n(params.n_nodes),
            n(params.samples),
            params.alpha,
        )
    }

    /// Plans per `evaluate` workgroup.
    pub fn plans_per_group(&self) -> u32 {
        Self::WORKGROUP / self.plan_lanes
    }

    /// Bytes of workgroup memory the `evaluate` kernel declares (losses and tails of its plans,
    /// and one flag word).
    pub fn workgroup_bytes(&self) -> u32 {
        4 * (self.plans_per_group() * (self.samples + self.tail) + 1)
    }
}

/// How the kernels round their divisions and square roots (`q_div`, `q_sqrt` in the WGSL).
///
/// Vulkan lets a device round f32 division to within 2.5 ulp and take sqrt from
/// `1 / inversesqrt` (not correctly rounded); hardware drivers use that freedom, while Mesa's
/// lavapipe rounds like the CPU. The lossy build lets lavapipe stand in for such a device in
/// CI: every division and sqrt result is moved by up to 2 ulp (a hash of its operands picks
/// how far, so a run is deterministic), and the kernels must still take every decision the
/// CPU takes (see [`crate::sim::TIE`]) and give each plan's η within
/// [`crate::sim::ETA_TOLERANCE`] of the CPU's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Arithmetic {
    /// The device's own operations (correctly rounded on lavapipe).
    #[default]
    Exact,
    /// Division and sqrt moved by up to 2 ulp (a stand-in for hardware on lavapipe).
    Lossy,
    /// Division and sqrt 0.1 % high: a device that is really wrong, far beyond the tolerance
    /// (for tests of the backend's spot check; never a device to plan with).
    Skewed,
}

impl Arithmetic {
    /// The environment variable that picks the lossy build for scripts
    /// (`UMBRELLA_GPU_ARITHMETIC=lossy`).
    pub const ENV: &'static str = "UMBRELLA_GPU_ARITHMETIC";

    /// [`Arithmetic::ENV`]'s choice: `lossy` (any case) is [`Arithmetic::Lossy`], anything
    /// else (or nothing) [`Arithmetic::Exact`].
    pub fn from_env() -> Arithmetic {
        match std::env::var(Self::ENV) {
            Ok(v) if v.trim().eq_ignore_ascii_case("lossy") => Arithmetic::Lossy,
            _ => Arithmetic::Exact,
        }
    }
}

/// The WGSL declarations of [`Params`], the record sizes, the array lengths of `shape` and
/// the rounding of `arithmetic`, generated from this module.
pub fn wgsl_prelude(shape: &KernelShape, arithmetic: Arithmetic) -> String {
    let mut s = String::from(
        "// Generated from gpu_rollouts/src/layout.rs at start-up: do not declare these here.\n\
         struct Params {\n",
    );
    for (name, ty) in Params::FIELDS {
        s.push_str(&format!("    {name}: {ty},\n"));
    }
    s.push_str("}\n");
    let lengths = [
        ("MAX_ROBOTS", shape.robots),
        ("MAX_SUBTASKS", shape.subtasks),
        ("MAX_NODES", shape.nodes),
        ("SAMPLE_CAP", shape.samples),
        ("TAIL_CAP", shape.tail),
        ("PLAN_LANES", shape.plan_lanes),
        ("PLANS_PER_GROUP", shape.plans_per_group()),
    ];
    let records = RECORD_WORDS.iter().map(|(n, v)| (*n, *v as u32));
    let motion = [
        (
            "MAX_CORNERS_PER_STEP",
            crate::sim::MAX_CORNERS_PER_STEP as u32,
        ),
        ("PURSUIT_MAX_JUMP", crate::sim::PURSUIT_MAX_JUMP as u32),
        (
            "PURSUIT_STEPS_PAST_TRACK",
            crate::sim::PURSUIT_STEPS_PAST_TRACK as u32,
        ),
    ];
    for (name, value) in records.chain(lengths).chain(motion) {
        s.push_str(&format!("const {name}: u32 = {value}u;\n"));
    }
    s.push_str(&format!(
        "const CORNER_REACHED: f32 = {:?};\n",
        crate::sim::CORNER_REACHED
    ));
    s.push_str(&format!("const TIE: f32 = {:?};\n", crate::sim::TIE));
    s.push_str(&format!(
        "const LOSSY_ARITHMETIC: bool = {};\nconst SKEWED_ARITHMETIC: bool = {};\n",
        arithmetic == Arithmetic::Lossy,
        arithmetic == Arithmetic::Skewed
    ));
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
    fn the_prelude_declares_every_field_record_size_and_length() {
        let shape = KernelShape::new(96, 33, 20, 50, 0.1);
        let wgsl = wgsl_prelude(&shape, Arithmetic::Exact);
        assert!(wgsl.contains("struct Params {\n    t0: f32,\n    dt: f32,"));
        assert!(wgsl.contains("    limit_probe: u32,\n"));
        assert!(wgsl.contains("    rollout: u32,\n    off_legs: u32,\n"));
        assert!(wgsl.contains("    check_budget: u32,\n}\n"));
        assert!(wgsl.contains("const LEG_WORDS: u32 = 5u;"));
        assert!(wgsl.contains("const SUBTASK_WORDS: u32 = 10u;"));
        assert!(wgsl.contains("const MAX_ROBOTS: u32 = 128u;"));
        assert!(wgsl.contains("const MAX_SUBTASKS: u32 = 64u;"));
        assert!(wgsl.contains("const MAX_NODES: u32 = 32u;"));
        assert!(wgsl.contains("const SAMPLE_CAP: u32 = 64u;"));
        // α·z = 5: five whole losses and the sixth, rounded up to 8.
        assert!(wgsl.contains("const TAIL_CAP: u32 = 8u;"));
        assert!(wgsl.contains("const PLANS_PER_GROUP: u32 = 1u;"));
        assert!(wgsl.contains("const LOSSY_ARITHMETIC: bool = false;"));
        // sim::TIE, written so that it reads back as the same f32 (2^-16).
        assert!(wgsl.contains("const TIE: f32 = 1.5258789e-5;"));
        assert_eq!("1.5258789e-5".parse::<f32>(), Ok(crate::sim::TIE));
        let lossy = wgsl_prelude(&shape, Arithmetic::Lossy);
        assert!(lossy.contains("const LOSSY_ARITHMETIC: bool = true;"));
    }

    #[test]
    fn shapes_cover_their_problem_and_share_lanes_when_z_is_small() {
        for (robots, subtasks, nodes) in [(1, 1, 0), (4, 12, 9), (96, 33, 64), (256, 64, 64)] {
            for z in [1usize, 3, 16, 50, 64, 100, 1000, 4096] {
                for alpha in [0.01f32, 0.1, 0.5, 1.0] {
                    let s = KernelShape::new(robots, subtasks, nodes, z, alpha);
                    assert!(s.robots as usize >= robots && s.subtasks as usize >= subtasks);
                    assert!(s.nodes as usize >= nodes && s.samples as usize >= z);
                    assert!(s.tail as usize >= crate::sim::cvar_tail_len(alpha, z));
                    assert!(s.tail <= s.samples);
                    assert_eq!(s.plans_per_group() * s.plan_lanes, KernelShape::WORKGROUP);
                    if z <= 64 {
                        assert!(s.plan_lanes as usize >= z, "every sample has a lane");
                    }
                }
            }
        }
        assert_eq!(KernelShape::new(4, 4, 4, 16, 0.1).plans_per_group(), 4);
        assert_eq!(KernelShape::new(4, 4, 4, 1, 0.1).plans_per_group(), 64);
        // z = 4096 at α = 0.1 keeps 410 of the losses sorted (512 with rounding), not 4096.
        let big = KernelShape::new(4, 4, 4, 4096, 0.1);
        assert_eq!((big.samples, big.tail), (4096, 512));
        assert_eq!(big.workgroup_bytes(), 4 * (4096 + 512 + 1));
    }
}
