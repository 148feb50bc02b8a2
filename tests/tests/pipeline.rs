//! Cross-process: genomes made by `modbots` flow through pipes between separate processes, and
//! both binaries agree on the evaluation settings' names.

use modbots_tests::{run, stderr, stdout};

#[test]
fn random_mutate_validate_pipeline() {
    for c in ["sine", "centralized", "decentralized", "copy"] {
        let genomes = run(
            "modbots",
            &[
                "genome",
                "random",
                "--controller",
                c,
                "--seed",
                "11",
                "--count",
                "4",
            ],
            None,
        );
        assert!(genomes.status.success(), "{}", stderr(&genomes));
        let mut current = stdout(&genomes);
        for seed in 0..3 {
            let s = seed.to_string();
            let m = run(
                "modbots",
                &["genome", "mutate", "-", "--seed", &s, "--body-rate", "1.5"],
                Some(&current),
            );
            assert!(m.status.success(), "{}", stderr(&m));
            current = stdout(&m);
        }
        let v = run("modbots", &["genome", "validate", "-"], Some(&current));
        assert!(v.status.success(), "{c}: {}", stderr(&v));
        assert_eq!(stdout(&v).lines().count(), 4);
    }
}

/// A settings file printed by the worker is accepted by the master's `activate`, and the
/// setting it carries changes the result.
#[test]
fn worker_settings_files_drive_master_activate() {
    let dir = std::env::temp_dir().join(format!("modbots-pipeline-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let settings = run(
        "modbots-worker",
        &["settings", "--ctrnn-update", "corrected"],
        None,
    );
    assert!(settings.status.success());
    let file = dir.join("eval.toml");
    std::fs::write(&file, stdout(&settings)).unwrap();
    let csv = dir.join("in.csv");
    std::fs::write(
        &csv,
        "step,module,sensor_0,sensor_1,sensor_2\n1,0,1,1,1\n1,1,0.3,-1,0.2\n",
    )
    .unwrap();
    let g = stdout(&run(
        "modbots",
        &[
            "genome",
            "random",
            "--controller",
            "decentralized",
            "--seed",
            "4",
        ],
        None,
    ));
    let (csv, file) = (csv.to_str().unwrap(), file.to_str().unwrap());
    let activate = |extra: &[&str]| {
        let mut args = vec!["genome", "activate", "-", "--inputs", csv];
        args.extend_from_slice(extra);
        run("modbots", &args, Some(&g))
    };
    let a = activate(&["--settings", file]);
    let b = activate(&["--ctrnn-update", "corrected"]);
    let c = activate(&[]);
    assert!(a.status.success(), "{}", stderr(&a));
    assert_eq!(a.stdout, b.stdout);
    assert_ne!(a.stdout, c.stdout);
    std::fs::remove_dir_all(&dir).unwrap();
}
