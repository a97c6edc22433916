//! The silicate limits the coordinator checks sweeps against (`wire::limits`) are the
//! kernel's own: recomputed here from the material model and the CPE generator.

use kernel::aggregate::cpe;
use kernel::builders::equilibrium_distance;
use kernel::{Derived, Material};
use wire::limits;

#[test]
fn the_wire_constants_are_the_material_models() {
    let m = Material::silicate();
    assert_eq!(limits::SILICATE_RADIUS_M, m.radius_m);
    assert_eq!(limits::SILICATE_EQUILIBRIUM_DISTANCE_M, equilibrium_distance(&m));
    assert_eq!(limits::SILICATE_MAX_DT_S, Derived::new(&m, Default::default()).max_dt_s());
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
        assert_eq!(limits::cpe_max_filling_factor(d), phi, "{d} µm");
    }
    assert!((limits::cpe_max_filling_factor(30.0) - 0.6575).abs() < 1e-4);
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
            let (want, got) = (s.filling_factor_by(def), limits::cpe_max_filling_factor_by(d, def));
            assert!((want - got).abs() < 1e-12 * want, "{d} µm by {def}: {got} vs the aggregate's {want}");
        }
    }
    let at30 = |def| limits::cpe_max_filling_factor_by(30.0, def);
    let c = at30(wire::PhiDefinition::Centres);
    assert!(
        c > 0.68 && (c - 0.7405).abs() < 0.01,
        "centres at 30 µm: {c}; gyration {}",
        at30(wire::PhiDefinition::Gyration)
    );
    assert!(at30(wire::PhiDefinition::Outer) < 0.68);
}
