//! `modbots run` end to end, in separate processes: a run is a pure function of its
//! configuration, whatever the thread count or the fitness-cache setting, and a run killed
//! mid-way and resumed stores exactly what an uninterrupted run stores.

use modbots_tests::{binary, run, stderr};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn tmp(name: &str) -> PathBuf {
    modbots_tests::scratch_dir(&format!("run-{name}"))
}

/// One stored individual's columns, in `individuals` order.
type Stored = (
    u64,
    usize,
    String,
    &'static str,
    Option<u64>,
    Option<usize>,
    Option<String>,
    String,
    bool,
);

/// Every stored individual, without wall times: (generation, index, genome, status, fitness
/// bits, parent, mutations, expressed, cached), read through the master's store.
fn individuals(dir: &Path) -> Vec<Stored> {
    let store = modbots_master::RunStore::open_read_only(&dir.join("run.sqlite")).unwrap();
    let rows = store.all_individuals().unwrap();
    store.close().unwrap();
    rows.into_iter()
        .map(|r| {
            let expressed = r.expressed_json();
            (
                r.generation,
                r.index,
                r.genome,
                r.evaluation.status.name(),
                r.evaluation.fitness.map(f64::to_bits),
                r.parent,
                r.mutations,
                expressed,
                r.cached,
            )
        })
        .collect()
}

/// Every stored generation's statistics without wall-clock columns.
fn generations(dir: &Path) -> Vec<Vec<Option<f64>>> {
    let c = rusqlite::Connection::open(dir.join("run.sqlite")).unwrap();
    let mut q = c
        .prepare(
            "SELECT generation, max, mean, median, min, best_so_far, best_so_far_generation, best_so_far_index,
                    mean_genome_modules, mean_expressed_modules, evaluations, cache_hits, failures
             FROM generations ORDER BY generation",
        )
        .unwrap();
    q.query_map([], |r| {
        (0..13)
            .map(|i| r.get::<_, Option<f64>>(i))
            .collect::<Result<Vec<_>, _>>()
    })
    .unwrap()
    .collect::<Result<_, _>>()
    .unwrap()
}

/// Refusals: each exits 2 with a message naming the problem.
#[test]
fn bad_runs_are_refused_clearly() {
    let dir = tmp("refuse");
    for (args, needle) in [
        (vec!["--population", "3"], "smaller than the tournament"),
        (vec!["--controller", "hybrid"], "hybrid"),
        (
            vec!["--workers", "127.0.0.1:1"],
            "cannot connect to worker 127.0.0.1:1",
        ),
    ] {
        let mut a = vec!["run", "--out", dir.to_str().unwrap(), "--generations", "1"];
        a.extend(args);
        let out = run("modbots", &a, None);
        assert_eq!(out.status.code(), Some(2), "{a:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(needle), "{a:?}: {}", stderr(&out));
    }
    let out = run("modbots", &["resume", dir.to_str().unwrap()], None);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("holds no run"), "{}", stderr(&out));
    let _ = std::fs::remove_dir_all(dir);
}

fn run_to_end(dir: &Path, extra: &[&str]) {
    let mut args = vec!["run", "--out", dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = run("modbots", &args, None);
    assert!(out.status.success(), "{}", stderr(&out));
}

const SMALL: [&str; 6] = [
    "--controller",
    "sine",
    "--generations",
    "4",
    "--population",
    "10",
];

#[test]
fn runs_do_not_depend_on_threads_or_the_cache() {
    let (one, two, nocache) = (tmp("one"), tmp("two"), tmp("nocache"));
    run_to_end(&one, &[&SMALL[..], &["--threads", "1"]].concat());
    // The default: two local worker processes over loopback gRPC.
    run_to_end(&two, &SMALL);
    let a = individuals(&one);
    assert_eq!(a.len(), 50);
    assert_eq!(
        a,
        individuals(&two),
        "1 in-process thread and 2 local workers disagree"
    );

    let config = nocache.with_extension("toml");
    std::fs::write(
        &config,
        "controller = \"sine\"\ngenerations = 4\npopulation = 10\nreuse_fitness = false\n",
    )
    .unwrap();
    run_to_end(&nocache, &["--config", config.to_str().unwrap()]);
    let b = individuals(&nocache);
    // Same genomes and fitnesses; only the `cached` flags differ.
    let strip = |v: &[Stored]| {
        v.iter()
            .map(|r| (r.0, r.1, r.2.clone(), r.4))
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&a), strip(&b), "the fitness cache changed a result");
    assert!(
        a.iter().any(|r| r.8),
        "no fitness was ever reused: the cache was not exercised"
    );
    assert!(b.iter().all(|r| !r.8));
    for d in [one, two, nocache] {
        std::fs::remove_dir_all(d).unwrap();
    }
    std::fs::remove_file(config).unwrap();
}

#[test]
fn a_killed_run_resumes_exactly() {
    let (whole, killed) = (tmp("whole"), tmp("killed"));
    let args = [
        "--controller",
        "copy",
        "--generations",
        "8",
        "--population",
        "10",
        "--threads",
        "2",
    ];
    run_to_end(&whole, &args);

    let mut child = Command::new(binary("modbots"))
        .args(["run", "--out", killed.to_str().unwrap()])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Kill it (SIGKILL: no chance to clean up) once generation 3 is committed.
    let reader = BufReader::new(child.stderr.take().unwrap());
    for line in reader.lines() {
        if line.unwrap().starts_with("gen    3/") {
            child.kill().unwrap();
            break;
        }
    }
    child.wait().unwrap();
    let partial = individuals(&killed);
    assert!(
        partial.len() >= 40 && partial.len() < 90,
        "{} individuals stored before the kill",
        partial.len()
    );

    // `run` again refuses and names `resume`; `resume` finishes it, identical to the whole run.
    let again = run(
        "modbots",
        &[&["run", "--out", killed.to_str().unwrap()][..], &args].concat(),
        None,
    );
    assert_eq!(again.status.code(), Some(2));
    assert!(
        stderr(&again).contains("unfinished") && stderr(&again).contains("modbots resume"),
        "{}",
        stderr(&again)
    );
    let out = run("modbots", &["resume", killed.to_str().unwrap()], None);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("resumed after generation"),
        "{}",
        stderr(&out)
    );
    assert_eq!(
        individuals(&killed),
        individuals(&whole),
        "the resumed run differs"
    );
    assert_eq!(
        generations(&killed),
        generations(&whole),
        "the resumed run's statistics differ"
    );

    // The register beside the run directories lists the run with its outcome.
    let register =
        rusqlite::Connection::open(killed.parent().unwrap().join("index.sqlite")).unwrap();
    let (outcome, last): (String, i64) = register
        .query_row(
            "SELECT outcome, last_generation FROM runs WHERE dir LIKE '%' || ?1",
            [killed.file_name().unwrap().to_str().unwrap()],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert_eq!((outcome.as_str(), last), ("finished", 8));

    // Resuming a finished run says so, exits 0 and changes nothing.
    let done = run("modbots", &["resume", killed.to_str().unwrap()], None);
    assert!(
        done.status.success() && stderr(&done).contains("already finished"),
        "{}",
        stderr(&done)
    );

    // A different run in the same directory is refused, and nothing is lost.
    let bad = run(
        "modbots",
        &[
            "run",
            "--out",
            killed.to_str().unwrap(),
            "--controller",
            "sine",
            "--generations",
            "8",
        ],
        None,
    );
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("different run"), "{}", stderr(&bad));
    assert_eq!(individuals(&killed), individuals(&whole));
    for d in [whole, killed] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// SIGUSR1 (Slurm's pre-walltime signal) or SIGTERM stops a run cleanly: exit status 3, the
/// store closed and marked `interrupted`, the register saying so; `resume` then finishes it,
/// identical to an uninterrupted run.
#[test]
fn a_signalled_run_stops_cleanly_and_resumes_exactly() {
    let whole = tmp("signal-whole");
    let args = [
        "--controller",
        "sine",
        "--generations",
        "8",
        "--population",
        "10",
    ];
    run_to_end(&whole, &args);
    for (signal, evaluators) in [("-USR1", &[][..]), ("-TERM", &["--threads", "2"][..])] {
        let stopped = tmp(&format!("signal{signal}"));
        let mut child = Command::new(binary("modbots"))
            .args(["run", "--out", stopped.to_str().unwrap()])
            .args(args)
            .args(evaluators)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut reader = BufReader::new(child.stderr.take().unwrap());
        let mut text = String::new();
        loop {
            let mut line = String::new();
            assert!(
                reader.read_line(&mut line).unwrap() > 0,
                "the run ended early: {text}"
            );
            text.push_str(&line);
            if line.starts_with("gen    2/") {
                let pid = child.id().to_string();
                assert!(
                    Command::new("kill")
                        .args([signal, &pid])
                        .status()
                        .unwrap()
                        .success()
                );
                break;
            }
        }
        let mut rest = String::new();
        std::io::Read::read_to_string(&mut reader, &mut rest).unwrap();
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(3), "{signal}: {text}{rest}");
        assert!(rest.contains("modbots resume"), "{rest}");
        // Closed cleanly: no write-ahead log left, and the outcome recorded.
        assert!(!stopped.join("run.sqlite-wal").exists());
        let c = rusqlite::Connection::open(stopped.join("run.sqlite")).unwrap();
        let outcome: String = c
            .query_row("SELECT value FROM meta WHERE key = 'outcome'", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(outcome, "interrupted");
        drop(c);
        let partial = individuals(&stopped);
        assert!(
            partial.len() >= 30 && partial.len() < 90,
            "{}",
            partial.len()
        );
        assert_eq!(partial[..], individuals(&whole)[..partial.len()]);

        let out = run("modbots", &["resume", stopped.to_str().unwrap()], None);
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(
            individuals(&stopped),
            individuals(&whole),
            "{signal}: the resumed run differs"
        );
        assert_eq!(generations(&stopped), generations(&whole));
        std::fs::remove_dir_all(stopped).unwrap();
    }
    std::fs::remove_dir_all(whole).unwrap();
}
