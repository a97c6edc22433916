//! Collisions of two aggregates (docs/physics.md §10, paper §4): set-up, the stop rule,
//! fragments and the outcome.

use crate::aggregate::{components, Aggregate};
use crate::backend::Backend;
use crate::engine::Engine;
use crate::frames::FrameLog;
use crate::ledger::LedgerRow;
use crate::math::{Quat, V3};
use crate::rng::Rng;
use crate::scene::{ContactSpec, InitialContacts, Scene};
use crate::KernelError;
use serde::{Deserialize, Serialize};

pub use wire::accuracy::{Attempt, StepPlan};
pub use wire::{CollisionStop, Orientation, Outcome};

mod execute;
mod report;
mod runner;
pub use execute::*;
pub use report::*;
pub use runner::*;

/// The gap between the closest monomers at the start, in monomer radii (every
/// collision's set-up), and the set-up, thresholds and stop rule: plain data shared with
/// the wire (results record them in their provenance).
pub use wire::provenance::{CollisionSpec, StopRule, Thresholds, DEFAULT_GAP_R};
/// A ledger row every this many steps, the default of every collision (its
/// conservation error is measured at these rows); a worker's job may ask for a longer
/// one (`wire::CollisionJob::ledger_cadence`).
pub const DEFAULT_RECORD_EVERY_STEPS: u64 = wire::ledger::RECORD_EVERY_STEPS;

/// A prepared collision: the scene, which monomers came from the projectile.
#[derive(Clone)]
pub struct Prepared {
    pub scene: Scene,
    pub velocity_m_s: f64,
    pub projectile_monomers: usize,
    /// Sum of the outer radii (m).
    pub radii_sum_m: f64,
}

impl Prepared {
    /// The default maximum time, 4 (R1 + R2)/v + 2 µs: time to cross twice over and ring
    /// (`wire::sweep::default_max_time_of_radii_s`, the one formula).
    pub fn default_max_time_s(&self) -> f64 {
        wire::sweep::default_max_time_of_radii_s(self.radii_sum_m, self.velocity_m_s)
    }

    /// One monomer's mass (kg) in the scene's own material; NaN if the material is
    /// invalid (the run refuses it).
    pub fn monomer_mass_kg(&self) -> f64 {
        let Ok(material) = self.scene.material.resolve() else { return f64::NAN };
        crate::material::Derived::new(&material, self.scene.twist_modulus).mass
    }

    /// The kinetic energy of the two bodies at the start, ½ m Σ|v|², with the monomer
    /// mass of the scene's own material (not the built-in silicate's: another material
    /// has another mass). NaN if the scene's material is invalid (the run refuses it).
    pub fn impact_energy_j(&self) -> f64 {
        let m = self.monomer_mass_kg();
        // The centre-of-mass velocities of `prepare`, in the same arithmetic.
        let (na, nb) = (self.projectile_monomers, self.scene.particles.positions_m.len() - self.projectile_monomers);
        let v = self.velocity_m_s;
        let (va, vb) = (v * nb as f64 / (na + nb) as f64, -v * na as f64 / (na + nb) as f64);
        0.5 * m * (na as f64 * va * va + nb as f64 * vb * vb)
    }
}

fn random_rotation(rng: &mut Rng) -> Quat {
    // Shoemake's uniform random unit quaternion.
    let (u1, u2, u3) = (rng.uniform(), rng.uniform(), rng.uniform());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let tau = 2.0 * std::f64::consts::PI;
    Quat {
        w: a * libm::sin(tau * u2),
        x: a * libm::cos(tau * u2),
        y: b * libm::sin(tau * u3),
        z: b * libm::cos(tau * u3),
    }
    .normalized()
}

/// Centred (and rotated) positions of an aggregate.
fn placed(agg: &Aggregate, q: Quat) -> Vec<V3> {
    let c = agg.center_of_mass();
    agg.positions.iter().map(|p| q.rotate(*p - c)).collect()
}

/// Set up a collision: each aggregate centred and oriented, the projectile on the −x
/// side at the smallest separation at which no monomers touch plus a gap, offset along
/// y by b (R1 + R2), both moving along x in the centre-of-mass frame with relative
/// speed v (v1 = v N2/(N1+N2)).
pub fn prepare(projectile: &Aggregate, target: &Aggregate, spec: &CollisionSpec) -> Result<Prepared, KernelError> {
    if !(spec.velocity_m_s.is_finite() && spec.velocity_m_s > 0.0) {
        return Err(KernelError::invalid("velocity_m_s", format!("must be > 0, got {}", spec.velocity_m_s)));
    }
    if !(0.0..1.0).contains(&spec.impact_parameter) {
        return Err(KernelError::invalid(
            "impact_parameter",
            format!("must lie in [0, 1), got {}", spec.impact_parameter),
        ));
    }
    if projectile.is_empty() || target.is_empty() {
        return Err(KernelError::invalid("aggregate", "empty aggregate"));
    }
    let r = projectile.monomer_radius_m;
    if projectile.material != target.material {
        return Err(KernelError::invalid(
            "aggregate",
            format!(
                "the projectile is of {} and the target of {}: both bodies of a collision are of one material",
                projectile.material.name, target.material.name
            ),
        ));
    }
    if (target.monomer_radius_m - r).abs() > 1e-12 * r {
        return Err(KernelError::invalid("aggregate", "projectile and target have different monomer radii"));
    }
    let mut rng = Rng::new(spec.seed);
    let (qa, qb) = match spec.orientation {
        Orientation::Aligned => (Quat::IDENTITY, Quat::IDENTITY),
        Orientation::Random => (random_rotation(&mut rng), random_rotation(&mut rng)),
    };
    let a = placed(projectile, qa);
    let b = placed(target, qb);
    let (ra, rb) = (projectile.structure().outer_radius_m, target.structure().outer_radius_m);
    let offset_y = spec.impact_parameter * (ra + rb);
    // Smallest shift s of A along −x with no pair closer than 2r: for each pair whose
    // lateral distance ρ < 2r, s ≥ x_a − x_b + √(4r² − ρ²).
    let reach = 2.0 * r;
    let cell = reach;
    let mut grid: std::collections::HashMap<(i64, i64), Vec<u32>> = std::collections::HashMap::new();
    for (k, p) in b.iter().enumerate() {
        grid.entry(((p.y / cell).floor() as i64, (p.z / cell).floor() as i64)).or_default().push(k as u32);
    }
    let mut shift;
    let mut need: f64 = f64::NEG_INFINITY;
    for pa in &a {
        let (y, z) = (pa.y + offset_y, pa.z);
        let (cy, cz) = ((y / cell).floor() as i64, (z / cell).floor() as i64);
        for dy in -1..=1 {
            for dz in -1..=1 {
                if let Some(list) = grid.get(&(cy + dy, cz + dz)) {
                    for &k in list {
                        let pb = b[k as usize];
                        let rho2 = (y - pb.y).powi(2) + (z - pb.z).powi(2);
                        if rho2 < reach * reach {
                            need = need.max(pa.x - pb.x + (reach * reach - rho2).sqrt());
                        }
                    }
                }
            }
        }
    }
    // No pair overlaps laterally: they miss each other; start them apart anyway.
    shift = if need.is_finite() { need } else { ra + rb };
    shift += spec.gap_r * r;
    let (na, nb) = (a.len(), b.len());
    let v = spec.velocity_m_s;
    let (va, vb) = (v * nb as f64 / (na + nb) as f64, -v * na as f64 / (na + nb) as f64);
    // The bodies' material, at its default step.
    let mut scene = Scene::new(Default::default(), 0.0).in_material(&projectile.material);
    let mut pos = Vec::with_capacity(na + nb);
    let mut vel = Vec::with_capacity(na + nb);
    for p in &a {
        pos.push([p.x - shift, p.y + offset_y, p.z]);
        vel.push([va, 0.0, 0.0]);
    }
    for p in &b {
        pos.push(p.to_array());
        vel.push([vb, 0.0, 0.0]);
    }
    // Orientation quaternions carry the rotation, so the contact pointers (fresh, along
    // n_c) are consistent whatever the frame.
    let mut contacts: Vec<ContactSpec> = Vec::new();
    for (agg, base) in [(projectile, 0usize), (target, na)] {
        for &(i, j) in &agg.contacts {
            contacts.push(ContactSpec {
                i: base + i as usize,
                j: base + j as usize,
                n1: None,
                n2: None,
                twist_rad: 0.0,
                delta_prev_m: None,
                normal_prev: None,
                y_prev: None,
            });
        }
    }
    scene.particles.positions_m = pos;
    scene.particles.velocities_m_s = vel;
    scene.initial_contacts = InitialContacts::List(contacts);
    scene.name = Some(format!("collision at {v} m/s, b = {}", spec.impact_parameter));
    Ok(Prepared { scene, velocity_m_s: v, projectile_monomers: na, radii_sum_m: ra + rb })
}

/// A fragment: a connected component of the contact graph.
#[derive(Clone, Debug, Serialize)]
pub struct Fragment {
    pub monomers: usize,
    pub velocity_m_s: [f64; 3],
    pub center_m: [f64; 3],
}

#[derive(Clone, Debug, Serialize)]
pub struct Analysis {
    pub gamma: f64,
    pub gamma2: f64,
    pub outcome: Outcome,
    pub fragment_count: usize,
    /// The largest fragments first (at most 10 listed).
    pub fragments: Vec<Fragment>,
    /// |v_1 − v_2| of the two largest fragments over the impact speed, where two bodies
    /// separate (the second holds more than the bouncing γ₂); absent otherwise.
    pub restitution: Option<f64>,
    pub coordination_number: f64,
    /// Every fragment's size, largest first, as (monomers, how many fragments of that
    /// size) runs: the fragment mass distribution (issue 30) in monomer masses.
    pub fragment_sizes: Vec<(usize, usize)>,
    /// The mass transfer: the share of the projectile's monomers (the first `split` of
    /// the state) that ends in the fragment holding most of the target's. 1 where the
    /// two stick, 0 where they bounce cleanly apart; absent where the split is unknown.
    pub mass_transfer: Option<f64>,
    /// Where each body's monomers ended (`wire::fate`: the fate is read off these);
    /// absent where the split is unknown.
    pub counts: Option<wire::fate::Counts>,
    /// The target's remnant's monomers (indices into the state), where the split is known.
    #[serde(skip)]
    pub remnant_members: Vec<u32>,
    /// The remnant's structure after and at the start (`body_structure`); set by the
    /// runner, which knows the start.
    pub remnant: Option<Remnant>,
}

/// The filling factor (by the outer and by the gyration radius) and the mean
/// coordination number of a set of monomers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BodyStructure {
    pub filling_factor: f64,
    pub filling_factor_gyration: f64,
    pub coordination_number: f64,
}

/// The target's remnant's structure after the collision and of the same monomers at
/// the start: its compaction (issue 38).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Remnant {
    pub after: BodyStructure,
    pub start: BodyStructure,
}

/// The structure of the monomers `members` (radius `r`) at `pos` with these contacts,
/// by the definitions of `aggregate::Structure` (`aggregate::radii_of`,
/// `aggregate::filling_factor_of`).
pub fn body_structure(members: &[u32], pos: &[V3], contacts: &[(usize, usize)], r: f64) -> BodyStructure {
    let n = members.len();
    let points: Vec<V3> = members.iter().map(|&k| pos[k as usize]).collect();
    let radii = crate::aggregate::radii_of(&points, r);
    let mut inside = vec![false; pos.len()];
    for &k in members {
        inside[k as usize] = true;
    }
    let bonds = contacts.iter().filter(|&&(i, j)| inside[i] && inside[j]).count();
    let phi = |def| crate::aggregate::filling_factor_of(n, r, radii, def);
    BodyStructure {
        filling_factor: phi(wire::PhiDefinition::Outer),
        filling_factor_gyration: phi(wire::PhiDefinition::Gyration),
        coordination_number: if n > 0 { 2.0 * bonds as f64 / n as f64 } else { 0.0 },
    }
}

/// Where each body's monomers ended (`wire::fate::Counts`) and which fragment is the
/// target's remnant, for a state whose first `split` monomers are the projectile's
/// (0 < split ≤ n; with split = n the target is empty and its remnant the largest piece).
fn counts_of(set: &FragmentSet, split: usize) -> (wire::fate::Counts, usize) {
    let n = set.label.len();
    let mut from_projectile = vec![0usize; set.count];
    for &f in &set.label[..split] {
        from_projectile[f] += 1;
    }
    // The target's remnant: most target monomers; a tie goes to the larger piece.
    let main = (0..set.count)
        .max_by_key(|&f| (set.monomers[f] - from_projectile[f], set.monomers[f], std::cmp::Reverse(f)))
        .expect("a state has a fragment");
    let piece = (0..set.count).filter(|&f| f != main && from_projectile[f] > 0).map(|f| set.monomers[f]).max();
    let counts = wire::fate::Counts {
        projectile: split as u64,
        target: (n - split) as u64,
        remnant_from_projectile: from_projectile[main] as u64,
        remnant_from_target: (set.monomers[main] - from_projectile[main]) as u64,
        projectile_piece: piece.unwrap_or(0) as u64,
    };
    (counts, main)
}

/// Fragments, γ, γ₂ and the outcome of a state (§10); with `split` (the projectile's
/// monomers come first, `Prepared::projectile_monomers`) also the mass transfer and
/// where each body ended (`wire::fate`).
pub fn analyse(
    pos: &[V3],
    vel: &[V3],
    contacts: &[(usize, usize)],
    impact_speed: f64,
    t: &Thresholds,
    split: Option<usize>,
) -> Analysis {
    let n = pos.len();
    let set = FragmentSet::of(pos, vel, contacts);
    let count = set.count;
    let counted = split.filter(|s| *s > 0 && *s <= n).map(|s| counts_of(&set, s));
    let mass_transfer = counted.map(|(c, _)| c.transfer());
    let remnant_members =
        counted.map(|(_, main)| (0..n as u32).filter(|&k| set.label[k as usize] == main).collect()).unwrap_or_default();
    let mut sizes = set.monomers.clone();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    let mut fragment_sizes: Vec<(usize, usize)> = Vec::new();
    for m in sizes {
        match fragment_sizes.last_mut() {
            Some((size, k)) if *size == m => *k += 1,
            _ => fragment_sizes.push((m, 1)),
        }
    }
    let mut frags: Vec<Fragment> = (0..count)
        .map(|f| Fragment {
            monomers: set.monomers[f],
            velocity_m_s: set.velocity[f].to_array(),
            center_m: set.center[f].to_array(),
        })
        .collect();
    frags.sort_by(|a, b| b.monomers.cmp(&a.monomers).then(a.center_m[0].total_cmp(&b.center_m[0])));
    let gamma = frags[0].monomers as f64 / n as f64;
    let gamma2 = frags.get(1).map(|f| f.monomers as f64 / n as f64).unwrap_or(0.0);
    let outcome = if gamma > t.sticking_gamma {
        Outcome::Sticking
    } else if gamma2 > t.bouncing_gamma2 && gamma + gamma2 > t.bouncing_sum {
        Outcome::Bouncing
    } else {
        Outcome::Fragmentation
    };
    // Defined where two bodies separate: the second-largest piece holds more than the
    // bouncing γ₂ (a debris cluster flying off a stuck body is not a rebound).
    let restitution = (frags.len() >= 2 && gamma2 > t.bouncing_gamma2).then(|| {
        let dv = V3::from_array(frags[0].velocity_m_s) - V3::from_array(frags[1].velocity_m_s);
        dv.norm() / impact_speed
    });
    Analysis {
        gamma,
        gamma2,
        outcome,
        fragment_count: count,
        restitution,
        coordination_number: 2.0 * contacts.len() as f64 / n as f64,
        fragments: frags.into_iter().take(10).collect(),
        fragment_sizes,
        mass_transfer,
        counts: counted.map(|(c, _)| c),
        remnant_members,
        remnant: None,
    }
}

/// Whether the fragments are done interacting: no two monomers of different
/// fragments within 2r (+ δ_c margin), and every pair of the larger fragments moving
/// apart.
fn separated(pos: &[V3], set: &FragmentSet, reach: f64) -> bool {
    let n = pos.len();
    let (label, count) = (&set.label, set.count);
    if count < 2 {
        return false;
    }
    let cell = reach;
    let mut grid: std::collections::HashMap<(i64, i64, i64), Vec<u32>> = std::collections::HashMap::new();
    let key = |p: V3| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64, (p.z / cell).floor() as i64);
    for (k, p) in pos.iter().enumerate() {
        grid.entry(key(*p)).or_default().push(k as u32);
    }
    for (i, p) in pos.iter().enumerate() {
        let (cx, cy, cz) = key(*p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = grid.get(&(cx + dx, cy + dy, cz + dz)) {
                        for &j in list {
                            let j = j as usize;
                            if label[j] != label[i] && (pos[j] - *p).norm2() < reach * reach {
                                return false;
                            }
                        }
                    }
                }
            }
        }
    }
    // Moving apart for good: every pair of fragments recedes, or the closest approach of
    // their centres on straight lines exceeds their radii plus the reach.
    let (x, v) = (&set.center, &set.velocity);
    let mut radius = vec![0.0f64; count];
    for k in 0..n {
        let f = label[k];
        radius[f] = radius[f].max((pos[k] - x[f]).norm());
    }
    for a in 0..count {
        for b in a + 1..count {
            let (dx, dv) = (x[a] - x[b], v[a] - v[b]);
            if dx.dot(dv) >= 0.0 {
                // Receding, and no monomers within reach now: they only get further apart.
                continue;
            }
            let t = -dx.dot(dv) / dv.norm2();
            if (dx + dv * t).norm() <= radius[a] + radius[b] + reach {
                return false;
            }
        }
    }
    true
}

/// The connected components of the contact graph with their sizes and centre-of-mass
/// positions and velocities.
struct FragmentSet {
    label: Vec<usize>,
    count: usize,
    monomers: Vec<usize>,
    center: Vec<V3>,
    velocity: Vec<V3>,
}

impl FragmentSet {
    fn of(pos: &[V3], vel: &[V3], contacts: &[(usize, usize)]) -> FragmentSet {
        let pairs: Vec<(u32, u32)> = contacts.iter().map(|&(i, j)| (i as u32, j as u32)).collect();
        let (label, count) = components(pos.len(), &pairs);
        let (mut monomers, mut center, mut velocity) =
            (vec![0usize; count], vec![V3::ZERO; count], vec![V3::ZERO; count]);
        for (k, &f) in label.iter().enumerate() {
            monomers[f] += 1;
            center[f] += pos[k];
            velocity[f] += vel[k];
        }
        for f in 0..count {
            center[f] = center[f] / monomers[f] as f64;
            velocity[f] = velocity[f] / monomers[f] as f64;
        }
        FragmentSet { label, count, monomers, center, velocity }
    }
}
