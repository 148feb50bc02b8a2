//! `deploy/slurm/modbots.sbatch` on a real Slurm cluster (`deploy/slurm/local-cluster.sh start`
//! makes one on this machine; CI does): a job runs an experiment to the end with results
//! identical to a local run, and a job stopped by the pre-walltime signal (USR1, delivered with
//! `scancel --signal=USR1 --batch`, and by a real one-minute time limit) checkpoints, exits 3,
//! and a resubmission finishes it, identical to an uninterrupted run; a job array of
//! workers joins a running `modbots serve`; and a campaign on the service as a Slurm job
//! (`service.sbatch`) survives the end of the service's allocation: the resubmitted service
//! resumes every experiment, on a new address that the workers follow.
//!
//! They need a Slurm cluster, so they are ignored by default; `cargo test -- --include-ignored`
//! runs them (CI does), and then a missing cluster is a failure.

use modbots_tests::{binary, run, scratch_dir, stderr, stored_results};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The cluster is one small node: the tests take turns, so that no job waits behind another
/// test's (a pending job would eat into its test's time limits).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Why these tests are ignored unless asked for.
const NEEDS: &str = "needs a Slurm cluster (deploy/slurm/local-cluster.sh install && deploy/slurm/local-cluster.sh start)";

/// Waits for the turn and checks that a Slurm cluster answers (a failure if not: the tests only
/// run when asked for). Holds the turn until the returned guard is dropped.
fn slurm() -> std::sync::MutexGuard<'static, ()> {
    let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Any state of a node that answers (idle, or still completing a previous test's job).
    let up = Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .is_ok_and(|o| {
            let states = String::from_utf8_lossy(&o.stdout).to_string();
            o.status.success()
                && ["idle", "mix", "alloc", "completing"]
                    .iter()
                    .any(|s| states.contains(s))
        });
    assert!(up, "no Slurm node answers: this test {NEEDS}");
    turn
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/modbots.sbatch")
}

/// Submits the script for the sine experiment in `dir` and returns the job id.
fn submit(dir: &Path, generations: u32, wait: bool) -> (String, std::process::Output) {
    submit_with(dir, generations, wait, &["--time=20"])
}

/// [`submit`] with more sbatch options (they override the script's `#SBATCH` lines).
fn submit_with(
    dir: &Path,
    generations: u32,
    wait: bool,
    options: &[&str],
) -> (String, std::process::Output) {
    let bin = binary("modbots");
    let bin_dir = bin.parent().unwrap();
    let export = format!(
        "ALL,MODBOTS_BIN={},RUN_DIR={},CONTROLLER=sine,SEED=5,GENERATIONS={generations},POPULATION=6,MODBOTS_PORT={}",
        bin_dir.display(),
        dir.display(),
        // A port the system has just handed out and nobody holds: no fixed port.
        modbots_tests::free_port()
    );
    let mut args = vec![
        "--parsable".to_string(),
        "--nodes=1".into(),
        "--cpus-per-task=2".into(),
        format!("--output={}", dir.with_extension("out").display()),
        format!("--export={export}"),
    ];
    args.extend(options.iter().map(|o| o.to_string()));
    if wait {
        args.push("--wait".into());
    }
    args.push(script().display().to_string());
    let out = Command::new("sbatch").args(&args).output().expect("sbatch");
    let id = String::from_utf8_lossy(&out.stdout)
        .trim()
        .split(';')
        .next()
        .unwrap_or("")
        .to_string();
    (id, out)
}

fn job_output(dir: &Path) -> String {
    std::fs::read_to_string(dir.with_extension("out")).unwrap_or_default()
}

/// The same experiment run locally, as the reference.
fn reference(name: &str, generations: u32) -> PathBuf {
    local_run(name, "sine", 5, generations)
}

/// A local run of `controller` with `seed`, population 6 and `generations`, on 2 threads.
fn local_run(name: &str, controller: &str, seed: u64, generations: u32) -> PathBuf {
    let dir = scratch_dir(name);
    let (seed, generations) = (seed.to_string(), generations.to_string());
    let out = run(
        "modbots",
        &[
            "run",
            "--controller",
            controller,
            "--seed",
            &seed,
            "--generations",
            &generations,
            "--population",
            "6",
            "--threads",
            "2",
            "--out",
            dir.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    dir
}

fn committed_generations(dir: &Path) -> i64 {
    let Ok(c) = rusqlite::Connection::open_with_flags(
        dir.join("run.sqlite"),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    ) else {
        return 0;
    };
    c.query_row("SELECT count(*) FROM generations", [], |r| r.get(0))
        .unwrap_or(0)
}

/// The states a Slurm job ends in.
const ENDED: [&str; 10] = [
    "COMPLETED",
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "NODE_FAIL",
    "PREEMPTED",
    "OUT_OF_MEMORY",
    "BOOT_FAIL",
    "DEADLINE",
    "SPECIAL_EXIT",
];

fn job_state(id: &str) -> (String, String) {
    let out = Command::new("scontrol")
        .args(["show", "job", id])
        .output()
        .expect("scontrol");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let field = |key: &str| {
        text.split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .unwrap_or("")
            .to_string()
    };
    (field("JobState="), field("ExitCode="))
}

/// Waits for job `id` to end, within `limit` of `started`, and checks that it stopped as the
/// pre-walltime signal makes it: exit 3, and the output says to resubmit.
fn expect_stopped(id: &str, dir: &Path, started: Instant, limit: Duration) {
    loop {
        let (state, code) = job_state(id);
        // Wait through every passing state (PENDING, RUNNING, SIGNALING at the time limit,
        // COMPLETING, ...) until one a job ends in.
        if ENDED.contains(&state.as_str()) {
            assert_eq!(code, "3:0", "job {id} ended {state}: {}", job_output(dir));
            break;
        }
        assert!(started.elapsed() < limit, "job {id} did not stop");
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        job_output(dir).contains("submit the same command again"),
        "{}",
        job_output(dir)
    );
}

#[test]
#[ignore = "needs a Slurm cluster (deploy/slurm/local-cluster.sh start)"]
fn a_slurm_job_runs_an_experiment_identical_to_a_local_run() {
    let _turn = slurm();
    let dir = scratch_dir("slurm-whole");
    let (id, out) = submit(&dir, 3, true);
    assert!(
        out.status.success(),
        "job {id}: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        job_output(&dir)
    );
    assert!(
        job_output(&dir).contains("finished"),
        "{}",
        job_output(&dir)
    );
    let local = reference("slurm-whole-local", 3);
    assert_eq!(stored_results(&dir).len(), 24);
    assert_eq!(stored_results(&dir), stored_results(&local));
}

#[test]
#[ignore = "needs a Slurm cluster (deploy/slurm/local-cluster.sh start)"]
fn a_slurm_job_stopped_before_the_walltime_resumes_identically() {
    let _turn = slurm();
    let dir = scratch_dir("slurm-stopped");
    let generations = 40;
    let (id, out) = submit(&dir, generations, false);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Once generation 2 is committed (the job's output says so: the store itself is locked
    // while the run writes), deliver the pre-walltime signal to the batch shell.
    let started = Instant::now();
    while !job_output(&dir).contains("gen    2/") {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the job stored nothing: {}",
            job_output(&dir)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let signal = Command::new("scancel")
        .args(["--signal=USR1", "--batch", &id])
        .status()
        .unwrap();
    assert!(signal.success());
    expect_stopped(&id, &dir, started, Duration::from_secs(300));
    let stored = committed_generations(&dir);
    assert!(
        stored >= 2 && stored < i64::from(generations) + 1,
        "{stored} generations"
    );

    // The same submission again resumes and finishes; identical to an uninterrupted run.
    let (id, out) = submit(&dir, generations, true);
    assert!(out.status.success(), "job {id}: {}", job_output(&dir));
    assert!(
        job_output(&dir).contains("resuming"),
        "{}",
        job_output(&dir)
    );
    let local = reference("slurm-stopped-local", generations);
    assert_eq!(stored_results(&dir), stored_results(&local));
}

#[test]
#[ignore = "needs a Slurm cluster (deploy/slurm/local-cluster.sh start)"]
fn a_slurm_worker_array_joins_a_running_service() {
    use modbots_tests::ServiceProcess;
    let _turn = slurm();
    let root = scratch_dir("slurm-workers");
    let token = "slurm-workers-token-0123456789";
    let service = ServiceProcess::start(&root.join("data"), &["--local-workers", "0"], Some(token));
    let bin = binary("modbots");
    let out = Command::new("sbatch")
        .args([
            "--parsable",
            "--array=0-1",
            "--cpus-per-task=1",
            "--time=20",
            &format!("--output={}/worker-%a.out", root.display()),
            &format!(
                "--export=ALL,MODBOTS_MASTER={},MODBOTS_TOKEN={token},MODBOTS_BIN={}",
                service.address,
                bin.parent().unwrap().display()
            ),
        ])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/workers.sbatch"))
        .output()
        .expect("sbatch");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let job = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let deadline = Instant::now() + Duration::from_secs(120);
    while service.log().matches(" joined (").count() < 2 {
        assert!(
            Instant::now() < deadline,
            "the array's workers did not join:\n{}",
            service.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    let spec = root.join("exp.toml");
    std::fs::write(
        &spec,
        "controller = \"sine\"\nseed = 5\npopulation = 6\ngenerations = 3\n",
    )
    .unwrap();
    let cli = |args: &[&str]| {
        Command::new(&bin)
            .args(args)
            .args(["--server", &service.address])
            .env("MODBOTS_TOKEN", token)
            .output()
            .unwrap()
    };
    let submitted = cli(&["submit", spec.to_str().unwrap()]);
    assert!(submitted.status.success(), "{}", stderr(&submitted));
    let id = String::from_utf8_lossy(&submitted.stdout)
        .trim()
        .to_string();
    let watched = cli(&["watch", &id]);
    assert!(watched.status.success(), "{}", stderr(&watched));
    assert_eq!(
        stored_results(&root.join("data").join("runs").join(&id)),
        stored_results(&reference("slurm-workers-reference", 3)),
        "the experiment on the array's workers differs from a local run"
    );

    // Ending the array: the master notices the missing heartbeats and drops both workers.
    Command::new("scancel").arg(&job).status().unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while service
        .log()
        .matches("stopped heartbeating; dropped")
        .count()
        < 2
    {
        assert!(
            Instant::now() < deadline,
            "workers not dropped:\n{}",
            service.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(service.terminate().success());
}

#[test]
#[ignore = "needs a Slurm cluster (deploy/slurm/local-cluster.sh start)"]
fn a_slurm_job_that_reaches_its_time_limit_stops_cleanly_and_resumes_identically() {
    let _turn = slurm();
    let dir = scratch_dir("slurm-walltime");
    // A run (about 80 s) longer than the job's one minute. Slurm signals the batch shell 45 s
    // before the limit, give or take its timer's resolution (about 30 s here, so at 15-45 s).
    let generations = 800;
    let (id, out) = submit_with(
        &dir,
        generations,
        false,
        &["--time=1", "--signal=B:USR1@45"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let started = Instant::now();
    expect_stopped(&id, &dir, started, Duration::from_secs(240));
    assert!(committed_generations(&dir) < i64::from(generations) + 1);

    // Resubmitted without the short limit, it finishes, identical to an uninterrupted run.
    let (id, out) = submit(&dir, generations, true);
    assert!(out.status.success(), "job {id}: {}", job_output(&dir));
    let local = reference("slurm-walltime-local", generations);
    assert_eq!(stored_results(&dir), stored_results(&local));
}

/// Submits `script` (under `deploy/slurm/`) with `options`; returns the job id.
fn sbatch(script: &str, options: &[String]) -> String {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(options)
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../deploy/slurm")
                .join(script),
        )
        .output()
        .expect("sbatch");
    assert!(
        out.status.success(),
        "sbatch {script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .trim()
        .split(';')
        .next()
        .unwrap()
        .to_string()
}

/// Waits (up to `limit`) until `done` holds, with `what` in the failure.
fn wait_until(limit: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !done() {
        assert!(Instant::now() < deadline, "{what}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

#[test]
#[ignore = "needs a Slurm cluster (deploy/slurm/local-cluster.sh start)"]
fn a_campaign_service_resubmitted_after_its_allocation_resumes_and_its_workers_follow() {
    let _turn = slurm();
    let root = scratch_dir("slurm-campaign");
    let data = root.join("data");
    // Slurm writes the jobs' output files there.
    std::fs::create_dir_all(&root).unwrap();
    let token = "slurm-campaign-token-0123456789";
    let bin = binary("modbots");
    let bin_dir = bin.parent().unwrap().display().to_string();
    let service = |n: u32| {
        let port = modbots_tests::free_port();
        let id = sbatch(
            "service.sbatch",
            &[
                "--cpus-per-task=1".into(),
                "--mem=1G".into(),
                "--time=20".into(),
                format!("--output={}/service-{n}.out", root.display()),
                format!(
                    "--export=ALL,MODBOTS_DATA={},MODBOTS_TOKEN={token},MODBOTS_BIN={bin_dir},MODBOTS_PORT={port}",
                    data.display()
                ),
            ],
        );
        let address_file = data.join("service.address");
        wait_until(
            Duration::from_secs(120),
            "the service did not publish its address",
            || {
                std::fs::read_to_string(&address_file)
                    .is_ok_and(|a| a.trim().ends_with(&format!(":{port}")))
            },
        );
        (
            id,
            std::fs::read_to_string(&address_file)
                .unwrap()
                .trim()
                .to_string(),
        )
    };
    let cli = |address: &str, args: &[&str]| {
        Command::new(&bin)
            .args(args)
            .args(["--server", address])
            .env("MODBOTS_TOKEN", token)
            .output()
            .unwrap()
    };
    let list = |address: &str| -> Vec<serde_json::Value> {
        let out = cli(address, &["list", "--json"]);
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    };

    let (first, address) = service(1);
    let workers = sbatch(
        "workers.sbatch",
        &[
            "--array=0-0".into(),
            "--cpus-per-task=1".into(),
            "--time=20".into(),
            format!("--output={}/worker-%a.out", root.display()),
            format!(
                "--export=ALL,MODBOTS_MASTER_FILE={}/service.address,MODBOTS_FOLLOW_SECONDS=1,MODBOTS_TOKEN={token},MODBOTS_BIN={bin_dir}",
                data.display()
            ),
        ],
    );
    // The campaign: the four controllers × 1 seed, small.
    let submitted =
        Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/submit-paper.sh"))
            .arg("1")
            .env("MODBOTS_SERVER", &address)
            .env("MODBOTS_TOKEN", token)
            .env("MODBOTS_BIN", &bin_dir)
            .env("POPULATION", "6")
            .env("GENERATIONS", "8")
            .output()
            .unwrap();
    assert!(submitted.status.success(), "{}", stderr(&submitted));

    // The allocation ends once some generations are committed: the service pauses everything.
    wait_until(
        Duration::from_secs(120),
        "no generation was committed",
        || {
            list(&address)
                .iter()
                .any(|e| e["generation"].as_u64().is_some_and(|g| g >= 1))
        },
    );
    Command::new("scancel")
        .args(["--signal=USR1", "--batch", &first])
        .status()
        .unwrap();
    wait_until(
        Duration::from_secs(120),
        "the first service job did not end",
        || job_state(&first).0 == "COMPLETED",
    );
    let paused = std::fs::read_to_string(data.join("serve.log")).unwrap();
    assert!(paused.contains("paused for shutdown"), "{paused}");

    // A new allocation: another port, and the workers move to it.
    let (second, address) = service(2);
    let ids: Vec<String> = list(&address)
        .iter()
        .map(|e| e["id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(ids.len(), 4, "the four experiments are still there");
    for id in &ids {
        let watched = cli(&address, &["watch", id]);
        assert!(watched.status.success(), "{id}: {}", stderr(&watched));
    }
    let log = std::fs::read_to_string(root.join("worker-0.out")).unwrap_or_default();
    assert!(log.contains("the service moved to"), "{log}");
    for e in list(&address) {
        let (controller, id) = (e["controller"].as_str().unwrap(), e["id"].as_str().unwrap());
        let local = local_run(&format!("slurm-campaign-{controller}"), controller, 1, 8);
        assert!(
            stored_results(&data.join("runs").join(id)) == stored_results(&local),
            "{controller}: the campaign's run differs from an uninterrupted local run"
        );
    }
    Command::new("scancel").arg(&workers).status().unwrap();
    Command::new("scancel")
        .args(["--signal=USR1", "--batch", &second])
        .status()
        .unwrap();
    wait_until(
        Duration::from_secs(120),
        "the second service job did not end",
        || job_state(&second).0 == "COMPLETED",
    );
}
