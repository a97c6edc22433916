//! Collisions of two aggregates (docs/physics.md §10): conservation, symmetry, the three
//! outcomes at CI size, and each stop rule firing in a case built for it.

use kernel::aggregate::{bam, cpe, Aggregate};
use kernel::builders::equilibrium_distance;
use kernel::collision::{self, CollisionSpec, CollisionStop, Orientation, Outcome, StopRule, Thresholds};
use kernel::Material;

mod common;

fn consts() -> (f64, f64) {
    let m = Material::silicate();
    (m.radius_m, equilibrium_distance(&m))
}

/// Porous BAM, 8 µm (about 75 monomers each, φ ≈ 0.3).
fn porous(seed: u64) -> Aggregate {
    let (r, d) = consts();
    bam::generate(r, d, bam::BamParams { p1: 1.0, p2: 0.3, migration: bam::Migration::Random, diameter_m: 8e-6, seed })
        .0
}

/// Compact CPE, 10 µm, φ 0.45 (n_c ≈ 8.6).
fn compact(seed: u64) -> Aggregate {
    let (r, d) = consts();
    cpe::generate(r, d, 10e-6, Some(0.45), seed)
}

fn spec(v: f64) -> CollisionSpec {
    CollisionSpec::head_on(v)
}

fn collide(
    a: &Aggregate,
    b: &Aggregate,
    s: &CollisionSpec,
    max_time_s: f64,
) -> (collision::CollisionRun, Box<dyn kernel::Engine>) {
    let prep = collision::prepare(a, b, s).unwrap();
    collision::run(
        &kernel::Backend::Cpu,
        &prep,
        &collision::RunSettings::new(&StopRule::with_max_time(max_time_s), &Thresholds::default(), 100),
    )
    .unwrap()
}

/// A very slow head-on collision of porous aggregates sticks (γ = 1), the
/// dissipation settles and the stop rule says so long before the maximum time; total
/// momentum stays zero (centre-of-mass frame) and the ledger closes.
#[test]
fn slow_porous_collision_sticks_and_settles() {
    let (a, b) = (porous(1), porous(2));
    let max_time = 1e-3;
    let (run, mut sim) = collide(&a, &b, &spec(0.05), max_time);
    assert_eq!(run.analysis.outcome, Outcome::Sticking);
    assert_eq!(run.analysis.gamma, 1.0);
    assert_eq!(run.stop_reason, CollisionStop::Settled);
    assert!(run.simulated_time_s < 0.1 * max_time, "settled only at {:e} s", run.simulated_time_s);
    let m = sim.derived().mass;
    let p = sim.snapshot().unwrap().vel.iter().fold([0.0; 3], |p, v| [p[0] + m * v.x, p[1] + m * v.y, p[2] + m * v.z]);
    let scale = sim.derived().mass * sim.len() as f64 * 0.05;
    assert!(p.iter().all(|x| x.abs() < 1e-10 * scale), "momentum {p:?}");
    assert!(kernel::ledger::energy_error_rel(&run.ledger) < 0.05);
    assert!(run.analysis.coordination_number > run.coordination_number_before, "contacts formed between them");
    assert_eq!(run.analysis.mass_transfer, Some(1.0), "stuck: the whole projectile is in the target's piece");
}

/// Tens of m/s fragment the same aggregates into many pieces (γ < 0.6), and the
/// fragments fly apart for good (the `separated` rule).
#[test]
fn fast_collision_fragments() {
    let (a, b) = (porous(1), porous(2));
    let (run, _) = collide(&a, &b, &spec(30.0), 1e-5);
    assert_eq!(run.analysis.outcome, Outcome::Fragmentation);
    assert!(
        run.analysis.gamma < 0.6 && run.analysis.fragment_count > 20,
        "γ {} with {} fragments",
        run.analysis.gamma,
        run.analysis.fragment_count
    );
    assert_eq!(run.stop_reason, CollisionStop::Separated);
    // Issue 30: every fragment in the size runs, largest first, the largest γ N.
    let sizes = &run.analysis.fragment_sizes;
    let n = a.positions.len() + b.positions.len();
    assert_eq!(sizes.iter().map(|(m, k)| m * k).sum::<usize>(), n);
    assert_eq!(sizes.iter().map(|(_, k)| k).sum::<usize>(), run.analysis.fragment_count);
    assert!(sizes.windows(2).all(|w| w[0].0 > w[1].0), "{sizes:?}");
    assert_eq!(sizes[0].0 as f64 / n as f64, run.analysis.gamma);
    let transfer = run.analysis.mass_transfer.unwrap();
    assert!((0.0..=1.0).contains(&transfer) && transfer < 1.0, "a shattered projectile: {transfer}");
}

/// The CI-size bouncing case: compact CPE (10 µm, φ 0.45, n_c 8.6) at 0.1 m/s bounce
/// (γ ≈ γ₂ ≈ 0.5, restitution ≈ 0.9). At 10 µm and 0.1 m/s bouncing begins between
/// φ 0.35 (sticks, n_c 7.0) and 0.40 (bounces, n_c 7.7); see docs/collisions.md.
#[test]
fn compact_aggregates_bounce_at_low_speed() {
    let (a, b) = (compact(1), compact(2));
    let (run, _) = collide(&a, &b, &spec(0.1), 1e-4);
    assert_eq!(run.analysis.outcome, Outcome::Bouncing, "γ {} γ₂ {}", run.analysis.gamma, run.analysis.gamma2);
    assert_eq!(run.stop_reason, CollisionStop::Separated);
    let e = run.analysis.restitution.unwrap();
    assert!(e > 0.5 && e < 1.0, "restitution {e}");
    // Bounced off: little of the projectile stays with the target.
    let transfer = run.analysis.mass_transfer.unwrap();
    assert!(transfer < 0.1, "mass transfer {transfer}");
}

/// Swapping projectile and target gives the same outcome and γ, γ₂ (the set-up is
/// the mirror image, not the same bits, so γ is compared to a few monomers).
#[test]
fn swapping_projectile_and_target_changes_nothing() {
    for (a, b, v) in [(porous(1), porous(2), 0.3), (compact(1), compact(2), 0.1)] {
        let (ab, _) = collide(&a, &b, &spec(v), 1e-4);
        let (ba, _) = collide(&b, &a, &spec(v), 1e-4);
        assert_eq!(ab.analysis.outcome, ba.analysis.outcome);
        let n = (a.len() + b.len()) as f64;
        assert!(
            (ab.analysis.gamma - ba.analysis.gamma).abs() <= 3.0 / n,
            "γ {} vs {}",
            ab.analysis.gamma,
            ba.analysis.gamma
        );
        assert!((ab.analysis.gamma2 - ba.analysis.gamma2).abs() <= 3.0 / n);
    }
}

/// The maximum time fires when nothing else has (cut short mid-contact), and a pair
/// that cannot touch within it says so.
#[test]
fn max_time_and_no_contact_fire() {
    let (a, b) = (porous(1), porous(2));
    let (run, _) = collide(&a, &b, &spec(0.3), 2e-6);
    assert_eq!(run.stop_reason, CollisionStop::MaxTime);
    assert!(run.touched_at_s.is_some());
    // The gap of 0.1 r takes 6e-5 s to close at 1 mm/s: nothing touches in 1e-6 s.
    let (run, _) = collide(&a, &b, &spec(1e-3), 1e-6);
    assert_eq!(run.stop_reason, CollisionStop::NoContact);
}

/// Set-up: no monomers touch at the start, the gap is the one asked for, velocities are
/// those of the centre-of-mass frame, a random orientation is seeded.
#[test]
fn set_up_places_and_moves_as_specified() {
    let (a, b) = (porous(3), compact(4));
    let (r, _) = consts();
    for orientation in [Orientation::Aligned, Orientation::Random] {
        let s = CollisionSpec { orientation, impact_parameter: 0.5, ..spec(1.0) };
        let prep = collision::prepare(&a, &b, &s).unwrap();
        let pos = &prep.scene.particles.positions_m;
        let na = prep.projectile_monomers;
        let mut closest = f64::INFINITY;
        for i in 0..na {
            for j in na..pos.len() {
                let d = ((pos[i][0] - pos[j][0]).powi(2)
                    + (pos[i][1] - pos[j][1]).powi(2)
                    + (pos[i][2] - pos[j][2]).powi(2))
                .sqrt();
                closest = closest.min(d);
            }
        }
        assert!(closest >= 2.0 * r && closest < 2.0 * r + 0.2 * r, "closest pair {:.4} r", closest / r);
        let v = &prep.scene.particles.velocities_m_s;
        let (nb, n) = ((pos.len() - na) as f64, pos.len() as f64);
        assert!((v[0][0] - nb / n).abs() < 1e-12 && (v[pos.len() - 1][0] + na as f64 / n).abs() < 1e-12);
        let again = collision::prepare(&a, &b, &s).unwrap();
        assert_eq!(again.scene.particles.positions_m, *pos, "seeded");
    }
    assert!(collision::prepare(&a, &b, &CollisionSpec { impact_parameter: 1.0, ..spec(1.0) }).is_err());
    assert!(collision::prepare(&a, &b, &spec(-1.0)).is_err());
}

/// Aligned compact CPE at 0.5 m/s touch for only ~30 ns (less than a check interval of
/// the stop rule) and bounce off: the touch is seen at formation, not by sampling.
#[test]
fn a_contact_shorter_than_a_check_interval_is_seen() {
    let (a, b) = (compact(1), compact(2));
    let (run, _) = collide(&a, &b, &spec(0.5), 2e-5);
    assert!(run.touched_at_s.is_some(), "the touch was missed");
    assert_eq!(run.stop_reason, CollisionStop::Separated);
    assert_eq!(run.analysis.outcome, Outcome::Bouncing);
}

/// A collision checkpointed mid-run (through JSON, as a worker uploads it) and resumed
/// ends the same way as the uninterrupted run: same outcome, γ and γ₂ to round-off,
/// same stop reason within one check interval, and the ledger continues (the booked
/// dissipation carries over, so the conservation error stays that of the full run).
#[test]
fn a_checkpointed_collision_resumes_to_the_same_result() {
    let (a, b) = (compact(1), compact(2));
    let prep = collision::prepare(&a, &b, &spec(0.1)).unwrap();
    let rule = StopRule::with_max_time(prep.default_max_time_s());
    let th = Thresholds::default();
    let (whole, _) =
        collision::run(&kernel::Backend::Cpu, &prep, &collision::RunSettings::new(&rule, &th, 100)).unwrap();
    assert!(whole.steps > 2000, "the run is long enough to interrupt ({} steps)", whole.steps);
    let mut first = collision::CollisionRunner::start(
        &kernel::Backend::Cpu,
        &prep,
        &kernel::collision::RunSettings::new(&rule, &th, 100),
    )
    .unwrap();
    assert!(!first.advance(whole.steps / 2).unwrap());
    let text = serde_json::to_string(&first.checkpoint().unwrap()).unwrap();
    let booked = first.last_row().diss_contact + first.last_row().diss_damping;
    drop(first);
    let cp: collision::Checkpoint = serde_json::from_str(&text).unwrap();
    let mut second = collision::CollisionRunner::resume(
        &kernel::Backend::Cpu,
        &prep,
        &kernel::collision::RunSettings::new(&rule, &th, 100),
        cp,
    )
    .unwrap();
    assert_eq!(second.step(), whole.steps / 2);
    assert!(second.advance(u64::MAX).unwrap());
    let (resumed, _) = second.finish().unwrap();
    assert_eq!(resumed.analysis.outcome, whole.analysis.outcome);
    assert_eq!(resumed.stop_reason, whole.stop_reason);
    assert!((resumed.analysis.gamma - whole.analysis.gamma).abs() < 1e-12);
    assert!((resumed.analysis.gamma2 - whole.analysis.gamma2).abs() < 1e-12);
    assert!(resumed.steps.abs_diff(whole.steps) <= rule.check_every_steps, "{} vs {}", resumed.steps, whole.steps);
    let last = resumed.ledger.last().unwrap();
    assert!(last.diss_contact + last.diss_damping >= booked, "dissipation carried over");
    let (e_whole, e_res) =
        (kernel::ledger::energy_error_rel(&whole.ledger), kernel::ledger::energy_error_rel(&resumed.ledger));
    assert!((e_res - e_whole).abs() < 0.01, "ledger error {e_res} resumed vs {e_whole} whole");
    let r = |x: &collision::CollisionRun| x.analysis.restitution.unwrap_or(0.0);
    assert!((r(&resumed) - r(&whole)).abs() < 1e-3 * r(&whole).max(1e-9), "{} vs {}", r(&resumed), r(&whole));
    // A checkpoint of another collision is refused, naming what differs.
    let other = collision::prepare(&porous(1), &porous(2), &spec(0.1)).unwrap();
    let cp: collision::Checkpoint = serde_json::from_str(&text).unwrap();
    let err = collision::CollisionRunner::resume(
        &kernel::Backend::Cpu,
        &other,
        &kernel::collision::RunSettings::new(&rule, &th, 100),
        cp,
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("checkpoint.state"), "{err}");
}

/// The impact energy is the bodies' kinetic energy with the scene's own material (issue
/// 14: it used the built-in silicate's mass whatever the scene said): ½ m Σ|v|², and
/// twice that for a material twice as dense.
#[test]
fn impact_energy_uses_the_scene_material() {
    let (a, b) = (porous(3), compact(4));
    let mut prep = collision::prepare(&a, &b, &spec(1.0)).unwrap();
    let silicate = kernel::Material::silicate();
    let m = kernel::Derived::new(&silicate, Default::default()).mass;
    let e: f64 =
        prep.scene.particles.velocities_m_s.iter().map(|v| 0.5 * m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2])).sum();
    assert!((prep.impact_energy_j() - e).abs() < 1e-12 * e, "{} vs {e}", prep.impact_energy_j());
    let dense = kernel::Material { density_kg_m3: 2.0 * silicate.density_kg_m3, ..silicate };
    prep.scene.material = kernel::scene::MaterialSpec::Custom(dense);
    assert!((prep.impact_energy_j() - 2.0 * e).abs() < 1e-12 * e, "{} vs {}", prep.impact_energy_j(), 2.0 * e);
}

/// The restitution is defined where two bodies separate (issue 16): a stuck body with a
/// debris pair flying off has none; two bodies of half the mass each have |Δv| / v.
#[test]
fn restitution_only_where_two_bodies_separate() {
    use kernel::math::V3;
    let line = |n: usize, x0: f64, v: f64| -> (Vec<V3>, Vec<V3>) {
        ((0..n).map(|k| V3::new(x0 + k as f64 * 1.2e-6, 0.0, 0.0)).collect(), vec![V3::new(v, 0.0, 0.0); n])
    };
    let chain = |base: usize, n: usize| (base..base + n - 1).map(|k| (k, k + 1)).collect::<Vec<_>>();
    let t = Thresholds::default();
    // 18 stuck monomers, 2 flying off at 3 m/s: γ 0.9, γ₂ 0.1.
    let (mut pos, mut vel) = line(18, 0.0, 0.0);
    let (p2, v2) = line(2, 1e-4, 3.0);
    pos.extend(p2);
    vel.extend(v2);
    let mut contacts = chain(0, 18);
    contacts.extend(chain(18, 2));
    let a = collision::analyse(&pos, &vel, &contacts, 1.0, &t, None);
    assert_eq!((a.outcome, a.restitution), (Outcome::Sticking, None), "{a:?}");
    // Two bodies of 10, apart at 0.8 m/s after a 1 m/s impact.
    let (mut pos, mut vel) = line(10, 0.0, -0.4);
    let (p2, v2) = line(10, 1e-4, 0.4);
    pos.extend(p2);
    vel.extend(v2);
    let mut contacts = chain(0, 10);
    contacts.extend(chain(10, 10));
    let a = collision::analyse(&pos, &vel, &contacts, 1.0, &t, None);
    assert_eq!(a.outcome, Outcome::Bouncing);
    assert!((a.restitution.unwrap() - 0.8).abs() < 1e-12, "{a:?}");
}

/// Issue 30: the mass transfer is the projectile's share in the target's main piece, and
/// the fragment sizes are every piece, largest first, as (monomers, count) runs.
#[test]
fn mass_transfer_and_fragment_sizes() {
    use kernel::math::V3;
    let t = Thresholds::default();
    let at = |x: f64| V3::new(x, 0.0, 0.0);
    // Monomers 0, 1 fly off as a pair; 2..20 are one chain. The projectile is 0..4: half
    // of it (2, 3) ends in the chain, which holds all of the target (4..20).
    let mut pos: Vec<V3> = vec![at(1e-4), at(1e-4 + 1.2e-6)];
    pos.extend((0..18).map(|k| at(k as f64 * 1.2e-6)));
    let vel = vec![V3::ZERO; 20];
    let mut contacts = vec![(0, 1)];
    contacts.extend((2..19).map(|k| (k, k + 1)));
    let a = collision::analyse(&pos, &vel, &contacts, 1.0, &t, Some(4));
    assert_eq!(a.mass_transfer, Some(0.5), "{a:?}");
    assert_eq!(a.fragment_sizes, vec![(18, 1), (2, 1)]);
    // The same state as a clean rebound of the pair (the projectile is monomers 0, 1).
    assert_eq!(collision::analyse(&pos, &vel, &contacts, 1.0, &t, Some(2)).mass_transfer, Some(0.0));
    // All in one piece: everything transferred; no split known: no transfer stated.
    let whole: Vec<(usize, usize)> = (0..19).map(|k| (k, k + 1)).collect();
    let line: Vec<V3> = (0..20).map(|k| at(k as f64 * 1.2e-6)).collect();
    let stuck = collision::analyse(&line, &vel, &whole, 1.0, &t, Some(10));
    assert_eq!((stuck.mass_transfer, stuck.fragment_sizes.clone()), (Some(1.0), vec![(20, 1)]));
    assert_eq!(collision::analyse(&line, &vel, &whole, 1.0, &t, None).mass_transfer, None);
    // Single monomers are one run, after the larger pieces.
    let dust = collision::analyse(&line, &vel, &whole[..9], 1.0, &t, Some(10));
    assert_eq!(dust.fragment_sizes, vec![(10, 1), (1, 10)]);
}

/// Issue 38: a 6 µm projectile that bounces off a 12 µm target. The target alone holds
/// about 90 % of the mass, so the paper's γ rule says `sticking`; each body's fate says
/// `bouncing` (nothing transferred, nothing eroded), and the stop rule waits for the
/// projectile to leave (`separated`), not for the dissipation to settle.
#[test]
fn a_projectile_bouncing_off_a_larger_target_is_not_sticking() {
    let (r, d) = consts();
    let small = cpe::generate(r, d, 6e-6, Some(0.4), 1);
    let large = cpe::generate(r, d, 12e-6, Some(0.4), 1);
    let s = CollisionSpec { orientation: Orientation::Random, seed: 1, ..spec(0.4) };
    let (run, _) = collide(&small, &large, &s, 2e-5);
    let a = &run.analysis;
    assert!(a.gamma > 0.6 && a.outcome == Outcome::Sticking, "the γ rule: γ {} {:?}", a.gamma, a.outcome);
    let c = a.counts.expect("the split is known");
    assert_eq!(c.fate(), Some(wire::Fate::Bouncing), "{c:?}");
    assert_eq!(c.remnant_from_projectile, 0, "no projectile monomer stays on the target: {c:?}");
    assert_eq!(c.projectile_piece, small.positions.len() as u64, "it leaves whole");
    assert_eq!(run.stop_reason, CollisionStop::Separated);
    // The target's remnant is the target, barely changed by a gentle bounce.
    let rem = a.remnant.expect("the remnant's structure");
    assert!((rem.after.filling_factor - rem.start.filling_factor).abs() < 0.01, "{rem:?}");
}

/// Issue 38: a sticking collision compacts the merged body, more at a higher impact
/// energy (E/E_roll ≈ 1.2 at 0.3 m/s and ≈ 51 at 2 m/s for these two 122-monomer CPE
/// bodies, E_roll = 5.685e-15 J with the model's m_r = 8; docs/collisions.md): the
/// remnant's φ by either definition is above that of the same monomers at the start.
#[test]
fn compaction_of_a_sticking_pair_grows_with_the_impact_energy() {
    let (r, d) = consts();
    let (a, b) = (cpe::generate(r, d, 10e-6, Some(0.2), 1), cpe::generate(r, d, 10e-6, Some(0.2), 2));
    let gain = |v: f64| {
        let (run, _) = collide(&a, &b, &spec(v), 1e-4);
        assert_eq!(run.analysis.counts.and_then(|c| c.fate()), Some(wire::Fate::Sticking), "at {v} m/s");
        let rem = run.analysis.remnant.unwrap();
        assert!(rem.after.filling_factor > rem.start.filling_factor, "at {v} m/s: {rem:?}");
        rem.after.filling_factor_gyration - rem.start.filling_factor_gyration
    };
    let (slow, fast) = (gain(0.3), gain(2.0));
    assert!(slow > 0.0 && fast > 0.05 && fast > 2.0 * slow, "Δφ_g {slow} at 0.3 m/s, {fast} at 2 m/s");
}
