//! The contact laws (docs/physics.md §3–6 and step 3 of §8): one monomer–monomer and
//! one monomer–wall contact evaluated from its state, its forces, torques and losses.
//! The CPU backend calls these in its contact pass; each has a WGSL twin of the same
//! name in `laws/contact.wgsl`, tested against it on random inputs (`kernel/tests/gpu.rs`).

pub(crate) mod lanes;

use crate::jkr::{jkr_force_ratio, jkr_potential_ratio, jkr_sqrt_radius_ratio, jkr_sqrt_radius_ratio_near};
use crate::ledger::{Dissipation, Potentials};
use crate::material::ContactConstants;
use crate::math::{Quat, V3};
use crate::model::{Damping, Law, Model};

/// `repr(C)`: the lanes load and store its words in runs (`lanes::ContactLanes::load`).
#[derive(Clone, Copy, Debug, Default)]
#[repr(C)]
pub(crate) struct Contact {
    /// The two monomers, i < j; i == EMPTY marks a free entry.
    pub(crate) i: u32,
    pub(crate) j: u32,
    /// Pointer on the owner i, in i's body frame.
    pub(crate) n1: V3,
    /// Pointer on the partner j, in j's body frame.
    pub(crate) n2: V3,
    pub(crate) twist: f64,
    pub(crate) delta_prev: f64,
    pub(crate) normal_prev: V3,
    /// √(a/a0) of the previous evaluation: the solver's warm start.
    pub(crate) y_prev: f64,
}

impl Contact {
    /// The contact of monomers i < j at their current positions: pointers along the
    /// line of centres, no twist. One that `formed` in a step touched at δ = 0 (§4);
    /// one present at t = 0 keeps its δ.
    pub(crate) fn touching(i: usize, j: usize, pos: &[V3], quat: &[Quat], radius: f64, formed: bool) -> Contact {
        let dvec = pos[i] - pos[j];
        let n_c = dvec.normalized();
        Contact {
            i: i as u32,
            j: j as u32,
            n1: quat[i].rotate_inverse(-n_c),
            n2: quat[j].rotate_inverse(n_c),
            twist: 0.0,
            delta_prev: if formed { 0.0 } else { 2.0 * radius - dvec.norm() },
            normal_prev: n_c,
            y_prev: 0.0,
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
#[repr(C)]
pub(crate) struct ContactOut {
    pub(crate) force_i: V3,
    pub(crate) torque_i: V3,
    pub(crate) torque_j: V3,
}

#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct WallContact {
    pub(crate) active: bool,
    /// Pointer on the particle, body frame.
    pub(crate) n1: V3,
    /// Sliding anchor on the wall, relative to the wall's reference point.
    pub(crate) anchor: V3,
    pub(crate) twist: f64,
    pub(crate) delta_prev: f64,
    /// Force of the previous step: the wall's work is booked with the trapezoid rule,
    /// the impulse velocity Verlet applies.
    pub(crate) force_prev: V3,
}

impl WallContact {
    /// The contact a monomer at `x` (orientation `q`) makes with the wall through
    /// `point` (its position now) with unit `normal`: the pointer against the normal,
    /// the anchor where it meets the wall (relative to `point`), no twist. One formed in
    /// a step touched at δ = 0 (§4: `delta_prev` 0); one present at t = 0 keeps its δ.
    pub(crate) fn touching(x: V3, q: Quat, point: V3, normal: V3, radius: f64, delta_prev: f64) -> WallContact {
        let n1 = -normal;
        WallContact {
            active: true,
            n1: q.rotate_inverse(n1),
            anchor: x + n1 * radius - point,
            twist: 0.0,
            delta_prev,
            force_prev: V3::ZERO,
        }
    }
}

/// Which kind of contact evaluation: the one at t = 0 only reads the state.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Pass {
    Initial,
    Step,
}

/// Outputs of one pair-contact evaluation that go into the ledger.
#[derive(Default)]
pub(crate) struct PairBooks {
    pub(crate) diss: Dissipation,
    pub(crate) pot: Potentials,
}

/// Potentials a contact holds at its current geometry, from its √(a/a0) = y (booked
/// when it breaks, and summed for the ledger).
#[inline(always)]
pub fn pair_potentials(k: &ContactConstants, model: &Model, y: f64, n_c: V3, n1: V3, n2: V3, twist: f64) -> Potentials {
    let mut p = Potentials { normal: jkr_potential_ratio(y) * k.f_c * k.delta_c, ..Default::default() };
    if model.sliding.on() {
        let dn = n1 - n2;
        let zeta = (dn - n_c * dn.dot(n_c)) * k.radius;
        p.slide = 0.5 * k.k_slide * zeta.norm2();
    }
    if model.rolling.on() {
        let xi = (n1 + n2) * k.reduced_radius;
        p.roll = 0.5 * k.k_roll * xi.norm2();
    }
    if model.twisting.on() {
        p.twist = 0.5 * k.k_twist * twist * twist;
    }
    p
}

/// The normal damping coefficient (§4): F_d = coeff · δ̇, with a = y² a0 for the
/// viscoelastic law.
#[inline(always)]
pub fn damping_coefficient(k: &ContactConstants, model: &Model, y: f64) -> f64 {
    match model.normal_damping {
        Damping::None => 0.0,
        Damping::Viscoelastic => k.viscoelastic_c * y * y * k.a0,
        Damping::Constant { c_kg_s } => c_kg_s,
    }
}

/// W07 appendix: α_k = 1 / (1 − (n_k·Δ)²/|Δ|²), the factor on a pointer's shift Δ when
/// an inelastic limit moves the pointers back onto the critical surface (docs/physics.md §5).
#[inline(always)]
pub fn alpha(n: V3, d: V3) -> f64 {
    let d2 = d.norm2();
    if d2 == 0.0 {
        // No shift (|ζ| rounded onto the limit): the factor multiplies zero.
        return 1.0;
    }
    let nd = n.dot(d);
    1.0 / (1.0 - nd * nd / d2)
}

/// One monomer–monomer contact, docs/physics.md §3–5 and step 3 of §8. `c` is updated in
/// place (pointers, twist, previous δ, previous n_c). Returns None if it broke.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn pair_contact(
    k: &ContactConstants,
    model: &Model,
    pass: Pass,
    dt: f64,
    inertia: f64,
    xi: V3,
    xj: V3,
    qi: Quat,
    qj: Quat,
    delta_omega: V3,
    delta_torque_old: V3,
    c: &mut Contact,
    books: &mut Dissipation,
) -> Option<ContactOut> {
    let dvec = xi - xj;
    let d = dvec.norm();
    let inv_d = 1.0 / d;
    let n_c = dvec * inv_d;
    let delta = 2.0 * k.radius - d;
    let tangential = model.tangential();
    let (mut n1, mut n2) = if tangential { (qi.rotate(c.n1), qj.rotate(c.n2)) } else { (V3::ZERO, V3::ZERO) };
    if delta < -k.delta_c {
        let y = jkr_sqrt_radius_ratio(delta / k.delta0);
        books.contact += pair_potentials(k, model, y, n_c, n1, n2, c.twist).total();
        return None;
    }
    let step = pass == Pass::Step;
    // Normal: JKR (§3) plus damping (§4).
    let y = jkr_sqrt_radius_ratio_near(delta * (1.0 / k.delta0), c.y_prev);
    c.y_prev = y;
    let mut f_normal = jkr_force_ratio(y) * k.f_c;
    let ddelta = (delta - c.delta_prev) / dt;
    let coeff = damping_coefficient(k, model, y);
    f_normal += coeff * ddelta;
    let out = ContactOut { force_i: n_c * f_normal, ..Default::default() };
    if !step {
        if !tangential {
            return Some(out);
        }
        let dn = n1 - n2;
        let dn_n = dn.dot(n_c);
        return Some(tangential_forces(k, model, n_c, inv_d, n1, n2, dn_n, dn - n_c * dn_n, c.twist, out));
    }
    books.damping += coeff * ddelta * ddelta * dt;
    c.delta_prev = delta;
    if !tangential {
        return Some(out);
    }
    let mut corrected = false;
    // dn = n1 − n2 and its part ⊥ n_c serve both the limit test and the forces.
    let mut dn = n1 - n2;
    let mut dn_n = dn.dot(n_c);
    let mut dn_perp = dn - n_c * dn_n;
    if model.sliding == Law::Inelastic {
        let zeta = dn_perp * k.radius;
        let z2 = zeta.norm2();
        if z2 > k.crit_slide * k.crit_slide {
            let z = z2.sqrt();
            let shift = zeta * (1.0 - k.crit_slide / z);
            let (a1, a2) = (alpha(n1, shift), alpha(n2, shift));
            n1 = (n1 - shift * (a1 / (2.0 * k.radius))).normalized();
            n2 = (n2 + shift * (a2 / (2.0 * k.radius))).normalized();
            books.sliding += k.k_slide * k.crit_slide * (z - k.crit_slide);
            corrected = true;
        }
    }
    if model.rolling == Law::Inelastic {
        let xi_r = (n1 + n2) * k.reduced_radius;
        let r2 = xi_r.norm2();
        if r2 > k.crit_roll * k.crit_roll {
            let r = r2.sqrt();
            let shift = xi_r * (1.0 - k.crit_roll / r);
            let (a1, a2) = (alpha(n1, shift), alpha(n2, shift));
            n1 = (n1 - shift * (a1 / k.radius)).normalized();
            n2 = (n2 - shift * (a2 / k.radius)).normalized();
            books.rolling += k.k_roll * k.crit_roll * (r - k.crit_roll);
            corrected = true;
        }
    }
    if corrected {
        c.n1 = qi.rotate_inverse(n1);
        c.n2 = qj.rotate_inverse(n2);
        dn = n1 - n2;
        dn_n = dn.dot(n_c);
        dn_perp = dn - n_c * dn_n;
    }
    if model.twisting.on() {
        // Trapezoid rule over the step, with ω(t+dt) predicted from the old torques.
        let w_new = delta_omega + delta_torque_old * (dt / inertia);
        c.twist += 0.5 * dt * (delta_omega.dot(c.normal_prev) + w_new.dot(n_c));
        if model.twisting == Law::Inelastic && c.twist.abs() > k.crit_twist {
            books.twisting += k.k_twist * k.crit_twist * (c.twist.abs() - k.crit_twist);
            // Symmetric clamp (the published code forgot the negative side).
            c.twist = if c.twist > 0.0 { k.crit_twist } else { -k.crit_twist };
        }
    }
    c.normal_prev = n_c;
    Some(tangential_forces(k, model, n_c, inv_d, n1, n2, dn_n, dn_perp, c.twist, out))
}

/// `pair_contact` (step pass) on one contact, laid out for the WGSL twin test
/// (`laws/twins.wgsl`, `twin_pair`): input (29 values) x_i − x_j (3), q_i (4, w x y z),
/// q_j (4), ω_i − ω_j (3), T_i − T_j (3), n1 (3), n2 (3), twist, previous δ, previous
/// n_c (3), previous y; output (27): alive (1 or 0), force on i (3), torque on i (3),
/// torque on j (3), the updated state n1, n2, twist, δ, n_c, y (12), losses contact,
/// rolling, sliding, twisting, damping (5).
#[doc(hidden)]
pub fn pair_contact_flat(k: &ContactConstants, model: &Model, dt: f64, inertia: f64, i: &[f64]) -> [f64; 27] {
    let v3 = |a: usize| V3::new(i[a], i[a + 1], i[a + 2]);
    let q4 = |a: usize| Quat::from_array([i[a], i[a + 1], i[a + 2], i[a + 3]]);
    let mut c = Contact {
        i: 0,
        j: 1,
        n1: v3(17),
        n2: v3(20),
        twist: i[23],
        delta_prev: i[24],
        normal_prev: v3(25),
        y_prev: i[28],
    };
    let mut books = Dissipation::default();
    let out = pair_contact(
        k,
        model,
        Pass::Step,
        dt,
        inertia,
        v3(0),
        V3::ZERO,
        q4(3),
        q4(7),
        v3(11),
        v3(14),
        &mut c,
        &mut books,
    );
    let mut o = [0.0; 27];
    if let Some(f) = out {
        o[0] = 1.0;
        o[1..4].copy_from_slice(&f.force_i.to_array());
        o[4..7].copy_from_slice(&f.torque_i.to_array());
        o[7..10].copy_from_slice(&f.torque_j.to_array());
        o[10..13].copy_from_slice(&c.n1.to_array());
        o[13..16].copy_from_slice(&c.n2.to_array());
        o[16] = c.twist;
        o[17] = c.delta_prev;
        o[18..21].copy_from_slice(&c.normal_prev.to_array());
        o[21] = c.y_prev;
    }
    o[22] = books.contact;
    o[23] = books.rolling;
    o[24] = books.sliding;
    o[25] = books.twisting;
    o[26] = books.damping;
    o
}

/// `wall_contact` (step pass) on one contact, laid out for the WGSL twin test
/// (`twins.wgsl`, `twin_wall`): input (25 values) x − the wall's point now (3), q (4,
/// w x y z), ω (3), the old torque (3), the wall's unit normal (3), n1 (3), the sliding
/// anchor (3), twist, previous δ, then δ = r − (x − point)·normal (the GPU takes it
/// from the position type); output (20): alive (1 or 0), force (3), torque (3), the
/// updated n1, anchor, twist, δ (8), the wall loss, the potentials normal, rolling,
/// sliding, twisting (5).
#[doc(hidden)]
pub fn wall_contact_flat(k: &ContactConstants, model: &Model, dt: f64, inertia: f64, i: &[f64]) -> [f64; 20] {
    let v3 = |a: usize| V3::new(i[a], i[a + 1], i[a + 2]);
    let mut c =
        WallContact { active: true, n1: v3(16), anchor: v3(19), twist: i[22], delta_prev: i[23], force_prev: V3::ZERO };
    let mut books = PairBooks::default();
    let q = Quat::from_array([i[3], i[4], i[5], i[6]]);
    let out =
        wall_contact(k, model, Pass::Step, dt, inertia, v3(0), q, v3(7), v3(10), V3::ZERO, v3(13), &mut c, &mut books);
    let mut o = [0.0; 20];
    if let Some((f, t)) = out {
        o[0] = 1.0;
        o[1..4].copy_from_slice(&f.to_array());
        o[4..7].copy_from_slice(&t.to_array());
        o[7..10].copy_from_slice(&c.n1.to_array());
        o[10..13].copy_from_slice(&c.anchor.to_array());
        o[13] = c.twist;
        o[14] = c.delta_prev;
    }
    o[15] = books.diss.wall;
    o[16] = books.pot.normal;
    o[17] = books.pot.roll;
    o[18] = books.pot.slide;
    o[19] = books.pot.twist;
    o
}

/// Potentials a monomer–wall contact holds (§6) for a monomer at `x` (orientation `q`)
/// and the wall through `point` (its position now): the JKR part of its last δ, the
/// rolling, sliding and twisting springs. What `wall_contact` books at the end of a
/// step, and what a ledger row or the walls' removal takes from the state.
pub(crate) fn wall_potentials(
    k: &ContactConstants,
    model: &Model,
    c: &WallContact,
    x: V3,
    q: Quat,
    point: V3,
    normal: V3,
) -> Potentials {
    let n1 = q.rotate(c.n1);
    let y = jkr_sqrt_radius_ratio(c.delta_prev / k.delta0);
    let mut p = Potentials { normal: jkr_potential_ratio(y) * k.f_c * k.delta_c, ..Default::default() };
    if model.rolling.on() {
        p.roll = 0.5 * k.k_roll * ((n1 + normal) * k.reduced_radius).norm2();
    }
    if model.sliding.on() {
        let z = x + n1 * k.radius - point - c.anchor;
        p.slide = 0.5 * k.k_slide * (z - normal * z.dot(normal)).norm2();
    }
    if model.twisting.on() {
        p.twist = 0.5 * k.k_twist * c.twist * c.twist;
    }
    p
}

/// Sliding force and torques, rolling and twisting torques (§5) of the current pointers.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn tangential_forces(
    k: &ContactConstants,
    model: &Model,
    n_c: V3,
    inv_d: f64,
    n1: V3,
    n2: V3,
    dn_n: f64,
    dn_perp: V3,
    twist: f64,
    mut out: ContactOut,
) -> ContactOut {
    if model.sliding.on() {
        let ks_r2 = k.k_slide * k.radius * k.radius;
        out.force_i += dn_perp * (ks_r2 * inv_d * dn_n);
        out.torque_i -= n1.cross(dn_perp) * ks_r2;
        out.torque_j += n2.cross(dn_perp) * ks_r2;
    }
    if model.rolling.on() {
        let t = n1.cross(n2) * (k.k_roll * k.reduced_radius * k.reduced_radius);
        out.torque_i -= t;
        out.torque_j += t;
    }
    if model.twisting.on() {
        let t = n_c * (k.k_twist * twist);
        out.torque_i -= t;
        out.torque_j += t;
    }
    out
}

/// One monomer–wall contact (§6): the wall takes the role of j with reduced radius r,
/// its pointer fixed to the wall normal, sliding measured from the formation point.
/// Returns (force, torque) on the particle, or None if it broke. Losses go to `wall`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn wall_contact(
    k: &ContactConstants,
    model: &Model,
    pass: Pass,
    dt: f64,
    inertia: f64,
    x: V3,
    q: Quat,
    omega: V3,
    torque_old: V3,
    wall_point: V3,
    normal: V3,
    c: &mut WallContact,
    books: &mut PairBooks,
) -> Option<(V3, V3)> {
    let r = k.radius;
    let s = (x - wall_point).dot(normal);
    let delta = r - s;
    let mut n1 = q.rotate(c.n1);
    let contact_point = |n1: V3| x + n1 * r - wall_point;
    let tangential_of = |v: V3| v - normal * v.dot(normal);
    if delta < -k.delta_c {
        let y = jkr_sqrt_radius_ratio(delta / k.delta0);
        let mut held = jkr_potential_ratio(y) * k.f_c * k.delta_c;
        if model.sliding.on() {
            held += 0.5 * k.k_slide * tangential_of(contact_point(n1) - c.anchor).norm2();
        }
        if model.rolling.on() {
            held += 0.5 * k.k_roll * ((n1 + normal) * k.reduced_radius).norm2();
        }
        if model.twisting.on() {
            held += 0.5 * k.k_twist * c.twist * c.twist;
        }
        books.diss.wall += held;
        return None;
    }
    let y = jkr_sqrt_radius_ratio(delta / k.delta0);
    let mut f_normal = jkr_force_ratio(y) * k.f_c;
    books.pot.normal += jkr_potential_ratio(y) * k.f_c * k.delta_c;
    let ddelta = (delta - c.delta_prev) / dt;
    let coeff = damping_coefficient(k, model, y);
    f_normal += coeff * ddelta;
    if pass == Pass::Step {
        books.diss.wall += coeff * ddelta * ddelta * dt;
        c.delta_prev = delta;
    }
    let mut force = normal * f_normal;
    let mut torque = V3::ZERO;
    // Sliding, then rolling, as for pairs (§8). The wall's pointer is fixed, so the
    // rolling correction moves n1 alone: that shifts the contact point by r Δn1, and
    // the anchor shifts with it, so that a rolling correction books no sliding.
    if model.sliding == Law::Inelastic && pass == Pass::Step {
        let zeta = tangential_of(contact_point(n1) - c.anchor);
        let z2 = zeta.norm2();
        if z2 > k.crit_slide * k.crit_slide {
            let z = z2.sqrt();
            c.anchor += zeta * (1.0 - k.crit_slide / z);
            books.diss.wall += k.k_slide * k.crit_slide * (z - k.crit_slide);
        }
    }
    if model.rolling == Law::Inelastic && pass == Pass::Step {
        let xi_r = (n1 + normal) * k.reduced_radius;
        let len2 = xi_r.norm2();
        if len2 > k.crit_roll * k.crit_roll {
            let len = len2.sqrt();
            let shift = xi_r * (1.0 - k.crit_roll / len);
            let moved = (n1 - shift * (alpha(n1, shift) / k.reduced_radius)).normalized();
            c.anchor += (moved - n1) * r;
            n1 = moved;
            c.n1 = q.rotate_inverse(n1);
            books.diss.wall += k.k_roll * k.crit_roll * (len - k.crit_roll);
        }
    }
    if model.rolling.on() {
        let xi_r = (n1 + normal) * k.reduced_radius;
        books.pot.roll += 0.5 * k.k_roll * xi_r.norm2();
        torque -= n1.cross(normal) * (k.k_roll * k.reduced_radius * k.reduced_radius);
    }
    if model.sliding.on() {
        let zeta = tangential_of(contact_point(n1) - c.anchor);
        books.pot.slide += 0.5 * k.k_slide * zeta.norm2();
        force -= zeta * k.k_slide;
        torque -= n1.cross(zeta) * (k.k_slide * r);
    }
    if model.twisting.on() {
        if pass == Pass::Step {
            let w_new = omega + torque_old * (dt / inertia);
            c.twist += 0.5 * dt * (omega.dot(normal) + w_new.dot(normal));
            if model.twisting == Law::Inelastic && c.twist.abs() > k.crit_twist {
                books.diss.wall += k.k_twist * k.crit_twist * (c.twist.abs() - k.crit_twist);
                c.twist = if c.twist > 0.0 { k.crit_twist } else { -k.crit_twist };
            }
        }
        books.pot.twist += 0.5 * k.k_twist * c.twist * c.twist;
        torque -= normal * (k.k_twist * c.twist);
    }
    Some((force, torque))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A shift of zero (|ζ| rounded onto the limit) leaves the pointers alone: α is 1,
    /// not 0/0 (a NaN that f32 on the GPU met in a collision at dt = 2.5e-11 s).
    #[test]
    fn alpha_of_a_zero_shift_is_one() {
        assert_eq!(alpha(V3::new(0.0, 0.0, 1.0), V3::ZERO), 1.0);
        assert!((alpha(V3::new(0.0, 0.0, 1.0), V3::new(1.0, 0.0, 0.0)) - 1.0).abs() < 1e-15);
    }
}
