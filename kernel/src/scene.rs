//! The scene file: the boundary format of `bouncemap simulate` (JSON, SI units).
//!
//! A scene is particles + initial contacts + material + the effects it needs +
//! integration settings. Only the declared effects are simulated.

use crate::material::{Material, TwistModulus};
use crate::KernelError;
use serde::{Deserialize, Serialize};

/// The default time step (docs/physics.md §2), written once, in `wire`.
pub const DEFAULT_DT_S: f64 = wire::sweep::DEFAULT_DT_S;
/// Most steps a scene runs (`duration_s / dt_s`) unless it sets `max_steps`: 1e9
/// steps is 0.3 s of simulated time at the default dt, days of wall time even for a
/// small scene. A scene asking for more is almost always a typo in a unit.
pub const DEFAULT_MAX_STEPS: u64 = 1_000_000_000;
/// Most ledger rows a run keeps in memory (`steps / record_every_steps`; ~150 bytes each).
pub const MAX_LEDGER_ROWS: u64 = 10_000_000;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// `"silicate"` or a full material object.
    #[serde(default)]
    pub material: MaterialSpec,
    pub particles: Particles,
    /// `"auto"` (every pair closer than 2r is a contact at t = 0), `"none"`, or a list.
    #[serde(default)]
    pub initial_contacts: InitialContacts,
    /// What the scene simulates besides JKR normal forces (always on). Absent: the full
    /// collision model (`normal_damping`, `sliding`, `rolling`, `twisting`, `inelastic`).
    #[serde(default = "default_effects")]
    pub effects: Vec<Effect>,
    /// **CHOICE** `normal_damping` (§4), used when the effect `normal_damping` is declared.
    #[serde(default)]
    pub normal_damping: NormalDampingKind,
    /// Coefficient c (kg/s) of `normal_damping: "constant"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal_damping_c_kg_s: Option<f64>,
    /// **CHOICE** `twist_modulus` (§2).
    #[serde(default)]
    pub twist_modulus: TwistModulus,
    /// Plane walls (effect `walls`, §6).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub walls: Vec<Wall>,
    /// κ of global viscous damping (effect `viscous_damping`, §7); default 1e-4.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub viscous_damping_kappa: Option<f64>,
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    pub duration_s: f64,
    /// A ledger row every this many steps (and at the start and end).
    #[serde(default = "default_record")]
    pub record_every_steps: u64,
    /// Accept dt > 0.05 T_s (§2). Results are then unreliable: the sliding spring is
    /// resolved by fewer than 20 steps.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_large_dt: bool,
    /// Raise the step limit (`DEFAULT_MAX_STEPS`) for a scene that really runs longer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<u64>,
    /// Simulated time already elapsed (a resumed final state starts there).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub start_time_s: f64,
    /// How the backend that wrote this state had its contacts laid out, so that a
    /// resumed run sums in the same order and continues bit for bit (a final state and
    /// a checkpoint carry it); absent: contacts in list order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact_layout: Option<ContactLayout>,
    /// The walls' contacts as a run left them (a final state and a checkpoint carry it,
    /// so that a resumed compaction continues where it stopped); absent: every monomer
    /// that overlaps a wall at the start touches it anew.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_state: Option<WallState>,
}

/// The monomer–wall contacts of a running state (docs/physics.md §6).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallState {
    pub contacts: Vec<WallContactSpec>,
    /// Per monomer, the walls' force and torque of the last step (what removing the
    /// walls takes out of the forces); empty when no monomer touches a wall.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub forces_n: Vec<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub torques_n_m: Vec<[f64; 3]>,
}

/// One monomer–wall contact: the pointer in the monomer's body frame, the sliding
/// anchor relative to the wall's reference point now, the twist, the δ and the force of
/// the last step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallContactSpec {
    pub monomer: usize,
    pub wall: usize,
    pub n1: [f64; 3],
    pub anchor_m: [f64; 3],
    pub twist_rad: f64,
    pub delta_prev_m: f64,
    pub force_prev_n: [f64; 3],
}

/// The contact store of a run at a step (with `initial_contacts` a list). The CPU
/// backend's: which listed contact each entry of the dense store holds, the free entries
/// in the order they will be reused, and each listed contact's slot on its i and on its
/// j. The GPU backend's: each contact's slot on its owner i (`slots[k][0]`). A backend
/// uses only its own layout.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactLayout {
    /// Whose layout this is (`cpu` when absent).
    #[serde(default)]
    pub backend: LayoutOf,
    /// Per store entry: the index into `initial_contacts`, or null for a free entry.
    pub entries: Vec<Option<u32>>,
    /// The free entries, the next one to be reused last.
    pub free: Vec<u32>,
    /// Per listed contact: its slot among i's slots and among j's.
    pub slots: Vec<[u8; 2]>,
}

fn is_false(b: &bool) -> bool {
    !*b
}
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}
fn default_dt() -> f64 {
    DEFAULT_DT_S
}
fn default_record() -> u64 {
    100
}
pub fn default_effects() -> Vec<Effect> {
    vec![Effect::NormalDamping, Effect::Sliding, Effect::Rolling, Effect::Twisting, Effect::Inelastic]
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(untagged)]
pub enum MaterialSpec {
    Named(String),
    Custom(Material),
}

impl Default for MaterialSpec {
    fn default() -> Self {
        MaterialSpec::Named("silicate".into())
    }
}

impl MaterialSpec {
    /// A material as a scene names it: a built-in by name, any other in full.
    pub fn of(m: &Material) -> MaterialSpec {
        match m.builtin() {
            Some(b) => MaterialSpec::Named(b.name().into()),
            None => MaterialSpec::Custom(m.clone()),
        }
    }

    pub fn resolve(&self) -> Result<Material, KernelError> {
        match self {
            MaterialSpec::Named(n) => n.parse::<wire::vocab::SweepMaterial>().map(|m| m.material()).map_err(|e| {
                KernelError::invalid("material", format!("{e}; or give the full object (docs/scene-format.md)"))
            }),
            MaterialSpec::Custom(m) => {
                m.validate().map_err(|(f, msg)| KernelError::invalid(&f, msg))?;
                Ok(m.clone())
            }
        }
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Particles {
    pub positions_m: Vec<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub velocities_m_s: Vec<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub angular_velocities_rad_s: Vec<[f64; 3]>,
    /// Unit quaternions (w, x, y, z); identity when absent.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub orientations: Vec<[f64; 4]>,
    /// Forces and torques of the last step (a final state carries them so that a
    /// resumed run continues the Verlet scheme exactly); recomputed when absent.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub forces_n: Vec<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub torques_n_m: Vec<[f64; 3]>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(untagged)]
pub enum InitialContacts {
    Rule(ContactRule),
    List(Vec<ContactSpec>),
}

impl Default for InitialContacts {
    fn default() -> Self {
        InitialContacts::Rule(ContactRule::Auto)
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ContactRule {
    /// Every pair closer than 2r at t = 0.
    Auto,
    None,
}

/// One contact of the initial state. Missing pointers mean a fresh contact
/// (n1 = −n_c, n2 = +n_c); missing previous δ means the actual δ (§4).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSpec {
    pub i: usize,
    pub j: usize,
    /// Contact pointer on i, in i's body frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n1: Option<[f64; 3]>,
    /// Contact pointer on j, in j's body frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n2: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub twist_rad: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_prev_m: Option<f64>,
    /// n_c of the previous step (for the twist trapezoid rule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal_prev: Option<[f64; 3]>,
    /// √(a/a0) of the last evaluation, the contact-radius solver's warm start (a
    /// resumed run starts the solver where the interrupted one would have).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_prev: Option<f64>,
}

/// The backend a `ContactLayout` belongs to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LayoutOf {
    #[default]
    Cpu,
    Gpu,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Effect {
    NormalDamping,
    Sliding,
    Rolling,
    Twisting,
    /// All three inelastic limits.
    Inelastic,
    InelasticSliding,
    InelasticRolling,
    InelasticTwisting,
    Walls,
    ViscousDamping,
}

#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum NormalDampingKind {
    #[default]
    Viscoelastic,
    Constant,
}

/// A plane wall: particles live on the side its normal points to. It moves at a
/// prescribed constant velocity (compaction) or stays.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    pub point_m: [f64; 3],
    pub normal: [f64; 3],
    #[serde(default)]
    pub velocity_m_s: [f64; 3],
}

impl Particles {
    /// Monomers at these positions, at rest, unrotated.
    pub fn at(positions_m: Vec<[f64; 3]>) -> Particles {
        Particles { positions_m, ..Default::default() }
    }
}

impl Scene {
    /// A scene of these particles with the defaults a scene file has when it names only
    /// its particles and duration: silicate, contacts `auto`, the full collision model,
    /// viscoelastic damping, the default dt, a ledger row every 100 steps.
    pub fn new(particles: Particles, duration_s: f64) -> Scene {
        Scene {
            name: None,
            material: MaterialSpec::default(),
            particles,
            initial_contacts: InitialContacts::default(),
            effects: default_effects(),
            normal_damping: NormalDampingKind::default(),
            normal_damping_c_kg_s: None,
            twist_modulus: TwistModulus::default(),
            walls: Vec::new(),
            viscous_damping_kappa: None,
            dt_s: default_dt(),
            duration_s,
            record_every_steps: default_record(),
            allow_large_dt: false,
            max_steps: None,
            start_time_s: 0.0,
            contact_layout: None,
            wall_state: None,
        }
    }

    /// This scene in material `m`, at its default step (`Material::default_dt_s`:
    /// silicate's is the scenes' default): aggregates' scenes and collisions.
    pub fn in_material(mut self, m: &Material) -> Scene {
        self.material = MaterialSpec::of(m);
        self.dt_s = m.default_dt_s();
        self
    }

    pub fn from_json(text: &str) -> Result<Scene, KernelError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." { "scene".to_string() } else { path };
            KernelError::invalid(&field, e.into_inner().to_string())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value constructor and the file format agree on every default.
    #[test]
    fn a_scene_value_has_the_defaults_of_a_minimal_file() {
        let file = Scene::from_json(r#"{"particles": {"positions_m": [[0, 0, 1e-6]]}, "duration_s": 2e-9}"#).unwrap();
        let value = Scene::new(Particles::at(vec![[0.0, 0.0, 1e-6]]), 2e-9);
        assert_eq!(serde_json::to_value(&file).unwrap(), serde_json::to_value(&value).unwrap());
    }
}
