//! The wgpu backend: [`sim`](crate::sim) as compute shaders (`shaders/rollouts.wgsl`).
//!
//! Its parts, by job: `adapter` picks the adapter and the backend (`cpu`, `gpu`, `auto`),
//! `check` holds the start-up self-check and the spot checks against the CPU reference,
//! `flat` lays a problem out in words ([`FlatProblem`]), and `device` makes the device calls
//! (pipelines, the ring of slots, submission and readback). This file is the backend itself.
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
//!   uploaded once and resident while the problem stays the same, which a call knows by the
//!   problem's fingerprint ([`Problem::fingerprint`], one pass, no flattening); a problem
//!   known that way is not validated again either. Plans and results are per chunk. The chunk size comes from the device's limits (storage binding size, workgroups per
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

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::layout::{Arithmetic, KernelShape};
use crate::problem::{PlanRequest, Problem, ProblemError};
use crate::sim::PlanOutcome;
use crate::{Backend, BackendError, CpuBackend};

mod adapter;
mod check;
mod device;
mod flat;

pub use adapter::{BackendChoice, GpuInitError, Selected, UnknownBackend, select_backend};
pub use device::ArrivalQuery;
pub use flat::FlatProblem;

use check::{CheckError, SPOT_CHECK_STRIKES, Verdict};
use device::{Gpu, LLVMPIPE_LOOP_LIMIT, PROBE_IN, PROBE_OUT};

/// The WGSL source of the kernels.
pub const SHADER_SOURCE: &str = include_str!("../../../shaders/rollouts.wgsl");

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
/// Plans per call a search on a hardware GPU makes ([`Backend::preferred_leaf_batch`]): at
/// z = 50, 2 · 10⁵ plan-samples.
pub const HARDWARE_BATCH: usize = 4096;
/// Plans per call a search on a software adapter (lavapipe) makes.
pub const SOFTWARE_BATCH: usize = 64;
/// Lanes per `evaluate` workgroup and invocations per `rollout` workgroup.
pub(crate) const WORKGROUP: u32 = KernelShape::WORKGROUP;
/// Words per plan record before its assignments: seed, prefix length.
pub(crate) const IN_HEADER: usize = 2;
/// Words per result record before its assignment: cvar, mean, nominal.
pub(crate) const OUT_HEADER: usize = 3;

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
    /// On software adapters, stop each invocation of the resumable evaluation after this many
    /// of its limit checks, as if the loop limit had been reached there (a test of the
    /// resumption: every plan must still come out as on the CPU). `None`: only the real limit.
    pub checks_per_invocation: Option<u32>,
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
            checks_per_invocation: None,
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
    /// Of [`GpuStats::wall_ms`], the time the host waited for the device to finish a chunk, ms.
    pub wait_ms: f64,
    /// Time the device calls took on the host, ms: from entering [`Backend::run`] to its
    /// return (validation, flattening and upload when the problem is new, packing, encoding,
    /// readback, checks), less the waits for the device ([`GpuStats::wait_ms`]) and for
    /// another call to leave it.
    pub host_ms: f64,
    /// The most calls that were inside [`Backend::run`] at once (a call waits for the one
    /// before it to leave the device).
    pub max_in_flight: u64,
    /// Plans that ran on the CPU instead (unsupported problem, device failure, or a batch
    /// past a software adapter's loop limit).
    pub cpu_plans: u64,
    /// Batches whose device results a software adapter's loop limit cut short (rerun on the
    /// CPU).
    pub cut_short_batches: u64,
    /// Waits of [`WgpuOptions::timeout`] that ended with the chunk still running and were
    /// waited again (the device was slow, not wrong).
    pub slow_waits: u64,
    /// Evaluation rounds submitted again for plans whose samples a software adapter's loop
    /// limit cut short (they go on from their saved states; see `shaders/README.md`).
    pub extra_rounds: u64,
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
    /// The fingerprint of the last problem that passed validation and is supported.
    validated: Mutex<Option<u128>>,
    /// Calls inside [`Backend::run`] now.
    in_flight: std::sync::atomic::AtomicU64,
}

/// One call inside [`Backend::run`] while it lives (see [`GpuStats::max_in_flight`]).
struct InFlight<'a>(&'a WgpuBackend);

impl<'a> InFlight<'a> {
    fn enter(backend: &'a WgpuBackend) -> InFlight<'a> {
        let now = 1 + backend
            .in_flight
            .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let mut s = backend.stats.lock().unwrap_or_else(|e| e.into_inner());
        s.max_in_flight = s.max_in_flight.max(now);
        InFlight(backend)
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0
            .in_flight
            .fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

impl std::fmt::Debug for WgpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WgpuBackend")
            .field("adapter", &self.adapter)
            .finish_non_exhaustive()
    }
}

impl WgpuBackend {
    /// The best adapter (see [`WgpuOptions::adapter`]) with default options.
    pub fn new() -> Result<WgpuBackend, GpuInitError> {
        WgpuBackend::with_options(WgpuOptions::default())
    }

    /// A backend with `options`.
    pub fn with_options(options: WgpuOptions) -> Result<WgpuBackend, GpuInitError> {
        let adapter::Opened {
            name,
            info,
            timestamps,
            device,
            queue,
        } = adapter::open(&options)?;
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
            check::checked_kernels(&mut gpu, &failure)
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
            validated: Mutex::new(None),
            in_flight: Default::default(),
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
            let scratch = g.scratch_per_plan(robots, targets, n, problem.samples as usize);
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
            .map_err(|e| BackendError::Device(e.to_string()))?;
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
            // A software rasteriser (lavapipe) is the CPU itself: moderate calls keep the
            // search responsive and lose it little.
            wgpu::DeviceType::Cpu => SOFTWARE_BATCH,
            // A hardware device pays a fixed cost per call, and only thousands of plans at
            // once fill it (see `MctsParams::fill_batches` for how a search makes the calls
            // that size).
            _ => HARDWARE_BATCH,
        }
    }

    fn frees_the_cpu(&self) -> bool {
        self.lock_gpu().is_some() && self.adapter_info.device_type != wgpu::DeviceType::Cpu
    }

    /// No: the kernels run every plan's samples in full, so the polish's screened batches
    /// cost the CPU backend (which screens them) a fraction of what they cost the device.
    fn takes_screened_batches(&self) -> bool {
        false
    }

    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, BackendError> {
        let entered = Instant::now();
        let _flight = InFlight::enter(self);
        // The problem is known by its fingerprint: one validated and supported before is not
        // checked again (a search sends the same problem with every batch).
        let id = problem.fingerprint();
        let known = *self.validated.lock().unwrap_or_else(|e| e.into_inner()) == Some(id);
        if !known {
            problem.validate()?;
        }
        for (i, p) in plans.iter().enumerate() {
            problem.validate_plan(i, p)?;
        }
        if !known {
            if let Some(why) = unsupported(problem)? {
                self.warn_once(
                    "unsupported",
                    &format!("{why}; these batches run on the CPU backend"),
                );
                self.note_cpu(plans.len());
                return CpuBackend.run(problem, plans);
            }
            *self.validated.lock().unwrap_or_else(|e| e.into_inner()) = Some(id);
        }
        if plans.is_empty() {
            return Ok(Vec::new());
        }
        let queued = Instant::now();
        let mut guard = self.lock_gpu();
        // Time behind another call is neither the host's work nor the device's.
        let queued = queued.elapsed();
        if let Some(why) = guard.as_ref().and_then(|g| g.too_large(problem)) {
            drop(guard);
            self.warn_once(
                "unsupported",
                &format!("{why}; these batches run on the CPU backend"),
            );
            self.note_cpu(plans.len());
            return CpuBackend.run(problem, plans);
        }
        let mut waited = Duration::ZERO;
        let result = match guard.as_mut() {
            Some(gpu) => {
                let started = Instant::now();
                let r = gpu.run(problem, id, plans, &self.failure);
                waited = std::mem::take(&mut gpu.waited);
                if let Ok((_, gpu_ns, chunks)) = &r {
                    let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
                    s.batches += 1;
                    s.chunks += *chunks as u64;
                    s.plans += plans.len() as u64;
                    s.wall_ms += started.elapsed().as_secs_f64() * 1e3;
                    s.wait_ms += waited.as_secs_f64() * 1e3;
                    s.slow_waits += std::mem::take(&mut gpu.slow_waits);
                    s.extra_rounds += std::mem::take(&mut gpu.extra_rounds);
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
            {
                let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
                s.cut_short_batches += 1;
                // The device call's own host time (the rerun on the CPU is not the device's).
                s.host_ms +=
                    (entered.elapsed().saturating_sub(waited + queued)).as_secs_f64() * 1e3;
            }
            return CpuBackend.run(problem, plans);
        }
        // A result that is not a complete plan extending its request is a device fault.
        let result = result.map(|r| {
            r.map_err(CheckError::from)
                .and_then(|(mut outcomes, ns, chunks)| {
                    check::complete_plans(problem, plans, &outcomes)?;
                    if let Some(gpu) = guard.as_mut()
                        && gpu.checked != Some(gpu.current)
                    {
                        let (disputed, first) = check::spot_check(problem, plans, &outcomes)?;
                        match gpu.strikes.record(disputed.len()) {
                            Verdict::Checked => gpu.checked = Some(gpu.current),
                            Verdict::Disputed => {
                                self.note_disputes(disputed.len(), &first);
                                for (i, cpu) in disputed {
                                    outcomes[i] = cpu;
                                }
                            }
                            Verdict::Wrong => return Err(CheckError::Strikes { first }),
                        }
                    }
                    Ok((outcomes, ns, chunks))
                })
        });
        match result {
            Some(Ok((outcomes, _, _))) => {
                let host = entered.elapsed().saturating_sub(waited + queued);
                self.stats.lock().unwrap_or_else(|e| e.into_inner()).host_ms +=
                    host.as_secs_f64() * 1e3;
                Ok(outcomes)
            }
            Some(Err(message)) => {
                // Give the device up for good and finish the batch on the CPU.
                *guard = None;
                drop(guard);
                {
                    let mut f = self.failure.lock().unwrap_or_else(|e| e.into_inner());
                    f.get_or_insert(message.to_string());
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Params;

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
                ("evaluate_single", [WORKGROUP, 1, 1]),
                ("evaluate_resume", [WORKGROUP, 1, 1]),
                ("rank_single", [WORKGROUP, 1, 1]),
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
}
