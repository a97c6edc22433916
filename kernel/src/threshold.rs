//! The sticking threshold of two monomers: the highest head-on speed at which a pair
//! stays in contact, found by bisection on any backend (docs/physics.md §11 has the
//! analytic value for normal forces alone; the tests and `bench accuracy` measure it).

use crate::backend::Backend;
use crate::material::Material;
use crate::scene::{Effect, Particles, Scene};
use crate::KernelError;

/// Two monomers of `material` on the x axis, just apart (a gap of 1e-3 r), approaching
/// at relative speed `v` (m/s) along the line of centres.
pub fn head_on(material: &Material, v: f64, effects: &[Effect], dt: f64) -> Scene {
    let x = material.radius_m * (1.0 + 0.5e-3);
    let particles = Particles {
        velocities_m_s: vec![[0.5 * v, 0.0, 0.0], [-0.5 * v, 0.0, 0.0]],
        ..Particles::at(vec![[-x, 0.0, 0.0], [x, 0.0, 0.0]])
    };
    let material = crate::scene::MaterialSpec::Custom(material.clone());
    Scene { effects: effects.to_vec(), dt_s: dt, material, ..Scene::new(particles, 0.0) }
}

/// Whether the head-on pair at `v` sticks: it touched, and after `time_s` it is in
/// contact. (A pair that separates flies apart for good: no force acts between
/// monomers out of contact.)
pub fn sticks(
    backend: &Backend,
    material: &Material,
    v: f64,
    effects: &[Effect],
    dt: f64,
    time_s: f64,
) -> Result<bool, KernelError> {
    let mut sim = backend.create(&head_on(material, v, effects, dt))?;
    sim.set_split(1);
    sim.advance((time_s / dt).round() as u64)?;
    if sim.touched_step()?.is_none() {
        return Err(KernelError::invalid("velocity", format!("the pair at {v} m/s never touched in {time_s:e} s")));
    }
    Ok(sim.ledger_row()?.contacts == 1)
}

/// The threshold by bisection on [lo, hi] (m/s) to a width of `rel` relative; `None`
/// when [lo, hi] does not bracket it (the pair bounces at `lo` or sticks at `hi`).
pub fn sticking_threshold(
    backend: &Backend,
    material: &Material,
    effects: &[Effect],
    dt: f64,
    time_s: f64,
    (mut lo, mut hi): (f64, f64),
    rel: f64,
) -> Result<Option<f64>, KernelError> {
    if !sticks(backend, material, lo, effects, dt, time_s)? || sticks(backend, material, hi, effects, dt, time_s)? {
        return Ok(None);
    }
    while hi - lo > rel * lo {
        let mid = 0.5 * (lo + hi);
        if sticks(backend, material, mid, effects, dt, time_s)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(Some(0.5 * (lo + hi)))
}
