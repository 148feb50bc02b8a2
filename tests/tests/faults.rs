//! Faulty workers beside a good one: a worker that answers garbage is quarantined, one that
//! hangs is timed out (or its jobs are re-issued as stragglers); their jobs are re-dispatched, and
//! the stored results equal a local run's.
//! Genomes that trip the health guard are stored `failed` with their reason, and the run ends.

use modbots_proto::pb;
use modbots_proto::pb::evaluator_server::Evaluator;
use modbots_tests::{WorkerProcess, run, scratch_dir, stderr};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

/// A garbage answer to `job`: an OK status but no fitness.
fn garbage(job: &pb::EvalJob) -> pb::EvalResult {
    pb::EvalResult {
        job_id: job.job_id.clone(),
        status: pb::EvalStatus::Ok as i32,
        fitness: None,
        ..Default::default()
    }
}

#[derive(Clone, Copy)]
enum Fault {
    /// Answers every job with an OK status but no fitness.
    Garbage,
    /// Accepts jobs and never answers.
    Hang,
    /// Reports the wire revision of a worker built before networks travelled as columns.
    OldWire,
    /// Reports another model version.
    OtherModel,
}

#[tonic::async_trait]
impl Evaluator for FakeWorker {
    type EvaluateStream = ReceiverStream<Result<pb::EvalResult, Status>>;
    type EvaluateStreamStream = ReceiverStream<Result<pb::EvaluateReply, Status>>;

    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<Self::EvaluateStream>, Status> {
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let jobs = request.into_inner().jobs;
        let fault = self.0;
        tokio::spawn(async move {
            for job in jobs {
                match fault {
                    Fault::Garbage => {
                        let _ = tx.send(Ok(garbage(&job))).await;
                    }
                    Fault::Hang | Fault::OldWire | Fault::OtherModel => {
                        tokio::time::sleep(std::time::Duration::from_secs(3600)).await;
                        drop(tx);
                        return;
                    }
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    /// Batched dispatch (what the master uses): garbage replies to every message, or none.
    async fn evaluate_stream(
        &self,
        request: Request<Streaming<pb::EvaluateRequest>>,
    ) -> Result<Response<Self::EvaluateStreamStream>, Status> {
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut requests = request.into_inner();
        let fault = self.0;
        tokio::spawn(async move {
            while let Some(Ok(message)) = requests.next().await {
                if let Fault::Garbage = fault {
                    let results = message.jobs.iter().map(garbage).collect();
                    let _ = tx.send(Ok(pb::EvaluateReply { results })).await;
                }
            }
            // Hang: the replies stay open (`tx` lives) until the master hangs up.
            drop(tx);
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        let current = modbots_common::ModelVersion::CURRENT;
        Ok(Response::new(pb::InfoResponse {
            version: "fake".into(),
            threads: 1,
            engine_fingerprint: match self.0 {
                Fault::OtherModel => modbots_common::ModelVersion(current.0 + 1).identity(),
                _ => current.identity(),
            },
            wire_revision: match self.0 {
                Fault::OldWire => 0,
                _ => modbots_proto::WIRE_REVISION,
            },
        }))
    }
}

struct FakeWorker(Fault);

/// Serves a fake worker on a loopback port; returns its address.
fn start_fake(fault: Fault) -> String {
    modbots_master::bench::serve_on_loopback(1, move || FakeWorker(fault)).remove(0)
}

const ARGS: [&str; 6] = [
    "--controller",
    "sine",
    "--generations",
    "2",
    "--population",
    "6",
];

#[test]
fn garbage_and_hanging_workers_do_not_change_results() {
    let local = scratch_dir("faults-local");
    let out = run(
        "modbots",
        &[
            &["run", "--threads", "1", "--out", local.to_str().unwrap()][..],
            &ARGS,
        ]
        .concat(),
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));

    let good = WorkerProcess::start(1);
    let (garbage, hang) = (start_fake(Fault::Garbage), start_fake(Fault::Hang));
    let workers = format!("{},{garbage},{hang}", good.address);
    let dir = scratch_dir("faults-remote");
    let out = run(
        "modbots",
        &[
            &[
                "run",
                "--workers",
                &workers,
                "--job-timeout",
                "1",
                "--out",
                dir.to_str().unwrap(),
            ][..],
            &ARGS,
        ]
        .concat(),
        None,
    );
    let log = stderr(&out);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains(&format!("worker {garbage} sent a malformed result"))
            && log.contains("quarantined"),
        "{log}"
    );
    // The hanging worker's jobs come back at its deadline, or sooner as stragglers dispatched
    // again elsewhere.
    let hung = |log: &str| {
        log.contains(&format!("worker {hang} missed the 1s deadline"))
            || log.contains(&format!("in flight on worker {hang} for"))
    };
    assert!(hung(&log), "{log}");
    // The same faults, with the workers' addresses, reach the run's log file.
    let run_log = std::fs::read_to_string(dir.join("run.log")).unwrap();
    assert!(
        run_log.contains(&format!("worker {garbage} sent a malformed result")) && hung(&run_log),
        "run.log lacks a fault:\n{run_log}"
    );
    assert_eq!(
        modbots_tests::stored_results(&dir),
        modbots_tests::stored_results(&local),
        "faulty workers changed the results"
    );
    std::fs::remove_dir_all(local).unwrap();
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn workers_of_another_wire_revision_or_model_version_are_refused_before_anything_is_stored() {
    for (fault, says) in [
        (
            Fault::OldWire,
            "reads genomes in wire revision 0 and this master sends revision 2",
        ),
        (
            Fault::OtherModel,
            "its results would differ, so it is refused",
        ),
    ] {
        let good = WorkerProcess::start(1);
        let odd = start_fake(fault);
        let dir = scratch_dir("faults-refused");
        let workers = format!("{},{odd}", good.address);
        let out = run(
            "modbots",
            &[
                &["run", "--workers", &workers, "--out", dir.to_str().unwrap()][..],
                &ARGS,
            ]
            .concat(),
            None,
        );
        let log = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{log}");
        assert!(
            log.contains(&format!("worker {odd} ")) && log.contains(says),
            "{log}"
        );
        assert!(
            !dir.join("run.sqlite").exists(),
            "a refused worker left a store behind"
        );
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn genomes_that_trip_the_health_guard_are_stored_failed_and_the_run_finishes() {
    let dir = scratch_dir("faults-failed");
    let config = dir.with_extension("toml");
    // A speed limit no falling robot can keep: every episode fails in its first step.
    std::fs::write(
        &config,
        "controller = \"copy\"\npopulation = 6\ngenerations = 1\n[eval]\nmax_body_speed = 0.001\n",
    )
    .unwrap();
    let out = run(
        "modbots",
        &[
            "run",
            "--threads",
            "2",
            "--config",
            config.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let c = rusqlite::Connection::open(dir.join("run.sqlite")).unwrap();
    let (n, failed, with_fitness, reasons): (i64, i64, i64, i64) = c
        .query_row(
            "SELECT COUNT(*), SUM(status = 'failed'), COUNT(fitness), SUM(error LIKE '%exceeds the health limit%') FROM individuals",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
        .unwrap();
    assert_eq!((n, failed, with_fitness, reasons), (12, 12, 0, 12));
    let (failures, max): (i64, Option<f64>) = c
        .query_row(
            "SELECT failures, max FROM generations WHERE generation = 1",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert_eq!(
        (failures, max),
        (6, None),
        "statistics leave failures out and count them"
    );
    let outcome: String = c
        .query_row("SELECT value FROM meta WHERE key = 'outcome'", [], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(outcome, "finished");
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_file(config).unwrap();
}
