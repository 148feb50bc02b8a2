//! The Python package (`python/`): builds its wheel as a release build against the workspace's
//! target directory, installs it into a fresh venv with the pinned test tools
//! (`python/tests/requirements.txt`, from PyPI), and runs its pytest suite there, which compares
//! the package with this build's `modbots` and `modbots-worker`.
//!
//! The interpreter is `MODBOTS_PACKAGE_PYTHON`, else `python3`.

use modbots_tests::{binary, scratch_dir};
use std::path::Path;
use std::process::Command;

fn run(what: &str, cmd: &mut Command) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // pytest's summary, for the test log.
    eprintln!(
        "{what}: {}",
        String::from_utf8_lossy(&out.stdout).trim_end()
    );
}

#[test]
#[ignore = "needs python3 with venv, and PyPI for maturin, pytest, numpy and pandas"]
fn the_python_package_builds_installs_and_passes_its_tests() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let python = std::env::var("MODBOTS_PACKAGE_PYTHON").unwrap_or_else(|_| "python3".into());
    let modbots = binary("modbots");
    binary("modbots-worker");
    let bin_dir = modbots.parent().unwrap();
    let tmp = scratch_dir("python-package");
    std::fs::create_dir_all(&tmp).unwrap();
    let venv = tmp.join("venv");
    run(
        "python3 -m venv",
        Command::new(&python).args(["-m", "venv"]).arg(&venv),
    );
    let pip = venv.join("bin/pip");
    run(
        "pip install -r python/tests/requirements.txt",
        Command::new(&pip)
            .args(["install", "--quiet", "--disable-pip-version-check", "-r"])
            .arg(repo.join("python/tests/requirements.txt")),
    );
    let wheels = tmp.join("wheels");
    // The workspace's target directory (maturin's default for a member), release profile.
    run(
        "maturin build --release",
        Command::new(venv.join("bin/maturin"))
            .args(["build", "--release", "--locked", "--quiet", "-m"])
            .arg(repo.join("python/Cargo.toml"))
            .arg("--out")
            .arg(&wheels),
    );
    let wheel = std::fs::read_dir(&wheels)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "whl"))
        .expect("maturin wrote a wheel");
    assert!(
        wheel.to_string_lossy().contains("abi3"),
        "not an abi3 wheel: {}",
        wheel.display()
    );
    run(
        "pip install the wheel",
        Command::new(&pip)
            .args(["install", "--quiet", "--disable-pip-version-check"])
            .arg(&wheel),
    );
    run(
        "pytest python/tests",
        Command::new(venv.join("bin/python"))
            .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
            .arg(repo.join("python/tests"))
            .current_dir(&tmp)
            .env("MODBOTS_BIN_DIR", bin_dir),
    );
    std::fs::remove_dir_all(&tmp).ok();
}
