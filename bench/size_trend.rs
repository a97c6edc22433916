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
    /// Where the mean γ of the decided collisions that do not bounce first drops below
    /// `MASS_LOSS_GAMMA` (of the velocities run, grid and bisection): the end of the map's
    /// green, where the paper's colour scale leaves sticking. `leading_below` is unused.
    #[serde(default)]
    pub mass_loss: Option<Onset>,
    pub low: Low,
    pub collisions: Vec<Collision>,
    /// The wall time of the collisions this row ran (not those kept from another row).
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

/// The mean γ below which a velocity counts as losing mass (`Row::mass_loss`): 0.9, a
/// tenth of the pair's mass gone from the largest body, well past the scatter of γ at
/// low speed (≥ 0.96 at 2 m/s for every size here but 6 µm).
pub const MASS_LOSS_GAMMA: f64 = 0.9;

/// The bracket of the mean γ first dropping below `MASS_LOSS_GAMMA`, over the velocities
/// these collisions were run at.
fn mass_loss(collisions: &[Collision]) -> Option<Onset> {
    let mut vs: Vec<f64> = collisions.iter().map(|c| c.velocity_m_s).collect();
    vs.sort_by(f64::total_cmp);
    vs.dedup();
    // A bounce's γ of ½ loses no mass: the mean is over the other decided collisions, and
    // a velocity where all bounce (or none is decided) has none.
    let mean = |v: f64| {
        let g: Vec<f64> = collisions
            .iter()
            .filter(|c| c.velocity_m_s == v && matches!(c.outcome, Outcome::Sticking | Outcome::Fragmentation))
            .map(|c| c.gamma)
            .collect();
        (!g.is_empty()).then(|| g.iter().sum::<f64>() / g.len() as f64)
    };
    let with: Vec<(f64, f64)> = vs.iter().filter_map(|&v| mean(v).map(|m| (v, m))).collect();
    let first = with.iter().position(|&(_, m)| m < MASS_LOSS_GAMMA)?;
    Some(Onset { below_m_s: first.checked_sub(1).map(|k| with[k].0), at_m_s: Some(with[first].0), leading_below: None })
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
            // The same aggregates (kind, size, φ definition) ...
            let pair =
                |r: &Row| r.kind == *kind && r.diameter_um == d && r.filling_factor_definition == args.definition;
            // ... on the same grid.
            let same = |r: &Row| {
                pair(r)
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
                    .filter(|r| pair(r) && r.orientations >= args.orientations)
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
    for r in &mut out.rows {
        r.mass_loss = mass_loss(&r.collisions);
    }
    write_atomic(&json, &serde_json::to_vec_pretty(&out)?)?;
    print!("{}", table(&out.rows, &velocities, args));
    println!("wrote {}", json.display());
    Ok(())
}

/// The rows of this run's grid as a Markdown table (BENCHMARKS.md's).
fn table(rows: &[Row], velocities: &[f64], args: &Args) -> String {
    let bracket = |o: &Option<Onset>| match o.as_ref().map(|o| (o.below_m_s, o.at_m_s)) {
        Some((Some(b), Some(a))) => format!("{b:.2}–{a:.2}"),
        Some((None, Some(a))) => format!("< {a:.2}"),
        Some((Some(b), None)) => format!("> {b:.2}"),
        _ => "-".into(),
    };
    let mut out = format!(
        "| kind | D (µm) | monomers | mean γ < {MASS_LOSS_GAMMA} from (m/s) | fragmentation leads from (m/s) | below it | bouncing at v ≤ {} m/s (95 %) | wall of the collisions it ran (s) |\n|---|---|---|---|---|---|---|---|\n",
        args.low_max_m_s
    );
    let mut mine: Vec<&Row> = rows.iter().filter(|r| r.velocities_m_s == velocities).collect();
    mine.sort_by(|a, b| (a.kind.method, a.diameter_um).partial_cmp(&(b.kind.method, b.diameter_um)).unwrap());
    for r in mine {
        out.push_str(&format!(
            "| {} φ {} | {} | {}+{} | {} | {} | {} | {}/{} ({:.2}–{:.2}) | {:.0} |\n",
            name(&r.kind),
            r.kind.filling_factor,
            r.diameter_um,
            r.monomers[0],
            r.monomers[1],
            bracket(&r.mass_loss),
            bracket(&Some(r.onset.clone())),
            r.onset.leading_below.map(|o| o.name()).unwrap_or("-"),
            r.low.bouncing.count,
            r.low.decided,
            r.low.bouncing.low,
            r.low.bouncing.high,
            r.wall_s,
        ));
    }
    out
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
        mass_loss: mass_loss(&collisions),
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
    fn mass_loss_is_bracketed_where_the_mean_gamma_first_drops_below_its_line() {
        let c = |v: f64, o: usize, gamma: f64| Collision {
            velocity_m_s: v,
            orientation: o,
            outcome: Outcome::Sticking,
            gamma,
            gamma2: 0.0,
            energy_error_rel: 0.0,
            dt_s: 3e-10,
        };
        let mut bounce = c(0.5, 0, 0.5);
        bounce.outcome = Outcome::Bouncing;
        let runs =
            [bounce, c(1.0, 0, 1.0), c(1.0, 1, 0.95), c(2.0, 0, 0.95), c(2.0, 1, 0.8), c(4.0, 0, 0.5), c(4.0, 1, 0.5)];
        let m = mass_loss(&runs).unwrap();
        assert_eq!((m.below_m_s, m.at_m_s), (Some(1.0), Some(2.0)), "mean 0.875 at 2 m/s; a bounce loses nothing");
        assert_eq!(mass_loss(&runs[..3]).map(|m| m.at_m_s), None, "never below");
        let m = mass_loss(&runs[5..]).unwrap();
        assert_eq!((m.below_m_s, m.at_m_s), (None, Some(4.0)), "already below at the lowest");
    }

    #[test]
    fn kinds_parse_and_refuse_naming_the_part() {
        assert_eq!("bam:0.3".parse::<Kind>().unwrap(), Kind { method: Method::Bam, filling_factor: 0.3 });
        assert!("cpe".parse::<Kind>().unwrap_err().contains("METHOD:PHI"));
        assert!("xyz:0.3".parse::<Kind>().unwrap_err().contains("xyz"));
        assert!("cpe:1.5".parse::<Kind>().unwrap_err().contains("(0, 1)"));
    }
}
