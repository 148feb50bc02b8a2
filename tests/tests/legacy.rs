//! Stores written by earlier builds are read without being modified, replayed bit for bit under
//! their own model version, and migrated; a resume is refused, as their model version (1) is
//! not this build's, and leaves them as they were:
//!
//! * files written before model versions and schema migrations (by the build of commit
//!   353753c, `tests/golden/v1/`): schema version 1 and model version 1 to this build;
//! * a schema version 1 store written by the last build that wrote that version (commit
//!   93de38d, `tests/golden/schema1/`), migrated by `modbots migrate`;
//! * a schema version 2 store written by the last build that wrote that version (commit
//!   ff935b8, `tests/golden/schema2/`), migrated and resumed: its model version is this
//!   build's.

use modbots_tests::{run, scratch_dir, stderr, stdout, stored_results};
use std::path::Path;

fn user_version(path: &Path) -> i64 {
    rusqlite::Connection::open(path)
        .unwrap()
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap()
}

/// A resume of `dir` (to `generations`) is refused because the run is of model version 1, and
/// the store is left as it was.
fn resume_is_refused(dir: &Path, generations: u64) {
    let store = dir.join("run.sqlite");
    let before = std::fs::read(&store).unwrap();
    let out = run(
        "modbots",
        &[
            "resume",
            dir.to_str().unwrap(),
            "--generations",
            &generations.to_string(),
            "--threads",
            "1",
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let current = modbots_common::ModelVersion::CURRENT;
    for said in [
        "this run was made with model version 1".to_string(),
        format!("this build is {current}"),
        "this build can still report, export and replay it".to_string(),
    ] {
        assert!(stderr(&out).contains(&said), "{said:?} in {}", stderr(&out));
    }
    assert!(
        std::fs::read(&store).unwrap() == before,
        "a refused resume changed the store"
    );
}

#[test]
fn a_store_of_the_last_fingerprinted_build_is_read_and_replayed_and_not_resumed() {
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
    let index_before = std::fs::read(root.join("index.sqlite")).unwrap();

    // Read: exported and replayed (under model version 1), bit for bit, and the file is not
    // touched.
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

    // Resumed: refused, naming both model versions, and neither the store (still schema
    // version 1) nor the run index is touched.
    resume_is_refused(&dir, 4);
    assert_eq!(user_version(&store), 0);
    assert_eq!(
        std::fs::read(root.join("index.sqlite")).unwrap(),
        index_before
    );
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
fn a_schema_version_1_store_reads_and_replays_the_same_after_migration() {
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

    // Migrated: smaller, version 3, and every exported byte the same (genome texts included).
    let out = run("modbots", &["migrate", migrated.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("schema version 1 to 3"),
        "{}",
        stderr(&out)
    );
    assert_eq!(user_version(&migrated.join("run.sqlite")), 3);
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

    // Resumed, from version 1 directly and from the migrated file: refused (the run is of
    // model version 1), and neither file is touched.
    resume_is_refused(&resumed, 5);
    assert_eq!(std::fs::read(resumed.join("run.sqlite")).unwrap(), original);
    resume_is_refused(&migrated, 5);
    assert_eq!(std::fs::read(migrated.join("run.sqlite")).unwrap(), once);
    std::fs::remove_dir_all(root).unwrap();
}

/// A restarted service does not resume an experiment whose store is of model version 1: the
/// experiment fails with the reason, and its store (schema version 1) is left exactly as it
/// was, not migrated.
#[test]
fn a_service_fails_a_model_1_experiment_and_leaves_its_store_as_it_was() {
    use modbots_tests::ServiceProcess;
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden/schema1/runs/decentralized-seed3/run.sqlite");
    let root = scratch_dir("service-model1");
    let data = root.join("data");
    std::fs::create_dir_all(&root).unwrap();
    let spec = root.join("spec.toml");
    std::fs::write(
        &spec,
        "controller = \"decentralized\"\nseed = 3\npopulation = 8\ngenerations = 40\n",
    )
    .unwrap();
    // Without workers the experiment starts, creates its store and waits; the service's
    // shutdown leaves it running, to be resumed by the next service.
    let service = ServiceProcess::start(&data, &["--local-workers", "0"], None);
    let out = run(
        "modbots",
        &[
            "submit",
            spec.to_str().unwrap(),
            "--server",
            &service.address,
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let id = stdout(&out).trim().to_string();
    let store = data.join("runs").join(&id).join("run.sqlite");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !store.exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "no store at {}",
            store.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert!(service.terminate().success());
    let state = |data: &Path| -> (String, String) {
        rusqlite::Connection::open_with_flags(
            data.join("experiments.sqlite"),
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
        )
        .unwrap()
        .query_row(
            "SELECT state, error FROM experiments WHERE id = ?1",
            [&id],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap()
    };
    assert_eq!(state(&data).0, "running");

    // The experiment's store is now a model version 1 run.
    for leftover in ["run.sqlite-wal", "run.sqlite-shm"] {
        let _ = std::fs::remove_file(store.with_file_name(leftover));
    }
    std::fs::copy(&fixture, &store).unwrap();
    let original = std::fs::read(&fixture).unwrap();
    let service = ServiceProcess::start(&data, &["--local-workers", "0"], None);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let (state, error) = loop {
        let (state, error) = state(&data);
        if state != "running" && state != "queued" {
            break (state, error);
        }
        assert!(std::time::Instant::now() < deadline, "still {state}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(service.terminate().success());
    assert_eq!(state, "failed", "{error}");
    for said in [
        "this run was made with model version 1",
        "this build can still report, export and replay it",
    ] {
        assert!(error.contains(said), "{said:?} in {error}");
    }
    assert!(
        std::fs::read(&store).unwrap() == original,
        "the refused experiment's store changed"
    );
    assert_eq!(user_version(&store), 1);
}

/// What a run stored, with whether each fitness was reused and each generation's counts
/// (`stored_results` and more; wall times left out).
type Results = (
    Vec<(i64, i64, String, Option<u64>)>,
    Vec<bool>,
    Vec<(usize, usize, usize)>,
);

fn results(dir: &Path) -> Results {
    let store = modbots_master::RunStore::open_read_only(&dir.join("run.sqlite")).unwrap();
    let cached = store
        .all_individuals()
        .unwrap()
        .iter()
        .map(|r| r.cached)
        .collect();
    let counts = store
        .generations()
        .unwrap()
        .iter()
        .map(|g| (g.evaluations, g.cache_hits, g.failures))
        .collect();
    store.close().unwrap();
    (stored_results(dir), cached, counts)
}

/// How many of a store's genomes are JSON texts (encoding 0) and wire bytes (encoding 1).
fn encodings(dir: &Path) -> (i64, i64) {
    rusqlite::Connection::open_with_flags(
        dir.join("run.sqlite"),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    )
    .unwrap()
    .query_row(
        "SELECT COALESCE(SUM(encoding = 0), 0), COALESCE(SUM(encoding = 1), 0) FROM genomes",
        [],
        |r| Ok((r.get(0)?, r.get(1)?)),
    )
    .unwrap()
}

/// A schema version 2 store (genome texts) is read as it is, migrated to version 3 with
/// every exported byte the same, and resumed, after `modbots migrate` or directly, into
/// exactly the run that this build makes from scratch: the same genomes, fitnesses, reused
/// fitnesses and counts, with the stored texts kept and the new genomes in wire bytes.
#[test]
fn a_schema_version_2_store_is_migrated_and_resumed_into_the_same_run() {
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/schema2/runs/copy-seed3/run.sqlite");
    let root = scratch_dir("schema2");
    let (read, migrated, resumed, fresh) = (
        root.join("read"),
        root.join("migrated"),
        root.join("resumed"),
        root.join("fresh"),
    );
    for dir in [&read, &migrated, &resumed] {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::copy(&fixture, dir.join("run.sqlite")).unwrap();
    }
    let original = std::fs::read(&fixture).unwrap();
    assert_eq!(user_version(&fixture), 2);
    let v2 = export(&read, &root.join("csv-read"));
    assert_eq!(std::fs::read(read.join("run.sqlite")).unwrap(), original);

    let out = run("modbots", &["migrate", migrated.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("schema version 2 to 3"),
        "{}",
        stderr(&out)
    );
    assert_eq!(user_version(&migrated.join("run.sqlite")), 3);
    assert_eq!(export(&migrated, &root.join("csv-migrated")), v2);
    let stored = encodings(&migrated);
    assert!(stored.0 > 0 && stored.1 == 0, "{stored:?}");

    for dir in [&migrated, &resumed] {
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
        assert_eq!(user_version(&dir.join("run.sqlite")), 3);
    }
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            "copy",
            "--seed",
            "3",
            "--population",
            "6",
            "--generations",
            "5",
            "--threads",
            "1",
            "--out",
            fresh.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let expected = results(&fresh);
    assert!(
        expected.1[24..].contains(&true),
        "the resumed generations reuse a fitness"
    );
    assert_eq!(
        expected.0[..24],
        stored_results(&read)[..],
        "the fixture is this build's run"
    );
    for dir in [&migrated, &resumed] {
        assert_eq!(results(dir), expected, "{}", dir.display());
        let (json, wire) = encodings(dir);
        assert_eq!(json, stored.0, "the stored texts stay");
        assert!(wire > 0, "new genomes are stored as wire bytes");
    }
    assert_eq!(encodings(&fresh).0, 0);
    std::fs::remove_dir_all(root).unwrap();
}
