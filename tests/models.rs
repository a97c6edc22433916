//! The collision model for coagulation codes, end to end (issues 30 and 31): the
//! export of a finished sweep (with the API answers checked against the document and a
//! generated client), sweeps over sizes and unequal pairs, the Python readers and the
//! DustPy example, against the Rust evaluator; and the API description itself.

mod common;
use common::*;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bouncemap-models-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A finished sweep as a collision model (docs/model.md): served, exported by the CLI,
/// read back; with two sample pairs of two orientations each, every cell's counts are
/// over the four collisions of both pairs; its probabilities are the map's outcome shares, its thresholds the map's
/// boundaries (also as CSV); the documented Python example (pandas, numpy) evaluates
/// P(stick | φ, v) to the numbers `CollisionModel::probability` gives.
#[test]
fn a_finished_sweep_exports_a_collision_model() {
    let d = dir("model");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let mut spec = tiny();
    spec["name"] = json!("model export");
    spec["velocities_m_s"] = json!([0.5, 5.0, 60.0]);
    spec["orientations"] = json!(2);
    spec["orientation"] = json!("random");
    spec["sample_pairs"] = json!(2);
    // The kernel's max time, undecided runs continued up to 4× it: tiny.json's 2 µs
    // cuts off the 5 m/s shatterings, whose debris separates in 9–16 µs.
    spec.as_object_mut().unwrap().remove("max_time_s");
    spec["extend_undecided"] = json!(4);
    let id = submit(&s.base, &spec);
    wait_finished(&s.base, id, Duration::from_secs(240), &[&s.proc, &w]);
    let served = get(&s.base, &format!("/api/v1/sweeps/{id}/model.json"));
    let model = wire::model::CollisionModel::from_json(&served.to_string()).expect("the served model reads back");
    assert_eq!((model.format.as_str(), model.version, model.cells.len()), ("bouncemap-collision-model", 3, 6));
    assert_eq!(model.units, wire::model::ModelUnits::of(wire::Units::Si));
    assert_eq!(model.filling_factor_definition, "outer");
    assert_eq!(model.samples.len(), 4, "two pairs of a projectile and a target per φ");
    assert_eq!(model.material["name"], "silicate", "{}", model.material);
    // One code and backend; two steps: the default, and the 60 m/s cells' own (the
    // largest the error model allows there, docs/accuracy.md).
    let dts: Vec<f64> = model.provenance.iter().map(|p| p["dt_s"].as_f64().unwrap()).collect();
    let fast = wire::accuracy::StepPlan {
        tolerance: wire::accuracy::DEFAULT_ENERGY_TOLERANCE,
        fixed_dt_s: None,
        max_dt_s: wire::sweep::DEFAULT_DT_S,
        max_steps: wire::sweep::DEFAULT_MAX_STEPS_PER_COLLISION,
        error_length_m: wire::accuracy::ERROR_LENGTH_M,
    }
    .first(60.0, 2.8e-6);
    assert_eq!(dts.len(), 2, "{:?}", model.provenance);
    assert!(dts.contains(&3e-10) && dts.iter().any(|d| (d - fast).abs() < 1e-12 * fast), "{dts:?}, {fast}");
    assert!(model.provenance.iter().all(|p| p["backend"] == "cpu"));
    let map: wire::map::Map = serde_json::from_value(get(&s.base, &format!("/api/v1/sweeps/{id}/map"))).unwrap();
    assert_eq!(map.cells.len(), 6 * 4, "two orientations of each of two pairs per cell");
    assert_eq!((map.orientations, model.orientations), (4, 4), "collisions per cell");
    let mut per_cell = std::collections::BTreeMap::new();
    for c in &map.cells {
        per_cell.entry((c.phi_index, c.v_index)).or_insert_with(Vec::new).push(c.orientation_index);
    }
    assert!(per_cell.values().all(|o| *o == vec![0, 1, 2, 3]), "{per_cell:?}");
    for (c, a) in model.cells.iter().zip(&map.average) {
        // Every collision is counted once: decided (in the probabilities), undecided or
        // inaccurate (beside them).
        assert_eq!((c.n + c.undecided + c.inaccurate, c.of), (4, 4));
        assert_eq!((c.undecided, c.inaccurate), (a.undecided, a.inaccurate));
        let total: usize = c.probabilities.values().map(|s| s.count).sum();
        assert_eq!(total, c.n);
        assert!(c.max_energy_error_rel.is_some_and(|e| e >= 0.0) && c.dt_s.is_some());
        for (o, share) in &a.outcomes {
            assert_eq!(c.probabilities[o], *share, "cell ({}, {})", c.phi_index, c.v_index);
        }
    }
    assert_eq!(model.thresholds, map.boundaries);
    assert!(!map.boundaries.is_empty(), "sticking at 0.5 m/s, fragmentation at 60 m/s: {:?}", map.average);
    // Issue 30: every cell's masses, mass transfer and fragment masses, over its four
    // collisions: the bodies weigh their monomers, a stuck pair transfers everything,
    // and the fragments hold the whole mass (all of it within the largest piece's share).
    let monomer_kg = 4.0 / 3.0 * std::f64::consts::PI * 0.6e-6f64.powi(3) * 2650.0;
    for c in &model.cells {
        let m = c.masses.as_ref().unwrap_or_else(|| panic!("masses of cell {c:?}"));
        assert_eq!(m.projectile.n, 4);
        let monomers = m.projectile.mean / monomer_kg;
        assert!((monomers - monomers.round()).abs() < 1e-6 * monomers || m.projectile.sd > 0.0, "{monomers}");
        let f = c.fragments.as_ref().expect("a fragment distribution");
        let last = f.cumulative_mass_fraction.last().unwrap();
        assert!((last.mean - 1.0).abs() < 1e-12, "all the mass at x = 1: {f:?}");
        assert!(f.cumulative_mass_fraction.windows(2).all(|w| w[0].mean <= w[1].mean + 1e-12));
        let total = m.projectile.mean + m.target.mean;
        assert!(f.largest_mass.mean <= total * (1.0 + 1e-9));
        let transfer = c.moments.mass_transfer.expect("the mass transfer");
        assert!((0.0..=1.0).contains(&transfer.mean));
        if c.probabilities.get(&wire::Outcome::Sticking).is_some_and(|s| s.p == 1.0) {
            assert_eq!(transfer.mean, 1.0, "stuck: {c:?}");
            assert_eq!(f.count.mean, 1.0);
        }
    }
    let fast = model.cells.iter().find(|c| c.v_index == 2).unwrap();
    assert!(fast.fragments.as_ref().unwrap().count.mean > 2.0, "60 m/s shatters: {:?}", fast.fragments);
    let csv = http().get(format!("{}/api/v1/sweeps/{id}/boundaries.csv", s.base)).send().unwrap().text().unwrap();
    assert_eq!(csv.lines().count(), map.boundaries.len() + 1, "{csv}");
    assert!(
        csv.starts_with("phi_index,b_index,filling_factor,filling_factor_definition,impact_parameter,from,to,v_low_m_s,v_star_m_s,v_high_m_s")
    );
    assert!(csv.lines().skip(1).all(|l| l.split(',').nth(3) == Some("outer")), "{csv}");
    // The CLI writes the same model.
    let file = d.join("model.json");
    let out = bin().args(["export-model", &id.to_string(), "--server", &s.base, "--out"]).arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let written = wire::model::CollisionModel::from_json(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(written, model);
    // In cgs (issue 30), from the CLI and the route alike: cm/s and g.
    let cgs_file = d.join("model-cgs.json");
    let out = bin()
        .args(["export-model", &id.to_string(), "--server", &s.base, "--units", "cgs", "--out"])
        .arg(&cgs_file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cgs = wire::model::CollisionModel::from_json(&std::fs::read_to_string(&cgs_file).unwrap()).unwrap();
    let served_cgs = get(&s.base, &format!("/api/v1/sweeps/{id}/model.json?units=cgs"));
    assert_eq!(wire::model::CollisionModel::from_json(&served_cgs.to_string()).unwrap(), cgs);
    assert_eq!((cgs.units.velocity.as_str(), cgs.units.mass.as_str()), ("cm/s", "g"));
    assert_eq!(cgs.velocities, vec![50.0, 500.0, 6000.0]);
    let (si_m, cgs_m) =
        (&model.cells[0].masses.as_ref().unwrap().target, &cgs.cells[0].masses.as_ref().unwrap().target);
    assert!((cgs_m.mean / si_m.mean - 1000.0).abs() < 1e-9);
    let bad = http().get(format!("{}/api/v1/sweeps/{id}/model.json?units=imperial", s.base)).send().unwrap();
    assert_eq!(bad.status().as_u16(), 400, "an unknown unit system is refused");
    // The Python example gives the Rust numbers: corners, edges, inside, outside the grid.
    let points = [(0.35, 0.5), (0.4, 60.0), (0.375, 1.7), (0.36, 20.0), (0.3, 0.1), (0.45, 100.0)];
    let args: Vec<String> = points.iter().flat_map(|(p, v)| [p.to_string(), v.to_string()]).collect();
    let py = std::process::Command::new("/usr/bin/python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/model/p_stick.py"))
        .arg(&file)
        .args(&args)
        .args(["--outside", "clamp"])
        .output()
        .expect("/usr/bin/python3: run scripts/install-test-deps.sh (python3-pandas)");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let got: Vec<f64> = serde_json::from_slice(&py.stdout).unwrap_or_else(|e| {
        let cells: Vec<_> =
            model.cells.iter().map(|c| (c.phi_index, c.v_index, c.n, c.undecided, c.inaccurate)).collect();
        panic!("{e}: {} (cells: {cells:?})", String::from_utf8_lossy(&py.stdout))
    });
    for ((phi, v), p) in points.iter().zip(&got) {
        let want = model.probability(wire::Outcome::Sticking, 0, *phi, *v, wire::Outside::Clamp).unwrap().unwrap();
        assert!((p - want).abs() < 1e-12, "P(stick | {phi}, {v}): python {p}, rust {want}");
        assert!((0.0..=1.0).contains(p));
    }
    // The cgs model read by the same example answers the same at v in cm/s.
    let args_cgs: Vec<String> = points.iter().flat_map(|(p, v)| [p.to_string(), (v * 100.0).to_string()]).collect();
    let py = std::process::Command::new("/usr/bin/python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/model/p_stick.py"))
        .arg(&cgs_file)
        .args(&args_cgs)
        .args(["--outside", "clamp"])
        .output()
        .unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let got_cgs: Vec<f64> = serde_json::from_slice(&py.stdout).unwrap();
    for (a, b) in got.iter().zip(&got_cgs) {
        assert!((a - b).abs() < 1e-9, "SI {a}, cgs {b}");
    }
    // Issue 31: every JSON answer of a finished sweep fits the API description's schema
    // for it, as a client generated from the document reads it (no untyped object).
    let cjob = map.cells[0].job_id;
    let detail: wire::reads::JobDetail = serde_json::from_value(get(&s.base, &format!("/api/v1/jobs/{cjob}"))).unwrap();
    assert_eq!((detail.kind, detail.state), (wire::JobKind::Collision, wire::JobState::Succeeded));
    let ajob = 1; // the first job of the first sweep: an aggregate
    let routes = [
        ("/api/v1/health", "/api/v1/health".to_string()),
        ("/api/v1/sweeps", "/api/v1/sweeps".to_string()),
        ("/api/v1/sweeps/{id}", format!("/api/v1/sweeps/{id}")),
        ("/api/v1/sweeps/{id}/map", format!("/api/v1/sweeps/{id}/map")),
        ("/api/v1/sweeps/{id}/model.json", format!("/api/v1/sweeps/{id}/model.json")),
        ("/api/v1/sweeps/{id}/model.json", format!("/api/v1/sweeps/{id}/model.json?units=cgs")),
        ("/api/v1/jobs/{id}", format!("/api/v1/jobs/{cjob}")),
        ("/api/v1/jobs/{id}", format!("/api/v1/jobs/{ajob}")),
        ("/api/v1/jobs/{id}/ledger", format!("/api/v1/jobs/{cjob}/ledger?points=50")),
    ];
    let mut manifest = Vec::new();
    for (k, (route, url)) in routes.iter().enumerate() {
        let file = d.join(format!("answer-{k}.json"));
        std::fs::write(&file, get(&s.base, url).to_string()).unwrap();
        manifest.push(json!({"route": route, "file": file}));
    }
    let (doc, list) = (d.join("openapi.json"), d.join("answers.json"));
    std::fs::write(&doc, get(&s.base, "/api/v1/openapi.json").to_string()).unwrap();
    std::fs::write(&list, serde_json::to_string(&manifest).unwrap()).unwrap();
    let check = std::process::Command::new("/usr/bin/python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/check-api-responses.py"))
        .args([&doc, &list])
        .output()
        .expect("/usr/bin/python3: run scripts/install-test-deps.sh (python3-jsonschema)");
    let said = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{said}{}", String::from_utf8_lossy(&check.stderr));
    assert!(said.contains("\"checked\": 9, \"problems\": 0"), "{said}");
    // And a client generated from the document (openapi-python-client,
    // scripts/install-api-client.sh) reads them: the map, the model in both unit
    // systems, the status and list, the ledger, health.
    let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/target/api-client-venv/bin");
    assert!(
        std::path::Path::new(venv).join("openapi-python-client").exists(),
        "{venv}/openapi-python-client does not exist: run scripts/install-api-client.sh"
    );
    let client = d.join("client");
    let gen = std::process::Command::new(format!("{venv}/openapi-python-client"))
        .args(["generate", "--meta", "none", "--overwrite", "--path"])
        .arg(&doc)
        .arg("--output-path")
        .arg(client.join("bm"))
        .output()
        .unwrap();
    let told = String::from_utf8_lossy(&gen.stdout).to_string() + &String::from_utf8_lossy(&gen.stderr);
    assert!(client.join("bm/models/map_.py").exists(), "generated: {told}");
    let read = format!(
        r#"
import json, sys
sys.path.insert(0, {client:?})
from bm.models import Map, CollisionModel, SweepStatus, Health, LedgerPoints
d = {d:?}
a = lambda k: json.load(open(f"{{d}}/answer-{{k}}.json"))
m = Map.from_dict(a(3))
out = {{"cells": len(m.cells), "outcome": str(m.cells[0].outcome.value if m.cells[0].outcome else None)}}
out["model"] = [CollisionModel.from_dict(a(k)).units.velocity for k in (4, 5)]
out["status"] = SweepStatus.from_dict(a(2)).collisions_done
out["sweeps"] = len([SweepStatus.from_dict(x) for x in a(1)])
out["health"] = Health.from_dict(a(0)).ok
out["ledger"] = len(LedgerPoints.from_dict(a(8)).points)
print(json.dumps(out))
"#,
        client = client.display().to_string(),
        d = d.display().to_string()
    );
    let py = std::process::Command::new(format!("{venv}/python")).args(["-c", &read]).output().unwrap();
    assert!(py.status.success(), "{}\n(generator: {told})", String::from_utf8_lossy(&py.stderr));
    let got: Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(got["cells"], 24, "{got}");
    assert_eq!(got["model"], json!(["m/s", "cm/s"]));
    assert_eq!((got["status"].as_u64(), got["health"].as_bool()), (Some(6 * 4), Some(true)), "{got}");
    assert!(got["sweeps"].as_u64() >= Some(1) && got["ledger"].as_u64() > Some(1), "{got}");
}

/// Issue 30: an unequal pair (`aggregate.target`) runs through the runner: the target is
/// built at its own size, the result records both masses (together the monomers'), the
/// model lists both diameters, and the CSV carries the masses and the mass transfer.
#[test]
fn an_unequal_pair_runs_and_records_both_masses() {
    let d = dir("unequal");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let mut spec = tiny();
    spec["name"] = json!("unequal pair");
    spec["aggregate"]["target"] = json!({"diameter_um": 10});
    spec["filling_factors"] = json!([0.35]);
    spec["velocities_m_s"] = json!([5.0]);
    let id = submit(&s.base, &spec);
    wait_finished(&s.base, id, Duration::from_secs(240), &[&s.proc, &w]);
    let job = get(&s.base, &format!("/api/v1/sweeps/{id}/map"))["cells"][0]["job_id"].as_i64().unwrap();
    let detail: wire::reads::JobDetail = serde_json::from_value(get(&s.base, &format!("/api/v1/jobs/{job}"))).unwrap();
    let r = detail.result.expect("a result");
    let (pm, tm) = (r["projectile_mass_kg"].as_f64().unwrap(), r["target_mass_kg"].as_f64().unwrap());
    let monomer_kg = 4.0 / 3.0 * std::f64::consts::PI * 0.6e-6f64.powi(3) * 2650.0;
    let n = r["monomers"].as_f64().unwrap();
    assert!(((pm + tm) / monomer_kg - n).abs() < 1e-6 * n, "{pm} + {tm} kg for {n} monomers");
    // At the same φ the 10 µm target holds about (10/6)³ ≈ 4.6 times the monomers.
    assert!(tm / pm > 3.0 && tm / pm < 6.5, "{tm} / {pm}");
    assert!(r["mass_transfer"].as_f64().is_some_and(|t| (0.0..=1.0).contains(&t)), "{r}");
    let model =
        wire::model::CollisionModel::from_json(&get(&s.base, &format!("/api/v1/sweeps/{id}/model.json")).to_string())
            .unwrap();
    let sample = &model.samples[0];
    assert_eq!((sample.projectile.diameter_um, sample.target.diameter_um), (6.0, 10.0));
    let csv = http().get(format!("{}/api/v1/sweeps/{id}/results.csv", s.base)).send().unwrap().text().unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    let col = |name: &str| row[header.iter().position(|h| *h == name).unwrap()];
    assert_eq!(col("target_mass_kg").parse::<f64>().unwrap(), tm);
    assert!(col("mass_transfer").parse::<f64>().is_ok(), "{csv}");
}

/// Issue 30: sizes as an axis. `aggregate.diameter_um: [6, 8]` runs each size pair with
/// its own aggregates; the map, its figure (one size pair each, `?size=`), the CSV and
/// the model carry the pairs, and the model answers at both sizes and between them.
#[test]
fn a_sweep_over_sizes_runs_each_size_pair() {
    let d = dir("sizes");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let mut spec = tiny();
    spec["name"] = json!("two sizes");
    spec["aggregate"]["diameter_um"] = json!([6, 8]);
    spec["filling_factors"] = json!([0.35]);
    spec["velocities_m_s"] = json!([0.5, 5.0]);
    let id = submit(&s.base, &spec);
    let st = wait_finished(&s.base, id, Duration::from_secs(300), &[&s.proc, &w]);
    assert_eq!(st["collisions_done"], 4, "2 sizes × 2 v: {st}");
    assert_eq!(st["size_pairs"], json!([[6.0, 6.0], [8.0, 8.0]]), "the page's choice of pair: {st}");
    let map: wire::map::Map = serde_json::from_value(get(&s.base, &format!("/api/v1/sweeps/{id}/map"))).unwrap();
    assert_eq!(map.size_pairs, vec![[6.0, 6.0], [8.0, 8.0]]);
    assert_eq!(map.average.iter().map(|a| a.size_index).collect::<Vec<_>>(), vec![0, 0, 1, 1]);
    // The 8 µm pair's collisions are heavier: more monomers at the same φ.
    let mass = |k: usize| {
        let c = map.cells.iter().find(|c| c.size_index == k).unwrap();
        c.masses.projectile_kg.unwrap()
    };
    assert!(mass(1) > 1.8 * mass(0), "{} vs {}", mass(1), mass(0));
    let svg = |q: &str| http().get(format!("{}/api/v1/sweeps/{id}/map.svg{q}", s.base)).send().unwrap();
    let second = svg("?size=1").text().unwrap();
    assert!(second.contains("8 µm on 8 µm (size pair 1 of 0–1)"), "the figure's title names its pair");
    assert!(svg("").text().unwrap().contains("6 µm on 6 µm (size pair 0 of 0–1)"));
    let bad = svg("?size=2");
    assert_eq!(bad.status().as_u16(), 400);
    assert!(bad.text().unwrap().contains("size: must be all or a size pair's index in [0, 1]"));
    // `bouncemap plot --size` draws the same pair; past the pairs, it says the range.
    let file = d.join("second.svg");
    let out =
        bin().args(["plot", &id.to_string(), "--server", &s.base, "--size", "1", "--out"]).arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read_to_string(&file).unwrap().contains("8 µm on 8 µm (size pair 1 of 0–1)"));
    let out =
        bin().args(["plot", &id.to_string(), "--server", &s.base, "--size", "5", "--out"]).arg(&file).output().unwrap();
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr)
                .contains("--size: must be all or a size pair's index in [0, 1], got \"5\"")
    );
    // Issue 43: every pair as one figure of panels, as PDF.
    let pdf = d.join("all.pdf");
    let out = bin()
        .args(["plot", &id.to_string(), "--server", &s.base, "--size", "all", "--out"])
        .arg(&pdf)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read(&pdf).unwrap().starts_with(b"%PDF-"));
    let all = svg("?size=all").text().unwrap();
    assert_eq!(all.matches(r#"<g class="panel""#).count(), 2, "one panel per pair");
    let csv = http().get(format!("{}/api/v1/sweeps/{id}/results.csv", s.base)).send().unwrap().text().unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let k = header.iter().position(|h| *h == "projectile_diameter_um").unwrap();
    let sizes: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').nth(k).unwrap()).collect();
    assert_eq!(sizes, vec!["6", "6", "8", "8"], "{csv}");
    let model =
        wire::model::CollisionModel::from_json(&get(&s.base, &format!("/api/v1/sweeps/{id}/model.json")).to_string())
            .unwrap();
    assert_eq!(model.size_pairs_um, vec![[6.0, 6.0], [8.0, 8.0]]);
    let p = |d: f64, v: f64| {
        model.probability_of_sizes(wire::Outcome::Sticking, (d, d), 0, 0.35, v, wire::Outside::Error).unwrap().unwrap()
    };
    for (k, dd) in [(0usize, 6.0), (1, 8.0)] {
        let cell = model.cells.iter().find(|c| c.size_index == k && c.v_index == 0).unwrap();
        assert_eq!(p(dd, 0.5), cell.probabilities[&wire::Outcome::Sticking].p, "at the {dd} µm pair");
    }
    let between = p(48f64.sqrt(), 0.5);
    assert!((between - 0.5 * (p(6.0, 0.5) + p(8.0, 0.5))).abs() < 1e-12, "halfway in log size");
    let e = model.probability_of_sizes(wire::Outcome::Sticking, (6.0, 8.0), 0, 0.35, 0.5, wire::Outside::Error);
    assert!(e.is_err(), "a 6 on 8 µm pair lies outside a sweep of equal pairs");
}

/// Issue 30: the Python model reader never answers outside the computed grid silently:
/// by default it stops naming the axis, the range and the likely unit slip (φ in per
/// cent, v in cm/s); `--outside nan` answers NaN, `clamp` the edge; an outcome the model
/// does not have is refused listing the ones it has. Inside, it is the Rust evaluator.
#[test]
fn the_python_model_reader_names_queries_outside_the_grid_and_unknown_outcomes() {
    use wire::map::{Map, MapCell};
    let cells = vec![
        MapCell::finished(1, (0, 0, 0), 1.0, 0.0, wire::Outcome::Sticking),
        MapCell::finished(2, (0, 1, 0), 0.3, 0.1, wire::Outcome::Fragmentation),
        MapCell::finished(3, (1, 0, 0), 0.5, 0.45, wire::Outcome::Bouncing),
        MapCell::finished(4, (1, 1, 0), 1.0, 0.0, wire::Outcome::Sticking),
    ];
    let map = Map::new(1, (vec![0.25, 0.5], vec![0.1, 10.0], vec![0.0]), 1, cells);
    let model = wire::model::CollisionModel::new(
        &map,
        "t",
        vec![],
        serde_json::json!({"name": "silicate"}),
        vec![],
        &Default::default(),
    );
    let file = tmp("model-outside.json");
    std::fs::write(&file, serde_json::to_string(&model).unwrap()).unwrap();
    let py = |args: &[&str]| {
        let out = Command::new("/usr/bin/python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/model/p_stick.py"))
            .arg(&file)
            .args(args)
            .output()
            .expect("/usr/bin/python3: run scripts/install-test-deps.sh (python3-pandas)");
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (ok, out, err) = py(&["0.3", "1.0"]);
    assert!(ok, "{err}");
    let got: Vec<f64> = serde_json::from_str(&out).unwrap();
    let want = model.probability(wire::Outcome::Sticking, 0, 0.3, 1.0, wire::Outside::Error).unwrap().unwrap();
    assert!((got[0] - want).abs() < 1e-12, "python {} rust {want}", got[0]);
    let (ok, _, err) = py(&["0.2", "1.0"]);
    assert!(!ok && err.contains("phi = 0.2 is outside the computed grid [0.25, 0.5]"), "{err}");
    let (ok, _, err) = py(&["35", "1.0"]);
    assert!(!ok && err.contains("per cent"), "{err}");
    let (ok, _, err) = py(&["0.3", "500"]);
    assert!(!ok && err.contains("cm/s"), "{err}");
    let (ok, out, err) = py(&["0.3", "30", "--outside", "nan"]);
    assert!(ok && out.trim() == "[NaN]", "{out} {err}");
    let (ok, out, _) = py(&["0.3", "30", "--outside", "clamp"]);
    let clamped: Vec<f64> = serde_json::from_str(&out).unwrap();
    assert!(
        ok && (clamped[0]
            - model.probability(wire::Outcome::Sticking, 0, 0.3, 10.0, wire::Outside::Error).unwrap().unwrap())
        .abs()
            < 1e-12
    );
    let (ok, _, err) = py(&["0.3", "1.0", "--outcome", "stick"]);
    assert!(!ok && err.contains("'stick'") && err.contains("bouncing, fragmentation, sticking"), "{err}");
    assert!(!err.contains("Traceback"), "{err}");
}

/// A model file for the DustPy example: the reader test's 2 × 2 grid, with the 10 µm
/// aggregates its sweep ran, in `units`.
fn dustpy_model(units: wire::Units) -> (wire::model::CollisionModel, PathBuf) {
    use wire::map::{Map, MapCell};
    let cells = vec![
        MapCell::finished(1, (0, 0, 0), 1.0, 0.0, wire::Outcome::Sticking),
        MapCell::finished(2, (0, 1, 0), 0.3, 0.1, wire::Outcome::Fragmentation),
        MapCell::finished(3, (1, 0, 0), 0.5, 0.45, wire::Outcome::Bouncing),
        MapCell::finished(4, (1, 1, 0), 1.0, 0.0, wire::Outcome::Sticking),
    ];
    let map = Map::new(1, (vec![0.25, 0.5], vec![0.1, 10.0], vec![0.0]), 1, cells);
    let recipe = |seed| wire::Recipe {
        seed,
        ..serde_json::from_value(
            serde_json::json!({"method": "cpe", "diameter_um": 10.0, "filling_factor": 0.25, "seed": 0}),
        )
        .unwrap()
    };
    let samples = vec![wire::model::ModelSample { phi_index: 0, pair: 0, projectile: recipe(1), target: recipe(2) }];
    let model =
        wire::model::CollisionModel::new(&map, "t", samples, serde_json::json!({}), vec![], &Default::default())
            .in_units(units);
    let file = tmp(&format!("dustpy-model-{units}.json"));
    std::fs::write(&file, serde_json::to_string(&model).unwrap()).unwrap();
    (model, file)
}

/// Issue 30, item 4: the DustPy example's probabilities are the Rust evaluator's (from an
/// SI and a cgs file alike, v in cm/s), its updaters fill DustPy's (Nr, Nm, Nm) fields
/// with the first and last radius cell at 0, and nothing outside the model (φ, v, size)
/// is answered silently. Needs numpy only (DustPy itself: the ignored test below).
#[test]
fn the_dustpy_example_sets_probabilities_from_the_model_and_names_what_lies_outside() {
    let script = r#"
import json, sys, types
import numpy as np
sys.path.insert(0, sys.argv[1])
import bouncemap_dustpy as bm
m = bm.Model.load(sys.argv[2])
phi = np.array([0.3, 0.25, 0.5, 0.4]); v = np.array([100.0, 10.0, 1000.0, 316.0])
s, f, inside = m.probabilities(5e-4, 5e-4, phi, v)
out = {"stick": s.tolist(), "frag": f.tolist(), "inside": inside.tolist()}
def refused(**kw):
    args = dict(a1=5e-4, a2=5e-4, phi=0.3, v=100.0); args.update(kw)
    policy = {k: args.pop(k) for k in ("outside", "size_outside") if k in args}
    try:
        r = m.probabilities(**args, **policy)
        p = float(np.asarray(r[0]).flat[0])
        return [None if np.isnan(p) else p, bool(np.asarray(r[2]).all())]
    except bm.OutsideModel as e:
        return str(e)
out["size"] = refused(a2=1e-3)
out["size_clamp"] = refused(a2=1e-3, size_outside="clamp")
out["size_nan"] = refused(a2=1e-3, size_outside="nan")
out["v"] = refused(v=5.0)
out["phi"] = refused(phi=0.9)
out["v_nan"] = refused(v=5.0, outside="nan")
out["v_clamp"] = refused(v=5.0, outside="clamp")
# The updaters on DustPy's field shapes: 4 radius cells, 3 mass bins, one size.
ns = types.SimpleNamespace
sim = ns(dust=ns(a=np.full((4, 3), 5e-4), fill=np.full((4, 3), 0.3),
                 v=ns(rel=ns(tot=np.full((4, 3, 3), 100.0))),
                 p=ns(stick=ns(updater=None), frag=ns(updater=None))))
bm.install(sim, m)
ps, pf = sim.dust.p.stick.updater(sim), sim.dust.p.frag.updater(sim)
out["updater"] = [list(ps.shape), float(ps[0].max()), float(ps[-1].max()), float(ps[1, 0, 0]), float(pf[2, 1, 2])]
# An unequal pair (10 µm on 20 µm): inside either way round, not as an equal pair.
raw = json.load(open(sys.argv[2])); raw["size_pairs_um"] = [[10.0, 20.0]]
u = bm.Model(raw)
out["unequal"] = [bool(u.probabilities(a1, a2, 0.3, 100.0, "error", "clamp")[2]) for a1, a2 in
                  ((5e-4, 1e-3), (1e-3, 5e-4), (5e-4, 5e-4))]
print(json.dumps(out))
"#;
    for units in [wire::Units::Si, wire::Units::Cgs] {
        let (model, file) = dustpy_model(units);
        let model = model.in_units(wire::Units::Si);
        let out = Command::new("/usr/bin/python3")
            .args(["-c", script, concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy")])
            .arg(&file)
            .output()
            .expect("/usr/bin/python3: run scripts/install-test-deps.sh (python3-pandas brings numpy)");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let rust = |o, phi: f64, v_cm_s: f64| {
            model.probability(o, 0, phi, v_cm_s / 100.0, wire::Outside::Error).unwrap().unwrap()
        };
        for (k, (phi, v)) in [(0.3, 100.0), (0.25, 10.0), (0.5, 1000.0), (0.4, 316.0)].into_iter().enumerate() {
            let (s, f) = (got["stick"][k].as_f64().unwrap(), got["frag"][k].as_f64().unwrap());
            assert!(
                (s - rust(wire::Outcome::Sticking, phi, v)).abs() < 1e-12,
                "{units}: P(stick | {phi}, {v} cm/s) {s}"
            );
            assert!((f - rust(wire::Outcome::Fragmentation, phi, v)).abs() < 1e-12, "{units}: P(frag) {f}");
        }
        assert_eq!(got["inside"], serde_json::json!([true, true, true, true]));
        let text = |k: &str| got[k].as_str().unwrap_or_else(|| panic!("{k}: {}", got[k])).to_string();
        assert!(text("size").contains("outside the model's size pairs (10, 10) µm"), "{}", text("size"));
        assert!(text("v").contains("v: 1 of 1 pairs lie outside the computed grid [10, 1000] cm/s"), "{}", text("v"));
        assert!(text("phi").contains("phi: 1 of 1 pairs") && text("phi").contains("[0.25, 0.5]"), "{}", text("phi"));
        let p_edge = rust(wire::Outcome::Sticking, 0.3, 100.0);
        let near = |x: &serde_json::Value, want: f64| x.as_f64().is_some_and(|x| (x - want).abs() < 1e-12);
        assert!(
            near(&got["size_clamp"][0], p_edge) && got["size_clamp"][1] == false,
            "the model's own size, marked outside"
        );
        assert!(got["size_nan"][0].is_null(), "NaN (JSON null): {}", got["size_nan"]);
        assert!(got["v_nan"][0].is_null(), "NaN (JSON null): {}", got["v_nan"]);
        assert!(near(&got["v_clamp"][0], rust(wire::Outcome::Sticking, 0.3, 10.0)), "{}", got["v_clamp"]);
        assert_eq!(got["unequal"], serde_json::json!([true, true, false]), "unequal pairs either way round");
        // The evaluator's timing (BENCHMARKS.md has the million-point figure).
        let b = Command::new("/usr/bin/python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy/bouncemap_dustpy.py"))
            .arg(&file)
            .args(["--bench", "1000"])
            .output()
            .unwrap();
        let timing: serde_json::Value = serde_json::from_slice(&b.stdout).unwrap_or_else(|e| panic!("{e}: {b:?}"));
        assert!(timing["evaluations"] == 1000 && timing["seconds_best_of_3"].as_f64().is_some_and(|t| t > 0.0));
        let u = &got["updater"];
        assert_eq!(u[0], serde_json::json!([4, 3, 3]));
        assert_eq!((u[1].as_f64(), u[2].as_f64()), (Some(0.0), Some(0.0)), "the boundary cells collide not");
        assert!(near(&u[3], p_edge) && near(&u[4], rust(wire::Outcome::Fragmentation, 0.3, 100.0)), "{u}");
    }
}

/// Issue 30, item 4, with DustPy itself: the example integrates a small disk for a year
/// with the model's probabilities (sizes and v clamped: a one-size model), the dust
/// stays finite and its probabilities are the model's. DustPy builds from source with
/// gfortran into a virtual environment, `scripts/install-dustpy.sh` (`.ci/run` runs it;
/// `BOUNCEMAP_DUSTPY_PYTHON` names another Python with DustPy).
#[test]
fn dustpy_runs_with_a_bouncemap_model() {
    let python = std::env::var("BOUNCEMAP_DUSTPY_PYTHON")
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/target/dustpy-venv/bin/python").into());
    assert!(
        std::path::Path::new(&python).exists(),
        "{python} does not exist: run scripts/install-dustpy.sh (DustPy in target/dustpy-venv)"
    );
    let (model, file) = dustpy_model(wire::Units::Cgs);
    let run = |args: &[&str]| {
        Command::new(&python)
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy/bouncemap_dustpy.py"))
            .arg(&file)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("{python}: {e} (scripts/install-dustpy.sh makes it)"))
    };
    let refused = run(&[]);
    assert!(!refused.status.success(), "a disk of other sizes is refused by default");
    assert!(String::from_utf8_lossy(&refused.stderr).contains("radii outside the model's size pairs"));
    let out = run(&["--outside", "clamp", "--size-outside", "clamp", "--fill", "0.3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((got["finite"].as_bool(), got["t_years"].as_f64()), (Some(true), Some(1.0)), "{got}");
    let (s, f) = (got["mean_p_stick"].as_f64().unwrap(), got["mean_p_frag"].as_f64().unwrap());
    // φ 0.3 between the grid's 0.25 and 0.5: every pair's P lies between the model's.
    let p = |o, v| model.probability(o, 0, 0.3, v, wire::Outside::Error).unwrap().unwrap();
    let (lo, hi) = (p(wire::Outcome::Sticking, 1000.0), p(wire::Outcome::Sticking, 10.0));
    assert!(s >= lo.min(hi) - 1e-12 && s <= lo.max(hi) + 1e-12, "{got}");
    assert!(f >= 0.0 && s + f <= 1.0 + 1e-12, "{got}");
    let (before, after) = (got["dust_mass_before_g"].as_f64().unwrap(), got["dust_mass_after_g"].as_f64().unwrap());
    assert!((after / before - 1.0).abs() < 0.01, "dust mass {before} → {after}");
    assert_eq!(got["materials"], serde_json::json!({"inside": "silicate"}));
    // Issue 42: an ice model beyond a snow line (15 au of the disk's 10–20), this one
    // inside; the same model under silicate's name twice is refused.
    let mut ice: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    ice["material"] = serde_json::to_value(wire::provenance::Material::ice()).unwrap();
    let ice_file = tmp("dustpy-model-ice.json");
    std::fs::write(&ice_file, ice.to_string()).unwrap();
    let split = ["--outside", "clamp", "--size-outside", "clamp", "--fill", "0.3", "--snow-line-au", "15"];
    let out = run(&[&split[..], &["--beyond", ice_file.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (&got["materials"]["inside"], &got["materials"]["outside"]),
        (&"silicate".into(), &"ice".into()),
        "{got}"
    );
    let beyond = got["materials"]["radius_cells_beyond"].as_u64().unwrap();
    assert!((1..8).contains(&beyond), "{got}");
    assert_eq!(got["finite"], true, "{got}");
    let same = run(&[&split[..], &["--beyond", file.to_str().unwrap()]].concat());
    assert!(!same.status.success());
    assert!(String::from_utf8_lossy(&same.stderr).contains("both models are of silicate"), "{same:?}");
    // The comparison beside DustPy's default (docs/dustpy.md), for ten years: DustPy holds
    // the model's probabilities pair for pair, bounces exactly where the model leaves room
    // for it (p.stick + p.frag < 1), and its own mass conservation check passes.
    let figure = tmp("dustpy-compare.png");
    let out = Command::new(&python)
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy/compare.py"))
        .arg(&file)
        .args(["--years", "10", "--fill", "0.3", "--out"])
        .arg(&figure)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for run in ["DustPy default", "model, DustPy elsewhere", "model's nearest sizes everywhere"] {
        let r = &got[run];
        assert!(r["finite"] == true && r["mass_check_max_rel_error"].as_f64().is_some_and(|e| e < 1e-12), "{run}: {r}");
        if run != "DustPy default" {
            assert!(r["max_diff_from_model"].as_f64().is_some_and(|d| d < 1e-12), "{run}: {r}");
        }
    }
    let clamped = &got["model's nearest sizes everywhere"];
    assert_eq!(clamped["pairs_with_bouncing"], clamped["pairs_model_bounces"], "{clamped}");
    assert_eq!(got["DustPy default"]["pairs_with_bouncing"], 0, "DustPy's own step never bounces");
    assert!(std::fs::metadata(&figure).is_ok_and(|m| m.len() > 10_000), "the figure");
}

/// Issue 30, item 4: between sizes the DustPy example interpolates as the Rust evaluator
/// does (log size: bilinear over a product of diameters, linear over equal pairs), and
/// names a pair outside them.
#[test]
fn the_dustpy_example_interpolates_in_log_size_as_the_rust_model() {
    use wire::map::{Map, MapCell};
    let script = r#"
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import bouncemap_dustpy as bm
m = bm.Model.load(sys.argv[2])
queries = json.loads(sys.argv[3])
out = []
for dp, dt, phi, v in queries:
    try:
        s, f, inside = m.probabilities(dp * 0.5e-4, dt * 0.5e-4, phi, v * 100.0)
        out.append([float(s), float(f)])
    except bm.OutsideModel as e:
        out.append(str(e))
print(json.dumps(out))
"#;
    for pairs in [vec![[10.0, 10.0], [20.0, 20.0]], vec![[10.0, 10.0], [10.0, 20.0], [20.0, 10.0], [20.0, 20.0]]] {
        // Each size pair its own outcomes over a 2 × 2 (φ, v) grid.
        let outcomes = [wire::Outcome::Sticking, wire::Outcome::Bouncing, wire::Outcome::Fragmentation];
        let mut cells = Vec::new();
        for k in 0..pairs.len() {
            for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                let o = outcomes[(k + i + 2 * j) % 3];
                let id = (100 * k + 10 * i + j) as i64;
                cells.push(MapCell { size_index: k, ..MapCell::finished(id, (i, j, 0), 1.0, 0.0, o) });
            }
        }
        let mut map = Map::new(1, (vec![0.3, 0.5], vec![0.1, 10.0], vec![0.0]), 1, cells);
        map.size_pairs = pairs.clone();
        let model =
            wire::model::CollisionModel::new(&map, "t", vec![], serde_json::json!({}), vec![], &Default::default());
        let file = tmp(&format!("sizes-{}.json", pairs.len()));
        std::fs::write(&file, serde_json::to_string(&model).unwrap()).unwrap();
        let mid = 200f64.sqrt();
        let queries = [
            (10.0, 10.0, 0.3, 0.1),
            (mid, mid, 0.4, 1.0),
            (20.0, 20.0, 0.45, 3.0),
            (mid, 10.0, 0.35, 0.5),
            (40.0, 40.0, 0.4, 1.0),
        ];
        let out = Command::new("/usr/bin/python3")
            .args(["-c", script, concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy")])
            .arg(&file)
            .arg(serde_json::to_string(&queries).unwrap())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let got: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
        for ((dp, dt, phi, v), g) in queries.iter().zip(&got) {
            let rust = |o| model.probability_of_sizes(o, (*dp, *dt), 0, *phi, *v, wire::Outside::Error);
            match (rust(wire::Outcome::Sticking), rust(wire::Outcome::Fragmentation)) {
                (Ok(Some(s)), Ok(Some(f))) => {
                    let (ps, pf) = (g[0].as_f64().unwrap_or(f64::NAN), g[1].as_f64().unwrap_or(f64::NAN));
                    assert!(
                        (ps - s).abs() < 1e-12 && (pf - f).abs() < 1e-12,
                        "{pairs:?} at {dp}, {dt}: python {g}, rust {s} {f}"
                    );
                }
                (Err(e), _) => {
                    assert!(g.as_str().is_some_and(|t| t.contains("outside the model's size pairs")), "{e} vs {g}")
                }
                other => panic!("{other:?}"),
            }
        }
        assert!(got[4].is_string(), "40 µm lies beyond both grids: {}", got[4]);
        assert_eq!(got[3].is_string(), pairs.len() == 2, "an unequal pair lies outside equal pairs only: {}", got[3]);
    }
}

/// The OpenAPI description names every route the coordinator serves.
#[test]
fn openapi_lists_the_routes() {
    let d = dir("openapi");
    let s = server(&d, "127.0.0.1:0", &[]);
    let doc = get(&s.base, "/api/v1/openapi.json");
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().unwrap();
    // Every route the router serves (but the page's own files), with its methods.
    let routes = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/server/src/api/mod.rs")).unwrap();
    let mut n = 0;
    for line in routes.lines() {
        let Some(rest) = line.trim().strip_prefix(".route(\"") else { continue };
        let path = rest.split('"').next().unwrap();
        if !(path.starts_with("/api/") || path == "/metrics") {
            continue;
        }
        let item = paths.get(path).unwrap_or_else(|| panic!("{path} is served but not in the API document"));
        for method in ["get", "post", "put", "delete"] {
            let served = rest.contains(&format!("{method}("));
            assert_eq!(item.get(method).is_some(), served, "{method} {path}: served {served}, documented {}", !served);
        }
        n += 1;
    }
    assert_eq!(n, paths.len(), "the API document describes a route that is not served");
    // Generated from the types: the sweep spec's fields, the request and response
    // schemas, every reference resolving, a scope and the error bodies on each operation.
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    let spec = &schemas["SweepSpec"]["properties"];
    for field in [
        "name",
        "aggregate",
        "filling_factors",
        "velocities_m_s",
        "kernel",
        "frames",
        "max_steps_per_collision",
        "sample_pairs",
    ] {
        assert!(spec.get(field).is_some(), "SweepSpec.{field}: {spec}");
    }
    let text = doc.to_string();
    for r in text.split("\"$ref\":\"#/components/schemas/").skip(1) {
        let name = r.split('"').next().unwrap();
        assert!(schemas.contains_key(name), "$ref {name} has no schema");
    }
    let submit = &paths["/api/v1/sweeps"]["post"];
    assert_eq!(
        submit["requestBody"]["content"]["application/json"]["schema"]["$ref"],
        "#/components/schemas/SweepSpec"
    );
    assert_eq!(submit["x-scope"], "submit");
    assert!(submit["responses"]["401"].is_object() && submit["responses"]["400"].is_object());
    let outcome = &schemas["Outcome"];
    assert_eq!(
        outcome["enum"],
        json!(["sticking", "bouncing", "fragmentation", "undecided", "inaccurate"]),
        "{outcome}"
    );
    assert_eq!(
        paths["/api/v1/jobs/{id}/frames"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]["$ref"],
        "#/components/schemas/Frames"
    );
}

/// Issue 37: the Python readers refuse a malformed model naming the field (they ended in
/// tracebacks, answered a probability of 7.0 and wrapped a negative index silently).
#[test]
fn the_python_readers_refuse_a_malformed_model_by_field() {
    let model: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy/model-cgs.json")).unwrap(),
    )
    .unwrap();
    let d = dir("malformed-model");
    let decided = model["cells"].as_array().unwrap().iter().position(|c| c["probabilities"].is_object()).unwrap();
    type Change = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(&str, Change, &str)> = vec![
        ("null cells", Box::new(|m| m["cells"] = Value::Null), "cells: must be a list"),
        ("a negative index", Box::new(|m| m["cells"][0]["phi_index"] = json!(-1)), "cells[0].phi_index = -1"),
        ("an index out of range", Box::new(|m| m["cells"][0]["v_index"] = json!(99)), "cells[0].v_index = 99"),
        (
            "a missing index",
            Box::new(|m| m["cells"][0].as_object_mut().unwrap().retain(|k, _| k != "b_index")),
            "cells[0].b_index = None",
        ),
        (
            "a probability of 7",
            Box::new(move |m| m["cells"][decided]["probabilities"]["sticking"]["p"] = json!(7.0)),
            "probabilities.sticking.p = 7.0: must be a number in [0, 1]",
        ),
        ("no velocities", Box::new(|m| m["velocities"] = json!([])), "velocities: must be a non-empty list"),
    ];
    for (what, change, says) in cases {
        let mut m = model.clone();
        change(&mut m);
        let path = d.join("bad.json");
        std::fs::write(&path, m.to_string()).unwrap();
        let out = std::process::Command::new("/usr/bin/python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/model/p_stick.py"))
            .arg(&path)
            .args(["0.4", "100"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says) && !err.contains("Traceback"), "p_stick, {what}: {err}");
        // The DustPy example's reader: a ValueError with the same words.
        let out = std::process::Command::new("/usr/bin/python3")
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy"))
            .arg("-c")
            .arg(
                "import json, sys, bouncemap_dustpy as bm\ntry:\n    bm.Model.load(sys.argv[1])\nexcept ValueError as e:\n    \
                 print(e)\n    sys.exit(3)",
            )
            .arg(&path)
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(3), "dustpy, {what}: {said}{}", String::from_utf8_lossy(&out.stderr));
        assert!(said.contains(says), "dustpy, {what}: {said}");
    }
}
