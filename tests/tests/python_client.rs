//! `examples/python/client.py` against a real `modbots serve` with a token: it generates its
//! stubs from `proto/`, submits, watches to the end and prints the best fitness, which must be
//! the service's own.
//!
//! The Python comes from `MODBOTS_PYTHON` (`.ci/run` points it at a venv with
//! `examples/python/requirements.txt`), else `python3`. The test needs grpcio, so it is ignored
//! by default; `cargo test -- --include-ignored` runs it (CI does), and then a Python without
//! grpcio is a failure.

use modbots_tests::{ServiceProcess, binary, scratch_dir, stderr, stdout};
use std::path::Path;
use std::process::Command;

/// The Python to run the client with; a failure if it lacks grpcio.
fn python() -> String {
    let python = std::env::var("MODBOTS_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", "import grpc, grpc_tools"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "{python} cannot import grpc and grpc_tools (pip install -r examples/python/requirements.txt, and set MODBOTS_PYTHON)"
    );
    python
}

#[test]
#[ignore = "needs python3 with grpcio and grpcio-tools (examples/python/requirements.txt, MODBOTS_PYTHON)"]
fn the_python_client_submits_watches_and_prints_the_best_fitness() {
    let python = python();
    let root = scratch_dir("python-client");
    let token = "python-client-token-0123456789";
    let service = ServiceProcess::start(&root.join("data"), &[], Some(token));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/client.py");
    let out = Command::new(&python)
        .arg(&script)
        .args([
            "--server",
            &service.address,
            "--controller",
            "decentralized",
            "--seed",
            "4",
            "--population",
            "5",
            "--generations",
            "2",
        ])
        .env("MODBOTS_TOKEN", token)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for g in 0..=2 {
        assert!(
            text.contains(&format!("generation {g}: best so far")),
            "{text}"
        );
    }
    let printed: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("best fitness "))
        .unwrap_or_else(|| panic!("no best fitness in {text}"))
        .parse()
        .unwrap();

    // The same number, to the last bit, as the service's own record.
    let list = Command::new(binary("modbots"))
        .args(["list", "--json", "--server", &service.address])
        .env("MODBOTS_TOKEN", token)
        .output()
        .unwrap();
    assert!(list.status.success(), "{}", stderr(&list));
    let status: serde_json::Value = serde_json::from_str(stdout(&list).trim()).unwrap();
    assert_eq!(status["state"], "finished");
    assert_eq!(status["best_fitness"].as_f64().unwrap(), printed);

    // Without the token the same client is refused.
    let refused = Command::new(&python)
        .arg(&script)
        .args(["--server", &service.address])
        .env_remove("MODBOTS_TOKEN")
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("UNAUTHENTICATED"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    assert!(service.terminate().success());
}
