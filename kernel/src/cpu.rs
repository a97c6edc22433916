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
use crate::laws::lanes::{self, Arch, ContactLanes, Plain, F, LANES, Q, V};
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

/// `f(i)` for each chunk i in 0..count, on the simulation's team where it has one, else
/// on rayon's pool; the results in chunk order (sums over them do not depend on the
/// threads). Each index runs once, which is what `Chunks::get` needs.
fn par_map<R: Send + Sync>(team: Option<&Team>, count: usize, f: impl Fn(usize) -> R + Sync + Send) -> Vec<R> {
    match team {
        Some(team) => team.map(count, f),
        None => (0..count).into_par_iter().map(f).collect(),
    }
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

/// What the contact pass reads besides the contacts: the law's constants and the
/// monomers' state of the step.
struct PairLaw<'a> {
    k: ContactConstants,
    model: Model,
    dt: f64,
    inertia: f64,
    pos: &'a [V3],
    quat: &'a [Quat],
    omega: &'a [V3],
    torque: &'a [V3],
}

impl PairLaw<'_> {
    /// One contact on the scalar law: its output, or `None` (booked) if it broke.
    #[inline(always)]
    fn one(&self, pass: Pass, c: &mut Contact, books: &mut Dissipation) -> Option<ContactOut> {
        let (i, j) = (c.i as usize, c.j as usize);
        pair_contact(
            &self.k,
            &self.model,
            pass,
            self.dt,
            self.inertia,
            self.pos[i],
            self.pos[j],
            self.quat[i],
            self.quat[j],
            self.omega[i] - self.omega[j],
            self.torque[i] - self.torque[j],
            c,
            books,
        )
    }

    /// A chunk of the contact store (its first id `base`) on the path `simd`.
    fn chunk(&self, simd: SimdPath, pass: Pass, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        match simd {
            SimdPath::Scalar => self.chunk_scalar(pass, base, cs, outs),
            SimdPath::Generic => self.chunk_lanes::<Plain>(base, cs, outs),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path is chosen only where `SimdPath::supported` found the features.
            SimdPath::Avx2 => unsafe { self.chunk_avx2(base, cs, outs) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            SimdPath::Avx512 => unsafe { self.chunk_avx512(base, cs, outs) },
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => self.chunk_lanes::<Plain>(base, cs, outs),
        }
    }

    /// Contact `id` on the scalar law, its output stored and counted, or its break
    /// listed; whether it holds.
    #[inline(always)]
    fn book_one(
        &self,
        pass: Pass,
        id: usize,
        c: &mut Contact,
        o: &mut ContactOut,
        books: &mut Dissipation,
        sums: &mut ChunkSums,
    ) -> bool {
        match self.one(pass, c, books) {
            Some(out) => {
                *o = out;
                sums.contacts += 1;
                true
            }
            None => {
                *o = ContactOut::default();
                sums.broken.push(id as u32);
                false
            }
        }
    }

    fn chunk_scalar(&self, pass: Pass, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        let mut sums = ChunkSums::default();
        let mut books = Dissipation::default();
        for (local, (c, o)) in cs.iter_mut().zip(outs.iter_mut()).enumerate() {
            if c.i != EMPTY {
                self.book_one(pass, base + local, c, o, &mut books, &mut sums);
            }
        }
        sums.diss = books;
        sums
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn chunk_avx2(&self, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        self.chunk_lanes::<lanes::Avx2>(base, cs, outs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl")]
    unsafe fn chunk_avx512(&self, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        self.chunk_lanes::<lanes::Avx512>(base, cs, outs)
    }

    /// The step pass on `LANES` live contacts at a time (`laws::lanes`), the rest of
    /// the chunk and the contacts that break on the scalar law; losses booked in
    /// contact order, as `chunk_scalar` books them.
    #[inline(always)]
    fn chunk_lanes<A: Arch>(&self, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        let mut sums = ChunkSums::default();
        let mut books = Dissipation::default();
        let mut batch = [0usize; LANES];
        let mut filled = 0;
        for local in 0..cs.len() {
            if cs[local].i == EMPTY {
                continue;
            }
            batch[filled] = local;
            filled += 1;
            if filled < LANES {
                continue;
            }
            filled = 0;
            let (i, j): ([usize; LANES], [usize; LANES]) =
                (std::array::from_fn(|l| cs[batch[l]].i as usize), std::array::from_fn(|l| cs[batch[l]].j as usize));
            let mut state = ContactLanes::<A>::gather(&std::array::from_fn(|l| &cs[batch[l]]));
            let r = lanes::pair_contact_step(
                &self.k,
                &self.model,
                self.dt,
                self.inertia,
                V::gather(|l| self.pos[i[l]]),
                V::gather(|l| self.pos[j[l]]),
                Q::gather(|l| self.quat[i[l]]),
                Q::gather(|l| self.quat[j[l]]),
                V::gather(|l| self.omega[i[l]] - self.omega[j[l]]),
                V::gather(|l| self.torque[i[l]] - self.torque[j[l]]),
                &mut state,
            );
            for (l, &local) in batch.iter().enumerate() {
                if r.broke & (1 << l) != 0 {
                    let held = self.book_one(
                        Pass::Step,
                        base + local,
                        &mut cs[local],
                        &mut outs[local],
                        &mut books,
                        &mut sums,
                    );
                    debug_assert!(!held, "the lanes and the scalar law disagree on a break");
                    continue;
                }
                state.scatter(l, r.corrected & (1 << l) != 0, &mut cs[local]);
                outs[local] = ContactOut {
                    force_i: r.force_i.lane(l),
                    torque_i: r.torque_i.lane(l),
                    torque_j: r.torque_j.lane(l),
                };
                books.damping += r.damping.0[l];
                if r.slid & (1 << l) != 0 {
                    books.sliding += r.sliding.0[l];
                }
                if r.rolled & (1 << l) != 0 {
                    books.rolling += r.rolling.0[l];
                }
                if r.twisted & (1 << l) != 0 {
                    books.twisting += r.twisting.0[l];
                }
                sums.contacts += 1;
            }
        }
        for &local in &batch[..filled] {
            self.book_one(Pass::Step, base + local, &mut cs[local], &mut outs[local], &mut books, &mut sums);
        }
        sums.diss = books;
        sums
    }
}

/// The predictor (step 1 of docs/physics.md §8) on a chunk of particles: x ← x + v dt +
/// F dt²/2m, q ← exp(θ/2) q normalised; returns the chunk's largest squared move since
/// the candidate lists were built. Eight particles at a time on the lane code of the
/// engine's path (the same operations in the same order as the scalar loop, so the same
/// bits), the chunk's last few one at a time.
struct Predict<'a> {
    vel: &'a [V3],
    omega: &'a [V3],
    force: &'a [V3],
    torque: &'a [V3],
    at_build: &'a [V3],
    dt: f64,
    half_dt2_m: f64,
    half_dt2_i: f64,
}

impl Predict<'_> {
    fn chunk(&self, simd: SimdPath, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        match simd {
            SimdPath::Scalar => self.scalar(base, 0, ps, qs, 0.0),
            SimdPath::Generic => self.lanes::<Plain>(base, ps, qs),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path is chosen only where `SimdPath::supported` found the features.
            SimdPath::Avx2 => unsafe { self.lanes_avx2(base, ps, qs) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            SimdPath::Avx512 => unsafe { self.lanes_avx512(base, ps, qs) },
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => self.lanes::<Plain>(base, ps, qs),
        }
    }

    /// Particles `from..` of the chunk one at a time.
    #[inline(always)]
    fn scalar(&self, base: usize, from: usize, ps: &mut [V3], qs: &mut [Quat], mut worst: f64) -> f64 {
        let (dt, half_dt2_m, half_dt2_i) = (self.dt, self.half_dt2_m, self.half_dt2_i);
        for l in from..ps.len() {
            let p = base + l;
            ps[l] += self.vel[p] * dt + self.force[p] * half_dt2_m;
            let theta = self.omega[p] * dt + self.torque[p] * half_dt2_i;
            qs[l] = Quat::from_rotation_vector(theta).then_after(qs[l]).normalized();
            worst = worst.max((ps[l] - self.at_build[p]).norm2());
        }
        worst
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn lanes_avx2(&self, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        self.lanes::<lanes::Avx2>(base, ps, qs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl")]
    unsafe fn lanes_avx512(&self, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        self.lanes::<lanes::Avx512>(base, ps, qs)
    }

    #[inline(always)]
    fn lanes<A: Arch>(&self, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        let (dt, m, i) = (F::<A>::splat(self.dt), F::splat(self.half_dt2_m), F::splat(self.half_dt2_i));
        let mut worst: f64 = 0.0;
        let mut l0 = 0;
        while l0 + LANES <= ps.len() {
            let p0 = base + l0;
            let x = V::<A>::gather(|l| ps[l0 + l]);
            let x = x + (V::gather(|l| self.vel[p0 + l]) * dt + V::gather(|l| self.force[p0 + l]) * m);
            let theta = V::<A>::gather(|l| self.omega[p0 + l]) * dt + V::gather(|l| self.torque[p0 + l]) * i;
            let q = Q::from_rotation_vector(theta).then_after(Q::gather(|l| qs[l0 + l])).normalized();
            let moved = (x - V::gather(|l| self.at_build[p0 + l])).norm2();
            for l in 0..LANES {
                ps[l0 + l] = x.lane(l);
                qs[l0 + l] = q.lane(l);
                worst = worst.max(moved.0[l]);
            }
            l0 += LANES;
        }
        self.scalar(base, l0, ps, qs, worst)
    }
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
        let contacts = Chunks::new(&mut self.contacts, CONTACT_CHUNK);
        let outs = Chunks::new(&mut self.out, CONTACT_CHUNK);
        let parts = par_map(self.team.as_ref(), contacts.count(), |ci| {
            // SAFETY: each chunk index once per pass (`par_map`).
            let (cs, os) = unsafe { (contacts.get(ci), outs.get(ci)) };
            law.chunk(simd, pass, ci * CONTACT_CHUNK, cs, os)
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

impl Engine for CpuSim {
    fn info(&self) -> EngineInfo {
        EngineInfo { backend: wire::Backend::Cpu, precision: wire::Precision::F64, adapter: None, driver: None }
    }
    fn len(&self) -> usize {
        CpuSim::len(self)
    }
    fn dt(&self) -> f64 {
        self.dt
    }
    fn derived(&self) -> &Derived {
        &self.derived
    }
    fn material(&self) -> &crate::Material {
        &self.material
    }
    fn model(&self) -> &Model {
        &self.model
    }
    fn step_count(&self) -> u64 {
        self.step_count
    }
    fn advance(&mut self, steps: u64) -> Result<(), KernelError> {
        for _ in 0..steps {
            self.step()?;
        }
        Ok(())
    }
    fn ledger_row(&mut self) -> Result<LedgerRow, KernelError> {
        Ok(CpuSim::ledger_row(self))
    }
    fn snapshot(&mut self) -> Result<Snapshot, KernelError> {
        Ok(Snapshot {
            pos: self.positions().to_vec(),
            vel: self.velocities().to_vec(),
            omega: self.angular_velocities().to_vec(),
            pairs: self.contact_pairs(),
        })
    }
    fn final_state(&mut self, template: &Scene) -> Result<Scene, KernelError> {
        Ok(CpuSim::final_state(self, template))
    }
    fn set_split(&mut self, split: usize) {
        CpuSim::set_split(self, split)
    }
    fn touched_step(&mut self) -> Result<Option<u64>, KernelError> {
        Ok(CpuSim::touched_step(self))
    }
    fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError> {
        CpuSim::restore_counters(self, step_count, row);
        Ok(())
    }
    fn time(&self) -> f64 {
        self.time
    }
    fn kinetic_energy(&mut self) -> Result<f64, KernelError> {
        Ok(CpuSim::kinetic_energy(self))
    }
    fn wall_plane(&self, k: usize) -> (V3, V3) {
        CpuSim::wall_plane(self, k)
    }
    fn wall_load(&mut self, k: usize) -> Result<f64, KernelError> {
        Ok(CpuSim::wall_load(self, k))
    }
    fn set_wall_velocity(&mut self, k: usize, velocity: V3) -> Result<(), KernelError> {
        CpuSim::set_wall_velocity(self, k, velocity);
        Ok(())
    }
    fn remove_walls(&mut self) -> Result<(), KernelError> {
        CpuSim::remove_walls(self);
        Ok(())
    }
    fn displace(&mut self, by: &[V3]) -> Result<(), KernelError> {
        CpuSim::displace(self, by);
        Ok(())
    }
    fn set_viscous_damping(&mut self, kappa: Option<f64>) -> Result<(), KernelError> {
        self.model.viscous_damping_kappa = kappa;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Law;

    fn scene(effects: &str, walls: &str) -> Scene {
        Scene::from_json(&format!(
            r#"{{"particles": {{"positions_m": [[0,0,0], [1.1998e-6,0,0]]}}, "duration_s": 0,
                "effects": {effects}, "walls": {walls}}}"#
        ))
        .unwrap()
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

    /// The predictor on every path gives the scalar loop's bits: random states whose
    /// rotation per step spans 1e-9 to 1e-1 rad (both sides of the series' 1e-5 switch),
    /// a count that leaves a remainder.
    #[test]
    fn every_simd_path_predicts_the_scalar_bits() {
        use crate::rng::Rng;
        let mut rng = Rng::new(3);
        let mut u = move || rng.uniform();
        let n = 2051;
        let mut v3 = |scale: f64| -> Vec<V3> {
            (0..n).map(|_| V3::new(u() - 0.5, u() - 0.5, u() - 0.5) * scale * 10f64.powf(-8.0 * u())).collect()
        };
        let (pos, vel, force, torque) = (v3(1e-5), v3(10.0), v3(1e-6), v3(1e-15));
        let omega = v3(3e8);
        let at_build: Vec<V3> = pos.iter().map(|p| *p * 0.999).collect();
        let quat: Vec<Quat> =
            (0..n).map(|k| Quat::from_rotation_vector(V3::new(k as f64, 1.0, -2.0) * 1e-3).normalized()).collect();
        let predict = Predict {
            vel: &vel,
            omega: &omega,
            force: &force,
            torque: &torque,
            at_build: &at_build,
            dt: 3e-10,
            half_dt2_m: 0.5 * 9e-20 / 2.0e-15,
            half_dt2_i: 0.5 * 9e-20 / 3.0e-28,
        };
        let run = |path: SimdPath| {
            let (mut ps, mut qs) = (pos.clone(), quat.clone());
            let worst = predict.chunk(path, 0, &mut ps, &mut qs);
            (format!("{ps:?}"), format!("{qs:?}"), worst.to_bits())
        };
        let reference = run(SimdPath::Scalar);
        for path in SimdPath::available() {
            assert!(run(path) == reference, "{}: the predictor differs from the scalar loop", path.name());
            eprintln!("{}: the scalar predictor's bits", path.name());
        }
        let angles: Vec<f64> = (0..n).map(|k| (omega[k] * 3e-10).norm()).collect();
        assert!(angles.iter().any(|&a| a < 1e-5) && angles.iter().any(|&a| a > 1e-5), "both branches taken");
    }

    /// Every SIMD path this machine has gives the scalar law's bits on random contacts
    /// (each with its own two monomers): overlaps from past the break distance to 50 δ0,
    /// random orientations, pointers tilted past the sliding and rolling limits, twists
    /// past theirs, warm starts near and far, free entries in the store, a count that
    /// leaves a remainder. Contacts, outputs, losses, the broken list: compared bit for
    /// bit (Debug prints each f64 exactly), for several effect sets.
    #[test]
    fn every_simd_path_gives_the_scalar_bits_on_random_contacts() {
        use crate::rng::Rng;
        let effect_sets = [
            r#"["normal_damping", "sliding", "rolling", "twisting", "inelastic"]"#,
            r#"["sliding", "rolling", "twisting"]"#,
            r#"["normal_damping"]"#,
            r#"["sliding", "inelastic_sliding", "twisting"]"#,
            r#"["rolling", "inelastic_rolling", "twisting", "inelastic_twisting"]"#,
        ];
        for effects in effect_sets {
            let sim = CpuSim::new(&scene(effects, "[]")).unwrap();
            let (k, model, inertia, r) = (sim.derived.pair, sim.model, sim.derived.inertia, sim.derived.radius);
            let mut rng = Rng::new(7);
            let mut u = move || rng.uniform();
            let unit = |u: &mut dyn FnMut() -> f64| V3::new(u() - 0.5, u() - 0.5, u() - 0.5).normalized();
            let n_contacts = 2045;
            let (mut pos, mut quat, mut omega, mut torque) = (vec![], vec![], vec![], vec![]);
            let mut contacts = Vec::new();
            for c in 0..n_contacts {
                let n = unit(&mut u);
                let delta = -1.2 * k.delta_c + (50.0 * k.delta0 + 1.2 * k.delta_c) * u().powi(2);
                let xi = V3::new(u(), u(), u()) * 1e-5;
                pos.extend([xi, xi - n * (2.0 * r - delta)]);
                let qi = Quat::from_rotation_vector(unit(&mut u) * (3.0 * u())).normalized();
                let qj = Quat::from_rotation_vector(unit(&mut u) * (3.0 * u())).normalized();
                quat.extend([qi, qj]);
                omega.extend([unit(&mut u) * (1e6 * u()), unit(&mut u) * (1e6 * u())]);
                torque.extend([unit(&mut u) * (1e-16 * u()), unit(&mut u) * (1e-16 * u())]);
                let tilt = 3e-3 * u();
                let free = u() < 1.0 / 16.0;
                contacts.push(Contact {
                    i: if free { EMPTY } else { 2 * c as u32 },
                    j: 2 * c as u32 + 1,
                    n1: qi.rotate_inverse((-n + unit(&mut u) * tilt).normalized()),
                    n2: qj.rotate_inverse((n + unit(&mut u) * tilt).normalized()),
                    twist: (u() - 0.5) * 2.4 * k.crit_twist,
                    delta_prev: delta + (u() - 0.5) * 0.02 * k.delta0,
                    normal_prev: (n + unit(&mut u) * 1e-3).normalized(),
                    y_prev: match (u() * 3.0) as u32 {
                        0 => 0.0,
                        1 => 0.5 + 1.5 * u(),
                        // Near the root: the warm start converges or needs a step.
                        _ => crate::jkr::jkr_sqrt_radius_ratio(delta / k.delta0) * (1.0 + (u() - 0.5) * 1e-8),
                    },
                });
            }
            let law = PairLaw { k, model, dt: 3e-10, inertia, pos: &pos, quat: &quat, omega: &omega, torque: &torque };
            let run = |path: SimdPath| {
                let mut cs = contacts.clone();
                let mut outs = vec![ContactOut::default(); cs.len()];
                let sums = law.chunk(path, Pass::Step, 0, &mut cs, &mut outs);
                (format!("{cs:?}"), format!("{outs:?}"), format!("{:?}", sums.diss), sums.broken, sums.contacts)
            };
            let reference = run(SimdPath::Scalar);
            if effects.contains("\"inelastic\"") {
                let d = crate::ledger::Dissipation::default();
                let booked = format!("{:?}", d);
                assert_ne!(reference.2, booked, "the full model books losses");
                assert!(!reference.3.is_empty() && reference.4 > 1000, "some break, most hold");
                let before = contacts.iter().filter(|c| c.i != EMPTY).count();
                assert_eq!(reference.3.len() + reference.4, before);
            }
            for path in SimdPath::available() {
                let got = run(path);
                assert!(got.0 == reference.0, "{}: contact state differs ({effects})", path.name());
                assert!(got.1 == reference.1, "{}: forces differ ({effects})", path.name());
                assert_eq!(got.2, reference.2, "{}: losses differ ({effects})", path.name());
                assert_eq!(got.3, reference.3, "{}: broken contacts differ ({effects})", path.name());
                assert_eq!(got.4, reference.4, "{}: contact count differs ({effects})", path.name());
                eprintln!("{}: the scalar bits ({effects})", path.name());
            }
        }
    }
}
