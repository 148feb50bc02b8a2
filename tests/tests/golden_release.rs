//! The golden evaluations (`worker/tests/golden/evaluations.json`, and model version 1's
//! `evaluations-v1.json`) hold in a release build too: the same records that
//! `worker/tests/golden_evaluations.rs` checks in the test build, checked here by a release
//! `modbots-worker`, so debug and release give bit-identical results.

use modbots_tests::{binary_in, stderr, stdout};
use std::path::Path;
use std::process::Command;

#[test]
#[ignore = "needs a release build of modbots-worker (cargo build --release -p modbots-worker)"]
fn a_release_build_reproduces_every_golden_evaluation() {
    let exe = std::env::current_exe().unwrap();
    // target/<profile>/deps/<test> -> target/release
    let release = exe
        .parent()
        .and_then(|d| d.parent())
        .and_then(|d| d.parent())
        .unwrap()
        .join("release");
    let worker = binary_in(&release, "modbots-worker");
    for (file, version) in [
        ("evaluations.json", modbots_common::ModelVersion::CURRENT),
        ("evaluations-v1.json", modbots_common::ModelVersion(1)),
    ] {
        let record = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../worker/tests/golden")
            .join(file);
        let out = Command::new(&worker)
            .arg("golden")
            .arg("--check")
            .arg(&record)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
        assert!(
            stdout(&out).contains(&format!("identical to {} ({version})", record.display())),
            "{}",
            stdout(&out)
        );
    }
}
