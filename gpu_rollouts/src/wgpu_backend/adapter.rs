//! Adapter selection: which wgpu adapter a [`WgpuBackend`] opens (the best one, or one named by
//! [`WgpuOptions::adapter`] / `UMBRELLA_ADAPTER`), and which backend (`cpu`, `gpu`, `auto`) a
//! command builds ([`select_backend`], `UMBRELLA_BACKEND`).

use std::future::Future;
use std::sync::Arc;
use std::task::{Context, Poll, Wake, Waker};
use std::time::Duration;

use super::{WgpuBackend, WgpuOptions};
use crate::{Backend, CpuBackend};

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

/// Runs a future to completion on this thread (wgpu's native futures are ready or woken by
/// its own polling; no executor needed).
pub(super) fn block_on<F: Future>(future: F) -> F::Output {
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

/// An opened device on the chosen adapter.
pub(super) struct Opened {
    /// The adapter's name and graphics API, e.g. `llvmpipe (LLVM 19.1.7, 256 bits) (Vulkan)`.
    pub name: String,
    /// wgpu's description of the adapter.
    pub info: wgpu::AdapterInfo,
    /// Whether the device was opened with `TIMESTAMP_QUERY`.
    pub timestamps: bool,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
}

/// Opens a device on the adapter `options` asks for (see [`WgpuOptions::adapter`]).
pub(super) fn open(options: &WgpuOptions) -> Result<Opened, GpuInitError> {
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
    Ok(Opened {
        name,
        info,
        timestamps,
        device,
        queue,
    })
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
