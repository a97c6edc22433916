//! A recipe: everything that determines an aggregate (method, size, filling factor or
//! migration probabilities, seed). The same recipe gives the same aggregate, byte for
//! byte, on every machine, so a recipe names a sample (the coordinator keys artifacts
//! by it; the CLI's `generate` and generator specs build through it).

use super::{bam, cpe, sc, Aggregate};
use crate::builders::equilibrium_distance;
use crate::{KernelError, Material};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Hexagonal close packing with random extraction.
    Cpe,
    /// Ballistic aggregation with migration.
    Bam,
    /// Random ballistic deposition cake, static compaction, sphere cut out.
    Sc,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    pub method: Method,
    pub diameter_um: f64,
    #[serde(default)]
    pub filling_factor: Option<f64>,
    pub seed: u64,
    #[serde(default = "shortest")]
    pub migration: bam::Migration,
    #[serde(default)]
    pub migration_probabilities: Option<Vec<f64>>,
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Method, String> {
        match s {
            "cpe" => Ok(Method::Cpe),
            "bam" => Ok(Method::Bam),
            "sc" => Ok(Method::Sc),
            _ => Err(format!("method must be cpe, bam or sc, got {s:?}")),
        }
    }
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Cpe => "cpe",
            Method::Bam => "bam",
            Method::Sc => "sc",
        }
    }
}

/// The generator-spec grammar: `kind:key=value,...` with the keys `d` (or
/// `diameter_um`, required), `phi` (or `filling_factor`), `seed` (default 1),
/// `migration` (default shortest) and `p=P1,P2` (bam's migration probabilities), as in
/// `cpe:d=10,phi=0.55,seed=1` or `bam:d=10,p=1,0.5,migration=center`. Errors name
/// the spec and the key.
impl std::str::FromStr for Recipe {
    type Err = KernelError;
    fn from_str(spec: &str) -> Result<Recipe, KernelError> {
        let err = |m: String| KernelError::invalid("generator spec", format!("{spec:?}: {m}"));
        let (kind, rest) = spec.split_once(':').ok_or_else(|| err("expected kind:key=value,...".into()))?;
        let method: Method = kind.parse().map_err(|_| err("kind must be cpe, bam or sc".into()))?;
        let mut r = Recipe {
            method,
            diameter_um: f64::NAN,
            filling_factor: None,
            seed: 1,
            migration: bam::Migration::Shortest,
            migration_probabilities: None,
        };
        // `p=1,0.5` contains a comma: split on commas, glue a bare number to the previous p.
        let mut items: Vec<String> = Vec::new();
        for part in rest.split(',') {
            if !part.contains('=') && items.last().is_some_and(|l: &String| l.starts_with("p=")) {
                let last = items.last_mut().unwrap();
                last.push(',');
                last.push_str(part);
            } else {
                items.push(part.to_string());
            }
        }
        for item in items {
            let (k, v) = item.split_once('=').ok_or_else(|| err(format!("{item:?} is not key=value")))?;
            let num = |v: &str| v.parse::<f64>().map_err(|_| err(format!("{k}={v} is not a number")));
            match k {
                "d" | "diameter_um" => r.diameter_um = num(v)?,
                "phi" | "filling_factor" => r.filling_factor = Some(num(v)?),
                "seed" => r.seed = v.parse().map_err(|_| err(format!("seed={v} is not a whole number >= 0")))?,
                "migration" => r.migration = v.parse().map_err(err)?,
                "p" => r.migration_probabilities = Some(v.split(',').map(num).collect::<Result<_, _>>()?),
                _ => return Err(err(format!("unknown key {k:?} (d, phi, seed, migration, p)"))),
            }
        }
        if r.diameter_um.is_nan() {
            return Err(err("d (diameter in µm) is required".into()));
        }
        Ok(r)
    }
}

/// The spec that parses back to this recipe.
impl std::fmt::Display for Recipe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:d={}", self.method.name(), self.diameter_um)?;
        if let Some(phi) = self.filling_factor {
            write!(f, ",phi={phi}")?;
        }
        if let Some(p) = &self.migration_probabilities {
            let list: Vec<String> = p.iter().map(|x| x.to_string()).collect();
            write!(f, ",p={}", list.join(","))?;
        }
        if self.method == Method::Bam {
            write!(f, ",migration={}", self.migration.name())?;
        }
        write!(f, ",seed={}", self.seed)
    }
}

fn shortest() -> bam::Migration {
    bam::Migration::Shortest
}

/// The largest diameter a recipe may ask for (µm).
pub const MAX_DIAMETER_UM: f64 = 200.0;

fn bad(field: &str, message: String) -> KernelError {
    KernelError::invalid(field, message)
}

impl Recipe {
    /// A static-compaction recipe (the one method with no further arguments).
    pub fn sc(diameter_um: f64, filling_factor: f64, seed: u64) -> Recipe {
        Recipe {
            method: Method::Sc,
            diameter_um,
            filling_factor: Some(filling_factor),
            seed,
            migration: bam::Migration::Shortest,
            migration_probabilities: None,
        }
    }

    /// Build the aggregate. Errors name the recipe's field (`diameter_um`,
    /// `filling_factor`, `migration_probabilities`) and the allowed range.
    pub fn build(&self) -> Result<Aggregate, KernelError> {
        self.build_with_progress(&mut |_| true)
    }

    /// `build`, reporting the stages of static compaction as it goes (the other
    /// methods take seconds and report nothing); the callback returns false to stop.
    pub fn build_with_progress(
        &self,
        progress: &mut dyn FnMut(&sc::Progress) -> bool,
    ) -> Result<Aggregate, KernelError> {
        if !(self.diameter_um.is_finite() && self.diameter_um > 0.0 && self.diameter_um <= MAX_DIAMETER_UM) {
            return Err(bad("diameter_um", format!("must lie in (0, {MAX_DIAMETER_UM}], got {}", self.diameter_um)));
        }
        let m = Material::silicate();
        let (r, d_eq) = (m.radius_m, equilibrium_distance(&m));
        let diameter_m = self.diameter_um * 1e-6;
        if diameter_m < 4.0 * r {
            return Err(bad(
                "diameter_um",
                format!("{} is smaller than two monomers ({} µm)", self.diameter_um, 4.0 * r * 1e6),
            ));
        }
        if let Some(phi) = self.filling_factor {
            if !(phi.is_finite() && phi > 0.0 && phi < 1.0) {
                return Err(bad("filling_factor", format!("must lie in (0, 1), got {phi}")));
            }
        }
        match self.method {
            Method::Cpe => {
                if self.migration_probabilities.is_some() {
                    return Err(bad("migration_probabilities", "apply to bam only".into()));
                }
                let max_phi = wire::limits::cpe_max_filling_factor(self.diameter_um);
                match self.filling_factor {
                    None => Ok(cpe::generate(r, d_eq, diameter_m, None, self.seed)),
                    Some(phi) if phi > max_phi => Err(bad(
                        "filling_factor",
                        format!(
                            "{phi} exceeds the full hexagonal packing of a {} µm sphere ({max_phi:.4}); allowed (0, {max_phi:.4}]",
                            self.diameter_um
                        ),
                    )),
                    Some(phi) => Ok(cpe::generate(r, d_eq, diameter_m, Some(phi), self.seed)),
                }
            }
            Method::Bam => {
                let (p1, p2) = match (&self.migration_probabilities, self.filling_factor) {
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
                        match bam::search_probabilities(r, d_eq, phi, self.migration, diameter_m, self.seed, 30e-6) {
                            Ok(p) => p,
                            Err((lo, hi)) => {
                                return Err(bad(
                                    "filling_factor",
                                    format!(
                                        "{phi} is out of reach of {:?} migration: allowed [{lo:.3}, {hi:.3}] (use center migration for denser aggregates)",
                                        self.migration
                                    ),
                                ))
                            }
                        }
                    }
                };
                let params = bam::BamParams { p1, p2, migration: self.migration, diameter_m, seed: self.seed };
                let (mut agg, _) = bam::generate(r, d_eq, params);
                if let Some(phi) = self.filling_factor {
                    agg.provenance.parameters["filling_factor_target"] = serde_json::json!(phi);
                }
                Ok(agg)
            }
            Method::Sc => {
                if self.migration_probabilities.is_some() {
                    return Err(bad("migration_probabilities", "apply to bam only".into()));
                }
                let phi =
                    self.filling_factor.ok_or_else(|| bad("filling_factor", "sc needs a filling factor".into()))?;
                let (lo, hi) = (sc::MIN_FILLING_FACTOR, super::rbd::MAX_FILLING_FACTOR);
                if phi > hi {
                    return Err(bad(
                        "filling_factor",
                        format!("{phi} is beyond what static compaction can relax (≈ 0.58, near random close packing); allowed [{lo}, {hi}]"),
                    ));
                }
                if phi < lo {
                    return Err(bad(
                        "filling_factor",
                        format!("{phi} is below what compaction starts from (an RBD cake is 0.15–0.17); allowed [{lo}, {hi}]"),
                    ));
                }
                sc::generate(r, d_eq, diameter_m, phi, self.seed, progress)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_parses_to_its_recipe_and_prints_back() {
        let r: Recipe = "bam:d=10,p=1,0.5,migration=center,seed=2".parse().unwrap();
        assert_eq!((r.method, r.diameter_um, r.seed), (Method::Bam, 10.0, 2));
        assert_eq!((r.migration, r.migration_probabilities.clone()), (bam::Migration::Center, Some(vec![1.0, 0.5])));
        assert_eq!(r.to_string().parse::<Recipe>().unwrap(), r);
        let c: Recipe = "cpe:d=30,phi=0.55".parse().unwrap();
        assert_eq!((c.filling_factor, c.seed), (Some(0.55), 1));
        assert_eq!(c.to_string(), "cpe:d=30,phi=0.55,seed=1");
    }

    #[test]
    fn a_bad_spec_names_what_is_wrong() {
        for (spec, says) in [
            ("cpe", "expected kind:key=value"),
            ("xyz:d=1", "kind must be cpe, bam or sc"),
            ("cpe:phi=0.3", "d (diameter in µm) is required"),
            ("cpe:d=ten", "d=ten is not a number"),
            ("cpe:d=10,colour=red", "unknown key \"colour\""),
            ("bam:d=10,migration=up", "migration must be shortest, random or center"),
            ("cpe:d=10,seed=-1", "seed=-1"),
        ] {
            let e = spec.parse::<Recipe>().unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("generator spec"), "{spec}: {e}");
        }
    }
}
