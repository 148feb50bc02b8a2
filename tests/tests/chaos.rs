//! Chaos, the process faults: one seeded scenario of faults at random times over 8 experiments
//! of all four controllers, on `modbots serve` with workers that join it. Workers are killed
//! (SIGKILL), stopped and continued (SIGSTOP, SIGCONT) and started; the master is killed
//! (SIGKILL) and restarted on the same data directory and port. Every kind happens at least once.
//!
//! After the scenario:
//! * every experiment has finished, and its stored individuals are bit-identical to the same
//!   experiment run undisturbed by `modbots run` (the baselines run in this test);
//! * `PRAGMA integrity_check` said `ok` for every SQLite file after every kill of the master;
//! * no log of the service shows a panic.
//!
//! `MODBOTS_CHAOS_SEED` replays another schedule (default 1); a failure names its seed and the
//! faults injected so far.

use modbots_common::rng::{Rng, Stream};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use modbots_tests::{
    ServiceProcess, WorkerProcess, free_port, run, scratch_dir, stderr, stored_results,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const CONTROLLERS: [&str; 4] = ["sine", "centralized", "decentralized", "copy"];
/// The longest a scenario may take before the test fails.
const DEADLINE: Duration = Duration::from_secs(300);

fn specs() -> Vec<String> {
    CONTROLLERS
        .iter()
        .flat_map(|c| {
            (1..=2).map(move |seed| {
                format!("controller = \"{c}\"\nseed = {seed}\npopulation = 10\ngenerations = 8\n")
            })
        })
        .collect()
}

/// Runs `spec` alone, undisturbed, into `dir`.
fn baseline(spec: &str, dir: &Path) {
    let file = dir.with_extension("toml");
    std::fs::write(&file, spec).unwrap();
    let out = run(
        "modbots",
        &[
            "run",
            "--config",
            file.to_str().unwrap(),
            "--threads",
            "2",
            "--out",
            dir.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

/// Every SQLite file under `dir` passes `PRAGMA integrity_check`.
fn integrity(dir: &Path, context: &str) {
    let mut files = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                todo.push(path);
            } else if path.extension().is_some_and(|e| e == "sqlite") {
                files.push(path);
            }
        }
    }
    assert!(
        !files.is_empty(),
        "{context}: no store under {}",
        dir.display()
    );
    for file in files {
        let conn = rusqlite::Connection::open(&file).unwrap();
        let verdict: String = conn
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        assert_eq!(verdict, "ok", "{context}: {}", file.display());
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// The experiments by request id, and whether all have finished; `None` while the service
/// cannot be reached.
fn states(rt: &tokio::runtime::Runtime, address: &str) -> Option<Vec<pb::ExperimentStatus>> {
    rt.block_on(async {
        let mut c = ExperimentsClient::connect(format!("http://{address}"))
            .await
            .ok()?;
        let list = tokio::time::timeout(Duration::from_secs(5), c.list(pb::ListRequest {}))
            .await
            .ok()?
            .ok()?;
        Some(list.into_inner().experiments)
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    KillWorker,
    StopWorker,
    NewWorker,
    KillMaster,
}

#[test]
fn a_seeded_scenario_of_kills_stops_joins_and_master_restarts_loses_nothing() {
    let seed: u64 = std::env::var("MODBOTS_CHAOS_SEED")
        .ok()
        .map_or(1, |s| s.parse().expect("MODBOTS_CHAOS_SEED is a number"));
    let root = scratch_dir("chaos");
    std::fs::create_dir_all(&root).unwrap();
    let specs = specs();
    let baselines: Vec<PathBuf> = (0..specs.len())
        .map(|k| root.join(format!("baseline-{k}")))
        .collect();
    for (spec, dir) in specs.iter().zip(&baselines) {
        baseline(spec, dir);
    }

    let data = root.join("data");
    let address = format!("127.0.0.1:{}", free_port());
    let serve =
        |data: &Path| ServiceProcess::start_at(data, &address, &["--local-workers", "0"], None);
    let join = || WorkerProcess::start_with(&["--threads", "1", "--master", &address], None);
    let mut service = Some(serve(&data));
    let mut logs = String::new();
    let mut workers: Vec<WorkerProcess> = (0..2).map(|_| join()).collect();
    let rt = runtime();
    rt.block_on(async {
        let mut c = ExperimentsClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        for (k, spec) in specs.iter().enumerate() {
            let reply = c
                .submit(pb::SubmitRequest {
                    request_id: format!("chaos-{k}"),
                    config_toml: spec.clone(),
                    name: format!("chaos {k}"),
                    weight: 1,
                })
                .await
                .unwrap();
            assert!(reply.into_inner().created);
        }
    });

    // The schedule: every kind of fault once, in a seeded order, then seeded ones at random.
    let mut rng = Rng::new(
        seed,
        Stream::Mutation {
            generation: 17,
            individual: 0,
        },
    );
    let mut first = vec![
        Fault::KillWorker,
        Fault::StopWorker,
        Fault::NewWorker,
        Fault::KillMaster,
    ];
    rng.shuffle(&mut first);
    let mut injected: Vec<Fault> = Vec::new();
    // Stopped workers (by index into `workers`) and when they continue.
    let mut stopped: Vec<(usize, Instant)> = Vec::new();
    let started = Instant::now();
    let finished = |states: &[pb::ExperimentStatus]| {
        states.len() == specs.len()
            && states
                .iter()
                .all(|e| e.state == pb::ExperimentState::Finished as i32)
    };
    loop {
        if states(&rt, &address).is_some_and(|s| finished(&s)) && injected.len() >= first.len() {
            break;
        }
        assert!(
            started.elapsed() < DEADLINE,
            "seed {seed}: the experiments did not finish; faults so far {injected:?}"
        );
        std::thread::sleep(Duration::from_millis(300 + rng.below(1200) as u64));
        let now = Instant::now();
        stopped.retain(|&(w, at)| {
            if at <= now {
                workers[w].signal("-CONT");
                false
            } else {
                true
            }
        });
        let fault = if injected.len() < first.len() {
            first[injected.len()]
        } else {
            *rng.pick(&[
                Fault::KillWorker,
                Fault::StopWorker,
                Fault::NewWorker,
                Fault::NewWorker,
                Fault::KillMaster,
            ])
        };
        let running: Vec<usize> = (0..workers.len())
            .filter(|w| !stopped.iter().any(|s| s.0 == *w))
            .collect();
        match fault {
            // Always keep one worker that is neither stopped nor about to be killed.
            Fault::KillWorker if running.len() > 1 => {
                let w = running[rng.below(running.len())];
                workers[w].kill();
                workers.remove(w);
                for s in &mut stopped {
                    if s.0 > w {
                        s.0 -= 1;
                    }
                }
            }
            Fault::StopWorker if running.len() > 1 => {
                let w = running[rng.below(running.len())];
                workers[w].signal("-STOP");
                let pause = Duration::from_millis(500 + rng.below(2500) as u64);
                stopped.push((w, now + pause));
            }
            Fault::NewWorker if workers.len() < 5 => workers.push(join()),
            Fault::KillMaster
                if injected.iter().filter(|f| **f == Fault::KillMaster).count() < 3 =>
            {
                logs += &service.take().expect("the service runs").kill();
                integrity(&data, &format!("seed {seed}, after master kill"));
                service = Some(serve(&data));
            }
            // Not possible now (too few workers, or enough of it): the kind is tried later.
            _ if injected.len() < first.len() => {
                workers.push(join());
                continue;
            }
            _ => continue,
        }
        injected.push(fault);
    }
    for (w, _) in stopped.drain(..) {
        workers[w].signal("-CONT");
    }

    let experiments = states(&rt, &address).expect("the service answers");
    for e in &experiments {
        let k: usize = e.request_id.trim_start_matches("chaos-").parse().unwrap();
        let got = stored_results(&data.join("runs").join(&e.id));
        assert!(
            got == stored_results(&baselines[k]),
            "seed {seed}: experiment {k} ({}) differs from its undisturbed run; faults {injected:?}",
            e.controller
        );
    }
    let service = service.take().expect("the service runs");
    logs += &service.log();
    assert!(service.terminate().success());
    assert!(!logs.contains("panicked"), "seed {seed}: {logs}");
    eprintln!(
        "seed {seed}: {} faults in {:.0?} ({} worker kills, {} stops, {} joins, {} master kills)",
        injected.len(),
        started.elapsed(),
        injected.iter().filter(|f| **f == Fault::KillWorker).count(),
        injected.iter().filter(|f| **f == Fault::StopWorker).count(),
        injected.iter().filter(|f| **f == Fault::NewWorker).count(),
        injected.iter().filter(|f| **f == Fault::KillMaster).count(),
    );
}
