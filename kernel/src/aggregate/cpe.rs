//! CPE: hexagonal close packing cut to a sphere, random monomers extracted to a target
//! filling factor, then whatever is no longer connected to the main body (paper §3.1).

use super::{contacts_of, Aggregate, Provenance};
use crate::math::V3;
use crate::rng::Rng;

/// HCP sites (ABAB stacking along z, nearest-neighbour distance `dnn`) with centres
/// within `radius` of the origin. The lattice axes are the frame's axes ("aligned").
/// The lattice is `wire::limits::hcp_sites`, which the coordinator's packing limit
/// counts too.
pub fn hcp_sphere(dnn: f64, radius: f64) -> Vec<V3> {
    let mut out = Vec::new();
    wire::limits::hcp_sites(dnn, radius, |p| out.push(V3::from_array(p)));
    out
}

/// A CPE aggregate of outer diameter `diameter_m`; `filling_factor` None keeps the full
/// packing. Reproducible from `seed`. φ by outer radius.
pub fn generate(r: f64, dnn: f64, diameter_m: f64, filling_factor: Option<f64>, seed: u64) -> Aggregate {
    generate_by(r, dnn, diameter_m, filling_factor, wire::PhiDefinition::Outer, seed)
}

/// `generate` with φ by `def` (outer, centres or gyration): the extraction keeps the
/// count that gives that φ as measured.
pub fn generate_by(
    r: f64,
    dnn: f64,
    diameter_m: f64,
    filling_factor: Option<f64>,
    def: wire::PhiDefinition,
    seed: u64,
) -> Aggregate {
    let positions = hcp_sphere(dnn, 0.5 * diameter_m - r);
    let mut agg = Aggregate {
        monomer_radius_m: r,
        material: crate::Material::silicate(),
        contacts: contacts_of(&positions, r),
        positions,
        provenance: Provenance {
            method: "cpe".into(),
            seed,
            diameter_um: diameter_m * 1e6,
            parameters: serde_json::json!({ "filling_factor_target": filling_factor, "filling_factor_definition": def, "orientation": "aligned" }),
        },
    };
    let mut disconnected = 0;
    let mut extracted = 0;
    if let Some(phi) = filling_factor {
        let full = agg.clone();
        // Monomers to keep for φ at the full packing's outer radius (by outer φ, as it
        // always was), or the full packing's count scaled to φ by another definition.
        let st = full.structure();
        let target = if def.is_outer() {
            (phi * (st.outer_radius_m / r).powi(3)).round() as usize
        } else {
            (full.len() as f64 * phi / st.filling_factor_by(def)).round() as usize
        };
        let mut order: Vec<usize> = (0..full.len()).collect();
        Rng::new(seed).shuffle(&mut order);
        let extract = |keep_count: usize| {
            let mut a = full.clone();
            let mut keep = vec![true; a.len()];
            let n_out = a.len().saturating_sub(keep_count);
            for &k in order.iter().take(n_out) {
                keep[k] = false;
            }
            a.keep(&keep);
            let lost = a.keep_largest_component();
            (a, n_out, lost)
        };
        // The measured φ differs from the count's: disconnected monomers leave with the
        // extracted ones and the outer radius moves with the centre of mass. Correct
        // the count a few times (same order, so still reproducible); keep the closest.
        let mut keep_count = target;
        let mut best: Option<(f64, Aggregate, usize, usize)> = None;
        for _ in 0..6 {
            let (a, n_out, lost) = extract(keep_count);
            let got = a.filling_factor_by(def);
            let err = (got - phi).abs();
            if best.as_ref().is_none_or(|b| err < b.0) {
                best = Some((err, a, n_out, lost));
            }
            if err < 0.001 || got <= 0.0 {
                break;
            }
            let next = ((keep_count as f64) * phi / got).round() as usize;
            if next == keep_count || next > full.len() {
                break;
            }
            keep_count = next;
        }
        let (_, a, n_out, lost2) = best.expect("at least one extraction");
        agg = a;
        extracted = n_out;
        disconnected = lost2;
    }
    agg.provenance.parameters["extracted"] = serde_json::json!(extracted);
    agg.provenance.parameters["disconnected_removed"] = serde_json::json!(disconnected);
    agg
}
