//! Adaptive sweeps through the protocol (issue 16): the coordinator runs the rounds a
//! sweep's results call for, its collisions answered by a known map.

mod common;
use common::*;
use serde_json::{json, Value};

/// Drive a sweep to its end as a worker would, answering each collision with
/// `outcome(φ, v, orientation seed)`: aggregates get a file each, collisions a result.
/// Returns how many collisions were answered.
async fn drive(c: &Coord, outcome: impl Fn(f64, f64, u64) -> &'static str, stop_after: Option<usize>) -> usize {
    drive_sized(c, |_, phi, v, seed| outcome(phi, v, seed), stop_after).await
}

/// The same, the outcome also of the projectile's diameter (µm).
async fn drive_sized(
    c: &Coord,
    outcome: impl Fn(f64, f64, f64, u64) -> &'static str,
    stop_after: Option<usize>,
) -> usize {
    let of_spec = |s: &Value| {
        let phi = s["projectile"]["recipe"]["filling_factor"].as_f64().unwrap();
        let d = s["projectile"]["recipe"]["diameter_um"].as_f64().unwrap();
        let v = s["velocity_m_s"].as_f64().unwrap();
        outcome(d, phi, v, s["orientation_seed"].as_u64().unwrap())
    };
    drive_jobs(c, of_spec, stop_after).await
}

/// The same, the outcome of the whole collision job (its kernel settings included).
async fn drive_jobs(c: &Coord, outcome: impl Fn(&Value) -> &'static str, stop_after: Option<usize>) -> usize {
    let mut n = 0;
    let mut k = 0;
    while let Some(cl) = c.claim().await {
        let id = cl["job_id"].as_i64().unwrap();
        let result = if cl["spec"]["kind"] == "aggregate" {
            k += 1;
            let file = aggregate_file(2 + k);
            let h = sha(&file);
            assert_eq!(c.put(&format!("/api/v1/artifacts/{h}"), file).await.code, 201);
            json!({"kind": "aggregate", "artifact": h, "summary": {}})
        } else {
            if stop_after.is_some_and(|s| n >= s) {
                let r = c.post(&format!("/api/v1/jobs/{id}/release"), &json!({"token": cl["lease_token"]})).await;
                assert_eq!(r.code, 200, "{}", r.text());
                return n;
            }
            n += 1;
            let mut r = collision_result(0.5, vec![], None);
            r["outcome"] = json!(outcome(&cl["spec"]));
            r["ledger"] = json!([]);
            r
        };
        let done = c
            .post(&format!("/api/v1/jobs/{id}/complete"), &json!({"token": cl["lease_token"], "result": result}))
            .await;
        assert_eq!(done.code, 200, "{}", done.text());
    }
    n
}

/// The columns (indices) of a sweep's collisions, ordered by them.
async fn collisions(c: &Coord, sweep: i64, columns: &str) -> Vec<Vec<usize>> {
    use sqlx::Row;
    let sql = format!("SELECT {columns} FROM jobs WHERE sweep_id = {sweep} AND kind = 'collision' ORDER BY {columns}");
    let rows = sqlx::query(&sql).fetch_all(c.state.read_pool()).await.unwrap();
    rows.iter().map(|r| (0..r.len()).map(|k| r.get::<i64, _>(k) as usize).collect()).collect()
}

/// Issue 16: an adaptive sweep through the protocol, its collisions answered by a known
/// map (fragmentation above a line in (φ, log v)): the coordinator runs exactly the
/// cells the rounds call for (`wire::refine::next_round`, replayed here), queues the
/// aggregates the new φ need, respects the budget (saying what it left undone), and runs
/// no round after a cancel; a round again later adds nothing.
#[tokio::test]
async fn adaptive_sweeps_run_the_rounds_their_results_call_for() {
    let c = coord("adaptive", 60.0).await;
    let spec = |name: &str, refine: Value| {
        json!({"name": name, "aggregate": {"kind": "cpe", "diameter_um": 6},
               "filling_factors": {"from": 0.2, "to": 0.44, "count": 2},
               "velocities_m_s": {"from": 0.1, "to": 10.0, "count": 2, "spacing": "log"},
               "orientation": "aligned", "refine": refine, "stability_probe": false})
    };
    // Fragmentation above v = 3·(φ/0.32)² m/s: a curved boundary through the domain.
    let truth = |phi: f64, v: f64, _| if v > 3.0 * (phi / 0.32).powi(2) { "fragmentation" } else { "sticking" };
    let r = c.post("/api/v1/sweeps", &spec("adaptive", json!({"levels": 3}))).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let id = r.json()["id"].as_i64().unwrap();
    assert_eq!(r.json()["collision_jobs"], 4, "the coarse grid first");
    let ran = drive(&c, truth, None).await;
    // The rounds replayed on the same truth.
    let g = wire::refine::Grid { phi: (0.2, 0.44), v: (0.1, 10.0), n_phi: 2, n_v: 2, levels: 3 };
    let leaf = |id: wire::refine::CellId| {
        let mut counts = [0; 3];
        let o: wire::Outcome = truth(g.phi(id.level, id.i), g.v(id.level, id.j), 1).parse().unwrap();
        counts[wire::refine::slot(o).expect("a decided outcome")] = 1;
        wire::refine::Leaf { id, counts: Some(counts), runs: 1 }
    };
    let mut want: Vec<wire::refine::Leaf> = g.coarse().map(leaf).collect();
    loop {
        let next = wire::refine::next_round(&g, &want, 1);
        if next.is_empty() {
            break;
        }
        want.extend(next.cells.into_iter().map(leaf));
    }
    let mut want: Vec<(u32, usize, usize)> = want
        .iter()
        .map(|l| {
            let (fi, fj) = g.fine_index(l.id);
            (l.id.level, fi, fj)
        })
        .collect();
    want.sort();
    let got = collisions(&c, id, "level, phi_index, v_index").await;
    assert_eq!(got, want.iter().map(|(l, i, j)| vec![*l as usize, *i, *j]).collect::<Vec<_>>());
    assert_eq!(ran, want.len());
    assert!(want.iter().any(|w| w.0 == 3) && want.len() < 4 * 64 / 2, "refined to the last level, on a fraction");
    let st = c.get(&format!("/api/v1/sweeps/{id}")).await.json();
    assert_eq!(st["finished"], true, "{st}");
    let r = &st["refinement"];
    assert_eq!(r["levels"], 3);
    assert_eq!(r["over_budget"], 0);
    assert!(r["boundary_cells"].as_u64().unwrap() > 0, "{st}");
    let per: u64 = r["per_level"].as_array().unwrap().iter().map(|l| l["cells"].as_u64().unwrap()).sum();
    assert_eq!(per as usize, want.len());
    // Every new φ got its two aggregates (one per distinct φ the cells use).
    let phis = c
        .scalar(&format!(
            "SELECT COUNT(DISTINCT json_extract(spec, '$.projectile.recipe.filling_factor')) FROM jobs WHERE sweep_id = {id}"
        ))
        .await;
    let aggregates = c.scalar(&format!("SELECT COUNT(*) FROM sweep_jobs s JOIN jobs j ON j.id = s.job_id WHERE s.sweep_id = {id} AND j.kind = 'aggregate'")).await;
    assert_eq!(aggregates, 2 * phis);
    // A round again (as at start) adds nothing.
    assert_eq!(c.state.refine_round(id).await.unwrap(), 0);

    // A budget: the rounds stop at it and the status says what is left.
    let r = c.post("/api/v1/sweeps", &spec("budget", json!({"levels": 3, "budget": 10}))).await;
    let bid = r.json()["id"].as_i64().unwrap();
    drive(&c, truth, None).await;
    let total = c.scalar(&format!("SELECT COUNT(*) FROM jobs WHERE sweep_id = {bid} AND kind = 'collision'")).await;
    assert!(total <= 10 && total > 4, "{total}");
    let st = c.get(&format!("/api/v1/sweeps/{bid}")).await.json();
    assert!(st["refinement"]["over_budget"].as_u64().unwrap() > 0, "{st}");

    // Cancelled after two coarse results: no round runs.
    let r = c.post("/api/v1/sweeps", &spec("cancelled", json!({"levels": 2}))).await;
    let cid = r.json()["id"].as_i64().unwrap();
    assert_eq!(drive(&c, truth, Some(2)).await, 2);
    assert_eq!(c.post(&format!("/api/v1/sweeps/{cid}/cancel"), &json!({})).await.code, 200);
    drive(&c, truth, None).await;
    let total = c.scalar(&format!("SELECT COUNT(*) FROM jobs WHERE sweep_id = {cid} AND kind = 'collision'")).await;
    assert_eq!(total, 4, "no cells after the cancel");
}

/// Issue 27: random orientations make outcomes a sample. An adaptive sweep of 3 random
/// orientations per cell, `max_orientations` 12, answered by a noisy map (fragmentation
/// ever likelier with v, each orientation drawn from its seed): the coordinator gives
/// the cells with mixed outcomes more orientations before it compares them, splits where
/// the lead changes, and runs exactly the collisions the rounds call for (replayed here
/// with `wire::refine::next_round`); the status counts what was added.
#[tokio::test]
async fn a_noisy_adaptive_sweep_samples_mixed_cells_before_it_splits() {
    let c = coord("adaptive-noisy", 60.0).await;
    // P(fragmentation) rises from 0 to 1 across 0.5–5 m/s in log v; the draw is a hash of
    // the orientation seed and the cell, so a replay sees the same outcomes.
    let truth = |phi: f64, v: f64, seed: u64| {
        let p = ((v.ln() - 0.5f64.ln()) / (10f64.ln())).clamp(0.0, 1.0);
        let mut h = seed ^ phi.to_bits().rotate_left(17) ^ v.to_bits().rotate_left(41);
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        if (h as f64 / u64::MAX as f64) < p {
            "fragmentation"
        } else {
            "sticking"
        }
    };
    let spec = json!({"name": "noisy", "aggregate": {"kind": "cpe", "diameter_um": 6},
           "filling_factors": {"from": 0.2, "to": 0.44, "count": 2},
           "velocities_m_s": {"from": 0.1, "to": 30.0, "count": 3, "spacing": "log"},
           "orientations": 3, "refine": {"levels": 2, "max_orientations": 12}, "stability_probe": false});
    let r = c.post("/api/v1/sweeps", &spec).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let id = r.json()["id"].as_i64().unwrap();
    assert_eq!(r.json()["collision_jobs"], 18);
    let ran = drive(&c, truth, None).await;
    // The replay: a cell's counts over its orientation indices 0..runs (seed index + 1).
    let g = wire::refine::Grid { phi: (0.2, 0.44), v: (0.1, 30.0), n_phi: 2, n_v: 3, levels: 2 };
    let leaf = |id: wire::refine::CellId, runs: usize| {
        let mut counts = [0; 3];
        for o in 0..runs {
            let out: wire::Outcome = truth(g.phi(id.level, id.i), g.v(id.level, id.j), o as u64 + 1).parse().unwrap();
            counts[wire::refine::slot(out).unwrap()] += 1;
        }
        wire::refine::Leaf { id, counts: Some(counts), runs }
    };
    let mut want: Vec<wire::refine::Leaf> = g.coarse().map(|id| leaf(id, 3)).collect();
    let mut more_rounds = 0;
    loop {
        let next = wire::refine::next_round(&g, &want, 12);
        if next.is_empty() {
            break;
        }
        more_rounds += usize::from(!next.more.is_empty());
        for (id, runs) in &next.more {
            *want.iter_mut().find(|l| l.id == *id).unwrap() = leaf(*id, *runs);
        }
        want.extend(next.cells.iter().map(|id| leaf(*id, 3)));
    }
    let mut want_rows: Vec<(u32, usize, usize, usize)> = want
        .iter()
        .flat_map(|l| {
            let (fi, fj) = g.fine_index(l.id);
            (0..l.runs).map(move |o| (l.id.level, fi, fj, o))
        })
        .collect();
    want_rows.sort();
    let got = collisions(&c, id, "level, phi_index, v_index, orientation_index").await;
    assert_eq!(got, want_rows.iter().map(|(l, i, j, o)| vec![*l as usize, *i, *j, *o]).collect::<Vec<_>>());
    assert_eq!(ran, want_rows.len());
    let added = want_rows.iter().filter(|r| r.3 >= 3).count();
    assert!(more_rounds > 0 && added > 0, "the noisy band gets more orientations");
    assert!(want.iter().any(|l| l.id.level > 0), "and the lead's change is refined");
    let st = c.get(&format!("/api/v1/sweeps/{id}")).await.json();
    assert_eq!(st["finished"], true, "{st}");
    assert_eq!(st["refinement"]["orientations_added"], added, "{st}");
    assert_eq!(st["refinement"]["cells_given_orientations"], want.iter().filter(|l| l.runs > 3).count(), "{st}");
    // The map averages a cell over all its orientations, the added ones included.
    let map = c.get(&format!("/api/v1/sweeps/{id}/map")).await.json();
    let most = map["average"].as_array().unwrap().iter().map(|a| a["of"].as_u64().unwrap()).max().unwrap();
    assert!(most > 3, "{most}");
    assert_eq!(c.state.refine_round(id).await.unwrap(), 0, "a round again adds nothing");
}

/// Issue 30: an adaptive sweep over two sizes, each answered by its own known map (the
/// 10 µm boundary three times lower in v): each size pair's tree runs exactly the
/// rounds its own results call for (replayed here pair by pair), the map holds both
/// pairs' cells, and a budget is shared level by level (both pairs refined, not the
/// first one's finest cells only).
#[tokio::test]
async fn an_adaptive_sweep_over_sizes_refines_each_size_pair_on_its_own() {
    let c = coord("adaptive-sizes", 60.0).await;
    let spec = |name: &str, refine: Value| {
        json!({"name": name, "aggregate": {"kind": "cpe", "diameter_um": [6, 10]},
               "filling_factors": {"from": 0.2, "to": 0.44, "count": 2},
               "velocities_m_s": {"from": 0.1, "to": 10.0, "count": 2, "spacing": "log"},
               "orientation": "aligned", "refine": refine, "stability_probe": false})
    };
    let line = |d: f64| if d < 8.0 { 3.0 } else { 1.0 };
    let truth = move |d: f64, phi: f64, v: f64, _| {
        if v > line(d) * (phi / 0.32).powi(2) {
            "fragmentation"
        } else {
            "sticking"
        }
    };
    let r = c.post("/api/v1/sweeps", &spec("sizes", json!({"levels": 3}))).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let id = r.json()["id"].as_i64().unwrap();
    assert_eq!(r.json()["collision_jobs"], 8, "each pair's coarse grid first");
    let ran = drive_sized(&c, truth, None).await;
    let g = wire::refine::Grid { phi: (0.2, 0.44), v: (0.1, 10.0), n_phi: 2, n_v: 2, levels: 3 };
    let mut want = Vec::new();
    for (k, d) in [(0usize, 6.0), (1, 10.0)] {
        let leaf = |id: wire::refine::CellId| {
            let mut counts = [0; 3];
            let o: wire::Outcome = truth(d, g.phi(id.level, id.i), g.v(id.level, id.j), 1).parse().unwrap();
            counts[wire::refine::slot(o).expect("a decided outcome")] = 1;
            wire::refine::Leaf { id, counts: Some(counts), runs: 1 }
        };
        let mut run: Vec<wire::refine::Leaf> = g.coarse().map(leaf).collect();
        loop {
            let next = wire::refine::next_round(&g, &run, 1);
            if next.is_empty() {
                break;
            }
            run.extend(next.cells.into_iter().map(leaf));
        }
        want.extend(run.iter().map(|l| {
            let (fi, fj) = g.fine_index(l.id);
            (k, l.id.level, fi, fj)
        }));
    }
    want.sort();
    let got = collisions(&c, id, "size_index, level, phi_index, v_index").await;
    assert_eq!(got, want.iter().map(|(k, l, i, j)| vec![*k, *l as usize, *i, *j]).collect::<Vec<_>>());
    assert_eq!(ran, want.len());
    let of = |k: usize| want.iter().filter(|w| w.0 == k).map(|w| (w.1, w.2, w.3)).collect::<Vec<_>>();
    assert_ne!(of(0), of(1), "the two boundaries differ, and so do the trees");
    assert!(of(0).iter().any(|w| w.0 == 3) && of(1).iter().any(|w| w.0 == 3), "both refined to the last level");
    // The status sums both trees; the map holds both pairs' cells.
    let st = c.get(&format!("/api/v1/sweeps/{id}")).await.json();
    assert_eq!(st["finished"], true, "{st}");
    let per: u64 = st["refinement"]["per_level"].as_array().unwrap().iter().map(|l| l["cells"].as_u64().unwrap()).sum();
    assert_eq!(per as usize, want.len(), "{st}");
    assert_eq!(st["refinement"]["over_budget"], 0);
    let map = c.get(&format!("/api/v1/sweeps/{id}/map")).await.json();
    for k in 0..2 {
        let cells = map["cells"].as_array().unwrap().iter().filter(|m| m["size_index"] == k).count();
        assert_eq!(cells, of(k as usize).len(), "size pair {k}");
    }
    let svg = c.get(&format!("/api/v1/sweeps/{id}/map.svg?size=1")).await;
    assert!(svg.code == 200 && svg.text().contains("10 µm"), "{}", svg.code);
    // A budget of 16 (8 coarse): the next level's cells go to both pairs.
    let r = c.post("/api/v1/sweeps", &spec("sizes budget", json!({"levels": 3, "budget": 16}))).await;
    let bid = r.json()["id"].as_i64().unwrap();
    drive_sized(&c, truth, None).await;
    let all = collisions(&c, bid, "size_index, level").await;
    assert!(all.len() <= 16, "{}", all.len());
    for k in 0..2 {
        assert!(all.iter().any(|r| r[0] == k && r[1] > 0), "size pair {k} refined within the budget: {all:?}");
    }
}

/// Issue 38, 3: stability probes. Once a fixed grid's collisions are done, each
/// collision of a boundary cell (its neighbour's outcome differs) runs once more at 0.8 ×
/// its recorded step, in the same cell; a probe that decides otherwise makes its cell
/// marginal in the map, the results CSV and model.json, and counts as one of its
/// samples. The round runs once; a sweep can opt out; a factor out of range is refused
/// by name.
#[tokio::test]
async fn boundary_cells_are_probed_at_a_smaller_step_and_a_disagreeing_probe_marks_marginal() {
    let c = coord("probes", 60.0).await;
    let spec = json!({"name": "probed", "aggregate": {"kind": "cpe", "diameter_um": 6},
           "filling_factors": [0.3, 0.4], "velocities_m_s": [0.1, 1.0, 10.0], "orientation": "aligned"});
    let r = c.post("/api/v1/sweeps", &spec).await;
    assert_eq!(r.code, 201, "{}", r.text());
    let id = r.json()["id"].as_i64().unwrap();
    // Sticking up to 1 m/s, fragmentation at 10; the probe of (0.3, 1 m/s) bounces.
    let truth = |s: &Value| {
        let (phi, v) =
            (s["projectile"]["recipe"]["filling_factor"].as_f64().unwrap(), s["velocity_m_s"].as_f64().unwrap());
        let probe = s["kernel"]["dt_s"].is_number();
        match (v > 5.0, probe && phi < 0.35 && (v - 1.0).abs() < 1e-9) {
            (true, _) => "fragmentation",
            (false, true) => "bouncing",
            (false, false) => "sticking",
        }
    };
    let ran = drive_jobs(&c, truth, None).await;
    // The boundary lies between 1 and 10 m/s in both columns: four cells, one probe each.
    assert_eq!(ran, 6 + 4);
    let probes = collisions(&c, id, "phi_index, v_index, probe_of").await;
    let probes: Vec<(usize, usize)> = probes.iter().filter(|r| r[2] > 0).map(|r| (r[0], r[1])).collect();
    assert_eq!(probes, vec![(0, 1), (0, 2), (1, 1), (1, 2)]);
    // Each probe is its original's job at 0.8 × its step (the synthetic results ran at
    // 3e-10 s), with the cost bound stretched to match.
    let job: Value = {
        let id = c.scalar(&format!("SELECT MIN(id) FROM jobs WHERE sweep_id = {id} AND probe_of IS NOT NULL")).await;
        c.get(&format!("/api/v1/jobs/{id}")).await.json()
    };
    let spec_of = |j: &Value| j["spec"].clone();
    let probe_spec = spec_of(&job);
    assert!((probe_spec["kernel"]["dt_s"].as_f64().unwrap() - 2.4e-10).abs() < 1e-22, "{probe_spec}");
    assert_eq!(probe_spec["max_steps"], json!(125_000_000u64));
    // The map: the (0.3, 1 m/s) cell is marginal, with the probe among its samples.
    let map = c.get(&format!("/api/v1/sweeps/{id}/map")).await.json();
    let avg = |pi: u64, vi: u64| {
        map["average"].as_array().unwrap().iter().find(|a| a["phi_index"] == pi && a["v_index"] == vi).unwrap().clone()
    };
    let m = avg(0, 1);
    assert_eq!((m["marginal"].clone(), m["probes"].clone(), m["of"].clone()), (json!(true), json!(1), json!(2)), "{m}");
    assert_eq!(m["outcomes"]["bouncing"]["count"], 1);
    for (pi, vi) in [(0, 0), (0, 2), (1, 1), (1, 2)] {
        assert!(avg(pi, vi).get("marginal").is_none(), "({pi}, {vi}) is not marginal");
    }
    // The results CSV says which rows are probes and which cells are marginal.
    let csv = c.get(&format!("/api/v1/sweeps/{id}/results.csv")).await.text();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 10);
    let marked: Vec<(&str, &str)> = rows
        .iter()
        .filter(|r| r[col("marginal")] == "true")
        .map(|r| (r[col("phi_index")], r[col("v_index")]))
        .collect();
    assert_eq!(marked, vec![("0", "1"), ("0", "1")]);
    assert_eq!(rows.iter().filter(|r| !r[col("probe_of")].is_empty()).count(), 4);
    // model.json carries it.
    let model = c.get(&format!("/api/v1/sweeps/{id}/model.json")).await.json();
    let marginal: Vec<(u64, u64)> = model["cells"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["marginal"] == true)
        .map(|m| (m["phi_index"].as_u64().unwrap(), m["v_index"].as_u64().unwrap()))
        .collect();
    assert_eq!(marginal, vec![(0, 1)]);
    // Issue 43: and the tolerance its cells meet, the step plan's (no fixed step).
    assert_eq!(
        model["kernel"]["energy_tolerance"].as_f64(),
        Some(wire::accuracy::DEFAULT_ENERGY_TOLERANCE),
        "{}",
        model["kernel"]
    );
    assert!(model["kernel"].get("dt_s").is_none() && model["kernel"]["precision"] == "f64", "{}", model["kernel"]);
    // Once: another round adds nothing.
    assert_eq!(c.state.refine_round(id).await.unwrap(), 0);
    assert!(c.claim().await.is_none());

    // Opted out: the grid only.
    let mut off = spec.clone();
    off["name"] = json!("unprobed");
    off["stability_probe"] = json!(false);
    let r = c.post("/api/v1/sweeps", &off).await;
    assert_eq!(r.code, 201, "{}", r.text());
    assert_eq!(drive_jobs(&c, truth, None).await, 6);
    // A factor out of range is refused by name.
    let mut bad = spec.clone();
    bad["stability_probe"] = json!({"dt_factor": 1.5});
    let r = c.post("/api/v1/sweeps", &bad).await;
    assert_eq!(r.code, 400, "{}", r.text());
    assert!(r.text().contains("stability_probe.dt_factor"), "{}", r.text());
}
