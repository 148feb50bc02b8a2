//! `modbots report` over tiny stored runs: every file is written, groups follow the configs,
//! an unfinished run is flagged and left out, a test that cannot apply says so, and the
//! numbers are the Mann–Whitney test of the runs' own stored values.

use modbots_master::stats::mann_whitney;
use modbots_tests::{binary, run, scratch_dir, stderr};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

#[test]
fn a_report_over_small_runs_has_every_file_and_the_right_numbers() {
    let root = scratch_dir("report");
    let mut dirs = Vec::new();
    for controller in ["sine", "decentralized"] {
        for seed in 1..=4 {
            let dir = root.join(format!("{controller}-{seed}"));
            let out = run(
                "modbots",
                &[
                    "run",
                    "--controller",
                    controller,
                    "--seed",
                    &seed.to_string(),
                    "--generations",
                    "2",
                    "--population",
                    "5",
                    "--threads",
                    "2",
                    "--out",
                    dir.to_str().unwrap(),
                ],
                None,
            );
            assert!(out.status.success(), "{}", stderr(&out));
            dirs.push(dir);
        }
    }
    // An unfinished run of the sine configuration but with more generations: stopped early.
    let stopped = root.join("sine-stopped");
    let mut child = Command::new(binary("modbots"))
        .args([
            "run",
            "--controller",
            "sine",
            "--seed",
            "9",
            "--generations",
            "60",
        ])
        .args([
            "--population",
            "5",
            "--threads",
            "2",
            "--out",
            stopped.to_str().unwrap(),
        ])
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Read stderr to the end: a closed pipe would end the run before the stop.
    let mut signalled = false;
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        if !signalled && line.unwrap().starts_with("gen    1/") {
            Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status()
                .unwrap();
            signalled = true;
        }
    }
    assert_eq!(child.wait().unwrap().code(), Some(3));

    let out_dir = root.join("report");
    let mut args = vec!["report".to_string()];
    args.extend(dirs.iter().map(|d| d.display().to_string()));
    args.push(stopped.display().to_string());
    args.extend(["--out".into(), out_dir.display().to_string()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = run("modbots", &args, None);
    assert!(out.status.success(), "{}", stderr(&out));

    let md = std::fs::read_to_string(out_dir.join("stats.md")).unwrap();
    assert!(
        md.contains("| sine | 4 |") && md.contains("| decentralized | 4 |"),
        "{md}"
    );
    assert!(md.contains("sine-stopped (left out: generation"), "{md}");
    assert!(md.contains("not applicable"), "{md}");

    // runs.csv: the 8 finished runs; stats.csv: 3 measures for the one pair of groups.
    let runs_csv = std::fs::read_to_string(out_dir.join("runs.csv")).unwrap();
    let rows: Vec<Vec<String>> = runs_csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    assert_eq!(rows.len(), 8);
    let column = |group: &str, i: usize| -> Vec<f64> {
        rows.iter()
            .filter(|r| r[0] == group)
            .map(|r| r[i].parse().unwrap())
            .collect()
    };
    let stats_csv = std::fs::read_to_string(out_dir.join("stats.csv")).unwrap();
    let tests: Vec<Vec<&str>> = stats_csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(tests.len(), 3);
    for (test, column_index) in [(&tests[1], 6), (&tests[2], 7)] {
        let want = mann_whitney(
            &column("sine", column_index),
            &column("decentralized", column_index),
        )
        .unwrap();
        assert_eq!(test[6].parse::<f64>().unwrap(), want.u, "{test:?}");
        assert_eq!(test[7].parse::<f64>().unwrap(), want.p, "{test:?}");
    }
    assert_eq!(
        tests[0][11],
        "not applicable: a group has no run with this measure"
    );

    // Including the unfinished run makes it a third group (its generations differ).
    let mut with = args.clone();
    with.push("--include-unfinished");
    let out = run("modbots", &with, None);
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::read_to_string(out_dir.join("stats.md")).unwrap();
    assert!(
        md.contains("sine (variant 2)") && md.contains("(included)"),
        "{md}"
    );
}
