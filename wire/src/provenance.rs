//! What determined a collision's result, as every result records it — the
//! [`Provenance`] — and the plain-data records it holds: the material, the resolved
//! effect set ([`Model`]), the engine, the collision's set-up, stop rule and thresholds,
//! and each aggregate's generator. The kernel computes with these types (it re-exports
//! them where they lived before: `kernel::Material`, `kernel::collision::CollisionSpec`,
//! …); they live here so that a result's provenance is one typed value from the worker
//! to `bouncemap reproduce`, which serialises *and* parses (issue 29).
//!
//! Results stored by earlier builds lack the fields added since (their docs say which):
//! those parse to their defaults, the values those builds ran with.

use crate::vocab::UnknownName;
use crate::{Backend, Orientation, Precision, Recipe};
use serde::{Deserialize, Serialize};

/// Ice's viscoelastic time (s): silicate's damping ratio at the equilibrium contact,
/// 0.2103, for Wada et al.'s ice (`Material::ice`); a test recomputes it.
pub const ICE_VISCOELASTIC_TIME_S: f64 = 3.066e-12;
/// The same for Gundlach & Blum 2015's surface energy (`Material::ice_gundlach2015`).
pub const ICE_GUNDLACH2015_VISCOELASTIC_TIME_S: f64 = 2.755e-12;

/// A monomer material (docs/physics.md §1). Plain data: other materials (ice) work by
/// changing only this.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Material {
    pub name: String,
    /// Monomer radius r (m).
    pub radius_m: f64,
    /// Density ρ (kg/m³).
    pub density_kg_m3: f64,
    /// Surface energy γ (J/m²).
    pub surface_energy_j_m2: f64,
    /// Young's modulus E (Pa).
    pub youngs_modulus_pa: f64,
    /// Poisson number ν.
    pub poisson_ratio: f64,
    /// Critical rolling displacement ξ_c (m).
    pub critical_rolling_m: f64,
    /// Stiffness modifiers of S12 for rolling, sliding, twisting.
    pub rolling_modifier: f64,
    pub sliding_modifier: f64,
    pub twisting_modifier: f64,
    /// Viscoelastic time T_vis (s) of the normal damping (§4).
    pub viscoelastic_time_s: f64,
}

impl Material {
    /// The paper's silicate (Seizinger & Kley 2013, Table 1).
    pub fn silicate() -> Material {
        Material {
            name: "silicate".into(),
            radius_m: 0.6e-6,
            density_kg_m3: 2650.0,
            surface_energy_j_m2: 0.020,
            youngs_modulus_pa: 54e9,
            poisson_ratio: 0.17,
            critical_rolling_m: 2e-9,
            rolling_modifier: 8.0,
            sliding_modifier: 2.5,
            twisting_modifier: 1.0,
            viscoelastic_time_s: 1.25e-11,
        }
    }

    /// Water ice as the DEM studies of ice aggregates since Wada et al. 2007 (ApJ 661,
    /// 320) and 2009 (ApJ 702, 1490) take it: monomer radius 0.1 µm, density 1000 kg/m³,
    /// surface energy 0.1 J/m², Young's modulus 7 GPa, Poisson ratio 0.25, critical
    /// rolling displacement 8 Å, stiffness modifiers 1 (their model has none). The
    /// viscoelastic time is not theirs (their ice has no such damping) nor silicate's:
    /// silicate's 1.25e-11 s, fitted for 0.6 µm monomers, damps a 0.1 µm ice contact at
    /// 0.86 of critical (silicate's at 0.21), so two ice monomers would stick at any
    /// speed. `ICE_VISCOELASTIC_TIME_S` keeps silicate's damping ratio at the equilibrium
    /// contact (`equilibrium_damping_ratio`, docs/physics.md "Materials"); it is a field
    /// like any other, for a user to set.
    pub fn ice() -> Material {
        Material {
            name: "ice".into(),
            radius_m: 0.1e-6,
            density_kg_m3: 1000.0,
            surface_energy_j_m2: 0.1,
            youngs_modulus_pa: 7e9,
            poisson_ratio: 0.25,
            critical_rolling_m: 8e-10,
            rolling_modifier: 1.0,
            sliding_modifier: 1.0,
            twisting_modifier: 1.0,
            viscoelastic_time_s: ICE_VISCOELASTIC_TIME_S,
        }
    }

    /// Ice with Gundlach & Blum 2015's (ApJ 798, 34) higher surface energy, 0.19 J/m²
    /// (measured on µm ice grains), otherwise `ice()`; the viscoelastic time again keeps
    /// silicate's damping ratio.
    pub fn ice_gundlach2015() -> Material {
        Material {
            name: "ice_gundlach2015".into(),
            surface_energy_j_m2: 0.19,
            viscoelastic_time_s: ICE_GUNDLACH2015_VISCOELASTIC_TIME_S,
            ..Material::ice()
        }
    }

    /// The damping ratio of the normal spring at the equilibrium contact of two equal
    /// monomers: ζ = c / (2 √(k μ)) with the viscoelastic c = C a0 = 2 T_vis E* a0 / ν²
    /// (docs/physics.md §4), the JKR stiffness there k = dF/dδ = 6 F_c / (5 δ0) (§3 at
    /// x = 1) and the reduced mass μ = m/2. Silicate's is 0.2103.
    pub fn equilibrium_damping_ratio(&self) -> f64 {
        let p = self.pair_contact();
        let nu = self.poisson_ratio;
        let k = 6.0 * p.f_c / (5.0 * p.delta0);
        let mu = 0.5 * self.monomer_mass_kg();
        let c = 2.0 * self.viscoelastic_time_s * p.e_star * p.a0 / (nu * nu);
        c / (2.0 * (k * mu).sqrt())
    }

    /// Silicate's name: what records that name no material (written before materials
    /// travelled) mean.
    pub fn silicate_name() -> String {
        SweepMaterial::Silicate.name().into()
    }

    /// The built-in material this is, if it is one.
    pub fn builtin(&self) -> Option<crate::vocab::SweepMaterial> {
        crate::vocab::SweepMaterial::ALL.into_iter().find(|b| b.material() == *self)
    }

    /// Whether this is the paper's silicate (what records written before materials
    /// travelled meant: their fields are absent).
    pub fn is_silicate(&self) -> bool {
        *self == Material::silicate()
    }

    /// One monomer's mass (kg), 4/3 π r³ ρ, as the kernel computes it.
    pub fn monomer_mass_kg(&self) -> f64 {
        let r = self.radius_m;
        4.0 / 3.0 * std::f64::consts::PI * r * r * r * self.density_kg_m3
    }

    /// The pair contact (R = r/2, docs/physics.md §2–3) by the kernel's formulas
    /// (`kernel::material::ContactConstants`; kernel/tests/limits.rs compares what is
    /// derived from it bit for bit).
    fn pair_contact(&self) -> PairContact {
        let nu = self.poisson_ratio;
        let e_star = self.youngs_modulus_pa / (2.0 * (1.0 - nu * nu));
        let g = self.youngs_modulus_pa / (2.0 * (1.0 + nu));
        let g_star = g / (2.0 * (2.0 - nu));
        let rr = self.radius_m / 2.0;
        let a0 = libm::cbrt(9.0 * std::f64::consts::PI * self.surface_energy_j_m2 * rr * rr / e_star);
        let delta0 = a0 * a0 / (3.0 * rr);
        let f_c = 3.0 * std::f64::consts::PI * self.surface_energy_j_m2 * rr;
        PairContact { e_star, g_star, a0, delta0, f_c }
    }

    /// The equilibrium distance of a monomer pair, 2r − δ0 (§3): the nearest-neighbour
    /// distance of the material's CPE lattice. Silicate's is 1.19983 µm, ice's 0.19898 µm (δ0 is 1.0 % of an ice radius, 0.03 % of a silicate one).
    pub fn equilibrium_distance_m(&self) -> f64 {
        2.0 * self.radius_m - self.pair_contact().delta0
    }

    /// The largest step the material runs at without `allow_large_dt`: 0.05 T_s, with
    /// T_s = 2π √(m / k_s) the period of the sliding spring, k_s = 8 G* a0 times the
    /// sliding modifier (§2). Silicate's is 3.917e-10 s, ice's 7.23e-11 s.
    pub fn max_dt_s(&self) -> f64 {
        let PairContact { g_star, a0, .. } = self.pair_contact();
        let k_slide = self.sliding_modifier * 8.0 * g_star * a0;
        0.05 * (2.0 * std::f64::consts::PI * (self.monomer_mass_kg() / k_slide).sqrt())
    }

    /// The default (and largest planned) step of a sweep's collisions in this material:
    /// silicate's `sweep::DEFAULT_DT_S` (3e-10 s, 0.766 of its limit), and for a material
    /// whose limit is smaller the same fraction of its own (ice: 5.54e-11 s). The step
    /// scales with the material's fastest period, as the error of a step does.
    pub fn default_dt_s(&self) -> f64 {
        let silicate = Material::silicate().max_dt_s();
        let own = self.max_dt_s();
        if own >= silicate {
            crate::sweep::DEFAULT_DT_S
        } else {
            crate::sweep::DEFAULT_DT_S * (own / silicate)
        }
    }

    /// Every field in its physical range, or the name of the first one that is not.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let positive = [
            ("radius_m", self.radius_m),
            ("density_kg_m3", self.density_kg_m3),
            ("surface_energy_j_m2", self.surface_energy_j_m2),
            ("youngs_modulus_pa", self.youngs_modulus_pa),
            ("critical_rolling_m", self.critical_rolling_m),
            ("rolling_modifier", self.rolling_modifier),
            ("sliding_modifier", self.sliding_modifier),
            ("twisting_modifier", self.twisting_modifier),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err((format!("material.{name}"), format!("must be a finite number > 0, got {v}")));
            }
        }
        if !(self.poisson_ratio.is_finite() && self.poisson_ratio > 0.0 && self.poisson_ratio < 0.5) {
            return Err(("material.poisson_ratio".into(), format!("must lie in (0, 0.5), got {}", self.poisson_ratio)));
        }
        if !(self.viscoelastic_time_s.is_finite() && self.viscoelastic_time_s >= 0.0) {
            return Err((
                "material.viscoelastic_time_s".into(),
                format!("must be a finite number >= 0, got {}", self.viscoelastic_time_s),
            ));
        }
        Ok(())
    }
}

crate::vocab::names! {
    /// The built-in materials, by name (the one place that lists them, beside their
    /// data: `Material::silicate`, `ice`, `ice_gundlach2015` above, matched in
    /// `material`): the paper's silicate, Wada et al.'s water ice, and ice with Gundlach
    /// & Blum 2015's surface energy. A sweep, a scene, `collide` and `generate` take any
    /// of them by name, or a full object.
    #[derive(Default)]
    SweepMaterial, "silicate, ice or ice_gundlach2015" {
        #[default]
        Silicate = "silicate",
        Ice = "ice",
        IceGundlach2015 = "ice_gundlach2015",
    }
}

impl SweepMaterial {
    /// The material's data.
    pub fn material(self) -> crate::provenance::Material {
        match self {
            SweepMaterial::Silicate => crate::provenance::Material::silicate(),
            SweepMaterial::Ice => crate::provenance::Material::ice(),
            SweepMaterial::IceGundlach2015 => crate::provenance::Material::ice_gundlach2015(),
        }
    }
}

/// What the limits need of a monomer pair's contact (`Material::pair_contact`): E*, G*,
/// the equilibrium contact radius a0 and overlap δ0, the pull-off force F_c.
struct PairContact {
    e_star: f64,
    g_star: f64,
    a0: f64,
    delta0: f64,
    f_c: f64,
}

/// A material as a sweep (and `collide`, `generate`) names it: a built-in's name
/// (`"silicate"`, `"ice"`, `"ice_gundlach2015"`) or a full object as in scenes
/// (docs/scene-format.md). Written back as the name where it is a built-in. An object
/// under a built-in's name must be that built-in (`check_choice`).
pub mod name_or_object {
    use super::Material;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(m: &Material, s: S) -> Result<S::Ok, S::Error> {
        match m.builtin() {
            Some(b) => s.serialize_str(b.name()),
            None => m.serialize(s),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Material, D::Error> {
        use serde::de::Error;
        match serde_json::Value::deserialize(d)? {
            serde_json::Value::String(name) => name
                .parse::<crate::vocab::SweepMaterial>()
                .map(|b| b.material())
                .map_err(|e| D::Error::custom(format!("{e}; or give the full material object (docs/scene-format.md)"))),
            v @ serde_json::Value::Object(_) => serde_json::from_value(v).map_err(D::Error::custom),
            other => Err(D::Error::custom(format!(
                "must be a material name ({}) or a material object, got {other}",
                crate::vocab::SweepMaterial::ALL.map(|b| b.name()).join(", ")
            ))),
        }
    }
}

/// A material a user gave (a sweep's, `collide`'s): its fields in range, and an object
/// under a built-in's name that is not that built-in refused (two materials of one name
/// would be told apart nowhere: the maps, the model and the files name it). Errors name
/// the field (`material.<field>`).
pub fn check_choice(m: &Material) -> Result<(), (String, String)> {
    m.validate()?;
    if m.builtin().is_none() {
        if let Ok(b) = m.name.parse::<crate::vocab::SweepMaterial>() {
            return Err((
                "material.name".into(),
                format!(
                    "{:?} is the built-in {b}, and these fields differ from it: give your material its own name \
                     (or the built-in's name alone, as a string)",
                    m.name
                ),
            ));
        }
        if m.name.trim().is_empty() || m.name.chars().count() > 64 || m.name.chars().any(|c| c.is_control()) {
            return Err(("material.name".into(), format!("must be 1 to 64 printable characters, got {:?}", m.name)));
        }
    }
    Ok(())
}

/// docs/physics.md §2 **CHOICE** `twist_modulus`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TwistModulus {
    /// G* = G / (2(2−ν)), as in the code that produced the 2013 results (default).
    #[default]
    Reduced,
    /// G / 2, the later correction.
    HalfShear,
}

/// An inelastic-capable tangential law.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    Off,
    Elastic,
    Inelastic,
}

impl Law {
    pub fn on(self) -> bool {
        self != Law::Off
    }
}

/// The normal damping of the resolved model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Damping {
    None,
    Viscoelastic,
    Constant { c_kg_s: f64 },
}

/// The effect set of a scene, resolved (the kernel's `model::model_from_scene`). Only
/// what is on is computed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Model {
    pub normal_damping: Damping,
    pub sliding: Law,
    pub rolling: Law,
    pub twisting: Law,
    pub walls: bool,
    pub viscous_damping_kappa: Option<f64>,
    pub twist_modulus: TwistModulus,
}

impl Model {
    /// Any tangential law is on.
    pub fn tangential(&self) -> bool {
        self.sliding.on() || self.rolling.on() || self.twisting.on()
    }
}

/// The engine a run used: backend, precision, adapter and driver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct EngineInfo {
    pub backend: Backend,
    pub precision: Precision,
    /// (Results of the first workers wrote `null` where there was none.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapter: Option<String>,
    /// The adapter's driver and its version.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub driver: Option<String>,
}

/// The gap between the closest monomers at the start, in monomer radii: every
/// collision's set-up (`collide`, the worker, `reproduce` and the benches).
pub const DEFAULT_GAP_R: f64 = 0.1;

/// How two aggregates meet (docs/physics.md §10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CollisionSpec {
    pub velocity_m_s: f64,
    pub impact_parameter: f64,
    pub orientation: Orientation,
    pub seed: u64,
    /// Gap between the closest monomers at the start, in monomer radii.
    pub gap_r: f64,
}

impl CollisionSpec {
    /// Head-on, aligned, seed 1, a gap of 0.1 r.
    pub fn head_on(velocity_m_s: f64) -> CollisionSpec {
        CollisionSpec {
            velocity_m_s,
            impact_parameter: 0.0,
            orientation: Orientation::Aligned,
            seed: 1,
            gap_r: DEFAULT_GAP_R,
        }
    }
}

/// The outcome thresholds of §10 (configurable, defaults of the paper).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Thresholds {
    /// sticking if γ > this
    pub sticking_gamma: f64,
    /// bouncing if γ₂ > this and γ + γ₂ > `bouncing_sum`
    pub bouncing_gamma2: f64,
    pub bouncing_sum: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds { sticking_gamma: 0.6, bouncing_gamma2: 0.2, bouncing_sum: 0.95 }
    }
}

/// The stop rule's settings (§10).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StopRule {
    /// Check every this many steps.
    pub check_every_steps: u64,
    /// Settled sticking: one body holds more than the sticking γ, and the dissipated
    /// energy changed by less than `settle_fraction` of the impact energy over the last
    /// `settle_window_steps`.
    pub settle_window_steps: u64,
    pub settle_fraction: f64,
    pub max_time_s: f64,
}

impl StopRule {
    /// The defaults: check every 200 steps; settled when the dissipation changed by less
    /// than 1e-3 of the impact energy over 5000 steps (1.5 µs at the default dt).
    pub fn with_max_time(max_time_s: f64) -> StopRule {
        StopRule { check_every_steps: 200, settle_window_steps: 5000, settle_fraction: 1e-3, max_time_s }
    }
}

/// What generated an aggregate, with everything needed to make it again (the kernel's
/// `aggregate::Provenance`; its field order fixes the aggregate file's header bytes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Generator {
    pub method: String,
    pub seed: u64,
    pub diameter_um: f64,
    /// Method parameters (target φ, migration probabilities and kind, counts).
    #[schema(value_type = Object)]
    pub parameters: serde_json::Value,
}

fn unknown() -> String {
    "unknown".into()
}

/// Everything that determined a collision's result, as every result records it (the
/// CLI's `collide` and the worker's collision jobs; the worker adds who ran it and the
/// aggregates' artifact hashes). `bouncemap reproduce` re-runs a cell from this alone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Provenance {
    pub code_version: String,
    /// The git commit the kernel was built from, and whether the tree differed from it
    /// then (`true`, `false` or `unknown`; `unknown` in results older than 0.2's
    /// provenance of 2026-12-16).
    #[serde(default = "unknown")]
    pub commit: String,
    #[serde(default = "unknown")]
    pub tree_modified: String,
    /// Backend, precision, adapter and driver.
    #[serde(flatten)]
    pub engine: EngineInfo,
    pub dt_s: f64,
    pub material: Material,
    pub model: Model,
    pub projectile: Generator,
    pub target: Generator,
    /// The recipes the aggregates were built from, where they were (`with_recipes`):
    /// what `bouncemap reproduce` rebuilds them from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub projectile_recipe: Option<Recipe>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_recipe: Option<Recipe>,
    /// SHA-256 of the aggregates' files (`aggregate::format`), hex (empty in results
    /// older than 2026-12-16: `reproduce` then cannot check the rebuilt aggregates).
    #[serde(default)]
    pub projectile_sha256: String,
    #[serde(default)]
    pub target_sha256: String,
    pub collision: CollisionSpec,
    pub stop_rule: StopRule,
    pub thresholds: Thresholds,
    /// The ledger's cadence (its conservation error depends on it); absent in the first
    /// results, which all recorded every `ledger::RECORD_EVERY_STEPS`.
    #[serde(default = "default_record_every")]
    pub record_every_steps: u64,
    /// The energy tolerance the run was judged by (`reproduce` judges its re-run by the
    /// same; the default before 2026-12-18), and whether `dt_s` was fixed by the user or
    /// chosen by the step plan.
    #[serde(default = "default_tolerance")]
    pub energy_tolerance: f64,
    #[serde(default)]
    pub dt_fixed: bool,
    pub threads: usize,
    /// The worker that ran it and the aggregates' artifact hashes (worker results only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub projectile_artifact: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_artifact: Option<String>,
    /// Fields this build does not know (a newer worker's, in a fleet upgraded piece by
    /// piece), kept as they came: the coordinator stores them and `reproduce` shows
    /// them, rather than dropping what determined a cell.
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub unknown: std::collections::BTreeMap<String, serde_json::Value>,
}

/// A bound as a person writes it: 0, 1, 1000, 3.9e-10.
fn num(x: f64) -> String {
    if x == 0.0 || (1e-3..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

fn default_record_every() -> u64 {
    crate::ledger::RECORD_EVERY_STEPS
}

fn default_tolerance() -> f64 {
    crate::accuracy::DEFAULT_ENERGY_TOLERANCE
}

/// The longest text field of a provenance (a version, a commit, an adapter's or a
/// worker's name, an artifact's hash): a 50 MB `adapter` made every read of the sweep's
/// model 50 MB (issue 37).
pub const MAX_PROVENANCE_TEXT: usize = 512;
/// The most bytes (as JSON) the fields this build does not know may take together, and
/// a generator's parameters.
pub const MAX_PROVENANCE_EXTRA_BYTES: usize = 64 << 10;
/// The stop rule's check interval: at least every step, at most every 10⁷ steps.
pub const MAX_CHECK_EVERY_STEPS: u64 = 10_000_000;

impl Provenance {
    /// The provenance's values against the limits every run keeps (issue 37): what the
    /// coordinator checks before it records a result, and what `reproduce` checks
    /// before it builds anything from a result it was handed. `max_steps` bounds max
    /// time ÷ dt. The error names the field and its allowed range.
    pub fn check_bounds(&self, max_steps: u64) -> Result<(), String> {
        let range = |field: &str, v: f64, lo: f64, hi: f64, open_lo: bool| {
            let ok = v.is_finite() && (if open_lo { v > lo } else { v >= lo }) && v <= hi;
            if ok {
                Ok(())
            } else {
                Err(format!(
                    "provenance.{field}: {v} is outside {}{}, {}]",
                    if open_lo { "(" } else { "[" },
                    num(lo),
                    num(hi)
                ))
            }
        };
        self.material.validate().map_err(|(field, m)| format!("provenance.{field}: {m}"))?;
        let dt = self.dt_s;
        // The step limit is the material's (0.05 of its sliding-spring period).
        range("dt_s", dt, 0.0, self.material.max_dt_s(), true)?;
        let rule = &self.stop_rule;
        range("stop_rule.max_time_s", rule.max_time_s, 0.0, 1.0, true)?;
        let steps = rule.max_time_s / dt;
        if steps > max_steps as f64 {
            return Err(format!(
                "provenance: max time {:e} s ÷ dt {dt:e} s is {steps:.3e} steps, more than the bound of {max_steps}",
                rule.max_time_s
            ));
        }
        if !(1..=MAX_CHECK_EVERY_STEPS).contains(&rule.check_every_steps) {
            return Err(format!(
                "provenance.stop_rule.check_every_steps: {} is outside [1, {MAX_CHECK_EVERY_STEPS}]",
                rule.check_every_steps
            ));
        }
        if rule.settle_window_steps > crate::sweep::MAX_STEPS_PER_COLLISION {
            return Err(format!(
                "provenance.stop_rule.settle_window_steps: {} is over {}",
                rule.settle_window_steps,
                crate::sweep::MAX_STEPS_PER_COLLISION
            ));
        }
        range("stop_rule.settle_fraction", rule.settle_fraction, 0.0, 1.0, false)?;
        // The ledger a re-run writes: its rows are bounded as an uploaded one's are.
        if self.record_every_steps == 0 {
            return Err("provenance.record_every_steps: 0 is outside [1, …]".into());
        }
        let rows = steps / self.record_every_steps as f64;
        if rows > crate::ledger::MAX_ROWS as f64 {
            return Err(format!(
                "provenance.record_every_steps: {} gives {rows:.3e} ledger rows over {steps:.3e} steps, more than {}",
                self.record_every_steps,
                crate::ledger::MAX_ROWS
            ));
        }
        range("energy_tolerance", self.energy_tolerance, 0.0, crate::accuracy::MAX_ENERGY_TOLERANCE, true)?;
        range("collision.velocity_m_s", self.collision.velocity_m_s, 0.0, crate::sweep::MAX_VELOCITY_M_S, true)?;
        range("collision.impact_parameter", self.collision.impact_parameter, 0.0, 1.0, false)?;
        range("collision.gap_r", self.collision.gap_r, 0.0, 100.0, false)?;
        if self.threads > 4096 {
            return Err(format!("provenance.threads: {} is over 4096", self.threads));
        }
        for (side, r) in [("projectile_recipe", &self.projectile_recipe), ("target_recipe", &self.target_recipe)] {
            if let Some(r) = r {
                range(&format!("{side}.diameter_um"), r.diameter_um, 0.0, crate::sweep::MAX_DIAMETER_UM, true)?;
                if let Some(phi) = r.filling_factor {
                    range(&format!("{side}.filling_factor"), phi, 0.0, 1.0, true)?;
                }
                if let Some(p) = &r.migration_probabilities {
                    if p.len() > 2 || p.iter().any(|x| !(x.is_finite() && (0.0..=1.0).contains(x))) {
                        return Err(format!(
                            "provenance.{side}.migration_probabilities: at most two numbers in [0, 1]"
                        ));
                    }
                }
            }
        }
        let texts = [
            ("code_version", Some(&self.code_version)),
            ("commit", Some(&self.commit)),
            ("tree_modified", Some(&self.tree_modified)),
            ("adapter", self.engine.adapter.as_ref()),
            ("driver", self.engine.driver.as_ref()),
            ("material.name", Some(&self.material.name)),
            ("projectile.method", Some(&self.projectile.method)),
            ("target.method", Some(&self.target.method)),
            ("projectile_sha256", Some(&self.projectile_sha256)),
            ("target_sha256", Some(&self.target_sha256)),
            ("worker", self.worker.as_ref()),
            ("projectile_artifact", self.projectile_artifact.as_ref()),
            ("target_artifact", self.target_artifact.as_ref()),
        ];
        for (field, t) in texts {
            if let Some(t) = t.filter(|t| t.len() > MAX_PROVENANCE_TEXT) {
                return Err(format!("provenance.{field}: {} bytes, more than {MAX_PROVENANCE_TEXT}", t.len()));
            }
        }
        for (field, v) in
            [("projectile.parameters", &self.projectile.parameters), ("target.parameters", &self.target.parameters)]
        {
            let n = serde_json::to_string(v).map(|s| s.len()).unwrap_or(usize::MAX);
            if n > MAX_PROVENANCE_EXTRA_BYTES {
                return Err(format!("provenance.{field}: {n} bytes of JSON, more than {MAX_PROVENANCE_EXTRA_BYTES}"));
            }
        }
        let extra: usize = self
            .unknown
            .iter()
            .map(|(k, v)| k.len() + serde_json::to_string(v).map(|s| s.len()).unwrap_or(usize::MAX))
            .sum();
        if extra > MAX_PROVENANCE_EXTRA_BYTES {
            return Err(format!(
                "provenance: the fields this build does not know ({}) take {extra} bytes of JSON, more than \
                 {MAX_PROVENANCE_EXTRA_BYTES}",
                self.unknown.keys().take(5).cloned().collect::<Vec<_>>().join(", ")
            ));
        }
        Ok(())
    }

    /// The recipes the two aggregates were built from.
    pub fn with_recipes(mut self, projectile: Option<Recipe>, target: Option<Recipe>) -> Provenance {
        self.projectile_recipe = projectile;
        self.target_recipe = target;
        self
    }

    /// The provenance of a result no kernel ran (the queue benchmark's and the protocol
    /// tests' made-up results): code version `synthetic`, the CPU, silicate, the default
    /// rules. Such a result cannot be reproduced, and says so.
    pub fn synthetic(dt_s: f64) -> Provenance {
        let generator =
            Generator { method: "synthetic".into(), seed: 0, diameter_um: 0.0, parameters: serde_json::json!({}) };
        Provenance {
            code_version: "synthetic".into(),
            commit: unknown(),
            tree_modified: unknown(),
            engine: EngineInfo { backend: Backend::Cpu, precision: Precision::F64, adapter: None, driver: None },
            dt_s,
            material: Material::silicate(),
            model: Model {
                normal_damping: Damping::Viscoelastic,
                sliding: Law::Inelastic,
                rolling: Law::Inelastic,
                twisting: Law::Inelastic,
                walls: false,
                viscous_damping_kappa: None,
                twist_modulus: TwistModulus::Reduced,
            },
            projectile: generator.clone(),
            target: generator,
            projectile_recipe: None,
            target_recipe: None,
            projectile_sha256: String::new(),
            target_sha256: String::new(),
            collision: CollisionSpec::head_on(1.0),
            stop_rule: StopRule::with_max_time(1e-6),
            thresholds: Thresholds::default(),
            record_every_steps: default_record_every(),
            energy_tolerance: default_tolerance(),
            dt_fixed: false,
            threads: 1,
            worker: None,
            projectile_artifact: None,
            target_artifact: None,
            unknown: Default::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 42: the ice materials' viscoelastic time keeps silicate's damping ratio at
    /// the equilibrium contact (0.2103); silicate's time would damp ice at 0.857 of
    /// critical (as measured by an independent implementation, ≈ 0.86).
    #[test]
    fn ice_keeps_silicates_damping_ratio() {
        let silicate = Material::silicate().equilibrium_damping_ratio();
        assert!((silicate - 0.2103).abs() < 1e-4, "{silicate}");
        for ice in [Material::ice(), Material::ice_gundlach2015()] {
            let z = ice.equilibrium_damping_ratio();
            assert!((z / silicate - 1.0).abs() < 1e-3, "{}: {z}", ice.name);
            let with_silicates = Material { viscoelastic_time_s: 1.25e-11, ..ice.clone() };
            assert!(with_silicates.equilibrium_damping_ratio() > 0.85, "{}", ice.name);
            assert!(ice.validate().is_ok());
        }
        // The names resolve to these, one place.
        for m in crate::vocab::SweepMaterial::ALL {
            assert_eq!(m.material().name, m.name());
        }
    }
    use serde_json::json;

    fn generator(seed: u64) -> serde_json::Value {
        json!({"method": "cpe", "seed": seed, "diameter_um": 6.0,
               "parameters": {"filling_factor_target": 0.4, "orientation": "aligned"}})
    }

    /// The shape the first workers wrote (2026-12-14, `worker/src/exec.rs` before
    /// cfd4008): a `json!` object with `adapter: null`, the worker and the artifacts, and
    /// none of the commit, the recipes, the aggregates' hashes, the ledger cadence, the
    /// tolerance or whether dt was fixed.
    fn first_workers() -> serde_json::Value {
        json!({
            "code_version": "0.1.0", "backend": "cpu", "precision": "f64", "adapter": null,
            "worker": "w1", "threads": 2, "dt_s": 3e-10,
            "material": Material::silicate(),
            "model": {"normal_damping": {"kind": "viscoelastic"}, "sliding": "inelastic", "rolling": "inelastic",
                      "twisting": "inelastic", "walls": false, "viscous_damping_kappa": null, "twist_modulus": "reduced"},
            "projectile": generator(1), "target": generator(2),
            "projectile_artifact": "aa", "target_artifact": "bb",
            "collision": {"velocity_m_s": 1.0, "impact_parameter": 0.0, "orientation": "random", "seed": 7, "gap_r": 0.1},
            "stop_rule": {"check_every_steps": 200, "settle_window_steps": 5000, "settle_fraction": 1e-3, "max_time_s": 2e-6},
            "thresholds": {"sticking_gamma": 0.6, "bouncing_gamma2": 0.2, "bouncing_sum": 0.95},
        })
    }

    /// What issue 37's hostile coordinator recorded parses, and is refused by name.
    #[test]
    fn a_provenance_out_of_bounds_is_refused_naming_the_field() {
        let max = crate::sweep::MAX_STEPS_PER_COLLISION;
        let ok = Provenance::synthetic(3e-10);
        ok.check_bounds(max).unwrap();
        let refused = |f: &dyn Fn(&mut Provenance), field: &str| {
            let mut p = ok.clone();
            f(&mut p);
            let e = p.check_bounds(max).unwrap_err();
            assert!(e.contains(field), "{field}: {e}");
        };
        refused(&|p| p.stop_rule.check_every_steps = 0, "stop_rule.check_every_steps");
        refused(&|p| p.dt_s = 0.0, "dt_s");
        refused(&|p| p.dt_s = f64::NAN, "dt_s");
        refused(
            &|p| {
                p.dt_s = 1e-12;
                p.stop_rule.max_time_s = 0.5;
            },
            "steps",
        );
        // 1e8 steps recorded every step: a ledger of 1e8 rows.
        refused(
            &|p| {
                p.stop_rule.max_time_s = 1e8 * 3e-10;
                p.record_every_steps = 1;
            },
            "record_every_steps",
        );
        refused(&|p| p.engine.adapter = Some("x".repeat(50 << 20)), "adapter");
        refused(
            &|p| {
                p.unknown.insert("blob".into(), serde_json::Value::String("y".repeat(60 << 20)));
            },
            "does not know (blob)",
        );
        refused(
            &|p| p.projectile_recipe = Some(Recipe::sc(400.0, 0.4, crate::PhiDefinition::Outer, 1)),
            "projectile_recipe.diameter_um",
        );
        // With a step bound of its own (reproduce's --max-steps).
        let e = ok.check_bounds(10).unwrap_err();
        assert!(e.contains("more than the bound of 10"), "{e}");
    }

    #[test]
    fn the_first_workers_provenance_parses_with_the_values_they_ran_with() {
        let p: Provenance = serde_json::from_value(first_workers()).unwrap();
        assert_eq!(
            (p.engine.backend, p.engine.precision, p.engine.adapter.as_deref()),
            (Backend::Cpu, Precision::F64, None)
        );
        assert_eq!((p.commit.as_str(), p.tree_modified.as_str()), ("unknown", "unknown"));
        assert_eq!(p.record_every_steps, crate::ledger::RECORD_EVERY_STEPS);
        assert_eq!(p.energy_tolerance, crate::accuracy::DEFAULT_ENERGY_TOLERANCE);
        assert!(!p.dt_fixed && p.projectile_recipe.is_none() && p.projectile_sha256.is_empty());
        assert_eq!(p.collision.orientation, Orientation::Random);
        assert_eq!(p.collision.seed, 7);
        assert_eq!(p.model.normal_damping, Damping::Viscoelastic);
        assert!(p.model.tangential());
        assert_eq!((p.worker.as_deref(), p.target_artifact.as_deref()), (Some("w1"), Some("bb")));
        assert_eq!(p.projectile.parameters["filling_factor_target"], 0.4);
        assert!(p.unknown.is_empty(), "every key of theirs is known: {:?}", p.unknown);
    }

    #[test]
    fn a_provenance_reads_back_as_it_was_written() {
        let mut p = Provenance::synthetic(2e-10);
        p.projectile_recipe = Some(Recipe::sc(10.0, 0.4, crate::vocab::PhiDefinition::default(), 3));
        p.model.normal_damping = Damping::Constant { c_kg_s: 1e-9 };
        p.model.viscous_damping_kappa = Some(1e-4);
        p.engine.adapter = Some("llvmpipe".into());
        p.worker = Some("w2".into());
        let text = serde_json::to_string(&p).unwrap();
        let back: Provenance = serde_json::from_str(&text).unwrap();
        assert_eq!(back, p);
        // The engine's fields sit at the top level, as the results have always had them.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!((v["backend"].as_str(), v["adapter"].as_str()), (Some("cpu"), Some("llvmpipe")));
        assert!(v.get("engine").is_none() && v.get("target_recipe").is_none(), "{v}");
        // A newer worker's field survives the round trip; known ones are not taken for it.
        let mut newer = v.clone();
        newer["contact_cutoff_r"] = json!(1.05);
        let p: Provenance = serde_json::from_value(newer.clone()).unwrap();
        assert_eq!(p.unknown.keys().collect::<Vec<_>>(), vec!["contact_cutoff_r"], "{:?}", p.unknown);
        assert_eq!(serde_json::to_value(&p).unwrap(), newer);
    }

    #[test]
    fn a_provenance_without_what_reproduce_needs_is_refused_by_name() {
        for (key, why) in
            [("collision", "collision"), ("dt_s", "dt_s"), ("material", "material"), ("backend", "backend")]
        {
            let mut v = first_workers();
            v.as_object_mut().unwrap().remove(key);
            let e = serde_json::from_value::<Provenance>(v).unwrap_err().to_string();
            assert!(e.contains(why), "{key}: {e}");
        }
        let mut v = first_workers();
        v["backend"] = json!("tpu");
        assert!(serde_json::from_value::<Provenance>(v).is_err());
        let mut v = first_workers();
        v["material"]["hardness"] = json!(1.0);
        let e = serde_json::from_value::<Provenance>(v).unwrap_err().to_string();
        assert!(e.contains("hardness"), "{e}");
    }
}
