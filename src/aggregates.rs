//! `bouncemap generate | inspect | export`: aggregate files at the edge of the kernel.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use kernel::aggregate::{bam, cpe, format, Aggregate};
use kernel::builders::equilibrium_distance;
use kernel::Material;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Method {
    /// Hexagonal close packing with random extraction.
    Cpe,
    /// Ballistic aggregation with migration.
    Bam,
    /// Random ballistic deposition cake, static compaction, sphere cut out.
    Sc,
}

#[derive(Args, Debug)]
pub struct GenerateArgs {
    pub method: Method,
    /// Outer diameter of the aggregate (µm), in (0, 200].
    #[arg(long)]
    pub diameter_um: f64,
    /// Target volume filling factor. CPE: below the full packing's; BAM: within the
    /// reachable range of the migration; SC: at most 0.58.
    #[arg(long)]
    pub filling_factor: Option<f64>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// BAM: where a migrating monomer goes.
    #[arg(long, default_value = "shortest")]
    pub migration: bam::Migration,
    /// BAM: p1,p2 (alternative to --filling-factor).
    #[arg(long, value_delimiter = ',')]
    pub migration_probabilities: Option<Vec<f64>>,
    #[arg(long)]
    pub out: PathBuf,
}

/// The structure of an aggregate and how it was made (the JSON that `generate` and
/// `inspect` print).
#[derive(Serialize)]
pub struct Summary {
    #[serde(flatten)]
    pub structure: kernel::aggregate::Structure,
    pub method: String,
    pub seed: u64,
    pub diameter_um: f64,
    pub parameters: serde_json::Value,
}

pub fn summary(agg: &Aggregate) -> Summary {
    Summary {
        structure: agg.structure(),
        method: agg.provenance.method.clone(),
        seed: agg.provenance.seed,
        diameter_um: agg.provenance.diameter_um,
        parameters: agg.provenance.parameters.clone(),
    }
}

/// Build an aggregate from command-line style arguments (also used by generator specs).
pub fn build(a: &GenerateArgs) -> Result<Aggregate> {
    if !(a.diameter_um.is_finite() && a.diameter_um > 0.0 && a.diameter_um <= 200.0) {
        bail!("--diameter-um must lie in (0, 200], got {}", a.diameter_um);
    }
    let m = Material::silicate();
    let (r, d_eq) = (m.radius_m, equilibrium_distance(&m));
    let diameter_m = a.diameter_um * 1e-6;
    if diameter_m < 4.0 * r {
        bail!("--diameter-um {} is smaller than two monomers ({} µm)", a.diameter_um, 4.0 * r * 1e6);
    }
    if let Some(phi) = a.filling_factor {
        if !(phi.is_finite() && phi > 0.0 && phi < 1.0) {
            bail!("--filling-factor must lie in (0, 1), got {phi}");
        }
    }
    match a.method {
        Method::Cpe => {
            if a.migration_probabilities.is_some() {
                bail!("--migration-probabilities apply to bam only");
            }
            let full = cpe::generate(r, d_eq, diameter_m, None, a.seed);
            let max_phi = full.structure().filling_factor;
            match a.filling_factor {
                None => Ok(full),
                Some(phi) if phi > max_phi => bail!(
                    "--filling-factor {phi} exceeds the full hexagonal packing of a {} µm sphere ({max_phi:.4}); allowed (0, {max_phi:.4}]",
                    a.diameter_um
                ),
                Some(phi) => Ok(cpe::generate(r, d_eq, diameter_m, Some(phi), a.seed)),
            }
        }
        Method::Bam => {
            let (p1, p2) = match (&a.migration_probabilities, a.filling_factor) {
                (Some(_), Some(_)) => {
                    bail!("--filling-factor and --migration-probabilities are alternatives: give one")
                }
                (None, None) => bail!("bam needs --filling-factor or --migration-probabilities P1,P2"),
                (Some(p), None) => {
                    if p.len() != 2 || p.iter().any(|x| !(0.0..=1.0).contains(x)) {
                        bail!("--migration-probabilities must be two numbers in [0, 1], got {p:?}");
                    }
                    (p[0], p[1])
                }
                (None, Some(phi)) => {
                    match bam::search_probabilities(r, d_eq, phi, a.migration, diameter_m, a.seed, 30e-6) {
                        Ok(p) => p,
                        Err((lo, hi)) => bail!(
                            "--filling-factor {phi} is out of reach of {:?} migration: allowed [{lo:.3}, {hi:.3}] (use center migration for denser aggregates)",
                            a.migration
                        ),
                    }
                }
            };
            let params = bam::BamParams { p1, p2, migration: a.migration, diameter_m, seed: a.seed };
            let (mut agg, _) = bam::generate(r, d_eq, params);
            if let Some(phi) = a.filling_factor {
                agg.provenance.parameters["filling_factor_target"] = serde_json::json!(phi);
            }
            Ok(agg)
        }
        Method::Sc => {
            let phi = a.filling_factor.context("sc needs --filling-factor")?;
            if phi > kernel::aggregate::rbd::MAX_FILLING_FACTOR {
                bail!("--filling-factor {phi} is beyond what static compaction can relax (≈ 0.58, near random close packing); allowed (0.15, 0.58]");
            }
            bail!(
                "static compaction (sc) is not built yet: the RBD cake exists (kernel::aggregate::rbd), the compaction between walls does not; use cpe or bam"
            );
        }
    }
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    let t0 = Instant::now();
    let agg = build(&a)?;
    write(&agg, &a.out)?;
    let mut v = serde_json::to_value(summary(&agg))?;
    v["generation_time_s"] = serde_json::json!(t0.elapsed().as_secs_f64());
    v["file"] = serde_json::json!(a.out.display().to_string());
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

pub fn write(agg: &Aggregate, path: &Path) -> Result<()> {
    std::fs::write(path, format::to_bytes(agg)).with_context(|| format!("writing {}", path.display()))
}

pub fn read(path: &Path) -> Result<Aggregate> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    format::from_bytes(&bytes).with_context(|| format!("aggregate {}", path.display()))
}

pub fn inspect(path: &Path) -> Result<()> {
    let agg = read(path)?;
    println!("{}", serde_json::to_string_pretty(&summary(&agg))?);
    Ok(())
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ExportFormat {
    Json,
    Xyz,
}

pub fn export(path: &Path, fmt: ExportFormat, out: Option<PathBuf>) -> Result<()> {
    let agg = read(path)?;
    let text = match fmt {
        ExportFormat::Json => format::to_json(&agg),
        ExportFormat::Xyz => format::to_xyz(&agg),
    };
    match out {
        Some(p) => std::fs::write(&p, text).with_context(|| format!("writing {}", p.display())),
        None => {
            use std::io::Write;
            match std::io::stdout().write_all(text.as_bytes()) {
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                r => r.context("writing to stdout"),
            }
        }
    }
}
