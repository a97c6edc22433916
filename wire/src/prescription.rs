//! Beyond the sizes run, flagged (issue 38, item 5): from a sweep over three or more
//! equal-size pairs, each regime boundary v*(φ, D) fitted as a power law in the
//! diameter D per φ column, v* = v₁ (D / 1 µm)^α, with its uncertainty from the
//! brackets, and the range of sizes it was fitted over. A coagulation code may use it
//! outside the sizes run only where it asks to (`bouncemap.Model(…, outside="fit")` in
//! Python, never by default), and is told how far it extrapolates (docs/model.md).

use crate::map::Boundary;
use crate::Outcome;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The fewest sizes a fit takes (two points always fit a line: no uncertainty).
pub const MIN_SIZES: usize = 3;

/// One boundary's power law in D at one φ column (impact parameter index 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Prescription {
    pub phi_index: usize,
    pub filling_factor: f64,
    pub from: Outcome,
    pub to: Outcome,
    /// The sizes fitted (µm, equal pairs) and the boundary at each (`v_star`, in the
    /// model's velocity unit), as the sweep measured them.
    pub diameters_um: Vec<f64>,
    pub v_star: Vec<f64>,
    /// v* at D = 1 µm (model's velocity unit) and the exponent α, each with its
    /// standard error from the brackets (a point's log-uncertainty is half its bracket
    /// in ln v, combined with the scatter about the line where that is larger).
    pub v_at_1um: f64,
    pub exponent: f64,
    pub exponent_sd: f64,
    pub ln_v_at_1um_sd: f64,
    /// The sizes the fit holds for without extrapolating: [smallest, largest] fitted.
    pub valid_um: [f64; 2],
}

impl Prescription {
    /// v* at diameter `d_um`, and how far that extrapolates: 1 inside the fitted range,
    /// else the factor by which `d_um` lies beyond its nearer end.
    pub fn v_star_at(&self, d_um: f64) -> (f64, f64) {
        let v = self.v_at_1um * d_um.powf(self.exponent);
        let [lo, hi] = self.valid_um;
        let beyond = if d_um < lo {
            lo / d_um
        } else if d_um > hi {
            d_um / hi
        } else {
            1.0
        };
        (v, beyond)
    }
}

/// The prescriptions of a map's boundaries: for each (φ column, from, to) at impact
/// parameter index 0 that at least `MIN_SIZES` equal-size pairs share (one boundary
/// each), a weighted least-squares line through (ln D, ln v*).
pub fn fit(boundaries: &[Boundary], size_pairs_um: &[[f64; 2]]) -> Vec<Prescription> {
    // (φ, from, to) → (D, v*, σ of ln v*) per equal size pair with exactly one such boundary.
    let mut points: BTreeMap<(usize, Outcome, Outcome), Vec<Point>> = BTreeMap::new();
    let mut phi_of: BTreeMap<usize, f64> = BTreeMap::new();
    let mut count: BTreeMap<(usize, usize, Outcome, Outcome), usize> = BTreeMap::new();
    for b in boundaries.iter().filter(|b| b.b_index == 0) {
        *count.entry((b.size_index, b.phi_index, b.from, b.to)).or_default() += 1;
    }
    for b in boundaries.iter().filter(|b| b.b_index == 0) {
        let Some([p, t]) = size_pairs_um.get(b.size_index).copied() else { continue };
        let ok = p == t && p > 0.0 && b.v_star > 0.0 && b.v_low > 0.0 && b.v_high >= b.v_low;
        if !ok || count[&(b.size_index, b.phi_index, b.from, b.to)] != 1 {
            continue;
        }
        let sigma = 0.5 * (b.v_high.ln() - b.v_low.ln());
        points.entry((b.phi_index, b.from, b.to)).or_default().push((p, b.v_star, sigma));
        phi_of.insert(b.phi_index, b.filling_factor);
    }
    let mut out = Vec::new();
    for ((phi_index, from, to), mut pts) in points {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        pts.dedup_by(|a, b| a.0 == b.0);
        if pts.len() < MIN_SIZES {
            continue;
        }
        let Some(line) = weighted_line(&pts) else { continue };
        out.push(Prescription {
            phi_index,
            filling_factor: phi_of[&phi_index],
            from,
            to,
            diameters_um: pts.iter().map(|p| p.0).collect(),
            v_star: pts.iter().map(|p| p.1).collect(),
            v_at_1um: line.intercept.exp(),
            exponent: line.slope,
            exponent_sd: line.slope_sd,
            ln_v_at_1um_sd: line.intercept_sd,
            valid_um: [pts[0].0, pts[pts.len() - 1].0],
        });
    }
    out
}

/// A size's boundary: (D µm, v*, σ of ln v*).
type Point = (f64, f64, f64);

struct Line {
    intercept: f64,
    slope: f64,
    intercept_sd: f64,
    slope_sd: f64,
}

/// ln v = a + α ln D through (D, v, σ) with weights 1/σ² (σ floored at 1e-3: a bracket
/// of zero width is not infinitely certain); the standard errors scaled by the reduced
/// χ² where the points scatter more than their brackets say.
fn weighted_line(pts: &[Point]) -> Option<Line> {
    let n = pts.len() as f64;
    let w: Vec<f64> = pts.iter().map(|p| 1.0 / p.2.max(1e-3).powi(2)).collect();
    let (x, y): (Vec<f64>, Vec<f64>) = pts.iter().map(|p| (p.0.ln(), p.1.ln())).unzip();
    let sw: f64 = w.iter().sum();
    let sx: f64 = w.iter().zip(&x).map(|(w, x)| w * x).sum();
    let sy: f64 = w.iter().zip(&y).map(|(w, y)| w * y).sum();
    let sxx: f64 = w.iter().zip(&x).map(|(w, x)| w * x * x).sum();
    let sxy: f64 = w.iter().zip(&x).zip(&y).map(|((w, x), y)| w * x * y).sum();
    let det = sw * sxx - sx * sx;
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let slope = (sw * sxy - sx * sy) / det;
    let intercept = (sxx * sy - sx * sxy) / det;
    let chi2: f64 = w.iter().zip(&x).zip(&y).map(|((w, x), y)| w * (y - intercept - slope * x).powi(2)).sum();
    let scale = (chi2 / (n - 2.0)).max(1.0);
    Some(Line { intercept, slope, intercept_sd: (scale * sxx / det).sqrt(), slope_sd: (scale * sw / det).sqrt() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boundary(size_index: usize, phi_index: usize, v_star: f64, half_bracket: f64) -> Boundary {
        Boundary {
            size_index,
            phi_index,
            b_index: 0,
            filling_factor: 0.3 + 0.05 * phi_index as f64,
            from: Outcome::Sticking,
            to: Outcome::Bouncing,
            v_low: v_star / half_bracket,
            v_high: v_star * half_bracket,
            v_star,
            undecided: 0,
            inaccurate: 0,
            max_energy_error_rel: None,
            dt_s: None,
        }
    }

    /// Boundaries on an exact power law v* = 2 (D/µm)^-0.8 are fitted back to it, with
    /// an uncertainty from their brackets; the range of validity is the sizes fitted.
    #[test]
    fn a_power_law_is_fitted_back_with_its_uncertainty() {
        let pairs: [[f64; 2]; 4] = [[6.0, 6.0], [8.0, 8.0], [10.0, 10.0], [12.0, 12.0]];
        let bs: Vec<Boundary> =
            pairs.iter().enumerate().map(|(k, p)| boundary(k, 0, 2.0 * p[0].powf(-0.8), 1.5)).collect();
        let f = fit(&bs, &pairs);
        assert_eq!(f.len(), 1);
        let p = &f[0];
        assert!((p.exponent + 0.8).abs() < 1e-9 && (p.v_at_1um - 2.0).abs() < 1e-9, "{p:?}");
        // σ of ln v* = ln 1.5 ≈ 0.405 per point over ln D in [1.79, 2.48]: α ± ~1.
        assert!(p.exponent_sd > 0.5 && p.exponent_sd < 2.0, "{}", p.exponent_sd);
        assert_eq!(p.valid_um, [6.0, 12.0]);
        let (v, beyond) = p.v_star_at(30.0);
        assert!((v - 2.0 * 30f64.powf(-0.8)).abs() < 1e-9 && (beyond - 2.5).abs() < 1e-12);
        assert_eq!(p.v_star_at(8.0).1, 1.0);
    }

    /// Two sizes, unequal pairs, or a column with two boundaries of the same kind in one
    /// size are not fitted: nothing is extrapolated from what cannot be fitted.
    #[test]
    fn too_few_sizes_unequal_pairs_and_ambiguous_columns_give_no_fit() {
        let two = [[6.0, 6.0], [8.0, 8.0]];
        assert!(fit(&[boundary(0, 0, 1.0, 1.2), boundary(1, 0, 0.8, 1.2)], &two).is_empty());
        let unequal = [[6.0, 12.0], [8.0, 12.0], [10.0, 12.0]];
        let bs: Vec<Boundary> = (0..3).map(|k| boundary(k, 0, 1.0 - 0.1 * k as f64, 1.2)).collect();
        assert!(fit(&bs, &unequal).is_empty());
        let equal = [[6.0, 6.0], [8.0, 8.0], [10.0, 10.0]];
        let mut bs: Vec<Boundary> = (0..3).map(|k| boundary(k, 0, 1.0 - 0.1 * k as f64, 1.2)).collect();
        assert_eq!(fit(&bs, &equal).len(), 1);
        bs.push(boundary(1, 0, 3.0, 1.2));
        assert!(fit(&bs, &equal).is_empty(), "size 1 has two sticking→bouncing boundaries");
    }
}
