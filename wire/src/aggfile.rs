//! The aggregate file format, version 1 (docs/aggregates.md): bytes in, bytes out.
//!
//! ```text
//! 8 bytes   magic "BMAGGR\r\n"
//! u32 LE    format version (1)
//! u32 LE    header length H
//! H bytes   header: UTF-8 JSON {monomer_radius_m, monomers, contacts, provenance}
//! padding   zero bytes to a multiple of 8
//! N×3 f64   positions (m), little-endian
//! M×2 u32   contacts (i < j), little-endian
//! u64 LE    FNV-1a 64 of everything before it
//! ```
//!
//! It lives here, not in the kernel, because both sides read it: the kernel builds
//! aggregates from it, and the coordinator (which never links the kernel) validates
//! every uploaded aggregate with the same reader before it stores it. The files come
//! from the network, so every count is checked against limits and every offset is
//! computed with checked arithmetic: a crafted file is a `FormatError`, never a panic
//! or an allocation of what a header claims.

use serde::{Deserialize, Serialize};
use std::io::Read;

pub const MAGIC: &[u8; 8] = b"BMAGGR\r\n";
pub const VERSION: u32 = 1;
/// Most monomers a file may hold (a 200 µm aggregate at φ 0.74 has ~7e6).
pub const MAX_MONOMERS: u64 = 1 << 26;
/// A monomer has at most 16 contact slots, so a body has at most 8 contacts per monomer.
pub const MAX_CONTACTS_PER_MONOMER: u64 = 8;
/// Largest JSON header (the provenance is a few hundred bytes).
pub const MAX_HEADER_BYTES: u64 = 1 << 20;

/// The largest file an aggregate of outer diameter `diameter_um` of monomers of radius
/// `radius_m` can be: no more monomers than (R/r + 1)³ (a close packing holds 0.74
/// (R/r)³), each 24 bytes of position and at most `MAX_CONTACTS_PER_MONOMER` contacts of
/// 8 bytes, and the largest header. A worker refuses a download past it (silicate
/// 30 µm: 2.6 MB; 100 µm: 53 MB; the monomer count is capped at `MAX_MONOMERS`).
pub fn max_file_bytes(diameter_um: f64, radius_m: f64) -> u64 {
    let per_r = 0.5 * diameter_um.clamp(0.0, crate::sweep::MAX_DIAMETER_UM) * 1e-6 / radius_m;
    let monomers = ((per_r + 1.0).powi(3).ceil() as u64).min(MAX_MONOMERS);
    8 + 8 + MAX_HEADER_BYTES + 8 + monomers * (24 + 8 * MAX_CONTACTS_PER_MONOMER) + 8
}

/// The header; `P` is the generator's provenance (typed, `provenance::Generator` — the
/// kernel's `aggregate::Provenance` —, whose field order fixes the bytes; plain JSON
/// elsewhere).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Header<P = serde_json::Value> {
    pub monomer_radius_m: f64,
    pub monomers: u64,
    pub contacts: u64,
    pub provenance: P,
    /// The monomers' material where it is not silicate (absent: silicate, as every file
    /// written before materials travelled; a silicate file's bytes are what they were).
    /// A file is refused under another material (`check_material`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<crate::provenance::Material>,
}

impl<P> Header<P> {
    /// The file's material: the recorded one, or silicate.
    pub fn material(&self) -> crate::provenance::Material {
        self.material.clone().unwrap_or_else(crate::provenance::Material::silicate)
    }

    /// The file's material is `want` (the job's, the recipe's), or an error naming both.
    pub fn check_material(&self, want: &crate::provenance::Material) -> Result<(), FormatError> {
        let have = self.material();
        if have == *want {
            return Ok(());
        }
        let detail = if have.name == want.name { " (the same name, other fields)" } else { "" };
        Err(FormatError::Material { file: have.name, want: format!("{}{detail}", want.name) })
    }

    /// The physical checks of a file of this header and these positions in the material
    /// it is read as: `want` where given (the file must record it), else the one it
    /// records (which must be valid); then `check_physical` against that material's
    /// radius. Returns the material. The coordinator's, the worker's and the kernel's
    /// reads all check this way.
    pub fn check_physical_in(
        &self,
        want: Option<&crate::provenance::Material>,
        positions_m: &[[f64; 3]],
    ) -> Result<crate::provenance::Material, FormatError> {
        let material = match want {
            Some(m) => {
                self.check_material(m)?;
                m.clone()
            }
            None => {
                let m = self.material();
                m.validate().map_err(|(f, e)| FormatError::Header(format!("{f}: {e}")))?;
                m
            }
        };
        check_physical(self.monomer_radius_m, material.radius_m, positions_m)?;
        Ok(material)
    }
}

/// A decoded file.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded<P = serde_json::Value> {
    pub header: Header<P>,
    pub positions_m: Vec<[f64; 3]>,
    pub contacts: Vec<(u32, u32)>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FormatError {
    #[error("not a bouncemap aggregate file (bad magic)")]
    Magic,
    #[error("aggregate format version {0} is not supported (this build reads version {VERSION})")]
    Version(u32),
    #[error("aggregate file truncated: {0}")]
    Truncated(&'static str),
    #[error("aggregate file corrupt: checksum mismatch")]
    Checksum,
    #[error("aggregate header: {0}")]
    Header(String),
    #[error("aggregate header: {field} = {value} is outside the allowed range {range}")]
    Limit { field: &'static str, value: String, range: String },
    #[error("aggregate contact {index} names monomer {monomer}, but there are {monomers}")]
    BadContact { index: u64, monomer: u32, monomers: u64 },
    #[error("aggregate monomer {index}: position is not a finite number")]
    BadPosition { index: u64 },
    #[error("reading the aggregate: {0}")]
    Io(String),
    #[error(
        "aggregate monomer_radius_m = {radius:e} m is not the material's radius {material:e} m \
         (docs/physics.md §1): the file was made for another material or its units are wrong"
    )]
    Radius { radius: f64, material: f64 },
    #[error(
        "aggregate of {file} monomers, but it is asked for as {want}: an aggregate is collided in its own material"
    )]
    Material { file: String, want: String },
    #[error(
        "aggregate monomers {i} and {j} are {distance:.4e} m apart, closer than {min:.4e} m (2r − {MAX_OVERLAP_OF_RADIUS} r): \
         no contact compresses two monomers that far, so the file is not a physical aggregate"
    )]
    Overlap { i: u64, j: u64, distance: f64, min: f64 },
}

/// How far two monomers of an aggregate file may overlap, as a fraction of the monomer
/// radius: a JKR contact at rest overlaps by δ0 ≈ 3e-4 r, a compressed one by a few δ0;
/// 0.2 r is far beyond any contact and catches coincident or doubled monomers.
pub const MAX_OVERLAP_OF_RADIUS: f64 = 0.2;

/// The physical checks of an aggregate (after the format's): its monomer radius is the
/// material's (`material_radius_m`, to 1e-9 relative), and no two monomers overlap by
/// more than `MAX_OVERLAP_OF_RADIUS` of it. The same rule on the kernel's read and the
/// coordinator's upload check. Linear time (a grid of cells 2r wide).
pub fn check_physical(radius_m: f64, material_radius_m: f64, positions_m: &[[f64; 3]]) -> Result<(), FormatError> {
    // NaN is no radius either.
    let off = (radius_m - material_radius_m).abs();
    if off.is_nan() || off > 1e-9 * material_radius_m {
        return Err(FormatError::Radius { radius: radius_m, material: material_radius_m });
    }
    let r = material_radius_m;
    let min = (2.0 - MAX_OVERLAP_OF_RADIUS) * r;
    let cell = 2.0 * r;
    let key = |p: &[f64; 3]| [(p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64, (p[2] / cell).floor() as i64];
    let mut grid: std::collections::HashMap<[i64; 3], Vec<u32>> = std::collections::HashMap::new();
    for (k, p) in positions_m.iter().enumerate() {
        grid.entry(key(p)).or_default().push(k as u32);
    }
    let mut worst: Option<(u64, u64, f64)> = None;
    for (i, p) in positions_m.iter().enumerate() {
        let c = key(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else { continue };
                    for &j in list.iter().filter(|&&j| j as usize > i) {
                        let q = &positions_m[j as usize];
                        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                        // The first such pair in monomer order (the message names it).
                        if d < min && worst.is_none_or(|(wi, wj, _)| (i as u64, j as u64) < (wi, wj)) {
                            worst = Some((i as u64, j as u64, d));
                        }
                    }
                }
            }
        }
        if worst.is_some() {
            break;
        }
    }
    match worst {
        Some((i, j, distance)) => Err(FormatError::Overlap { i, j, distance, min }),
        None => Ok(()),
    }
}

fn fnv1a_update(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

pub fn to_bytes<P: Serialize + Clone>(
    header: &Header<P>,
    positions_m: &[[f64; 3]],
    contacts: &[(u32, u32)],
) -> Vec<u8> {
    let header = Header { monomers: positions_m.len() as u64, contacts: contacts.len() as u64, ..header.clone() };
    let h = serde_json::to_vec(&header).expect("header serialises");
    let mut out = Vec::with_capacity(24 + h.len() + positions_m.len() * 24 + contacts.len() * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    while out.len() % 8 != 0 {
        out.push(0);
    }
    for p in positions_m {
        for x in p {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    for &(i, j) in contacts {
        out.extend_from_slice(&i.to_le_bytes());
        out.extend_from_slice(&j.to_le_bytes());
    }
    let sum = fnv1a_update(FNV_OFFSET, &out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Where the parts of a file of `total` bytes lie, from its first bytes (magic,
/// version, header length) and its header; every count checked, every sum checked.
struct Layout<P> {
    header: Header<P>,
    /// Offset of the first position.
    positions_at: u64,
}

fn limit(field: &'static str, value: impl std::fmt::Display, range: impl Into<String>) -> FormatError {
    FormatError::Limit { field, value: value.to_string(), range: range.into() }
}

/// The fixed prefix: version and header length (after the magic).
fn prefix(first16: &[u8], total: u64) -> Result<u64, FormatError> {
    if first16.len() < 16 || &first16[..8] != MAGIC {
        return Err(FormatError::Magic);
    }
    let version = u32::from_le_bytes(first16[8..12].try_into().unwrap());
    if version != VERSION {
        return Err(FormatError::Version(version));
    }
    if total < 24 {
        return Err(FormatError::Truncated("no checksum"));
    }
    let hlen = u32::from_le_bytes(first16[12..16].try_into().unwrap()) as u64;
    if hlen > MAX_HEADER_BYTES {
        return Err(limit("header length", hlen, format!("[0, {MAX_HEADER_BYTES}] bytes")));
    }
    if 16 + hlen > total - 8 {
        return Err(FormatError::Truncated("header"));
    }
    Ok(hlen)
}

fn layout<P: serde::de::DeserializeOwned>(header_json: &[u8], hlen: u64, total: u64) -> Result<Layout<P>, FormatError> {
    let header: Header<P> = serde_json::from_slice(header_json).map_err(|e| FormatError::Header(e.to_string()))?;
    let r = header.monomer_radius_m;
    if !(r.is_finite() && r > 0.0 && r < 1.0) {
        return Err(limit("monomer_radius_m", r, "(0, 1) m"));
    }
    if header.monomers == 0 || header.monomers > MAX_MONOMERS {
        return Err(limit("monomers", header.monomers, format!("[1, {MAX_MONOMERS}]")));
    }
    let max_contacts = header.monomers * MAX_CONTACTS_PER_MONOMER;
    if header.contacts > max_contacts {
        return Err(limit(
            "contacts",
            header.contacts,
            format!("[0, {max_contacts}] ({MAX_CONTACTS_PER_MONOMER} per monomer)"),
        ));
    }
    let positions_at = (16 + hlen).div_ceil(8) * 8;
    // With the limits above none of these can overflow a u64, but they are checked anyway.
    let body = header
        .monomers
        .checked_mul(24)
        .and_then(|p| header.contacts.checked_mul(8).and_then(|c| p.checked_add(c)))
        .and_then(|b| b.checked_add(positions_at))
        .and_then(|b| b.checked_add(8));
    if body != Some(total) {
        return Err(FormatError::Truncated("positions and contacts do not match the header's counts"));
    }
    Ok(Layout { header, positions_at })
}

/// Decode a whole file held in memory (the reader of `validate_reader`, collecting).
pub fn from_bytes<P: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<Decoded<P>, FormatError> {
    let (mut positions_m, mut contacts) = (Vec::new(), Vec::new());
    let header = read(bytes, bytes.len() as u64, |p| positions_m.push(p), |c| contacts.push(c))?;
    Ok(Decoded { header, positions_m, contacts })
}

fn check_contact(index: u64, (i, j): (u32, u32), monomers: u64) -> Result<(), FormatError> {
    for monomer in [i, j] {
        if monomer as u64 >= monomers {
            return Err(FormatError::BadContact { index, monomer, monomers });
        }
    }
    Ok(())
}

/// Validate a file of `total` bytes read from `r` in small pieces (the coordinator
/// checks uploads from disk this way, never holding a file whole). Returns the header.
pub fn validate_reader(r: impl Read, total: u64) -> Result<Header, FormatError> {
    read(r, total, |_| {}, |_| {})
}

/// `validate_reader`, then the file's material checked (to be `want` where given, else
/// the material it records, which must be valid) and `check_physical` against that
/// material's radius: the coordinator's upload check (`want` absent: an upload names no
/// job) and the worker's (the recipe's material), the same rule as the kernel's read. It
/// holds the positions, 24 bytes a monomer: no more than the file itself, which is on
/// disk and within the upload limit.
pub fn validate_physical_reader(
    r: impl Read,
    total: u64,
    want: Option<&crate::provenance::Material>,
) -> Result<Header, FormatError> {
    let mut positions = Vec::new();
    let header = read(r, total, |p| positions.push(p), |_| {})?;
    header.check_physical_in(want, &positions)?;
    Ok(header)
}

/// The one reader of the format: every count and offset checked before anything is
/// read past the header, positions and contacts handed out as they are checked (in
/// pieces of 4096), the checksum last. Nothing is allocated from a count the header
/// claims until the file's length has confirmed it.
fn read<P: serde::de::DeserializeOwned>(
    mut r: impl Read,
    total: u64,
    mut on_position: impl FnMut([f64; 3]),
    mut on_contact: impl FnMut((u32, u32)),
) -> Result<Header<P>, FormatError> {
    let io = |e: std::io::Error| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => FormatError::Truncated("the file ends early"),
        _ => FormatError::Io(e.to_string()),
    };
    if total < 16 {
        return Err(FormatError::Magic);
    }
    let mut first = [0u8; 16];
    r.read_exact(&mut first).map_err(io)?;
    let hlen = prefix(&first, total)?;
    let mut header = vec![0u8; hlen as usize];
    r.read_exact(&mut header).map_err(io)?;
    let l = layout(&header, hlen, total)?;
    let mut sum = fnv1a_update(fnv1a_update(FNV_OFFSET, &first), &header);
    let mut pad = vec![0u8; (l.positions_at - 16 - hlen) as usize];
    r.read_exact(&mut pad).map_err(io)?;
    sum = fnv1a_update(sum, &pad);
    let (n, m) = (l.header.monomers, l.header.contacts);
    let mut buf = vec![0u8; 24 * 4096];
    let mut i = 0u64;
    while i < n {
        let k = (n - i).min(4096) as usize;
        r.read_exact(&mut buf[..24 * k]).map_err(io)?;
        sum = fnv1a_update(sum, &buf[..24 * k]);
        for (q, chunk) in buf[..24 * k].chunks_exact(24).enumerate() {
            let x = |o: usize| f64::from_le_bytes(chunk[o..o + 8].try_into().unwrap());
            let p = [x(0), x(8), x(16)];
            if !p.iter().all(|v| v.is_finite()) {
                return Err(FormatError::BadPosition { index: i + q as u64 });
            }
            on_position(p);
        }
        i += k as u64;
    }
    let mut c = 0u64;
    while c < m {
        let k = (m - c).min(4096) as usize;
        r.read_exact(&mut buf[..8 * k]).map_err(io)?;
        sum = fnv1a_update(sum, &buf[..8 * k]);
        for (q, chunk) in buf[..8 * k].chunks_exact(8).enumerate() {
            let pair = (
                u32::from_le_bytes(chunk[..4].try_into().unwrap()),
                u32::from_le_bytes(chunk[4..].try_into().unwrap()),
            );
            check_contact(c + q as u64, pair, n)?;
            on_contact(pair);
        }
        c += k as u64;
    }
    let mut tail = [0u8; 8];
    r.read_exact(&mut tail).map_err(io)?;
    if sum != u64::from_le_bytes(tail) {
        return Err(FormatError::Checksum);
    }
    Ok(l.header)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        let header = Header {
            monomer_radius_m: 6e-7,
            monomers: 0,
            contacts: 0,
            provenance: serde_json::json!({"method": "x"}),
            material: None,
        };
        to_bytes(&header, &[[0.0, 0.0, 0.0], [1.2e-6, 0.0, 0.0], [2.4e-6, 0.0, 0.0]], &[(0, 1), (1, 2)])
    }

    /// Re-seal a tampered file with a valid checksum, so the checks behind it run.
    fn reseal(mut b: Vec<u8>) -> Vec<u8> {
        let n = b.len() - 8;
        let sum = fnv1a_update(FNV_OFFSET, &b[..n]);
        b[n..].copy_from_slice(&sum.to_le_bytes());
        b
    }

    fn both(b: &[u8]) -> Result<Header, FormatError> {
        let whole = from_bytes::<serde_json::Value>(b).map(|d| d.header);
        let streamed = validate_reader(b, b.len() as u64);
        assert_eq!(whole, streamed, "the two readers disagree");
        whole
    }

    #[test]
    fn a_file_round_trips_and_both_readers_accept_it() {
        let b = sample();
        let d: Decoded = from_bytes(&b).unwrap();
        assert_eq!(d.positions_m.len(), 3);
        assert_eq!(d.contacts, vec![(0, 1), (1, 2)]);
        assert_eq!(both(&b).unwrap().monomers, 3);
    }

    /// The 200-byte file of issue 13: a header claiming 2^60 monomers made the old
    /// reader try to allocate 9e18 bytes and abort.
    #[test]
    fn huge_counts_in_a_small_file_are_refused_without_allocating() {
        let h = serde_json::to_vec(&serde_json::json!({
            "monomer_radius_m": 6e-7, "monomers": 1u64 << 60, "contacts": u64::MAX, "provenance": {}
        }))
        .unwrap();
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(h.len() as u32).to_le_bytes());
        b.extend_from_slice(&h);
        b.resize(200, 0);
        let b = reseal(b);
        assert!(matches!(both(&b), Err(FormatError::Limit { field: "monomers", .. })), "{:?}", both(&b));
        // Counts within the limits but not matching the size.
        let b2 = reseal(String::from_utf8_lossy(&b).replace(&(1u64 << 60).to_string(), "1000").into_bytes());
        let _ = both(&b2).unwrap_err();
    }

    #[test]
    fn every_corruption_is_an_error_from_both_readers() {
        let good = sample();
        assert_eq!(both(b"short").unwrap_err(), FormatError::Magic);
        let mut v2 = good.clone();
        v2[8] = 2;
        assert_eq!(both(&v2).unwrap_err(), FormatError::Version(2));
        let mut flipped = good.clone();
        let k = flipped.len() - 8 - 16 - 72; // the low byte of the first coordinate
        flipped[k] ^= 1;
        assert_eq!(both(&flipped).unwrap_err(), FormatError::Checksum);
        // A contact naming monomer 7 of 3.
        let mut bad = good.clone();
        let k = bad.len() - 8 - 4;
        bad[k..k + 4].copy_from_slice(&7u32.to_le_bytes());
        assert!(matches!(both(&reseal(bad)).unwrap_err(), FormatError::BadContact { monomer: 7, .. }));
        // A NaN position.
        let mut nan = good.clone();
        let start = nan.len() - 8 - 16 - 72;
        nan[start..start + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(matches!(both(&reseal(nan)).unwrap_err(), FormatError::BadPosition { index: 0 }));
        // A header length past the end.
        let mut hl = good.clone();
        hl[12..16].copy_from_slice(&(u32::MAX).to_le_bytes());
        assert!(both(&hl).is_err());
        // Every truncation.
        for cut in 0..good.len() {
            assert!(both(&good[..cut]).is_err(), "truncated at {cut} accepted");
        }
    }

    /// Random mutations of a valid file (a small in-test fuzzer; `bench fuzz` runs
    /// many more): never a panic, and the two readers always agree.
    #[test]
    fn mutated_files_never_panic() {
        let good = sample();
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for _ in 0..2000 {
            let mut b = good.clone();
            for _ in 0..1 + next() % 4 {
                let k = (next() as usize) % b.len();
                match next() % 3 {
                    0 => b[k] = next() as u8,
                    1 => b.truncate(k),
                    _ => b.insert(k, next() as u8),
                }
                if b.is_empty() {
                    break;
                }
            }
            if next() % 2 == 0 && b.len() >= 8 {
                b = reseal(b);
            }
            let _ = both(&b);
        }
    }

    /// The coincident-monomer file and the 1e-300 radius file of issue 27 are refused
    /// by name; a lattice at the equilibrium distance (every CPE) passes.
    #[test]
    fn the_physical_check_names_the_radius_and_the_overlapping_monomers() {
        let g = crate::limits::Grain::silicate();
        let (r, d) = (g.radius_m, g.dnn_m);
        let mut lattice = Vec::new();
        crate::limits::hcp_sites(d, 4e-6, |p| lattice.push(p));
        assert!(lattice.len() > 100);
        assert_eq!(check_physical(r, r, &lattice), Ok(()));
        let e = check_physical(1e-300, r, &lattice).unwrap_err();
        assert!(e.to_string().contains("monomer_radius_m = 1e-300"), "{e}");
        let mut doubled = lattice.clone();
        doubled.push(lattice[7]);
        let n = doubled.len() as u64 - 1;
        match check_physical(r, r, &doubled) {
            Err(FormatError::Overlap { i: 7, j, distance, .. }) => assert_eq!((j, distance), (n, 0.0)),
            other => panic!("{other:?}"),
        }
        let mut close = lattice.clone();
        close[3][0] = close[2][0] + 1.7 * r;
        (close[3][1], close[3][2]) = (close[2][1], close[2][2]);
        let e = check_physical(r, r, &close).unwrap_err();
        assert!(e.to_string().contains("monomers 2 and 3"), "{e}");
    }
}
