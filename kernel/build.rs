//! The code version every result records: the git commit the kernel was built from and
//! whether the tree had changes then ("unknown" outside a git checkout, e.g. a tarball).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let modified = git(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty());
    println!("cargo:rustc-env=BOUNCEMAP_COMMIT={commit}");
    println!(
        "cargo:rustc-env=BOUNCEMAP_TREE_MODIFIED={}",
        match modified {
            Some(true) => "true",
            Some(false) => "false",
            None => "unknown",
        }
    );
    // A new commit (or a checkout) rebuilds this; edits to the tree alone do not, so
    // `tree_modified` says whether the tree differed from the commit when the kernel was
    // last built.
    for p in ["../.git/HEAD", "../.git/index"] {
        println!("cargo:rerun-if-changed={p}");
    }
}
