//! The CPU backend: the reference step of docs/physics.md §8 in f64, parallel with rayon
//! and deterministic (fixed chunking and fixed summation order: the same input gives
//! the same bits whatever the thread count).
//!
//! Layout shared with the GPU backend (ARCHITECTURE.md, "The step"):
//! - particles as structure of arrays;
//! - contact state stored once, in a dense store (`contacts`, free entries reused
//!   last-in first-out), each contact naming its monomers i < j;
//! - `CONTACT_SLOTS` slots per particle; `adj[p*S + k]` holds a contact id (with
//!   `SIDE_J` set when p is the contact's j) or EMPTY. More is an overflow error;
//! - one pass evaluates every contact (force on i, torque on i, torque on j),
//!   a second gathers per particle over its slots in slot order (no float atomics);
//! - formation candidates from a Verlet list with a skin, built from a cell list by
//!   counting sort.

use crate::jkr::{jkr_potential_ratio, jkr_sqrt_radius_ratio};
pub(crate) use crate::laws::Contact;
pub use crate::laws::{alpha, damping_coefficient, pair_contact_flat, pair_potentials};
use crate::laws::{pair_contact, wall_contact, ContactOut, PairBooks, Pass, WallContact};
use crate::ledger::{Dissipation, LedgerRow, Potentials};
use crate::material::{Derived, Material};
use crate::math::{Quat, V3};
use crate::model::model_from_scene;
pub use crate::model::{Damping, Law, Model};
use crate::scene::{self, ContactRule, InitialContacts, Scene};
use crate::{KernelError, CONTACT_SLOTS as S};
use rayon::prelude::*;
use serde::Serialize;

pub(crate) const EMPTY: u32 = u32::MAX;
/// Set in a slot entry when the particle is the j (higher-index) side of the contact.
const SIDE_J: u32 = 1 << 31;
/// Contacts per parallel work item of the contact pass.
const CONTACT_CHUNK: usize = 2048;
/// Particles per parallel work item. Fixed, so that sums do not depend on threads.
const CHUNK: usize = 256;
/// Verlet skin as a fraction of the monomer radius: the candidate list holds pairs
/// closer than 2r(1 + SKIN/2) and is rebuilt when a particle moved SKIN·r/2.
pub(crate) const SKIN: f64 = 0.2;

#[derive(Clone, Copy, Debug)]
struct WallState {
    point: V3,
    normal: V3,
    velocity: V3,
}

#[derive(Default)]
struct ChunkSums {
    diss: Dissipation,
    pot: Potentials,
    contacts: usize,
    broken: Vec<u32>,
    work_wall: f64,
}

impl ChunkSums {
    /// Per-chunk sums added in chunk order (the fixed order keeps runs deterministic).
    fn total(parts: Vec<ChunkSums>) -> ChunkSums {
        let mut total = ChunkSums::default();
        for part in parts {
            total.merge(part);
        }
        total
    }

    fn merge(&mut self, o: ChunkSums) {
        self.diss.add(&o.diss);
        self.pot.add(&o.pot);
        self.contacts += o.contacts;
        self.broken.extend(o.broken);
        self.work_wall += o.work_wall;
    }
}

/// Where a contact comes from: present at t = 0 (previous δ = its δ) or formed in
/// the run (it touched at δ = 0, §4).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Origin {
    Initial,
    Formed,
}

/// Why a run stopped (a scene runs for its duration; collisions have their own rule).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    Duration,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunOutcome {
    pub steps: u64,
    pub simulated_time_s: f64,
    pub stop_reason: StopReason,
    pub contacts: usize,
    pub energy_error_rel: f64,
    pub ledger: Vec<LedgerRow>,
}

pub struct CpuSim {
    pub derived: Derived,
    pub material: Material,
    pub model: Model,
    pub dt: f64,
    pub time: f64,
    pub step_count: u64,
    n: usize,
    pub(crate) pos: Vec<V3>,
    pub(crate) vel: Vec<V3>,
    pub(crate) omega: Vec<V3>,
    pub(crate) quat: Vec<Quat>,
    pub(crate) force: Vec<V3>,
    pub(crate) torque: Vec<V3>,
    /// Per particle `S` slots: a contact id, with `SIDE_J` set on the j side.
    adj: Vec<u32>,
    /// Free entries of `contacts`, reused last-in first-out (deterministic).
    free: Vec<u32>,
    pub(crate) contacts: Vec<Contact>,
    out: Vec<ContactOut>,
    walls: Vec<WallState>,
    wall_contacts: Vec<WallContact>,
    wall_force: Vec<V3>,
    wall_torque: Vec<V3>,
    // Verlet list of formation candidates (j > i), CSR.
    cand_start: Vec<u32>,
    cand: Vec<u32>,
    /// Whether candidate pair `cand[k]` is a contact now (kept in step with `adj`).
    cand_touching: Vec<bool>,
    pos_at_build: Vec<V3>,
    neighbor_builds: u64,
    pub(crate) diss: Dissipation,
    work_wall: f64,
    /// Potentials of the wall contacts at the last wall pass.
    wall_pot: Potentials,
    n_contacts: usize,
    /// Monomers below `split` are one body (0: no split), and the first step with a
    /// contact across it.
    split: usize,
    touched_step: Option<u64>,
}

fn check_vectors(field: &str, v: &[[f64; 3]], n: usize) -> Result<(), KernelError> {
    if !v.is_empty() && v.len() != n {
        return Err(KernelError::invalid(field, format!("has {} entries, positions_m has {n}", v.len())));
    }
    if let Some(k) = v.iter().position(|a| a.iter().any(|x| !x.is_finite())) {
        return Err(KernelError::invalid(&format!("{field}[{k}]"), "must be finite numbers"));
    }
    Ok(())
}

impl CpuSim {
    /// Validate a scene and set up its state (contacts of t = 0, forces of t = 0).
    pub fn new(scene: &Scene) -> Result<CpuSim, KernelError> {
        let material = scene.material.resolve()?;
        let model = model_from_scene(scene)?;
        let derived = Derived::new(&material, model.twist_modulus);
        let dt = scene.dt_s;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(KernelError::invalid("dt_s", format!("must be a finite number > 0, got {dt}")));
        }
        if dt > derived.max_dt_s() && !scene.allow_large_dt {
            return Err(KernelError::TimeStepTooLarge { dt_s: dt, limit_s: derived.max_dt_s() });
        }
        if !(scene.duration_s.is_finite() && scene.duration_s >= 0.0) {
            return Err(KernelError::invalid(
                "duration_s",
                format!("must be a finite number >= 0, got {}", scene.duration_s),
            ));
        }
        if scene.record_every_steps == 0 {
            return Err(KernelError::invalid("record_every_steps", "must be >= 1"));
        }
        // Cost bounds: a run that would never end, or whose ledger would not fit in memory.
        let steps = scene.duration_s / dt;
        let limit = scene.max_steps.unwrap_or(crate::scene::DEFAULT_MAX_STEPS);
        if steps > limit as f64 {
            return Err(KernelError::invalid(
                "duration_s",
                format!(
                    "{} s at dt_s {dt:e} is {steps:.3e} steps, more than the limit of {limit:.1e} \
                     (set \"max_steps\" to run longer)",
                    scene.duration_s
                ),
            ));
        }
        let rows = steps / scene.record_every_steps as f64;
        if rows > crate::scene::MAX_LEDGER_ROWS as f64 {
            return Err(KernelError::invalid(
                "record_every_steps",
                format!(
                    "{} records {rows:.3e} ledger rows over {steps:.3e} steps, more than {:.0e}; record less often",
                    scene.record_every_steps,
                    crate::scene::MAX_LEDGER_ROWS as f64
                ),
            ));
        }
        let p = &scene.particles;
        let n = p.positions_m.len();
        if n == 0 {
            return Err(KernelError::invalid("particles.positions_m", "needs at least one particle"));
        }
        if n >= (u32::MAX as usize) / S {
            return Err(KernelError::invalid(
                "particles.positions_m",
                format!("{n} particles exceed the limit {}", u32::MAX as usize / S - 1),
            ));
        }
        check_vectors("particles.positions_m", &p.positions_m, n)?;
        check_vectors("particles.velocities_m_s", &p.velocities_m_s, n)?;
        check_vectors("particles.angular_velocities_rad_s", &p.angular_velocities_rad_s, n)?;
        check_vectors("particles.forces_n", &p.forces_n, n)?;
        check_vectors("particles.torques_n_m", &p.torques_n_m, n)?;
        if p.forces_n.is_empty() != p.torques_n_m.is_empty() {
            return Err(KernelError::invalid("particles.forces_n", "forces_n and torques_n_m come together"));
        }
        let vecs = |v: &[[f64; 3]]| -> Vec<V3> {
            if v.is_empty() {
                vec![V3::ZERO; n]
            } else {
                v.iter().map(|a| V3::from_array(*a)).collect()
            }
        };
        let quat = if p.orientations.is_empty() {
            vec![Quat::IDENTITY; n]
        } else {
            if p.orientations.len() != n {
                return Err(KernelError::invalid(
                    "particles.orientations",
                    format!("has {} entries, positions_m has {n}", p.orientations.len()),
                ));
            }
            let mut q = Vec::with_capacity(n);
            for (k, a) in p.orientations.iter().enumerate() {
                let qq = Quat::from_array(*a);
                if !(qq.norm().is_finite() && (qq.norm() - 1.0).abs() < 1e-6) {
                    return Err(KernelError::invalid(
                        &format!("particles.orientations[{k}]"),
                        "must be a unit quaternion [w, x, y, z]",
                    ));
                }
                q.push(qq.normalized());
            }
            q
        };
        let mut walls = Vec::new();
        for (k, w) in scene.walls.iter().enumerate() {
            let nrm = V3::from_array(w.normal);
            let ok = [w.point_m, w.normal, w.velocity_m_s].iter().all(|a| a.iter().all(|x| x.is_finite()));
            if !ok || nrm.norm() == 0.0 {
                return Err(KernelError::invalid(&format!("walls[{k}]"), "needs finite numbers and a non-zero normal"));
            }
            walls.push(WallState {
                point: V3::from_array(w.point_m),
                normal: nrm.normalized(),
                velocity: V3::from_array(w.velocity_m_s),
            });
        }
        let nw = walls.len();
        let mut sim = CpuSim {
            derived,
            material,
            model,
            dt,
            time: scene.start_time_s,
            step_count: 0,
            n,
            pos: vecs(&p.positions_m),
            vel: vecs(&p.velocities_m_s),
            omega: vecs(&p.angular_velocities_rad_s),
            quat,
            force: vec![V3::ZERO; n],
            torque: vec![V3::ZERO; n],
            adj: vec![EMPTY; n * S],
            free: Vec::new(),
            contacts: Vec::with_capacity(6 * n),
            out: Vec::with_capacity(6 * n),
            walls,
            wall_contacts: vec![WallContact::default(); n * nw],
            wall_force: if nw > 0 { vec![V3::ZERO; n] } else { Vec::new() },
            wall_torque: if nw > 0 { vec![V3::ZERO; n] } else { Vec::new() },
            cand_start: Vec::new(),
            cand: Vec::new(),
            cand_touching: Vec::new(),
            pos_at_build: Vec::new(),
            neighbor_builds: 0,
            diss: Dissipation::default(),
            work_wall: 0.0,
            wall_pot: Potentials::default(),
            n_contacts: 0,
            split: 0,
            touched_step: None,
        };
        sim.build_candidates()?;
        match &scene.initial_contacts {
            InitialContacts::Rule(ContactRule::None) => {}
            InitialContacts::Rule(ContactRule::Auto) => {
                let two_r2 = (2.0 * sim.derived.radius).powi(2);
                let mut pairs = Vec::new();
                for i in 0..n {
                    for &j in sim.candidates(i) {
                        if (sim.pos[i] - sim.pos[j as usize]).norm2() < two_r2 {
                            pairs.push((i, j as usize));
                        }
                    }
                }
                for (i, j) in pairs {
                    sim.insert_contact(i, j, Origin::Initial, None)?;
                }
            }
            InitialContacts::List(list) => {
                for (k, cs) in list.iter().enumerate() {
                    let field = format!("initial_contacts[{k}]");
                    if cs.i >= n || cs.j >= n || cs.i == cs.j {
                        return Err(KernelError::invalid(
                            &field,
                            format!("i and j must be distinct indices below {n}"),
                        ));
                    }
                    let (i, j) = (cs.i.min(cs.j), cs.i.max(cs.j));
                    if sim.owned_partners(i).any(|p| p == j) {
                        return Err(KernelError::invalid(&field, format!("duplicate contact {i}-{j}")));
                    }
                    let d = (sim.pos[i] - sim.pos[j]).norm();
                    if 2.0 * sim.derived.radius - d < -sim.derived.pair.delta_c {
                        return Err(KernelError::invalid(
                            &field,
                            format!("monomers {i} and {j} are {d:e} m apart, beyond the break distance 2r + δ_c"),
                        ));
                    }
                    sim.insert_contact(i, j, Origin::Initial, Some(cs))?;
                }
            }
        }
        sim.sync_touching();
        // Forces of t = 0 (velocity Verlet needs F(t)); the booked formation energy of
        // initial contacts is not a dissipation: they exist before the run.
        sim.diss = Dissipation::default();
        let sums = sim.contact_pass(Pass::Initial);
        sim.n_contacts = sums.contacts;
        if sim.model.walls {
            let w = sim.wall_pass(Pass::Initial);
            sim.wall_pot = w.pot;
            sim.n_contacts += w.contacts;
        }
        sim.gather_forces_only();
        if !p.forces_n.is_empty() {
            sim.force = vecs(&p.forces_n);
            sim.torque = vecs(&p.torques_n_m);
        }
        Ok(sim)
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    pub fn positions(&self) -> &[V3] {
        &self.pos
    }
    pub fn velocities(&self) -> &[V3] {
        &self.vel
    }
    pub fn angular_velocities(&self) -> &[V3] {
        &self.omega
    }
    pub fn orientations(&self) -> &[Quat] {
        &self.quat
    }
    /// Forces of the last evaluation (N).
    pub fn forces(&self) -> &[V3] {
        &self.force
    }
    pub fn neighbor_builds(&self) -> u64 {
        self.neighbor_builds
    }
    pub fn contact_count(&self) -> usize {
        self.n_contacts
    }

    /// Monomers below `split` form one body; `touched_step` reports the first step with
    /// a contact formed between the two bodies.
    pub fn set_split(&mut self, split: usize) {
        self.split = split;
    }
    pub fn touched_step(&self) -> Option<u64> {
        self.touched_step
    }

    /// Where wall `k` is now (its reference point) and its unit normal.
    pub fn wall_plane(&self, k: usize) -> (V3, V3) {
        let w = &self.walls[k];
        (w.point + w.velocity * self.time, w.normal)
    }

    /// The normal load on wall `k` (N): the sum of its contacts' normal forces of the
    /// last step, positive when the particles press on the wall, negative when
    /// adhesion pulls them to it.
    pub fn wall_load(&self, k: usize) -> f64 {
        let nw = self.walls.len();
        let normal = self.walls[k].normal;
        (0..self.n)
            .map(|p| &self.wall_contacts[p * nw + k])
            .filter(|c| c.active)
            .map(|c| c.force_prev.dot(normal))
            .sum()
    }

    /// Give wall `k` a new constant velocity from now on (compaction moves walls and
    /// stops them). The wall stays where it is: its reference point is re-based, and
    /// the sliding anchors of its contacts, kept relative to the current point, stay put.
    pub fn set_wall_velocity(&mut self, k: usize, velocity: V3) {
        let time = self.time;
        let w = &mut self.walls[k];
        w.point += (w.velocity - velocity) * time;
        w.velocity = velocity;
    }

    /// Take every wall away at once (a compaction box removed, docs/physics.md §9). Their
    /// contacts' potentials are booked as `wall` losses, as a contact that breaks books
    /// what it holds, so the ledger stays closed; the forces of the last step lose the
    /// walls' part, so the next step is the one a fresh start from this state would take.
    pub fn remove_walls(&mut self) {
        if self.walls.is_empty() {
            return;
        }
        self.diss.wall += self.wall_pot.total();
        self.wall_pot = Potentials::default();
        for ((f, t), (wf, wt)) in
            self.force.iter_mut().zip(self.torque.iter_mut()).zip(self.wall_force.iter().zip(&self.wall_torque))
        {
            *f -= *wf;
            *t -= *wt;
        }
        self.walls.clear();
        self.wall_contacts.clear();
        self.wall_force.clear();
        self.wall_torque.clear();
        self.model.walls = false;
    }

    /// Move monomers by `by[i]` without touching velocities or contact state (the
    /// disturbance of a relaxation, docs/physics.md §9). The next step's skin check sees the
    /// moves, so the candidate lists stay valid.
    pub fn displace(&mut self, by: &[V3]) {
        assert_eq!(by.len(), self.n, "one displacement per monomer");
        for (p, d) in self.pos.iter_mut().zip(by) {
            *p += *d;
        }
    }

    /// Translational plus rotational kinetic energy (J), without the potentials a
    /// ledger row also evaluates.
    pub fn kinetic_energy(&self) -> f64 {
        let (m, inertia) = (self.derived.mass, self.derived.inertia);
        0.5 * (m * self.vel.iter().map(|v| v.norm2()).sum::<f64>()
            + inertia * self.omega.iter().map(|w| w.norm2()).sum::<f64>())
    }

    /// Current contact pairs (i < j), sorted.
    pub fn contact_pairs(&self) -> Vec<(usize, usize)> {
        let mut v: Vec<(usize, usize)> =
            self.contacts.iter().filter(|c| c.i != EMPTY).map(|c| (c.i as usize, c.j as usize)).collect();
        v.sort_unstable();
        v
    }

    /// Partners j > i of the contacts of i.
    fn owned_partners(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        self.adj[i * S..(i + 1) * S]
            .iter()
            .filter(|&&e| e != EMPTY && e & SIDE_J == 0)
            .map(|&e| self.contacts[e as usize].j as usize)
    }

    fn candidates(&self, i: usize) -> &[u32] {
        &self.cand[self.cand_start[i] as usize..self.cand_start[i + 1] as usize]
    }

    fn insert_contact(
        &mut self,
        i: usize,
        j: usize,
        origin: Origin,
        spec: Option<&scene::ContactSpec>,
    ) -> Result<(), KernelError> {
        debug_assert!(i < j);
        let step = self.step_count;
        let free = |adj: &[u32], p: usize| (0..S).find(|&s| adj[p * S + s] == EMPTY);
        let si = free(&self.adj, i).ok_or(KernelError::ContactOverflow { particle: i, slots: S, step })?;
        let sj = free(&self.adj, j).ok_or(KernelError::ContactOverflow { particle: j, slots: S, step })?;
        let id = match self.free.pop() {
            Some(id) => id as usize,
            None => {
                self.contacts.push(Contact::default());
                self.out.push(ContactOut::default());
                self.contacts.len() - 1
            }
        };
        self.adj[i * S + si] = id as u32;
        self.adj[j * S + sj] = id as u32 | SIDE_J;
        let dvec = self.pos[i] - self.pos[j];
        let n_c = dvec.normalized();
        let delta = 2.0 * self.derived.radius - dvec.norm();
        let c = match spec {
            None => {
                // A contact that forms touched at δ = 0 (§4); one present at t = 0 keeps its δ.
                let delta_prev = match origin {
                    Origin::Initial => delta,
                    Origin::Formed => 0.0,
                };
                Contact {
                    i: i as u32,
                    j: j as u32,
                    n1: self.quat[i].rotate_inverse(-n_c),
                    n2: self.quat[j].rotate_inverse(n_c),
                    twist: 0.0,
                    delta_prev,
                    normal_prev: n_c,
                    y_prev: 0.0,
                }
            }
            Some(cs) => {
                // The spec's i/j may be given either way round; n1 belongs to the owner i.
                let (n1, n2) = if cs.i == i { (cs.n1, cs.n2) } else { (cs.n2, cs.n1) };
                let unit = |v: Option<[f64; 3]>, default: V3| -> Result<V3, KernelError> {
                    match v {
                        None => Ok(default),
                        Some(a) => {
                            let v = V3::from_array(a);
                            if !(v.is_finite() && v.norm() > 0.0) {
                                return Err(KernelError::invalid("initial_contacts", "pointers must be non-zero"));
                            }
                            Ok(v.normalized())
                        }
                    }
                };
                // φ integrates (ω_i − ω_j)·n_c: the same whichever way round.
                let twist = cs.twist_rad;
                Contact {
                    i: i as u32,
                    j: j as u32,
                    n1: unit(n1, self.quat[i].rotate_inverse(-n_c))?,
                    n2: unit(n2, self.quat[j].rotate_inverse(n_c))?,
                    twist,
                    delta_prev: cs.delta_prev_m.unwrap_or(delta),
                    normal_prev: match cs.normal_prev {
                        Some(a) if cs.i == i => V3::from_array(a),
                        Some(a) => -V3::from_array(a),
                        None => n_c,
                    },
                    y_prev: 0.0,
                }
            }
        };
        self.contacts[id] = c;
        Ok(())
    }

    fn remove_contact(&mut self, id: usize) {
        let (i, j) = (self.contacts[id].i as usize, self.contacts[id].j as usize);
        self.set_touching(i, j, false);
        for (p, entry) in [(i, id as u32), (j, id as u32 | SIDE_J)] {
            let slot = (0..S).find(|&s| self.adj[p * S + s] == entry).expect("contact missing from its slots");
            self.adj[p * S + slot] = EMPTY;
        }
        self.contacts[id].i = EMPTY;
        self.free.push(id as u32);
    }

    /// Cell list by counting sort, then the candidate pairs (j > i) within the cutoff.
    fn build_candidates(&mut self) -> Result<(), KernelError> {
        let r = self.derived.radius;
        let cutoff = 2.0 * r * (1.0 + 0.5 * SKIN);
        let n = self.n;
        let (mut lo, mut hi) = (self.pos[0], self.pos[0]);
        for p in &self.pos {
            lo = V3::new(lo.x.min(p.x), lo.y.min(p.y), lo.z.min(p.z));
            hi = V3::new(hi.x.max(p.x), hi.y.max(p.y), hi.z.max(p.z));
        }
        let ext = hi - lo;
        if !(ext.x.is_finite() && ext.y.is_finite() && ext.z.is_finite()) {
            return Err(KernelError::NonFinite { step: self.step_count, what: "the extent of the particles".into() });
        }
        // Cells no smaller than the cutoff, and not many more cells than particles
        // (counted in f64: a monomer flung far away must not overflow the count).
        let mut cell = cutoff;
        let cells_for =
            |c: f64| ((ext.x / c).floor() + 1.0) * ((ext.y / c).floor() + 1.0) * ((ext.z / c).floor() + 1.0);
        while cells_for(cell) > (8 * n + 64) as f64 {
            cell *= 1.5;
        }
        let dims = [(ext.x / cell) as usize + 1, (ext.y / cell) as usize + 1, (ext.z / cell) as usize + 1];
        let coord = |p: V3| {
            [
                (((p.x - lo.x) / cell) as usize).min(dims[0] - 1),
                (((p.y - lo.y) / cell) as usize).min(dims[1] - 1),
                (((p.z - lo.z) / cell) as usize).min(dims[2] - 1),
            ]
        };
        let index = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
        let ncells = dims[0] * dims[1] * dims[2];
        let mut start = vec![0u32; ncells + 1];
        let cell_of: Vec<usize> = self.pos.iter().map(|&p| index(coord(p))).collect();
        for &c in &cell_of {
            start[c + 1] += 1;
        }
        for c in 0..ncells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut sorted = vec![0u32; n];
        for (p, &c) in cell_of.iter().enumerate() {
            sorted[fill[c] as usize] = p as u32;
            fill[c] += 1;
        }
        let cut2 = cutoff * cutoff;
        let pos = &self.pos;
        let lists: Vec<Vec<u32>> = (0..n)
            .into_par_iter()
            .with_min_len(CHUNK)
            .map(|i| {
                let c = coord(pos[i]);
                let mut mine = Vec::new();
                for dz in -1i64..=1 {
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            let (x, y, z) = (c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz);
                            if x < 0 || y < 0 || z < 0 {
                                continue;
                            }
                            let (x, y, z) = (x as usize, y as usize, z as usize);
                            if x >= dims[0] || y >= dims[1] || z >= dims[2] {
                                continue;
                            }
                            let ci = index([x, y, z]);
                            for &j in &sorted[start[ci] as usize..start[ci + 1] as usize] {
                                if (j as usize) > i && (pos[i] - pos[j as usize]).norm2() < cut2 {
                                    mine.push(j);
                                }
                            }
                        }
                    }
                }
                mine.sort_unstable();
                mine
            })
            .collect();
        self.cand_start.clear();
        self.cand_start.reserve(n + 1);
        self.cand.clear();
        self.cand_start.push(0);
        for l in lists {
            self.cand.extend_from_slice(&l);
            self.cand_start.push(self.cand.len() as u32);
        }
        self.pos_at_build = self.pos.clone();
        self.neighbor_builds += 1;
        self.sync_touching();
        Ok(())
    }

    /// Recompute `cand_touching` from the contact slots.
    fn sync_touching(&mut self) {
        let (cand, cand_start) = (&self.cand, &self.cand_start);
        let this = &*self;
        let flags: Vec<Vec<bool>> = (0..self.n)
            .into_par_iter()
            .with_min_len(CHUNK)
            .map(|i| {
                let owned: Vec<u32> = this.owned_partners(i).map(|j| j as u32).collect();
                cand[cand_start[i] as usize..cand_start[i + 1] as usize].iter().map(|j| owned.contains(j)).collect()
            })
            .collect();
        self.cand_touching.clear();
        for f in flags {
            self.cand_touching.extend_from_slice(&f);
        }
    }

    /// Keep the candidate flag of pair (i, j) in step with a contact change.
    fn set_touching(&mut self, i: usize, j: usize, touching: bool) {
        let (a, b) = (self.cand_start[i] as usize, self.cand_start[i + 1] as usize);
        if let Some(k) = self.cand[a..b].iter().position(|&c| c as usize == j) {
            self.cand_touching[a + k] = touching;
        }
    }

    /// Every owned contact: break check, forces, torques, potentials and bookings.
    fn contact_pass(&mut self, pass: Pass) -> ChunkSums {
        let k = self.derived.pair;
        let model = self.model;
        let (dt, inertia) = (self.dt, self.derived.inertia);
        let (pos, quat, omega, torque) = (&self.pos, &self.quat, &self.omega, &self.torque);
        let parts: Vec<ChunkSums> = self
            .contacts
            .par_chunks_mut(CONTACT_CHUNK)
            .zip(self.out.par_chunks_mut(CONTACT_CHUNK))
            .enumerate()
            .map(|(ci, (cs, outs))| {
                let mut sums = ChunkSums::default();
                let mut books = Dissipation::default();
                for (local, (c, o)) in cs.iter_mut().zip(outs.iter_mut()).enumerate() {
                    if c.i == EMPTY {
                        continue;
                    }
                    let (i, j) = (c.i as usize, c.j as usize);
                    match pair_contact(
                        &k,
                        &model,
                        pass,
                        dt,
                        inertia,
                        pos[i],
                        pos[j],
                        quat[i],
                        quat[j],
                        omega[i] - omega[j],
                        torque[i] - torque[j],
                        c,
                        &mut books,
                    ) {
                        Some(out) => {
                            *o = out;
                            sums.contacts += 1;
                        }
                        None => {
                            *o = ContactOut::default();
                            sums.broken.push((ci * CONTACT_CHUNK + local) as u32);
                        }
                    }
                }
                sums.diss = books;
                sums
            })
            .collect();
        ChunkSums::total(parts)
    }

    /// Potentials of the monomer–monomer contacts, read from the stored state (the last
    /// step left y, the corrected pointers, the twist and n_c of the current positions).
    fn pair_potentials_now(&self) -> Potentials {
        let k = self.derived.pair;
        let model = self.model;
        let quat = &self.quat;
        let parts: Vec<Potentials> = self
            .contacts
            .par_chunks(CONTACT_CHUNK)
            .map(|cs| {
                let mut pot = Potentials::default();
                for c in cs.iter().filter(|c| c.i != EMPTY) {
                    let (n1, n2) = (quat[c.i as usize].rotate(c.n1), quat[c.j as usize].rotate(c.n2));
                    pot.add(&pair_potentials(&k, &model, c.y_prev, c.normal_prev, n1, n2, c.twist));
                }
                pot
            })
            .collect();
        let mut total = Potentials::default();
        for part in parts {
            total.add(&part);
        }
        total
    }

    /// Wall contacts of every particle (§6): forms, breaks, forces into wall_force.
    fn wall_pass(&mut self, pass: Pass) -> ChunkSums {
        let k = self.derived.wall;
        let model = self.model;
        let (dt, inertia, time) = (self.dt, self.derived.inertia, self.time);
        let walls = &self.walls;
        let nw = walls.len();
        let (pos, quat, omega, torque) = (&self.pos, &self.quat, &self.omega, &self.torque);
        if nw == 0 {
            return ChunkSums::default();
        }
        let parts: Vec<ChunkSums> = self
            .wall_contacts
            .par_chunks_mut(CHUNK * nw)
            .zip(self.wall_force.par_chunks_mut(CHUNK))
            .zip(self.wall_torque.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(ci, ((wcs, wf), wt))| {
                let mut books = PairBooks::default();
                let mut sums = ChunkSums::default();
                for (lp, (f_out, t_out)) in wf.iter_mut().zip(wt.iter_mut()).enumerate() {
                    let p = ci * CHUNK + lp;
                    let (mut f, mut t) = (V3::ZERO, V3::ZERO);
                    for (w, wall) in walls.iter().enumerate() {
                        let c = &mut wcs[lp * nw + w];
                        let point = wall.point + wall.velocity * time;
                        let delta = k.radius - (pos[p] - point).dot(wall.normal);
                        if !c.active {
                            if delta <= 0.0 {
                                continue;
                            }
                            let n1 = -wall.normal;
                            *c = WallContact {
                                active: true,
                                n1: quat[p].rotate_inverse(n1),
                                anchor: pos[p] + n1 * k.radius - point,
                                twist: 0.0,
                                delta_prev: if pass == Pass::Initial { delta } else { 0.0 },
                                force_prev: V3::ZERO,
                            };
                            if pass == Pass::Step {
                                let y = jkr_sqrt_radius_ratio(delta / k.delta0);
                                books.diss.wall -= jkr_potential_ratio(y) * k.f_c * k.delta_c;
                            }
                        }
                        match wall_contact(
                            &k,
                            &model,
                            pass,
                            dt,
                            inertia,
                            pos[p],
                            quat[p],
                            omega[p],
                            torque[p],
                            point,
                            wall.normal,
                            c,
                            &mut books,
                        ) {
                            Some((fw, tw)) => {
                                f += fw;
                                t += tw;
                                sums.contacts += 1;
                                if pass == Pass::Step {
                                    sums.work_wall += 0.5 * (c.force_prev + fw).dot(wall.velocity) * dt;
                                }
                                c.force_prev = fw;
                            }
                            None => {
                                sums.work_wall += 0.5 * c.force_prev.dot(wall.velocity) * dt;
                                c.active = false;
                                c.force_prev = V3::ZERO;
                            }
                        }
                    }
                    *f_out = f;
                    *t_out = t;
                }
                sums.diss = books.diss;
                sums.pot = books.pot;
                sums
            })
            .collect();
        ChunkSums::total(parts)
    }

    #[inline(always)]
    fn gather_one(adj: &[u32], out: &[ContactOut], p: usize) -> (V3, V3) {
        let (mut f, mut t) = (V3::ZERO, V3::ZERO);
        for &e in &adj[p * S..(p + 1) * S] {
            if e == EMPTY {
                continue;
            }
            let o = &out[(e & !SIDE_J) as usize];
            if e & SIDE_J == 0 {
                f += o.force_i;
                t += o.torque_i;
            } else {
                f -= o.force_i;
                t += o.torque_j;
            }
        }
        (f, t)
    }

    fn gather_forces_only(&mut self) {
        let (adj, out) = (&self.adj, &self.out);
        let (wf, wt) = (&self.wall_force, &self.wall_torque);
        self.force.par_iter_mut().zip(self.torque.par_iter_mut()).enumerate().for_each(|(p, (f, t))| {
            let (mut ff, mut tt) = Self::gather_one(adj, out, p);
            if !wf.is_empty() {
                ff += wf[p];
                tt += wt[p];
            }
            *f = ff;
            *t = tt;
        });
    }

    /// One velocity-Verlet step (docs/physics.md §8).
    pub fn step(&mut self) -> Result<(), KernelError> {
        let dt = self.dt;
        let (m, inertia) = (self.derived.mass, self.derived.inertia);
        let half_dt2_m = 0.5 * dt * dt / m;
        let half_dt2_i = 0.5 * dt * dt / inertia;
        // 1. predict
        let (vel, omega, force, torque, at_build) =
            (&self.vel, &self.omega, &self.force, &self.torque, &self.pos_at_build);
        let max_disp2 = self
            .pos
            .par_chunks_mut(CHUNK)
            .zip(self.quat.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(ci, (ps, qs))| {
                let mut worst: f64 = 0.0;
                for (l, (x, q)) in ps.iter_mut().zip(qs.iter_mut()).enumerate() {
                    let p = ci * CHUNK + l;
                    *x += vel[p] * dt + force[p] * half_dt2_m;
                    let theta = omega[p] * dt + torque[p] * half_dt2_i;
                    *q = Quat::from_rotation_vector(theta).then_after(*q).normalized();
                    worst = worst.max((*x - at_build[p]).norm2());
                }
                worst
            })
            .reduce(|| 0.0, f64::max);
        self.time += dt;
        self.step_count += 1;
        let r = self.derived.radius;
        if !max_disp2.is_finite() {
            return Err(KernelError::NonFinite { step: self.step_count, what: "positions".into() });
        }
        if max_disp2 > (0.5 * SKIN * r).powi(2) {
            self.build_candidates()?;
        }
        // 2. form contacts (breaking happens inside the contact pass)
        let two_r2 = (2.0 * r).powi(2);
        let (pos, cand, cand_start, touching) = (&self.pos, &self.cand, &self.cand_start, &self.cand_touching);
        let n = self.n;
        let new_pairs: Vec<Vec<(u32, u32)>> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|ci| {
                let mut found = Vec::new();
                for i in ci * CHUNK..((ci + 1) * CHUNK).min(n) {
                    for k in cand_start[i] as usize..cand_start[i + 1] as usize {
                        let j = cand[k];
                        if !touching[k] && (pos[i] - pos[j as usize]).norm2() < two_r2 {
                            found.push((i as u32, j));
                        }
                    }
                }
                found
            })
            .collect();
        let k = self.derived.pair;
        for (i, j) in new_pairs.into_iter().flatten() {
            if self.touched_step.is_none() && (i as usize) < self.split && j as usize >= self.split {
                self.touched_step = Some(self.step_count);
            }
            let (i, j) = (i as usize, j as usize);
            self.insert_contact(i, j, Origin::Formed, None)?;
            self.set_touching(i, j, true);
            let delta = 2.0 * r - (self.pos[i] - self.pos[j]).norm();
            let y = jkr_sqrt_radius_ratio(delta / k.delta0);
            self.diss.contact -= jkr_potential_ratio(y) * k.f_c * k.delta_c;
        }
        // 3. forces
        let mut sums = self.contact_pass(Pass::Step);
        for &id in &sums.broken {
            self.remove_contact(id as usize);
        }
        if self.model.walls {
            let w = self.wall_pass(Pass::Step);
            sums.contacts += w.contacts;
            sums.diss.add(&w.diss);
            self.wall_pot = w.pot;
            self.work_wall += w.work_wall;
        }
        self.diss.add(&sums.diss);
        self.n_contacts = sums.contacts;
        // 4. gather and correct
        let half_dt_m = 0.5 * dt / m;
        let half_dt_i = 0.5 * dt / inertia;
        let (adj, out, wf, wt) = (&self.adj, &self.out, &self.wall_force, &self.wall_torque);
        let kappa = self.model.viscous_damping_kappa;
        let viscous: f64 = (
            self.vel.par_chunks_mut(CHUNK),
            self.omega.par_chunks_mut(CHUNK),
            self.force.par_chunks_mut(CHUNK),
            self.torque.par_chunks_mut(CHUNK),
        )
            .into_par_iter()
            .enumerate()
            .map(|(ci, (vs, ws, fs, ts))| {
                let mut removed = 0.0;
                for l in 0..vs.len() {
                    let p = ci * CHUNK + l;
                    let (mut f, mut t) = Self::gather_one(adj, out, p);
                    if !wf.is_empty() {
                        f += wf[p];
                        t += wt[p];
                    }
                    vs[l] += (fs[l] + f) * half_dt_m;
                    ws[l] += (ts[l] + t) * half_dt_i;
                    fs[l] = f;
                    ts[l] = t;
                    if let Some(kappa) = kappa {
                        // §7: v ← (1−κ)v, ω ← (1−κ)ω; the removed energy is booked.
                        let before = 0.5 * (m * vs[l].norm2() + inertia * ws[l].norm2());
                        vs[l] = vs[l] * (1.0 - kappa);
                        ws[l] = ws[l] * (1.0 - kappa);
                        removed += before - 0.5 * (m * vs[l].norm2() + inertia * ws[l].norm2());
                    }
                }
                removed
            })
            .collect::<Vec<f64>>()
            .into_iter()
            .sum();
        self.diss.viscous += viscous;
        Ok(())
    }

    /// The ledger row of the current state.
    pub fn ledger_row(&self) -> LedgerRow {
        let (m, inertia) = (self.derived.mass, self.derived.inertia);
        let parts: Vec<(f64, f64)> = self
            .vel
            .par_chunks(CHUNK)
            .zip(self.omega.par_chunks(CHUNK))
            .map(|(vs, ws)| {
                let ek: f64 = vs.iter().map(|v| v.norm2()).sum();
                let er: f64 = ws.iter().map(|w| w.norm2()).sum();
                (0.5 * m * ek, 0.5 * inertia * er)
            })
            .collect();
        let (e_kin, e_rot) = parts.iter().fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        let d = &self.diss;
        let mut p = self.pair_potentials_now();
        p.add(&self.wall_pot);
        let p = &p;
        LedgerRow {
            step: self.step_count,
            time_s: self.time,
            e_kin,
            e_rot,
            u_normal: p.normal,
            u_roll: p.roll,
            u_slide: p.slide,
            u_twist: p.twist,
            diss_contact: d.contact,
            diss_rolling: d.rolling,
            diss_sliding: d.sliding,
            diss_twisting: d.twisting,
            diss_damping: d.damping,
            diss_wall: d.wall,
            diss_viscous: d.viscous,
            work_wall: self.work_wall,
            e_total: e_kin + e_rot + p.total() + d.total() - self.work_wall,
            contacts: self.n_contacts,
        }
    }

    /// Run `steps` steps, a ledger row every `record_every` steps and at both ends.
    /// `progress` is called with each row.
    pub fn run(
        &mut self,
        steps: u64,
        record_every: u64,
        progress: impl FnMut(&LedgerRow),
    ) -> Result<RunOutcome, KernelError> {
        crate::engine::run_scene(self, steps, record_every, progress)
    }

    /// Carry a checkpointed run's step count and booked energies (dissipation, wall
    /// work) into this state, so the ledger continues where it stopped.
    pub fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) {
        self.step_count = step_count;
        self.diss = row.dissipation();
        self.work_wall = row.work_wall;
    }

    /// The current state as a scene that resumes this run (forces included).
    pub fn final_state(&self, template: &Scene) -> Scene {
        let mut s = template.clone();
        s.particles = scene::Particles {
            positions_m: self.pos.iter().map(|v| v.to_array()).collect(),
            velocities_m_s: self.vel.iter().map(|v| v.to_array()).collect(),
            angular_velocities_rad_s: self.omega.iter().map(|v| v.to_array()).collect(),
            orientations: self.quat.iter().map(|q| q.to_array()).collect(),
            forces_n: self.force.iter().map(|v| v.to_array()).collect(),
            torques_n_m: self.torque.iter().map(|v| v.to_array()).collect(),
        };
        let mut list = Vec::with_capacity(self.n_contacts);
        for ct in self.contacts.iter().filter(|c| c.i != EMPTY) {
            list.push(scene::ContactSpec {
                i: ct.i as usize,
                j: ct.j as usize,
                n1: Some(ct.n1.to_array()),
                n2: Some(ct.n2.to_array()),
                twist_rad: ct.twist,
                delta_prev_m: Some(ct.delta_prev),
                normal_prev: Some(ct.normal_prev.to_array()),
            });
        }
        // Canonical order, whatever the history of the contact store.
        list.sort_unstable_by_key(|c| (c.i, c.j));
        s.initial_contacts = InitialContacts::List(list);
        s.start_time_s = self.time;
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(effects: &str, walls: &str) -> Scene {
        Scene::from_json(&format!(
            r#"{{"particles": {{"positions_m": [[0,0,0], [1.1998e-6,0,0]]}}, "duration_s": 0,
                "effects": {effects}, "walls": {walls}}}"#
        ))
        .unwrap()
    }

    /// A shift of zero (|ζ| rounded onto the limit) leaves the pointers alone: α is 1,
    /// not 0/0 (a NaN that f32 on the GPU met in a collision at dt = 2.5e-11 s).
    #[test]
    fn alpha_of_a_zero_shift_is_one() {
        assert_eq!(alpha(V3::new(0.0, 0.0, 1.0), V3::ZERO), 1.0);
        assert!((alpha(V3::new(0.0, 0.0, 1.0), V3::new(1.0, 0.0, 0.0)) - 1.0).abs() < 1e-15);
    }

    /// An effect that is not declared has no buffers and no pass.
    #[test]
    fn undeclared_effects_cost_no_state() {
        let plain = CpuSim::new(&scene(r#"["sliding"]"#, "[]")).unwrap();
        assert!(plain.wall_contacts.is_empty() && plain.wall_force.is_empty() && plain.wall_torque.is_empty());
        assert_eq!(plain.model.viscous_damping_kappa, None);
        assert_eq!((plain.model.rolling, plain.model.twisting), (Law::Off, Law::Off));
        let walled = CpuSim::new(&scene(r#"["walls"]"#, r#"[{"point_m": [0,0,-1], "normal": [0,0,1]}]"#)).unwrap();
        assert_eq!(walled.wall_contacts.len(), 2);
        assert_eq!(walled.wall_force.len(), 2);
    }
}
