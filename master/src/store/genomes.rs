//! The genome table of run-store schema versions 2 and 3: every distinct genome once,
//! compressed against its parent.
//!
//! A version 1 store kept each individual's genome as JSON text in its row: 57 KB for a
//! centralized genome, about 1.4 GB for a 500-generation run. Version 2 keeps the same text
//! (byte for byte: what readers get back is exactly what was stored) in the `genomes` table.
//! Version 3 adds the column `encoding`: a genome the master writes is kept as the bytes of its
//! wire message ([`Encoding::Wire`], a sixth of a centralized genome's text), which need no
//! printing and are hashed and compressed in a fraction of the time; the texts of a migrated
//! store stay as they were ([`Encoding::Json`]). Readers get JSON either way. Each genome is:
//!
//! * **Deduplicated.** A genome is looked up by a hash of its content (the writer keeps every
//!   stored key in memory; the table's `key` column is not indexed). A child identical to its
//!   parent, or to any earlier genome of the run, points at the existing row and stores nothing
//!   (contents are compared before a row is shared, so a hash collision costs a copy, not a
//!   wrong genome).
//! * **Compressed against the parent.** A child's content is a zstd frame whose dictionary is
//!   its parent's content. A mutation changes a few numbers of a network of hundreds, so the
//!   frame holds little more than the changed numbers. A genome without a parent (generation 0),
//!   one whose parent is encoded otherwise, or one whose parent's chain is already
//!   [`MAX_DEPTH`] links long, is compressed alone, so that reading any genome decompresses at
//!   most `MAX_DEPTH + 1` frames.
//! * **Checked.** Every frame carries zstd's content checksum and the content's length; a
//!   damaged frame is an error naming the genome, never a different genome.
//!
//! Reading decompresses along the chain and keeps recent contents in a bounded cache, so
//! reading generation after generation (export, resume) decompresses each genome once.

use anyhow::{Context, bail};
use bytes::Bytes;
use modbots_common::Genome;
use modbots_proto::WireGenome;
use rusqlite::{Connection, OptionalExtension, params};
use sha2::{Digest, Sha256};
use std::collections::{HashMap, VecDeque};
use zstd::zstd_safe::{CCtx, CParameter, ParamSwitch};

/// The table's definition (part of the migration to version 2). Its `key` column has no
/// index: the writer keeps the keys in memory ([`GenomeCodec::put`]), and nothing reads by key.
pub(crate) const CREATE_TABLE: &str = "CREATE TABLE genomes (
        id INTEGER PRIMARY KEY,
        key INTEGER NOT NULL,
        base INTEGER REFERENCES genomes(id),
        depth INTEGER NOT NULL CHECK ((base IS NULL) = (depth = 0)),
        length INTEGER NOT NULL,
        frame BLOB NOT NULL);";

/// Stores written before 2026-12-25 index `key`. The index costs every commit a write of the
/// index pages its random keys land on (most of a long run's write-ahead log, `docs/store.md`,
/// "The key index"), and the writer does not use it: a store opened for writing drops it.
pub(crate) const DROP_KEY_INDEX: &str = "DROP INDEX IF EXISTS genomes_by_key;";

/// Version 2 to 3: each genome's encoding. The genomes stored so far are JSON texts; nothing
/// is rewritten.
pub(crate) const ADD_ENCODING: &str = "ALTER TABLE genomes ADD COLUMN encoding INTEGER NOT NULL DEFAULT 0 CHECK (encoding IN (0, 1));";

/// What a stored genome's bytes are (the `encoding` column of version 3; every genome of a
/// version 2 store is JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Encoding {
    /// The genome's JSON text (`docs/genome.md`), as version 1 and 2 stores hold it and as a
    /// migrated store keeps it.
    Json,
    /// The bytes of its wire message (`modbots.v1.Genome`, `docs/proto.md`), as the master
    /// writes genomes since version 3.
    Wire,
}

impl Encoding {
    fn column(self) -> i64 {
        match self {
            Encoding::Json => 0,
            Encoding::Wire => 1,
        }
    }

    fn from_column(value: i64) -> anyhow::Result<Encoding> {
        match value {
            0 => Ok(Encoding::Json),
            1 => Ok(Encoding::Wire),
            _ => bail!("it names an unknown encoding {value}"),
        }
    }
}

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

/// Decompressed genomes kept for reading, in bytes: a few generations of the largest genomes,
/// enough for reading generation after generation to find every parent.
const CACHE_BYTES: usize = 16 << 20;

/// The SHA-256 of a stored genome's bytes. The store looks genomes up by its first 8 bytes, and
/// the run's fitness cache keys on the digest of a genome's wire bytes too, so that a new
/// genome is hashed once: hashing genomes twice was a tenth of the master's CPU in `modbots
/// bench-cluster` (docs/campaign.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct GenomeDigest(pub [u8; 32]);

impl GenomeDigest {
    /// The digest of `bytes`.
    pub fn of(bytes: &[u8]) -> GenomeDigest {
        GenomeDigest(Sha256::digest(bytes).into())
    }

    /// The lookup key of the bytes (the `key` column): the first 8 bytes of the digest,
    /// little-endian. Keys may collide; a match is only taken after comparing the bytes.
    fn key(&self) -> i64 {
        i64::from_le_bytes(self.0[..8].try_into().expect("8 bytes"))
    }
}

/// A genome ready to be stored: encoded once and hashed once, by the run loop, which keys its
/// fitness cache on the same digest.
#[derive(Debug, Clone)]
pub struct EncodedGenome {
    encoding: Encoding,
    bytes: Bytes,
    digest: GenomeDigest,
}

impl EncodedGenome {
    /// `genome` as the master stores it: the bytes of its wire message.
    pub fn of(genome: &Genome) -> EncodedGenome {
        EncodedGenome::wire(&WireGenome::of(genome))
    }

    /// A genome already encoded, its bytes shared with `wire` (those the scheduler sends).
    pub fn wire(wire: &WireGenome) -> EncodedGenome {
        EncodedGenome::new(Encoding::Wire, wire.bytes())
    }

    /// A genome's JSON text, stored as it is: a version 1 store's genomes when it is migrated,
    /// so that readers get back exactly the text it held.
    pub(crate) fn json(text: String) -> EncodedGenome {
        EncodedGenome::new(Encoding::Json, Bytes::from(text.into_bytes()))
    }

    fn new(encoding: Encoding, bytes: Bytes) -> EncodedGenome {
        EncodedGenome {
            encoding,
            digest: GenomeDigest::of(&bytes),
            bytes,
        }
    }

    /// The digest of its bytes.
    pub fn digest(&self) -> GenomeDigest {
        self.digest
    }
}

/// A stored genome and its bytes: what a child is compressed against.
#[derive(Debug, Clone)]
pub(crate) struct StoredGenome {
    /// Its row in `genomes`.
    pub(crate) id: i64,
    /// Frames between it and a whole frame (0: compressed alone).
    pub(crate) depth: u32,
    /// What its bytes are.
    pub(crate) encoding: Encoding,
    /// The genome's JSON text or wire bytes (shared, by its clones and by the
    /// [`EncodedGenome`] it was stored from).
    pub(crate) content: Bytes,
}

impl StoredGenome {
    /// The genome's JSON text, as readers get it: the stored text, or the wire bytes decoded
    /// and printed (the same text the genome's JSON would have been).
    pub(crate) fn text(&self) -> anyhow::Result<String> {
        match self.encoding {
            Encoding::Json => Ok(self.json()?.to_owned()),
            Encoding::Wire => Ok(self.genome()?.to_json()),
        }
    }

    /// The genome.
    pub(crate) fn genome(&self) -> anyhow::Result<Genome> {
        match self.encoding {
            Encoding::Json => Genome::from_json(self.json()?).map_err(anyhow::Error::msg),
            Encoding::Wire => {
                modbots_proto::genome_from_bytes(&self.content).map_err(anyhow::Error::msg)
            }
        }
    }

    /// The digest of the genome's wire bytes, whatever its encoding: the fitness cache's key.
    pub(crate) fn wire_digest(&self) -> anyhow::Result<GenomeDigest> {
        match self.encoding {
            Encoding::Wire => Ok(GenomeDigest::of(&self.content)),
            Encoding::Json => wire_digest_of_json(self.json()?),
        }
    }

    /// A JSON genome's text, borrowed.
    fn json(&self) -> anyhow::Result<&str> {
        std::str::from_utf8(&self.content).context("its text is not UTF-8")
    }
}

/// The digest of the wire bytes of the genome whose JSON is `text`: a stored text's key in the
/// fitness cache, as a genome of the run loop's would have.
pub(crate) fn wire_digest_of_json(text: &str) -> anyhow::Result<GenomeDigest> {
    let genome = Genome::from_json(text).map_err(anyhow::Error::msg)?;
    Ok(EncodedGenome::of(&genome).digest)
}

/// Compresses genomes into the table and reads them back.
pub(crate) struct GenomeCodec {
    /// For frames compressed alone.
    compressor: zstd::bulk::Compressor<'static>,
    decompressor: zstd::bulk::Decompressor<'static>,
    cache: ContentCache,
    /// Whether the table has the `encoding` column (version 3 and later).
    encodings: bool,
    /// Every stored genome's key with the first genome stored under it, read from the table
    /// at the first [`GenomeCodec::put`] (None until then, and after [`GenomeCodec::forget`]).
    keys: Option<HashMap<i64, i64>>,
}

impl GenomeCodec {
    /// A codec for a `genomes` table of schema version `version` (2 or later).
    pub(crate) fn new(version: u32) -> anyhow::Result<GenomeCodec> {
        let mut compressor =
            zstd::bulk::Compressor::new(WHOLE_LEVEL).context("cannot set up zstd compression")?;
        compressor
            .include_checksum(true)
            .context("cannot set zstd's checksum flag")?;
        Ok(GenomeCodec {
            compressor,
            decompressor: zstd::bulk::Decompressor::new()
                .context("cannot set up zstd decompression")?,
            cache: ContentCache::default(),
            encodings: version >= 3,
            keys: None,
        })
    }

    /// Stores `genome` (unless an identical one is stored already), compressed against
    /// `parent` when there is one encoded alike and its chain is short enough, and returns it
    /// as stored. Call it inside the transaction that stores the individuals pointing at it.
    pub(crate) fn put<'p>(
        &mut self,
        conn: &Connection,
        genome: &EncodedGenome,
        parent: Option<&'p StoredGenome>,
        deltas: &mut DeltaCompressor<'p>,
    ) -> anyhow::Result<StoredGenome> {
        let EncodedGenome {
            encoding,
            bytes,
            digest,
        } = genome;
        if *encoding == Encoding::Wire && !self.encodings {
            bail!("a version 2 genome table holds JSON texts only");
        }
        let key = digest.key();
        let keys = match &mut self.keys {
            Some(keys) => keys,
            unloaded => unloaded.insert(stored_keys(conn)?),
        };
        let first = keys.get(&key).copied();
        if let Some(id) = first {
            let candidate = match parent {
                Some(p) if p.id == id => p.clone(),
                _ => self.get(conn, id)?,
            };
            if candidate.encoding == *encoding && candidate.content == bytes {
                return Ok(candidate);
            }
        }
        let base = parent.filter(|p| p.depth < MAX_DEPTH && p.encoding == *encoding);
        let frame = match base {
            Some(p) => deltas.frame(bytes, &p.content),
            None => self
                .compressor
                .compress(bytes)
                .context("cannot compress a genome"),
        }?;
        let depth = base.map_or(0, |p| p.depth + 1);
        let (base_id, length) = (base.map(|p| p.id), bytes.len() as i64);
        // A JSON text takes the column's default, so that the same statement serves the
        // migration to version 2, whose table has no `encoding` yet.
        match encoding {
            Encoding::Json => conn
                .prepare_cached(
                    "INSERT INTO genomes (key, base, depth, length, frame) \
                     VALUES (?1, ?2, ?3, ?4, ?5)",
                )?
                .execute(params![key, base_id, depth, length, frame])?,
            Encoding::Wire => conn
                .prepare_cached(
                    "INSERT INTO genomes (key, base, depth, length, frame, encoding) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                )?
                .execute(params![
                    key,
                    base_id,
                    depth,
                    length,
                    frame,
                    encoding.column()
                ])?,
        };
        let id = conn.last_insert_rowid();
        if first.is_none()
            && let Some(keys) = &mut self.keys
        {
            keys.insert(key, id);
        }
        Ok(StoredGenome {
            id,
            depth,
            encoding: *encoding,
            content: bytes.clone(),
        })
    }

    /// Forgets every cached genome. Called when a transaction that stored genomes fails: their
    /// ids are given out again.
    pub(crate) fn forget(&mut self) {
        self.cache = ContentCache::default();
        self.keys = None;
    }

    /// Genome `id` with its bytes and depth, decompressed along its chain (genomes met on the
    /// way are cached).
    pub(crate) fn get(&mut self, conn: &Connection, id: i64) -> anyhow::Result<StoredGenome> {
        // Walk down to a cached genome or a whole frame, then decompress back up.
        let mut chain: Vec<(i64, Frame)> = Vec::new();
        let mut at = id;
        let mut below = loop {
            if let Some(known) = self.cache.get(at) {
                break Some(known);
            }
            let frame = Frame::read(conn, at, self.encodings)?;
            let base = frame.base;
            chain.push((at, frame));
            match base {
                Some(b) => at = b,
                None => break None,
            }
        };
        while let Some((at, frame)) = chain.pop() {
            let dictionary = below.as_ref().map_or(&[][..], |b| &b.content[..]);
            let content = frame
                .decompress(&mut self.decompressor, dictionary)
                .with_context(|| format!("the stored genome {at} cannot be read"))?;
            let genome = StoredGenome {
                id: at,
                depth: frame.depth,
                encoding: frame.encoding,
                content: Bytes::from(content),
            };
            self.cache.put(genome.clone());
            below = Some(genome);
        }
        Ok(below.expect("the walk ends at a genome"))
    }
}

/// Every key of the table with the first genome stored under it. A genome whose key is taken by
/// a different content (two contents whose digests begin alike, about one chance in 10^10 for
/// a whole paper run) is stored as a row of its own, and a later genome identical to it is
/// compared with the first one only and stored again: a collision costs copies, never a wrong
/// genome.
fn stored_keys(conn: &Connection) -> anyhow::Result<HashMap<i64, i64>> {
    let mut keys = HashMap::new();
    let mut q = conn.prepare("SELECT key, id FROM genomes ORDER BY id")?;
    let mut rows = q.query([])?;
    while let Some(r) = rows.next()? {
        keys.entry(r.get(0)?).or_insert(r.get(1)?);
    }
    Ok(keys)
}

/// Compresses children against their parents' contents, which it references as prefixes (raw
/// content that a frame's matches may point into), as a reader then loads a parent as the
/// frame's dictionary. Referencing the prefix indexes the parent quickly for that one frame;
/// preparing it as a dictionary indexed it fully, once per parent and generation, which cost
/// more than compressing its two or three children (`docs/store.md`, "Compression against the
/// parent"). One context serves a commit's frames (making one per frame was 2 % of the
/// master's CPU in `modbots bench-cluster`); a frame depends only on its two contents.
pub(crate) struct DeltaCompressor<'p> {
    cctx: CCtx<'p>,
}

impl<'p> DeltaCompressor<'p> {
    pub(crate) fn new() -> anyhow::Result<DeltaCompressor<'p>> {
        let mut cctx = CCtx::try_create().context("cannot set up zstd compression")?;
        cctx.set_parameter(CParameter::CompressionLevel(DELTA_LEVEL))
            .map_err(|c| zstd_fault("set zstd's level", c))?;
        cctx.set_parameter(CParameter::ChecksumFlag(true))
            .map_err(|c| zstd_fault("set zstd's checksum flag", c))?;
        // A delta's literals are the bytes of the changed numbers, which Huffman coding does
        // not shrink: zstd tried and dropped it for nearly every frame, which was about a
        // seventh of the deltas' compression time (`docs/store.md`, "Compression levels").
        cctx.set_parameter(CParameter::LiteralCompressionMode(ParamSwitch::Disable))
            .map_err(|c| zstd_fault("turn off zstd's literal compression", c))?;
        Ok(DeltaCompressor { cctx })
    }

    /// `content` as a zstd frame against `parent`.
    pub(crate) fn frame(&mut self, content: &[u8], parent: &'p [u8]) -> anyhow::Result<Vec<u8>> {
        // The prefix is used by the next frame only.
        self.cctx
            .ref_prefix(parent)
            .map_err(|c| zstd_fault("reference a parent genome", c))?;
        let mut frame = Vec::with_capacity(zstd::zstd_safe::compress_bound(content.len()));
        self.cctx
            .compress2(&mut frame, content)
            .map_err(|c| zstd_fault("compress a genome", c))?;
        Ok(frame)
    }
}

/// A zstd error code as an error saying what could not be done.
fn zstd_fault(what: &str, code: usize) -> anyhow::Error {
    anyhow::anyhow!("cannot {what}: {}", zstd::zstd_safe::get_error_name(code))
}

/// One row of `genomes`, as read.
struct Frame {
    base: Option<i64>,
    depth: u32,
    length: usize,
    encoding: Encoding,
    bytes: Vec<u8>,
}

impl Frame {
    /// Row `id`, of a table with the `encoding` column or (`encodings` false) without.
    fn read(conn: &Connection, id: i64, encodings: bool) -> anyhow::Result<Frame> {
        let sql = if encodings {
            "SELECT base, depth, length, frame, encoding FROM genomes WHERE id = ?1"
        } else {
            "SELECT base, depth, length, frame, 0 FROM genomes WHERE id = ?1"
        };
        let (base, depth, length, bytes, encoding): (Option<i64>, i64, i64, Vec<u8>, i64) = conn
            .prepare_cached(sql)?
            .query_row([id], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
            })
            .optional()?
            .with_context(|| format!("the store has no genome {id} (it is damaged)"))?;
        Ok(Frame {
            base,
            depth: depth as u32,
            length: length as usize,
            encoding: Encoding::from_column(encoding)
                .with_context(|| format!("the stored genome {id} cannot be read"))?,
            bytes,
        })
    }

    fn decompress(
        &self,
        decompressor: &mut zstd::bulk::Decompressor<'static>,
        dictionary: &[u8],
    ) -> anyhow::Result<Vec<u8>> {
        decompressor.set_dictionary(dictionary)?;
        let bytes = decompressor.decompress(&self.bytes, self.length)?;
        if bytes.len() != self.length {
            bail!(
                "it decompresses to {} bytes, not the {} recorded",
                bytes.len(),
                self.length
            );
        }
        if self.encoding == Encoding::Json {
            std::str::from_utf8(&bytes).context("its text is not UTF-8")?;
        }
        Ok(bytes)
    }
}

/// Recently read genomes, the oldest dropped first once they exceed [`CACHE_BYTES`].
#[derive(Default)]
struct ContentCache {
    texts: HashMap<i64, StoredGenome>,
    order: VecDeque<i64>,
    bytes: usize,
}

impl ContentCache {
    fn get(&self, id: i64) -> Option<StoredGenome> {
        self.texts.get(&id).cloned()
    }

    fn put(&mut self, genome: StoredGenome) {
        self.bytes += genome.content.len();
        self.order.push_back(genome.id);
        if let Some(old) = self.texts.insert(genome.id, genome) {
            self.bytes -= old.content.len();
        }
        while self.bytes > CACHE_BYTES {
            let Some(oldest) = self.order.pop_front() else {
                break;
            };
            if let Some(old) = self.texts.remove(&oldest) {
                self.bytes -= old.content.len();
            }
        }
    }
}
