//! Random-input testing of every RPC of the three gRPC services: `Evaluator` (a
//! `modbots-worker serve`), `Experiments` and `Workers` (a `modbots serve`). Each RPC gets a fixed
//! number of structured random messages: valid protobuf whose values are hostile (NaN, infinities,
//! extremes, empty and huge strings, genome trees with cycles and dangling children, networks
//! with unknown activations or damaged packed columns). The generator is seeded (`SEED`; the
//! failing iteration is named), so a failure replays.
//!
//! What must hold: every call ends with an answer or a gRPC status within its deadline; both
//! servers answer a plain call after every message (no crash, no wedged server); accepted
//! evaluations answer every job; no rejected request changes what the service has stored (the
//! experiments' identities and configurations, and a finished experiment's results, are the
//! same after the fuzzing as before); and the service's log shows no panic.

use modbots_common::body::InitialBody;
use modbots_common::rng::{Rng, Stream};
use modbots_common::{ControllerKind, EvalSettings, Genome};
use modbots_proto::network::Column;
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use modbots_proto::pb::workers_client::WorkersClient;
use modbots_proto::{genome_to_proto, settings_to_proto};
use modbots_tests::{ServiceProcess, WorkerProcess, scratch_dir};
use std::time::Duration;
use tokio_stream::StreamExt;
use tonic::transport::Channel;

const SEED: u64 = 17;
const ITERATIONS: u64 = 120;
/// Long enough for any accepted message here (its episodes are at most 18 physics steps).
const DEADLINE: Duration = Duration::from_secs(20);

fn rng(rpc: u64, iteration: u64) -> Rng {
    Rng::new(
        SEED,
        Stream::Mutation {
            generation: rpc,
            individual: iteration,
        },
    )
}

fn f64_hostile(r: &mut Rng) -> f64 {
    let random = r.normal(0.0, 10.0);
    *r.pick(&[
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        0.0,
        -0.0,
        f64::MAX,
        f64::MIN,
        f64::MIN_POSITIVE,
        1e-300,
        1e300,
        -1.0,
        1.0,
        0.02,
        random,
    ])
}

/// Counts that are either tiny or rejected: an accepted episode stays short.
fn count_hostile(r: &mut Rng) -> u32 {
    *r.pick(&[0, 1, 2, 3, u32::MAX, 1 << 31])
}

fn u32_hostile(r: &mut Rng) -> u32 {
    let random = r.next_u64() as u32;
    *r.pick(&[0, 1, 2, 3, 7, 90, 180, 255, 1 << 16, u32::MAX, random])
}

fn u64_hostile(r: &mut Rng) -> u64 {
    let random = r.next_u64();
    *r.pick(&[0, 1, 2, 1000, u64::MAX, 1 << 63, random])
}

fn i64_hostile(r: &mut Rng) -> i64 {
    let random = r.next_u64() as i64;
    *r.pick(&[0, -1, -2, -3, 1, 2, 3, 44, i64::MIN, i64::MAX, random])
}

fn string_hostile(r: &mut Rng) -> String {
    match r.below(8) {
        0 => String::new(),
        1 => "x".repeat(1 << 17),
        2 => "\u{0}\u{1}\u{7f}".into(),
        3 => "../../../../etc/passwd".into(),
        4 => "💥 ünïcødé ∂".into(),
        5 => "' OR 1=1; DROP TABLE experiments; --".into(),
        6 => "modbots-model 1".into(),
        _ => (0..r.below(40))
            .map(|_| char::from(32 + r.below(95) as u8))
            .collect(),
    }
}

fn network(r: &mut Rng) -> pb::Network {
    let (nodes, connections) = (r.below(12), r.below(20));
    // Mostly equally long columns, sometimes one gene more or less in one column.
    let mut len = |n: usize| -> usize {
        match r.below(10) {
            0 => n + 1,
            1 => n.saturating_sub(1),
            _ => n,
        }
    };
    let (keys, biases, responses, activations, aggregations) =
        (len(nodes), len(nodes), len(nodes), len(nodes), len(nodes));
    let (sources, targets, weights, enabled) = (
        len(connections),
        len(connections),
        len(connections),
        len(connections),
    );
    let mut net = pb::Network {
        node_keys: (0..keys).map(|_| i64_hostile(r)).collect(),
        biases: (0..biases).map(|_| f64_hostile(r)).collect(),
        responses: (0..responses).map(|_| f64_hostile(r)).collect(),
        activations: (0..activations)
            .map(|_| *r.pick(&[-1, 0, 1, 2, 3, 99, i32::MAX]))
            .collect(),
        aggregations: (0..aggregations)
            .map(|_| *r.pick(&[-1, 0, 1, 5, 7, 8, i32::MIN]))
            .collect(),
        sources: (0..sources).map(|_| i64_hostile(r)).collect(),
        targets: (0..targets).map(|_| i64_hostile(r)).collect(),
        weights: (0..weights).map(|_| f64_hostile(r)).collect(),
        enabled: (0..enabled).map(|_| r.chance(0.5)).collect(),
    };
    // Sometimes a column's packed bytes are damaged: cut short, random, or with a varint of
    // eleven bytes.
    if r.below(8) == 0 {
        let damage = |bytes: &[u8], r: &mut Rng| -> Vec<u8> {
            match r.below(3) {
                0 => bytes[..bytes.len().saturating_sub(1)].to_vec(),
                1 => (0..r.below(24)).map(|_| r.next_u64() as u8).collect(),
                _ => [bytes, &[0xff; 11]].concat(),
            }
        };
        match r.below(3) {
            0 => net.weights = Column::from_bytes(damage(net.weights.as_bytes(), r)),
            1 => net.sources = Column::from_bytes(damage(net.sources.as_bytes(), r)),
            _ => net.activations = Column::from_bytes(damage(net.activations.as_bytes(), r)),
        }
    }
    net
}

fn genome(r: &mut Rng) -> pb::Genome {
    let n = *r.pick(&[0usize, 1, 2, 3, 5, 12, 60]);
    let modules = (0..n)
        .map(|i| pb::Module {
            angle: *r.pick(&[0, 90, 180, 270, 45, u32::MAX]),
            children: (0..*r.pick(&[0usize, 3, 3, 3, 5]))
                .map(|_| pb::ChildSlot {
                    child: match r.below(4) {
                        0 => None,
                        1 => Some((i + 1 + r.below(3)) as u32),
                        2 => Some(r.below(n.max(1)) as u32),
                        _ => Some(u32_hostile(r)),
                    },
                })
                .collect(),
            sine: r.chance(0.7).then(|| pb::SineParams {
                amplitude: f64_hostile(r),
                phase: f64_hostile(r),
                offset: f64_hostile(r),
            }),
            network: r.chance(0.3).then(|| network(r)),
            clone: r.chance(0.3).then(|| u32_hostile(r)),
        })
        .collect();
    pb::Genome {
        format_version: *r.pick(&[0, 1, 1, 1, 2, u32::MAX]),
        controller: *r.pick(&[-1, 0, 1, 1, 2, 3, 4, 5]),
        modules,
        clones: (0..r.below(3)).map(|_| network(r)).collect(),
        network: r.chance(0.3).then(|| network(r)),
    }
}

fn settings(r: &mut Rng) -> pb::EvalSettings {
    pb::EvalSettings {
        physics_step: f64_hostile(r),
        physics_steps_per_control: count_hostile(r),
        settle_steps: count_hostile(r),
        controller_steps: count_hostile(r),
        end_at_last_call: r.chance(0.5),
        early_stop: r.chance(0.5),
        early_stop_first: count_hostile(r),
        early_stop_every: count_hostile(r),
        early_stop_tolerance: f64_hostile(r),
        angular_speed_cap: f64_hostile(r),
        max_body_speed: f64_hostile(r),
        ctrnn_update: (*r.pick(&["neat-0.92", "corrected", ""])).to_string(),
    }
}

/// A valid genome of a random controller, as a master sends it.
fn valid_genome(r: &mut Rng) -> pb::Genome {
    let kind = *r.pick(&ControllerKind::ALL);
    genome_to_proto(&Genome::random(kind, &InitialBody::default(), r))
}

/// Valid settings of a short episode (at most 18 physics steps).
fn valid_settings() -> pb::EvalSettings {
    settings_to_proto(&EvalSettings {
        settle_steps: 1,
        controller_steps: 2,
        physics_steps_per_control: 3,
        ..EvalSettings::default()
    })
}

/// A valid job, a job with one to three hostile values in it, or a hostile job.
fn job(r: &mut Rng, k: usize) -> pb::EvalJob {
    let mut job = pb::EvalJob {
        job_id: format!("job-{k}"),
        genome: Some(valid_genome(r)),
        settings: Some(valid_settings()),
    };
    match r.below(5) {
        0 | 1 => {}
        2 => {
            job.genome = r.chance(0.8).then(|| genome(r));
            job.settings = r.chance(0.8).then(|| settings(r));
            if r.chance(0.3) {
                job.job_id = string_hostile(r);
            }
        }
        _ => {
            for _ in 0..1 + r.below(3) {
                let g = job.genome.as_mut().expect("a valid genome");
                let s = job.settings.as_mut().expect("valid settings");
                let m = r.below(g.modules.len());
                match r.below(8) {
                    0 => g.modules[m].angle = u32_hostile(r),
                    1 => {
                        if let Some(slot) = g.modules[m].children.first_mut() {
                            slot.child = Some(u32_hostile(r));
                        }
                    }
                    2 => {
                        if let Some(sine) = g.modules[m].sine.as_mut() {
                            sine.amplitude = f64_hostile(r);
                        } else {
                            g.modules[m].clone = Some(u32_hostile(r));
                        }
                    }
                    3 => g.controller = *r.pick(&[-1, 0, 5, i32::MAX]),
                    4 => s.physics_step = f64_hostile(r),
                    5 => s.max_body_speed = f64_hostile(r),
                    6 => s.angular_speed_cap = f64_hostile(r),
                    _ => s.ctrnn_update = string_hostile(r),
                }
            }
        }
    }
    job
}

fn evaluate_request(r: &mut Rng) -> pb::EvaluateRequest {
    pb::EvaluateRequest {
        jobs: (0..r.below(5)).map(|k| job(r, k)).collect(),
        // Cancellations of jobs of this message, of jobs never sent, and of hostile ids.
        cancel: (0..r.below(4))
            .map(|_| match r.below(3) {
                0 => format!("job-{}", r.below(5)),
                1 => format!("job-{}", 5 + r.below(1000)),
                _ => string_hostile(r),
            })
            .collect(),
    }
}

/// A run configuration with hostile values in place of good ones, or no TOML at all.
fn config(r: &mut Rng) -> String {
    let value = |r: &mut Rng, good: &str| -> String {
        match r.below(6) {
            0 => good.to_string(),
            1 => format!("{}", f64_hostile(r)),
            2 => format!("{}", i64_hostile(r)),
            3 => format!("\"{}\"", string_hostile(r).replace(['"', '\\', '\n'], "")),
            4 => "[1, 2, 3]".into(),
            _ => good.to_string(),
        }
    };
    if r.chance(0.4) {
        return format!(
            "controller = \"{}\"\nseed = {}\npopulation = 4\ngenerations = 1\n",
            r.pick(&["sine", "centralized", "decentralized", "copy"]),
            r.below(1000)
        );
    }
    if r.chance(0.15) {
        return string_hostile(r);
    }
    let mut text = format!(
        "controller = {}\nseed = {}\npopulation = {}\ngenerations = {}\n",
        value(r, "\"sine\""),
        value(r, "3"),
        value(r, "4"),
        value(r, "1"),
    );
    if r.chance(0.5) {
        text += &format!(
            "[eval]\nsettle_steps = {}\ncontroller_steps = {}\nphysics_step = {}\n",
            value(r, "1"),
            value(r, "1"),
            value(r, "0.02"),
        );
    }
    if r.chance(0.2) {
        text += &format!("{} = {}\n", string_hostile(r).replace(['=', '\n'], ""), 1);
    }
    text
}

/// Runs `call` with the deadline: an answer or a status, never a hang.
async fn within<T>(what: &str, call: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(DEADLINE, call)
        .await
        .unwrap_or_else(|_| panic!("{what}: no answer within {DEADLINE:?}"))
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn hostile_messages_to_the_evaluator_are_answered_and_never_crash_it() {
    let worker = WorkerProcess::start(2);
    runtime().block_on(async {
        let channel = Channel::from_shared(format!("http://{}", worker.address))
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut c = EvaluatorClient::new(channel);
        // (results that are ok, results that are failed, requests refused)
        let mut seen = (0, 0, 0);
        for i in 0..ITERATIONS {
            let what = format!("Evaluate, seed {SEED} iteration {i}");
            let request = evaluate_request(&mut rng(1, i));
            let jobs = request.jobs.len();
            match within(&what, c.evaluate(request.clone())).await {
                Ok(stream) => {
                    let results: Vec<_> = within(&what, stream.into_inner().collect::<Vec<_>>())
                        .await
                        .into_iter()
                        .collect::<Result<_, _>>()
                        .unwrap_or_else(|e| panic!("{what}: the stream broke: {e}"));
                    assert_eq!(results.len(), jobs, "{what}: a job went unanswered");
                    for r in &results {
                        if r.status == pb::EvalStatus::Ok as i32 {
                            seen.0 += 1;
                        } else {
                            seen.1 += 1;
                        }
                    }
                }
                Err(status) => {
                    assert_ne!(status.code(), tonic::Code::Unknown, "{what}");
                    seen.2 += 1;
                }
            }
            let what = format!("EvaluateStream, seed {SEED} iteration {i}");
            let requests: Vec<_> = (0..1 + i % 3)
                .map(|k| evaluate_request(&mut rng(2, i * 3 + k)))
                .collect();
            if let Ok(stream) = within(&what, c.evaluate_stream(tokio_stream::iter(requests))).await
            {
                within(&what, stream.into_inner().collect::<Vec<_>>()).await;
            }
            within(&format!("Info after {what}"), c.info(pb::InfoRequest {}))
                .await
                .unwrap_or_else(|e| panic!("the worker stopped answering after {what}: {e}"));
        }
        // The generator reaches all three outcomes, or the test would prove little.
        eprintln!("Evaluate: (ok, failed, refused) = {seen:?}");
        assert!(
            seen.0 > 0 && seen.1 > 0 && seen.2 > 0,
            "(ok, failed, refused) = {seen:?}"
        );
    });
}

/// What a rejected request must not change: every experiment's identity and configuration.
fn stored(list: &pb::ListResponse) -> Vec<(String, String, String, String, u32)> {
    list.experiments
        .iter()
        .map(|e| {
            (
                e.id.clone(),
                e.name.clone(),
                e.request_id.clone(),
                e.config_toml.clone(),
                e.weight,
            )
        })
        .collect()
}

#[test]
fn hostile_messages_to_the_service_change_nothing_stored_and_never_crash_it() {
    let root = scratch_dir("rpc-fuzz-service");
    let data = root.join("data");
    // One finished experiment, run by a local worker, whose results must survive the fuzzing.
    let finished_spec = "controller = \"copy\"\nseed = 2\npopulation = 4\ngenerations = 1\n";
    let (finished, before) = {
        let service = ServiceProcess::start(&data, &["--local-workers", "1"], None);
        let rt = runtime();
        let out = rt.block_on(async {
            let mut c = ExperimentsClient::connect(format!("http://{}", service.address))
                .await
                .unwrap();
            let id = c
                .submit(pb::SubmitRequest {
                    request_id: "finished".into(),
                    config_toml: finished_spec.into(),
                    name: "finished".into(),
                    weight: 1,
                })
                .await
                .unwrap()
                .into_inner()
                .id;
            let deadline = std::time::Instant::now() + Duration::from_secs(300);
            loop {
                let s = c.get(pb::GetRequest { id: id.clone() }).await.unwrap();
                if s.into_inner().state == pb::ExperimentState::Finished as i32 {
                    break;
                }
                assert!(
                    std::time::Instant::now() < deadline,
                    "the experiment did not finish"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            let results = c
                .results(pb::ResultsRequest {
                    id: id.clone(),
                    generation: None,
                    individual: None,
                    best_genome: true,
                })
                .await
                .unwrap()
                .into_inner();
            (id, results)
        });
        assert!(service.terminate().success());
        out
    };

    // The fuzzing, on a service without workers: nothing it accepts can run, so what is stored
    // changes only by what the fuzzer's accepted requests add.
    let service = ServiceProcess::start(&data, &["--local-workers", "0"], None);
    runtime().block_on(async {
        let channel = Channel::from_shared(format!("http://{}", service.address))
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut c = ExperimentsClient::new(channel.clone());
        let mut w = WorkersClient::new(channel);
        let list = |c: &mut ExperimentsClient<Channel>| {
            let mut c = c.clone();
            async move {
                within("List", c.list(pb::ListRequest {}))
                    .await
                    .expect("List answers")
                    .into_inner()
            }
        };
        let ids = |r: &mut Rng, known: &[(String, String, String, String, u32)]| -> String {
            match r.below(4) {
                0 if !known.is_empty() => known[r.below(known.len())].0.clone(),
                1 if !known.is_empty() => format!("{}x", known[r.below(known.len())].0),
                _ => string_hostile(r),
            }
        };
        let (mut created, mut refused) = (0, 0);
        for i in 0..ITERATIONS {
            let known = stored(&list(&mut c).await);
            let r = &mut rng(3, i);
            let what = format!("seed {SEED} iteration {i}");
            // Submit: accepted requests add exactly one experiment (or name an existing one).
            let submit = pb::SubmitRequest {
                request_id: if r.chance(0.7) {
                    format!("fuzz-{i}")
                } else {
                    string_hostile(r)
                },
                config_toml: config(r),
                name: string_hostile(r),
                weight: u32_hostile(r),
            };
            let accepted = within(&what, c.submit(submit)).await;
            let after = stored(&list(&mut c).await);
            match accepted {
                Ok(reply) if reply.get_ref().created => {
                    created += 1;
                    assert_eq!(after.len(), known.len() + 1, "Submit, {what}");
                    assert!(
                        known.iter().all(|e| after.contains(e)),
                        "Submit, {what}: an earlier experiment changed"
                    );
                }
                other => {
                    refused += usize::from(other.is_err());
                    assert_eq!(
                        after, known,
                        "a rejected or repeated Submit changed the store, {what}"
                    );
                }
            }
            let known = after;
            // Get, Watch, Results with hostile ids and numbers; Cancel only of unknown ids (a
            // cancel of a known one is accepted and changes its state).
            let _ = within(&what, c.get(pb::GetRequest { id: ids(r, &known) })).await;
            if let Ok(stream) = within(
                &what,
                c.watch(pb::WatchRequest {
                    id: ids(r, &known),
                    from_generation: u64_hostile(r),
                }),
            )
            .await
            {
                // A watch of a live experiment goes on; its first event is enough.
                let mut stream = stream.into_inner();
                let _ = tokio::time::timeout(Duration::from_millis(200), stream.next()).await;
            }
            let _ = within(
                &what,
                c.results(pb::ResultsRequest {
                    id: ids(r, &known),
                    generation: r.chance(0.5).then(|| u64_hostile(r)),
                    individual: r.chance(0.5).then(|| u32_hostile(r)),
                    best_genome: r.chance(0.5),
                }),
            )
            .await;
            let unknown = format!("{}-unknown", string_hostile(r));
            let cancel = within(&what, c.cancel(pb::CancelRequest { id: unknown })).await;
            assert!(
                cancel.is_err(),
                "Cancel of an unknown id was accepted, {what}"
            );
            // Workers: hostile registrations and heartbeats.
            let _ = within(
                &what,
                w.register(pb::RegisterRequest {
                    address: string_hostile(r),
                    threads: u32_hostile(r),
                    engine_fingerprint: string_hostile(r),
                    version: string_hostile(r),
                }),
            )
            .await;
            let _ = within(
                &what,
                w.heartbeat(pb::HeartbeatRequest {
                    worker_id: u64_hostile(r),
                }),
            )
            .await;
            assert_eq!(
                stored(&list(&mut c).await),
                known,
                "a read, a rejected cancel or a worker call changed the store, {what}"
            );
        }
        eprintln!("Submit: created {created}, refused {refused}");
        assert!(
            created > 0 && refused > 0,
            "created {created}, refused {refused}"
        );
        // The finished experiment's results are as they were.
        let now = within(
            "Results",
            c.results(pb::ResultsRequest {
                id: finished.clone(),
                generation: None,
                individual: None,
                best_genome: true,
            }),
        )
        .await
        .unwrap()
        .into_inner();
        assert_eq!(now, before, "the finished experiment's results changed");
    });
    let log = service.log();
    assert!(!log.contains("panicked"), "{log}");
    assert!(service.terminate().success());
}
