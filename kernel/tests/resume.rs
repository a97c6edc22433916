//! A collision checkpointed at any step and resumed, any number of times, ends exactly as
//! the uninterrupted run: the same final state, ledger and result, bit for bit (CPU), and
//! whatever the thread count.

use kernel::aggregate::bam;
use kernel::builders::equilibrium_distance;
use kernel::collision::{self, Checkpoint, CollisionRunner, CollisionSpec, Orientation, StopRule, Thresholds};
use kernel::Material;

mod common;

/// The outcome of a run, as bits: the result's scalars and its frames, every ledger row
/// and the final state (contacts, their layout and forces included), as JSON (which
/// round-trips f64).
fn fingerprint(run: &collision::CollisionRun, sim: &mut dyn kernel::Engine, prep: &collision::Prepared) -> [String; 3] {
    let a = &run.analysis;
    [
        format!(
            "{:?} {} {:?} {:?} {:?} {}",
            run.stop_reason,
            run.steps,
            a.gamma.to_bits(),
            a.gamma2.to_bits(),
            run.touched_at_s,
            serde_json::to_string(&run.frames).unwrap()
        ),
        serde_json::to_string(&run.ledger).unwrap(),
        serde_json::to_string(&sim.final_state(&prep.scene).unwrap()).unwrap(),
    ]
}

/// Fails naming the first of result, ledger, final state that differs, with the text
/// around the first differing byte of each.
fn assert_same(clean: &[String; 3], resumed: &[String; 3], context: &str) {
    for (what, (a, b)) in ["result", "ledger", "final state"].iter().zip(clean.iter().zip(resumed)) {
        if a != b {
            let k = a.bytes().zip(b.bytes()).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
            let from = k.saturating_sub(200);
            panic!(
                "{what} differs {context}:\n{}\n---\n{}",
                &a[from..(k + 200).min(a.len())],
                &b[from..(k + 200).min(b.len())]
            );
        }
    }
}

fn prepared() -> collision::Prepared {
    let m = Material::silicate();
    let (r, d) = (m.radius_m, equilibrium_distance(&m));
    // Porous BAM, 8 µm (about 75 monomers each): it sticks and settles over thousands of steps.
    let bam = |seed| {
        let p = bam::BamParams { p1: 1.0, p2: 0.3, migration: bam::Migration::Random, diameter_m: 8e-6, seed };
        bam::generate(r, d, p).0
    };
    let (a, b) = (bam(1), bam(2));
    let spec = CollisionSpec { orientation: Orientation::Random, seed: 3, ..CollisionSpec::head_on(1.0) };
    collision::prepare(&a, &b, &spec).unwrap()
}

/// Frames kept in these runs: every kind (start, touch, turning, end, evenly spaced).
const FRAMES: u32 = 7;

/// Run to the end, keeping `FRAMES` frames, checkpointing and resuming (through JSON,
/// as a worker does) at each of `stops`.
fn run_with_stops(prep: &collision::Prepared, rule: &StopRule, stops: &[u64]) -> [String; 3] {
    run_with_stops_on(&kernel::Backend::Cpu, prep, rule, stops)
}

fn run_with_stops_on(
    backend: &kernel::Backend,
    prep: &collision::Prepared,
    rule: &StopRule,
    stops: &[u64],
) -> [String; 3] {
    // The frames are the run's settings, as a worker's job gives them (`execute`).
    let settings = kernel::collision::RunSettings {
        keep_frames: FRAMES,
        ..kernel::collision::RunSettings::new(rule, &Thresholds::default(), 100)
    };
    let mut runner = CollisionRunner::start(backend, prep, &settings).unwrap();
    for &s in stops {
        runner.advance(s - runner.step()).unwrap();
        assert_eq!(runner.step(), s, "the run ended before step {s}");
        let text = serde_json::to_string(&runner.checkpoint().unwrap()).unwrap();
        let cp: Checkpoint = serde_json::from_str(&text).unwrap();
        runner = CollisionRunner::resume(backend, prep, &settings, cp).unwrap();
    }
    while !runner.advance(1000).unwrap() {}
    let (run, mut sim) = runner.finish().unwrap();
    fingerprint(&run, sim.as_mut(), prep)
}

#[test]
fn a_collision_resumed_at_any_step_ends_bit_for_bit_as_the_uninterrupted_run() {
    let prep = prepared();
    let rule = StopRule::with_max_time(6e-6);
    let t = Thresholds::default();
    let (run, mut sim) =
        collision::run(&kernel::Backend::Cpu, &prep, &collision::RunSettings::new(&rule, &t, 100)).unwrap();
    let without_frames = fingerprint(&run, sim.as_mut(), &prep);
    let clean = run_with_stops(&prep, &rule, &[]);
    // Keeping frames changes nothing else.
    assert_eq!(without_frames[1..], clean[1..], "frames changed the ledger or the final state");
    let frames = run.frames.as_ref().map(|f| f.frames.len());
    assert_eq!(frames, None, "collision::run keeps no frames");
    let touch = (run.touched_at_s.expect("the aggregates touch") / prep.scene.dt_s).round() as u64;
    assert!(run.steps > touch + 3000, "a run long enough to stop in: {} steps, touch at {touch}", run.steps);
    // The step contacts first form across the bodies, the one after, steps inside a
    // stop-rule check interval (200) and a ledger interval (100), and a seeded spread.
    let mut stops = vec![1, touch, touch + 1, touch + 137, touch + 1999];
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    for _ in 0..4 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        stops.push(2 + x % (run.steps - 2));
    }
    stops.sort_unstable();
    stops.dedup();
    let resumed = run_with_stops(&prep, &rule, &stops);
    assert_same(&clean, &resumed, &format!("after resuming at {stops:?}"));
    // Each stop on its own, too, and on another thread count.
    for &s in &stops[..3] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        let one = pool.install(|| run_with_stops(&prep, &rule, &[s]));
        assert_same(&clean, &one, &format!("after resuming once at step {s} on 3 threads"));
    }
}

/// A checkpoint names the contact store's layout; a layout that does not fit its
/// contacts is refused by name.
#[test]
fn a_bad_contact_layout_is_refused() {
    let prep = prepared();
    let rule = StopRule::with_max_time(6e-6);
    let t = Thresholds::default();
    let mut runner =
        CollisionRunner::start(&kernel::Backend::Cpu, &prep, &kernel::collision::RunSettings::new(&rule, &t, 100))
            .unwrap();
    runner.advance(500).unwrap();
    let cp = runner.checkpoint().unwrap();
    let layout = cp.state.contact_layout.clone().expect("a CPU state carries its layout");
    assert!(!layout.slots.is_empty());
    let mut bad = cp.state.clone();
    bad.contact_layout.as_mut().unwrap().slots[0] = [16, 0];
    let e = kernel::CpuSim::new(&bad).err().expect("slot 16 of 16").to_string();
    assert!(e.contains("contact_layout") && e.contains("slot 16"), "{e}");
    let mut bad = cp.state.clone();
    bad.contact_layout.as_mut().unwrap().free.push(0);
    let e = kernel::CpuSim::new(&bad).err().expect("a free entry that is taken").to_string();
    assert!(e.contains("contact_layout") && e.contains("free"), "{e}");
}

/// On the GPU backend (lavapipe in CI), each precision mode: a collision checkpointed at
/// any step (the first contact's, inside ledger and check intervals) and resumed ends
/// bit for bit as its uninterrupted run: the checkpoint carries the compensated totals,
/// the losses not yet folded into them, and each contact's owner slot.
#[test]
fn on_the_gpu_a_collision_resumed_at_any_step_ends_bit_for_bit() {
    common::lavapipe_inline();
    let gpu = kernel::gpu::Gpu::open(std::env::var("BOUNCEMAP_ADAPTER").ok().as_deref()).expect("a Vulkan adapter");
    let prep = prepared();
    let rule = StopRule::with_max_time(2.4e-6);
    let t = Thresholds::default();
    for p in kernel::gpu::Precision::ALL.into_iter().filter(|p| gpu.supports(*p)) {
        let backend = kernel::Backend::Gpu { gpu: gpu.clone(), precision: p };
        let (run, mut sim) = collision::run(&backend, &prep, &collision::RunSettings::new(&rule, &t, 100)).unwrap();
        let without_frames = fingerprint(&run, sim.as_mut(), &prep);
        let clean = run_with_stops_on(&backend, &prep, &rule, &[]);
        assert_eq!(without_frames[1..], clean[1..], "{p}: frames changed the ledger or the final state");
        let touch = (run.touched_at_s.expect("the aggregates touch") / prep.scene.dt_s) as u64;
        let stops = [1, touch, touch + 1, touch + 137, 3999, 6101];
        let resumed = run_with_stops_on(&backend, &prep, &rule, &stops);
        assert_same(&clean, &resumed, &format!("{p}: after resuming at {stops:?}"));
    }
}

/// Issue 43: the touch frame shows the touch: it is within `TOUCH_FRAME_STEPS` of the
/// first contact across the bodies, and the projectile is still moving into the target
/// there (it was taken at the first stop-rule check after touch, up to 200 steps on,
/// when a 1 m/s impact of these aggregates had already turned).
#[test]
fn the_touch_frame_is_taken_at_the_touch() {
    let prep = prepared();
    let rule = StopRule::with_max_time(6e-6);
    let settings = kernel::collision::RunSettings {
        keep_frames: 4,
        ..kernel::collision::RunSettings::new(&rule, &Thresholds::default(), 100)
    };
    let (run, _) = collision::run(&kernel::Backend::Cpu, &prep, &settings).unwrap();
    let touch = (run.touched_at_s.unwrap() / prep.scene.dt_s).round() as u64;
    let frames = run.frames.expect("frames kept");
    let f = frames.frames.iter().find(|f| f.label == "touch").expect("a touch frame");
    assert!(f.step >= touch && f.step <= touch + collision::TOUCH_FRAME_STEPS, "touch at {touch}, frame at {}", f.step);
    // The projectile (the first monomers, on the −x side, moving +x) still approaches.
    let p = frames.projectile_monomers.unwrap();
    let v = f.velocities_m_s.as_ref().unwrap();
    let vx = v[..p].iter().map(|v| v[0]).sum::<f64>() / p as f64;
    let vt = v[p..].iter().map(|v| v[0]).sum::<f64>() / (v.len() - p) as f64;
    assert!(vx - vt > 0.5, "approach speed at the touch frame: {} m/s (1 m/s at the start)", vx - vt);
}
