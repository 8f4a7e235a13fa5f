// CP-MCTS rollouts, sampled evaluation and CVaR on the GPU.
//
// A line-by-line port of `gpu_rollouts/src/sim.rs` (read its module docs for the semantics);
// every function here names the Rust function it mirrors, and evaluates the same f32
// operations in the same order, so that on an IEEE-exact device (Mesa lavapipe) the completed
// assignments are identical to the CPU backend's and the makespans agree to the last bit.
//
// Two entry points share one bind group:
// * `rollout`:  one invocation per plan. Replays the plan's prefix on the predicted paths,
//               completes it with the ε-greedy rollout (counter-based PCG stream per plan,
//               greedy "earliest start" group choice) and writes the completed assignment and
//               its nominal average makespan.
// * `evaluate`: 64 lanes per workgroup, `PLAN_LANES` of them per plan (several plans share a
//               workgroup when z is small), lanes over the z samples. Each lane simulates the
//               completed plan against its sampled target trajectories; the average makespans
//               go to workgroup memory, those in the CVaR's tail are ranked by counting (top k),
//               and the plan's first lane sums the tail and the mean in the same order as the
//               CPU.
//
// The array lengths (`MAX_ROBOTS`, `MAX_SUBTASKS`, `MAX_NODES`, `SAMPLE_CAP`, `TAIL_CAP`) are
// the problem's, rounded up to powers of two: the host compiles the kernels per shape.
//
// 64-bit subtask masks are `vec2<u32>` (low word, high word); a robot group is a list of
// robot indices.
//
// Buffers (all words are u32; f32 values are stored as their bits):
// * `prob`: the problem, in segments whose word offsets are in `P` (see `wgpu_backend.rs`,
//           `FlatProblem`): robots (x, y, speed, free_at, ground) · subtasks (target,
//           duration, weight, earliest, pred.lo, pred.hi, excl.lo, excl.hi, group_start,
//           group_count) · groups (first, count) · group members (robot indices) · tracks (x, y, radius per target and step) ·
//           max_speed per target · obstacle edges (x0, y0, x1, y1) · nodes (x, y) ·
//           all-pairs node distances · samples (x, y, residual word per sample and target) ·
//           residual paths (x, y per step) · tasks of the per-task objective (weight, floor,
//           subtasks.lo, subtasks.hi) · under rendezvous execution, the first legs per robot
//           and target (rendezvous x, y, reached, senses, the free time they are for).
// * `plans`: per plan `in_stride` words: seed, prefix length, packed prefix assignments.
// * `outs`:  per plan `out_stride` words: cvar, mean, nominal, packed completed assignment.
// A packed assignment is `subtask | group << 6`.

// `Params`, the record sizes (`ROBOT_WORDS`, …) and the array lengths (`MAX_ROBOTS`, …) are
// declared by the host
// (gpu_rollouts/src/layout.rs), which puts them before this file.

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> prob: array<u32>;
@group(0) @binding(2) var<storage, read> plans: array<u32>;
@group(0) @binding(3) var<storage, read_write> outs: array<u32>;
/// Losses per plan and sample, then the same sorted (only the single-lane kernels use it).
@group(0) @binding(4) var<storage, read_write> scratch: array<f32>;

const FAR: f32 = 1.0e9;
const F32_MAX: f32 = 0x1.fffffep+127f;

fn pf(i: u32) -> f32 {
    return bitcast<f32>(prob[i]);
}

/// `a * b`, rounded on its own. WGSL lets compilers fuse `a * b + c` into one FMA (one
/// rounding instead of two), which the CPU reference never does; whether they do can depend on
/// the surrounding code after inlining. Passing the product through an integer XOR with a
/// uniform the compiler cannot see (always 0) keeps the product a separate rounding, so every
/// product that feeds a sum or a difference goes through here.
fn xmul(a: f32, b: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(a * b) ^ P.zero);
}

/// Rust's `x as u32`: NaN and negatives give 0, values from 2^32 up give u32::MAX. A plain
/// `u32(x)` may reach the driver as SPIR-V's OpConvertFToU, undefined out of range; every
/// float-to-index conversion goes through here, so the kernels agree with the CPU there too.
fn to_u32(x: f32) -> u32 {
    if !(x > 0.0) {
        return 0u;
    }
    if x >= 4294967296.0 {
        return 0xffffffffu;
    }
    return u32(x);
}

// ---- arithmetic a device may round differently ------------------------------------------
//
// Vulkan lets a device round f32 division to within 2.5 ulp and sqrt to within what
// `1 / inversesqrt` gives; add, subtract and multiply are correctly rounded (with `xmul`
// against fusing). Every division and sqrt of the kernels goes through `q_div` and `q_sqrt`:
// plain operations in the exact build, and in the lossy build (`LOSSY_ARITHMETIC`, declared
// by the host: `layout::Arithmetic`) the correctly rounded result moved by -2..=2 ulp, chosen
// by a hash of the operands, so that lavapipe (which rounds like the CPU) stands in for a
// device that uses that freedom. No decision of the kernels may hang on those last bits
// (see `sim::TIE`).

/// `a / b` as a device may round it.
fn q_div(a: f32, b: f32) -> f32 {
    return lossy(a / b, bitcast<u32>(a), bitcast<u32>(b));
}

/// `sqrt(x)` as a device may round it.
fn q_sqrt(x: f32) -> f32 {
    return lossy(sqrt(x), bitcast<u32>(x), 0x9e3779b9u);
}

/// `sim::slack`: the margin of a decision on a value of magnitude `|x|` (see `sim::TIE`).
fn slack(x: f32) -> f32 {
    return xmul(TIE, clamp(abs(x), 1.0, F32_MAX));
}

/// `sim::widened`: `bound` widened by the margin of a distance to `q` compared with it.
fn widened(bound: f32, q: vec2<f32>) -> f32 {
    return bound + xmul(TIE, ((1.0 + abs(bound)) + abs(q.x)) + abs(q.y));
}

/// `sim::clearly_earlier` (for a finite `b`).
fn clearly_earlier(a: f32, b: f32) -> bool {
    return a < b - slack(b);
}

/// `sim::first_step`: the first step at or after `free`, taken `slack(free)` early.
fn first_step(free: f32) -> u32 {
    return to_u32(ceil(q_div((free - slack(free)) - P.t0, P.dt)));
}

/// `x` in the exact build; in the lossy build `x` moved by -2..=2 ulp (a hash of the operand
/// bits `a`, `b` picks how far). Zero, the largest magnitudes, infinities and NaN stay.
fn lossy(x: f32, a: u32, b: u32) -> f32 {
    if SKEWED_ARITHMETIC {
        return xmul(x, 1.001); // a wrong device (`layout::Arithmetic::Skewed`), for tests
    }
    if !LOSSY_ARITHMETIC {
        return x;
    }
    let bits = bitcast<u32>(x);
    let magnitude = bits & 0x7fffffffu;
    if magnitude < 3u || magnitude >= 0x7f7ffffdu {
        return x;
    }
    let ulps = i32(pcg_hash(a ^ pcg_hash(b ^ 0x2545f491u)) % 5u) - 2;
    return bitcast<f32>(u32(i32(bits) + ulps));
}

// ---- the loop limit of software adapters ------------------------------------------------
//
// Mesa's llvmpipe (lavapipe) ends every loop of an invocation once the invocation has run
// 65535 loop iterations in all (`LP_MAX_TGSI_LOOP_ITERATIONS`, a guard against hangs), and
// the kernel goes on with what it had: a rollout stops picking, a ranking stops counting. The
// limit never recovers, so a short loop run last tells whether it was reached: with
// `P.limit_probe` set (software adapters) every invocation ends with a loop of that many
// iterations (a uniform bound, so that no compiler unrolls it), and one cut short writes NaN
// into its result. The host runs such batches on the CPU.

/// Whether this invocation reached the adapter's loop limit (see above).
fn cut_short() -> bool {
    if P.limit_probe == 0u {
        return false;
    }
    var ran = 0u;
    for (var i = 0u; i < P.limit_probe; i++) {
        ran = ran + 1u;
    }
    return ran < P.limit_probe;
}

const NAN_BITS: u32 = 0x7fc00000u;
/// A plan with a sample the loop limit left unfinished (`UNFINISHED_BITS` in `device.rs`).
const UNFINISHED_BITS: u32 = 0x7fc00001u;

// ---- masks -------------------------------------------------------------------------------

fn bit(j: u32) -> vec2<u32> {
    if j < 32u {
        return vec2<u32>(1u << j, 0u);
    }
    return vec2<u32>(0u, 1u << (j - 32u));
}

fn has(mask: vec2<u32>, j: u32) -> bool {
    let b = bit(j);
    return ((mask.x & b.x) | (mask.y & b.y)) != 0u;
}

fn is_zero(mask: vec2<u32>) -> bool {
    return (mask.x | mask.y) == 0u;
}

/// Index of the lowest set bit (`trailing_zeros`); the mask must not be zero.
fn lowest(mask: vec2<u32>) -> u32 {
    if mask.x != 0u {
        return firstTrailingBit(mask.x);
    }
    return 32u + firstTrailingBit(mask.y);
}

/// `mask & (mask - 1)`: clears the lowest set bit.
fn clear_lowest(mask: vec2<u32>) -> vec2<u32> {
    if mask.x != 0u {
        return vec2<u32>(mask.x & (mask.x - 1u), mask.y);
    }
    return vec2<u32>(0u, mask.y & (mask.y - 1u));
}

fn full_mask(n: u32) -> vec2<u32> {
    if n >= 64u {
        return vec2<u32>(0xffffffffu, 0xffffffffu);
    }
    if n >= 32u {
        if n == 32u {
            return vec2<u32>(0xffffffffu, 0u);
        }
        return vec2<u32>(0xffffffffu, (1u << (n - 32u)) - 1u);
    }
    return vec2<u32>((1u << n) - 1u, 0u);
}

// ---- problem accessors -------------------------------------------------------------------

struct Robot {
    position: vec2<f32>,
    speed: f32,
    free_at: f32,
    ground: bool,
}

fn robot(n: u32) -> Robot {
    let b = P.off_robots + n * ROBOT_WORDS;
    return Robot(vec2<f32>(pf(b), pf(b + 1u)), pf(b + 2u), pf(b + 3u), prob[b + 4u] != 0u);
}

struct Subtask {
    target_index: u32,
    duration: f32,
    weight: f32,
    earliest_start: f32,
    predecessors: vec2<u32>,
    exclusive: vec2<u32>,
    group_start: u32,
    group_count: u32,
}

fn subtask(j: u32) -> Subtask {
    let b = P.off_subtasks + j * SUBTASK_WORDS;
    return Subtask(
        prob[b],
        pf(b + 1u),
        pf(b + 2u),
        pf(b + 3u),
        vec2<u32>(prob[b + 4u], prob[b + 5u]),
        vec2<u32>(prob[b + 6u], prob[b + 7u]),
        prob[b + 8u],
        prob[b + 9u],
    );
}

/// Where group `g`'s robot indices start in `prob`, and how many there are.
fn group(g: u32) -> vec2<u32> {
    let b = P.off_groups + g * GROUP_WORDS;
    return vec2<u32>(P.off_members + prob[b], prob[b + 1u]);
}

/// One past the last group of `g`'s run of groups with its first robot (`sim::GroupRuns`).
fn run_end(g: u32) -> u32 {
    return prob[P.off_groups + g * GROUP_WORDS + 2u];
}

fn node(u: u32) -> vec2<f32> {
    let b = P.off_nodes + u * NODE_WORDS;
    return vec2<f32>(pf(b), pf(b + 1u));
}

/// `sim::Sample`: the disc offset, and the word where the residual path starts in `prob`
/// (`NO_RESIDUAL`: none).
struct Sample {
    offset: vec2<f32>,
    residual: u32,
}

const NO_RESIDUAL: u32 = 0xffffffffu;

/// `Sample::NONE`.
fn no_sample() -> Sample {
    return Sample(vec2<f32>(0.0, 0.0), NO_RESIDUAL);
}

/// `Problem::sample`.
fn sample_of(s: u32, m: u32) -> Sample {
    let b = P.off_offsets + (s * P.n_targets + m) * OFFSET_WORDS;
    return Sample(vec2<f32>(pf(b), pf(b + 1u)), prob[b + 2u]);
}

// ---- obstacle_map.rs ---------------------------------------------------------------------

fn cross2(a: vec2<f32>, b: vec2<f32>) -> f32 {
    return xmul(a.x, b.y) - xmul(a.y, b.x);
}

/// `obstacle_map::distance`.
fn distance2(a: vec2<f32>, b: vec2<f32>) -> f32 {
    let d = vec2<f32>(a.x - b.x, a.y - b.y);
    return q_sqrt(xmul(d.x, d.x) + xmul(d.y, d.y));
}

/// `obstacle_map::segments_cross`.
fn segments_cross(a: vec2<f32>, b: vec2<f32>, c: vec2<f32>, d: vec2<f32>) -> bool {
    let lo_ab = min(a, b);
    let hi_ab = max(a, b);
    let lo_cd = min(c, d);
    let hi_cd = max(c, d);
    if any(hi_ab < lo_cd) || any(hi_cd < lo_ab) {
        return false;
    }
    let d1 = cross2(b - a, c - a);
    let d2 = cross2(b - a, d - a);
    let d3 = cross2(d - c, a - c);
    let d4 = cross2(d - c, b - c);
    return d1 * d2 < 0.0 && d3 * d4 < 0.0;
}

/// `ObstacleMap::visible`: a polygon whose box the segment's box misses is skipped whole (each
/// of its edges would be rejected on its own box anyway, so the answer is the same).
fn visible(a: vec2<f32>, b: vec2<f32>) -> bool {
    let lo = min(a, b);
    let hi = max(a, b);
    var clear = true;
    for (var k = 0u; clear && k < P.n_boxes; k++) {
        let o = P.off_boxes + k * BOX_WORDS;
        if any(hi < vec2<f32>(pf(o), pf(o + 1u))) || any(vec2<f32>(pf(o + 2u), pf(o + 3u)) < lo) {
            continue;
        }
        let end = prob[o + 4u] + prob[o + 5u];
        for (var e = prob[o + 4u]; clear && e < end; e++) {
            let q = P.off_edges + e * EDGE_WORDS;
            clear = !segments_cross(a, b, vec2<f32>(pf(q), pf(q + 1u)), vec2<f32>(pf(q + 2u), pf(q + 3u)));
        }
    }
    return clear;
}

// `PathsFrom` of the arrival being computed: the node distances are built on first need.
var<private> src_point: vec2<f32>;
var<private> src_ready: bool;
var<private> src_to_node: array<f32, MAX_NODES>;

/// `ObstacleMap::paths_from`: remembers the start point only.
fn from_source(p: vec2<f32>) {
    src_point = p;
    src_ready = false;
}

/// `ObstacleMap::from_source` for the remembered start point.
fn build_source() {
    let v = P.n_nodes;
    let p = src_point;
    // Only the map's nodes are read (`from_source` fills all `MAX_NODES` on the CPU).
    for (var w = 0u; w < v; w++) {
        src_to_node[w] = FAR;
    }
    for (var u = 0u; u < v; u++) {
        let nu = node(u);
        if visible(p, nu) {
            let first = distance2(p, nu);
            let row = P.off_dist + u * v;
            for (var w = 0u; w < v; w++) {
                src_to_node[w] = min(src_to_node[w], first + pf(row + w));
            }
        }
    }
    src_ready = true;
}

/// `ObstacleMap::distance_from`.
fn distance_from(q: vec2<f32>) -> f32 {
    if P.n_edges == 0u {
        return distance2(src_point, q);
    }
    if visible(src_point, q) {
        return distance2(src_point, q);
    }
    if !src_ready {
        build_source();
    }
    var best = FAR;
    var fallback = FAR;
    for (var w = 0u; w < P.n_nodes; w++) {
        let nw = node(w);
        let total = src_to_node[w] + distance2(nw, q);
        if total < fallback {
            fallback = total;
        }
        if total < best {
            if visible(nw, q) {
                best = total;
            }
        }
    }
    if best < FAR {
        return best;
    } else if fallback < FAR {
        return fallback;
    }
    return distance2(src_point, q);
}

// ---- sim.rs ------------------------------------------------------------------------------

/// `pcg_hash`.
fn pcg_hash(x: u32) -> u32 {
    let state = x * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// `Stream` of the plan being rolled out.
var<private> rng_key: u32;
var<private> rng_counter: u32;

fn rng_next_u32() -> u32 {
    let v = pcg_hash(rng_key ^ pcg_hash(rng_counter));
    rng_counter = rng_counter + 1u;
    return v;
}

fn rng_next_f32() -> f32 {
    return f32(rng_next_u32() >> 8u) * (1.0 / 16777216.0);
}

fn rng_below(n: u32) -> u32 {
    return min(to_u32(rng_next_f32() * f32(n)), n - 1u);
}

// `SimState` of this invocation.
var<private> st_position: array<vec2<f32>, MAX_ROBOTS>;
var<private> st_free_at: array<f32, MAX_ROBOTS>;
var<private> st_start: array<f32, MAX_SUBTASKS>;
var<private> st_end: array<f32, MAX_SUBTASKS>;
var<private> st_scheduled: vec2<u32>;

/// `SimState::initial`.
fn initial_state() {
    for (var n = 0u; n < P.n_robots; n++) {
        let r = robot(n);
        st_position[n] = r.position;
        st_free_at[n] = max(r.free_at, P.t0);
    }
    for (var j = 0u; j < MAX_SUBTASKS; j++) {
        st_start[j] = 0.0;
        st_end[j] = 0.0;
    }
    st_scheduled = vec2<u32>(0u, 0u);
}

/// Rust's `f32::round` (half away from zero; WGSL's `round` is half to even).
fn round_away(x: f32) -> f32 {
    let t = trunc(x);
    if abs(x - t) >= 0.5 {
        return t + sign(x);
    }
    return t;
}

/// `target_at`.
fn target_at(m: u32, h: u32, sample: Sample) -> vec2<f32> {
    let hh = min(h, P.steps - 1u);
    let b = P.off_tracks + (m * P.steps + hh) * TRACK_WORDS;
    let g = pf(b + 2u);
    let o = sample.offset;
    let q = vec2<f32>(pf(b) + xmul(g, o.x), pf(b + 1u) + xmul(g, o.y));
    if sample.residual == NO_RESIDUAL {
        return q;
    }
    let r = sample.residual + hh * 2u;
    return vec2<f32>(q.x + pf(r), q.y + pf(r + 1u));
}

/// `step_of`.
fn step_of(t: f32) -> u32 {
    let h = round_away(q_div((t + slack(t)) - P.t0, P.dt));
    if h <= 0.0 {
        return 0u;
    }
    return min(to_u32(h), max(P.steps, 1u) - 1u);
}

/// `travel`: obstacle-aware for ground robots when a source was prepared.
fn travel(with_source: bool, p: vec2<f32>, q: vec2<f32>) -> f32 {
    if with_source {
        return distance_from(q);
    }
    return distance2(p, q);
}

/// `arrival`.
fn arrival(n: u32, p: vec2<f32>, free: f32, m: u32, sample: Sample) -> f32 {
    let r = robot(n);
    let steps = P.steps;
    let t0 = P.t0;
    let dt = P.dt;
    let prox = P.proximity;
    let v = r.speed;
    let first = first_step(free);
    let with_source = r.ground && P.n_edges != 0u;
    if with_source {
        from_source(p);
    }
    // `arrival_on`'s loop: jump ahead whenever the target is out of straight reach.
    let closing = xmul(v + pf(P.off_max_speed + m), dt);
    var met = false;
    var when = 0.0;
    // The reach widened as `arrival_on` widens it.
    let scale = (1.0 + abs(p.x)) + abs(p.y);
    for (var h = first; !met && h < steps;) {
        let t = t0 + xmul(f32(h), dt);
        let q = target_at(m, h, sample);
        let plain = xmul(v, t - free) + prox;
        let reach = plain + xmul(TIE, scale + plain);
        let d = distance2(p, q);
        if d <= reach {
            if travel(with_source, p, q) <= reach {
                met = true;
                when = t;
            }
            h += 1u;
        } else {
            let apart = q_div(d - reach, closing);
            var jump = 1u;
            if apart >= 2.0 {
                jump = to_u32(apart) - 1u;
            }
            // `h.saturating_add(jump)`, ending the loop past the track.
            if jump >= steps - h {
                h = steps;
            } else {
                h += jump;
            }
        }
    }
    if met {
        return when;
    }
    var last = 0u;
    if steps > 0u {
        last = steps - 1u;
    }
    let q = target_at(m, last, sample);
    let d = travel(with_source, p, q);
    let t_last = t0 + xmul(f32(last), dt);
    return max(max(free + q_div(max(d - prox, 0.0), v), t_last), free);
}

/// `executed_arrival` (the device never holds plan tracks: the forecast is the track): the
/// leg to the rendezvous (`rendezvous`), then `meet`. A robot still in its state at the
/// planning time (bit for bit) takes its leg from the host's table (`sim::first_legs`), the
/// same leg every sample of every plan would compute.
fn executed_arrival(n: u32, p: vec2<f32>, free: f32, m: u32, sample: Sample) -> f32 {
    if P.execution == 0u {
        return arrival(n, p, free, m, sample);
    }
    if P.execution == 2u {
        return pursued_arrival(n, p, free, m, sample);
    }
    let r = robot(n);
    let w = P.off_legs + (n * P.n_targets + m) * LEG_WORDS;
    var q: vec2<f32>;
    var reached: f32;
    var senses: bool;
    let b = P.off_robots + n * ROBOT_WORDS;
    let at_start = all(bitcast<vec2<u32>>(p) == vec2<u32>(prob[b], prob[b + 1u]))
        && bitcast<u32>(free) == prob[w + 4u];
    if at_start {
        q = vec2<f32>(pf(w), pf(w + 1u));
        reached = pf(w + 2u);
        senses = prob[w + 3u] != 0u;
    } else {
        let planned = arrival(n, p, free, m, no_sample());
        q = target_at(m, step_of(planned), no_sample());
        // `arrival` left the obstacle distances from `p` prepared for a ground robot.
        let with_source = r.ground && P.n_edges != 0u;
        reached = free + q_div(max(travel(with_source, p, q) - P.proximity, 0.0), r.speed);
        senses = P.sensing_radius > 0.0 && (!r.ground || visible(p, q));
    }
    // `sensed_on_the_way`.
    if senses {
        let v = r.speed;
        let leg = distance2(p, q);
        let closing = xmul(v + pf(P.off_max_speed + m), P.dt);
        var h = first_step(free);
        let before = reached - slack(reached);
        loop {
            let t = P.t0 + xmul(f32(h), P.dt);
            if !(t < before) {
                break;
            }
            var along = 1.0;
            if leg > 0.0 {
                along = min(q_div(xmul(v, t - free), leg), 1.0);
            }
            let x = vec2<f32>(p.x + xmul(q.x - p.x, along), p.y + xmul(q.y - p.y, along));
            let y = target_at(m, h, sample);
            let d = distance2(x, y);
            let radius = widened(P.sensing_radius, y);
            if d <= radius {
                return arrival(n, x, t, m, sample);
            }
            let apart = q_div(d - radius, closing);
            var jump = 1u;
            if apart >= 2.0 {
                jump = to_u32(apart) - 1u;
            }
            // `h.saturating_add(jump)`: a step that far is past the rendezvous.
            if jump >= 0xffffffffu - h {
                break;
            }
            h += jump;
        }
    }
    return arrival(n, q, reached, m, sample);
}

// `sim::pursuit_step`'s node distances from the goal of the step (`ObstacleMap::from_source`),
// kept while the goal stays the same bit for bit (`sim::GoalPaths`; a pure cache, the map does
// not change within an invocation).
var<private> goal_to_node: array<f32, MAX_NODES>;
var<private> goal_key: vec2<u32>;
var<private> goal_known: bool;

/// `GoalPaths::distances`: `ObstacleMap::from_source(goal)` into `goal_to_node`, unless the
/// last goal was this one.
fn build_goal(goal: vec2<f32>) {
    let key = bitcast<vec2<u32>>(goal);
    if goal_known && all(key == goal_key) {
        return;
    }
    goal_key = key;
    goal_known = true;
    let v = P.n_nodes;
    for (var w = 0u; w < v; w++) {
        goal_to_node[w] = FAR;
    }
    for (var u = 0u; u < v; u++) {
        let nu = node(u);
        if visible(goal, nu) {
            let first = distance2(goal, nu);
            let row = P.off_dist + u * v;
            for (var w = 0u; w < v; w++) {
                goal_to_node[w] = min(goal_to_node[w], first + pf(row + w));
            }
        }
    }
}

/// `sim::next_corner` on `goal_to_node`: the corner in `xy`, `z` 1 when there is one.
fn next_corner(x: vec2<f32>) -> vec3<f32> {
    var best = FAR;
    var at = 0u;
    var corner = vec3<f32>(0.0, 0.0, 0.0);
    for (var u = 0u; u < P.n_nodes; u++) {
        let nu = node(u);
        let first = distance2(x, nu);
        let total = first + goal_to_node[u];
        if total < best && first > CORNER_REACHED && visible(x, nu) {
            best = total;
            at = u;
            corner = vec3<f32>(nu, 1.0);
        }
    }
    // Ties within the margin: the first node before it that `x` sees.
    if corner.z != 0.0 {
        let limit = best + slack(best);
        for (var w = 0u; w < at; w++) {
            let nw = node(w);
            let first = distance2(x, nw);
            if first + goal_to_node[w] <= limit && first > CORNER_REACHED && visible(x, nw) {
                return vec3<f32>(nw, 1.0);
            }
        }
    }
    return corner;
}

/// `sim::pursuit_step` over `span` seconds.
fn pursuit_step(ground: bool, speed: f32, span: f32, x_in: vec2<f32>, goal: vec2<f32>) -> vec2<f32> {
    var left = xmul(speed, span);
    var x = x_in;
    let around = ground && P.n_edges != 0u;
    for (var i = 0u; i < MAX_CORNERS_PER_STEP; i++) {
        var waypoint = goal;
        if around && !visible(x, goal) {
            build_goal(goal);
            let c = next_corner(x);
            if c.z != 0.0 {
                waypoint = c.xy;
            }
        }
        let d = distance2(x, waypoint);
        if d > left {
            let f = q_div(left, d);
            return vec2<f32>(x.x + xmul(waypoint.x - x.x, f), x.y + xmul(waypoint.y - x.y, f));
        }
        left = left - d;
        x = waypoint;
        if all(waypoint == goal) {
            break;
        }
    }
    return x;
}

/// Where a pursuit stands (`sim::pursued_arrival`'s loop variables): the robot at `x` at
/// step `h`; `met` once it is within proximity of the target at `h`.
struct Chase {
    x: vec2<f32>,
    h: u32,
    met: bool,
}

/// The step after which `sim::pursued_arrival` gives up (the target rests past its track).
fn pursuit_end() -> u32 {
    return P.steps + PURSUIT_STEPS_PAST_TRACK;
}

/// One pass of `sim::pursued_arrival`'s loop: robot `r` at `c` chases target `m`.
fn chase_step(r: Robot, m: u32, sample: Sample, c: Chase) -> Chase {
    let h = c.h;
    let y = target_at(m, h, sample);
    let d = distance2(c.x, y);
    let prox = widened(P.proximity, y);
    if d <= prox {
        return Chase(c.x, h, true);
    }
    // Steps of a target at rest taken as one (see `sim::pursued_arrival`).
    let step = xmul(r.speed, P.dt);
    var jump = 1u;
    let safe = q_div(d - prox, step);
    while jump < PURSUIT_MAX_JUMP && f32(jump + 1u) < safe
        && all(target_at(m, h + jump, sample) == y) {
        jump += 1u;
    }
    let span = xmul(P.dt, f32(jump));
    return Chase(pursuit_step(r.ground, r.speed, span, c.x, y), h + jump, false);
}

/// `sim::pursued_arrival`.
fn pursued_arrival(n: u32, p: vec2<f32>, free: f32, m: u32, sample: Sample) -> f32 {
    let r = robot(n);
    let end = pursuit_end();
    var c = Chase(p, first_step(free), false);
    while !c.met && c.h < end {
        c = chase_step(r, m, sample, c);
    }
    return P.t0 + xmul(f32(c.h), P.dt);
}

/// `start_time`.
fn start_time(j: u32, latest_arrival: f32) -> f32 {
    let s = subtask(j);
    var start = max(s.earliest_start, latest_arrival);
    var preds = s.predecessors;
    while !is_zero(preds) {
        let i = lowest(preds);
        start = max(start, st_start[i]);
        preds = clear_lowest(preds);
    }
    let exclusive = s.exclusive & st_scheduled;
    // Every move goes to a later end of an exclusive subtask, so at most 65 passes.
    var moved = true;
    for (var sweep = 0u; moved && sweep < MAX_SUBTASKS + 2u; sweep++) {
        moved = false;
        var rest = exclusive;
        while !is_zero(rest) {
            let i = lowest(rest);
            rest = clear_lowest(rest);
            if start < st_end[i] && start + s.duration > st_start[i] + slack(st_start[i]) {
                start = st_end[i];
                moved = true;
            }
        }
    }
    return start;
}

/// `apply` (the plan model on the predicted paths) or, with `use_sample`, `apply_executed`
/// in sampled world `world`.
fn apply(j: u32, g: u32, use_sample: bool, world: u32) {
    let s = subtask(j);
    let m = s.target_index;
    var sample = no_sample();
    if use_sample {
        sample = sample_of(world, m);
    }
    let members = group(g);
    var latest = P.t0;
    for (var k = 0u; k < members.y; k++) {
        let n = prob[members.x + k];
        if use_sample {
            latest = max(latest, executed_arrival(n, st_position[n], st_free_at[n], m, sample));
        } else {
            latest = max(latest, arrival(n, st_position[n], st_free_at[n], m, sample));
        }
    }
    schedule(j, g, latest, sample);
}

/// The rest of `apply` once the group's last arrival is known: subtask `j` starts, runs and
/// leaves group `g` at the target.
fn schedule(j: u32, g: u32, latest: f32, sample: Sample) {
    let s = subtask(j);
    let m = s.target_index;
    let members = group(g);
    let start = start_time(j, latest);
    let end = start + s.duration;
    let at_end = target_at(m, step_of(end), sample);
    for (var k = 0u; k < members.y; k++) {
        let n = prob[members.x + k];
        st_position[n] = at_end;
        st_free_at[n] = end;
    }
    st_start[j] = start;
    st_end[j] = end;
    st_scheduled = st_scheduled | bit(j);
}

/// `average_makespan`.
fn average_makespan() -> f32 {
    var sum = 0.0;
    var weights = 0.0;
    if P.n_tasks == 0u {
        for (var j = 0u; j < P.n_subtasks; j++) {
            let w = pf(P.off_subtasks + j * SUBTASK_WORDS + 2u);
            sum = sum + xmul(w, st_end[j] - P.t0);
            weights = weights + w;
        }
    } else {
        for (var k = 0u; k < P.n_tasks; k++) {
            let b = P.off_tasks + k * TASK_WORDS;
            let w = pf(b);
            var end = pf(b + 1u);
            var rest = vec2<u32>(prob[b + 2u], prob[b + 3u]);
            while !is_zero(rest) {
                end = max(end, st_end[lowest(rest)]);
                rest = clear_lowest(rest);
            }
            sum = sum + xmul(w, end - P.t0);
            weights = weights + w;
        }
    }
    if weights > 0.0 {
        return q_div(sum, weights);
    }
    return 0.0;
}

// Arrival cache of the rollout (the CPU's `ArrivalCache`): per plan, `scratch` holds from
// `arrival_base` one word per robot and target, robot n's arrival at target m from its current
// state at `arrival_base + n · n_targets + m`, or `UNSET` while not computed. Assigning a group
// forgets its members'. (The single-lane kernels reuse these words for the losses once the
// rollout is done.)
var<private> arrival_base: u32;
/// No arrival is this early (they are times at or after t0).
const UNSET: f32 = -F32_MAX;

fn cached_arrival(n: u32, m: u32) -> f32 {
    let i = arrival_base + n * P.n_targets + m;
    var at = scratch[i];
    if at == UNSET {
        at = arrival(n, st_position[n], st_free_at[n], m, no_sample());
        scratch[i] = at;
    }
    return at;
}

/// Forgets every arrival of robot `n`.
fn forget_robot(n: u32) {
    for (var m = 0u; m < P.n_targets; m++) {
        scratch[arrival_base + n * P.n_targets + m] = UNSET;
    }
}

fn forget_arrivals(g: u32) {
    let members = group(g);
    for (var k = 0u; k < members.y; k++) {
        forget_robot(prob[members.x + k]);
    }
}

/// Set by `earliest_group`: whether some group can start the subtask (the CPU's start < +∞),
/// and the earliest start.
var<private> earliest_found: bool;
var<private> earliest_at: f32;

/// `earliest_start`: the group (see `earliest_found` and `earliest_at` for its start).
fn earliest_group(j: u32) -> u32 {
    let s = subtask(j);
    let m = s.target_index;
    var best_start = 0.0;
    var best_group = s.group_start;
    var found = false;
    // The best group's latest arrival: a group arriving no earlier cannot start earlier
    // (`start_time` is monotone in it), so its start is not computed.
    // And a group whose first robot alone arrives no earlier is skipped with its whole run.
    var best_latest = 0.0;
    var g = s.group_start;
    while g < s.group_start + s.group_count {
        let members = group(g);
        var latest = P.t0;
        if members.y > 0u {
            latest = max(latest, cached_arrival(prob[members.x], m));
        }
        if found && latest >= best_latest {
            g = run_end(g);
            continue;
        }
        for (var k = 1u; k < members.y; k++) {
            latest = max(latest, cached_arrival(prob[members.x + k], m));
        }
        if !found || latest < best_latest {
            let start = start_time(j, latest);
            // `start < best.0` with best.0 starting at +∞ (a finite start beats +∞).
            if (found && clearly_earlier(start, best_start)) || (!found && start <= F32_MAX) {
                best_start = start;
                best_group = g;
                best_latest = latest;
                found = true;
            }
        }
        g = g + 1u;
    }
    earliest_found = found;
    earliest_at = best_start;
    return best_group;
}

/// `earliest_ready`: the ready subtask and group that start earliest, packed.
fn earliest_ready(ready: vec2<u32>) -> u32 {
    var rest = ready;
    let first = lowest(rest);
    rest = clear_lowest(rest);
    var best = pack(first, earliest_group(first));
    var found = earliest_found;
    var start = earliest_at;
    while !is_zero(rest) {
        let j = lowest(rest);
        rest = clear_lowest(rest);
        let g = earliest_group(j);
        // `s < start` of the CPU, with +∞ for a subtask no group can start.
        if earliest_found && (!found || clearly_earlier(earliest_at, start)) {
            best = pack(j, g);
            found = true;
            start = earliest_at;
        }
    }
    return best;
}

fn nth_set_bit(mask_in: vec2<u32>, n: u32) -> u32 {
    var mask = mask_in;
    for (var i = 0u; i < n; i++) {
        mask = clear_lowest(mask);
    }
    return lowest(mask);
}

fn pack(j: u32, g: u32) -> u32 {
    return j | (g << 6u);
}

/// `rollout` + the nominal average makespan of the completed plan (the rollout's final state
/// is the nominal schedule of the completed assignment).
@compute @workgroup_size(64)
fn rollout(@builtin(global_invocation_id) gid: vec3<u32>) {
    rollout_plan(gid.x);
}

/// `rollout` with one invocation per workgroup, for software adapters: llvmpipe's loop limit
/// is shared by the invocations of one SIMD row (see `cut_short`), and eight rollouts of
/// scene-1 in one row pass it.
@compute @workgroup_size(1)
fn rollout_single(@builtin(workgroup_id) wid: vec3<u32>) {
    rollout_plan(wid.x);
}

fn rollout_plan(plan: u32) {
    if plan >= P.n_plans {
        return;
    }
    let ib = plan * P.in_stride;
    let ob = plan * P.out_stride;
    rng_key = pcg_hash(plans[ib]);
    rng_counter = 0u;
    initial_state();
    let prefix = plans[ib + 1u];
    for (var k = 0u; k < prefix; k++) {
        let a = plans[ib + 2u + k];
        apply(a & 63u, a >> 6u, false, 0u);
        outs[ob + 3u + k] = a;
    }
    arrival_base = plan * P.n_robots * P.n_targets;
    for (var n = 0u; n < P.n_robots; n++) {
        forget_robot(n);
    }
    let all = full_mask(P.n_subtasks);
    var count = prefix;
    var stuck = false;
    while !stuck && any(st_scheduled != all) {
        var ready = vec2<u32>(0u, 0u);
        var rest = all & ~st_scheduled;
        while !is_zero(rest) {
            let j = lowest(rest);
            rest = clear_lowest(rest);
            if is_zero(subtask(j).predecessors & ~st_scheduled) {
                ready = ready | bit(j);
            }
        }
        if is_zero(ready) {
            stuck = true; // a precedence cycle (an R-poset has none): stop, never spin
        } else {
            let n_ready = countOneBits(ready.x) + countOneBits(ready.y);
            var j = 0u;
            var g = 0u;
            if P.rollout == 0u {
                j = nth_set_bit(ready, rng_below(n_ready));
                if rng_next_f32() < P.epsilon {
                    let s = subtask(j);
                    g = s.group_start + rng_below(s.group_count);
                } else {
                    g = earliest_group(j);
                }
            } else if rng_next_f32() < P.epsilon {
                j = nth_set_bit(ready, rng_below(n_ready));
                let s = subtask(j);
                g = s.group_start + rng_below(s.group_count);
            } else {
                let a = earliest_ready(ready);
                j = a & 63u;
                g = a >> 6u;
            }
            apply(j, g, false, 0u);
            forget_arrivals(g);
            outs[ob + 3u + count] = pack(j, g);
            count = count + 1u;
        }
    }
    outs[ob + 2u] = bitcast<u32>(average_makespan());
    if cut_short() {
        outs[ob + 2u] = NAN_BITS;
    }
}

// ---- evaluation and CVaR ------------------------------------------------------------------
//
// The CVaR reads only the largest ⌊α·z⌋ + 1 losses (`sim::cvar_tail_len`), so each loss is
// ranked by counting the larger ones (ties by sample index) and the count stops once it shows
// the loss is not in that tail: O(z·k·log(z/k)) work for z losses and a tail of k, where a full
// ranking costs O(z²), and only the tail is kept sorted.

/// k = α·z of the CVaR estimator (`sim::cvar_tail`).
fn tail_k(z: u32) -> f32 {
    return max(P.alpha * f32(z), 0x1p-126f);
}

/// ⌊k⌋ clamped to z (`sim::cvar_tail`).
fn tail_whole(k: f32, z: u32) -> u32 {
    return min(to_u32(floor(k)), z);
}

/// Losses of the plans of one `evaluate` workgroup, `SAMPLE_CAP` each, and their sorted tails,
/// `TAIL_CAP` each (the lengths are the problem's, see `KernelShape` in layout.rs).
var<workgroup> losses: array<f32, PLANS_PER_GROUP * SAMPLE_CAP>;
var<workgroup> sorted: array<f32, PLANS_PER_GROUP * TAIL_CAP>;
/// Set when any lane of the workgroup reached the adapter's loop limit.
var<workgroup> lanes_over: atomic<u32>;

/// The z-sample evaluation of `simulate_plan` and `cvar`: `PLANS_PER_GROUP` plans per
/// workgroup, `PLAN_LANES` lanes per plan over its samples.
@compute @workgroup_size(64)
fn evaluate(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let slot = lane / PLAN_LANES;
    let sub = lane % PLAN_LANES;
    let plan = wid.x * PLANS_PER_GROUP + slot;
    // Lanes past the last plan skip the work but still meet every barrier.
    let has_plan = plan < P.n_plans;
    let ob = plan * P.out_stride;
    let z = P.samples;
    let lb = slot * SAMPLE_CAP;
    let tb = slot * TAIL_CAP;
    if has_plan {
        for (var s = sub; s < z; s += PLAN_LANES) {
            losses[lb + s] = sample_loss(ob, s);
        }
    }
    workgroupBarrier();
    let k = tail_k(z);
    let whole = tail_whole(k, z);
    if has_plan {
        for (var s = sub; s < z; s += PLAN_LANES) {
            let l = losses[lb + s];
            var rank = 0u;
            for (var i = 0u; i < z && rank <= whole; i++) {
                let o = losses[lb + i];
                if o > l || (o == l && i < s) {
                    rank = rank + 1u;
                }
            }
            if rank <= whole && rank < TAIL_CAP {
                sorted[tb + rank] = l;
            }
        }
    }
    if cut_short() {
        atomicMax(&lanes_over, 1u);
    }
    workgroupBarrier();
    if has_plan && sub == 0u {
        var total = 0.0;
        for (var i = 0u; i < z; i++) {
            total = total + losses[lb + i];
        }
        let mean = q_div(total, f32(max(z, 1u)));
        var sum = 0.0;
        for (var i = 0u; i < whole; i++) {
            sum = sum + sorted[tb + i];
        }
        if whole < z {
            sum = sum + xmul(k - f32(whole), sorted[tb + whole]);
        }
        outs[ob] = bitcast<u32>(q_div(sum, k));
        outs[ob + 1u] = bitcast<u32>(mean);
        if cut_short() || atomicLoad(&lanes_over) != 0u {
            outs[ob] = NAN_BITS;
            outs[ob + 1u] = NAN_BITS;
        }
    }
}

/// The sampled average makespan of the completed plan whose result record starts at `ob`.
fn sample_loss(ob: u32, s: u32) -> f32 {
    initial_state();
    for (var k = 0u; k < P.n_subtasks; k++) {
        let a = outs[ob + 3u + k];
        apply(a & 63u, a >> 6u, true, s);
    }
    return average_makespan();
}

// The evaluation for software adapters. llvmpipe's loop limit is per invocation (per SIMD row),
// and one sample of a plan under pursuit can take more loop iterations than it allows, so a
// sample is simulated in resumable pieces: each invocation goes on from the state its
// sample's last invocation saved, and saves after each subtask, member arrival and pursuit
// step it completed with the limit not reached (`within_limit`). The host dispatches
// `evaluate_single` once and `evaluate_resume` once per subtask, then ranks and reduces; a
// plan with a sample still unfinished is marked (`UNFINISHED_BITS`) and the host submits
// another round of resumptions (see `Gpu::finish`). Per plan, `scratch` holds from
// `loss_base(plan)` its z losses, then its sorted tail (z words), then a flag word set when a
// ranking was cut short, then per sample its saved state (`state_words`).

fn loss_base(plan: u32) -> u32 {
    return plan * (2u * P.samples + 1u + P.samples * state_words());
}

/// Words of a sample's saved state: the next subtask of the plan (`n_subtasks + 1`: the loss
/// is written), then two copies of `SimState` (`state_copy`), the one for next subtask `c` in
/// copy `c % 2`, so that a save cut short by the loop limit never spoils the state in use,
/// then the progress within the next subtask (`PROGRESS_WORDS`, see `apply_resumable`).
fn state_words() -> u32 {
    return 1u + 2u * copy_words() + PROGRESS_WORDS;
}

// Progress within a subtask (`PROGRESS_WORDS`): the member of its group whose arrival is
// next, the latest arrival of the members before it, and whether that member's pursuit has
// begun with the step and position it reached (`Chase`). Written only by straight-line code,
// so the loop limit never leaves it half written.

fn progress_base(plan: u32, s: u32) -> u32 {
    return state_base(plan, s) + 1u + 2u * copy_words();
}

/// Saves the progress of sample `s` of `plan` within its next subtask.
fn save_progress(plan: u32, s: u32, k: u32, latest: f32, chasing: bool, c: Chase) {
    let b = progress_base(plan, s);
    scratch[b] = bitcast<f32>(k);
    scratch[b + 1u] = latest;
    scratch[b + 2u] = bitcast<f32>(u32(chasing));
    scratch[b + 3u] = bitcast<f32>(c.h);
    scratch[b + 4u] = c.x.x;
    scratch[b + 5u] = c.x.y;
}

/// The progress of sample `s` of `plan` at the start of its next subtask.
fn restart_progress(plan: u32, s: u32) {
    save_progress(plan, s, 0u, P.t0, false, Chase(vec2<f32>(0.0, 0.0), 0u, false));
}

/// `apply(j, g, true, s)` from the saved progress on: each member's arrival in turn and, under
/// pursuit, each step of it, saving the progress after each; false where the loop limit was
/// reached (what was computed since the last save is then not trusted). The schedule is the
/// same as `apply`'s: the pursuit goes on from the step and position it had reached.
fn apply_resumable(plan: u32, s: u32, j: u32, g: u32) -> bool {
    let m = subtask(j).target_index;
    let sample = sample_of(s, m);
    let members = group(g);
    let pb = progress_base(plan, s);
    var k = bitcast<u32>(scratch[pb]);
    var latest = scratch[pb + 1u];
    var chasing = bitcast<u32>(scratch[pb + 2u]) != 0u;
    var c = Chase(vec2<f32>(scratch[pb + 4u], scratch[pb + 5u]), bitcast<u32>(scratch[pb + 3u]), false);
    for (; k < members.y; k++) {
        let n = prob[members.x + k];
        var arrival = 0.0;
        if P.execution == 2u {
            let r = robot(n);
            if !chasing {
                c = Chase(st_position[n], first_step(st_free_at[n]), false);
                chasing = true;
            }
            let end = pursuit_end();
            while !c.met && c.h < end {
                c = chase_step(r, m, sample, c);
                if !within_limit() {
                    return false;
                }
                save_progress(plan, s, k, latest, true, c);
            }
            arrival = P.t0 + xmul(f32(c.h), P.dt);
            chasing = false;
        } else {
            arrival = executed_arrival(n, st_position[n], st_free_at[n], m, sample);
        }
        latest = max(latest, arrival);
        if !within_limit() {
            return false;
        }
        save_progress(plan, s, k + 1u, latest, false, c);
    }
    schedule(j, g, latest, sample);
    return true;
}

/// Words of a `SimState` copy: the scheduled mask (2), then per robot `x, y, free_at`, per
/// subtask `start, end`.
fn copy_words() -> u32 {
    return 2u + 3u * P.n_robots + 2u * P.n_subtasks;
}

fn state_base(plan: u32, s: u32) -> u32 {
    return loss_base(plan) + 2u * P.samples + 1u + s * state_words();
}

/// Where the copy for next subtask `next` of sample `s` of `plan` starts.
fn state_copy(plan: u32, s: u32, next: u32) -> u32 {
    return state_base(plan, s) + 1u + (next % 2u) * copy_words();
}

/// Limit checks this invocation has passed (see `Params::check_budget`).
var<private> checks_passed: u32;

/// Whether this invocation has not reached the adapter's loop limit (so every loop it ran so
/// far ran in full): a loop of `limit_probe + 2` iterations runs in full only then (the limit
/// never recovers, and a loop past it still runs its first iteration).
fn within_limit() -> bool {
    // A test's stand-in for the limit (see `Params::check_budget`): it never recovers either.
    if P.check_budget != 0u {
        if checks_passed >= P.check_budget {
            return false;
        }
        checks_passed += 1u;
    }
    var ran = 0u;
    for (var i = 0u; i < P.limit_probe + 2u; i++) {
        ran = ran + 1u;
    }
    return ran == P.limit_probe + 2u;
}

/// `SimState` from the copy that starts at `c`.
fn load_state(c: u32) {
    st_scheduled = vec2<u32>(bitcast<u32>(scratch[c]), bitcast<u32>(scratch[c + 1u]));
    let r = c + 2u;
    for (var n = 0u; n < P.n_robots; n++) {
        st_position[n] = vec2<f32>(scratch[r + 3u * n], scratch[r + 3u * n + 1u]);
        st_free_at[n] = scratch[r + 3u * n + 2u];
    }
    let t = r + 3u * P.n_robots;
    for (var j = 0u; j < P.n_subtasks; j++) {
        st_start[j] = scratch[t + 2u * j];
        st_end[j] = scratch[t + 2u * j + 1u];
    }
}

/// `SimState` into the copy that starts at `c`.
fn save_state(c: u32) {
    scratch[c] = bitcast<f32>(st_scheduled.x);
    scratch[c + 1u] = bitcast<f32>(st_scheduled.y);
    let r = c + 2u;
    for (var n = 0u; n < P.n_robots; n++) {
        scratch[r + 3u * n] = st_position[n].x;
        scratch[r + 3u * n + 1u] = st_position[n].y;
        scratch[r + 3u * n + 2u] = st_free_at[n];
    }
    let t = r + 3u * P.n_robots;
    for (var j = 0u; j < P.n_subtasks; j++) {
        scratch[t + 2u * j] = st_start[j];
        scratch[t + 2u * j + 1u] = st_end[j];
    }
}

/// `sample_loss` from the saved state on: applies the plan's subtasks from the next one,
/// saving after each, and writes the loss once all are applied; stops where the loop limit
/// was reached (what it computed since the last save is then not trusted, and not saved).
fn resume_sample(plan: u32, s: u32, fresh: bool) {
    if plan >= P.n_plans || s >= P.samples {
        return;
    }
    let ob = plan * P.out_stride;
    let b = state_base(plan, s);
    var next = 0u;
    if fresh {
        scratch[loss_base(plan) + s] = bitcast<f32>(NAN_BITS);
        if s == 0u {
            scratch[loss_base(plan) + 2u * P.samples] = 0.0;
        }
        scratch[b] = bitcast<f32>(0u);
        restart_progress(plan, s);
    } else {
        next = bitcast<u32>(scratch[b]);
    }
    if next > P.n_subtasks {
        return;
    }
    // The state before the first subtask is the problem's own (nothing saved).
    if next == 0u {
        initial_state();
    } else {
        load_state(state_copy(plan, s, next));
    }
    if !within_limit() {
        return;
    }
    for (; next < P.n_subtasks; next++) {
        let a = outs[ob + 3u + next];
        if !apply_resumable(plan, s, a & 63u, a >> 6u) || !within_limit() {
            return;
        }
        save_state(state_copy(plan, s, next + 1u));
        if !within_limit() {
            return;
        }
        // Straight-line: the next subtask and its progress from the start, together.
        scratch[b] = bitcast<f32>(next + 1u);
        restart_progress(plan, s);
    }
    let loss = average_makespan();
    if within_limit() {
        scratch[loss_base(plan) + s] = loss;
        scratch[b] = bitcast<f32>(P.n_subtasks + 1u);
    }
}

/// `evaluate` for software adapters, first part: one invocation per (sample, plan), 64 samples
/// of a plan per workgroup; each simulates its sample from the plan's start as far as the
/// loop limit lets it.
@compute @workgroup_size(64)
fn evaluate_single(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    resume_sample(wid.y, wid.x * 64u + lane, true);
}

/// `evaluate_single` continued: each (sample, plan) goes on from its saved state.
@compute @workgroup_size(64)
fn evaluate_resume(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    resume_sample(wid.y, wid.x * 64u + lane, false);
}

/// `evaluate` for software adapters, second part: one invocation per (sample, plan) ranks its
/// loss (stopping once it is outside the tail) and writes it into the sorted tail.
@compute @workgroup_size(64)
fn rank_single(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let s = wid.x * 64u + lane;
    let plan = wid.y;
    let z = P.samples;
    if plan >= P.n_plans || s >= z {
        return;
    }
    let base = loss_base(plan);
    let whole = tail_whole(tail_k(z), z);
    let l = scratch[base + s];
    var rank = 0u;
    for (var i = 0u; i < z && rank <= whole; i++) {
        let o = scratch[base + i];
        if o > l || (o == l && i < s) {
            rank = rank + 1u;
        }
    }
    if rank <= whole {
        scratch[base + z + rank] = l;
    }
    if cut_short() {
        scratch[base + 2u * z] = 1.0;
    }
}

/// `evaluate` for software adapters, last part: per plan, sums the CVaR tail and the mean as
/// `evaluate` does.
@compute @workgroup_size(1)
fn reduce_single(@builtin(workgroup_id) wid: vec3<u32>) {
    let plan = wid.x;
    if plan >= P.n_plans {
        return;
    }
    let z = P.samples;
    let base = loss_base(plan);
    var total = 0.0;
    var unfinished = false;
    // Where the unfinished samples stand (a hash of their next subtask, member and pursuit
    // step): a round that changes no plan's signature made no progress.
    var signature = 0u;
    for (var i = 0u; i < z; i++) {
        total = total + scratch[base + i];
        let next = bitcast<u32>(scratch[state_base(plan, i)]);
        if next != P.n_subtasks + 1u {
            unfinished = true;
            let pb = progress_base(plan, i);
            signature = pcg_hash(signature ^ next);
            signature = pcg_hash(signature ^ bitcast<u32>(scratch[pb]));
            signature = pcg_hash(signature ^ bitcast<u32>(scratch[pb + 3u]));
        }
    }
    let mean = q_div(total, f32(max(z, 1u)));
    let k = tail_k(z);
    let whole = tail_whole(k, z);
    var sum = 0.0;
    for (var i = 0u; i < whole; i++) {
        sum = sum + scratch[base + z + i];
    }
    if whole < z {
        sum = sum + xmul(k - f32(whole), scratch[base + z + whole]);
    }
    let ob = plan * P.out_stride;
    outs[ob] = bitcast<u32>(q_div(sum, k));
    outs[ob + 1u] = bitcast<u32>(mean);
    if cut_short() || scratch[base + 2u * z] != 0.0 {
        outs[ob] = NAN_BITS;
        outs[ob + 1u] = NAN_BITS;
    } else if unfinished {
        // The host evaluates again from the samples' saved states.
        outs[ob] = UNFINISHED_BITS;
        outs[ob + 1u] = signature;
    }
}

/// Test probe (not used by the backend's batches): per query `robot, x, y, free, target,
/// sample (0xffffffff: none)` in `plans`, writes `arrival(..)` and the obstacle-aware distance
/// from (x, y) to the target's first step position (`ObstacleMap::distance_from`) to `outs`.
@compute @workgroup_size(64)
fn probe(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= P.n_plans {
        return;
    }
    let b = i * P.in_stride;
    let n = plans[b];
    let p = vec2<f32>(bitcast<f32>(plans[b + 1u]), bitcast<f32>(plans[b + 2u]));
    let free = bitcast<f32>(plans[b + 3u]);
    let m = plans[b + 4u];
    let s = plans[b + 5u];
    var sample = no_sample();
    if s != 0xffffffffu {
        sample = sample_of(s, m);
    }
    let o = i * P.out_stride;
    outs[o] = bitcast<u32>(arrival(n, p, free, m, sample));
    from_source(p);
    outs[o + 1u] = bitcast<u32>(distance_from(target_at(m, 0u, sample)));
}
