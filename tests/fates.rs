//! Issue 38 end to end: a 6 µm projectile that bounces off a 12 µm target is `sticking`
//! by the paper's γ rule and `bouncing` by each body's fate, through the whole way back
//! (collide → sweep → results CSV → map → model.json → the DustPy example's evaluator).

mod common;
use common::*;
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
