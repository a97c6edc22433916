//! Static compaction (paper §3.3, docs/physics.md §9): an RBD cake in a box of six walls,
//! compacted slowly to a target filling factor, relaxed, released, and a sphere cut
//! out of its middle.
//!
//! The stages, each run with the full collision model on the backend the caller names
//! (`Backend`: the CPU, or a GPU in a precision mode; the stages only use the `Engine`
//! interface, so they are the same on both):
//! 1. **Cake**: random ballistic deposition (`rbd::rbd_cake`) into a cube of side
//!    L0 = L1 (φ/0.16)^(1/3), where L1 = D + 4r is the box the sphere of diameter D
//!    needs with a margin of 2r to every wall.
//! 2. **Compaction**: all six walls move inwards at `WALL_SPEED_M_S`, with viscous
//!    damping `COMPACTION_KAPPA`, until the filling factor of the sphere of diameter D
//!    at the box centre, φ_core (the exact volume of the monomers inside it over its
//!    volume), reaches the target. The cake then holds compressed contacts (median
//!    δ ≈ 2.6 δ0 at φ 0.45): it is elastically charged.
//! 3. **Relaxation**: every monomer moved by a random vector of length at most
//!    0.001 r, then rest with viscous damping κ = 1e-4 (the paper's recipe), in a box
//!    whose walls give way at `UNLOAD_SPEED_M_S` while the cake presses on them and
//!    stand still otherwise, until no wall is pressed and the kinetic energy per
//!    monomer is below `REST_J` (at most `RELAX_MAX_STEPS`). The paper keeps the box
//!    fixed; with a fixed box a cake compacted to 0.55 here flew apart when released
//!    (φ_core 0.55 → 0.05), because the stored energy came out as kinetic energy at
//!    once. Giving way slowly returns it to the walls as work; the walls move ≈ 30 nm.
//! 4. **Release**: the walls are removed (their contacts' potentials booked as `wall`
//!    losses, as if they broke) and the cake rests again (at most `RELEASE_MAX_STEPS`),
//!    so that a cake that still expands does it here, where it is measured, not in a
//!    collision.
//! 5. **Cut**: every monomer whose centre lies within D/2 of the centre is kept, with
//!    its contacts; what is not connected to the largest piece is dropped. The centre is
//!    the box centre or one of the points near it (a grid of 9³ points r/4 apart, at
//!    most r off per axis, `CUT_CANDIDATES`): the one whose cut has the φ nearest the
//!    target. A small sphere's φ moves with the rim it holds: between the check that
//!    ended the compaction and the release, the cut about the box centre moved by up
//!    to 0.025 at 6 µm on the CPU (six seeds) and by 0.05 once on the GPU (14 of 63
//!    monomers cut off from the largest piece); the shifted spheres are other samples of
//!    the same material, and the nearest was within 0.001 of the target in those
//!    builds (within ±r/2 it was not always: 0.015 short in that GPU build). A cut
//!    that loses more than a quarter of its monomers is not used; if every one does (a
//!    small sphere of a loose cake), the build is refused, naming `diameter_um`.
//!
//! The target is a filling factor by the recipe's definition (`wire::PhiDefinition`:
//! outer, centres or gyration, as `Aggregate::structure` measures them), of the sphere
//! the cut would give at that check: the compaction stops when the sphere cut now
//! (centres within D/2, its largest piece) has that φ. The material's own density in
//! the sphere, φ_core (the exact volume of the monomers inside it over its volume), is
//! reported beside it and bounded by what relaxation can hold (`rbd::MAX_FILLING_FACTOR`).
//! By gyration or centres the cut's φ lies near φ_core; by the outer radius it is lower
//! by the rough surface, about (R/(R + r))³ (0.58 for D = 6 µm, 0.88 for 30 µm): see
//! docs/aggregates.md.

use super::{rbd, Aggregate, Provenance};
use crate::engine::Engine;
use crate::math::V3;
use crate::rng::Rng;
use crate::scene::{Effect, Wall};
use crate::Backend;
use crate::KernelError;
use std::f64::consts::PI;

/// The lowest target: an RBD cake is φ ≈ 0.15–0.17 before any compaction.
pub const MIN_FILLING_FACTOR: f64 = wire::limits::SC_CORE_FILLING_FACTOR.0;
/// Inward speed of each wall during compaction (m/s).
pub const WALL_SPEED_M_S: f64 = 0.05;
/// Viscous damping during compaction (quasi-static: the cake follows the walls
/// without waves; a monomer pulled by F_c drifts at ≈ 9 m/s against it).
pub const COMPACTION_KAPPA: f64 = 1e-3;
/// Viscous damping of relaxation and release (the paper's value).
pub const KAPPA: f64 = 1e-4;
/// Outward speed of a wall the relaxing cake presses on (m/s).
pub const UNLOAD_SPEED_M_S: f64 = 0.02;
/// Steps between the load checks of the relaxation.
pub const UNLOAD_CHUNK_STEPS: u64 = 20;
/// Largest random displacement of the relaxation, in monomer radii (the paper's value).
pub const DISTURBANCE_R: f64 = 1e-3;
/// A stage of rest ends when the kinetic energy per monomer is below this (J).
pub const REST_J: f64 = 1e-20;
/// Steps between checks of φ and of the kinetic energy.
pub const CHUNK_STEPS: u64 = 200;
/// The most steps of the relaxation.
pub const RELAX_MAX_STEPS: u64 = 100_000;
/// The most steps of the rest after release.
pub const RELEASE_MAX_STEPS: u64 = 30_000;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Compaction,
    Relaxation,
    Release,
}

/// What `generate` reports while it runs (every `CHUNK_STEPS` steps); the callback
/// returns false to stop it (`KernelError::Stopped`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Progress {
    pub stage: Stage,
    /// Steps of this stage so far.
    pub steps: u64,
    /// Steps and simulated time of all stages so far.
    pub total_steps: u64,
    pub simulated_time_s: f64,
    /// φ of the sphere cut now, by the recipe's definition (the target's).
    pub filling_factor: f64,
    pub definition: wire::PhiDefinition,
    /// The material's density in the sphere (φ_core).
    pub filling_factor_core: f64,
    pub target: f64,
    pub kinetic_energy_per_monomer_j: f64,
    pub monomers: usize,
}

/// Volume of a sphere of radius r at distance d from the centre of a sphere of radius
/// big ≥ r that lies inside the big one.
fn inside_volume(d: f64, r: f64, big: f64) -> f64 {
    if d >= big + r {
        0.0
    } else if d <= big - r {
        4.0 / 3.0 * PI * r * r * r
    } else {
        // The lens of two spheres (radii big and r, centres d apart).
        PI * (big + r - d).powi(2)
            * (d * d + 2.0 * d * r - 3.0 * r * r + 2.0 * d * big + 6.0 * r * big - 3.0 * big * big)
            / (12.0 * d)
    }
}

/// The filling factor of the material in the sphere (centre, radius big).
pub fn core_filling_factor(positions: &[V3], r: f64, centre: V3, big: f64) -> f64 {
    let v: f64 = positions.iter().map(|p| inside_volume((*p - centre).norm(), r, big)).sum();
    v / (4.0 / 3.0 * PI * big * big * big)
}

/// The targets a recipe of diameter `diameter_m` may ask for by `def`
/// (`wire::limits::sc_filling_factor_range`, the sweep's check too).
pub use wire::limits::sc_filling_factor_range as filling_factor_range;

/// The final cut's candidate centres: a grid of 9 × 9 × 9 points `CUT_SHIFT_R` r apart
/// about the box centre (at most r off it per axis: the box leaves 2r between the
/// sphere and every wall).
pub const CUT_CANDIDATES: usize = (2 * CUT_SHIFT_STEPS as usize + 1).pow(3);
const CUT_SHIFT_R: f64 = 0.25;
const CUT_SHIFT_STEPS: i32 = 4;

/// The offsets of the candidate centres, the box centre first, then in a fixed order.
fn cut_offsets(step: f64) -> impl Iterator<Item = V3> {
    let h = CUT_SHIFT_STEPS;
    let grid = (-h..=h).flat_map(move |i| (-h..=h).flat_map(move |j| (-h..=h).map(move |k| (i, j, k))));
    std::iter::once((0, 0, 0))
        .chain(grid.filter(|&c| c != (0, 0, 0)))
        .map(move |(i, j, k)| V3::new(i as f64, j as f64, k as f64) * step)
}

/// A candidate of the final cut: the largest piece of a sphere about the box centre
/// moved by `offset`, and how many monomers of the sphere it left out.
struct Cut {
    aggregate: Aggregate,
    offset: V3,
    disconnected: usize,
}

/// A cut that loses more than a quarter of its monomers to pieces not connected to the
/// largest is no longer the sphere asked for (`Compaction::run` refuses it).
fn falls_apart(count: usize, disconnected: usize) -> bool {
    4 * disconnected > count
}

/// Walls 0/1: x low/high, 2/3: y, 4/5: z (floor, lid); normals point inwards.
pub fn box_walls(side: f64, height: f64) -> Vec<Wall> {
    let mut walls = Vec::new();
    for axis in 0..3 {
        let top = if axis == 2 { height } else { side };
        let mut lo = Wall { point_m: [0.0; 3], normal: [0.0; 3], velocity_m_s: [0.0; 3] };
        lo.normal[axis] = 1.0;
        let mut hi = lo.clone();
        hi.point_m[axis] = top;
        hi.normal[axis] = -1.0;
        walls.push(lo);
        walls.push(hi);
    }
    walls
}

/// The box's centre and its narrowest gap, from the walls' current planes.
fn box_geometry(sim: &dyn Engine) -> (V3, f64) {
    let mut c = [0.0; 3];
    let mut gap = f64::INFINITY;
    for (axis, c) in c.iter_mut().enumerate() {
        let lo = sim.wall_plane(2 * axis).0.to_array()[axis];
        let hi = sim.wall_plane(2 * axis + 1).0.to_array()[axis];
        *c = 0.5 * (lo + hi);
        gap = gap.min(hi - lo);
    }
    (V3::from_array(c), gap)
}

fn set_walls_moving(sim: &mut dyn Engine, speed: f64) -> Result<(), KernelError> {
    for k in 0..6 {
        let (_, normal) = sim.wall_plane(k);
        sim.set_wall_velocity(k, normal * speed)?;
    }
    Ok(())
}

fn run_chunk(sim: &mut dyn Engine, steps: u64) -> Result<f64, KernelError> {
    sim.advance(steps)?;
    Ok(sim.kinetic_energy()? / sim.len() as f64)
}

/// Tell the caller where a stage stands; `Err(Stopped)` when it asks to stop.
fn report(
    progress: &mut dyn FnMut(&Progress) -> bool,
    sim: &dyn Engine,
    stage: Stage,
    steps: u64,
    (filling_factor, filling_factor_core): (f64, f64),
    (target, definition): (f64, wire::PhiDefinition),
    kinetic_energy_per_monomer_j: f64,
) -> Result<(), KernelError> {
    let go_on = progress(&Progress {
        stage,
        steps,
        total_steps: sim.step_count(),
        simulated_time_s: sim.time(),
        filling_factor,
        definition,
        filling_factor_core,
        target,
        kinetic_energy_per_monomer_j,
        monomers: sim.len(),
    });
    if go_on {
        Ok(())
    } else {
        Err(KernelError::Stopped)
    }
}

/// φ of `n` monomers of radius r in a cube of side `side`.
fn box_filling_factor(n: usize, r: f64, side: f64) -> f64 {
    n as f64 * 4.0 / 3.0 * PI * r.powi(3) / side.powi(3)
}

/// Where a build stands: its stage, the steps of each stage, and what the stages
/// measured so far (a checkpoint holds it beside the engine's state).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Books {
    pub stage: Stage,
    /// The release is over: only the cut is left.
    pub released: bool,
    pub steps_compaction: u64,
    pub steps_relaxation: u64,
    pub steps_release: u64,
    /// φ of the sphere cut at the last check, by the target's definition, and the box
    /// centre it is measured about (the centre at the end of compaction from then on).
    pub phi: f64,
    /// φ_core at the last check.
    pub phi_core: f64,
    pub centre: [f64; 3],
    /// Kinetic energy per monomer after the last chunk, and whether a wall was pressed
    /// before it (relaxation).
    pub kinetic_energy_per_monomer_j: f64,
    pub pressed: bool,
    pub compacted: f64,
    pub compacted_core: f64,
    pub gap_compacted: f64,
    pub relaxed: f64,
    pub relaxed_core: f64,
    pub gap_relaxed: f64,
    pub kinetic_energy_relaxed_j: f64,
    pub rbd_filling_factor: f64,
    pub rbd_filling_factor_core: f64,
    pub cake_monomers: usize,
    pub cake_side_m: f64,
}

/// What a build was asked for.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Target {
    pub monomer_radius_m: f64,
    pub equilibrium_distance_m: f64,
    pub diameter_m: f64,
    pub filling_factor: f64,
    /// Which φ `filling_factor` is (no default: a checkpoint of a build that targeted
    /// φ_core, before the definitions, does not resume as one).
    pub filling_factor_definition: wire::PhiDefinition,
    pub seed: u64,
    /// The monomers' material (absent in checkpoints written before materials
    /// travelled: silicate).
    #[serde(default = "crate::Material::silicate", skip_serializing_if = "crate::Material::is_silicate")]
    pub material: crate::Material,
}

impl Target {
    /// The sphere of diameter D about `centre` cut out of a snapshot: every monomer whose
    /// centre lies within it, with its contacts.
    fn cut(&self, snap: &crate::engine::Snapshot, centre: V3) -> Aggregate {
        let big = 0.5 * self.diameter_m;
        let contacts = snap.pairs.iter().map(|&(i, j)| (i as u32, j as u32)).collect();
        let mut agg = Aggregate {
            monomer_radius_m: self.monomer_radius_m,
            material: self.material.clone(),
            positions: snap.pos.clone(),
            contacts,
            provenance: Provenance {
                method: "sc".into(),
                seed: self.seed,
                diameter_um: self.diameter_m * 1e6,
                parameters: serde_json::Value::Null,
            },
        };
        let keep: Vec<bool> = agg.positions.iter().map(|p| (*p - centre).norm() <= big).collect();
        agg.keep(&keep);
        agg
    }

    /// What a check measures: φ of the sphere the cut would give now, by the target's
    /// definition (its largest piece, as the cut keeps; the whole sphere while that piece
    /// is not three quarters of it, as in a loose cake before compaction, where the
    /// largest piece may be a few monomers and its φ meaningless), and φ_core.
    fn measure(&self, sim: &mut dyn Engine, centre: V3) -> Result<(f64, f64), KernelError> {
        Ok(self.measure_snapshot(&sim.snapshot()?, centre))
    }

    fn measure_snapshot(&self, snap: &crate::engine::Snapshot, centre: V3) -> (f64, f64) {
        let core = core_filling_factor(&snap.pos, self.monomer_radius_m, centre, 0.5 * self.diameter_m);
        let whole = self.cut(snap, centre);
        let mut largest = whole.clone();
        let disconnected = largest.keep_largest_component();
        let agg = if falls_apart(whole.len(), disconnected) { &whole } else { &largest };
        (agg.filling_factor_by(self.filling_factor_definition), core)
    }

    /// The final cut (stage 5): of the spheres about `centre` shifted by up to ±r per
    /// axis (`CUT_CANDIDATES` points, `centre` first), the largest piece whose φ by the
    /// target's definition is nearest the target (the first of equals); `None` if every
    /// one falls apart. Why: the module's stage 5.
    fn best_cut(&self, snap: &crate::engine::Snapshot, centre: V3) -> Option<Cut> {
        let step = CUT_SHIFT_R * self.monomer_radius_m;
        let mut best: Option<(f64, Cut)> = None;
        for offset in cut_offsets(step) {
            let mut agg = self.cut(snap, centre + offset);
            let count = agg.len();
            let disconnected = agg.keep_largest_component();
            if falls_apart(count, disconnected) {
                continue;
            }
            let miss = (agg.filling_factor_by(self.filling_factor_definition) - self.filling_factor).abs();
            if best.as_ref().is_none_or(|(m, _)| miss < *m) {
                best = Some((miss, Cut { aggregate: agg, offset, disconnected }));
            }
        }
        best.map(|(_, cut)| cut)
    }

    /// Whether this is the build a recipe asks for (the worker resumes a claim's
    /// checkpoint only then).
    pub fn is_of(&self, recipe: &wire::Recipe) -> bool {
        recipe.method == wire::Method::Sc
            && recipe.filling_factor == Some(self.filling_factor)
            && recipe.filling_factor_definition == self.filling_factor_definition
            && recipe.seed == self.seed
            && recipe.diameter_um * 1e-6 == self.diameter_m
    }
}

/// A static compaction stopped between two checks, to resume (`Compaction::resume_on`)
/// where it stopped instead of from the cake: on the same backend and adapter the
/// resumed build gives the same bytes as one never stopped.
/// Its JSON has the fields the coordinator checks of any job's checkpoint (`version`,
/// `step`, `state`, `ledger`: `wire::CheckpointShape`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Checkpoint {
    pub version: u32,
    #[serde(flatten)]
    pub engine: crate::engine::EngineState,
    /// Ledger rows kept (none: a build reports its checks as progress, not as a ledger).
    #[serde(default)]
    pub ledger: Vec<crate::LedgerRow>,
    pub target: Target,
    pub books: Books,
}

/// The format version of `Checkpoint` (the job checkpoints' version).
pub const CHECKPOINT_VERSION: u32 = wire::CHECKPOINT_VERSION;

/// A static compaction in progress (`new_on`, or `resume_on` a checkpoint): `run` goes on
/// to the aggregate, or stops when the progress callback says so, after which
/// `checkpoint` captures it and `run` may go on.
pub struct Compaction {
    target: Target,
    books: Books,
    sim: Box<dyn Engine>,
    /// The scene `final_state` fills in.
    template: crate::Scene,
}

impl Compaction {
    /// The cake (stage 1) of an SC aggregate of diameter `diameter_m` at filling factor
    /// `target` by `def` (in `filling_factor_range`; the recipe checks the range) on
    /// `backend`, its walls set moving. The aggregate's provenance names the
    /// engine (backend, precision, adapter): on the CPU the same recipe gives the same
    /// bytes everywhere, on a GPU for one adapter and mode.
    pub fn new_on(
        backend: &Backend,
        material: &crate::Material,
        diameter_m: f64,
        target: f64,
        def: wire::PhiDefinition,
        seed: u64,
    ) -> Result<Compaction, KernelError> {
        let (r, d_eq) = (material.radius_m, material.equilibrium_distance_m());
        let l1 = diameter_m + 4.0 * r;
        // The cake's side is set by the density it is compacted to (φ_core).
        let core_target = target * MIN_FILLING_FACTOR / filling_factor_range(diameter_m, r, def).0;
        let l0 = l1 * libm::cbrt(core_target / 0.16).max(1.0);
        let cake = rbd::rbd_cake(r, d_eq, l0, l0, seed);
        let cake_agg = Aggregate {
            monomer_radius_m: r,
            material: material.clone(),
            contacts: super::contacts_of(&cake, r),
            positions: cake,
            provenance: Provenance { method: "rbd".into(), seed, diameter_um: 0.0, parameters: serde_json::json!({}) },
        };
        let n = cake_agg.len();
        let mut scene = cake_agg.scene(0.0);
        scene.effects.extend([Effect::Walls, Effect::ViscousDamping]);
        scene.viscous_damping_kappa = Some(COMPACTION_KAPPA);
        scene.walls = box_walls(l0, l0);
        let mut sim = backend.create(&scene)?;
        let (centre, _) = box_geometry(sim.as_ref());
        let target = Target {
            monomer_radius_m: r,
            equilibrium_distance_m: d_eq,
            diameter_m,
            filling_factor: target,
            filling_factor_definition: def,
            seed,
            material: material.clone(),
        };
        let (phi, rbd_core) = target.measure(sim.as_mut(), centre)?;
        set_walls_moving(sim.as_mut(), WALL_SPEED_M_S)?;
        let books = Books {
            stage: Stage::Compaction,
            released: false,
            steps_compaction: 0,
            steps_relaxation: 0,
            steps_release: 0,
            phi,
            phi_core: rbd_core,
            centre: centre.to_array(),
            kinetic_energy_per_monomer_j: 0.0,
            pressed: false,
            compacted: 0.0,
            compacted_core: 0.0,
            gap_compacted: 0.0,
            relaxed: 0.0,
            relaxed_core: 0.0,
            gap_relaxed: 0.0,
            kinetic_energy_relaxed_j: 0.0,
            rbd_filling_factor: box_filling_factor(n, r, l0),
            rbd_filling_factor_core: rbd_core,
            cake_monomers: n,
            cake_side_m: l0,
        };
        Ok(Compaction { target, books, sim, template: scene })
    }

    /// A stopped build, on `backend` (the same as the checkpoint's continues bit for bit;
    /// another continues from the same state).
    pub fn resume_on(backend: &Backend, cp: Checkpoint) -> Result<Compaction, KernelError> {
        if cp.version != CHECKPOINT_VERSION {
            return Err(KernelError::invalid(
                "checkpoint.version",
                format!("{} is not the supported version {CHECKPOINT_VERSION}", cp.version),
            ));
        }
        let sim = backend.resume(&cp.engine)?;
        Ok(Compaction { target: cp.target, books: cp.books, sim, template: cp.engine.state })
    }

    /// Where the build stands.
    pub fn books(&self) -> &Books {
        &self.books
    }

    /// Steps of all stages so far.
    pub fn step(&self) -> u64 {
        self.sim.step_count()
    }

    /// The build as it stands (between two checks: after `run` stopped, or before it).
    pub fn checkpoint(&mut self) -> Result<Checkpoint, KernelError> {
        Ok(Checkpoint {
            version: CHECKPOINT_VERSION,
            engine: crate::engine::EngineState::take(self.sim.as_mut(), &self.template)?,
            ledger: Vec::new(),
            target: self.target.clone(),
            books: self.books.clone(),
        })
    }

    /// Run the stages that are left (docs/physics.md §9) and cut the sphere; the
    /// callback sees every check (every `CHUNK_STEPS` steps) and stops the build by
    /// returning false (`KernelError::Stopped`; the build can then be checkpointed and
    /// run on). Each loop tests its end before a chunk, from what the last chunk left,
    /// so a build resumed at any check takes the steps one never stopped takes.
    pub fn run(&mut self, progress: &mut dyn FnMut(&Progress) -> bool) -> Result<Aggregate, KernelError> {
        let t = self.target.clone();
        let (r, big, target, def) =
            (t.monomer_radius_m, 0.5 * t.diameter_m, t.filling_factor, t.filling_factor_definition);
        let b = &mut self.books;
        let sim = self.sim.as_mut();
        // 2. compaction
        if b.stage == Stage::Compaction {
            while b.phi < target {
                let e = run_chunk(sim, CHUNK_STEPS)?;
                b.steps_compaction += CHUNK_STEPS;
                let (c, gap) = box_geometry(sim);
                b.centre = c.to_array();
                (b.phi, b.phi_core) = t.measure(sim, c)?;
                b.kinetic_energy_per_monomer_j = e;
                let refuse = |why: String| {
                    Err(KernelError::invalid(
                        "filling_factor",
                        format!("static compaction did not reach {target} by {def} φ: {why} at {def} φ {:.3} (φ_core {:.3}, box φ {:.3})", b.phi, b.phi_core, box_filling_factor(b.cake_monomers, r, gap)),
                    ))
                };
                if gap < t.diameter_m + 2.0 * r {
                    return refuse("the walls came within r of the sphere".into());
                }
                if b.phi < target && b.phi_core > rbd::MAX_FILLING_FACTOR {
                    return refuse(format!(
                        "the material is denser than relaxation holds ({})",
                        rbd::MAX_FILLING_FACTOR
                    ));
                }
                report(progress, sim, Stage::Compaction, b.steps_compaction, (b.phi, b.phi_core), (target, def), e)?;
            }
            (b.compacted, b.compacted_core) = (b.phi, b.phi_core);
            b.gap_compacted = box_geometry(sim).1;
            // 3. relaxation: disturb by at most 0.001 r; rest with viscous damping in a
            // box whose walls give way while the cake presses on them
            let mut rng = Rng::new(t.seed ^ 0x5c5c_5c5c);
            let by: Vec<V3> =
                (0..sim.len()).map(|_| rng.unit_vector() * (DISTURBANCE_R * r * libm::cbrt(rng.uniform()))).collect();
            sim.displace(&by)?;
            sim.set_viscous_damping(Some(KAPPA))?;
            b.stage = Stage::Relaxation;
        }
        let centre = V3::from_array(b.centre);
        if b.stage == Stage::Relaxation {
            loop {
                let e = b.kinetic_energy_per_monomer_j;
                if b.steps_relaxation > 0 && ((!b.pressed && e < REST_J) || b.steps_relaxation >= RELAX_MAX_STEPS) {
                    break;
                }
                let mut pressed = false;
                for k in 0..6 {
                    let load = sim.wall_load(k)?;
                    pressed |= load > 0.0;
                    let (_, normal) = sim.wall_plane(k);
                    sim.set_wall_velocity(k, if load > 0.0 { normal * -UNLOAD_SPEED_M_S } else { V3::ZERO })?;
                }
                let e = run_chunk(sim, UNLOAD_CHUNK_STEPS)?;
                b.steps_relaxation += UNLOAD_CHUNK_STEPS;
                b.pressed = pressed;
                b.kinetic_energy_per_monomer_j = e;
                if b.steps_relaxation.is_multiple_of(CHUNK_STEPS) {
                    let phis = t.measure(sim, centre)?;
                    report(progress, sim, Stage::Relaxation, b.steps_relaxation, phis, (target, def), e)?;
                }
            }
            b.kinetic_energy_relaxed_j = b.kinetic_energy_per_monomer_j;
            for k in 0..6 {
                sim.set_wall_velocity(k, V3::ZERO)?;
            }
            b.gap_relaxed = box_geometry(sim).1;
            (b.relaxed, b.relaxed_core) = t.measure(sim, centre)?;
            // 4. release: rest until the kinetic energy per monomer is below REST_J (at
            // most RELEASE_MAX_STEPS)
            sim.remove_walls()?;
            b.stage = Stage::Release;
        }
        while !b.released {
            let e = b.kinetic_energy_per_monomer_j;
            if b.steps_release > 0 && (e < REST_J || b.steps_release >= RELEASE_MAX_STEPS) {
                b.released = true;
                break;
            }
            let e = run_chunk(sim, CHUNK_STEPS)?;
            b.steps_release += CHUNK_STEPS;
            b.kinetic_energy_per_monomer_j = e;
            (b.phi, b.phi_core) = t.measure(sim, centre)?;
            report(progress, sim, Stage::Release, b.steps_release, (b.phi, b.phi_core), (target, def), e)?;
        }
        let info = sim.info();
        let last = sim.snapshot()?;
        let (centred_phi, released_core) = t.measure_snapshot(&last, centre);

        // 5. cut: of the spheres about the box centre and the points near it, the one
        // whose φ is nearest the target
        let Some(cut) = t.best_cut(&last, centre) else {
            // A loose cake cut small falls apart: its rim pieces hang together only
            // through the material outside the sphere. Losing a few is the rim's
            // roughness; losing more than a quarter is no longer the sphere asked for.
            let mut whole = t.cut(&last, centre);
            let count = whole.len();
            let disconnected = whole.keep_largest_component();
            return Err(KernelError::invalid(
                "diameter_um",
                format!(
                    "a {} µm sphere cut from this cake at {def} φ {target} falls apart ({disconnected} of {count} monomers are not connected to the largest piece); ask for a larger diameter or a higher filling factor",
                    t.diameter_m * 1e6
                ),
            ));
        };
        let (mut agg, offset, disconnected) = (cut.aggregate, cut.offset, cut.disconnected);
        let cut_core = core_filling_factor(&last.pos, r, centre + offset, big);
        agg.center();
        let released = agg.filling_factor_by(def);
        agg.provenance.parameters = serde_json::json!({
            "filling_factor_target": target,
            "filling_factor_definition": def,
            "filling_factor_compacted": b.compacted,
            "filling_factor_relaxed": b.relaxed,
            "filling_factor_released": released,
            "filling_factor_core_compacted": b.compacted_core,
            "filling_factor_core_relaxed": b.relaxed_core,
            "filling_factor_core_released": released_core,
            "filling_factor_core_cut": cut_core,
            "filling_factor_nominal": agg.len() as f64 * (r / big).powi(3),
            "rbd_filling_factor": b.rbd_filling_factor,
            "rbd_filling_factor_core": b.rbd_filling_factor_core,
            "cake_monomers": b.cake_monomers,
            "cake_side_m": b.cake_side_m,
            "wall_speed_m_s": WALL_SPEED_M_S,
            "unload_speed_m_s": UNLOAD_SPEED_M_S,
            "compaction_viscous_damping_kappa": COMPACTION_KAPPA,
            "viscous_damping_kappa": KAPPA,
            "box_side_compacted_m": b.gap_compacted,
            "box_side_relaxed_m": b.gap_relaxed,
            "disturbance_r": DISTURBANCE_R,
            "rest_j": REST_J,
            "steps_compaction": b.steps_compaction,
            "steps_relaxation": b.steps_relaxation,
            "steps_release": b.steps_release,
            "kinetic_energy_relaxed_j": b.kinetic_energy_relaxed_j,
            "kinetic_energy_released_j": b.kinetic_energy_per_monomer_j,
            "dt_s": sim.dt(),
            "removed_disconnected": disconnected,
            "cut_offset_m": offset.to_array(),
            "cut_candidates": CUT_CANDIDATES,
            "filling_factor_released_centred_cut": centred_phi,
            "engine": info,
        });
        Ok(agg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_volume_is_continuous_and_bounded() {
        let (r, big) = (1.0, 5.0);
        let full = 4.0 / 3.0 * PI;
        assert!((inside_volume(big - r, r, big) - full).abs() < 1e-12 * full);
        assert!(inside_volume(big + r, r, big).abs() < 1e-12);
        // The centre on the big sphere's surface: a little less than half inside.
        let half = inside_volume(big, r, big) / full;
        assert!(half > 0.4 && half < 0.5, "{half}");
        let mut last = full;
        for k in 1..100 {
            let v = inside_volume(big - r + 2.0 * r * k as f64 / 100.0, r, big);
            assert!(v <= last + 1e-12, "monotone");
            last = v;
        }
    }

    #[test]
    fn core_filling_factor_of_a_lattice_is_its_density() {
        // A simple cubic lattice of spacing a has φ = (4/3)π r³/a³.
        let (r, a) = (0.5, 1.1);
        let mut pos = Vec::new();
        for i in -20..=20 {
            for j in -20..=20 {
                for k in -20..=20 {
                    pos.push(V3::new(i as f64, j as f64, k as f64) * a);
                }
            }
        }
        let want = 4.0 / 3.0 * PI * r * r * r / (a * a * a);
        let got = core_filling_factor(&pos, r, V3::new(0.3, 0.1, 0.2), 12.0);
        assert!((got - want).abs() < 0.01 * want, "{got} vs {want}");
    }
}
