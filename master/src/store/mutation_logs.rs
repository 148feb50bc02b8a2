//! Mutation logs in run-store schema versions 2 and 3: each a small zstd frame.
//!
//! A log is some 480 bytes of JSON, nearly all of it the same keys in the same order, which is
//! as much as a compressed genome delta. Compressed against a fixed dictionary (a log with every
//! count 0) it is some 60 bytes.

use anyhow::Context;

/// The dictionary every version 2 log is compressed against. **Frozen**: stored frames can only
/// be read with exactly these bytes, so a change to the log's fields leaves it as it is (any
/// text still compresses against it); a different dictionary would be a new schema version.
const DICTIONARY: &[u8] = br#"{"body":{"visited":0,"angle":{"fired":0,"applied":0},"remove":{"fired":0,"applied":0},"add":{"fired":0,"applied":0},"copy":{"fired":0,"applied":0},"capped":0},"sine":{"amplitude":0,"phase":0,"offset":0},"neat":{"add_node":0,"delete_node":0,"add_connection":0,"delete_connection":0,"weight_perturb":0,"weight_replace":0,"bias_perturb":0,"bias_replace":0,"response_perturb":0,"response_replace":0,"activation":0,"aggregation":0,"enabled":0},"networks_mutated":0,"clone_switches":0}"#;

/// The zstd level of a log frame. Level 6 gives smaller frames than level 1 (50.1 against 57.0
/// bytes per individual in `modbots run --controller centralized --seed 1 --generations 100`,
/// 0.7 % of that run's store) but cost 4.5 % of the master's CPU in `modbots bench-cluster`
/// once genomes were stored as wire bytes; level 19 cost 17 % (`docs/store.md`). Frames of any
/// level read alike.
const LEVEL: i32 = 1;

/// The longest log text read back; a frame claiming more is damaged.
const MAX_TEXT: usize = 1 << 20;

/// Compresses and decompresses mutation logs.
pub(crate) struct MutationLogCodec {
    compressor: zstd::bulk::Compressor<'static>,
    decompressor: zstd::bulk::Decompressor<'static>,
}

impl MutationLogCodec {
    pub(crate) fn new() -> anyhow::Result<MutationLogCodec> {
        let mut compressor = zstd::bulk::Compressor::with_dictionary(LEVEL, DICTIONARY)
            .context("cannot set up zstd compression")?;
        compressor
            .include_checksum(true)
            .context("cannot set zstd's checksum flag")?;
        Ok(MutationLogCodec {
            compressor,
            decompressor: zstd::bulk::Decompressor::with_dictionary(DICTIONARY)
                .context("cannot set up zstd decompression")?,
        })
    }

    /// A log's frame.
    pub(crate) fn encode(&mut self, log: &str) -> anyhow::Result<Vec<u8>> {
        self.compressor
            .compress(log.as_bytes())
            .context("cannot compress a mutation log")
    }

    /// A frame's log.
    pub(crate) fn decode(&mut self, frame: &[u8]) -> anyhow::Result<String> {
        let bytes = self
            .decompressor
            .decompress(frame, MAX_TEXT)
            .context("a stored mutation log cannot be decompressed")?;
        String::from_utf8(bytes).context("a stored mutation log is not UTF-8")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::mutation::MutationLog;

    #[test]
    fn logs_round_trip_small_and_the_dictionary_is_the_empty_log() {
        // The dictionary was written as the JSON of an empty log; while the fields are the
        // same, it still is (a new field makes this fail: then leave DICTIONARY alone).
        assert_eq!(
            serde_json::to_string(&MutationLog::default())
                .unwrap()
                .as_bytes(),
            DICTIONARY
        );
        let mut codec = MutationLogCodec::new().unwrap();
        let log = String::from_utf8(DICTIONARY.to_vec())
            .unwrap()
            .replace("\"weight_perturb\":0", "\"weight_perturb\":83")
            .replace("\"visited\":0", "\"visited\":6");
        let frame = codec.encode(&log).unwrap();
        assert!(frame.len() < 60, "{} bytes", frame.len());
        assert_eq!(codec.decode(&frame).unwrap(), log);
        // A damaged frame is an error, never a different log.
        let mut bad = frame.clone();
        let last = bad.len() - 5;
        bad[last] ^= 0x40;
        assert!(codec.decode(&bad).is_err());
    }
}
