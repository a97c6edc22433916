//! A sweep's bouncing map as typed values: what the coordinator serves at
//! `/api/v1/sweeps/{id}/map`, what the page, `bouncemap plot` and `bench map` draw (one
//! renderer, `server::plot::map_svg`). Each collision is a `MapCell`; each (φ, v, b) has
//! an `AverageCell` over its orientations.

use crate::vocab::{JobState, Majority, Outcome};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Map {
    pub sweep_id: i64,
    pub filling_factors: Vec<f64>,
    pub velocities_m_s: Vec<f64>,
    pub impact_parameters: Vec<f64>,
    pub orientations: u32,
    /// One per collision, in (φ, v, b, orientation) order.
    pub cells: Vec<MapCell>,
    /// One per (φ, v, b).
    pub average: Vec<AverageCell>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MapCell {
    pub job_id: i64,
    pub phi_index: usize,
    pub v_index: usize,
    pub b_index: usize,
    pub orientation_index: usize,
    pub filling_factor: Option<f64>,
    pub velocity_m_s: Option<f64>,
    pub state: JobState,
    pub gamma: Option<f64>,
    pub gamma2: Option<f64>,
    pub outcome: Option<Outcome>,
}

/// The orientations of one (φ, v, b): mean γ and γ₂ of the finished ones, the majority
/// outcome, how many are done, and the state that best describes the group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AverageCell {
    pub phi_index: usize,
    pub v_index: usize,
    pub b_index: usize,
    pub filling_factor: Option<f64>,
    pub velocity_m_s: Option<f64>,
    pub gamma: Option<f64>,
    pub gamma2: Option<f64>,
    pub outcome: Option<Majority>,
    pub done: usize,
    pub of: usize,
    pub state: JobState,
    /// The first orientation's job (the page opens it from an average cell).
    pub job_id: Option<i64>,
    pub job_ids: Vec<i64>,
    /// Per outcome seen among the finished orientations: its count and probability with
    /// the 95 % Wilson interval.
    #[serde(default)]
    pub outcomes: BTreeMap<Outcome, Share>,
}

/// How often an outcome came out of `n` tries: `count`, `p = count / n`, and the 95 %
/// Wilson score interval [low, high] (E. B. Wilson 1927), which stays inside [0, 1] and
/// is honest for the few orientations a cell has.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Share {
    pub count: usize,
    pub p: f64,
    pub low: f64,
    pub high: f64,
}

impl Share {
    pub fn wilson(count: usize, n: usize) -> Share {
        if n == 0 {
            return Share { count, p: 0.0, low: 0.0, high: 1.0 };
        }
        let z = 1.959_963_984_540_054; // the 97.5 % normal quantile
        let (k, n) = (count as f64, n as f64);
        let p = k / n;
        let d = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / d;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
        let low = if count == 0 { 0.0 } else { (centre - half).max(0.0) };
        let high = if k == n { 1.0 } else { (centre + half).min(1.0) };
        Share { count, p, low, high }
    }
}

impl Map {
    /// The map of these collisions over these axes, with the averages worked out.
    pub fn new(
        sweep_id: i64,
        (filling_factors, velocities_m_s, impact_parameters): (Vec<f64>, Vec<f64>, Vec<f64>),
        orientations: u32,
        mut cells: Vec<MapCell>,
    ) -> Map {
        for c in &mut cells {
            c.filling_factor = filling_factors.get(c.phi_index).copied();
            c.velocity_m_s = velocities_m_s.get(c.v_index).copied();
        }
        let mut groups: BTreeMap<(usize, usize, usize), Vec<&MapCell>> = BTreeMap::new();
        for c in &cells {
            groups.entry((c.phi_index, c.v_index, c.b_index)).or_default().push(c);
        }
        let average = groups.into_iter().map(|((pi, vi, bi), g)| average(pi, vi, bi, &g)).collect();
        let mut map =
            Map { sweep_id, filling_factors, velocities_m_s, impact_parameters, orientations, cells, average };
        for a in &mut map.average {
            a.filling_factor = map.filling_factors.get(a.phi_index).copied();
            a.velocity_m_s = map.velocities_m_s.get(a.v_index).copied();
        }
        map
    }
}

fn average(phi_index: usize, v_index: usize, b_index: usize, g: &[&MapCell]) -> AverageCell {
    let done: Vec<&&MapCell> = g.iter().filter(|c| c.state == JobState::Succeeded).collect();
    let mean = |f: fn(&MapCell) -> Option<f64>| {
        let xs: Vec<f64> = done.iter().filter_map(|c| f(c)).collect();
        (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
    };
    let mut votes: BTreeMap<Outcome, usize> = BTreeMap::new();
    for c in &done {
        if let Some(o) = c.outcome {
            *votes.entry(o).or_default() += 1;
        }
    }
    let best = votes.values().copied().max();
    let winners: Vec<Outcome> = votes.iter().filter(|(_, &n)| Some(n) == best).map(|(o, _)| *o).collect();
    let outcome = match winners.as_slice() {
        [] => None,
        [one] => Some(Majority::from(*one)),
        _ => Some(Majority::Mixed),
    };
    let any = |s: JobState| g.iter().any(|c| c.state == s);
    let state = if done.len() == g.len() {
        JobState::Succeeded
    } else if any(JobState::Leased) {
        JobState::Leased
    } else if any(JobState::Dead) {
        JobState::Dead
    } else if any(JobState::Failed) {
        JobState::Failed
    } else if g.iter().all(|c| c.state == JobState::Cancelled) {
        JobState::Cancelled
    } else {
        JobState::Queued
    };
    let outcomes = votes.iter().map(|(o, k)| (*o, Share::wilson(*k, done.len()))).collect();
    AverageCell {
        outcomes,
        phi_index,
        v_index,
        b_index,
        filling_factor: None,
        velocity_m_s: None,
        gamma: mean(|c| c.gamma),
        gamma2: mean(|c| c.gamma2),
        outcome,
        done: done.len(),
        of: g.len(),
        state,
        job_id: g.first().map(|c| c.job_id),
        job_ids: g.iter().map(|c| c.job_id).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(o: usize, state: JobState, gamma: f64, outcome: Outcome) -> MapCell {
        MapCell {
            job_id: 10 + o as i64,
            phi_index: 0,
            v_index: 1,
            b_index: 0,
            orientation_index: o,
            filling_factor: None,
            velocity_m_s: None,
            state,
            gamma: Some(gamma),
            gamma2: Some(0.0),
            outcome: Some(outcome),
        }
    }

    #[test]
    fn the_average_is_over_the_finished_orientations_with_the_majority_or_mixed() {
        let cells = vec![
            cell(0, JobState::Succeeded, 0.9, Outcome::Sticking),
            cell(1, JobState::Succeeded, 0.5, Outcome::Bouncing),
            cell(2, JobState::Leased, 0.0, Outcome::Fragmentation),
        ];
        let m = Map::new(1, (vec![0.3], vec![0.1, 1.0], vec![0.0]), 3, cells);
        let a = &m.average[0];
        assert_eq!((a.done, a.of, a.state, a.outcome), (2, 3, JobState::Leased, Some(Majority::Mixed)));
        assert!((a.gamma.unwrap() - 0.7).abs() < 1e-12);
        assert_eq!((a.filling_factor, a.velocity_m_s, a.job_id), (Some(0.3), Some(1.0), Some(10)));
        assert_eq!(m.cells[2].velocity_m_s, Some(1.0));
        assert_eq!(a.outcomes.len(), 2);
        let s = a.outcomes[&Outcome::Sticking];
        assert_eq!((s.count, s.p), (1, 0.5));
        let json = serde_json::to_value(&m).unwrap();
        assert_eq!(json["average"][0]["outcome"], "mixed");
        assert_eq!(json["average"][0]["outcomes"]["bouncing"]["count"], 1);
        assert_eq!(json["cells"][0]["state"], "succeeded");
        assert_eq!(serde_json::from_value::<Map>(json).unwrap(), m);
    }

    /// Textbook values of the 95 % Wilson interval.
    #[test]
    fn wilson_intervals_match_known_values() {
        let close = |s: Share, lo: f64, hi: f64| (s.low - lo).abs() < 1e-4 && (s.high - hi).abs() < 1e-4;
        assert!(close(Share::wilson(0, 3), 0.0, 0.5615), "{:?}", Share::wilson(0, 3));
        assert!(close(Share::wilson(1, 3), 0.0615, 0.7923));
        assert!(close(Share::wilson(3, 3), 0.4385, 1.0));
        assert!(close(Share::wilson(5, 10), 0.2366, 0.7634));
        assert_eq!((Share::wilson(0, 3).low, Share::wilson(3, 3).high), (0.0, 1.0));
    }
}
