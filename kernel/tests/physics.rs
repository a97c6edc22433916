//! Physics checks against docs/physics.md: derived constants, analytic thresholds,
//! conservation laws, symmetry, determinism, and each inelastic channel alone.

mod common;
use common::*;
use kernel::scene::Effect;
use kernel::{CpuSim, Derived, Material, TwistModulus};

fn close(what: &str, ours: f64, expected: f64, rel: f64) {
    let e = (ours - expected).abs() / expected.abs();
    assert!(e < rel, "{what}: {ours:e} vs {expected:e} (rel {e:.2e} > {rel:e})");
}

/// docs/physics.md §2 table, to 1e-4 (the table's own rounding is 5 significant digits).
#[test]
fn derived_constants_match_the_table() {
    let d = Derived::new(&Material::silicate(), TwistModulus::Reduced);
    let k = d.pair;
    let tol = 1e-4;
    close("m", d.mass, 2.3977e-15, tol);
    close("I", d.inertia, 3.4526e-28, tol);
    close("E*", k.e_star, 2.7804e10, tol);
    close("G*", k.g_star, 6.3052e9, tol);
    close("a0", k.a0, 1.2233e-8, tol);
    close("δ0", k.delta0, 1.6627e-10, tol);
    close("δ_c", k.delta_c, 1.3725e-10, tol);
    close("F_c", k.f_c, 5.6549e-8, tol);
    close("F_c δ_c", k.f_c * k.delta_c, 7.7612e-18, tol);
    close("k_r", k.k_roll, 6.0319, tol);
    close("k_s", k.k_slide, 1.5426e3, tol);
    close("k_t", k.k_twist, 6.1555e-14, tol);
    close("ζ_c", k.crit_slide, 4.4535e-10, tol);
    close("φ_c", k.crit_twist, 1.9894e-2, tol);
    close("T_s", d.sliding_period_s, 7.833e-9, tol);
    close("t_c", d.contact_time_s, 2.412e-9, 2e-4); // the table gives 4 digits
    close("0.05 T_s", d.max_dt_s(), 3.92e-10, 1e-3);
    close("C a0", k.viscoelastic_c * k.a0, 2.94e-7, 1e-3);
    // E_break = 1.5426 F_c δ_c = 1.1972e-17 J (§3)
    let u = |y: f64| kernel::jkr::jkr_potential_ratio(y) * k.f_c * k.delta_c;
    close("E_break", u(kernel::jkr::Y_BREAK) - u(1.0), 1.1972e-17, tol);
    // The wall constants use R = r (§6): a0 scales as R^{2/3}.
    close("a0 wall", d.wall.a0, k.a0 * 2f64.powf(2.0 / 3.0), 1e-12);
    // half_shear replaces G* by G/2 in k_t only.
    let h = Derived::new(&Material::silicate(), TwistModulus::HalfShear);
    close("k_t half_shear", h.pair.k_twist, k.k_twist * (54e9 / (2.0 * 1.17) / 2.0) / k.g_star, 1e-12);
    assert_eq!(h.pair.k_slide, k.k_slide);
}

/// §11: normal force only, no damping, the pair sticks below
/// v* = √(2 (U_n(−δ_c) − U_n(0)) / μ) = 0.1101 m/s. At dt = 1e-11 s within 1 %.
/// (Measured: 0.1111, 0.1091, 0.1099, 0.1101 m/s at dt = 3e-10, 1e-10, 3e-11, 1e-11 s.)
#[test]
fn normal_only_threshold_matches_jkr_energy_balance() {
    let k = Derived::new(&Material::silicate(), TwistModulus::Reduced);
    let u = |y: f64| kernel::jkr::jkr_potential_ratio(y) * k.pair.f_c * k.pair.delta_c;
    let analytic =
        (2.0 * (u(kernel::jkr::Y_BREAK) - u(kernel::jkr::jkr_sqrt_radius_ratio(0.0))) / (k.mass / 2.0)).sqrt();
    close("analytic v*", analytic, 0.1101, 1e-3);
    let measured = threshold(&[], 1e-11, 100e-9, 0.09, 0.13, 1e-4);
    close("measured v* at dt 1e-11", measured, analytic, 0.01);
    // the coarse default step scatters by a few per cent, as §11 says
    let coarse = threshold(&[], 3e-10, 100e-9, 0.09, 0.13, 1e-3);
    close("measured v* at dt 3e-10", coarse, analytic, 0.05);
}

/// §4: with viscoelastic damping the threshold is higher. Measured 0.4084 m/s at
/// dt = 1e-10 s and 0.4085 m/s at 1e-11 s (converged); pinned here to 0.3 %.
#[test]
fn viscoelastic_threshold_is_pinned() {
    let v = threshold(&[Effect::NormalDamping], 1e-10, 100e-9, 0.2, 1.0, 1e-4);
    close("viscoelastic v*", v, 0.4084, 3e-3);
}

/// Elastic cluster (no damping, no inelastic limits, nothing breaks): the ledger
/// oscillates at O(dt²) around a constant: measured error/E_kin 8.2 % at 3e-10 s
/// (spins of v/r drive the stiff sliding mode) and 1.7 % at 1.5e-10 s, a ratio of
/// 4.8 (§8 says ~4); over 1e5 steps it neither grows nor drifts.
#[test]
fn elastic_cluster_conserves_energy_at_second_order() {
    let run = |dt: f64, steps: u64| {
        let mut sim = CpuSim::new(&agitated_ball(1.2, 2e-3, 7, &elastic_tangential(), dt)).unwrap();
        let n0 = sim.contact_count();
        let out = sim.run(steps, 10, |_| {}).unwrap();
        assert_eq!(out.contacts, n0, "a contact formed or broke: not an elastic test");
        assert_eq!(out.ledger.iter().map(|r| r.diss_contact).fold(0.0, f64::max), 0.0);
        out
    };
    let coarse = run(3e-10, 20_000);
    let fine = run(1.5e-10, 40_000);
    let ratio = coarse.energy_error_rel / fine.energy_error_rel;
    assert!(coarse.energy_error_rel < 0.10, "error {:.3e} of E_kin at dt 3e-10", coarse.energy_error_rel);
    assert!(
        (3.0..6.0).contains(&ratio),
        "second order: ratio {ratio:.2} (errors {:.3e}, {:.3e})",
        coarse.energy_error_rel,
        fine.energy_error_rel
    );
    // 1e5 steps: the error stays bounded (no secular growth) and the mean does not drift.
    let long = run(3e-10, 100_000);
    assert!(
        long.energy_error_rel < 1.5 * coarse.energy_error_rel.max(1e-3),
        "error grew to {:.3e}",
        long.energy_error_rel
    );
    let rows = &long.ledger;
    let mean = |r: &[kernel::LedgerRow]| r.iter().map(|x| x.e_total).sum::<f64>() / r.len() as f64;
    let tenth = rows.len() / 10;
    let kin = rows.iter().map(|r| r.kinetic()).fold(0.0, f64::max);
    let drift = (mean(&rows[rows.len() - tenth..]) - mean(&rows[..tenth])).abs() / kin;
    assert!(drift < 1e-3, "mean E_total drifted by {drift:.3e} of E_kin");
}

/// Full model with every dissipation channel and contacts breaking and forming (a
/// 19-monomer cluster agitated at 1 m/s with spins of v/r): the ledger closes to the
/// integration error of §8. Measured: 16 %, 4.7 %, 1.8 % of the initial kinetic energy
/// at dt = 3, 1.5, 0.75 × 1e-10 s (the stiff sliding mode; breaking and forming add
/// terms of order F_c v dt). Stated tolerance: 20 % at 3e-10 s, 6 % at 1.5e-10 s, and
/// a ratio above 2.5 between them (convergence, not a constant offset).
#[test]
fn full_model_ledger_closes() {
    let run = |dt: f64, steps: u64| {
        let mut sim = CpuSim::new(&agitated_ball(1.2, 1.0, 3, &full_model(), dt)).unwrap();
        sim.run(steps, 10, |_| {}).unwrap()
    };
    let coarse = run(3e-10, 4000);
    let last = coarse.ledger.last().unwrap();
    for (channel, booked) in [
        ("contact", last.diss_contact),
        ("rolling", last.diss_rolling),
        ("sliding", last.diss_sliding),
        ("twisting", last.diss_twisting),
        ("damping", last.diss_damping),
    ] {
        assert!(booked > 0.0, "channel {channel} booked nothing: not a full-model test");
    }
    assert!(coarse.energy_error_rel < 0.20, "ledger error {:.3e} of E_kin at 3e-10 s", coarse.energy_error_rel);
    let fine = run(1.5e-10, 8000);
    assert!(fine.energy_error_rel < 0.06, "ledger error {:.3e} of E_kin at 1.5e-10 s", fine.energy_error_rel);
    let ratio = coarse.energy_error_rel / fine.energy_error_rel;
    assert!(
        ratio > 2.5,
        "convergence ratio {ratio:.2} ({:.3e} → {:.3e})",
        coarse.energy_error_rel,
        fine.energy_error_rel
    );
}

/// Pairwise forces: total momentum is conserved to round-off; the potentials are
/// invariant under rotation, so angular momentum (orbital + spin) is conserved to
/// integration error.
#[test]
fn momentum_and_angular_momentum_are_conserved() {
    let mut sim = CpuSim::new(&agitated_ball(1.5, 0.1, 11, &full_model(), 3e-10)).unwrap();
    let (p0, l0) = (momentum(&sim), angular_momentum(&sim));
    let m = sim.derived.mass;
    let p_scale: f64 = sim.velocities().iter().map(|v| m * v.norm()).sum();
    let l_scale: f64 = sim
        .positions()
        .iter()
        .zip(sim.velocities())
        .zip(sim.angular_velocities())
        .map(|((x, v), w)| m * x.cross(*v).norm() + sim.derived.inertia * w.norm())
        .sum();
    for _ in 0..3000 {
        sim.step().unwrap();
    }
    let (p1, l1) = (momentum(&sim), angular_momentum(&sim));
    for k in 0..3 {
        assert!((p1[k] - p0[k]).abs() < 1e-12 * p_scale, "momentum {k}: {} → {}", p0[k], p1[k]);
        assert!((l1[k] - l0[k]).abs() < 1e-6 * l_scale, "angular momentum {k}: {} → {}", l0[k], l1[k]);
    }
}

fn rotate(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// Rotating the whole scene rotates the result (to round-off amplified over 1000 steps).
#[test]
fn rotating_the_scene_rotates_the_result() {
    let base = agitated_ball(1.2, 0.1, 5, &full_model(), 3e-10);
    let (a, b, c) = (0.7f64, -1.1f64, 0.4f64);
    let rz = [[a.cos(), -a.sin(), 0.0], [a.sin(), a.cos(), 0.0], [0.0, 0.0, 1.0]];
    let rx = [[1.0, 0.0, 0.0], [0.0, b.cos(), -b.sin()], [0.0, b.sin(), b.cos()]];
    let ry = [[c.cos(), 0.0, c.sin()], [0.0, 1.0, 0.0], [-c.sin(), 0.0, c.cos()]];
    let mul = |p: &[[f64; 3]; 3], q: &[[f64; 3]; 3]| {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| p[i][k] * q[k][j]).sum();
            }
        }
        r
    };
    let rot = mul(&rz, &mul(&rx, &ry));
    let mut turned = base.clone();
    let p = &mut turned.particles;
    p.positions_m = p.positions_m.iter().map(|v| rotate(&rot, *v)).collect();
    p.velocities_m_s = p.velocities_m_s.iter().map(|v| rotate(&rot, *v)).collect();
    p.angular_velocities_rad_s = p.angular_velocities_rad_s.iter().map(|v| rotate(&rot, *v)).collect();
    let mut s0 = CpuSim::new(&base).unwrap();
    let mut s1 = CpuSim::new(&turned).unwrap();
    for _ in 0..1000 {
        s0.step().unwrap();
        s1.step().unwrap();
    }
    assert_eq!(s0.contact_count(), s1.contact_count());
    let vmax = s0.velocities().iter().map(|v| v.norm()).fold(0.0, f64::max);
    for k in 0..s0.len() {
        let x = rotate(&rot, s0.positions()[k].to_array());
        let v = rotate(&rot, s0.velocities()[k].to_array());
        let (x1, v1) = (s1.positions()[k].to_array(), s1.velocities()[k].to_array());
        for c in 0..3 {
            assert!((x[c] - x1[c]).abs() < 1e-9 * R, "particle {k} position");
            assert!((v[c] - v1[c]).abs() < 1e-6 * vmax, "particle {k} velocity");
        }
    }
    let (e0, e1) = (s0.ledger_row(), s1.ledger_row());
    close("rotated E_total", e1.e_total, e0.e_total, 1e-9);
}

/// Same input → the same bits, whatever the thread count (fixed chunking, fixed
/// summation order, no float atomics). The ball spans several parallel chunks.
#[test]
fn same_input_same_bits_any_thread_count() {
    let scene = agitated_ball(4.0, 0.2, 9, &full_model(), 3e-10);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut sim = CpuSim::new(&scene).unwrap();
            assert!(sim.len() > 1000, "needs several chunks");
            let out = sim.run(300, 50, |_| {}).unwrap();
            state_bits(&sim, &out.ledger)
        })
    };
    let one = run(1);
    assert!(one == run(2), "1 and 2 threads differ");
    assert!(one == run(3), "1 and 3 threads differ");
    assert!(one == run(1), "two runs on 1 thread differ");
}

/// The final state resumes the run: N + M steps in one go equal N steps,
/// `final_state`, then M steps, to round-off (the resumed run lays out its contact
/// slots afresh, so per-particle sums are added in another order; bit-identical
/// checkpoints are a separate binary format).
#[test]
fn final_state_resumes_the_run() {
    let scene = agitated_ball(1.5, 0.2, 2, &full_model(), 3e-10);
    let mut straight = CpuSim::new(&scene).unwrap();
    for _ in 0..500 {
        straight.step().unwrap();
    }
    let mut first = CpuSim::new(&scene).unwrap();
    for _ in 0..200 {
        first.step().unwrap();
    }
    let state = first.final_state(&scene);
    let text = serde_json::to_string(&state).unwrap();
    let mut resumed = CpuSim::new(&kernel::Scene::from_json(&text).unwrap()).unwrap();
    for _ in 0..300 {
        resumed.step().unwrap();
    }
    assert_eq!(straight.contact_pairs(), resumed.contact_pairs());
    let vmax = straight.velocities().iter().map(|v| v.norm()).fold(0.0, f64::max);
    for k in 0..straight.len() {
        assert!((straight.positions()[k] - resumed.positions()[k]).norm() < 1e-12 * R, "position {k}");
        assert!((straight.velocities()[k] - resumed.velocities()[k]).norm() < 1e-8 * vmax, "velocity {k}");
    }
    let (a, b) = (straight.ledger_row(), resumed.ledger_row());
    // The state's energies agree (the resumed ledger books dissipation from its own start).
    let state_energy = |r: &kernel::LedgerRow| r.e_kin + r.e_rot + r.u_normal + r.u_roll + r.u_slide + r.u_twist;
    assert!((state_energy(&a) - state_energy(&b)).abs() < 1e-9 * a.kinetic(), "energies differ");
    assert_eq!(a.time_s.to_bits(), b.time_s.to_bits());
}

/// Another material works by changing only the data: ice (r = 0.6 µm, γ = 0.19 J/m²,
/// E = 7 GPa, ν = 0.25, ρ = 1000 kg/m³). Its head-on threshold matches its own JKR
/// energy balance, as for silicate.
#[test]
fn ice_works_by_changing_only_the_material_data() {
    let mut ice = Material::silicate();
    ice.name = "ice".into();
    ice.surface_energy_j_m2 = 0.19;
    ice.youngs_modulus_pa = 7e9;
    ice.poisson_ratio = 0.25;
    ice.density_kg_m3 = 1000.0;
    ice.critical_rolling_m = 8e-10;
    let d = Derived::new(&ice, TwistModulus::Reduced);
    let u = |y: f64| kernel::jkr::jkr_potential_ratio(y) * d.pair.f_c * d.pair.delta_c;
    let analytic =
        (2.0 * (u(kernel::jkr::Y_BREAK) - u(kernel::jkr::jkr_sqrt_radius_ratio(0.0))) / (d.mass / 2.0)).sqrt();
    let sticks = |v: f64| {
        let mut s = head_on(v, &[], 1e-11);
        s.material = kernel::scene::MaterialSpec::Custom(ice.clone());
        let mut sim = CpuSim::new(&s).unwrap();
        let mut touched = false;
        for _ in 0..20_000 {
            sim.step().unwrap();
            if sim.contact_count() > 0 {
                touched = true;
            } else if touched {
                return false;
            }
        }
        true
    };
    let (mut lo, mut hi) = (0.5 * analytic, 1.5 * analytic);
    assert!(sticks(lo) && !sticks(hi));
    while hi - lo > 1e-4 * lo {
        let mid = 0.5 * (lo + hi);
        if sticks(mid) {
            lo = mid
        } else {
            hi = mid
        }
    }
    let v = 0.5 * (lo + hi);
    close("ice v*", v, analytic, 0.01);
    assert!((analytic - 0.1101).abs() > 0.1, "ice differs from silicate: {analytic}");
}

/// `normal_damping: "constant"`: F = c δ̇, booked c δ̇² dt; the ledger closes.
#[test]
fn constant_normal_damping_books_its_work() {
    let mut s = head_on(0.3, &[Effect::NormalDamping], 1e-10);
    s.normal_damping = kernel::scene::NormalDampingKind::Constant;
    s.normal_damping_c_kg_s = Some(1e-7);
    let mut sim = CpuSim::new(&s).unwrap();
    let out = sim.run(4000, 1, |_| {}).unwrap();
    let last = out.ledger.last().unwrap();
    assert!(last.diss_damping > 0.1 * out.ledger[0].kinetic(), "damping booked {:e}", last.diss_damping);
    assert!(out.energy_error_rel < 0.05, "ledger error {:.3e}", out.energy_error_rel);
}
