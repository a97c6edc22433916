//! Each body's fate in a collision (issue 38): what a coagulation code needs of an
//! unequal pair, where the paper's γ rule (Seizinger & Kley 2013, §4: sticking if the
//! largest fragment holds more than 60 % of the mass) calls every collision "sticking"
//! once the target alone holds 60 %.
//!
//! The classes follow Güttler et al. 2010 (A&A 513, A56, §4: sticking, bouncing, mass
//! transfer, erosion, fragmentation), read off the end state by the target's largest
//! remnant (the fragment holding most of the target's monomers) and the accretion
//! efficiency of Wada et al. 2013 (A&A 559, A62) and Hasegawa et al. 2021 (ApJ 915, 22):
//! ε = (m_remnant − m_target) / m_projectile: 1 when the projectile is absorbed whole, 0
//! when the target neither gains nor loses, negative when it is eroded. The thresholds
//! are ours (docs/collisions.md, "Each body's fate"): round shares that separate the
//! classes well away from the one-monomer noise of an aggregate of ~10⁴ monomers.

use crate::Fate;
use serde::{Deserialize, Serialize};

/// Sticking: at least this share of the projectile's mass ends in the target's remnant.
pub const STICK_TRANSFER: f64 = 0.9;
/// Bouncing: at most this share of the projectile's mass ends in the target's remnant.
pub const BOUNCE_TRANSFER: f64 = 0.1;
/// Erosion: the accretion efficiency is below this (the target lost, net, more than a
/// tenth of the projectile's mass).
pub const EROSION_EFFICIENCY: f64 = -0.1;
/// Fragmentation: the target's remnant holds less than this share of the target's own
/// monomers.
pub const SHATTER_REMNANT: f64 = 0.5;

/// Where the two bodies' monomers ended, counted (every monomer has the same mass).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    pub projectile: u64,
    pub target: u64,
    /// The target's remnant: the fragment with most of the target's monomers (a tie: the
    /// larger fragment), its monomers from each body.
    pub remnant_from_projectile: u64,
    pub remnant_from_target: u64,
    /// The largest fragment other than the remnant that holds projectile monomers
    /// (its monomers, from either body); 0 where the projectile is all in the remnant.
    pub projectile_piece: u64,
}

/// The fate of a pair: the class and the masses it is read from (kg).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fates {
    pub fate: Fate,
    /// ε = (m_remnant − m_target) / m_projectile.
    pub accretion_efficiency: f64,
    pub target_remnant_kg: f64,
    pub projectile_piece_kg: f64,
    /// The projectile's mass in the target's remnant.
    pub transferred_kg: f64,
    /// The target's mass not in its remnant.
    pub eroded_kg: f64,
}

impl Counts {
    /// The share of the projectile in the target's remnant (the recorded `mass_transfer`).
    pub fn transfer(&self) -> f64 {
        self.remnant_from_projectile as f64 / self.projectile as f64
    }

    /// ε = (m_remnant − m_target) / m_projectile.
    pub fn efficiency(&self) -> f64 {
        (self.remnant_from_projectile as f64 + self.remnant_from_target as f64 - self.target as f64)
            / self.projectile as f64
    }

    /// The class, by the thresholds above in this order: fragmentation, erosion,
    /// sticking, bouncing, else mass transfer. None for an empty body.
    pub fn fate(&self) -> Option<Fate> {
        if self.projectile == 0 || self.target == 0 {
            return None;
        }
        let kept = self.remnant_from_target as f64 / self.target as f64;
        Some(if kept < SHATTER_REMNANT {
            Fate::Fragmentation
        } else if self.efficiency() < EROSION_EFFICIENCY {
            Fate::Erosion
        } else if self.transfer() >= STICK_TRANSFER {
            Fate::Sticking
        } else if self.transfer() <= BOUNCE_TRANSFER {
            Fate::Bouncing
        } else {
            Fate::MassTransfer
        })
    }

    /// The fate with its masses, for monomers of `monomer_kg` each.
    pub fn fates(&self, monomer_kg: f64) -> Option<Fates> {
        Some(Fates {
            fate: self.fate()?,
            accretion_efficiency: self.efficiency(),
            target_remnant_kg: monomer_kg * (self.remnant_from_projectile + self.remnant_from_target) as f64,
            projectile_piece_kg: monomer_kg * self.projectile_piece as f64,
            transferred_kg: monomer_kg * self.remnant_from_projectile as f64,
            eroded_kg: monomer_kg * (self.target - self.remnant_from_target) as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(projectile: u64, target: u64, rp: u64, rt: u64, piece: u64) -> Counts {
        Counts { projectile, target, remnant_from_projectile: rp, remnant_from_target: rt, projectile_piece: piece }
    }

    /// The γ rule's blind spot: a 6 µm projectile (9 % of the mass) that bounces clean
    /// off a 12 µm target has γ = 0.91 > 0.6 ("sticking"); its fate is bouncing.
    #[test]
    fn a_projectile_that_leaves_clean_bounces_whatever_its_mass_share() {
        let f = c(100, 1000, 0, 1000, 100);
        assert_eq!(f.fate(), Some(Fate::Bouncing));
        assert_eq!(f.efficiency(), 0.0);
        let gamma = 1000.0 / 1100.0;
        assert!(gamma > 0.6, "the γ rule would call it sticking");
    }

    #[test]
    fn each_class_at_its_thresholds() {
        assert_eq!(c(100, 1000, 100, 1000, 0).fate(), Some(Fate::Sticking));
        assert_eq!(c(100, 1000, 90, 1000, 10).fate(), Some(Fate::Sticking));
        assert_eq!(c(100, 1000, 89, 1000, 11).fate(), Some(Fate::MassTransfer));
        assert_eq!(c(100, 1000, 11, 1000, 89).fate(), Some(Fate::MassTransfer));
        assert_eq!(c(100, 1000, 10, 1000, 90).fate(), Some(Fate::Bouncing));
        // It takes away 5 target monomers: ε = −0.05, still bouncing.
        assert_eq!(c(100, 1000, 0, 995, 105).fate(), Some(Fate::Bouncing));
        // 11 target monomers (ε = −0.11): erosion.
        assert_eq!(c(100, 1000, 0, 989, 111).fate(), Some(Fate::Erosion));
        // Half the target gone: fragmentation, whatever the projectile did.
        assert_eq!(c(100, 1000, 100, 499, 0).fate(), Some(Fate::Fragmentation));
        assert_eq!(c(100, 1000, 100, 500, 0).fate(), Some(Fate::Erosion));
        assert_eq!(c(0, 1000, 0, 1000, 0).fate(), None);
    }

    #[test]
    fn the_masses_add_up() {
        let f = c(100, 1000, 40, 950, 60).fates(2.0).unwrap();
        assert_eq!(f.fate, Fate::MassTransfer);
        assert_eq!(f.target_remnant_kg, 2.0 * 990.0);
        assert_eq!(f.transferred_kg, 80.0);
        assert_eq!(f.eroded_kg, 100.0);
        assert!((f.accretion_efficiency - (-0.1)).abs() < 1e-12);
        assert!((f.target_remnant_kg - 2.0 * 1000.0 - f.accretion_efficiency * 200.0).abs() < 1e-9);
    }
}
