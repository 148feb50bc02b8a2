//! `modbots replay`: a stored individual re-simulates to its stored result bit for bit, and a
//! result that does not reproduce is reported as an error naming what differs.

use modbots_tests::{run, scratch_dir, stderr, stdout};

fn report(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_str(stdout(out).trim()).unwrap_or_else(|e| panic!("{e}: {}", stdout(out)))
}

#[test]
fn stored_individuals_replay_exactly_and_tampering_is_caught() {
    let dir = scratch_dir("replay");
    let d = dir.to_str().unwrap();
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            "decentralized",
            "--generations",
            "3",
            "--population",
            "6",
            "--threads",
            "2",
            "--out",
            d,
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));

    // The run's best-so-far individual, by default.
    let best = run("modbots", &["replay", d], None);
    assert!(best.status.success(), "{}", stderr(&best));
    let r = report(&best);
    assert_eq!(r["identical"], true);
    let (generation, index): (i64, i64) = rusqlite::Connection::open(dir.join("run.sqlite"))
        .unwrap()
        .query_row(
            "SELECT best_so_far_generation, best_so_far_index FROM generations WHERE generation = 3",
            [],
            |row| Ok((row.get(0)?, row.get(1)?)),
        )
        .unwrap();
    assert_eq!(
        (&r["generation"], &r["individual"]),
        (&generation.into(), &index.into())
    );
    assert_eq!(r["stored_fitness"], r["replayed_fitness"]);

    // Every individual of generation 1, with a trace for one of them.
    let trace = dir.with_extension("csv");
    for i in 0..6 {
        let i = i.to_string();
        let mut args = vec!["replay", d, "--generation", "1", "--individual", &i];
        if i == "2" {
            args.extend(["--trace", trace.to_str().unwrap()]);
        }
        let out = run("modbots", &args, None);
        assert!(out.status.success(), "{i}: {}", stderr(&out));
        assert_eq!(report(&out)["identical"], true);
    }
    let text = std::fs::read_to_string(&trace).unwrap();
    assert!(text.starts_with("step,t,module,sensor_0"));
    assert!(text.lines().count() > 100);

    // The body diagram: one box per genome module, so at least one per expressed module.
    let svg = dir.with_extension("svg");
    let out = run(
        "modbots",
        &["replay", d, "--svg", svg.to_str().unwrap()],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let drawing = std::fs::read_to_string(&svg).unwrap();
    assert!(drawing.starts_with("<svg") && drawing.trim_end().ends_with("</svg>"));
    let expressed = report(&out)["expressed_modules"].as_u64().unwrap() as usize;
    assert!(drawing.matches("<rect x=").count() >= expressed);

    // Bad choices are named, with exit status 2.
    for (args, want) in [
        (vec!["--generation", "9"], "no generation 9"),
        (vec!["--individual", "60"], "no individual 60"),
    ] {
        let out = run("modbots", &[&["replay", d][..], &args].concat(), None);
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert!(stderr(&out).contains(want), "{}", stderr(&out));
    }

    // A stored fitness changed in its last bit no longer reproduces: an error that says so.
    let c = rusqlite::Connection::open(dir.join("run.sqlite")).unwrap();
    let changed = c
        .execute(
            "UPDATE individuals SET fitness = fitness * (1 + 1e-15) WHERE generation = 1 AND idx = 0",
            [],
        )
        .unwrap();
    assert_eq!(changed, 1);
    drop(c);
    let out = run(
        "modbots",
        &["replay", d, "--generation", "1", "--individual", "0"],
        None,
    );
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(report(&out)["identical"], false);
    assert!(
        stderr(&out).contains("does not reproduce") && stderr(&out).contains("fitness"),
        "{}",
        stderr(&out)
    );
}

/// A short run replayed into a glTF binary: (the binary's path, replay's report).
fn replayed_gltf(name: &str) -> (std::path::PathBuf, serde_json::Value) {
    let dir = scratch_dir(name);
    let d = dir.to_str().unwrap();
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            "sine",
            "--generations",
            "1",
            "--population",
            "4",
            "--threads",
            "2",
            "--out",
            d,
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let glb = dir.with_extension("glb");
    let out = run(
        "modbots",
        &["replay", d, "--gltf", glb.to_str().unwrap()],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    (glb, report(&out))
}

/// The glTF of a replayed episode loads with the `gltf` crate and animates every body over the
/// whole episode.
#[test]
fn a_replayed_episode_exports_an_animated_gltf() {
    let (glb, r) = replayed_gltf("replay-gltf");
    let stop_time = r["stop_time"].as_f64().unwrap() as f32;
    let modules = r["expressed_modules"].as_u64().unwrap() as usize;

    let bytes = std::fs::read(&glb).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).expect("a glTF binary");
    let blob = gltf.blob.as_deref().expect("a BIN chunk");
    let animation = gltf.animations().next().expect("an animation");
    // A translation and a rotation channel for every body: the root's proximal half and one
    // distal body per expressed module.
    assert_eq!(animation.channels().count(), 2 * (modules + 1));
    for channel in animation.channels() {
        let reader = channel.reader(|_| Some(blob));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        assert_eq!(times[0], 0.0);
        assert!(
            (times[times.len() - 1] - stop_time).abs() < 1e-4,
            "{:?} vs {stop_time}",
            times.last()
        );
        // Every physics step (0.02 s): at least the 25 Hz asked for.
        assert!(times.windows(2).all(|w| w[1] - w[0] <= 0.0201));
        let count = match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(t) => t.count(),
            gltf::animation::util::ReadOutputs::Rotations(r) => r.into_f32().count(),
            _ => panic!("unexpected channel"),
        };
        assert_eq!(count, times.len());
    }
    // Every collider box is a mesh node: three face boxes per module, a cube per non-root
    // module (carried by its parent's body), and the root's proximal plate and cube.
    let boxes = gltf
        .nodes()
        .filter(|n| n.mesh().is_some_and(|m| m.index() == 0))
        .count();
    assert_eq!(boxes, 4 * modules + 1);
}

/// The glTF of a replayed episode passes the Khronos glTF validator (`tests/gltf/`, run with
/// Node.js).
#[test]
#[ignore = "needs Node.js and the Khronos glTF validator (npm ci --prefix tests/gltf)"]
fn a_replayed_episode_passes_the_khronos_gltf_validator() {
    let (glb, _) = replayed_gltf("replay-gltf-validator");
    let validator = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("gltf");
    assert!(
        validator.join("node_modules/gltf-validator").exists(),
        "the glTF validator is not installed (npm ci --prefix tests/gltf)"
    );
    let out = std::process::Command::new("node")
        .arg(validator.join("validate.js"))
        .arg(&glb)
        .output()
        .expect("node");
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let issues: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(issues["errors"], 0, "{issues}");
    assert_eq!(issues["warnings"], 0, "{issues}");
}
