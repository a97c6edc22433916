//! The GPU backend against the CPU reference (issue 7). Runs on whatever Vulkan adapter
//! the machine has (lavapipe in CI): a missing adapter fails these tests, it does not
//! skip them.

use kernel::gpu::{Gpu, GpuSim, Precision};
use kernel::{CpuSim, Scene};

fn gpu() -> Gpu {
    Gpu::open(std::env::var("BOUNCEMAP_ADAPTER").ok().as_deref())
        .expect("a Vulkan adapter (CI installs Mesa's lavapipe: mesa-vulkan-drivers)")
}

fn scene(json: &str) -> Scene {
    Scene::from_json(json).unwrap()
}

#[test]
fn smoke_pair() {
    let g = gpu();
    eprintln!("{:?}", g.info());
    let s = scene(
        r#"{"particles": {"positions_m": [[0,0,0], [1.19e-6,0,0]], "velocities_m_s": [[0.01,0.002,0],[-0.01,0,0]]}, "duration_s": 0}"#,
    );
    let mut cpu = CpuSim::new(&s).unwrap();
    let mut sim = GpuSim::new(&g, &s, Precision::F64).unwrap();
    let r0 = sim.ledger_row().unwrap();
    eprintln!("gpu0 {r0:?}\ncpu0 {:?}", cpu.ledger_row());
    let rows = sim.advance(1000, 100).unwrap();
    for _ in 0..1000 {
        cpu.step().unwrap();
    }
    eprintln!("gpu {:?}\ncpu {:?}", rows.last().unwrap(), cpu.ledger_row());
    let st = sim.state().unwrap();
    eprintln!("gpu x {:?}\ncpu x {:?}", st.pos, cpu.positions());
}
