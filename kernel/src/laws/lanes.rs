//! The monomer–monomer contact law of the step pass on `LANES` contacts at once: the
//! SIMD twin of [`super::pair_contact`] (docs/physics.md §3–5, step 3 of §8).
//!
//! Floating-point policy (ARCHITECTURE.md, "Vectorised contact pass"): every lane does
//! the scalar law's operations on the same operands in the same order — IEEE `+ − × ÷`
//! and `sqrt`, correctly rounded on every x86-64 path, never fused into FMA (Rust does
//! not contract) and no reassociation (nothing here is a reduction across lanes). Where
//! the scalar law branches, a lane computes both sides and selects the one the scalar
//! law takes, bit for bit; the Newton solve runs until every lane has stopped, a lane
//! that stopped keeping its value. The losses are added to the books lane by lane in
//! contact order, as the scalar pass adds them. So a contact gets the same bits on the
//! scalar path, the generic (SSE2) build of this code, AVX2 and AVX-512
//! (`kernel/tests/simd.rs` checks it on random contacts and on whole runs).
//!
//! A contact that breaks is handed back to the scalar law (its potentials need the
//! cold-start solve; breaks are rare), so its lane here is computed and discarded.

use super::Contact;
use crate::jkr::{DELTA_RATIO_BREAK, NEWTON_MAX_STEPS, Y_BREAK};
use crate::material::ContactConstants;
use crate::math::{Quat, V3};
use crate::model::{Damping, Law, Model};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Contacts per batch: one AVX-512 register of f64, two of AVX2, four of SSE2.
pub(crate) const LANES: usize = 8;

/// `LANES` f64 values.
#[derive(Clone, Copy)]
pub(crate) struct F(pub(crate) [f64; LANES]);
/// A lane mask: all ones where true.
#[derive(Clone, Copy)]
pub(crate) struct M([u64; LANES]);

macro_rules! lanewise {
    (|$l:ident| $body:expr) => {
        F(std::array::from_fn(|$l: usize| $body))
    };
}

impl F {
    #[inline(always)]
    pub(crate) fn splat(v: f64) -> F {
        F([v; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> F {
        lanewise!(|l| self.0[l].sqrt())
    }
    #[inline(always)]
    fn abs(self) -> F {
        lanewise!(|l| self.0[l].abs())
    }
    #[inline(always)]
    fn lt(self, o: F) -> M {
        M(std::array::from_fn(|l| if self.0[l] < o.0[l] { u64::MAX } else { 0 }))
    }
    #[inline(always)]
    fn gt(self, o: F) -> M {
        o.lt(self)
    }
    #[inline(always)]
    fn ge(self, o: F) -> M {
        M(std::array::from_fn(|l| if self.0[l] >= o.0[l] { u64::MAX } else { 0 }))
    }
    #[inline(always)]
    fn eq(self, o: F) -> M {
        M(std::array::from_fn(|l| if self.0[l] == o.0[l] { u64::MAX } else { 0 }))
    }
}

impl M {
    #[inline(always)]
    fn and(self, o: M) -> M {
        M(std::array::from_fn(|l| self.0[l] & o.0[l]))
    }
    #[inline(always)]
    fn not(self) -> M {
        M(std::array::from_fn(|l| !self.0[l]))
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().fold(0, |a, &b| a | b) != 0
    }
    /// Bit l set where lane l is.
    #[inline(always)]
    fn bits(self) -> u32 {
        (0..LANES).fold(0, |a, l| a | (((self.0[l] >> 63) as u32) << l))
    }
    /// `a` where the mask is set, `b` elsewhere (bit for bit).
    #[inline(always)]
    fn select(self, a: F, b: F) -> F {
        lanewise!(|l| f64::from_bits((a.0[l].to_bits() & self.0[l]) | (b.0[l].to_bits() & !self.0[l])))
    }
    #[inline(always)]
    fn select_v(self, a: V, b: V) -> V {
        V { x: self.select(a.x, b.x), y: self.select(a.y, b.y), z: self.select(a.z, b.z) }
    }
}

macro_rules! binop {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F {
            type Output = F;
            #[inline(always)]
            fn $f(self, o: F) -> F {
                lanewise!(|l| self.0[l] $op o.0[l])
            }
        }
    };
}
binop!(Add, add, +);
binop!(Sub, sub, -);
binop!(Mul, mul, *);
binop!(Div, div, /);

impl Neg for F {
    type Output = F;
    #[inline(always)]
    fn neg(self) -> F {
        lanewise!(|l| -self.0[l])
    }
}

/// `LANES` vectors, as [`V3`] does them.
#[derive(Clone, Copy)]
pub(crate) struct V {
    pub(crate) x: F,
    pub(crate) y: F,
    pub(crate) z: F,
}

impl V {
    #[inline(always)]
    fn zero() -> V {
        V { x: F::splat(0.0), y: F::splat(0.0), z: F::splat(0.0) }
    }
    #[inline(always)]
    pub(crate) fn gather(f: impl Fn(usize) -> V3) -> V {
        let v: [V3; LANES] = std::array::from_fn(f);
        V { x: lanewise!(|l| v[l].x), y: lanewise!(|l| v[l].y), z: lanewise!(|l| v[l].z) }
    }
    #[inline(always)]
    pub(crate) fn lane(&self, l: usize) -> V3 {
        V3::new(self.x.0[l], self.y.0[l], self.z.0[l])
    }
    #[inline(always)]
    fn dot(self, o: V) -> F {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn cross(self, o: V) -> V {
        V { x: self.y * o.z - self.z * o.y, y: self.z * o.x - self.x * o.z, z: self.x * o.y - self.y * o.x }
    }
    #[inline(always)]
    fn norm2(self) -> F {
        self.dot(self)
    }
    #[inline(always)]
    fn norm(self) -> F {
        self.norm2().sqrt()
    }
    #[inline(always)]
    fn normalized(self) -> V {
        self / self.norm()
    }
}

impl Add for V {
    type Output = V;
    #[inline(always)]
    fn add(self, o: V) -> V {
        V { x: self.x + o.x, y: self.y + o.y, z: self.z + o.z }
    }
}
impl Sub for V {
    type Output = V;
    #[inline(always)]
    fn sub(self, o: V) -> V {
        V { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }
}
impl Mul<F> for V {
    type Output = V;
    #[inline(always)]
    fn mul(self, s: F) -> V {
        V { x: self.x * s, y: self.y * s, z: self.z * s }
    }
}
impl Div<F> for V {
    type Output = V;
    #[inline(always)]
    fn div(self, s: F) -> V {
        V { x: self.x / s, y: self.y / s, z: self.z / s }
    }
}

/// `LANES` quaternions, rotating as [`Quat`] does.
#[derive(Clone, Copy)]
pub(crate) struct Q {
    w: F,
    u: V,
}

impl Q {
    #[inline(always)]
    pub(crate) fn gather(f: impl Fn(usize) -> Quat) -> Q {
        let q: [Quat; LANES] = std::array::from_fn(f);
        Q {
            w: lanewise!(|l| q[l].w),
            u: V { x: lanewise!(|l| q[l].x), y: lanewise!(|l| q[l].y), z: lanewise!(|l| q[l].z) },
        }
    }
    #[inline(always)]
    fn rotate(self, v: V) -> V {
        let t = self.u.cross(v) * F::splat(2.0);
        v + t * self.w + self.u.cross(t)
    }
    #[inline(always)]
    fn rotate_inverse(self, v: V) -> V {
        Q { w: self.w, u: V { x: -self.u.x, y: -self.u.y, z: -self.u.z } }.rotate(v)
    }
}

/// The state of `LANES` contacts ([`Contact`] without the monomer ids).
#[derive(Clone, Copy)]
pub(crate) struct ContactLanes {
    pub(crate) n1: V,
    pub(crate) n2: V,
    pub(crate) twist: F,
    pub(crate) delta_prev: F,
    pub(crate) normal_prev: V,
    pub(crate) y_prev: F,
}

impl ContactLanes {
    #[inline(always)]
    pub(crate) fn gather(c: &[&Contact; LANES]) -> ContactLanes {
        ContactLanes {
            n1: V::gather(|l| c[l].n1),
            n2: V::gather(|l| c[l].n2),
            twist: lanewise!(|l| c[l].twist),
            delta_prev: lanewise!(|l| c[l].delta_prev),
            normal_prev: V::gather(|l| c[l].normal_prev),
            y_prev: lanewise!(|l| c[l].y_prev),
        }
    }
    /// Write lane `l` back into its contact.
    #[inline(always)]
    pub(crate) fn scatter(&self, l: usize, c: &mut Contact) {
        c.n1 = self.n1.lane(l);
        c.n2 = self.n2.lane(l);
        c.twist = self.twist.0[l];
        c.delta_prev = self.delta_prev.0[l];
        c.normal_prev = self.normal_prev.lane(l);
        c.y_prev = self.y_prev.0[l];
    }
}

/// What `LANES` contacts put out: forces, torques, whether each broke, and each lane's
/// losses (added to the books by the caller, lane by lane, where `*_on` is set).
pub(crate) struct PairLanes {
    /// Bit l set: lane l broke.
    pub(crate) broke: u32,
    pub(crate) force_i: V,
    pub(crate) torque_i: V,
    pub(crate) torque_j: V,
    pub(crate) damping: F,
    pub(crate) sliding: F,
    /// Bit l set: lane l slid (its `sliding` loss is booked); likewise below.
    pub(crate) slid: u32,
    pub(crate) rolling: F,
    pub(crate) rolled: u32,
    pub(crate) twisting: F,
    pub(crate) twisted: u32,
}

/// h(t) and h'(t) of [`crate::jkr`], lane by lane.
#[inline(always)]
fn jkr_h(t: F) -> (F, F) {
    let a = F::splat(Y_BREAK);
    let p = F::splat(18.0) * a * a + F::splat(12.0) * a * t + F::splat(3.0) * t * t;
    let sp = p.sqrt();
    (t * sp, (F::splat(2.0) * p + t * (F::splat(12.0) * a + F::splat(6.0) * t)) / (F::splat(2.0) * sp))
}

/// [`crate::jkr::jkr_sqrt_radius_ratio_near`], lane by lane: the same iterates, a lane
/// leaving the Newton loop where the scalar solve leaves it.
#[inline(always)]
fn jkr_sqrt_radius_ratio_near(delta_over_delta0: F, y_guess: F) -> F {
    let zero = F::splat(0.0);
    let s = delta_over_delta0 - F::splat(DELTA_RATIO_BREAK);
    let s = s.gt(zero).select(s, zero);
    let rs = s.sqrt();
    let a = F::splat(Y_BREAK);
    let tw = y_guess - a;
    let guessed = tw.ge(zero);
    let (h, dh) = jkr_h(tw);
    let step = (h - rs) / dh;
    let next = tw - step;
    let next = next.gt(zero).select(next, zero);
    let converged = guessed.and(step.abs().lt(F::splat(1e-9)));
    let from_above = guessed.and(step.gt(zero));
    let above = guessed.select(from_above.select(tw, next), F::splat(f64::INFINITY));
    let t_small = rs * F::splat(1.0 / (18f64.sqrt() * Y_BREAK));
    let t_large = (rs * F::splat(1.0 / 3f64.sqrt())).sqrt();
    let mut t = t_small.lt(t_large).select(t_small, t_large);
    let take = above.lt(t);
    t = take.select(above, t);
    // Lanes that start from the guess's known step have one iteration fewer.
    let skip = take.and(from_above);
    t = skip.select(next, t);
    let mut active = converged.not();
    for iteration in 0..NEWTON_MAX_STEPS {
        if iteration == NEWTON_MAX_STEPS - 1 {
            active = active.and(skip.not());
        }
        if !active.any() {
            break;
        }
        let (h, dh) = jkr_h(t);
        let step = (h - rs) / dh;
        let next = t - step;
        t = active.select(next.gt(zero).select(next, zero), t);
        active = active.and(step.lt(F::splat(1e-9)).not());
    }
    converged.select(a + next, a + t)
}

/// [`crate::laws::alpha`], lane by lane.
#[inline(always)]
fn alpha(n: V, d: V) -> F {
    let d2 = d.norm2();
    let nd = n.dot(d);
    d2.eq(F::splat(0.0)).select(F::splat(1.0), F::splat(1.0) / (F::splat(1.0) - nd * nd / d2))
}

/// [`super::pair_contact`] with `Pass::Step` on `LANES` contacts. `c` is updated in
/// every lane; lanes that broke (`broke`) must be discarded and given to the scalar law.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn pair_contact_step(
    k: &ContactConstants,
    model: &Model,
    dt: f64,
    inertia: f64,
    xi: V,
    xj: V,
    qi: Q,
    qj: Q,
    delta_omega: V,
    delta_torque_old: V,
    c: &mut ContactLanes,
) -> PairLanes {
    let zero = F::splat(0.0);
    let dvec = xi - xj;
    let d = dvec.norm();
    let inv_d = F::splat(1.0) / d;
    let n_c = dvec * inv_d;
    let delta = F::splat(2.0 * k.radius) - d;
    let tangential = model.tangential();
    let (mut n1, mut n2) = if tangential { (qi.rotate(c.n1), qj.rotate(c.n2)) } else { (V::zero(), V::zero()) };
    let broke = delta.lt(F::splat(-k.delta_c));
    // Normal: JKR (§3) plus damping (§4).
    let y = jkr_sqrt_radius_ratio_near(delta * F::splat(1.0 / k.delta0), c.y_prev);
    c.y_prev = y;
    let y3 = y * y * y;
    let mut f_normal = F::splat(4.0) * (y3 * y3 - y3) * F::splat(k.f_c);
    let ddelta = (delta - c.delta_prev) / F::splat(dt);
    let coeff = match model.normal_damping {
        Damping::None => zero,
        Damping::Viscoelastic => F::splat(k.viscoelastic_c) * y * y * F::splat(k.a0),
        Damping::Constant { c_kg_s } => F::splat(c_kg_s),
    };
    f_normal = f_normal + coeff * ddelta;
    let mut out = PairLanes {
        broke: broke.bits(),
        force_i: n_c * f_normal,
        torque_i: V::zero(),
        torque_j: V::zero(),
        damping: coeff * ddelta * ddelta * F::splat(dt),
        sliding: zero,
        slid: 0,
        rolling: zero,
        rolled: 0,
        twisting: zero,
        twisted: 0,
    };
    c.delta_prev = delta;
    if !tangential {
        return out;
    }
    let mut dn = n1 - n2;
    let mut dn_n = dn.dot(n_c);
    let mut dn_perp = dn - n_c * dn_n;
    let mut corrected = M([0; LANES]);
    if model.sliding == Law::Inelastic {
        let crit = F::splat(k.crit_slide);
        let zeta = dn_perp * F::splat(k.radius);
        let z2 = zeta.norm2();
        let over = z2.gt(crit * crit);
        if over.any() {
            let z = z2.sqrt();
            let shift = zeta * (F::splat(1.0) - crit / z);
            let (a1, a2) = (alpha(n1, shift), alpha(n2, shift));
            let two_r = F::splat(2.0 * k.radius);
            n1 = over.select_v((n1 - shift * (a1 / two_r)).normalized(), n1);
            n2 = over.select_v((n2 + shift * (a2 / two_r)).normalized(), n2);
            out.sliding = F::splat(k.k_slide) * crit * (z - crit);
            out.slid = over.bits();
            corrected = over;
        }
    }
    if model.rolling == Law::Inelastic {
        let crit = F::splat(k.crit_roll);
        let xi_r = (n1 + n2) * F::splat(k.reduced_radius);
        let r2 = xi_r.norm2();
        let over = r2.gt(crit * crit);
        if over.any() {
            let r = r2.sqrt();
            let shift = xi_r * (F::splat(1.0) - crit / r);
            let (a1, a2) = (alpha(n1, shift), alpha(n2, shift));
            let radius = F::splat(k.radius);
            n1 = over.select_v((n1 - shift * (a1 / radius)).normalized(), n1);
            n2 = over.select_v((n2 - shift * (a2 / radius)).normalized(), n2);
            out.rolling = F::splat(k.k_roll) * crit * (r - crit);
            out.rolled = over.bits();
            corrected = M(std::array::from_fn(|l| corrected.0[l] | over.0[l]));
        }
    }
    if corrected.any() {
        c.n1 = corrected.select_v(qi.rotate_inverse(n1), c.n1);
        c.n2 = corrected.select_v(qj.rotate_inverse(n2), c.n2);
        // Lanes not corrected recompute the same bits from the same pointers.
        dn = n1 - n2;
        dn_n = dn.dot(n_c);
        dn_perp = dn - n_c * dn_n;
    }
    if model.twisting.on() {
        // Trapezoid rule over the step, with ω(t+dt) predicted from the old torques.
        let w_new = delta_omega + delta_torque_old * F::splat(dt / inertia);
        c.twist = c.twist + F::splat(0.5 * dt) * (delta_omega.dot(c.normal_prev) + w_new.dot(n_c));
        if model.twisting == Law::Inelastic {
            let crit = F::splat(k.crit_twist);
            let over = c.twist.abs().gt(crit);
            if over.any() {
                out.twisting = F::splat(k.k_twist) * crit * (c.twist.abs() - crit);
                out.twisted = over.bits();
                c.twist = over.select(c.twist.gt(zero).select(crit, -crit), c.twist);
            }
        }
    }
    c.normal_prev = n_c;
    // Sliding force and torques, rolling and twisting torques (§5): `tangential_forces`.
    if model.sliding.on() {
        let ks_r2 = F::splat(k.k_slide * k.radius * k.radius);
        out.force_i = out.force_i + dn_perp * (ks_r2 * inv_d * dn_n);
        out.torque_i = out.torque_i - n1.cross(dn_perp) * ks_r2;
        out.torque_j = out.torque_j + n2.cross(dn_perp) * ks_r2;
    }
    if model.rolling.on() {
        let t = n1.cross(n2) * F::splat(k.k_roll * k.reduced_radius * k.reduced_radius);
        out.torque_i = out.torque_i - t;
        out.torque_j = out.torque_j + t;
    }
    if model.twisting.on() {
        let t = n_c * (F::splat(k.k_twist) * c.twist);
        out.torque_i = out.torque_i - t;
        out.torque_j = out.torque_j + t;
    }
    out
}
