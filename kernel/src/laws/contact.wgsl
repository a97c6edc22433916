// The contact laws of docs/physics.md §3–5 in WGSL: the twins of the Rust functions of
// `kernel/src/jkr.rs` and `kernel/src/cpu.rs`, with the same names, arguments and SI
// units. `R` is the type of the contact math (f64 in mode f64, f32 in mixed and f32);
// the constants (Y_BREAK, RADIUS, F_C, …) come from the header `gpu::source` writes.
// Only arithmetic and sqrt: lavapipe's f64 exp/log/pow/sin/cos are wrong.
// `kernel/tests/gpu.rs` compares each twin with its Rust function on random inputs.

// jkr.rs `jkr_h`: h(t) = t·√(18a² + 12at + 3t²) and dh/dt, with a = Y_BREAK.
fn jkr_h(t: R) -> vec2<R> {
    let a = R(Y_BREAK);
    let p = 18.0 * a * a + 12.0 * a * t + 3.0 * t * t;
    let sp = sqrt(p);
    return vec2<R>(t * sp, (2.0 * p + t * (12.0 * a + 6.0 * t)) / (2.0 * sp));
}

// jkr.rs `jkr_sqrt_radius_ratio_near`: y = √(a/a0) for δ/δ0, Newton from a warm start.
fn jkr_sqrt_radius_ratio_near(delta_over_delta0: R, y_guess: R) -> R {
    let s = max(delta_over_delta0 - R(DELTA_RATIO_BREAK), R(0.0));
    let rs = sqrt(s);
    let a = R(Y_BREAK);
    let tw = y_guess - a;
    var above = R(1e30);
    if tw >= 0.0 {
        let h = jkr_h(tw);
        let stp = (h.x - rs) / h.y;
        let next = max(tw - stp, R(0.0));
        if abs(stp) < R(1e-9) {
            return a + next;
        }
        above = select(next, tw, stp > 0.0);
    }
    let t_small = rs * R(JKR_T_SMALL);
    let t_large = sqrt(rs * R(JKR_T_LARGE));
    var t = min(t_small, t_large);
    if above < t {
        t = above;
    }
    for (var k = 0u; k < NEWTON_MAX_STEPS; k++) {
        let h = jkr_h(t);
        let stp = (h.x - rs) / h.y;
        t = max(t - stp, R(0.0));
        if stp < R(1e-9) {
            break;
        }
    }
    return a + t;
}

fn jkr_sqrt_radius_ratio(delta_over_delta0: R) -> R {
    return jkr_sqrt_radius_ratio_near(delta_over_delta0, R(0.0));
}

// jkr.rs `jkr_force_ratio`: F/F_c = 4(y⁶ − y³).
fn jkr_force_ratio(y: R) -> R {
    let y3 = y * y * y;
    return 4.0 * (y3 * y3 - y3);
}

// jkr.rs `jkr_potential_ratio`: U/(F_c δ_c).
fn jkr_potential_ratio(y: R) -> R {
    let x = y * y;
    let x2 = x * x;
    let x3 = x2 * x;
    return 4.0 * R(CBRT_6) * (0.8 * x3 * x2 - (4.0 / 3.0) * x3 * y + x2 / 3.0);
}

// The four potentials of a contact (cpu.rs `pair_potentials`): normal, roll, slide, twist.
struct Potentials {
    normal: R,
    roll: R,
    slide: R,
    twist: R,
}

fn pair_potentials(y: R, n_c: vec3<R>, n1: vec3<R>, n2: vec3<R>, twist: R) -> Potentials {
    var p = Potentials(jkr_potential_ratio(y) * R(F_C) * R(DELTA_C), 0.0, 0.0, 0.0);
    if SLIDING != 0u {
        let dn = n1 - n2;
        let zeta = (dn - n_c * dot(dn, n_c)) * R(RADIUS);
        p.slide = 0.5 * R(K_SLIDE) * dot(zeta, zeta);
    }
    if ROLLING != 0u {
        let xi = (n1 + n2) * R(REDUCED_RADIUS);
        p.roll = 0.5 * R(K_ROLL) * dot(xi, xi);
    }
    if TWISTING != 0u {
        p.twist = 0.5 * R(K_TWIST) * twist * twist;
    }
    return p;
}

// cpu.rs `damping_coefficient`: F_d = coeff · dδ/dt (§4), with the contact constants
// of a pair (here) or of a wall (`wall_damping_coefficient`).
fn damping_coefficient_of(y: R, viscoelastic_c: R, a0: R) -> R {
    if DAMPING == 1u {
        return viscoelastic_c * y * y * a0;
    }
    if DAMPING == 2u {
        return R(DAMPING_C);
    }
    return R(0.0);
}

fn damping_coefficient(y: R) -> R {
    return damping_coefficient_of(y, R(VISCOELASTIC_C), R(A0));
}

// cpu.rs `alpha` (W07 appendix): 1 / (1 − (n·Δ)²/|Δ|²).
fn alpha(n: vec3<R>, d: vec3<R>) -> R {
    let d2 = dot(d, d);
    if d2 == 0.0 {
        // No shift (|ζ| rounded onto the limit): the factor multiplies zero.
        return R(1.0);
    }
    let nd = dot(n, d);
    return 1.0 / (1.0 - nd * nd / d2);
}

// What one contact evaluation gives: force on i, torques on i and j.
struct ContactOut {
    force_i: vec3<R>,
    torque_i: vec3<R>,
    torque_j: vec3<R>,
}

// cpu.rs `tangential_forces`: sliding force and torques, rolling and twisting torques.
fn tangential_forces(n_c: vec3<R>, inv_d: R, n1: vec3<R>, n2: vec3<R>, dn_n: R, dn_perp: vec3<R>, twist: R,
                     o: ContactOut) -> ContactOut {
    var out = o;
    if SLIDING != 0u {
        let ks_r2 = R(K_SLIDE) * R(RADIUS) * R(RADIUS);
        out.force_i += dn_perp * (ks_r2 * inv_d * dn_n);
        out.torque_i -= cross(n1, dn_perp) * ks_r2;
        out.torque_j += cross(n2, dn_perp) * ks_r2;
    }
    if ROLLING != 0u {
        let t = cross(n1, n2) * (R(K_ROLL) * R(REDUCED_RADIUS) * R(REDUCED_RADIUS));
        out.torque_i -= t;
        out.torque_j += t;
    }
    if TWISTING != 0u {
        let t = n_c * (R(K_TWIST) * twist);
        out.torque_i -= t;
        out.torque_j += t;
    }
    return out;
}

// The state of one contact (cpu.rs `Contact`, less i and j): pointers in the body
// frames, twist angle, previous δ and n_c, and the solver's warm start.
struct Contact {
    n1: vec3<R>,
    n2: vec3<R>,
    twist: R,
    delta_prev: R,
    normal_prev: vec3<R>,
    y_prev: R,
}

// Losses booked by one evaluation (cpu.rs `Dissipation`, pair channels).
struct Books {
    contact: R,
    rolling: R,
    sliding: R,
    twisting: R,
    damping: R,
}

struct PairResult {
    alive: bool,
    out: ContactOut,
    c: Contact,
    books: Books,
}

// cpu.rs `pair_contact` (step pass): one monomer–monomer contact. `dvec` = x_i − x_j and
// `d` = |dvec| come from the position type (exact geometry), the rest is in R.
// The world-frame pointers are given (rotated by the caller: `n1w`, `n2w`), with the
// quaternions for the rotation back after an inelastic correction.
fn pair_contact(dvec: vec3<R>, d: R, delta: R, qi: vec4<R>, qj: vec4<R>, delta_omega: vec3<R>,
                delta_torque_old: vec3<R>, c_in: Contact) -> PairResult {
    var c = c_in;
    var books = Books(0.0, 0.0, 0.0, 0.0, 0.0);
    let inv_d = 1.0 / d;
    let n_c = dvec * inv_d;
    let tangential = SLIDING != 0u || ROLLING != 0u || TWISTING != 0u;
    var n1 = vec3<R>(0.0);
    var n2 = vec3<R>(0.0);
    if tangential {
        n1 = quat_rotate(qi, c.n1);
        n2 = quat_rotate(qj, c.n2);
    }
    let zero = ContactOut(vec3<R>(0.0), vec3<R>(0.0), vec3<R>(0.0));
    if delta < -R(DELTA_C) {
        let y = jkr_sqrt_radius_ratio(delta / R(DELTA0));
        let p = pair_potentials(y, n_c, n1, n2, c.twist);
        books.contact += p.normal + p.roll + p.slide + p.twist;
        return PairResult(false, zero, c, books);
    }
    let y = jkr_sqrt_radius_ratio_near(delta * (1.0 / R(DELTA0)), c.y_prev);
    c.y_prev = y;
    var f_normal = jkr_force_ratio(y) * R(F_C);
    let ddelta = (delta - c.delta_prev) / R(DT);
    let coeff = damping_coefficient(y);
    f_normal += coeff * ddelta;
    var out = ContactOut(n_c * f_normal, vec3<R>(0.0), vec3<R>(0.0));
    books.damping += coeff * ddelta * ddelta * R(DT);
    c.delta_prev = delta;
    if !tangential {
        return PairResult(true, out, c, books);
    }
    var corrected = false;
    var dn = n1 - n2;
    var dn_n = dot(dn, n_c);
    var dn_perp = dn - n_c * dn_n;
    if SLIDING == 2u {
        let zeta = dn_perp * R(RADIUS);
        let z2 = dot(zeta, zeta);
        if z2 > R(CRIT_SLIDE) * R(CRIT_SLIDE) {
            let z = sqrt(z2);
            let shift = zeta * (1.0 - R(CRIT_SLIDE) / z);
            let a1 = alpha(n1, shift);
            let a2 = alpha(n2, shift);
            n1 = normalize_r(n1 - shift * (a1 / (2.0 * R(RADIUS))));
            n2 = normalize_r(n2 + shift * (a2 / (2.0 * R(RADIUS))));
            books.sliding += R(K_SLIDE) * R(CRIT_SLIDE) * (z - R(CRIT_SLIDE));
            corrected = true;
        }
    }
    if ROLLING == 2u {
        let xi_r = (n1 + n2) * R(REDUCED_RADIUS);
        let r2 = dot(xi_r, xi_r);
        if r2 > R(CRIT_ROLL) * R(CRIT_ROLL) {
            let r = sqrt(r2);
            let shift = xi_r * (1.0 - R(CRIT_ROLL) / r);
            let a1 = alpha(n1, shift);
            let a2 = alpha(n2, shift);
            n1 = normalize_r(n1 - shift * (a1 / R(RADIUS)));
            n2 = normalize_r(n2 - shift * (a2 / R(RADIUS)));
            books.rolling += R(K_ROLL) * R(CRIT_ROLL) * (r - R(CRIT_ROLL));
            corrected = true;
        }
    }
    if corrected {
        c.n1 = quat_rotate_inverse(qi, n1);
        c.n2 = quat_rotate_inverse(qj, n2);
        dn = n1 - n2;
        dn_n = dot(dn, n_c);
        dn_perp = dn - n_c * dn_n;
    }
    if TWISTING != 0u {
        // Trapezoid rule over the step, with ω(t+dt) predicted from the old torques.
        let w_new = delta_omega + delta_torque_old * (R(DT) / R(INERTIA));
        c.twist += 0.5 * R(DT) * (dot(delta_omega, c.normal_prev) + dot(w_new, n_c));
        if TWISTING == 2u && abs(c.twist) > R(CRIT_TWIST) {
            books.twisting += R(K_TWIST) * R(CRIT_TWIST) * (abs(c.twist) - R(CRIT_TWIST));
            c.twist = select(-R(CRIT_TWIST), R(CRIT_TWIST), c.twist > 0.0);
        }
    }
    c.normal_prev = n_c;
    out = tangential_forces(n_c, inv_d, n1, n2, dn_n, dn_perp, c.twist, out);
    return PairResult(true, out, c, books);
}

// The state of one monomer–wall contact (cpu.rs `WallContact`, less its flag and the
// force of the previous step): the pointer in the body frame, the sliding anchor
// relative to the wall's reference point, the twist angle, the previous δ.
struct WallContact {
    n1: vec3<R>,
    anchor: vec3<R>,
    twist: R,
    delta_prev: R,
}

// What one wall contact books (cpu.rs `PairBooks` of the wall pass): its losses, all in
// the `wall` channel, and the potentials it holds.
struct WallBooks {
    wall: R,
    normal: R,
    roll: R,
    slide: R,
    twist: R,
}

struct WallResult {
    alive: bool,
    force: vec3<R>,
    torque: vec3<R>,
    c: WallContact,
    books: WallBooks,
}

// `damping_coefficient` with the wall's contact constants (reduced radius r).
fn wall_damping_coefficient(y: R) -> R {
    return damping_coefficient_of(y, R(W_VISCOELASTIC_C), R(W_A0));
}

// The part of v in the wall's plane.
fn wall_tangential(v: vec3<R>, normal: vec3<R>) -> vec3<R> {
    return v - normal * dot(v, normal);
}

// laws/mod.rs `wall_contact` (step pass, docs/physics.md §6): one monomer–wall contact,
// the wall in the role of j with reduced radius r and its pointer fixed to the wall's
// normal, sliding measured from the anchor. `rel` = x − the wall's point now and
// `delta` = r − rel·normal come from the position type; the rest is in R.
fn wall_contact(rel: vec3<R>, delta: R, q: vec4<R>, omega: vec3<R>, torque_old: vec3<R>, normal: vec3<R>,
                c_in: WallContact) -> WallResult {
    var c = c_in;
    var b = WallBooks(0.0, 0.0, 0.0, 0.0, 0.0);
    let r = R(RADIUS);
    var n1 = quat_rotate(q, c.n1);
    if delta < -R(W_DELTA_C) {
        let y = jkr_sqrt_radius_ratio(delta / R(W_DELTA0));
        var held = jkr_potential_ratio(y) * R(W_F_C) * R(W_DELTA_C);
        if SLIDING != 0u {
            let z = wall_tangential(rel + n1 * r - c.anchor, normal);
            held += 0.5 * R(W_K_SLIDE) * dot(z, z);
        }
        if ROLLING != 0u {
            let xi = (n1 + normal) * R(W_REDUCED_RADIUS);
            held += 0.5 * R(W_K_ROLL) * dot(xi, xi);
        }
        if TWISTING != 0u {
            held += 0.5 * R(W_K_TWIST) * c.twist * c.twist;
        }
        b.wall += held;
        return WallResult(false, vec3<R>(0.0), vec3<R>(0.0), c, b);
    }
    let y = jkr_sqrt_radius_ratio(delta / R(W_DELTA0));
    var f_normal = jkr_force_ratio(y) * R(W_F_C);
    b.normal += jkr_potential_ratio(y) * R(W_F_C) * R(W_DELTA_C);
    let ddelta = (delta - c.delta_prev) / R(DT);
    let coeff = wall_damping_coefficient(y);
    f_normal += coeff * ddelta;
    b.wall += coeff * ddelta * ddelta * R(DT);
    c.delta_prev = delta;
    var force = normal * f_normal;
    var torque = vec3<R>(0.0);
    // Sliding, then rolling, as for pairs; a rolling correction moves the contact point
    // by r Δn1 and the anchor with it, so it books no sliding.
    if SLIDING == 2u {
        let zeta = wall_tangential(rel + n1 * r - c.anchor, normal);
        let z2 = dot(zeta, zeta);
        if z2 > R(W_CRIT_SLIDE) * R(W_CRIT_SLIDE) {
            let z = sqrt(z2);
            c.anchor += zeta * (1.0 - R(W_CRIT_SLIDE) / z);
            b.wall += R(W_K_SLIDE) * R(W_CRIT_SLIDE) * (z - R(W_CRIT_SLIDE));
        }
    }
    if ROLLING == 2u {
        let xi_r = (n1 + normal) * R(W_REDUCED_RADIUS);
        let len2 = dot(xi_r, xi_r);
        if len2 > R(W_CRIT_ROLL) * R(W_CRIT_ROLL) {
            let len = sqrt(len2);
            let shift = xi_r * (1.0 - R(W_CRIT_ROLL) / len);
            let moved = normalize_r(n1 - shift * (alpha(n1, shift) / R(W_REDUCED_RADIUS)));
            c.anchor += (moved - n1) * r;
            n1 = moved;
            c.n1 = quat_rotate_inverse(q, n1);
            b.wall += R(W_K_ROLL) * R(W_CRIT_ROLL) * (len - R(W_CRIT_ROLL));
        }
    }
    if ROLLING != 0u {
        let xi_r = (n1 + normal) * R(W_REDUCED_RADIUS);
        b.roll += 0.5 * R(W_K_ROLL) * dot(xi_r, xi_r);
        torque -= cross(n1, normal) * (R(W_K_ROLL) * R(W_REDUCED_RADIUS) * R(W_REDUCED_RADIUS));
    }
    if SLIDING != 0u {
        let zeta = wall_tangential(rel + n1 * r - c.anchor, normal);
        b.slide += 0.5 * R(W_K_SLIDE) * dot(zeta, zeta);
        force -= zeta * R(W_K_SLIDE);
        torque -= cross(n1, zeta) * (R(W_K_SLIDE) * r);
    }
    if TWISTING != 0u {
        let w_new = omega + torque_old * (R(DT) / R(INERTIA));
        c.twist += 0.5 * R(DT) * (dot(omega, normal) + dot(w_new, normal));
        if TWISTING == 2u && abs(c.twist) > R(W_CRIT_TWIST) {
            b.wall += R(W_K_TWIST) * R(W_CRIT_TWIST) * (abs(c.twist) - R(W_CRIT_TWIST));
            c.twist = select(-R(W_CRIT_TWIST), R(W_CRIT_TWIST), c.twist > 0.0);
        }
        b.twist += 0.5 * R(W_K_TWIST) * c.twist * c.twist;
        torque -= normal * (R(W_K_TWIST) * c.twist);
    }
    return WallResult(true, force, torque, c, b);
}

fn normalize_r(v: vec3<R>) -> vec3<R> {
    return v / sqrt(dot(v, v));
}

// math.rs `Quat::rotate`: q v q* for q = (w, x, y, z) stored as vec4(w, x, y, z).
fn quat_rotate(q: vec4<R>, v: vec3<R>) -> vec3<R> {
    let u = q.yzw;
    let t = cross(u, v) * 2.0;
    return v + t * q.x + cross(u, t);
}

fn quat_rotate_inverse(q: vec4<R>, v: vec3<R>) -> vec3<R> {
    return quat_rotate(vec4<R>(q.x, -q.yzw), v);
}
