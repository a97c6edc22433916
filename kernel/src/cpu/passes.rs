//! The step's parallel work items: the contact pass on a chunk of contacts (scalar or on
//! the SIMD lanes) with its per-chunk sums, and the predictor on a chunk of particles.

use super::*;

/// `f(i)` for each chunk i in 0..count, on the simulation's team where it has one, else
/// on rayon's pool; the results in chunk order (sums over them do not depend on the
/// threads). Each index runs once, which is what `Chunks::get` needs.
pub(super) fn par_map<R: Send + Sync>(
    team: Option<&Team>,
    count: usize,
    f: impl Fn(usize) -> R + Sync + Send,
) -> Vec<R> {
    match team {
        Some(team) => team.map(count, f),
        None => (0..count).into_par_iter().map(f).collect(),
    }
}

#[derive(Default)]
pub(super) struct ChunkSums {
    pub(super) diss: Dissipation,
    pub(super) pot: Potentials,
    pub(super) contacts: usize,
    pub(super) broken: Vec<u32>,
    pub(super) work_wall: f64,
}

impl ChunkSums {
    /// Per-chunk sums added in chunk order (the fixed order keeps runs deterministic).
    pub(super) fn total(parts: Vec<ChunkSums>) -> ChunkSums {
        let mut total = ChunkSums::default();
        for part in parts {
            total.merge(part);
        }
        total
    }

    pub(super) fn merge(&mut self, o: ChunkSums) {
        self.diss.add(&o.diss);
        self.pot.add(&o.pot);
        self.contacts += o.contacts;
        self.broken.extend(o.broken);
        self.work_wall += o.work_wall;
    }
}

/// A lane chunk's losses while its contacts are evaluated. Every channel but damping is
/// booked as it comes (rarely: a limit reached, a contact broken); damping, one loss per
/// contact, is kept per contact and summed in contact order at the end: the additions of
/// `chunk_scalar` in its order, so the same bits, with the one sum every contact adds to
/// off the batches' critical path.
pub(super) struct ChunkBooks {
    rest: Dissipation,
    /// Each contact's damping loss by its index in the chunk; 0 where none (a free entry,
    /// a contact that broke), which leaves the sum as it is.
    damping: [f64; CONTACT_CHUNK],
}

impl ChunkBooks {
    #[inline(always)]
    fn new() -> ChunkBooks {
        ChunkBooks { rest: Dissipation::default(), damping: [0.0; CONTACT_CHUNK] }
    }
    /// The chunk's losses, its `len` contacts' damping added in their order.
    #[inline(always)]
    fn total(&self, len: usize) -> Dissipation {
        let mut d = self.rest;
        for &x in &self.damping[..len] {
            d.damping += x;
        }
        d
    }
}

/// What the contact pass reads besides the contacts: the law's constants and the
/// monomers' state of the step.
pub(super) struct PairLaw<'a> {
    pub(super) k: ContactConstants,
    pub(super) model: Model,
    pub(super) dt: f64,
    pub(super) inertia: f64,
    pub(super) pos: &'a [V3],
    pub(super) quat: &'a [Quat],
    pub(super) omega: &'a [V3],
    pub(super) torque: &'a [V3],
}

impl PairLaw<'_> {
    /// One contact on the scalar law: its output, or `None` (booked) if it broke.
    #[inline(always)]
    pub(super) fn one(&self, pass: Pass, c: &mut Contact, books: &mut Dissipation) -> Option<ContactOut> {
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
    pub(super) fn chunk(
        &self,
        simd: SimdPath,
        pass: Pass,
        base: usize,
        cs: &mut [Contact],
        outs: &mut [ContactOut],
    ) -> ChunkSums {
        match simd {
            SimdPath::Scalar => self.chunk_scalar(pass, base, cs, outs),
            SimdPath::Generic => self.chunk_lanes::<Plain, LANES>(base, cs, outs),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path is chosen only where `SimdPath::supported` found the features.
            SimdPath::Avx2 => unsafe { self.chunk_avx2(base, cs, outs) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            SimdPath::Avx512 => unsafe { self.chunk_avx512(base, cs, outs) },
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => self.chunk_lanes::<Plain, LANES>(base, cs, outs),
        }
    }

    /// Contact `id` on the scalar law, its output stored and counted, or its break
    /// listed; whether it holds.
    #[inline(always)]
    pub(super) fn book_one(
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

    /// [`PairLaw::book_one`] for a contact of a lane chunk: its damping loss goes to
    /// `damping[local]`, its other losses to the books.
    #[inline(always)]
    fn book_one_deferred(
        &self,
        base: usize,
        local: usize,
        c: &mut Contact,
        o: &mut ContactOut,
        books: &mut ChunkBooks,
        sums: &mut ChunkSums,
    ) -> bool {
        let mut own = Dissipation::default();
        let held = self.book_one(Pass::Step, base + local, c, o, &mut own, sums);
        books.damping[local] = own.damping;
        own.damping = 0.0;
        // Each channel of `own` is 0 + at most one loss, that loss exactly: adding it
        // adds what `book_one` would have (and 0 leaves a sum that starts at +0 as it is).
        books.rest.add(&own);
        held
    }

    /// What a batch of lanes (`batch[l]`: the chunk-local index of lane l's contact) put
    /// out, stored and booked in lane order, that is contact order: a lane that broke
    /// goes to the scalar law (from its stored state), the others' state is written back
    /// (their pointers where `pointers` has the lane's bit) and their forces stored,
    /// unless the caller has `written` them already, and their losses booked.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn book_lanes<A: Arch<N>, const N: usize>(
        &self,
        base: usize,
        batch: &[usize],
        r: &PairLanes<A, N>,
        state: &ContactLanes<A, N>,
        pointers: u32,
        written: bool,
        cs: &mut [Contact],
        outs: &mut [ContactOut],
        books: &mut ChunkBooks,
        sums: &mut ChunkSums,
    ) {
        let damping = r.damping.to_f64();
        for (l, &local) in batch.iter().enumerate() {
            if r.broke & (1 << l) != 0 {
                let held = self.book_one_deferred(base, local, &mut cs[local], &mut outs[local], books, sums);
                debug_assert!(!held, "the lanes and the scalar law disagree on a break");
                continue;
            }
            if !written {
                state.scatter(l, pointers & (1 << l) != 0, &mut cs[local]);
                outs[local] = ContactOut {
                    force_i: r.force_i.lane(l),
                    torque_i: r.torque_i.lane(l),
                    torque_j: r.torque_j.lane(l),
                };
            }
            books.damping[local] = damping[l];
            if r.slid & (1 << l) != 0 {
                books.rest.sliding += r.sliding.at(l);
            }
            if r.rolled & (1 << l) != 0 {
                books.rest.rolling += r.rolling.at(l);
            }
            if r.twisted & (1 << l) != 0 {
                books.rest.twisting += r.twisting.at(l);
            }
            sums.contacts += 1;
        }
    }

    pub(super) fn chunk_scalar(
        &self,
        pass: Pass,
        base: usize,
        cs: &mut [Contact],
        outs: &mut [ContactOut],
    ) -> ChunkSums {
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
        self.chunk_lanes::<lanes::Avx2x4, 4>(base, cs, outs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl")]
    unsafe fn chunk_avx512(&self, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        self.chunk_lanes::<lanes::Avx512, LANES>(base, cs, outs)
    }

    /// The step pass on `LANES` live contacts at a time (`laws::lanes`), the rest of
    /// the chunk and the contacts that break on the scalar law; losses booked in
    /// contact order, as `chunk_scalar` books them.
    #[inline(always)]
    pub(super) fn chunk_lanes<A: Arch<N>, const N: usize>(
        &self,
        base: usize,
        cs: &mut [Contact],
        outs: &mut [ContactOut],
    ) -> ChunkSums {
        let mut sums = ChunkSums::default();
        let mut books = ChunkBooks::new();
        let mut batch = [0usize; N];
        let mut filled = 0;
        for local in 0..cs.len() {
            if cs[local].i == EMPTY {
                continue;
            }
            batch[filled] = local;
            filled += 1;
            if filled < N {
                continue;
            }
            filled = 0;
            let (mut i, mut j) = ([0; N], [0; N]);
            for l in 0..N {
                (i[l], j[l]) = (cs[batch[l]].i as usize, cs[batch[l]].j as usize);
            }
            let mut state = ContactLanes::<A, N>::load(cs, &batch);
            let r = lanes::pair_contact_step(
                &self.k,
                &self.model,
                self.dt,
                self.inertia,
                V::load(self.pos, &i),
                V::load(self.pos, &j),
                Q::load(self.quat, &i),
                Q::load(self.quat, &j),
                V::load(self.omega, &i) - V::load(self.omega, &j),
                V::load(self.torque, &i) - V::load(self.torque, &j),
                &mut state,
            );
            let written = r.broke == 0;
            if written {
                // No lane broke: every lane's state and outputs in whole rows (the pointers
                // a limit did not move are stored as loaded).
                state.store(cs, &batch);
                r.store_outputs(outs, &batch);
            }
            self.book_lanes(base, &batch, &r, &state, r.corrected, written, cs, outs, &mut books, &mut sums);
        }
        for &local in &batch[..filled] {
            self.book_one_deferred(base, local, &mut cs[local], &mut outs[local], &mut books, &mut sums);
        }
        sums.diss = books.total(cs.len());
        sums
    }
}

/// The `mixed` precision's contact pass (docs/gpu.md: the distance in f64, the contact
/// math in f32, as the GPU's mixed mode). Its lanes give the same bits on every path
/// (IEEE f32 operations, no FMA): the scalar path runs the plain loops.
impl PairLaw<'_> {
    pub(super) fn chunk_mixed(
        &self,
        simd: SimdPath,
        base: usize,
        cs: &mut [Contact],
        outs: &mut [ContactOut],
    ) -> ChunkSums {
        match simd {
            SimdPath::Scalar | SimdPath::Generic => {
                self.chunk_lanes_mixed::<Plain, lanes::Plain32, LANES>(base, cs, outs)
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path is chosen only where `SimdPath::supported` found the features.
            SimdPath::Avx2 => unsafe { self.chunk_mixed_avx2(base, cs, outs) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            SimdPath::Avx512 => unsafe { self.chunk_mixed_avx512(base, cs, outs) },
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => self.chunk_lanes_mixed::<Plain, lanes::Plain32, LANES>(base, cs, outs),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn chunk_mixed_avx2(&self, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        self.chunk_lanes_mixed::<lanes::Avx2, lanes::Avx2x32, LANES>(base, cs, outs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl")]
    unsafe fn chunk_mixed_avx512(&self, base: usize, cs: &mut [Contact], outs: &mut [ContactOut]) -> ChunkSums {
        self.chunk_lanes_mixed::<lanes::Avx512, lanes::Avx2x32, LANES>(base, cs, outs)
    }

    /// `LANES` live contacts at a time; the chunk's last few fill a batch whose other
    /// lanes repeat the last of them (computed, neither stored nor booked); contacts that
    /// break on the f64 scalar law. Losses booked in contact order, in f64.
    #[inline(always)]
    fn chunk_lanes_mixed<A: Arch<N, E = f64>, B: Arch<N, E = f32>, const N: usize>(
        &self,
        base: usize,
        cs: &mut [Contact],
        outs: &mut [ContactOut],
    ) -> ChunkSums {
        let mut sums = ChunkSums::default();
        let mut books = ChunkBooks::new();
        let mut batch = [0usize; N];
        let mut filled = 0;
        let Some(last) = cs.iter().rposition(|c| c.i != EMPTY) else {
            return sums;
        };
        for local in 0..=last {
            if cs[local].i == EMPTY {
                continue;
            }
            batch[filled] = local;
            filled += 1;
            if filled < N && local < last {
                continue;
            }
            let valid = filled;
            for l in valid..N {
                batch[l] = batch[valid - 1];
            }
            filled = 0;
            let (mut i, mut j) = ([0; N], [0; N]);
            for l in 0..N {
                (i[l], j[l]) = (cs[batch[l]].i as usize, cs[batch[l]].j as usize);
            }
            let mut state = ContactLanes::<B, N>::load(cs, &batch);
            let r = lanes::pair_contact_step_mixed::<A, B, N>(
                &self.k,
                &self.model,
                self.dt,
                self.inertia,
                V::load(self.pos, &i),
                V::load(self.pos, &j),
                Q::load(self.quat, &i),
                Q::load(self.quat, &j),
                V::gather(|l| self.omega[i[l]] - self.omega[j[l]]),
                V::gather(|l| self.torque[i[l]] - self.torque[j[l]]),
                &mut state,
            );
            // Every pointer is stored: rounded to f32, it is not the loaded bits.
            self.book_lanes(base, &batch[..valid], &r, &state, u32::MAX, false, cs, outs, &mut books, &mut sums);
        }
        sums.diss = books.total(cs.len());
        sums
    }
}

/// The predictor (step 1 of docs/physics.md §8) on a chunk of particles: x ← x + v dt +
/// F dt²/2m, q ← exp(θ/2) q normalised; returns the chunk's largest squared move since
/// the candidate lists were built. Eight particles at a time on the lane code of the
/// engine's path (the same operations in the same order as the scalar loop, so the same
/// bits), the chunk's last few one at a time.
pub(super) struct Predict<'a> {
    pub(super) vel: &'a [V3],
    pub(super) omega: &'a [V3],
    pub(super) force: &'a [V3],
    pub(super) torque: &'a [V3],
    pub(super) at_build: &'a [V3],
    pub(super) dt: f64,
    pub(super) half_dt2_m: f64,
    pub(super) half_dt2_i: f64,
}

impl Predict<'_> {
    pub(super) fn chunk(&self, simd: SimdPath, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        match simd {
            SimdPath::Scalar => self.scalar(base, 0, ps, qs, 0.0),
            SimdPath::Generic => self.lanes::<Plain, LANES>(base, ps, qs),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path is chosen only where `SimdPath::supported` found the features.
            SimdPath::Avx2 => unsafe { self.lanes_avx2(base, ps, qs) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            SimdPath::Avx512 => unsafe { self.lanes_avx512(base, ps, qs) },
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => self.lanes::<Plain, LANES>(base, ps, qs),
        }
    }

    /// Particles `from..` of the chunk one at a time.
    #[inline(always)]
    pub(super) fn scalar(&self, base: usize, from: usize, ps: &mut [V3], qs: &mut [Quat], mut worst: f64) -> f64 {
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
        self.lanes::<lanes::Avx2, LANES>(base, ps, qs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl")]
    unsafe fn lanes_avx512(&self, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        self.lanes::<lanes::Avx512, LANES>(base, ps, qs)
    }

    #[inline(always)]
    pub(super) fn lanes<A: Arch<N>, const N: usize>(&self, base: usize, ps: &mut [V3], qs: &mut [Quat]) -> f64 {
        let (dt, m, i) = (F::<A, N>::splat(self.dt), F::splat(self.half_dt2_m), F::splat(self.half_dt2_i));
        let mut worst: f64 = 0.0;
        let mut l0 = 0;
        while l0 + N <= ps.len() {
            let (mut local, mut p) = ([0; N], [0; N]);
            for l in 0..N {
                (local[l], p[l]) = (l0 + l, base + l0 + l);
            }
            let x = V::<A, N>::load(ps, &local);
            let x = x + (V::load(self.vel, &p) * dt + V::load(self.force, &p) * m);
            let theta = V::<A, N>::load(self.omega, &p) * dt + V::load(self.torque, &p) * i;
            let q = Q::from_rotation_vector(theta).then_after(Q::load(qs, &local)).normalized();
            let moved = (x - V::load(self.at_build, &p)).norm2().to_f64();
            x.store(ps, &local);
            q.store(qs, &local);
            for m in moved {
                worst = worst.max(m);
            }
            l0 += N;
        }
        self.scalar(base, l0, ps, qs, worst)
    }
}
