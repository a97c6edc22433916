//! `bouncemap`: bouncing maps of colliding dust aggregates (Seizinger & Kley 2013). The
//! commands' code, shared by the `bouncemap` binary (src/main.rs) and the benches'
//! `bouncemap-bench` (bench/main.rs).

pub mod aggregates;
pub mod backend;
pub mod collide;
pub mod estimate;
pub mod harness;
pub mod progress;
pub mod reproduce;
pub mod simulate;
pub mod slurm;
pub mod sweeps;

use anyhow::Result;

/// A `--material` argument: a built-in's name (`silicate`, `ice`, `ice_gundlach2015`) or
/// the path of a JSON file holding a material object (docs/scene-format.md), checked as
/// a sweep's is; an error names the flag and the allowed names.
pub fn material_arg(flag: &str, value: &str) -> Result<kernel::Material> {
    use anyhow::Context;
    if let Ok(b) = value.parse::<wire::vocab::SweepMaterial>() {
        return Ok(b.material());
    }
    let path = std::path::Path::new(value);
    if !path.exists() {
        anyhow::bail!(
            "{flag} {value:?}: neither a built-in material ({}) nor a file holding a material object",
            wire::vocab::SweepMaterial::ALL.map(|b| b.name()).join(", ")
        );
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("{flag} {}", path.display()))?;
    let m: kernel::Material =
        serde_json::from_str(&text).with_context(|| format!("{flag} {}: a material object", path.display()))?;
    wire::provenance::check_choice(&m).map_err(|(f, e)| anyhow::anyhow!("{flag} {}: {f}: {e}", path.display()))?;
    Ok(m)
}

pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        anyhow::ensure!(t >= 1, "--threads must be >= 1");
        b = b.num_threads(t);
    }
    Ok(b.build()?)
}

/// What every binary sets before it starts a thread:
/// - lavapipe (the CPU Vulkan driver) runs inline, 10× faster for the step's small
///   dispatches, unless the user chose (`kernel::gpu::LAVAPIPE_ENV`);
/// - the CPU contact pass's instruction set (`kernel::simd`): the best this machine has,
///   unless `BOUNCEMAP_SIMD` names one. Every path gives the same bits.
pub fn set_up_process() -> Result<(), String> {
    let (k, v) = kernel::gpu::LAVAPIPE_ENV;
    if std::env::var_os(k).is_none() {
        std::env::set_var(k, v);
    }
    if let Ok(name) = std::env::var("BOUNCEMAP_SIMD") {
        kernel::simd::SimdPath::parse(&name).and_then(kernel::simd::set_default).map_err(|e| e.to_string())?;
    }
    Ok(())
}
