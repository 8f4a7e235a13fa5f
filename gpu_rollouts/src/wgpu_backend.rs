//! The wgpu backend: [`sim`](crate::sim) as compute shaders (`shaders/rollouts.wgsl`).
//!
//! * **Kernels.** `rollout` completes each plan (one invocation per plan); `evaluate` simulates
//!   the completed plan against the z samples (one workgroup per plan, lanes over samples) and
//!   reduces the CVaR and the mean in workgroup memory. Both run in one compute pass.
//! * **Layout.** The problem is one storage buffer of 32-bit words (see [`FlatProblem`]),
//!   uploaded once and reused while the problem stays the same; plans and results are per
//!   chunk. The chunk size comes from the device's limits (storage binding size, workgroups per
//!   dimension), so an oversize batch is split into several dispatches.
//! * **Readback.** Chunks go round a ring of slots, each with its own input, output and staging
//!   buffers: chunk k+1 is encoded and submitted before chunk k is read back, so the CPU never
//!   waits on an idle GPU.
//! * **Timing.** With `TIMESTAMP_QUERY`, each pass is bracketed by timestamps; [`GpuStats`]
//!   adds up the kernel time.
//! * **Failure.** When the device is lost or reports an error, the backend says so once on
//!   stderr, gives the device up and completes the batch (and every later one) on the
//!   [`CpuBackend`]: results are the same, so the search loses nothing.

use std::collections::VecDeque;
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Wake, Waker};
use std::time::{Duration, Instant};

use crate::problem::{Assignment, PlanRequest, Problem, ProblemError};
use crate::sim::PlanOutcome;
use crate::{Backend, BackendError, CpuBackend};

/// The WGSL source of the kernels.
pub const SHADER_SOURCE: &str = include_str!("../../shaders/rollouts.wgsl");

/// Most samples z the `evaluate` kernel holds in workgroup memory (`MAX_SAMPLES` in the WGSL).
pub const MAX_GPU_SAMPLES: u32 = 1024;
/// A packed assignment is `subtask | group << 6`, so groups must fit in 26 bits.
pub const MAX_GPU_GROUPS: usize = 1 << 26;
/// Lanes per `evaluate` workgroup and invocations per `rollout` workgroup.
const WORKGROUP: u32 = 64;
/// Words of the `Params` uniform (the last four: `zero` and padding to 16 bytes).
const PARAM_WORDS: usize = 28;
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
    /// How long one chunk may take before the device counts as hung.
    pub timeout: Duration,
    /// Which kernel set to run.
    pub kernels: Kernels,
    /// Check the kernels against the CPU reference at start-up (a few small random batches)
    /// and fall back (wide → single-lane → CPU) on a mismatch. See [`WgpuBackend::self_check`].
    pub self_check: bool,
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
            kernels: Kernels::Auto,
            self_check: true,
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
    /// Kernel time measured by timestamp queries, ms (`None` without `TIMESTAMP_QUERY`).
    pub gpu_ms: Option<f64>,
    /// Wall time of the device batches (upload, dispatch, readback), ms.
    pub wall_ms: f64,
    /// Plans that ran on the CPU instead (unsupported problem or device failure).
    pub cpu_plans: u64,
}

/// The compute-shader backend (wgpu 30).
pub struct WgpuBackend {
    adapter: String,
    adapter_info: wgpu::AdapterInfo,
    gpu: Mutex<Option<Gpu>>,
    failure: Arc<Mutex<Option<String>>>,
    stats: Mutex<GpuStats>,
    warned: Mutex<bool>,
    self_check: String,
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
        let mut gpu = Gpu::new(device, queue, timestamps, single, options);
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
            warned: Mutex::new(false),
            self_check,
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

    /// What the start-up self-check found: which kernels passed, or why they were replaced.
    pub fn self_check(&self) -> &str {
        &self.self_check
    }

    /// The adapter's name and graphics API, e.g. `llvmpipe (LLVM 19.1.7, 256 bits) (Vulkan)`.
    pub fn adapter_name(&self) -> &str {
        &self.adapter
    }

    /// wgpu's description of the adapter.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.adapter_info
    }

    /// Whether kernel time is measured (the adapter has `TIMESTAMP_QUERY`).
    pub fn has_timestamps(&self) -> bool {
        self.lock_gpu().as_ref().is_some_and(|g| g.timestamps)
    }

    /// Plans per dispatch for a problem with `subtasks` subtasks and `samples` samples, from
    /// the device's limits.
    pub fn chunk_capacity(&self, subtasks: usize, samples: usize) -> Option<usize> {
        self.lock_gpu()
            .as_ref()
            .map(|g| g.chunk_capacity(IN_HEADER + subtasks, OUT_HEADER + subtasks, samples))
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

    fn warn_once(&self, message: &str) {
        let mut warned = self.warned.lock().unwrap_or_else(|e| e.into_inner());
        if !*warned {
            eprintln!("warning: {message}");
            *warned = true;
        }
    }
}

/// Problems in the start-up self-check (odd seeds use a cluttered obstacle map).
const SELF_CHECK_PROBLEMS: u32 = 4;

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
    for seed in 0..SELF_CHECK_PROBLEMS {
        let mut problem = crate::testgen::random_problem(0x5e1f_0000 + seed, 16);
        if seed % 2 == 1 {
            problem.obstacles = crate::testgen::cluttered_map(seed);
        }
        let plans = crate::testgen::random_plans(&problem, seed, 16);
        let want = CpuBackend
            .run(&problem, &plans)
            .map_err(|e| e.to_string())?;
        let (got, _, _) = gpu.run(&problem, &plans, failure)?;
        if let Some(d) = crate::testgen::first_difference(&want, &got, 1e-4) {
            return Err(format!("problem {seed}: {d}"));
        }
        plans_checked += plans.len();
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
            self.warn_once(&format!("{why}; these batches run on the CPU backend"));
            self.note_cpu(plans.len());
            return CpuBackend.run(problem, plans);
        }
        if plans.is_empty() {
            return Ok(Vec::new());
        }
        let mut guard = self.lock_gpu();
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
                    if let Some(ns) = gpu_ns {
                        *s.gpu_ms.get_or_insert(0.0) += ns * 1e-6;
                    }
                }
                Some(r)
            }
            None => None,
        };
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
                self.warn_once(&format!(
                    "GPU `{}` failed ({message}); continuing on the CPU backend (same results)",
                    self.adapter
                ));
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

/// The problem as the kernels read it: one array of 32-bit words plus the uniform header.
///
/// Segments (offsets in words are in the header): robots `x, y, speed, free_at, ground` ·
/// subtasks `target, duration, weight, earliest_start, pred.lo, pred.hi, excl.lo, excl.hi,
/// group_start, group_count` · groups `lo, hi` · tracks `x, y, radius` per target and step ·
/// `max_speed` per target · edges `x0, y0, x1, y1` · nodes `x, y` · node distances (row-major)
/// · sample offsets `x, y` per sample and target.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatProblem {
    /// The words of the problem buffer.
    pub words: Vec<u32>,
    /// The `Params` uniform without the per-chunk fields (`n_plans`, strides).
    pub params: [u32; PARAM_WORDS],
}

impl FlatProblem {
    /// Flattens `problem` (which must be valid).
    pub fn new(problem: &Problem) -> FlatProblem {
        let mut w: Vec<u32> = Vec::new();
        let f = |x: f32| x.to_bits();
        let off_robots = w.len();
        for r in &problem.robots {
            w.extend([
                f(r.position[0]),
                f(r.position[1]),
                f(r.speed),
                f(r.free_at),
                r.ground as u32,
            ]);
        }
        let off_subtasks = w.len();
        for s in &problem.subtasks {
            w.extend([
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
            ]);
        }
        let off_groups = w.len();
        for g in &problem.groups {
            w.extend([*g as u32, (*g >> 32) as u32]);
        }
        let off_tracks = w.len();
        for t in &problem.targets {
            for (p, r) in t.path.iter().zip(&t.radius) {
                w.extend([f(p[0]), f(p[1]), f(*r)]);
            }
        }
        let off_max_speed = w.len();
        w.extend(problem.targets.iter().map(|t| f(t.max_speed)));
        let off_edges = w.len();
        for e in &problem.obstacles.edges {
            w.extend(e.iter().map(|x| f(*x)));
        }
        let off_nodes = w.len();
        for n in &problem.obstacles.nodes {
            w.extend([f(n[0]), f(n[1])]);
        }
        let off_dist = w.len();
        w.extend(problem.obstacles.dist.iter().map(|x| f(*x)));
        let off_offsets = w.len();
        for o in &problem.sample_offsets {
            w.extend([f(o[0]), f(o[1])]);
        }
        // A binding may not be empty.
        w.resize(w.len().max(4), 0);
        let u = |x: usize| x as u32;
        let params = [
            f(problem.t0),
            f(problem.dt),
            f(problem.proximity),
            f(problem.alpha),
            f(problem.epsilon),
            u(problem.robots.len()),
            u(problem.subtasks.len()),
            u(problem.targets.len()),
            u(problem.steps()),
            u(problem.obstacles.nodes.len()),
            u(problem.obstacles.edges.len()),
            problem.samples,
            u(off_robots),
            u(off_subtasks),
            u(off_groups),
            u(off_tracks),
            u(off_max_speed),
            u(off_edges),
            u(off_nodes),
            u(off_dist),
            u(off_offsets),
            0, // n_plans
            0, // in_stride
            0, // out_stride
            0, // zero
            u32::from(problem.execution == crate::problem::Execution::Rendezvous),
            0,
            0,
        ];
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

struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    layout: wgpu::BindGroupLayout,
    rollout: wgpu::ComputePipeline,
    rollout_single: wgpu::ComputePipeline,
    evaluate_single: wgpu::ComputePipeline,
    reduce_single: wgpu::ComputePipeline,
    /// Run the one-invocation-per-workgroup kernels (software adapters).
    single_lane: bool,
    evaluate: wgpu::ComputePipeline,
    probe: wgpu::ComputePipeline,
    timestamps: bool,
    period_ns: f64,
    options: WgpuOptions,
    limits: wgpu::Limits,
    problem_words: Vec<u32>,
    problem_buffer: Option<wgpu::Buffer>,
    slots: Vec<Option<Slot>>,
}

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
        options: WgpuOptions,
    ) -> Gpu {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("rollouts.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER_SOURCE.into()),
        });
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
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let rollout = pipeline("rollout");
        let rollout_single = pipeline("rollout_single");
        let evaluate_single = pipeline("evaluate_single");
        let reduce_single = pipeline("reduce_single");
        let evaluate = pipeline("evaluate");
        let probe = pipeline("probe");
        let period_ns = queue.get_timestamp_period() as f64;
        let limits = device.limits();
        let ring = options.ring.max(1);
        Gpu {
            device,
            queue,
            layout,
            rollout,
            rollout_single,
            evaluate_single,
            reduce_single,
            single_lane,
            evaluate,
            probe,
            timestamps,
            period_ns,
            options,
            limits,
            problem_words: Vec::new(),
            problem_buffer: None,
            slots: (0..ring).map(|_| None).collect(),
        }
    }

    /// Plans per dispatch: bounded by the storage binding size (inputs, results and, for the
    /// single-lane kernels, 2·z scratch words per plan), the workgroups per dimension (one
    /// `evaluate` workgroup per plan) and the options.
    fn chunk_capacity(&self, in_stride: usize, out_stride: usize, samples: usize) -> usize {
        let binding = self
            .limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size) as usize;
        let scratch = if self.single_lane { 2 * samples } else { 0 };
        let by_binding = binding / (4 * in_stride.max(out_stride).max(scratch));
        let by_dispatch = self.limits.max_compute_workgroups_per_dimension as usize;
        // Keep each slot's buffers moderate (three slots, three buffers each).
        let by_memory = (64usize << 20) / (4 * out_stride);
        by_binding
            .min(by_dispatch)
            .min(by_memory)
            .min(self.options.max_chunk.unwrap_or(usize::MAX))
            .max(1)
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
        Ok(())
    }

    fn ensure_slot(
        &mut self,
        k: usize,
        plans: usize,
        (in_stride, out_stride): (usize, usize),
        samples: usize,
        cap: usize,
    ) {
        let scratch_per_plan = if self.single_lane { 2 * samples } else { 0 };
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
                        count: 2,
                    }),
                    buffer("timestamps", 16, U::QUERY_RESOLVE | U::COPY_SRC),
                )
            });
            self.slots[k] = Some(Slot {
                in_words,
                out_words,
                scratch_words,
                scratch: buffer("scratch", scratch_words * 4, U::STORAGE),
                params: buffer("params", PARAM_WORDS * 4, U::UNIFORM | U::COPY_DST),
                plans: buffer("plans", in_words * 4, U::STORAGE | U::COPY_DST),
                outs: buffer(
                    "outs",
                    out_words * 4,
                    U::STORAGE | U::COPY_SRC | U::COPY_DST,
                ),
                // Results, then 16 bytes of timestamps.
                staging: buffer("staging", out_words * 4 + 16, U::MAP_READ | U::COPY_DST),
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
            flat.params[11] as usize,
            cap,
        );
        let slot = self.slots[k].as_ref().expect("slot ready");
        let mut params = flat.params;
        params[21] = count as u32;
        params[22] = in_stride as u32;
        params[23] = out_stride as u32;
        self.queue
            .write_buffer(&slot.params, 0, bytemuck::cast_slice(&params));
        self.queue
            .write_buffer(&slot.plans, 0, bytemuck::cast_slice(words));
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("chunk"),
            });
        // Stale results must never pass for fresh ones.
        encoder.clear_buffer(&slot.outs, 0, Some((count * out_stride * 4) as u64));
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("rollout + evaluate"),
                timestamp_writes: slot.queries.as_ref().map(|(q, _)| {
                    wgpu::ComputePassTimestampWrites {
                        query_set: q,
                        beginning_of_pass_write_index: Some(0),
                        end_of_pass_write_index: Some(1),
                    }
                }),
            });
            pass.set_bind_group(0, slot.bind_group.as_ref(), &[]);
            match kernel {
                Kernel::Plans => {
                    if self.single_lane {
                        pass.set_pipeline(&self.rollout_single);
                        pass.dispatch_workgroups(count as u32, 1, 1);
                        pass.set_pipeline(&self.evaluate_single);
                        pass.dispatch_workgroups(flat.params[11], count as u32, 1);
                        pass.set_pipeline(&self.reduce_single);
                        pass.dispatch_workgroups(count as u32, 1, 1);
                    } else {
                        pass.set_pipeline(&self.rollout);
                        pass.dispatch_workgroups((count as u32).div_ceil(WORKGROUP), 1, 1);
                        pass.set_pipeline(&self.evaluate);
                        pass.dispatch_workgroups(count as u32, 1, 1);
                    }
                }
                Kernel::Probe => {
                    pass.set_pipeline(&self.probe);
                    pass.dispatch_workgroups((count as u32).div_ceil(WORKGROUP), 1, 1);
                }
            }
        }
        let out_bytes = (count * out_stride * 4) as u64;
        encoder.copy_buffer_to_buffer(&slot.outs, 0, &slot.staging, 0, out_bytes);
        let stamp_at = slot.staging.size() - 16;
        if let Some((q, resolve)) = &slot.queries {
            encoder.resolve_query_set(q, 0..2, resolve, 0);
            encoder.copy_buffer_to_buffer(resolve, 0, &slot.staging, stamp_at, 16);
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
    /// to `read`; returns the chunk's kernel time in ns.
    fn finish(
        &mut self,
        p: Pending,
        read: &mut dyn FnMut(usize, &[u32]),
        failure: &Mutex<Option<String>>,
    ) -> Result<Option<f64>, String> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(p.submission),
                timeout: Some(self.options.timeout),
            })
            .map_err(|e| {
                // A lost device makes the wait fail too: report the cause, not the symptom.
                failure
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .clone()
                    .unwrap_or_else(|| format!("waiting for the device: {e}"))
            })?;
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
                let n = words.len();
                let begin = words[n - 4] as u64 | ((words[n - 3] as u64) << 32);
                let end = words[n - 2] as u64 | ((words[n - 1] as u64) << 32);
                gpu_ns = Some(end.saturating_sub(begin) as f64 * self.period_ns);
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
        let flat = FlatProblem::new(problem);
        self.ensure_problem(&flat)?;
        let count = queries.len() / PROBE_IN;
        let cap = self.chunk_capacity(PROBE_IN, PROBE_OUT, problem.samples as usize);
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
    ) -> Result<(Vec<PlanOutcome>, Option<f64>, usize), String> {
        if let Some(f) = failure.lock().unwrap_or_else(|e| e.into_inner()).clone() {
            return Err(f);
        }
        let flat = FlatProblem::new(problem);
        self.ensure_problem(&flat)?;
        let n = problem.subtasks.len();
        let (in_stride, out_stride) = (IN_HEADER + n, OUT_HEADER + n);
        let cap = self.chunk_capacity(in_stride, out_stride, problem.samples as usize);
        let ring = self.slots.len();
        let mut out: Vec<Option<PlanOutcome>> = vec![None; plans.len()];
        let mut pending: VecDeque<Pending> = VecDeque::new();
        let mut gpu_ns: Option<f64> = None;
        let mut add = |t: Option<f64>| {
            if let Some(t) = t {
                *gpu_ns.get_or_insert(0.0) += t;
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

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "auto" => Ok(BackendChoice::Auto),
            other => Err(format!(
                "unknown backend `{other}` (expected cpu, gpu or auto)"
            )),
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
pub fn select_backend(requested: &str) -> Result<Selected, String> {
    let env = std::env::var("UMBRELLA_BACKEND")
        .ok()
        .filter(|s| !s.trim().is_empty());
    let (choice, overridden) = match &env {
        Some(v) => (
            v.parse::<BackendChoice>()
                .map_err(|e| format!("UMBRELLA_BACKEND: {e}"))?,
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
        naga::front::wgsl::parse_str(SHADER_SOURCE).unwrap_or_else(|e| {
            panic!(
                "rollouts.wgsl does not parse:\n{}",
                e.emit_to_string(SHADER_SOURCE)
            )
        })
    }

    #[test]
    fn the_shader_validates_with_naga() {
        let module = module();
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| {
            panic!(
                "rollouts.wgsl is invalid:\n{}",
                e.emit_to_string(SHADER_SOURCE)
            )
        });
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
                assert_eq!(members.len(), PARAM_WORDS);
                assert_eq!(*span as usize, PARAM_WORDS * 4);
                let names: Vec<&str> = members.iter().filter_map(|m| m.name.as_deref()).collect();
                assert_eq!(
                    names[21..25],
                    ["n_plans", "in_stride", "out_stride", "zero"]
                );
                assert_eq!(names[12], "off_robots");
            }
            other => panic!("Params is {other:?}"),
        }
        // The kernel's sample bound is the host's.
        assert!(SHADER_SOURCE.contains(&format!("const MAX_SAMPLES: u32 = {MAX_GPU_SAMPLES}u;")));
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
            groups: vec![1 | (1 << 33)],
            targets: vec![TargetTrack {
                path: vec![[8.0, 9.0]; 3],
                radius: vec![0.25; 3],
                max_speed: 1.5,
            }],
            obstacles: ObstacleMap::default(),
            sample_offsets: vec![[0.1, 0.2]],
            samples: 1,
            alpha: 0.05,
            epsilon: 0.1,
            execution: crate::problem::Execution::Rendezvous,
            plan_tracks: None,
        };
        let f = FlatProblem::new(&p);
        let at = |k: usize| f.params[k] as usize;
        assert_eq!(f32::from_bits(f.params[0]), 1.0);
        assert_eq!(f.params[8], 3, "steps");
        assert_eq!(f32::from_bits(f.words[at(12) + 2]), 3.0, "speed");
        assert_eq!(f.words[at(12) + 4], 1, "ground");
        assert_eq!(f.words[at(13) + 7], 1 << 8, "exclusive high word");
        assert_eq!(f.words[at(14)..at(14) + 2], [1, 2], "group mask words");
        assert_eq!(
            f32::from_bits(f.words[at(15) + 3 * 2 + 2]),
            0.25,
            "radius at step 2"
        );
        assert_eq!(f32::from_bits(f.words[at(16)]), 1.5, "max speed");
        assert_eq!(f32::from_bits(f.words[at(20) + 1]), 0.2, "sample offset y");
        assert_eq!(f.words.len(), at(20) + 2);
    }
}
