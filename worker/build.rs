//! Hashes the sources an evaluation depends on (this crate's and `modbots-common`'s) into
//! `MODBOTS_MODEL_HASH`, part of the engine fingerprint: a changed model is never mistaken for
//! the one that produced stored results, even without a version bump.
//!
//! The worker files that cannot change a result (the command line, the gRPC service, joining a
//! master, the benchmark, the trace writer) are left out, so editing them does not stop stored runs from
//! being resumed or replayed. Everything else is in, new files included: when in doubt, a
//! file counts as model.

use std::path::{Path, PathBuf};

/// Worker sources outside the model (relative to `src/`).
const NOT_MODEL: [&str; 7] = [
    "bench.rs",
    "cli.rs",
    "join.rs",
    "lib.rs",
    "main.rs",
    "service.rs",
    "trace.rs",
];

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("manifest dir"));
    let roots = [manifest.join("src"), manifest.join("../common/src")];
    let mut all = Vec::new();
    for r in &roots {
        println!("cargo:rerun-if-changed={}", r.display());
        files(r, &mut all);
    }
    let worker_src = manifest.join("src");
    all.retain(|f| {
        f.strip_prefix(&worker_src)
            .map_or(true, |rel| !NOT_MODEL.iter().any(|n| rel == Path::new(n)))
    });
    all.sort();
    // FNV-1a, 64 bit, over each file's path (relative) and contents.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for f in &all {
        let rel = f.strip_prefix(&manifest).unwrap_or(f);
        eat(rel.to_string_lossy().as_bytes());
        eat(&std::fs::read(f).expect("read source"));
    }
    println!("cargo:rustc-env=MODBOTS_MODEL_HASH={h:016x}");
}
