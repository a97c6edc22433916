//! Real processes on loopback — a coordinator and workers of the `bouncemap` binary,
//! killed when dropped — for the tests (`tests/common`) and the benches that run them
//! (`bench chaos`, `bench hostile`): one way to start, address, stop and read them.

use anyhow::{bail, Context, Result};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The `bouncemap` binary beside the running one (the benches' binary is built beside it).
pub fn bouncemap_beside_me() -> Result<PathBuf> {
    let me = std::env::current_exe().context("this binary's path")?;
    let exe = me.with_file_name(format!("bouncemap{}", std::env::consts::EXE_SUFFIX));
    if !exe.exists() {
        bail!("{} is not built (cargo build --release --bin bouncemap)", exe.display());
    }
    Ok(exe)
}

/// A process killed (SIGKILL) when dropped; its stderr goes to `log`.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    /// What it wrote to stderr so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn sigterm(&mut self) {
        let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
    }

    /// SIGTERM, then wait up to `grace` for it to exit by itself; SIGKILL after that.
    pub fn stop(&mut self, grace: Duration) {
        self.sigterm();
        if self.wait(grace).is_none() {
            self.kill9();
        }
    }

    /// Wait for the process to exit by itself.
    pub fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// A running coordinator and its base URL.
pub struct Server {
    pub proc: Proc,
    pub base: String,
}

/// `EXE serve --bind BIND --data-dir DATA EXTRA…` with `RUST_LOG=info`.
pub fn serve_command(exe: &Path, bind: &str, data_dir: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(exe);
    c.args(["serve", "--bind", bind, "--data-dir"]).arg(data_dir).args(extra).env("RUST_LOG", "info");
    c
}

/// Start a coordinator from `cmd` (`serve_command`, or a wrapper that execs it): stderr
/// appended to `log`, the address read from its first line on stdout ("bouncemap
/// coordinator listening on URL"), which it prints once it accepts connections.
pub fn start_server(mut cmd: Command, log: &Path) -> Result<Server> {
    let err =
        std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| log.display().to_string())?;
    let mut child = cmd.stdout(Stdio::piped()).stderr(err).spawn().context("starting the coordinator")?;
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("piped")).read_line(&mut line)?;
    let proc = Proc { child, log: log.to_path_buf() };
    match line.trim().strip_prefix("bouncemap coordinator listening on ") {
        Some(base) => Ok(Server { base: base.to_string(), proc }),
        None => bail!("the coordinator printed no address ({line:?}); its log:\n{}", proc.log()),
    }
}

/// `EXE work --cpu --server BASE --name NAME --work-dir WORK EXTRA…` (one thread unless
/// `extra` says `--threads`), `RUST_LOG=info`, stderr appended to `log`.
pub fn start_worker(exe: &Path, base: &str, work_dir: &Path, name: &str, extra: &[&str], log: &Path) -> Result<Proc> {
    let threads: &[&str] = if extra.contains(&"--threads") { &[] } else { &["--threads", "1"] };
    let err =
        std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| log.display().to_string())?;
    let child = Command::new(exe)
        .args(["work", "--cpu", "--server", base, "--name", name, "--work-dir"])
        .arg(work_dir)
        .args(threads)
        .args(extra)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .context("starting a worker")?;
    Ok(Proc { child, log: log.to_path_buf() })
}

/// A free loopback port (bound and released: a small race, fine for tests).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).unwrap_or(0)
}
