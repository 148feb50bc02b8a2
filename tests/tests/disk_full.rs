//! A full disk: the data directory on a small tmpfs, filled to ENOSPC while a run is going.
//! The master (`modbots run`, and `modbots serve`) stops with an error that names the file
//! system, exits non-zero, and loses nothing it had committed (the store passes
//! `PRAGMA integrity_check`, and its generations are the undisturbed run's); once space is freed
//! the run resumes to the undisturbed run's results, bit for bit.
//!
//! Mounting needs root, so the tests are ignored by default; CI runs them as root.

use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use modbots_tests::{
    ServiceProcess, Tmpfs, binary, run, run_alone, scratch_dir, stderr, stored_results,
};
use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const SPEC: &str = "controller = \"sine\"\nseed = 3\npopulation = 10\ngenerations = 30\n";

/// The undisturbed run of `SPEC`.
fn baseline(dir: &Path) -> Vec<(i64, i64, String, Option<u64>)> {
    run_alone(SPEC, dir);
    stored_results(dir)
}

/// The store passes SQLite's integrity check (opened read-only, so that checking writes
/// nothing).
fn intact(store: &Path) {
    let conn =
        rusqlite::Connection::open_with_flags(store, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    let verdict: String = conn
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(verdict, "ok", "{}", store.display());
}

/// What was committed is a whole number of the undisturbed run's first generations.
fn prefix_of(got: &[(i64, i64, String, Option<u64>)], want: &[(i64, i64, String, Option<u64>)]) {
    assert!(
        !got.is_empty(),
        "nothing was committed before the disk filled"
    );
    assert!(
        got.len() < want.len(),
        "the run finished before the disk filled"
    );
    assert_eq!(got.len() % 10, 0, "a generation was committed in part");
    assert!(
        got == &want[..got.len()],
        "the committed generations differ"
    );
}

#[test]
#[ignore = "needs root (mounts a tmpfs)"]
fn a_run_that_fills_its_disk_stops_naming_it_keeps_what_it_committed_and_resumes() {
    let root = scratch_dir("disk-full-run");
    std::fs::create_dir_all(&root).unwrap();
    let want = baseline(&root.join("baseline"));
    let disk = Tmpfs::mount(&scratch_dir("disk-full-run-fs"), "16m");
    let dir = disk.0.join("run");
    let spec = root.join("spec.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let mut child = Command::new(binary("modbots"))
        .args(["run", "--config"])
        .arg(&spec)
        .args(["--threads", "2", "--out"])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Fill the disk once five generations are committed (the progress lines are on stderr).
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let mut err = String::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        err += &format!("{line}\n");
        let done = line
            .strip_prefix("gen")
            .and_then(|rest| rest.trim().split('/').next())
            .and_then(|g| g.trim().parse::<u64>().ok());
        if done.is_some_and(|g| g >= 5) {
            break;
        }
    }
    let filler = disk.fill();
    let rest = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the run went on with a full disk"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    err += &rest.join().unwrap().join("\n");
    assert!(!status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "the file system holding {} (the file system mounted at {}) is full",
            dir.display(),
            disk.0.display()
        )),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // With the disk full, SQLite cannot even map a WAL store's index to read it: the checks
    // come once there is room, before anything writes again.
    std::fs::remove_file(filler).unwrap();
    intact(&dir.join("run.sqlite"));
    prefix_of(&stored_results(&dir), &want);
    let out = run("modbots", &["resume", dir.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stored_results(&dir) == want, "the resumed run differs");
}

#[test]
#[ignore = "needs root (mounts a tmpfs)"]
fn a_service_whose_disk_fills_stops_naming_it_and_a_restart_resumes() {
    let root = scratch_dir("disk-full-serve");
    std::fs::create_dir_all(&root).unwrap();
    let want = baseline(&root.join("baseline"));
    let disk = Tmpfs::mount(&scratch_dir("disk-full-serve-fs"), "16m");
    let data = disk.0.join("data");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut service = ServiceProcess::start(&data, &["--local-workers", "2"], None);
    let address = service.address.clone();
    let id = rt.block_on(async {
        let mut c = ExperimentsClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let id = c
            .submit(pb::SubmitRequest {
                request_id: "disk".into(),
                config_toml: SPEC.into(),
                name: "disk".into(),
                weight: 1,
            })
            .await
            .unwrap()
            .into_inner()
            .id;
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let s = c.get(pb::GetRequest { id: id.clone() }).await.unwrap();
            if s.into_inner().generation.is_some_and(|g| g >= 5) {
                break id;
            }
            assert!(Instant::now() < deadline, "no progress");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    let filler = disk.fill();
    let status = service
        .wait_exit(Duration::from_secs(120))
        .expect("the service went on with a full disk");
    let log = service.log();
    assert!(!status.success(), "{log}");
    assert!(
        log.contains("is full") && log.contains(&format!("mounted at {}", disk.0.display())),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");
    std::fs::remove_file(filler).unwrap();
    let run_dir = data.join("runs").join(&id);
    intact(&run_dir.join("run.sqlite"));
    intact(&data.join("experiments.sqlite"));
    prefix_of(&stored_results(&run_dir), &want);
    let service = ServiceProcess::start(&data, &["--local-workers", "2"], None);
    let address = service.address.clone();
    rt.block_on(async {
        let mut c = ExperimentsClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let s = c.get(pb::GetRequest { id: id.clone() }).await.unwrap();
            let s = s.into_inner();
            if s.state == pb::ExperimentState::Finished as i32 {
                break;
            }
            assert_ne!(s.state, pb::ExperimentState::Failed as i32, "{s:?}");
            assert!(
                Instant::now() < deadline,
                "the restarted service did not finish"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    assert!(
        stored_results(&run_dir) == want,
        "the resumed experiment differs"
    );
    assert!(service.terminate().success());
}
