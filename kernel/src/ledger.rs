//! The energy ledger (docs/physics.md §8), all in J.

/// Dissipation channels, in ledger order.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Dissipation {
    pub contact: f64,
    pub rolling: f64,
    pub sliding: f64,
    pub twisting: f64,
    pub damping: f64,
    pub wall: f64,
    pub viscous: f64,
}

impl Dissipation {
    pub fn add(&mut self, o: &Dissipation) {
        self.contact += o.contact;
        self.rolling += o.rolling;
        self.sliding += o.sliding;
        self.twisting += o.twisting;
        self.damping += o.damping;
        self.wall += o.wall;
        self.viscous += o.viscous;
    }
    pub fn total(&self) -> f64 {
        self.contact + self.rolling + self.sliding + self.twisting + self.damping + self.wall + self.viscous
    }
}

/// Contact potentials.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Potentials {
    pub normal: f64,
    pub roll: f64,
    pub slide: f64,
    pub twist: f64,
}

impl Potentials {
    pub fn add(&mut self, o: &Potentials) {
        self.normal += o.normal;
        self.roll += o.roll;
        self.slide += o.slide;
        self.twist += o.twist;
    }
    pub fn total(&self) -> f64 {
        self.normal + self.roll + self.slide + self.twist
    }
}

/// A row of the ledger: the one wire type (`wire::ledger::LedgerRow`, issue 29) the
/// kernel records, the worker uploads and the coordinator serves.
pub use wire::ledger::LedgerRow;

/// The dissipation booked up to this row (a resumed run continues from it).
pub fn dissipation_of(row: &LedgerRow) -> Dissipation {
    Dissipation {
        contact: row.diss_contact,
        rolling: row.diss_rolling,
        sliding: row.diss_sliding,
        twisting: row.diss_twisting,
        damping: row.diss_damping,
        wall: row.diss_wall,
        viscous: row.diss_viscous,
    }
}

/// The measure of integration error: the largest |E_total(t) − E_total(0)| over
/// the largest E_kin + E_rot seen (the bound potential would hide errors).
/// NaN if any row's total or kinetic energy is not finite: a NaN would pass every
/// comparison (`f64::max` drops it), and a ledger that is not finite measures nothing.
pub fn energy_error_rel(rows: &[LedgerRow]) -> f64 {
    let Some(first) = rows.first() else {
        return 0.0;
    };
    if rows.iter().any(|r| !(r.e_total.is_finite() && r.kinetic().is_finite())) {
        return f64::NAN;
    }
    let max_dev = rows.iter().map(|r| (r.e_total - first.e_total).abs()).fold(0.0, f64::max);
    let max_kin = rows.iter().map(|r| r.kinetic()).fold(0.0, f64::max);
    if max_kin > 0.0 {
        max_dev / max_kin
    } else {
        max_dev
    }
}
