//! The aggregate file format, version 1: the reader and writer are `wire::aggfile`
//! (shared with the coordinator, which validates every uploaded aggregate with it);
//! this module turns its bytes into an `Aggregate` and back, and writes the plain
//! formats other tools read.
//!
//! Plain bytes in, bytes out: the kernel does no IO. No timestamps, so the same
//! aggregate gives the same bytes.

use super::{Aggregate, Provenance};
use crate::math::V3;
use wire::aggfile::{self, Header};
pub use wire::aggfile::{FormatError, MAGIC, VERSION};

pub fn to_bytes(agg: &Aggregate) -> Vec<u8> {
    let header = Header {
        monomer_radius_m: agg.monomer_radius_m,
        monomers: agg.len() as u64,
        contacts: agg.contacts.len() as u64,
        provenance: agg.provenance.clone(),
        // Silicate is not written: its files are the bytes they always were.
        material: (!agg.material.is_silicate()).then(|| agg.material.clone()),
    };
    let positions: Vec<[f64; 3]> = agg.positions.iter().map(|p| [p.x, p.y, p.z]).collect();
    aggfile::to_bytes(&header, &positions, &agg.contacts)
}

pub fn from_bytes(bytes: &[u8]) -> Result<Aggregate, FormatError> {
    // Plain JSON first, so the counts and the layout are checked whatever the
    // provenance holds; then the provenance as the kernel's type.
    let d: aggfile::Decoded = aggfile::from_bytes(bytes)?;
    // The material the file records (silicate where none): a material out of range, a
    // radius not the material's or overlapping monomers are refused here, as on upload.
    let material = d.header.check_physical_in(None, &d.positions_m)?;
    let provenance: Provenance =
        serde_json::from_value(d.header.provenance).map_err(|e| FormatError::Header(format!("provenance: {e}")))?;
    Ok(Aggregate {
        monomer_radius_m: d.header.monomer_radius_m,
        positions: d.positions_m.iter().map(|p| V3::new(p[0], p[1], p[2])).collect(),
        contacts: d.contacts,
        provenance,
        material,
    })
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
