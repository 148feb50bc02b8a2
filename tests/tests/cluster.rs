//! `modbots bench-cluster`: a campaign on `modbots serve` with simulated workers. Its results do
//! not depend on the cluster (slots, a slow worker, completion order), and its report keeps
//! to what it can be: the makespan is never below its bounds, and every individual evaluated
//! was a job run.

use modbots_tests::{run, scratch_dir, stderr, stdout, stored_results};
use std::path::Path;

/// A stored run to draw episode lengths from (a small decentralized run).
const LENGTHS: &str = "golden/schema1/runs/decentralized-seed3";

fn lengths() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(LENGTHS)
        .display()
        .to_string()
}

/// Runs the benchmark with `args` on top of a small campaign kept in `scratch`; its report.
fn bench(scratch: &Path, args: &[&str]) -> serde_json::Value {
    let scratch_arg = scratch.display().to_string();
    let lengths = lengths();
    let mut all = vec![
        "bench-cluster",
        "--lengths-from",
        &lengths,
        "--experiments",
        "8",
        "--population",
        "10",
        "--generations",
        "3",
        "--mean-ms",
        "5",
        "--keep",
        "--scratch",
        &scratch_arg,
    ];
    all.extend_from_slice(args);
    let out = run("modbots", &all, None);
    assert!(
        out.status.success(),
        "bench-cluster failed: {}",
        stderr(&out)
    );
    serde_json::from_str(&stdout(&out)).expect("a JSON report")
}

fn number(report: &serde_json::Value, key: &str) -> f64 {
    report[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no {key} in {report}"))
}

/// Checks what holds of every report.
fn check(report: &serde_json::Value) {
    let makespan = number(report, "makespan_s");
    let submitted = number(report, "submitted_s");
    assert!(submitted > 0.0 && submitted <= makespan, "{report}");
    assert!(makespan >= number(report, "work_bound_s"), "{report}");
    assert!(makespan >= number(report, "chain_bound_s"), "{report}");
    assert!(
        number(report, "jobs_run") >= number(report, "individuals_evaluated"),
        "{report}"
    );
    // Every individual of generation 0 is evaluated at least.
    assert!(number(report, "individuals_evaluated") >= 80.0, "{report}");
    let (busy, useful) = (
        number(report, "utilization"),
        number(report, "useful_utilization"),
    );
    // Busy time is summed in whole nanoseconds, the useful work in seconds: equal up to that.
    assert!(
        useful > 0.0 && useful <= busy + 1e-6 && busy <= 1.0,
        "{report}"
    );
    assert!(number(report, "master_cpu_s") > 0.0, "{report}");
    assert!(number(report, "master_peak_mib") > 1.0, "{report}");
    // The master's CPU splits into its runtime's threads' and the rest. The rest is mostly
    // the experiments' threads, which breed and store every genome: about 0.1 s here. (The
    // runtime's part, a few clock ticks in a campaign this small, may round to none.)
    let (runtime, rest) = (
        number(report, "master_runtime_cpu_s"),
        number(report, "master_experiments_cpu_s"),
    );
    assert!(runtime >= 0.0 && rest > 0.0, "{report}");
    assert!(
        (runtime + rest - number(report, "master_cpu_s")).abs() < 1e-9,
        "{report}"
    );
    // The timeline covers the makespan second by second, each second at most every slot
    // busy, and sums to the busy time (straggler copies that sleep on past the makespan
    // aside).
    let timeline: Vec<f64> = report["utilization_by_second"]
        .as_array()
        .unwrap_or_else(|| panic!("no utilization_by_second in {report}"))
        .iter()
        .map(|v| v.as_f64().expect("a number"))
        .collect();
    assert!(timeline.len() <= makespan.ceil() as usize, "{report}");
    assert!(
        timeline.iter().all(|&u| (0.0..=1.0 + 1e-9).contains(&u)),
        "{report}"
    );
    assert!(
        timeline.iter().sum::<f64>() <= busy * makespan + 1e-6,
        "{report}"
    );
    assert!(
        timeline.iter().sum::<f64>() >= 0.5 * busy * makespan,
        "{report}"
    );
    // Every job's result came back in some reply, a reply carrying at least one.
    let (jobs, replies) = (number(report, "jobs_run"), number(report, "replies"));
    assert!(replies >= 1.0 && replies <= jobs, "{report}");
    assert!(
        (number(report, "results_per_reply") - jobs / replies).abs() < 1e-9,
        "{report}"
    );
}

/// The same campaign on 12 slots and on 4 slots of which half are three times slower, the
/// second with at most 3 of its 8 experiments running at once: every experiment's stored
/// individuals are the same, bit for bit.
#[test]
fn a_simulated_campaign_s_results_do_not_depend_on_the_cluster() {
    let (a, b) = (scratch_dir("cluster-a"), scratch_dir("cluster-b"));
    let wide = bench(&a, &["--workers", "4", "--threads", "3"]);
    let narrow = bench(
        &b,
        &[
            "--workers",
            "2",
            "--threads",
            "2",
            "--slow-every",
            "2",
            "--slow-factor",
            "3",
            "--max-running",
            "3",
        ],
    );
    check(&wide);
    check(&narrow);
    assert_eq!(wide["slots"], 12);
    assert_eq!(
        (narrow["slots"].as_u64(), narrow["slow_workers"].as_u64()),
        (Some(4), Some(1))
    );
    assert_eq!(
        (wide["max_running"].clone(), narrow["max_running"].as_u64()),
        (serde_json::Value::Null, Some(3))
    );
    assert_eq!(
        wide["individuals_evaluated"], narrow["individuals_evaluated"],
        "the same individuals were evaluated"
    );
    // The narrow service ran at most 3 at once: its log, in order, never has more experiments
    // started and not yet finished.
    let log = std::fs::read_to_string(b.join("service/serve.log")).unwrap();
    let (mut running, mut most, mut started) = (0i32, 0, 0);
    for line in log.lines() {
        if line.contains("experiment started") {
            running += 1;
            started += 1;
            most = most.max(running);
        } else if line.contains("experiment finished") {
            running -= 1;
        }
    }
    assert_eq!(started, 8, "{log}");
    assert!(
        most <= 3,
        "{most} experiments ran at once under --max-running 3: {log}"
    );
    for k in 1..=8 {
        let id = format!("exp-{k:04}");
        let run = |scratch: &Path| stored_results(&scratch.join("service/runs").join(&id));
        let (x, y) = (run(&a), run(&b));
        assert_eq!(x.len(), 40, "{id}: 4 generations of 10");
        assert!(
            x == y,
            "{id}: the stored individuals differ between the two clusters"
        );
    }
}

/// A lengths source that is not a run, a mean that is not positive, an admission limit of 0,
/// and a scratch directory already used, are refused with a message naming them.
#[test]
fn bench_cluster_refuses_bad_input_by_name() {
    let missing = scratch_dir("cluster-no-run");
    let out = run(
        "modbots",
        &[
            "bench-cluster",
            "--lengths-from",
            &missing.display().to_string(),
        ],
        None,
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("is not a run directory"),
        "{}",
        stderr(&out)
    );
    let out = run(
        "modbots",
        &[
            "bench-cluster",
            "--lengths-from",
            &lengths(),
            "--mean-ms",
            "0",
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("--mean-ms must be a positive"),
        "{}",
        stderr(&out)
    );
    let out = run(
        "modbots",
        &[
            "bench-cluster",
            "--lengths-from",
            &lengths(),
            "--max-running",
            "0",
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--max-running"), "{}", stderr(&out));
    let used = scratch_dir("cluster-used");
    std::fs::create_dir_all(used.join("service")).unwrap();
    let out = run(
        "modbots",
        &[
            "bench-cluster",
            "--lengths-from",
            &lengths(),
            "--scratch",
            &used.display().to_string(),
        ],
        None,
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("already holds a service's data"),
        "{}",
        stderr(&out)
    );
}
