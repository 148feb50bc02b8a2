//! The `modbots genome` commands, run as a user would.

use std::io::Write;
use std::process::{Command, Output, Stdio};

fn modbots(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_modbots"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // A command may exit before reading its input (e.g. on a usage error): ignore a broken pipe.
    let _ = child.stdin.take().unwrap().write_all(stdin.as_bytes());
    child.wait_with_output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8(b.to_vec()).unwrap()
}

#[test]
fn random_prints_json_lines_that_validate() {
    for c in ["sine", "centralized", "decentralized", "copy"] {
        let out = modbots(
            &[
                "genome",
                "random",
                "--controller",
                c,
                "--seed",
                "5",
                "--count",
                "3",
            ],
            "",
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
        let lines = text(&out.stdout);
        assert_eq!(lines.lines().count(), 3);
        let v = modbots(&["genome", "validate", "-"], &lines);
        assert!(v.status.success(), "{}", text(&v.stderr));
        let summary = text(&v.stdout);
        assert_eq!(summary.lines().count(), 3);
        assert!(summary.contains(&format!("controller {c}")), "{summary}");
        // The same seed gives the same genomes.
        let again = modbots(
            &[
                "genome",
                "random",
                "--controller",
                c,
                "--seed",
                "5",
                "--count",
                "3",
            ],
            "",
        );
        assert_eq!(again.stdout, out.stdout);
    }
}

#[test]
fn validate_reports_errors_with_paths_and_exit_2() {
    let g = text(
        &modbots(
            &["genome", "random", "--controller", "sine", "--seed", "1"],
            "",
        )
        .stdout,
    );
    let bad = g.replacen("\"angle\":", "\"angle\":45,\"x\":", 1);
    let out = modbots(&["genome", "validate", "-"], &bad);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("body.modules[0]"),
        "{}",
        text(&out.stderr)
    );

    // JSON lines with one bad line: the others are still checked and summarized.
    let two = text(
        &modbots(
            &[
                "genome",
                "random",
                "--controller",
                "copy",
                "--seed",
                "1",
                "--count",
                "2",
            ],
            "",
        )
        .stdout,
    );
    let mut lines: Vec<String> = two.lines().map(String::from).collect();
    lines.insert(1, "{\"format_version\": 1}".into());
    let out = modbots(&["genome", "validate", "-"], &lines.join("\n"));
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(text(&out.stdout).lines().count(), 2);
    assert!(
        text(&out.stderr).starts_with("genome 2: "),
        "{}",
        text(&out.stderr)
    );

    let out = modbots(&["genome", "validate", "/no/such/file.json"], "");
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("/no/such/file.json"));
}

#[test]
fn mutate_is_seeded_and_keeps_the_genome_valid() {
    let g = text(
        &modbots(
            &[
                "genome",
                "random",
                "--controller",
                "decentralized",
                "--seed",
                "2",
            ],
            "",
        )
        .stdout,
    );
    let a = modbots(
        &[
            "genome",
            "mutate",
            "-",
            "--seed",
            "9",
            "--body-rate",
            "2",
            "--control-rate",
            "3",
            "--log",
        ],
        &g,
    );
    assert!(a.status.success(), "{}", text(&a.stderr));
    let b = modbots(
        &[
            "genome",
            "mutate",
            "-",
            "--seed",
            "9",
            "--body-rate",
            "2",
            "--control-rate",
            "3",
        ],
        &g,
    );
    assert_eq!(a.stdout, b.stdout);
    assert_ne!(
        text(&a.stdout).trim(),
        g.trim(),
        "high rates changed nothing"
    );
    let log: serde_json::Value = serde_json::from_str(text(&a.stderr).trim()).unwrap();
    assert!(log["body"]["visited"].as_u64().unwrap() > 0);
    let v = modbots(&["genome", "validate", "-"], &text(&a.stdout));
    assert!(v.status.success(), "{}", text(&v.stderr));
    let bad = modbots(
        &["genome", "mutate", "-", "--seed", "1", "--body-rate=-1"],
        &g,
    );
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        text(&bad.stderr).contains("body rate"),
        "{}",
        text(&bad.stderr)
    );
}

#[test]
fn activate_runs_the_controller_on_csv_inputs() {
    let dir = std::env::temp_dir().join(format!("modbots-activate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let g = text(
        &modbots(
            &[
                "genome",
                "random",
                "--controller",
                "centralized",
                "--seed",
                "3",
            ],
            "",
        )
        .stdout,
    );
    let csv = dir.join("in.csv");
    std::fs::write(
        &csv,
        "step,module,sensor_0,sensor_1,sensor_2\n1,1,0.5,-1,2\n3,2,1,1,1\n",
    )
    .unwrap();
    let csv = csv.to_str().unwrap();
    let out = modbots(&["genome", "activate", "-", "--inputs", csv], &g);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let rows = text(&out.stdout);
    let n: usize = text(&modbots(&["genome", "validate", "-"], &g).stdout)
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(rows.lines().next(), Some("step,module,output,action"));
    assert_eq!(rows.lines().count(), 1 + 3 * n);
    // neat-0.92 lag: the first call returns 0 for every module.
    assert!(
        rows.lines()
            .skip(1)
            .take(n)
            .all(|l| l.ends_with(",0.0,0.0")),
        "{rows}"
    );
    let fixed = modbots(
        &[
            "genome",
            "activate",
            "-",
            "--inputs",
            csv,
            "--ctrnn-update",
            "corrected",
            "--steps",
            "5",
        ],
        &g,
    );
    assert!(fixed.status.success(), "{}", text(&fixed.stderr));
    assert_eq!(text(&fixed.stdout).lines().count(), 1 + 5 * n);
    assert_ne!(text(&fixed.stdout), rows);

    let bad = modbots(&["genome", "activate", "-", "--inputs", "-"], &g);
    assert_eq!(
        bad.status.code(),
        Some(2),
        "empty CSV: {}",
        text(&bad.stderr)
    );
    let flag = modbots(
        &[
            "genome",
            "activate",
            "-",
            "--inputs",
            csv,
            "--ctrnn-update",
            "fast",
        ],
        &g,
    );
    assert_eq!(flag.status.code(), Some(2));
    assert!(
        text(&flag.stderr).contains("neat-0.92"),
        "{}",
        text(&flag.stderr)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
