//! The GPU backend: the reference step of docs/physics.md §8 in WGSL compute shaders on
//! wgpu 30 (Vulkan), the same algorithm as `CpuSim` (ARCHITECTURE.md, "The step").
//!
//! - Precision modes (`Precision`): `f64` (needs SHADER_F64), `mixed` (positions,
//!   velocities and sums in f64, contact math in f32), `f32`.
//! - The shader is composed per scene from `contact.wgsl` (the contact laws, twins of
//!   the Rust functions) and `step.wgsl` (the passes), behind a header of constants:
//!   the precision types, the material's contact constants, the time step and the
//!   effect set. A law that is off is a constant-false branch the compiler removes, so
//!   it costs no work and no buffer traffic; pipelines are cached by source.
//! - Many steps per submit; the host reads back only the control words (errors, the
//!   first contact across the projectile/target split) at the end of each `advance`,
//!   and the ledger rows recorded on the GPU.
//! - Initial state (validation, initial contacts, forces of t = 0) comes from
//!   `CpuSim::new` on the same scene, so both backends start from one state.

use crate::cpu::SKIN;
use crate::ledger::LedgerRow;
use crate::material::Derived;
use crate::math::{Quat, V3};
use crate::scene::{self, InitialContacts, Scene};
use crate::{CpuSim, KernelError, CONTACT_SLOTS as S};
use serde::Serialize;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Candidates per particle (pairs within 2r(1 + skin/2)); 12 touch in a close packing.
pub const CANDIDATE_CAP: usize = 48;
/// Particles per hash-grid bucket.
pub const BUCKET_CAP: usize = 16;
/// Steps per queue submission.
const STEPS_PER_SUBMIT: u64 = 32;
/// Ledger rows held on the GPU between read-backs.
const LEDGER_CAP: u32 = 256;
const WG: u32 = 64;
const NQ: usize = 13;
const ROW: usize = 16;
const L_PARTIALS: usize = 16;

const EMPTY: u32 = u32::MAX;
const C_REBUILD: usize = 0;
const C_CHANGED: usize = 1;
const C_ERR_SLOTS: usize = 2;
const C_ERR_NONFINITE: usize = 3;
const C_ERR_CAND: usize = 4;
const C_ERR_BUCKET: usize = 5;
const C_STEP: usize = 6;
const C_ROWS: usize = 7;
const C_TOUCH: usize = 8;
const C_ERR_SLOT_STEP: usize = 10;
const NCTL: usize = 16;

/// The precision modes are the shared vocabulary's (`wire::Precision`); what each means
/// for the shaders is here.
pub use wire::Precision;

/// The WGSL layout of a precision mode.
trait ModeLayout {
    /// WGSL types of the particle state P and of the contact math R.
    fn types(self) -> (&'static str, &'static str);
    /// Bytes of P and of R.
    fn sizes(self) -> (usize, usize);
    fn needs_f64(self) -> bool;
}

impl ModeLayout for Precision {
    fn types(self) -> (&'static str, &'static str) {
        match self {
            Precision::F64 => ("f64", "f64"),
            Precision::Mixed => ("f64", "f32"),
            Precision::F32 => ("f32", "f32"),
        }
    }
    fn sizes(self) -> (usize, usize) {
        let bytes = |t: &str| if t == "f64" { 8 } else { 4 };
        let (p, r) = self.types();
        (bytes(p), bytes(r))
    }
    fn needs_f64(self) -> bool {
        self != Precision::F32
    }
}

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

fn gpu_error(message: impl Into<String>) -> KernelError {
    KernelError::Gpu { message: message.into() }
}

struct Pipelines {
    layout: wgpu::BindGroupLayout,
    by_name: HashMap<&'static str, wgpu::ComputePipeline>,
}

const ENTRY_POINTS: [&str; 11] = [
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
];

struct Inner {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: AdapterInfo,
    limits: wgpu::Limits,
    cache: Mutex<HashMap<String, Arc<Pipelines>>>,
    errors: Arc<Mutex<Vec<String>>>,
}

/// An opened adapter: device, queue and the pipeline cache. Cheap to clone.
#[derive(Clone)]
pub struct Gpu {
    inner: Arc<Inner>,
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
        Ok(Gpu { inner: Arc::new(Inner { device, queue, info, limits, cache: Mutex::new(HashMap::new()), errors }) })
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

    fn take_error(&self) -> Option<String> {
        let mut e = self.inner.errors.lock().unwrap();
        if e.is_empty() {
            None
        } else {
            Some(e.drain(..).collect::<Vec<_>>().join("; "))
        }
    }

    fn pipelines(&self, source: &str) -> Result<Arc<Pipelines>, KernelError> {
        if let Some(p) = self.inner.cache.lock().unwrap().get(source) {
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
        let mut entries: Vec<wgpu::BindGroupLayoutEntry> = (0..11).map(storage).collect();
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
        self.inner.cache.lock().unwrap().insert(source.to_string(), p.clone());
        Ok(p)
    }

    /// Pipelines compiled so far (one per distinct effect set, precision and material).
    pub fn cached_pipelines(&self) -> usize {
        self.inner.cache.lock().unwrap().len()
    }

    fn read(&self, buf: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>, KernelError> {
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

/// The composed shader source for a scene's effect set, precision and constants.
pub fn source(derived: &Derived, model: &crate::cpu::Model, dt: f64, precision: Precision) -> String {
    format!(
        "{}\n{}\n{}",
        header(derived, model, dt, precision),
        include_str!("contact.wgsl"),
        include_str!("step.wgsl")
    )
}

/// The constants every composed source starts with.
fn header(derived: &Derived, model: &crate::cpu::Model, dt: f64, precision: Precision) -> String {
    use crate::cpu::{Damping, Law};
    let k = &derived.pair;
    let (p, r) = precision.types();
    let law = |l: Law| match l {
        Law::Off => 0,
        Law::Elastic => 1,
        Law::Inelastic => 2,
    };
    let (damping, damping_c) = match model.normal_damping {
        Damping::None => (0, 0.0),
        Damping::Viscoelastic => (1, 0.0),
        Damping::Constant { c_kg_s } => (2, c_kg_s),
    };
    let (m, inertia, radius) = (derived.mass, derived.inertia, derived.radius);
    let cutoff = 2.0 * radius * (1.0 + 0.5 * SKIN);
    let mut h = String::new();
    // `{:e}` round-trips the f64 and is always a WGSL (abstract) float literal.
    let mut c = |name: &str, v: f64| h.push_str(&format!("const {name} = {v:e};\n"));
    c("Y_BREAK", crate::jkr::Y_BREAK);
    c("DELTA_RATIO_BREAK", crate::jkr::DELTA_RATIO_BREAK);
    c("CBRT_6", crate::jkr::CBRT_6);
    c("JKR_T_SMALL", 1.0 / (18f64.sqrt() * crate::jkr::Y_BREAK));
    c("JKR_T_LARGE", 1.0 / 3f64.sqrt());
    c("RADIUS", k.radius);
    c("REDUCED_RADIUS", k.reduced_radius);
    c("DELTA0", k.delta0);
    c("DELTA_C", k.delta_c);
    c("F_C", k.f_c);
    c("A0", k.a0);
    c("K_SLIDE", k.k_slide);
    c("K_ROLL", k.k_roll);
    c("K_TWIST", k.k_twist);
    c("CRIT_SLIDE", k.crit_slide);
    c("CRIT_ROLL", k.crit_roll);
    c("CRIT_TWIST", k.crit_twist);
    c("VISCOELASTIC_C", k.viscoelastic_c);
    c("DAMPING_C", damping_c);
    c("DT", dt);
    c("MASS", m);
    c("INERTIA", inertia);
    c("HALF_DT2_M", 0.5 * dt * dt / m);
    c("HALF_DT2_I", 0.5 * dt * dt / inertia);
    c("HALF_DT_M", 0.5 * dt / m);
    c("HALF_DT_I", 0.5 * dt / inertia);
    c("CELL", cutoff);
    c("CUTOFF2", cutoff * cutoff);
    c("SKIN_HALF2", (0.5 * SKIN * radius).powi(2));
    c("KAPPA", model.viscous_damping_kappa.unwrap_or(0.0));
    c("MAX_FINITE", if p == "f64" { f64::MAX } else { f32::MAX as f64 });
    let header = format!(
        "// composed by kernel::gpu::source: precision {prec}, effects {model:?}\n\
         alias P = {p};\nalias R = {r};\n\
         const S: u32 = {S}u;\nconst CC: u32 = {CANDIDATE_CAP}u;\nconst CAP: u32 = {BUCKET_CAP}u;\n\
         const NEWTON_MAX_STEPS: u32 = {newton}u;\n\
         const SLIDING: u32 = {sl}u;\nconst ROLLING: u32 = {ro}u;\nconst TWISTING: u32 = {tw}u;\n\
         const DAMPING: u32 = {damping}u;\nconst VISCOUS: bool = {visc};\n{h}",
        prec = precision.name(),
        newton = crate::jkr::NEWTON_MAX_STEPS,
        sl = law(model.sliding),
        ro = law(model.rolling),
        tw = law(model.twisting),
        visc = model.viscous_damping_kappa.is_some(),
    );
    header
}

/// Evaluate the WGSL twins of the contact laws (`twins.wgsl`) on `inputs` (12 values
/// per case, as that file describes); returns 12 outputs per case. For the tests.
pub fn eval_twins(
    gpu: &Gpu,
    derived: &Derived,
    model: &crate::cpu::Model,
    precision: Precision,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    eval_twin_entry(gpu, derived, model, precision, "twins", 12, inputs)
}

/// Evaluate the twin of `cpu::pair_contact_flat` (`twin_pair`) at dt = 3e-10 s: 32
/// inputs and 32 outputs per case. For the tests.
pub fn eval_pair_twin(
    gpu: &Gpu,
    derived: &Derived,
    model: &crate::cpu::Model,
    precision: Precision,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    eval_twin_entry(gpu, derived, model, precision, "twin_pair", 32, inputs)
}

fn eval_twin_entry(
    gpu: &Gpu,
    derived: &Derived,
    model: &crate::cpu::Model,
    precision: Precision,
    entry: &str,
    stride: usize,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    let src = format!(
        "{}\n{}\n{}",
        header(derived, model, 3e-10, precision),
        include_str!("contact.wgsl"),
        include_str!("twins.wgsl")
    );
    let device = &gpu.inner.device;
    let (_, rb) = precision.sizes();
    let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("twins"),
        source: wgpu::ShaderSource::Wgsl(src.into()),
    });
    let pipe = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: None,
        module: &module,
        entry_point: Some(entry),
        compilation_options: Default::default(),
        cache: None,
    });
    let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
    let size = (inputs.len() * rb) as u64;
    let tin =
        device.create_buffer(&wgpu::BufferDescriptor { label: Some("in"), size, usage, mapped_at_creation: false });
    let tout =
        device.create_buffer(&wgpu::BufferDescriptor { label: Some("out"), size, usage, mapped_at_creation: false });
    gpu.inner.queue.write_buffer(&tin, 0, &to_bytes(inputs, rb));
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("twins"),
        layout: &pipe.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry { binding: 0, resource: tin.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 1, resource: tout.as_entire_binding() },
        ],
    });
    let mut enc = device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        pass.set_pipeline(&pipe);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups((inputs.len() / stride).div_ceil(64) as u32, 1, 1);
    }
    gpu.inner.queue.submit([enc.finish()]);
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(gpu_error(format!("twins shader: {e}")));
    }
    Ok(from_bytes(&gpu.read(&tout, 0, size)?, rb))
}

struct Buffers {
    ctl: wgpu::Buffer,
    params: wgpu::Buffer,
    ps: wgpu::Buffer,
    cj: wgpu::Buffer,
    cs: wgpu::Buffer,
    led: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

/// A scene on the GPU.
pub struct GpuSim {
    gpu: Gpu,
    pipes: Arc<Pipelines>,
    buf: Buffers,
    pub precision: Precision,
    pub derived: Derived,
    pub material: crate::Material,
    pub model: crate::cpu::Model,
    pub dt: f64,
    pub step_count: u64,
    pub time: f64,
    n: usize,
    /// Hash-grid buckets (a power of two).
    hsize: usize,
    /// Steps of the ledger rows waiting on the GPU.
    pending_rows: Vec<u64>,
    l_rows: usize,
    /// The control words as last read back (at the end of `advance`): no GPU work
    /// changes them until the next `advance`.
    ctl_seen: [u32; NCTL],
}

fn to_bytes(v: &[f64], bytes: usize) -> Vec<u8> {
    if bytes == 8 {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    } else {
        v.iter().flat_map(|x| (*x as f32).to_le_bytes()).collect()
    }
}

fn from_bytes(b: &[u8], bytes: usize) -> Vec<f64> {
    if bytes == 8 {
        b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
    } else {
        b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
    }
}

impl GpuSim {
    /// Put a scene on the GPU. Refuses a precision the adapter lacks, an effect the GPU
    /// backend does not implement (walls), and a scene whose buffers exceed a binding
    /// limit (naming the buffer, its size and the limit).
    pub fn new(gpu: &Gpu, scene: &Scene, precision: Precision) -> Result<GpuSim, KernelError> {
        gpu.require(precision)?;
        let cpu = CpuSim::new(scene)?;
        if cpu.model.walls {
            return Err(KernelError::invalid(
                "effects",
                "the GPU backend does not implement walls (compaction scenes run on --backend cpu)",
            ));
        }
        let n = cpu.len();
        let (pb, rb) = precision.sizes();
        let ns = n * S;
        let hsize = (2 * n).next_power_of_two().max(64);
        let nwg_l = ns.div_ceil(WG as usize) as u32;
        let l_rows = L_PARTIALS + nwg_l as usize * NQ;
        let sizes: [(&str, u64); 10] = [
            ("particle state", (22 * n * pb) as u64),
            ("contact partners", (ns * 4) as u64),
            ("contact state", (ns * 12 * rb) as u64),
            ("contact forces", (ns * 9 * rb) as u64),
            ("losses", ((5 * ns + 2 * n) * pb) as u64),
            ("hash grid", ((hsize + hsize * BUCKET_CAP) * 4) as u64),
            ("candidates", ((n + n * CANDIDATE_CAP) * 4) as u64),
            ("reverse lists", ((n + ns) * 4) as u64),
            ("ledger", ((l_rows + LEDGER_CAP as usize * ROW) * pb) as u64),
            ("control", (NCTL * 4) as u64),
        ];
        let lim = &gpu.inner.limits;
        for (what, size) in sizes {
            if size > lim.max_storage_buffer_binding_size || size > lim.max_buffer_size {
                return Err(KernelError::invalid(
                    "particles.positions_m",
                    format!(
                        "{n} monomers need a {what} buffer of {size} bytes; adapter {} binds at most {} \
                         (max_storage_buffer_binding_size) and allocates at most {} (max_buffer_size)",
                        gpu.info().name,
                        lim.max_storage_buffer_binding_size,
                        lim.max_buffer_size
                    ),
                ));
            }
        }
        let src = source(&cpu.derived, &cpu.model, cpu.dt, precision);
        let pipes = gpu.pipelines(&src)?;
        let device = &gpu.inner.device;
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
        let mk = |label: &str, size: u64| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16).next_multiple_of(8),
                usage,
                mapped_at_creation: false,
            })
        };
        let ps = mk("particles", sizes[0].1);
        let cj = mk("contact partners", sizes[1].1);
        let cs = mk("contact state", sizes[2].1);
        let cout = mk("contact forces", sizes[3].1);
        let acc = mk("losses", sizes[4].1);
        let grid = mk("hash grid", sizes[5].1);
        let cand = mk("candidates", sizes[6].1);
        let rev = mk("reverse lists", sizes[7].1);
        let led = mk("ledger", sizes[8].1);
        let ctl = mk("control", sizes[9].1);
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: 32,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let q = &gpu.inner.queue;
        let prm: [u32; 8] = [n as u32, 0, (hsize - 1) as u32, ns as u32, nwg_l, LEDGER_CAP, l_rows as u32, 0];
        q.write_buffer(&params, 0, &prm.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        // Particle state, SoA sections (step.wgsl `o_*`).
        let mut state = Vec::with_capacity(22 * n);
        for v in [&cpu.pos, &cpu.vel, &cpu.omega, &cpu.force, &cpu.torque, &cpu.pos] {
            state.extend(v.iter().flat_map(|x| x.to_array()));
        }
        state.extend(cpu.quat.iter().flat_map(|q| q.to_array()));
        q.write_buffer(&ps, 0, &to_bytes(&state, pb));
        // Contacts, each in its owner's first free slot, in canonical order.
        let mut partners = vec![EMPTY; ns];
        let mut cstate = vec![0.0; ns * 12];
        let mut list: Vec<&crate::cpu::Contact> = cpu.contacts.iter().filter(|c| c.i != crate::cpu::EMPTY).collect();
        list.sort_unstable_by_key(|c| (c.i, c.j));
        let mut used = vec![0usize; n];
        for c in list {
            let i = c.i as usize;
            let id = i * S + used[i];
            used[i] += 1;
            partners[id] = c.j;
            let b = id * 12;
            cstate[b..b + 3].copy_from_slice(&c.n1.to_array());
            cstate[b + 3..b + 6].copy_from_slice(&c.n2.to_array());
            cstate[b + 6] = c.twist;
            cstate[b + 7] = c.delta_prev;
            cstate[b + 8..b + 11].copy_from_slice(&c.normal_prev.to_array());
            cstate[b + 11] = c.y_prev;
        }
        q.write_buffer(&cj, 0, &partners.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        q.write_buffer(&cs, 0, &to_bytes(&cstate, rb));
        // Zeroed: forces (recomputed each step), losses, grid, candidates, lists, ledger.
        let mut enc = device.create_command_encoder(&Default::default());
        for b in [&cout, &acc, &grid, &cand, &rev, &led] {
            enc.clear_buffer(b, 0, None);
        }
        q.submit([enc.finish()]);
        let mut ctl_init = [0u32; NCTL];
        ctl_init[C_REBUILD] = 1;
        ctl_init[C_CHANGED] = 1;
        ctl_init[C_TOUCH] = EMPTY;
        q.write_buffer(&ctl, 0, &ctl_init.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        let bufs = [&ctl, &params, &ps, &cj, &cs, &cout, &acc, &grid, &cand, &rev, &led];
        let entries: Vec<wgpu::BindGroupEntry> = bufs
            .iter()
            .enumerate()
            .map(|(k, b)| wgpu::BindGroupEntry { binding: k as u32, resource: b.as_entire_binding() })
            .collect();
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("state"),
            layout: &pipes.layout,
            entries: &entries,
        });
        let mut sim = GpuSim {
            gpu: gpu.clone(),
            pipes,
            buf: Buffers { ctl, params, ps, cj, cs, led, bind },
            precision,
            derived: cpu.derived,
            material: cpu.material.clone(),
            model: cpu.model,
            dt: cpu.dt,
            step_count: 0,
            time: cpu.time,
            n,
            hsize,
            pending_rows: Vec::new(),

            l_rows,
            ctl_seen: ctl_init,
        };
        sim.set_dissipation(&cpu.diss);
        if let Some(e) = gpu.take_error() {
            return Err(gpu_error(e));
        }
        Ok(sim)
    }

    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub fn adapter(&self) -> &AdapterInfo {
        self.gpu.info()
    }

    /// Monomers below `split` are the projectile: `touched_step` reports the first step
    /// with a contact between the two.
    pub fn set_split(&mut self, split: usize) {
        self.gpu.inner.queue.write_buffer(&self.buf.params, 4, &(split as u32).to_le_bytes());
    }

    fn set_dissipation(&mut self, d: &crate::ledger::Dissipation) {
        let (pb, _) = self.precision.sizes();
        let vals = [d.contact, d.rolling, d.sliding, d.twisting, d.damping, d.wall, d.viscous];
        // step.wgsl: channel q of Q_DCONTACT.. at 2(q − Q_DCONTACT); wall has no GPU
        // channel but keeps its slot in the row order contact, roll, slide, twist, damp, visc.
        let mut acc = [0.0; L_PARTIALS];
        let order = [vals[0], vals[1], vals[2], vals[3], vals[4], vals[6]];
        for (k, v) in order.iter().enumerate() {
            acc[2 * k] = *v;
        }
        self.gpu.inner.queue.write_buffer(&self.buf.led, 0, &to_bytes(&acc, pb));
    }

    /// Continue a checkpointed run's counters (as `CpuSim::restore_counters`).
    pub fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError> {
        self.step_count = step_count;
        self.set_dissipation(&row.dissipation());
        Ok(())
    }

    fn dispatch(pass: &mut wgpu::ComputePass<'_>, pipe: &wgpu::ComputePipeline, count: usize) {
        let groups = count.div_ceil(WG as usize).max(1) as u32;
        let x = groups.min(65535);
        let y = groups.div_ceil(x);
        pass.set_pipeline(pipe);
        pass.dispatch_workgroups(x, y, 1);
    }

    fn encode_ledger(&self, pass: &mut wgpu::ComputePass<'_>) {
        let p = &self.pipes.by_name;
        Self::dispatch(pass, &p["ledger_partial"], self.n * S);
        pass.set_pipeline(&p["ledger_final"]);
        pass.dispatch_workgroups(1, 1, 1);
    }

    /// Run `steps` steps, recording a ledger row (on the GPU) after every step that is a
    /// multiple of `record_every` (0: none). Returns the rows, read back at the end.
    pub fn advance(&mut self, steps: u64, record_every: u64) -> Result<Vec<LedgerRow>, KernelError> {
        let pipes = self.pipes.clone();
        let p = &pipes.by_name;
        let (n, hsize) = (self.n, self.hsize);
        let mut done = 0;
        let mut rows = Vec::new();
        while done < steps {
            let batch = (steps - done).min(STEPS_PER_SUBMIT);
            let mut enc = self.gpu.inner.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc
                    .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("steps"), timestamp_writes: None });
                pass.set_bind_group(0, &self.buf.bind, &[]);
                for _ in 0..batch {
                    Self::dispatch(&mut pass, &p["predict"], n);
                    Self::dispatch(&mut pass, &p["grid_clear"], hsize);
                    Self::dispatch(&mut pass, &p["grid_insert"], n);
                    Self::dispatch(&mut pass, &p["cand_build"], n);
                    Self::dispatch(&mut pass, &p["form"], n);
                    Self::dispatch(&mut pass, &p["contacts"], n * S);
                    Self::dispatch(&mut pass, &p["rev_build"], n);
                    Self::dispatch(&mut pass, &p["correct"], n);
                    pass.set_pipeline(&p["finish"]);
                    pass.dispatch_workgroups(1, 1, 1);
                    self.step_count += 1;
                    if record_every > 0 && self.step_count.is_multiple_of(record_every) {
                        self.encode_ledger(&mut pass);
                        self.pending_rows.push(self.step_count);
                    }
                }
            }
            self.gpu.inner.queue.submit([enc.finish()]);
            done += batch;
            if self.pending_rows.len() + STEPS_PER_SUBMIT as usize > LEDGER_CAP as usize {
                rows.extend(self.read_rows()?);
            }
        }
        self.time += steps as f64 * self.dt;
        self.check()?;
        rows.extend(self.read_rows()?);
        Ok(rows)
    }

    fn ctl(&self) -> Result<[u32; NCTL], KernelError> {
        let b = self.gpu.read(&self.buf.ctl, 0, (NCTL * 4) as u64)?;
        let mut out = [0u32; NCTL];
        for (k, c) in b.chunks_exact(4).enumerate() {
            out[k] = u32::from_le_bytes(c.try_into().unwrap());
        }
        Ok(out)
    }

    /// Read the control words back; the errors the passes flag, as the CPU backend
    /// reports them.
    fn check(&mut self) -> Result<(), KernelError> {
        let c = self.ctl()?;
        self.ctl_seen = c;
        if c[C_ERR_NONFINITE] != 0 {
            return Err(KernelError::NonFinite {
                step: self.step_count - c[C_STEP] as u64 + c[C_ERR_NONFINITE] as u64,
                what: "positions".into(),
            });
        }
        if c[C_ERR_SLOTS] != 0 {
            return Err(KernelError::ContactOverflow {
                particle: c[C_ERR_SLOTS] as usize - 1,
                slots: S,
                step: self.step_count - c[C_STEP] as u64 + c[C_ERR_SLOT_STEP] as u64,
            });
        }
        if c[C_ERR_CAND] != 0 {
            return Err(gpu_error(format!(
                "monomer {} has more than {CANDIDATE_CAP} neighbours within 2.2 r (denser than equal spheres allow: \
                 overlapping input?)",
                c[C_ERR_CAND] - 1
            )));
        }
        if c[C_ERR_BUCKET] != 0 {
            return Err(gpu_error(format!(
                "more than {BUCKET_CAP} monomers fell into one hash-grid cell (overlapping input?)"
            )));
        }
        Ok(())
    }

    /// The first step (counted from this sim's start) with a contact across the split,
    /// as of the end of the last `advance` (no read-back of its own).
    pub fn touched_step(&self) -> Option<u64> {
        let c = &self.ctl_seen;
        (c[C_TOUCH] != EMPTY).then(|| self.step_count - c[C_STEP] as u64 + c[C_TOUCH] as u64)
    }

    fn read_rows(&mut self) -> Result<Vec<LedgerRow>, KernelError> {
        if self.pending_rows.is_empty() {
            return Ok(Vec::new());
        }
        let (pb, _) = self.precision.sizes();
        let k = self.pending_rows.len();
        let raw = self.gpu.read(&self.buf.led, (self.l_rows * pb) as u64, (k * ROW * pb) as u64)?;
        let vals = from_bytes(&raw, pb);
        let pending = std::mem::take(&mut self.pending_rows);
        let rows = pending
            .into_iter()
            .enumerate()
            .map(|(r, step)| {
                let v = &vals[r * ROW..(r + 1) * ROW];
                let u = v[2] + v[3] + v[4] + v[5];
                let d: f64 = v[6..12].iter().sum();
                LedgerRow {
                    step,
                    time_s: self.time_at(step),
                    e_kin: v[0],
                    e_rot: v[1],
                    u_normal: v[2],
                    u_roll: v[3],
                    u_slide: v[4],
                    u_twist: v[5],
                    diss_contact: v[6],
                    diss_rolling: v[7],
                    diss_sliding: v[8],
                    diss_twisting: v[9],
                    diss_damping: v[10],
                    diss_wall: 0.0,
                    diss_viscous: v[11],
                    work_wall: 0.0,
                    e_total: v[0] + v[1] + u + d,
                    contacts: v[12].round() as usize,
                }
            })
            .collect();
        self.gpu.inner.queue.write_buffer(&self.buf.ctl, (C_ROWS * 4) as u64, &0u32.to_le_bytes());
        Ok(rows)
    }

    fn time_at(&self, step: u64) -> f64 {
        // `time` is advanced at the end of `advance`; rows inside it are behind.
        self.time + (step as f64 - self.step_count as f64) * self.dt
    }

    /// The ledger row of the current state (computed on the GPU).
    pub fn ledger_row(&mut self) -> Result<LedgerRow, KernelError> {
        let mut enc = self.gpu.inner.device.create_command_encoder(&Default::default());
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("ledger"), timestamp_writes: None });
            pass.set_bind_group(0, &self.buf.bind, &[]);
            self.encode_ledger(&mut pass);
        }
        self.gpu.inner.queue.submit([enc.finish()]);
        self.pending_rows.push(self.step_count);
        let mut rows = self.read_rows()?;
        Ok(rows.pop().expect("one row"))
    }

    /// Particle state read back: positions, velocities, angular velocities, orientations,
    /// forces, torques.
    pub fn state(&self) -> Result<State, KernelError> {
        let (pb, _) = self.precision.sizes();
        let n = self.n;
        let v = from_bytes(&self.gpu.read(&self.buf.ps, 0, (22 * n * pb) as u64)?, pb);
        let sec = |k: usize| -> Vec<V3> {
            (0..n).map(|p| V3::new(v[k * 3 * n + 3 * p], v[k * 3 * n + 3 * p + 1], v[k * 3 * n + 3 * p + 2])).collect()
        };
        let quat = (0..n)
            .map(|p| {
                let b = 18 * n + 4 * p;
                Quat::from_array([v[b], v[b + 1], v[b + 2], v[b + 3]])
            })
            .collect();
        Ok(State { pos: sec(0), vel: sec(1), omega: sec(2), force: sec(3), torque: sec(4), quat })
    }

    /// Current contact pairs (i < j), sorted.
    pub fn contact_pairs(&self) -> Result<Vec<(usize, usize)>, KernelError> {
        let raw = self.gpu.read(&self.buf.cj, 0, (self.n * S * 4) as u64)?;
        let mut pairs: Vec<(usize, usize)> = raw
            .chunks_exact(4)
            .enumerate()
            .filter_map(|(id, c)| {
                let j = u32::from_le_bytes(c.try_into().unwrap());
                (j != EMPTY).then_some((id / S, j as usize))
            })
            .collect();
        pairs.sort_unstable();
        Ok(pairs)
    }

    /// The current state as a scene that resumes this run (as `CpuSim::final_state`).
    pub fn final_state(&self, template: &Scene) -> Result<Scene, KernelError> {
        let st = self.state()?;
        let (_, rb) = self.precision.sizes();
        let ns = self.n * S;
        let partners = self.gpu.read(&self.buf.cj, 0, (ns * 4) as u64)?;
        let cs = from_bytes(&self.gpu.read(&self.buf.cs, 0, (ns * 12 * rb) as u64)?, rb);
        let mut s = template.clone();
        s.particles = scene::Particles {
            positions_m: st.pos.iter().map(|v| v.to_array()).collect(),
            velocities_m_s: st.vel.iter().map(|v| v.to_array()).collect(),
            angular_velocities_rad_s: st.omega.iter().map(|v| v.to_array()).collect(),
            orientations: st.quat.iter().map(|q| q.normalized().to_array()).collect(),
            forces_n: st.force.iter().map(|v| v.to_array()).collect(),
            torques_n_m: st.torque.iter().map(|v| v.to_array()).collect(),
        };
        let mut list = Vec::new();
        for (id, c) in partners.chunks_exact(4).enumerate() {
            let j = u32::from_le_bytes(c.try_into().unwrap());
            if j == EMPTY {
                continue;
            }
            let b = id * 12;
            list.push(scene::ContactSpec {
                i: id / S,
                j: j as usize,
                n1: Some([cs[b], cs[b + 1], cs[b + 2]]),
                n2: Some([cs[b + 3], cs[b + 4], cs[b + 5]]),
                twist_rad: cs[b + 6],
                delta_prev_m: Some(cs[b + 7]),
                normal_prev: Some([cs[b + 8], cs[b + 9], cs[b + 10]]),
            });
        }
        list.sort_unstable_by_key(|c| (c.i, c.j));
        s.initial_contacts = InitialContacts::List(list);
        s.start_time_s = self.time;
        Ok(s)
    }
}

/// Particle state read back from the GPU.
pub struct State {
    pub pos: Vec<V3>,
    pub vel: Vec<V3>,
    pub omega: Vec<V3>,
    pub quat: Vec<Quat>,
    pub force: Vec<V3>,
    pub torque: Vec<V3>,
}
