//! Building the aggregate a recipe names. The recipe (`wire::Recipe`: method, size,
//! filling factor or migration probabilities, seed; its generator-spec grammar) is
//! shared with the coordinator; the same recipe gives the same aggregate, byte for
//! byte, on every machine.

use super::{bam, cpe, sc, Aggregate};
use crate::builders::equilibrium_distance;
use crate::{Backend, KernelError, Material};
pub use wire::sweep::MAX_DIAMETER_UM;
pub use wire::{Method, Recipe};

fn bad(field: &str, message: String) -> KernelError {
    KernelError::invalid(field, message)
}

/// Building a recipe's aggregate (the recipe itself is `wire::Recipe`, shared with the
/// coordinator).
pub trait Build {
    /// Build the aggregate. Errors name the recipe's field (`diameter_um`,
    /// `filling_factor`, `migration_probabilities`) and the allowed range.
    fn build(&self) -> Result<Aggregate, KernelError>;
    /// `build`, reporting the stages of static compaction as it goes (the other
    /// methods take seconds and report nothing); the callback returns false to stop.
    fn build_with_progress(&self, progress: &mut dyn FnMut(&sc::Progress) -> bool) -> Result<Aggregate, KernelError> {
        self.build_on(&Backend::Cpu, progress)
    }
    /// `build_with_progress` with static compaction's simulation on `backend` (the other
    /// methods are geometry, on the CPU whatever the backend).
    fn build_on(
        &self,
        backend: &Backend,
        progress: &mut dyn FnMut(&sc::Progress) -> bool,
    ) -> Result<Aggregate, KernelError>;
    /// A static compaction's build that can stop and resume (`sc::Compaction`), after the
    /// same checks as `build`; other methods are refused (they take seconds and have no
    /// state to keep).
    fn compaction(&self, backend: &Backend) -> Result<sc::Compaction, KernelError>;
}

/// The checks every method shares: the material, the monomer radius, d_eq and the
/// diameter (m).
fn checked_size(recipe: &Recipe) -> Result<(f64, f64, f64), KernelError> {
    if !(recipe.diameter_um.is_finite() && recipe.diameter_um > 0.0 && recipe.diameter_um <= MAX_DIAMETER_UM) {
        return Err(bad("diameter_um", format!("must lie in (0, {MAX_DIAMETER_UM}], got {}", recipe.diameter_um)));
    }
    let m: &Material = &recipe.material;
    m.validate().map_err(|(f, e)| bad(&f, e))?;
    let (r, d_eq) = (m.radius_m, equilibrium_distance(m));
    let diameter_m = recipe.diameter_um * 1e-6;
    if diameter_m < 4.0 * r {
        return Err(bad(
            "diameter_um",
            format!("{} is smaller than two monomers ({} µm)", recipe.diameter_um, 4.0 * r * 1e6),
        ));
    }
    if let Some(phi) = recipe.filling_factor {
        if !(phi.is_finite() && phi > 0.0 && phi < 1.0) {
            return Err(bad("filling_factor", format!("must lie in (0, 1), got {phi}")));
        }
    }
    Ok((r, d_eq, diameter_m))
}

impl Build for Recipe {
    fn build(&self) -> Result<Aggregate, KernelError> {
        self.build_with_progress(&mut |_| true)
    }

    fn build_on(
        &self,
        backend: &Backend,
        progress: &mut dyn FnMut(&sc::Progress) -> bool,
    ) -> Result<Aggregate, KernelError> {
        // The generators are geometry in the material's radius and lattice; the
        // aggregate records the material (static compaction's simulation runs in it).
        let mut agg = build_in_material(self, backend, progress)?;
        agg.material = self.material.clone();
        Ok(agg)
    }

    fn compaction(&self, backend: &Backend) -> Result<sc::Compaction, KernelError> {
        sc_compaction(self, backend)
    }
}

/// The build in the recipe's material before the aggregate is stamped with it.
fn build_in_material(
    recipe: &Recipe,
    backend: &Backend,
    progress: &mut dyn FnMut(&sc::Progress) -> bool,
) -> Result<Aggregate, KernelError> {
    let (r, d_eq, diameter_m) = checked_size(recipe)?;
    let g = wire::limits::Grain::of(&recipe.material);
    match recipe.method {
        Method::Cpe => {
            if recipe.migration_probabilities.is_some() {
                return Err(bad("migration_probabilities", "apply to bam only".into()));
            }
            let def = recipe.filling_factor_definition;
            let max_phi = wire::limits::cpe_max_filling_factor_by(g, recipe.diameter_um, def);
            match recipe.filling_factor {
                None => Ok(cpe::generate(r, d_eq, diameter_m, None, recipe.seed)),
                Some(phi) if phi > max_phi => Err(bad(
                    "filling_factor",
                    format!(
                        "{phi} exceeds the full hexagonal packing of a {} µm sphere ({max_phi:.4} by {def} φ); allowed (0, {max_phi:.4}]",
                        recipe.diameter_um
                    ),
                )),
                Some(phi) if phi < wire::limits::cpe_min_filling_factor_by(g, recipe.diameter_um, def) => Err(bad(
                    "filling_factor",
                    wire::limits::cpe_too_sparse(g, recipe.diameter_um, phi, def),
                )),
                Some(phi) => {
                    // Sparse packings fall apart as monomers are taken out: the
                    // largest connected piece kept may be one monomer or none.
                    let a = cpe::generate_by(r, d_eq, diameter_m, Some(phi), def, recipe.seed);
                    if a.len() < 2 {
                        return Err(bad(
                            "filling_factor",
                            format!(
                                "{phi}: taking a {} µm CPE sphere's monomers out to this φ left {} connected \
                                 (the rest fell apart): nothing to collide; give a denser filling factor",
                                recipe.diameter_um,
                                a.len()
                            ),
                        ));
                    }
                    Ok(a)
                }
            }
        }
        Method::Bam => {
            let (p1, p2) = match (&recipe.migration_probabilities, recipe.filling_factor) {
                (Some(_), Some(_)) => {
                    return Err(bad(
                        "filling_factor",
                        "filling_factor and migration_probabilities are alternatives: give one".into(),
                    ))
                }
                (None, None) => {
                    return Err(bad(
                        "filling_factor",
                        "bam needs filling_factor or migration_probabilities P1,P2".into(),
                    ))
                }
                (Some(p), None) => {
                    if p.len() != 2 || p.iter().any(|x| !(0.0..=1.0).contains(x)) {
                        return Err(bad(
                            "migration_probabilities",
                            format!("must be two numbers in [0, 1], got {p:?}"),
                        ));
                    }
                    (p[0], p[1])
                }
                (None, Some(phi)) => {
                    let def = recipe.filling_factor_definition;
                    // The search's probe: at most 30 µm of silicate, as many monomer
                    // radii in another material (5 µm of ice), the size BAM's reach
                    // was measured at (`wire::limits::bam_reach`). Silicate's is
                    // exactly 30e-6 m (r / r is 1).
                    let probe_m = 30e-6 * (r / Material::silicate().radius_m);
                    match bam::search_probabilities(
                        r,
                        d_eq,
                        phi,
                        def,
                        recipe.migration,
                        diameter_m,
                        recipe.seed,
                        probe_m,
                    ) {
                        Ok(p) => p,
                        Err((lo, hi)) => {
                            return Err(bad("filling_factor", bam_out_of_reach(phi, def, recipe.migration, (lo, hi))))
                        }
                    }
                }
            };
            let params = bam::BamParams { p1, p2, migration: recipe.migration, diameter_m, seed: recipe.seed };
            let (mut agg, _) = bam::generate(r, d_eq, params);
            if let Some(phi) = recipe.filling_factor {
                agg.provenance.parameters["filling_factor_target"] = serde_json::json!(phi);
            }
            Ok(agg)
        }
        Method::Sc => sc_compaction(recipe, backend)?.run(progress),
    }
}

/// A static compaction's build of `recipe`, after the checks every method shares.
fn sc_compaction(recipe: &Recipe, backend: &Backend) -> Result<sc::Compaction, KernelError> {
    let (r, _, diameter_m) = checked_size(recipe)?;
    if recipe.method != Method::Sc {
        return Err(bad("method", format!("{} builds in one go (only sc can stop and resume)", recipe.method)));
    }
    if recipe.migration_probabilities.is_some() {
        return Err(bad("migration_probabilities", "apply to bam only".into()));
    }
    let def = recipe.filling_factor_definition;
    let phi = recipe.filling_factor.ok_or_else(|| bad("filling_factor", "sc needs a filling factor".into()))?;
    let (lo, hi) = sc::filling_factor_range(diameter_m, r, def);
    if phi > hi {
        return Err(bad(
            "filling_factor",
            format!(
                "{phi} by {def} φ is beyond what static compaction can relax (φ_core ≈ {}, near random close packing{}); allowed [{lo:.3}, {hi:.3}]",
                super::rbd::MAX_FILLING_FACTOR,
                if def.is_outer() { ", less the rough rim of the outer radius" } else { "" }
            ),
        ));
    }
    if phi < lo {
        return Err(bad(
            "filling_factor",
            format!("{phi} by {def} φ is below what compaction starts from (an RBD cake is 0.15–0.17); allowed [{lo:.3}, {hi:.3}]"),
        ));
    }
    sc::Compaction::new_on(backend, &recipe.material, diameter_m, phi, def, recipe.seed)
}

/// Why a BAM φ is out of reach: the range migration spans at this size (φ with none, φ
/// with all), in digits enough to show that `phi` is outside it, and what to change. At a
/// few monomers φ does not grow with migration (issue 43: a 3 µm BAM by centres φ said
/// "allowed [2.001, 1.949]", an empty range): that says so and asks for a larger size.
fn bam_out_of_reach(phi: f64, def: wire::PhiDefinition, migration: wire::Migration, (lo, hi): (f64, f64)) -> String {
    if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
        return format!(
            "{phi} by {def} φ cannot be steered at this size: with so few monomers φ does not grow with migration \
             ({lo:.3} with none, {hi:.3} with all); give a larger diameter (BAM steers φ from a few hundred monomers)"
        );
    }
    // Enough digits that the range shown does not appear to hold `phi`.
    let d = (3..=6).find(|d| {
        let r = |x: f64| (x * 10f64.powi(*d)).round() / 10f64.powi(*d);
        !(r(lo) <= phi && phi <= r(hi))
    });
    let d = d.unwrap_or(6) as usize;
    let hint = if phi < lo {
        "; BAM with no migration is the sparsest it builds (CPE goes lower)".to_string()
    } else if migration != wire::Migration::Center {
        "; use center migration for denser aggregates".to_string()
    } else {
        "; CPE or static compaction build denser ones".to_string()
    };
    format!(
        "{phi} by {def} φ is out of reach of {migration} migration at this size: allowed [{lo:.d$}, {hi:.d$}]{hint}"
    )
}

#[cfg(test)]
mod out_of_reach_tests {
    use super::bam_out_of_reach;
    use wire::{Migration, PhiDefinition};

    /// Issue 43: an empty range is never offered, and a range is shown in the digits that
    /// put φ outside it ("allowed [0.250, 0.300]" refused 0.3).
    #[test]
    fn a_bam_target_out_of_reach_names_a_range_that_excludes_it() {
        let few = bam_out_of_reach(0.3, PhiDefinition::Centres, Migration::Shortest, (2.001, 1.949));
        assert!(
            few.contains("cannot be steered") && few.contains("larger diameter") && !few.contains("allowed"),
            "{few}"
        );
        let close = bam_out_of_reach(0.3, PhiDefinition::Outer, Migration::Shortest, (0.25, 0.29962));
        assert!(close.contains("allowed [0.2500, 0.2996]; use center migration"), "{close}");
        let low = bam_out_of_reach(0.1, PhiDefinition::Outer, Migration::Center, (0.14, 0.41));
        assert!(low.contains("allowed [0.140, 0.410]; BAM with no migration is the sparsest"), "{low}");
    }
}
