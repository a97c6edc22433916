//! `bench size-trend` (issue 40): what aggregate size does to the outcomes, measured on
//! this machine. For each kind (a generator and a filling factor) and each diameter: equal
//! pairs (seeds 1 and 2), head-on, at the runner's random orientations (seeds o + 1), over
//! a velocity grid, each collision under the runner's default step plan (the energy
//! tolerance's verdict, its default maximum time 4 (R₁ + R₂)/v). Then the onset of
//! fragmentation is bisected in log v between the grid's last velocity where
//! fragmentation does not lead and its first where it does. Reported per row:
//!
//! - `onset`: the velocity bracket [below, at] of fragmentation becoming the leading
//!   outcome (of the decided orientations), and what led just below it — the paper's
//!   sticking → fragmentation velocity v_s→f where that is sticking;
//! - `low`: the bouncing share of the decided collisions at v ≤ `--low-max-m-s`, with its
//!   95 % Wilson interval.
//!
//! Rows are written to `<prefix>.json` as each finishes (smallest sizes first), and a run
//! that finds the file resumes: rows it already has (same kind, size, grid, orientations,
//! bisection) are kept, and the collisions of rows on another grid are not run again. `examples/bench/plot_size_trend.py` draws the figure.

use super::refine::{Cells, Run};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use wire::map::Share;
use wire::{Method, Outcome, PhiDefinition};

/// One kind of aggregate: `cpe:0.5` (generator and φ).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Kind {
    pub method: Method,
    pub filling_factor: f64,
}

impl std::str::FromStr for Kind {
    type Err = String;
    fn from_str(s: &str) -> Result<Kind, String> {
        let (m, phi) = s.split_once(':').ok_or_else(|| format!("`{s}`: a kind is METHOD:PHI, e.g. cpe:0.5"))?;
        let method: Method = m.parse().map_err(|e| format!("{e}"))?;
        let filling_factor: f64 = phi.parse().map_err(|_| format!("`{phi}`: the filling factor is a number"))?;
        if !(filling_factor > 0.0 && filling_factor < 1.0) {
            return Err(format!("`{phi}`: the filling factor lies in (0, 1)"));
        }
        Ok(Kind { method, filling_factor })
    }
}

/// One collision of a row.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Collision {
    pub velocity_m_s: f64,
    pub orientation: usize,
    pub outcome: Outcome,
    pub gamma: f64,
    pub gamma2: f64,
    pub energy_error_rel: f64,
    pub dt_s: f64,
}

/// Fragmentation's onset: it leads at `at_m_s` and not at `below_m_s` (None: it leads
/// at the grid's lowest velocity; `at_m_s` None: it leads nowhere on the grid).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Onset {
    pub below_m_s: Option<f64>,
    pub at_m_s: Option<f64>,
    /// The leading outcome at `below_m_s` (None: a tie or nothing decided).
    pub leading_below: Option<Outcome>,
}

/// Bouncing at low speed: of the decided collisions at v ≤ `max_m_s`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Low {
    pub max_m_s: f64,
    pub decided: usize,
    pub undecided: usize,
    pub bouncing: Share,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Row {
    pub kind: Kind,
    pub filling_factor_definition: PhiDefinition,
    pub diameter_um: f64,
    pub monomers: [usize; 2],
    pub velocities_m_s: Vec<f64>,
    pub orientations: usize,
    pub bisect: u32,
    pub onset: Onset,
    pub low: Low,
    pub collisions: Vec<Collision>,
    pub wall_s: f64,
}

#[derive(Serialize, Deserialize)]
struct Out {
    machine: String,
    command: String,
    rows: Vec<Row>,
}

pub struct Args {
    pub sizes_um: Vec<f64>,
    pub kinds: Vec<Kind>,
    pub definition: PhiDefinition,
    pub velocities_m_s: Vec<f64>,
    pub orientations: usize,
    pub bisect: u32,
    pub low_max_m_s: f64,
    pub out_prefix: PathBuf,
}

/// The leading decided outcome of these runs (None on a tie or none decided).
fn leading(runs: &[Run]) -> Option<Outcome> {
    let mut c = [0usize; 3];
    for r in runs {
        if let Some(k) = wire::refine::slot(r.outcome) {
            c[k] += 1;
        }
    }
    let m = *c.iter().max().unwrap();
    if m == 0 || c.iter().filter(|&&k| k == m).count() > 1 {
        return None;
    }
    Some([Outcome::Sticking, Outcome::Bouncing, Outcome::Fragmentation][c.iter().position(|&k| k == m).unwrap()])
}

pub fn run(args: &Args) -> Result<()> {
    if args.velocities_m_s.is_empty() || args.velocities_m_s.iter().any(|v| v.is_nan() || *v <= 0.0) {
        bail!("--velocities-m-s: at least one, each > 0");
    }
    if args.orientations == 0 {
        bail!("--orientations: at least 1");
    }
    let mut velocities = args.velocities_m_s.clone();
    velocities.sort_by(f64::total_cmp);
    velocities.dedup();
    let json = path_with(&args.out_prefix, "json");
    let mut out = match std::fs::read(&json) {
        Ok(bytes) => serde_json::from_slice::<Out>(&bytes)
            .with_context(|| format!("{}: not a size-trend file", json.display()))?,
        Err(_) => Out { machine: String::new(), command: String::new(), rows: Vec::new() },
    };
    out.machine = machine();
    out.command = std::env::args().collect::<Vec<_>>().join(" ");
    let mut sizes = args.sizes_um.clone();
    sizes.sort_by(f64::total_cmp);
    let total = sizes.len() * args.kinds.len();
    let mut bar = bouncemap::progress::Progress::new(total as u64, "rows", "bench size-trend");
    let mut done = 0u64;
    for &d in &sizes {
        for kind in &args.kinds {
            bar.set(done, format!("{} {d} µm φ {}", name(kind), kind.filling_factor));
            let same = |r: &Row| {
                r.kind == *kind
                    && r.diameter_um == d
                    && r.filling_factor_definition == args.definition
                    && r.velocities_m_s == velocities
                    && r.orientations == args.orientations
                    && r.bisect == args.bisect
                    && r.low.max_m_s == args.low_max_m_s
            };
            if let Some(r) = out.rows.iter().find(|r| same(r)) {
                eprintln!("{} {d} µm φ {}: kept from {}", name(&r.kind), r.kind.filling_factor, json.display());
            } else {
                // The same aggregates' collisions on another grid: kept, not run again.
                let before: Vec<Collision> = out
                    .rows
                    .iter()
                    .filter(|r| r.kind == *kind && r.diameter_um == d && r.filling_factor_definition == args.definition)
                    .filter(|r| r.orientations >= args.orientations)
                    .flat_map(|r| r.collisions.iter().cloned())
                    .collect();
                let row = one(args, kind, d, &velocities, &before)?;
                print_row(&row);
                out.rows.retain(|r| !same(r));
                out.rows.push(row);
                write_atomic(&json, &serde_json::to_vec_pretty(&out)?)?;
            }
            done += 1;
            bar.set(done, String::new());
        }
    }
    bar.finish(format!("{} rows", out.rows.len()));
    println!("wrote {}", json.display());
    Ok(())
}

fn name(k: &Kind) -> String {
    k.method.name().to_uppercase()
}

fn print_row(r: &Row) {
    let onset = match (&r.onset.below_m_s, &r.onset.at_m_s) {
        (Some(b), Some(a)) => format!("fragmentation from {b:.3}–{a:.3} m/s (below: {:?})", r.onset.leading_below),
        (None, Some(a)) => format!("fragmentation already at {a} m/s"),
        (Some(b), None) => format!("no fragmentation up to {b} m/s"),
        (None, None) => "no decided onset".into(),
    };
    println!(
        "{} {} µm φ {} ({}+{} monomers): {onset}; bouncing at v ≤ {} m/s {}/{} (95 % {:.2}–{:.2}), {} undecided; {:.0} s",
        name(&r.kind),
        r.diameter_um,
        r.kind.filling_factor,
        r.monomers[0],
        r.monomers[1],
        r.low.max_m_s,
        r.low.bouncing.count,
        r.low.decided,
        r.low.bouncing.low,
        r.low.bouncing.high,
        r.low.undecided,
        r.wall_s
    );
}

/// One row: the grid, then the bisection.
fn one(args: &Args, kind: &Kind, d: f64, velocities: &[f64], before: &[Collision]) -> Result<Row> {
    let t0 = Instant::now();
    let phi = kind.filling_factor;
    let cells = Cells::on(kernel::Backend::Cpu, d, f64::INFINITY, wire::sweep::DEFAULT_DT_S)
        .with_tolerance(wire::accuracy::DEFAULT_ENERGY_TOLERANCE)
        .random()
        .kind(kind.method, args.definition);
    let monomers = cells.monomers(phi).with_context(|| format!("{} {d} µm φ {phi}", name(kind)))?;
    for c in before.iter().filter(|c| c.orientation < args.orientations) {
        let run = Run {
            gamma: c.gamma,
            gamma2: c.gamma2,
            outcome: c.outcome,
            energy_error_rel: c.energy_error_rel,
            dt_s: c.dt_s,
            rejected: 0,
        };
        cells.seed(phi, c.velocity_m_s, c.orientation, run);
    }
    let at = |v: f64| -> Result<Vec<Run>> {
        let points: Vec<_> = (0..args.orientations).map(|o| (phi, v, o)).collect();
        cells.run_oriented(&points)?;
        Ok((0..args.orientations).map(|o| cells.get_oriented(phi, v, o)).collect())
    };
    let mut ran: Vec<f64> = Vec::new();
    // The grid at once (both cores busy), then the bisection's points one at a time.
    let grid: Vec<_> = velocities.iter().flat_map(|&v| (0..args.orientations).map(move |o| (phi, v, o))).collect();
    cells.run_oriented(&grid)?;
    ran.extend(velocities);
    let frag = |runs: &[Run]| leading(runs) == Some(Outcome::Fragmentation);
    let first = velocities.iter().position(|&v| frag(&at(v).unwrap_or_default()));
    let (mut below, mut above) = match first {
        Some(0) => (None, Some(velocities[0])),
        Some(i) => (Some(velocities[i - 1]), Some(velocities[i])),
        None => (Some(*velocities.last().unwrap()), None),
    };
    if let (Some(_), Some(_)) = (below, above) {
        for _ in 0..args.bisect {
            let (b, a) = (below.unwrap(), above.unwrap());
            let m = (b * a).sqrt();
            ran.push(m);
            if frag(&at(m)?) {
                above = Some(m);
            } else {
                below = Some(m);
            }
        }
    }
    let leading_below = match below {
        Some(b) => leading(&at(b)?),
        None => None,
    };
    let (mut decided, mut undecided, mut bouncing) = (0, 0, 0);
    for &v in velocities.iter().filter(|&&v| v <= args.low_max_m_s) {
        for r in at(v)? {
            match wire::refine::slot(r.outcome) {
                Some(k) => {
                    decided += 1;
                    bouncing += usize::from(k == 1);
                }
                None => undecided += 1,
            }
        }
    }
    ran.sort_by(f64::total_cmp);
    let mut collisions = Vec::new();
    for &v in &ran {
        for (o, r) in at(v)?.into_iter().enumerate() {
            collisions.push(Collision {
                velocity_m_s: v,
                orientation: o,
                outcome: r.outcome,
                gamma: r.gamma,
                gamma2: r.gamma2,
                energy_error_rel: r.energy_error_rel,
                dt_s: r.dt_s,
            });
        }
    }
    Ok(Row {
        kind: kind.clone(),
        filling_factor_definition: args.definition,
        diameter_um: d,
        monomers,
        velocities_m_s: velocities.to_vec(),
        orientations: args.orientations,
        bisect: args.bisect,
        onset: Onset { below_m_s: below, at_m_s: above, leading_below },
        low: Low { max_m_s: args.low_max_m_s, decided, undecided, bouncing: Share::wilson(bouncing, decided) },
        collisions,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The CPU and its cores, as BENCHMARKS.md names machines.
fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    format!("{cpu}, {} threads (rayon)", rayon::current_num_threads())
}

fn path_with(prefix: &Path, ext: &str) -> PathBuf {
    let mut p = prefix.as_os_str().to_owned();
    p.push(".");
    p.push(ext);
    PathBuf::from(p)
}

/// Written whole or not at all: a killed run leaves the previous file.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path_with(path, "tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming onto {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_of(o: Outcome) -> Run {
        Run { gamma: 0.0, gamma2: 0.0, outcome: o, energy_error_rel: 0.0, dt_s: 0.0, rejected: 0 }
    }

    #[test]
    fn the_leading_outcome_ignores_undecided_and_refuses_ties() {
        use Outcome::*;
        let l = |os: &[Outcome]| leading(&os.iter().map(|&o| run_of(o)).collect::<Vec<_>>());
        assert_eq!(l(&[Fragmentation, Fragmentation, Bouncing]), Some(Fragmentation));
        assert_eq!(l(&[Fragmentation, Undecided, Undecided]), Some(Fragmentation));
        assert_eq!(l(&[Fragmentation, Bouncing]), None);
        assert_eq!(l(&[Undecided, Inaccurate]), None);
    }

    #[test]
    fn kinds_parse_and_refuse_naming_the_part() {
        assert_eq!("bam:0.3".parse::<Kind>().unwrap(), Kind { method: Method::Bam, filling_factor: 0.3 });
        assert!("cpe".parse::<Kind>().unwrap_err().contains("METHOD:PHI"));
        assert!("xyz:0.3".parse::<Kind>().unwrap_err().contains("xyz"));
        assert!("cpe:1.5".parse::<Kind>().unwrap_err().contains("(0, 1)"));
    }
}
