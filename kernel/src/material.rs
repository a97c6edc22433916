//! Material data (docs/physics.md §1) and the derived contact constants (§2).

/// The material and the twist-modulus choice are plain data shared with the wire
/// (results record them in their provenance).
pub use wire::provenance::{Material, TwistModulus};

/// Constants of one contact kind: monomer–monomer (reduced radius R = r/2) or
/// monomer–wall (R = r), docs/physics.md §2 and §6.
#[derive(Clone, Copy, Debug)]
pub struct ContactConstants {
    /// Reduced radius R (m).
    pub reduced_radius: f64,
    /// Monomer radius r (m): the lever arm of the sliding spring.
    pub radius: f64,
    pub e_star: f64,
    pub g_star: f64,
    /// Equilibrium contact radius a0 (m).
    pub a0: f64,
    /// Equilibrium overlap δ0 (m).
    pub delta0: f64,
    /// Critical stretch δ_c (m): the contact breaks at δ < −δ_c.
    pub delta_c: f64,
    /// Pull-off force F_c (N).
    pub f_c: f64,
    pub k_roll: f64,
    pub k_slide: f64,
    pub k_twist: f64,
    /// Critical sliding displacement ζ_c (m).
    pub crit_slide: f64,
    /// Critical rolling displacement ξ_c (m).
    pub crit_roll: f64,
    /// Critical twisting angle φ_c (rad).
    pub crit_twist: f64,
    /// Viscoelastic damping coefficient C (kg/(m s)): F_d = C a δ̇ (§4).
    pub viscoelastic_c: f64,
}

impl ContactConstants {
    pub fn new(m: &Material, reduced_radius: f64, twist: TwistModulus) -> ContactConstants {
        let nu = m.poisson_ratio;
        let e_star = m.youngs_modulus_pa / (2.0 * (1.0 - nu * nu));
        let g = m.youngs_modulus_pa / (2.0 * (1.0 + nu));
        let g_star = g / (2.0 * (2.0 - nu));
        let rr = reduced_radius;
        let a0 = libm::cbrt(9.0 * std::f64::consts::PI * m.surface_energy_j_m2 * rr * rr / e_star);
        let delta0 = a0 * a0 / (3.0 * rr);
        let delta_c = a0 * a0 / (2.0 * libm::cbrt(6.0) * rr);
        let f_c = 3.0 * std::f64::consts::PI * m.surface_energy_j_m2 * rr;
        let twist_g = match twist {
            TwistModulus::Reduced => g_star,
            TwistModulus::HalfShear => g / 2.0,
        };
        ContactConstants {
            reduced_radius: rr,
            radius: m.radius_m,
            e_star,
            g_star,
            a0,
            delta0,
            delta_c,
            f_c,
            k_roll: m.rolling_modifier * 4.0 * f_c / rr,
            k_slide: m.sliding_modifier * 8.0 * g_star * a0,
            k_twist: m.twisting_modifier * (16.0 / 3.0) * twist_g * a0 * a0 * a0,
            crit_slide: (2.0 - nu) * a0 / (16.0 * std::f64::consts::PI),
            crit_roll: m.critical_rolling_m,
            crit_twist: 1.0 / (16.0 * std::f64::consts::PI),
            viscoelastic_c: 2.0 * m.viscoelastic_time_s * e_star / (nu * nu),
        }
    }
}

/// Everything the kernel derives from a material.
#[derive(Clone, Copy, Debug)]
pub struct Derived {
    pub radius: f64,
    pub mass: f64,
    pub inertia: f64,
    /// Monomer–monomer contacts (R = r/2).
    pub pair: ContactConstants,
    /// Monomer–wall contacts (R = r, §6).
    pub wall: ContactConstants,
    /// Period of the sliding spring T_s = 2π √(m / k_s) (s).
    pub sliding_period_s: f64,
    /// Contact time scale t_c = √(m δ_c / F_c) (s).
    pub contact_time_s: f64,
}

impl Derived {
    pub fn new(m: &Material, twist: TwistModulus) -> Derived {
        let r = m.radius_m;
        let mass = 4.0 / 3.0 * std::f64::consts::PI * r * r * r * m.density_kg_m3;
        let pair = ContactConstants::new(m, r / 2.0, twist);
        let wall = ContactConstants::new(m, r, twist);
        Derived {
            radius: r,
            mass,
            inertia: 0.4 * mass * r * r,
            pair,
            wall,
            sliding_period_s: 2.0 * std::f64::consts::PI * (mass / pair.k_slide).sqrt(),
            contact_time_s: (mass * pair.delta_c / pair.f_c).sqrt(),
        }
    }

    /// The largest time step the kernel accepts without being told otherwise: 0.05 T_s (§2).
    pub fn max_dt_s(&self) -> f64 {
        0.05 * self.sliding_period_s
    }
}
