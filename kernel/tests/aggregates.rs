//! The aggregate generators (docs/physics.md §9, paper §3) and their structure.

use kernel::aggregate::recipe::Build;
use kernel::aggregate::{bam, cpe, format, Aggregate};
use kernel::builders::equilibrium_distance;
use kernel::{CpuSim, Material};

mod common;

fn consts() -> (f64, f64) {
    let m = Material::silicate();
    (m.radius_m, equilibrium_distance(&m))
}

fn bam_of(p1: f64, p2: f64, migration: bam::Migration, diameter_um: f64, seed: u64) -> Aggregate {
    let (r, d) = consts();
    bam::generate(r, d, bam::BamParams { p1, p2, migration, diameter_m: diameter_um * 1e-6, seed }).0
}

/// Every contact at the equilibrium distance 2r − δ0 (to round-off), and no pair
/// closer than 2r that is not a contact.
fn assert_equilibrium_contacts(agg: &Aggregate) {
    let (r, d_eq) = consts();
    for &(i, j) in &agg.contacts {
        let d = (agg.positions[i as usize] - agg.positions[j as usize]).norm();
        assert!((d - d_eq).abs() < 1e-12 * d_eq, "contact {i}-{j} at {d:e}, d_eq {d_eq:e}");
    }
    let all = kernel::aggregate::contacts_of(&agg.positions, r);
    let mut listed = agg.contacts.clone();
    listed.sort_unstable();
    assert_eq!(all, listed, "a pair closer than 2r is missing from the contacts");
}

/// Interior coordination number: monomers deeper than `depth` below the outer radius.
fn interior_coordination(agg: &Aggregate, depth: f64) -> f64 {
    let s = agg.structure();
    let c = agg.center_of_mass();
    let mut deg = vec![0usize; agg.len()];
    for &(i, j) in &agg.contacts {
        deg[i as usize] += 1;
        deg[j as usize] += 1;
    }
    let inner: Vec<usize> =
        (0..agg.len()).filter(|&k| (agg.positions[k] - c).norm() < s.outer_radius_m - depth).collect();
    assert!(inner.len() > 50, "too few interior monomers");
    inner.iter().map(|&k| deg[k] as f64).sum::<f64>() / inner.len() as f64
}

/// Full hexagonal packing cut to a sphere: the site density of HCP (one site per
/// d³/√2), φ = 0.7405 ((D/2 − r)/(D/2))³ up to the lattice's granularity at the rim,
/// every interior monomer with exactly 12 contacts, the mean n_c rising towards 12.
#[test]
fn cpe_without_extraction_is_a_finite_hcp_sphere() {
    let (r, d) = consts();
    let mut last_nc = 0.0;
    for diameter_um in [20.0, 30.0, 60.0] {
        let dm = diameter_um * 1e-6;
        let agg = cpe::generate(r, d, dm, None, 1);
        let s = agg.structure();
        let cut = 0.5 * dm - r;
        let sites = 4.0 / 3.0 * std::f64::consts::PI * cut.powi(3) / (d.powi(3) / 2f64.sqrt());
        assert!((s.monomers as f64 - sites).abs() < 0.03 * sites, "{} sites, HCP density says {sites:.0}", s.monomers);
        let expected_phi = 0.7405 * (cut / (0.5 * dm)).powi(3);
        assert!(
            (s.filling_factor - expected_phi).abs() < 0.03 * expected_phi,
            "φ {:.4} vs {expected_phi:.4}",
            s.filling_factor
        );
        assert!((interior_coordination(&agg, 3.0 * r) - 12.0).abs() < 1e-12, "interior n_c must be 12");
        assert!(s.coordination_number > last_nc && s.coordination_number < 12.0);
        last_nc = s.coordination_number;
        assert_eq!(s.components, 1);
        assert_equilibrium_contacts(&agg);
    }
    assert!(last_nc > 11.5, "60 µm: n_c {last_nc}");
}

#[test]
fn cpe_extraction_hits_the_target_and_stays_connected() {
    let (r, d) = consts();
    for (diameter_um, phi) in [(20.0, 0.35), (20.0, 0.5), (30.0, 0.45), (30.0, 0.6)] {
        let agg = cpe::generate(r, d, diameter_um * 1e-6, Some(phi), 7);
        let s = agg.structure();
        assert!((s.filling_factor - phi).abs() < 0.01, "{diameter_um} µm target {phi}: φ {:.4}", s.filling_factor);
        assert_eq!(s.components, 1, "one connected body");
        assert_eq!(s.coordination_histogram[0], 0, "a monomer without contact");
        assert_equilibrium_contacts(&agg);
    }
}

/// A target by another φ definition is hit as that definition measures it (the
/// recipe's `filling_factor_definition`), and a centres or gyration φ sits above the
/// outer one for the same aggregate (the surface shell counts less).
#[test]
fn cpe_targets_the_filling_factor_definition_it_is_given() {
    let (r, d) = consts();
    for def in [wire::PhiDefinition::Centres, wire::PhiDefinition::Gyration] {
        let phi = 0.45;
        let agg = cpe::generate_by(r, d, 20e-6, Some(phi), def, 7);
        let s = agg.structure();
        let got = s.filling_factor_by(def);
        assert!((got - phi).abs() < 0.005, "20 µm target {phi} by {def}: {got:.4}");
        assert!(s.filling_factor < got, "outer {:.4} below {def} {got:.4}", s.filling_factor);
        assert_eq!(s.components, 1);
    }
    // Through a recipe, as a sweep's jobs build it.
    let recipe: wire::Recipe = "cpe:d=12,phi=0.4,def=gyration,seed=3".parse().unwrap();
    let agg = kernel::aggregate::recipe::Build::build(&recipe).unwrap();
    assert!((agg.structure().filling_factor_gyration - 0.4).abs() < 0.005);
}

/// BAM1 adds every monomer with two contacts, BAM2 with three (or fewer where no spot
/// exists, counted): the grown aggregate's n_c is exactly what those counts give, → 4
/// and → 6. In the cut sphere's interior it is slightly higher (4.1, 6.2: buried
/// monomers kept collecting contacts from later ones, the last shell did not).
#[test]
fn bam1_and_bam2_coordination_numbers() {
    let (r, d) = consts();
    for (p2, expected) in [(0.0, 4.0), (1.0, 6.0)] {
        let params = bam::BamParams { p1: 1.0, p2, migration: bam::Migration::Random, diameter_m: 24e-6, seed: 11 };
        let (grown, st) = bam::grow(r, d, params, 15e-6);
        let n = grown.len();
        let per_monomer = if p2 == 0.0 { 2 } else { 3 };
        // a monomer that found no 2-spot keeps 1 contact, one that found no 3-spot keeps 2
        let expected_contacts = per_monomer * (n - 1) - st.no_spot_two * (per_monomer - 1) - st.no_spot_three;
        assert_eq!(grown.contacts.len(), expected_contacts, "{st:?}");
        let nc = grown.structure().coordination_number;
        assert!((nc - expected).abs() < 0.02, "grown BAM p2 = {p2}: n_c {nc:.4}");
        let cut = bam_of(1.0, p2, bam::Migration::Random, 24.0, 11);
        let inner = interior_coordination(&cut, 3.0 * r);
        assert!(inner > expected - 0.05 && inner < expected + 0.35, "interior n_c {inner:.3}");
        assert_eq!(cut.structure().components, 1);
        assert_equilibrium_contacts(&cut);
    }
}

/// For the same probabilities, shortest < random < center in φ (paper §3.2).
#[test]
fn migration_kinds_order_the_filling_factor() {
    let phi = |m| bam_of(1.0, 1.0, m, 20.0, 2).structure().filling_factor;
    let (s, r, c) = (phi(bam::Migration::Shortest), phi(bam::Migration::Random), phi(bam::Migration::Center));
    assert!(s < r && r < c, "shortest {s:.3}, random {r:.3}, center {c:.3}");
}

#[test]
fn bam_target_filling_factor_is_hit() {
    let (r, d) = consts();
    for phi in [0.3, 0.42] {
        let (p1, p2) =
            bam::search_probabilities(r, d, phi, wire::PhiDefinition::Outer, bam::Migration::Center, 16e-6, 4, 30e-6)
                .unwrap();
        let got = bam_of(p1, p2, bam::Migration::Center, 16.0, 4).structure().filling_factor;
        assert!((got - phi).abs() < 0.01, "target {phi}: φ {got:.4} with p = ({p1}, {p2})");
    }
    match bam::search_probabilities(r, d, 0.7, wire::PhiDefinition::Outer, bam::Migration::Center, 16e-6, 4, 30e-6) {
        Err((lo, hi)) => assert!(lo < 0.2 && hi > 0.4 && hi < 0.7, "range [{lo}, {hi}]"),
        Ok(p) => panic!("0.7 is out of reach of BAM, got {p:?}"),
    }
}

/// Contacts at the equilibrium distance: the kernel sees no force beyond round-off.
#[test]
fn generated_aggregates_are_relaxed() {
    for agg in [bam_of(1.0, 0.5, bam::Migration::Center, 16.0, 3), {
        let (r, d) = consts();
        cpe::generate(r, d, 16e-6, Some(0.5), 3)
    }] {
        let sim = CpuSim::new(&agg.scene(0.0)).unwrap();
        assert_eq!(sim.contact_count(), agg.contacts.len());
        let f_c = sim.derived.pair.f_c;
        let worst = sim.forces().iter().map(|f| f.norm()).fold(0.0, f64::max);
        assert!(worst < 1e-6 * f_c, "largest force {:.3e} F_c", worst / f_c);
    }
}

#[test]
fn same_seed_same_bytes() {
    let (r, d) = consts();
    let a = format::to_bytes(&bam_of(1.0, 0.3, bam::Migration::Shortest, 12.0, 9));
    let b = format::to_bytes(&bam_of(1.0, 0.3, bam::Migration::Shortest, 12.0, 9));
    let c = format::to_bytes(&bam_of(1.0, 0.3, bam::Migration::Shortest, 12.0, 10));
    assert!(a == b && a != c);
    let x = format::to_bytes(&cpe::generate(r, d, 12e-6, Some(0.4), 9));
    let y = format::to_bytes(&cpe::generate(r, d, 12e-6, Some(0.4), 9));
    assert!(x == y);
}

#[test]
fn file_format_round_trips_and_detects_damage() {
    let agg = bam_of(1.0, 1.0, bam::Migration::Center, 12.0, 1);
    let bytes = format::to_bytes(&agg);
    assert_eq!(format::from_bytes(&bytes).unwrap(), agg);
    let mut flipped = bytes.clone();
    let k = bytes.len() / 2;
    flipped[k] ^= 1;
    assert_eq!(format::from_bytes(&flipped).unwrap_err(), format::FormatError::Checksum);
    // A cut file no longer matches its header's counts (checked before the checksum).
    assert!(matches!(format::from_bytes(&bytes[..bytes.len() - 3]).unwrap_err(), format::FormatError::Truncated(_)));
    assert_eq!(format::from_bytes(b"not an aggregate file").unwrap_err(), format::FormatError::Magic);
    let mut v2 = bytes.clone();
    v2[8] = 2;
    assert_eq!(format::from_bytes(&v2).unwrap_err(), format::FormatError::Version(2));
    let json: serde_json::Value = serde_json::from_str(&format::to_json(&agg)).unwrap();
    assert_eq!(json["positions_m"].as_array().unwrap().len(), agg.len());
    let xyz = format::to_xyz(&agg);
    assert_eq!(xyz.lines().count(), agg.len() + 2);
}

/// Random ballistic deposition (the cake static compaction starts from): φ ≈ 0.15
/// (docs/physics.md §11). Measured in the bulk, away from floor, sides and the rough top:
/// 0.170 (20 µm box), 0.164 (40 µm), 0.161 (60 µm), approaching the literature's 0.15
/// slowly; every monomer touches the floor or an earlier one at 2r − δ0.
#[test]
fn rbd_cake_has_the_known_filling_factor() {
    let (r, d) = consts();
    let side = 30e-6;
    let cake = kernel::aggregate::rbd::rbd_cake(r, d, side, side, 1);
    let (z0, z1, x0, x1) = (8.0 * r, 0.5 * side, 8.0 * r, side - 8.0 * r);
    let inside = cake.iter().filter(|p| p.z > z0 && p.z < z1 && p.x > x0 && p.x < x1 && p.y > x0 && p.y < x1).count();
    let phi = inside as f64 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3) / ((x1 - x0).powi(2) * (z1 - z0));
    assert!((phi - 0.15).abs() < 0.02, "RBD bulk φ {phi:.4}");
    for &(i, j) in &kernel::aggregate::contacts_of(&cake, r) {
        let dist = (cake[i as usize] - cake[j as usize]).norm();
        assert!((dist - d).abs() < 1e-9 * r, "RBD contact at {dist:e}");
    }
    let again = kernel::aggregate::rbd::rbd_cake(r, d, side, side, 1);
    assert_eq!(cake, again, "seeded");
}

const GYRATION: wire::PhiDefinition = wire::PhiDefinition::Gyration;

/// An SC recipe by gyration φ (the definition nearest the material's density φ_core).
fn sc_recipe(diameter_um: f64, phi: f64, seed: u64) -> kernel::aggregate::recipe::Recipe {
    kernel::aggregate::recipe::Recipe::sc(diameter_um, phi, GYRATION, seed)
}

/// Static compaction (paper §3.3): the compacted cake's φ by the recipe's definition,
/// of the sphere the cut would give, reaches the target (to the one-chunk overshoot,
/// < 0.01), and after relaxation and the walls' removal the cut aggregate (the sphere,
/// of those about points within r of the box centre, nearest the target) has it within
/// 0.01, and φ_core has not moved by more — no elastic expansion. (Held for the builds
/// below; `bench structure` met one 10 µm target only to 0.021, the compaction having
/// gone too far: docs/aggregates.md.) The cut sphere is one body, every monomer touches
/// another, and, simulated alone from rest for 6 µs, it neither expands nor falls
/// apart. `generate` reports each stage.
fn check_static_compaction(diameter_um: f64, phi: f64, def: wire::PhiDefinition) {
    check_static_compaction_on(&kernel::Backend::Cpu, diameter_um, phi, def);
}

/// Static compaction on `backend` meets the structure tests (the stability check after
/// release runs on the CPU).
fn check_static_compaction_on(
    backend: &kernel::Backend,
    diameter_um: f64,
    phi: f64,
    def: wire::PhiDefinition,
) -> Aggregate {
    use kernel::aggregate::sc::Stage;
    let mut stages: Vec<Stage> = Vec::new();
    let agg = kernel::aggregate::recipe::Recipe::sc(diameter_um, phi, def, 1)
        .build_on(backend, &mut |p| {
            if stages.last() != Some(&p.stage) {
                stages.push(p.stage);
            }
            true
        })
        .unwrap();
    assert_eq!(stages, [Stage::Compaction, Stage::Relaxation, Stage::Release], "progress of every stage");
    let p = &agg.provenance.parameters;
    let get = |k: &str| p[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {p}"));
    let (compacted, relaxed, released) =
        (get("filling_factor_compacted"), get("filling_factor_relaxed"), get("filling_factor_released"));
    eprintln!(
        "sc {diameter_um} µm {def} φ {phi}: compacted {compacted:.4}, relaxed {relaxed:.4}, released {released:.4}; {p}"
    );
    assert_eq!(p["filling_factor_definition"], def.name());
    assert!(compacted >= phi && compacted < phi + 0.01, "compacted to {compacted}");
    assert!((released - phi).abs() <= 0.01, "released at {released}, target {phi}");
    assert!((released - compacted).abs() <= 0.01, "expanded from {compacted} to {released}");
    // No elastic expansion of the material itself: φ_core, the monomers' volume inside the
    // sphere about the box centre, which does not move with the rim the cut holds
    // (measured: within 0.005 from compaction to release on the CPU and every GPU mode).
    let (core_compacted, core_released) = (get("filling_factor_core_compacted"), get("filling_factor_core_released"));
    assert!((core_released - core_compacted).abs() <= 0.01, "φ_core {core_compacted} -> {core_released}");
    let offset = p["cut_offset_m"].as_array().expect("the cut's offset");
    assert!(offset.iter().all(|x| x.as_f64().unwrap().abs() <= agg.monomer_radius_m), "cut at {offset:?}");
    assert!(get("rbd_filling_factor") < 0.2, "the cake starts as RBD");
    let s = agg.structure();
    assert_eq!(s.filling_factor_by(def), released, "the provenance's φ is the aggregate's");
    assert_eq!(s.components, 1);
    assert_eq!(s.coordination_histogram[0], 0, "a monomer without contact");
    assert_eq!(agg.provenance.method, "sc");
    // The cut sphere: centres within D/2, so N r³/(D/2)³ is the material's φ in that
    // sphere (`filling_factor_core_cut`, about the chosen centre), less the pieces the
    // cut severs at the rim (measured at 6 µm before SC took a definition: 0.520 for a
    // core of 0.547, 0.256 for 0.302, where more of the loose rim falls off); more than
    // a quarter lost is refused.
    let (nominal, core) = (get("filling_factor_nominal"), get("filling_factor_core_cut"));
    assert!(nominal <= core + 0.02 && nominal > 0.7 * core, "nominal {nominal}, core {core}");
    // Alone, from rest: the aggregate holds together and keeps its size.
    let mut scene = agg.scene(0.0);
    scene.dt_s = 3e-10;
    let mut sim = CpuSim::new(&scene).unwrap();
    for _ in 0..20_000 {
        sim.step().unwrap();
    }
    let mut after = agg.clone();
    after.positions = sim.positions().to_vec();
    after.contacts = sim.contact_pairs().into_iter().map(|(i, j)| (i as u32, j as u32)).collect();
    let (s0, s1) = (agg.structure(), after.structure());
    assert_eq!(s1.components, 1, "fell apart");
    assert!(
        (s1.filling_factor_gyration - s0.filling_factor_gyration).abs() < 0.01,
        "gyration φ {} -> {}",
        s0.filling_factor_gyration,
        s1.filling_factor_gyration
    );
    agg
}

/// Static compaction on the GPU backend (issue 18), full size, in every mode: the same
/// structure tests as on the CPU, and the provenance names the engine. About 5.5 min
/// per mode on lavapipe (190,000–230,000 steps of a 387-monomer cake):
/// `scripts/slow-validations.sh`; CI runs the first stage against the CPU's (next test).
#[test]
#[ignore = "slow validation (about 17 minutes on lavapipe): scripts/slow-validations.sh"]
fn static_compaction_on_the_gpu_meets_the_cpu_structure_tests() {
    use kernel::gpu::Precision;
    let gpu = open_gpu();
    for precision in Precision::ALL.into_iter().filter(|p| gpu.supports(*p)) {
        let t0 = std::time::Instant::now();
        let backend = kernel::Backend::Gpu { gpu: gpu.clone(), precision };
        let agg = check_static_compaction_on(&backend, 6.0, 0.5, GYRATION);
        let engine = &agg.provenance.parameters["engine"];
        assert_eq!(engine["backend"], "gpu", "{engine}");
        assert_eq!(engine["precision"], precision.name(), "{engine}");
        eprintln!("sc on the gpu ({precision}): {} monomers in {:.1} s", agg.len(), t0.elapsed().as_secs_f64());
    }
}

fn open_gpu() -> kernel::gpu::Gpu {
    common::lavapipe_inline();
    kernel::gpu::Gpu::open(std::env::var("BOUNCEMAP_ADAPTER").ok().as_deref())
        .expect("a Vulkan adapter (CI installs Mesa's lavapipe)")
}

/// Static compaction on the GPU (issue 18) reports its progress as on the CPU and stops
/// when asked: the first 4,000 steps of compaction of the same cake on the CPU and on
/// the GPU in every mode, φ_core at each report (every 200 steps; it moves by 5e-4 as
/// the cake settles) compared: f64 to 1e-12 (measured 1.2e-15: summation order only),
/// mixed and f32 to 1e-5 (measured 7e-8 and 8e-7 on lavapipe, before SC took a
/// definition).
#[test]
fn static_compaction_on_the_gpu_reports_and_stops_as_on_the_cpu() {
    let gpu = open_gpu();
    let trace = |backend: &kernel::Backend| {
        let mut phis = Vec::new();
        let r = sc_recipe(6.0, 0.5, 1).build_on(backend, &mut |p| {
            assert_eq!(p.stage, kernel::aggregate::sc::Stage::Compaction);
            phis.push((p.total_steps, p.filling_factor_core));
            phis.len() < 20
        });
        assert!(matches!(r, Err(kernel::KernelError::Stopped)), "{:?}", r.map(|a| a.len()));
        phis
    };
    let cpu = trace(&kernel::Backend::Cpu);
    assert_eq!(cpu.len(), 20);
    // The cake settles as the walls close in (they reach it later): φ_core moves.
    assert!((cpu[19].1 - cpu[0].1).abs() > 1e-5, "the cake stands still: {cpu:?}");
    for precision in kernel::gpu::Precision::ALL.into_iter().filter(|p| gpu.supports(*p)) {
        let got = trace(&kernel::Backend::Gpu { gpu: gpu.clone(), precision });
        let tol = if precision == kernel::gpu::Precision::F64 { 1e-12 } else { 1e-5 };
        let worst = cpu.iter().zip(&got).map(|(a, b)| (a.1 - b.1).abs()).fold(0.0, f64::max);
        eprintln!("sc on the gpu ({precision}): φ_core {:.6} at step {}, worst |Δφ| {worst:.2e}", got[19].1, got[19].0);
        assert_eq!(cpu.iter().map(|p| p.0).collect::<Vec<_>>(), got.iter().map(|p| p.0).collect::<Vec<_>>());
        assert!(worst <= tol, "{precision}: φ_core differs by {worst:e}");
    }
}

/// Near the upper limit (gyration φ 0.5, φ_core ≈ 0.53) at the smallest useful size;
/// about a minute. Lower targets: `static_compaction_over_the_range` (ignored: slow), and
/// `bench structure`.
/// Then the same build stopped in each stage, checkpointed through JSON and resumed
/// (issue 18: a pre-empted build resumes instead of starting over): it gives the bytes
/// of the one never stopped, and resumes where it stopped (its step count goes on).
#[test]
fn static_compaction_at_05_keeps_its_filling_factor_and_resumes_bit_for_bit() {
    use kernel::aggregate::sc::{Checkpoint, Compaction, Stage};
    let whole = check_static_compaction_on(&kernel::Backend::Cpu, 6.0, 0.5, GYRATION);
    let recipe = sc_recipe(6.0, 0.5, 1);
    let backend = kernel::Backend::Cpu;
    let mut build = recipe.compaction(&backend).unwrap();
    // Stop at the 3rd check of each stage.
    let mut seen: Vec<(Stage, u64)> = Vec::new();
    let mut resumed_at = Vec::new();
    let agg = loop {
        let r = build.run(&mut |p| {
            let n = seen.iter().filter(|s| s.0 == p.stage).count();
            seen.push((p.stage, p.total_steps));
            n != 2
        });
        match r {
            Ok(agg) => break agg,
            Err(kernel::KernelError::Stopped) => {
                let step = build.step();
                let json = serde_json::to_vec(&build.checkpoint().unwrap()).unwrap();
                let cp: Checkpoint = serde_json::from_slice(&json).unwrap();
                build = Compaction::resume_on(&backend, cp).unwrap();
                assert_eq!(build.step(), step, "resumed where it stopped");
                resumed_at.push((build.books().stage, step, json.len()));
            }
            Err(e) => panic!("{e}"),
        }
    };
    eprintln!("resumed at (stage, step, checkpoint bytes) {resumed_at:?}");
    let stages: Vec<Stage> = resumed_at.iter().map(|r| r.0).collect();
    assert_eq!(stages, [Stage::Compaction, Stage::Relaxation, Stage::Release]);
    assert!(format::to_bytes(&agg) == format::to_bytes(&whole), "the resumed build differs");
}

/// Static compaction targets the definition it is given (issue 16): by the outer radius
/// the cut aggregate has the target's outer φ, while its material is much denser (the
/// rough rim: φ_core ≈ φ_outer ((R + r)/R)³, 1.42× at 10 µm), and it meets the same
/// structure tests. At 10 µm (290 monomers; about 90 s). The outer φ of a small cut is
/// set by its farthest monomer: between the end of the compaction and the release the
/// sphere about the box centre fell 0.3509 → 0.3425 here (0.3036 → 0.2719 at 6 µm,
/// while φ_core moved 0.547 → 0.543); the final cut, the nearest of the shifted
/// spheres, has 0.3500 (0.3000 at 6 µm).
#[test]
fn static_compaction_by_the_outer_radius_hits_the_outer_filling_factor() {
    let agg = check_static_compaction_on(&kernel::Backend::Cpu, 10.0, 0.35, wire::PhiDefinition::Outer);
    let s = agg.structure();
    let core = agg.provenance.parameters["filling_factor_core_released"].as_f64().unwrap();
    eprintln!(
        "outer {:.4}, gyration {:.4}, centres {:.4}, core {core:.4}",
        s.filling_factor, s.filling_factor_gyration, s.filling_factor_centres
    );
    assert!(core > 1.3 * s.filling_factor && core < 1.6 * s.filling_factor, "core {core}");
    assert!(s.filling_factor_gyration > 1.3 * s.filling_factor);
}

#[test]
#[ignore = "slow validation (about 4 minutes): scripts/slow-validations.sh"]
fn static_compaction_over_the_range() {
    for phi in [0.35, 0.45, 0.55] {
        check_static_compaction(6.0, phi, GYRATION);
    }
    check_static_compaction(6.0, 0.45, wire::PhiDefinition::Centres);
    // A 6 µm sphere of a φ 0.25 cake keeps 11 of its 30 monomers in one piece: refused.
    match sc_recipe(6.0, 0.25, 1).build() {
        Err(kernel::KernelError::Invalid { field, message }) => {
            assert_eq!(field, "diameter_um");
            assert!(message.contains("falls apart"), "{message}");
        }
        other => panic!("accepted: {:?}", other.map(|a| a.len())),
    }
}

/// A progress callback that says stop ends the build at once.
#[test]
fn static_compaction_stops_when_asked() {
    let mut calls = 0;
    let r = sc_recipe(6.0, 0.5, 1).build_with_progress(&mut |_| {
        calls += 1;
        calls < 3
    });
    assert!(matches!(r, Err(kernel::KernelError::Stopped)), "{:?}", r.map(|a| a.len()));
    assert_eq!(calls, 3);
}

/// Targets outside [0.2, 0.58] (by gyration or centres; by the outer radius times the
/// rim's (R/(R + r))³, 0.579 at 6 µm) and BAM-only arguments are refused by field, at
/// once.
#[test]
fn static_compaction_refuses_bad_arguments() {
    let err = |r: kernel::aggregate::recipe::Recipe| match r.build() {
        Err(kernel::KernelError::Invalid { field, message }) => format!("{field}: {message}"),
        other => panic!("accepted: {:?}", other.map(|a| a.len())),
    };
    let high = err(sc_recipe(6.0, 0.6, 1));
    assert!(high.starts_with("filling_factor") && high.contains("[0.200, 0.580]"), "{high}");
    let low = err(sc_recipe(6.0, 0.15, 1));
    assert!(low.starts_with("filling_factor") && low.contains("[0.200, 0.580]"), "{low}");
    let outer = err(kernel::aggregate::recipe::Recipe::sc(6.0, 0.4, wire::PhiDefinition::Outer, 1));
    assert!(outer.starts_with("filling_factor") && outer.contains("by outer φ"), "{outer}");
    assert!(outer.contains("allowed [0.116, 0.336]"), "{outer}");
    let mut none = sc_recipe(6.0, 0.3, 1);
    none.filling_factor = None;
    assert!(err(none).starts_with("filling_factor"));
    let mut probs = sc_recipe(6.0, 0.3, 1);
    probs.migration_probabilities = Some(vec![1.0, 0.0]);
    assert!(err(probs).starts_with("migration_probabilities"));
}
