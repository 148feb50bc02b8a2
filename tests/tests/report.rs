//! `modbots report` and `modbots sweep` over tiny stored runs: every file is written and the
//! PNGs decode, groups follow the configs, an unfinished run is flagged and left out, a test that
//! cannot apply says so, the numbers are the Mann–Whitney test of the runs' own stored values,
//! the Fig. 10 summary agrees with the per-run change counts, and a sweep's heat map names the
//! pair with the highest mean.

use modbots_master::report::stats::mann_whitney;
use modbots_master::store::RunStore;
use modbots_tests::{binary, run, scratch_dir, stderr};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

/// The figures every report with at least one compared group has, each as SVG and PNG.
const FIGURES: [&str; 5] = [
    "fitness",
    "final_fitness",
    "modules",
    "modules_fitness",
    "morphology_changes",
];

/// Checks `<name>.png` decodes as a non-empty RGB image and `<name>.svg` is an SVG document.
fn check_figure(dir: &Path, name: &str) {
    let file = std::fs::File::open(dir.join(format!("{name}.png"))).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{name}.png does not decode: {e}"));
    let mut pixels = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut pixels).unwrap();
    assert!(
        info.width >= 400 && info.height >= 300,
        "{name}.png is {}×{}",
        info.width,
        info.height
    );
    // Not a blank canvas: some pixels are neither white nor black.
    let coloured = pixels
        .chunks(3)
        .filter(|p| p.iter().any(|&c| c > 40 && c < 215))
        .count();
    assert!(coloured > 500, "{name}.png has {coloured} coloured pixels");
    let svg = std::fs::read_to_string(dir.join(format!("{name}.svg"))).unwrap();
    assert!(
        svg.contains("<svg") && svg.trim_end().ends_with("</svg>"),
        "{name}.svg"
    );
}

/// index.html shows every figure inline and fetches nothing from a network.
fn check_index(dir: &Path, figures: &[&str]) {
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    assert_eq!(
        html.matches("<svg").count(),
        figures.len(),
        "one inline SVG per figure"
    );
    for f in figures {
        assert!(html.contains(&format!("href=\"{f}.png\"")), "{f}");
    }
    for remote in ["src=\"http", "href=\"http", "url(http", "@import"] {
        assert!(!html.contains(remote), "index.html loads {remote}…");
    }
}

/// numpy's default percentile (linear interpolation), computed by hand for the check.
fn percentile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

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

    for f in FIGURES {
        check_figure(&out_dir, f);
    }
    check_index(&out_dir, &FIGURES);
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
    // The work columns, counted here from each store's individuals, and summed per group in
    // stats.md.
    let mut sine_work = [0u64; 5];
    for r in &rows {
        let c = rusqlite::Connection::open_with_flags(
            Path::new(&r[1]).join("run.sqlite"),
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
        )
        .unwrap();
        let count = |filter: &str| -> u64 {
            c.query_row(
                &format!("SELECT COUNT(*) FROM individuals WHERE {filter}"),
                [],
                |row| row.get::<_, i64>(0),
            )
            .unwrap() as u64
        };
        let want = [
            count("1"),
            count("cached = 0"),
            count("cached = 1"),
            count("early_stopped = 1 AND cached = 0"),
            count("status = 'failed'"),
        ];
        let got: Vec<u64> = r[9..14].iter().map(|v| v.parse().unwrap()).collect();
        assert_eq!(got, want, "{r:?}");
        assert!(want[0] > 0 && want[3] > 0, "{r:?}");
        if r[0] == "sine" {
            for (s, w) in sine_work.iter_mut().zip(want) {
                *s += w;
            }
        }
    }
    let [evaluations, simulated, hits, early, failed] = sine_work;
    let row = format!("| sine | {evaluations} | {simulated} | {hits} (");
    assert!(md.contains(&row), "{row} in {md}");
    let tail = format!(") | {early} (");
    let failed_cell = format!(" | {failed} |");
    let line = md.lines().find(|l| l.starts_with(&row)).unwrap();
    assert!(
        line.contains(&tail) && line.ends_with(&failed_cell),
        "{line}"
    );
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

    // changes.csv: one interval (generations 1–2) per group, its percentiles those of the
    // runs' own change counts in runs.csv.
    let changes = std::fs::read_to_string(out_dir.join("changes.csv")).unwrap();
    let changes: Vec<Vec<&str>> = changes
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(changes.len(), 2, "{changes:?}");
    for row in &changes {
        assert_eq!(row[1..4], ["1", "2", "4"], "{row:?}");
        let counts = column(row[0], 8);
        for (k, q) in [25.0, 50.0, 75.0].into_iter().enumerate() {
            assert_eq!(
                row[4 + k].parse::<f64>().unwrap(),
                percentile(&counts, q),
                "{row:?}"
            );
        }
        let share = counts.iter().filter(|&&c| c > 0.0).count() as f64 / 4.0;
        assert_eq!(row[7].parse::<f64>().unwrap(), share, "{row:?}");
    }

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

#[test]
fn a_report_over_one_run_draws_its_figures_and_applies_no_test() {
    let root = scratch_dir("report-one");
    let dir = root.join("copy-1");
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            "copy",
            "--seed",
            "3",
            "--generations",
            "3",
            "--population",
            "4",
            "--threads",
            "2",
            "--out",
            dir.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let report = root.join("report");
    let out = run(
        "modbots",
        &[
            "report",
            dir.to_str().unwrap(),
            "--out",
            report.to_str().unwrap(),
            "--change-interval",
            "2",
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    for f in FIGURES {
        check_figure(&report, f);
    }
    check_index(&report, &FIGURES);
    let md = std::fs::read_to_string(report.join("stats.md")).unwrap();
    assert!(
        md.contains("Fewer than two groups to compare: no test applies."),
        "{md}"
    );
    // Generations 1–2 and 3–3.
    let changes = std::fs::read_to_string(report.join("changes.csv")).unwrap();
    let intervals: Vec<String> = changes
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).take(2).collect::<Vec<_>>().join("-"))
        .collect();
    assert_eq!(intervals, ["1-2", "3-3"]);
}

#[test]
fn a_sweep_runs_its_grid_once_and_its_heat_map_names_the_best_pair() {
    let root = scratch_dir("sweep");
    let sweep = root.join("sweep");
    let args = [
        "sweep",
        "--controller",
        "sine",
        "--body-rates",
        "0.08,0.32",
        "--control-rates",
        "0.16,0.64",
        "--repeats",
        "2",
        "--generations",
        "2",
        "--population",
        "4",
        "--threads",
        "2",
        "--out",
        sweep.to_str().unwrap(),
    ];
    let out = run("modbots", &args, None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(stderr(&out).matches("sweep cell").count(), 8);
    let report = sweep.join("report");
    check_figure(&report, "grid_sine");
    check_index(&report, &["grid_sine"]);
    let svg = std::fs::read_to_string(report.join("grid_sine.svg")).unwrap();
    let texts: Vec<&str> = svg
        .split("</text>")
        .filter_map(|chunk| chunk.rsplit_once('>').map(|(_, t)| t.trim()))
        .collect();
    assert!(
        texts.contains(&"all") && texts.contains(&"0.64"),
        "axis labels: {texts:?}"
    );

    // The best pair is the one whose two runs have the highest mean final fitness.
    let runs_csv = std::fs::read_to_string(report.join("runs.csv")).unwrap();
    let mut pairs: Vec<(String, Vec<f64>)> = Vec::new();
    for line in runs_csv.lines().skip(1) {
        // The group label is quoted: "sine (body 0.08, control 0.16)".
        let (label, rest) = line[1..].split_once("\",").unwrap();
        let fitness: f64 = rest.split(',').nth(5).unwrap().parse().unwrap();
        match pairs.iter_mut().find(|p| p.0 == label) {
            Some(p) => p.1.push(fitness),
            None => pairs.push((label.to_string(), vec![fitness])),
        }
    }
    assert_eq!(pairs.len(), 4);
    assert!(pairs.iter().all(|p| p.1.len() == 2));
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let best = pairs
        .iter()
        .fold(None::<&(String, Vec<f64>)>, |b, p| match b {
            Some(b) if mean(&b.1) >= mean(&p.1) => Some(b),
            _ => Some(p),
        })
        .unwrap();
    let (body, control) = best.0["sine (body ".len()..best.0.len() - 1]
        .split_once(", control ")
        .unwrap();
    let md = std::fs::read_to_string(report.join("stats.md")).unwrap();
    assert!(
        md.contains(&format!(
            "Best pair: body {body}, control {control} (mean {:.3} over 2 runs)",
            mean(&best.1)
        )),
        "{md}"
    );

    // Again: every cell is finished, so nothing runs and the stores are untouched.
    // Opening a store may touch its file header, so compare what it holds.
    let stamp = |p: &Path| {
        let store = RunStore::open_read_only(&p.join("run.sqlite")).unwrap();
        let generations: Vec<_> = (0..=2).map(|g| store.generation(g).unwrap()).collect();
        format!("{:?} {:?}", store.all_individuals().unwrap(), generations)
    };
    let cell = sweep.join("body0.08-control0.16-seed1");
    let before = stamp(&cell);
    let out = run("modbots", &args, None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!stderr(&out).contains("sweep cell"), "{}", stderr(&out));
    assert_eq!(stamp(&cell), before);

    // Bad grids are refused before anything runs.
    for (flag, value, says) in [
        (
            "--body-rates",
            "0.08,0.08",
            "body rate 0.08 is listed twice",
        ),
        (
            "--control-rates",
            "NaN",
            "control rate must be a finite number",
        ),
        ("--repeats", "0", "--repeats must be 1..=1000"),
    ] {
        let mut bad = args.to_vec();
        let at = bad.iter().position(|a| *a == flag).unwrap();
        bad[at + 1] = value;
        let out_dir = root.join("bad");
        let out_str = out_dir.display().to_string();
        let o = bad.iter().position(|a| *a == "--out").unwrap();
        bad[o + 1] = &out_str;
        let out = run("modbots", &bad, None);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{flag} {value}: {}",
            stderr(&out)
        );
        assert!(
            stderr(&out).contains(says),
            "{flag} {value}: {}",
            stderr(&out)
        );
        assert!(
            !out_dir.exists(),
            "{flag} {value} created {}",
            out_dir.display()
        );
    }
}
