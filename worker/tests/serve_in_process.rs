//! The worker's server runs in-process and stops when its shutdown future completes: no signal
//! is involved (the binary owns those).

use modbots_common::ModelVersion;
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_worker::service::{Access, serve};
use std::time::Duration;

#[test]
fn a_worker_server_stops_when_its_shutdown_completes() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let (address, stop, server) = start_stoppable().await;
        let mut client = EvaluatorClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let info = client.info(pb::InfoRequest {}).await.unwrap().into_inner();
        assert_eq!(info.threads, 1);
        assert_eq!(info.engine_fingerprint, ModelVersion::CURRENT.identity());
        drop(client);
        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(10), server)
            .await
            .expect("the server stops within 10 s of its shutdown")
            .unwrap()
            .unwrap();
        assert!(
            tokio::net::TcpStream::connect(address).await.is_err(),
            "the server still accepts connections"
        );
    });
}

/// Batched dispatch: jobs sent over one `EvaluateStream` call in several messages all come back,
/// each equal to what `Evaluate` gives for the same job, in replies of one or more results; a
/// bad message then ends the call with `INVALID_ARGUMENT` naming the job and field, and the
/// worker keeps serving.
#[test]
fn evaluate_stream_answers_every_job_as_evaluate_does() {
    use modbots_common::body::InitialBody;
    use modbots_common::rng::{Rng, Stream};
    use modbots_common::{ControllerKind, EvalSettings, Genome};
    use tokio_stream::StreamExt;

    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let server = tokio::spawn(serve(
            listener,
            2,
            Access::default(),
            std::future::pending(),
        ));
        let mut client = EvaluatorClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let settings = EvalSettings {
            controller_steps: 50,
            ..EvalSettings::default()
        };
        let job = |i: u64| {
            let genome = Genome::random(
                ControllerKind::ALL[i as usize % 4],
                &InitialBody::default(),
                &mut Rng::new(4, Stream::Initial { individual: i }),
            );
            modbots_proto::job_to_proto(i.to_string(), &genome, &settings)
        };
        let (tx, mut replies) = open_stream(&mut client).await;
        tx.send(pb::EvaluateRequest {
            jobs: (0..5).map(job).collect(),
            ..Default::default()
        })
        .unwrap();
        tx.send(pb::EvaluateRequest {
            jobs: (5..8).map(job).collect(),
            ..Default::default()
        })
        .unwrap();
        let mut streamed = std::collections::BTreeMap::new();
        while streamed.len() < 8 {
            let reply = replies.message().await.unwrap().expect("a reply");
            assert!(!reply.results.is_empty(), "an empty reply");
            for r in reply.results {
                assert!(
                    streamed.insert(r.job_id.clone(), r).is_none(),
                    "a job twice"
                );
            }
        }
        for i in 0..8u64 {
            let mut one = client
                .evaluate(pb::EvaluateRequest {
                    jobs: vec![job(i)],
                    ..Default::default()
                })
                .await
                .unwrap()
                .into_inner();
            let alone = one.message().await.unwrap().expect("a result");
            let streamed = &streamed[&i.to_string()];
            let strip = |r: &pb::EvalResult| pb::EvalResult {
                wall_ms: 0.0,
                ..r.clone()
            };
            assert_eq!(strip(streamed), strip(&alone), "job {i}");
        }
        let mut bad = job(9);
        bad.genome.as_mut().unwrap().modules[0].angle = 45;
        tx.send(pb::EvaluateRequest {
            jobs: vec![job(8), bad],
            ..Default::default()
        })
        .unwrap();
        let status = loop {
            match replies.next().await.expect("the call ends with a status") {
                Ok(reply) => assert!(reply.results.iter().all(|r| r.job_id == "8")),
                Err(status) => break status,
            }
        };
        assert_eq!(status.code(), tonic::Code::InvalidArgument);
        assert!(
            status
                .message()
                .contains("jobs[1].genome.body.modules[0].angle"),
            "{}",
            status.message()
        );
        let info = client.info(pb::InfoRequest {}).await.unwrap().into_inner();
        assert_eq!(info.threads, 2);
        server.abort();
    });
}

/// A worker never holds two copies of one job: a job identical to one queued or running (the
/// same genome and settings, from another call, as when the master sends a job again after
/// losing the call that carried it) joins it, and the one episode answers both callers under
/// their own job ids (the same measured wall time shows it was one episode). A different
/// genome is a different job.
#[test]
fn an_identical_job_joins_the_copy_the_worker_holds() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let server = tokio::spawn(serve(
            listener,
            1,
            Access::default(),
            std::future::pending(),
        ));
        let genome = |i: u64| sine_genome(6, i);
        // A long episode first holds the worker's one thread, so the jobs after it wait queued.
        let (long, short) = long_and_short();
        let mut first = EvaluatorClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let mut second = first.clone();
        let mut a = first
            .evaluate(pb::EvaluateRequest {
                jobs: vec![
                    modbots_proto::job_to_proto("blocker".into(), &genome(0), &long),
                    modbots_proto::job_to_proto("a".into(), &genome(1), &short),
                    modbots_proto::job_to_proto("c".into(), &genome(2), &short),
                ],
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let mut b = second
            .evaluate(pb::EvaluateRequest {
                jobs: vec![modbots_proto::job_to_proto("b".into(), &genome(1), &short)],
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let mut from_a = std::collections::BTreeMap::new();
        while let Some(r) = a.message().await.unwrap() {
            from_a.insert(r.job_id.clone(), r);
        }
        let b = b.message().await.unwrap().expect("b's result");
        assert_eq!(
            from_a.keys().collect::<Vec<_>>(),
            ["a", "blocker", "c"],
            "every job of the first call answered under its own id"
        );
        assert_eq!(b.job_id, "b");
        let strip = |r: &pb::EvalResult| pb::EvalResult {
            job_id: String::new(),
            ..r.clone()
        };
        assert_eq!(
            strip(&from_a["a"]),
            strip(&b),
            "one episode, wall time included"
        );
        assert_ne!(from_a["a"].wall_ms, from_a["c"].wall_ms);
        server.abort();
    });
}

/// On a call that stays open (the master keeps one per worker), a job cancelled before it
/// starts is skipped while the others run; and when the server shuts down, the open call
/// stops taking jobs, answers those it queued, and ends, so that the shutdown completes
/// although the client never closed its side.
#[test]
fn a_cancelled_job_is_skipped_and_shutdown_ends_an_open_call_after_its_queued_jobs() {
    use modbots_common::EvalSettings;

    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let (address, stop, server) = start_stoppable().await;
        let genome = |i: u64| sine_genome(8, i);
        // A long episode holds the worker's one thread, so the jobs after it wait queued.
        let (long, short) = long_and_short();
        let job = |id: &str, i: u64, s: &EvalSettings| {
            modbots_proto::job_to_proto(id.into(), &genome(i), s)
        };
        let mut client = EvaluatorClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let (tx, mut replies) = open_stream(&mut client).await;
        tx.send(pb::EvaluateRequest {
            jobs: vec![job("blocker", 0, &long), job("x", 1, &short)],
            ..Default::default()
        })
        .unwrap();
        tx.send(pb::EvaluateRequest {
            jobs: vec![job("y", 2, &short)],
            cancel: vec!["x".into(), "never-sent".into()],
        })
        .unwrap();
        let mut answered = Vec::new();
        while answered.len() < 2 {
            let reply = replies.message().await.unwrap().expect("a reply");
            answered.extend(reply.results.into_iter().map(|r| r.job_id));
        }
        // One thread takes jobs in order: had x run, its result would have come before y's.
        assert_eq!(
            answered,
            ["blocker", "y"],
            "x was cancelled before it started"
        );

        // A job queued behind a running one, then the shutdown: both are answered, the call
        // ends, and so does the server, while `tx` (the client's side) is still open.
        tx.send(pb::EvaluateRequest {
            jobs: vec![job("running", 3, &long), job("queued", 4, &short)],
            ..Default::default()
        })
        .unwrap();
        let first = replies.message().await.unwrap().expect("a reply");
        answered = first.results.into_iter().map(|r| r.job_id).collect();
        stop.send(()).unwrap();
        let ended = tokio::time::timeout(Duration::from_secs(60), async {
            while let Some(reply) = replies.message().await.unwrap() {
                answered.extend(reply.results.into_iter().map(|r| r.job_id));
            }
        })
        .await;
        assert!(
            ended.is_ok(),
            "the open call did not end after the shutdown"
        );
        assert_eq!(answered, ["running", "queued"]);
        tokio::time::timeout(Duration::from_secs(10), server)
            .await
            .expect("the server stops once its calls have ended")
            .unwrap()
            .unwrap();
        drop(tx);
    });
}

/// Settings for an episode long enough to hold a worker's thread while jobs queue behind it,
/// and for a short one.
fn long_and_short() -> (modbots_common::EvalSettings, modbots_common::EvalSettings) {
    use modbots_common::EvalSettings;
    let long = EvalSettings {
        controller_steps: 1500,
        early_stop: false,
        ..EvalSettings::default()
    };
    let short = EvalSettings {
        controller_steps: 20,
        ..EvalSettings::default()
    };
    (long, short)
}

/// Individual `i` of a random initial sine population of `seed`.
fn sine_genome(seed: u64, i: u64) -> modbots_common::Genome {
    use modbots_common::rng::{Rng, Stream};
    modbots_common::Genome::random(
        modbots_common::ControllerKind::Sine,
        &modbots_common::body::InitialBody::default(),
        &mut Rng::new(seed, Stream::Initial { individual: i }),
    )
}

/// A server of one thread on a loopback port that stops when `stop` is sent: its address,
/// `stop`, and its task.
async fn start_stoppable() -> (
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<(), modbots_worker::service::ServeError>>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, 1, Access::default(), async {
        let _ = stopped.await;
    }));
    (address, stop, server)
}

/// Opens an `EvaluateStream` call: the sender of its messages, and its replies.
async fn open_stream(
    client: &mut EvaluatorClient<tonic::transport::Channel>,
) -> (
    tokio::sync::mpsc::UnboundedSender<pb::EvaluateRequest>,
    tonic::Streaming<pb::EvaluateReply>,
) {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let replies = client
        .evaluate_stream(tokio_stream::wrappers::UnboundedReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    (tx, replies)
}
