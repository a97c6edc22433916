//! Issue 38 end to end: a 6 µm projectile that bounces off a 12 µm target is `sticking`
//! by the paper's γ rule and `bouncing` by each body's fate, through the whole way back
//! (collide → sweep → results CSV → map → model.json → the DustPy example's evaluator);
//! and a boundary cell whose stability probe decides otherwise is marginal.

mod common;
use common::*;
use serde_json::json;
use std::process::Command;
use std::time::Duration;

#[test]
fn an_unequal_pair_that_bounces_is_bouncing_from_the_kernel_to_python() {
    let d = dir("fates");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    // CPE 6 on 12 µm at φ 0.4 (outer), 0.1 m/s, two random orientations: both bounce
    // off clean (measured: docs/collisions.md, "Each body's fate").
    let spec = serde_json::json!({
        "name": "fates",
        "aggregate": { "kind": "cpe", "diameter_um": 6, "target": { "diameter_um": 12 } },
        "filling_factors": [0.4],
        "velocities_m_s": [0.1],
        "orientations": 2,
        "orientation": "random"
    });
    let id = submit(&s.base, &spec);
    wait_finished(&s.base, id, Duration::from_secs(600), &[&s.proc, &w]);
    // The CSV: the γ rule's outcome beside the fate, the fate's fields filled in.
    let csv = http().get(format!("{}/api/v1/sweeps/{id}/results.csv", s.base)).send().unwrap().text().unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    for r in &rows {
        assert_eq!(r[col("outcome")], "sticking", "the γ rule: {csv}");
        assert_eq!(r[col("fate")], "bouncing", "{csv}");
        assert_eq!(r[col("stop_reason")], "separated", "{csv}");
        assert_eq!(r[col("mass_transfer")], "0.0");
        assert_eq!(r[col("transferred_kg")], "0.0");
        let (after, start): (f64, f64) = (
            r[col("remnant_filling_factor")].parse().unwrap(),
            r[col("remnant_filling_factor_start")].parse().unwrap(),
        );
        assert!((after - start).abs() < 0.01, "a gentle bounce barely compacts the target: {after} {start}");
    }
    // The map by fate, and the model: P(bouncing) 1 by fate, P(sticking) 1 by γ.
    let svg = http().get(format!("{}/api/v1/sweeps/{id}/map.svg?rule=fate", s.base)).send().unwrap().text().unwrap();
    assert!(svg.contains("each body's fate") && svg.contains("fates: 2 bouncing"), "{svg}");
    let model = get(&s.base, &format!("/api/v1/sweeps/{id}/model.json?units=cgs"));
    let cell = &model["cells"][0];
    assert_eq!(cell["probabilities"]["sticking"]["p"], 1.0);
    assert_eq!((cell["fates"]["bouncing"]["p"].as_f64(), cell["fate_n"].as_u64()), (Some(1.0), Some(2)));
    assert_eq!(cell["fates"]["sticking"]["p"], 0.0);
    assert!(cell["fates"]["bouncing"]["low"].as_f64().unwrap() > 0.3, "Wilson's lower bound of 2 of 2");
    // The DustPy example reads the fates (p.stick 0: the target does not grow) unless
    // asked for the γ rule.
    let file = d.join("model.json");
    std::fs::write(&file, serde_json::to_string(&model).unwrap()).unwrap();
    let script = r#"
import json, sys
sys.path.insert(0, sys.argv[1])
import bouncemap_dustpy as bm
out = {}
for rule in ("auto", "gamma"):
    m = bm.Model.load(sys.argv[2], rule)
    s, f, inside = m.probabilities(3e-4, 6e-4, 0.4, 10.0)
    out[rule] = [m.rule, float(s), float(f), bool(inside)]
print(json.dumps(out))
"#;
    let out = Command::new("/usr/bin/python3")
        .args(["-c", script, concat!(env!("CARGO_MANIFEST_DIR"), "/examples/dustpy")])
        .arg(&file)
        .output()
        .expect("/usr/bin/python3 with numpy: scripts/install-test-deps.sh");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["auto"], serde_json::json!(["fate", 0.0, 0.0, true]), "{got}");
    assert_eq!(got["gamma"], serde_json::json!(["gamma", 1.0, 0.0, true]), "{got}");
}

/// Issue 38, 3, with the real kernel: CPE 10 µm at φ 0.45 (outer), head-on, aligned, at
/// 1 and 2 m/s. Measured with `bouncemap collide` (docs/accuracy.md, "Marginal cells"):
/// at 1 m/s the pair bounces at 3e-10 s and at 2.4e-10 s; at 2 m/s it fragments at 3e-10
/// s (γ 0.464) and bounces at 2.4e-10 s (γ 0.511), both with energy errors under 0.5 %.
/// The sweep runs both cells at the default 3e-10 s; they differ, so both are boundary
/// cells and are probed at 0.8 × 3e-10 s; the 2 m/s probe bounces, so that cell is
/// marginal, with its probe counted as a sample (1 of 2 fragmentation).
#[test]
fn a_boundary_cell_whose_probe_decides_otherwise_is_marginal() {
    let d = dir("probes");
    let s = server(&d, "127.0.0.1:0", &[]);
    let w = worker(&s.base, &d, "w1", &[]);
    let spec = serde_json::json!({
        "name": "probes",
        "aggregate": { "kind": "cpe", "diameter_um": 10 },
        "filling_factors": [0.45],
        "velocities_m_s": [1.0, 2.0],
        "orientation": "aligned"
    });
    let id = submit(&s.base, &spec);
    wait_finished(&s.base, id, Duration::from_secs(600), &[&s.proc, &w]);
    let map = get(&s.base, &format!("/api/v1/sweeps/{id}/map"));
    let cells = map["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 4, "two collisions and their probes: {map}");
    let probe_of = |v: u64| cells.iter().find(|c| c["v_index"] == v && c["probe_of"].is_number()).unwrap().clone();
    let original = |v: u64| cells.iter().find(|c| c["v_index"] == v && c["probe_of"].is_null()).unwrap().clone();
    for v in [0, 1] {
        let (o, p) = (original(v), probe_of(v));
        assert_eq!(p["probe_of"], o["job_id"]);
        assert!((o["dt_s"].as_f64().unwrap() - 3e-10).abs() < 1e-22, "{o}");
        assert!((p["dt_s"].as_f64().unwrap() - 2.4e-10).abs() < 1e-22, "{p}");
    }
    assert_eq!(
        (original(0)["outcome"].clone(), probe_of(0)["outcome"].clone()),
        (json!("bouncing"), json!("bouncing"))
    );
    assert_eq!(
        (original(1)["outcome"].clone(), probe_of(1)["outcome"].clone()),
        (json!("fragmentation"), json!("bouncing"))
    );
    let avg = |v: u64| map["average"].as_array().unwrap().iter().find(|a| a["v_index"] == v).unwrap().clone();
    assert!(avg(0).get("marginal").is_none(), "{}", avg(0));
    let m = avg(1);
    assert_eq!((m["marginal"].clone(), m["probes"].clone(), m["of"].clone()), (json!(true), json!(1), json!(2)));
    assert_eq!(m["outcomes"]["fragmentation"]["count"], 1);
    // The figure marks it.
    let svg = http().get(format!("{}/api/v1/sweeps/{id}/map.svg", s.base)).send().unwrap().text().unwrap();
    assert_eq!(svg.matches(r#"class="marginal""#).count(), 1);
    // model.json carries it, and the Python package reads it (and finds the export
    // well-formed: every class listed).
    let model = get(&s.base, &format!("/api/v1/sweeps/{id}/model.json"));
    let file = d.join("model.json");
    std::fs::write(&file, serde_json::to_string(&model).unwrap()).unwrap();
    let script = "import sys; sys.path.insert(0, sys.argv[1]); from bouncemap import Model; \
                  m = Model.load(sys.argv[2]); print(m.marginal().tolist())";
    let out = Command::new("/usr/bin/python3")
        .args(["-c", script, concat!(env!("CARGO_MANIFEST_DIR"), "/python")])
        .arg(&file)
        .output()
        .expect("/usr/bin/python3 with numpy: scripts/install-test-deps.sh");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "[[False, True]]");
}
