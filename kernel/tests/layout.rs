//! The kernel's invariants of ARCHITECTURE.md, checked by reading its source: no cycle
//! between its modules, the GPU backend never names the CPU backend, and the kernel
//! does no I/O and sets no environment. A `use` that breaks one of them fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Names the crate root re-exports, and the module each comes from.
const ROOT: [(&str, &str); 12] = [
    ("CpuSim", "cpu"),
    ("Backend", "backend"),
    ("Engine", "engine"),
    ("EngineInfo", "engine"),
    ("RunOutcome", "engine"),
    ("StopReason", "engine"),
    ("LedgerRow", "ledger"),
    ("Derived", "material"),
    ("Material", "material"),
    ("TwistModulus", "material"),
    ("Scene", "scene"),
    ("KernelError", ""),
];

/// Source without comments and without the unit tests (they may reach anywhere).
fn code(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or("");
    text.lines().map(|l| l.split("//").next().unwrap_or("")).collect::<Vec<_>>().join("\n")
}

fn files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            // A test module in its own file (`#[cfg(test)] mod tests;` in its parent) is
            // test code, like a `#[cfg(test)]` block (`code`).
            let parent = p.with_file_name("mod.rs");
            let test_module = p.file_name().is_some_and(|n| n == "tests.rs")
                && std::fs::read_to_string(&parent).is_ok_and(|t| t.contains("#[cfg(test)]\nmod tests;"));
            if !test_module {
                out.push(p);
            }
        }
    }
}

/// The top-level module of each file, and the modules it names through `crate::`.
fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut list = Vec::new();
    files(&src, &mut list);
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in list {
        let rel = f.strip_prefix(&src).unwrap().to_string_lossy().replace('\\', "/");
        let module = rel.trim_end_matches(".rs").split('/').next().unwrap().to_string();
        if module == "lib" {
            continue;
        }
        let text = code(&std::fs::read_to_string(&f).unwrap());
        let deps = g.entry(module.clone()).or_default();
        for (k, _) in text.match_indices("crate::") {
            let rest = &text[k + 7..];
            let names: Vec<&str> = if let Some(group) = rest.strip_prefix('{') {
                group.split('}').next().unwrap().split(',').map(|s| s.trim().split("::").next().unwrap()).collect()
            } else {
                vec![rest.split(|c: char| !(c.is_alphanumeric() || c == '_')).next().unwrap()]
            };
            for name in names {
                let target =
                    ROOT.iter().find(|(n, _)| *n == name).map(|(_, m)| m.to_string()).unwrap_or(name.to_string());
                if !target.is_empty() && target != module && target.chars().next().unwrap().is_lowercase() {
                    deps.insert(target);
                }
            }
        }
    }
    g
}

#[test]
fn the_kernel_modules_form_no_cycle() {
    let g = graph();
    assert!(
        g.contains_key("cpu") && g.contains_key("start") && g["cpu"].contains("start"),
        "the scan sees the modules: {g:?}"
    );
    // Depth-first search for a back edge.
    fn visit(m: &str, g: &BTreeMap<String, BTreeSet<String>>, path: &mut Vec<String>, done: &mut BTreeSet<String>) {
        if done.contains(m) {
            return;
        }
        if let Some(k) = path.iter().position(|p| p == m) {
            panic!("module cycle: {} -> {m}", path[k..].join(" -> "));
        }
        path.push(m.to_string());
        for d in g.get(m).into_iter().flatten() {
            visit(d, g, path, done);
        }
        path.pop();
        done.insert(m.to_string());
    }
    let mut done = BTreeSet::new();
    for m in g.keys() {
        visit(m, &g, &mut Vec::new(), &mut done);
    }
}

#[test]
fn the_gpu_backend_never_reads_the_cpu_backend() {
    let g = graph();
    assert!(!g["gpu"].contains("cpu"), "gpu/ names crate::cpu: {:?}", g["gpu"]);
    assert!(g["gpu"].contains("start"), "the GPU starts from crate::start");
}

#[test]
fn the_kernel_does_no_io_and_sets_no_environment() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut list = Vec::new();
    files(&src, &mut list);
    for f in list {
        let text = code(&std::fs::read_to_string(&f).unwrap());
        for banned in ["std::fs", "std::env", "std::net", "std::process", "set_var", "File::"] {
            assert!(!text.contains(banned), "{} uses {banned}", f.display());
        }
    }
}

/// The floating-point policy (docs/reproducibility.md): the kernel uses the platform
/// only for + − × ÷ and √ (correctly rounded everywhere); sin, cos, cbrt come from the
/// pure-Rust `libm` (the same bits on every machine), and nothing asks for a fused
/// multiply-add (Rust never contracts a·b + c on its own).
#[test]
fn the_kernel_takes_no_transcendental_function_from_the_platform() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut list = Vec::new();
    files(&src, &mut list);
    let banned = [
        ".sin()",
        ".cos()",
        ".tan()",
        ".sin_cos()",
        ".exp()",
        ".exp2()",
        ".ln()",
        ".log10()",
        ".log2()",
        ".powf(",
        ".cbrt()",
        ".hypot(",
        ".atan",
        ".asin",
        ".acos",
        ".sinh",
        ".cosh",
        ".tanh",
        ".mul_add(",
    ];
    for f in list {
        let text = code(&std::fs::read_to_string(&f).unwrap());
        for b in banned {
            assert!(!text.contains(b), "{} calls {b} (use libm, docs/reproducibility.md)", f.display());
        }
    }
}
