//! JKR normal interaction with hysteresis (docs/physics.md §3; Johnson, Kendall & Roberts 1971,
//! in the dimensionless form of Wada et al. 2007 eqs. 4–6).
//!
//! With x = a/a0:  δ/δ0 = 3x² − 2x^{1/2},  F/F_c = 4(x³ − x^{3/2}),
//! U/(F_c δ_c) = 4·6^{1/3} [ (4/5)x⁵ − (4/3)x^{7/2} + (1/3)x² ].
//!
//! Only + − × ÷ and sqrt are used, so the same code can run in WGSL f64.

/// 6^{-1/3}: √x at the break point, where dδ/dx = 0.
pub const Y_BREAK: f64 = 0.550_321_208_149_104_4;
/// 6^{1/3}.
pub const CBRT_6: f64 = 1.817_120_592_832_139_7;
/// δ/δ0 at the break point: −(3/2)·6^{-1/3} = −δ_c/δ0.
pub const DELTA_RATIO_BREAK: f64 = -1.5 * Y_BREAK;
/// Most Newton steps of [`jkr_sqrt_radius_ratio_near`]; 5 reach round-off from the
/// cold start over the whole range (tested), the rest is margin.
pub const NEWTON_MAX_STEPS: usize = 8;

/// √(a/a0) on the stable branch (x ≥ 6^{-2/3}) for a given δ/δ0, clamped into
/// [δ_c break, ∞). Never NaN for finite input. Cold start: see
/// [`jkr_sqrt_radius_ratio_near`].
#[inline(always)]
pub fn jkr_sqrt_radius_ratio(delta_over_delta0: f64) -> f64 {
    jkr_sqrt_radius_ratio_near(delta_over_delta0, 0.0)
}

/// h(t) = t √P(t) and h'(t), P(t) = 18y_c² + 12y_c t + 3t².
#[inline(always)]
fn jkr_h(t: f64) -> (f64, f64) {
    let a = Y_BREAK;
    let p = 18.0 * a * a + 12.0 * a * t + 3.0 * t * t;
    let sp = p.sqrt();
    (t * sp, (2.0 * p + t * (12.0 * a + 6.0 * t)) / (2.0 * sp))
}

/// As [`jkr_sqrt_radius_ratio`], started from a guess (the contact's value of the
/// previous step; anything < y_c means none).
///
/// Why this form: in y = √x, δ/δ0 = g(y) = 3y⁴ − 2y has g'(y_c) = 0 at the break point,
/// so Newton on g diverges there. Writing y = y_c + t gives exactly
/// g(y) − g(y_c) = t² P(t) with P(t) > 0, so we solve h(t) = t √P(t) = √(δ/δ0 − g_c)
/// instead: h'(0) = √18 y_c ≠ 0, and h is increasing and convex on t ≥ 0 (tested). So
/// Newton started above the root descends monotonically onto it, and one Newton step
/// from below lands above it. Upper bounds: t ≤ √s/(√18 y_c) and t ≤ (s/3)^{1/4}, and
/// the guess itself (or one step from it). The iteration stops when a step is below
/// 1e-9: with |h''/2h'| < 1 the error is then below 1e-18; at most `NEWTON_MAX_STEPS`
/// (5 reach round-off from the cold start over the whole range, tested).
#[inline(always)]
pub fn jkr_sqrt_radius_ratio_near(delta_over_delta0: f64, y_guess: f64) -> f64 {
    let s = delta_over_delta0 - DELTA_RATIO_BREAK;
    let s = if s > 0.0 { s } else { 0.0 };
    let rs = s.sqrt();
    let a = Y_BREAK;
    let tw = y_guess - a;
    let mut above = f64::INFINITY;
    // The guess's Newton step when the guess lies above the root.
    let mut from_above = None;
    if tw >= 0.0 {
        let (h, dh) = jkr_h(tw);
        let step = (h - rs) / dh;
        let next = tw - step;
        let next = if next > 0.0 { next } else { 0.0 };
        if step.abs() < 1e-9 {
            // Converged from the guess (either side): the error is below 1e-18.
            return a + next;
        }
        // Above the root: the guess itself, or one step from below (convexity).
        if step > 0.0 {
            above = tw;
            from_above = Some(next);
        } else {
            above = next;
        }
    }
    let t_small = rs * (1.0 / (18f64.sqrt() * Y_BREAK));
    let t_large = (rs * (1.0 / 3f64.sqrt())).sqrt();
    let mut t = if t_small < t_large { t_small } else { t_large };
    let mut steps = NEWTON_MAX_STEPS;
    if above < t {
        t = above;
        if let Some(next) = from_above {
            // The descent starts at the guess, whose step is known (it was ≥ 1e-9, so
            // the loop would not have stopped there): take it instead of evaluating
            // h at the guess twice. The iterates are the same bits as before.
            t = next;
            steps -= 1;
        }
    }
    for _ in 0..steps {
        let (h, dh) = jkr_h(t);
        let step = (h - rs) / dh;
        let next = t - step;
        // Monotone descent: never below the root's lower bound 0.
        t = if next > 0.0 { next } else { 0.0 };
        if step < 1e-9 {
            break;
        }
    }
    a + t
}

/// F_n / F_c = 4 (x³ − x^{3/2}) from y = √x. Positive repels.
#[inline(always)]
pub fn jkr_force_ratio(y: f64) -> f64 {
    let y3 = y * y * y;
    4.0 * (y3 * y3 - y3)
}

/// U_n / (F_c δ_c) = 4·6^{1/3} [(4/5)x⁵ − (4/3)x^{7/2} + (1/3)x²] from y = √x.
#[inline(always)]
pub fn jkr_potential_ratio(y: f64) -> f64 {
    let x = y * y;
    let x2 = x * x;
    let x3 = x2 * x;
    4.0 * CBRT_6 * (0.8 * x3 * x2 - (4.0 / 3.0) * x3 * y + x2 / 3.0)
}

/// δ/δ0 = 3x² − 2√x from y = √x (the inverse of [`jkr_sqrt_radius_ratio`]).
#[inline(always)]
pub fn jkr_delta_ratio(y: f64) -> f64 {
    let x = y * y;
    3.0 * x * x - 2.0 * y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constants_are_what_they_say() {
        assert!((Y_BREAK - 6f64.powf(-1.0 / 3.0)).abs() < 2e-16);
        assert!((CBRT_6 - 6f64.cbrt()).abs() < 1e-15);
    }

    /// docs/physics.md §3 check values.
    #[test]
    fn check_values() {
        // δ = 0: x = (2/3)^{2/3}, F = −8/9 F_c, U = −0.84661 F_c δ_c
        let y = jkr_sqrt_radius_ratio(0.0);
        assert!((y * y - (2f64 / 3.0).powf(2.0 / 3.0)).abs() < 1e-14);
        assert!((jkr_force_ratio(y) + 8.0 / 9.0).abs() < 1e-13);
        assert!((jkr_potential_ratio(y) + 0.84661).abs() < 1e-5);
        // δ = δ0: x = 1, F = 0, U = −1.4537
        let y = jkr_sqrt_radius_ratio(1.0);
        assert!((y - 1.0).abs() < 1e-15);
        assert!(jkr_force_ratio(y).abs() < 1e-13);
        assert!((jkr_potential_ratio(y) + 1.4537).abs() < 1e-4);
        // break: x = 6^{-2/3}, F = −5/9 F_c, U = +0.088889
        let y = jkr_sqrt_radius_ratio(DELTA_RATIO_BREAK);
        assert!((y * y - 0.30285).abs() < 1e-5);
        assert!((jkr_force_ratio(y) + 5.0 / 9.0).abs() < 1e-13);
        assert!((jkr_potential_ratio(y) - 0.088889).abs() < 1e-6);
        // E_break = U(−δ_c) − U(δ0) = 1.5426 F_c δ_c
        let e_break = jkr_potential_ratio(Y_BREAK) - jkr_potential_ratio(1.0);
        assert!((e_break - 1.5426).abs() < 1e-4, "{e_break}");
    }

    /// Residual of the solver over δ ∈ [−δ_c, 1000 δ0], dense near the break point.
    #[test]
    fn solver_residual_over_whole_range() {
        let mut worst: f64 = 0.0;
        let n = 200_000;
        for k in 0..=n {
            let u = k as f64 / n as f64;
            // u^6 crowds samples next to the break point, where the problem is delicate
            let rel = DELTA_RATIO_BREAK + (1000.0 - DELTA_RATIO_BREAK) * u.powi(6);
            let y = jkr_sqrt_radius_ratio(rel);
            assert!(y.is_finite() && y >= Y_BREAK, "rel {rel} -> y {y}");
            let res = (jkr_delta_ratio(y) - rel).abs() / rel.abs().max(1.0);
            worst = worst.max(res);
        }
        assert!(worst < 1e-13, "worst residual {worst}");
        // warm starts from anywhere (above, below, far, near) converge as well
        let mut worst_warm: f64 = 0.0;
        for k in 0..20_000u64 {
            let u = ((k * 7919) % 20_000) as f64 / 20_000.0;
            let rel = DELTA_RATIO_BREAK + (1000.0 - DELTA_RATIO_BREAK) * u.powi(6);
            let guess = Y_BREAK + 5.0 * ((k * 104_729) % 1000) as f64 / 1000.0;
            let y = jkr_sqrt_radius_ratio_near(rel, guess);
            assert!(y.is_finite() && y >= Y_BREAK);
            worst_warm = worst_warm.max((jkr_delta_ratio(y) - rel).abs() / rel.abs().max(1.0));
        }
        assert!(worst_warm < 1e-13, "worst warm-start residual {worst_warm}");
        // out-of-range and non-finite-adjacent inputs stay finite and on the branch
        for rel in [-10.0, DELTA_RATIO_BREAK - 1e-12, -0.0, 1e6] {
            let y = jkr_sqrt_radius_ratio(rel);
            assert!(y.is_finite() && y >= Y_BREAK);
        }
    }

    /// F = dU/dδ by central differences over the whole range (in units F_c, F_c δ_c, δ0).
    /// Near the break F − F_b grows like √(δ + δ_c), so the step shrinks with the
    /// distance s to it: the truncation error (h²/6)·F‴ stays below 1e-7 for s ≥ 1e-3.
    #[test]
    fn force_is_derivative_of_potential() {
        // U/(F_c δ_c) per δ/δ0 → multiply by δ_c/δ0 = 3/(2·6^{1/3}) to get F/F_c.
        let dc_over_d0 = 1.5 / CBRT_6;
        let n = 4000;
        for k in 0..=n {
            let u = k as f64 / n as f64;
            let s = 1e-3 + (1000.0 - DELTA_RATIO_BREAK) * u.powi(4);
            let rel = DELTA_RATIO_BREAK + s;
            let h = (1e-6 * rel.abs().max(0.05)).min(1e-4 * s);
            let du = jkr_potential_ratio(jkr_sqrt_radius_ratio(rel + h))
                - jkr_potential_ratio(jkr_sqrt_radius_ratio(rel - h));
            let fd = du / (2.0 * h) * dc_over_d0;
            let f = jkr_force_ratio(jkr_sqrt_radius_ratio(rel));
            let tol = 1e-6 * f.abs().max(1.0);
            assert!((fd - f).abs() < tol, "rel {rel}: dU/dδ {fd} vs F {f}");
        }
    }
}
