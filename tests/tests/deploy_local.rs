//! `deploy/local/two-workers.sh` runs a real two-worker cluster and cleans up after itself.

use modbots_tests::{binary, scratch_dir};
use std::process::Command;

#[test]
fn the_two_worker_script_runs_an_experiment_and_stops_its_workers() {
    let bin = binary("modbots").parent().unwrap().to_path_buf();
    let out_dir = scratch_dir("deploy-local");
    let ports = modbots_tests::free_ports(2);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/local/two-workers.sh"
    );
    let out = Command::new("bash")
        .arg(script)
        .args([
            "--controller",
            "sine",
            "--generations",
            "2",
            "--population",
            "6",
            "--out",
            out_dir.to_str().unwrap(),
        ])
        .env("MODBOTS_BIN", &bin)
        .env("MODBOTS_PORTS", format!("{} {}", ports[0], ports[1]))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("2 workers (2 threads)"), "{stderr}");
    assert!(out_dir.join("run.sqlite").exists());
    // The workers are gone: their ports accept no connection.
    for port in ports {
        assert!(
            std::net::TcpStream::connect(("127.0.0.1", port)).is_err(),
            "worker on {port} still running"
        );
    }
    std::fs::remove_dir_all(out_dir).unwrap();
}
