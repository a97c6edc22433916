//! The words both sides use, typed once: precision modes, backends. They travel as the
//! same strings as before (`"f64"`, `"cpu"`, …), so the JSON of specs, claims and
//! results is unchanged; inside the programs nothing matches them as strings.

use serde::{Deserialize, Serialize};

/// A name that is not one of the allowed ones.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("must be {allowed}, got {got:?}")]
pub struct UnknownName {
    pub got: String,
    pub allowed: &'static str,
}

/// The GPU backend's precision modes (docs/gpu.md): particle state and contact math in
/// f64; state in f64 and contact math in f32; both in f32.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    F64,
    Mixed,
    F32,
}

impl Precision {
    pub const ALL: [Precision; 3] = [Precision::F64, Precision::Mixed, Precision::F32];
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::Mixed => "mixed",
            Precision::F32 => "f32",
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Precision {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Precision, UnknownName> {
        Precision::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownName { got: s.to_string(), allowed: "one of f64, mixed, f32" })
    }
}

/// What runs a job: the CPU reference or a GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    Cpu,
    Gpu,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        }
    }
    /// The precisions a backend can run at all: the CPU backend runs f64 only (this is
    /// the one place that says so); a GPU adapter may lack f64 (`kernel::gpu`).
    pub fn precisions(self) -> &'static [Precision] {
        match self {
            Backend::Cpu => &[Precision::F64],
            Backend::Gpu => &Precision::ALL,
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Backend {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Backend, UnknownName> {
        [Backend::Cpu, Backend::Gpu]
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| UnknownName { got: s.to_string(), allowed: "one of cpu, gpu" })
    }
}

/// What a sweep asks for: a backend, or whichever claims the job first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BackendChoice {
    #[default]
    Any,
    Cpu,
    Gpu,
}

impl BackendChoice {
    pub fn name(self) -> &'static str {
        match self {
            BackendChoice::Any => "any",
            BackendChoice::Cpu => "cpu",
            BackendChoice::Gpu => "gpu",
        }
    }
    /// Whether a runner of `backend` may take a job that asks for this.
    pub fn allows(self, backend: Backend) -> bool {
        match self {
            BackendChoice::Any => true,
            BackendChoice::Cpu => backend == Backend::Cpu,
            BackendChoice::Gpu => backend == Backend::Gpu,
        }
    }
    /// The precisions this choice can run (any: what either backend can).
    pub fn precisions(self) -> &'static [Precision] {
        match self {
            BackendChoice::Cpu => Backend::Cpu.precisions(),
            BackendChoice::Any | BackendChoice::Gpu => Backend::Gpu.precisions(),
        }
    }
}

impl std::fmt::Display for BackendChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_as_before() {
        for p in Precision::ALL {
            assert_eq!(p.name().parse::<Precision>().unwrap(), p);
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{}\"", p.name()));
        }
        assert_eq!("f16".parse::<Precision>().unwrap_err().to_string(), "must be one of f64, mixed, f32, got \"f16\"");
        assert_eq!(serde_json::to_string(&BackendChoice::Any).unwrap(), "\"any\"");
        assert_eq!(serde_json::from_str::<Backend>("\"gpu\"").unwrap(), Backend::Gpu);
        assert!(BackendChoice::Any.allows(Backend::Cpu) && !BackendChoice::Gpu.allows(Backend::Cpu));
        assert_eq!(Backend::Cpu.precisions(), &[Precision::F64]);
    }
}
