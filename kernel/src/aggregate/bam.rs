//! BAM: ballistic aggregation with migration (Shen, Draine & Johnson 2008; paper §3.2).
//! Monomers are shot from random directions at random offsets; on impact a monomer
//! migrates with probability p1 to a spot touching two monomers, then with
//! probability p2 on to one touching three. The spot is the one nearest the impact
//! (`shortest`), a random one (`random`), or the one nearest the centre of mass
//! (`center`). Every contact sits at the equilibrium distance 2r − δ0, so the
//! aggregate is relaxed by construction. It is grown beyond the requested size and a
//! sphere is cut from its centre.

use super::{Aggregate, Grid, Provenance};
use crate::math::V3;
use crate::rng::Rng;
use serde::Serialize;

/// Where a migrating monomer goes (the shared vocabulary's word).
pub use wire::Migration;

#[derive(Clone, Copy, Debug)]
pub struct BamParams {
    pub p1: f64,
    pub p2: f64,
    pub migration: Migration,
    pub diameter_m: f64,
    pub seed: u64,
}

/// What happened while growing.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct BamStats {
    pub grown_monomers: usize,
    /// Migrations wanted (p1 or p2 drew yes) but no free spot: the monomer stayed.
    pub no_spot_two: usize,
    pub no_spot_three: usize,
    /// Shots whose first touch would also have touched a third monomer off the
    /// equilibrium distance: discarded and shot again.
    pub rejected_shots: usize,
    pub missed_shots: usize,
}

struct Builder {
    r: f64,
    d_eq: f64,
    pos: Vec<V3>,
    contacts: Vec<(u32, u32)>,
    grid: Grid,
    sum: V3,
    extent: f64,
    near: Vec<u32>,
}

impl Builder {
    fn com(&self) -> V3 {
        self.sum / self.pos.len() as f64
    }

    /// No monomer but `except` closer than 2r to p (so no contact off the equilibrium
    /// distance forms), and p inside the grid.
    fn free(&mut self, p: V3, except: &[u32]) -> bool {
        if !self.grid.contains(p) {
            return false;
        }
        let limit = 4.0 * self.r * self.r;
        self.grid.near(p, 1, &mut self.near);
        !self.near.iter().any(|&k| !except.contains(&k) && (self.pos[k as usize] - p).norm2() < limit)
    }

    fn neighbours_within(&mut self, p: V3, dist: f64) -> Vec<u32> {
        self.grid.near(p, 2, &mut self.near);
        let mut v: Vec<u32> =
            self.near.iter().copied().filter(|&k| (self.pos[k as usize] - p).norm2() < dist * dist).collect();
        v.sort_unstable();
        v
    }

    /// First monomer a shot along `u` from `start` touches (centre distance d_eq).
    fn first_touch(&mut self, start: V3, u: V3, length: f64) -> Option<(f64, u32)> {
        let step = 0.5 * self.r;
        let mut best: Option<(f64, u32)> = None;
        let mut t = 0.0;
        while t <= length {
            if let Some((tb, _)) = best {
                if t > tb + 4.0 * self.r {
                    break;
                }
            }
            self.grid.near(start + u * t, 1, &mut self.near);
            for &k in &self.near {
                // |start + s u − x_k| = d_eq, smallest s ≥ 0
                let w = start - self.pos[k as usize];
                let b = w.dot(u);
                let c = w.norm2() - self.d_eq * self.d_eq;
                let disc = b * b - c;
                if disc < 0.0 {
                    continue;
                }
                let s = -b - disc.sqrt();
                if s >= 0.0 && best.is_none_or(|(tb, kb)| s < tb || (s == tb && k < kb)) {
                    best = Some((s, k));
                }
            }
            t += step;
        }
        best
    }

    fn add(&mut self, p: V3, touching: &[u32]) {
        let id = self.pos.len() as u32;
        self.pos.push(p);
        self.grid.insert(p, id);
        self.sum += p;
        self.extent = self.extent.max(p.norm());
        for &k in touching {
            self.contacts.push((k.min(id), k.max(id)));
        }
    }
}

/// Pick one candidate spot by the migration rule.
fn choose(cands: &[(V3, Vec<u32>)], rule: Migration, from: V3, com: V3, rng: &mut Rng) -> usize {
    match rule {
        Migration::Random => rng.below(cands.len()),
        Migration::Shortest | Migration::Center => {
            let target = if rule == Migration::Shortest { from } else { com };
            let mut best = 0;
            for k in 1..cands.len() {
                if (cands[k].0 - target).norm2() < (cands[best].0 - target).norm2() {
                    best = k;
                }
            }
            best
        }
    }
}

/// Grow a BAM aggregate and cut a sphere of the requested diameter from its centre.
pub fn generate(r: f64, d_eq: f64, params: BamParams) -> (Aggregate, BamStats) {
    let target_radius = 0.5 * params.diameter_m;
    // Grown until the aggregate reaches well beyond the sphere to be cut.
    let (mut agg, stats) = grow(r, d_eq, params, 1.25 * target_radius + 4.0 * r);
    let c = agg.center_of_mass();
    let keep: Vec<bool> = agg.positions.iter().map(|p| (*p - c).norm() + r <= target_radius).collect();
    agg.keep(&keep);
    let removed = agg.keep_largest_component();
    agg.contacts.sort_unstable();
    agg.provenance.parameters["disconnected_removed"] = serde_json::json!(removed);
    agg.provenance.parameters["stats"] = serde_json::to_value(&stats).unwrap();
    (agg, stats)
}

/// Grow a BAM aggregate until a monomer lands `grow_radius` from the first, uncut.
pub fn grow(r: f64, d_eq: f64, params: BamParams, grow_radius: f64) -> (Aggregate, BamStats) {
    let box_half = 1.3 * grow_radius + 8.0 * r;
    let mut b = Builder {
        r,
        d_eq,
        pos: Vec::new(),
        contacts: Vec::new(),
        grid: Grid::new(V3::new(-box_half, -box_half, -box_half), V3::new(box_half, box_half, box_half), 2.0 * r),
        sum: V3::ZERO,
        extent: 0.0,
        near: Vec::new(),
    };
    let mut rng = Rng::new(params.seed);
    let mut stats = BamStats::default();
    b.add(V3::ZERO, &[]);
    while b.extent < grow_radius {
        let u = rng.unit_vector();
        // an offset uniform on the disc covering the aggregate, perpendicular to u
        let e1 = if u.x.abs() < 0.9 { u.cross(V3::new(1.0, 0.0, 0.0)) } else { u.cross(V3::new(0.0, 1.0, 0.0)) }
            .normalized();
        let e2 = u.cross(e1);
        let reach = b.extent + 2.0 * r;
        let rho = reach * rng.uniform().sqrt();
        let ang = 2.0 * std::f64::consts::PI * rng.uniform();
        let start = e1 * (rho * libm::cos(ang)) + e2 * (rho * libm::sin(ang)) - u * (reach + 2.0 * r);
        let Some((s, a)) = b.first_touch(start, u, 2.0 * (reach + 2.0 * r)) else {
            stats.missed_shots += 1;
            continue;
        };
        let hit = start + u * s;
        if !b.free(hit, &[a]) {
            stats.rejected_shots += 1;
            continue;
        }
        let (mut at, mut touching) = (hit, vec![a]);
        if rng.uniform() < params.p1 {
            // Spots touching a and one neighbour b: on the circle of points at d_eq from
            // both, the one nearest the impact point.
            let pa = b.pos[a as usize];
            let mut cands = Vec::new();
            for nb in b.neighbours_within(pa, 2.0 * d_eq) {
                if nb == a {
                    continue;
                }
                let pb = b.pos[nb as usize];
                let axis = pb - pa;
                let half = 0.5 * axis.norm();
                let rho = (d_eq * d_eq - half * half).sqrt();
                let e = axis / (2.0 * half);
                let mid = (pa + pb) * 0.5;
                let w = (hit - mid) - e * (hit - mid).dot(e);
                let w = if w.norm2() > 1e-30 * r * r {
                    w.normalized()
                } else if e.x.abs() < 0.9 {
                    e.cross(V3::new(1.0, 0.0, 0.0)).normalized()
                } else {
                    e.cross(V3::new(0.0, 1.0, 0.0)).normalized()
                };
                let spot = mid + w * rho;
                if b.free(spot, &[a, nb]) {
                    cands.push((spot, vec![a, nb]));
                }
            }
            if cands.is_empty() {
                stats.no_spot_two += 1;
            } else {
                let k = choose(&cands, params.migration, hit, b.com(), &mut rng);
                (at, touching) = cands.swap_remove(k);
                if rng.uniform() < params.p2 {
                    let (pa, pb) = (b.pos[touching[0] as usize], b.pos[touching[1] as usize]);
                    let mut cands3 = Vec::new();
                    for nc in b.neighbours_within(at, 2.0 * d_eq) {
                        if touching.contains(&nc) {
                            continue;
                        }
                        let pc = b.pos[nc as usize];
                        if (pc - pa).norm() >= 2.0 * d_eq || (pc - pb).norm() >= 2.0 * d_eq {
                            continue;
                        }
                        for spot in trilaterate(pa, pb, pc, d_eq) {
                            if b.free(spot, &[touching[0], touching[1], nc]) {
                                cands3.push((spot, vec![touching[0], touching[1], nc]));
                            }
                        }
                    }
                    if cands3.is_empty() {
                        stats.no_spot_three += 1;
                    } else {
                        let k = choose(&cands3, params.migration, at, b.com(), &mut rng);
                        (at, touching) = cands3.swap_remove(k);
                    }
                }
            }
        }
        b.add(at, &touching);
    }
    stats.grown_monomers = b.pos.len();
    let agg = Aggregate {
        monomer_radius_m: r,
        material: crate::Material::silicate(),
        positions: b.pos,
        contacts: b.contacts,
        provenance: Provenance {
            method: "bam".into(),
            seed: params.seed,
            diameter_um: params.diameter_m * 1e6,
            parameters: serde_json::json!({
                "migration_probabilities": [params.p1, params.p2],
                "migration": params.migration,
            }),
        },
    };
    (agg, stats)
}

/// The points at distance d from each of a, b, c (none, or two mirror images).
fn trilaterate(a: V3, b: V3, c: V3, d: f64) -> Vec<V3> {
    let ab = b - a;
    let dist = ab.norm();
    let ex = ab / dist;
    let ac = c - a;
    let i = ex.dot(ac);
    let ey_raw = ac - ex * i;
    let j = ey_raw.norm();
    if j < 1e-9 * dist {
        return Vec::new();
    }
    let ey = ey_raw / j;
    let ez = ex.cross(ey);
    let x = 0.5 * dist;
    let y = (i * i + j * j - 2.0 * i * x) / (2.0 * j);
    let z2 = d * d - x * x - y * y;
    if z2 <= 0.0 {
        return Vec::new();
    }
    let z = z2.sqrt();
    let base = a + ex * x + ey * y;
    vec![base + ez * z, base - ez * z]
}

/// Find the migration probabilities that give a target filling factor: the path
/// φ is by `def` (outer, centres or gyration). s ∈ [0, 2], p1 = min(s, 1),
/// p2 = max(s − 1, 0), runs from ballistic aggregation
/// (s = 0) through BAM1 (s = 1) to BAM2 (s = 2); φ grows along it. Bisection on a
/// probe of at most `probe_diameter_m` with the same seed, 10 steps, keeping the
/// evaluated s whose φ came closest, then up to 12 more around it (one realisation's
/// φ scatters by ~0.01). Err gives the reachable range.
#[allow(clippy::too_many_arguments)]
pub fn search_probabilities(
    r: f64,
    d_eq: f64,
    phi: f64,
    def: wire::PhiDefinition,
    migration: Migration,
    diameter_m: f64,
    seed: u64,
    probe_diameter_m: f64,
) -> Result<(f64, f64), (f64, f64)> {
    let probe = diameter_m.min(probe_diameter_m);
    let phi_of = |s: f64| {
        let params = BamParams { p1: s.min(1.0), p2: (s - 1.0).max(0.0), migration, diameter_m: probe, seed };
        generate(r, d_eq, params).0.filling_factor_by(def)
    };
    let (lo_phi, hi_phi) = (phi_of(0.0), phi_of(2.0));
    if !(lo_phi..=hi_phi).contains(&phi) {
        return Err((lo_phi, hi_phi));
    }
    // φ(s) of one seed is a noisy staircase: keep the evaluated s closest to the target.
    let mut best = if phi - lo_phi < hi_phi - phi { (phi - lo_phi, 0.0) } else { (hi_phi - phi, 2.0) };
    let (mut lo, mut hi) = (0.0, 2.0);
    for _ in 0..10 {
        let mid = 0.5 * (lo + hi);
        let got = phi_of(mid);
        if (got - phi).abs() < best.0 {
            best = ((got - phi).abs(), mid);
        }
        if got < phi {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // φ of one realisation scatters by ~0.01 about the trend: look around the best s.
    let centre = best.1;
    for k in 1..=6 {
        for sign in [-1.0, 1.0] {
            let s = centre + sign * 0.01 * k as f64;
            if !(0.0..=2.0).contains(&s) || best.0 < 0.002 {
                continue;
            }
            let got = phi_of(s);
            if (got - phi).abs() < best.0 {
                best = ((got - phi).abs(), s);
            }
        }
    }
    let s = best.1;
    Ok((s.min(1.0), (s - 1.0).max(0.0)))
}
