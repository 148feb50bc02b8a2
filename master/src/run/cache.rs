//! The fitness cache: an evaluation is a pure function of (genome, settings, model version), so
//! a genome identical to one already evaluated reuses its result. Results are identical with or
//! without it (`reuse_fitness`); it only saves episodes.

use crate::store::GenomeDigest;
use modbots_common::Evaluation;
use sha2::{Digest, Sha256};
use std::collections::HashMap;

/// The cache of one run: keyed by a hash of exactly what an evaluation depends on.
pub(crate) struct FitnessCache {
    model: String,
    settings_json: String,
    entries: HashMap<[u8; 32], Evaluation>,
}

impl FitnessCache {
    /// An empty cache for results of `model` (its identity) under the settings `settings_json`.
    pub(crate) fn new(model: String, settings_json: String) -> Self {
        FitnessCache {
            model,
            settings_json,
            entries: HashMap::new(),
        }
    }

    /// The key of a genome, given its JSON's digest (which the store keys on as well, so the
    /// text is hashed once).
    pub(crate) fn key(&self, genome: &GenomeDigest) -> [u8; 32] {
        let mut h = Sha256::new();
        for part in [
            self.model.as_bytes(),
            self.settings_json.as_bytes(),
            &genome.0,
        ] {
            h.update((part.len() as u64).to_le_bytes());
            h.update(part);
        }
        h.finalize().into()
    }

    /// The cached result for a key.
    pub(crate) fn get(&self, key: &[u8; 32]) -> Option<&Evaluation> {
        self.entries.get(key)
    }

    /// Remembers a result (the first one stays: results of one key are identical).
    pub(crate) fn insert(&mut self, key: [u8; 32], e: Evaluation) {
        self.entries.entry(key).or_insert(e);
    }
}
