//! Frames for viewers: an aggregate or a state (a collision's final state) as extended
//! XYZ (OVITO, ASE: a `Properties=` header naming every column) and as legacy VTK
//! polydata (ParaView: points, one vertex each, the contacts as lines, per-point data).
//! Each monomer carries its fragment (connected component of the contact graph), its
//! contact count and, where known, the aggregate it came from (0 projectile, 1 target).

use super::components;
use crate::math::V3;
use std::fmt::Write;

/// One frame: positions (m), velocities (m/s), contacts (i < j), the monomer radius (m)
/// and, optionally, each monomer's aggregate of origin.
pub struct Frame<'a> {
    pub positions: &'a [V3],
    pub velocities: Option<&'a [V3]>,
    pub contacts: &'a [(u32, u32)],
    pub radius_m: f64,
    pub origin: Option<Vec<u8>>,
    /// Simulated time of the frame (s).
    pub time_s: f64,
}

impl Frame<'_> {
    fn per_monomer(&self) -> (Vec<usize>, Vec<u32>) {
        let n = self.positions.len();
        let (fragment, _) = components(n, self.contacts);
        let mut count = vec![0u32; n];
        for &(i, j) in self.contacts {
            count[i as usize] += 1;
            count[j as usize] += 1;
        }
        (fragment, count)
    }

    /// Extended XYZ: positions in µm, velocities in m/s.
    pub fn to_extxyz(&self, comment: &str) -> String {
        let (fragment, count) = self.per_monomer();
        let mut props = String::from("species:S:1:pos:R:3:velo:R:3:radius:R:1:fragment:I:1:contacts:I:1");
        if self.origin.is_some() {
            props.push_str(":origin:I:1");
        }
        let mut s = format!(
            "{}\nProperties={props} Time={:e} units=\"um m/s\" pbc=\"F F F\" comment=\"{}\"\n",
            self.positions.len(),
            self.time_s,
            comment.replace('"', "'")
        );
        for (k, p) in self.positions.iter().enumerate() {
            let v = self.velocities.map(|v| v[k]).unwrap_or(V3::ZERO);
            let _ = write!(
                s,
                "Si {:.9} {:.9} {:.9} {:e} {:e} {:e} {:.6} {} {}",
                p.x * 1e6,
                p.y * 1e6,
                p.z * 1e6,
                v.x,
                v.y,
                v.z,
                self.radius_m * 1e6,
                fragment[k],
                count[k]
            );
            if let Some(o) = &self.origin {
                let _ = write!(s, " {}", o[k]);
            }
            s.push('\n');
        }
        s
    }

    /// Legacy VTK polydata (ASCII): points in µm, a vertex per monomer, a line per
    /// contact, and per point the fragment, contact count, origin and velocity.
    pub fn to_vtk(&self, title: &str) -> String {
        let n = self.positions.len();
        let (fragment, count) = self.per_monomer();
        let mut s = format!(
            "# vtk DataFile Version 3.0\n{}\nASCII\nDATASET POLYDATA\nPOINTS {n} double\n",
            title.replace('\n', " ")
        );
        for p in self.positions {
            let _ = writeln!(s, "{:.9} {:.9} {:.9}", p.x * 1e6, p.y * 1e6, p.z * 1e6);
        }
        let _ = writeln!(s, "VERTICES {n} {}", 2 * n);
        for k in 0..n {
            let _ = writeln!(s, "1 {k}");
        }
        let m = self.contacts.len();
        let _ = writeln!(s, "LINES {m} {}", 3 * m);
        for (i, j) in self.contacts {
            let _ = writeln!(s, "2 {i} {j}");
        }
        let _ = writeln!(s, "POINT_DATA {n}");
        let mut scalars = |name: &str, values: Vec<String>| {
            let _ = writeln!(s, "SCALARS {name} int 1\nLOOKUP_TABLE default");
            for v in values {
                let _ = writeln!(s, "{v}");
            }
        };
        scalars("fragment", fragment.iter().map(|f| f.to_string()).collect());
        scalars("contacts", count.iter().map(|c| c.to_string()).collect());
        if let Some(o) = &self.origin {
            scalars("origin", o.iter().map(|x| x.to_string()).collect());
        }
        let _ = writeln!(s, "VECTORS velocity_m_s double");
        for k in 0..n {
            let v = self.velocities.map(|v| v[k]).unwrap_or(V3::ZERO);
            let _ = writeln!(s, "{:e} {:e} {:e}", v.x, v.y, v.z);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two pairs: two fragments, read back by the formats' rules.
    #[test]
    fn both_formats_read_back_by_their_rules() {
        let pos =
            [V3::new(0.0, 0.0, 0.0), V3::new(1.2e-6, 0.0, 0.0), V3::new(5e-6, 0.0, 0.0), V3::new(6.2e-6, 0.0, 0.0)];
        let vel = [V3::new(1.0, 0.0, 0.0); 4];
        let f = Frame {
            positions: &pos,
            velocities: Some(&vel),
            contacts: &[(0, 1), (2, 3)],
            radius_m: 0.6e-6,
            origin: Some(vec![0, 0, 1, 1]),
            time_s: 1e-6,
        };
        let x = f.to_extxyz("two \"pairs\"");
        let lines: Vec<&str> = x.lines().collect();
        assert_eq!(lines[0], "4");
        let props = lines[1].split_whitespace().find_map(|t| t.strip_prefix("Properties=")).unwrap();
        let fields: Vec<&str> = props.split(':').collect();
        let columns: usize = fields.chunks(3).map(|c| c[2].parse::<usize>().unwrap()).sum();
        assert_eq!(columns, 11);
        for l in &lines[2..] {
            assert_eq!(l.split_whitespace().count(), columns, "{l}");
        }
        let frag =
            fields.chunks(3).take_while(|c| c[0] != "fragment").map(|c| c[2].parse::<usize>().unwrap()).sum::<usize>();
        let ids: Vec<&str> = lines[2..].iter().map(|l| l.split_whitespace().nth(frag).unwrap()).collect();
        assert_eq!(ids, ["0", "0", "1", "1"]);
        let v = f.to_vtk("t");
        assert!(v.starts_with("# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 4 double\n"));
        assert!(
            v.contains("VERTICES 4 8\n") && v.contains("LINES 2 6\n2 0 1\n2 2 3\n") && v.contains("POINT_DATA 4\n")
        );
        assert!(v.contains("SCALARS origin int 1\nLOOKUP_TABLE default\n0\n0\n1\n1\n"));
    }
}
