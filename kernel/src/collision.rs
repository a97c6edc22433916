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

/// The gap between the closest monomers at the start, in monomer radii: every
/// collision's set-up (`collide`, the worker, `reproduce` and the benches).
pub const DEFAULT_GAP_R: f64 = 0.1;
/// A ledger row every this many steps, the default of every collision (its
/// conservation error is measured at these rows).
pub const DEFAULT_RECORD_EVERY_STEPS: u64 = 100;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CollisionSpec {
    pub velocity_m_s: f64,
    pub impact_parameter: f64,
    pub orientation: Orientation,
    pub seed: u64,
    /// Gap between the closest monomers at the start, in monomer radii.
    pub gap_r: f64,
}

/// The outcome thresholds of §10 (configurable, defaults of the paper).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Thresholds {
    /// sticking if γ > this
    pub sticking_gamma: f64,
    /// bouncing if γ₂ > this and γ + γ₂ > `bouncing_sum`
    pub bouncing_gamma2: f64,
    pub bouncing_sum: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds { sticking_gamma: 0.6, bouncing_gamma2: 0.2, bouncing_sum: 0.95 }
    }
}

/// The stop rule's settings (§10).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct StopRule {
    /// Check every this many steps.
    pub check_every_steps: u64,
    /// Settled sticking: one body holds more than the sticking γ, and the dissipated
    /// energy changed by less than `settle_fraction` of the impact energy over the last
    /// `settle_window_steps`.
    pub settle_window_steps: u64,
    pub settle_fraction: f64,
    pub max_time_s: f64,
}

impl StopRule {
    /// The defaults: check every 200 steps; settled when the dissipation changed by less
    /// than 1e-3 of the impact energy over 5000 steps (1.5 µs at the default dt).
    pub fn with_max_time(max_time_s: f64) -> StopRule {
        StopRule { check_every_steps: 200, settle_window_steps: 5000, settle_fraction: 1e-3, max_time_s }
    }
}

impl CollisionSpec {
    /// Head-on, aligned, seed 1, a gap of 0.1 r.
    pub fn head_on(velocity_m_s: f64) -> CollisionSpec {
        CollisionSpec {
            velocity_m_s,
            impact_parameter: 0.0,
            orientation: Orientation::Aligned,
            seed: 1,
            gap_r: DEFAULT_GAP_R,
        }
    }
}

/// A prepared collision: the scene, which monomers came from the projectile.
pub struct Prepared {
    pub scene: Scene,
    pub velocity_m_s: f64,
    pub projectile_monomers: usize,
    /// Sum of the outer radii (m).
    pub radii_sum_m: f64,
}

impl Prepared {
    /// The default maximum time, 4 (R1 + R2)/v + 2 µs: time to cross twice over and ring.
    pub fn default_max_time_s(&self) -> f64 {
        4.0 * self.radii_sum_m / self.velocity_m_s + 2e-6
    }

    /// The kinetic energy of the two bodies at the start, ½ m Σ|v|², with the monomer
    /// mass of the scene's own material (not the built-in silicate's: another material
    /// has another mass). NaN if the scene's material is invalid (the run refuses it).
    pub fn impact_energy_j(&self) -> f64 {
        let Ok(material) = self.scene.material.resolve() else { return f64::NAN };
        let m = crate::material::Derived::new(&material, self.scene.twist_modulus).mass;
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
    let mut scene = Scene::new(Default::default(), 0.0);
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
}

/// Fragments, γ, γ₂ and the outcome of a state (§10).
pub fn analyse(pos: &[V3], vel: &[V3], contacts: &[(usize, usize)], impact_speed: f64, t: &Thresholds) -> Analysis {
    let n = pos.len();
    let set = FragmentSet::of(pos, vel, contacts);
    let count = set.count;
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

#[derive(Clone, Debug, Serialize)]
pub struct CollisionRun {
    /// A ledger row every this many steps (and at both ends).
    pub record_every_steps: u64,
    /// The maximum time the run ended under: the stop rule's, or further where an
    /// undecided run was continued (`CollisionRunner::extend_undecided`).
    pub max_time_s: f64,
    /// The run was continued past its first maximum time.
    pub extended: bool,
    pub stop_reason: CollisionStop,
    pub steps: u64,
    pub simulated_time_s: f64,
    pub touched_at_s: Option<f64>,
    pub ledger: Vec<LedgerRow>,
    pub analysis: Analysis,
    pub coordination_number_before: f64,
    /// The frames kept (`CollisionRunner::keep_frames`); absent when none were asked for.
    #[serde(skip)]
    pub frames: Option<wire::frames::Frames>,
}

/// A collision's progress at a step boundary: everything a resumed run needs besides
/// the prepared collision (which is rebuilt from the same aggregates and spec).
/// Everything that determined a collision's result, as every result records it (the
/// CLI's `collide` and the worker's collision jobs; the worker adds who ran it and the
/// aggregates' artifact hashes).
#[derive(Clone, Debug, Serialize)]
pub struct Provenance {
    pub code_version: &'static str,
    /// The git commit the kernel was built from, and whether the tree differed from it
    /// then (`true`, `false` or `unknown`).
    pub commit: &'static str,
    pub tree_modified: &'static str,
    /// Backend, precision, adapter and driver.
    #[serde(flatten)]
    pub engine: crate::engine::EngineInfo,
    pub dt_s: f64,
    pub material: crate::Material,
    pub model: crate::model::Model,
    pub projectile: crate::aggregate::Provenance,
    pub target: crate::aggregate::Provenance,
    /// The recipes the aggregates were built from, where they were (`with_recipes`):
    /// what `bouncemap reproduce` rebuilds them from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub projectile_recipe: Option<wire::Recipe>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_recipe: Option<wire::Recipe>,
    /// SHA-256 of the aggregates' files (`aggregate::format`), hex.
    pub projectile_sha256: String,
    pub target_sha256: String,
    pub collision: CollisionSpec,
    pub stop_rule: StopRule,
    pub thresholds: Thresholds,
    /// The ledger's cadence (its conservation error depends on it); set by `Report::new`.
    pub record_every_steps: u64,
    /// The energy tolerance the run was judged by (`Report::new`; `reproduce` judges
    /// its re-run by the same), and whether `dt_s` was fixed by the user or chosen by
    /// the step plan.
    pub energy_tolerance: f64,
    pub dt_fixed: bool,
    pub threads: usize,
}

impl Provenance {
    /// The provenance of a run on `sim` of these aggregates under these rules.
    pub fn of(
        sim: &dyn Engine,
        projectile: &crate::aggregate::Aggregate,
        target: &crate::aggregate::Aggregate,
        collision: &CollisionSpec,
        stop_rule: &StopRule,
        thresholds: &Thresholds,
        threads: usize,
    ) -> Provenance {
        Provenance {
            code_version: env!("CARGO_PKG_VERSION"),
            commit: env!("BOUNCEMAP_COMMIT"),
            tree_modified: env!("BOUNCEMAP_TREE_MODIFIED"),
            engine: sim.info(),
            dt_s: sim.dt(),
            material: sim.material().clone(),
            model: *sim.model(),
            projectile: projectile.provenance.clone(),
            target: target.provenance.clone(),
            projectile_recipe: None,
            target_recipe: None,
            projectile_sha256: sha256_hex(&crate::aggregate::format::to_bytes(projectile)),
            target_sha256: sha256_hex(&crate::aggregate::format::to_bytes(target)),
            collision: collision.clone(),
            stop_rule: *stop_rule,
            thresholds: *thresholds,
            record_every_steps: 0,
            energy_tolerance: wire::accuracy::DEFAULT_ENERGY_TOLERANCE,
            dt_fixed: false,
            threads,
        }
    }
}

pub use wire::sha256_hex;

impl Provenance {
    /// The recipes the two aggregates were built from.
    pub fn with_recipes(mut self, projectile: Option<wire::Recipe>, target: Option<wire::Recipe>) -> Provenance {
        self.projectile_recipe = projectile;
        self.target_recipe = target;
        self
    }
}

/// What a finished collision reports (§10), the same for `bouncemap collide` and the
/// worker's result (which sends the ledger as an artifact and adds who ran it).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub gamma: f64,
    pub gamma2: f64,
    /// The verdict (`wire::accuracy::verdict`): the classifier's outcome when the run
    /// decided it within the tolerance, else `undecided` or `inaccurate`.
    pub outcome: Outcome,
    /// The classifier's outcome of the end state, whatever the verdict.
    pub provisional_outcome: Outcome,
    /// The recorded run's time step and the tolerance it was judged by.
    pub dt_s: f64,
    pub energy_tolerance: f64,
    /// Earlier runs at larger steps whose error missed the tolerance.
    pub rejected_attempts: Vec<Attempt>,
    pub fragments: usize,
    /// The largest fragments first (at most 10).
    pub fragment_list: Vec<Fragment>,
    pub restitution: Option<f64>,
    pub coordination_number_before: f64,
    pub coordination_number_after: f64,
    pub stop_reason: CollisionStop,
    pub simulated_time_s: f64,
    pub max_time_s: f64,
    pub touched_at_s: Option<f64>,
    pub steps: u64,
    pub monomers: usize,
    pub impact_energy_j: f64,
    /// The ledger's conservation error (`ledger::energy_error_rel`).
    pub energy_error_rel: f64,
    /// SHA-256 of the final state (`Engine::final_state`'s particles, contacts, their
    /// layout and time, as JSON): equal bits, equal hash.
    pub final_state_sha256: String,
    pub provenance: Provenance,
}

impl Report {
    /// The report of a finished run of `prep` on `sim` with this provenance, judged by
    /// the attempts' plan (the run is the last of `attempts`).
    pub fn new(
        run: &CollisionRun,
        prep: &Prepared,
        sim: &mut dyn Engine,
        mut provenance: Provenance,
        attempts: &Attempts,
    ) -> Result<Report, KernelError> {
        provenance.record_every_steps = run.record_every_steps;
        // An extended run's maximum time is the one it ran to (`reproduce` runs to it).
        provenance.stop_rule.max_time_s = run.max_time_s;
        provenance.energy_tolerance = attempts.plan.tolerance;
        provenance.dt_fixed = attempts.plan.fixed_dt_s.is_some();
        let energy_error_rel = crate::ledger::energy_error_rel(&run.ledger);
        let s = sim.final_state(&prep.scene)?;
        // The state alone (particles, contacts and their layout, time), not the settings
        // the template carries.
        let state = serde_json::to_string(&(&s.particles, &s.initial_contacts, &s.contact_layout, s.start_time_s))
            .expect("a state serialises");
        let a = &run.analysis;
        Ok(Report {
            gamma: a.gamma,
            gamma2: a.gamma2,
            outcome: wire::accuracy::verdict(a.outcome, run.stop_reason, energy_error_rel, attempts.plan.tolerance),
            provisional_outcome: a.outcome,
            dt_s: sim.dt(),
            energy_tolerance: attempts.plan.tolerance,
            rejected_attempts: attempts.rejected.clone(),
            fragments: a.fragment_count,
            fragment_list: a.fragments.clone(),
            restitution: a.restitution,
            coordination_number_before: run.coordination_number_before,
            coordination_number_after: a.coordination_number,
            stop_reason: run.stop_reason,
            simulated_time_s: run.simulated_time_s,
            max_time_s: run.max_time_s,
            touched_at_s: run.touched_at_s,
            steps: run.steps,
            monomers: prep.scene.particles.positions_m.len(),
            impact_energy_j: prep.impact_energy_j(),
            energy_error_rel,
            final_state_sha256: sha256_hex(state.as_bytes()),
            provenance,
        })
    }
}

/// A collision's progress at any step: everything the step depends on (the state with
/// its forces and its contact store's layout, the stop rule's history, the ledger and
/// its running sums), so a resumed run ends as the uninterrupted one would, bit for bit
/// on the CPU backend (`kernel/tests/resume.rs`). Serialises to JSON.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    pub version: u32,
    /// The kernel state (`Engine::final_state`).
    pub state: Scene,
    pub step: u64,
    pub touched_at_s: Option<f64>,
    pub diss_history: Vec<(u64, f64)>,
    pub ledger: Vec<LedgerRow>,
    pub coordination_number_before: f64,
    /// The ledger row at `step` (its booked energies are the running sums a resumed run
    /// continues from; the last recorded row may be older). Absent in older
    /// checkpoints, which resume from the last recorded row.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counters: Option<LedgerRow>,
    /// The backend's running sums where a row would round or fold them
    /// (`Engine::exact_sums`; then `counters` is absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_sums: Option<Vec<f64>>,
    /// The frames kept so far (`crate::frames::FrameLog`); absent when none are kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<crate::frames::FrameLog>,
    /// The runs of this collision before this one, which missed the tolerance
    /// (`Attempts`): set by the caller that keeps them; this run's step is the state's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rejected_attempts: Vec<Attempt>,
}

/// The checkpoint format's version (in `wire`: the coordinator checks uploads against it).
pub const CHECKPOINT_VERSION: u32 = wire::CHECKPOINT_VERSION;

/// A collision being run: step it in pieces (`advance`), checkpoint between pieces,
/// `finish` when the stop rule has fired.
pub struct CollisionRunner<'a> {
    prep: &'a Prepared,
    rule: StopRule,
    thresholds: Thresholds,
    record_every: u64,
    sim: Box<dyn Engine>,
    step: u64,
    max_steps: u64,
    touched_at: Option<f64>,
    diss_history: Vec<(u64, f64)>,
    ledger: Vec<LedgerRow>,
    nc_before: f64,
    reach: f64,
    stop: Option<CollisionStop>,
    /// `prep.impact_energy_j()`, once.
    impact_energy_j: f64,
    frames: FrameLog,
    extended: bool,
}

impl<'a> CollisionRunner<'a> {
    pub fn new(
        prep: &'a Prepared,
        rule: &StopRule,
        thresholds: &Thresholds,
        record_every: u64,
    ) -> Result<CollisionRunner<'a>, KernelError> {
        Self::new_on(&Backend::Cpu, prep, rule, thresholds, record_every)
    }

    /// As `new`, on a given backend.
    pub fn new_on(
        backend: &Backend,
        prep: &'a Prepared,
        rule: &StopRule,
        thresholds: &Thresholds,
        record_every: u64,
    ) -> Result<CollisionRunner<'a>, KernelError> {
        let mut sim = backend.create(&prep.scene)?;
        sim.set_split(prep.projectile_monomers);
        let nc_before = 2.0 * sim.snapshot()?.pairs.len() as f64 / sim.len() as f64;
        let first = sim.ledger_row()?;
        crate::engine::check_finite(sim.as_mut(), &first)?;
        let ledger = vec![first];
        Ok(Self::with(prep, rule, thresholds, record_every, sim, 0, None, Vec::new(), ledger, nc_before))
    }

    /// Continue from a checkpoint of the same prepared collision.
    pub fn resume(
        prep: &'a Prepared,
        rule: &StopRule,
        thresholds: &Thresholds,
        record_every: u64,
        cp: Checkpoint,
    ) -> Result<CollisionRunner<'a>, KernelError> {
        Self::resume_on(&Backend::Cpu, prep, rule, thresholds, record_every, cp)
    }

    /// As `resume`, on a given backend.
    pub fn resume_on(
        backend: &Backend,
        prep: &'a Prepared,
        rule: &StopRule,
        thresholds: &Thresholds,
        record_every: u64,
        cp: Checkpoint,
    ) -> Result<CollisionRunner<'a>, KernelError> {
        if cp.version != CHECKPOINT_VERSION {
            return Err(KernelError::invalid(
                "checkpoint.version",
                format!("{} is not the supported version {CHECKPOINT_VERSION}", cp.version),
            ));
        }
        if cp.state.particles.positions_m.len() != prep.scene.particles.positions_m.len() {
            return Err(KernelError::invalid("checkpoint.state", "monomer count differs from the prepared collision"));
        }
        let last = cp.ledger.last().ok_or_else(|| KernelError::invalid("checkpoint.ledger", "empty"))?;
        let counters = cp.counters.as_ref().unwrap_or(last);
        if counters.step != cp.step && cp.counters.is_some() {
            return Err(KernelError::invalid("checkpoint.counters", "is not the row of the checkpoint's step"));
        }
        let mut sim = backend.create(&cp.state)?;
        sim.set_split(prep.projectile_monomers);
        sim.restore_counters(cp.step, counters)?;
        if let Some(sums) = &cp.exact_sums {
            sim.restore_exact_sums(sums)?;
        }
        let mut r = Self::with(
            prep,
            rule,
            thresholds,
            record_every,
            sim,
            cp.step,
            cp.touched_at_s,
            cp.diss_history,
            cp.ledger,
            cp.coordination_number_before,
        );
        if let Some(f) = cp.frames {
            r.frames = f;
        }
        Ok(r)
    }

    #[allow(clippy::too_many_arguments)]
    fn with(
        prep: &'a Prepared,
        rule: &StopRule,
        thresholds: &Thresholds,
        record_every: u64,
        sim: Box<dyn Engine>,
        step: u64,
        touched_at: Option<f64>,
        diss_history: Vec<(u64, f64)>,
        ledger: Vec<LedgerRow>,
        nc_before: f64,
    ) -> CollisionRunner<'a> {
        // "Within interaction range": closer than the break distance 2r + δ_c.
        let reach = 2.0 * sim.derived().radius + sim.derived().pair.delta_c;
        let max_steps = (rule.max_time_s / sim.dt()).ceil() as u64;
        CollisionRunner {
            prep,
            rule: *rule,
            thresholds: *thresholds,
            record_every: record_every.max(1),
            sim,
            step,
            max_steps,
            touched_at,
            diss_history,
            ledger,
            nc_before,
            reach,
            stop: None,
            impact_energy_j: prep.impact_energy_j(),
            frames: FrameLog::new(0, rule.check_every_steps),
            extended: false,
        }
    }

    /// Keep `n` frames of the collision (`crate::frames`: end, touch, turning point,
    /// start, then evenly spaced ones). Call before the first `advance`; a resumed
    /// runner keeps its checkpoint's frames when it asked for the same `n`.
    pub fn keep_frames(&mut self, n: u32) -> Result<(), KernelError> {
        if self.frames.keep == n.min(wire::frames::MAX_FRAMES) {
            return Ok(());
        }
        self.frames = FrameLog::new(n, self.rule.check_every_steps);
        if self.step == 0 && self.frames.wants_start() {
            let s = self.sim.snapshot()?;
            self.frames.set_start(&s);
        }
        Ok(())
    }

    pub fn step(&self) -> u64 {
        self.step
    }
    pub fn max_steps(&self) -> u64 {
        self.max_steps
    }
    pub fn sim(&self) -> &dyn Engine {
        self.sim.as_ref()
    }
    pub fn last_row(&self) -> &LedgerRow {
        self.ledger.last().expect("a ledger has its first row")
    }
    pub fn is_done(&self) -> bool {
        self.stop.is_some() || self.step >= self.max_steps
    }

    /// A run that reached its maximum time before the stop rule fired (it would be
    /// `undecided`) continues from where it is up to `cap_s` (`extend_undecided`): the
    /// stop rule's maximum time becomes `cap_s` and `advance` goes on. Returns whether
    /// it did; a run that stopped by the rule, or a cap not beyond the maximum time, is
    /// left as it is. The same steps as one run with `cap_s` as its maximum time.
    pub fn extend_undecided(&mut self, cap_s: f64) -> bool {
        let beyond = cap_s.partial_cmp(&self.rule.max_time_s) == Some(std::cmp::Ordering::Greater);
        if self.stop.is_some() || self.step < self.max_steps || !beyond {
            return false;
        }
        self.rule.max_time_s = cap_s;
        self.max_steps = (cap_s / self.sim.dt()).ceil() as u64;
        self.extended = self.step < self.max_steps;
        self.extended
    }

    pub fn checkpoint(&mut self) -> Result<Checkpoint, KernelError> {
        let exact = self.sim.exact_sums()?;
        Ok(Checkpoint {
            version: CHECKPOINT_VERSION,
            state: self.sim.final_state(&self.prep.scene)?,
            step: self.step,
            touched_at_s: self.touched_at,
            diss_history: self.diss_history.clone(),
            ledger: self.ledger.clone(),
            coordination_number_before: self.nc_before,
            // A backend with exact sums is read without a ledger row (which would fold
            // its pending losses early); the others give the row of this step.
            counters: if exact.is_some() { None } else { Some(self.sim.ledger_row()?) },
            exact_sums: exact,
            frames: (self.frames.keep > 0).then(|| self.frames.clone()),
            rejected_attempts: Vec::new(),
        })
    }

    /// Run up to `steps` more steps; stops early when the stop rule fires. Returns
    /// whether the collision is finished. `progress` sees each recorded ledger row.
    pub fn advance(&mut self, steps: u64, mut progress: impl FnMut(&LedgerRow, u64)) -> Result<bool, KernelError> {
        let n = self.sim.len();
        let dt = self.sim.dt();
        let end = self.step.saturating_add(steps).min(self.max_steps);
        let (check_every, record_every) = (self.rule.check_every_steps.max(1), self.record_every);
        while self.stop.is_none() && self.step < end {
            // To the next check, record or end, in one piece (the GPU runs it in one go).
            let next =
                end.min((self.step / check_every + 1) * check_every).min((self.step / record_every + 1) * record_every);
            self.sim.advance(next - self.step)?;
            self.step = next;
            let step = self.step;
            // The engine watches every step: a contact between the aggregates may form
            // and break between checks.
            if self.touched_at.is_none() {
                if let Some(s) = self.sim.touched_step()? {
                    self.touched_at = Some(s as f64 * dt);
                }
            }
            let check = step.is_multiple_of(check_every);
            let record = step.is_multiple_of(record_every);
            if !(record || check) {
                continue;
            }
            let row = self.sim.ledger_row()?;
            crate::engine::check_finite(self.sim.as_mut(), &row)?;
            if record {
                progress(&row, self.max_steps);
                self.ledger.push(row.clone());
            }
            if check && self.touched_at.is_some() {
                // γ now: debris flying off a body that holds most of the mass does not
                // decide the outcome (the body may still break up); that case ends
                // when the dissipation settles.
                let snap = self.sim.snapshot()?;
                if self.frames.keep > 0 {
                    let elastic = row.u_normal + row.u_roll + row.u_slide + row.u_twist;
                    self.frames.observe(step, step as f64 * dt, elastic, &snap);
                }
                let set = FragmentSet::of(&snap.pos, &snap.vel, &snap.pairs);
                let gamma = *set.monomers.iter().max().unwrap() as f64 / n as f64;
                let dominant = gamma > self.thresholds.sticking_gamma;
                if !dominant && separated(&snap.pos, &set, self.reach) {
                    self.stop = Some(CollisionStop::Separated);
                    break;
                }
                let diss = row.diss_contact
                    + row.diss_damping
                    + row.diss_rolling
                    + row.diss_sliding
                    + row.diss_twisting
                    + row.diss_viscous;
                self.diss_history.push((step, diss));
                // the dissipation of a window ago, if the run is that old
                let window = self.rule.settle_window_steps;
                let then = self.diss_history.iter().rev().find(|(s, _)| s + window <= step).copied();
                if let (true, Some((_, d0))) = (dominant, then) {
                    if (diss - d0).abs() < self.rule.settle_fraction * self.impact_energy_j {
                        self.stop = Some(CollisionStop::Settled);
                        break;
                    }
                }
                // Older entries than the one a window ago are never looked at again.
                if let Some(k) = self.diss_history.iter().rposition(|(s, _)| s + window <= step) {
                    self.diss_history.drain(..k);
                }
            }
        }
        Ok(self.is_done())
    }

    /// The result (call when `advance` returned true; earlier, it is the result so far
    /// with stop reason `max_time`).
    pub fn finish(mut self) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
        let mut stop = self.stop.unwrap_or(CollisionStop::MaxTime);
        if self.touched_at.is_none() && stop == CollisionStop::MaxTime {
            stop = CollisionStop::NoContact;
        }
        if self.ledger.last().map(|r| r.step) != Some(self.sim.step_count()) {
            self.ledger.push(self.sim.ledger_row()?);
        }
        let snap = self.sim.snapshot()?;
        let analysis = analyse(&snap.pos, &snap.vel, &snap.pairs, self.prep.velocity_m_s, &self.thresholds);
        let frames = std::mem::take(&mut self.frames).finish(
            self.step,
            self.step as f64 * self.sim.dt(),
            &snap,
            self.sim.derived().radius,
            self.prep.projectile_monomers,
        );
        let run = CollisionRun {
            record_every_steps: self.record_every,
            max_time_s: self.rule.max_time_s,
            extended: self.extended,
            stop_reason: stop,
            steps: self.step,
            simulated_time_s: self.step as f64 * self.sim.dt(),
            touched_at_s: self.touched_at,
            ledger: self.ledger,
            analysis,
            coordination_number_before: self.nc_before,
            frames,
        };
        Ok((run, self.sim))
    }
}

/// The runs of one collision under a step plan (`wire::accuracy`, docs/accuracy.md):
/// the step the next run takes, and after each run whether it is recorded or the
/// collision runs again from the start at a smaller step. `collide`, the worker and
/// `reproduce` drive their runs through it.
#[derive(Clone, Debug)]
pub struct Attempts {
    pub plan: StepPlan,
    pub max_time_s: f64,
    /// The runs so far that missed the tolerance, oldest first.
    pub rejected: Vec<Attempt>,
    dt_s: f64,
}

impl Attempts {
    /// The first run of a collision at `velocity_m_s` with this maximum time.
    pub fn new(plan: StepPlan, velocity_m_s: f64, max_time_s: f64) -> Attempts {
        Attempts { plan, max_time_s, rejected: Vec::new(), dt_s: plan.first(velocity_m_s, max_time_s) }
    }

    /// Continue a run from its checkpoint: its rejected runs, its step the state's.
    pub fn resumed(plan: StepPlan, max_time_s: f64, cp: &Checkpoint) -> Attempts {
        Attempts { plan, max_time_s, rejected: cp.rejected_attempts.clone(), dt_s: cp.state.dt_s }
    }

    /// The step of the current run.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// After a finished run at `dt_s()`: `true` when it missed the tolerance and a run at
    /// a smaller step may still meet it (the run is then rejected and `dt_s()` is the new
    /// step); `false` when this run is the one to record (met, or nothing left to try).
    pub fn rerun(&mut self, run: &CollisionRun) -> bool {
        let err = crate::ledger::energy_error_rel(&run.ledger);
        if self.plan.meets(err) {
            return false;
        }
        let mut tried = self.rejected.clone();
        tried.push(Attempt {
            dt_s: self.dt_s,
            steps: run.steps,
            energy_error_rel: err,
            stop_reason: run.stop_reason,
            provisional_outcome: run.analysis.outcome,
        });
        match self.plan.next(&tried, self.max_time_s) {
            Some(dt) => {
                self.rejected = tried;
                self.dt_s = dt;
                true
            }
            None => false,
        }
    }
}

/// How a collision is run, besides its step plan: the stop rule and thresholds, the
/// ledger's cadence, the frames kept (0: none) and how far an undecided run continues.
#[derive(Clone, Copy, Debug)]
pub struct RunSettings {
    pub rule: StopRule,
    pub thresholds: Thresholds,
    pub record_every: u64,
    pub keep_frames: u32,
    /// A run that reaches its maximum time undecided continues from where it is up to
    /// this maximum time (`extend_undecided` of a sweep: a factor of the max time).
    pub extend_to_s: Option<f64>,
}

impl RunSettings {
    /// The defaults of every collision at this maximum time.
    pub fn with_max_time(max_time_s: f64) -> RunSettings {
        RunSettings {
            rule: StopRule::with_max_time(max_time_s),
            thresholds: Thresholds::default(),
            record_every: DEFAULT_RECORD_EVERY_STEPS,
            keep_frames: 0,
            extend_to_s: None,
        }
    }
}

/// Run a prepared collision to its recorded run under `attempts`' step plan: from the
/// start at `attempts.dt_s()`, continued past its maximum time where it is undecided
/// and `extend_to_s` allows, again from the start at a smaller step while a run misses
/// the tolerance and the plan allows (`Attempts::rerun`). `each` sees the runner after
/// every piece (a progress bar). The callers that do not checkpoint (`collide`,
/// `reproduce`, tests, benches); the worker, which checkpoints between pieces, drives
/// the same `Attempts` and extension itself.
pub fn run_checked(
    backend: &Backend,
    prep: &mut Prepared,
    settings: &RunSettings,
    attempts: &mut Attempts,
    mut each: impl FnMut(&CollisionRunner, &Attempts),
) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
    loop {
        prep.scene.dt_s = attempts.dt_s();
        let mut runner =
            CollisionRunner::new_on(backend, prep, &settings.rule, &settings.thresholds, settings.record_every)?;
        if settings.keep_frames > 0 {
            runner.keep_frames(settings.keep_frames)?;
        }
        loop {
            while !runner.advance(settings.rule.check_every_steps, |_, _| {})? {
                each(&runner, attempts);
            }
            if !settings.extend_to_s.is_some_and(|cap| runner.extend_undecided(cap)) {
                break;
            }
        }
        each(&runner, attempts);
        let (run, sim) = runner.finish()?;
        if !attempts.rerun(&run) {
            return Ok((run, sim));
        }
    }
}

/// Run a prepared collision until the stop rule fires. `progress` sees each ledger row.
pub fn run(
    prep: &Prepared,
    rule: &StopRule,
    thresholds: &Thresholds,
    record_every: u64,
    progress: impl FnMut(&LedgerRow, u64),
) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
    run_on(&Backend::Cpu, prep, rule, thresholds, record_every, progress)
}

/// As `run`, on a given backend.
pub fn run_on(
    backend: &Backend,
    prep: &Prepared,
    rule: &StopRule,
    thresholds: &Thresholds,
    record_every: u64,
    mut progress: impl FnMut(&LedgerRow, u64),
) -> Result<(CollisionRun, Box<dyn Engine>), KernelError> {
    let mut runner = CollisionRunner::new_on(backend, prep, rule, thresholds, record_every)?;
    progress(runner.last_row(), runner.max_steps());
    runner.advance(u64::MAX, progress)?;
    runner.finish()
}
