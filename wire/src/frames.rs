//! Frames of a collision: a few moments of it (at the start, at touch, at the ledger's
//! turning point, at the end, and optionally evenly spaced ones between) as positions,
//! velocities, the contacts and each monomer's fragment. The worker keeps them as an
//! artifact beside the ledger; the page draws them in 3D, and `bouncemap export` and
//! `GET /api/v1/jobs/{id}/frames.extxyz` write them for viewers:
//!
//! - extended XYZ (OVITO, ASE): one block per frame, a `Properties=` header naming every
//!   column (`species pos velo radius fragment contacts origin`);
//! - legacy VTK polydata (ParaView): points, a vertex each, the contacts as lines, and
//!   the same per-point data.
//!
//! The artifact is gzip-compressed JSON (`Frames`). Frames are for looking at: positions
//! are kept to 1e-6 µm and velocities to 1e-7 m/s; the exact state of a cell is its
//! checkpoint or a `bouncemap reproduce` run.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io::{Read, Write};

/// The artifact format's version.
pub const FRAMES_VERSION: u32 = 1;
/// Most frames a collision may keep (the sweep's `frames`).
pub const MAX_FRAMES: u32 = 64;
/// The frames a collision keeps unless the sweep says otherwise: start, touch, the
/// turning point and the end.
pub const DEFAULT_FRAMES: u32 = 4;
/// Largest decompressed artifact, whatever it declares: 4 GiB (a 100 µm pair, ~6·10⁵
/// monomers, with its default 4 frames is ~0.3 GB; with 64 frames it would not fit, and
/// a sweep asking for them should keep fewer).
pub const MAX_DECODED_BYTES: u64 = 4 << 30;
/// What one monomer of one frame may take as JSON: a position and a velocity (three
/// numbers of at most ~25 characters each), a fragment id and its share of the contacts
/// (at most 6 per monomer, `[i, j]` of two indices) — under 400 bytes, with room.
pub const MAX_BYTES_PER_MONOMER_FRAME: u64 = 512;
/// And one frame's own fields, and the document's.
pub const MAX_BYTES_PER_FRAME: u64 = 1 << 10;
/// Most contacts a frame may list per monomer (a close packing has 12 neighbours: 6
/// contacts per monomer).
pub const MAX_CONTACTS_PER_MONOMER: usize = 6;
/// Largest |coordinate| (µm): 10 m — a fragment at 1000 m/s for 10 ms.
pub const MAX_COORDINATE_UM: f64 = 1e7;

/// Å in a µm (extended XYZ positions, for ASE and OVITO).
const ANGSTROM_PER_UM: f64 = 1e4;
/// Å/fs in a m/s (OVITO's velocities).
const ANGSTROM_PER_FS_PER_M_S: f64 = 1e-5;
/// The atomic mass unit (kg; CODATA 2018).
const AMU_KG: f64 = 1.660_539_066_60e-27;
/// A velocity of 1 m/s in ASE's unit, Å over ASE's time unit Å √(amu/eV) ≈ 1.018e-14 s:
/// 1e10 Å/s × 1.018e-14 s (eV = 1.602176634e-19 J, exact; ASE's `units.m / units.s`).
const ASE_VELOCITY_PER_M_S: f64 = 1.018_050_571_4e-4;

/// A collision's frames: the monomer radius, how many monomers came from the projectile
/// (the first ones; the rest are the target's) and the frames in time order.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Frames {
    pub version: u32,
    pub radius_m: f64,
    pub monomers: usize,
    /// The first this many monomers are the projectile's (origin 0), the rest the
    /// target's (origin 1). Absent for a single body.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub projectile_monomers: Option<usize>,
    /// The monomers' density (kg/m³) where the material is not silicate (absent:
    /// silicate's 2650, as in every file written before materials travelled): the
    /// masses of exports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub density_kg_m3: Option<f64>,
    pub frames: Vec<Frame>,
}

/// One moment: `label` says which (`start`, `touch`, `turning`, `end`, `t`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Frame {
    pub label: String,
    pub step: u64,
    pub time_s: f64,
    /// Positions (µm).
    pub positions_um: Vec<[f64; 3]>,
    /// Velocities (m/s); absent for an aggregate at rest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocities_m_s: Option<Vec<[f64; 3]>>,
    /// Each monomer's fragment: the connected component of the contact graph, numbered
    /// from 0 by the lowest monomer index in it.
    pub fragment: Vec<u32>,
    /// Contacts (i < j).
    pub contacts: Vec<[u32; 2]>,
}

/// `x` to the nearest 1/`per`: an integer over a power of ten is the double nearest the
/// decimal, so it prints short.
fn round_to(x: f64, per: f64) -> f64 {
    (x * per).round() / per
}

impl Frame {
    /// A frame of positions (m), velocities (m/s) and contacts; computes the fragments.
    pub fn new(
        label: &str,
        step: u64,
        time_s: f64,
        positions_m: impl ExactSizeIterator<Item = [f64; 3]>,
        velocities_m_s: Option<Vec<[f64; 3]>>,
        contacts: impl Iterator<Item = (usize, usize)>,
    ) -> Frame {
        let positions_um: Vec<[f64; 3]> = positions_m.map(|p| p.map(|x| round_to(x * 1e6, 1e6))).collect();
        let contacts: Vec<[u32; 2]> =
            contacts.map(|(i, j)| if i < j { [i as u32, j as u32] } else { [j as u32, i as u32] }).collect();
        let fragment = fragments(positions_um.len(), &contacts);
        let velocities_m_s = velocities_m_s.map(|v| v.into_iter().map(|p| p.map(|x| round_to(x, 1e7))).collect());
        Frame { label: label.to_string(), step, time_s, positions_um, velocities_m_s, fragment, contacts }
    }

    /// How many fragments the frame has.
    pub fn fragment_count(&self) -> usize {
        self.fragment.iter().map(|&f| f as usize + 1).max().unwrap_or(0)
    }

    fn contact_counts(&self) -> Vec<u32> {
        let mut c = vec![0u32; self.positions_um.len()];
        for [i, j] in &self.contacts {
            c[*i as usize] += 1;
            c[*j as usize] += 1;
        }
        c
    }
}

/// Connected components of the contact graph, numbered by their lowest member.
fn fragments(n: usize, contacts: &[[u32; 2]]) -> Vec<u32> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for [i, j] in contacts {
        let (a, b) = (find(&mut parent, *i as usize), find(&mut parent, *j as usize));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    let mut id = vec![u32::MAX; n];
    let mut next = 0u32;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let r = find(&mut parent, k);
        if id[r] == u32::MAX {
            id[r] = next;
            next += 1;
        }
        out.push(id[r]);
    }
    out
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FramesError {
    #[error("frames artifact: not gzip-compressed JSON ({0})")]
    Encoding(String),
    #[error("frames artifact: {0}")]
    Invalid(String),
}

impl Frames {
    /// Frames of one body (`projectile_monomers` absent) or of a collision.
    pub fn new(radius_m: f64, monomers: usize, projectile_monomers: Option<usize>, frames: Vec<Frame>) -> Frames {
        Frames { version: FRAMES_VERSION, radius_m, monomers, projectile_monomers, density_kg_m3: None, frames }
    }

    /// The frames of monomers of `material` (its density recorded where it is not silicate's).
    pub fn of_material(mut self, material: &crate::provenance::Material) -> Frames {
        self.density_kg_m3 = (!material.is_silicate()).then_some(material.density_kg_m3);
        self
    }

    /// Each monomer's body of origin (0 projectile, 1 target), for a collision.
    pub fn origin(&self) -> Option<Vec<u8>> {
        self.projectile_monomers.map(|p| (0..self.monomers).map(|k| u8::from(k >= p)).collect())
    }

    /// The shapes and ranges a reader relies on.
    pub fn validate(&self) -> Result<(), FramesError> {
        let bad = |m: String| Err(FramesError::Invalid(m));
        if self.version != FRAMES_VERSION {
            return bad(format!("version {} (this build reads {FRAMES_VERSION})", self.version));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return bad(format!("radius_m must be positive, got {}", self.radius_m));
        }
        if self.frames.len() > MAX_FRAMES as usize {
            return bad(format!("{} frames, at most {MAX_FRAMES}", self.frames.len()));
        }
        if let Some(p) = self.projectile_monomers.filter(|p| *p > self.monomers) {
            return bad(format!("projectile_monomers {p} exceeds monomers {}", self.monomers));
        }
        if self.frames.is_empty() {
            return bad("no frames".into());
        }
        let max_monomers = crate::aggfile::MAX_MONOMERS as usize;
        if self.monomers == 0 || self.monomers > max_monomers {
            return bad(format!("monomers must lie in [1, {max_monomers}], got {}", self.monomers));
        }
        let n = self.monomers;
        for (k, f) in self.frames.iter().enumerate() {
            let at = |m: String| FramesError::Invalid(format!("frames[{k}] ({}): {m}", f.label));
            if f.label.is_empty()
                || f.label.len() > 32
                || !f.label.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            {
                return Err(at("label: 1–32 ASCII letters, digits or _".into()));
            }
            if !(f.time_s.is_finite() && f.time_s >= 0.0) {
                return Err(at(format!("time_s must be ≥ 0, got {}", f.time_s)));
            }
            if f.positions_um.len() != n || f.fragment.len() != n {
                return Err(at(format!(
                    "{} positions and {} fragment ids for {n} monomers",
                    f.positions_um.len(),
                    f.fragment.len()
                )));
            }
            if f.velocities_m_s.as_ref().is_some_and(|v| v.len() != n) {
                return Err(at(format!("velocities for {n} monomers expected")));
            }
            let finite = |v: &[[f64; 3]]| v.iter().flatten().all(|x| x.is_finite());
            if !finite(&f.positions_um) || f.velocities_m_s.as_deref().is_some_and(|v| !finite(v)) {
                return Err(at("a position or velocity is not finite".into()));
            }
            if let Some(x) = f.positions_um.iter().flatten().find(|x| x.abs() > MAX_COORDINATE_UM) {
                return Err(at(format!("a position of {x:e} µm: at most {MAX_COORDINATE_UM:e} µm from the origin")));
            }
            if let Some(x) = f.velocities_m_s.iter().flatten().flatten().find(|x| x.abs() > 1e5) {
                return Err(at(format!("a velocity of {x:e} m/s: at most 1e5 m/s")));
            }
            if let Some([i, j]) = f.contacts.iter().find(|[i, j]| i >= j || *j as usize >= n) {
                return Err(at(format!("contact ({i}, {j}): need i < j < {n}")));
            }
            if f.contacts.len() > MAX_CONTACTS_PER_MONOMER * n {
                return Err(at(format!(
                    "{} contacts for {n} monomers: at most {MAX_CONTACTS_PER_MONOMER} per monomer",
                    f.contacts.len()
                )));
            }
            let mut sorted = f.contacts.clone();
            sorted.sort_unstable();
            if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
                return Err(at(format!("contact ({}, {}) listed twice", w[0][0], w[0][1])));
            }
            if f.fragment != fragments(n, &f.contacts) {
                return Err(at("fragment ids are not the contact graph's components".into()));
            }
        }
        if let Some(k) = self.frames.windows(2).position(|w| w[1].step < w[0].step || w[1].time_s < w[0].time_s) {
            return bad(format!("frames[{}] is earlier than frames[{k}]", k + 1));
        }
        Ok(())
    }

    /// The artifact bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        serde_json::to_writer(&mut gz, self).expect("frames serialise");
        gz.flush().expect("writing to memory");
        gz.finish().expect("writing to memory")
    }

    /// The most bytes this document's JSON may take: what its declared frames and
    /// monomers need (`MAX_BYTES_PER_MONOMER_FRAME`, `MAX_BYTES_PER_FRAME`).
    pub fn decoded_budget(&self) -> u64 {
        let frames = self.frames.len() as u64;
        MAX_BYTES_PER_FRAME + frames * (MAX_BYTES_PER_FRAME + self.monomers as u64 * MAX_BYTES_PER_MONOMER_FRAME)
    }

    /// Read and validate an artifact: parsed as it is decompressed (the text is never
    /// held), at most `MAX_DECODED_BYTES`, nothing after the document but a line end,
    /// and no more bytes than its own frames and monomers need (`decoded_budget`): a
    /// valid document padded with a gigabyte of spaces compressed to a megabyte.
    pub fn decode(r: impl Read) -> Result<Frames, FramesError> {
        struct Counted<R> {
            inner: R,
            n: u64,
        }
        impl<R: Read> Read for Counted<R> {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                let k = self.inner.read(buf)?;
                self.n += k as u64;
                Ok(k)
            }
        }
        let gz = std::io::BufReader::new(flate2::read::GzDecoder::new(r).take(MAX_DECODED_BYTES + 1));
        let mut counted = Counted { inner: gz, n: 0 };
        let f = {
            let mut de = serde_json::Deserializer::from_reader(&mut counted);
            Frames::deserialize(&mut de).map_err(|e| FramesError::Encoding(e.to_string()))?
        };
        let mut rest = Vec::new();
        (&mut counted).take(3).read_to_end(&mut rest).map_err(|e| FramesError::Encoding(e.to_string()))?;
        if rest.len() > 2 || !rest.iter().all(|b| b.is_ascii_whitespace()) {
            return Err(FramesError::Invalid("bytes after the document (at most a line end may follow)".into()));
        }
        if counted.n > MAX_DECODED_BYTES {
            return Err(FramesError::Invalid(format!("more than {MAX_DECODED_BYTES} bytes decompressed")));
        }
        f.validate()?;
        if counted.n > f.decoded_budget() {
            return Err(FramesError::Invalid(format!(
                "{} bytes decompressed for {} frames of {} monomers, which need at most {} (padding?)",
                counted.n,
                f.frames.len(),
                f.monomers,
                f.decoded_budget()
            )));
        }
        Ok(f)
    }

    /// All frames as one extended-XYZ file (one block per frame: OVITO and ASE read it
    /// as a trajectory), in the units those tools assume (issue 31): positions and
    /// radii in Å, `velo` in Å/fs (OVITO's Velocity), `masses` in amu and `momenta` in
    /// ASE's units (amu · Å / (Å √(amu/eV))), so that ASE's `get_masses()` and
    /// `get_velocities()` are the monomers'; the species stays "Si" (a colour in the
    /// viewers; the masses column, not the element, gives the mass). The comment line
    /// names every unit.
    pub fn to_extxyz(&self, comment: &str) -> String {
        let mut s = String::new();
        for f in &self.frames {
            self.extxyz_frame(&mut s, f, comment);
        }
        s
    }

    fn extxyz_frame(&self, s: &mut String, f: &Frame, comment: &str) {
        let origin = self.origin();
        let count = f.contact_counts();
        let mut props =
            String::from("species:S:1:pos:R:3:velo:R:3:masses:R:1:momenta:R:3:radius:R:1:fragment:I:1:contacts:I:1");
        if origin.is_some() {
            props.push_str(":origin:I:1");
        }
        let mass_amu = self.monomer_mass_kg() / AMU_KG;
        let _ = writeln!(
            s,
            "{}\nProperties={props} Time={:e} Step={} frame={} time_unit=s \
             units=\"pos:Angstrom radius:Angstrom velo:Angstrom/fs masses:amu momenta:ASE\" pbc=\"F F F\" comment=\"{}\"",
            f.positions_um.len(),
            f.time_s,
            f.step,
            f.label,
            comment.replace('"', "'").replace('\n', " ")
        );
        for (k, p) in f.positions_um.iter().enumerate() {
            let v = f.velocities_m_s.as_ref().map(|v| v[k]).unwrap_or([0.0; 3]);
            let a = p.map(|x| x * ANGSTROM_PER_UM);
            let fs = v.map(|x| x * ANGSTROM_PER_FS_PER_M_S);
            let mom = v.map(|x| x * ASE_VELOCITY_PER_M_S * mass_amu);
            let _ = write!(
                s,
                "Si {} {} {} {} {} {} {} {} {} {} {} {} {}",
                a[0],
                a[1],
                a[2],
                fs[0],
                fs[1],
                fs[2],
                mass_amu,
                mom[0],
                mom[1],
                mom[2],
                self.radius_m * 1e10,
                f.fragment[k],
                count[k]
            );
            if let Some(o) = &origin {
                let _ = write!(s, " {}", o[k]);
            }
            s.push('\n');
        }
    }

    /// A monomer's mass (kg), 4/3 π r³ ρ (ρ silicate's where none is recorded).
    pub fn monomer_mass_kg(&self) -> f64 {
        let density = self.density_kg_m3.unwrap_or(crate::provenance::Material::silicate().density_kg_m3);
        4.0 / 3.0 * std::f64::consts::PI * self.radius_m.powi(3) * density
    }

    /// One frame as legacy VTK polydata (ASCII): points in µm, a vertex per monomer, a
    /// line per contact, and per point the radius (µm), fragment, contact count, origin
    /// and velocity (m/s); the header line names the units (VTK has no unit field).
    pub fn to_vtk(&self, frame: usize, title: &str) -> String {
        let f = &self.frames[frame];
        let n = f.positions_um.len();
        let count = f.contact_counts();
        let mut s = format!(
            "# vtk DataFile Version 3.0\n{} ({} at t = {:e} s; units: points and radius_um µm, velocity_m_s m/s)\nASCII\nDATASET POLYDATA\nPOINTS {n} double\n",
            title.replace('\n', " "),
            f.label,
            f.time_s
        );
        for p in &f.positions_um {
            let _ = writeln!(s, "{} {} {}", p[0], p[1], p[2]);
        }
        let _ = writeln!(s, "VERTICES {n} {}", 2 * n);
        for k in 0..n {
            let _ = writeln!(s, "1 {k}");
        }
        let m = f.contacts.len();
        let _ = writeln!(s, "LINES {m} {}", 3 * m);
        for [i, j] in &f.contacts {
            let _ = writeln!(s, "2 {i} {j}");
        }
        let _ = writeln!(s, "POINT_DATA {n}");
        let _ = writeln!(s, "SCALARS radius_um double 1\nLOOKUP_TABLE default");
        for _ in 0..n {
            let _ = writeln!(s, "{}", self.radius_m * 1e6);
        }
        let mut scalars = |name: &str, values: &mut dyn Iterator<Item = u32>| {
            let _ = writeln!(s, "SCALARS {name} int 1\nLOOKUP_TABLE default");
            for v in values {
                let _ = writeln!(s, "{v}");
            }
        };
        scalars("fragment", &mut f.fragment.iter().copied());
        scalars("contacts", &mut count.iter().copied());
        if let Some(o) = self.origin() {
            scalars("origin", &mut o.iter().map(|&x| x as u32));
        }
        let _ = writeln!(s, "VECTORS velocity_m_s double");
        for k in 0..n {
            let v = f.velocities_m_s.as_ref().map(|v| v[k]).unwrap_or([0.0; 3]);
            let _ = writeln!(s, "{} {} {}", v[0], v[1], v[2]);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_pairs() -> Frames {
        let pos = [[0.0, 0.0, 0.0], [1.2e-6, 0.0, 0.0], [5e-6, 0.0, 0.0], [6.2e-6, 0.0, 0.0]];
        let a = Frame::new(
            "touch",
            10,
            1e-6,
            pos.into_iter(),
            Some(vec![[1.0, 0.0, 0.0]; 4]),
            [(1, 0), (2, 3)].into_iter(),
        );
        let b = Frame::new(
            "end",
            20,
            2e-6,
            pos.into_iter(),
            Some(vec![[0.5, 0.0, 0.0]; 4]),
            [(0, 1), (1, 2), (2, 3)].into_iter(),
        );
        Frames::new(0.6e-6, 4, Some(2), vec![a, b])
    }

    /// Both formats read back by their rules: every extxyz line has the columns its
    /// `Properties=` header names, the fragment column is the contact graph's
    /// components; the VTK sections have the counts their headers state.
    #[test]
    fn both_formats_read_back_by_their_rules() {
        let f = two_pairs();
        let x = f.to_extxyz("two \"pairs\"");
        let lines: Vec<&str> = x.lines().collect();
        assert_eq!(lines.len(), 2 * (2 + 4), "two blocks of a count, a header and four atoms");
        for block in lines.chunks(6) {
            assert_eq!(block[0], "4");
            let props = block[1].split_whitespace().find_map(|t| t.strip_prefix("Properties=")).unwrap();
            let fields: Vec<&str> = props.split(':').collect();
            let columns: usize = fields.chunks(3).map(|c| c[2].parse::<usize>().unwrap()).sum();
            assert_eq!(columns, 15);
            for l in &block[2..] {
                assert_eq!(l.split_whitespace().count(), columns, "{l}");
            }
        }
        let frag = 12; // species 1 + pos 3 + velo 3 + masses 1 + momenta 3 + radius 1
        let ids =
            |b: &[&str]| b[2..].iter().map(|l| l.split_whitespace().nth(frag).unwrap().to_string()).collect::<Vec<_>>();
        assert_eq!(ids(&lines[..6]), ["0", "0", "1", "1"]);
        assert_eq!(ids(&lines[6..]), ["0", "0", "0", "0"]);
        assert!(lines[1].contains("frame=touch") && lines[7].contains("frame=end"));
        assert!(lines[1].contains("comment=\"two 'pairs'\""));
        // Issue 31: in ASE's and OVITO's units: 1.2 µm is 12000 Å, 1 m/s 1e-5 Å/fs, a
        // 0.6 µm silicate monomer 1.444e12 amu, the radius 6000 Å.
        let atom: Vec<f64> = lines[3].split_whitespace().skip(1).map(|t| t.parse().unwrap()).collect();
        assert_eq!(atom[0], 12000.0);
        assert!((atom[3] - 1e-5).abs() < 1e-18, "{atom:?}");
        let amu = 4.0 / 3.0 * std::f64::consts::PI * 0.6e-6f64.powi(3) * 2650.0 / 1.66053906660e-27;
        assert!((atom[6] / amu - 1.0).abs() < 1e-12 && (atom[6] / 1.444e12 - 1.0).abs() < 1e-3, "{atom:?}");
        assert!((atom[7] / (amu * 1.0180505714e-4) - 1.0).abs() < 1e-12, "momenta: {atom:?}");
        assert_eq!(atom[10], 6000.0);
        assert!(lines[1].contains("units=\"pos:Angstrom radius:Angstrom velo:Angstrom/fs masses:amu momenta:ASE\""));
        let v = f.to_vtk(0, "t");
        assert!(v.starts_with(
            "# vtk DataFile Version 3.0\nt (touch at t = 1e-6 s; units: points and radius_um µm, velocity_m_s m/s)\n\
             ASCII\nDATASET POLYDATA\nPOINTS 4 double\n"
        ));
        assert!(v.contains("SCALARS radius_um double 1\nLOOKUP_TABLE default\n0.6\n0.6\n0.6\n0.6\n"), "{v}");
        assert!(
            v.contains("VERTICES 4 8\n") && v.contains("LINES 2 6\n2 0 1\n2 2 3\n") && v.contains("POINT_DATA 4\n")
        );
        assert!(v.contains("SCALARS origin int 1\nLOOKUP_TABLE default\n0\n0\n1\n1\n"));
        assert!(v.contains("1.2 0 0\n"), "positions in µm");
    }

    #[test]
    fn the_artifact_round_trips_and_refuses_what_a_reader_cannot_use() {
        let f = two_pairs();
        assert_eq!(Frames::decode(&f.encode()[..]).unwrap(), f);
        assert!(matches!(Frames::decode(&b"not gzip"[..]), Err(FramesError::Encoding(_))));
        let refuse = |g: Frames, want: &str| {
            let e = Frames::decode(&g.encode()[..]).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        };
        let mut g = f.clone();
        g.frames[1].contacts.push([3, 9]);
        refuse(g, "contact (3, 9)");
        let mut g = f.clone();
        g.frames[0].fragment[3] = 0;
        refuse(g, "components");
        let mut g = f.clone();
        g.frames[0].positions_um[0][1] = f64::NAN; // JSON has no NaN: a writer in memory
        assert!(g.validate().unwrap_err().to_string().contains("not finite"));
        let mut g = f.clone();
        g.frames.swap(0, 1);
        refuse(g, "earlier");
        let mut g = f.clone();
        g.frames[0].label = "a b".into();
        refuse(g, "label");
        let mut g = f.clone();
        g.version = 7;
        refuse(g, "version 7");
        // Issue 28, 2 and 15: what a reader cannot use or should not hold.
        let mut g = f.clone();
        g.frames.clear();
        g.monomers = usize::MAX;
        refuse(g, "no frames");
        let mut g = f.clone();
        g.frames[0].positions_um[1][2] = 1e308;
        refuse(g, "at most 1e7 µm");
        let mut g = f.clone();
        g.frames[0].contacts.push([0, 1]);
        refuse(g, "listed twice");
        let mut g = f.clone();
        g.frames[1].time_s = 0.5e-6;
        refuse(g, "earlier");
        // Padding: after the document, and inside it; an unknown field.
        let gz = |text: &[u8]| {
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
            e.write_all(text).unwrap();
            e.finish().unwrap()
        };
        let json = serde_json::to_vec(&f).unwrap();
        assert_eq!(Frames::decode(&gz(&[&json[..], b"\n"].concat())[..]).unwrap(), f, "a line end may follow");
        let padded = [&json[..], &vec![b' '; 8 << 20][..]].concat();
        let e = Frames::decode(&gz(&padded)[..]).unwrap_err().to_string();
        assert!(e.contains("bytes after the document"), "{e}");
        let inner = [&json[..json.len() - 1], &vec![b' '; 1 << 20][..], b"}"].concat();
        let e = Frames::decode(&gz(&inner)[..]).unwrap_err().to_string();
        assert!(e.contains("which need at most") && e.contains("2 frames of 4 monomers"), "{e}");
        let extra = [&json[..json.len() - 1], br#","note":"x"}"#].concat();
        assert!(Frames::decode(&gz(&extra)[..]).unwrap_err().to_string().contains("unknown field"));
    }

    /// The largest legitimate documents pass their budget: a 100 µm pair's scale
    /// (here 5·10⁴ monomers: the per-monomer budget is what matters) with every
    /// coordinate and velocity at full length and 6 contacts per monomer.
    #[test]
    fn a_big_collisions_frames_fit_their_budget() {
        let n = 50_000usize;
        let p = |k: usize| [-123.456789 - k as f64 * 1e-3, 98765.432101, -0.000123];
        let contacts: Vec<(usize, usize)> =
            (0..n).flat_map(|k| (1..=6).map(move |d| (k, (k + d * 7919) % n))).filter(|(i, j)| i != j).collect();
        let mut seen = std::collections::BTreeSet::new();
        let contacts: Vec<(usize, usize)> =
            contacts.into_iter().filter(|(i, j)| seen.insert(((*i).min(*j), (*i).max(*j)))).collect();
        let frame = Frame::new(
            "end",
            1_000_000,
            3e-5,
            (0..n).map(|k| p(k).map(|x| x * 1e-6)),
            Some((0..n).map(|k| [-12.3456789, 0.1234567 * k as f64, 9.8765432]).collect()),
            contacts.into_iter(),
        );
        let f = Frames::new(0.6e-6, n, Some(n / 2), vec![frame]);
        let text = serde_json::to_vec(&f).unwrap();
        assert!((text.len() as u64) < f.decoded_budget() / 2, "{} of {}", text.len(), f.decoded_budget());
        assert_eq!(Frames::decode(&f.encode()[..]).unwrap().monomers, n);
    }

    #[test]
    fn kept_to_a_picometre_and_a_tenth_of_a_micrometre_per_second() {
        let f = Frame::new(
            "t",
            0,
            0.0,
            [[1.234_567_891e-6, 0.0, 0.0]].into_iter(),
            Some(vec![[0.123_456_789, 0.0, 0.0]]),
            std::iter::empty(),
        );
        assert_eq!(f.positions_um[0][0], 1.234568);
        assert_eq!(f.velocities_m_s.unwrap()[0][0], 0.1234568);
    }
}
