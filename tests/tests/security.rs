//! Who may call a worker or the experiment service: tokens, loopback by default, and the
//! standard health and reflection services, against real `modbots-worker serve`, `modbots run`
//! and `modbots serve` processes.

use modbots_tests::{WorkerProcess, run, scratch_dir, stderr};
use std::process::Command;
use tonic::metadata::MetadataValue;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

const TOKEN: &str = "test-token-0123456789abcdef";

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Runtime::new().expect("runtime")
}

async fn channel(address: &str) -> tonic::transport::Channel {
    tonic::transport::Endpoint::from_shared(format!("http://{address}"))
        .unwrap()
        .connect()
        .await
        .expect("connect to the worker")
}

fn with_token<T>(message: T, token: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    let value: MetadataValue<_> = format!("Bearer {token}").parse().unwrap();
    r.metadata_mut().insert("authorization", value);
    r
}

/// Lists the services through reflection of one protocol version (`v1` or `v1alpha`: the
/// two have the same messages in different packages).
macro_rules! list_services {
    ($version:ident, $channel:expr, $token:expr) => {{
        use tokio_stream::StreamExt;
        use tonic_reflection::pb::$version::ServerReflectionRequest;
        use tonic_reflection::pb::$version::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::$version::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::$version::server_reflection_response::MessageResponse;
        let ask = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut request = tonic::Request::new(tokio_stream::iter([ask]));
        if let Some(t) = $token {
            let value: MetadataValue<_> = format!("Bearer {t}").parse().unwrap();
            request.metadata_mut().insert("authorization", value);
        }
        match ServerReflectionClient::new($channel)
            .server_reflection_info(request)
            .await
        {
            Err(status) => Err(status),
            Ok(answers) => {
                let first = answers.into_inner().next().await.expect("one answer")?;
                match first.message_response {
                    Some(MessageResponse::ListServicesResponse(l)) => {
                        Ok(l.service.into_iter().map(|s| s.name).collect::<Vec<_>>())
                    }
                    other => panic!("unexpected reflection answer {other:?}"),
                }
            }
        }
    }};
}

/// The services a reflection endpoint lists (v1 or v1alpha), or the status it refused with.
async fn reflected_services(
    address: &str,
    v1: bool,
    token: Option<&str>,
) -> Result<Vec<String>, tonic::Status> {
    let ch = channel(address).await;
    if v1 {
        list_services!(v1, ch, token)
    } else {
        list_services!(v1alpha, ch, token)
    }
}

#[test]
fn a_worker_with_a_token_refuses_callers_without_it() {
    let worker = WorkerProcess::start_with(&["--threads", "1"], Some(TOKEN));
    let rt = runtime();
    rt.block_on(async {
        use modbots_proto::pb::InfoRequest;
        use modbots_proto::pb::evaluator_client::EvaluatorClient;
        let mut client = EvaluatorClient::new(channel(&worker.address).await);
        let status = client.info(InfoRequest {}).await.unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        assert!(
            status.message().contains("MODBOTS_TOKEN"),
            "{}",
            status.message()
        );
        let status = client
            .info(with_token(InfoRequest {}, "wrong-token-0123456789"))
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        let info = client
            .info(with_token(InfoRequest {}, TOKEN))
            .await
            .expect("right token");
        assert_eq!(info.into_inner().threads, 1);

        // Health needs no token (probes), and reports the Evaluator serving.
        let mut health = HealthClient::new(channel(&worker.address).await);
        for service in ["", "modbots.v1.Evaluator"] {
            let r = health
                .check(HealthCheckRequest {
                    service: service.into(),
                })
                .await
                .expect("health without a token")
                .into_inner();
            assert_eq!(r.status(), ServingStatus::Serving, "{service:?}");
        }

        // Reflection (both versions) needs the token and lists the services.
        for v1 in [true, false] {
            let refused = reflected_services(&worker.address, v1, None)
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::Unauthenticated);
            let names = reflected_services(&worker.address, v1, Some(TOKEN))
                .await
                .unwrap();
            for want in ["modbots.v1.Evaluator", "grpc.health.v1.Health"] {
                assert!(
                    names.iter().any(|n| n == want),
                    "{want} missing from {names:?}"
                );
            }
        }
    });

    // The master: refused without the token, with a message saying what to do; nothing stored.
    let dir = scratch_dir("token-refused");
    let args = [
        "run",
        "--controller",
        "sine",
        "--generations",
        "1",
        "--population",
        "4",
        "--workers",
        &worker.address,
        "--out",
        dir.to_str().unwrap(),
    ];
    let out = Command::new(modbots_tests::binary("modbots"))
        .args(args)
        .env_remove("MODBOTS_TOKEN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("refused this master") && err.contains("--token-file"),
        "{err}"
    );
    assert!(
        !dir.join("run.sqlite").exists(),
        "a refused run stored something"
    );

    // With the token file it runs.
    let token_file = scratch_dir("token-file");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let mut args = args.to_vec();
    args.extend(["--token-file", token_file.to_str().unwrap()]);
    let out = Command::new(modbots_tests::binary("modbots"))
        .args(&args)
        .env_remove("MODBOTS_TOKEN")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(modbots_tests::stored_results(&dir).len(), 8);
}

#[test]
fn health_can_be_protected_too() {
    let worker = WorkerProcess::start_with(&["--threads", "1", "--protect-health"], Some(TOKEN));
    runtime().block_on(async {
        let mut health = HealthClient::new(channel(&worker.address).await);
        let status = health
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        let ok = health
            .check(with_token(
                HealthCheckRequest {
                    service: String::new(),
                },
                TOKEN,
            ))
            .await;
        assert!(ok.is_ok());
    });
}

#[test]
fn a_worker_reachable_from_other_machines_requires_a_token() {
    let out = Command::new(modbots_tests::binary("modbots-worker"))
        .args(["serve", "--listen", "0.0.0.0:0"])
        .env_remove("MODBOTS_TOKEN")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("token is required") && err.contains("MODBOTS_TOKEN"),
        "{err}"
    );

    // A bad token file is named.
    let bad = scratch_dir("short-token");
    std::fs::write(&bad, "short").unwrap();
    let out = run(
        "modbots-worker",
        &["serve", "--token-file", bad.to_str().unwrap()],
        None,
    );
    assert!(!out.status.success());
    assert!(stderr(&out).contains("at least 16"), "{}", stderr(&out));
}

/// A module gene like `m` with every slot empty.
fn pb_module_without_children(m: &modbots_proto::pb::Module) -> modbots_proto::pb::Module {
    // `Clone::clone`: prost gives `Module` a `clone()` accessor for its `clone` field.
    let mut leaf = Clone::clone(m);
    for c in &mut leaf.children {
        c.child = None;
    }
    leaf
}

/// 1,000 unauthenticated, wrongly authenticated or malformed requests: each gets the right
/// status, and the worker stays healthy and still evaluates a good job correctly.
#[test]
fn a_thousand_bad_requests_leave_the_worker_healthy() {
    use modbots_proto::pb;
    use modbots_proto::pb::evaluator_client::EvaluatorClient;
    let worker = WorkerProcess::start_with(&["--threads", "1"], Some(TOKEN));
    let genome = modbots_common::Genome::random(
        modbots_common::ControllerKind::Sine,
        &modbots_common::body::InitialBody::default(),
        &mut modbots_common::rng::Rng::new(
            3,
            modbots_common::rng::Stream::Initial { individual: 0 },
        ),
    );
    let good = modbots_proto::genome_to_proto(&genome);
    let settings = modbots_proto::settings_to_proto(&modbots_common::EvalSettings::default());
    let job = |g: Option<pb::Genome>, s: Option<pb::EvalSettings>| pb::EvaluateRequest {
        jobs: vec![pb::EvalJob {
            job_id: "j".into(),
            genome: g,
            settings: s,
        }],
        ..Default::default()
    };
    let expected =
        modbots_worker::episode::evaluate(&genome, &modbots_common::EvalSettings::default());
    runtime().block_on(async {
        let mut client = EvaluatorClient::new(channel(&worker.address).await);
        for i in 0..1000 {
            let (request, want) = match i % 5 {
                0 => (
                    tonic::Request::new(job(Some(good.clone()), Some(settings.clone()))),
                    tonic::Code::Unauthenticated,
                ),
                1 => (
                    with_token(
                        job(Some(good.clone()), Some(settings.clone())),
                        "not-the-token-0123456789",
                    ),
                    tonic::Code::Unauthenticated,
                ),
                2 => (
                    with_token(job(None, Some(settings.clone())), TOKEN),
                    tonic::Code::InvalidArgument,
                ),
                3 if i % 50 == 3 => {
                    // An absurd body: refused by size before any work.
                    let mut bad = good.clone();
                    let leaf = pb_module_without_children(&good.modules[0]);
                    bad.modules = vec![leaf; 5_000];
                    (
                        with_token(job(Some(bad), Some(settings.clone())), TOKEN),
                        tonic::Code::InvalidArgument,
                    )
                }
                3 => {
                    let mut bad = good.clone();
                    bad.modules[0].children[0].child = Some(9999);
                    (
                        with_token(job(Some(bad), Some(settings.clone())), TOKEN),
                        tonic::Code::InvalidArgument,
                    )
                }
                _ => {
                    let mut bad = settings.clone();
                    bad.physics_step = f64::NAN;
                    (
                        with_token(job(Some(good.clone()), Some(bad)), TOKEN),
                        tonic::Code::InvalidArgument,
                    )
                }
            };
            let status = client
                .evaluate(request)
                .await
                .expect_err("a bad request was accepted");
            assert_eq!(status.code(), want, "request {i}: {}", status.message());
        }
        let mut health = HealthClient::new(channel(&worker.address).await);
        let r = health
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap();
        assert_eq!(r.into_inner().status(), ServingStatus::Serving);
        let mut stream = client
            .evaluate(with_token(
                job(Some(good.clone()), Some(settings.clone())),
                TOKEN,
            ))
            .await
            .expect("a good request")
            .into_inner();
        let r = stream.message().await.unwrap().expect("a result");
        assert_eq!(
            r.fitness.map(f64::to_bits),
            expected.fitness.map(f64::to_bits)
        );
    });
}

#[test]
fn the_service_checks_tokens_and_serves_health_and_reflection() {
    use modbots_tests::ServiceProcess;
    let root = scratch_dir("service-security");
    let service = ServiceProcess::start(&root.join("data"), &["--local-workers", "1"], Some(TOKEN));
    runtime().block_on(async {
        for v1 in [true, false] {
            let listed = reflected_services(&service.address, v1, Some(TOKEN))
                .await
                .expect("reflection with the token");
            for name in [
                "modbots.v1.Experiments",
                "modbots.v1.Workers",
                "grpc.health.v1.Health",
            ] {
                assert!(listed.iter().any(|s| s == name), "v1={v1}: {listed:?}");
            }
            let refused = reflected_services(&service.address, v1, None)
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::Unauthenticated);
        }
        let mut health = HealthClient::new(channel(&service.address).await);
        for name in ["", "modbots.v1.Experiments"] {
            let answer = health
                .check(HealthCheckRequest {
                    service: name.into(),
                })
                .await
                .expect("health needs no token");
            assert_eq!(
                answer.into_inner().status,
                ServingStatus::Serving as i32,
                "{name:?}"
            );
        }
    });
    drop(service);

    // --protect-health puts health behind the token too.
    let service = ServiceProcess::start(
        &root.join("data"),
        &["--local-workers", "1", "--protect-health"],
        Some(TOKEN),
    );
    runtime().block_on(async {
        let mut health = HealthClient::new(channel(&service.address).await);
        let status = health
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
    });
    drop(service);

    // Off loopback the service does not start without a token.
    let out = Command::new(modbots_tests::binary("modbots"))
        .args(["serve", "--listen", "0.0.0.0:0", "--data"])
        .arg(root.join("open"))
        .env_remove("MODBOTS_TOKEN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("MODBOTS_TOKEN"), "{}", stderr(&out));
}
