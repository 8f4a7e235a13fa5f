//! The wgpu backend: [`sim`](crate::sim) as compute shaders (`shaders/rollouts.wgsl`).
//!
//! * **Kernels.** `rollout` completes each plan (one invocation per plan); `evaluate` simulates
//!   the completed plans against the z samples (64 lanes per workgroup, `64 / next_pow2(z)`
//!   plans per workgroup when z is small, lanes over samples) and reduces the CVaR (a top-k
//!   ranking: only the tail it reads is sorted) and the mean in workgroup memory. Each runs in
//!   its own compute pass.
//! * **Shapes.** The kernels are compiled per [`KernelShape`]: their per-thread arrays and
//!   workgroup memory are sized to the problem (robots, subtasks, graph nodes, z), rounded up
//!   to powers of two; compiled pipelines are cached per shape.
//! * **Layout.** The problem is one storage buffer of 32-bit words (see [`FlatProblem`]),
//!   uploaded once and reused while the problem stays the same; plans and results are per
//!   chunk. The chunk size comes from the device's limits (storage binding size, workgroups per
//!   dimension), so an oversize batch is split into several dispatches.
//! * **Readback.** Chunks go round a ring of slots, each with its own input, output and staging
//!   buffers: chunk k+1 is encoded and submitted before chunk k is read back, so the CPU never
//!   waits on an idle GPU.
//! * **Timing.** With `TIMESTAMP_QUERY`, each pass is bracketed by timestamps; [`GpuStats`]
//!   adds up the time of each kernel.
//! * **Failure.** When the device is lost or reports an error, the backend says so once on
//!   stderr, gives the device up and completes the batch (and every later one) on the
//!   [`CpuBackend`]: results are the same, so the search loses nothing.
//! * **Spot checks.** The first plans of each new problem are checked against the CPU
//!   reference (same assignment, values within [`crate::sim::ETA_TOLERANCE`]). A disputed
//!   plan takes the CPU's result, is counted ([`GpuStats::disputed_plans`]) and said once;
//!   the device stays on (a rounding at the edge of a margin is not a wrong device) unless
//!   [`SPOT_CHECK_STRIKES`] checks in a row find disputes. A chunk slower than one wait is
//!   waited for again, never given up for being slow ([`WgpuOptions::timeout`]).

use std::collections::VecDeque;
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Wake, Waker};
use std::time::{Duration, Instant};

use crate::layout::{
    Arithmetic, EDGE_WORDS, GROUP_WORDS, KernelShape, LEG_WORDS, NODE_WORDS, OFFSET_WORDS, Params,
    ROBOT_WORDS, SUBTASK_WORDS, TASK_WORDS, TRACK_WORDS,
};
use crate::problem::{Assignment, PlanRequest, Problem, ProblemError};
use crate::sim::PlanOutcome;
use crate::{Backend, BackendError, CpuBackend};

/// The WGSL source of the kernels.
pub const SHADER_SOURCE: &str = include_str!("../../shaders/rollouts.wgsl");

/// The kernels as compiled for `shape` with `arithmetic`: the layout declarations generated
/// by [`crate::layout`], then [`SHADER_SOURCE`].
pub fn shader_source(shape: &KernelShape, arithmetic: Arithmetic) -> String {
    format!(
        "{}\n{SHADER_SOURCE}",
        crate::layout::wgsl_prelude(shape, arithmetic)
    )
}

/// Most samples z the kernels take (the `evaluate` kernel holds them in workgroup memory, so a
/// device also needs [`KernelShape::workgroup_bytes`] of it).
pub const MAX_GPU_SAMPLES: u32 = 4096;
/// A packed assignment is `subtask | group << 6`, so groups must fit in 26 bits.
pub const MAX_GPU_GROUPS: usize = 1 << 26;
/// Lanes per `evaluate` workgroup and invocations per `rollout` workgroup.
const WORKGROUP: u32 = KernelShape::WORKGROUP;
/// Words of the `Params` uniform (the last four: `zero` and padding to 16 bytes).
/// Words per plan record before its assignments: seed, prefix length.
const IN_HEADER: usize = 2;
/// Words per result record before its assignment: cvar, mean, nominal.
const OUT_HEADER: usize = 3;

/// Why no GPU backend could be built.
#[derive(Debug, thiserror::Error)]
pub enum GpuInitError {
    /// No adapter matched (none at all, or none with the requested name).
    #[error("no GPU adapter{}{}", match .wanted { Some(w) => format!(" matching `{w}`"), None => String::new() }, if .seen.is_empty() { " (no Vulkan/Metal/DX12 device visible; on Debian install mesa-vulkan-drivers and libvulkan1 for lavapipe)".to_string() } else { format!(" (adapters seen: {})", .seen.join(", ")) })]
    NoAdapter {
        /// The name filter, if one was given.
        wanted: Option<String>,
        /// Names of the adapters that exist.
        seen: Vec<String>,
    },
    /// The adapter refused a device.
    #[error("GPU adapter `{adapter}` refused a device: {message}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// The driver's reason.
        message: String,
    },
}

/// Options of [`WgpuBackend::with_options`].
#[derive(Debug, Clone)]
pub struct WgpuOptions {
    /// Use the first adapter whose name contains this (case-insensitive). `None`: the env var
    /// `UMBRELLA_ADAPTER` if set, else the best adapter (discrete > integrated > virtual >
    /// other > CPU).
    pub adapter: Option<String>,
    /// Slots in the readback ring (≥ 1).
    pub ring: usize,
    /// Cap on plans per dispatch, below what the limits allow (for tests of the splitting).
    pub max_chunk: Option<usize>,
    /// How long one wait for a chunk lasts. A chunk still running then is waited for again
    /// (the backend says so once: a busy machine or a slow software adapter is not a wrong
    /// device) until [`WgpuOptions::hung_after`].
    pub timeout: Duration,
    /// How long one chunk may take in all before the device counts as hung and batches move to
    /// the CPU backend.
    pub hung_after: Duration,
    /// Which kernel set to run.
    pub kernels: Kernels,
    /// Check the kernels against the CPU reference at start-up (a few small random batches)
    /// and fall back (wide → single-lane → CPU) on a mismatch. See [`WgpuBackend::self_check`].
    pub self_check: bool,
    /// How the kernels round division and sqrt: [`Arithmetic::Lossy`] is the stand-in for a
    /// hardware GPU on lavapipe. Default: [`Arithmetic::from_env`] (`UMBRELLA_GPU_ARITHMETIC`).
    pub arithmetic: Arithmetic,
}

/// The kernel sets of `shaders/rollouts.wgsl`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernels {
    /// Single-lane kernels on software adapters (lavapipe), wide ones elsewhere;
    /// `UMBRELLA_GPU_WIDE=1` forces the wide ones everywhere.
    #[default]
    Auto,
    /// One workgroup per plan with lanes over the samples.
    Wide,
    /// One invocation per workgroup (what software rasterisers run correctly).
    SingleLane,
}

impl Default for WgpuOptions {
    fn default() -> Self {
        WgpuOptions {
            adapter: None,
            ring: 3,
            max_chunk: None,
            timeout: Duration::from_secs(120),
            hung_after: Duration::from_secs(30 * 60),
            kernels: Kernels::Auto,
            self_check: true,
            arithmetic: Arithmetic::from_env(),
        }
    }
}

/// What the backend has done so far (see [`WgpuBackend::take_stats`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GpuStats {
    /// Batches run on the device.
    pub batches: u64,
    /// Dispatch chunks (a batch larger than the chunk size takes several).
    pub chunks: u64,
    /// Plans run on the device.
    pub plans: u64,
    /// Kernel time measured by timestamp queries, ms (`None` without `TIMESTAMP_QUERY`): the
    /// sum of [`GpuStats::rollout_ms`] and [`GpuStats::evaluate_ms`].
    pub gpu_ms: Option<f64>,
    /// Time of the rollout kernel, ms (`None` without `TIMESTAMP_QUERY`).
    pub rollout_ms: Option<f64>,
    /// Time of the evaluation kernels (samples, ranking, CVaR), ms (`None` without
    /// `TIMESTAMP_QUERY`).
    pub evaluate_ms: Option<f64>,
    /// Wall time of the device batches (upload, dispatch, readback), ms.
    pub wall_ms: f64,
    /// Plans that ran on the CPU instead (unsupported problem, device failure, or a batch
    /// past a software adapter's loop limit).
    pub cpu_plans: u64,
    /// Batches whose device results a software adapter's loop limit cut short (rerun on the
    /// CPU).
    pub cut_short_batches: u64,
    /// Waits of [`WgpuOptions::timeout`] that ended with the chunk still running and were
    /// waited again (the device was slow, not wrong).
    pub slow_waits: u64,
    /// Plans whose device result a spot check found beyond [`crate::sim::ETA_TOLERANCE`] of the
    /// CPU reference's (or with another assignment): their CPU results were returned instead.
    pub disputed_plans: u64,
}

/// The compute-shader backend (wgpu 30).
pub struct WgpuBackend {
    adapter: String,
    adapter_info: wgpu::AdapterInfo,
    gpu: Mutex<Option<Gpu>>,
    failure: Arc<Mutex<Option<String>>>,
    stats: Mutex<GpuStats>,
    /// The kinds of fallback already said (see `WgpuBackend::warn_once`).
    warned: Mutex<Vec<&'static str>>,
    /// Whether the backend has said that a spot check disputed plans.
    said_disputes: Mutex<bool>,
    self_check: String,
    arithmetic: Arithmetic,
}

impl std::fmt::Debug for WgpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WgpuBackend")
            .field("adapter", &self.adapter)
            .finish_non_exhaustive()
    }
}

/// Runs a future to completion on this thread (wgpu's native futures are ready or woken by
/// its own polling; no executor needed).
fn block_on<F: Future>(future: F) -> F::Output {
    struct Unpark(std::thread::Thread);
    impl Wake for Unpark {
        fn wake(self: Arc<Self>) {
            self.0.unpark();
        }
    }
    let waker = Waker::from(Arc::new(Unpark(std::thread::current())));
    let mut cx = Context::from_waker(&waker);
    let mut future = std::pin::pin!(future);
    loop {
        match future.as_mut().poll(&mut cx) {
            Poll::Ready(v) => return v,
            Poll::Pending => std::thread::park_timeout(Duration::from_millis(1)),
        }
    }
}

fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl WgpuBackend {
    /// The best adapter (see [`WgpuOptions::adapter`]) with default options.
    pub fn new() -> Result<WgpuBackend, GpuInitError> {
        WgpuBackend::with_options(WgpuOptions::default())
    }

    /// A backend with `options`.
    pub fn with_options(options: WgpuOptions) -> Result<WgpuBackend, GpuInitError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapters = block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let wanted = options.adapter.clone().or_else(|| {
            std::env::var("UMBRELLA_ADAPTER")
                .ok()
                .filter(|s| !s.is_empty())
        });
        let seen: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
            })
            .collect();
        let adapter = adapters
            .into_iter()
            .filter(|a| {
                wanted
                    .as_ref()
                    .is_none_or(|w| a.get_info().name.to_lowercase().contains(&w.to_lowercase()))
            })
            .enumerate()
            .min_by_key(|(i, a)| (rank(a.get_info().device_type), *i))
            .map(|(_, a)| a)
            .ok_or(GpuInitError::NoAdapter { wanted, seen })?;
        let info = adapter.get_info();
        let name = format!("{} ({:?})", info.name, info.backend);
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let (device, queue) = block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("umbrella rollouts"),
            required_features: if timestamps {
                wgpu::Features::TIMESTAMP_QUERY
            } else {
                wgpu::Features::empty()
            },
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| GpuInitError::Device {
            adapter: name.clone(),
            message: e.to_string(),
        })?;
        let failure = Arc::new(Mutex::new(None::<String>));
        {
            let f = failure.clone();
            device.set_device_lost_callback(move |reason, message| {
                let mut slot = f.lock().unwrap_or_else(|e| e.into_inner());
                slot.get_or_insert(format!("device lost ({reason:?}): {message}"));
            });
            let f = failure.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                let mut slot = f.lock().unwrap_or_else(|e| e.into_inner());
                slot.get_or_insert(format!("device error: {e}"));
            }));
        }
        // Software adapters (llvmpipe) run one invocation per workgroup (see `rollout_single`
        // in the WGSL); `UMBRELLA_GPU_WIDE=1` forces the wide kernels there too.
        let single = match options.kernels {
            Kernels::Auto => {
                info.device_type == wgpu::DeviceType::Cpu
                    && std::env::var_os("UMBRELLA_GPU_WIDE").is_none()
            }
            Kernels::Wide => false,
            Kernels::SingleLane => true,
        };
        let check = options.self_check;
        let arithmetic = options.arithmetic;
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let mut gpu = Gpu::new(device, queue, timestamps, single, software, options);
        let (usable, self_check) = if check {
            checked_kernels(&mut gpu, &failure)
        } else {
            (true, "not run".to_string())
        };
        if !usable {
            eprintln!("warning: GPU `{name}`: {self_check}");
            let mut f = failure.lock().unwrap_or_else(|e| e.into_inner());
            f.get_or_insert(self_check.clone());
        } else if self_check.contains("failed") {
            eprintln!("note: GPU `{name}`: {self_check}");
        }
        Ok(WgpuBackend {
            adapter: name,
            adapter_info: info,
            gpu: Mutex::new(usable.then_some(gpu)),
            failure,
            stats: Mutex::new(GpuStats::default()),
            warned: Mutex::new(Vec::new()),
            said_disputes: Mutex::new(false),
            self_check,
            arithmetic,
        })
    }

    /// The kernel set in use: `wide`, `single-lane`, or `none` once the device was given up
    /// (batches then run on the CPU).
    pub fn kernels(&self) -> &'static str {
        match self.lock_gpu().as_ref() {
            Some(g) if g.single_lane => "single-lane",
            Some(_) => "wide",
            None => "none",
        }
    }

    /// How the kernels round division and sqrt (see [`WgpuOptions::arithmetic`]).
    pub fn arithmetic(&self) -> Arithmetic {
        self.arithmetic
    }

    /// What the start-up self-check found: which kernels passed, or why they were replaced.
    pub fn self_check(&self) -> &str {
        &self.self_check
    }

    /// The adapter's name and graphics API, e.g. `llvmpipe (LLVM 19.1.7, 256 bits) (Vulkan)`.
    pub fn adapter_name(&self) -> &str {
        &self.adapter
    }

    /// Whether the adapter is a software rasteriser (Mesa's lavapipe): its loop limit sends
    /// long rollouts to the CPU (see `cut_short` in the WGSL).
    pub fn is_software(&self) -> bool {
        self.adapter_info.device_type == wgpu::DeviceType::Cpu
    }

    /// wgpu's description of the adapter.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.adapter_info
    }

    /// Whether kernel time is measured (the adapter has `TIMESTAMP_QUERY`).
    pub fn has_timestamps(&self) -> bool {
        self.lock_gpu().as_ref().is_some_and(|g| g.timestamps)
    }

    /// Plans per dispatch for `problem`, from the device's limits.
    pub fn chunk_capacity(&self, problem: &Problem) -> Option<usize> {
        let n = problem.subtasks.len();
        let (robots, targets) = (problem.robots.len(), problem.targets.len());
        self.lock_gpu().as_ref().map(|g| {
            let scratch = g.scratch_per_plan(robots, targets, problem.samples as usize);
            g.chunk_capacity(IN_HEADER + n, OUT_HEADER + n, scratch)
        })
    }

    /// Why the device was given up, if it was (the backend then runs on the CPU).
    pub fn failure(&self) -> Option<String> {
        self.failure
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Destroys the device as a driver reset would: the next batch notices, warns and falls
    /// back to the CPU. For tests of the fallback.
    pub fn simulate_device_loss(&self) {
        if let Some(g) = self.lock_gpu().as_ref() {
            g.device.destroy();
        }
    }

    /// Evaluates single [`sim::arrival`](crate::sim::arrival) calls on the device, with the
    /// obstacle-aware distance from each query's position to its target's first predicted
    /// position: `(arrival, distance)` per query. For unit-level parity tests.
    pub fn probe_arrivals(
        &self,
        problem: &Problem,
        queries: &[ArrivalQuery],
    ) -> Result<Vec<(f32, f32)>, BackendError> {
        problem.validate()?;
        for (i, q) in queries.iter().enumerate() {
            let bad = q.robot as usize >= problem.robots.len()
                || q.target as usize >= problem.targets.len()
                || q.sample.is_some_and(|s| s >= problem.samples);
            if bad {
                return Err(ProblemError::Inconsistent(format!(
                    "probe query {i}: index out of range"
                ))
                .into());
            }
        }
        if queries.is_empty() {
            return Ok(Vec::new());
        }
        let mut words = Vec::with_capacity(queries.len() * PROBE_IN);
        for q in queries {
            words.extend([
                q.robot,
                q.position[0].to_bits(),
                q.position[1].to_bits(),
                q.free.to_bits(),
                q.target,
                q.sample.unwrap_or(u32::MAX),
            ]);
        }
        let mut guard = self.lock_gpu();
        let gpu = guard
            .as_mut()
            .ok_or_else(|| BackendError::Device("the device was given up".into()))?;
        let out = gpu
            .probe(problem, &words, &self.failure)
            .map_err(BackendError::Device)?;
        Ok(out
            .chunks(PROBE_OUT)
            .map(|w| (f32::from_bits(w[0]), f32::from_bits(w[1])))
            .collect())
    }

    /// The statistics gathered since the last [`WgpuBackend::take_stats`], left as they are.
    pub fn stats(&self) -> GpuStats {
        self.stats.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Returns the statistics gathered since the last call and resets them.
    pub fn take_stats(&self) -> GpuStats {
        std::mem::take(&mut *self.stats.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn lock_gpu(&self) -> std::sync::MutexGuard<'_, Option<Gpu>> {
        self.gpu.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn note_cpu(&self, plans: usize) {
        self.stats
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .cpu_plans += plans as u64;
    }

    /// Counts plans a spot check disputed (their CPU results were used) and says so once.
    fn note_disputes(&self, plans: usize, first: &str) {
        self.stats
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .disputed_plans += plans as u64;
        let mut said = self.said_disputes.lock().unwrap_or_else(|e| e.into_inner());
        if !*said {
            *said = true;
            eprintln!(
                "note: GPU `{}`: a spot check found {plans} plan(s) off the CPU reference \
                 beyond the tolerance ({first}); their CPU results are used and counted \
                 (disputed_plans), and the device stays on unless {SPOT_CHECK_STRIKES} checks \
                 in a row find this",
                self.adapter
            );
        }
    }

    /// Says `message` on stderr the first time a fallback of this `kind` happens (one line per
    /// kind: a batch past the loop limit said first does not hide a later device failure).
    fn warn_once(&self, kind: &'static str, message: &str) {
        let mut warned = self.warned.lock().unwrap_or_else(|e| e.into_inner());
        if !warned.contains(&kind) {
            eprintln!("warning: {message}");
            warned.push(kind);
        }
    }
}

/// The first plans' results against the CPU reference (assignments equal, values within
/// [`crate::sim::ETA_TOLERANCE`]), run on the first batch of every new problem: a kernel that
/// is wrong on this problem's shape is caught before its plans steer a search. Returns the
/// disputed plans (index in the batch, the CPU's outcome) and a description of the first.
fn spot_check(
    problem: &Problem,
    plans: &[PlanRequest],
    outcomes: &[PlanOutcome],
) -> Result<(Vec<(usize, PlanOutcome)>, String), String> {
    let n = plans.len().min(SPOT_CHECK_PLANS);
    let want = CpuBackend
        .run(problem, &plans[..n])
        .map_err(|e| format!("the CPU reference failed: {e}"))?;
    let mut disputed = Vec::new();
    let mut first = String::new();
    for (i, (w, g)) in want.into_iter().zip(outcomes).enumerate() {
        if let Some(d) = crate::testgen::outcome_difference(&w, g, crate::sim::ETA_TOLERANCE) {
            if first.is_empty() {
                first = format!("plan {i}: {d}");
            }
            disputed.push((i, w));
        }
    }
    Ok((disputed, first))
}

/// Plans of a new problem's first batch checked against the CPU reference.
const SPOT_CHECK_PLANS: usize = 2;

/// Spot checks in a row (each on a new problem, or on the next batch of a problem whose check
/// found a dispute) that must find a dispute before the device counts as wrong and is given
/// up. One dispute is what a rounding at the edge of a margin gives (see `sim::TIE`); a wrong
/// kernel disputes every check.
const SPOT_CHECK_STRIKES: u32 = 3;

/// Plans of the start-up self-check whose results may differ from the CPU reference (a
/// rounding at the edge of a margin on hardware) before the kernels count as failed.
const SELF_CHECK_DISPUTES_ALLOWED: usize = 1;

/// What a spot check's finding means for the device (see [`SPOT_CHECK_STRIKES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    /// No dispute: the problem is checked.
    Checked,
    /// A dispute: the disputed plans take the CPU's results, the device stays, and the next
    /// batch of the problem is checked again.
    Disputed,
    /// The last [`SPOT_CHECK_STRIKES`] checks all found disputes: the device is given up.
    Wrong,
}

/// Consecutive spot checks that found a dispute.
#[derive(Debug, Clone, Copy, Default)]
struct Strikes(u32);

impl Strikes {
    /// Records a spot check that found `disputes` plans off.
    fn record(&mut self, disputes: usize) -> Verdict {
        if disputes == 0 {
            self.0 = 0;
            return Verdict::Checked;
        }
        self.0 += 1;
        if self.0 >= SPOT_CHECK_STRIKES {
            Verdict::Wrong
        } else {
            Verdict::Disputed
        }
    }
}

/// Problems in the start-up self-check: odd seeds use a cluttered obstacle map, and the last
/// is a wide one (more than 64 robots, a two-robot subtask with 66 groups, z = 80 > 64).
const SELF_CHECK_PROBLEMS: u32 = 5;

/// Runs the self-check and falls back from wide to single-lane kernels when it fails; returns
/// whether the device is usable and what happened.
fn checked_kernels(gpu: &mut Gpu, failure: &Mutex<Option<String>>) -> (bool, String) {
    let first = if gpu.single_lane {
        "single-lane"
    } else {
        "wide"
    };
    match self_check_kernels(gpu, failure) {
        Ok(n) => (
            true,
            format!("{first} kernels passed the start-up self-check ({n} plans)"),
        ),
        Err(why) if !gpu.single_lane && failure_of(failure).is_none() => {
            gpu.single_lane = true;
            match self_check_kernels(gpu, failure) {
                Ok(n) => (
                    true,
                    format!(
                        "wide kernels failed the start-up self-check ({why}); the single-lane \
                         kernels passed ({n} plans) and are used"
                    ),
                ),
                Err(why2) => (
                    false,
                    format!(
                        "the start-up self-check failed for the wide kernels ({why}) and the \
                         single-lane ones ({why2}); batches run on the CPU backend"
                    ),
                ),
            }
        }
        Err(why) => (
            false,
            format!(
                "{first} kernels failed the start-up self-check ({why}); batches run on the \
                 CPU backend"
            ),
        ),
    }
}

fn failure_of(failure: &Mutex<Option<String>>) -> Option<String> {
    failure.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// The kernels against the CPU reference on [`SELF_CHECK_PROBLEMS`] small random batches;
/// returns the plans checked or the first difference.
fn self_check_kernels(gpu: &mut Gpu, failure: &Mutex<Option<String>>) -> Result<usize, String> {
    let mut plans_checked = 0;
    let mut differences = Vec::new();
    for seed in 0..SELF_CHECK_PROBLEMS {
        let wide = seed + 1 == SELF_CHECK_PROBLEMS;
        let mut problem = if wide {
            crate::testgen::wide_problem(0x5e1f_0000 + seed, 80)
        } else {
            crate::testgen::random_problem(0x5e1f_0000 + seed, 16)
        };
        if seed % 2 == 1 || wide {
            problem.obstacles = crate::testgen::cluttered_map(seed);
        }
        let plans = crate::testgen::random_plans(&problem, seed, if wide { 4 } else { 16 });
        let want = CpuBackend
            .run(&problem, &plans)
            .map_err(|e| e.to_string())?;
        let (got, _, _) = gpu.run(&problem, &plans, failure)?;
        for (w, g) in want.iter().zip(&got) {
            let (w, g) = (std::slice::from_ref(w), std::slice::from_ref(g));
            if let Some(d) = crate::testgen::first_difference(w, g, crate::sim::ETA_TOLERANCE) {
                differences.push(format!("problem {seed}: {d}"));
            }
        }
        if differences.len() > SELF_CHECK_DISPUTES_ALLOWED {
            return Err(format!(
                "{} plans differ from the CPU reference, the first: {}",
                differences.len(),
                differences[0]
            ));
        }
        plans_checked += plans.len();
    }
    if let Some(d) = differences.first() {
        eprintln!(
            "note: GPU self-check: 1 of {plans_checked} plans differs from the CPU reference \
             ({d}), as a rounding at the edge of a margin may; the kernels pass"
        );
    }
    Ok(plans_checked)
}

/// Why the GPU cannot take this problem (it then runs on the CPU).
fn unsupported(problem: &Problem) -> Result<Option<String>, ProblemError> {
    // The rollout needs a ready subtask at every step: reject precedence cycles (the CPU
    // reference would panic on them, the kernel would stop early).
    let n = problem.subtasks.len();
    let mut done = 0u64;
    for _ in 0..n {
        let before = done;
        for (j, s) in problem.subtasks.iter().enumerate() {
            if s.predecessors & !done == 0 {
                done |= 1 << j;
            }
        }
        if done == before {
            break;
        }
    }
    if done.count_ones() as usize != n {
        return Err(ProblemError::Inconsistent(
            "the precedence relation has a cycle".into(),
        ));
    }
    if problem.samples > MAX_GPU_SAMPLES {
        return Ok(Some(format!(
            "{} samples exceed the GPU kernel's {MAX_GPU_SAMPLES}",
            problem.samples
        )));
    }
    if problem.groups.len() >= MAX_GPU_GROUPS {
        return Ok(Some(format!(
            "{} robot groups exceed the GPU kernel's {MAX_GPU_GROUPS}",
            problem.groups.len()
        )));
    }
    Ok(None)
}

impl Backend for WgpuBackend {
    fn name(&self) -> String {
        format!("gpu: {}", self.adapter)
    }

    fn preferred_leaf_batch(&self) -> usize {
        if self.lock_gpu().is_none() {
            return 1;
        }
        match self.adapter_info.device_type {
            // A software rasteriser (lavapipe) gains from moderate batches only.
            wgpu::DeviceType::Cpu => 16,
            _ => 256,
        }
    }

    fn frees_the_cpu(&self) -> bool {
        self.lock_gpu().is_some() && self.adapter_info.device_type != wgpu::DeviceType::Cpu
    }

    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, BackendError> {
        problem.validate()?;
        for (i, p) in plans.iter().enumerate() {
            problem.validate_plan(i, p)?;
        }
        if let Some(why) = unsupported(problem)? {
            self.warn_once(
                "unsupported",
                &format!("{why}; these batches run on the CPU backend"),
            );
            self.note_cpu(plans.len());
            return CpuBackend.run(problem, plans);
        }
        if plans.is_empty() {
            return Ok(Vec::new());
        }
        let mut guard = self.lock_gpu();
        if let Some(why) = guard.as_ref().and_then(|g| g.too_large(problem)) {
            drop(guard);
            self.warn_once(
                "unsupported",
                &format!("{why}; these batches run on the CPU backend"),
            );
            self.note_cpu(plans.len());
            return CpuBackend.run(problem, plans);
        }
        let result = match guard.as_mut() {
            Some(gpu) => {
                let started = Instant::now();
                let r = gpu.run(problem, plans, &self.failure);
                if let Ok((_, gpu_ns, chunks)) = &r {
                    let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
                    s.batches += 1;
                    s.chunks += *chunks as u64;
                    s.plans += plans.len() as u64;
                    s.wall_ms += started.elapsed().as_secs_f64() * 1e3;
                    s.slow_waits += std::mem::take(&mut gpu.slow_waits);
                    if let Some([rollout, evaluate]) = gpu_ns {
                        *s.gpu_ms.get_or_insert(0.0) += (rollout + evaluate) * 1e-6;
                        *s.rollout_ms.get_or_insert(0.0) += rollout * 1e-6;
                        *s.evaluate_ms.get_or_insert(0.0) += evaluate * 1e-6;
                    }
                }
                Some(r)
            }
            None => None,
        };
        // A software adapter's loop limit cut some invocation short (the kernels wrote NaN):
        // this batch runs on the CPU, the device stays for the next.
        if let Some(Ok((outcomes, _, _))) = &result
            && outcomes
                .iter()
                .any(|o| !(o.cvar.is_finite() && o.mean.is_finite() && o.nominal.is_finite()))
        {
            drop(guard);
            self.warn_once(
                "loop limit",
                &format!(
                    "GPU `{}` is a software adapter whose loop limit ({LLVMPIPE_LOOP_LIMIT} \
                 iterations per invocation) these plans exceed; they run on the CPU backend",
                    self.adapter
                ),
            );
            self.note_cpu(plans.len());
            self.stats
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .cut_short_batches += 1;
            return CpuBackend.run(problem, plans);
        }
        // A result that is not a complete plan extending its request is a device fault.
        let result = result.map(|r| {
            r.and_then(|(mut outcomes, ns, chunks)| {
                complete_plans(problem, plans, &outcomes)?;
                if let Some(gpu) = guard.as_mut()
                    && gpu.checked != Some(gpu.current)
                {
                    let (disputed, first) = spot_check(problem, plans, &outcomes)?;
                    match gpu.strikes.record(disputed.len()) {
                        Verdict::Checked => gpu.checked = Some(gpu.current),
                        Verdict::Disputed => {
                            self.note_disputes(disputed.len(), &first);
                            for (i, cpu) in disputed {
                                outcomes[i] = cpu;
                            }
                        }
                        Verdict::Wrong => {
                            return Err(format!(
                                "{SPOT_CHECK_STRIKES} spot checks in a row found results off \
                                 the CPU reference beyond the tolerance ({first})"
                            ));
                        }
                    }
                }
                Ok((outcomes, ns, chunks))
            })
        });
        match result {
            Some(Ok((outcomes, _, _))) => Ok(outcomes),
            Some(Err(message)) => {
                // Give the device up for good and finish the batch on the CPU.
                *guard = None;
                drop(guard);
                {
                    let mut f = self.failure.lock().unwrap_or_else(|e| e.into_inner());
                    f.get_or_insert(message.clone());
                }
                self.warn_once(
                    "failed",
                    &format!(
                        "GPU `{}` failed ({message}); continuing on the CPU backend (same results)",
                        self.adapter
                    ),
                );
                self.note_cpu(plans.len());
                CpuBackend.run(problem, plans)
            }
            None => {
                drop(guard);
                self.note_cpu(plans.len());
                CpuBackend.run(problem, plans)
            }
        }
    }
}

/// Checks that every outcome completes its request: the request's steps first, then every
/// other subtask once, in an order and with groups the problem allows.
fn complete_plans(
    problem: &Problem,
    plans: &[PlanRequest],
    outcomes: &[PlanOutcome],
) -> Result<(), String> {
    for (i, (plan, outcome)) in plans.iter().zip(outcomes).enumerate() {
        let done = PlanRequest {
            assigned: outcome.assignment.clone(),
            seed: plan.seed,
        };
        let complete = done.assigned.len() == problem.subtasks.len()
            && done.assigned.starts_with(&plan.assigned)
            && problem.validate_plan(i, &done).is_ok();
        if !complete {
            return Err(format!(
                "the device returned an incomplete or invalid plan for request {i} \
                 ({} subtasks, {} steps given)",
                problem.subtasks.len(),
                plan.assigned.len()
            ));
        }
    }
    Ok(())
}

/// The problem as the kernels read it: one array of 32-bit words plus the uniform header.
///
/// Segments (offsets in words are in the header): robots `x, y, speed, free_at, ground` ·
/// subtasks `target, duration, weight, earliest_start, pred.lo, pred.hi, excl.lo, excl.hi,
/// group_start, group_count` · groups `first, count, run_end` · group members (robot indices) · tracks `x, y, radius` per target and step ·
/// `max_speed` per target · edges `x0, y0, x1, y1` · nodes `x, y` · node distances (row-major)
/// · sample offsets `x, y` per sample and target (then their residual paths) · tasks · under
/// rendezvous execution, the first legs per robot and target ([`LEG_WORDS`] each).
#[derive(Debug, Clone, PartialEq)]
pub struct FlatProblem {
    /// The words of the problem buffer.
    pub words: Vec<u32>,
    /// The `Params` uniform without the per-chunk fields (`n_plans`, strides).
    pub params: Params,
}

impl FlatProblem {
    /// Flattens `problem` (which must be valid).
    pub fn new(problem: &Problem) -> FlatProblem {
        let mut flat = FlatProblem::before_legs(problem);
        flat.add_legs(problem);
        flat
    }

    /// Adds the first legs (`sim::first_legs`, under rendezvous execution) to a problem
    /// flattened up to them, and pads the buffer (a binding may not be empty).
    fn add_legs(&mut self, problem: &Problem) {
        let f = |x: f32| x.to_bits();
        if problem.execution == crate::problem::Execution::Rendezvous {
            for (free, leg) in crate::sim::first_legs(problem) {
                let record: [u32; LEG_WORDS] = [
                    f(leg.q[0]),
                    f(leg.q[1]),
                    f(leg.reached),
                    u32::from(leg.senses),
                    f(free),
                ];
                self.words.extend(record);
            }
        }
        self.words.resize(self.words.len().max(4), 0);
    }

    /// `problem` flattened up to the first legs, which depend on nothing else: the words
    /// before them and the uniform.
    fn before_legs(problem: &Problem) -> FlatProblem {
        let mut w: Vec<u32> = Vec::new();
        let f = |x: f32| x.to_bits();
        let off_robots = w.len();
        for r in &problem.robots {
            let record: [u32; ROBOT_WORDS] = [
                f(r.position[0]),
                f(r.position[1]),
                f(r.speed),
                f(r.free_at),
                r.ground as u32,
            ];
            w.extend(record);
        }
        let off_subtasks = w.len();
        for s in &problem.subtasks {
            let record: [u32; SUBTASK_WORDS] = [
                s.target,
                f(s.duration),
                f(s.weight),
                f(s.earliest_start),
                s.predecessors as u32,
                (s.predecessors >> 32) as u32,
                s.exclusive as u32,
                (s.exclusive >> 32) as u32,
                s.group_start,
                s.group_count,
            ];
            w.extend(record);
        }
        let off_groups = w.len();
        let mut first = 0;
        let runs = crate::sim::GroupRuns::new(problem);
        for (k, g) in problem.groups.iter().enumerate() {
            let record: [u32; GROUP_WORDS] = [first, g.len() as u32, runs.end(k)];
            w.extend(record);
            first += g.len() as u32;
        }
        let off_members = w.len();
        for g in &problem.groups {
            w.extend(g);
        }
        let off_tracks = w.len();
        for t in &problem.targets {
            for (p, r) in t.path.iter().zip(&t.radius) {
                let record: [u32; TRACK_WORDS] = [f(p[0]), f(p[1]), f(*r)];
                w.extend(record);
            }
        }
        let off_max_speed = w.len();
        w.extend(problem.targets.iter().map(|t| f(t.max_speed)));
        let off_edges = w.len();
        for e in &problem.obstacles.edges {
            let record: [u32; EDGE_WORDS] = e.map(f);
            w.extend(record);
        }
        let off_nodes = w.len();
        for n in &problem.obstacles.nodes {
            let record: [u32; NODE_WORDS] = [f(n[0]), f(n[1])];
            w.extend(record);
        }
        let off_dist = w.len();
        w.extend(problem.obstacles.dist.iter().map(|x| f(*x)));
        let off_offsets = w.len();
        // The residual paths follow the samples: a sample names its path by the word where it
        // starts (`steps` points of two words each).
        let off_residuals = off_offsets + problem.sample_offsets.len() * OFFSET_WORDS;
        let path_words = problem.steps() * 2;
        for (i, o) in problem.sample_offsets.iter().enumerate() {
            let residual = match problem.sample_residuals.get(i) {
                Some(&r) if r != crate::problem::NO_RESIDUAL => {
                    (off_residuals + r as usize * path_words) as u32
                }
                _ => crate::problem::NO_RESIDUAL,
            };
            let record: [u32; OFFSET_WORDS] = [f(o[0]), f(o[1]), residual];
            w.extend(record);
        }
        debug_assert_eq!(w.len(), off_residuals);
        for path in &problem.residual_paths {
            w.extend(path.iter().flat_map(|p| [f(p[0]), f(p[1])]));
        }
        let off_tasks = w.len();
        for t in &problem.tasks {
            let record: [u32; TASK_WORDS] = [
                f(t.weight),
                f(t.floor),
                t.subtasks as u32,
                (t.subtasks >> 32) as u32,
            ];
            w.extend(record);
        }
        let off_legs = w.len();
        let u = |x: usize| x as u32;
        let params = Params {
            t0: problem.t0,
            dt: problem.dt,
            proximity: problem.proximity,
            alpha: problem.alpha,
            epsilon: problem.epsilon,
            n_robots: u(problem.robots.len()),
            n_subtasks: u(problem.subtasks.len()),
            n_targets: u(problem.targets.len()),
            steps: u(problem.steps()),
            n_nodes: u(problem.obstacles.nodes.len()),
            n_edges: u(problem.obstacles.edges.len()),
            samples: problem.samples,
            off_robots: u(off_robots),
            off_subtasks: u(off_subtasks),
            off_groups: u(off_groups),
            off_members: u(off_members),
            off_tracks: u(off_tracks),
            off_max_speed: u(off_max_speed),
            off_edges: u(off_edges),
            off_nodes: u(off_nodes),
            off_dist: u(off_dist),
            off_offsets: u(off_offsets),
            n_tasks: u(problem.tasks.len()),
            sensing_radius: problem.sensing_radius,
            off_tasks: u(off_tasks),
            execution: match problem.execution {
                crate::problem::Execution::Intercept => 0,
                crate::problem::Execution::Rendezvous => 1,
                crate::problem::Execution::Pursuit => 2,
            },
            rollout: u32::from(problem.rollout == crate::problem::RolloutOrder::Earliest),
            off_legs: u(off_legs),
            ..Params::default()
        };
        FlatProblem { words: w, params }
    }
}

fn pack(a: Assignment) -> u32 {
    a.subtask as u32 | (a.group << 6)
}

fn unpack(w: u32) -> Assignment {
    Assignment {
        subtask: (w & 63) as u16,
        group: w >> 6,
    }
}

/// What a chunk dispatches.
#[derive(Debug, Clone, Copy)]
enum Kernel {
    /// `rollout` then `evaluate`.
    Plans,
    /// `probe` (tests of single functions).
    Probe,
}

/// Words per probe query and per probe result.
const PROBE_IN: usize = 6;
const PROBE_OUT: usize = 2;

/// One arrival question for [`WgpuBackend::probe_arrivals`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArrivalQuery {
    /// Robot index.
    pub robot: u32,
    /// Where the robot is.
    pub position: [f32; 2],
    /// When it is free.
    pub free: f32,
    /// Target index.
    pub target: u32,
    /// Sample whose offsets apply (`None`: the predicted path).
    pub sample: Option<u32>,
}

/// One slot of the readback ring.
struct Slot {
    /// Words the plans buffer holds.
    in_words: usize,
    /// Words the results buffer holds.
    out_words: usize,
    /// Words the scratch buffer holds.
    scratch_words: usize,
    params: wgpu::Buffer,
    plans: wgpu::Buffer,
    outs: wgpu::Buffer,
    scratch: wgpu::Buffer,
    staging: wgpu::Buffer,
    queries: Option<(wgpu::QuerySet, wgpu::Buffer)>,
    bind_group: Option<wgpu::BindGroup>,
}

struct Pending {
    slot: usize,
    first_plan: usize,
    plans: usize,
    out_stride: usize,
    submission: wgpu::SubmissionIndex,
    mapped: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>>,
}

/// The kernels' entry points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Entry {
    Rollout,
    RolloutSingle,
    Evaluate,
    EvaluateSingle,
    RankSingle,
    ReduceSingle,
    Probe,
}

impl Entry {
    fn name(self) -> &'static str {
        match self {
            Entry::Rollout => "rollout",
            Entry::RolloutSingle => "rollout_single",
            Entry::Evaluate => "evaluate",
            Entry::EvaluateSingle => "evaluate_single",
            Entry::RankSingle => "rank_single",
            Entry::ReduceSingle => "reduce_single",
            Entry::Probe => "probe",
        }
    }
}

/// A compute pass: its label and its kernels, each with its workgroup counts (x, y).
type Pass = (&'static str, Vec<(Entry, [u32; 2])>);

/// Time of a chunk's two passes, rollout and evaluation, ns.
type PassTimes = [f64; 2];

/// Shapes whose kernels are kept compiled at most; a new shape past it starts the cache
/// afresh (never between the pipelines of one chunk, which all have its shape).
const SHAPE_CACHE: usize = 16;

struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    /// The kernels compiled per shape, and their pipelines per entry point.
    modules: std::collections::HashMap<KernelShape, wgpu::ShaderModule>,
    pipelines: std::collections::HashMap<(KernelShape, Entry), wgpu::ComputePipeline>,
    /// Run the one-invocation-per-workgroup kernels (software adapters).
    single_lane: bool,
    timestamps: bool,
    period_ns: f64,
    options: WgpuOptions,
    limits: wgpu::Limits,
    problem_words: Vec<u32>,
    /// The uniform of the uploaded problem (`problem_words`'s).
    problem_params: Option<Params>,
    problem_buffer: Option<wgpu::Buffer>,
    slots: Vec<Option<Slot>>,
    /// The uniform of the problem the last batch ran (see `Gpu::run`).
    current: Params,
    /// The uniform of the uploaded problem once its first results passed [`spot_check`]
    /// (None since each upload): a changed problem or setting is checked again.
    checked: Option<Params>,
    /// Spot checks in a row that found a dispute (see [`SPOT_CHECK_STRIKES`]).
    strikes: Strikes,
    /// `Params::limit_probe` of every dispatch: [`SOFTWARE_LIMIT_PROBE`] on a software
    /// adapter, 0 (none) on a GPU.
    limit_probe: u32,
    /// Whether the backend has said that a chunk outlasted one wait.
    said_slow: bool,
    /// Waits that ended with the chunk still running, since the last batch's stats.
    slow_waits: u64,
}

/// Timestamps per chunk: the beginning and end of its two passes (rollout, evaluation).
const TIMESTAMPS: u32 = 4;
/// Bytes of those timestamps (8 each).
const TIMESTAMP_BYTES: usize = 8 * TIMESTAMPS as usize;

/// Mesa llvmpipe's limit on the loop iterations of one invocation, all loops together
/// (`LP_MAX_TGSI_LOOP_ITERATIONS`): past it every loop exits at once.
const LLVMPIPE_LOOP_LIMIT: u32 = 65_535;
/// Iterations of the probe loop that tells the kernels, on software adapters, whether that
/// limit was reached (see `cut_short` in the WGSL).
const SOFTWARE_LIMIT_PROBE: u32 = 2;

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl Gpu {
    fn new(
        device: wgpu::Device,
        queue: wgpu::Queue,
        timestamps: bool,
        single_lane: bool,
        software: bool,
        options: WgpuOptions,
    ) -> Gpu {
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("rollouts"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage_entry(1, true),
                storage_entry(2, true),
                storage_entry(3, false),
                storage_entry(4, false),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("rollouts"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let period_ns = queue.get_timestamp_period() as f64;
        let limits = device.limits();
        let ring = options.ring.max(1);
        Gpu {
            device,
            queue,
            layout,
            pipeline_layout,
            modules: Default::default(),
            pipelines: Default::default(),
            single_lane,
            timestamps,
            period_ns,
            options,
            limits,
            problem_words: Vec::new(),
            problem_params: None,
            problem_buffer: None,
            slots: (0..ring).map(|_| None).collect(),
            current: Params::default(),
            checked: None,
            strikes: Strikes::default(),
            limit_probe: if software { SOFTWARE_LIMIT_PROBE } else { 0 },
            said_slow: false,
            slow_waits: 0,
        }
    }

    /// The pipeline of `entry` compiled for `shape` (compiled on first use).
    fn pipeline(&mut self, shape: KernelShape, entry: Entry) -> &wgpu::ComputePipeline {
        if self.modules.len() >= SHAPE_CACHE && !self.modules.contains_key(&shape) {
            self.pipelines.clear();
            self.modules.clear();
        }
        let device = &self.device;
        let arithmetic = self.options.arithmetic;
        let module = self.modules.entry(shape).or_insert_with(|| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("rollouts.wgsl"),
                source: wgpu::ShaderSource::Wgsl(shader_source(&shape, arithmetic).into()),
            })
        });
        let layout = &self.pipeline_layout;
        self.pipelines.entry((shape, entry)).or_insert_with(|| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry.name()),
                layout: Some(layout),
                module,
                entry_point: Some(entry.name()),
                compilation_options: Default::default(),
                cache: None,
            })
        })
    }

    /// The shape the kernels are compiled for to run a problem of uniform `params`. A
    /// software adapter runs every problem with one shape, the largest: it has no registers or
    /// shared memory to save, and compiling a shape takes it about a second.
    fn shape_of(&self, params: &Params) -> KernelShape {
        if self.single_lane {
            KernelShape::LARGEST_SINGLE_LANE
        } else {
            KernelShape::of(params)
        }
    }

    /// Why this device cannot run `problem`'s kernels (its `evaluate` workgroup memory), if so.
    fn too_large(&self, problem: &Problem) -> Option<String> {
        if self.single_lane {
            return None;
        }
        let shape = KernelShape::of_problem(problem);
        let limit = self.limits.max_compute_workgroup_storage_size;
        (shape.workgroup_bytes() > limit).then(|| {
            format!(
                "z = {} needs {} bytes of workgroup memory, the device has {limit}",
                problem.samples,
                shape.workgroup_bytes()
            )
        })
    }

    /// Scratch words per plan: the rollout's arrival cache (one word per robot and target),
    /// which the single-lane kernels' losses, sorted tail and flag (2·z + 1) reuse once the
    /// rollout is done.
    fn scratch_per_plan(&self, robots: usize, targets: usize, samples: usize) -> usize {
        let losses = if self.single_lane { 2 * samples + 1 } else { 0 };
        (robots * targets).max(losses)
    }

    /// [`Gpu::scratch_per_plan`] of a flattened problem.
    fn scratch_of(&self, params: &Params) -> usize {
        let words = |x: u32| x as usize;
        self.scratch_per_plan(
            words(params.n_robots),
            words(params.n_targets),
            words(params.samples),
        )
    }

    /// Plans per dispatch: bounded by the storage binding size (inputs, results and `scratch`
    /// words per plan), the workgroups per dimension (one `evaluate` workgroup per plan) and
    /// the options.
    fn chunk_capacity(&self, in_stride: usize, out_stride: usize, scratch: usize) -> usize {
        let binding = self
            .limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size) as usize;
        let by_binding = binding / (4 * in_stride.max(out_stride).max(scratch));
        let by_dispatch = self.limits.max_compute_workgroups_per_dimension as usize;
        // Keep each slot's buffers moderate (three slots, three buffers each).
        let by_memory = (64usize << 20) / (4 * out_stride.max(scratch));
        by_binding
            .min(by_dispatch)
            .min(by_memory)
            .min(self.options.max_chunk.unwrap_or(usize::MAX))
            .max(1)
    }

    /// [`FlatProblem::new`], reusing the first legs of the uploaded problem when everything
    /// they depend on (the words before them and the uniform) is the same: a search sends
    /// one problem many times, and the legs cost more to compute than the rest to copy.
    fn flatten(&self, problem: &Problem) -> FlatProblem {
        let mut flat = FlatProblem::before_legs(problem);
        let same =
            self.problem_params == Some(flat.params) && self.problem_words.starts_with(&flat.words);
        if same {
            let at = flat.words.len();
            flat.words.extend_from_slice(&self.problem_words[at..]);
        } else {
            flat.add_legs(problem);
        }
        flat
    }

    fn ensure_problem(&mut self, flat: &FlatProblem) -> Result<(), String> {
        let bytes = flat.words.len() as u64 * 4;
        if bytes > self.limits.max_storage_buffer_binding_size {
            return Err(format!(
                "problem needs a {bytes}-byte storage buffer, the device allows {}",
                self.limits.max_storage_buffer_binding_size
            ));
        }
        if self.problem_buffer.is_some() && self.problem_words == flat.words {
            return Ok(());
        }
        let reuse = self
            .problem_buffer
            .as_ref()
            .is_some_and(|b| b.size() >= bytes && b.size() <= bytes * 2);
        if !reuse {
            self.problem_buffer = Some(self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("problem"),
                size: bytes,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
            for slot in self.slots.iter_mut().flatten() {
                slot.bind_group = None;
            }
        }
        let buffer = self.problem_buffer.as_ref().ok_or("no problem buffer")?;
        self.queue
            .write_buffer(buffer, 0, bytemuck::cast_slice(&flat.words));
        self.problem_words.clone_from(&flat.words);
        self.problem_params = Some(flat.params);
        self.checked = None;
        Ok(())
    }

    fn ensure_slot(
        &mut self,
        k: usize,
        plans: usize,
        (in_stride, out_stride): (usize, usize),
        scratch_per_plan: usize,
        cap: usize,
    ) {
        let fits = self.slots[k].as_ref().is_some_and(|s| {
            s.in_words >= plans * in_stride
                && s.out_words >= plans * out_stride
                && s.scratch_words >= plans * scratch_per_plan
        });
        if !fits {
            let capacity = plans.next_power_of_two().min(cap).max(plans);
            let buffer = |label, size: usize, usage| {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: size as u64,
                    usage,
                    mapped_at_creation: false,
                })
            };
            use wgpu::BufferUsages as U;
            let (in_words, out_words) = (capacity * in_stride, capacity * out_stride);
            let scratch_words = (capacity * scratch_per_plan).max(4);
            let queries = self.timestamps.then(|| {
                (
                    self.device.create_query_set(&wgpu::QuerySetDescriptor {
                        label: Some("pass time"),
                        ty: wgpu::QueryType::Timestamp,
                        count: TIMESTAMPS,
                    }),
                    buffer(
                        "timestamps",
                        TIMESTAMP_BYTES,
                        U::QUERY_RESOLVE | U::COPY_SRC | U::COPY_DST,
                    ),
                )
            });
            self.slots[k] = Some(Slot {
                in_words,
                out_words,
                scratch_words,
                scratch: buffer("scratch", scratch_words * 4, U::STORAGE),
                params: buffer(
                    "params",
                    std::mem::size_of::<Params>(),
                    U::UNIFORM | U::COPY_DST,
                ),
                plans: buffer("plans", in_words * 4, U::STORAGE | U::COPY_DST),
                outs: buffer(
                    "outs",
                    out_words * 4,
                    U::STORAGE | U::COPY_SRC | U::COPY_DST,
                ),
                // Results, then the timestamps.
                staging: buffer(
                    "staging",
                    out_words * 4 + TIMESTAMP_BYTES,
                    U::MAP_READ | U::COPY_DST,
                ),
                queries,
                bind_group: None,
            });
        }
        let slot = self.slots[k].as_mut().expect("slot just made");
        if slot.bind_group.is_none() {
            let problem = self
                .problem_buffer
                .as_ref()
                .expect("problem uploaded first");
            slot.bind_group = Some(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("rollouts"),
                layout: &self.layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: slot.params.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: problem.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: slot.plans.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: slot.outs.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 4,
                        resource: slot.scratch.as_entire_binding(),
                    },
                ],
            }));
        }
    }

    /// Encodes and submits one chunk of `count` records (`words`, `in_stride` each) in slot `k`.
    #[allow(clippy::too_many_arguments)]
    fn submit(
        &mut self,
        k: usize,
        flat: &FlatProblem,
        words: &[u32],
        count: usize,
        first_plan: usize,
        (in_stride, out_stride): (usize, usize),
        cap: usize,
        kernel: Kernel,
    ) -> Pending {
        self.ensure_slot(
            k,
            count,
            (in_stride, out_stride),
            self.scratch_of(&flat.params),
            cap,
        );
        let slot = self.slots[k].as_ref().expect("slot ready");
        let params = Params {
            n_plans: count as u32,
            in_stride: in_stride as u32,
            out_stride: out_stride as u32,
            limit_probe: self.limit_probe,
            ..flat.params
        };
        self.queue
            .write_buffer(&slot.params, 0, bytemuck::bytes_of(&params));
        self.queue
            .write_buffer(&slot.plans, 0, bytemuck::cast_slice(words));
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("chunk"),
            });
        // Stale results must never pass for fresh ones.
        encoder.clear_buffer(&slot.outs, 0, Some((count * out_stride * 4) as u64));
        let shape = self.shape_of(&params);
        let n = count as u32;
        let z = flat.params.samples;
        // Each pass: its kernels with their workgroup counts.
        let passes: Vec<Pass> = match kernel {
            Kernel::Plans if self.single_lane => vec![
                ("rollout", vec![(Entry::RolloutSingle, [n, 1])]),
                (
                    "evaluate",
                    vec![
                        (Entry::EvaluateSingle, [z, n]),
                        (Entry::RankSingle, [z, n]),
                        (Entry::ReduceSingle, [n, 1]),
                    ],
                ),
            ],
            Kernel::Plans => vec![
                (
                    "rollout",
                    vec![(Entry::Rollout, [n.div_ceil(WORKGROUP), 1])],
                ),
                (
                    "evaluate",
                    vec![(Entry::Evaluate, [n.div_ceil(shape.plans_per_group()), 1])],
                ),
            ],
            Kernel::Probe => vec![("probe", vec![(Entry::Probe, [n.div_ceil(WORKGROUP), 1])])],
        };
        for (_, kernels) in &passes {
            for (entry, _) in kernels {
                self.pipeline(shape, *entry);
            }
        }
        let slot = self.slots[k].as_ref().expect("slot ready");
        for (i, (label, kernels)) in passes.iter().enumerate() {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(label),
                timestamp_writes: slot.queries.as_ref().map(|(q, _)| {
                    wgpu::ComputePassTimestampWrites {
                        query_set: q,
                        beginning_of_pass_write_index: Some(2 * i as u32),
                        end_of_pass_write_index: Some(2 * i as u32 + 1),
                    }
                }),
            });
            pass.set_bind_group(0, slot.bind_group.as_ref(), &[]);
            for (entry, [x, y]) in kernels {
                pass.set_pipeline(&self.pipelines[&(shape, *entry)]);
                pass.dispatch_workgroups(*x, *y, 1);
            }
        }
        let out_bytes = (count * out_stride * 4) as u64;
        encoder.copy_buffer_to_buffer(&slot.outs, 0, &slot.staging, 0, out_bytes);
        let stamp_at = slot.staging.size() - TIMESTAMP_BYTES as u64;
        if let Some((q, resolve)) = &slot.queries {
            // A pass that did not run leaves its two stamps zero (the probe runs one).
            encoder.clear_buffer(resolve, 0, None);
            let used = 2 * passes.len() as u32;
            encoder.resolve_query_set(q, 0..used, resolve, 0);
            encoder.copy_buffer_to_buffer(
                resolve,
                0,
                &slot.staging,
                stamp_at,
                TIMESTAMP_BYTES as u64,
            );
        }
        let submission = self.queue.submit([encoder.finish()]);
        let mapped = Arc::new(Mutex::new(None));
        {
            let m = mapped.clone();
            slot.staging.map_async(wgpu::MapMode::Read, .., move |r| {
                *m.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            });
        }
        Pending {
            slot: k,
            first_plan,
            plans: count,
            out_stride,
            submission,
            mapped,
        }
    }

    /// Waits for a chunk and hands each of its result records, with its index in the batch,
    /// to `read`; returns the time of its two passes (rollout, evaluation) in ns.
    fn finish(
        &mut self,
        p: Pending,
        read: &mut dyn FnMut(usize, &[u32]),
        failure: &Mutex<Option<String>>,
    ) -> Result<Option<PassTimes>, String> {
        let started = Instant::now();
        loop {
            let waited = self.device.poll(wgpu::PollType::Wait {
                submission_index: Some(p.submission.clone()),
                timeout: Some(self.options.timeout),
            });
            match waited {
                Ok(_) => break,
                // Slow is not wrong: wait on while the device is alive, up to `hung_after`.
                Err(wgpu::PollError::Timeout)
                    if failure_of(failure).is_none()
                        && started.elapsed() < self.options.hung_after =>
                {
                    if !self.said_slow {
                        self.said_slow = true;
                        eprintln!(
                            "note: GPU: a batch is still running after {:.1} s (a busy machine \
                             or a slow adapter); waiting up to {:.0} s before counting the \
                             device as hung",
                            started.elapsed().as_secs_f64(),
                            self.options.hung_after.as_secs_f64()
                        );
                    }
                    self.slow_waits += 1;
                }
                Err(e) => {
                    // A lost device makes the wait fail too: report the cause, not the symptom.
                    return Err(failure_of(failure).unwrap_or_else(|| {
                        format!(
                            "waiting for the device ({:.0} s): {e}",
                            started.elapsed().as_secs_f64()
                        )
                    }));
                }
            }
        }
        if let Some(f) = failure.lock().unwrap_or_else(|e| e.into_inner()).clone() {
            return Err(f);
        }
        let status = p.mapped.lock().unwrap_or_else(|e| e.into_inner()).take();
        match status {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(format!("reading results back: {e}")),
            None => return Err("results were not mapped after the submission finished".into()),
        }
        let slot = self.slots[p.slot].as_ref().ok_or("slot vanished")?;
        let mut gpu_ns = None;
        {
            let view = slot
                .staging
                .get_mapped_range(..)
                .map_err(|e| format!("reading results back: {e}"))?;
            let words: &[u32] = bytemuck::cast_slice(&view);
            for (i, rec) in words.chunks(p.out_stride).take(p.plans).enumerate() {
                read(p.first_plan + i, rec);
            }
            if slot.queries.is_some() {
                let stamps = &words[words.len() - 2 * TIMESTAMPS as usize..];
                let at = |i: usize| stamps[2 * i] as u64 | ((stamps[2 * i + 1] as u64) << 32);
                let pass = |i: usize| at(2 * i + 1).saturating_sub(at(2 * i)) as f64;
                gpu_ns = Some([pass(0) * self.period_ns, pass(1) * self.period_ns]);
            }
        }
        slot.staging.unmap();
        Ok(gpu_ns)
    }

    /// Runs the `probe` kernel on `queries` (6 words each); returns 2 words per query.
    fn probe(
        &mut self,
        problem: &Problem,
        queries: &[u32],
        failure: &Mutex<Option<String>>,
    ) -> Result<Vec<u32>, String> {
        let flat = self.flatten(problem);
        self.ensure_problem(&flat)?;
        let count = queries.len() / PROBE_IN;
        let cap = self.chunk_capacity(PROBE_IN, PROBE_OUT, self.scratch_of(&flat.params));
        let mut out = vec![0u32; count * PROBE_OUT];
        let mut read = |i: usize, rec: &[u32]| {
            out[i * PROBE_OUT..(i + 1) * PROBE_OUT].copy_from_slice(&rec[..PROBE_OUT]);
        };
        for (c, chunk) in queries.chunks(cap * PROBE_IN).enumerate() {
            let n = chunk.len() / PROBE_IN;
            let strides = (PROBE_IN, PROBE_OUT);
            let p = self.submit(0, &flat, chunk, n, c * cap, strides, cap, Kernel::Probe);
            self.finish(p, &mut read, failure)?;
        }
        Ok(out)
    }

    /// Runs a validated batch; returns the outcomes, the kernel time (ns) and the chunk count.
    fn run(
        &mut self,
        problem: &Problem,
        plans: &[PlanRequest],
        failure: &Mutex<Option<String>>,
    ) -> Result<(Vec<PlanOutcome>, Option<PassTimes>, usize), String> {
        if let Some(f) = failure.lock().unwrap_or_else(|e| e.into_inner()).clone() {
            return Err(f);
        }
        let flat = self.flatten(problem);
        self.ensure_problem(&flat)?;
        self.current = flat.params;
        let n = problem.subtasks.len();
        let (in_stride, out_stride) = (IN_HEADER + n, OUT_HEADER + n);
        let cap = self.chunk_capacity(in_stride, out_stride, self.scratch_of(&flat.params));
        let ring = self.slots.len();
        let mut out: Vec<Option<PlanOutcome>> = vec![None; plans.len()];
        let mut pending: VecDeque<Pending> = VecDeque::new();
        let mut gpu_ns: Option<PassTimes> = None;
        let mut add = |t: Option<PassTimes>| {
            if let Some([rollout, evaluate]) = t {
                let sum = gpu_ns.get_or_insert([0.0; 2]);
                sum[0] += rollout;
                sum[1] += evaluate;
            }
        };
        let mut read = |i: usize, rec: &[u32]| {
            out[i] = Some(PlanOutcome {
                cvar: f32::from_bits(rec[0]),
                mean: f32::from_bits(rec[1]),
                nominal: f32::from_bits(rec[2]),
                assignment: rec[OUT_HEADER..].iter().map(|w| unpack(*w)).collect(),
            });
        };
        let mut chunks = 0;
        for (c, chunk) in plans.chunks(cap).enumerate() {
            // The slot about to be reused holds the oldest chunk: read it back first, while the
            // newer chunks keep the device busy.
            if pending.len() >= ring {
                let p = pending.pop_front().expect("non-empty");
                add(self.finish(p, &mut read, failure)?);
            }
            let mut words = vec![0u32; chunk.len() * in_stride];
            for (p, rec) in chunk.iter().zip(words.chunks_mut(in_stride)) {
                rec[0] = p.seed;
                rec[1] = p.assigned.len() as u32;
                for (w, a) in rec[IN_HEADER..].iter_mut().zip(&p.assigned) {
                    *w = pack(*a);
                }
            }
            let strides = (in_stride, out_stride);
            let k = c % ring;
            let p = self.submit(
                k,
                &flat,
                &words,
                chunk.len(),
                c * cap,
                strides,
                cap,
                Kernel::Plans,
            );
            pending.push_back(p);
            chunks += 1;
        }
        while let Some(p) = pending.pop_front() {
            add(self.finish(p, &mut read, failure)?);
        }
        let outcomes = out
            .into_iter()
            .collect::<Option<Vec<_>>>()
            .ok_or("a chunk returned no results")?;
        Ok((outcomes, gpu_ns, chunks))
    }
}

/// Which backend to build, from `--backend` (`cpu`, `gpu`, `auto`); the environment variable
/// `UMBRELLA_BACKEND`, when set, overrides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendChoice {
    /// The CPU reference backend.
    Cpu,
    /// The GPU backend; falls back to the CPU with a message when no adapter exists.
    Gpu,
    /// The GPU backend when a hardware adapter exists, else the CPU (quietly).
    Auto,
}

/// A backend name that is not `cpu`, `gpu` or `auto`; `source` says where it was given.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{origin}unknown backend `{name}` (expected cpu, gpu or auto)")]
pub struct UnknownBackend {
    /// The name given.
    pub name: String,
    /// Where it came from (`"UMBRELLA_BACKEND: "`), or empty for the flag.
    pub origin: String,
}

impl std::str::FromStr for BackendChoice {
    type Err = UnknownBackend;
    fn from_str(s: &str) -> Result<Self, UnknownBackend> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "auto" => Ok(BackendChoice::Auto),
            other => Err(UnknownBackend {
                name: other.to_string(),
                origin: String::new(),
            }),
        }
    }
}

/// A backend chosen by [`select_backend`], with what the user should be told.
pub struct Selected {
    /// The backend.
    pub backend: Box<dyn Backend>,
    /// A line for stderr (fallback, override), if any.
    pub note: Option<String>,
    /// The GPU backend, when that is what was built (for statistics).
    pub gpu: Option<Arc<WgpuBackend>>,
}

/// Builds the backend for `requested` (the `--backend` value), honouring `UMBRELLA_BACKEND`.
/// An unknown value (flag or variable) is an error; a missing GPU is not (CPU, with a note).
pub fn select_backend(requested: &str) -> Result<Selected, UnknownBackend> {
    let env = std::env::var("UMBRELLA_BACKEND")
        .ok()
        .filter(|s| !s.trim().is_empty());
    let (choice, overridden) = match &env {
        Some(v) => (
            v.parse::<BackendChoice>().map_err(|e| UnknownBackend {
                origin: "UMBRELLA_BACKEND: ".into(),
                ..e
            })?,
            true,
        ),
        None => (requested.parse::<BackendChoice>()?, false),
    };
    let mut note = overridden.then(|| {
        format!(
            "note: UMBRELLA_BACKEND={} overrides --backend {requested}",
            env.as_deref().unwrap_or_default()
        )
    });
    let mut push = |line: String| {
        note = Some(match note.take() {
            Some(n) => format!("{n}\n{line}"),
            None => line,
        })
    };
    let cpu = |note| Selected {
        backend: Box::new(CpuBackend),
        note,
        gpu: None,
    };
    match choice {
        BackendChoice::Cpu => Ok(cpu(note)),
        BackendChoice::Gpu | BackendChoice::Auto => match WgpuBackend::new() {
            Ok(g)
                if choice == BackendChoice::Auto
                    && g.adapter_info().device_type == wgpu::DeviceType::Cpu =>
            {
                push(format!(
                    "note: only a software adapter ({}) is present; `auto` uses the CPU backend",
                    g.adapter_name()
                ));
                Ok(cpu(note))
            }
            Ok(g) => {
                let g = Arc::new(g);
                push(format!("note: rollouts on the GPU: {}", g.adapter_name()));
                Ok(Selected {
                    backend: Box::new(g.clone()),
                    note,
                    gpu: Some(g),
                })
            }
            Err(e) => {
                if choice == BackendChoice::Gpu {
                    push(format!("warning: {e}; falling back to the CPU backend"));
                }
                Ok(cpu(note))
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn module() -> naga::Module {
        module_of(&KernelShape::new(6, 12, 9, 50, 0.1))
    }

    fn module_of(shape: &KernelShape) -> naga::Module {
        let source = shader_source(shape, Arithmetic::Exact);
        naga::front::wgsl::parse_str(&source).unwrap_or_else(|e| {
            panic!(
                "rollouts.wgsl does not parse:\n{}",
                e.emit_to_string(&source)
            )
        })
    }

    fn validate(module: &naga::Module) {
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(module)
        .unwrap_or_else(|e| {
            panic!(
                "rollouts.wgsl is invalid:\n{}",
                e.emit_to_string(SHADER_SOURCE)
            )
        });
    }

    #[test]
    fn the_shader_validates_with_naga_at_every_size() {
        // The smallest and largest shapes, and lanes shared by several plans.
        for shape in [
            KernelShape::new(1, 1, 0, 1, 0.05),
            KernelShape::new(4, 8, 0, 16, 0.1),
            KernelShape::new(256, 64, 64, 4096, 0.1),
        ] {
            validate(&module_of(&shape));
        }
        // The lossy build (division and sqrt through `lossy`) is valid too.
        let source = shader_source(&KernelShape::new(6, 12, 9, 50, 0.1), Arithmetic::Lossy);
        validate(&naga::front::wgsl::parse_str(&source).expect("the lossy build parses"));
        let module = module();
        validate(&module);
        let entries: Vec<(&str, [u32; 3])> = module
            .entry_points
            .iter()
            .map(|e| (e.name.as_str(), e.workgroup_size))
            .collect();
        assert_eq!(
            entries,
            vec![
                ("rollout", [WORKGROUP, 1, 1]),
                ("rollout_single", [1, 1, 1]),
                ("evaluate", [WORKGROUP, 1, 1]),
                ("evaluate_single", [1, 1, 1]),
                ("rank_single", [1, 1, 1]),
                ("reduce_single", [1, 1, 1]),
                ("probe", [WORKGROUP, 1, 1]),
            ]
        );
    }

    #[test]
    fn the_uniform_layout_matches_the_host() {
        let module = module();
        let params = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Params"))
            .expect("struct Params");
        match &params.1.inner {
            naga::TypeInner::Struct { members, span } => {
                let names: Vec<&str> = members.iter().filter_map(|m| m.name.as_deref()).collect();
                let host: Vec<&str> = Params::FIELDS.iter().map(|(n, _)| *n).collect();
                assert_eq!(names, host, "the kernels' Params is the host's");
                assert_eq!(*span as usize, std::mem::size_of::<Params>());
                let offsets: Vec<u32> = members.iter().map(|m| m.offset).collect();
                let packed: Vec<u32> = (0..host.len() as u32).map(|k| 4 * k).collect();
                assert_eq!(offsets, packed, "one word per field, in order");
            }
            other => panic!("Params is {other:?}"),
        }
    }

    #[test]
    fn only_disputes_in_a_row_make_a_device_wrong() {
        let mut s = Strikes::default();
        assert_eq!(s.record(0), Verdict::Checked);
        assert_eq!(s.record(2), Verdict::Disputed);
        assert_eq!(s.record(1), Verdict::Disputed);
        // A clean check in between starts the count again.
        assert_eq!(s.record(0), Verdict::Checked);
        for _ in 1..SPOT_CHECK_STRIKES {
            assert_eq!(s.record(1), Verdict::Disputed);
        }
        assert_eq!(s.record(1), Verdict::Wrong);
    }

    #[test]
    fn packed_assignments_round_trip() {
        for (subtask, group) in [(0u16, 0u32), (63, 1), (5, (1 << 26) - 1)] {
            let a = Assignment { subtask, group };
            assert_eq!(unpack(pack(a)), a);
        }
    }

    #[test]
    fn flat_problems_lay_out_every_segment_in_order() {
        use crate::{ObstacleMap, RobotState, SubtaskSpec, TargetTrack};
        let p = Problem {
            t0: 1.0,
            dt: 0.5,
            proximity: 2.0,
            robots: vec![RobotState {
                speed: 3.0,
                ground: true,
                position: [4.0, 5.0],
                free_at: 6.0,
            }],
            subtasks: vec![SubtaskSpec {
                target: 0,
                duration: 7.0,
                weight: 1.0,
                earliest_start: 0.0,
                predecessors: 0,
                exclusive: 1 << 40,
                group_start: 0,
                group_count: 1,
            }],
            groups: vec![vec![0, 33]],
            targets: vec![TargetTrack {
                path: vec![[8.0, 9.0]; 3],
                radius: vec![0.25; 3],
                max_speed: 1.5,
            }],
            obstacles: ObstacleMap::default(),
            sample_offsets: vec![[0.1, 0.2], [0.0, 0.0]],
            samples: 2,
            alpha: 0.05,
            epsilon: 0.1,
            execution: crate::problem::Execution::Rendezvous,
            plan_tracks: None,
            sensing_radius: 0.0,
            rollout: crate::problem::RolloutOrder::Uniform,
            residual_paths: vec![vec![[0.0, 0.0], [1.0, 2.0], [3.0, 4.0]]],
            sample_residuals: vec![crate::NO_RESIDUAL, 0],
            tasks: Vec::new(),
        };
        let f = FlatProblem::new(&p);
        let at = |offset: u32| offset as usize;
        let q = f.params;
        assert_eq!(q.t0, 1.0);
        assert_eq!(q.steps, 3, "steps");
        assert_eq!(f32::from_bits(f.words[at(q.off_robots) + 2]), 3.0, "speed");
        assert_eq!(f.words[at(q.off_robots) + 4], 1, "ground");
        assert_eq!(
            f.words[at(q.off_subtasks) + 7],
            1 << 8,
            "exclusive high word"
        );
        assert_eq!(
            f.words[at(q.off_groups)..at(q.off_groups) + 3],
            [0, 2, 1],
            "group record: first member, count, end of its run"
        );
        assert_eq!(
            f.words[at(q.off_members)..at(q.off_members) + 2],
            [0, 33],
            "group members"
        );
        assert_eq!(
            f32::from_bits(f.words[at(q.off_tracks) + 3 * 2 + 2]),
            0.25,
            "radius at step 2"
        );
        assert_eq!(
            f32::from_bits(f.words[at(q.off_max_speed)]),
            1.5,
            "max speed"
        );
        assert_eq!(
            f32::from_bits(f.words[at(q.off_offsets) + 1]),
            0.2,
            "sample offset y"
        );
        let samples = at(q.off_offsets);
        assert_eq!(f.words[samples + 2], crate::NO_RESIDUAL, "no residual path");
        let path = f.words[samples + OFFSET_WORDS + 2] as usize;
        assert_eq!(
            path,
            samples + 2 * OFFSET_WORDS,
            "the paths follow the samples"
        );
        assert_eq!(
            f32::from_bits(f.words[path + 2 * 2 + 1]),
            4.0,
            "residual y at step 2"
        );
        // Under rendezvous execution the first legs follow (one robot, one target).
        assert_eq!(at(q.off_legs), path + 3 * 2, "the legs follow the tasks");
        let (free, leg) = crate::sim::first_legs(&p)[0];
        let record = [
            leg.q[0].to_bits(),
            leg.q[1].to_bits(),
            leg.reached.to_bits(),
            u32::from(leg.senses),
            free.to_bits(),
        ];
        assert_eq!(free, 6.0, "the robot's free time at the planning time");
        assert_eq!(f.words[at(q.off_legs)..], record, "first leg");
        // Under intercept execution there are none.
        let intercept = FlatProblem::new(&Problem {
            execution: crate::problem::Execution::Intercept,
            ..p.clone()
        });
        assert_eq!(intercept.words.len(), at(intercept.params.off_legs));
    }
}
