//! The model a scene asks for (docs/physics.md §3–7): which laws are on, elastic or
//! inelastic, which normal damping, walls and viscous damping, resolved from the scene's
//! effects once and shared by both backends.

use crate::scene::{Effect, NormalDampingKind, Scene};
use crate::KernelError;

/// The resolved effect set is plain data shared with the wire (results record it).
pub use wire::provenance::{Damping, Law, Model};

pub(crate) fn model_from_scene(scene: &Scene) -> Result<Model, KernelError> {
    let has = |e: Effect| scene.effects.contains(&e);
    let law = |on: Effect, inel: Effect| {
        if !has(on) {
            Law::Off
        } else if has(inel) || has(Effect::Inelastic) {
            Law::Inelastic
        } else {
            Law::Elastic
        }
    };
    for (inel, base) in [
        (Effect::InelasticSliding, Effect::Sliding),
        (Effect::InelasticRolling, Effect::Rolling),
        (Effect::InelasticTwisting, Effect::Twisting),
    ] {
        if has(inel) && !has(base) {
            return Err(KernelError::invalid(
                "effects",
                format!("{inel:?} needs the elastic law {base:?} declared too"),
            ));
        }
    }
    let normal_damping = if !has(Effect::NormalDamping) {
        if scene.normal_damping_c_kg_s.is_some() {
            return Err(KernelError::invalid(
                "normal_damping_c_kg_s",
                "given but the effect \"normal_damping\" is not declared",
            ));
        }
        Damping::None
    } else {
        match scene.normal_damping {
            NormalDampingKind::Viscoelastic => Damping::Viscoelastic,
            NormalDampingKind::Constant => {
                let c = scene.normal_damping_c_kg_s.ok_or_else(|| {
                    KernelError::invalid("normal_damping_c_kg_s", "required by normal_damping \"constant\"")
                })?;
                if !(c.is_finite() && c >= 0.0) {
                    return Err(KernelError::invalid(
                        "normal_damping_c_kg_s",
                        format!("must be a finite number >= 0, got {c}"),
                    ));
                }
                Damping::Constant { c_kg_s: c }
            }
        }
    };
    if !scene.walls.is_empty() && !has(Effect::Walls) {
        return Err(KernelError::invalid("walls", "walls are given but the effect \"walls\" is not declared"));
    }
    let viscous_damping_kappa = if has(Effect::ViscousDamping) {
        let k = scene.viscous_damping_kappa.unwrap_or(1e-4);
        if !(k.is_finite() && (0.0..1.0).contains(&k)) {
            return Err(KernelError::invalid("viscous_damping_kappa", format!("must lie in [0, 1), got {k}")));
        }
        Some(k)
    } else {
        if scene.viscous_damping_kappa.is_some() {
            return Err(KernelError::invalid(
                "viscous_damping_kappa",
                "given but the effect \"viscous_damping\" is not declared",
            ));
        }
        None
    };
    Ok(Model {
        normal_damping,
        sliding: law(Effect::Sliding, Effect::InelasticSliding),
        rolling: law(Effect::Rolling, Effect::InelasticRolling),
        twisting: law(Effect::Twisting, Effect::InelasticTwisting),
        walls: has(Effect::Walls),
        viscous_damping_kappa,
        twist_modulus: scene.twist_modulus,
    })
}
