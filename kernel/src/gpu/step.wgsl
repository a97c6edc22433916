// The reference step of docs/physics.md §8 as compute passes (ARCHITECTURE.md, "The step"), the
// GPU twin of `CpuSim::step`: predict → (cell list and candidates, when a particle
// moved half the skin) → form contacts → per-contact forces (and breaking) → reverse
// slot lists (when contacts changed) → per-particle gather and correct → finish. The
// ledger passes reduce energies in a fixed tree order. No float atomics anywhere: a
// run is deterministic for a given adapter and precision.
//
// Layout. `P` is the particle-state type (f64 in f64 and mixed, f32 in f32), `R` the
// contact-math type. Contacts are owned by their lower monomer i: contact id
// i·S + s is slot s of i; `cj[id]` is its j (EMPTY when free). `rev` lists, per
// particle, the contacts it is the j of, sorted by owner.

struct Params {
    n: u32,
    // Monomers below `split` are the projectile: the first contact across it is recorded.
    split: u32,
    // Hash-grid buckets − 1 (a power of two).
    hmask: u32,
    // n · S
    ns: u32,
    // Ledger partial sums (workgroups of the partial pass).
    nwg_l: u32,
    ledger_cap: u32,
    // where the ledger rows start in `led`
    l_rows: u32,
    // Walls present (≤ NW; 0 once they are removed).
    nw: u32,
}

const EMPTY: u32 = 0xffffffffu;
// ctl words
const C_REBUILD: u32 = 0u;
const C_CHANGED: u32 = 1u;
const C_ERR_SLOTS: u32 = 2u;     // particle + 1 that ran out of contact slots
const C_ERR_NONFINITE: u32 = 3u; // step + 1 of the first non-finite position
const C_ERR_CAND: u32 = 4u;      // particle + 1 with more candidates than CC
const C_ERR_BUCKET: u32 = 5u;    // bucket + 1 that overflowed
const C_STEP: u32 = 6u;          // steps done on the GPU
const C_ROWS: u32 = 7u;          // ledger rows written
const C_TOUCH: u32 = 8u;         // first step with a contact across `split`
const C_ERR_SLOT_STEP: u32 = 10u;

// Ledger quantities (partials and rows).
const Q_EKIN: u32 = 0u;
const Q_EROT: u32 = 1u;
const Q_UN: u32 = 2u;
const Q_UR: u32 = 3u;
const Q_US: u32 = 4u;
const Q_UT: u32 = 5u;
const Q_DCONTACT: u32 = 6u;
const Q_DROLL: u32 = 7u;
const Q_DSLIDE: u32 = 8u;
const Q_DTWIST: u32 = 9u;
const Q_DDAMP: u32 = 10u;
const Q_DVISC: u32 = 11u;
const Q_DWALL: u32 = 12u;
// Work done by moving walls (external: subtracted in E_total).
const Q_WWALL: u32 = 13u;
const Q_CONTACTS: u32 = 14u;
const NQ: u32 = 15u;
// A row: the NQ quantities (dissipation as totals since t = 0), padded.
const ROW: u32 = 16u;
// Global dissipation accumulators in `led`: value and compensation per channel.
const G_DISS: u32 = 0u;
// Partial sums start after the 8 channels' (value, compensation).
const L_PARTIALS: u32 = 16u;

@group(0) @binding(0) var<storage, read_write> ctl: array<atomic<u32>>;
@group(0) @binding(1) var<uniform> prm: Params;
// Particle state, SoA sections of the `ps_*` offsets below.
@group(0) @binding(2) var<storage, read_write> ps: array<P>;
@group(0) @binding(3) var<storage, read_write> cj: array<u32>;
// Contact state, CS values per contact id (see `load_contact`).
@group(0) @binding(4) var<storage, read_write> cs: array<R>;
// Contact forces, 9 per id: force on i, torque on i, torque on j.
@group(0) @binding(5) var<storage, read_write> cout: array<R>;
// Losses since the last ledger row: 5 per contact id, then PA per particle (the
// contacts formed, viscous damping; with walls, wall losses and the walls' work).
@group(0) @binding(6) var<storage, read_write> acc: array<P>;
// Hash grid: the count per bucket (entries of a bucket in `gent`, CAP per bucket).
@group(0) @binding(7) var<storage, read_write> grid: array<atomic<u32>>;
// Candidates: count per particle, then CC per particle (sorted, both directions).
@group(0) @binding(8) var<storage, read_write> cand: array<u32>;
// Reverse lists: count per particle, then S contact ids per particle.
@group(0) @binding(9) var<storage, read_write> rev: array<u32>;
// Ledger: global accumulators, then partials, then rows.
@group(0) @binding(10) var<storage, read_write> led: array<P>;
// Walls (docs/physics.md §6; WALLS and NW come from the header). `wb`: the time after
// each step of the current submission (slot step % 32, written by the host), the
// walls' normal loads (`wall_loads`), then per wall its reference point, unit normal
// and velocity. `wc`: per monomer, per wall its contact (WC values: active, n1,
// anchor, twist, δ_prev, the force of the last step), then the monomer's wall force
// and torque of the last step (for `walls_remove`).
@group(0) @binding(11) var<storage, read_write> wb: array<P>;
@group(0) @binding(12) var<storage, read_write> wc: array<R>;

// Hash-grid entries: CAP per bucket (the slot a particle takes is its own: no atomics).
@group(0) @binding(13) var<storage, read_write> gent: array<u32>;

const WB_LOAD: u32 = 32u;
const WB_WALL: u32 = 32u + NW;
const WC: u32 = 12u;
const WSTRIDE: u32 = WC * NW + 6u;

const CS: u32 = 12u;
const WG: u32 = 64u;

fn gid_of(g: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return g.x + g.y * nwg.x * WG;
}

// Particle-state sections.
fn o_pos() -> u32 { return 0u; }
fn o_vel() -> u32 { return 3u * prm.n; }
fn o_omg() -> u32 { return 6u * prm.n; }
fn o_frc() -> u32 { return 9u * prm.n; }
fn o_trq() -> u32 { return 12u * prm.n; }
fn o_xb() -> u32 { return 15u * prm.n; }
fn o_qua() -> u32 { return 18u * prm.n; }

fn ld3(o: u32, p: u32) -> vec3<P> {
    let b = o + 3u * p;
    return vec3<P>(ps[b], ps[b + 1u], ps[b + 2u]);
}
fn st3(o: u32, p: u32, v: vec3<P>) {
    let b = o + 3u * p;
    ps[b] = v.x;
    ps[b + 1u] = v.y;
    ps[b + 2u] = v.z;
}
fn ldq(p: u32) -> vec4<P> {
    let b = o_qua() + 4u * p;
    return vec4<P>(ps[b], ps[b + 1u], ps[b + 2u], ps[b + 3u]);
}
fn stq(p: u32, q: vec4<P>) {
    let b = o_qua() + 4u * p;
    ps[b] = q.x;
    ps[b + 1u] = q.y;
    ps[b + 2u] = q.z;
    ps[b + 3u] = q.w;
}

fn load_contact(id: u32) -> Contact {
    let b = id * CS;
    return Contact(vec3<R>(cs[b], cs[b + 1u], cs[b + 2u]), vec3<R>(cs[b + 3u], cs[b + 4u], cs[b + 5u]),
                   cs[b + 6u], cs[b + 7u], vec3<R>(cs[b + 8u], cs[b + 9u], cs[b + 10u]), cs[b + 11u]);
}
fn store_contact(id: u32, c: Contact) {
    let b = id * CS;
    cs[b] = c.n1.x;
    cs[b + 1u] = c.n1.y;
    cs[b + 2u] = c.n1.z;
    cs[b + 3u] = c.n2.x;
    cs[b + 4u] = c.n2.y;
    cs[b + 5u] = c.n2.z;
    cs[b + 6u] = c.twist;
    cs[b + 7u] = c.delta_prev;
    cs[b + 8u] = c.normal_prev.x;
    cs[b + 9u] = c.normal_prev.y;
    cs[b + 10u] = c.normal_prev.z;
    cs[b + 11u] = c.y_prev;
}

fn is_finite_p(x: P) -> bool {
    // NaN fails x == x; ±inf fails |x| ≤ max.
    return x == x && abs(x) <= P(MAX_FINITE);
}

// q ⊗ (rotation by θ), math.rs `Quat::from_rotation_vector` + `then_after`: the half
// angle's cos and sin/angle by series on an angle halved until small, then doubled
// back (arithmetic only).
fn rotation_quat(theta: vec3<P>) -> vec4<P> {
    let angle2 = dot(theta, theta);
    var h = P(0.5) * sqrt(angle2);
    var k = 0u;
    while h > P(0.125) && k < 30u {
        h = h * P(0.5);
        k++;
    }
    let h2 = h * h;
    var c = P(1.0) - h2 * (P(0.5) - h2 * (P(1.0 / 24.0) - h2 * (P(1.0 / 720.0) - h2 * P(1.0 / 40320.0))));
    var s = h * (P(1.0) - h2 * (P(1.0 / 6.0) - h2 * (P(1.0 / 120.0) - h2 * (P(1.0 / 5040.0) - h2 * P(1.0 / 362880.0)))));
    for (var m = 0u; m < k; m++) {
        let c2 = P(2.0) * c * c - P(1.0);
        s = P(2.0) * s * c;
        c = c2;
    }
    // sin(h)/angle = s / (2 h_full); for angle → 0 the limit is 1/2.
    var s_over = P(0.5);
    if angle2 > P(0.0) {
        s_over = s / sqrt(angle2);
    }
    return vec4<P>(c, theta * s_over);
}

fn quat_mul(a: vec4<P>, b: vec4<P>) -> vec4<P> {
    return vec4<P>(
        a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
        a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
        a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
        a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x);
}

fn cur_step() -> u32 {
    return atomicLoad(&ctl[C_STEP]) + 1u;
}

// 1. predict (§8 step 1): x += v dt + F dt²/2m, q ← rot(ω dt + T dt²/2I) q.
@compute @workgroup_size(64)
fn predict(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid_of(g, nwg);
    if p >= prm.n {
        return;
    }
    let dt = P(DT);
    var x = ld3(o_pos(), p) + ld3(o_vel(), p) * dt + ld3(o_frc(), p) * P(HALF_DT2_M);
    st3(o_pos(), p, x);
    let theta = ld3(o_omg(), p) * dt + ld3(o_trq(), p) * P(HALF_DT2_I);
    var q = quat_mul(rotation_quat(theta), ldq(p));
    q = q / sqrt(dot(q, q));
    stq(p, q);
    if !(is_finite_p(x.x) && is_finite_p(x.y) && is_finite_p(x.z)) {
        atomicMax(&ctl[C_ERR_NONFINITE], cur_step());
        return;
    }
    let d = x - ld3(o_xb(), p);
    if dot(d, d) > P(SKIN_HALF2) {
        atomicStore(&ctl[C_REBUILD], 1u);
    }
}

// 2a. hash grid (only when rebuilding): clear the bucket counts.
@compute @workgroup_size(64)
fn grid_clear(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let h = gid_of(g, nwg);
    if h > prm.hmask || atomicLoad(&ctl[C_REBUILD]) == 0u {
        return;
    }
    atomicStore(&grid[h], 0u);
}

fn cell_of(x: vec3<P>) -> vec3<i32> {
    let c = floor(vec3<f32>(x * P(1.0 / CELL)));
    return vec3<i32>(clamp(c, vec3<f32>(-1e6), vec3<f32>(1e6)));
}

// murmur3's 32-bit finaliser.
fn mix32(h0: u32) -> u32 {
    var h = h0;
    h ^= h >> 16u;
    h *= 0x85ebca6bu;
    h ^= h >> 13u;
    h *= 0xc2b2ae35u;
    h ^= h >> 16u;
    return h;
}

// A cell's bucket: the coordinates mixed in one after the other. (The xor of the three
// coordinates times primes sent mirror-image cells, (x, y, z) and (−x, −y, z), to one
// bucket: 21 monomers in a bucket of a 10⁶-monomer ball, more than CAP.) Which bucket a
// cell gets changes no result: candidates are collected from all 27 cells and sorted.
fn hash_cell(c: vec3<i32>) -> u32 {
    let u = bitcast<vec3<u32>>(c);
    var h = mix32(u.x * 0x9e3779b1u);
    h = mix32((h ^ u.y) * 0x85ebca77u);
    h = mix32((h ^ u.z) * 0xc2b2ae3du);
    return h & prm.hmask;
}

// 2b. insert each particle into its bucket; remember where the list was built.
@compute @workgroup_size(64)
fn grid_insert(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid_of(g, nwg);
    if p >= prm.n || atomicLoad(&ctl[C_REBUILD]) == 0u {
        return;
    }
    let x = ld3(o_pos(), p);
    st3(o_xb(), p, x);
    let h = hash_cell(cell_of(x));
    let k = atomicAdd(&grid[h], 1u);
    if k < CAP {
        gent[h * CAP + k] = p;
    } else {
        atomicMax(&ctl[C_ERR_BUCKET], h + 1u);
    }
}

// 2c. candidates of p: every q ≠ p closer than the cutoff 2r(1 + skin/2), sorted.
@compute @workgroup_size(64)
fn cand_build(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid_of(g, nwg);
    if p >= prm.n || atomicLoad(&ctl[C_REBUILD]) == 0u {
        return;
    }
    let x = ld3(o_pos(), p);
    let c = cell_of(x);
    var found: array<u32, CC>;
    var m = 0u;
    var overflow = false;
    for (var dz = -1; dz <= 1; dz++) {
        for (var dy = -1; dy <= 1; dy++) {
            for (var dx = -1; dx <= 1; dx++) {
                let h = hash_cell(c + vec3<i32>(dx, dy, dz));
                let cnt = min(atomicLoad(&grid[h]), CAP);
                for (var k = 0u; k < cnt; k++) {
                    let q = gent[h * CAP + k];
                    if q == p {
                        continue;
                    }
                    let d = ld3(o_pos(), q) - x;
                    if dot(d, d) >= P(CUTOFF2) {
                        continue;
                    }
                    // insertion, sorted, skipping duplicates (two cells may share a bucket)
                    var at = m;
                    var dup = false;
                    for (var s = 0u; s < m; s++) {
                        if found[s] == q {
                            dup = true;
                            break;
                        }
                        if found[s] > q {
                            at = s;
                            break;
                        }
                    }
                    if dup {
                        continue;
                    }
                    if m == CC {
                        overflow = true;
                        continue;
                    }
                    for (var s = m; s > at; s--) {
                        found[s] = found[s - 1u];
                    }
                    found[at] = q;
                    m++;
                }
            }
        }
    }
    if overflow {
        atomicMax(&ctl[C_ERR_CAND], p + 1u);
    }
    cand[p] = m;
    for (var s = 0u; s < m; s++) {
        cand[prm.n + p * CC + s] = found[s];
    }
}

// 3. form contacts (§8 step 2): a candidate j > i closer than 2r that is not a contact
// of i yet gets i's first free slot. It touched at δ = 0 (§4): the energy it gains
// is booked as negative contact dissipation.
@compute @workgroup_size(64)
fn form(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid_of(g, nwg);
    if i >= prm.n {
        return;
    }
    let xi = ld3(o_pos(), i);
    let m = cand[i];
    var gained = P(0.0);
    for (var k = 0u; k < m; k++) {
        let j = cand[prm.n + i * CC + k];
        if j <= i {
            continue;
        }
        let dv = xi - ld3(o_pos(), j);
        let d2 = dot(dv, dv);
        if d2 >= P(4.0 * RADIUS * RADIUS) {
            continue;
        }
        var known = false;
        var free = EMPTY;
        for (var s = 0u; s < S; s++) {
            let e = cj[i * S + s];
            if e == j {
                known = true;
                break;
            }
            if e == EMPTY && free == EMPTY {
                free = s;
            }
        }
        if known {
            continue;
        }
        if free == EMPTY {
            atomicMax(&ctl[C_ERR_SLOTS], i + 1u);
            atomicMax(&ctl[C_ERR_SLOT_STEP], cur_step());
            continue;
        }
        let id = i * S + free;
        cj[id] = j;
        let d = sqrt(d2);
        let n_c = vec3<R>(dv / d);
        let delta = R(P(2.0 * RADIUS) - d);
        let qi = vec4<R>(ldq(i));
        let qj = vec4<R>(ldq(j));
        store_contact(id, Contact(quat_rotate_inverse(qi, -n_c), quat_rotate_inverse(qj, n_c), 0.0, 0.0, n_c, 0.0));
        for (var q = 0u; q < 9u; q++) {
            cout[id * 9u + q] = 0.0;
        }
        let y = jkr_sqrt_radius_ratio(delta / R(DELTA0));
        gained += P(jkr_potential_ratio(y) * R(F_C) * R(DELTA_C));
        atomicStore(&ctl[C_CHANGED], 1u);
        if i < prm.split && j >= prm.split {
            atomicMin(&ctl[C_TOUCH], cur_step());
        }
    }
    if gained != P(0.0) {
        acc[5u * prm.ns + PA * i] -= gained;
    }
}

// 4. every contact (§8 step 3): break check, forces and torques, losses.
@compute @workgroup_size(64)
fn contacts(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = gid_of(g, nwg);
    if id >= prm.ns {
        return;
    }
    let j = cj[id];
    if j == EMPTY {
        return;
    }
    let i = id / S;
    let dvp = ld3(o_pos(), i) - ld3(o_pos(), j);
    let dp = sqrt(dot(dvp, dvp));
    let delta = R(P(2.0 * RADIUS) - dp);
    let r = pair_contact(vec3<R>(dvp), R(dp), delta, vec4<R>(ldq(i)), vec4<R>(ldq(j)),
                         vec3<R>(ld3(o_omg(), i) - ld3(o_omg(), j)), vec3<R>(ld3(o_trq(), i) - ld3(o_trq(), j)),
                         load_contact(id));
    let b = id * 5u;
    acc[b] += P(r.books.contact);
    if !r.alive {
        cj[id] = EMPTY;
        for (var q = 0u; q < 9u; q++) {
            cout[id * 9u + q] = 0.0;
        }
        atomicStore(&ctl[C_CHANGED], 1u);
        return;
    }
    acc[b + 4u] += P(r.books.damping);
    if SLIDING == 2u {
        acc[b + 2u] += P(r.books.sliding);
    }
    if ROLLING == 2u {
        acc[b + 1u] += P(r.books.rolling);
    }
    if TWISTING == 2u {
        acc[b + 3u] += P(r.books.twisting);
    }
    store_contact(id, r.c);
    let o = id * 9u;
    cout[o] = r.out.force_i.x;
    cout[o + 1u] = r.out.force_i.y;
    cout[o + 2u] = r.out.force_i.z;
    if SLIDING != 0u || ROLLING != 0u || TWISTING != 0u {
        cout[o + 3u] = r.out.torque_i.x;
        cout[o + 4u] = r.out.torque_i.y;
        cout[o + 5u] = r.out.torque_i.z;
        cout[o + 6u] = r.out.torque_j.x;
        cout[o + 7u] = r.out.torque_j.y;
        cout[o + 8u] = r.out.torque_j.z;
    }
}

// 5. reverse lists (only when a contact formed or broke): the contacts p is the j of,
// found among its candidates q < p (every contact is one: it is closer than the cutoff
// minus the skin), in owner order. More than S contacts in all is the CPU's overflow.
@compute @workgroup_size(64)
fn rev_build(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid_of(g, nwg);
    if p >= prm.n || atomicLoad(&ctl[C_CHANGED]) == 0u {
        return;
    }
    var owned = 0u;
    for (var s = 0u; s < S; s++) {
        if cj[p * S + s] != EMPTY {
            owned++;
        }
    }
    var m = 0u;
    let nc = cand[p];
    for (var k = 0u; k < nc; k++) {
        let q = cand[prm.n + p * CC + k];
        if q >= p {
            break;
        }
        for (var s = 0u; s < S; s++) {
            if cj[q * S + s] == p {
                if m + owned < S {
                    rev[prm.n + p * S + m] = q * S + s;
                    m++;
                } else {
                    atomicMax(&ctl[C_ERR_SLOTS], p + 1u);
                    atomicMax(&ctl[C_ERR_SLOT_STEP], cur_step());
                }
            }
        }
    }
    rev[p] = m;
}

fn cout3(id: u32, k: u32) -> vec3<P> {
    let b = id * 9u + k;
    return vec3<P>(vec3<R>(cout[b], cout[b + 1u], cout[b + 2u]));
}

// 6. gather per particle in a fixed order (own slots, then reverse list) and correct
// (§8 step 4): v += (F_old + F) dt/2m, ω likewise; then global viscous damping (§7).
@compute @workgroup_size(64)
fn correct(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid_of(g, nwg);
    if p >= prm.n {
        return;
    }
    var f = vec3<P>(0.0);
    var t = vec3<P>(0.0);
    let tangential = SLIDING != 0u || ROLLING != 0u || TWISTING != 0u;
    for (var s = 0u; s < S; s++) {
        let id = p * S + s;
        if cj[id] != EMPTY {
            f += cout3(id, 0u);
            if tangential {
                t += cout3(id, 3u);
            }
        }
    }
    let m = rev[p];
    for (var k = 0u; k < m; k++) {
        let id = rev[prm.n + p * S + k];
        f -= cout3(id, 0u);
        if tangential {
            t += cout3(id, 6u);
        }
    }
    if WALLS {
        let w = wall_pass(p);
        f += w.f;
        t += w.t;
    }
    var v = ld3(o_vel(), p) + (ld3(o_frc(), p) + f) * P(HALF_DT_M);
    var w = ld3(o_omg(), p) + (ld3(o_trq(), p) + t) * P(HALF_DT_I);
    st3(o_frc(), p, f);
    st3(o_trq(), p, t);
    if VISCOUS {
        let before = P(0.5) * (P(MASS) * dot(v, v) + P(INERTIA) * dot(w, w));
        v = v * P(1.0 - KAPPA);
        w = w * P(1.0 - KAPPA);
        let after = P(0.5) * (P(MASS) * dot(v, v) + P(INERTIA) * dot(w, w));
        acc[5u * prm.ns + PA * p + 1u] += before - after;
    }
    st3(o_vel(), p, v);
    st3(o_omg(), p, w);
}

fn wall_point(k: u32, time: P) -> vec3<P> {
    let b = WB_WALL + 9u * k;
    return vec3<P>(wb[b], wb[b + 1u], wb[b + 2u]) + vec3<P>(wb[b + 6u], wb[b + 7u], wb[b + 8u]) * time;
}
fn wall_normal(k: u32) -> vec3<P> {
    let b = WB_WALL + 9u * k + 3u;
    return vec3<P>(wb[b], wb[b + 1u], wb[b + 2u]);
}
fn wall_velocity(k: u32) -> vec3<P> {
    let b = WB_WALL + 9u * k + 6u;
    return vec3<P>(wb[b], wb[b + 1u], wb[b + 2u]);
}
fn wc3(b: u32) -> vec3<R> {
    return vec3<R>(wc[b], wc[b + 1u], wc[b + 2u]);
}
fn wc3_store(b: u32, v: vec3<R>) {
    wc[b] = v.x;
    wc[b + 1u] = v.y;
    wc[b + 2u] = v.z;
}
fn load_wall(b: u32) -> WallContact {
    return WallContact(wc3(b + 1u), wc3(b + 4u), wc[b + 7u], wc[b + 8u]);
}
// The time after the last step done (the walls' positions of the last wall pass).
fn time_now() -> P {
    return wb[atomicLoad(&ctl[C_STEP]) % 32u];
}

// The potentials an active wall contact holds (laws/mod.rs `wall_contact`'s books of
// the pass that left it): the JKR normal part of δ_prev, the rolling, sliding and
// twisting springs.
fn wall_held(b: u32, x: vec3<P>, q: vec4<R>, k: u32, time: P) -> WallBooks {
    let c = load_wall(b);
    let normal = vec3<R>(wall_normal(k));
    let n1 = quat_rotate(q, c.n1);
    let y = jkr_sqrt_radius_ratio(c.delta_prev / R(W_DELTA0));
    var h = WallBooks(0.0, jkr_potential_ratio(y) * R(W_F_C) * R(W_DELTA_C), 0.0, 0.0, 0.0);
    if ROLLING != 0u {
        let xi = (n1 + normal) * R(W_REDUCED_RADIUS);
        h.roll = 0.5 * R(W_K_ROLL) * dot(xi, xi);
    }
    if SLIDING != 0u {
        let z = wall_tangential(vec3<R>(x - wall_point(k, time)) + n1 * R(RADIUS) - c.anchor, normal);
        h.slide = 0.5 * R(W_K_SLIDE) * dot(z, z);
    }
    if TWISTING != 0u {
        h.twist = 0.5 * R(W_K_TWIST) * c.twist * c.twist;
    }
    return h;
}

struct WallForce {
    f: vec3<P>,
    t: vec3<P>,
}

// The wall pass of p in a step (cpu.rs `wall_pass`): each wall's contact forms (touched
// at δ = 0, its gain booked as a negative wall loss), is evaluated, or breaks; the
// losses and the walls' work (trapezoid rule on the force, as velocity Verlet's impulse)
// go to p's accumulators. Reads the torque of the last step (the twist's update), so it
// runs before `correct` overwrites it.
fn wall_pass(p: u32) -> WallForce {
    let x = ld3(o_pos(), p);
    let q = vec4<R>(ldq(p));
    let omega = vec3<R>(ld3(o_omg(), p));
    let torque_old = vec3<R>(ld3(o_trq(), p));
    let time = wb[cur_step() % 32u];
    var fw = vec3<R>(0.0);
    var tw = vec3<R>(0.0);
    var lost = P(0.0);
    var work = P(0.0);
    for (var k = 0u; k < prm.nw; k++) {
        let point = wall_point(k, time);
        let normal = wall_normal(k);
        let velocity = wall_velocity(k);
        let rel = x - point;
        let delta = P(RADIUS) - dot(rel, normal);
        let b = p * WSTRIDE + WC * k;
        var c: WallContact;
        var f_prev = vec3<R>(0.0);
        if wc[b] == R(0.0) {
            if delta <= P(0.0) {
                continue;
            }
            let n1 = -vec3<R>(normal);
            c = WallContact(quat_rotate_inverse(q, n1), vec3<R>(x + vec3<P>(n1) * P(RADIUS) - point), 0.0, 0.0);
            let y = jkr_sqrt_radius_ratio(R(delta) / R(W_DELTA0));
            lost -= P(jkr_potential_ratio(y) * R(W_F_C) * R(W_DELTA_C));
        } else {
            c = load_wall(b);
            f_prev = wc3(b + 9u);
        }
        let r = wall_contact(vec3<R>(rel), R(delta), q, omega, torque_old, vec3<R>(normal), c);
        lost += P(r.books.wall);
        if r.alive {
            fw += r.force;
            tw += r.torque;
            work += P(0.5) * dot(vec3<P>(f_prev + r.force), velocity) * P(DT);
            wc[b] = R(1.0);
            wc3_store(b + 1u, r.c.n1);
            wc3_store(b + 4u, r.c.anchor);
            wc[b + 7u] = r.c.twist;
            wc[b + 8u] = r.c.delta_prev;
            wc3_store(b + 9u, r.force);
        } else {
            work += P(0.5) * dot(vec3<P>(f_prev), velocity) * P(DT);
            for (var m = 0u; m < WC; m++) {
                wc[b + m] = R(0.0);
            }
        }
    }
    let sb = p * WSTRIDE + WC * NW;
    wc3_store(sb, fw);
    wc3_store(sb + 3u, tw);
    let pa = 5u * prm.ns + PA * p;
    acc[pa + 2u] += lost;
    acc[pa + 3u] += work;
    return WallForce(vec3<P>(fw), vec3<P>(tw));
}

// The normal load on each wall (workgroup k: wall k): the sum of its contacts' normal
// forces of the last step, positive when the particles press on it; summed in a fixed
// order (strided, then a tree) into wb[WB_LOAD + k].
@compute @workgroup_size(64)
fn wall_loads(@builtin(local_invocation_index) l: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let k = wg.x;
    var s = P(0.0);
    if WALLS && k < prm.nw {
        let normal = wall_normal(k);
        for (var p = l; p < prm.n; p += WG) {
            let b = p * WSTRIDE + WC * k;
            if wc[b] != R(0.0) {
                s += dot(vec3<P>(wc3(b + 9u)), normal);
            }
        }
    }
    red[l] = s;
    workgroupBarrier();
    for (var hw = WG / 2u; hw > 0u; hw = hw / 2u) {
        if l < hw {
            red[l] += red[l + hw];
        }
        workgroupBarrier();
    }
    if WALLS && l == 0u && k < prm.nw {
        wb[WB_LOAD + k] = red[0];
    }
}

// Every wall taken away at once (cpu.rs `remove_walls`): what p's wall contacts hold
// is booked as wall losses, as a contact that breaks books it, and the walls' part
// leaves p's force and torque of the last step.
@compute @workgroup_size(64)
fn walls_remove(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid_of(g, nwg);
    if !WALLS || p >= prm.n {
        return;
    }
    let x = ld3(o_pos(), p);
    let q = vec4<R>(ldq(p));
    let time = time_now();
    var held = P(0.0);
    for (var k = 0u; k < prm.nw; k++) {
        let b = p * WSTRIDE + WC * k;
        if wc[b] != R(0.0) {
            let h = wall_held(b, x, q, k, time);
            held += P(h.normal + h.roll + h.slide + h.twist);
        }
        for (var m = 0u; m < WC; m++) {
            wc[b + m] = R(0.0);
        }
    }
    acc[5u * prm.ns + PA * p + 2u] += held;
    let sb = p * WSTRIDE + WC * NW;
    st3(o_frc(), p, ld3(o_frc(), p) - vec3<P>(wc3(sb)));
    st3(o_trq(), p, ld3(o_trq(), p) - vec3<P>(wc3(sb + 3u)));
    for (var m = 0u; m < 6u; m++) {
        wc[sb + m] = R(0.0);
    }
}

// 7. end of step.
@compute @workgroup_size(1)
fn finish() {
    atomicStore(&ctl[C_REBUILD], 0u);
    atomicStore(&ctl[C_CHANGED], 0u);
    atomicAdd(&ctl[C_STEP], 1u);
}

var<workgroup> red: array<P, 960>; // WG · NQ

// `red` summed over the workgroup into red[q·WG], in a fixed tree (halves added
// pairwise), so the order never depends on timing. Called by every invocation.
fn reduce_tree(l: u32) {
    workgroupBarrier();
    for (var hw = WG / 2u; hw > 0u; hw = hw / 2u) {
        if l < hw {
            for (var q = 0u; q < NQ; q++) {
                red[q * WG + l] += red[q * WG + l + hw];
            }
        }
        workgroupBarrier();
    }
}

// Ledger, pass 1: per workgroup, sums over 64 contact ids and 64 particles, reduced
// in a fixed tree; the losses since the last row are taken out of `acc`.
@compute @workgroup_size(64)
fn ledger_partial(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) l: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let id = gid_of(g, nwg);
    var v: array<P, NQ>;
    for (var q = 0u; q < NQ; q++) {
        v[q] = P(0.0);
    }
    if id < prm.n {
        let vel = ld3(o_vel(), id);
        let w = ld3(o_omg(), id);
        v[Q_EKIN] = P(0.5 * MASS) * dot(vel, vel);
        v[Q_EROT] = P(0.5 * INERTIA) * dot(w, w);
        let pa = 5u * prm.ns + PA * id;
        v[Q_DCONTACT] += acc[pa];
        v[Q_DVISC] = acc[pa + 1u];
        acc[pa] = P(0.0);
        acc[pa + 1u] = P(0.0);
    }
    if id < prm.ns {
        let b = id * 5u;
        v[Q_DCONTACT] += acc[b];
        v[Q_DROLL] = acc[b + 1u];
        v[Q_DSLIDE] = acc[b + 2u];
        v[Q_DTWIST] = acc[b + 3u];
        v[Q_DDAMP] = acc[b + 4u];
        for (var q = 0u; q < 5u; q++) {
            acc[b + q] = P(0.0);
        }
        let j = cj[id];
        if j != EMPTY {
            let i = id / S;
            let c = load_contact(id);
            let n1 = quat_rotate(vec4<R>(ldq(i)), c.n1);
            let n2 = quat_rotate(vec4<R>(ldq(j)), c.n2);
            let pot = pair_potentials(c.y_prev, c.normal_prev, n1, n2, c.twist);
            v[Q_UN] = P(pot.normal);
            v[Q_UR] = P(pot.roll);
            v[Q_US] = P(pot.slide);
            v[Q_UT] = P(pot.twist);
            v[Q_CONTACTS] = P(1.0);
        }
    }
    if WALLS && id < prm.n {
        let pa = 5u * prm.ns + PA * id;
        v[Q_DWALL] = acc[pa + 2u];
        v[Q_WWALL] = acc[pa + 3u];
        acc[pa + 2u] = P(0.0);
        acc[pa + 3u] = P(0.0);
        let x = ld3(o_pos(), id);
        let q = vec4<R>(ldq(id));
        let time = time_now();
        for (var k = 0u; k < prm.nw; k++) {
            let b = id * WSTRIDE + WC * k;
            if wc[b] != R(0.0) {
                let h = wall_held(b, x, q, k, time);
                v[Q_UN] += P(h.normal);
                v[Q_UR] += P(h.roll);
                v[Q_US] += P(h.slide);
                v[Q_UT] += P(h.twist);
                v[Q_CONTACTS] += P(1.0);
            }
        }
    }
    for (var q = 0u; q < NQ; q++) {
        red[q * WG + l] = v[q];
    }
    reduce_tree(l);
    let wgi = wg.x + wg.y * nwg.x;
    if l == 0u && wgi < prm.nwg_l {
        for (var q = 0u; q < NQ; q++) {
            led[L_PARTIALS + wgi * NQ + q] = red[q * WG];
        }
    }
}

// Ledger, pass 2 (one workgroup): the partials summed in a fixed order; the interval's
// losses added to the totals with compensated (Kahan–Babuška) summation; a row written.
@compute @workgroup_size(64)
fn ledger_final(@builtin(local_invocation_index) l: u32) {
    var v: array<P, NQ>;
    for (var q = 0u; q < NQ; q++) {
        v[q] = P(0.0);
    }
    for (var k = l; k < prm.nwg_l; k += WG) {
        for (var q = 0u; q < NQ; q++) {
            v[q] += led[L_PARTIALS + k * NQ + q];
        }
    }
    for (var q = 0u; q < NQ; q++) {
        red[q * WG + l] = v[q];
    }
    reduce_tree(l);
    if l != 0u {
        return;
    }
    let row = atomicLoad(&ctl[C_ROWS]);
    if row >= prm.ledger_cap {
        return;
    }
    atomicStore(&ctl[C_ROWS], row + 1u);
    let base = prm.l_rows + row * ROW;
    for (var q = 0u; q < NQ; q++) {
        var x = red[q * WG];
        if q >= Q_DCONTACT && q <= Q_WWALL {
            // Neumaier: total in led[2q], compensation in led[2q + 1].
            let k = G_DISS + 2u * (q - Q_DCONTACT);
            let s = led[k];
            let t = s + x;
            if abs(s) >= abs(x) {
                led[k + 1u] += (s - t) + x;
            } else {
                led[k + 1u] += (x - t) + s;
            }
            led[k] = t;
            x = t + led[k + 1u];
        }
        led[base + q] = x;
    }
}
