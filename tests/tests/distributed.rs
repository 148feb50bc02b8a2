//! The distributed system on loopback: real `modbots-worker serve` processes and a real
//! `modbots run` master. Results equal a local run's, also when a worker is killed mid-run.

use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_tests::{WorkerProcess, binary, run, stderr};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn tmp(name: &str) -> PathBuf {
    modbots_tests::scratch_dir(&format!("dist-{name}"))
}

const ARGS: [&str; 6] = [
    "--controller",
    "copy",
    "--generations",
    "6",
    "--population",
    "12",
];

#[test]
fn two_workers_give_the_local_result_even_when_one_is_killed() {
    let local = tmp("local");
    let out = run(
        "modbots",
        &[
            &["run", "--out", local.to_str().unwrap(), "--threads", "2"][..],
            &ARGS,
        ]
        .concat(),
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));

    let (mut a, b) = (WorkerProcess::start(1), WorkerProcess::start(1));
    let workers = format!("{},{}", a.address, b.address);
    let remote = tmp("remote");
    let out = run(
        "modbots",
        &[
            &[
                "run",
                "--out",
                remote.to_str().unwrap(),
                "--workers",
                &workers,
            ][..],
            &ARGS,
        ]
        .concat(),
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        modbots_tests::stored_results(&remote),
        modbots_tests::stored_results(&local),
        "two workers disagree with local threads"
    );

    // Kill one worker (SIGKILL) while the run is in generation 2: its in-flight job goes back
    // to the queue, the other worker finishes the run, and nothing changes.
    let killed = tmp("killed");
    let mut master = Command::new(binary("modbots"))
        .args([
            "run",
            "--out",
            killed.to_str().unwrap(),
            "--workers",
            &workers,
        ])
        .args(ARGS)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(master.stderr.take().unwrap()).lines();
    let mut log = String::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        log.push_str(&line);
        log.push('\n');
        if line.starts_with("gen    1/") {
            a.kill();
            break;
        }
    }
    for line in lines {
        log.push_str(&line.unwrap());
        log.push('\n');
    }
    assert!(master.wait().unwrap().success(), "{log}");
    assert_eq!(
        modbots_tests::stored_results(&killed),
        modbots_tests::stored_results(&local),
        "losing a worker changed the results:\n{log}"
    );
    for d in [local, remote, killed] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn workers_reject_invalid_jobs_keep_serving_and_stop_on_sigterm() {
    let w = WorkerProcess::start(1);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut client = EvaluatorClient::connect(format!("http://{}", w.address))
            .await
            .unwrap();
        let info = client.info(pb::InfoRequest {}).await.unwrap().into_inner();
        assert_eq!(info.threads, 1);
        // The worker reports its model version (docs/architecture.md, "Model version").
        assert_eq!(
            info.engine_fingerprint,
            modbots_common::ModelVersion::CURRENT.identity()
        );

        let genome = random_sine_genome();
        let mut bad = genome.clone();
        bad.modules[0].angle = 45;
        let settings = pb::EvalSettings {
            ctrnn_update: "neat-0.92".into(),
            ..default_settings()
        };
        let request = |g: pb::Genome| pb::EvaluateRequest {
            jobs: vec![pb::EvalJob {
                job_id: "j1".into(),
                genome: Some(g),
                settings: Some(settings.clone()),
            }],
            ..Default::default()
        };
        let err = client
            .evaluate(request(bad))
            .await
            .expect_err("invalid job accepted");
        assert_eq!(err.code(), tonic::Code::InvalidArgument);
        assert!(
            err.message()
                .contains("jobs[0].genome.body.modules[0].angle"),
            "{}",
            err.message()
        );

        // Still serving: a valid job gets its result.
        let mut stream = client.evaluate(request(genome)).await.unwrap().into_inner();
        let r = stream.message().await.unwrap().expect("a result");
        assert_eq!(r.job_id, "j1");
        assert_eq!(r.status, pb::EvalStatus::Ok as i32);
        assert!(r.fitness.unwrap().is_finite());
    });
    let status = w.terminate();
    assert!(
        status.success(),
        "worker exit status after SIGTERM: {status:?}"
    );
}

/// A random sine genome as a wire message (made by the CLI, converted by the proto crate).
fn random_sine_genome() -> pb::Genome {
    let json = modbots_tests::stdout(&run(
        "modbots",
        &["genome", "random", "--controller", "sine", "--seed", "3"],
        None,
    ));
    modbots_proto::genome_to_proto(&modbots_common::Genome::from_json(json.trim()).unwrap())
}

fn default_settings() -> pb::EvalSettings {
    modbots_proto::settings_to_proto(&modbots_common::EvalSettings::default())
}

/// The scheduler benchmark runs against its null workers, both ways over gRPC, and accounts for
/// every job of every round.
#[test]
fn the_scheduler_benchmark_dispatches_every_job() {
    let out = run(
        "modbots",
        &[
            "bench-scheduler",
            "--in-process-jobs",
            "1000",
            "--jobs",
            "300",
            "--workers",
            "2",
            "--threads",
            "4",
            "--rounds",
            "2",
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&modbots_tests::stdout(&out)).unwrap();
    assert_eq!(report["lookahead_per_worker"], 4);
    let rounds = report["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    for round in rounds {
        assert_eq!(round["in_process"]["jobs"], 1000);
        for part in ["per_job_grpc", "batched_grpc"] {
            assert_eq!(round[part]["jobs"], 300);
        }
        for part in ["in_process", "per_job_grpc", "batched_grpc"] {
            assert!(round[part]["dispatches_per_second"].as_f64().unwrap() > 0.0);
        }
    }
    assert!(report["median"]["batched_over_per_job"].as_f64().unwrap() > 0.0);
}

#[test]
fn the_distribution_benchmark_compares_identical_runs() {
    let out = run(
        "modbots",
        &[
            "bench-distribution",
            "--controller",
            "sine",
            "--generations",
            "1",
            "--population",
            "6",
            "--repeats",
            "1",
        ],
        None,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&modbots_tests::stdout(&out)).unwrap();
    assert_eq!(report["identical"], true);
    assert_eq!(report["trials"].as_array().unwrap().len(), 2);
    assert_eq!(report["trials"][0]["evaluators"], "workers");
    assert_eq!(report["trials"][1]["evaluators"], "threads");
    assert!(report["evaluations"].as_u64().unwrap() > 0);
    assert!(report["efficiency"].as_f64().unwrap() > 0.0);
}
