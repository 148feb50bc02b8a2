//! Evaluation on remote workers over gRPC, with fault-tolerant scheduling.
//!
//! Every job is `Pending → InFlight { worker } → Done`. Each worker gets as many jobs in flight
//! as it has threads. A worker that disconnects, errs, misses the deadline or sends a malformed
//! result has produced no result: the job goes back to `Pending` for any worker, so timing never
//! decides a result. A worker that sends a malformed result is quarantined; one that fails is
//! retried with exponential backoff. A `failed` result (the health guard) from a worker with
//! the right engine fingerprint is deterministic and is recorded at once. A job that loses its
//! workers three times is reported, and still only re-dispatched. While no worker is usable the
//! run waits and says so.

use crate::wire::{job_to_proto, result_from_proto};
use anyhow::{Context, bail};
use modbots_common::{EvalSettings, Genome};
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_worker::episode::Evaluation;
use modbots_worker::model::engine_fingerprint;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tonic::transport::{Channel, Endpoint};

/// One connected worker.
#[derive(Clone)]
struct Worker {
    address: String,
    client: EvaluatorClient<Channel>,
    threads: usize,
}

/// A pool of remote workers.
pub struct RemotePool {
    runtime: tokio::runtime::Runtime,
    workers: Vec<Worker>,
    deadline: Duration,
}

struct Shared {
    pending: VecDeque<usize>,
    results: Vec<Option<Evaluation>>,
    losses: Vec<u32>,
    remaining: usize,
    quarantined: Vec<bool>,
}

impl RemotePool {
    /// Connects to every address, checks each worker's engine fingerprint against this
    /// build's, and refuses the pool if any differs.
    pub fn connect(addresses: &[String], deadline: Duration) -> anyhow::Result<RemotePool> {
        // The scheduler only waits on the network: one runtime thread leaves the cores to the
        // workers (local ones share this machine).
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .context("cannot start the runtime")?;
        let expected = engine_fingerprint();
        let workers = runtime.block_on(async {
            let mut workers = Vec::new();
            for address in addresses {
                let uri = if address.contains("://") { address.clone() } else { format!("http://{address}") };
                let channel = Endpoint::from_shared(uri)
                    .with_context(|| format!("bad worker address {address:?}"))?
                    .connect_timeout(Duration::from_secs(10))
                    .tcp_nodelay(true)
                    .connect()
                    .await
                    .with_context(|| format!("cannot connect to worker {address}"))?;
                let mut client = EvaluatorClient::new(channel).max_decoding_message_size(64 << 20).max_encoding_message_size(256 << 20);
                let info = client.info(pb::InfoRequest {}).await.with_context(|| format!("worker {address}: Info failed"))?.into_inner();
                if info.engine_fingerprint != expected {
                    bail!(
                        "worker {address} runs engine `{}`, this master expects `{expected}`: its results would differ, so it is refused",
                        info.engine_fingerprint
                    );
                }
                workers.push(Worker { address: address.clone(), client, threads: info.threads.max(1) as usize });
            }
            Ok::<_, anyhow::Error>(workers)
        })?;
        if workers.is_empty() {
            bail!("no workers given");
        }
        Ok(RemotePool {
            runtime,
            workers,
            deadline,
        })
    }

    /// Total threads over the pool.
    pub fn threads(&self) -> usize {
        self.workers.iter().map(|w| w.threads).sum()
    }

    /// Evaluates every genome; `results[i]` belongs to `genomes[i]`. Fails only when every
    /// worker has been quarantined with jobs still pending (no usable worker is left).
    pub fn evaluate(
        &self,
        genomes: &[&Genome],
        settings: &EvalSettings,
    ) -> anyhow::Result<Vec<Evaluation>> {
        let jobs: Arc<Vec<(pb::EvalJob, usize)>> = Arc::new(
            genomes
                .iter()
                .enumerate()
                .map(|(i, g)| (job_to_proto(i.to_string(), g, settings), g.module_count()))
                .collect(),
        );
        let shared = Arc::new(Mutex::new(Shared {
            pending: (0..genomes.len()).collect(),
            results: vec![None; genomes.len()],
            losses: vec![0; genomes.len()],
            remaining: genomes.len(),
            quarantined: vec![false; self.workers.len()],
        }));
        let deadline = self.deadline;
        self.runtime.block_on(async {
            let mut tasks = Vec::new();
            for (w, worker) in self.workers.iter().enumerate() {
                for _ in 0..worker.threads {
                    let (worker, shared, jobs) = (worker.clone(), shared.clone(), jobs.clone());
                    tasks.push(tokio::spawn(slot(w, worker, shared, jobs, deadline)));
                }
            }
            for t in tasks {
                let _ = t.await;
            }
        });
        let mut s = shared.lock().expect("scheduler lock");
        if s.remaining > 0 {
            bail!(
                "every worker was quarantined with {} of {} jobs not done",
                s.remaining,
                genomes.len()
            );
        }
        Ok(s.results
            .iter_mut()
            .map(|r| r.take().expect("every job done"))
            .collect())
    }
}

/// One in-flight slot of one worker: takes pending jobs one at a time until none is left.
async fn slot(
    w: usize,
    mut worker: Worker,
    shared: Arc<Mutex<Shared>>,
    jobs: Arc<Vec<(pb::EvalJob, usize)>>,
    deadline: Duration,
) {
    let mut backoff = Duration::from_millis(100);
    loop {
        let job = {
            let mut s = shared.lock().expect("scheduler lock");
            if s.remaining == 0 || s.quarantined[w] {
                return;
            }
            s.pending.pop_front()
        };
        let Some(i) = job else {
            // Nothing pending, but jobs are in flight elsewhere and may come back.
            tokio::time::sleep(Duration::from_millis(2)).await;
            continue;
        };
        let (message, modules) = &jobs[i];
        let call = async {
            let mut stream = worker
                .client
                .evaluate(pb::EvaluateRequest {
                    jobs: vec![message.clone()],
                })
                .await?
                .into_inner();
            stream.message().await
        };
        let outcome = tokio::time::timeout(deadline, call).await;
        // Book the outcome under the lock; the guard must not live across an await.
        let quarantined = {
            let mut s = shared.lock().expect("scheduler lock");
            let lost = match outcome {
                Ok(Ok(Some(r))) if r.job_id == message.job_id => {
                    match result_from_proto(&r, *modules) {
                        Ok(e) => {
                            // Idempotent by job id: a job already done keeps its first result.
                            if s.results[i].is_none() {
                                s.results[i] = Some(e);
                                s.remaining -= 1;
                            }
                            None
                        }
                        Err(why) => {
                            s.quarantined[w] = true;
                            Some(format!("sent a malformed result ({why}); quarantined"))
                        }
                    }
                }
                Ok(Ok(Some(r))) => {
                    s.quarantined[w] = true;
                    Some(format!(
                        "answered job {} with job {}; quarantined",
                        message.job_id, r.job_id
                    ))
                }
                Ok(Ok(None)) => Some("closed the stream without a result".into()),
                Ok(Err(status)) => Some(format!("failed: {status}")),
                Err(_) => Some(format!("missed the {}s deadline", deadline.as_secs())),
            };
            match lost {
                None => None,
                Some(why) => {
                    s.pending.push_back(i);
                    s.losses[i] += 1;
                    eprintln!(
                        "modbots: worker {} {why}; job {i} goes back to the queue",
                        worker.address
                    );
                    if s.losses[i] == 3 {
                        eprintln!(
                            "modbots: WARNING: job {i} has lost its worker 3 times; it is still re-dispatched"
                        );
                    }
                    if s.quarantined.iter().all(|&q| q) {
                        eprintln!(
                            "modbots: every worker is quarantined; the run waits for a worker (restart the workers and the run)"
                        );
                    }
                    Some(s.quarantined[w])
                }
            }
        };
        match quarantined {
            None => {
                backoff = Duration::from_millis(100);
                continue;
            }
            Some(true) => return,
            Some(false) => {}
        }
        // Back off before trying this worker again (tonic re-dials a lost connection lazily).
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(Duration::from_secs(30));
    }
}
