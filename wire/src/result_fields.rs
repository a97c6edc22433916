//! Every field of a collision's result, once, with where it is shown: the results CSV's
//! columns and `bouncemap reproduce`'s comparison are read off this list, and a test
//! fails when `CollisionResult` gains a field the list does not place.

/// How the results CSV carries a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Csv {
    /// Among the cell's own columns (kept in the job's row: γ, γ₂, the outcome).
    Cell,
    /// A column after the cell's, taken from the stored result, in this list's order.
    Column,
    /// A column after the size pair's columns (which followed the `Column`s when they
    /// were added), in this list's order: the fields added since, appended so that
    /// readers of older files keep working.
    Late,
    /// Not in the CSV (the job's detail has it).
    No,
}

/// Whether `bouncemap reproduce` compares a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reproduced {
    /// Not compared (wall time, where it ran, artifacts' hashes).
    No,
    /// Compared: a re-run with the same bits gives the same value.
    Yes,
    /// Compared where the result records it; results of earlier builds lack it (added
    /// since the first results), and a missing value is not a difference.
    WhereRecorded,
}

#[derive(Clone, Copy, Debug)]
pub struct ResultField {
    /// The key in `CollisionResult`'s JSON (and in the kernel's report, where reproduced).
    pub name: &'static str,
    pub csv: Csv,
    pub reproduced: Reproduced,
}

const fn f(name: &'static str, csv: Csv, reproduced: Reproduced) -> ResultField {
    ResultField { name, csv, reproduced }
}

/// The result's fields. The CSV's columns come in this order (appending a field appends a
/// column, so existing readers of the CSV keep working); reproduce reports differences in
/// it too (the outcome first: the difference that matters most).
use Reproduced::{No, WhereRecorded, Yes};

pub const RESULT_FIELDS: &[ResultField] = &[
    f("outcome", Csv::Cell, Yes),
    f("gamma", Csv::Cell, Yes),
    f("gamma2", Csv::Cell, Yes),
    f("stop_reason", Csv::Column, Yes),
    f("restitution", Csv::Column, Yes),
    f("fragments", Csv::Column, Yes),
    f("steps", Csv::Column, Yes),
    f("simulated_time_s", Csv::Column, Yes),
    f("wall_time_s", Csv::Column, Reproduced::No),
    f("monomers", Csv::Column, Reproduced::No),
    f("energy_error_rel", Csv::Column, Yes),
    f("provisional_outcome", Csv::Column, WhereRecorded),
    f("dt_s", Csv::Column, WhereRecorded),
    f("energy_tolerance", Csv::Column, Reproduced::No),
    f("projectile_mass_kg", Csv::Column, Reproduced::No),
    f("target_mass_kg", Csv::Column, Reproduced::No),
    f("mass_transfer", Csv::Column, WhereRecorded),
    f("fragment_masses_kg", Csv::No, WhereRecorded),
    f("fate", Csv::Late, WhereRecorded),
    f("accretion_efficiency", Csv::Late, WhereRecorded),
    f("target_remnant_kg", Csv::Late, WhereRecorded),
    f("projectile_piece_kg", Csv::Late, WhereRecorded),
    f("transferred_kg", Csv::Late, WhereRecorded),
    f("eroded_kg", Csv::Late, WhereRecorded),
    f("remnant_filling_factor", Csv::Late, WhereRecorded),
    f("remnant_filling_factor_start", Csv::Late, WhereRecorded),
    f("remnant_filling_factor_gyration", Csv::Late, WhereRecorded),
    f("remnant_filling_factor_gyration_start", Csv::Late, WhereRecorded),
    f("remnant_coordination_number", Csv::Late, WhereRecorded),
    f("remnant_coordination_number_start", Csv::Late, WhereRecorded),
    f("impact_energy_j", Csv::No, Yes),
    f("final_state_sha256", Csv::No, WhereRecorded),
    f("rejected_attempts", Csv::No, Reproduced::No),
    f("coordination_number_before", Csv::No, Reproduced::No),
    f("coordination_number_after", Csv::No, Reproduced::No),
    f("resumed_from_step", Csv::No, Reproduced::No),
    f("ledger", Csv::No, Reproduced::No),
    f("ledger_artifact", Csv::No, Reproduced::No),
    f("ledger_rows", Csv::No, Reproduced::No),
    f("frames_artifact", Csv::No, Reproduced::No),
    f("provenance", Csv::No, Reproduced::No),
];

/// The CSV's result columns (after the cell's own), in order.
pub fn csv_columns() -> impl Iterator<Item = &'static str> {
    RESULT_FIELDS.iter().filter(|f| f.csv == Csv::Column).map(|f| f.name)
}

/// The CSV's late result columns (after the size pair's), in order.
pub fn csv_late_columns() -> impl Iterator<Item = &'static str> {
    RESULT_FIELDS.iter().filter(|f| f.csv == Csv::Late).map(|f| f.name)
}

/// The fields `reproduce` compares, in the order it reports differences, each with
/// whether a result may lack it (`Reproduced::WhereRecorded`).
pub fn reproduced() -> impl Iterator<Item = (&'static str, bool)> {
    RESULT_FIELDS.iter().filter(|f| f.reproduced != No).map(|f| (f.name, f.reproduced == WhereRecorded))
}

/// A result with every optional field present, so that its JSON has every key (the
/// tests of the keys the list, the coordinator's SQL and readers name use it).
pub fn full_example() -> crate::CollisionResult {
    use crate::accuracy::Attempt;
    use crate::{CollisionStop, Fate, Outcome};
    let core = crate::ResultCore {
        gamma: 1.0,
        gamma2: 0.5,
        outcome: Outcome::Sticking,
        provisional_outcome: Some(Outcome::Sticking),
        dt_s: Some(1e-10),
        energy_tolerance: Some(0.01),
        rejected_attempts: vec![Attempt {
            dt_s: 2e-10,
            steps: 10,
            energy_error_rel: 0.5,
            stop_reason: CollisionStop::Settled,
            provisional_outcome: Outcome::Sticking,
        }],
        fragments: 1,
        restitution: Some(0.1),
        coordination_number_before: 2.0,
        coordination_number_after: 2.1,
        stop_reason: CollisionStop::Settled,
        steps: 10,
        simulated_time_s: 1e-9,
        monomers: 100,
        projectile_mass_kg: Some(1e-15),
        target_mass_kg: Some(1e-15),
        mass_transfer: Some(1.0),
        fragment_masses_kg: vec![(2e-15, 1)],
        impact_energy_j: 1e-15,
        energy_error_rel: 1e-4,
        final_state_sha256: Some("b".into()),
        fate: Some(Fate::Sticking),
        accretion_efficiency: Some(1.0),
        target_remnant_kg: Some(2e-15),
        projectile_piece_kg: Some(0.0),
        transferred_kg: Some(1e-15),
        eroded_kg: Some(0.0),
        remnant_filling_factor: Some(0.3),
        remnant_filling_factor_start: Some(0.25),
        remnant_filling_factor_gyration: Some(0.3),
        remnant_filling_factor_gyration_start: Some(0.25),
        remnant_coordination_number: Some(2.2),
        remnant_coordination_number_start: Some(2.0),
    };
    let mut provenance = crate::Provenance::synthetic(3e-10);
    provenance.engine.adapter = Some("an adapter".into());
    provenance.engine.driver = Some("a driver".into());
    crate::CollisionResult {
        wall_time_s: 1.0,
        resumed_from_step: Some(5),
        ledger: vec![serde_json::json!({})],
        ledger_artifact: Some("a".into()),
        ledger_rows: 1,
        frames_artifact: Some("c".into()),
        ..crate::CollisionResult::of(core, provenance)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    fn full() -> crate::CollisionResult {
        full_example()
    }

    /// A new field of `CollisionResult` must be placed in the list (CSV or not, reproduced
    /// or not), and the list names no field the result does not have.
    #[test]
    fn the_list_names_every_field_of_the_result_and_no_other() {
        let json = serde_json::to_value(full()).unwrap();
        let keys: BTreeSet<&str> = json.as_object().unwrap().keys().map(String::as_str).collect();
        let listed: BTreeSet<&str> = RESULT_FIELDS.iter().map(|f| f.name).collect();
        assert_eq!(listed.len(), RESULT_FIELDS.len(), "a field listed twice");
        assert_eq!(keys, listed, "CollisionResult's keys and RESULT_FIELDS differ");
    }

    /// The CSV's columns are read off a stored result (`StoredResult`: the core and the
    /// wall time), so each must be one of its keys.
    #[test]
    fn every_csv_column_is_a_key_of_the_stored_result() {
        let full = full();
        let stored = crate::StoredResult { core: full.core.clone(), wall_time_s: full.wall_time_s };
        let json = serde_json::to_value(&stored).unwrap();
        for name in csv_columns().chain(csv_late_columns()) {
            assert!(json.get(name).is_some(), "{name} is a CSV column but not a key of StoredResult");
        }
        // And a stored result reads back as it was written (flattened, defaults kept).
        let back: crate::StoredResult = serde_json::from_value(serde_json::to_value(&full).unwrap()).unwrap();
        assert_eq!(back, stored);
    }

    /// The CSV's result columns as released (appending is fine; reordering breaks
    /// readers).
    #[test]
    fn the_csv_columns_keep_their_released_order() {
        let released = [
            "stop_reason",
            "restitution",
            "fragments",
            "steps",
            "simulated_time_s",
            "wall_time_s",
            "monomers",
            "energy_error_rel",
            "provisional_outcome",
            "dt_s",
            "energy_tolerance",
        ];
        let now: Vec<&str> = csv_columns().collect();
        assert_eq!(&now[..released.len()], &released[..]);
    }
}
