//! Device calls: the [`Gpu`] (device, queue, compiled pipelines per [`KernelShape`], the
//! resident problem buffer), the ring of slots a batch's chunks go round, and the submission
//! and readback of each chunk ([`Gpu::submit`], [`Gpu::finish`]).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::check::Strikes;
use super::flat::{pack, unpack};
use super::{FlatProblem, IN_HEADER, OUT_HEADER, WORKGROUP, WgpuOptions, shader_source};
use crate::layout::{KernelShape, Params};
use crate::problem::{PlanRequest, Problem};
use crate::sim::PlanOutcome;

/// Why a device call failed. Any of these gives the device up (the batch and every later one
/// run on the CPU backend).
#[derive(Debug, thiserror::Error)]
pub(super) enum DeviceError {
    /// The device was lost or reported an error (the message its callback recorded).
    #[error("{0}")]
    Failed(String),
    /// The wait for a chunk failed for another reason than a timeout.
    #[error("waiting for the device ({seconds:.0} s): {source}")]
    Wait {
        /// How long it had waited.
        seconds: f64,
        /// wgpu's reason.
        source: wgpu::PollError,
    },
    /// Mapping the results for reading failed.
    #[error("reading results back: {0}")]
    Readback(String),
    /// The submission finished but its results were never mapped.
    #[error("results were not mapped after the submission finished")]
    NotMapped,
    /// The problem does not fit one storage binding.
    #[error("problem needs a {bytes}-byte storage buffer, the device allows {limit}")]
    ProblemTooLarge {
        /// Bytes the problem needs.
        bytes: u64,
        /// The device's `max_storage_buffer_binding_size`.
        limit: u64,
    },
    /// A chunk's results never came back.
    #[error("a chunk returned no results")]
    MissingResults,
}

/// The failure a device callback recorded, if any.
pub(super) fn failure_of(failure: &Mutex<Option<String>>) -> Option<String> {
    failure.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// What a chunk dispatches.
#[derive(Debug, Clone, Copy)]
pub(super) enum Kernel {
    /// `rollout` then `evaluate`.
    Plans,
    /// `probe` (tests of single functions).
    Probe,
    /// The evaluation again on the slot's plans and state: samples the loop limit cut short
    /// go on (software adapters; see `resume_sample` in the WGSL).
    Resume,
}

/// What `reduce_single` writes as the CVaR of a plan with a sample still unfinished (a NaN,
/// so no caller can take it for a value; the mean's word then holds a signature of where its
/// samples stand): the host evaluates that chunk again from the samples' saved states.
const UNFINISHED_BITS: u32 = 0x7fc0_0001;

/// Evaluation rounds of one chunk at most (each dispatches `evaluate_resume` once per
/// subtask). A chunk still unfinished then, or after a round that moved no sample on (a
/// single pursuit step past the loop limit), runs on the CPU.
const MAX_EVALUATION_ROUNDS: u32 = 1024;

/// Words per probe query and per probe result.
pub(super) const PROBE_IN: usize = 6;
pub(super) const PROBE_OUT: usize = 2;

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
    in_stride: usize,
    out_stride: usize,
    cap: usize,
    params: Params,
    kernel: Kernel,
    /// Evaluation rounds submitted for this chunk so far.
    rounds: u32,
    /// The signatures of its unfinished plans after the last round (see [`UNFINISHED_BITS`]).
    standing: Vec<u32>,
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
    EvaluateResume,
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
            Entry::EvaluateResume => "evaluate_resume",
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

pub(super) struct Gpu {
    pub(super) device: wgpu::Device,
    queue: wgpu::Queue,
    layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    /// The kernels compiled per shape, and their pipelines per entry point.
    modules: std::collections::HashMap<KernelShape, wgpu::ShaderModule>,
    pipelines: std::collections::HashMap<(KernelShape, Entry), wgpu::ComputePipeline>,
    /// Run the one-invocation-per-workgroup kernels (software adapters).
    pub(super) single_lane: bool,
    pub(super) timestamps: bool,
    period_ns: f64,
    options: WgpuOptions,
    limits: wgpu::Limits,
    /// The resident problem: its [`Problem::fingerprint`] and its uniform (the problem buffer
    /// holds its words).
    resident: Option<(u128, Params)>,
    problem_buffer: Option<wgpu::Buffer>,
    slots: Vec<Option<Slot>>,
    /// The fingerprint of the problem the last batch ran (see `Gpu::run`).
    pub(super) current: u128,
    /// The fingerprint of the uploaded problem once its first results passed
    /// [`super::check::spot_check`]
    /// (None since each upload): a changed problem or setting is checked again.
    pub(super) checked: Option<u128>,
    /// Spot checks in a row that found a dispute (see [`super::check::SPOT_CHECK_STRIKES`]).
    pub(super) strikes: Strikes,
    /// `Params::limit_probe` of every dispatch: [`SOFTWARE_LIMIT_PROBE`] on a software
    /// adapter, 0 (none) on a GPU.
    limit_probe: u32,
    /// Whether the backend has said that a chunk outlasted one wait.
    said_slow: bool,
    /// Waits that ended with the chunk still running, since the last batch's stats.
    pub(super) slow_waits: u64,
    /// Time spent waiting for chunks to finish, since the last batch's stats.
    pub(super) waited: std::time::Duration,
    /// Evaluation rounds submitted again for samples the loop limit cut short, since the
    /// last batch's stats.
    pub(super) extra_rounds: u64,
}

/// Timestamps per chunk: the beginning and end of its two passes (rollout, evaluation).
const TIMESTAMPS: u32 = 4;
/// Bytes of those timestamps (8 each).
const TIMESTAMP_BYTES: usize = 8 * TIMESTAMPS as usize;

/// Mesa llvmpipe's limit on the loop iterations of one invocation, all loops together
/// (`LP_MAX_TGSI_LOOP_ITERATIONS`): past it every loop exits at once.
pub(super) const LLVMPIPE_LOOP_LIMIT: u32 = 65_535;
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
    pub(super) fn new(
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
            resident: None,
            problem_buffer: None,
            slots: (0..ring).map(|_| None).collect(),
            current: 0,
            checked: None,
            strikes: Strikes::default(),
            limit_probe: if software { SOFTWARE_LIMIT_PROBE } else { 0 },
            said_slow: false,
            slow_waits: 0,
            waited: std::time::Duration::ZERO,
            extra_rounds: 0,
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
    pub(super) fn too_large(&self, problem: &Problem) -> Option<String> {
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
    /// which the single-lane kernels' losses, sorted tail and flag (2·z + 1) and the samples'
    /// saved states ([`crate::layout::sample_state_words`]) reuse once the rollout is done.
    pub(super) fn scratch_per_plan(
        &self,
        robots: usize,
        targets: usize,
        subtasks: usize,
        samples: usize,
    ) -> usize {
        let single = if self.single_lane {
            2 * samples + 1 + samples * crate::layout::sample_state_words(robots, subtasks)
        } else {
            0
        };
        (robots * targets).max(single)
    }

    /// [`Gpu::scratch_per_plan`] of a flattened problem.
    pub(super) fn scratch_of(&self, params: &Params) -> usize {
        let words = |x: u32| x as usize;
        self.scratch_per_plan(
            words(params.n_robots),
            words(params.n_targets),
            words(params.n_subtasks),
            words(params.samples),
        )
    }

    /// Plans per dispatch: bounded by the storage binding size (inputs, results and `scratch`
    /// words per plan), the workgroups per dimension (one `evaluate` workgroup per plan) and
    /// the options.
    pub(super) fn chunk_capacity(
        &self,
        in_stride: usize,
        out_stride: usize,
        scratch: usize,
    ) -> usize {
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

    /// Makes `problem` the resident one and returns its uniform: known by its fingerprint
    /// `id` (see [`Problem::fingerprint`]), it is flattened and uploaded only when it is not
    /// already resident. A new upload is spot-checked again ([`Gpu::checked`]).
    fn ensure_problem(&mut self, problem: &Problem, id: u128) -> Result<Params, DeviceError> {
        if let (Some((resident, params)), Some(_)) = (self.resident, &self.problem_buffer)
            && resident == id
        {
            return Ok(params);
        }
        let flat = FlatProblem::new(problem);
        let bytes = flat.words.len() as u64 * 4;
        if bytes > self.limits.max_storage_buffer_binding_size {
            return Err(DeviceError::ProblemTooLarge {
                bytes,
                limit: self.limits.max_storage_buffer_binding_size,
            });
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
        if let Some(buffer) = &self.problem_buffer {
            self.queue
                .write_buffer(buffer, 0, bytemuck::cast_slice(&flat.words));
        }
        self.resident = Some((id, flat.params));
        self.checked = None;
        Ok(flat.params)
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
        problem: &Params,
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
            self.scratch_of(problem),
            cap,
        );
        let slot = self.slots[k].as_ref().expect("slot ready");
        let params = Params {
            n_plans: count as u32,
            in_stride: in_stride as u32,
            out_stride: out_stride as u32,
            limit_probe: self.limit_probe,
            check_budget: self.options.checks_per_invocation.unwrap_or(0),
            ..*problem
        };
        let resume = matches!(kernel, Kernel::Resume);
        // A new round of evaluation goes on with the slot's uniform, plans, results and state.
        if !resume {
            self.queue
                .write_buffer(&slot.params, 0, bytemuck::bytes_of(&params));
            self.queue
                .write_buffer(&slot.plans, 0, bytemuck::cast_slice(words));
        }
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("chunk"),
            });
        // Stale results must never pass for fresh ones.
        if !resume {
            encoder.clear_buffer(&slot.outs, 0, Some((count * out_stride * 4) as u64));
        }
        let shape = self.shape_of(&params);
        let n = count as u32;
        let z = problem.samples;
        // Each pass: its kernels with their workgroup counts.
        // Single-lane evaluation: a sample the loop limit cuts short goes on in the next
        // dispatch from what it saved (see `resume_sample` in the WGSL); a round dispatches
        // the resumption once per subtask, and the host submits another round while a plan
        // is unfinished (see `Gpu::finish`).
        let lanes = [z.div_ceil(WORKGROUP), n];
        let resumes = std::iter::repeat_n(
            (Entry::EvaluateResume, lanes),
            problem.n_subtasks.max(1) as usize,
        );
        let passes: Vec<Pass> = match kernel {
            Kernel::Plans if self.single_lane => {
                let mut evaluate = vec![(Entry::EvaluateSingle, lanes)];
                evaluate.extend(resumes);
                evaluate.push((Entry::RankSingle, lanes));
                evaluate.push((Entry::ReduceSingle, [n, 1]));
                vec![
                    ("rollout", vec![(Entry::RolloutSingle, [n, 1])]),
                    ("evaluate", evaluate),
                ]
            }
            Kernel::Resume => {
                let mut evaluate: Vec<_> = resumes.collect();
                evaluate.push((Entry::RankSingle, lanes));
                evaluate.push((Entry::ReduceSingle, [n, 1]));
                // An empty first pass keeps the evaluation's timestamps where they belong.
                vec![("rollout", Vec::new()), ("evaluate", evaluate)]
            }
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
            in_stride,
            out_stride,
            cap,
            params: *problem,
            kernel,
            rounds: 1,
            standing: Vec::new(),
            submission,
            mapped,
        }
    }

    /// Waits for a chunk and hands each of its result records, with its index in the batch,
    /// to `read`; returns the time of its two passes (rollout, evaluation) in ns. A chunk
    /// with a plan the loop limit left unfinished is evaluated again, from the samples' saved
    /// states, up to [`MAX_EVALUATION_ROUNDS`] rounds in all.
    fn finish(
        &mut self,
        mut p: Pending,
        read: &mut dyn FnMut(usize, &[u32]),
        failure: &Mutex<Option<String>>,
    ) -> Result<Option<PassTimes>, DeviceError> {
        let mut total: Option<PassTimes> = None;
        loop {
            let (times, standing) = self.wait_and_read(&p, read, failure)?;
            if let Some([rollout, evaluate]) = times {
                let sum = total.get_or_insert([0.0; 2]);
                sum[0] += rollout;
                sum[1] += evaluate;
            }
            let Some(standing) = standing else {
                return Ok(total);
            };
            self.extra_rounds += 1;
            let strides = (p.in_stride, p.out_stride);
            let again = self.submit(
                p.slot,
                &p.params,
                &[],
                p.plans,
                p.first_plan,
                strides,
                p.cap,
                Kernel::Resume,
            );
            p = Pending {
                rounds: p.rounds + 1,
                standing,
                ..again
            };
        }
    }

    /// Waits for a chunk's submission; hands its records to `read` unless a plan is
    /// unfinished (see [`UNFINISHED_BITS`]) and another round may finish it: the last round
    /// moved some sample on, and the rounds are not spent. Returns the time of its passes and,
    /// when another round is due, the unfinished plans' signatures.
    fn wait_and_read(
        &mut self,
        p: &Pending,
        read: &mut dyn FnMut(usize, &[u32]),
        failure: &Mutex<Option<String>>,
    ) -> Result<(Option<PassTimes>, Option<Vec<u32>>), DeviceError> {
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
                    return Err(match failure_of(failure) {
                        Some(f) => DeviceError::Failed(f),
                        None => DeviceError::Wait {
                            seconds: started.elapsed().as_secs_f64(),
                            source: e,
                        },
                    });
                }
            }
        }
        self.waited += started.elapsed();
        if let Some(f) = failure_of(failure) {
            return Err(DeviceError::Failed(f));
        }
        let status = p.mapped.lock().unwrap_or_else(|e| e.into_inner()).take();
        match status {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(DeviceError::Readback(e.to_string())),
            None => return Err(DeviceError::NotMapped),
        }
        let slot = self.slots[p.slot].as_ref().ok_or(DeviceError::NotMapped)?;
        let mut gpu_ns = None;
        let again;
        {
            let view = slot
                .staging
                .get_mapped_range(..)
                .map_err(|e| DeviceError::Readback(e.to_string()))?;
            let words: &[u32] = bytemuck::cast_slice(&view);
            let records = || words.chunks(p.out_stride).take(p.plans);
            let standing: Vec<u32> = records()
                .filter(|rec| rec[0] == UNFINISHED_BITS)
                .map(|rec| rec[1])
                .collect();
            let resumable = matches!(p.kernel, Kernel::Plans | Kernel::Resume)
                && p.rounds < MAX_EVALUATION_ROUNDS
                && !standing.is_empty()
                && standing != p.standing;
            again = resumable.then_some(standing);
            if again.is_none() {
                for (i, rec) in records().enumerate() {
                    read(p.first_plan + i, rec);
                }
            }
            if slot.queries.is_some() {
                let stamps = &words[words.len() - 2 * TIMESTAMPS as usize..];
                let at = |i: usize| stamps[2 * i] as u64 | ((stamps[2 * i + 1] as u64) << 32);
                let pass = |i: usize| at(2 * i + 1).saturating_sub(at(2 * i)) as f64;
                gpu_ns = Some([pass(0) * self.period_ns, pass(1) * self.period_ns]);
            }
        }
        slot.staging.unmap();
        Ok((gpu_ns, again))
    }

    /// Runs the `probe` kernel on `queries` (6 words each); returns 2 words per query.
    pub(super) fn probe(
        &mut self,
        problem: &Problem,
        queries: &[u32],
        failure: &Mutex<Option<String>>,
    ) -> Result<Vec<u32>, DeviceError> {
        let params = self.ensure_problem(problem, problem.fingerprint())?;
        let count = queries.len() / PROBE_IN;
        let cap = self.chunk_capacity(PROBE_IN, PROBE_OUT, self.scratch_of(&params));
        let mut out = vec![0u32; count * PROBE_OUT];
        let mut read = |i: usize, rec: &[u32]| {
            out[i * PROBE_OUT..(i + 1) * PROBE_OUT].copy_from_slice(&rec[..PROBE_OUT]);
        };
        for (c, chunk) in queries.chunks(cap * PROBE_IN).enumerate() {
            let n = chunk.len() / PROBE_IN;
            let strides = (PROBE_IN, PROBE_OUT);
            let p = self.submit(0, &params, chunk, n, c * cap, strides, cap, Kernel::Probe);
            self.finish(p, &mut read, failure)?;
        }
        Ok(out)
    }

    /// Runs a validated batch of `problem`, whose fingerprint is `id`; returns the outcomes, the kernel time (ns) and the chunk count.
    pub(super) fn run(
        &mut self,
        problem: &Problem,
        id: u128,
        plans: &[PlanRequest],
        failure: &Mutex<Option<String>>,
    ) -> Result<(Vec<PlanOutcome>, Option<PassTimes>, usize), DeviceError> {
        // The waits of this batch alone (not of the start-up self-check's, say).
        self.waited = std::time::Duration::ZERO;
        if let Some(f) = failure_of(failure) {
            return Err(DeviceError::Failed(f));
        }
        let params = self.ensure_problem(problem, id)?;
        self.current = id;
        let n = problem.subtasks.len();
        let (in_stride, out_stride) = (IN_HEADER + n, OUT_HEADER + n);
        let cap = self.chunk_capacity(in_stride, out_stride, self.scratch_of(&params));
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
                &params,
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
            .ok_or(DeviceError::MissingResults)?;
        Ok((outcomes, gpu_ns, chunks))
    }
}
