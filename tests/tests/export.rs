//! `modbots genome export` and `modbots replay --mjcf/--urdf`: the expressed body in MuJoCo and
//! in a URDF parser, checked against the worker's own numbers.
//!
//! `tests/export/check.py` loads each file (MuJoCo must load the MJCF without a warning or an
//! initial penetration; yourdfpy must validate the URDF) and reports the bodies' positions, the
//! masses and, in MuJoCo, where the body is after the 2 s settle. This test compares them with
//! the worker's layout, pruning and masses, and with the rapier settle of the same body.
//!
//! The Python comes from `MODBOTS_EXPORT_PYTHON` (`.ci/run` points it at a venv with
//! `tests/export/requirements.txt`), else `python3`; the tests that need it are ignored by
//! default, and `cargo test -- --include-ignored` (CI) runs them.

use modbots_common::{EvalSettings, Genome};
use modbots_tests::{run, scratch_dir, stderr, stdout, stored_results};
use modbots_worker::episode::{Probes, evaluate_with};
use modbots_worker::geometry::HINGE;
use modbots_worker::layout::Layout;
use modbots_worker::prune;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const NEEDS: &str =
    "needs python3 with mujoco and yourdfpy (tests/export/requirements.txt, MODBOTS_EXPORT_PYTHON)";

/// The Python with MuJoCo and yourdfpy; a failure if it lacks them.
fn python() -> String {
    let python = std::env::var("MODBOTS_EXPORT_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", "import mujoco, yourdfpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(ok, "{python} cannot import mujoco and yourdfpy: {NEEDS}");
    python
}

/// What `tests/export/check.py` makes of the two files (it fails by itself on a warning, a
/// penetration or an invalid URDF).
fn check(mjcf: &Path, urdf: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("export/check.py");
    let steps = {
        let s = EvalSettings::default();
        s.settle_steps * s.physics_steps_per_control
    };
    let out = Command::new(python())
        .arg(&script)
        .arg("--mjcf")
        .arg(mjcf)
        .arg("--urdf")
        .arg(urdf)
        .args(["--settle-steps", &steps.to_string()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}\n{}", stdout(&out), stderr(&out));
    // MuJoCo prints its compiler's warnings on standard error.
    assert!(
        !stderr(&out).to_lowercase().contains("warning"),
        "{}",
        stderr(&out)
    );
    serde_json::from_str(stdout(&out).trim()).unwrap_or_else(|e| panic!("{e}: {}", stdout(&out)))
}

/// Exports `genome` with `modbots genome export` into `dir`.
fn export(dir: &Path, name: &str, genome: &Genome) -> (PathBuf, PathBuf) {
    let file = dir.join(format!("{name}.json"));
    std::fs::write(&file, genome.to_json()).unwrap();
    let (mjcf, urdf) = (
        dir.join(format!("{name}.xml")),
        dir.join(format!("{name}.urdf")),
    );
    let out = run(
        "modbots",
        &[
            "genome",
            "export",
            file.to_str().unwrap(),
            "--mjcf",
            mjcf.to_str().unwrap(),
            "--urdf",
            urdf.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    (mjcf, urdf)
}

fn close(a: &Value, b: [f64; 3], tolerance: f64) -> bool {
    (0..3).all(|k| (a[k].as_f64().unwrap() - b[k]).abs() <= tolerance)
}

/// Random initial genomes of seed 1: the first `plain`, and the first two after them whose
/// bodies lose modules to pruning.
fn bodies(plain: usize) -> Vec<Genome> {
    let out = run(
        "modbots",
        &[
            "genome",
            "random",
            "--controller",
            "sine",
            "--seed",
            "1",
            "--count",
            "60",
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let all: Vec<Genome> = stdout(&out)
        .lines()
        .map(|l| Genome::from_json(l).unwrap())
        .collect();
    let pruned = |g: &Genome| prune::expressed(&Layout::new(&g.shape())).contains(&false);
    let mut chosen: Vec<Genome> = all.iter().take(plain).cloned().collect();
    chosen.extend(
        all.iter()
            .skip(plain)
            .filter(|g| pruned(g))
            .take(2)
            .cloned(),
    );
    assert_eq!(chosen.len(), plain + 2, "seed 1 has too few pruned bodies");
    chosen
}

#[test]
#[ignore = "needs python3 with mujoco and yourdfpy (tests/export/requirements.txt, MODBOTS_EXPORT_PYTHON)"]
fn exported_bodies_load_in_mujoco_and_as_urdf_and_are_the_worker_s_bodies() {
    let dir = scratch_dir("export-bodies");
    std::fs::create_dir_all(&dir).unwrap();
    let settings = EvalSettings::default();
    let mut heights = Vec::new();
    for (k, genome) in bodies(8).iter().enumerate() {
        let (mjcf, urdf) = export(&dir, &format!("body{k}"), genome);
        let report = check(&mjcf, &urdf);
        let layout = Layout::new(&genome.shape());
        let expressed: Vec<usize> = prune::expressed(&layout)
            .iter()
            .enumerate()
            .filter_map(|(m, &e)| e.then_some(m))
            .collect();
        let n = expressed.len();
        let (mj, ur) = (&report["mjcf"], &report["urdf"]);
        // Two bodies per module, a hinge each and the root's free joint, an actuator each.
        assert_eq!(mj["bodies"], 2 * n, "{report}");
        assert_eq!(mj["joints"], n + 1, "{report}");
        let actuators: Vec<String> = expressed.iter().map(|m| format!("m{m}_hinge")).collect();
        assert_eq!(mj["actuators"], serde_json::json!(actuators), "{report}");
        assert_eq!(mj["timestep"], settings.physics_step);
        // URDF: the same links, a massless base, a fixed joint per module (attachments and
        // the spawn pose).
        assert_eq!(ur["links"], 2 * n + 1, "{report}");
        assert_eq!(ur["joints"]["revolute"], n, "{report}");
        assert_eq!(ur["joints"]["fixed"], n, "{report}");
        for mass in [&mj["mass"], &ur["mass"]] {
            assert!(
                (mass.as_f64().unwrap() - 10.0 * n as f64).abs() < 1e-9,
                "{report}"
            );
        }
        // Each hinge where the worker's layout puts it, in both formats.
        for &m in &expressed {
            let want = layout.frames[m].point(HINGE);
            let name = format!("m{m}_distal");
            assert!(close(&mj["distal"][&name], want, 1e-9), "{name}: {report}");
            assert!(close(&ur["distal"][&name], want, 1e-9), "{name}: {report}");
        }
        assert_eq!(
            mj["distal"].as_object().unwrap().len(),
            n,
            "pruned modules are not exported: {report}"
        );
        // After the settle (every target 0) the body lies on MuJoCo's floor: it landed, and
        // did not sink through (MuJoCo's soft contacts let it in by millimetres).
        let lowest = mj["settled_lowest"].as_f64().unwrap();
        assert!(
            (-3.02..-2.98).contains(&lowest),
            "body {k}: lowest point {lowest} after the settle"
        );
        // And where rapier's settle leaves it, for a body that lands flat. A body that tips
        // over on landing can come to rest otherwise in the two engines (soft contacts, no
        // speed cap, no angular damping in MuJoCo), so this holds for most bodies, not all.
        let mut trace = Vec::new();
        evaluate_with(
            genome,
            &settings,
            Probes {
                trace: Some(&mut trace),
                ..Probes::default()
            },
        );
        let start = trace
            .iter()
            .find(|r| r.step == 1 && r.module == 0)
            .expect("the trace's first controller call");
        assert_eq!(start.t, 2.0);
        let settled = mj["settled"]["m0_distal"][1].as_f64().unwrap();
        heights.push((settled, start.root[1]));
    }
    let agree = heights.iter().filter(|(m, r)| (m - r).abs() < 0.01).count();
    assert!(
        2 * agree >= heights.len(),
        "the root hinge's height after the settle, MuJoCo against rapier: {heights:?}"
    );
}

#[test]
#[ignore = "needs python3 with mujoco and yourdfpy (tests/export/requirements.txt, MODBOTS_EXPORT_PYTHON)"]
fn a_replayed_individual_exports_the_body_of_its_stored_genome() {
    let dir = scratch_dir("export-replay");
    std::fs::create_dir_all(&dir).unwrap();
    let d = dir.join("run");
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            "copy",
            "--generations",
            "1",
            "--population",
            "4",
            "--threads",
            "2",
            "--out",
            d.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let (mjcf, urdf) = (dir.join("replayed.xml"), dir.join("replayed.urdf"));
    let out = run(
        "modbots",
        &[
            "replay",
            d.to_str().unwrap(),
            "--individual",
            "2",
            "--mjcf",
            mjcf.to_str().unwrap(),
            "--urdf",
            urdf.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let stored = stored_results(&d)
        .into_iter()
        .find(|r| r.0 == 1 && r.1 == 2)
        .unwrap();
    let genome = Genome::from_json(&stored.2).unwrap();
    let (want_mjcf, want_urdf) = export(&dir, "stored", &genome);
    for (got, want) in [(&mjcf, &want_mjcf), (&urdf, &want_urdf)] {
        assert_eq!(
            std::fs::read_to_string(got).unwrap(),
            std::fs::read_to_string(want).unwrap(),
            "{}",
            got.display()
        );
    }
    check(&mjcf, &urdf);
}

/// Needs no Python: what `genome export` refuses, by name, and that it writes nothing then.
#[test]
fn genome_export_refuses_bad_input_by_name() {
    let dir = scratch_dir("export-refusals");
    std::fs::create_dir_all(&dir).unwrap();
    let out = run(
        "modbots",
        &[
            "genome",
            "random",
            "--controller",
            "sine",
            "--seed",
            "2",
            "--count",
            "2",
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let two = dir.join("two.jsonl");
    std::fs::write(&two, stdout(&out)).unwrap();
    let xml = dir.join("out.xml");
    let x = xml.to_str().unwrap();

    let out = run(
        "modbots",
        &["genome", "export", two.to_str().unwrap()],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--mjcf"), "{}", stderr(&out));

    let out = run(
        "modbots",
        &["genome", "export", two.to_str().unwrap(), "--mjcf", x],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("export takes exactly one genome, the file has 2"),
        "{}",
        stderr(&out)
    );
    assert!(!xml.exists());

    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"{"controller": "sine"}"#).unwrap();
    let out = run(
        "modbots",
        &["genome", "export", bad.to_str().unwrap(), "--mjcf", x],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(!xml.exists());

    let one = dir.join("one.json");
    let first = run(
        "modbots",
        &["genome", "random", "--controller", "sine", "--seed", "2"],
        None,
    );
    std::fs::write(&one, stdout(&first)).unwrap();
    let nowhere = dir.join("no-such-dir").join("out.xml");
    let out = run(
        "modbots",
        &[
            "genome",
            "export",
            one.to_str().unwrap(),
            "--mjcf",
            nowhere.to_str().unwrap(),
        ],
        None,
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains(&format!("cannot write {}", nowhere.display())),
        "{}",
        stderr(&out)
    );
}
