//! The `bouncemap` binary end to end: `simulate` on the examples, its result fields,
//! the final state that resumes a run, and errors that name the field.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bouncemap"))
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bouncemap-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn simulate_prints_the_result_with_its_ledger() {
    let out = bin().args(["simulate"]).arg(root().join("examples/two_monomers_head_on.json")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for field in [
        "steps",
        "simulated_time_s",
        "wall_time_s",
        "monomer_steps_per_s",
        "stop_reason",
        "contacts",
        "energy_error_rel",
        "ledger",
        "provenance",
    ] {
        assert!(r.get(field).is_some(), "missing {field}");
    }
    assert_eq!(r["contacts"], 1, "0.3 m/s is below the viscoelastic threshold: they stick");
    assert_eq!(r["stop_reason"], "duration");
    let rows = r["ledger"].as_array().unwrap();
    assert!(rows.len() > 10);
    for col in [
        "time_s",
        "e_kin",
        "e_rot",
        "u_normal",
        "u_roll",
        "u_slide",
        "u_twist",
        "diss_contact",
        "diss_rolling",
        "diss_sliding",
        "diss_twisting",
        "diss_damping",
        "diss_wall",
        "diss_viscous",
        "e_total",
    ] {
        assert!(rows[0].get(col).is_some(), "ledger lacks {col}");
    }
    assert!(rows.last().unwrap()["diss_damping"].as_f64().unwrap() > 0.0);
    assert_eq!(r["provenance"]["backend"], "cpu");
    assert_eq!(r["provenance"]["model"]["normal_damping"]["kind"], "viscoelastic");
}

#[test]
fn final_state_resumes_from_the_command_line() {
    let (result, state, resumed) = (tmp("r.json"), tmp("state.json"), tmp("r2.json"));
    let scene = root().join("examples/small_cluster.json");
    let st = bin().arg("simulate").arg(&scene).arg("--out").arg(&result).arg("--final-state").arg(&state).status();
    assert!(st.unwrap().success());
    let st = bin().arg("simulate").arg(&state).arg("--out").arg(&resumed).arg("--threads").arg("1").status();
    assert!(st.unwrap().success());
    let a: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let b: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&resumed).unwrap()).unwrap();
    let t_end = a["ledger"].as_array().unwrap().last().unwrap()["time_s"].as_f64().unwrap();
    let t_resume = b["ledger"][0]["time_s"].as_f64().unwrap();
    assert_eq!(t_end, t_resume, "the resumed run starts where the first ended");
    assert_eq!(a["contacts"], b["ledger"][0]["contacts"]);
}

#[test]
fn a_malformed_scene_is_an_error_naming_the_field() {
    let bad = tmp("bad.json");
    std::fs::write(&bad, r#"{"particles": {"positions_m": [[0,0,0]]}, "duration_s": 1e-9, "dt_s": 1e-9}"#).unwrap();
    let out = bin().arg("simulate").arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("dt_s") && err.contains("limit"), "{err}");
    std::fs::write(&bad, r#"{"particles": {"positions_m": [[0,0]]}, "duration_s": 1e-9}"#).unwrap();
    let out = bin().arg("simulate").arg(&bad).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("particles.positions_m[0]"), "{err}");
    assert!(!err.contains("panicked"));
}

fn run_ok(args: &[&str]) -> serde_json::Value {
    let out = bin().args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn run_err(args: &[&str]) -> String {
    let out = bin().args(args).output().unwrap();
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// Issue 42: `generate --material` builds in that material (a built-in by name, or a
/// file holding an object), `inspect` says which, and `collide` refuses to collide two
/// materials, naming both; an unknown name names the built-ins.
#[test]
fn generate_in_another_material() {
    let (ice, si, own) = (tmp("ice.agg"), tmp("si.agg"), tmp("own-material.json"));
    let ice_s = ice.to_str().unwrap();
    let s = run_ok(&[
        "generate",
        "cpe",
        "--diameter-um",
        "2",
        "--filling-factor",
        "0.4",
        "--material",
        "ice",
        "--out",
        ice_s,
    ]);
    assert_eq!(s["material"], "ice");
    let n = s["monomers"].as_u64().unwrap();
    assert!((250..450).contains(&n), "{n} monomers in a 2 µm ice CPE at φ 0.4");
    assert!((s["outer_radius_m"].as_f64().unwrap() - 1e-6).abs() < 0.1e-6, "{s}");
    assert_eq!(run_ok(&["inspect", ice_s])["material"], "ice");
    run_ok(&["generate", "cpe", "--diameter-um", "6", "--filling-factor", "0.4", "--out", si.to_str().unwrap()]);
    let e = run_err(&["collide", "--projectile", ice_s, "--target", si.to_str().unwrap(), "--velocity-m-s", "1"]);
    assert!(e.contains("the projectile is of ice and the target of silicate"), "{e}");
    let e = run_err(&["generate", "cpe", "--diameter-um", "2", "--material", "tin", "--out", ice_s]);
    assert!(e.contains("--material \"tin\"") && e.contains("silicate, ice, ice_gundlach2015"), "{e}");
    let mut m = serde_json::to_value(kernel::Material::ice()).unwrap();
    m["name"] = "ice_soft".into();
    m["surface_energy_j_m2"] = 0.19.into();
    std::fs::write(&own, m.to_string()).unwrap();
    let own_agg = tmp("own.agg");
    let s = run_ok(&[
        "generate",
        "cpe",
        "--diameter-um",
        "2",
        "--filling-factor",
        "0.4",
        "--material",
        own.to_str().unwrap(),
        "--out",
        own_agg.to_str().unwrap(),
    ]);
    assert_eq!(s["material"], "ice_soft");
    // Collided, the run's provenance is that object.
    let out = run_ok(&[
        "collide",
        "--projectile",
        own_agg.to_str().unwrap(),
        "--target",
        own_agg.to_str().unwrap(),
        "--velocity-m-s",
        "5",
        "--max-time-s",
        "2e-8",
    ]);
    assert_eq!(out["provenance"]["material"], m);
    assert!(out["provenance"]["dt_s"].as_f64().unwrap() <= kernel::Material::ice().default_dt_s() * 1.0001);
}

#[test]
fn generate_inspect_export() {
    let (a, b) = (tmp("a.agg"), tmp("b.agg"));
    let (a_s, b_s) = (a.to_str().unwrap(), b.to_str().unwrap());
    let summary =
        run_ok(&["generate", "cpe", "--diameter-um", "10", "--filling-factor", "0.45", "--seed", "3", "--out", a_s]);
    for field in [
        "monomers",
        "filling_factor",
        "filling_factor_gyration",
        "coordination_number",
        "outer_radius_m",
        "method",
        "seed",
    ] {
        assert!(summary.get(field).is_some(), "summary lacks {field}");
    }
    assert!((summary["filling_factor"].as_f64().unwrap() - 0.45).abs() < 0.01);
    assert_eq!(summary["method"], "cpe");
    run_ok(&["generate", "cpe", "--diameter-um", "10", "--filling-factor", "0.45", "--seed", "3", "--out", b_s]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "same seed, same file");
    let inspected = run_ok(&["inspect", a_s]);
    assert_eq!(inspected["monomers"], summary["monomers"]);
    assert_eq!(inspected["coordination_number"], summary["coordination_number"]);
    let json = run_ok(&["export", a_s, "--format", "json"]);
    assert_eq!(json["positions_m"].as_array().unwrap().len() as u64, summary["monomers"].as_u64().unwrap());
    let xyz = bin().args(["export", a_s, "--format", "xyz"]).output().unwrap();
    let text = String::from_utf8(xyz.stdout).unwrap();
    assert_eq!(text.lines().next().unwrap().trim(), summary["monomers"].to_string());
    // Issue 31: `export … | head -c 16` ends quietly (it panicked with "Broken pipe").
    // A 30 µm aggregate: its export is far more than a pipe holds.
    let big = tmp("cli-big.agg");
    let big_s = big.to_str().unwrap();
    run_ok(&["generate", "cpe", "--diameter-um", "30", "--filling-factor", "0.4", "--seed", "1", "--out", big_s]);
    let mut child = bin()
        .args(["export", big_s, "--format", "json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 16];
    std::io::Read::read_exact(child.stdout.as_mut().unwrap(), &mut first).unwrap();
    drop(child.stdout.take()); // the reader goes away
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "quiet on a closed pipe: {err}");
    let bam = run_ok(&[
        "generate",
        "bam",
        "--diameter-um",
        "8",
        "--migration-probabilities",
        "1,0.5",
        "--migration",
        "center",
        "--out",
        b_s,
    ]);
    assert_eq!(bam["parameters"]["migration_probabilities"], serde_json::json!([1.0, 0.5]));
}

/// `generate sc`: the summary, progress on stderr for every stage, and the same seed
/// giving the same file byte for byte (a 6 µm cake of gyration φ 0.3: about 20 s each).
#[test]
fn generate_sc_reports_progress_and_is_reproducible() {
    let (a, b) = (tmp("sc-a.agg"), tmp("sc-b.agg"));
    let args = |f: &std::path::Path| {
        [
            "generate",
            "sc",
            "--diameter-um",
            "6",
            "--filling-factor",
            "0.3",
            "--filling-factor-definition",
            "gyration",
            "--seed",
            "4",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([f.to_str().unwrap().to_string()])
        .collect::<Vec<_>>()
    };
    let out = bin().args(args(&a)).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    for stage in ["Compaction", "Relaxation", "Release"] {
        assert!(err.contains(&format!("sc {stage}: step")), "no progress for {stage}: {err}");
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["method"], "sc");
    assert_eq!(v["seed"], 4);
    assert_eq!(v["components"], 1);
    for k in ["monomers", "filling_factor", "filling_factor_gyration", "coordination_number", "outer_radius_m"] {
        assert!(v[k].as_f64().unwrap() > 0.0, "{k}: {v}");
    }
    let released = v["parameters"]["filling_factor_released"].as_f64().unwrap();
    assert!((released - 0.3).abs() <= 0.01, "{v}");
    assert_eq!(v["parameters"]["filling_factor_definition"], "gyration");
    assert_eq!(v["filling_factor_gyration"].as_f64().unwrap(), released);
    assert!(err.contains("gyration φ"), "progress names the definition: {err}");
    let again = bin().args(args(&b)).output().unwrap();
    assert!(again.status.success());
    assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "same seed, different bytes");
    assert_eq!(run_ok(&["inspect", a.to_str().unwrap()])["monomers"], v["monomers"]);
}

/// Every example sweep is a valid spec (the coordinator would accept it).
#[test]
fn example_sweeps_are_valid() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/sweeps");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let spec = wire::sweep::SweepSpec::from_json(&text).unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
        spec.enumerate().unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
        n += 1;
    }
    assert!(n >= 3, "{n} examples");
}

/// The sweep format's static-compaction range is the generator's, by every definition:
/// just inside each end both accept, just outside both refuse, naming the field.
#[test]
fn sweep_and_generator_agree_on_the_sc_range() {
    use kernel::aggregate::recipe::Build;
    for def in wire::PhiDefinition::ALL.iter().copied() {
        let (lo, hi) = kernel::aggregate::sc::filling_factor_range(8e-6, kernel::Material::silicate().radius_m, def);
        for (phi, inside) in [(lo - 1e-3, false), (lo + 1e-3, true), (hi - 1e-3, true), (hi + 1e-3, false)] {
            let spec = format!(
                r#"{{ "name": "sc", "aggregate": {{ "kind": "sc", "diameter_um": 8 }}, "filling_factors": [{phi}],
                "velocities_m_s": [1], "filling_factor_definition": "{def}" }}"#
            );
            let sweep = wire::sweep::SweepSpec::from_json(&spec).unwrap().enumerate();
            let recipe = kernel::aggregate::recipe::Recipe::sc(8.0, phi, def, 1);
            let built = recipe.compaction(&kernel::Backend::Cpu);
            assert_eq!(sweep.is_ok(), inside, "{def} φ {phi}: sweep {:?}", sweep.err());
            assert_eq!(built.is_ok(), inside, "{def} φ {phi}: recipe {:?}", built.err().map(|e| e.to_string()));
            if !inside {
                assert!(sweep.unwrap_err().iter().any(|e| e.field == "filling_factors[0]"));
                assert!(built.err().unwrap().to_string().contains("filling_factor"));
            }
        }
    }
}

#[test]
fn generate_refuses_bad_arguments_by_name() {
    let f = tmp("bad.agg");
    let f = f.to_str().unwrap();
    assert!(run_err(&["generate", "cpe", "--diameter-um", "-3", "--out", f]).contains("--diameter-um"));
    assert!(run_err(&["generate", "cpe", "--diameter-um", "10", "--filling-factor", "0.9", "--out", f])
        .contains("--filling-factor"));
    let both = run_err(&[
        "generate",
        "bam",
        "--diameter-um",
        "8",
        "--filling-factor",
        "0.3",
        "--migration-probabilities",
        "1,0",
        "--out",
        f,
    ]);
    assert!(both.contains("alternatives"), "{both}");
    assert!(run_err(&["generate", "bam", "--diameter-um", "8", "--migration-probabilities", "1.5,0", "--out", f])
        .contains("--migration-probabilities"));
    assert!(run_err(&[
        "generate",
        "bam",
        "--diameter-um",
        "8",
        "--migration",
        "sideways",
        "--migration-probabilities",
        "1,0",
        "--out",
        f
    ])
    .contains("sideways"));
    // Static compaction by the outer radius reaches φ_core's [0.2, 0.58] times the rim's
    // (R/(R + r))³ (0.6575 at 8 µm).
    assert!(
        run_err(&["generate", "sc", "--diameter-um", "8", "--filling-factor", "0.62", "--out", f]).contains("0.381")
    );
    let low = run_err(&["generate", "sc", "--diameter-um", "8", "--filling-factor", "0.1", "--out", f]);
    assert!(low.contains("--filling-factor") && low.contains("[0.132, 0.381]"), "{low}");
    // Only static compaction simulates: a GPU for geometry is refused, naming the flag;
    // a CPU precision other than f64 too.
    let geometry = run_err(&["generate", "cpe", "--diameter-um", "8", "--backend", "gpu", "--out", f]);
    assert!(geometry.contains("--backend") && geometry.contains("only static compaction"), "{geometry}");
    let cpu32 =
        run_err(&["generate", "sc", "--diameter-um", "8", "--filling-factor", "0.3", "--precision", "f32", "--out", f]);
    assert!(cpu32.contains("--precision"), "{cpu32}");
    assert!(run_err(&["inspect", "/nonexistent.agg"]).contains("/nonexistent.agg"));
    let junk = tmp("junk.agg");
    std::fs::write(&junk, b"junk").unwrap();
    assert!(run_err(&["inspect", junk.to_str().unwrap()]).contains("not a bouncemap aggregate"));
    // Issue 13: a 200-byte file whose header claims 2^60 monomers aborted `inspect`
    // (an allocation of 9e18 bytes, exit 134). Now a clear error, exit 1.
    let mut crafted = b"BMAGGR\r\n".to_vec();
    let h = r#"{"monomer_radius_m":6e-7,"monomers":1152921504606846976,"contacts":5,"provenance":{}}"#;
    crafted.extend_from_slice(&1u32.to_le_bytes());
    crafted.extend_from_slice(&(h.len() as u32).to_le_bytes());
    crafted.extend_from_slice(h.as_bytes());
    crafted.resize(200, 0);
    std::fs::write(&junk, &crafted).unwrap();
    let out = bin().args(["inspect", junk.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("monomers") && err.contains("outside the allowed range"), "{err}");
}

/// Issue 13: scenes that would never end (or whose ledger would not fit in memory) are
/// refused naming the field, the estimate and the limit; `max_steps` raises the limit.
#[test]
fn endless_scenes_are_refused_with_the_estimate() {
    let f = tmp("endless.json");
    let pair = r#""particles": {"positions_m": [[0,0,0], [1.2e-6,0,0]]}"#;
    for (body, field, words) in [
        (format!("{{{pair}, \"duration_s\": 1e308}}"), "duration_s", "more than the limit of 1.0e9"),
        (format!("{{{pair}, \"duration_s\": 1e-6, \"dt_s\": 1e-320}}"), "duration_s", "steps"),
        (format!("{{{pair}, \"duration_s\": 1e-2, \"record_every_steps\": 1}}"), "record_every_steps", "ledger rows"),
    ] {
        std::fs::write(&f, &body).unwrap();
        let err = run_err(&["simulate", f.to_str().unwrap()]);
        assert!(err.contains(field) && err.contains(words), "{body}: {err}");
    }
    // Raised explicitly, a longer scene is accepted (and a short one runs).
    std::fs::write(&f, format!("{{{pair}, \"duration_s\": 3e-9, \"max_steps\": 20}}")).unwrap();
    assert_eq!(run_ok(&["simulate", f.to_str().unwrap()])["steps"], 10);
    std::fs::write(&f, format!("{{{pair}, \"duration_s\": 3e-8, \"max_steps\": 20}}")).unwrap();
    assert!(run_err(&["simulate", f.to_str().unwrap()]).contains("2.0e1"));
}

#[test]
fn collide_with_generator_specs_and_replay() {
    let (scene, state, result) = (tmp("coll-scene.json"), tmp("coll-state.json"), tmp("coll.json"));
    let r = run_ok(&[
        "collide",
        "--projectile",
        "bam:d=8,p=1,0.3,migration=random,seed=1",
        "--target",
        "bam:d=8,p=1,0.3,migration=random,seed=2",
        "--velocity-m-s",
        "0.05",
        "--write-scene",
        scene.to_str().unwrap(),
        "--final-state",
        state.to_str().unwrap(),
    ]);
    for field in [
        "gamma",
        "gamma2",
        "outcome",
        "fragments",
        "stop_reason",
        "simulated_time_s",
        "steps",
        "wall_time_s",
        "monomer_steps_per_s",
        "restitution",
        "ledger",
        "provenance",
    ] {
        assert!(r.get(field).is_some(), "result lacks {field}");
    }
    assert_eq!(r["outcome"], "sticking");
    assert_eq!(r["provenance"]["backend"], "cpu");
    assert_eq!(r["provenance"]["projectile"]["method"], "bam");
    // The written scene is the exact initial state and replays the collision (here
    // only its first 10 ns) with simulate.
    let text = std::fs::read_to_string(&scene).unwrap();
    let mut s: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(s["duration_s"], r["max_time_s"]);
    s["duration_s"] = serde_json::json!(1e-8);
    std::fs::write(&scene, s.to_string()).unwrap();
    let out = bin().arg("simulate").arg(&scene).arg("--out").arg(&result).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // The final state classifies to the same outcome.
    let o = run_ok(&["outcome", state.to_str().unwrap()]);
    assert_eq!(o["outcome"], r["outcome"]);
    assert_eq!(o["gamma"], r["gamma"]);
}

#[test]
fn collide_refuses_bad_input_by_name() {
    let spec = "cpe:d=8,phi=0.4,seed=1";
    assert!(run_err(&["collide", "--projectile", spec, "--target", spec, "--velocity-m-s=-1"]).contains("velocity_m_s"));
    assert!(run_err(&[
        "collide",
        "--projectile",
        spec,
        "--target",
        spec,
        "--velocity-m-s",
        "1",
        "--impact-parameter",
        "1.2"
    ])
    .contains("impact_parameter"));
    assert!(run_err(&["collide", "--projectile", "cpe:phi=0.4", "--target", spec, "--velocity-m-s", "1"])
        .contains("d (diameter"));
    assert!(run_err(&["collide", "--projectile", "nonsense", "--target", spec, "--velocity-m-s", "1"])
        .contains("neither a file"));
    assert!(run_err(&["collide", "--projectile", "cpe:d=8,colour=red", "--target", spec, "--velocity-m-s", "1"])
        .contains("colour"));
}

/// `simulate --precision mixed` on the CPU (issue 41): the contact math in f32, said in
/// the provenance, the example's outcome and energy as in f64 to f32's reach; f32 is the
/// GPU's alone.
#[test]
fn simulate_on_the_cpu_in_mixed() {
    let scene = root().join("examples/two_monomers_head_on.json");
    let scene = scene.to_str().unwrap();
    let f64_run = run_ok(&["simulate", scene]);
    let mixed = run_ok(&["simulate", scene, "--precision", "mixed"]);
    assert_eq!(
        (mixed["provenance"]["backend"].as_str(), mixed["provenance"]["precision"].as_str()),
        (Some("cpu"), Some("mixed"))
    );
    assert_eq!(f64_run["provenance"]["precision"], "f64");
    assert_eq!(mixed["contacts"], f64_run["contacts"]);
    let last = |r: &serde_json::Value| r["ledger"].as_array().unwrap().last().unwrap()["e_total"].as_f64().unwrap();
    let (a, b) = (last(&f64_run), last(&mixed));
    assert!(a != b && (a - b).abs() <= 1e-3 * a.abs(), "E_total mixed {b:e} vs f64 {a:e}");
    let err = run_err(&["simulate", scene, "--precision", "f32"]);
    assert!(err.contains("--precision f32") && err.contains("f64 or mixed"), "{err}");
}

/// `gpus` lists the adapters (CI: lavapipe) with their precision modes; `simulate
/// --backend gpu` gives the CPU's result on the example and says where it ran.
#[test]
fn gpus_and_simulate_on_the_gpu() {
    let list = run_ok(&["gpus"]);
    let first = &list.as_array().expect("a list")[0];
    assert!(first["precisions"].as_array().unwrap().iter().any(|p| p == "f32"), "{first}");
    let scene = root().join("examples/two_monomers_head_on.json");
    let scene = scene.to_str().unwrap();
    let cpu = run_ok(&["simulate", scene]);
    for p in ["f64", "mixed", "f32"] {
        let gpu = run_ok(&["simulate", scene, "--backend", "gpu", "--precision", p]);
        assert_eq!(gpu["provenance"]["backend"], "gpu");
        assert_eq!(gpu["provenance"]["precision"], p);
        assert!(gpu["provenance"]["adapter"].is_string());
        assert_eq!(gpu["contacts"], cpu["contacts"], "{p}: same outcome as the CPU");
        assert_eq!(gpu["steps"], cpu["steps"]);
        let (a, b) = (cpu["ledger"].as_array().unwrap(), gpu["ledger"].as_array().unwrap());
        assert_eq!(a.len(), b.len());
        let (ea, eb) = (a.last().unwrap()["e_total"].as_f64().unwrap(), b.last().unwrap()["e_total"].as_f64().unwrap());
        let tol = if p == "f64" { 1e-9 } else { 1e-3 };
        assert!((ea - eb).abs() <= tol * ea.abs(), "{p}: E_total {eb:e} vs cpu {ea:e}");
    }
    let err = run_err(&["simulate", scene, "--precision", "f32"]);
    assert!(err.contains("--precision f32") && err.contains("cpu backend"), "{err}");
    let err = run_err(&["simulate", scene, "--backend", "gpu", "--precision", "f16"]);
    assert!(err.contains("precision") && err.contains("f64, mixed, f32"), "{err}");
    let err = run_err(&["simulate", scene, "--backend", "gpu", "--adapter", "no-such-gpu"]);
    assert!(err.contains("adapter") && err.contains("matches no adapter"), "{err}");
}

/// `bench accuracy` on a tiny setting: one row per backend/mode × dt, in the table,
/// the CSV and the SVG, the reference's deviation 0 and every other one finite.
#[test]
fn bench_accuracy_writes_its_table_and_plot() {
    let prefix = tmp("accuracy");
    let out = bin()
        .args(["bench", "accuracy", "--dt-s", "2e-10,3e-10", "--diameter-um", "4", "--max-time-us", "0.3"])
        .arg("--out-prefix")
        .arg(&prefix)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = std::fs::read_to_string(prefix.with_extension("csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 2 * 5, "cpu f64/mixed + gpu f64/mixed/f32 (lavapipe has all) × 2 dt:\n{csv}");
    assert!(rows.iter().filter(|r| r.starts_with("cpu mixed,")).count() == 2, "{csv}");
    assert!(rows[0].starts_with("cpu f64,2e-10"), "the finest f64 run first: {}", rows[0]);
    for r in &rows {
        let f: Vec<&str> = r.split(',').collect();
        let dev: f64 = f[9].parse().unwrap();
        assert!(dev.is_finite() && dev >= 0.0, "{r}");
    }
    let svg = std::fs::read_to_string(prefix.with_extension("svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.matches("<circle").count() >= 3 * 10, "three panels of 10 points");
    let table = String::from_utf8_lossy(&out.stdout);
    assert_eq!(table.lines().filter(|l| l.starts_with("| gpu ") || l.starts_with("| cpu ")).count(), 10, "{table}");
}

/// `reproduce` re-runs a `collide` result from its provenance: identical on the same
/// backend; a tampered aggregate hash is reported and fails; on the GPU backend (lavapipe
/// here) it is a comparison that names the first field that differs.
#[test]
fn reproduce_says_identical_reports_a_hash_mismatch_and_compares_across_backends() {
    let d = tmp("reproduce");
    std::fs::create_dir_all(&d).unwrap();
    let result = d.join("result.json");
    let spec = "cpe:d=6,phi=0.4,seed=1";
    let out = bin()
        .args(["collide", "--projectile", spec, "--target", "cpe:d=6,phi=0.4,seed=2", "--velocity-m-s", "2"])
        .args(["--orientation", "random", "--out"])
        .arg(&result)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Every field reproduce compares is in collide's report (a missing one would compare
    // null with null and pass unseen).
    let recorded: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    for (k, _) in wire::result_fields::reproduced() {
        assert!(!recorded[k].is_null() || k == "restitution", "collide's report lacks {k}: {recorded}");
    }
    let same = run_ok(&["reproduce", result.to_str().unwrap()]);
    assert_eq!(same["identical"], true, "{same}");
    assert_eq!(same["verdict"], "identical");
    // The recorded target file hash, altered: the rebuilt aggregate no longer matches.
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let h = v["provenance"]["target_sha256"].as_str().unwrap().to_string();
    v["provenance"]["target_sha256"] = format!("{}{}", if h.starts_with('0') { "1" } else { "0" }, &h[1..]).into();
    let tampered = d.join("tampered.json");
    std::fs::write(&tampered, v.to_string()).unwrap();
    let err = run_err(&["reproduce", tampered.to_str().unwrap()]);
    assert!(err.contains("target aggregate: SHA-256") && err.contains("the result recorded"), "{err}");
    // A recorded step of 1e-25 s would run for ever: refused by the sweeps' step bound.
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    v["provenance"]["dt_s"] = 1e-25.into();
    let endless = d.join("endless.json");
    std::fs::write(&endless, v.to_string()).unwrap();
    let err = run_err(&["reproduce", endless.to_str().unwrap()]);
    assert!(err.contains("more than the bound of 100000000") && err.contains("--max-steps raises"), "{err}");
    // A result as earlier builds recorded it (no commit, cadence, tolerance, dt_fixed,
    // the first workers' `adapter: null`, no fields since added to the result): the typed
    // provenance reads it at the values those builds ran with, and it reproduces.
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    for k in ["commit", "tree_modified", "record_every_steps", "energy_tolerance", "dt_fixed"] {
        v["provenance"].as_object_mut().unwrap().remove(k).unwrap_or_else(|| panic!("no provenance.{k}"));
    }
    v["provenance"]["adapter"] = serde_json::Value::Null;
    for (k, where_recorded) in wire::result_fields::reproduced() {
        if where_recorded {
            v.as_object_mut().unwrap().remove(k);
        }
    }
    let older = d.join("older.json");
    std::fs::write(&older, v.to_string()).unwrap();
    let same = run_ok(&["reproduce", older.to_str().unwrap()]);
    assert_eq!(same["verdict"], "identical", "{same}");
    assert_eq!(same["unknown_provenance_fields"], serde_json::json!([]), "{same}");
    // A newer build's provenance field: kept, named, and the re-run still compares.
    v["provenance"]["contact_cutoff_r"] = 1.05.into();
    std::fs::write(&older, v.to_string()).unwrap();
    let newer = run_ok(&["reproduce", older.to_str().unwrap()]);
    assert_eq!(newer["unknown_provenance_fields"], serde_json::json!(["contact_cutoff_r"]), "{newer}");
    assert_eq!(newer["verdict"], "identical", "{newer}");
    // A provenance that lacks what a re-run needs is refused by the field's path.
    v["provenance"]["collision"].as_object_mut().unwrap().remove("seed");
    std::fs::write(&older, v.to_string()).unwrap();
    let err = run_err(&["reproduce", older.to_str().unwrap()]);
    assert!(err.contains("provenance.collision") && err.contains("seed"), "{err}");
    // Another aggregate file for the projectile: its hash is checked too.
    let other = d.join("other.agg");
    run_ok(&[
        "generate",
        "cpe",
        "--diameter-um",
        "6",
        "--filling-factor",
        "0.4",
        "--seed",
        "9",
        "--out",
        other.to_str().unwrap(),
    ]);
    let err = run_err(&["reproduce", result.to_str().unwrap(), "--projectile-file", other.to_str().unwrap()]);
    assert!(err.contains("projectile aggregate: SHA-256"), "{err}");
    // Across backends: a comparison (exit 0), the differences listed.
    let out = bin().args(["reproduce", result.to_str().unwrap(), "--backend", "gpu"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let cmp: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((cmp["comparison"].as_bool(), cmp["now"]["backend"].as_str()), (Some(true), Some("gpu")), "{cmp}");
    assert!(stderr.contains("comparison (gpu f64 against the recorded cpu f64)"), "{stderr}");
}

/// A collision's final state and an aggregate export as extended XYZ (OVITO, ASE) and
/// legacy VTK (ParaView), read back here by the formats' rules.
#[test]
fn states_and_aggregates_export_for_viewers() {
    let d = tmp("frames");
    std::fs::create_dir_all(&d).unwrap();
    let (state, agg) = (d.join("state.json"), d.join("a.agg"));
    run_ok(&["generate", "cpe", "--diameter-um", "6", "--filling-factor", "0.4", "--out", agg.to_str().unwrap()]);
    let out = bin()
        .args(["collide", "--projectile", agg.to_str().unwrap(), "--target", "cpe:d=6,phi=0.4,seed=2"])
        .args(["--velocity-m-s", "5", "--final-state", state.to_str().unwrap()])
        .args(["--frames", d.join("frames.gz").to_str().unwrap(), "--keep-frames", "7"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let n = result["monomers"].as_u64().unwrap() as usize;
    // The collision's frames: a trajectory in extended XYZ, one VTK file per frame.
    let frames = d.join("frames.gz");
    let out = bin().args(["export", frames.to_str().unwrap(), "--format", "extxyz"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let traj = String::from_utf8(out.stdout).unwrap();
    let headers: Vec<&str> = traj.lines().filter(|l| l.starts_with("Properties=")).collect();
    assert!((5..=7).contains(&headers.len()), "start, touch, turning, end and some between: {}", headers.len());
    assert!(headers.first().unwrap().contains("frame=start") && headers.last().unwrap().contains("frame=end"));
    assert_eq!(traj.lines().count(), headers.len() * (n + 2));
    // ASE reads the trajectory as OVITO and ASE users would: every frame, every column.
    let traj_file = d.join("frames.extxyz");
    std::fs::write(&traj_file, &traj).unwrap();
    let ase = Command::new("/usr/bin/python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/read-frames-ase.py"))
        .arg(&traj_file)
        .output()
        .expect("/usr/bin/python3: run scripts/install-test-deps.sh (python3-ase)");
    assert!(ase.status.success(), "ASE: {}", String::from_utf8_lossy(&ase.stderr));
    let read: serde_json::Value = serde_json::from_slice(&ase.stdout).unwrap();
    let read = read.as_array().unwrap();
    assert_eq!(read.len(), headers.len(), "ASE sees every frame");
    for f in read {
        assert_eq!(f["atoms"].as_u64(), Some(n as u64));
        for col in ["positions", "velo", "radius", "fragment", "contacts", "origin"] {
            assert!(f["arrays"].as_array().unwrap().iter().any(|a| a == col), "{col} in {}", f["arrays"]);
        }
    }
    assert_eq!(read[0]["info"]["frame"], "start");
    // Issue 31: in ASE's own units: the monomer's mass (4/3 π r³ ρ of a 0.6 µm silicate
    // sphere), its velocities through get_velocities() (zero before, when they were
    // `velo` only) equal to OVITO's column, positions in Å (a 6 µm pair and its
    // fragments within ±100 µm after 7 µs at 5 m/s; µm taken for Å would be 10⁴× off).
    let mass = 4.0 / 3.0 * std::f64::consts::PI * 0.6e-6f64.powi(3) * 2650.0;
    for f in read {
        // (ASE's amu is CODATA 2014's, ours 2018's: they differ by 1.6e-8.)
        assert!((f["mass_kg"].as_f64().unwrap() / mass - 1.0).abs() < 1e-7, "{f}");
        let (ase_v, velo) = (f["speed_max_m_s"].as_f64().unwrap(), f["velo_speed_max_m_s"].as_f64().unwrap());
        assert!((ase_v / velo - 1.0).abs() < 1e-6, "ASE {ase_v} m/s, velo {velo} m/s");
        let b = f["box_um"].as_array().unwrap();
        assert!(b[0].as_f64().unwrap() > -100.0 && b[1].as_f64().unwrap() < 100.0, "µm: {f}");
        assert!(b[1].as_f64().unwrap() - b[0].as_f64().unwrap() > 3.0, "µm: {f}");
    }
    // The start frame moves at the set-up's speeds: 5 m/s between the bodies.
    let v0 = read[0]["speed_max_m_s"].as_f64().unwrap();
    assert!(v0 > 1.0 && v0 < 5.0, "the start frame's fastest monomer: {v0} m/s");
    let end = read.last().unwrap();
    assert_eq!(end["info"]["frame"], "end");
    assert_eq!(end["fragments"].as_array().unwrap().len() as u64, result["fragments"].as_u64().unwrap());
    let np_read = end["origin"].as_array().unwrap().iter().filter(|o| o.as_u64() == Some(0)).count();
    assert!(np_read > 0 && np_read < n, "both bodies marked: {np_read} of {n} from the projectile");
    let vtk = d.join("frames.vtk");
    let st =
        bin().args(["export", frames.to_str().unwrap(), "--format", "vtk", "--out", vtk.to_str().unwrap()]).status();
    assert!(st.unwrap().success());
    let written: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|f| f.starts_with("frames-") && f.ends_with(".vtk"))
        .collect();
    assert_eq!(written.len(), headers.len(), "{written:?}");
    assert!(written.contains(&"frames-0-start.vtk".to_string()), "{written:?}");
    assert!(run_err(&["export", frames.to_str().unwrap(), "--format", "vtk"]).contains("give --out"));
    let np = run_ok(&["inspect", agg.to_str().unwrap()])["monomers"].as_u64().unwrap().to_string();
    let export = |file: &PathBuf, fmt: &str, extra: &[&str]| -> String {
        let out = bin().args(["export", file.to_str().unwrap(), "--format", fmt]).args(extra).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    };
    // Extended XYZ: the count, a Properties header whose columns every line has.
    let x = export(&state, "extxyz", &["--projectile-monomers", &np]);
    let lines: Vec<&str> = x.lines().collect();
    assert_eq!(lines[0].parse::<usize>().unwrap(), n);
    assert_eq!(lines.len(), n + 2);
    let props = lines[1].split_whitespace().find_map(|t| t.strip_prefix("Properties=")).expect("a Properties= header");
    let fields: Vec<&str> = props.split(':').collect();
    assert_eq!(fields.len() % 3, 0, "{props}");
    let names: Vec<&str> = fields.chunks(3).map(|c| c[0]).collect();
    assert_eq!(names, ["species", "pos", "velo", "masses", "momenta", "radius", "fragment", "contacts", "origin"]);
    let columns: usize = fields.chunks(3).map(|c| c[2].parse::<usize>().unwrap()).sum();
    assert!(lines[2..].iter().all(|l| l.split_whitespace().count() == columns));
    let origin: Vec<&str> = lines[2..].iter().map(|l| l.split_whitespace().last().unwrap()).collect();
    let projectile = np.parse::<usize>().unwrap();
    assert!(origin[..projectile].iter().all(|o| *o == "0") && origin[projectile..].iter().all(|o| *o == "1"));
    let fragments: std::collections::BTreeSet<&str> =
        lines[2..].iter().map(|l| l.split_whitespace().nth(columns - 3).unwrap()).collect();
    assert_eq!(fragments.len() as u64, result["fragments"].as_u64().unwrap(), "fragment ids = the result's fragments");
    // VTK: the section counts agree with the data that follows.
    let v = export(&state, "vtk", &[]);
    assert!(v.starts_with("# vtk DataFile Version 3.0\n"));
    assert!(v.contains(&format!("POINTS {n} double\n")) && v.contains(&format!("VERTICES {n} {}\n", 2 * n)));
    let lines_header = v.lines().find(|l| l.starts_with("LINES ")).unwrap();
    let m: usize = lines_header.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert_eq!(v.lines().filter(|l| l.starts_with("2 ") && l.split_whitespace().count() == 3).count(), m);
    assert!(v.contains(&format!("POINT_DATA {n}\nSCALARS radius_um double 1\nLOOKUP_TABLE default\n0.6\n")));
    assert!(v.contains("\nSCALARS fragment int 1\n") && v.lines().nth(1).unwrap().contains("units: points"));
    // An aggregate file: extended XYZ too; a state refuses the aggregate-only formats.
    let a = export(&agg, "extxyz", &[]);
    assert_eq!(a.lines().next().unwrap(), np);
    assert!(run_err(&["export", state.to_str().unwrap(), "--format", "json"]).contains("extxyz or vtk"));
}

/// `BOUNCEMAP_SIMD` forces the CPU contact pass's instruction set: a collision's first
/// steps give the same final state, byte for byte, on every path this machine has (the
/// test prints which ran), on one thread and two; a name that is not a path, or a path
/// the machine lacks, is refused by name.
#[test]
fn every_simd_path_the_machine_has_gives_the_same_collision() {
    let scene = tmp("simd-scene.json");
    run_ok(&[
        "collide",
        "--projectile",
        "cpe:d=8,phi=0.4,seed=1",
        "--target",
        "cpe:d=8,phi=0.4,seed=2",
        "--velocity-m-s",
        "3",
        "--write-scene",
        scene.to_str().unwrap(),
    ]);
    let mut s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
    s["duration_s"] = serde_json::json!(3e-7);
    std::fs::write(&scene, s.to_string()).unwrap();
    let run = |path: &str, threads: &str| {
        let state = tmp(&format!("simd-{path}-{threads}.json"));
        let out = bin()
            .env("BOUNCEMAP_SIMD", path)
            .args(["simulate", scene.to_str().unwrap(), "--threads", threads, "--final-state"])
            .arg(&state)
            .output()
            .unwrap();
        assert!(out.status.success(), "{path}: {}", String::from_utf8_lossy(&out.stderr));
        std::fs::read(&state).unwrap()
    };
    let reference = run("scalar", "1");
    for p in kernel::simd::SimdPath::ALL {
        if !p.supported() {
            eprintln!("{}: not run (this CPU lacks it)", p.name());
            let out = bin().env("BOUNCEMAP_SIMD", p.name()).args(["gpus"]).output().unwrap();
            assert!(String::from_utf8_lossy(&out.stderr).contains("not supported by this CPU"));
            continue;
        }
        for threads in ["1", "2"] {
            assert!(run(p.name(), threads) == reference, "{} on {threads} thread(s) differs from scalar", p.name());
        }
        eprintln!("{}: ran, the scalar path's final state on 1 and 2 threads", p.name());
    }
    let out = bin().env("BOUNCEMAP_SIMD", "sse9").args(["simulate", scene.to_str().unwrap()]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("BOUNCEMAP_SIMD") && err.contains("auto, avx512, avx2, generic, scalar"), "{err}");
}

/// Issue 31: the first mistakes of a new user get answers that say what to do.
#[test]
fn first_mistakes_are_answered_with_what_to_do() {
    let tiny = root().join("examples/sweeps/tiny.json");
    let err = run_err(&["submit", tiny.to_str().unwrap(), "--server", "http://127.0.0.1:9", "--detach"]);
    assert!(
        err.contains("cannot be reached") && err.contains("bouncemap serve") && err.contains("--server"),
        "an unreachable server: {err}"
    );
    let err = run_err(&["status", "--server", "http://127.0.0.1:9"]);
    assert!(err.contains("cannot be reached") && err.contains("bouncemap serve"), "{err}");
    let yaml = tmp("sweep.yaml");
    std::fs::write(&yaml, "name: t\naggregate:\n  kind: cpe\n").unwrap();
    let err = run_err(&["submit", yaml.to_str().unwrap()]);
    assert!(err.contains("sweep.yaml") && err.contains("expected a JSON document"), "a YAML file: {err}");
    let err = run_err(&["submit", "no-such-sweep.json"]);
    assert!(err.contains("no-such-sweep.json"), "a missing file names its path: {err}");
}

/// Issue 31: `submit --estimate` says what a sweep costs without a coordinator (none
/// listens on port 9): its collisions and aggregate jobs, its steps bound and the
/// core-hours at a rate measured on this CPU; the paper's map says thousands of steps
/// a cell at the least and names the stop rule's measured share as another sweep's.
#[test]
fn submit_estimate_prices_a_sweep_without_a_coordinator() {
    let est = |name: &str| {
        let path = root().join("examples/sweeps").join(name);
        let out = bin()
            .args(["submit", "--estimate", path.to_str().unwrap(), "--server", "http://127.0.0.1:9"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let tiny = est("tiny.json");
    // 2 φ × 2 v, one orientation; 2 samples a φ.
    assert!(tiny.contains("tiny.json: 4 collisions, 4 aggregate jobs"), "{tiny}");
    // max_time_s 2e-6 s at the default step 3e-10 s: 6,667 steps a cell at the most.
    assert!(tiny.contains("at most 2.667e4 in all"), "{tiny}");
    assert!(tiny.contains("measured on another sweep"), "{tiny}");
    let rate: f64 = tiny
        .split("this CPU: ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("a measured rate: {tiny}"));
    assert!(rate > 1e4 && rate < 1e9, "monomer-steps/s a core: {rate}");
    let paper = est("paper-cpe30.json");
    assert!(paper.contains(": 1008 collisions"), "{paper}");
    let hours: f64 = paper
        .split("at most ")
        .nth(2)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("core-hours: {paper}"));
    assert!(hours > 10.0, "the paper's map is days of CPU here, not minutes: {hours} core-hours\n{paper}");
    // Issue 40: the paper's map, adaptive (examples/sweeps/paper-cpe30-adaptive.json),
    // priced with its rounds at `bench refine`'s measured share: at most 40 % of the
    // full grid's core-hours, both figures from the same measured rate.
    let adaptive = est("paper-cpe30-adaptive.json");
    let num = |after: &str| -> f64 {
        adaptive
            .split(after)
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{after:?} in {adaptive}"))
    };
    let (expected, full) = (num("collisions in all, nearer "), num("against the full grid's "));
    assert!(expected <= 0.4 * full, "{expected} of {full} core-hours:\n{adaptive}");
    assert!(adaptive.contains("expect about 388 collisions in all"), "38.5 % of 1008: {adaptive}");
    // Issue 40: a map that large names the cluster recipe; the tiny one does not.
    assert!(paper.contains("a cluster: `bouncemap slurm") && paper.contains("On a Slurm cluster"), "{paper}");
    assert!(!tiny.contains("bouncemap slurm"), "{tiny}");
}
