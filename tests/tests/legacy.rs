//! Files written before model versions and schema migrations (by the build of commit 353753c,
//! `tests/golden/v1/`) are schema version 1 and model version 1 to this build: read without
//! being modified, replayed bit for bit, and resumed into the same results as a fresh run.

use modbots_tests::{run, scratch_dir, stderr, stdout, stored_results};
use std::path::Path;

fn user_version(path: &Path) -> i64 {
    rusqlite::Connection::open(path)
        .unwrap()
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap()
}

#[test]
fn a_store_of_the_last_fingerprinted_build_is_read_replayed_and_resumed() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/v1/runs");
    let root = scratch_dir("legacy");
    let dir = root.join("copy-seed2");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(fixture.join("index.sqlite"), root.join("index.sqlite")).unwrap();
    std::fs::copy(
        fixture.join("copy-seed2/run.sqlite"),
        dir.join("run.sqlite"),
    )
    .unwrap();
    let store = dir.join("run.sqlite");
    let d = dir.to_str().unwrap();
    let before = std::fs::read(&store).unwrap();

    // Read: exported and replayed, bit for bit, and the file is not touched.
    let csv = root.join("csv");
    let out = run(
        "modbots",
        &["export", d, "--csv", csv.to_str().unwrap()],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let out = run("modbots", &["replay", d], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("\"identical\":true"),
        "{}",
        stdout(&out)
    );
    assert_eq!(
        std::fs::read(&store).unwrap(),
        before,
        "reading changed the store"
    );

    // Resumed (extended): the same results as a fresh run of the longer configuration, and the
    // files are still version 1 without having been migrated.
    let out = run(
        "modbots",
        &["resume", d, "--generations", "4", "--threads", "1"],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let fresh = root.join("fresh");
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            "copy",
            "--seed",
            "2",
            "--population",
            "4",
            "--generations",
            "4",
            "--threads",
            "1",
            "--out",
            fresh.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(stored_results(&dir), stored_results(&fresh));
    assert_eq!(user_version(&store), 0);
    assert_eq!(user_version(&root.join("index.sqlite")), 0);
    let outcome: String = rusqlite::Connection::open(root.join("index.sqlite"))
        .unwrap()
        .query_row(
            "SELECT outcome FROM runs WHERE dir LIKE '%copy-seed2'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(outcome, "finished");
    std::fs::remove_dir_all(root).unwrap();
}
