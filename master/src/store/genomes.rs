//! The genome table of run-store schema version 2: every distinct genome text once, compressed
//! against its parent's text.
//!
//! A version 1 store kept each individual's genome as JSON text in its row: 57 KB for a
//! centralized genome, about 1.4 GB for a 500-generation run. Version 2 keeps the same text
//! (byte for byte: what readers get back is exactly what was stored) in the `genomes` table:
//!
//! * **Deduplicated.** A genome is looked up by a hash of its text. A child identical to its
//!   parent, or to any earlier genome of the run, points at the existing row and stores nothing
//!   (texts are compared before a row is shared, so a hash collision costs a copy, not a
//!   wrong genome).
//! * **Compressed against the parent.** A child's text is a zstd frame whose dictionary is its
//!   parent's text. A mutation changes a few numbers of a network of hundreds, so the frame
//!   holds little more than the changed numbers. A genome without a parent (generation 0), or
//!   one whose parent's chain is already [`MAX_DEPTH`] links long, is compressed alone, so that
//!   reading any genome decompresses at most `MAX_DEPTH + 1` frames.
//! * **Checked.** Every frame carries zstd's content checksum and the text's length; a damaged
//!   frame is an error naming the genome, never a different text.
//!
//! Reading decompresses along the chain and keeps recent texts in a bounded cache, so reading
//! generation after generation (export, resume) decompresses each genome once.

use anyhow::{Context, bail};
use rusqlite::{Connection, OptionalExtension, params};
use sha2::{Digest, Sha256};
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use zstd::zstd_safe::{CCtx, CParameter};

/// The table's definition (part of the migration to version 2).
pub(crate) const CREATE_TABLE: &str = "CREATE TABLE genomes (
        id INTEGER PRIMARY KEY,
        key INTEGER NOT NULL,
        base INTEGER REFERENCES genomes(id),
        depth INTEGER NOT NULL CHECK ((base IS NULL) = (depth = 0)),
        length INTEGER NOT NULL,
        frame BLOB NOT NULL);
    CREATE INDEX genomes_by_key ON genomes (key);";

/// The longest chain of frames compressed against a parent before a genome is compressed alone.
/// A whole frame costs about six deltas; at 127 their share of a run's bytes is a few per cent,
/// and a random read (`replay`, the best of a generation) decompresses at most 128 frames, a
/// few milliseconds.
pub(crate) const MAX_DEPTH: u32 = 127;

/// zstd level of a frame compressed against its parent's text. Level 1 is the smallest of the
/// fast levels for these texts; levels that beat it (12 and up) spend over 30 times as long
/// compressing against the parent (`docs/store.md`, "Compression levels").
pub(crate) const DELTA_LEVEL: i32 = 1;
/// zstd level of a frame compressed alone. Level 1 is also the smaller of levels 1 and 9 for a
/// generation of random centralized genomes, the largest whole frames, and ten times as fast as
/// level 9 (`docs/store.md`, "Compression levels").
const WHOLE_LEVEL: i32 = 1;

/// Decompressed texts kept for reading, in bytes: a few generations of the largest genomes,
/// enough for reading generation after generation to find every parent.
const CACHE_BYTES: usize = 16 << 20;

/// The SHA-256 of a genome's JSON text. The store looks genomes up by its first 8 bytes, and the
/// run's fitness cache keys on it too, so that a new genome's text is hashed once: hashing the
/// texts twice was a tenth of the master's CPU in `modbots bench-cluster` (docs/campaign.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct GenomeDigest(pub [u8; 32]);

impl GenomeDigest {
    /// The digest of `text`.
    pub fn of(text: &str) -> GenomeDigest {
        GenomeDigest(Sha256::digest(text.as_bytes()).into())
    }

    /// The lookup key of the text (the `key` column): the first 8 bytes, little-endian. Keys may
    /// collide; a match is only taken after comparing the texts.
    fn key(&self) -> i64 {
        i64::from_le_bytes(self.0[..8].try_into().expect("8 bytes"))
    }
}

/// A stored genome and its text: what a child is compressed against.
#[derive(Debug, Clone)]
pub(crate) struct StoredGenome {
    /// Its row in `genomes`.
    pub(crate) id: i64,
    /// Frames between it and a whole frame (0: compressed alone).
    pub(crate) depth: u32,
    /// The genome's JSON text.
    pub(crate) text: Arc<String>,
}

/// Compresses genomes into the table and reads them back.
pub(crate) struct GenomeCodec {
    /// For frames compressed alone.
    compressor: zstd::bulk::Compressor<'static>,
    decompressor: zstd::bulk::Decompressor<'static>,
    cache: TextCache,
}

impl GenomeCodec {
    pub(crate) fn new() -> anyhow::Result<GenomeCodec> {
        let mut compressor =
            zstd::bulk::Compressor::new(WHOLE_LEVEL).context("cannot set up zstd compression")?;
        compressor
            .include_checksum(true)
            .context("cannot set zstd's checksum flag")?;
        Ok(GenomeCodec {
            compressor,
            decompressor: zstd::bulk::Decompressor::new()
                .context("cannot set up zstd decompression")?,
            cache: TextCache::default(),
        })
    }

    /// Stores `text`, whose digest is `digest` (unless an identical genome is stored already),
    /// compressed against `parent` when there is one and its chain is short enough, and returns
    /// it as stored. Call it inside the transaction that stores the individuals pointing at it.
    pub(crate) fn put(
        &mut self,
        conn: &Connection,
        text: &str,
        digest: &GenomeDigest,
        parent: Option<&StoredGenome>,
    ) -> anyhow::Result<StoredGenome> {
        debug_assert_eq!(*digest, GenomeDigest::of(text), "a digest of another text");
        let key = digest.key();
        // Sorted here, not by `ORDER BY id`: with that clause SQLite (built with STAT4)
        // prepares the statement again on every new key, which was 7 % of the master's CPU in
        // `modbots bench-cluster`.
        let mut candidates: Vec<i64> = conn
            .prepare_cached("SELECT id FROM genomes WHERE key = ?1")?
            .query_map([key], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        candidates.sort_unstable();
        for id in candidates {
            let candidate = match parent {
                Some(p) if p.id == id => p.clone(),
                _ => self.get(conn, id)?,
            };
            if candidate.text.as_str() == text {
                return Ok(candidate);
            }
        }
        let base = parent.filter(|p| p.depth < MAX_DEPTH);
        let frame = match base {
            Some(p) => delta_frame(text, &p.text),
            None => self
                .compressor
                .compress(text.as_bytes())
                .context("cannot compress a genome"),
        }?;
        let depth = base.map_or(0, |p| p.depth + 1);
        conn.prepare_cached(
            "INSERT INTO genomes (key, base, depth, length, frame) VALUES (?1, ?2, ?3, ?4, ?5)",
        )?
        .execute(params![
            key,
            base.map(|p| p.id),
            depth,
            text.len() as i64,
            frame
        ])?;
        Ok(StoredGenome {
            id: conn.last_insert_rowid(),
            depth,
            text: Arc::new(text.to_owned()),
        })
    }

    /// Forgets every cached text. Called when a transaction that stored genomes fails: their
    /// ids are given out again.
    pub(crate) fn forget(&mut self) {
        self.cache = TextCache::default();
    }

    /// Genome `id` with its text and depth, decompressed along its chain (texts met on the way
    /// are cached).
    pub(crate) fn get(&mut self, conn: &Connection, id: i64) -> anyhow::Result<StoredGenome> {
        // Walk down to a cached text or a whole frame, then decompress back up.
        let mut chain: Vec<(i64, Frame)> = Vec::new();
        let mut at = id;
        let mut below = loop {
            if let Some(known) = self.cache.get(at) {
                break Some(known);
            }
            let frame = Frame::read(conn, at)?;
            let base = frame.base;
            chain.push((at, frame));
            match base {
                Some(b) => at = b,
                None => break None,
            }
        };
        while let Some((at, frame)) = chain.pop() {
            let dictionary = below.as_ref().map_or(&[][..], |b| b.text.as_bytes());
            let text = frame
                .decompress(&mut self.decompressor, dictionary)
                .with_context(|| format!("the stored genome {at} cannot be read"))?;
            let genome = StoredGenome {
                id: at,
                depth: frame.depth,
                text: Arc::new(text),
            };
            self.cache.put(genome.clone());
            below = Some(genome);
        }
        Ok(below.expect("the walk ends at a text"))
    }
}

/// `text` as a zstd frame against `parent`'s text, which the compressor references as a prefix
/// (raw content that the frame's matches may point into), as a reader then loads it as the
/// frame's dictionary. Referencing the prefix indexes the parent's text quickly for this one
/// frame; preparing it as a dictionary indexed it fully, once per parent and generation, which
/// cost more than compressing its two or three children (`docs/store.md`, "Compression
/// against the parent"). The frame depends only on the two texts.
pub(crate) fn delta_frame(text: &str, parent: &str) -> anyhow::Result<Vec<u8>> {
    let fault = |what: &str, code: usize| {
        anyhow::anyhow!("cannot {what}: {}", zstd::zstd_safe::get_error_name(code))
    };
    let mut cctx = CCtx::try_create().context("cannot set up zstd compression")?;
    cctx.set_parameter(CParameter::CompressionLevel(DELTA_LEVEL))
        .map_err(|c| fault("set zstd's level", c))?;
    cctx.set_parameter(CParameter::ChecksumFlag(true))
        .map_err(|c| fault("set zstd's checksum flag", c))?;
    cctx.ref_prefix(parent.as_bytes())
        .map_err(|c| fault("reference a parent's text", c))?;
    let mut frame = Vec::with_capacity(zstd::zstd_safe::compress_bound(text.len()));
    cctx.compress2(&mut frame, text.as_bytes())
        .map_err(|c| fault("compress a genome", c))?;
    Ok(frame)
}

/// One row of `genomes`, as read.
struct Frame {
    base: Option<i64>,
    depth: u32,
    length: usize,
    bytes: Vec<u8>,
}

impl Frame {
    fn read(conn: &Connection, id: i64) -> anyhow::Result<Frame> {
        conn.prepare_cached("SELECT base, depth, length, frame FROM genomes WHERE id = ?1")?
            .query_row([id], |r| {
                Ok(Frame {
                    base: r.get(0)?,
                    depth: r.get::<_, i64>(1)? as u32,
                    length: r.get::<_, i64>(2)? as usize,
                    bytes: r.get(3)?,
                })
            })
            .optional()?
            .with_context(|| format!("the store has no genome {id} (it is damaged)"))
    }

    fn decompress(
        &self,
        decompressor: &mut zstd::bulk::Decompressor<'static>,
        dictionary: &[u8],
    ) -> anyhow::Result<String> {
        decompressor.set_dictionary(dictionary)?;
        let bytes = decompressor.decompress(&self.bytes, self.length)?;
        if bytes.len() != self.length {
            bail!(
                "it decompresses to {} bytes, not the {} recorded",
                bytes.len(),
                self.length
            );
        }
        String::from_utf8(bytes).context("its text is not UTF-8")
    }
}

/// Recently read texts, the oldest dropped first once they exceed [`CACHE_BYTES`].
#[derive(Default)]
struct TextCache {
    texts: HashMap<i64, StoredGenome>,
    order: VecDeque<i64>,
    bytes: usize,
}

impl TextCache {
    fn get(&self, id: i64) -> Option<StoredGenome> {
        self.texts.get(&id).cloned()
    }

    fn put(&mut self, genome: StoredGenome) {
        self.bytes += genome.text.len();
        self.order.push_back(genome.id);
        if let Some(old) = self.texts.insert(genome.id, genome) {
            self.bytes -= old.text.len();
        }
        while self.bytes > CACHE_BYTES {
            let Some(oldest) = self.order.pop_front() else {
                break;
            };
            if let Some(old) = self.texts.remove(&oldest) {
                self.bytes -= old.text.len();
            }
        }
    }
}
