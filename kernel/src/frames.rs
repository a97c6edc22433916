//! Frames for viewers (`wire::frames`): a body or a state as one frame, and the few
//! moments a collision keeps (`FrameLog`).
//!
//! A collision asked for N frames keeps, in this order of preference:
//! 1. `end`: the final state;
//! 2. `touch`: within `collision::TOUCH_FRAME_STEPS` steps of the bodies' first contact
//!    (the run goes in pieces that short until then; before issue 43 it was the first
//!    stop-rule check after it, up to 200 steps on, when the impact had turned);
//! 3. `turning`: the ledger's turning point, the check at which the stored elastic
//!    energy (normal, rolling, sliding and twisting potentials) was largest: the
//!    deepest compression;
//! 4. `start`: the prepared collision at t = 0;
//! 5. with N > 4, up to N − 4 frames `t` evenly spaced in steps after touch: one every
//!    `every` steps, `every` doubling (and every other frame dropped) whenever there
//!    would be more, so the spacing adapts to a run's unknown length.
//!
//! Frames that fall on the same step are kept once (the more preferred label). The log
//! is part of the checkpoint, so a resumed run keeps the frames the uninterrupted one
//! would. Frames are read from the stop rule's snapshot (taken at each check anyway):
//! keeping them changes no result.

use crate::engine::Snapshot;
use crate::math::V3;
use serde::{Deserialize, Serialize};
use wire::frames::{Frame, Frames};

/// One frame of positions (m), velocities (m/s) and contacts.
pub fn frame(
    label: &str,
    step: u64,
    time_s: f64,
    pos: &[V3],
    vel: Option<&[V3]>,
    contacts: impl Iterator<Item = (usize, usize)>,
) -> Frame {
    Frame::new(
        label,
        step,
        time_s,
        pos.iter().map(|p| [p.x, p.y, p.z]),
        vel.map(|v| v.iter().map(|p| [p.x, p.y, p.z]).collect()),
        contacts,
    )
}

fn of_snapshot(label: &str, step: u64, time_s: f64, s: &Snapshot) -> Frame {
    frame(label, step, time_s, &s.pos, Some(&s.vel), s.pairs.iter().copied())
}

/// The frames a collision has kept so far (see the module's doc).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct FrameLog {
    /// How many frames to keep (0: none).
    pub keep: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<Frame>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub touch: Option<Frame>,
    /// The largest stored elastic energy so far (J) and its frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turning: Option<(f64, Frame)>,
    /// The spacing of the evenly spaced frames (steps).
    pub every: u64,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub between: Vec<Frame>,
}

impl FrameLog {
    /// A log keeping `keep` frames (at most `wire::frames::MAX_FRAMES`), whose checks
    /// come every `check_every` steps.
    pub fn new(keep: u32, check_every: u64) -> FrameLog {
        FrameLog { keep: keep.min(wire::frames::MAX_FRAMES), every: check_every.max(1), ..FrameLog::default() }
    }

    /// Whether the start frame is wanted (taken by the caller at step 0).
    pub fn wants_start(&self) -> bool {
        self.keep >= 4
    }

    pub fn set_start(&mut self, s: &Snapshot) {
        self.start = Some(of_snapshot("start", 0, 0.0, s));
    }

    /// Whether the touch frame is wanted and not yet taken.
    pub fn wants_touch(&self) -> bool {
        self.keep >= 2 && self.touch.is_none()
    }

    /// The touch frame: the state just after the bodies first touch.
    pub fn set_touch(&mut self, step: u64, time_s: f64, s: &Snapshot) {
        self.touch = Some(of_snapshot("touch", step, time_s, s));
    }

    /// A check after touch: the snapshot, and the stored elastic energy of its ledger row
    /// (and the touch frame, where a run resumed from an older checkpoint has none).
    pub fn observe(&mut self, step: u64, time_s: f64, elastic_j: f64, s: &Snapshot) {
        if self.keep >= 2 && self.touch.is_none() {
            self.touch = Some(of_snapshot("touch", step, time_s, s));
        }
        if self.keep >= 3 && self.turning.as_ref().is_none_or(|(e, _)| elastic_j > *e) {
            self.turning = Some((elastic_j, of_snapshot("turning", step, time_s, s)));
        }
        let room = self.keep.saturating_sub(4) as usize;
        if room > 0 && step.is_multiple_of(self.every) {
            self.between.push(of_snapshot("t", step, time_s, s));
            while self.between.len() > room {
                self.every *= 2;
                let every = self.every;
                self.between.retain(|f| f.step.is_multiple_of(every));
            }
        }
    }

    /// The frames in time order, with the end state; `None` when none are kept.
    pub fn finish(
        self,
        end_step: u64,
        end_time_s: f64,
        end: &Snapshot,
        radius_m: f64,
        projectile_monomers: usize,
    ) -> Option<Frames> {
        if self.keep == 0 {
            return None;
        }
        let mut chosen: Vec<Frame> = vec![of_snapshot("end", end_step, end_time_s, end)];
        chosen.extend(self.touch);
        chosen.extend(self.turning.map(|(_, f)| f));
        chosen.extend(self.start);
        chosen.extend(self.between);
        chosen.truncate(self.keep as usize);
        // One frame per step, the most preferred label.
        let mut seen = std::collections::BTreeSet::new();
        chosen.retain(|f| seen.insert(f.step));
        chosen.sort_by_key(|f| f.step);
        Some(Frames::new(radius_m, end.pos.len(), Some(projectile_monomers), chosen))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(x: f64) -> Snapshot {
        Snapshot {
            pos: vec![V3::new(x, 0.0, 0.0), V3::new(x + 1.2e-6, 0.0, 0.0)],
            vel: vec![V3::ZERO; 2],
            omega: vec![V3::ZERO; 2],
            pairs: vec![(0, 1)],
        }
    }

    /// Touch is the first check seen, turning the largest elastic energy, the
    /// evenly spaced frames thin out as the run goes on, and `keep` bounds the count.
    #[test]
    fn the_log_keeps_touch_turning_and_evenly_spaced_frames() {
        let mut log = FrameLog::new(8, 200);
        log.set_start(&snap(0.0));
        let energy = |k: u64| -(k as f64 - 30.0).powi(2); // largest at the 30th check
        for k in 1..=100u64 {
            log.observe(k * 200, k as f64 * 1e-9, energy(k), &snap(k as f64 * 1e-6));
        }
        assert_eq!(log.touch.as_ref().unwrap().step, 200);
        assert_eq!(log.turning.as_ref().unwrap().1.step, 30 * 200);
        assert!(log.between.len() <= 4 && log.between.len() >= 2, "{}", log.between.len());
        let steps: Vec<u64> = log.between.iter().map(|f| f.step).collect();
        assert!(steps.windows(2).all(|w| w[1] - w[0] == log.every), "{steps:?} every {}", log.every);
        let frames = log.clone().finish(20_100, 2e-5, &snap(1e-4), 0.6e-6, 1).unwrap();
        frames.validate().unwrap();
        let labels: Vec<&str> = frames.frames.iter().map(|f| f.label.as_str()).collect();
        assert_eq!(labels.first(), Some(&"start"));
        assert_eq!(labels.last(), Some(&"end"));
        assert!(labels.contains(&"touch") && labels.contains(&"turning"));
        assert!(frames.frames.len() <= 8);
        assert!(frames.frames.windows(2).all(|w| w[0].step < w[1].step));
        // Fewer kept: the end first, then touch, then turning.
        let mut two = log.clone();
        two.keep = 2;
        let f = two.finish(20_100, 2e-5, &snap(1e-4), 0.6e-6, 1).unwrap();
        assert_eq!(f.frames.iter().map(|f| f.label.as_str()).collect::<Vec<_>>(), ["touch", "end"]);
        let mut none = log;
        none.keep = 0;
        assert!(none.finish(20_100, 2e-5, &snap(1e-4), 0.6e-6, 1).is_none());
    }
}
