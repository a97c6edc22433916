//! The shader composed per scene: a header of constants (precision types, the
//! material's contact constants, dt, the effect set), the contact laws
//! (`laws/contact.wgsl`) and the passes (`step.wgsl`); and the test entry that
//! evaluates the laws' WGSL twins (`laws/twins.wgsl`).

use super::adapter::gpu_error;
use super::{from_bytes, to_bytes, Gpu, ModeLayout, Precision, BUCKET_CAP, CANDIDATE_CAP};
use crate::material::Derived;
use crate::model::{Damping, Law, Model};
use crate::neighbours::{cutoff, SKIN};
use crate::{KernelError, CONTACT_SLOTS as S};

/// The composed shader source for a scene's effect set, precision, constants and its
/// number of walls (0: the wall code is a constant-false branch, as a law that is off).
pub fn source(derived: &Derived, model: &Model, dt: f64, precision: Precision, walls: usize) -> String {
    let wall_consts = format!(
        "const WALLS: bool = {};\nconst NW: u32 = {walls}u;\n// Accumulators per particle in `acc`.\nconst PA: u32 = {}u;\n",
        walls > 0,
        super::particle_accumulators(walls)
    );
    format!(
        "{}{wall_consts}\n{}\n{}",
        header(derived, model, dt, precision),
        include_str!("../laws/contact.wgsl"),
        include_str!("step.wgsl")
    )
}

/// The constants every composed source starts with.
fn header(derived: &Derived, model: &Model, dt: f64, precision: Precision) -> String {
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
    let cutoff = cutoff(radius);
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
    // The monomer–wall contact's constants (reduced radius r, docs/physics.md §6).
    let w = &derived.wall;
    c("W_REDUCED_RADIUS", w.reduced_radius);
    c("W_DELTA0", w.delta0);
    c("W_DELTA_C", w.delta_c);
    c("W_F_C", w.f_c);
    c("W_A0", w.a0);
    c("W_K_SLIDE", w.k_slide);
    c("W_K_ROLL", w.k_roll);
    c("W_K_TWIST", w.k_twist);
    c("W_CRIT_SLIDE", w.crit_slide);
    c("W_CRIT_ROLL", w.crit_roll);
    c("W_CRIT_TWIST", w.crit_twist);
    c("W_VISCOELASTIC_C", w.viscoelastic_c);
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
    c("MAX_FINITE", if precision.sizes().0 == 8 { f64::MAX } else { f32::MAX as f64 });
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
    model: &Model,
    precision: Precision,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    eval_twin_entry(gpu, derived, model, precision, "twins", 12, inputs)
}

/// Evaluate the twin of `laws::pair_contact_flat` (`twin_pair`) at dt = 3e-10 s: 32
/// inputs and 32 outputs per case. For the tests.
pub fn eval_pair_twin(
    gpu: &Gpu,
    derived: &Derived,
    model: &Model,
    precision: Precision,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    eval_twin_entry(gpu, derived, model, precision, "twin_pair", 32, inputs)
}

/// Evaluate the twin of `laws::wall_contact_flat` (`twin_wall`) at dt = 3e-10 s: 25
/// inputs and 25 outputs per case. For the tests.
pub fn eval_wall_twin(
    gpu: &Gpu,
    derived: &Derived,
    model: &Model,
    precision: Precision,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    eval_twin_entry(gpu, derived, model, precision, "twin_wall", 25, inputs)
}

fn eval_twin_entry(
    gpu: &Gpu,
    derived: &Derived,
    model: &Model,
    precision: Precision,
    entry: &str,
    stride: usize,
    inputs: &[f64],
) -> Result<Vec<f64>, KernelError> {
    let src = format!(
        "{}\n{}\n{}",
        header(derived, model, 3e-10, precision),
        include_str!("../laws/contact.wgsl"),
        include_str!("../laws/twins.wgsl")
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
