//! Aggregates (docs/physics.md §9, paper §3): the three preparation methods, their
//! structure analysis, and the shared geometry they use.

pub mod bam;
pub mod cpe;
pub mod format;
pub mod rbd;
pub mod recipe;
pub mod sc;

use crate::math::V3;
use serde::Serialize;

/// A monomer aggregate: positions (m) and the contacts between them (i < j).
#[derive(Clone, Debug, PartialEq)]
pub struct Aggregate {
    pub monomer_radius_m: f64,
    pub positions: Vec<V3>,
    pub contacts: Vec<(u32, u32)>,
    /// How it was made, recorded in the file.
    pub provenance: Provenance,
    /// The monomers' material (recorded in the file where it is not silicate): a
    /// collision runs in it, and both bodies must share it.
    pub material: crate::Material,
}

/// What generated an aggregate, with everything needed to make it again (shared with
/// the wire: results record both aggregates').
pub use wire::provenance::Generator as Provenance;

/// Structure of an aggregate (paper §3.4).
/// The outer radius (the farthest of `points` from their centre of mass, plus the
/// monomer radius `r`) and the radius of gyration of the points: the radii every φ of
/// `Structure` is defined by, for an aggregate or any set of monomers (a collision's
/// remnant, `collision::body_structure`).
pub fn radii_of(points: &[V3], r: f64) -> (f64, f64) {
    let n = points.len();
    let mut c = V3::ZERO;
    for p in points {
        c += *p;
    }
    let c = c / n.max(1) as f64;
    let outer = points.iter().map(|p| (*p - c).norm()).fold(0.0, f64::max) + r;
    let rg = (points.iter().map(|p| (*p - c).norm2()).sum::<f64>() / n.max(1) as f64).sqrt();
    (outer, rg)
}

/// φ by `def` of `n` monomers of radius `r` with these radii (`radii_of`).
pub fn filling_factor_of(n: usize, r: f64, (outer, rg): (f64, f64), def: wire::PhiDefinition) -> f64 {
    let vol_ratio = |radius: f64| n as f64 * (r / radius).powi(3);
    match def {
        wire::PhiDefinition::Outer if n > 0 => vol_ratio(outer),
        wire::PhiDefinition::Gyration if rg > 0.0 => vol_ratio((5.0f64 / 3.0).sqrt() * rg),
        wire::PhiDefinition::Centres if outer > r => vol_ratio(outer - r),
        _ => 0.0,
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Structure {
    pub monomers: usize,
    /// φ = N r³ / R³, R the outer radius about the centre of mass.
    pub filling_factor: f64,
    /// φ with R = √(5/3) R_g (the outer radius of a homogeneous sphere of that R_g).
    pub filling_factor_gyration: f64,
    /// φ with R the farthest centre from the centre of mass (no r).
    pub filling_factor_centres: f64,
    pub coordination_number: f64,
    /// Monomers with k contacts, k = 0, 1, …
    pub coordination_histogram: Vec<usize>,
    pub outer_radius_m: f64,
    pub radius_of_gyration_m: f64,
    /// Connected components of the contact graph (1: one body).
    pub components: usize,
}

impl Structure {
    /// φ by the given definition.
    pub fn filling_factor_by(&self, def: wire::PhiDefinition) -> f64 {
        match def {
            wire::PhiDefinition::Outer => self.filling_factor,
            wire::PhiDefinition::Centres => self.filling_factor_centres,
            wire::PhiDefinition::Gyration => self.filling_factor_gyration,
        }
    }
}

impl Aggregate {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn center_of_mass(&self) -> V3 {
        let mut c = V3::ZERO;
        for p in &self.positions {
            c += *p;
        }
        c / self.positions.len().max(1) as f64
    }

    /// The outer radius (the farthest centre from the centre of mass, plus r) and the
    /// radius of gyration of the centres.
    fn radii(&self) -> (f64, f64) {
        radii_of(&self.positions, self.monomer_radius_m)
    }

    /// φ by `def` from the radii (`Structure`'s definitions).
    fn filling_factor_from(&self, radii: (f64, f64), def: wire::PhiDefinition) -> f64 {
        filling_factor_of(self.len(), self.monomer_radius_m, radii, def)
    }

    /// φ by `def`, as `structure` gives it, without the contact analysis.
    pub fn filling_factor_by(&self, def: wire::PhiDefinition) -> f64 {
        self.filling_factor_from(self.radii(), def)
    }

    pub fn structure(&self) -> Structure {
        let n = self.len();
        let radii = self.radii();
        let (outer, rg) = radii;
        let mut degree = vec![0usize; n];
        for &(i, j) in &self.contacts {
            degree[i as usize] += 1;
            degree[j as usize] += 1;
        }
        let max_deg = degree.iter().copied().max().unwrap_or(0);
        let mut hist = vec![0usize; max_deg + 1];
        for &d in &degree {
            hist[d] += 1;
        }
        let phi = |def| self.filling_factor_from(radii, def);
        Structure {
            monomers: n,
            filling_factor: phi(wire::PhiDefinition::Outer),
            filling_factor_gyration: phi(wire::PhiDefinition::Gyration),
            filling_factor_centres: phi(wire::PhiDefinition::Centres),
            coordination_number: if n > 0 { 2.0 * self.contacts.len() as f64 / n as f64 } else { 0.0 },
            coordination_histogram: hist,
            outer_radius_m: outer,
            radius_of_gyration_m: rg,
            components: components(n, &self.contacts).1,
        }
    }

    /// Keep only the given monomers (in their order), with the contacts among them.
    pub fn keep(&mut self, keep: &[bool]) {
        let mut new_index = vec![u32::MAX; self.len()];
        let mut positions = Vec::with_capacity(self.len());
        for (k, p) in self.positions.iter().enumerate() {
            if keep[k] {
                new_index[k] = positions.len() as u32;
                positions.push(*p);
            }
        }
        self.contacts = self
            .contacts
            .iter()
            .filter(|(i, j)| keep[*i as usize] && keep[*j as usize])
            .map(|(i, j)| (new_index[*i as usize], new_index[*j as usize]))
            .collect();
        self.positions = positions;
    }

    /// Drop everything not connected to the largest component.
    pub fn keep_largest_component(&mut self) -> usize {
        let (label, count) = components(self.len(), &self.contacts);
        if count <= 1 {
            return 0;
        }
        let mut size = vec![0usize; count];
        for &l in &label {
            size[l] += 1;
        }
        let biggest = (0..count).max_by_key(|&k| (size[k], std::cmp::Reverse(k))).unwrap();
        let keep: Vec<bool> = label.iter().map(|&l| l == biggest).collect();
        let removed = keep.iter().filter(|k| !**k).count();
        self.keep(&keep);
        removed
    }

    /// A scene of this aggregate at rest: its contacts as the initial contacts (fresh
    /// pointers, previous δ = δ), the full collision model, its material and that
    /// material's default dt (silicate's: the scenes' default).
    pub fn scene(&self, duration_s: f64) -> crate::Scene {
        let positions = self.positions.iter().map(|p| p.to_array()).collect();
        let mut s = crate::Scene::new(crate::scene::Particles::at(positions), duration_s).in_material(&self.material);
        s.initial_contacts = crate::scene::InitialContacts::List(
            self.contacts
                .iter()
                .map(|&(i, j)| crate::scene::ContactSpec {
                    i: i as usize,
                    j: j as usize,
                    n1: None,
                    n2: None,
                    twist_rad: 0.0,
                    delta_prev_m: None,
                    normal_prev: None,
                    y_prev: None,
                })
                .collect(),
        );
        s
    }

    /// Move the centre of mass to the origin.
    pub fn center(&mut self) {
        let c = self.center_of_mass();
        for p in &mut self.positions {
            *p -= c;
        }
    }
}

/// Connected components by union–find: (label per monomer, number of components).
pub fn components(n: usize, contacts: &[(u32, u32)]) -> (Vec<usize>, usize) {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for &(i, j) in contacts {
        let (a, b) = (find(&mut parent, i as usize), find(&mut parent, j as usize));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    let mut label = vec![usize::MAX; n];
    let mut count = 0;
    let mut root_label = vec![usize::MAX; n];
    for (x, l) in label.iter_mut().enumerate() {
        let r = find(&mut parent, x);
        if root_label[r] == usize::MAX {
            root_label[r] = count;
            count += 1;
        }
        *l = root_label[r];
    }
    (label, count)
}

/// A uniform grid of cubic cells over a box, for neighbour queries while building.
pub struct Grid {
    lo: V3,
    cell: f64,
    dims: [usize; 3],
    cells: Vec<Vec<u32>>,
}

impl Grid {
    pub fn new(lo: V3, hi: V3, cell: f64) -> Grid {
        let ext = hi - lo;
        let dims = [(ext.x / cell) as usize + 1, (ext.y / cell) as usize + 1, (ext.z / cell) as usize + 1];
        Grid { lo, cell, dims, cells: vec![Vec::new(); dims[0] * dims[1] * dims[2]] }
    }

    fn coord(&self, p: V3) -> [i64; 3] {
        [
            ((p.x - self.lo.x) / self.cell).floor() as i64,
            ((p.y - self.lo.y) / self.cell).floor() as i64,
            ((p.z - self.lo.z) / self.cell).floor() as i64,
        ]
    }

    fn index(&self, c: [i64; 3]) -> Option<usize> {
        if c.iter().zip(self.dims).any(|(&x, d)| x < 0 || x >= d as i64) {
            return None;
        }
        Some((c[2] as usize * self.dims[1] + c[1] as usize) * self.dims[0] + c[0] as usize)
    }

    pub fn contains(&self, p: V3) -> bool {
        self.index(self.coord(p)).is_some()
    }

    pub fn insert(&mut self, p: V3, id: u32) {
        let k = self.index(self.coord(p)).expect("point outside the grid");
        self.cells[k].push(id);
    }

    /// Every id in the cells within `reach` cells of p (reach = 1: the 27 around it).
    pub fn near(&self, p: V3, reach: i64, out: &mut Vec<u32>) {
        out.clear();
        let c = self.coord(p);
        for dz in -reach..=reach {
            for dy in -reach..=reach {
                for dx in -reach..=reach {
                    if let Some(k) = self.index([c[0] + dx, c[1] + dy, c[2] + dz]) {
                        out.extend_from_slice(&self.cells[k]);
                    }
                }
            }
        }
    }
}

/// Contacts of a set of positions: every pair closer than 2r.
pub fn contacts_of(positions: &[V3], r: f64) -> Vec<(u32, u32)> {
    if positions.is_empty() {
        return Vec::new();
    }
    let (mut lo, mut hi) = (positions[0], positions[0]);
    for p in positions {
        lo = V3::new(lo.x.min(p.x), lo.y.min(p.y), lo.z.min(p.z));
        hi = V3::new(hi.x.max(p.x), hi.y.max(p.y), hi.z.max(p.z));
    }
    let mut grid = Grid::new(lo, hi, 2.0 * r);
    for (k, p) in positions.iter().enumerate() {
        grid.insert(*p, k as u32);
    }
    let mut near = Vec::new();
    let mut out = Vec::new();
    for (i, p) in positions.iter().enumerate() {
        grid.near(*p, 1, &mut near);
        near.sort_unstable();
        for &j in &near {
            if (j as usize) > i && (positions[j as usize] - *p).norm2() < 4.0 * r * r {
                out.push((i as u32, j));
            }
        }
    }
    out
}
