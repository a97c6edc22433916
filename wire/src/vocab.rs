//! The words both sides use, typed once: precision modes, backends, generator methods,
//! BAM migrations, orientations, outcomes and why a collision stopped. They travel as
//! the same strings as before (`"f64"`, `"cpu"`, `"cpe"`, `"sticking"`, …), so the
//! JSON of specs, claims, results and the database is unchanged; inside the programs
//! nothing matches them as strings. The kernel uses these types as its own.

use serde::{Deserialize, Serialize};

/// A name that is not one of the allowed ones.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("must be {allowed}, got {got:?}")]
pub struct UnknownName {
    pub got: String,
    pub allowed: &'static str,
}

/// A closed set of names: the enum, its names, `FromStr` (an `UnknownName` listing the
/// allowed ones), `Display`, and serde as the bare name (a bad name in a spec is an
/// error naming the field and the allowed names).
macro_rules! names {
    ($(#[$m:meta])* $name:ident, $allowed:literal { $($(#[$vm:meta])* $v:ident = $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum $name {
            $($(#[$vm])* $v),+
        }

        impl $name {
            pub const ALL: [$name; [$($s),+].len()] = [$($name::$v),+];
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$v => $s),+
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $name {
            type Err = UnknownName;
            fn from_str(s: &str) -> Result<$name, UnknownName> {
                $name::ALL
                    .iter()
                    .copied()
                    .find(|x| x.name() == s)
                    .ok_or_else(|| UnknownName { got: s.to_string(), allowed: $allowed })
            }
        }

        /// In the API description: a string, one of the names.
        impl utoipa::PartialSchema for $name {
            fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
                utoipa::openapi::schema::ObjectBuilder::new()
                    .schema_type(utoipa::openapi::schema::Type::String)
                    .enum_values(Some([$($s),+]))
                    .into()
            }
        }
        impl utoipa::ToSchema for $name {}

        impl Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<$name, D::Error> {
                let s = std::borrow::Cow::<str>::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }

        /// In SQLite: the name as TEXT (feature `sqlx`). A stored name that is not one
        /// of these is a decode error naming the allowed ones.
        #[cfg(feature = "sqlx")]
        impl sqlx::Type<sqlx::Sqlite> for $name {
            fn type_info() -> sqlx::sqlite::SqliteTypeInfo {
                <&str as sqlx::Type<sqlx::Sqlite>>::type_info()
            }
            fn compatible(ty: &sqlx::sqlite::SqliteTypeInfo) -> bool {
                <&str as sqlx::Type<sqlx::Sqlite>>::compatible(ty)
            }
        }
        #[cfg(feature = "sqlx")]
        impl<'q> sqlx::Encode<'q, sqlx::Sqlite> for $name {
            fn encode_by_ref(
                &self,
                buf: &mut <sqlx::Sqlite as sqlx::Database>::ArgumentBuffer<'q>,
            ) -> Result<sqlx::encode::IsNull, sqlx::error::BoxDynError> {
                <&str as sqlx::Encode<'q, sqlx::Sqlite>>::encode(self.name(), buf)
            }
        }
        #[cfg(feature = "sqlx")]
        impl<'r> sqlx::Decode<'r, sqlx::Sqlite> for $name {
            fn decode(value: sqlx::sqlite::SqliteValueRef<'r>) -> Result<$name, sqlx::error::BoxDynError> {
                let s = <&str as sqlx::Decode<'r, sqlx::Sqlite>>::decode(value)?;
                Ok(s.parse::<$name>()?)
            }
        }
    };
}
/// For closed sets of names defined beside their data in other modules.
pub(crate) use names;

names! {
    /// How an aggregate is made (docs/aggregates.md).
    Method, "cpe, bam or sc" {
        /// Hexagonal close packing with random extraction.
        Cpe = "cpe",
        /// Ballistic aggregation with migration.
        Bam = "bam",
        /// Random ballistic deposition cake, static compaction, sphere cut out.
        Sc = "sc",
    }
}

names! {
    /// Where a BAM monomer migrates after it hits (docs/aggregates.md).
    #[derive(Default)]
    Migration, "shortest, random or center" {
        #[default]
        Shortest = "shortest",
        Random = "random",
        Center = "center",
    }
}

names! {
    /// Which radius a filling factor φ = N r³ / R³ uses (docs/aggregates.md, "Which φ").
    #[derive(Default)]
    PhiDefinition, "outer, centres or gyration" {
        /// R the outer radius: the farthest monomer's centre from the centre of mass,
        /// plus r.
        #[default]
        Outer = "outer",
        /// R the farthest monomer's centre from the centre of mass (no r): what the
        /// paper's numbers fit (its uncut packing at 0.74, its CPE axis to 0.68).
        Centres = "centres",
        /// R = √(5/3) R_g: the radius of a homogeneous sphere of the same radius of
        /// gyration (Kempf et al. 1999's kind of measure for porous aggregates).
        Gyration = "gyration",
    }
}

impl PhiDefinition {
    pub fn is_outer(&self) -> bool {
        *self == PhiDefinition::Outer
    }
}

names! {
    /// How the two aggregates of a collision are turned before they meet.
    Orientation, "aligned or random" {
        /// Keep each aggregate's own axes (the CPE lattice stays aligned).
        Aligned = "aligned",
        /// A seeded uniformly random rotation of each aggregate.
        Random = "random",
    }
}

names! {
    /// What a collision did (docs/physics.md §10), or why it cannot say: a run cut off
    /// by its time limit before the stop rule decided is `undecided`, one whose energy
    /// ledger missed the sweep's tolerance at every step tried is `inaccurate`
    /// (docs/accuracy.md). Neither counts as sticking, bouncing or fragmentation; both
    /// keep the classifier's provisional outcome beside them.
    Outcome, "sticking, bouncing, fragmentation, undecided or inaccurate" {
        Sticking = "sticking",
        Bouncing = "bouncing",
        Fragmentation = "fragmentation",
        Undecided = "undecided",
        Inaccurate = "inaccurate",
    }
}

impl Outcome {
    /// The three physical outcomes, the only ones a map's probabilities and boundaries
    /// are made of.
    pub const DECIDED: [Outcome; 3] = [Outcome::Sticking, Outcome::Bouncing, Outcome::Fragmentation];
    /// Sticking, bouncing or fragmentation: an outcome the simulation vouches for.
    pub fn is_decided(self) -> bool {
        Outcome::DECIDED.contains(&self)
    }
}

names! {
    /// What happened to each body, named for the target (the body a coagulation code
    /// grows), after Güttler et al. 2010 (A&A 513, A56) with the accretion efficiency of
    /// Wada et al. 2013 and Hasegawa et al. 2021; `wire::fate` gives the thresholds and
    /// docs/collisions.md their reasons. Unlike the paper's γ rule (`Outcome`), a
    /// projectile that bounces off a larger target is `bouncing` here, not `sticking`.
    Fate, "sticking, mass_transfer, bouncing, erosion or fragmentation" {
        /// The projectile ends in the target's remnant (nearly all of it).
        Sticking = "sticking",
        /// Part of the projectile stays on the target, the rest leaves.
        MassTransfer = "mass_transfer",
        /// The projectile leaves with (nearly) all of its mass; the target keeps its own.
        Bouncing = "bouncing",
        /// The target loses more than it gains (net loss beyond a tenth of the
        /// projectile's mass), but keeps most of itself.
        Erosion = "erosion",
        /// The target's largest remnant holds less than half of the target.
        Fragmentation = "fragmentation",
    }
}

names! {
    /// What colours a map's cells: γ, the largest fragment's share of the mass (the
    /// paper's rule), or each body's fate (`Fate`).
    #[derive(Default)]
    MapRule, "gamma or fate" {
        #[default]
        Gamma = "gamma",
        Fate = "fate",
    }
}

names! {
    /// Where a map's axes go (issue 43): the paper's (Seizinger & Kley 2013, Figs. 5–8:
    /// the collision velocity along x on a log axis, the filling factor up y) or the
    /// transpose (φ along x, log v up y: bouncemap's figures before issue 43).
    #[derive(Default)]
    MapLayout, "paper or transposed" {
        #[default]
        Paper = "paper",
        Transposed = "transposed",
    }
}

names! {
    /// How a map's cells are coloured under the γ rule: the paper's γ ramp (green at
    /// γ = 1, sticking; yellow at 0.5, bouncing of equals; red at 0, fragmentation),
    /// viridis over γ (monotonic in lightness), or one categorical colour per outcome
    /// (chosen to stay apart in greyscale and for the common colour-vision deficiencies).
    #[derive(Default)]
    MapColour, "paper, viridis or outcome" {
        #[default]
        Paper = "paper",
        Viridis = "viridis",
        Outcome = "outcome",
    }
}

names! {
    /// A map figure's heading: the sweep's id, name and what is drawn, with the line of
    /// how much is undecided (`full`); one line of what is drawn (`short`); or none (a
    /// paper's figure, whose caption says it).
    #[derive(Default)]
    MapTitle, "full, short or none" {
        #[default]
        Full = "full",
        Short = "short",
        None = "none",
    }
}

names! {
    /// Why a collision stopped (docs/physics.md §10).
    CollisionStop, "separated, settled, max_time or no_contact" {
        /// No body holds more than the sticking γ, and the fragments are moving apart
        /// with no contact and no monomer within interaction range.
        Separated = "separated",
        /// One body holds more than the sticking γ (debris may fly off), dissipation settled.
        Settled = "settled",
        MaxTime = "max_time",
        /// The aggregates never touched within the maximum time.
        NoContact = "no_contact",
    }
}

names! {
    /// Where a job is (docs/runner.md, "Jobs").
    JobState, "waiting, queued, leased, succeeded, failed, dead or cancelled" {
        Waiting = "waiting",
        Queued = "queued",
        Leased = "leased",
        Succeeded = "succeeded",
        Failed = "failed",
        Dead = "dead",
        Cancelled = "cancelled",
    }
}

names! {
    /// How one attempt at a job (one lease) ended: its result recorded, a failure
    /// reported, handed back by its worker, its lease expired, its job cancelled, or
    /// its result arrived after another attempt's had been recorded.
    AttemptOutcome, "succeeded, failed, released, expired, cancelled or superseded" {
        Succeeded = "succeeded",
        Failed = "failed",
        Released = "released",
        Expired = "expired",
        Cancelled = "cancelled",
        Superseded = "superseded",
    }
}

names! {
    /// What an artifact is; the coordinator validates each kind by its own format.
    ArtifactKind, "aggregate, ledger or frames" {
        /// The aggregate file format (`wire::aggfile`).
        Aggregate = "aggregate",
        /// A collision's ledger (`wire::ledger`: gzip of JSON lines).
        Ledger = "ledger",
        /// A collision's frames (`wire::frames`: gzip of JSON).
        Frames = "frames",
    }
}

names! {
    /// The coordinator's answer to a reported result: recorded now, recorded before
    /// (the same bytes again), or superseded by another attempt's (or a cancellation).
    CompleteStatus, "recorded, already_recorded or superseded" {
        Recorded = "recorded",
        AlreadyRecorded = "already_recorded",
        Superseded = "superseded",
    }
}

names! {
    /// What a job makes (`noop`: the queue benchmark's jobs, which make nothing).
    JobKind, "aggregate, collision or noop" {
        Aggregate = "aggregate",
        Collision = "collision",
        Noop = "noop",
    }
}

names! {
    /// The majority outcome of a map cell over its orientations: the leading decided
    /// outcome, or `mixed` on a tie; `undecided` or `inaccurate` where no orientation
    /// was decided (the undecided ones could go either way, so they never vote).
    Majority, "sticking, bouncing, fragmentation, mixed, undecided or inaccurate" {
        Sticking = "sticking",
        Bouncing = "bouncing",
        Fragmentation = "fragmentation",
        Mixed = "mixed",
        Undecided = "undecided",
        Inaccurate = "inaccurate",
    }
}

impl From<Outcome> for Majority {
    fn from(o: Outcome) -> Majority {
        match o {
            Outcome::Sticking => Majority::Sticking,
            Outcome::Bouncing => Majority::Bouncing,
            Outcome::Fragmentation => Majority::Fragmentation,
            Outcome::Undecided => Majority::Undecided,
            Outcome::Inaccurate => Majority::Inaccurate,
        }
    }
}

names! {
    /// The GPU backend's precision modes (docs/gpu.md): particle state and contact math
    /// in f64; state in f64 and contact math in f32; both in f32.
    Precision, "one of f64, mixed, f32" {
        F64 = "f64",
        Mixed = "mixed",
        F32 = "f32",
    }
}

/// The built-in materials' names live beside their data (`provenance::SweepMaterial`):
/// a new built-in is one definition in one file.
pub use crate::provenance::SweepMaterial;

names! {
    /// What an evaluator of a collision model does with a query outside the computed
    /// grid (issue 30): refuse it (the default), answer NaN, or take the nearest edge.
    #[derive(Default)]
    Outside, "clamp, nan or error" {
        Clamp = "clamp",
        Nan = "nan",
        #[default]
        Error = "error",
    }
}

names! {
    /// How a range axis `{from, to, count, spacing}` places its values: evenly (`linear`,
    /// the default) or at a constant ratio (`log`). The spec carries the word as text (the
    /// untagged `Axis` would turn a typed error into "no variant matched");
    /// `Axis::spacing` reads it as this.
    #[derive(Default)]
    Spacing, "linear or log" {
        #[default]
        Linear = "linear",
        Log = "log",
    }
}

names! {
    /// The unit system of a collision model file (issue 30): SI (m/s, kg, m) as the runs
    /// record them, or cgs (cm/s, g, cm) as DustPy and mcdust use.
    #[derive(Default)]
    Units, "si or cgs" {
        #[default]
        Si = "si",
        Cgs = "cgs",
    }
}

names! {
    /// What runs a job: the CPU reference or a GPU.
    Backend, "one of cpu, gpu" {
        Cpu = "cpu",
        Gpu = "gpu",
    }
}

impl Backend {
    /// The precisions a backend can run at all: the CPU backend runs f64 (the reference)
    /// and mixed (the contact math in f32, as the GPU's; this is the one place that says
    /// so); a GPU adapter may lack f64 (`kernel::gpu`).
    pub fn precisions(self) -> &'static [Precision] {
        match self {
            Backend::Cpu => &[Precision::F64, Precision::Mixed],
            Backend::Gpu => &Precision::ALL,
        }
    }
}

names! {
    /// What a sweep asks for: a backend, or whichever claims the job first.
    #[derive(Default)]
    BackendChoice, "one of any, cpu, gpu" {
        #[default]
        Any = "any",
        Cpu = "cpu",
        Gpu = "gpu",
    }
}

impl BackendChoice {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 29: every word of the vocabulary goes through the one macro (names,
    /// `FromStr`, serde, the API schema, the SQLite encoding): no enum here by hand.
    #[test]
    fn every_vocabulary_enum_is_made_by_the_macro() {
        let src = include_str!("vocab.rs");
        let code = &src[..src.find("#[cfg(test)]\nmod tests").unwrap()];
        assert_eq!(code.matches("pub enum ").count(), 1, "only the macro's `pub enum $name`");
        for name in ["Precision", "Backend", "BackendChoice", "JobState", "Outcome", "Majority"] {
            assert!(code.contains(&format!("    {name}, \"")), "{name} is not made by names!");
        }
        assert_eq!(BackendChoice::default(), BackendChoice::Any);
        assert_eq!(Precision::ALL.len(), 3);
    }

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
        assert_eq!(Backend::Cpu.precisions(), &[Precision::F64, Precision::Mixed]);
    }

    #[test]
    fn the_collision_words_travel_as_their_names() {
        for (json, o) in [("\"sticking\"", Outcome::Sticking), ("\"fragmentation\"", Outcome::Fragmentation)] {
            assert_eq!(serde_json::to_string(&o).unwrap(), json);
            assert_eq!(serde_json::from_str::<Outcome>(json).unwrap(), o);
        }
        assert_eq!(serde_json::to_string(&CollisionStop::MaxTime).unwrap(), "\"max_time\"");
        assert_eq!(CollisionStop::ALL.len(), 4);
        let e = serde_json::from_str::<Method>("\"rbd\"").unwrap_err().to_string();
        assert!(e.contains("must be cpe, bam or sc, got \"rbd\""), "{e}");
        assert_eq!("center".parse::<Migration>().unwrap(), Migration::Center);
        assert_eq!(Migration::default(), Migration::Shortest);
        assert!("sideways".parse::<Orientation>().is_err());
    }
}
