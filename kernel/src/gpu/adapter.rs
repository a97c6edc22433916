//! Adapters (what `bouncemap gpus` lists), opening one, and the pipeline cache keyed by
//! the composed shader source.

use super::{ModeLayout, Precision};
use crate::KernelError;
use serde::Serialize;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// One adapter as `bouncemap gpus` lists it.
#[derive(Clone, Debug, Serialize)]
pub struct AdapterInfo {
    pub index: usize,
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub pci_bus_id: String,
    /// Precision modes this adapter runs (`f64` and `mixed` need SHADER_F64).
    pub precisions: Vec<Precision>,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
}

/// The environment Mesa's lavapipe (the CPU Vulkan driver of CI) runs best in: it hands
/// each dispatch to worker threads, whose wake-ups cost ~1 ms per step of ~10 small
/// dispatches, 10× the work itself (measured: 2000 steps of a pair, 2.3 s threaded,
/// 0.21 s inline); `LP_NUM_THREADS=0` runs it inline. Real GPUs ignore the variable.
/// The kernel never sets it: the binary does at start (unless the user chose), and
/// test programs that open a GPU do before their first test.
pub const LAVAPIPE_ENV: (&str, &str) = ("LP_NUM_THREADS", "0");

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::VULKAN;
    wgpu::Instance::new(desc)
}

fn info_of(index: usize, a: &wgpu::Adapter) -> AdapterInfo {
    let i = a.get_info();
    let f64ok = a.features().contains(wgpu::Features::SHADER_F64);
    let l = a.limits();
    AdapterInfo {
        index,
        name: i.name,
        backend: format!("{:?}", i.backend).to_lowercase(),
        device_type: format!("{:?}", i.device_type),
        driver: format!("{} {}", i.driver, i.driver_info).trim().to_string(),
        pci_bus_id: i.device_pci_bus_id,
        precisions: Precision::ALL.into_iter().filter(|p| f64ok || !p.needs_f64()).collect(),
        max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
        max_buffer_size: l.max_buffer_size,
    }
}

/// The Vulkan adapters of this machine, in the order `--adapter INDEX` counts them.
pub fn adapters() -> Vec<AdapterInfo> {
    enumerate().1
}

/// The Vulkan adapters and what `bouncemap gpus` says of each, in the same order.
fn enumerate() -> (Vec<wgpu::Adapter>, Vec<AdapterInfo>) {
    let list = pollster::block_on(instance().enumerate_adapters(wgpu::Backends::VULKAN));
    let infos = list.iter().enumerate().map(|(k, a)| info_of(k, a)).collect();
    (list, infos)
}

pub(super) fn gpu_error(message: impl Into<String>) -> KernelError {
    KernelError::Gpu { message: message.into() }
}

pub(super) struct Pipelines {
    pub(super) layout: wgpu::BindGroupLayout,
    pub(super) by_name: HashMap<&'static str, wgpu::ComputePipeline>,
}

const ENTRY_POINTS: [&str; 13] = [
    "predict",
    "grid_clear",
    "grid_insert",
    "cand_build",
    "form",
    "contacts",
    "rev_build",
    "correct",
    "finish",
    "ledger_partial",
    "ledger_final",
    "wall_loads",
    "walls_remove",
];

pub(super) struct Inner {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    info: AdapterInfo,
    pub(super) limits: wgpu::Limits,
    cache: Mutex<HashMap<String, Arc<Pipelines>>>,
    errors: Arc<Mutex<Vec<String>>>,
}

/// An opened adapter: device, queue and the pipeline cache. Cheap to clone.
#[derive(Clone)]
pub struct Gpu {
    pub(super) inner: Arc<Inner>,
    /// A smaller binding size than the adapter's, for tests of split arrays.
    binding_limit: Option<u64>,
}

impl Gpu {
    /// Open an adapter: `None` takes the first; otherwise an index, a PCI bus id
    /// (as `bouncemap gpus` shows it) or a part of the name (case-insensitive).
    pub fn open(selector: Option<&str>) -> Result<Gpu, KernelError> {
        let (list, infos) = enumerate();
        if list.is_empty() {
            return Err(gpu_error(
                "no Vulkan adapter found (on a machine without a GPU install Mesa's lavapipe: \
                 Debian package mesa-vulkan-drivers)",
            ));
        }
        let k = match selector {
            None => 0,
            Some(s) => {
                let s = s.trim();
                let found = if let Ok(k) = s.parse::<usize>() {
                    (k < infos.len()).then_some(k)
                } else {
                    infos
                        .iter()
                        .position(|i| !i.pci_bus_id.is_empty() && i.pci_bus_id.eq_ignore_ascii_case(s))
                        .or_else(|| infos.iter().position(|i| i.name.to_lowercase().contains(&s.to_lowercase())))
                };
                found.ok_or_else(|| {
                    let names: Vec<String> = infos.iter().map(|i| format!("{}: {}", i.index, i.name)).collect();
                    KernelError::invalid(
                        "adapter",
                        format!("{s:?} matches no adapter (by index, PCI bus or name); there are {}", names.join(", ")),
                    )
                })?
            }
        };
        let adapter = &list[k];
        let info = infos[k].clone();
        let mut features = wgpu::Features::empty();
        if adapter.features().contains(wgpu::Features::SHADER_F64) {
            features |= wgpu::Features::SHADER_F64;
        }
        // The adapter's own limits: big scenes need big storage bindings.
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("bouncemap"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| gpu_error(format!("cannot open adapter {}: {e}", info.name)))?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            sink.lock().unwrap().push(e.to_string());
        }));
        Ok(Gpu {
            inner: Arc::new(Inner { device, queue, info, limits, cache: Mutex::new(HashMap::new()), errors }),
            binding_limit: None,
        })
    }

    /// The same adapter with storage bindings of at most `bytes` (a multiple of 8): the
    /// arrays that exceed it are split across bindings as on an adapter that small
    /// (for tests).
    pub fn with_binding_limit(&self, bytes: u64) -> Gpu {
        Gpu { inner: self.inner.clone(), binding_limit: Some(bytes.max(256) / 8 * 8) }
    }

    /// The most bytes one storage binding holds: the adapter's binding and buffer limits
    /// (and a test's smaller one).
    pub fn binding_limit(&self) -> u64 {
        let l = &self.inner.limits;
        let own = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        self.binding_limit.map_or(own, |b| b.min(own))
    }

    pub fn info(&self) -> &AdapterInfo {
        &self.inner.info
    }

    pub fn supports(&self, p: Precision) -> bool {
        self.inner.info.precisions.contains(&p)
    }

    /// `supports` as an error naming the field, the adapter and what it has.
    pub fn require(&self, p: Precision) -> Result<(), KernelError> {
        if self.supports(p) {
            return Ok(());
        }
        let info = self.info();
        Err(KernelError::invalid(
            "precision",
            format!(
                "{} needs SHADER_F64, which adapter {} ({}) lacks; it supports {}",
                p.name(),
                info.index,
                info.name,
                info.precisions.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")
            ),
        ))
    }

    pub(super) fn take_error(&self) -> Option<String> {
        let mut e = self.inner.errors.lock().unwrap();
        if e.is_empty() {
            None
        } else {
            Some(e.drain(..).collect::<Vec<_>>().join("; "))
        }
    }

    pub(super) fn pipelines(&self, source: &str) -> Result<Arc<Pipelines>, KernelError> {
        // Held while compiling: one compile per source however many threads ask, and the
        // device's error scopes (a stack) pushed and popped by one thread at a time
        // (two collisions created at once on one GPU interleaved them: a wgpu panic).
        let mut cache = self.inner.cache.lock().unwrap();
        if let Some(p) = cache.get(source) {
            return Ok(p.clone());
        }
        let device = &self.inner.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("bouncemap step"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let storage = |binding: u32| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: false },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        // The source's bindings, in order (binding 1 is the uniform parameters).
        let count = source.matches("@binding(").count() as u32;
        let mut entries: Vec<wgpu::BindGroupLayoutEntry> = (0..count).map(storage).collect();
        entries[1].ty = wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        };
        let layout = device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("state"), entries: &entries });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("state"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let mut by_name = HashMap::new();
        for name in ENTRY_POINTS {
            let p = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(name),
                compilation_options: Default::default(),
                cache: None,
            });
            by_name.insert(name, p);
        }
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_error(format!("the step shader does not compile on {}: {e}", self.inner.info.name)));
        }
        let p = Arc::new(Pipelines { layout, by_name });
        cache.insert(source.to_string(), p.clone());
        Ok(p)
    }

    /// Pipelines compiled so far (one per distinct effect set, precision and material).
    pub fn cached_pipelines(&self) -> usize {
        self.inner.cache.lock().unwrap().len()
    }

    pub(super) fn read(&self, buf: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>, KernelError> {
        let device = &self.inner.device;
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(buf, offset, &staging, 0, size);
        self.inner.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| gpu_error(format!("device lost: {e}")))?;
        rx.recv()
            .map_err(|_| gpu_error("read-back never completed"))?
            .map_err(|e| gpu_error(format!("read-back failed: {e}")))?;
        let data = staging.get_mapped_range(..).map_err(|e| gpu_error(format!("read-back: {e}")))?.to_vec();
        staging.unmap();
        if let Some(e) = self.take_error() {
            return Err(gpu_error(e));
        }
        Ok(data)
    }
}
