//! The worker's trace and the master's `activate` agree: feeding a trace's sensor readings to
//! `modbots genome activate` reproduces the trace's outputs and actions exactly.

use modbots_tests::{run, stderr, stdout};
use std::collections::HashMap;

#[test]
fn a_trace_fed_back_through_activate_reproduces_its_outputs() {
    let dir = std::env::temp_dir().join(format!("modbots-trace-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (c, seed) in [
        ("decentralized", "3"),
        ("copy", "4"),
        ("centralized", "5"),
        ("sine", "6"),
    ] {
        let genome = stdout(&run(
            "modbots",
            &["genome", "random", "--controller", c, "--seed", seed],
            None,
        ));
        let gpath = dir.join(format!("{c}.json"));
        std::fs::write(&gpath, &genome).unwrap();
        let trace = dir.join(format!("{c}.csv"));
        let eval = run(
            "modbots-worker",
            &[
                "eval",
                gpath.to_str().unwrap(),
                "--trace",
                trace.to_str().unwrap(),
                "--early-stop",
                "false",
            ],
            None,
        );
        assert!(eval.status.success(), "{}", stderr(&eval));
        let act = run(
            "modbots",
            &[
                "genome",
                "activate",
                gpath.to_str().unwrap(),
                "--inputs",
                trace.to_str().unwrap(),
            ],
            None,
        );
        assert!(act.status.success(), "{}", stderr(&act));

        let text = std::fs::read_to_string(&trace).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let (step, module, output, action) =
            (col("step"), col("module"), col("output"), col("action"));
        let activated: HashMap<(String, String), (String, String)> = stdout(&act)
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                ((f[0].into(), f[1].into()), (f[2].into(), f[3].into()))
            })
            .collect();
        let mut compared = 0;
        for l in lines {
            let f: Vec<&str> = l.split(',').collect();
            if f[step].parse::<i64>().unwrap() < 1 {
                continue; // settle steps: the controller is not called
            }
            let got = &activated[&(f[step].to_string(), f[module].to_string())];
            assert_eq!(
                (got.0.as_str(), got.1.as_str()),
                (f[output], f[action]),
                "{c} step {} module {}",
                f[step],
                f[module]
            );
            compared += 1;
        }
        assert!(compared >= 100, "{c}: only {compared} rows compared");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `eval --module-friction` (a model variant for `docs/engines.md`): the model's own value gives
/// the model's result, and a value that is not a friction is refused by name.
#[test]
fn eval_takes_a_module_friction_and_refuses_one_that_is_not_a_friction() {
    let genome = stdout(&run(
        "modbots",
        &["genome", "random", "--controller", "sine", "--seed", "8"],
        None,
    ));
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "-", "--early-stop", "false"];
        args.extend_from_slice(extra);
        run("modbots-worker", &args, Some(&genome))
    };
    let fitness = |out: &std::process::Output| {
        assert!(out.status.success(), "{}", stderr(out));
        let v: serde_json::Value = serde_json::from_str(stdout(out).trim()).unwrap();
        v["fitness"].as_f64().unwrap()
    };
    let model = fitness(&eval(&[]));
    assert_eq!(fitness(&eval(&["--module-friction", "0.6"])), model);
    assert_ne!(fitness(&eval(&["--module-friction", "0.606"])), model);
    for bad in ["-1", "NaN", "inf"] {
        let out = eval(&["--module-friction", bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("--module-friction must be a finite number of at least 0"),
            "{bad}: {}",
            stderr(&out)
        );
    }
}
