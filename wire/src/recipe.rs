//! A recipe: everything that determines an aggregate (method, size, filling factor or
//! migration probabilities, seed). The same recipe gives the same aggregate, byte for
//! byte, on every machine, so a recipe names a sample: the coordinator keys samples by
//! it (`key`), the worker and the CLI build it (`kernel::aggregate::recipe::Build`),
//! and a generator spec (`cpe:d=10,phi=0.55,seed=1`) is its text form.

use crate::provenance::Material;
use crate::vocab::{Method, Migration, PhiDefinition};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Recipe {
    pub method: Method,
    pub diameter_um: f64,
    #[serde(default)]
    pub filling_factor: Option<f64>,
    pub seed: u64,
    /// BAM's migration (ignored by the other methods; `shortest` by default).
    #[serde(default)]
    pub migration: Migration,
    /// BAM's migration probabilities P1, P2: the alternative to a filling factor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub migration_probabilities: Option<Vec<f64>>,
    /// Which φ `filling_factor` is (`outer` unless given: the key of an outer-φ recipe
    /// is the text it always was).
    #[serde(default, skip_serializing_if = "PhiDefinition::is_outer")]
    pub filling_factor_definition: PhiDefinition,
    /// The monomers' material, in full (a sample of another material, or of a built-in
    /// whose data changed, is another sample). Absent: silicate, so the key of a silicate
    /// recipe is the text it always was.
    #[serde(default = "Material::silicate", skip_serializing_if = "Material::is_silicate")]
    #[schema(value_type = Object)]
    pub material: Material,
}

/// A generator spec that does not parse: the message names the spec and the key.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct SpecError(pub String);

impl Recipe {
    /// A canonical text naming the sample: equal recipes, equal keys (the JSON of the
    /// fields in order, as stored by the coordinator since the first sweep). A static
    /// compaction's key always names its definition: SC targeted its material density
    /// φ_core before it targeted a definition, so an `sc` key without one names a
    /// sample of that older meaning, never reused for an outer-φ recipe.
    pub fn key(&self) -> String {
        let text = serde_json::to_string(self).expect("a recipe serialises");
        if self.method == Method::Sc && self.filling_factor_definition.is_outer() {
            let body = text.strip_suffix('}').expect("a JSON object");
            return format!("{body},\"filling_factor_definition\":\"outer\"}}");
        }
        text
    }

    /// A static-compaction recipe (the one method with no further arguments).
    pub fn sc(diameter_um: f64, filling_factor: f64, def: PhiDefinition, seed: u64) -> Recipe {
        Recipe {
            method: Method::Sc,
            diameter_um,
            filling_factor: Some(filling_factor),
            seed,
            migration: Migration::Shortest,
            migration_probabilities: None,
            filling_factor_definition: def,
            material: Material::silicate(),
        }
    }

    /// This recipe in another material.
    pub fn of_material(self, material: Material) -> Recipe {
        Recipe { material, ..self }
    }
}

/// The generator-spec grammar: `kind:key=value,...` with the keys `d` (or
/// `diameter_um`, required), `phi` (or `filling_factor`), `def` (which φ: `outer`, the
/// default, `centres` or `gyration`), `seed` (default 1),
/// `migration` (default shortest), `p=P1,P2` (bam's migration probabilities) and
/// `material` (a built-in's name, default silicate), as in `cpe:d=10,phi=0.55,seed=1`,
/// `bam:d=10,p=1,0.5,migration=center` or `cpe:d=2,phi=0.4,material=ice`. Errors name
/// the spec and the key.
impl std::str::FromStr for Recipe {
    type Err = SpecError;
    fn from_str(spec: &str) -> Result<Recipe, SpecError> {
        let err = |m: String| SpecError(format!("generator spec {spec:?}: {m}"));
        let (kind, rest) = spec.split_once(':').ok_or_else(|| err("expected kind:key=value,...".into()))?;
        let method: Method = kind.parse().map_err(|e| err(format!("kind {e}")))?;
        let mut r = Recipe {
            method,
            diameter_um: f64::NAN,
            filling_factor: None,
            seed: 1,
            migration: Migration::Shortest,
            migration_probabilities: None,
            filling_factor_definition: PhiDefinition::Outer,
            material: Material::silicate(),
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
                "migration" => r.migration = v.parse().map_err(|e| err(format!("migration {e}")))?,
                "p" => r.migration_probabilities = Some(v.split(',').map(num).collect::<Result<_, _>>()?),
                "def" | "filling_factor_definition" => {
                    r.filling_factor_definition = v.parse().map_err(|e| err(format!("def {e}")))?
                }
                "material" => {
                    r.material = v
                        .parse::<crate::vocab::SweepMaterial>()
                        .map_err(|e| err(format!("material {e} (a material of your own: give its object in a sweep)")))?
                        .material()
                }
                _ => return Err(err(format!("unknown key {k:?} (d, phi, def, seed, migration, p, material)"))),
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
        if !self.filling_factor_definition.is_outer() {
            write!(f, ",def={}", self.filling_factor_definition)?;
        }
        if let Some(p) = &self.migration_probabilities {
            let list: Vec<String> = p.iter().map(|x| x.to_string()).collect();
            write!(f, ",p={}", list.join(","))?;
        }
        if self.method == Method::Bam {
            write!(f, ",migration={}", self.migration.name())?;
        }
        // A built-in by name (a material of one's own has no text form: its name).
        if !self.material.is_silicate() {
            write!(f, ",material={}", self.material.name)?;
        }
        write!(f, ",seed={}", self.seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The key of a sample is the text the coordinator has always stored.
    #[test]
    fn the_key_is_the_stored_text() {
        let r: Recipe = "cpe:d=30,phi=0.35,seed=1".parse().unwrap();
        assert_eq!(
            r.key(),
            r#"{"method":"cpe","diameter_um":30.0,"filling_factor":0.35,"seed":1,"migration":"shortest"}"#
        );
    }

    /// An SC key names its definition, outer too (older SC samples, keyed without it,
    /// targeted φ_core); the key of any other definition is its JSON.
    #[test]
    fn an_sc_key_names_its_definition() {
        let outer: Recipe = "sc:d=6,phi=0.3,seed=2".parse().unwrap();
        assert_eq!(
            outer.key(),
            r#"{"method":"sc","diameter_um":6.0,"filling_factor":0.3,"seed":2,"migration":"shortest","filling_factor_definition":"outer"}"#
        );
        assert_ne!(outer.key(), serde_json::to_string(&outer).unwrap());
        let gyr: Recipe = "sc:d=6,phi=0.3,def=gyration,seed=2".parse().unwrap();
        assert_eq!(gyr.key(), serde_json::to_string(&gyr).unwrap());
        assert!(gyr.key().ends_with(r#""filling_factor_definition":"gyration"}"#), "{}", gyr.key());
        let back: Recipe = serde_json::from_str(&outer.key()).unwrap();
        assert_eq!(back, outer, "a key reads back as its recipe");
    }

    #[test]
    fn a_spec_parses_to_its_recipe_and_prints_back() {
        let r: Recipe = "bam:d=10,p=1,0.5,migration=center,seed=2".parse().unwrap();
        assert_eq!((r.method, r.diameter_um, r.seed), (Method::Bam, 10.0, 2));
        assert_eq!((r.migration, r.migration_probabilities.clone()), (Migration::Center, Some(vec![1.0, 0.5])));
        assert_eq!(r.to_string().parse::<Recipe>().unwrap(), r);
        let c: Recipe = "cpe:d=30,phi=0.55".parse().unwrap();
        assert_eq!((c.filling_factor, c.seed), (Some(0.55), 1));
        assert_eq!(c.to_string(), "cpe:d=30,phi=0.55,seed=1");
        // Another φ definition is part of the recipe and its key; outer is not written.
        let g: Recipe = "cpe:d=30,phi=0.55,def=gyration".parse().unwrap();
        assert_eq!(g.filling_factor_definition, PhiDefinition::Gyration);
        assert_eq!(g.to_string(), "cpe:d=30,phi=0.55,def=gyration,seed=1");
        assert_eq!(g.to_string().parse::<Recipe>().unwrap(), g);
        assert!(g.key().ends_with(r#","filling_factor_definition":"gyration"}"#), "{}", g.key());
        assert_ne!(g.key(), c.key());
        assert!("cpe:d=30,phi=0.5,def=core"
            .parse::<Recipe>()
            .unwrap_err()
            .to_string()
            .contains("outer, centres or gyration"));
    }

    /// Another material is part of the recipe, its key and its text; silicate is
    /// written nowhere (its keys are what they were).
    #[test]
    fn a_recipe_carries_its_material() {
        let ice: Recipe = "cpe:d=2,phi=0.4,material=ice".parse().unwrap();
        assert_eq!(ice.material, Material::ice());
        assert_eq!(ice.to_string(), "cpe:d=2,phi=0.4,material=ice,seed=1");
        assert_eq!(ice.to_string().parse::<Recipe>().unwrap(), ice);
        let si: Recipe = "cpe:d=2,phi=0.4".parse().unwrap();
        assert_ne!(ice.key(), si.key());
        assert!(!si.key().contains("material"), "{}", si.key());
        assert!(ice.key().contains(r#""material":{"name":"ice""#), "{}", ice.key());
        assert_eq!(serde_json::from_str::<Recipe>(&ice.key()).unwrap(), ice);
        let e = "cpe:d=2,material=tin".parse::<Recipe>().unwrap_err().to_string();
        assert!(e.contains("material must be silicate, ice or ice_gundlach2015"), "{e}");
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
