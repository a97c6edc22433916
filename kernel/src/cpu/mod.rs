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

use crate::engine::{Engine, EngineInfo, RunOutcome, Snapshot};
use crate::jkr::{jkr_potential_ratio, jkr_sqrt_radius_ratio};
use crate::laws::lanes::{self, Arch, ContactLanes, PairLanes, Plain, F, LANES, Q, V};
use crate::laws::{
    pair_contact, pair_potentials, wall_contact, wall_potentials, Contact, ContactOut, PairBooks, Pass, WallContact,
};
use crate::ledger::{Dissipation, LedgerRow, Potentials};
use crate::material::{ContactConstants, Derived, Material};
use crate::math::{Quat, V3};
use crate::model::Model;
use crate::neighbours::{candidate_pairs, cutoff, SKIN};
use crate::scene::{self, InitialContacts, Scene};
use crate::simd::SimdPath;
use crate::start::{Start, Wall};
use crate::team::{self, Chunks, Team};
use crate::{KernelError, CONTACT_SLOTS as S};
use rayon::prelude::*;

pub(crate) const EMPTY: u32 = u32::MAX;
/// Set in a slot entry when the particle is the j (higher-index) side of the contact.
const SIDE_J: u32 = 1 << 31;
/// Contacts per parallel work item of the contact pass.
const CONTACT_CHUNK: usize = 2048;
/// Particles per parallel work item. Fixed, so that sums do not depend on threads.
const CHUNK: usize = 256;

mod engine;
mod passes;
use passes::*;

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
    walls: Vec<Wall>,
    wall_contacts: Vec<WallContact>,
    wall_force: Vec<V3>,
    wall_torque: Vec<V3>,
    // Verlet list of formation candidates (j > i), CSR.
    cand_start: Vec<u32>,
    cand: Vec<u32>,
    /// Whether candidate pair `cand[k]` is a contact now (kept in step with `adj`).
    cand_touching: Vec<bool>,
    pos_at_build: Vec<V3>,
    /// The threads the step's passes run on when they are dedicated
    /// (`team::dedicate_threads`; else rayon's pool), taken at the first step.
    team: Option<Team>,
    team_asked: bool,
    neighbor_builds: u64,
    pub(crate) diss: Dissipation,
    work_wall: f64,
    n_contacts: usize,
    /// Monomers below `split` are one body (0: no split), and the first step with a
    /// contact across it.
    split: usize,
    touched_step: Option<u64>,
    /// The instruction set of the contact pass and the predictor (`simd::default_path`
    /// when built).
    simd: SimdPath,
    /// The contact math in f32 (`wire::Precision::Mixed`), else f64.
    mixed: bool,
}

impl CpuSim {
    /// Validate a scene and set up its state (contacts of t = 0, forces of t = 0).
    pub fn new(scene: &Scene) -> Result<CpuSim, KernelError> {
        CpuSim::from_start(Start::new(scene)?)
    }

    /// Lay a validated starting state out in the CPU's storage: the contacts in their
    /// slots in the start's order, the candidate lists, the walls' contacts of t = 0.
    pub fn from_start(start: Start) -> Result<CpuSim, KernelError> {
        let n = start.len();
        let nw = start.walls.len();
        let walls_at_start = start.wall_contacts();
        let mut sim = CpuSim {
            derived: start.derived,
            material: start.material,
            model: start.model,
            dt: start.dt,
            time: start.time,
            step_count: 0,
            n,
            pos: start.pos,
            vel: start.vel,
            omega: start.omega,
            quat: start.quat,
            force: start.force,
            torque: start.torque,
            adj: vec![EMPTY; n * S],
            free: Vec::new(),
            contacts: Vec::with_capacity(6 * n),
            out: Vec::with_capacity(6 * n),
            walls: start.walls,
            wall_contacts: vec![WallContact::default(); n * nw],
            wall_force: if nw > 0 { vec![V3::ZERO; n] } else { Vec::new() },
            wall_torque: if nw > 0 { vec![V3::ZERO; n] } else { Vec::new() },
            cand_start: Vec::new(),
            cand: Vec::new(),
            cand_touching: Vec::new(),
            pos_at_build: Vec::new(),
            team: None,
            team_asked: false,
            neighbor_builds: 0,
            diss: Dissipation::default(),
            work_wall: 0.0,
            n_contacts: start.holding,
            split: 0,
            touched_step: None,
            simd: crate::simd::default_path(),
            mixed: false,
        };
        sim.build_candidates()?;
        match start.layout.filter(|l| l.backend == scene::LayoutOf::Cpu) {
            // A resumed run: the store, its free list and the slots as they were, so the
            // contact pass and the gather sum in the same order as the interrupted run.
            Some(layout) => {
                sim.contacts = layout
                    .entries
                    .iter()
                    .map(|e| match e {
                        Some(k) => start.contacts[*k as usize],
                        None => Contact { i: EMPTY, ..Contact::default() },
                    })
                    .collect();
                sim.out = vec![ContactOut::default(); sim.contacts.len()];
                sim.free = layout.free;
                for (id, e) in layout.entries.iter().enumerate() {
                    if let Some(k) = e {
                        let (c, [si, sj]) = (&start.contacts[*k as usize], layout.slots[*k as usize]);
                        sim.adj[c.i as usize * S + si as usize] = id as u32;
                        sim.adj[c.j as usize * S + sj as usize] = id as u32 | SIDE_J;
                    }
                }
            }
            None => {
                for c in start.contacts {
                    sim.insert_contact(c)?;
                }
            }
        }
        sim.sync_touching();
        if let Some(w) = walls_at_start {
            // The wall contacts of t = 0 (shared with the GPU backend: `Start`).
            sim.wall_contacts = w.contacts;
            sim.wall_force = w.force;
            sim.wall_torque = w.torque;
            sim.n_contacts += w.count;
            if !start.forces_given {
                for p in 0..n {
                    sim.force[p] += sim.wall_force[p];
                    sim.torque[p] += sim.wall_torque[p];
                }
            }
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
    /// The instruction set the contact pass and the predictor run on.
    pub fn simd(&self) -> SimdPath {
        self.simd
    }
    /// Run the contact pass and the predictor on `path` from now on (the same bits on
    /// every path); a path this CPU lacks is refused.
    pub fn set_simd(&mut self, path: SimdPath) -> Result<(), KernelError> {
        self.simd = path.require("simd")?;
        Ok(())
    }
    /// The precision of the contact math: f64 (the reference, the default) or mixed
    /// (docs/gpu.md's definition, as the GPU's: positions, the distance and the overlap
    /// in f64, the rest of each contact in f32, the sums in f64).
    pub fn precision(&self) -> wire::Precision {
        if self.mixed {
            wire::Precision::Mixed
        } else {
            wire::Precision::F64
        }
    }
    /// Run the contact pass in `precision` from now on; the CPU runs f64 and mixed
    /// (`wire::Backend::Cpu.precisions()`).
    pub fn set_precision(&mut self, precision: wire::Precision) -> Result<(), KernelError> {
        if !wire::Backend::Cpu.precisions().contains(&precision) {
            return Err(KernelError::Invalid {
                field: "precision".into(),
                message: format!(
                    "the cpu backend runs {}, got {precision}",
                    wire::Backend::Cpu.precisions().iter().map(|p| p.to_string()).collect::<Vec<_>>().join(" or ")
                ),
            });
        }
        self.mixed = precision == wire::Precision::Mixed;
        Ok(())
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
        self.diss.wall += self.wall_potentials_now().total();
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

    /// Put a contact (i < j) into the store and into both monomers' first free slots.
    fn insert_contact(&mut self, c: Contact) -> Result<(), KernelError> {
        let (i, j) = (c.i as usize, c.j as usize);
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

    /// The candidate pairs (j > i) within the cutoff, from a fresh cell list.
    fn build_candidates(&mut self) -> Result<(), KernelError> {
        let (rows, cand) = candidate_pairs(&self.pos, cutoff(self.derived.radius), self.step_count)?;
        self.cand_start = rows;
        self.cand = cand;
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

    /// Every owned contact: break check, forces, torques, potentials and bookings. The
    /// step pass runs on the lane code of `self.simd` (the same bits on every path).
    fn contact_pass(&mut self, pass: Pass) -> ChunkSums {
        let law = PairLaw {
            k: self.derived.pair,
            model: self.model,
            dt: self.dt,
            inertia: self.derived.inertia,
            pos: &self.pos,
            quat: &self.quat,
            omega: &self.omega,
            torque: &self.torque,
        };
        let simd = if pass == Pass::Initial { SimdPath::Scalar } else { self.simd };
        // The forces of t = 0 (and of a resumed start) are the f64 law's in every precision.
        let mixed = self.mixed && pass == Pass::Step;
        let contacts = Chunks::new(&mut self.contacts, CONTACT_CHUNK);
        let outs = Chunks::new(&mut self.out, CONTACT_CHUNK);
        let parts = par_map(self.team.as_ref(), contacts.count(), |ci| {
            // SAFETY: each chunk index once per pass (`par_map`).
            let (cs, os) = unsafe { (contacts.get(ci), outs.get(ci)) };
            if mixed {
                law.chunk_mixed(simd, ci * CONTACT_CHUNK, cs, os)
            } else {
                law.chunk(simd, pass, ci * CONTACT_CHUNK, cs, os)
            }
        });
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

    /// Potentials the wall contacts hold now (the ledger's wall part).
    fn wall_potentials_now(&self) -> Potentials {
        let (k, model, nw) = (self.derived.wall, self.model, self.walls.len());
        let mut total = Potentials::default();
        if nw == 0 {
            return total;
        }
        for (p, cs) in self.wall_contacts.chunks_exact(nw).enumerate() {
            for (c, w) in cs.iter().zip(&self.walls).filter(|(c, _)| c.active) {
                let point = w.point + w.velocity * self.time;
                total.add(&wall_potentials(&k, &model, c, self.pos[p], self.quat[p], point, w.normal));
            }
        }
        total
    }

    /// Wall contacts of every particle in a step (§6): forms, breaks, forces into
    /// wall_force (those of t = 0 are `Start::wall_contacts`).
    fn wall_pass(&mut self) -> ChunkSums {
        let pass = Pass::Step;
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
                            // Touched at δ = 0 (§4): the energy it gains is booked as a
                            // negative wall loss.
                            *c = WallContact::touching(pos[p], quat[p], point, wall.normal, k.radius, 0.0);
                            let y = jkr_sqrt_radius_ratio(delta / k.delta0);
                            books.diss.wall -= jkr_potential_ratio(y) * k.f_c * k.delta_c;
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
                                sums.work_wall += 0.5 * (c.force_prev + fw).dot(wall.velocity) * dt;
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

    /// Threads of the simulation's own team (`team::dedicate_threads`) its passes ran
    /// on, or None where they run on rayon's pool (or it has not stepped yet).
    pub fn team_threads(&self) -> Option<usize> {
        self.team.as_ref().map(Team::threads)
    }

    /// One velocity-Verlet step (docs/physics.md §8).
    pub fn step(&mut self) -> Result<(), KernelError> {
        if !self.team_asked {
            self.team_asked = true;
            if team::dedicated() {
                self.team = Team::take(rayon::current_num_threads());
            }
        }
        let dt = self.dt;
        let (m, inertia) = (self.derived.mass, self.derived.inertia);
        let half_dt2_m = 0.5 * dt * dt / m;
        let half_dt2_i = 0.5 * dt * dt / inertia;
        // 1. predict
        let predict = Predict {
            vel: &self.vel,
            omega: &self.omega,
            force: &self.force,
            torque: &self.torque,
            at_build: &self.pos_at_build,
            dt,
            half_dt2_m,
            half_dt2_i,
        };
        let simd = self.simd;
        let (ps, qs) = (Chunks::new(&mut self.pos, CHUNK), Chunks::new(&mut self.quat, CHUNK));
        let max_disp2 = par_map(self.team.as_ref(), ps.count(), |ci| {
            // SAFETY: each chunk index once per pass.
            let (ps, qs) = unsafe { (ps.get(ci), qs.get(ci)) };
            predict.chunk(simd, ci * CHUNK, ps, qs)
        })
        .into_iter()
        .fold(0.0, f64::max);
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
        let new_pairs: Vec<Vec<(u32, u32)>> = par_map(self.team.as_ref(), n.div_ceil(CHUNK), |ci| {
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
        });
        let k = self.derived.pair;
        for (i, j) in new_pairs.into_iter().flatten() {
            if self.touched_step.is_none() && (i as usize) < self.split && j as usize >= self.split {
                self.touched_step = Some(self.step_count);
            }
            let (i, j) = (i as usize, j as usize);
            self.insert_contact(Contact::touching(i, j, &self.pos, &self.quat, r, true))?;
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
            let w = self.wall_pass();
            sums.contacts += w.contacts;
            sums.diss.add(&w.diss);
            self.work_wall += w.work_wall;
        }
        self.diss.add(&sums.diss);
        self.n_contacts = sums.contacts;
        // 4. gather and correct
        let half_dt_m = 0.5 * dt / m;
        let half_dt_i = 0.5 * dt / inertia;
        let (adj, out, wf, wt) = (&self.adj, &self.out, &self.wall_force, &self.wall_torque);
        let kappa = self.model.viscous_damping_kappa;
        let (vs, ws) = (Chunks::new(&mut self.vel, CHUNK), Chunks::new(&mut self.omega, CHUNK));
        let (fs, ts) = (Chunks::new(&mut self.force, CHUNK), Chunks::new(&mut self.torque, CHUNK));
        let viscous: f64 = par_map(self.team.as_ref(), vs.count(), |ci| {
            // SAFETY: each chunk index once per pass.
            let (vs, ws, fs, ts) = unsafe { (vs.get(ci), ws.get(ci), fs.get(ci), ts.get(ci)) };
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
        p.add(&self.wall_potentials_now());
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
        self.diss = crate::ledger::dissipation_of(row);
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
        // The list in canonical order, whatever the history of the contact store; the
        // layout says where each one sits, so a resumed run continues bit for bit.
        let mut ids: Vec<usize> = (0..self.contacts.len()).filter(|&id| self.contacts[id].i != EMPTY).collect();
        ids.sort_unstable_by_key(|&id| (self.contacts[id].i, self.contacts[id].j));
        let mut entries = vec![None; self.contacts.len()];
        let mut list = Vec::with_capacity(ids.len());
        let mut slots = Vec::with_capacity(ids.len());
        for (k, &id) in ids.iter().enumerate() {
            let ct = &self.contacts[id];
            entries[id] = Some(k as u32);
            let slot = |p: u32, entry: u32| {
                (0..S).find(|&s| self.adj[p as usize * S + s] == entry).expect("a contact sits in its slots") as u8
            };
            slots.push([slot(ct.i, id as u32), slot(ct.j, id as u32 | SIDE_J)]);
            list.push(scene::ContactSpec {
                i: ct.i as usize,
                j: ct.j as usize,
                n1: Some(ct.n1.to_array()),
                n2: Some(ct.n2.to_array()),
                twist_rad: ct.twist,
                delta_prev_m: Some(ct.delta_prev),
                normal_prev: Some(ct.normal_prev.to_array()),
                y_prev: Some(ct.y_prev),
            });
        }
        s.initial_contacts = InitialContacts::List(list);
        s.contact_layout =
            Some(scene::ContactLayout { backend: scene::LayoutOf::Cpu, entries, free: self.free.clone(), slots });
        s.start_time_s = self.time;
        let walls =
            crate::start::wall_state(&self.wall_contacts, self.walls.len(), &self.wall_force, &self.wall_torque);
        crate::start::write_walls(&mut s, &self.walls, walls, &self.model);
        s
    }
}

#[cfg(test)]
mod tests;
