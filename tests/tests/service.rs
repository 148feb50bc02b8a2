//! `modbots serve` and its clients, as real processes on loopback: concurrent experiments share
//! two workers fairly and each equals the same experiment run alone; a restarted service resumes
//! an experiment to the same result; submits are idempotent; cancel keeps what was committed;
//! and a thousand malformed or unauthenticated requests each get the right status without
//! changing anything stored.

use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use modbots_tests::{ServiceProcess, run, run_alone, scratch_dir, stderr, stdout, stored_results};
use std::path::Path;
use std::time::{Duration, Instant};

fn spec(controller: &str, seed: u64, population: usize, generations: u64) -> String {
    format!(
        "controller = \"{controller}\"\nseed = {seed}\npopulation = {population}\ngenerations = {generations}\n"
    )
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

async fn connect(address: &str) -> ExperimentsClient<tonic::transport::Channel> {
    ExperimentsClient::connect(format!("http://{address}"))
        .await
        .unwrap()
}

/// Polls Get until the experiment is in a final state; returns its status.
async fn wait_final(
    c: &mut ExperimentsClient<tonic::transport::Channel>,
    id: &str,
) -> pb::ExperimentStatus {
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let s = c
            .get(pb::GetRequest { id: id.into() })
            .await
            .unwrap()
            .into_inner();
        let state = pb::ExperimentState::try_from(s.state).unwrap();
        if matches!(
            state,
            pb::ExperimentState::Finished
                | pb::ExperimentState::Cancelled
                | pb::ExperimentState::Failed
        ) {
            return s;
        }
        assert!(Instant::now() < deadline, "{id} did not end: {s:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn eight_experiments_share_two_workers_fairly_and_match_runs_alone() {
    let root = scratch_dir("service-eight");
    let data = root.join("data");
    let service = ServiceProcess::start(&data, &["--local-workers", "2"], None);
    let rt = runtime();
    // A large experiment first, then seven small ones of every controller.
    let mut specs = vec![spec("sine", 11, 40, 1)];
    for (k, controller) in ["sine", "centralized", "decentralized", "copy"]
        .iter()
        .cycle()
        .take(7)
        .enumerate()
    {
        specs.push(spec(controller, k as u64 + 1, 4, 1 + (k as u64 % 2)));
    }
    let ids: Vec<String> = rt.block_on(async {
        let mut c = connect(&service.address).await;
        let mut ids = Vec::new();
        for (k, s) in specs.iter().enumerate() {
            let r = c
                .submit(pb::SubmitRequest {
                    request_id: format!("eight-{k}"),
                    config_toml: s.clone(),
                    name: format!("experiment {k}"),
                    weight: 0,
                })
                .await
                .unwrap()
                .into_inner();
            assert!(r.created);
            ids.push(r.id);
        }
        // A small experiment submitted after the large one is not held up behind it: it
        // finishes before the large one has committed its first offspring generation.
        let small = wait_final(&mut c, &ids[1]).await;
        assert_eq!(
            small.state,
            pb::ExperimentState::Finished as i32,
            "{small:?}"
        );
        let large = c
            .get(pb::GetRequest { id: ids[0].clone() })
            .await
            .unwrap()
            .into_inner();
        assert!(
            large.generation.is_none_or(|g| g == 0),
            "the large experiment got ahead of the small one: {large:?}"
        );
        for id in &ids {
            let s = wait_final(&mut c, id).await;
            assert_eq!(s.state, pb::ExperimentState::Finished as i32, "{s:?}");
        }
        // A retried submit returns the first experiment.
        let again = c
            .submit(pb::SubmitRequest {
                request_id: "eight-3".into(),
                config_toml: specs[3].clone(),
                name: "experiment 3".into(),
                weight: 0,
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!((again.id.as_str(), again.created), (ids[3].as_str(), false));
        let list = c.list(pb::ListRequest {}).await.unwrap().into_inner();
        assert_eq!(list.experiments.len(), 8);
        ids
    });
    // Each equals the same experiment run alone, individual for individual, bit for bit.
    for (k, (id, s)) in ids.iter().zip(&specs).enumerate() {
        let alone = root.join(format!("alone-{k}"));
        run_alone(s, &alone);
        assert_eq!(
            stored_results(&data.join("runs").join(id)),
            stored_results(&alone),
            "{id} differs from the same experiment run alone"
        );
    }
    // The CLI reads the same service.
    let list = run("modbots", &["list", "--server", &service.address], None);
    assert!(list.status.success(), "{}", stderr(&list));
    assert_eq!(
        stdout(&list).matches("finished").count(),
        8,
        "{}",
        stdout(&list)
    );
    let best = run(
        "modbots",
        &[
            "results",
            &ids[0],
            "--best-genome",
            "--server",
            &service.address,
        ],
        None,
    );
    assert!(best.status.success(), "{}", stderr(&best));
    modbots_common::Genome::from_json(&stdout(&best)).expect("a genome document");
    assert!(service.terminate().success());
}

#[test]
fn a_restarted_service_resumes_to_the_same_result_and_cancel_keeps_what_was_committed() {
    let root = scratch_dir("service-restart");
    let data = root.join("data");
    let long = spec("copy", 5, 8, 40);
    let spec_file = root.join("long.toml");
    std::fs::create_dir_all(&root).unwrap();
    std::fs::write(&spec_file, &long).unwrap();
    let service = ServiceProcess::start(&data, &[], None);
    let submit = |address: &str| {
        run(
            "modbots",
            &["submit", spec_file.to_str().unwrap(), "--server", address],
            None,
        )
    };
    let out = submit(&service.address);
    assert!(out.status.success(), "{}", stderr(&out));
    let id = stdout(&out).trim().to_string();
    let rt = runtime();
    rt.block_on(async {
        let mut c = connect(&service.address).await;
        // Let it commit a generation or two, then stop the service under it.
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let s = c
                .get(pb::GetRequest { id: id.clone() })
                .await
                .unwrap()
                .into_inner();
            if s.generation.is_some_and(|g| g >= 1) {
                assert_eq!(s.state, pb::ExperimentState::Running as i32, "{s:?}");
                break;
            }
            assert!(Instant::now() < deadline);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    // A running experiment's individuals can be read too (at its next commit).
    let best = run(
        "modbots",
        &[
            "results",
            &id,
            "--best-genome",
            "--server",
            &service.address,
        ],
        None,
    );
    assert!(best.status.success(), "{}", stderr(&best));
    modbots_common::Genome::from_json(&stdout(&best)).expect("a genome document");
    let first = run(
        "modbots",
        &[
            "results",
            &id,
            "--generation",
            "0",
            "--individual",
            "3",
            "--server",
            &service.address,
        ],
        None,
    );
    assert!(first.status.success(), "{}", stderr(&first));
    let first: serde_json::Value = serde_json::from_str(&stdout(&first)).unwrap();
    assert_eq!(
        (first["generation"].as_u64(), first["index"].as_u64()),
        (Some(0), Some(3))
    );
    assert!(service.terminate().success());
    let table = rusqlite::Connection::open(data.join("experiments.sqlite")).unwrap();
    let state: String = table
        .query_row("SELECT state FROM experiments WHERE id = ?1", [&id], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(
        state, "running",
        "stopped before the end, it is resumed on restart"
    );
    drop(table);

    let service = ServiceProcess::start(&data, &[], None);
    // The same file again: the same experiment, not a second one.
    let out = submit(&service.address);
    assert_eq!(stdout(&out).trim(), id);
    assert!(
        stderr(&out).contains("already submitted"),
        "{}",
        stderr(&out)
    );
    // Watch follows it to the end from generation 0: every generation once, in order.
    let watch = run(
        "modbots",
        &["watch", &id, "--server", &service.address],
        None,
    );
    assert!(watch.status.success(), "{}", stderr(&watch));
    let generations: Vec<u64> = stdout(&watch)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("mean_genome_modules").is_some())
        .map(|v| v["generation"].as_u64().unwrap())
        .collect();
    assert_eq!(generations, (0..=40).collect::<Vec<_>>());
    let log = std::fs::read_to_string(data.join("serve.log")).unwrap();
    assert!(log.contains(&format!("resuming id={id}")), "{log}");
    let alone = root.join("alone");
    run_alone(&long, &alone);
    assert_eq!(
        stored_results(&data.join("runs").join(&id)),
        stored_results(&alone),
        "the resumed experiment differs from an uninterrupted run"
    );

    // Cancel: a long experiment stops, keeps its committed generations, and says so.
    let victim_file = root.join("victim.toml");
    std::fs::write(&victim_file, spec("copy", 6, 6, 400)).unwrap();
    let out = run(
        "modbots",
        &[
            "submit",
            victim_file.to_str().unwrap(),
            "--name",
            "to cancel",
            "--server",
            &service.address,
        ],
        None,
    );
    let victim = stdout(&out).trim().to_string();
    assert_ne!(victim, id);
    let cancel = run(
        "modbots",
        &["cancel", &victim, "--server", &service.address],
        None,
    );
    assert!(cancel.status.success(), "{}", stderr(&cancel));
    let watch = run(
        "modbots",
        &["watch", &victim, "--server", &service.address],
        None,
    );
    assert_eq!(watch.status.code(), Some(3), "{}", stderr(&watch));
    let status: Vec<serde_json::Value> = stdout(&watch)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|v: &serde_json::Value| v.get("state").is_some())
        .collect();
    assert_eq!(status.last().unwrap()["state"], "cancelled");
    // Cancelling a finished experiment is refused.
    let again = run(
        "modbots",
        &["cancel", &id, "--server", &service.address],
        None,
    );
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(
        stderr(&again).contains("already ended"),
        "{}",
        stderr(&again)
    );
    assert!(service.terminate().success());
}

/// Everything the service has stored: the experiment table and every run store's results.
fn stored_state(data: &Path) -> String {
    let c = rusqlite::Connection::open(data.join("experiments.sqlite")).unwrap();
    let mut q = c
        .prepare("SELECT id, request_id, name, config, state, error FROM experiments ORDER BY seq")
        .unwrap();
    let rows: Vec<String> = q
        .query_map([], |r| {
            Ok(format!(
                "{:?}",
                (
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, String>(3)?,
                    r.get::<_, String>(4)?,
                    r.get::<_, String>(5)?
                )
            ))
        })
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let mut runs: Vec<_> = std::fs::read_dir(data.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    runs.sort();
    let results: Vec<String> = runs
        .iter()
        .map(|r| format!("{:?}", stored_results(r)))
        .collect();
    format!("{rows:?}\n{results:?}")
}

#[test]
fn a_thousand_bad_requests_get_the_right_status_and_change_nothing() {
    let root = scratch_dir("service-bad");
    let data = root.join("data");
    let token = "service-test-token-0123456789";
    let service = ServiceProcess::start(&data, &[], Some(token));
    let rt = runtime();
    let address = service.address.clone();
    rt.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(format!("http://{address}"))
            .unwrap()
            .connect()
            .await
            .unwrap();
        let present = |t: &str| PresentToken::new(Some(&Token::new(t).unwrap()));
        let mut good = ExperimentsClient::with_interceptor(channel.clone(), present(token));
        let mut wrong = ExperimentsClient::with_interceptor(
            channel.clone(),
            present("not-the-token-at-all-000"),
        );
        let mut none = ExperimentsClient::new(channel.clone());
        // One real experiment, finished, so there is something to protect.
        let id = good
            .submit(pb::SubmitRequest {
                request_id: "keep".into(),
                config_toml: spec("sine", 2, 4, 1),
                name: String::new(),
                weight: 0,
            })
            .await
            .unwrap()
            .into_inner()
            .id;
        let deadline = Instant::now() + Duration::from_secs(300);
        while good
            .get(pb::GetRequest { id: id.clone() })
            .await
            .unwrap()
            .into_inner()
            .state
            != pb::ExperimentState::Finished as i32
        {
            assert!(Instant::now() < deadline);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let before = stored_state(&data);

        let oversized = format!("controller = \"sine\"\n# {}\n", "x".repeat(70 * 1024));
        let huge = "#".repeat(2 << 20);
        let bad_specs: Vec<(String, &str)> = vec![
            (
                "controller = \"sine\"\npopulation = 1000000000\n".into(),
                "population",
            ),
            (
                "controller = \"sine\"\ngenerations = 100000000000\n".into(),
                "generations",
            ),
            ("controller = \"dragon\"\n".into(), "dragon"),
            ("this is not toml".into(), "config_toml"),
            (
                "controller = \"sine\"\n[rates]\nbody = -1\ncontrol = 0.1\nsigma = 0.5\n".into(),
                "rate",
            ),
            (oversized, "at most"),
        ];
        use tonic::Code;
        let mut seen = std::collections::BTreeMap::<String, usize>::new();
        for k in 0..1000 {
            let (code, what) = match k % 10 {
                0 => (
                    none.list(pb::ListRequest {}).await.err().map(|s| s.code()),
                    "list without a token",
                ),
                1 => (
                    wrong
                        .submit(pb::SubmitRequest {
                            request_id: format!("x{k}"),
                            config_toml: spec("sine", 1, 4, 1),
                            name: String::new(),
                            weight: 0,
                        })
                        .await
                        .err()
                        .map(|s| s.code()),
                    "submit with a wrong token",
                ),
                2..=4 => {
                    let (text, says) = &bad_specs[k % bad_specs.len()];
                    let r = good
                        .submit(pb::SubmitRequest {
                            request_id: format!("bad-{k}"),
                            config_toml: text.clone(),
                            name: String::new(),
                            weight: 0,
                        })
                        .await;
                    let status = r.expect_err("a bad spec is refused");
                    assert!(
                        status.message().contains(says),
                        "{says}: {}",
                        status.message()
                    );
                    (Some(status.code()), "submit with a bad spec")
                }
                5 => (
                    good.submit(pb::SubmitRequest {
                        request_id: String::new(),
                        config_toml: spec("sine", 1, 4, 1),
                        name: String::new(),
                        weight: 0,
                    })
                    .await
                    .err()
                    .map(|s| s.code()),
                    "submit without a request id",
                ),
                6 => (
                    good.submit(pb::SubmitRequest {
                        request_id: "keep".into(),
                        config_toml: spec("copy", 9, 4, 1),
                        name: String::new(),
                        weight: 0,
                    })
                    .await
                    .err()
                    .map(|s| s.code()),
                    "a reused request id with another spec",
                ),
                7 => (
                    good.get(pb::GetRequest {
                        id: format!("exp-{k}"),
                    })
                    .await
                    .err()
                    .map(|s| s.code()),
                    "get of an unknown id",
                ),
                8 => (
                    good.results(pb::ResultsRequest {
                        id: id.clone(),
                        generation: Some(99),
                        individual: Some(0),
                        best_genome: false,
                    })
                    .await
                    .err()
                    .map(|s| s.code()),
                    "results of an uncommitted generation",
                ),
                _ => (
                    if k % 100 == 9 {
                        good.submit(pb::SubmitRequest {
                            request_id: "huge".into(),
                            config_toml: huge.clone(),
                            name: String::new(),
                            weight: 0,
                        })
                        .await
                        .err()
                        .map(|s| s.code())
                    } else {
                        good.cancel(pb::CancelRequest { id: id.clone() })
                            .await
                            .err()
                            .map(|s| s.code())
                    },
                    if k % 100 == 9 {
                        "a message over the size limit"
                    } else {
                        "cancel of a finished experiment"
                    },
                ),
            };
            let want = match what {
                "list without a token" | "submit with a wrong token" => Code::Unauthenticated,
                "submit with a bad spec" | "submit without a request id" => Code::InvalidArgument,
                "a reused request id with another spec" => Code::AlreadyExists,
                "get of an unknown id" | "results of an uncommitted generation" => Code::NotFound,
                "a message over the size limit" => Code::OutOfRange,
                _ => Code::FailedPrecondition,
            };
            assert_eq!(code, Some(want), "request {k}: {what}");
            *seen.entry(what.to_string()).or_default() += 1;
        }
        assert_eq!(seen.values().sum::<usize>(), 1000);
        assert_eq!(seen.len(), 9, "{seen:?}");

        // Still healthy: the health service answers without a token, and the API with one.
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
        let h = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            h.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
        let list = good.list(pb::ListRequest {}).await.unwrap().into_inner();
        assert_eq!(list.experiments.len(), 1);
        assert_eq!(
            stored_state(&data),
            before,
            "a refused request changed stored data"
        );
    });
    assert!(service.terminate().success());
}

#[test]
fn workers_that_join_and_die_during_an_experiment_do_not_change_its_results() {
    use modbots_tests::WorkerProcess;
    let root = scratch_dir("service-churn");
    let data = root.join("data");
    let service = ServiceProcess::start(&data, &["--local-workers", "0"], None);
    let join = |threads: &str| {
        WorkerProcess::start_with(&["--threads", threads, "--master", &service.address], None)
    };
    let mut first = join("1");
    let churn = spec("decentralized", 8, 10, 12);
    let rt = runtime();
    let id = rt.block_on(async {
        let mut c = connect(&service.address).await;
        let id = c
            .submit(pb::SubmitRequest {
                request_id: "churn".into(),
                config_toml: churn.clone(),
                name: String::new(),
                weight: 0,
            })
            .await
            .unwrap()
            .into_inner()
            .id;
        let at_generation = |c: &mut ExperimentsClient<tonic::transport::Channel>, g: u64| {
            let (mut c, id) = (c.clone(), id.clone());
            async move {
                let deadline = Instant::now() + Duration::from_secs(300);
                loop {
                    let s = c
                        .get(pb::GetRequest { id: id.clone() })
                        .await
                        .unwrap()
                        .into_inner();
                    if s.generation.is_some_and(|x| x >= g) {
                        return s;
                    }
                    assert!(
                        Instant::now() < deadline,
                        "stuck before generation {g}: {s:?}"
                    );
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        };
        // The only worker dies mid-run; two others join; then one of those hangs with its
        // jobs (SIGSTOP keeps its connections open): they come back long before the 300 s job
        // deadline, as stragglers dispatched again or when its missed heartbeats drop it.
        at_generation(&mut c, 1).await;
        first.kill();
        let mut second = join("1");
        let third = join("2");
        let s = at_generation(&mut c, 3).await;
        assert_eq!(s.state, pb::ExperimentState::Running as i32, "{s:?}");
        second.signal("-STOP");
        let hung = Instant::now();
        let s = wait_final(&mut c, &id).await;
        assert_eq!(s.state, pb::ExperimentState::Finished as i32, "{s:?}");
        assert!(
            hung.elapsed() < Duration::from_secs(120),
            "waited for the job deadline"
        );
        // Whether or not its jobs came back as stragglers first, the hung worker is dropped
        // once it has missed its heartbeats.
        for _ in 0..600 {
            if service.log().contains("stopped heartbeating; dropped") {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        second.signal("-CONT");
        second.kill();
        drop(third);

        // A worker of another build is refused, with a message saying why.
        let mut workers =
            pb::workers_client::WorkersClient::connect(format!("http://{}", service.address))
                .await
                .unwrap();
        let refused = workers
            .register(pb::RegisterRequest {
                address: "127.0.0.1:1".into(),
                threads: 4,
                engine_fingerprint: "modbots-worker 0.0.0 (some other model)".into(),
                version: "0.0.0".into(),
            })
            .await
            .expect_err("a different fingerprint is refused");
        assert_eq!(refused.code(), tonic::Code::FailedPrecondition);
        assert!(
            refused.message().contains("results would differ"),
            "{}",
            refused.message()
        );
        // A heartbeat from a worker the master does not know asks it to register again.
        let unknown = workers
            .heartbeat(pb::HeartbeatRequest { worker_id: 999 })
            .await
            .expect_err("unknown worker");
        assert_eq!(unknown.code(), tonic::Code::NotFound);
        id
    });
    let log = service.log();
    assert_eq!(log.matches(" joined (").count(), 3, "{log}");
    assert!(log.contains("stopped heartbeating; dropped"), "{log}");
    let alone = root.join("alone");
    run_alone(&churn, &alone);
    assert_eq!(
        stored_results(&data.join("runs").join(&id)),
        stored_results(&alone),
        "workers coming and going changed the results"
    );
    assert!(service.terminate().success());
}

#[test]
fn submit_paper_sends_the_four_controllers_once_however_often_it_runs() {
    let root = scratch_dir("service-paper");
    let service = ServiceProcess::start(&root.join("data"), &["--local-workers", "1"], None);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/submit-paper.sh");
    let bin = modbots_tests::binary("modbots");
    for _ in 0..2 {
        let out = std::process::Command::new("bash")
            .arg(&script)
            .arg("1")
            .env("MODBOTS_SERVER", &service.address)
            .env("MODBOTS_BIN", bin.parent().unwrap())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(stdout(&out).lines().count(), 4, "{}", stdout(&out));
    }
    let rt = runtime();
    rt.block_on(async {
        let mut c = connect(&service.address).await;
        let list = c.list(pb::ListRequest {}).await.unwrap().into_inner();
        let mut controllers: Vec<&str> = list
            .experiments
            .iter()
            .map(|e| e.controller.as_str())
            .collect();
        controllers.sort_unstable();
        assert_eq!(
            controllers,
            ["centralized", "copy", "decentralized", "sine"]
        );
        for e in &list.experiments {
            // The paper's presets: population 50, 500 generations.
            assert_eq!((e.population, e.generations, e.seed), (50, 500, 1), "{e:?}");
            c.cancel(pb::CancelRequest { id: e.id.clone() })
                .await
                .unwrap();
        }
        for e in &list.experiments {
            let s = wait_final(&mut c, &e.id).await;
            assert_eq!(s.state, pb::ExperimentState::Cancelled as i32, "{s:?}");
        }
    });
    assert!(service.terminate().success());
}

/// `--max-running 1`: three experiments run one at a time, in submission order, and each one's
/// result equals the same experiment run alone; weights are kept with the experiment.
#[test]
fn admission_runs_experiments_one_at_a_time_in_submission_order() {
    let root = scratch_dir("service-admission");
    let service = ServiceProcess::start(&root.join("data"), &["--max-running", "1"], None);
    let specs: Vec<String> = (1..=3).map(|seed| spec("sine", seed, 4, 3)).collect();
    runtime().block_on(async {
        let mut c = connect(&service.address).await;
        let mut ids = Vec::new();
        for (k, s) in specs.iter().enumerate() {
            let r = c
                .submit(pb::SubmitRequest {
                    request_id: format!("admission-{k}"),
                    config_toml: s.clone(),
                    name: String::new(),
                    weight: k as u32 + 1,
                })
                .await
                .unwrap()
                .into_inner();
            ids.push(r.id);
        }
        // The weight is part of the spec, and bounded.
        for (request_id, weight, code) in [
            ("admission-0", 5, tonic::Code::AlreadyExists),
            ("admission-heavy", 65, tonic::Code::InvalidArgument),
        ] {
            let refused = c
                .submit(pb::SubmitRequest {
                    request_id: request_id.into(),
                    config_toml: specs[0].clone(),
                    name: String::new(),
                    weight,
                })
                .await
                .expect_err("refused");
            assert_eq!(refused.code(), code, "{}", refused.message());
        }
        let deadline = Instant::now() + Duration::from_secs(600);
        loop {
            let list = c.list(pb::ListRequest {}).await.unwrap().into_inner();
            let states: Vec<i32> = list.experiments.iter().map(|s| s.state).collect();
            let running = states
                .iter()
                .filter(|&&s| s == pb::ExperimentState::Running as i32)
                .count();
            assert!(running <= 1, "more than one running: {states:?}");
            // An experiment has started only once every earlier one has finished.
            let started = |s: i32| s != pb::ExperimentState::Queued as i32;
            for k in 1..states.len() {
                if started(states[k]) {
                    assert!(
                        states[..k]
                            .iter()
                            .all(|&s| s == pb::ExperimentState::Finished as i32),
                        "out of submission order: {states:?}"
                    );
                }
            }
            if states
                .iter()
                .all(|&s| s == pb::ExperimentState::Finished as i32)
            {
                let weights: Vec<u32> = list.experiments.iter().map(|s| s.weight).collect();
                assert_eq!(weights, [1, 2, 3]);
                break;
            }
            assert!(Instant::now() < deadline, "not finished: {states:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        for (k, id) in ids.iter().enumerate() {
            let alone = root.join(format!("alone-{k}"));
            run_alone(&specs[k], &alone);
            assert_eq!(
                stored_results(&root.join("data/runs").join(id)),
                stored_results(&alone),
                "{id} differs from the same experiment run alone"
            );
        }
    });
    assert!(service.terminate().success());
    std::fs::remove_dir_all(root).unwrap();
}
