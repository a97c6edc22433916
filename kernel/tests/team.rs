//! The step's passes on a team of dedicated threads (`kernel::team`, issue 17) give the
//! bits of rayon's pool at any thread count. One test in its own binary: the switch is
//! process-wide.

mod common;

use common::{agitated_ball, full_model, state_bits};
use kernel::CpuSim;

/// An agitated ball (contacts form and break, so the serial parts between the passes
/// run too) for 300 steps: positions, velocities, spins and every ledger row's E_total
/// bit for bit on rayon at 1 and 2 threads and on a team of 2 and 3 threads; the team
/// is used where asked and given back when the simulation is dropped.
#[test]
fn a_team_gives_the_bits_of_rayon() {
    let scene = agitated_ball(4.0, 0.2, 9, &full_model(), 3e-10);
    let run = |threads: usize, team: bool| {
        kernel::team::dedicate_threads(team);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let out = pool.install(|| {
            let mut sim = CpuSim::new(&scene).unwrap();
            assert!(sim.len() > 1000, "needs several chunks");
            let out = sim.run(300, 50, |_| {}).unwrap();
            let want = if team && threads > 1 { Some(threads) } else { None };
            assert_eq!(sim.team_threads(), want, "{threads} threads, team {team}");
            (state_bits(&sim, &out.ledger), out.ledger.last().unwrap().diss_contact)
        });
        kernel::team::dedicate_threads(false);
        out
    };
    let one = run(1, false);
    assert!(one.1 != 0.0, "no contact broke or formed: the serial parts did not run");
    assert!(one == run(2, false), "rayon: 1 and 2 threads differ");
    assert!(one == run(2, true), "a team of 2 differs from rayon");
    assert!(one == run(3, true), "a team of 3 differs from rayon");
    assert!(one == run(2, true), "the team was not given back, or a second run differs");
}
