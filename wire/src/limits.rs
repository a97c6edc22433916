//! What a material allows, for the checks a sweep gets at submission: the coordinator
//! never links the kernel, so the bounds and the one lattice rule live here, and the
//! kernel uses them too (its CPE generator builds this lattice, its recipes check these
//! limits). Every bound takes the material's `Grain` (its monomer radius and lattice
//! spacing, from `Material`); a kernel test (`kernel/tests/limits.rs`) recomputes them
//! from the kernel's material model for every built-in material and compares.

use crate::provenance::Material;

/// What the bounds need of a material: its monomer radius r and the nearest-neighbour
/// distance of its CPE lattice (the pair's equilibrium distance 2r − δ0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grain {
    pub radius_m: f64,
    pub dnn_m: f64,
}

/// The paper's silicate monomer radius (m): the scale the generators' measured costs
/// and BAM's measured reach are in (`Grain::silicate_equivalent_um`).
const SILICATE_RADIUS_M: f64 = 0.6e-6;

impl Grain {
    pub fn of(m: &Material) -> Grain {
        Grain { radius_m: m.radius_m, dnn_m: m.equilibrium_distance_m() }
    }

    /// The paper's silicate.
    pub fn silicate() -> Grain {
        Grain::of(&Material::silicate())
    }

    /// The diameter (µm) of a silicate aggregate as many monomer radii across: what
    /// BAM's reach and the builds' costs, measured on silicate, are read at (geometry
    /// in units of r: a 2 µm ice aggregate, r = 0.1 µm, is a 12 µm silicate one).
    pub fn silicate_equivalent_um(self, diameter_um: f64) -> f64 {
        diameter_um * (SILICATE_RADIUS_M / self.radius_m)
    }

    /// The other way: the diameter (µm) in this material as many monomer radii across as
    /// a silicate aggregate of `silicate_um`.
    pub fn from_silicate_um(self, silicate_um: f64) -> f64 {
        silicate_um * (self.radius_m / SILICATE_RADIUS_M)
    }

    /// The smallest diameter (µm) with room for two monomers, 4r: every generator's
    /// bound (CPE's own is higher, `cpe_smallest_pair_diameter_um`).
    pub fn two_monomers_um(self) -> f64 {
        // In µm to 12 digits (4 · 0.1e-6 · 1e6 is 0.39999999999999997: messages print it).
        let um = 4.0 * self.radius_m * 1e6;
        (um * 1e12).round() / 1e12
    }
}

/// The material density (φ_core) static compaction starts above (an RBD cake is
/// 0.15–0.17) and relaxes up to (near random close packing, paper §3.3): the kernel's
/// `sc::MIN_FILLING_FACTOR` and `rbd::MAX_FILLING_FACTOR` are these.
pub const SC_CORE_FILLING_FACTOR: (f64, f64) = (0.2, 0.58);

/// The targets static compaction takes for a sphere of diameter `diameter_m` (monomer
/// radius `r`) by `def`: `SC_CORE_FILLING_FACTOR`, times (R/(R + r))³ for the outer φ
/// (the cut keeps centres within R = D/2, so its outer radius is about R + r). By
/// gyration or centres the cut's φ lies near φ_core. Estimates: a target inside that
/// the cake cannot reach is refused when the compaction finds it.
pub fn sc_filling_factor_range(diameter_m: f64, r: f64, def: crate::PhiDefinition) -> (f64, f64) {
    let big = 0.5 * diameter_m;
    let f = if def.is_outer() { (big / (big + r)).powi(3) } else { 1.0 };
    (SC_CORE_FILLING_FACTOR.0 * f, SC_CORE_FILLING_FACTOR.1 * f)
}

/// The sites of a hexagonal close packing (ABAB stacking along z, nearest-neighbour
/// distance `dnn`) whose centres lie within `radius` of the origin, in a fixed order;
/// the lattice axes are the frame's axes. CPE aggregates are this lattice (paper §3.1).
///
/// Each row (fixed `k`, `j`) visits only the `i` near the sphere's chord through it
/// (two lattice steps of margin beyond the chord's ends), each tested exactly as
/// before: the same sites in the same order as testing every `i` of the bounding box,
/// five times fewer tests for a large sphere (issue 30: validating 64 sizes of 200 µm).
pub fn hcp_sites(dnn: f64, radius: f64, mut site: impl FnMut([f64; 3])) {
    let h = dnn * (2.0f64 / 3.0).sqrt();
    let (a1, a2) = ([dnn, 0.0], [0.5 * dnn, 0.5 * 3f64.sqrt() * dnn]);
    let shift = [(a1[0] + a2[0]) / 3.0, (a1[1] + a2[1]) / 3.0];
    let nz = (radius / h).ceil() as i64 + 1;
    let nxy = (radius / dnn).ceil() as i64 * 2 + 2;
    let r2 = radius * radius;
    for k in -nz..=nz {
        let offset = if k.rem_euclid(2) == 1 { shift } else { [0.0, 0.0] };
        let z = k as f64 * h;
        for j in -nxy..=nxy {
            let y = a2[1] * j as f64 + offset[1];
            // x² ≥ 0 and rounding is monotone: no site of this row when y² + z² > r²
            // (or the radius is NaN).
            let rest = r2 - (y * y + z * z);
            if rest.is_nan() || rest < 0.0 {
                continue;
            }
            let (half, x0) = (rest.sqrt(), a2[0] * j as f64 + offset[0]);
            let lo = (((-half - x0) / a1[0]).floor() as i64 - 2).max(-nxy);
            let hi = (((half - x0) / a1[0]).ceil() as i64 + 2).min(nxy);
            for i in lo..=hi {
                let p = [
                    a1[0] * i as f64 + a2[0] * j as f64 + offset[0],
                    a1[1] * i as f64 + a2[1] * j as f64 + offset[1],
                    z,
                ];
                if p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= r2 {
                    site(p);
                }
            }
        }
    }
}

/// What the packing bounds need of a full CPE packing: its site count, centre of mass,
/// the farthest centre from it and the mean squared distance (for the gyration φ).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Packing {
    n: usize,
    /// The farthest centre from the centre of mass.
    far: f64,
    mean_d2: f64,
}

thread_local! {
    /// Packings this thread computed (each two passes over its lattice): tests count them.
    static PACKINGS_COMPUTED: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// The full packing of outer diameter `diameter_um`, two passes over the lattice and no
/// list of it (a 200 µm sphere has 4.6 million sites), kept for up to 65,536 diameters
/// (24 bytes each; per material): a sweep over sizes asks each bound of each size several times, and
/// the coordinator validates a spec on every submit and model read. (It kept the last
/// 256: with more sizes in use, every `model.json` read computed them again, 0.9–1.7 s;
/// issue 37.)
fn packing(g: Grain, diameter_um: f64) -> Packing {
    use std::collections::HashMap;
    use std::sync::Mutex;
    type Key = (u64, u64, u64);
    static KEPT: Mutex<Option<HashMap<Key, Packing>>> = Mutex::new(None);
    const KEEP: usize = 65_536;
    // Keyed by the material's lattice too: one coordinator runs silicate and ice sweeps.
    let key = (diameter_um.to_bits(), g.radius_m.to_bits(), g.dnn_m.to_bits());
    if let Some(p) = KEPT.lock().unwrap_or_else(|e| e.into_inner()).as_ref().and_then(|m| m.get(&key)) {
        return *p;
    }
    PACKINGS_COMPUTED.with(|c| c.set(c.get() + 1));
    let (r, dnn) = (g.radius_m, g.dnn_m);
    let radius = 0.5 * diameter_um * 1e-6 - r;
    let (mut n, mut sum) = (0usize, [0.0f64; 3]);
    hcp_sites(dnn, radius, |p| {
        n += 1;
        for a in 0..3 {
            sum[a] += p[a];
        }
    });
    let mut out = Packing { n, far: 0.0, mean_d2: 0.0 };
    if n > 0 {
        let c = [sum[0] / n as f64, sum[1] / n as f64, sum[2] / n as f64];
        let mut sum_d2 = 0.0;
        hcp_sites(dnn, radius, |p| {
            let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            out.far = out.far.max(d2.sqrt());
            sum_d2 += d2;
        });
        out.mean_d2 = sum_d2 / n as f64;
    }
    let mut kept = KEPT.lock().unwrap_or_else(|e| e.into_inner());
    let kept = kept.get_or_insert_with(HashMap::new);
    if kept.len() >= KEEP {
        kept.clear(); // 65,536 sizes in use: start again
    }
    kept.insert(key, out);
    out
}

/// The highest filling factor a CPE aggregate of outer diameter `diameter_um` reaches:
/// that of the full packing (nothing extracted), by outer radius, as the kernel's
/// structure analysis measures it (centre of mass, farthest centre plus r).
pub fn cpe_max_filling_factor(g: Grain, diameter_um: f64) -> f64 {
    let p = packing(g, diameter_um);
    if p.n == 0 {
        return 0.0;
    }
    let r = g.radius_m;
    p.n as f64 * (r / (p.far + r)).powi(3)
}

/// The monomers of the full CPE packing of outer diameter `diameter_um`.
pub fn cpe_full_count(g: Grain, diameter_um: f64) -> usize {
    packing(g, diameter_um).n
}

/// Monomer volumes in a sphere of outer diameter `diameter_um`, (D / 2r)³: a sphere cut
/// at filling factor φ (by outer radius) holds φ times this many monomers (BAM, SC).
pub fn sphere_monomer_volumes(g: Grain, diameter_um: f64) -> f64 {
    (diameter_um * 1e-6 / (2.0 * g.radius_m)).powi(3)
}

/// The monomers a CPE aggregate of this size keeps at filling factor `phi` (by `def`):
/// the full packing's count scaled by φ over the packing's φ, rounded — the kernel's
/// generator's rule.
pub fn cpe_monomers(g: Grain, diameter_um: f64, phi: f64, def: crate::PhiDefinition) -> usize {
    let max = cpe_max_filling_factor_by(g, diameter_um, def);
    if max <= 0.0 {
        return 0;
    }
    (cpe_full_count(g, diameter_um) as f64 * phi / max).round() as usize
}

/// The smallest CPE diameter (µm) whose full packing holds two monomers: the origin's
/// site and a nearest neighbour within R − r, D = 2 (d_nn + r), 3.5997 µm for silicate
/// (0.5980 µm for ice).
pub fn cpe_smallest_pair_diameter_um(g: Grain) -> f64 {
    2.0 * (g.dnn_m + g.radius_m) * 1e6
}

/// Why φ `phi` gives a CPE aggregate of `diameter_um` nothing to collide (fewer than two
/// monomers): the range of φ that does, or, where the size holds one monomer at most, the
/// smallest size that holds two.
pub fn cpe_too_sparse(g: Grain, diameter_um: f64, phi: f64, def: crate::PhiDefinition) -> String {
    let full = cpe_full_count(g, diameter_um);
    if full < 2 {
        return format!(
            "a {diameter_um} µm CPE sphere holds {full} monomer(s) at any φ (its full packing): nothing to collide; \
             CPE aggregates start at {:.2} µm (the smallest that holds two)",
            cpe_smallest_pair_diameter_um(g)
        );
    }
    format!(
        "{phi} keeps {} monomer(s) of a {diameter_um} µm CPE sphere's {full} (by {def} φ): nothing to collide; \
         allowed [{:.4}, {:.4}]",
        cpe_monomers(g, diameter_um, phi, def),
        cpe_min_filling_factor_by(g, diameter_um, def),
        cpe_max_filling_factor_by(g, diameter_um, def)
    )
}

/// The smallest φ at which a CPE aggregate of this size keeps two monomers (below it the
/// generator builds one or none: nothing to collide).
pub fn cpe_min_filling_factor_by(g: Grain, diameter_um: f64, def: crate::PhiDefinition) -> f64 {
    let n = cpe_full_count(g, diameter_um);
    if n == 0 {
        return f64::INFINITY;
    }
    1.5 * cpe_max_filling_factor_by(g, diameter_um, def) / n as f64
}

/// The highest φ a CPE aggregate of outer diameter `diameter_um` reaches by each
/// definition (`crate::PhiDefinition`): the full packing's, as the kernel's structure
/// analysis measures it.
pub fn cpe_max_filling_factor_by(g: Grain, diameter_um: f64, def: crate::PhiDefinition) -> f64 {
    if def.is_outer() {
        return cpe_max_filling_factor(g, diameter_um);
    }
    let p = packing(g, diameter_um);
    if p.n == 0 {
        return 0.0;
    }
    let big = match def {
        crate::PhiDefinition::Centres => p.far,
        _ => (5.0f64 / 3.0).sqrt() * p.mean_d2.sqrt(),
    };
    p.n as f64 * (g.radius_m / big).powi(3)
}

/// The most one aggregate's build may cost, by `build_core_s` (core-hours on this
/// project's reference CPU core): about six weeks of a core. A static compaction of
/// 100 µm at φ 0.55 (≈ 630 core-hours) is under it; one from about 110 µm at φ 0.55
/// (135 µm at φ 0.3) is refused: such sizes are for the GPU backend, whose rate no
/// NVIDIA machine has measured yet.
pub const MAX_AGGREGATE_BUILD_CORE_HOURS: f64 = 1000.0;
/// The most a sweep's aggregate builds may cost together (core-hours).
pub const MAX_SWEEP_BUILD_CORE_HOURS: f64 = 20_000.0;

/// What building one aggregate costs on one CPU core (s), by generator, from the
/// measurements of BENCHMARKS.md ("Aggregate generation and files"), each model above
/// every measured point:
/// - CPE: the packing and the extraction, 3 µs a monomer (60 µm φ 0.5: 62,718
///   monomers in 0.147 s).
/// - BAM: the growth, 0.15 ms a monomer of the cut sphere (BAM2 center 60 µm: 66,898
///   monomers, 136,303 grown, 7.2 s; BAM1 shortest 27,504 grown, 1.5 s), plus the
///   search for the migration probabilities of a target φ: 22 growths of a probe of at
///   most 30 µm.
/// - SC: a simulation of the cake, cake monomers × steps × 1.4 µs (the dense cakes'
///   cost a monomer-step): the cake holds 1.2 (D/2r + 3)³ φ/0.55 monomers (244–1,138
///   measured at 6–10 µm, ~19,000 estimated at 30 µm φ 0.55), its compaction,
///   relaxation and release take 20,000 D/µm + 85,000 steps (125,000–248,000 measured).
///   A 30 µm φ 0.55 build comes to 7 core-hours (about 5 estimated from the steps).
///
/// Another material's build is costed at the silicate diameter as many monomer radii
/// across (`Grain::silicate_equivalent_um`: the same monomer counts; its SC steps as
/// many, since its step is the same fraction of its own contact period).
pub fn build_core_s(g: Grain, method: crate::Method, diameter_um: f64, phi: f64) -> f64 {
    // The models are in silicate's units: the diameter as many silicate radii across.
    let (silicate, diameter_um) = (Grain::silicate(), g.silicate_equivalent_um(diameter_um));
    let per_r = diameter_um * 1e-6 / (2.0 * SILICATE_RADIUS_M);
    let volumes = sphere_monomer_volumes(silicate, diameter_um);
    let phi = if phi.is_finite() && phi > 0.0 { phi } else { 0.5 };
    match method {
        crate::Method::Cpe => 3e-6 * phi * volumes * 1.5,
        crate::Method::Bam => {
            let probe = sphere_monomer_volumes(silicate, diameter_um.min(30.0));
            1.5e-4 * phi * (volumes + 22.0 * probe)
        }
        crate::Method::Sc => {
            let cake = 1.2 * (per_r + 3.0).powi(3) * phi.max(0.3) / 0.55;
            let steps = 20_000.0 * diameter_um + 85_000.0;
            cake * steps * 1.4e-6
        }
    }
}

/// The diameters (µm) of the rows of `BAM_REACH`; a BAM search runs on a probe of at most
/// 30 µm, so larger aggregates have the 30 µm row.
const BAM_REACH_DIAMETERS_UM: [f64; 5] = [4.0, 6.0, 10.0, 20.0, 30.0];

/// The filling factors BAM reaches: per migration and φ definition, per diameter of
/// `BAM_REACH_DIAMETERS_UM`, the lowest φ of ballistic aggregation (s = 0) and the highest
/// of BAM2 (s = 2) on the probe, over seeds 1–5 (measured here with `generate bam
/// --filling-factor 0.99`, which answers the probe's range; BENCHMARKS.md, "BAM's
/// reach"). One seed's range lies inside; a sweep's other seeds scatter by about 0.01.
/// Per migration and definition, the reach (lowest, highest φ) per diameter.
type ReachRow = (crate::Migration, crate::PhiDefinition, [(f64, f64); 5]);

#[rustfmt::skip]
#[allow(clippy::approx_constant)] // measured filling factors (0.318 is one), not 1/π
const BAM_REACH: [ReachRow; 9] = {
    use crate::{Migration, PhiDefinition};
    [
        (Migration::Shortest, PhiDefinition::Outer, [(0.122, 0.335), (0.093, 0.329), (0.088, 0.338), (0.097, 0.303), (0.082, 0.294)]),
        (Migration::Shortest, PhiDefinition::Centres, [(0.342, 0.930), (0.184, 0.651), (0.128, 0.496), (0.116, 0.363), (0.092, 0.332)]),
        (Migration::Shortest, PhiDefinition::Gyration, [(0.390, 0.860), (0.242, 0.657), (0.191, 0.551), (0.160, 0.422), (0.142, 0.373)]),
        (Migration::Random, PhiDefinition::Outer, [(0.122, 0.318), (0.093, 0.330), (0.088, 0.348), (0.097, 0.333), (0.082, 0.328)]),
        (Migration::Random, PhiDefinition::Centres, [(0.342, 1.000), (0.184, 0.646), (0.128, 0.508), (0.116, 0.400), (0.092, 0.370)]),
        (Migration::Random, PhiDefinition::Gyration, [(0.390, 0.821), (0.242, 0.666), (0.191, 0.573), (0.160, 0.464), (0.142, 0.431)]),
        (Migration::Center, PhiDefinition::Outer, [(0.122, 0.303), (0.093, 0.356), (0.088, 0.425), (0.097, 0.488), (0.082, 0.511)]),
        (Migration::Center, PhiDefinition::Centres, [(0.342, 0.974), (0.184, 0.700), (0.128, 0.623), (0.116, 0.588), (0.092, 0.578)]),
        (Migration::Center, PhiDefinition::Gyration, [(0.390, 0.792), (0.242, 0.687), (0.191, 0.631), (0.160, 0.597), (0.142, 0.584)]),
    ]
};

/// How far outside the measured reach a target is still let through to the generator
/// (which refuses it with its own probe's range if it is out of that seed's reach).
pub const BAM_REACH_MARGIN: f64 = 0.02;

/// The φ range (by `def`) a BAM aggregate of `diameter_um` with `migration` can be
/// searched to: between two measured diameters, the wider of their ranges. Another
/// material's is read at the silicate diameter as many monomer radii across (BAM is
/// geometry in units of r).
pub fn bam_reach(g: Grain, migration: crate::Migration, def: crate::PhiDefinition, diameter_um: f64) -> (f64, f64) {
    let diameter_um = g.silicate_equivalent_um(diameter_um);
    let rows = BAM_REACH.iter().find(|(m, d, _)| *m == migration && *d == def).map(|r| r.2).unwrap_or([(0.0, 1.0); 5]);
    let k = BAM_REACH_DIAMETERS_UM.iter().position(|d| diameter_um <= *d);
    match k {
        Some(0) => rows[0],
        None => rows[4],
        Some(k) if diameter_um == BAM_REACH_DIAMETERS_UM[k] => rows[k],
        Some(k) => (rows[k - 1].0.min(rows[k].0), rows[k - 1].1.max(rows[k].1)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 300 sizes in use (more than the 256 it kept): asked again, none is computed again.
    #[test]
    fn many_sizes_in_use_stay_kept() {
        let sizes: Vec<f64> = (0..300).map(|k| 3.0 + k as f64 * 0.01).collect();
        let g = Grain::silicate();
        for d in &sizes {
            cpe_max_filling_factor(g, *d);
        }
        let before = PACKINGS_COMPUTED.with(|c| c.get());
        for d in &sizes {
            cpe_max_filling_factor(g, *d);
            cpe_full_count(g, *d);
        }
        let after = PACKINGS_COMPUTED.with(|c| c.get());
        assert!(before >= 250, "the first pass computed them ({before})");
        assert_eq!(after, before, "kept, not computed again");
    }
    use crate::PhiDefinition;

    /// The lattice as it was enumerated before rows were cut to their chords: every `i`
    /// of the bounding box tested.
    fn every_site(dnn: f64, radius: f64) -> Vec<[f64; 3]> {
        let h = dnn * (2.0f64 / 3.0).sqrt();
        let (a1, a2) = ([dnn, 0.0], [0.5 * dnn, 0.5 * 3f64.sqrt() * dnn]);
        let shift = [(a1[0] + a2[0]) / 3.0, (a1[1] + a2[1]) / 3.0];
        let nz = (radius / h).ceil() as i64 + 1;
        let nxy = (radius / dnn).ceil() as i64 * 2 + 2;
        let mut out = Vec::new();
        for k in -nz..=nz {
            let offset = if k.rem_euclid(2) == 1 { shift } else { [0.0, 0.0] };
            for j in -nxy..=nxy {
                for i in -nxy..=nxy {
                    let p = [
                        a1[0] * i as f64 + a2[0] * j as f64 + offset[0],
                        a1[1] * i as f64 + a2[1] * j as f64 + offset[1],
                        k as f64 * h,
                    ];
                    if p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= radius * radius {
                        out.push(p);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn rows_cut_to_their_chords_give_the_same_sites_in_the_same_order() {
        let dnn = Grain::silicate().dnn_m;
        // Radii on lattice distances too (a site exactly on the sphere).
        for radius in [0.0, 0.5 * dnn, dnn, 2.0 * dnn, 3f64.sqrt() * dnn, 2.5e-6, 4e-6, 7.3e-6, 12e-6] {
            let mut got = Vec::new();
            hcp_sites(dnn, radius, |p| got.push(p));
            let want = every_site(dnn, radius);
            assert_eq!(got.len(), want.len(), "radius {radius:e}");
            assert!(
                got.iter().zip(&want).all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits)),
                "radius {radius:e}"
            );
        }
    }

    #[test]
    fn the_packing_bounds_are_those_of_the_listed_lattice() {
        // Silicate's sizes, and ice's (r = 0.1 µm) as many monomer radii across.
        for (m, d) in [
            (Material::silicate(), 6.0),
            (Material::silicate(), 10.0),
            (Material::silicate(), 17.3),
            (Material::ice(), 1.0),
            (Material::ice(), 2.0),
        ] {
            let g = Grain::of(&m);
            let (r, dnn) = (g.radius_m, g.dnn_m);
            let pts = every_site(dnn, 0.5 * d * 1e-6 - r);
            let n = pts.len();
            let mut c = [0.0f64; 3];
            for p in &pts {
                for a in 0..3 {
                    c[a] += p[a];
                }
            }
            let c = c.map(|x| x / n as f64);
            let d2 = |p: &[f64; 3]| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
            let far = pts.iter().map(|p| d2(p).sqrt()).fold(0.0, f64::max);
            let gyr = (5.0f64 / 3.0).sqrt() * (pts.iter().map(d2).sum::<f64>() / n as f64).sqrt();
            assert_eq!(cpe_full_count(g, d), n);
            assert_eq!(cpe_max_filling_factor_by(g, d, PhiDefinition::Outer), n as f64 * (r / (far + r)).powi(3));
            assert_eq!(cpe_max_filling_factor_by(g, d, PhiDefinition::Centres), n as f64 * (r / far).powi(3));
            assert_eq!(cpe_max_filling_factor_by(g, d, PhiDefinition::Gyration), n as f64 * (r / gyr).powi(3));
            // Asked again: the kept packing, the same numbers.
            assert_eq!(cpe_max_filling_factor(g, d), cpe_max_filling_factor_by(g, d, PhiDefinition::Outer));
        }
    }

    /// A 2 µm ice sphere is a 12 µm silicate one in monomer radii: its packing holds about
    /// as many monomers (the lattices' spacings differ by δ0/r, 3e-4 against 1.0e-2), the
    /// kept silicate packing is not answered for ice, and the derived limits are ice's.
    #[test]
    fn each_material_has_its_own_packing() {
        let (si, ice) = (Grain::silicate(), Grain::of(&Material::ice()));
        let (n_si, n_ice) = (cpe_full_count(si, 12.0), cpe_full_count(ice, 2.0));
        assert!((n_ice as f64 / n_si as f64 - 1.0).abs() < 0.05, "{n_ice} ice vs {n_si} silicate");
        assert!(cpe_full_count(ice, 12.0) > 100 * n_si, "ice at 12 µm is not silicate's packing");
        assert!((cpe_smallest_pair_diameter_um(ice) - 0.59796).abs() < 1e-4, "{}", cpe_smallest_pair_diameter_um(ice));
        assert!((cpe_smallest_pair_diameter_um(si) - 3.5997).abs() < 1e-4);
        assert_eq!(
            bam_reach(ice, crate::Migration::Center, PhiDefinition::Outer, 5.0),
            bam_reach(si, crate::Migration::Center, PhiDefinition::Outer, 30.0)
        );
        let (b_ice, b_si) =
            (build_core_s(ice, crate::Method::Sc, 2.0, 0.4), build_core_s(si, crate::Method::Sc, 12.0, 0.4));
        assert!((b_ice / b_si - 1.0).abs() < 1e-12, "{b_ice} vs {b_si}");
        assert_eq!(ice.two_monomers_um(), 0.4);
    }
}
