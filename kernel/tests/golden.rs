//! The golden cases of `kernel/tests/golden/` (data; its README says where they come
//! from): scenes with checkpoints from an independent f64 implementation of the
//! reference step (docs/physics.md, "The step"). Every checkpoint must match to 1e-6
//! relative (a 1e-14 perturbation moves them < 1e-9).

mod common;

use kernel::scene::{Effect, Particles, Scene};
use kernel::Backend;
use serde_json::Value;
use std::path::PathBuf;

fn golden_dir() -> PathBuf {
    // A test binary carried to another machine finds them where it is told.
    if let Some(p) = std::env::var_os("BOUNCEMAP_GOLDEN") {
        return PathBuf::from(p);
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn vecs(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let a = p.as_array().unwrap();
            [a[0].as_f64().unwrap(), a[1].as_f64().unwrap(), a[2].as_f64().unwrap()]
        })
        .collect()
}

fn scene_of(g: &Value) -> Scene {
    let s = &g["scene"];
    let mut effects: Vec<Effect> =
        s["effects"].as_array().unwrap().iter().map(|e| serde_json::from_value(e.clone()).unwrap()).collect();
    if s["inelastic"].as_bool().unwrap() {
        effects.push(Effect::Inelastic);
    }
    if s["normal_damping"].as_str().unwrap() != "none" {
        assert_eq!(s["normal_damping"].as_str().unwrap(), "viscoelastic");
        effects.push(Effect::NormalDamping);
    }
    let mut scene: Scene = serde_json::from_value(serde_json::json!({
        "particles": {"positions_m": []}, "duration_s": 0.0,
    }))
    .unwrap();
    scene.particles = Particles {
        positions_m: vecs(&s["positions_m"]),
        velocities_m_s: vecs(&s["velocities_m_s"]),
        angular_velocities_rad_s: vecs(&s["angular_velocities_rad_s"]),
        ..Default::default()
    };
    scene.effects = effects;
    scene.dt_s = s["dt_s"].as_f64().unwrap();
    scene
}

/// Relative error of a scalar, with a floor `scale` for quantities that pass through 0.
fn rel(a: f64, b: f64, scale: f64) -> f64 {
    (a - b).abs() / b.abs().max(scale)
}

/// Largest error over a set of vectors, relative to `scale`: the scene's speed scale
/// max(|v|, |ω| r) for velocities, max(|ω|, |v|/r) for angular velocities. A pair that
/// only spins has translational velocities of ~1e-14 m/s, round-off in both codes.
fn rel_vecs(a: &[[f64; 3]], b: &[[f64; 3]], scale: f64) -> f64 {
    let mut worst: f64 = 0.0;
    for (u, v) in a.iter().zip(b) {
        for k in 0..3 {
            worst = worst.max((u[k] - v[k]).abs() / scale.max(f64::MIN_POSITIVE));
        }
    }
    worst
}

fn max_norm(v: &[[f64; 3]]) -> f64 {
    v.iter().map(|a| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()).fold(0.0, f64::max)
}

fn check_case(name: &str) {
    check_case_on(&Backend::Cpu, name);
}

/// On the GPU in f64 (issue 7: the golden cases to 1e-6 relative, as on the CPU).
fn check_case_gpu(name: &str) {
    common::lavapipe_inline();
    let gpu = kernel::gpu::Gpu::open(std::env::var("BOUNCEMAP_ADAPTER").ok().as_deref())
        .expect("a Vulkan adapter (CI installs Mesa's lavapipe: mesa-vulkan-drivers)");
    check_case_on(&Backend::Gpu { gpu, precision: kernel::gpu::Precision::F64 }, name);
}

fn check_case_on(backend: &Backend, name: &str) {
    let text = std::fs::read_to_string(golden_dir().join(format!("{name}.json")))
        .unwrap_or_else(|e| panic!("golden case {name}: {e} (kernel/tests/golden/, or $BOUNCEMAP_GOLDEN)"));
    let g: Value = serde_json::from_str(&text).unwrap();
    let scene = scene_of(&g);
    let mut sim = backend.create(&scene).unwrap();
    let tol = 1e-6;
    let mut report = Vec::new();
    for cp in g["checkpoints"].as_array().unwrap() {
        let step = cp["step"].as_u64().unwrap();
        sim.advance(step - sim.step_count()).unwrap();
        let row = sim.ledger_row().unwrap();
        // Energies are compared relative to the largest energy scale of the checkpoint.
        let e_scale = ["e_kin", "e_rot", "u_normal"].iter().map(|k| cp[*k].as_f64().unwrap().abs()).fold(0.0, f64::max);
        let u_total = row.u_normal + row.u_roll + row.u_slide + row.u_twist;
        let d = &cp["diss"];
        let pairs = [
            ("e_kin", row.e_kin, cp["e_kin"].as_f64().unwrap()),
            ("e_rot", row.e_rot, cp["e_rot"].as_f64().unwrap()),
            ("u_total", u_total, cp["u_total"].as_f64().unwrap()),
            ("u_normal", row.u_normal, cp["u_normal"].as_f64().unwrap()),
            ("diss.contact", row.diss_contact, d["contact"].as_f64().unwrap()),
            ("diss.rolling", row.diss_rolling, d["rolling"].as_f64().unwrap()),
            ("diss.sliding", row.diss_sliding, d["sliding"].as_f64().unwrap()),
            ("diss.twisting", row.diss_twisting, d["twisting"].as_f64().unwrap()),
            ("diss.damping", row.diss_damping, d["damping"].as_f64().unwrap()),
        ];
        for (what, ours, theirs) in pairs {
            let e = rel(ours, theirs, e_scale * 1e-3);
            if e > tol {
                report.push(format!("{name} step {step}: {what} ours {ours:e} golden {theirs:e} (rel {e:.2e})"));
            }
        }
        if row.contacts as u64 != cp["contacts"].as_u64().unwrap() {
            report.push(format!("{name} step {step}: contacts {} vs {}", row.contacts, cp["contacts"]));
        }
        let snap = sim.snapshot().unwrap();
        let ours_x: Vec<[f64; 3]> = snap.pos.iter().map(|v| v.to_array()).collect();
        let ours_v: Vec<[f64; 3]> = snap.vel.iter().map(|v| v.to_array()).collect();
        let ours_w: Vec<[f64; 3]> = snap.omega.iter().map(|v| v.to_array()).collect();
        // Positions: relative to the monomer radius (coordinates near 0 carry no scale).
        let r = 0.6e-6;
        let gx = vecs(&cp["positions"]);
        let ex =
            ours_x.iter().zip(&gx).flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs() / r)).fold(0.0, f64::max);
        let (gv, gw) = (vecs(&cp["velocities"]), vecs(&cp["angular_velocities"]));
        let speed = max_norm(&gv).max(max_norm(&gw) * r);
        for (what, e) in [
            ("positions", ex),
            ("velocities", rel_vecs(&ours_v, &gv, speed)),
            ("angular_velocities", rel_vecs(&ours_w, &gw, speed / r)),
        ] {
            if e > tol {
                report.push(format!("{name} step {step}: {what} rel {e:.2e}"));
            }
        }
    }
    assert!(report.is_empty(), "golden mismatches ({:?}):\n{}", sim.info(), report.join("\n"));
}

#[test]
fn golden_tetra_elastic() {
    check_case("tetra_elastic");
}
#[test]
fn golden_tetra_inelastic() {
    check_case("tetra_inelastic");
}
#[test]
fn golden_glancing_pair() {
    check_case("glancing_pair");
}
#[test]
fn golden_pair_roll() {
    check_case("pair_roll");
}
#[test]
fn golden_pair_slide() {
    check_case("pair_slide");
}
#[test]
fn golden_pair_twist() {
    check_case("pair_twist");
}
#[test]
fn golden_gpu_f64_tetra_elastic() {
    check_case_gpu("tetra_elastic");
}
#[test]
fn golden_gpu_f64_tetra_inelastic() {
    check_case_gpu("tetra_inelastic");
}
#[test]
fn golden_gpu_f64_glancing_pair() {
    check_case_gpu("glancing_pair");
}
#[test]
fn golden_gpu_f64_pair_roll() {
    check_case_gpu("pair_roll");
}
#[test]
fn golden_gpu_f64_pair_slide() {
    check_case_gpu("pair_slide");
}
#[test]
fn golden_gpu_f64_pair_twist() {
    check_case_gpu("pair_twist");
}
