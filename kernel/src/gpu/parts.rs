//! Storage arrays split across bindings. An adapter binds at most
//! `max_storage_buffer_binding_size` bytes per storage buffer (128 MiB on lavapipe), far
//! less than its memory: the contact state of 10⁵ monomers in f64 is 154 MB. An array
//! too big for one binding is held in parts of 2^shift elements each, bound one after
//! the other; the composed shader reaches them through `NAME_ld(i)` / `NAME_st(i, v)`,
//! which pick the part by `i >> shift` (`rewrite`). An array that fits keeps its plain
//! `NAME[i]`: a scene that needs no split gets the same shader as before.

use super::adapter::gpu_error;
use super::Gpu;
use crate::KernelError;

/// How one storage array is split.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Split {
    pub(super) name: &'static str,
    /// WGSL element type (`P`, `R`, `u32`).
    pub(super) ty: &'static str,
    pub(super) parts: u32,
    /// log2 of the elements per part.
    pub(super) shift: u32,
}

/// Parts of 2^shift elements of `elem` bytes under `limit` bytes per binding for
/// `bytes` in all: (parts, shift).
pub(super) fn plan(bytes: u64, elem: u64, limit: u64) -> (u32, u32) {
    let per = (limit / elem).max(1);
    let shift = 63 - per.leading_zeros();
    let part_bytes = (1u64 << shift) * elem;
    if bytes <= limit {
        return (1, shift.min(31));
    }
    (bytes.div_ceil(part_bytes) as u32, shift.min(31))
}

/// A storage array on the GPU in one or more buffers of `part_bytes` each (the last
/// shorter), written, read and cleared as one.
pub(super) struct Parted {
    pub(super) bufs: Vec<wgpu::Buffer>,
    part_bytes: u64,
}

impl Parted {
    pub(super) fn new(device: &wgpu::Device, label: &str, bytes: u64, parts: u32, shift: u32, elem: u64) -> Parted {
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
        let part_bytes = if parts > 1 { (1u64 << shift) * elem } else { bytes.max(16).next_multiple_of(8) };
        let bufs = (0..parts as u64)
            .map(|k| {
                let size = (bytes - k * part_bytes).min(part_bytes).max(16).next_multiple_of(8);
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(&format!("{label} {k}")),
                    size,
                    usage,
                    mapped_at_creation: false,
                })
            })
            .collect();
        Parted { bufs, part_bytes }
    }

    /// The (part, offset in it, length) pieces of the byte range [offset, offset + len).
    fn pieces(&self, offset: u64, len: u64) -> Vec<(usize, u64, u64)> {
        let mut out = Vec::new();
        let (mut at, end) = (offset, offset + len);
        while at < end {
            let k = (at / self.part_bytes) as usize;
            let within = at - k as u64 * self.part_bytes;
            let take = (self.part_bytes - within).min(end - at);
            out.push((k, within, take));
            at += take;
        }
        out
    }

    pub(super) fn write(&self, queue: &wgpu::Queue, offset: u64, data: &[u8]) {
        let mut from = 0usize;
        for (k, within, take) in self.pieces(offset, data.len() as u64) {
            queue.write_buffer(&self.bufs[k], within, &data[from..from + take as usize]);
            from += take as usize;
        }
    }

    pub(super) fn read(&self, gpu: &Gpu, offset: u64, len: u64) -> Result<Vec<u8>, KernelError> {
        let mut out = Vec::with_capacity(len as usize);
        for (k, within, take) in self.pieces(offset, len) {
            out.extend(gpu.read(&self.bufs[k], within, take)?);
        }
        Ok(out)
    }

    pub(super) fn clear(&self, enc: &mut wgpu::CommandEncoder) {
        for b in &self.bufs {
            enc.clear_buffer(b, 0, None);
        }
    }
}

/// The composed source with each split array's declaration replaced by its parts and
/// its uses by accessors; then every `@binding(N)` renumbered in order of appearance
/// (the order the host binds the buffers in).
pub(super) fn rewrite(src: &str, splits: &[Split]) -> Result<String, KernelError> {
    let mut out = src.to_string();
    let mut accessors = String::new();
    for s in splits.iter().filter(|s| s.parts > 1) {
        let decl = format!("var<storage, read_write> {}: array<{}>;", s.name, s.ty);
        let line = out
            .lines()
            .find(|l| l.contains(&decl))
            .ok_or_else(|| gpu_error(format!("the step shader declares no {decl}")))?
            .to_string();
        let parts: Vec<String> = (0..s.parts)
            .map(|k| format!("@group(0) @binding(0) var<storage, read_write> {}_{k}: array<{}>;", s.name, s.ty))
            .collect();
        out = out.replacen(&line, &parts.join("\n"), 1);
        out = rewrite_uses(&out, s.name);
        let mask = (1u64 << s.shift) - 1;
        let (name, ty, shift) = (s.name, s.ty, s.shift);
        let last = s.parts - 1;
        accessors.push_str(&format!(
            "\n// {name} in {n} parts of 2^{shift} elements (gpu/parts.rs).\nfn {name}_ld(i: u32) -> {ty} {{\n    let k = i >> {shift}u;\n    let o = i & {mask}u;\n",
            n = s.parts
        ));
        for k in 0..last {
            accessors.push_str(&format!("    if k == {k}u {{\n        return {name}_{k}[o];\n    }}\n"));
        }
        accessors.push_str(&format!("    return {name}_{last}[o];\n}}\n"));
        accessors.push_str(&format!(
            "fn {name}_st(i: u32, v: {ty}) {{\n    let k = i >> {shift}u;\n    let o = i & {mask}u;\n"
        ));
        for k in 0..last {
            accessors.push_str(&format!("    if k == {k}u {{\n        {name}_{k}[o] = v;\n        return;\n    }}\n"));
        }
        accessors.push_str(&format!("    {name}_{last}[o] = v;\n}}\n"));
    }
    out.push_str(&accessors);
    // Renumber the bindings in order.
    let mut numbered = String::with_capacity(out.len());
    let mut rest = out.as_str();
    let mut next = 0;
    while let Some(at) = rest.find("@binding(") {
        numbered.push_str(&rest[..at]);
        let close = rest[at..].find(')').map(|c| at + c).ok_or_else(|| gpu_error("unclosed @binding("))?;
        numbered.push_str(&format!("@binding({next})"));
        next += 1;
        rest = &rest[close + 1..];
    }
    numbered.push_str(rest);
    Ok(numbered)
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// The index of the bracket that closes the one opened just before `from`.
fn closing(b: &[u8], from: usize, open: u8, close: u8) -> usize {
    let mut depth = 1;
    let mut i = from;
    while i < b.len() {
        if b[i] == open {
            depth += 1;
        } else if b[i] == close {
            depth -= 1;
            if depth == 0 {
                return i;
            }
        }
        i += 1;
    }
    b.len()
}

/// The end of a statement's value: the `;` at bracket depth 0 from `from`.
fn statement_end(b: &[u8], from: usize) -> usize {
    let mut depth = 0i32;
    for (i, &c) in b.iter().enumerate().skip(from) {
        match c {
            b'(' | b'[' => depth += 1,
            b')' | b']' => depth -= 1,
            b';' if depth == 0 => return i,
            _ => {}
        }
    }
    b.len()
}

/// `name[i]` → `name_ld(i)`, `name[i] = v;` → `name_st(i, v);`, `name[i] += v;` →
/// `name_st(i, name_ld(i) + (v));` (and `-=`), inside indices and values too.
fn rewrite_uses(src: &str, name: &str) -> String {
    let b = src.as_bytes();
    let pat = format!("{name}[");
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let hit = src[i..].starts_with(&pat) && (i == 0 || !is_ident(b[i - 1]));
        if !hit {
            let ch = src[i..].chars().next().expect("in range");
            out.push(ch);
            i += ch.len_utf8();
            continue;
        }
        let open = i + pat.len();
        let close = closing(b, open, b'[', b']');
        let index = rewrite_uses(&src[open..close], name);
        let mut j = close + 1;
        while j < b.len() && b[j] == b' ' {
            j += 1;
        }
        let op = if src[j..].starts_with("+=") {
            Some("+")
        } else if src[j..].starts_with("-=") {
            Some("-")
        } else if src[j..].starts_with('=') && !src[j..].starts_with("==") {
            Some("=")
        } else {
            None
        };
        match op {
            None => {
                out.push_str(&format!("{name}_ld({index})"));
                i = close + 1;
            }
            Some(op) => {
                let from = j + if op == "=" { 1 } else { 2 };
                let end = statement_end(b, from);
                let value = rewrite_uses(src[from..end].trim(), name);
                if op == "=" {
                    out.push_str(&format!("{name}_st({index}, {value})"));
                } else {
                    out.push_str(&format!("{name}_st({index}, {name}_ld({index}) {op} ({value}))"));
                }
                i = end;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uses_become_accessors() {
        let src = "let a = cs[b + 1u];\ncs[b] = c.n1.x;\nacc[x] += P(cs[k]);\nacc[y] -= g;\nif cj[id] == EMPTY {}\nlet z = wcs[1];";
        let s = rewrite_uses(&rewrite_uses(&rewrite_uses(src, "cs"), "acc"), "cj");
        assert_eq!(
            s,
            "let a = cs_ld(b + 1u);\ncs_st(b, c.n1.x);\nacc_st(x, acc_ld(x) + (P(cs_ld(k))));\nacc_st(y, acc_ld(y) - (g));\n\
             if cj_ld(id) == EMPTY {}\nlet z = wcs[1];"
        );
    }

    #[test]
    fn plans_parts_under_the_limit() {
        // 154 MB of f64 under 128 MiB: two parts of 2^24 elements.
        assert_eq!(plan(154_000_000, 8, 128 << 20), (2, 24));
        assert_eq!(plan(1000, 8, 128 << 20), (1, 24));
        // 64 KiB parts of u32: 2^14 elements each.
        assert_eq!(plan(200_000, 4, 64 << 10), (4, 14));
    }

    #[test]
    fn declarations_split_and_bindings_renumber() {
        let src = "@group(0) @binding(0) var<storage, read_write> a: array<u32>;\n\
                   @group(0) @binding(1) var<storage, read_write> cs: array<R>;\n\
                   @group(0) @binding(2) var<storage, read_write> b: array<u32>;\nfn f() { cs[3u] = cs[4u]; }\n";
        let s = rewrite(src, &[Split { name: "cs", ty: "R", parts: 3, shift: 10 }]).unwrap();
        assert!(s.contains("@binding(1) var<storage, read_write> cs_0: array<R>;"), "{s}");
        assert!(s.contains("@binding(3) var<storage, read_write> cs_2: array<R>;"), "{s}");
        assert!(s.contains("@binding(4) var<storage, read_write> b: array<u32>;"), "{s}");
        assert!(s.contains("cs_st(3u, cs_ld(4u));"), "{s}");
        assert!(s.contains("fn cs_ld(i: u32) -> R {") && s.contains("return cs_2[o];"), "{s}");
    }
}
