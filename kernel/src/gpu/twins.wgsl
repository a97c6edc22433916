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
