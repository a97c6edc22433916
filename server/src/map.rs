//! A sweep's bouncing map as JSON (per orientation and averaged) and as CSV.

use crate::db::CellRow;
use serde_json::{json, Value};
use std::collections::BTreeMap;

fn axis(grid: &Value, name: &str) -> Vec<f64> {
    grid[name].as_array().map(|a| a.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or_default()
}

/// The map: `cells` (one per collision), and `average` over the orientations of each
/// (φ, v, b): mean γ and γ₂ of the finished ones and the majority outcome (`mixed` on
/// a tie), with how many of the orientations are done.
pub(crate) fn map_json(sweep_id: i64, grid: &Value, rows: &[CellRow]) -> Value {
    let phis = axis(grid, "filling_factors");
    let vels = axis(grid, "velocities_m_s");
    let bs = axis(grid, "impact_parameters");
    let cells: Vec<Value> = rows
        .iter()
        .map(|r| {
            json!({
                "job_id": r.job_id, "phi_index": r.phi_index, "v_index": r.v_index, "b_index": r.b_index,
                "orientation_index": r.orientation_index,
                "filling_factor": phis.get(r.phi_index as usize), "velocity_m_s": vels.get(r.v_index as usize),
                "state": r.state, "gamma": r.gamma, "gamma2": r.gamma2, "outcome": r.outcome,
            })
        })
        .collect();
    let mut groups: BTreeMap<(i64, i64, i64), Vec<&CellRow>> = BTreeMap::new();
    for r in rows {
        groups.entry((r.phi_index, r.v_index, r.b_index)).or_default().push(r);
    }
    let average: Vec<Value> = groups
        .into_iter()
        .map(|((pi, vi, bi), g)| {
            let done: Vec<&&CellRow> = g.iter().filter(|r| r.state == "succeeded").collect();
            let mean = |f: fn(&CellRow) -> Option<f64>| {
                let xs: Vec<f64> = done.iter().filter_map(|r| f(r)).collect();
                (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
            };
            let mut votes: BTreeMap<&str, usize> = BTreeMap::new();
            for r in &done {
                if let Some(o) = &r.outcome {
                    *votes.entry(o.as_str()).or_default() += 1;
                }
            }
            let best = votes.values().copied().max();
            let winners: Vec<&str> = votes.iter().filter(|(_, &n)| Some(n) == best).map(|(o, _)| *o).collect();
            let outcome = match winners.as_slice() {
                [] => None,
                [one] => Some(one.to_string()),
                _ => Some("mixed".to_string()),
            };
            let state = if done.len() == g.len() {
                "succeeded"
            } else if g.iter().any(|r| r.state == "leased") {
                "leased"
            } else if g.iter().any(|r| r.state == "dead") {
                "dead"
            } else if g.iter().any(|r| r.state == "failed") {
                "failed"
            } else if g.iter().all(|r| r.state == "cancelled") {
                "cancelled"
            } else {
                "queued"
            };
            json!({
                "phi_index": pi, "v_index": vi, "b_index": bi,
                "filling_factor": phis.get(pi as usize), "velocity_m_s": vels.get(vi as usize),
                "gamma": mean(|r| r.gamma), "gamma2": mean(|r| r.gamma2), "outcome": outcome,
                "done": done.len(), "of": g.len(), "state": state,
                // the page opens the first orientation's job from an average cell
                "job_id": g.first().map(|r| r.job_id),
                "job_ids": g.iter().map(|r| r.job_id).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "sweep_id": sweep_id,
        "filling_factors": phis,
        "velocities_m_s": vels,
        "impact_parameters": bs,
        "orientations": grid["orientations"],
        "cells": cells,
        "average": average,
    })
}

const CSV_HEADER: &str = "job_id,phi_index,v_index,b_index,orientation_index,filling_factor,velocity_m_s,\
impact_parameter,state,gamma,gamma2,outcome,stop_reason,restitution,fragments,steps,simulated_time_s,\
wall_time_s,monomers,energy_error_rel";

/// The result fields of the CSV, after the cell's own columns.
pub(crate) const CSV_RESULT_FIELDS: [&str; 8] = [
    "stop_reason",
    "restitution",
    "fragments",
    "steps",
    "simulated_time_s",
    "wall_time_s",
    "monomers",
    "energy_error_rel",
];

pub fn results_csv(grid: &Value, rows: &[CellRow]) -> String {
    let phis = axis(grid, "filling_factors");
    let vels = axis(grid, "velocities_m_s");
    let bs = axis(grid, "impact_parameters");
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    let num = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    // A field as JSON text: strings unquoted, null empty, numbers as written.
    let field = |v: &Option<String>| match v.as_deref() {
        None | Some("null") => String::new(),
        Some(t) if t.starts_with('"') => serde_json::from_str::<String>(t).unwrap_or_default(),
        Some(t) => t.to_string(),
    };
    for r in rows {
        let mut line = format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            r.job_id,
            r.phi_index,
            r.v_index,
            r.b_index,
            r.orientation_index,
            num(phis.get(r.phi_index as usize).copied()),
            num(vels.get(r.v_index as usize).copied()),
            num(bs.get(r.b_index as usize).copied()),
            r.state,
            num(r.gamma),
            num(r.gamma2),
            r.outcome.clone().unwrap_or_default(),
        );
        for k in 0..CSV_RESULT_FIELDS.len() {
            line.push(',');
            line.push_str(&field(r.csv.get(k).unwrap_or(&None)));
        }
        out.push_str(&line);
        out.push('\n');
    }
    out
}
