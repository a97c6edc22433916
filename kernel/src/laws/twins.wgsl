// Test entry point: evaluates the contact-law twins of contact.wgsl on inputs the host
// chose at random, for `kernel/tests/gpu.rs` to compare with the Rust functions.
// Input (12 per case): δ/δ0, y guess, n (3), d (3), m (3), twist.
// Output (12 per case): y, F/F_c, U/(F_c δ_c), α(n, d), damping coefficient(y),
// potentials (normal, roll, slide, twist) of y, n_c = n̂, n1 = d̂, n2 = m̂, twist; 3 unused.
@group(0) @binding(0) var<storage, read_write> tin: array<R>;
@group(0) @binding(1) var<storage, read_write> tout: array<R>;

@compute @workgroup_size(64)
fn twins(@builtin(global_invocation_id) g: vec3<u32>) {
    let k = g.x;
    if k >= arrayLength(&tin) / 12u {
        return;
    }
    let b = k * 12u;
    let y = jkr_sqrt_radius_ratio_near(tin[b], tin[b + 1u]);
    let n = vec3<R>(tin[b + 2u], tin[b + 3u], tin[b + 4u]);
    let d = vec3<R>(tin[b + 5u], tin[b + 6u], tin[b + 7u]);
    let m = vec3<R>(tin[b + 8u], tin[b + 9u], tin[b + 10u]);
    let pot = pair_potentials(y, normalize_r(n), normalize_r(d), normalize_r(m), tin[b + 11u]);
    let o = k * 12u;
    tout[o] = y;
    tout[o + 1u] = jkr_force_ratio(y);
    tout[o + 2u] = jkr_potential_ratio(y);
    tout[o + 3u] = alpha(n, d);
    tout[o + 4u] = damping_coefficient(y);
    tout[o + 5u] = pot.normal;
    tout[o + 6u] = pot.roll;
    tout[o + 7u] = pot.slide;
    tout[o + 8u] = pot.twist;
}

// The twin of `laws::pair_contact_flat` (kernel/src/laws/mod.rs): one contact evaluation, 32 inputs and 32
// outputs per case in that function's layout (inputs 0–28, then δ = 2r − |x_i − x_j|
// at 29; 27 outputs used).
@compute @workgroup_size(64)
fn twin_pair(@builtin(global_invocation_id) g: vec3<u32>) {
    let k = g.x;
    if k >= arrayLength(&tin) / 32u {
        return;
    }
    let b = k * 32u;
    let dvec = vec3<R>(tin[b], tin[b + 1u], tin[b + 2u]);
    let d = sqrt(dot(dvec, dvec));
    // δ = 2r − d from the host, in f64: the step shader takes it from the position
    // type too (2r − d in f32 would cancel to 0.1 % of δ0).
    let delta = tin[b + 29u];
    let qi = vec4<R>(tin[b + 3u], tin[b + 4u], tin[b + 5u], tin[b + 6u]);
    let qj = vec4<R>(tin[b + 7u], tin[b + 8u], tin[b + 9u], tin[b + 10u]);
    let dw = vec3<R>(tin[b + 11u], tin[b + 12u], tin[b + 13u]);
    let dt = vec3<R>(tin[b + 14u], tin[b + 15u], tin[b + 16u]);
    let c = Contact(vec3<R>(tin[b + 17u], tin[b + 18u], tin[b + 19u]), vec3<R>(tin[b + 20u], tin[b + 21u], tin[b + 22u]),
                    tin[b + 23u], tin[b + 24u], vec3<R>(tin[b + 25u], tin[b + 26u], tin[b + 27u]), tin[b + 28u]);
    let r = pair_contact(dvec, d, delta, qi, qj, dw, dt, c);
    let o = k * 32u;
    for (var q = 0u; q < 32u; q++) {
        tout[o + q] = 0.0;
    }
    if r.alive {
        tout[o] = 1.0;
        tout[o + 1u] = r.out.force_i.x;
        tout[o + 2u] = r.out.force_i.y;
        tout[o + 3u] = r.out.force_i.z;
        tout[o + 4u] = r.out.torque_i.x;
        tout[o + 5u] = r.out.torque_i.y;
        tout[o + 6u] = r.out.torque_i.z;
        tout[o + 7u] = r.out.torque_j.x;
        tout[o + 8u] = r.out.torque_j.y;
        tout[o + 9u] = r.out.torque_j.z;
        tout[o + 10u] = r.c.n1.x;
        tout[o + 11u] = r.c.n1.y;
        tout[o + 12u] = r.c.n1.z;
        tout[o + 13u] = r.c.n2.x;
        tout[o + 14u] = r.c.n2.y;
        tout[o + 15u] = r.c.n2.z;
        tout[o + 16u] = r.c.twist;
        tout[o + 17u] = r.c.delta_prev;
        tout[o + 18u] = r.c.normal_prev.x;
        tout[o + 19u] = r.c.normal_prev.y;
        tout[o + 20u] = r.c.normal_prev.z;
        tout[o + 21u] = r.c.y_prev;
    }
    tout[o + 22u] = r.books.contact;
    tout[o + 23u] = r.books.rolling;
    tout[o + 24u] = r.books.sliding;
    tout[o + 25u] = r.books.twisting;
    tout[o + 26u] = r.books.damping;
}

// The twin of laws/mod.rs `wall_contact_flat`: one wall-contact evaluation, 25 inputs
// and 25 outputs per case in that function's layout (inputs 0–23, then
// δ = r − (x − point)·normal at 24; 20 outputs used).
@compute @workgroup_size(64)
fn twin_wall(@builtin(global_invocation_id) g: vec3<u32>) {
    let k = g.x;
    if k >= arrayLength(&tin) / 25u {
        return;
    }
    let b = k * 25u;
    let rel = vec3<R>(tin[b], tin[b + 1u], tin[b + 2u]);
    let q = vec4<R>(tin[b + 3u], tin[b + 4u], tin[b + 5u], tin[b + 6u]);
    let omega = vec3<R>(tin[b + 7u], tin[b + 8u], tin[b + 9u]);
    let torque_old = vec3<R>(tin[b + 10u], tin[b + 11u], tin[b + 12u]);
    let normal = vec3<R>(tin[b + 13u], tin[b + 14u], tin[b + 15u]);
    let c = WallContact(vec3<R>(tin[b + 16u], tin[b + 17u], tin[b + 18u]),
                        vec3<R>(tin[b + 19u], tin[b + 20u], tin[b + 21u]), tin[b + 22u], tin[b + 23u]);
    let r = wall_contact(rel, tin[b + 24u], q, omega, torque_old, normal, c);
    let o = k * 25u;
    for (var m = 0u; m < 25u; m++) {
        tout[o + m] = 0.0;
    }
    if r.alive {
        tout[o] = 1.0;
        tout[o + 1u] = r.force.x;
        tout[o + 2u] = r.force.y;
        tout[o + 3u] = r.force.z;
        tout[o + 4u] = r.torque.x;
        tout[o + 5u] = r.torque.y;
        tout[o + 6u] = r.torque.z;
        tout[o + 7u] = r.c.n1.x;
        tout[o + 8u] = r.c.n1.y;
        tout[o + 9u] = r.c.n1.z;
        tout[o + 10u] = r.c.anchor.x;
        tout[o + 11u] = r.c.anchor.y;
        tout[o + 12u] = r.c.anchor.z;
        tout[o + 13u] = r.c.twist;
        tout[o + 14u] = r.c.delta_prev;
    }
    tout[o + 15u] = r.books.wall;
    tout[o + 16u] = r.books.normal;
    tout[o + 17u] = r.books.roll;
    tout[o + 18u] = r.books.slide;
    tout[o + 19u] = r.books.twist;
}
