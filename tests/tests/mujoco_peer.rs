//! `bench/mujoco/peer.py`, the MuJoCo peer of `modbots-worker bench`: it builds the bench's
//! bodies from the MJCF export, drives them with the worker's own targets, and alternates with
//! the worker's bench. Checked on a few bodies with the built binaries; its figures are
//! measurements, so what is tested is that it runs them, reports them as documented, and
//! computes its pairs as `docs/simulation.md` defines them.
//!
//! The Python is the export tests' (`MODBOTS_EXPORT_PYTHON`, with MuJoCo), else `python3`.

use modbots_tests::{binary, stderr, stdout};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn peer(args: &[&str]) -> Output {
    let python = std::env::var("MODBOTS_EXPORT_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/mujoco/peer.py");
    Command::new(python)
        .arg(script)
        .arg("--modbots")
        .arg(binary("modbots"))
        .arg("--worker")
        .arg(binary("modbots-worker"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
#[ignore = "needs python3 with mujoco (tests/export/requirements.txt, MODBOTS_EXPORT_PYTHON)"]
fn the_peer_times_the_bench_s_bodies_and_pairs_them_with_the_worker_s_bench() {
    let out = peer(&["--count", "3", "--seed", "2", "--alternate", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(report["mujoco"], "4.0.1", "{report}");
    let peers = report["peer_runs"].as_array().unwrap();
    let ours = report["ours_runs"].as_array().unwrap();
    assert_eq!((peers.len(), ours.len()), (2, 1), "{report}");
    for p in peers {
        assert_eq!(p["count"], 3);
        assert_eq!(p["warnings"], 0, "{report}");
        let rate = p["episodes_per_core_second"].as_f64().unwrap();
        let ms = p["episode_ms_median"].as_f64().unwrap();
        assert!(rate > 0.0 && (rate * ms - 1e3).abs() < 1e-6, "{report}");
    }
    // The worker's bench ran the same bodies: its seed, count and expressed modules.
    assert_eq!(ours[0]["seed"], 2);
    assert_eq!(ours[0]["count"], 3);
    assert_eq!(
        ours[0]["expressed_mean"].as_f64(),
        report["expressed_mean"].as_f64(),
        "{report}"
    );
    let rate = |v: &Value| v["episodes_per_core_second"].as_f64().unwrap();
    let pair = rate(&ours[0]) / ((rate(&peers[0]) + rate(&peers[1])) / 2.0);
    assert_eq!(report["pairs"][0].as_f64().unwrap(), pair, "{report}");
    assert_eq!(report["pair_median"].as_f64().unwrap(), pair);
}

#[test]
#[ignore = "needs python3 with mujoco (tests/export/requirements.txt, MODBOTS_EXPORT_PYTHON)"]
fn the_peer_refuses_bad_arguments_by_name() {
    let out = peer(&["--count", "0"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--count"), "{}", stderr(&out));
    let out =
        Command::new(std::env::var("MODBOTS_EXPORT_PYTHON").unwrap_or_else(|_| "python3".into()))
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/mujoco/peer.py"))
            .arg("--modbots")
            .arg(binary("modbots"))
            .args(["--worker", "/nonexistent/modbots-worker", "--count", "1"])
            .output()
            .unwrap();
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("/nonexistent/modbots-worker is not an executable"),
        "{}",
        stderr(&out)
    );
}
