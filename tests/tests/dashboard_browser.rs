//! The dashboard in a real browser: `tests/browser/dashboard.py check` drives headless
//! Chromium (Debian's `chromium` and `chromium-driver`, through selenium, with SwiftShader's
//! software WebGL) against a service this test starts. It sees a running experiment's
//! generation rise without a reload, a hostile name shown as text, the 3-D viewer's canvas
//! not blank, a refusal and a submit in the form, a cancel from the UI, and a page of 256
//! experiments.
//!
//! The Python comes from `MODBOTS_BROWSER_PYTHON` (`.ci/run` points it at a venv with
//! `tests/browser/requirements.txt`), else `python3`. Ignored by default, as it needs the
//! browser; `cargo test -- --include-ignored` runs it (CI does), and then a missing browser or
//! selenium is a failure.

use modbots_tests::http::{Request, send, session};
use modbots_tests::{ServiceProcess, scratch_dir};
use std::path::Path;
use std::process::Command;

/// The Python to drive the browser with; a failure if it lacks selenium or the browser is
/// missing.
fn python() -> String {
    let python = std::env::var("MODBOTS_BROWSER_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", "import selenium"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "{python} cannot import selenium (pip install -r tests/browser/requirements.txt, and set MODBOTS_BROWSER_PYTHON)"
    );
    for tool in ["/usr/bin/chromium", "/usr/bin/chromedriver"] {
        assert!(
            Path::new(tool).exists(),
            "{tool} is missing (apt-get install chromium chromium-driver)"
        );
    }
    python
}

fn submit(
    address: &str,
    (cookie, csrf): &(String, String),
    request_id: &str,
    name: &str,
    toml: &str,
) -> String {
    let body = serde_json::json!({"request_id": request_id, "name": name, "config_toml": toml});
    let r = send(
        address,
        &Request::post("/api/experiments", "application/json", &body.to_string())
            .header("cookie", cookie)
            .header("x-csrf-token", csrf),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    r.json()["id"].as_str().unwrap().to_string()
}

const HOSTILE: &str =
    "<script>window.__pwned = true</script><b>bold</b><img src=x onerror=alert(1)>";

#[test]
#[ignore = "needs chromium, chromium-driver and selenium (tests/browser/requirements.txt, MODBOTS_BROWSER_PYTHON)"]
fn the_dashboard_works_in_a_real_browser() {
    let python = python();
    let root = scratch_dir("dashboard-browser");
    let service = ServiceProcess::start(
        &root.join("data"),
        &["--local-workers", "2", "--http", "127.0.0.1:0"],
        None,
    );
    let address = service.dashboard();
    let s = session(&address);
    let finished = submit(
        &address,
        &s,
        "finished",
        "",
        "controller = \"sine\"\nseed = 3\npopulation = 6\ngenerations = 4\n",
    );
    let hostile = submit(
        &address,
        &s,
        "hostile",
        HOSTILE,
        "controller = \"sine\"\nseed = 4\npopulation = 4\ngenerations = 1\n",
    );
    // Long enough to be running all through the check, until the browser cancels it.
    let running = submit(
        &address,
        &s,
        "running",
        "running",
        "controller = \"decentralized\"\nseed = 2\npopulation = 8\ngenerations = 100000\n",
    );

    // A second service with no workers: 256 experiments that stay queued.
    let many = ServiceProcess::start(
        &root.join("many"),
        &["--local-workers", "0", "--http", "127.0.0.1:0"],
        None,
    );
    let many_address = many.dashboard();
    let ms = session(&many_address);
    for k in 0..256 {
        submit(
            &many_address,
            &ms,
            &format!("many-{k}"),
            &format!("queued {k}"),
            &format!("controller = \"copy\"\nseed = {}\n", k + 1),
        );
    }

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("browser/dashboard.py");
    let screenshots = root.join("screenshots");
    let out = Command::new(&python)
        .arg(&script)
        .args([
            "check",
            "--address",
            &address,
            "--running",
            &running,
            "--finished",
            &finished,
            "--hostile",
            &hostile,
            "--hostile-name",
            HOSTILE,
            "--many",
            &many_address,
            "--many-count",
            "256",
            "--screenshots",
        ])
        .arg(&screenshots)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{text}\n{}\nservice log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        service.log()
    );
    assert!(text.contains("browser check passed"), "{text}");
    eprintln!("{text}");
    for page in ["experiments", "experiment", "viewer", "workers"] {
        let png = std::fs::read(screenshots.join(format!("{page}.png"))).unwrap();
        assert!(png.starts_with(b"\x89PNG"), "{page}.png");
    }
    // The cancel reached the service.
    let r = send(
        &address,
        &Request::get(&format!("/api/experiments/{running}")).header("cookie", &s.0),
    );
    assert_eq!(r.json()["state"], "cancelled", "{}", r.text());
    let log = service.kill();
    assert!(!log.contains("panicked"), "{log}");
    drop(many);
}
