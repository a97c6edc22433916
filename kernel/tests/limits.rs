//! The material limits the coordinator checks sweeps against (`wire::limits`, the
//! derived quantities of `wire::provenance::Material`) are the kernel's own: recomputed
//! here from the material model and the CPE generator, for every built-in material.

use kernel::aggregate::cpe;
use kernel::builders::equilibrium_distance;
use kernel::{Derived, Material};
use wire::limits;

#[test]
fn the_wire_limits_are_the_material_models() {
    for b in wire::vocab::SweepMaterial::ALL {
        let m = b.material();
        let d = Derived::new(&m, Default::default());
        let g = limits::Grain::of(&m);
        assert_eq!(g.radius_m, m.radius_m, "{b}");
        assert_eq!(g.dnn_m, equilibrium_distance(&m), "{b}");
        assert_eq!(m.equilibrium_distance_m(), equilibrium_distance(&m), "{b}");
        assert_eq!(m.max_dt_s(), d.max_dt_s(), "{b}");
        assert_eq!(m.monomer_mass_kg(), d.mass, "{b}");
        assert!(m.default_dt_s() <= m.max_dt_s(), "{b}");
    }
    // The paper's numbers: silicate's step limit and default; ice's (docs/physics.md).
    let (si, ice) = (Material::silicate(), Material::ice());
    assert!((si.max_dt_s() - 3.9167e-10).abs() < 1e-14, "{}", si.max_dt_s());
    assert_eq!(si.default_dt_s(), wire::sweep::DEFAULT_DT_S);
    assert!((ice.max_dt_s() - 7.23e-11).abs() < 0.01e-11, "{}", ice.max_dt_s());
    assert!((ice.default_dt_s() / ice.max_dt_s() - si.default_dt_s() / si.max_dt_s()).abs() < 1e-12);
}

/// An ice CPE's lattice is ice's: the packing bounds the coordinator computes are those
/// of the aggregate the kernel builds from an ice recipe, which records its material.
#[test]
fn an_ice_recipe_builds_in_ice() {
    use kernel::aggregate::recipe::Build;
    let m = Material::ice();
    let g = limits::Grain::of(&m);
    for d in [1.0, 2.0, 3.0] {
        let full = cpe::generate(m.radius_m, equilibrium_distance(&m), d * 1e-6, None, 1);
        assert_eq!(limits::cpe_max_filling_factor(g, d), full.structure().filling_factor, "{d} µm");
        assert_eq!(limits::cpe_full_count(g, d), full.len(), "{d} µm");
    }
    let r: wire::Recipe = "cpe:d=2,phi=0.4,material=ice".parse().unwrap();
    let a = r.build().unwrap();
    assert_eq!((a.material.clone(), a.monomer_radius_m), (m.clone(), m.radius_m));
    assert!((a.structure().filling_factor - 0.4).abs() < 0.02, "{}", a.structure().filling_factor);
    // Written and read back, the file keeps its material; silicate's bytes name none.
    let bytes = kernel::aggregate::format::to_bytes(&a);
    assert_eq!(kernel::aggregate::format::from_bytes(&bytes).unwrap(), a);
    let si = "cpe:d=6,phi=0.4".parse::<wire::Recipe>().unwrap().build().unwrap();
    let text = String::from_utf8_lossy(&kernel::aggregate::format::to_bytes(&si)).to_string();
    assert!(!text.contains("material"), "a silicate file records no material");
    // An ice and a silicate body do not collide.
    let Err(e) = kernel::collision::prepare(&a, &si, &kernel::collision::CollisionSpec::head_on(1.0)) else {
        panic!("an ice and a silicate body were prepared to collide")
    };
    assert!(e.to_string().contains("projectile is of ice and the target of silicate"), "{e}");
}

/// The packing limit counted without building an aggregate equals the filling factor
/// of the full CPE aggregate, bit for bit; for 30 µm it is the 0.6575 the paper's
/// φ axis (to 0.68) overshoots.
#[test]
fn the_cpe_packing_limit_is_the_full_aggregates_filling_factor() {
    let m = Material::silicate();
    for d in [3.0, 5.0, 8.0, 12.5, 30.0] {
        let full = cpe::generate(m.radius_m, equilibrium_distance(&m), d * 1e-6, None, 1);
        let phi = if full.is_empty() { 0.0 } else { full.structure().filling_factor };
        assert_eq!(limits::cpe_max_filling_factor(limits::Grain::silicate(), d), phi, "{d} µm");
    }
    assert!((limits::cpe_max_filling_factor(limits::Grain::silicate(), 30.0) - 0.6575).abs() < 1e-4);
}

/// The packing limit by each φ definition is the full CPE aggregate's φ by that
/// definition; by centres a 30 µm CPE reaches the paper's 0.68 (0.743: about the bulk
/// packing's 0.7405, as the paper's "φ ≈ 0.74" for its uncut aggregates), by outer radius
/// it cannot.
#[test]
fn the_cpe_packing_limit_by_each_definition_is_the_full_aggregates() {
    let m = Material::silicate();
    for d in [5.0, 8.0, 30.0] {
        let s = cpe::generate(m.radius_m, equilibrium_distance(&m), d * 1e-6, None, 1).structure();
        for def in wire::PhiDefinition::ALL.iter().copied() {
            let (want, got) =
                (s.filling_factor_by(def), limits::cpe_max_filling_factor_by(limits::Grain::silicate(), d, def));
            assert!((want - got).abs() < 1e-12 * want, "{d} µm by {def}: {got} vs the aggregate's {want}");
        }
    }
    let at30 = |def| limits::cpe_max_filling_factor_by(limits::Grain::silicate(), 30.0, def);
    let c = at30(wire::PhiDefinition::Centres);
    assert!(
        c > 0.68 && (c - 0.7405).abs() < 0.01,
        "centres at 30 µm: {c}; gyration {}",
        at30(wire::PhiDefinition::Gyration)
    );
    assert!(at30(wire::PhiDefinition::Outer) < 0.68);
}

/// The kernel's ledger row is the wire's (so its columns are `wire::ledger::COLUMNS`,
/// tested in `wire`): a row the kernel records is the type the coordinator validates.
#[test]
fn the_kernels_ledger_row_is_the_wire_type() {
    let row: kernel::ledger::LedgerRow = serde_json::from_str(
        r#"{"step":1,"time_s":0,"e_kin":0,"e_rot":0,"u_normal":0,"u_roll":0,"u_slide":0,"u_twist":0,
            "diss_contact":0,"diss_rolling":0,"diss_sliding":0,"diss_twisting":0,"diss_damping":0,
            "diss_wall":0,"diss_viscous":0,"work_wall":0,"e_total":0,"contacts":0}"#,
    )
    .unwrap();
    let same: wire::ledger::LedgerRow = row.clone();
    assert_eq!(same, row);
}

/// The sparsest CPE the coordinator accepts (`wire::limits::cpe_min_filling_factor_by`)
/// is where the generator's count keeps two monomers; below it, and where what is kept
/// falls apart into pieces of one, the recipe is refused by name (4 µm at φ 0.01 wrote
/// an aggregate of none, and the job died as a lease expiry).
#[test]
fn a_cpe_too_sparse_to_hold_together_is_refused() {
    use kernel::aggregate::recipe::Build;
    let recipe = |d: f64, phi: f64| wire::Recipe {
        method: wire::Method::Cpe,
        diameter_um: d,
        filling_factor: Some(phi),
        seed: 1,
        migration: Default::default(),
        migration_probabilities: None,
        filling_factor_definition: Default::default(),
        material: Material::silicate(),
    };
    let g = limits::Grain::silicate();
    let min = limits::cpe_min_filling_factor_by(g, 4.0, Default::default());
    assert!(limits::cpe_monomers(g, 4.0, min * 1.0001, Default::default()) >= 2);
    assert!(limits::cpe_monomers(g, 4.0, min * 0.99, Default::default()) < 2);
    for phi in [0.01, min * 0.9, min * 1.0001] {
        let e = recipe(4.0, phi).build().unwrap_err().to_string();
        assert!(e.contains("nothing to collide"), "{phi}: {e}");
    }
    // A usual one still builds.
    assert!(recipe(4.0, 0.3).build().unwrap().len() > 2);
}

/// `wire::limits::bam_reach`, the table submission checks BAM targets against, holds the
/// generator's own reachable range (its probe's φ at s = 0 and s = 2) for seeds it was
/// not measured on too, within the margin it is let through with.
#[test]
fn the_bam_reach_table_holds_the_generators_range() {
    let m = Material::silicate();
    let r = m.radius_m;
    let d_eq = equilibrium_distance(&m);
    for (migration, diameter_um) in [(wire::Migration::Center, 10.0), (wire::Migration::Shortest, 6.0)] {
        for seed in [7, 11] {
            let def = wire::PhiDefinition::Outer;
            // A target no aggregate has: the search answers the probe's range.
            let got = kernel::aggregate::bam::search_probabilities(
                r,
                d_eq,
                0.99,
                def,
                migration,
                diameter_um * 1e-6,
                seed,
                30e-6,
            );
            let (lo, hi) = got.expect_err("0.99 is out of reach");
            let (tlo, thi) = limits::bam_reach(limits::Grain::silicate(), migration, def, diameter_um);
            let margin = limits::BAM_REACH_MARGIN;
            assert!(
                lo >= tlo - margin && hi <= thi + margin,
                "{migration} {diameter_um} µm seed {seed}: [{lo}, {hi}] against [{tlo}, {thi}]"
            );
        }
    }
}
