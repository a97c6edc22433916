//! The validated starting state both backends start from: a scene checked field by
//! field (errors name the field and the allowed range), its contacts of t = 0 with
//! their state, and the forces of t = 0 that velocity Verlet needs (docs/physics.md §8).
//! The CPU backend (`CpuSim::from_start`) and the GPU backend (`GpuSim::from_start`)
//! each lay this out in their own storage; neither reads the other's.

use crate::laws::{pair_contact, wall_contact, Contact, PairBooks, Pass, WallContact};
use crate::ledger::Dissipation;
use crate::material::{Derived, Material};
use crate::math::{Quat, V3};
use crate::model::{model_from_scene, Model};
use crate::neighbours::{candidate_pairs, cutoff};
use crate::scene::{self, ContactLayout, ContactRule, InitialContacts, LayoutOf, Scene};
use crate::{KernelError, CONTACT_SLOTS as S};

/// A plane wall (docs/physics.md §6): a reference point at t = 0, a unit normal into
/// the particles' side, a constant velocity.
#[derive(Clone, Copy, Debug)]
pub struct Wall {
    pub point: V3,
    pub normal: V3,
    pub velocity: V3,
}

/// The monomer–wall contacts of t = 0 (`Start::wall_contacts`).
pub(crate) struct WallStart {
    /// `walls.len()` per monomer, wall by wall.
    pub(crate) contacts: Vec<WallContact>,
    /// Each monomer's force and torque from the walls.
    pub(crate) force: Vec<V3>,
    pub(crate) torque: Vec<V3>,
    pub(crate) count: usize,
}

/// A scene, validated, with what t = 0 holds.
pub struct Start {
    pub material: Material,
    pub model: Model,
    pub derived: Derived,
    pub dt: f64,
    pub time: f64,
    pub pos: Vec<V3>,
    pub vel: Vec<V3>,
    pub omega: Vec<V3>,
    pub quat: Vec<Quat>,
    /// Forces and torques of t = 0: the scene's own when it gives them (a resumed run),
    /// else those of the monomer–monomer contacts (a backend with walls adds theirs).
    pub force: Vec<V3>,
    pub torque: Vec<V3>,
    /// Whether `force` and `torque` came from the scene.
    pub forces_given: bool,
    /// The contacts of t = 0, i < j, in the scene's order (the `auto` rule's: by i,
    /// then j), with the state the t = 0 evaluation left.
    pub(crate) contacts: Vec<Contact>,
    /// How many of `contacts` hold at t = 0.
    pub holding: usize,
    pub walls: Vec<Wall>,
    /// Where the CPU backend puts `contacts` (a resumed run's store), checked.
    pub layout: Option<ContactLayout>,
    /// The walls' contacts of a resumed run, checked (`wall_contacts` uses them).
    wall_state: Option<scene::WallState>,
}

/// A running state's wall contacts (`walls` per monomer) and the walls' force and torque
/// per monomer, as a scene carries them (`Scene::wall_state`).
pub(crate) fn wall_state(contacts: &[WallContact], walls: usize, force: &[V3], torque: &[V3]) -> scene::WallState {
    let mut out = scene::WallState::default();
    if walls == 0 {
        return out;
    }
    for (id, c) in contacts.iter().enumerate().filter(|(_, c)| c.active) {
        out.contacts.push(scene::WallContactSpec {
            monomer: id / walls,
            wall: id % walls,
            n1: c.n1.to_array(),
            anchor_m: c.anchor.to_array(),
            twist_rad: c.twist,
            delta_prev_m: c.delta_prev,
            force_prev_n: c.force_prev.to_array(),
        });
    }
    if !out.contacts.is_empty() {
        out.forces_n = force.iter().map(|v| v.to_array()).collect();
        out.torques_n_m = torque.iter().map(|v| v.to_array()).collect();
    }
    out
}

/// What a final state needs besides particles and contacts to resume a run with walls:
/// the walls as they are now (re-based reference points, current velocities; none left
/// after a removal, and then no `walls` effect), their contacts, and the viscous damping
/// in force now (compaction changes it).
pub(crate) fn write_walls(s: &mut Scene, walls: &[Wall], state: scene::WallState, model: &Model) {
    s.walls = walls
        .iter()
        .map(|w| scene::Wall {
            point_m: w.point.to_array(),
            normal: w.normal.to_array(),
            velocity_m_s: w.velocity.to_array(),
        })
        .collect();
    if walls.is_empty() {
        s.effects.retain(|e| *e != scene::Effect::Walls);
        s.wall_state = None;
    } else {
        s.wall_state = Some(state);
    }
    if let Some(k) = model.viscous_damping_kappa {
        s.viscous_damping_kappa = Some(k);
        if !s.effects.contains(&scene::Effect::ViscousDamping) {
            s.effects.push(scene::Effect::ViscousDamping);
        }
    }
}

/// A scene's wall state names existing monomers and walls once each, with finite values.
fn check_wall_state(w: &scene::WallState, n: usize, walls: usize) -> Result<(), KernelError> {
    let bad = |m: String| Err(KernelError::invalid("wall_state", m));
    let mut seen = std::collections::HashSet::new();
    for (k, c) in w.contacts.iter().enumerate() {
        if c.monomer >= n || c.wall >= walls {
            return bad(format!("contacts[{k}] names monomer {} of {n} and wall {} of {walls}", c.monomer, c.wall));
        }
        if !seen.insert((c.monomer, c.wall)) {
            return bad(format!("contacts[{k}]: monomer {} touches wall {} twice", c.monomer, c.wall));
        }
        let vectors = [c.n1, c.anchor_m, c.force_prev_n];
        if !vectors.iter().flatten().chain([&c.twist_rad, &c.delta_prev_m]).all(|x| x.is_finite()) {
            return bad(format!("contacts[{k}] needs finite numbers"));
        }
    }
    let sums = if w.contacts.is_empty() { 0 } else { n };
    if w.forces_n.len() != sums || w.torques_n_m.len() != sums {
        return bad(format!("needs forces_n and torques_n_m for the {sums} monomers"));
    }
    Ok(())
}

/// A layout names each listed contact once, its free entries are the empty ones, and
/// no two contacts of a monomer share a slot.
fn check_layout(l: &ContactLayout, contacts: &[Contact], n: usize) -> Result<(), KernelError> {
    let bad = |m: String| Err(KernelError::invalid("contact_layout", m));
    if l.slots.len() != contacts.len() {
        return bad(format!("has {} slot pairs for {} listed contacts", l.slots.len(), contacts.len()));
    }
    if l.backend == LayoutOf::Cpu {
        let mut seen = vec![false; contacts.len()];
        let mut empty = Vec::new();
        for (e, k) in l.entries.iter().enumerate() {
            match k {
                Some(k) if (*k as usize) < contacts.len() && !seen[*k as usize] => seen[*k as usize] = true,
                Some(k) => return bad(format!("entries[{e}] = {k}: not a listed contact, or named twice")),
                None => empty.push(e as u32),
            }
        }
        if seen.iter().any(|s| !s) {
            return bad("every listed contact needs a store entry".into());
        }
        let mut free = l.free.clone();
        free.sort_unstable();
        if free != empty {
            return bad("free must list exactly the empty entries, once each".into());
        }
    }
    // The CPU keeps a contact in a slot of both monomers, the GPU in one of its owner i.
    let sides = if l.backend == LayoutOf::Cpu { 2 } else { 1 };
    let mut used = vec![0u32; n];
    for (c, s) in contacts.iter().zip(&l.slots) {
        for (p, slot) in [(c.i as usize, s[0]), (c.j as usize, s[1])].into_iter().take(sides) {
            if slot as usize >= S || used[p] & (1 << slot) != 0 {
                return bad(format!("slot {slot} of monomer {p} is out of range or taken twice"));
            }
            used[p] |= 1 << slot;
        }
    }
    Ok(())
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

/// The run's settings: time step (and its physical limit), duration, ledger cadence
/// and the cost bounds.
fn check_run(scene: &Scene, derived: &Derived) -> Result<(), KernelError> {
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
    let limit = scene.max_steps.unwrap_or(scene::DEFAULT_MAX_STEPS);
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
    if rows > scene::MAX_LEDGER_ROWS as f64 {
        return Err(KernelError::invalid(
            "record_every_steps",
            format!(
                "{} records {rows:.3e} ledger rows over {steps:.3e} steps, more than {:.0e}; record less often",
                scene.record_every_steps,
                scene::MAX_LEDGER_ROWS as f64
            ),
        ));
    }
    Ok(())
}

fn orientations(p: &scene::Particles, n: usize) -> Result<Vec<Quat>, KernelError> {
    if p.orientations.is_empty() {
        return Ok(vec![Quat::IDENTITY; n]);
    }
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
        // Taken as written (a resumed run must rotate what the interrupted one would have,
        // also from an f32 state); the step renormalises every quaternion it turns.
        q.push(qq);
    }
    Ok(q)
}

fn walls(scene: &Scene) -> Result<Vec<Wall>, KernelError> {
    let mut walls = Vec::new();
    for (k, w) in scene.walls.iter().enumerate() {
        let nrm = V3::from_array(w.normal);
        let ok = [w.point_m, w.normal, w.velocity_m_s].iter().all(|a| a.iter().all(|x| x.is_finite()));
        if !ok || nrm.norm() == 0.0 {
            return Err(KernelError::invalid(&format!("walls[{k}]"), "needs finite numbers and a non-zero normal"));
        }
        walls.push(Wall {
            point: V3::from_array(w.point_m),
            normal: nrm.normalized(),
            velocity: V3::from_array(w.velocity_m_s),
        });
    }
    Ok(walls)
}

/// A contact the scene lists, from its spec (pointers, twist and the previous step's
/// δ and normal where it gives them, else those of the current positions).
fn listed_contact(
    cs: &scene::ContactSpec,
    i: usize,
    j: usize,
    pos: &[V3],
    quat: &[Quat],
    radius: f64,
) -> Result<Contact, KernelError> {
    // What the spec leaves out is a contact of t = 0 at the current positions.
    let fresh = Contact::touching(i, j, pos, quat, radius, false);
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
                // Unit to 1e-6 (a state a run wrote, f32 ones too) is kept bit for bit.
                Ok(if (v.norm() - 1.0).abs() <= 1e-6 { v } else { v.normalized() })
            }
        }
    };
    Ok(Contact {
        n1: unit(n1, fresh.n1)?,
        n2: unit(n2, fresh.n2)?,
        // φ integrates (ω_i − ω_j)·n_c: the same whichever way round.
        twist: cs.twist_rad,
        delta_prev: cs.delta_prev_m.unwrap_or(fresh.delta_prev),
        normal_prev: match cs.normal_prev {
            Some(a) if cs.i == i => V3::from_array(a),
            Some(a) => -V3::from_array(a),
            None => fresh.normal_prev,
        },
        y_prev: cs.y_prev.unwrap_or(0.0),
        ..fresh
    })
}

impl Start {
    /// Validate a scene and work out its state of t = 0.
    pub fn new(scene: &Scene) -> Result<Start, KernelError> {
        let material = scene.material.resolve()?;
        let model = model_from_scene(scene)?;
        let derived = Derived::new(&material, model.twist_modulus);
        check_run(scene, &derived)?;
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
        let quat = orientations(p, n)?;
        let walls = walls(scene)?;
        let pos = vecs(&p.positions_m);
        let radius = derived.radius;
        // Slots per monomer: a packing that needs more is an error here, as in a step.
        let mut slots = vec![0usize; n];
        let mut contacts: Vec<Contact> = Vec::new();
        let mut take = |i: usize, j: usize, c: Contact| -> Result<(), KernelError> {
            for p in [i, j] {
                if slots[p] == S {
                    return Err(KernelError::ContactOverflow { particle: p, slots: S, step: 0 });
                }
                slots[p] += 1;
            }
            contacts.push(c);
            Ok(())
        };
        match &scene.initial_contacts {
            InitialContacts::Rule(ContactRule::None) => {}
            InitialContacts::Rule(ContactRule::Auto) => {
                // Touching pairs (closer than 2r), found among the neighbour candidates.
                let (rows, cand) = candidate_pairs(&pos, cutoff(radius), 0)?;
                let two_r2 = (2.0 * radius).powi(2);
                for i in 0..n {
                    for &j in &cand[rows[i] as usize..rows[i + 1] as usize] {
                        let j = j as usize;
                        if (pos[i] - pos[j]).norm2() < two_r2 {
                            take(i, j, Contact::touching(i, j, &pos, &quat, radius, false))?;
                        }
                    }
                }
            }
            InitialContacts::List(list) => {
                let mut seen = std::collections::HashSet::with_capacity(list.len());
                for (k, cs) in list.iter().enumerate() {
                    let field = format!("initial_contacts[{k}]");
                    if cs.i >= n || cs.j >= n || cs.i == cs.j {
                        return Err(KernelError::invalid(
                            &field,
                            format!("i and j must be distinct indices below {n}"),
                        ));
                    }
                    let (i, j) = (cs.i.min(cs.j), cs.i.max(cs.j));
                    if !seen.insert((i, j)) {
                        return Err(KernelError::invalid(&field, format!("duplicate contact {i}-{j}")));
                    }
                    let d = (pos[i] - pos[j]).norm();
                    if 2.0 * radius - d < -derived.pair.delta_c {
                        return Err(KernelError::invalid(
                            &field,
                            format!("monomers {i} and {j} are {d:e} m apart, beyond the break distance 2r + δ_c"),
                        ));
                    }
                    take(i, j, listed_contact(cs, i, j, &pos, &quat, radius)?)?;
                }
            }
        }
        let layout = match (&scene.contact_layout, &scene.initial_contacts) {
            (None, _) => None,
            (Some(l), InitialContacts::List(_)) => {
                check_layout(l, &contacts, n)?;
                Some(l.clone())
            }
            (Some(_), _) => {
                return Err(KernelError::invalid("contact_layout", "goes with a list of initial_contacts"));
            }
        };
        if let Some(w) = &scene.wall_state {
            check_wall_state(w, n, walls.len())?;
        }
        let mut start = Start {
            material,
            model,
            derived,
            dt: scene.dt_s,
            time: scene.start_time_s,
            vel: vecs(&p.velocities_m_s),
            omega: vecs(&p.angular_velocities_rad_s),
            force: vec![V3::ZERO; n],
            torque: vec![V3::ZERO; n],
            forces_given: !p.forces_n.is_empty(),
            pos,
            quat,
            contacts,
            holding: 0,
            walls,
            layout,
            wall_state: scene.wall_state.clone(),
        };
        start.evaluate_contacts();
        if start.forces_given {
            start.force = vecs(&p.forces_n);
            start.torque = vecs(&p.torques_n_m);
        }
        Ok(start)
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// The t = 0 evaluation of every contact (what it books is not a dissipation: these
    /// contacts exist before the run): the forces and torques on each monomer, summed in
    /// the order of `contacts`, as a backend gathers over its slots. A state that brings
    /// its own forces (a resumed run) keeps its contacts' state exactly as written: the
    /// evaluation only counts the contacts that hold.
    fn evaluate_contacts(&mut self) {
        let k = self.derived.pair;
        let (dt, inertia) = (self.dt, self.derived.inertia);
        let mut books = Dissipation::default();
        let zero = V3::ZERO;
        let keep = self.forces_given;
        for c in &mut self.contacts {
            let (i, j) = (c.i as usize, c.j as usize);
            let mut scratch = *c;
            let c = if keep { &mut scratch } else { c };
            let out = pair_contact(
                &k,
                &self.model,
                Pass::Initial,
                dt,
                inertia,
                self.pos[i],
                self.pos[j],
                self.quat[i],
                self.quat[j],
                self.omega[i] - self.omega[j],
                zero,
                c,
                &mut books,
            );
            if let Some(o) = out {
                self.holding += 1;
                self.force[i] += o.force_i;
                self.torque[i] += o.torque_i;
                self.force[j] -= o.force_i;
                self.torque[j] += o.torque_j;
            }
        }
    }

    /// The monomer–wall contacts of t = 0 (docs/physics.md §6), shared by the backends
    /// (None without walls): a monomer that overlaps a wall touches it with the δ it has,
    /// as the pairs of t = 0 keep theirs; the law's t = 0 evaluation gives its force (the
    /// torques of t = 0, which only the twist's update reads, are not needed).
    pub(crate) fn wall_contacts(&self) -> Option<WallStart> {
        let (n, nw) = (self.len(), self.walls.len());
        if nw == 0 {
            return None;
        }
        let k = self.derived.wall;
        let mut out = WallStart {
            contacts: vec![WallContact::default(); n * nw],
            force: vec![V3::ZERO; n],
            torque: vec![V3::ZERO; n],
            count: 0,
        };
        // A resumed run's contacts as they were, with the walls' forces of its last step.
        if let Some(w) = &self.wall_state {
            for c in &w.contacts {
                out.contacts[c.monomer * nw + c.wall] = WallContact {
                    active: true,
                    n1: V3::from_array(c.n1),
                    anchor: V3::from_array(c.anchor_m),
                    twist: c.twist_rad,
                    delta_prev: c.delta_prev_m,
                    force_prev: V3::from_array(c.force_prev_n),
                };
            }
            if !w.contacts.is_empty() {
                out.force = w.forces_n.iter().map(|a| V3::from_array(*a)).collect();
                out.torque = w.torques_n_m.iter().map(|a| V3::from_array(*a)).collect();
            }
            out.count = w.contacts.len();
            return Some(out);
        }
        let mut books = PairBooks::default();
        for p in 0..n {
            for (w, wall) in self.walls.iter().enumerate() {
                let point = wall.point + wall.velocity * self.time;
                let delta = k.radius - (self.pos[p] - point).dot(wall.normal);
                if delta <= 0.0 {
                    continue;
                }
                let c = &mut out.contacts[p * nw + w];
                *c = WallContact::touching(self.pos[p], self.quat[p], point, wall.normal, k.radius, delta);
                let law = wall_contact(
                    &k,
                    &self.model,
                    Pass::Initial,
                    self.dt,
                    self.derived.inertia,
                    self.pos[p],
                    self.quat[p],
                    self.omega[p],
                    V3::ZERO,
                    point,
                    wall.normal,
                    c,
                    &mut books,
                );
                // δ > 0: a contact of t = 0 holds.
                let (f, t) = law.expect("an overlapping wall contact holds");
                c.force_prev = f;
                out.force[p] += f;
                out.torque[p] += t;
                out.count += 1;
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(positions: &[[f64; 3]]) -> Scene {
        Scene::from_json(&format!(r#"{{"particles": {{"positions_m": {positions:?}}}, "duration_s": 0}}"#)).unwrap()
    }

    /// A pair pressed together: one contact of t = 0, whose forces are equal and
    /// opposite, along the line of centres, and push the monomers apart.
    #[test]
    fn a_pressed_pair_starts_with_opposite_forces_along_its_line() {
        let s = Start::new(&scene(&[[0.0, 0.0, 0.0], [1.15e-6, 0.0, 0.0]])).unwrap();
        assert_eq!((s.contacts.len(), s.holding), (1, 1));
        let (f0, f1) = (s.force[0], s.force[1]);
        assert!(f0.x < 0.0 && f1.x > 0.0, "repulsive: {f0:?} {f1:?}");
        assert_eq!(f0.x, -f1.x);
        assert_eq!((f0.y, f0.z, f1.y, f1.z), (0.0, 0.0, 0.0, 0.0));
        assert!(!s.forces_given);
    }

    /// More touching neighbours than a monomer has slots is refused before either
    /// backend lays the state out (so the GPU refuses it as the CPU does).
    #[test]
    fn more_contacts_than_slots_is_an_error_of_the_start() {
        let mut pos = vec![[0.0, 0.0, 0.0]];
        let k = S + 1;
        for m in 0..k {
            // Points of a Fibonacci sphere at 1.19 µm: all touch the centre.
            let z = 1.0 - 2.0 * (m as f64 + 0.5) / k as f64;
            let r = (1.0 - z * z).sqrt();
            let a = m as f64 * 2.399_963_229_728_653;
            pos.push([1.19e-6 * r * a.cos(), 1.19e-6 * r * a.sin(), 1.19e-6 * z]);
        }
        match Start::new(&scene(&pos)) {
            Err(KernelError::ContactOverflow { particle: 0, slots, step: 0 }) => assert_eq!(slots, S),
            Err(e) => panic!("wrong error: {e}"),
            Ok(_) => panic!("{k} neighbours fit in {S} slots?"),
        }
    }
}
