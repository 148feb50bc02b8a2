//! Stores written by earlier builds are read without being modified, replayed bit for bit, and
//! migrated and resumed into the same results as a fresh run:
//!
//! * files written before model versions and schema migrations (by the build of commit
//!   353753c, `tests/golden/v1/`): schema version 1 and model version 1 to this build;
//! * a schema version 1 store written by the last build that wrote that version (commit
//!   93de38d, `tests/golden/schema1/`), migrated by `modbots migrate` and by `resume`.

use modbots_tests::{run, scratch_dir, stderr, stdout, stored_results};
use std::path::Path;

fn user_version(path: &Path) -> i64 {
    rusqlite::Connection::open(path)
        .unwrap()
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap()
}

/// A fresh run of the given controller, seed, population and generations on one thread.
fn fresh_run(out: &Path, controller: &str, seed: u64, population: usize, generations: u64) {
    let (seed, population, generations) = (
        seed.to_string(),
        population.to_string(),
        generations.to_string(),
    );
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            controller,
            "--seed",
            &seed,
            "--population",
            &population,
            "--generations",
            &generations,
            "--threads",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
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

    // Resumed (extended): the same results as a fresh run of the longer configuration. The run
    // store was migrated to schema version 2 when the resume opened it; the run index, whose
    // schema has not changed, is still the file it was.
    let out = run(
        "modbots",
        &["resume", d, "--generations", "4", "--threads", "1"],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let fresh = root.join("fresh");
    fresh_run(&fresh, "copy", 2, 4, 4);
    assert_eq!(stored_results(&dir), stored_results(&fresh));
    assert_eq!(user_version(&store), 2);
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

/// The files of `dir`'s CSV export, as bytes.
fn export(dir: &Path, csv: &Path) -> Vec<Vec<u8>> {
    let out = run(
        "modbots",
        &[
            "export",
            dir.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    ["generations.csv", "individuals.csv"]
        .iter()
        .map(|f| std::fs::read(csv.join(f)).unwrap())
        .collect()
}

fn replays_identically(dir: &Path) {
    let out = run("modbots", &["replay", dir.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("\"identical\":true"),
        "{}",
        stdout(&out)
    );
}

#[test]
fn a_schema_version_1_store_reads_the_same_after_migration_and_resumes_like_a_fresh_run() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden/schema1/runs/decentralized-seed3/run.sqlite");
    let root = scratch_dir("schema1");
    let (read, migrated, resumed) = (
        root.join("read"),
        root.join("migrated"),
        root.join("resumed"),
    );
    for dir in [&read, &migrated, &resumed] {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::copy(&fixture, dir.join("run.sqlite")).unwrap();
    }
    let original = std::fs::read(&fixture).unwrap();
    assert_eq!(user_version(&fixture), 1);

    // Read as version 1: exported, replayed, and the file is not touched.
    let v1 = export(&read, &root.join("csv1"));
    replays_identically(&read);
    assert_eq!(std::fs::read(read.join("run.sqlite")).unwrap(), original);

    // A missing directory among the arguments is refused before any store is touched.
    let missing = root.join("missing");
    let out = run(
        "modbots",
        &[
            "migrate",
            migrated.to_str().unwrap(),
            missing.to_str().unwrap(),
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("missing"), "{}", stderr(&out));
    assert_eq!(
        std::fs::read(migrated.join("run.sqlite")).unwrap(),
        original
    );

    // Migrated: smaller, version 2, and every exported byte the same (genome texts included).
    let out = run("modbots", &["migrate", migrated.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("schema version 1 to 2"),
        "{}",
        stderr(&out)
    );
    assert_eq!(user_version(&migrated.join("run.sqlite")), 2);
    let size = |d: &Path| std::fs::metadata(d.join("run.sqlite")).unwrap().len();
    assert!(
        size(&migrated) < size(&read),
        "{} bytes migrated, {} before",
        size(&migrated),
        size(&read)
    );
    assert_eq!(export(&migrated, &root.join("csv2")), v1);
    replays_identically(&migrated);
    assert_eq!(stored_results(&migrated), stored_results(&read));
    // Migrating again leaves the file as it is.
    let once = std::fs::read(migrated.join("run.sqlite")).unwrap();
    let out = run("modbots", &["migrate", migrated.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("already"), "{}", stderr(&out));
    assert_eq!(std::fs::read(migrated.join("run.sqlite")).unwrap(), once);

    // Resumed (extended) from version 1 directly and from the migrated file: both the same as
    // a fresh run of the longer configuration.
    for dir in [&resumed, &migrated] {
        let out = run(
            "modbots",
            &[
                "resume",
                dir.to_str().unwrap(),
                "--generations",
                "5",
                "--threads",
                "1",
            ],
            None,
        );
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(user_version(&dir.join("run.sqlite")), 2);
    }
    let fresh = root.join("fresh");
    fresh_run(&fresh, "decentralized", 3, 6, 5);
    let expected = stored_results(&fresh);
    assert_eq!(stored_results(&resumed), expected);
    assert_eq!(stored_results(&migrated), expected);
    // The exports agree too, and what was exported of the version 1 file begins them.
    let fresh_csv = export(&fresh, &root.join("csv3"));
    assert_eq!(export(&resumed, &root.join("csv4")), fresh_csv);
    for (before, after) in v1.iter().zip(&fresh_csv) {
        assert!(after.starts_with(before));
    }
    std::fs::remove_dir_all(root).unwrap();
}
