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
    assert_eq!(r["generation"], 3);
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
