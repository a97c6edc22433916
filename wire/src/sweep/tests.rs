//! The sweep spec's validation and enumeration, tested.

use super::*;

const PAPER: &str = r#"{ "name": "CPE 30 um, head-on",
  "aggregate": { "kind": "cpe", "diameter_um": 30 },
  "filling_factors": { "from": 0.35, "to": 0.65, "count": 12 },
  "velocities_m_s": { "from": 0.01, "to": 20, "count": 28, "spacing": "log" },
  "orientations": 3, "impact_parameter": 0.0,
  "material": "silicate",
  "kernel": { "dt_s": 3e-10, "precision": "f64" } }"#;

#[test]
fn the_papers_map_is_1008_collisions_of_24_samples() {
    let s = SweepSpec::from_json(PAPER).unwrap();
    let e = s.enumerate().unwrap();
    assert_eq!(e.cells.len(), 12 * 28 * 3);
    assert_eq!(e.samples.len(), 24);
    let v = &e.velocities_m_s;
    assert!((v[0] - 0.01).abs() < 1e-15 && (v[27] - 20.0).abs() < 1e-12);
    // log spacing: constant ratio
    let r = v[1] / v[0];
    assert!(v.windows(2).all(|w| (w[1] / w[0] - r).abs() < 1e-12));
    assert!((e.filling_factors[11] - 0.65).abs() < 1e-12);
}

/// Several sample pairs per cell: pair s is built from seeds seed + 2s and
/// seed + 2s + 1 and meets orientations of its own (index s · orientations + o); pair 0
/// is the sweep without pairs, collision for collision; the count is refused by name
/// outside [1, 16], and the grid limit counts the pairs.
#[test]
fn sample_pairs_multiply_the_collisions_with_their_own_aggregates() {
    let one = SweepSpec::from_json(PAPER).unwrap().enumerate().unwrap();
    let spec =
        SweepSpec::from_json(&PAPER.replace("\"orientations\": 3,", "\"orientations\": 3, \"sample_pairs\": 2,"))
            .unwrap();
    assert_eq!(spec.sample_pairs, 2);
    let two = spec.enumerate().unwrap();
    assert_eq!(two.cells.len(), 2 * one.cells.len());
    assert_eq!(two.samples.len(), 2 * one.samples.len());
    let cell: Vec<&Cell> = two.cells.iter().filter(|c| c.phi_index == 3 && c.v_index == 7).collect();
    assert_eq!(cell.len(), 6);
    let indices: Vec<usize> = cell.iter().map(|c| c.orientation_index).collect();
    assert_eq!(indices, vec![0, 1, 2, 3, 4, 5]);
    let seeds: std::collections::BTreeSet<u64> = cell.iter().map(|c| c.orientation_seed).collect();
    assert_eq!(seeds.len(), 6, "every collision of the cell has its own orientation");
    let (p0, p1) = (&two.samples[&cell[0].projectile], &two.samples[&cell[3].projectile]);
    assert_eq!((p0.seed, p1.seed), (1, 3));
    assert_eq!(two.samples[&cell[3].target].seed, 4);
    // Pair 0 is the one-pair sweep's cell, field for field.
    let first: Vec<&Cell> = one.cells.iter().filter(|c| c.phi_index == 3 && c.v_index == 7).collect();
    for (a, b) in first.iter().zip(&cell[..3]) {
        assert_eq!(serde_json::to_string(a).unwrap(), serde_json::to_string(b).unwrap());
    }
    // A one-pair spec writes no `sample_pairs` (stored specs stay as they were).
    assert!(!serde_json::to_string(&SweepSpec::from_json(PAPER).unwrap()).unwrap().contains("sample_pairs"));
    for bad in ["0", "17"] {
        let text = PAPER.replace("\"orientations\": 3,", &format!("\"orientations\": 3, \"sample_pairs\": {bad},"));
        let errs = SweepSpec::from_json(&text).unwrap().enumerate().expect_err("refused");
        assert!(errs.iter().any(|e| e.field == "sample_pairs" && e.message.contains("[1, 16]")), "{errs:?}");
    }
    // 12 × 28 × 4 × 16 = 21,504 collisions: over the limit because of the pairs.
    let big = PAPER.replace("\"orientations\": 3,", "\"orientations\": 4, \"sample_pairs\": 16,");
    let errs = SweepSpec::from_json(&big).unwrap().enumerate().expect_err("refused");
    assert!(errs.iter().any(|e| e.field == "(grid)" && e.message.contains("16 sample pairs")), "{errs:?}");
}

/// The paper's φ axis runs to 0.68, above what a 30 µm CPE holds by outer radius
/// (0.6575): refused at submission, naming the first column too dense, instead of 84
/// collisions failing on the workers. So is a time step the silicate cannot run.
#[test]
fn a_cpe_denser_than_its_packing_and_a_too_long_dt_are_refused_at_submission() {
    let dense = PAPER.replace("\"to\": 0.65", "\"to\": 0.68");
    let errs = SweepSpec::from_json(&dense).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field == "filling_factors[11]" && e.message.contains("0.6575")), "{errs:?}");
    let small = PAPER.replace("\"diameter_um\": 30", "\"diameter_um\": 8");
    let errs = SweepSpec::from_json(&small).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field == "filling_factors[6]" && e.message.contains("0.5113")), "{errs:?}");
    let long = PAPER.replace("\"dt_s\": 3e-10", "\"dt_s\": 5e-10");
    let errs = SweepSpec::from_json(&long).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field == "kernel.dt_s" && e.message.contains("3.9167e-10")), "{errs:?}");
    let ok = PAPER.replace("\"dt_s\": 3e-10", "\"dt_s\": 3.9e-10");
    assert!(SweepSpec::from_json(&ok).unwrap().enumerate().is_ok());
    // The paper's axis to 0.68 is in reach by centres φ, not by outer φ.
    let centres =
        dense.replace(r#""orientations": 3,"#, r#""orientations": 3, "filling_factor_definition": "centres","#);
    let e = SweepSpec::from_json(&centres).unwrap().enumerate().unwrap();
    assert!(e.samples.values().all(|r| r.filling_factor_definition == crate::PhiDefinition::Centres));
    // Static compaction relaxes up to φ_core 0.58: by centres the axis ends there, by
    // the outer radius lower, by the rim's (R/(R + r))³ (0.889 at 30 µm).
    let sc = centres.replace(r#""kind": "cpe""#, r#""kind": "sc""#);
    let errs = SweepSpec::from_json(&sc).unwrap().enumerate().unwrap_err();
    let first = |errs: &[FieldError]| errs.iter().find(|e| e.field.starts_with("filling_factors[")).cloned();
    let e = first(&errs).unwrap_or_else(|| panic!("{errs:?}"));
    assert!(e.message.contains("[0.200, 0.580] by centres φ"), "{e:?}");
    let outer = sc.replace(r#" "filling_factor_definition": "centres","#, "");
    let e = first(&SweepSpec::from_json(&outer).unwrap().enumerate().unwrap_err()).unwrap();
    assert!(e.message.contains("[0.178, 0.516] by outer φ"), "{e:?}");
    let within = outer.replace("\"to\": 0.68", "\"to\": 0.5");
    assert!(SweepSpec::from_json(&within).unwrap().enumerate().is_ok());
    // Frames: 4 unless asked, at most 64.
    assert_eq!(SweepSpec::from_json(PAPER).unwrap().frames, 4);
    let many = PAPER.replace("\"orientations\": 3,", "\"orientations\": 3, \"frames\": 65,");
    let errs = SweepSpec::from_json(&many).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field == "frames" && e.message.contains("[0, 64]")), "{errs:?}");
}

/// An adaptive sweep: the coarse cells at their centres, indexed on the finest grid
/// (the map's axes); a refined cell's collisions; what it needs refused by name.
#[test]
fn an_adaptive_sweep_enumerates_its_coarse_grid_on_the_finest_axes() {
    let spec = r#"{ "name": "adaptive", "aggregate": { "kind": "cpe", "diameter_um": 8 },
      "filling_factors": { "from": 0.2, "to": 0.5, "count": 4 },
      "velocities_m_s": { "from": 0.05, "to": 20, "count": 8, "spacing": "log" },
      "refine": { "levels": 2, "budget": 200 } }"#;
    let s = SweepSpec::from_json(spec).unwrap();
    let e = s.enumerate().unwrap();
    let g = e.refine.unwrap();
    assert_eq!((e.filling_factors.len(), e.velocities_m_s.len(), e.cells.len()), (16, 32, 32));
    assert_eq!(e.samples.len(), 8, "a projectile and a target per coarse φ");
    let c = &e.cells[8 + 3]; // φ cell 1, v cell 3
    assert_eq!((c.level, c.phi_index, c.v_index), (0, 4, 12));
    assert_eq!((c.filling_factor, c.velocity_m_s), (g.phi(0, 1), g.v(0, 3)));
    assert!((c.filling_factor - 0.3125).abs() < 1e-15);
    let mut samples = BTreeMap::new();
    let child = crate::refine::CellId { level: 2, i: 5, j: 13 };
    let cells = s.refined_cell(&g, (0, e.size_pairs[0]), child, &e.impact_parameters, &mut samples);
    assert_eq!(cells.len(), 1);
    assert_eq!((cells[0].level, cells[0].phi_index, cells[0].v_index), (2, 5, 13));
    assert_eq!(cells[0].filling_factor.to_bits(), e.filling_factors[5].to_bits(), "the finest grid's φ");
    let refuse = |from: &str, to: &str, field: &str| {
        let errs = SweepSpec::from_json(&spec.replace(from, to)).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field.starts_with(field)), "{field}: {errs:?}");
    };
    refuse(r#", "spacing": "log""#, "", "velocities_m_s");
    refuse(r#""budget": 200"#, r#""budget": 20"#, "refine.budget");
    refuse(r#""levels": 2"#, r#""levels": 9"#, "refine.levels");
    refuse(r#""budget": 200"#, r#""budget": 200, "dt_s": 1e-9"#, "refine.dt_s");
    // A finer dt for the cells the rounds add, not for the coarse grid.
    let fine_dt = SweepSpec::from_json(&spec.replace(r#""budget": 200"#, r#""budget": 200, "dt_s": 1e-10"#)).unwrap();
    let en = fine_dt.enumerate().unwrap();
    assert!(en.cells.iter().all(|c| c.dt_s.is_none()));
    let kids = fine_dt.refined_cell(&g, (0, e.size_pairs[0]), child, &e.impact_parameters, &mut BTreeMap::new());
    assert_eq!(kids[0].dt_s, Some(1e-10));
    refuse(r#""refine""#, r#""impact_parameter": [0, 0.5], "refine""#, "impact_parameter");
    refuse(r#""to": 0.5"#, r#""to": 0.6"#, "filling_factors[");
}

/// Issue 28, 10: a CPE φ that keeps fewer than two monomers is refused at submission
/// by name (4 µm at φ 0.05 built none; the job died as a lease expiry).
#[test]
fn every_value_out_of_range_is_named_at_once() {
    let spec = SweepSpec::from_json(
        &serde_json::json!({"name": "t", "aggregate": {"kind": "cpe", "diameter_um": 10},
            "filling_factors": [0.3, 0.9, 0.4, -1.0],
            "velocities_m_s": [0.5, -2, 1e9, 0, -1, -3, -4, -5, 1.0]})
        .to_string(),
    )
    .unwrap();
    let e = spec.enumerate().unwrap_err();
    let fields: Vec<&str> = e.iter().map(|e| e.field.as_str()).collect();
    for f in ["filling_factors[1]", "filling_factors[3]", "velocities_m_s[1]", "velocities_m_s[5]", "velocities_m_s"] {
        assert!(fields.contains(&f), "{f} in {fields:?}");
    }
    assert!(!fields.contains(&"velocities_m_s[6]"), "the first five by name, then a count");
    let more = e.iter().find(|e| e.field == "velocities_m_s").unwrap();
    assert!(more.message.contains("and 2 more of its 9 values"), "{more}");
}

#[test]
fn a_file_that_is_not_json_says_json_is_expected() {
    let e = SweepSpec::from_json("name: t\naggregate:\n  kind: cpe\n").unwrap_err();
    assert!(e.message.starts_with("expected a JSON document"), "{e}");
    let e = SweepSpec::from_json("{\"name\": \"t\"").unwrap_err();
    assert!(e.message.starts_with("expected a JSON document"), "cut short: {e}");
    // A JSON document of the wrong shape still names its field.
    let e = SweepSpec::from_json("{\"name\": 3}").unwrap_err();
    assert!(e.field == "name" && !e.message.contains("JSON document"), "{e}");
}

#[test]
fn bam_and_every_kind_need_room_for_two_monomers() {
    let spec = |kind: &str, d: f64, phi: f64| {
        SweepSpec::from_json(
            &serde_json::json!({"name": "t", "aggregate": {"kind": kind, "diameter_um": d},
                "filling_factors": [phi], "velocities_m_s": [1.0]})
            .to_string(),
        )
        .unwrap()
        .enumerate()
    };
    for kind in ["cpe", "bam", "sc"] {
        let e = spec(kind, 2.0, 0.3).unwrap_err();
        assert!(
            e.iter().any(|e| e.field == "aggregate.diameter_um" && e.message.contains("two monomers")),
            "{kind}: {e:?}"
        );
    }
    // 3 µm: (3 / 1.2)³ = 15.6 monomer volumes; φ 0.1 keeps 1.6, φ 0.2 keeps 3.1.
    let e = spec("bam", 3.0, 0.1).unwrap_err();
    assert!(e[0].field == "filling_factors[0]" && e[0].message.contains("0.128"), "{e:?}");
    assert!(spec("bam", 3.0, 0.2).is_ok());
    assert!(spec("bam", 10.0, 0.1).is_ok());
}

#[test]
fn a_cpe_too_sparse_to_keep_two_monomers_is_refused() {
    let spec = |phis: &str| {
        SweepSpec::from_json(&format!(
            r#"{{ "name": "sparse", "aggregate": {{ "kind": "cpe", "diameter_um": 4 }},
              "filling_factors": [{phis}], "velocities_m_s": [1] }}"#
        ))
        .unwrap()
        .enumerate()
    };
    let errs = spec("0.3, 0.05").unwrap_err();
    let e = errs.iter().find(|e| e.field == "filling_factors[1]").expect("named");
    assert!(e.message.contains("nothing to collide") && e.message.contains("allowed ["), "{e}");
    let min = crate::limits::cpe_min_filling_factor_by(crate::limits::Grain::silicate(), 4.0, Default::default());
    assert!(crate::limits::cpe_monomers(crate::limits::Grain::silicate(), 4.0, min, Default::default()) >= 2);
    assert!(crate::limits::cpe_monomers(crate::limits::Grain::silicate(), 4.0, min * 0.99, Default::default()) < 2);
    assert!(spec(&format!("{}", min * 1.001)).is_ok());
}

/// Issue 28: a name is characters, not bytes (200 Greek letters pass), and no
/// control character (they made map.svg ill-formed XML).
#[test]
fn a_name_is_printable_characters() {
    let named = |n: &str| SweepSpec::from_json(&PAPER.replace("CPE 30 um, head-on", n)).unwrap().enumerate();
    assert!(named(&"φ".repeat(200)).is_ok());
    let errs = named(&"φ".repeat(201)).unwrap_err();
    assert!(errs.iter().any(|e| e.field == "name" && e.message.contains("got 201")), "{errs:?}");
    for bad in [r"map\u0007", r"a\nb", r"x\u001b[31m", r"\u0085"] {
        let errs = named(bad).unwrap_err();
        assert!(errs.iter().any(|e| e.field == "name" && e.message.contains("control character")), "{bad}: {errs:?}");
    }
}

/// Orientations a refinement adds to a mixed cell: indices after the sweep's own, each
/// with its own seed, the sample pairs' aggregates in turn; the cap refused by name
/// outside [own, 64 × pairs] and with aligned orientations; the worst case counts
/// every cell at the cap.
#[test]
fn a_refinement_adds_orientations_after_the_sweeps_own() {
    let spec = r#"{ "name": "adaptive", "aggregate": { "kind": "cpe", "diameter_um": 8 },
      "filling_factors": { "from": 0.2, "to": 0.5, "count": 2 },
      "velocities_m_s": { "from": 0.05, "to": 20, "count": 2, "spacing": "log" },
      "orientations": 3, "sample_pairs": 2,
      "refine": { "levels": 2, "max_orientations": 12 } }"#;
    let s = SweepSpec::from_json(spec).unwrap();
    let e = s.enumerate().unwrap();
    let g = e.refine.unwrap();
    assert_eq!(s.max_runs_per_cell(), 12);
    let id = crate::refine::CellId { level: 1, i: 1, j: 2 };
    let mut samples = BTreeMap::new();
    let own = s.refined_cell(&g, (0, e.size_pairs[0]), id, &e.impact_parameters, &mut samples);
    assert_eq!(own.len(), 6);
    let more = s.more_orientations(&g, (0, e.size_pairs[0]), id, (6, 12), &e.impact_parameters, &mut samples);
    let indices: Vec<usize> = more.iter().map(|c| c.orientation_index).collect();
    assert_eq!(indices, vec![6, 7, 8, 9, 10, 11]);
    let seeds: std::collections::BTreeSet<u64> = own.iter().chain(&more).map(|c| c.orientation_seed).collect();
    assert_eq!(seeds.len(), 12, "every collision of the cell has its own orientation");
    // The pairs in turn: index 6 is pair 0's aggregates, 7 pair 1's.
    assert_eq!((s.pair_of(6), s.pair_of(7), s.pair_of(5), s.pair_of(2)), (0, 1, 1, 0));
    assert_eq!((&more[0].projectile, &more[1].projectile), (&own[0].projectile, &own[3].projectile));
    assert!(more.iter().all(|c| (c.level, c.phi_index, c.v_index) == (own[0].level, own[0].phi_index, own[0].v_index)));
    // From 9 on: only the indices not there yet.
    assert_eq!(s.more_orientations(&g, (0, e.size_pairs[0]), id, (9, 12), &e.impact_parameters, &mut samples).len(), 3);
    let refuse = |from: &str, to: &str, field: &str, says: &str| {
        let errs = SweepSpec::from_json(&spec.replace(from, to)).unwrap().enumerate().unwrap_err();
        assert!(errs.iter().any(|e| e.field == field && e.message.contains(says)), "{field}: {errs:?}");
    };
    refuse(r#""max_orientations": 12"#, r#""max_orientations": 5"#, "refine.max_orientations", "[6, 128]");
    refuse(r#""max_orientations": 12"#, r#""max_orientations": 129"#, "refine.max_orientations", "[6, 128]");
    refuse(
        r#""orientations": 3, "sample_pairs": 2"#,
        r#""orientation": "aligned""#,
        "refine.max_orientations",
        "random",
    );
    // Without a budget the worst case is every cell of every level at the cap: 4 × 4
    // coarse cells, 3 levels are 1360 cells, 8160 collisions at 6, 32,640 at 24.
    let big = spec
        .replace(r#""count": 2 }"#, r#""count": 4 }"#)
        .replace(r#""count": 2, "spacing""#, r#""count": 4, "spacing""#)
        .replace(r#""levels": 2"#, r#""levels": 3"#);
    assert!(SweepSpec::from_json(&big.replace(r#", "max_orientations": 12"#, "")).unwrap().enumerate().is_ok());
    let errs = SweepSpec::from_json(&big.replace("12 }", "24 }")).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field == "(grid)"), "{errs:?}");
    let capped = big.replace("12 }", r#"24, "budget": 10000 }"#);
    assert!(SweepSpec::from_json(&capped).unwrap().enumerate().is_ok(), "a budget bounds it");
}

#[test]
fn errors_name_the_field_and_the_range() {
    let bad = PAPER.replace("\"count\": 12", "\"count\": 0").replace("0.01", "-0.01");
    let errs = SweepSpec::from_json(&bad).unwrap().enumerate().unwrap_err();
    let text: Vec<String> = errs.iter().map(|e| e.to_string()).collect();
    assert!(text.iter().any(|t| t.starts_with("filling_factors.count") && t.contains("[1, 200]")), "{text:?}");
    assert!(text.iter().any(|t| t.starts_with("velocities_m_s") && t.contains("from, to > 0")), "{text:?}");
    let shape = SweepSpec::from_json(&PAPER.replace("\"orientations\": 3", "\"orientations\": \"three\""));
    assert_eq!(shape.unwrap_err().field, "orientations");
    let unknown = SweepSpec::from_json(&PAPER.replace("\"material\"", "\"materiel\""));
    assert!(unknown.unwrap_err().message.contains("materiel"));
    // The material is a built-in's name or an object: an unknown name is refused as the
    // field's, naming the built-ins.
    let tin = SweepSpec::from_json(&PAPER.replace("\"material\": \"silicate\"", "\"material\": \"tin\"")).unwrap_err();
    assert_eq!(tin.field, "material");
    assert!(tin.message.contains("must be silicate, ice or ice_gundlach2015, got \"tin\""), "{tin}");
    assert_eq!(SweepSpec::from_json(PAPER).unwrap().material, crate::provenance::Material::silicate());
    let big = PAPER.replace("\"count\": 28", "\"count\": 200").replace("\"count\": 12", "\"count\": 40");
    let errs = SweepSpec::from_json(&big).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field == "(grid)" && e.message.contains("24000")), "{errs:?}");
    // The paper's grid reaches φ 0.65, beyond what static compaction can relax.
    let sc = PAPER.replace("\"cpe\"", "\"sc\"");
    let errs = SweepSpec::from_json(&sc).unwrap().enumerate().unwrap_err();
    assert!(errs.iter().any(|e| e.field.starts_with("filling_factors[") && e.message.contains("0.516")), "{errs:?}");
    let sc_ok = sc.replace("\"to\": 0.65", "\"to\": 0.5");
    assert!(SweepSpec::from_json(&sc_ok).unwrap().enumerate().is_ok());
    let bad = PAPER.replace("\"cpe\"", "\"rbd\"");
    let e = SweepSpec::from_json(&bad).unwrap_err();
    assert!(e.field == "aggregate.kind" && e.message.contains("must be cpe, bam or sc"), "{e}");
    let e = SweepSpec::from_json(&PAPER.replace("\"orientations\": 3", "\"orientation\": \"sideways\"")).unwrap_err();
    assert!(e.field == "orientation" && e.message.contains("aligned or random"), "{e}");
}

#[test]
fn equal_recipes_have_equal_keys() {
    let e = SweepSpec::from_json(PAPER).unwrap().enumerate().unwrap();
    let c = &e.cells[5];
    assert_eq!(e.samples[&c.projectile].seed, 1);
    assert_eq!(e.samples[&c.target].seed, 2);
    let again = SweepSpec::from_json(PAPER).unwrap().enumerate().unwrap();
    assert_eq!(again.cells[5].projectile, c.projectile);
}

/// Issue 30: unequal pairs. `aggregate.target` makes the target another size (or kind)
/// at the same φ and seeds; a sweep without it is unchanged; the target's generator
/// limits are checked by name, and the cost bound counts both radii.
#[test]
fn a_target_of_its_own_size_makes_unequal_pairs() {
    let base = SweepSpec::from_json(PAPER).unwrap();
    let text = PAPER.replace(r#""diameter_um": 30 }"#, r#""diameter_um": 30, "target": { "diameter_um": 60 } }"#);
    let spec = SweepSpec::from_json(&text).unwrap();
    assert_eq!(spec.aggregate.diameters_um(), (30.0, 60.0));
    let e = spec.enumerate().unwrap();
    let c = &e.cells[0];
    let (p, t) = (&e.samples[&c.projectile], &e.samples[&c.target]);
    assert_eq!((p.diameter_um, t.diameter_um, p.seed, t.seed), (30.0, 60.0, 1, 2));
    assert_eq!(p.filling_factor, t.filling_factor);
    assert_eq!(e.cells.len(), base.enumerate().unwrap().cells.len());
    // Without a target, the same samples as before (their keys are the stored ones).
    let old = base.enumerate().unwrap();
    assert!(!serde_json::to_string(&base).unwrap().contains("target"));
    assert_eq!(e.samples[&c.projectile].key(), old.samples[&old.cells[0].projectile].key());
    // A BAM target of a CPE projectile, with its own migration (at the φ BAM center
    // reaches at 30 µm: up to about 0.51, so not the paper's 0.54–0.65).
    let bam = PAPER.replace(
        r#""diameter_um": 30 }"#,
        r#""diameter_um": 30, "target": { "kind": "bam", "migration": "center" } }"#,
    );
    let e = SweepSpec::from_json(&bam).unwrap().enumerate().expect_err("0.54–0.65 are beyond BAM center's reach");
    assert!(e.iter().all(|e| e.message.contains("out of reach of BAM with center migration")), "{e:?}");
    let bam = bam.replace(r#""to": 0.65"#, r#""to": 0.5"#);
    let e = SweepSpec::from_json(&bam).unwrap().enumerate().unwrap();
    let t = &e.samples[&e.cells[0].target];
    assert_eq!((t.method, t.migration, t.diameter_um), (Method::Bam, Migration::Center, 30.0));
    // Refused by name: the target's size, a migration of a CPE target, an unknown key.
    let refused = |target: &str| {
        let text = PAPER.replace(r#""diameter_um": 30 }"#, &format!(r#""diameter_um": 30, "target": {target} }}"#));
        match SweepSpec::from_json(&text) {
            Err(e) => vec![e],
            Ok(s) => s.enumerate().expect_err("refused"),
        }
    };
    let e = refused(r#"{ "diameter_um": 500 }"#);
    assert!(e.iter().any(|e| e.field == "aggregate.target.diameter_um" && e.message.contains("(0, 200]")), "{e:?}");
    let e = refused(r#"{ "migration": "center" }"#);
    assert!(e.iter().any(|e| e.field == "aggregate.target.migration"), "{e:?}");
    let e = refused(r#"{ "diameter": 10 }"#);
    assert!(e.iter().any(|e| e.field.starts_with("aggregate.target") && e.message.contains("unknown field")), "{e:?}");
    let e = refused(r#"{ "diameter_um": 2 }"#);
    assert_eq!(e.len(), 1, "one error for one cause: {e:?}");
    assert!(
        e[0].field == "aggregate.target.diameter_um"
            && e[0].message.contains("allowed [3.60, 200]")
            && e[0].message.ends_with("(the target)"),
        "a 2 µm CPE target holds one monomer at any φ: {e:?}"
    );
    // The cost bound: a 200 µm target makes the slowest cell's default max time
    // 4 (R1 + R2)/v + 2 µs with R2 = 100 µm, past the default step limit at 0.01 m/s.
    let slow =
        PAPER.replace(r#""diameter_um": 30 }"#, r#""diameter_um": 30, "target": { "diameter_um": 200 } }"#).replace(
            r#""kernel": { "dt_s": 3e-10, "precision": "f64" }"#,
            r#""kernel": { "dt_s": 3e-10 }, "max_steps_per_collision": 50000000"#,
        );
    let e = SweepSpec::from_json(&slow).unwrap().enumerate().expect_err("over the bound");
    let steps = (default_max_time_s_of_pair((30.0, 200.0), 0.01) / 3e-10) as u64;
    assert!(steps > 50_000_000 && (default_max_time_s(30.0, 0.01) / 3e-10) < 50_000_000.0);
    assert!(e.iter().any(|e| e.field == "velocities_m_s[0]" && e.message.contains("steps")), "{e:?}");
}

/// A range's spacing is read as `Spacing` in one place: an unknown word is refused naming
/// `….spacing` and the two that exist, absent is linear, and `refine` needs log in v.
#[test]
fn a_spacing_is_linear_or_log_by_name() {
    let text = PAPER.replace(r#""spacing": "log""#, r#""spacing": "logarithmic""#);
    let errs = SweepSpec::from_json(&text).unwrap().enumerate().expect_err("refused");
    assert!(
        errs.iter()
            .any(|e| e.field == "velocities_m_s.spacing" && e.message == r#"must be linear or log, got "logarithmic""#),
        "{errs:?}"
    );
    let linear = SweepSpec::from_json(&PAPER.replace(r#", "spacing": "log""#, "")).unwrap();
    assert_eq!(linear.velocities_m_s.spacing(), Ok(crate::Spacing::Linear));
    let v = linear.enumerate().unwrap().velocities_m_s;
    assert!((v[2] - v[1] - (v[1] - v[0])).abs() < 1e-12, "evenly spaced: {v:?}");
    assert_eq!(SweepSpec::from_json(PAPER).unwrap().velocities_m_s.spacing(), Ok(crate::Spacing::Log));
}

/// Issue 30: sizes as axes. A list or range of diameters is one size pair each (equal
/// bodies); with the target's own axis, the product; the cells carry their size pair's
/// index, each pair its own aggregates; the grid limit and the cost bound count them.
#[test]
fn diameters_as_an_axis_make_size_pairs() {
    // φ up to 0.5: what a 10 µm CPE sphere's packing allows (each size is checked).
    let spec = |aggregate: &str| {
        let text = PAPER
            .replace(r#"{ "kind": "cpe", "diameter_um": 30 }"#, aggregate)
            .replace(r#""to": 0.65"#, r#""to": 0.5"#);
        SweepSpec::from_json(&text).unwrap()
    };
    let one = spec(r#"{ "kind": "cpe", "diameter_um": 30 }"#).enumerate().unwrap();
    assert_eq!(one.size_pairs, vec![(30.0, 30.0)]);
    assert!(one.cells.iter().all(|c| c.size_index == 0));
    let equal = spec(r#"{ "kind": "cpe", "diameter_um": [10, 20, 30] }"#).enumerate().unwrap();
    assert_eq!(equal.size_pairs, vec![(10.0, 10.0), (20.0, 20.0), (30.0, 30.0)]);
    assert_eq!(equal.cells.len(), 3 * one.cells.len());
    fn of(e: &Enumerated, k: usize) -> Vec<&Cell> {
        e.cells.iter().filter(|c| c.size_index == k).collect()
    }
    let c = of(&equal, 1)[0];
    assert_eq!((equal.samples[&c.projectile].diameter_um, equal.samples[&c.target].diameter_um), (20.0, 20.0));
    assert_eq!(equal.samples.len(), 3 * one.samples.len(), "each size its own aggregates");
    // The size pairs of the largest size are the one-size sweep's, cell for cell (its
    // collisions and aggregates; only the index differs).
    let last = of(&equal, 2);
    assert_eq!(last.len(), one.cells.len());
    assert_eq!(last[5].projectile, one.cells[5].projectile);
    let product = spec(r#"{ "kind": "cpe", "diameter_um": { "from": 10, "to": 20, "count": 2 }, "target": { "diameter_um": [10, 30] } }"#)
        .enumerate()
        .unwrap();
    assert_eq!(product.size_pairs, vec![(10.0, 10.0), (10.0, 30.0), (20.0, 10.0), (20.0, 30.0)]);
    let c = of(&product, 1)[0];
    assert_eq!((product.samples[&c.projectile].diameter_um, product.samples[&c.target].diameter_um), (10.0, 30.0));
    // Refused by name: a size out of range, too many cells, and the cost bound names the
    // costliest pair.
    let errs = refused(spec(r#"{ "kind": "cpe", "diameter_um": [10, 300] }"#).enumerate());
    assert!(errs.iter().any(|e| e.field == "aggregate.diameter_um" && e.message.contains("got 300")), "{errs:?}");
    let errs = refused(spec(r#"{ "kind": "cpe", "diameter_um": { "from": 10, "to": 30, "count": 20 } }"#).enumerate());
    assert!(errs.iter().any(|e| e.field == "(grid)" && e.message.starts_with("20 size pairs")), "{errs:?}");
    let slow = PAPER
        .replace(r#"{ "kind": "cpe", "diameter_um": 30 }"#, r#"{ "kind": "cpe", "diameter_um": [30, 200] }"#)
        .replace(r#""count": 12 }"#, r#""count": 2 }"#)
        .replace(
            r#""kernel": { "dt_s": 3e-10, "precision": "f64" }"#,
            r#""kernel": { "dt_s": 3e-10 }, "max_steps_per_collision": 50000000"#,
        );
    let errs = refused(SweepSpec::from_json(&slow).unwrap().enumerate());
    assert!(errs.iter().any(|e| e.message.contains("(size pair 200 on 200 µm)")), "{errs:?}");
}

/// The errors of a spec that must be refused (its collisions counted, not printed, if not).
fn refused(r: Result<Enumerated, Vec<FieldError>>) -> Vec<FieldError> {
    match r {
        Err(e) => e,
        Ok(e) => panic!("accepted: {} collisions", e.cells.len()),
    }
}

/// Issue 30: an adaptive sweep over sizes refines each size pair on its own tree over
/// the same grid: the coarse grid once per pair (each with its pair's aggregates), a
/// refined cell of a pair is that pair's, and the budget is the sweep's, all pairs'.
#[test]
fn an_adaptive_sweep_over_sizes_has_a_coarse_grid_per_size_pair() {
    let text = r#"{ "name": "a", "aggregate": { "kind": "cpe", "diameter_um": [6, 10] },
      "filling_factors": { "from": 0.25, "to": 0.45, "count": 2 },
      "velocities_m_s": { "from": 0.1, "to": 10, "count": 3, "spacing": "log" },
      "orientation": "aligned", "refine": { "levels": 2 } }"#;
    let s = SweepSpec::from_json(text).unwrap();
    let e = s.enumerate().unwrap();
    let g = e.refine.unwrap();
    assert_eq!(e.size_pairs, vec![(6.0, 6.0), (10.0, 10.0)]);
    assert_eq!(e.cells.len(), 2 * 2 * 3);
    for (k, d) in [(0, 6.0), (1, 10.0)] {
        let of: Vec<_> = e.cells.iter().filter(|c| c.size_index == k).collect();
        assert_eq!(of.len(), 6, "size pair {k}");
        assert!(of.iter().all(|c| c.level == 0 && e.samples[&c.projectile].diameter_um == d), "size pair {k}");
    }
    // The same coarse cell of both pairs: the same φ and v bits, other aggregates.
    let (a, b) = (&e.cells[4], &e.cells[6 + 4]);
    assert_eq!(
        (a.phi_index, a.v_index, a.filling_factor.to_bits()),
        (b.phi_index, b.v_index, b.filling_factor.to_bits())
    );
    assert_ne!(a.projectile, b.projectile);
    let child = crate::refine::CellId { level: 1, i: 1, j: 2 };
    let mut samples = BTreeMap::new();
    let kids = s.refined_cell(&g, (1, e.size_pairs[1]), child, &e.impact_parameters, &mut samples);
    assert_eq!(kids.len(), 1);
    assert_eq!((kids[0].size_index, kids[0].level, kids[0].phi_index, kids[0].v_index), (1, 1, 2, 4));
    assert_eq!(samples[&kids[0].projectile].diameter_um, 10.0);
    // The budget must cover every pair's coarse grid (12 collisions here).
    let short = text.replace(r#""levels": 2 }"#, r#""levels": 2, "budget": 8 }"#);
    let errs = refused(SweepSpec::from_json(&short).unwrap().enumerate());
    assert!(errs.iter().any(|e| e.field == "refine.budget" && e.message.contains("coarse grid's 12")), "{errs:?}");
}

/// Issue 37: a repeated axis value (it ran the same collisions twice) and a tolerance
/// below the f64 ledger's round-off floor are refused by name, the bound stated.
#[test]
fn repeated_axis_values_and_an_unreachable_tolerance_are_refused_by_name() {
    let spec = |extra: &str| {
        format!(
            r#"{{ "name": "t", "aggregate": {{ "kind": "cpe", "diameter_um": [6, 8, 6] }},
               "filling_factors": [0.35, 0.35], "velocities_m_s": [1, 2, 1], "orientation": "aligned"{extra} }}"#
        )
    };
    let errs = refused(SweepSpec::from_json(&spec("")).unwrap().enumerate());
    for (field, says) in [
        ("filling_factors[1]", "0.35 repeats filling_factors[0]"),
        ("velocities_m_s[2]", "1 repeats velocities_m_s[0]"),
        ("aggregate.diameter_um[2]", "6 repeats aggregate.diameter_um[0]"),
    ] {
        assert!(errs.iter().any(|e| e.field == field && e.message.starts_with(says)), "{field}: {errs:?}");
    }
    let tiny = r#"{ "name": "t", "aggregate": { "kind": "cpe", "diameter_um": 6 }, "filling_factors": [0.35],
        "velocities_m_s": [1], "orientation": "aligned", "kernel": { "energy_tolerance": 1e-300 } }"#;
    let errs = refused(SweepSpec::from_json(tiny).unwrap().enumerate());
    assert!(errs.iter().any(|e| e.field == "kernel.energy_tolerance" && e.message.contains("[1e-8, 1]")), "{errs:?}");
    assert!(crate::accuracy::tolerance_in_range(1e-8) && !crate::accuracy::tolerance_in_range(9e-9));
}

/// Issue 37: an aggregate whose build costs weeks of a core is refused at submission by
/// the generator's cost model, naming the field and the estimate; the paper's sizes
/// pass.
#[test]
fn an_aggregate_too_costly_to_build_is_refused_with_its_estimate() {
    let spec = |kind: &str, d: f64, phi: f64| {
        format!(
            r#"{{ "name": "t", "aggregate": {{ "kind": "{kind}", "diameter_um": {d} }}, "filling_factors": [{phi}],
               "velocities_m_s": [1], "orientation": "aligned", "max_time_s": 1e-8 }}"#
        )
    };
    let errs = refused(SweepSpec::from_json(&spec("sc", 200.0, 0.3)).unwrap().enumerate());
    let e = errs.iter().find(|e| e.field == "aggregate.diameter_um").expect("refused by the build's cost");
    assert!(e.message.contains("core-hours") && e.message.contains("at most 1000 a build"), "{e:?}");
    // The paper's 30 µm SC and a 200 µm CPE or BAM build within the bound.
    let h = |m, d, p| crate::limits::build_core_s(crate::limits::Grain::silicate(), m, d, p) / 3600.0;
    assert!((3.0..12.0).contains(&h(crate::Method::Sc, 30.0, 0.55)), "{}", h(crate::Method::Sc, 30.0, 0.55));
    assert!(h(crate::Method::Cpe, 200.0, 0.5) < 0.1);
    assert!(h(crate::Method::Bam, 200.0, 0.3) < crate::limits::MAX_AGGREGATE_BUILD_CORE_HOURS);
    for (kind, d, phi) in [("sc", 30.0, 0.3), ("cpe", 200.0, 0.3)] {
        assert!(SweepSpec::from_json(&spec(kind, d, phi)).unwrap().enumerate().is_ok(), "{kind} {d}");
    }
    // Every model lies above what BENCHMARKS.md measured (s, one core).
    for (m, d, phi, measured) in [
        (crate::Method::Cpe, 60.0, 0.5, 0.147),
        (crate::Method::Bam, 60.0, 0.5, 7.154),
        (crate::Method::Sc, 6.0, 0.3, 17.0),
        (crate::Method::Sc, 6.0, 0.5, 30.0),
        (crate::Method::Sc, 10.0, 0.35, 81.0),
    ] {
        assert!(
            crate::limits::build_core_s(crate::limits::Grain::silicate(), m, d, phi) >= measured,
            "{m} {d} µm φ {phi}"
        );
    }
}

/// Issue 37: a BAM target out of its migration's reach is refused at submission (it
/// failed only when the job ran), naming the range; one inside passes.
#[test]
fn a_bam_target_out_of_reach_of_its_migration_is_refused() {
    let spec = |migration: &str, phi: f64| {
        format!(
            r#"{{ "name": "t", "aggregate": {{ "kind": "bam", "diameter_um": 30, "migration": "{migration}" }},
               "filling_factors": [{phi}], "velocities_m_s": [1], "orientation": "aligned", "max_time_s": 1e-8 }}"#
        )
    };
    let errs = refused(SweepSpec::from_json(&spec("shortest", 0.45)).unwrap().enumerate());
    let e = errs.iter().find(|e| e.field == "filling_factors[0]").expect("refused by reach");
    assert!(
        e.message.contains("out of reach of BAM with shortest migration") && e.message.contains("[0.082, 0.294]"),
        "{e:?}"
    );
    // Center migration reaches it (the paper's BAM2 center at 30 µm: φ ≈ 0.5).
    assert!(SweepSpec::from_json(&spec("center", 0.45)).unwrap().enumerate().is_ok());
    // Sparser than ballistic aggregation reaches.
    assert!(SweepSpec::from_json(&spec("center", 0.04)).unwrap().enumerate().is_err());
    // Between two measured diameters, the wider range of the two.
    let (lo, hi) = crate::limits::bam_reach(
        crate::limits::Grain::silicate(),
        crate::Migration::Center,
        crate::PhiDefinition::Outer,
        15.0,
    );
    assert_eq!((lo, hi), (0.088, 0.488));
}

/// Issue 43: a CPE too small to hold two monomers is refused on its diameter with the
/// smallest that does (it said "allowed [1.5000, 1.0000]", an empty range, on φ).
#[test]
fn a_cpe_too_small_for_two_monomers_is_refused_on_its_diameter() {
    let spec = |d: f64| {
        SweepSpec::from_json(
            &serde_json::json!({"name": "t", "aggregate": {"kind": "cpe", "diameter_um": d},
                "filling_factors": [0.3], "velocities_m_s": [1.0]})
            .to_string(),
        )
        .unwrap()
    };
    let e = spec(3.0).enumerate().unwrap_err();
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].field, "aggregate.diameter_um", "{e:?}");
    assert!(
        e[0].message.contains("holds 1 silicate monomer(s)") && e[0].message.contains("allowed [3.60, 200]"),
        "{e:?}"
    );
    // Just above the smallest size with two monomers, φ is what limits.
    let g = crate::limits::Grain::silicate();
    let two = crate::limits::cpe_smallest_pair_diameter_um(g);
    assert!(crate::limits::cpe_full_count(g, two + 1e-6) >= 2 && crate::limits::cpe_full_count(g, two - 1e-6) < 2);
    let above = spec(3.7).enumerate().err().unwrap_or_default();
    assert!(above.iter().all(|e| e.field != "aggregate.diameter_um"), "{above:?}");
}

/// Issue 43: velocities that read as cm/s are queued with a warning naming the axis;
/// a diameter in metres is refused with the µm it meant.
#[test]
fn unit_slips_are_named() {
    let spec = |aggregate: serde_json::Value, v: serde_json::Value| {
        SweepSpec::from_json(
            &serde_json::json!({"name": "t", "aggregate": aggregate, "filling_factors": [0.3], "velocities_m_s": v})
                .to_string(),
        )
        .unwrap()
    };
    let cpe = serde_json::json!({"kind": "cpe", "diameter_um": 10});
    let w = spec(cpe.clone(), serde_json::json!([100, 300, 1000])).enumerate().unwrap().warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert_eq!(w[0].field, "velocities_m_s");
    assert!(w[0].message.contains("did you mean cm/s") && w[0].message.contains("is 1 m/s"), "{w:?}");
    assert!(spec(cpe, serde_json::json!([1, 300])).enumerate().unwrap().warnings().is_empty(), "one plausible speed");
    let e = spec(serde_json::json!({"kind": "bam", "diameter_um": 3e-5}), serde_json::json!([1])).enumerate();
    let e = e.unwrap_err();
    assert!(e.iter().any(|e| e.field == "aggregate.diameter_um" && e.message.contains("did you mean 30 µm")), "{e:?}");
}

/// Issue 42: a sweep of ice runs with ice's limits: its CPE packing (0.1 µm monomers: a
/// 2 µm aggregate of ~540 monomers), its step limit and default step, its own radius in
/// every recipe, and the refusals name ice's bounds. A material object is taken, checked
/// field by field, and one under a built-in's name that differs from it is refused.
#[test]
fn a_sweep_runs_in_its_material() {
    use crate::provenance::Material;
    let spec = |material: serde_json::Value, d: f64, phis: Vec<f64>, extra: serde_json::Value| {
        let mut v = serde_json::json!({"name": "ice", "aggregate": {"kind": "cpe", "diameter_um": d},
            "filling_factors": phis, "velocities_m_s": [10.0, 40.0], "material": material});
        for (k, x) in extra.as_object().unwrap() {
            v[k] = x.clone();
        }
        SweepSpec::from_json(&v.to_string())
    };
    let ice = spec("ice".into(), 2.0, vec![0.3, 0.5], serde_json::json!({})).unwrap();
    assert_eq!(ice.material, Material::ice());
    let en = ice.enumerate().unwrap();
    assert!(en.samples.values().all(|r| r.material == Material::ice()));
    let g = ice.grain();
    let n = crate::limits::cpe_full_count(g, 2.0);
    assert!((400..700).contains(&n), "{n} monomers in a 2 µm ice CPE (a 12 µm silicate one has 527)");
    // Written back as its name; the resolved spec's default step is ice's.
    let back = serde_json::to_value(&ice).unwrap();
    assert_eq!(back["material"], "ice");
    let resolved = ice.resolved(&en);
    let max_dt = resolved["kernel"]["dt_s"]["max_dt_s"].as_f64().unwrap();
    assert!((max_dt - 5.54e-11).abs() < 0.01e-11, "{max_dt}");
    // A silicate step is beyond ice's limit: refused with ice's.
    let e = spec("ice".into(), 2.0, vec![0.3], serde_json::json!({"kernel": {"dt_s": 3e-10}}))
        .unwrap()
        .enumerate()
        .unwrap_err();
    assert!(
        e.iter().any(|e| e.field == "kernel.dt_s" && e.message.contains("7.2") && e.message.contains("ice's")),
        "{e:?}"
    );
    // Sizes are ice's: 2 µm of silicate holds no two monomers, of ice it is a sweep;
    // 0.5 µm of ice is below ice's smallest CPE pair (0.598 µm).
    let si = spec("silicate".into(), 2.0, vec![0.3], serde_json::json!({})).unwrap().enumerate().unwrap_err();
    assert!(si.iter().any(|e| e.field == "aggregate.diameter_um" && e.message.contains("allowed [3.60")), "{si:?}");
    let small = spec("ice".into(), 0.5, vec![0.3], serde_json::json!({})).unwrap().enumerate().unwrap_err();
    assert!(
        small.iter().any(|e| e.message.contains("ice monomer(s)") && e.message.contains("allowed [0.60")),
        "{small:?}"
    );
    // A material object: a variant of ice under its own name runs; one under ice's
    // name with other data is refused; a field out of range is named.
    let mut own = serde_json::to_value(Material::ice()).unwrap();
    own["name"] = "ice_soft".into();
    own["surface_energy_j_m2"] = 0.19.into();
    let custom = spec(own.clone(), 2.0, vec![0.3], serde_json::json!({})).unwrap();
    assert_eq!(custom.material.surface_energy_j_m2, 0.19);
    assert!(custom.enumerate().is_ok());
    assert_eq!(serde_json::to_value(&custom).unwrap()["material"]["name"], "ice_soft");
    own["name"] = "ice".into();
    let e = spec(own.clone(), 2.0, vec![0.3], serde_json::json!({})).unwrap().enumerate().unwrap_err();
    assert!(e.iter().any(|e| e.field == "material.name" && e.message.contains("built-in ice")), "{e:?}");
    own["name"] = "ice_bad".into();
    own["poisson_ratio"] = 0.7.into();
    let e = spec(own, 2.0, vec![0.3], serde_json::json!({})).unwrap().enumerate().unwrap_err();
    assert!(e.iter().any(|e| e.field == "material.poisson_ratio"), "{e:?}");
    let e = spec(serde_json::json!(3), 2.0, vec![0.3], serde_json::json!({})).unwrap_err();
    assert!(e.field == "material" && e.message.contains("a material name"), "{e}");
}
