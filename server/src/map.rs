//! A sweep's bouncing map from its rows (per orientation and averaged) and its results CSV.

use crate::db::CellRow;
use wire::map::{Map, MapCell};
use wire::model::{CollisionModel, ModelSample};
use wire::StoredGrid;

/// The map of a sweep's collision rows (`wire::map`: the cells, and their averages over
/// the orientations of each (φ, v, b)).
pub(crate) fn map_of(sweep_id: i64, grid: &StoredGrid, rows: &[CellRow]) -> Map {
    let levels = grid.levels();
    let cells = rows
        .iter()
        .map(|r| {
            let core = r.result.as_ref().map(|s| &s.core);
            MapCell {
                job_id: r.job_id,
                size_index: r.size_index as usize,
                phi_index: r.phi_index as usize,
                v_index: r.v_index as usize,
                b_index: r.b_index as usize,
                orientation_index: r.orientation_index as usize,
                state: r.state,
                gamma: r.gamma,
                gamma2: r.gamma2,
                outcome: r.outcome,
                restitution: core.and_then(|c| c.restitution),
                energy_error_rel: core.map(|c| c.energy_error_rel),
                dt_s: r.dt_s,
                level: r.level as u32,
                span: 1 << levels.saturating_sub(r.level as u32),
                filling_factor: if levels > 0 { r.filling_factor } else { None },
                velocity_m_s: if levels > 0 { r.velocity_m_s } else { None },
                masses: r.masses(),
                fate: core.and_then(|c| c.fate),
                accretion_efficiency: core.and_then(|c| c.accretion_efficiency),
                delta_phi: core.and_then(|c| Some(c.remnant_filling_factor? - c.remnant_filling_factor_start?)),
                delta_phi_gyration: core
                    .and_then(|c| Some(c.remnant_filling_factor_gyration? - c.remnant_filling_factor_gyration_start?)),
                probe_of: r.probe_of,
            }
        })
        .collect();
    let axes = (grid.filling_factors.clone(), grid.velocities_m_s.clone(), grid.impact_parameters.clone());
    let mut map = Map::new(sweep_id, axes, grid.orientations.max(1), cells);
    map.filling_factor_definition = grid.filling_factor_definition;
    // Sweeps stored before size axes have none: their one pair is the aggregate's.
    map.size_pairs = grid.size_pairs.iter().map(|&(p, t)| [p, t]).collect();
    map
}

/// The cell's own columns, before the result's (`csv_result_fields`).
const CSV_CELL_COLUMNS: &str = "job_id,phi_index,v_index,b_index,orientation_index,filling_factor,\
filling_factor_definition,velocity_m_s,impact_parameter,state,gamma,gamma2,outcome";

/// The size pair's columns, after the result's: its index and the two diameters (µm;
/// empty for a sweep stored before size axes).
const CSV_SIZE_COLUMNS: &str = "size_index,projectile_diameter_um,target_diameter_um";

/// The result fields of the CSV, after the cell's own columns (`wire::result_fields`,
/// the one list of a result's fields): `outcome` is the verdict (`undecided` or
/// `inaccurate` where the run cannot vouch for one), and `provisional_outcome` the
/// classifier's outcome of its end state.
pub(crate) fn csv_result_fields() -> Vec<&'static str> {
    wire::result_fields::csv_columns().collect()
}

/// The fields of a stored result, by name, as CSV text: strings unquoted, absent or null
/// empty, numbers as serde writes them (the worker wrote them so).
fn result_texts(r: Option<&wire::StoredResult>) -> serde_json::Map<String, serde_json::Value> {
    match r.map(serde_json::to_value) {
        Some(Ok(serde_json::Value::Object(m))) => m,
        _ => Default::default(),
    }
}

fn csv_text(v: Option<&serde_json::Value>) -> String {
    match v {
        None | Some(serde_json::Value::Null) => String::new(),
        Some(serde_json::Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
    }
}

pub fn results_csv(grid: &StoredGrid, rows: &[CellRow]) -> String {
    let def = grid.filling_factor_definition;
    // An adaptive sweep's cells are at their own φ and v; a fixed grid's at its axes'.
    let own = |x: Option<f64>| x.filter(|_| grid.refine.is_some());
    let mut out = crate::csvout::CsvOut::new();
    // The size pair after the result's columns (issue 30: appended, so that readers of
    // older files keep working), the late columns after it (issue 38).
    let late: Vec<&str> = wire::result_fields::csv_late_columns().collect();
    out.row(
        CSV_CELL_COLUMNS
            .split(',')
            .chain(csv_result_fields())
            .chain(CSV_SIZE_COLUMNS.split(','))
            .chain(late.iter().copied())
            .chain(CSV_PROBE_COLUMNS.split(',')),
    );
    let num = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    let marginal = marginal_jobs(grid, rows);
    for r in rows {
        let texts = result_texts(r.result.as_ref());
        let mut line = vec![
            r.job_id.to_string(),
            r.phi_index.to_string(),
            r.v_index.to_string(),
            r.b_index.to_string(),
            r.orientation_index.to_string(),
            num(own(r.filling_factor).or(grid.filling_factors.get(r.phi_index as usize).copied())),
            def.to_string(),
            num(own(r.velocity_m_s).or(grid.velocities_m_s.get(r.v_index as usize).copied())),
            num(grid.impact_parameters.get(r.b_index as usize).copied()),
            r.state.to_string(),
            num(r.gamma),
            num(r.gamma2),
            r.outcome.map(|o| o.to_string()).unwrap_or_default(),
        ];
        line.extend(csv_result_fields().into_iter().map(|f| csv_text(texts.get(f))));
        let pair = grid.size_pairs.get(r.size_index as usize);
        line.extend([r.size_index.to_string(), num(pair.map(|p| p.0)), num(pair.map(|p| p.1))]);
        line.extend(late.iter().map(|f| csv_text(texts.get(*f))));
        line.extend([r.probe_of.map(|p| p.to_string()).unwrap_or_default(), marginal.contains(&r.job_id).to_string()]);
        out.row(line);
    }
    out.finish()
}

/// The columns after the late ones (issue 38, stability probes): the probe's original
/// job, and whether the row's cell is marginal.
const CSV_PROBE_COLUMNS: &str = "probe_of,marginal";

/// The jobs of marginal cells, as the map's averages mark them
/// (`wire::map::AverageCell::marginal`: a stability probe decided otherwise).
fn marginal_jobs(grid: &StoredGrid, rows: &[CellRow]) -> std::collections::BTreeSet<i64> {
    let map = map_of(0, grid, rows);
    map.average.iter().filter(|a| a.marginal).flat_map(|a| a.job_ids.iter().copied()).collect()
}

const BOUNDARIES_HEADER: &str = "phi_index,b_index,filling_factor,filling_factor_definition,impact_parameter,from,to,\
v_low_m_s,v_star_m_s,v_high_m_s,undecided,inaccurate,max_energy_error_rel,dt_min_s,dt_max_s";

/// The regime boundaries of a map as CSV, one row each.
pub fn boundaries_csv(map: &Map) -> String {
    let mut out = crate::csvout::CsvOut::new();
    out.row(BOUNDARIES_HEADER.split(','));
    let def = map.filling_factor_definition;
    let num = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for b in &map.boundaries {
        let bv = map.impact_parameters.get(b.b_index).copied().unwrap_or(f64::NAN);
        out.row([
            b.phi_index.to_string(),
            b.b_index.to_string(),
            b.filling_factor.to_string(),
            def.to_string(),
            bv.to_string(),
            b.from.to_string(),
            b.to.to_string(),
            b.v_low.to_string(),
            b.v_star.to_string(),
            b.v_high.to_string(),
            b.undecided.to_string(),
            b.inaccurate.to_string(),
            num(b.max_energy_error_rel),
            num(b.dt_s.map(|d| d[0])),
            num(b.dt_s.map(|d| d[1])),
        ]);
    }
    out.finish()
}

/// A sweep's collision model (`wire::model`): its map, the aggregates of each φ from
/// its spec, the material, provenance and fragment masses of its results.
pub fn model_of(map: &Map, name: &str, inputs: crate::db::ModelInputs) -> CollisionModel {
    let mut samples = Vec::new();
    let mut kernel = None;
    if let Ok(spec) = wire::SweepSpec::from_json(&inputs.spec) {
        kernel = Some(spec.kernel.clone());
        if let Ok(en) = spec.enumerate() {
            let mut seen = std::collections::BTreeSet::new();
            for c in &en.cells {
                let pair = spec.pair_of(c.orientation_index);
                if seen.insert((c.phi_index, pair)) {
                    samples.push(ModelSample {
                        phi_index: c.phi_index,
                        pair,
                        projectile: en.samples[&c.projectile].clone(),
                        target: en.samples[&c.target].clone(),
                    });
                }
            }
        }
    }
    let mut model = CollisionModel::new(map, name, samples, inputs.material, inputs.provenance, &inputs.fragments);
    model.kernel = kernel;
    model
}

#[cfg(test)]
mod tests {
    /// The results CSV's header as released (its result columns now come from
    /// `wire::result_fields`): a reader of an older file reads a new one, whose new
    /// columns (issue 30: the masses and the mass transfer) come after the old.
    #[test]
    fn the_results_header_is_the_released_one() {
        let csv = super::results_csv(&Default::default(), &[]);
        let released = "job_id,phi_index,v_index,b_index,orientation_index,filling_factor,filling_factor_definition,\
velocity_m_s,impact_parameter,state,gamma,gamma2,outcome,stop_reason,restitution,fragments,steps,\
simulated_time_s,wall_time_s,monomers,energy_error_rel,provisional_outcome,dt_s,energy_tolerance";
        assert_eq!(
            csv,
            format!(
                "{released},projectile_mass_kg,target_mass_kg,mass_transfer,size_index,projectile_diameter_um,\
                 target_diameter_um,fate,accretion_efficiency,target_remnant_kg,projectile_piece_kg,transferred_kg,\
                 eroded_kg,remnant_filling_factor,remnant_filling_factor_start,remnant_filling_factor_gyration,\
                 remnant_filling_factor_gyration_start,remnant_coordination_number,remnant_coordination_number_start,\
                 probe_of,marginal\n"
            )
        );
    }
}
