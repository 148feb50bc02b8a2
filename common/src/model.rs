//! The model version: the one name for everything besides the genome and the settings that an
//! evaluation's result depends on (the simulation in `modbots-worker`, the controllers here, the
//! physics engine and its settings).
//!
//! Results are only comparable, cacheable and resumable under one model version, so a store
//! records the version it was made with, a master accepts only workers of its own version and
//! resumes only runs of it, and `modbots replay` re-simulates under the stored version (a build
//! simulates every version up to its own, `modbots_worker::model::Solver::of`).
//!
//! **The rule** (`docs/architecture.md`): a change that moves any evaluation result, even by one
//! bit, bumps [`MODEL_VERSION`] by hand, in the same commit. The committed golden evaluations
//! (`worker/tests/golden/evaluations.json`) record the version they were made under; their test
//! fails when results change under an unchanged version, and their generator refuses to write
//! changed results without a bump. Edits that cannot move a result (comments, the command line,
//! the service, logging) leave the version alone, so stored runs stay resumable and deployed
//! workers stay usable across them. The physics dependencies that can move a result are pinned
//! to exact versions in the workspace's `Cargo.toml`.

use std::fmt;

/// The model version of this build. Bump it by hand whenever any evaluation result changes.
///
/// * 1: rapier 0.36.1, 3 substeps of 2 PGS iterations, upstream joint limits.
/// * 2: the same rapier with speculative joint limits (`vendor/rapier3d`), one substep of 5 PGS
///   iterations: 1.3–1.5 times version 1's episode rate (`docs/simulation.md`).
pub const MODEL_VERSION: u32 = 2;

/// A model version, as stores record it and workers report it (`modbots-model N`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ModelVersion(pub u32);

/// The prefix of an identity string.
const PREFIX: &str = "modbots-model ";

/// Engine fingerprints written before model versions existed, and the version each one is.
/// Stores and workers of these builds are accepted as that version, so nothing in use is
/// stranded by the change from fingerprints to versions.
const LEGACY_FINGERPRINTS: [(&str, u32); 1] = [(
    "modbots-worker 0.1.0 model 14b87b3e01bbe852 rapier3d 0.36.1 f32 enhanced-determinism solver 3x2+1 corrective 10 gyroscopic false ccd off bvh-static groups seams drive 200/5 limit 1.5707964 friction 0.6/1 damping 0.05 gravity -9.81",
    1,
)];

impl ModelVersion {
    /// This build's model version.
    pub const CURRENT: ModelVersion = ModelVersion(MODEL_VERSION);

    /// The identity string: what a store's `meta.engine` holds and what a worker reports as its
    /// `engine_fingerprint`.
    pub fn identity(self) -> String {
        format!("{PREFIX}{}", self.0)
    }

    /// The version an identity string names: `modbots-model N`, or one of the engine
    /// fingerprints of the builds before model versions. `None` for anything else (another
    /// program, or a build whose fingerprint is not known to be any version).
    pub fn from_identity(identity: &str) -> Option<ModelVersion> {
        if let Some(n) = identity.strip_prefix(PREFIX) {
            // Only the canonical spelling: "modbots-model 01" or "+1" is not an identity.
            return n
                .parse::<u32>()
                .ok()
                .filter(|v| v.to_string() == n)
                .map(ModelVersion);
        }
        LEGACY_FINGERPRINTS
            .iter()
            .find(|(f, _)| *f == identity)
            .map(|&(_, v)| ModelVersion(v))
    }

    /// Whether results made under `identity` are this build's: the same version.
    pub fn accepts(self, identity: &str) -> bool {
        ModelVersion::from_identity(identity) == Some(self)
    }
}

impl fmt::Display for ModelVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "model version {}", self.0)
    }
}

/// Says why results made under `identity` cannot be mixed with this build's, for refusals.
pub fn describe(identity: &str) -> String {
    match ModelVersion::from_identity(identity) {
        Some(v) => v.to_string(),
        None if identity.is_empty() => "no recorded model version".to_string(),
        None => format!("an unknown model (`{identity}`)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identities_round_trip_and_legacy_fingerprints_are_version_1() {
        let v = ModelVersion::CURRENT;
        assert_eq!(ModelVersion::from_identity(&v.identity()), Some(v));
        assert_eq!(ModelVersion(7).identity(), "modbots-model 7");
        assert_eq!(
            ModelVersion::from_identity(LEGACY_FINGERPRINTS[0].0),
            Some(ModelVersion(1))
        );
        for bad in [
            "",
            "modbots-model ",
            "modbots-model 01",
            "modbots-model +1",
            "modbots-model 1 ",
            "modbots-worker 0.1.0 model 0000000000000000 rapier3d 0.36.1",
        ] {
            assert_eq!(ModelVersion::from_identity(bad), None, "{bad:?}");
        }
        assert!(ModelVersion(1).accepts(LEGACY_FINGERPRINTS[0].0));
        assert!(!ModelVersion(2).accepts(LEGACY_FINGERPRINTS[0].0));
        assert_eq!(describe("x"), "an unknown model (`x`)");
        assert_eq!(describe("modbots-model 3"), "model version 3");
    }
}
