//! `GpuSim`: a scene's buffers on the GPU, the step encoded many times per submit,
//! the read-backs (control words, ledger rows, state), and its `Engine` impl.

use super::adapter::{gpu_error, Pipelines};
use super::parts::{plan, rewrite, Parted, Split};
use super::*;
use crate::engine::{Engine, EngineInfo, Snapshot};
use crate::ledger::LedgerRow;
use crate::material::Derived;
use crate::math::{Quat, V3};
use crate::model::Model;
use crate::scene::{self, InitialContacts, Scene};
use crate::start::Start;
use crate::{KernelError, CONTACT_SLOTS as S};
use std::sync::Arc;

struct Buffers {
    ctl: wgpu::Buffer,
    params: wgpu::Buffer,
    ps: Parted,
    cj: Parted,
    cs: Parted,
    led: wgpu::Buffer,
    /// Losses booked per slot and per particle since the last ledger row.
    acc: Parted,
    /// Wall contacts and each monomer's wall force and torque (step.wgsl `wc`).
    wc: Parted,
    /// Walls: the steps' times, the loads, the planes (step.wgsl `wb`).
    wb: wgpu::Buffer,
    /// Every buffer in binding order (to bind them again to new pipelines).
    bound: Vec<wgpu::Buffer>,
    bind: wgpu::BindGroup,
}

fn bind_all(device: &wgpu::Device, pipes: &Pipelines, bufs: &[wgpu::Buffer]) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = bufs
        .iter()
        .enumerate()
        .map(|(k, b)| wgpu::BindGroupEntry { binding: k as u32, resource: b.as_entire_binding() })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("state"),
        layout: &pipes.layout,
        entries: &entries,
    })
}

/// step.wgsl: where the walls' loads and planes start in `wb` (after the time slots).
const WB_LOAD: usize = TIME_SLOTS;
/// Time slots in `wb`: the time after GPU step s is in slot s % TIME_SLOTS.
const TIME_SLOTS: usize = 32;
/// Values per wall contact in `wc`.
const WC: usize = 12;

/// A wall contact as its WC values in `wc` (step.wgsl `load_wall`): active, n1,
/// anchor, twist, δ_prev, the force of the last step; an inactive one is all zeros.
fn pack_wall(c: &crate::laws::WallContact, out: &mut [f64]) {
    if !c.active {
        return;
    }
    out[0] = 1.0;
    out[1..4].copy_from_slice(&c.n1.to_array());
    out[4..7].copy_from_slice(&c.anchor.to_array());
    out[7] = c.twist;
    out[8] = c.delta_prev;
    out[9..12].copy_from_slice(&c.force_prev.to_array());
}

/// `pack_wall` read back.
fn unpack_wall(v: &[f64]) -> crate::laws::WallContact {
    if v[0] == 0.0 {
        return crate::laws::WallContact::default();
    }
    let v3 = |b: usize| V3::new(v[b], v[b + 1], v[b + 2]);
    crate::laws::WallContact {
        active: true,
        n1: v3(1),
        anchor: v3(4),
        twist: v[7],
        delta_prev: v[8],
        force_prev: v3(9),
    }
}

/// A scene on the GPU.
pub struct GpuSim {
    gpu: Gpu,
    pipes: Arc<Pipelines>,
    buf: Buffers,
    pub precision: Precision,
    pub derived: Derived,
    pub material: crate::Material,
    pub model: Model,
    pub dt: f64,
    pub step_count: u64,
    pub time: f64,
    n: usize,
    /// Hash-grid buckets (a power of two).
    hsize: usize,
    /// Steps of the ledger rows waiting on the GPU.
    /// Step and time of the ledger rows waiting on the GPU.
    pending_rows: Vec<(u64, f64)>,
    l_rows: usize,
    /// The control words as last read back (at the end of `advance`): no GPU work
    /// changes them until the next `advance`.
    ctl_seen: [u32; NCTL],
    /// Steps run on the GPU since this sim was made (its C_STEP word).
    gpu_steps: u64,
    /// The walls as they are now (reference points re-based when a speed changes); the
    /// shader's layout has room for `wall_slots` of them.
    walls: Vec<crate::start::Wall>,
    wall_slots: usize,
    /// The walls' loads of the current state, once read back.
    loads: Option<Vec<f64>>,
    /// The host's copy of the time slots of `wb`.
    times: Vec<f64>,
    /// The arrays held in several bindings (the composed source's rewrite).
    splits: Vec<Split>,
}

/// The most bindings one storage array is split across.
const MAX_PARTS: u32 = 16;

impl GpuSim {
    /// Put a scene on the GPU. Refuses a precision the adapter lacks, an effect the GPU
    /// backend does not implement (walls), and a scene whose buffers exceed a binding
    /// limit (naming the buffer, its size and the limit).
    pub fn new(gpu: &Gpu, scene: &Scene, precision: Precision) -> Result<GpuSim, KernelError> {
        gpu.require(precision)?;
        GpuSim::from_start(gpu, Start::new(scene)?, precision)
    }

    /// Put a validated starting state on the GPU (as `new`).
    pub fn from_start(gpu: &Gpu, start: Start, precision: Precision) -> Result<GpuSim, KernelError> {
        gpu.require(precision)?;
        let mut start = start;
        let nw = start.walls.len();
        let wall_start = start.wall_contacts();
        if let Some(w) = wall_start.as_ref().filter(|_| !start.forces_given) {
            for p in 0..start.len() {
                start.force[p] += w.force[p];
                start.torque[p] += w.torque[p];
            }
        }
        let n = start.len();
        let wstride = WC * nw + 6;
        let pa = particle_accumulators(nw);
        let (pb, rb) = precision.sizes();
        let ns = n * S;
        // 4n buckets of BUCKET_CAP: a ball of 10⁶ monomers puts at most 12 in one (2n: 16).
        let hsize = (4 * n).next_power_of_two().max(64);
        let nwg_l = ns.div_ceil(WG as usize) as u32;
        let l_rows = L_PARTIALS + nwg_l as usize * NQ;
        // The storage arrays in binding order (step.wgsl): name, what, element type and
        // bytes, elements; the big ones are split across bindings where one cannot
        // hold them (gpu/parts.rs).
        let (p, r) = (pb as u64, rb as u64);
        let arrays: [(&'static str, &str, &'static str, u64, usize, bool); 13] = [
            ("ctl", "control", "", 4, NCTL, false),
            ("ps", "particle state", "P", p, 22 * n, true),
            ("cj", "contact partners", "u32", 4, ns, true),
            ("cs", "contact state", "R", r, ns * 12, true),
            ("cout", "contact forces", "R", r, ns * 9, true),
            ("acc", "losses", "P", p, 5 * ns + pa * n, true),
            ("grid", "hash grid", "", 4, hsize, false),
            ("cand", "candidates", "u32", 4, n + n * CANDIDATE_CAP, true),
            ("rev", "reverse lists", "u32", 4, n + ns, true),
            ("led", "ledger", "", p, l_rows + LEDGER_CAP as usize * ROW, false),
            ("wb", "walls", "", p, TIME_SLOTS + 10 * nw, false),
            ("wc", "wall contacts", "R", r, n * wstride, true),
            ("gent", "hash grid entries", "u32", 4, hsize * BUCKET_CAP, true),
        ];
        let limit = gpu.binding_limit();
        let mut splits = Vec::new();
        let mut parts_of = Vec::new();
        for (name, what, ty, elem, count, splittable) in arrays {
            let bytes = elem * count as u64;
            let (parts, shift) = plan(bytes, elem, limit);
            if parts > 1 && (!splittable || parts > MAX_PARTS) {
                return Err(KernelError::invalid(
                    "particles.positions_m",
                    format!(
                        "{n} monomers need a {what} array of {bytes} bytes; adapter {} binds at most {limit} bytes \
                         per buffer (max_storage_buffer_binding_size, max_buffer_size), and this array is held in \
                         at most {} of them",
                        gpu.info().name,
                        if splittable { MAX_PARTS } else { 1 }
                    ),
                ));
            }
            if parts > 1 {
                splits.push(Split { name, ty, parts, shift });
            }
            parts_of.push((what, bytes, parts, shift, elem));
        }
        let bindings = 1 + parts_of.iter().map(|a| a.2 as usize).sum::<usize>();
        let most = gpu.inner.limits.max_storage_buffers_per_shader_stage as usize;
        if bindings - 1 > most {
            return Err(KernelError::invalid(
                "particles.positions_m",
                format!(
                    "{n} monomers need {} storage bindings; adapter {} has {most} per shader stage",
                    bindings - 1,
                    gpu.info().name
                ),
            ));
        }
        let src = rewrite(&source(&start.derived, &start.model, start.dt, precision, nw), &splits)?;
        let pipes = gpu.pipelines(&src)?;
        let device = &gpu.inner.device;
        let made: [Parted; 13] = std::array::from_fn(|k| {
            let (what, bytes, parts, shift, elem) = parts_of[k];
            Parted::new(device, what, bytes, parts, shift, elem)
        });
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: 32,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        // Bound in the order of `arrays`, the uniform parameters at binding 1.
        let mut bound: Vec<wgpu::Buffer> = made[0].bufs.clone();
        bound.push(params.clone());
        for a in &made[1..] {
            bound.extend(a.bufs.iter().cloned());
        }
        let [ctl, ps, cj, cs, cout, acc, grid, cand, rev, led, wb, wc, gent] = made;
        let (ctl, led, wb) = (ctl.bufs[0].clone(), led.bufs[0].clone(), wb.bufs[0].clone());
        let q = &gpu.inner.queue;
        let prm: [u32; 8] = [n as u32, 0, (hsize - 1) as u32, ns as u32, nwg_l, LEDGER_CAP, l_rows as u32, nw as u32];
        q.write_buffer(&params, 0, &prm.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        // Particle state, SoA sections (step.wgsl `o_*`).
        let mut state = Vec::with_capacity(22 * n);
        for v in [&start.pos, &start.vel, &start.omega, &start.force, &start.torque, &start.pos] {
            state.extend(v.iter().flat_map(|x| x.to_array()));
        }
        state.extend(start.quat.iter().flat_map(|q| q.to_array()));
        ps.write(q, 0, &to_bytes(&state, pb));
        let (partners, cstate) = contact_slots(&start, ns);
        cj.write(q, 0, &partners.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        cs.write(q, 0, &to_bytes(&cstate, rb));
        // The wall contacts of t = 0 (the walls' planes and clock: below).
        if let Some(w) = &wall_start {
            let mut c = vec![0.0; n * wstride];
            for p in 0..n {
                for k in 0..nw {
                    pack_wall(&w.contacts[p * nw + k], &mut c[p * wstride + WC * k..]);
                }
                let b = p * wstride + WC * nw;
                c[b..b + 3].copy_from_slice(&w.force[p].to_array());
                c[b + 3..b + 6].copy_from_slice(&w.torque[p].to_array());
            }
            wc.write(q, 0, &to_bytes(&c, rb));
        }
        // Zeroed: forces (recomputed each step), losses, grid, candidates, lists, ledger.
        let mut enc = device.create_command_encoder(&Default::default());
        for b in [&cout, &acc, &grid, &cand, &rev, &gent] {
            b.clear(&mut enc);
        }
        enc.clear_buffer(&led, 0, None);
        q.submit([enc.finish()]);
        let mut ctl_init = [0u32; NCTL];
        ctl_init[C_REBUILD] = 1;
        ctl_init[C_CHANGED] = 1;
        ctl_init[C_TOUCH] = EMPTY;
        q.write_buffer(&ctl, 0, &ctl_init.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        let bind = bind_all(device, &pipes, &bound);
        let sim = GpuSim {
            gpu: gpu.clone(),
            pipes,
            buf: Buffers { ctl, params, ps, cj, cs, led, acc, wc, wb, bound, bind },
            splits,
            precision,
            derived: start.derived,
            material: start.material,
            model: start.model,
            dt: start.dt,
            step_count: 0,
            time: start.time,
            n,
            hsize,
            pending_rows: Vec::new(),

            l_rows,
            ctl_seen: ctl_init,
            gpu_steps: 0,
            walls: start.walls,
            wall_slots: nw,
            loads: None,
            times: {
                let mut t = vec![0.0; TIME_SLOTS];
                t[0] = start.time;
                t
            },
        };
        // The walls' clock (the time of t = 0 in slot 0) and planes.
        if nw > 0 {
            sim.write_times();
            for k in 0..nw {
                sim.write_wall(k);
            }
        }
        if let Some(e) = gpu.take_error() {
            return Err(gpu_error(e));
        }
        Ok(sim)
    }

    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub fn adapter(&self) -> &AdapterInfo {
        self.gpu.info()
    }

    /// Monomers below `split` are the projectile: `touched_step` reports the first step
    /// with a contact between the two.
    pub fn set_split(&mut self, split: usize) {
        self.gpu.inner.queue.write_buffer(&self.buf.params, 4, &(split as u32).to_le_bytes());
    }

    fn set_dissipation(&mut self, d: &crate::ledger::Dissipation, work_wall: f64) {
        let (pb, _) = self.precision.sizes();
        // step.wgsl: channel q of Q_DCONTACT.. at 2(q − Q_DCONTACT), in the row order
        // contact, roll, slide, twist, damp, visc, wall, the walls' work.
        let mut acc = [0.0; L_PARTIALS];
        let order = [d.contact, d.rolling, d.sliding, d.twisting, d.damping, d.viscous, d.wall, work_wall];
        for (k, v) in order.iter().enumerate() {
            acc[2 * k] = *v;
        }
        self.gpu.inner.queue.write_buffer(&self.buf.led, 0, &to_bytes(&acc, pb));
    }

    /// Continue a checkpointed run's counters (as `CpuSim::restore_counters`).
    pub fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError> {
        self.step_count = step_count;
        self.set_dissipation(&crate::ledger::dissipation_of(row), row.work_wall);
        Ok(())
    }

    fn dispatch(pass: &mut wgpu::ComputePass<'_>, pipe: &wgpu::ComputePipeline, count: usize) {
        let groups = count.div_ceil(WG as usize).max(1) as u32;
        let x = groups.min(65535);
        let y = groups.div_ceil(x);
        pass.set_pipeline(pipe);
        pass.dispatch_workgroups(x, y, 1);
    }

    fn encode_ledger(&self, pass: &mut wgpu::ComputePass<'_>) {
        let p = &self.pipes.by_name;
        Self::dispatch(pass, &p["ledger_partial"], self.n * S);
        pass.set_pipeline(&p["ledger_final"]);
        pass.dispatch_workgroups(1, 1, 1);
    }

    /// Run `steps` steps, recording a ledger row (on the GPU) after every step that is a
    /// multiple of `record_every` (0: none). Returns the rows, read back at the end.
    pub fn advance(&mut self, steps: u64, record_every: u64) -> Result<Vec<LedgerRow>, KernelError> {
        let pipes = self.pipes.clone();
        let p = &pipes.by_name;
        let (n, hsize) = (self.n, self.hsize);
        let mut done = 0;
        let mut rows = Vec::new();
        self.loads = None;
        while done < steps {
            let batch = (steps - done).min(STEPS_PER_SUBMIT);
            if !self.walls.is_empty() {
                // The time after each step of the batch, accumulated as the host's (and
                // the CPU's) clock: the walls' positions of each step.
                let mut t = self.time;
                for s in 1..=batch {
                    t += self.dt;
                    self.times[((self.gpu_steps + s) % TIME_SLOTS as u64) as usize] = t;
                }
                self.write_times();
            }
            let mut enc = self.gpu.inner.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc
                    .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("steps"), timestamp_writes: None });
                pass.set_bind_group(0, &self.buf.bind, &[]);
                for _ in 0..batch {
                    Self::dispatch(&mut pass, &p["predict"], n);
                    Self::dispatch(&mut pass, &p["grid_clear"], hsize);
                    Self::dispatch(&mut pass, &p["grid_insert"], n);
                    Self::dispatch(&mut pass, &p["cand_build"], n);
                    Self::dispatch(&mut pass, &p["form"], n);
                    Self::dispatch(&mut pass, &p["contacts"], n * S);
                    Self::dispatch(&mut pass, &p["rev_build"], n);
                    Self::dispatch(&mut pass, &p["correct"], n);
                    pass.set_pipeline(&p["finish"]);
                    pass.dispatch_workgroups(1, 1, 1);
                    self.step_count += 1;
                    self.gpu_steps += 1;
                    // Time advances by dt each step, as on the CPU: the same bits however
                    // the run is cut into pieces.
                    self.time += self.dt;
                    if record_every > 0 && self.step_count.is_multiple_of(record_every) {
                        self.encode_ledger(&mut pass);
                        self.pending_rows.push((self.step_count, self.time));
                    }
                }
            }
            self.gpu.inner.queue.submit([enc.finish()]);
            done += batch;
            if self.pending_rows.len() + STEPS_PER_SUBMIT as usize > LEDGER_CAP as usize {
                rows.extend(self.read_rows()?);
            }
        }
        self.check()?;
        rows.extend(self.read_rows()?);
        Ok(rows)
    }

    fn ctl(&self) -> Result<[u32; NCTL], KernelError> {
        let b = self.gpu.read(&self.buf.ctl, 0, (NCTL * 4) as u64)?;
        let mut out = [0u32; NCTL];
        for (k, c) in b.chunks_exact(4).enumerate() {
            out[k] = u32::from_le_bytes(c.try_into().unwrap());
        }
        Ok(out)
    }

    /// Read the control words back; the errors the passes flag, as the CPU backend
    /// reports them.
    fn check(&mut self) -> Result<(), KernelError> {
        let c = self.ctl()?;
        self.ctl_seen = c;
        if c[C_ERR_NONFINITE] != 0 {
            return Err(KernelError::NonFinite {
                step: self.step_count - c[C_STEP] as u64 + c[C_ERR_NONFINITE] as u64,
                what: "positions".into(),
            });
        }
        if c[C_ERR_SLOTS] != 0 {
            return Err(KernelError::ContactOverflow {
                particle: c[C_ERR_SLOTS] as usize - 1,
                slots: S,
                step: self.step_count - c[C_STEP] as u64 + c[C_ERR_SLOT_STEP] as u64,
            });
        }
        if c[C_ERR_CAND] != 0 {
            return Err(gpu_error(format!(
                "monomer {} has more than {CANDIDATE_CAP} neighbours within 2.2 r (denser than equal spheres allow: \
                 overlapping input?)",
                c[C_ERR_CAND] - 1
            )));
        }
        if c[C_ERR_BUCKET] != 0 {
            return Err(gpu_error(format!(
                "more than {BUCKET_CAP} monomers fell into one hash-grid cell (overlapping input?)"
            )));
        }
        Ok(())
    }

    /// The first step (counted from this sim's start) with a contact across the split,
    /// as of the end of the last `advance` (no read-back of its own).
    pub fn touched_step(&self) -> Option<u64> {
        let c = &self.ctl_seen;
        (c[C_TOUCH] != EMPTY).then(|| self.step_count - c[C_STEP] as u64 + c[C_TOUCH] as u64)
    }

    fn read_rows(&mut self) -> Result<Vec<LedgerRow>, KernelError> {
        if self.pending_rows.is_empty() {
            return Ok(Vec::new());
        }
        let (pb, _) = self.precision.sizes();
        let k = self.pending_rows.len();
        let raw = self.gpu.read(&self.buf.led, (self.l_rows * pb) as u64, (k * ROW * pb) as u64)?;
        let vals = from_bytes(&raw, pb);
        let pending = std::mem::take(&mut self.pending_rows);
        let rows = pending
            .into_iter()
            .enumerate()
            .map(|(r, (step, time_s))| {
                let v = &vals[r * ROW..(r + 1) * ROW];
                let u = v[2] + v[3] + v[4] + v[5];
                let d: f64 = v[6..13].iter().sum();
                LedgerRow {
                    step,
                    time_s,
                    e_kin: v[0],
                    e_rot: v[1],
                    u_normal: v[2],
                    u_roll: v[3],
                    u_slide: v[4],
                    u_twist: v[5],
                    diss_contact: v[6],
                    diss_rolling: v[7],
                    diss_sliding: v[8],
                    diss_twisting: v[9],
                    diss_damping: v[10],
                    diss_wall: v[12],
                    diss_viscous: v[11],
                    work_wall: v[13],
                    e_total: v[0] + v[1] + u + d - v[13],
                    contacts: v[14].round() as usize,
                }
            })
            .collect();
        self.gpu.inner.queue.write_buffer(&self.buf.ctl, (C_ROWS * 4) as u64, &0u32.to_le_bytes());
        Ok(rows)
    }

    /// The ledger row of the current state (computed on the GPU).
    pub fn ledger_row(&mut self) -> Result<LedgerRow, KernelError> {
        let mut enc = self.gpu.inner.device.create_command_encoder(&Default::default());
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("ledger"), timestamp_writes: None });
            pass.set_bind_group(0, &self.buf.bind, &[]);
            self.encode_ledger(&mut pass);
        }
        self.gpu.inner.queue.submit([enc.finish()]);
        self.pending_rows.push((self.step_count, self.time));
        let mut rows = self.read_rows()?;
        Ok(rows.pop().expect("one row"))
    }

    /// Storage and uniform bindings of this scene's shader (more where arrays are split).
    pub fn bindings(&self) -> usize {
        self.buf.bound.len()
    }

    /// Values of `acc` per slot and per particle (losses not yet in a ledger row).
    fn pending_losses(&self) -> usize {
        5 * self.n * S + particle_accumulators(self.wall_slots) * self.n
    }

    /// Where wall `k` is now (its reference point) and its unit normal.
    pub fn wall_plane(&self, k: usize) -> (V3, V3) {
        let w = &self.walls[k];
        (w.point + w.velocity * self.time, w.normal)
    }

    /// The normal load on wall `k` (N), as `CpuSim::wall_load`: summed on the GPU for
    /// every wall at once, read back once per state.
    pub fn wall_load(&mut self, k: usize) -> Result<f64, KernelError> {
        if self.loads.is_none() {
            let nw = self.walls.len();
            let mut enc = self.gpu.inner.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc
                    .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("loads"), timestamp_writes: None });
                pass.set_bind_group(0, &self.buf.bind, &[]);
                pass.set_pipeline(&self.pipes.by_name["wall_loads"]);
                pass.dispatch_workgroups(nw.max(1) as u32, 1, 1);
            }
            self.gpu.inner.queue.submit([enc.finish()]);
            let (pb, _) = self.precision.sizes();
            let raw = self.gpu.read(&self.buf.wb, (WB_LOAD * pb) as u64, (nw.max(1) * pb) as u64)?;
            self.loads = Some(from_bytes(&raw, pb));
        }
        Ok(self.loads.as_ref().expect("read")[k])
    }

    /// Write the host's time slots to the GPU (the walls' clock).
    fn write_times(&self) {
        let (pb, _) = self.precision.sizes();
        self.gpu.inner.queue.write_buffer(&self.buf.wb, 0, &to_bytes(&self.times, pb));
    }

    /// Write wall `k`'s plane (reference point, normal, velocity) to the GPU.
    fn write_wall(&self, k: usize) {
        let (pb, _) = self.precision.sizes();
        let w = &self.walls[k];
        let mut v = w.point.to_array().to_vec();
        v.extend(w.normal.to_array());
        v.extend(w.velocity.to_array());
        let at = (WB_LOAD + self.wall_slots + 9 * k) * pb;
        self.gpu.inner.queue.write_buffer(&self.buf.wb, at as u64, &to_bytes(&v, pb));
    }

    /// Give wall `k` a new constant velocity from now on, as `CpuSim::set_wall_velocity`
    /// (the wall stays where it is: its reference point is re-based).
    pub fn set_wall_velocity(&mut self, k: usize, velocity: V3) {
        let time = self.time;
        let w = &mut self.walls[k];
        w.point += (w.velocity - velocity) * time;
        w.velocity = velocity;
        self.write_wall(k);
    }

    /// Take every wall away at once, as `CpuSim::remove_walls`: what their contacts hold
    /// is booked as wall losses, and their part leaves the forces of the last step.
    pub fn remove_walls(&mut self) -> Result<(), KernelError> {
        if self.walls.is_empty() {
            return Ok(());
        }
        let mut enc = self.gpu.inner.device.create_command_encoder(&Default::default());
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("walls"), timestamp_writes: None });
            pass.set_bind_group(0, &self.buf.bind, &[]);
            Self::dispatch(&mut pass, &self.pipes.by_name["walls_remove"], self.n);
        }
        self.gpu.inner.queue.submit([enc.finish()]);
        // After the pass (a write lands before the next submission's work).
        self.gpu.inner.queue.write_buffer(&self.buf.params, 28, &0u32.to_le_bytes());
        self.walls.clear();
        self.loads = None;
        self.model.walls = false;
        if let Some(e) = self.gpu.take_error() {
            return Err(gpu_error(e));
        }
        Ok(())
    }

    /// Move monomers by `by[i]` without touching velocities or contact state, as
    /// `CpuSim::displace` (the next step's skin check sees the moves).
    pub fn displace(&mut self, by: &[V3]) -> Result<(), KernelError> {
        assert_eq!(by.len(), self.n, "one displacement per monomer");
        let (pb, _) = self.precision.sizes();
        let st = self.state()?;
        let pos: Vec<f64> = st.pos.iter().zip(by).flat_map(|(p, d)| (*p + *d).to_array()).collect();
        self.buf.ps.write(&self.gpu.inner.queue, 0, &to_bytes(&pos, pb));
        Ok(())
    }

    /// Global viscous damping κ from now on (§7): a constant of the composed shader, so
    /// the pipelines of the new source replace the old ones (cached by source).
    pub fn set_viscous_damping(&mut self, kappa: Option<f64>) -> Result<(), KernelError> {
        if self.model.viscous_damping_kappa == kappa {
            return Ok(());
        }
        self.model.viscous_damping_kappa = kappa;
        let src = rewrite(&source(&self.derived, &self.model, self.dt, self.precision, self.wall_slots), &self.splits)?;
        self.pipes = self.gpu.pipelines(&src)?;
        self.buf.bind = bind_all(&self.gpu.inner.device, &self.pipes, &self.buf.bound);
        Ok(())
    }

    /// Particle state read back: positions, velocities, angular velocities, orientations,
    /// forces, torques.
    pub fn state(&self) -> Result<State, KernelError> {
        let (pb, _) = self.precision.sizes();
        let n = self.n;
        let v = from_bytes(&self.buf.ps.read(&self.gpu, 0, (22 * n * pb) as u64)?, pb);
        let sec = |k: usize| -> Vec<V3> {
            (0..n).map(|p| V3::new(v[k * 3 * n + 3 * p], v[k * 3 * n + 3 * p + 1], v[k * 3 * n + 3 * p + 2])).collect()
        };
        let quat = (0..n)
            .map(|p| {
                let b = 18 * n + 4 * p;
                Quat::from_array([v[b], v[b + 1], v[b + 2], v[b + 3]])
            })
            .collect();
        Ok(State { pos: sec(0), vel: sec(1), omega: sec(2), force: sec(3), torque: sec(4), quat })
    }

    /// Current contact pairs (i < j), sorted.
    pub fn contact_pairs(&self) -> Result<Vec<(usize, usize)>, KernelError> {
        let raw = self.buf.cj.read(&self.gpu, 0, (self.n * S * 4) as u64)?;
        let mut pairs: Vec<(usize, usize)> = raw
            .chunks_exact(4)
            .enumerate()
            .filter_map(|(id, c)| {
                let j = u32::from_le_bytes(c.try_into().unwrap());
                (j != EMPTY).then_some((id / S, j as usize))
            })
            .collect();
        pairs.sort_unstable();
        Ok(pairs)
    }

    /// The current state as a scene that resumes this run (as `CpuSim::final_state`).
    pub fn final_state(&self, template: &Scene) -> Result<Scene, KernelError> {
        let st = self.state()?;
        let (_, rb) = self.precision.sizes();
        let ns = self.n * S;
        let partners = self.buf.cj.read(&self.gpu, 0, (ns * 4) as u64)?;
        let cs = from_bytes(&self.buf.cs.read(&self.gpu, 0, (ns * 12 * rb) as u64)?, rb);
        let mut s = template.clone();
        s.particles = scene::Particles {
            positions_m: st.pos.iter().map(|v| v.to_array()).collect(),
            velocities_m_s: st.vel.iter().map(|v| v.to_array()).collect(),
            angular_velocities_rad_s: st.omega.iter().map(|v| v.to_array()).collect(),
            orientations: st.quat.iter().map(|q| q.to_array()).collect(),
            forces_n: st.force.iter().map(|v| v.to_array()).collect(),
            torques_n_m: st.torque.iter().map(|v| v.to_array()).collect(),
        };
        let mut list = Vec::new();
        let mut slots = Vec::new();
        for (id, c) in partners.chunks_exact(4).enumerate() {
            let j = u32::from_le_bytes(c.try_into().unwrap());
            if j == EMPTY {
                continue;
            }
            let b = id * 12;
            list.push(scene::ContactSpec {
                i: id / S,
                j: j as usize,
                n1: Some([cs[b], cs[b + 1], cs[b + 2]]),
                n2: Some([cs[b + 3], cs[b + 4], cs[b + 5]]),
                twist_rad: cs[b + 6],
                delta_prev_m: Some(cs[b + 7]),
                normal_prev: Some([cs[b + 8], cs[b + 9], cs[b + 10]]),
                y_prev: Some(cs[b + 11]),
            });
            slots.push([(id % S) as u8, 0]);
        }
        // Canonical order, each contact with its owner slot.
        let mut order: Vec<usize> = (0..list.len()).collect();
        order.sort_unstable_by_key(|&k| (list[k].i, list[k].j));
        let slots = order.iter().map(|&k| slots[k]).collect();
        let list = order.into_iter().map(|k| list[k].clone()).collect();
        s.initial_contacts = InitialContacts::List(list);
        s.contact_layout =
            Some(scene::ContactLayout { backend: scene::LayoutOf::Gpu, entries: Vec::new(), free: Vec::new(), slots });
        s.start_time_s = self.time;
        let walls = self.wall_state()?;
        crate::start::write_walls(&mut s, &self.walls, walls, &self.model);
        Ok(s)
    }

    /// The wall contacts and each monomer's wall force and torque, read back.
    fn wall_state(&self) -> Result<scene::WallState, KernelError> {
        let nw = self.walls.len();
        if nw == 0 {
            return Ok(scene::WallState::default());
        }
        let (_, rb) = self.precision.sizes();
        let stride = WC * self.wall_slots + 6;
        let v = from_bytes(&self.buf.wc.read(&self.gpu, 0, (self.n * stride * rb) as u64)?, rb);
        let v3 = |b: usize| V3::new(v[b], v[b + 1], v[b + 2]);
        let mut contacts = Vec::with_capacity(self.n * nw);
        let (mut force, mut torque) = (Vec::with_capacity(self.n), Vec::with_capacity(self.n));
        for p in 0..self.n {
            for k in 0..nw {
                contacts.push(unpack_wall(&v[p * stride + WC * k..]));
            }
            let b = p * stride + WC * self.wall_slots;
            force.push(v3(b));
            torque.push(v3(b + 3));
        }
        Ok(crate::start::wall_state(&contacts, nw, &force, &torque))
    }
}

/// Particle state read back from the GPU.
pub struct State {
    pub pos: Vec<V3>,
    pub vel: Vec<V3>,
    pub omega: Vec<V3>,
    pub quat: Vec<Quat>,
    pub force: Vec<V3>,
    pub torque: Vec<V3>,
}

impl Engine for GpuSim {
    fn info(&self) -> EngineInfo {
        EngineInfo {
            backend: wire::Backend::Gpu,
            precision: self.precision,
            adapter: Some(self.adapter().name.clone()),
            driver: Some(self.adapter().driver.clone()),
        }
    }
    fn len(&self) -> usize {
        GpuSim::len(self)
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
        GpuSim::advance(self, steps, 0).map(|_| ())
    }
    fn ledger_row(&mut self) -> Result<LedgerRow, KernelError> {
        GpuSim::ledger_row(self)
    }
    fn snapshot(&mut self) -> Result<Snapshot, KernelError> {
        let s = self.state()?;
        Ok(Snapshot { pos: s.pos, vel: s.vel, omega: s.omega, pairs: self.contact_pairs()? })
    }
    fn final_state(&mut self, template: &Scene) -> Result<Scene, KernelError> {
        GpuSim::final_state(self, template)
    }
    fn set_split(&mut self, split: usize) {
        GpuSim::set_split(self, split)
    }
    fn touched_step(&mut self) -> Result<Option<u64>, KernelError> {
        Ok(GpuSim::touched_step(self))
    }
    fn restore_counters(&mut self, step_count: u64, row: &LedgerRow) -> Result<(), KernelError> {
        GpuSim::restore_counters(self, step_count, row)
    }
    fn time(&self) -> f64 {
        self.time
    }
    fn wall_plane(&self, k: usize) -> (V3, V3) {
        GpuSim::wall_plane(self, k)
    }
    fn wall_load(&mut self, k: usize) -> Result<f64, KernelError> {
        GpuSim::wall_load(self, k)
    }
    fn set_wall_velocity(&mut self, k: usize, velocity: V3) -> Result<(), KernelError> {
        GpuSim::set_wall_velocity(self, k, velocity);
        Ok(())
    }
    fn remove_walls(&mut self) -> Result<(), KernelError> {
        GpuSim::remove_walls(self)
    }
    fn displace(&mut self, by: &[V3]) -> Result<(), KernelError> {
        GpuSim::displace(self, by)
    }
    fn set_viscous_damping(&mut self, kappa: Option<f64>) -> Result<(), KernelError> {
        GpuSim::set_viscous_damping(self, kappa)
    }
    /// The compensated totals (value and compensation per channel), then the losses
    /// booked since the last ledger row, per slot and per particle: read without folding
    /// them into the totals, so a checkpoint at any step leaves the sums' order alone.
    fn exact_sums(&mut self) -> Result<Option<Vec<f64>>, KernelError> {
        let (pb, _) = self.precision.sizes();
        let pending = self.pending_losses();
        let mut v = from_bytes(&self.gpu.read(&self.buf.led, 0, (L_PARTIALS * pb) as u64)?, pb);
        v.extend(from_bytes(&self.buf.acc.read(&self.gpu, 0, (pending * pb) as u64)?, pb));
        Ok(Some(v))
    }
    fn restore_exact_sums(&mut self, sums: &[f64]) -> Result<(), KernelError> {
        // Per particle 2 accumulators, or 4 where the writer had walls (wall losses and
        // work): a state whose walls were removed resumes without them, and their
        // unbooked rest joins the wall channels' totals.
        let (n, ns) = (self.n, self.n * S);
        let per = match sums.len().checked_sub(L_PARTIALS + 5 * ns) {
            Some(rest) if rest == 2 * n || rest == 4 * n => rest / n.max(1),
            _ => {
                return Err(KernelError::invalid(
                    "checkpoint.exact_sums",
                    format!(
                        "needs {} or {} values for {n} monomers, has {}",
                        L_PARTIALS + 5 * ns + 2 * n,
                        L_PARTIALS + 5 * ns + 4 * n,
                        sums.len()
                    ),
                ))
            }
        };
        let mine = particle_accumulators(self.wall_slots);
        let mut totals = sums[..L_PARTIALS].to_vec();
        let mut acc = sums[L_PARTIALS..L_PARTIALS + 5 * ns].to_vec();
        let own = &sums[L_PARTIALS + 5 * ns..];
        for p in 0..n {
            let from = &own[p * per..(p + 1) * per];
            for q in 0..mine {
                acc.push(from.get(q).copied().unwrap_or(0.0));
            }
            if per > mine {
                // step.wgsl: the wall channels' totals at 2·6 and 2·7 of `led`.
                totals[12] += from[2];
                totals[14] += from[3];
            }
        }
        let (pb, _) = self.precision.sizes();
        let q = &self.gpu.inner.queue;
        q.write_buffer(&self.buf.led, 0, &to_bytes(&totals, pb));
        self.buf.acc.write(q, 0, &to_bytes(&acc, pb));
        Ok(())
    }
}

/// The contacts in the GPU's slots (`S` per monomer: partner, then 12 numbers of state):
/// a resumed run's own layout puts each back in its slot; otherwise each goes to its
/// owner's first free slot, in canonical order.
fn contact_slots(start: &Start, ns: usize) -> (Vec<u32>, Vec<f64>) {
    let n = start.len();
    let mut partners = vec![EMPTY; ns];
    let mut cstate = vec![0.0; ns * 12];
    let owner_slots: Option<Vec<usize>> = start
        .layout
        .as_ref()
        .filter(|l| l.backend == scene::LayoutOf::Gpu)
        .map(|l| l.slots.iter().map(|s| s[0] as usize).collect());
    let mut list: Vec<(usize, &crate::laws::Contact)> = start.contacts.iter().enumerate().collect();
    list.sort_unstable_by_key(|(_, c)| (c.i, c.j));
    let mut used = vec![0usize; n];
    for (k, c) in list {
        let i = c.i as usize;
        let id = match &owner_slots {
            Some(slots) => i * S + slots[k],
            None => {
                used[i] += 1;
                i * S + used[i] - 1
            }
        };
        partners[id] = c.j;
        let b = id * 12;
        cstate[b..b + 3].copy_from_slice(&c.n1.to_array());
        cstate[b + 3..b + 6].copy_from_slice(&c.n2.to_array());
        cstate[b + 6] = c.twist;
        cstate[b + 7] = c.delta_prev;
        cstate[b + 8..b + 11].copy_from_slice(&c.normal_prev.to_array());
        cstate[b + 11] = c.y_prev;
    }
    (partners, cstate)
}
