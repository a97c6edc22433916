//! The aggregate file format, version 1 (described in docs/aggregate-format.md):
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
//! Plain bytes in, bytes out: the kernel does no IO. No timestamps, so the same
//! aggregate gives the same bytes.

use super::{Aggregate, Provenance};
use crate::math::V3;
use serde::{Deserialize, Serialize};

pub const MAGIC: &[u8; 8] = b"BMAGGR\r\n";
pub const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Header {
    monomer_radius_m: f64,
    monomers: u64,
    contacts: u64,
    provenance: Provenance,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

pub fn to_bytes(agg: &Aggregate) -> Vec<u8> {
    let header = Header {
        monomer_radius_m: agg.monomer_radius_m,
        monomers: agg.len() as u64,
        contacts: agg.contacts.len() as u64,
        provenance: agg.provenance.clone(),
    };
    let h = serde_json::to_vec(&header).expect("header serialises");
    let mut out = Vec::with_capacity(24 + h.len() + agg.len() * 24 + agg.contacts.len() * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    while out.len() % 8 != 0 {
        out.push(0);
    }
    for p in &agg.positions {
        for x in [p.x, p.y, p.z] {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    for &(i, j) in &agg.contacts {
        out.extend_from_slice(&i.to_le_bytes());
        out.extend_from_slice(&j.to_le_bytes());
    }
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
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
    #[error("aggregate contact {index} names monomer {monomer}, but there are {monomers}")]
    BadContact { index: usize, monomer: u32, monomers: usize },
}

pub fn from_bytes(bytes: &[u8]) -> Result<Aggregate, FormatError> {
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(FormatError::Magic);
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != VERSION {
        return Err(FormatError::Version(version));
    }
    if bytes.len() < 24 {
        return Err(FormatError::Truncated("no checksum"));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().unwrap()) {
        return Err(FormatError::Checksum);
    }
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let header_end = 16 + hlen;
    if header_end > body.len() {
        return Err(FormatError::Truncated("header"));
    }
    let header: Header =
        serde_json::from_slice(&bytes[16..header_end]).map_err(|e| FormatError::Header(e.to_string()))?;
    let start = header_end.div_ceil(8) * 8;
    let (n, m) = (header.monomers as usize, header.contacts as usize);
    let pos_end = start + n * 24;
    if pos_end + m * 8 != body.len() {
        return Err(FormatError::Truncated("positions and contacts do not match the header's counts"));
    }
    let f = |k: usize| f64::from_le_bytes(bytes[k..k + 8].try_into().unwrap());
    let positions: Vec<V3> =
        (0..n).map(|i| V3::new(f(start + 24 * i), f(start + 24 * i + 8), f(start + 24 * i + 16))).collect();
    let u = |k: usize| u32::from_le_bytes(bytes[k..k + 4].try_into().unwrap());
    let mut contacts = Vec::with_capacity(m);
    for c in 0..m {
        let (i, j) = (u(pos_end + 8 * c), u(pos_end + 8 * c + 4));
        for monomer in [i, j] {
            if monomer as usize >= n {
                return Err(FormatError::BadContact { index: c, monomer, monomers: n });
            }
        }
        contacts.push((i, j));
    }
    Ok(Aggregate { monomer_radius_m: header.monomer_radius_m, positions, contacts, provenance: header.provenance })
}

/// Plain JSON for other tools: radius, positions, contacts, provenance.
pub fn to_json(agg: &Aggregate) -> String {
    serde_json::to_string(&serde_json::json!({
        "format": "bouncemap-aggregate-json",
        "version": VERSION,
        "monomer_radius_m": agg.monomer_radius_m,
        "positions_m": agg.positions.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "contacts": agg.contacts,
        "provenance": agg.provenance,
    }))
    .unwrap()
}

/// XYZ (one monomer per line, coordinates in µm) for viewers such as OVITO or VMD.
pub fn to_xyz(agg: &Aggregate) -> String {
    let mut s = format!(
        "{}\nbouncemap aggregate, {} method, seed {}, coordinates in um\n",
        agg.len(),
        agg.provenance.method,
        agg.provenance.seed
    );
    for p in &agg.positions {
        s.push_str(&format!("Si {:.9} {:.9} {:.9}\n", p.x * 1e6, p.y * 1e6, p.z * 1e6));
    }
    s
}
