//! Chaos: a seeded scenario of faults at random times over 8 experiments of all four
//! controllers, on `modbots serve` with workers that join it. Workers are killed (SIGKILL),
//! stopped and continued (SIGSTOP, SIGCONT) and started; the master is killed (SIGKILL) and
//! restarted on the same data directory and port. The master reaches every worker through a
//! fault-injecting TCP proxy of this test's own (each worker advertises its proxy), which delays
//! every chunk for a while, resets every connection, or holds all traffic for a few seconds (a
//! partition) and then lets it through, or stalls chunks at random for a retransmission's time
//! (a lossy link, as TCP shows it to the programs). Every kind happens at least once.
//!
//! A second scenario (root only) also puts every worker in a network namespace of its own,
//! joined to the master's by a veth pair (`modbots_tests::netns`), and sets links down for a
//! few seconds and up again: a partition below TCP, which cuts the worker's heartbeats and the
//! master's calls alike.
//!
//! After the scenario:
//! * every experiment has finished, and its stored individuals are bit-identical to the same
//!   experiment run undisturbed by `modbots run` (the baselines run in this test);
//! * `PRAGMA integrity_check` said `ok` for every SQLite file after every kill of the master;
//! * no log of the service shows a panic.
//!
//! The tests (`tests/tests/chaos.rs`) run one scenario each; `chaos-soak` (`src/bin/chaos-soak.rs`)
//! runs them one after another for as long as asked. A failure names its seed and the faults
//! injected so far.
use crate::netns::{MASTER_IP, MASTER_NAMESPACE, Network, NsLink, PROXY_IP};
use crate::{ServiceProcess, Tmpfs, WorkerProcess, free_port, run_alone, stored_results};
use modbots_common::rng::{Rng, Stream};
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A fault-injecting TCP proxy in front of one worker: what the master dials.
#[derive(Clone)]
struct Link {
    /// host:port the master dials (the worker advertises it).
    address: String,
    state: Arc<Mutex<LinkState>>,
}

#[derive(Default)]
struct LinkState {
    /// The worker's own address, once it listens.
    target: Option<String>,
    /// Every chunk waits this long, until `delay_until`.
    delay: Duration,
    delay_until: Option<Instant>,
    /// Nothing passes until then (a partition).
    held_until: Option<Instant>,
    /// Bumped by a reset: connections of an older epoch are closed.
    epoch: u64,
    /// Until `lossy_until`, each chunk waits a retransmission timeout with this probability.
    loss: f64,
    lossy_until: Option<Instant>,
    /// The loss draws (xorshift; the order chunks come in is the scheduler's anyway).
    draws: u64,
}

impl Link {
    /// Starts the proxy on `rt`, listening on a free port of `ip`.
    fn start(rt: &tokio::runtime::Runtime, ip: &str) -> Link {
        let listener = rt.block_on(tokio::net::TcpListener::bind((ip, 0))).unwrap();
        let link = Link {
            address: listener.local_addr().unwrap().to_string(),
            state: Arc::new(Mutex::new(LinkState {
                draws: 0x9E37_79B9_7F4A_7C15,
                ..LinkState::default()
            })),
        };
        let accepting = link.clone();
        rt.spawn(async move {
            while let Ok((inbound, _)) = listener.accept().await {
                let link = accepting.clone();
                tokio::spawn(async move { link.carry(inbound).await });
            }
        });
        link
    }

    fn set_target(&self, target: &str) {
        self.state.lock().unwrap().target = Some(target.to_string());
    }

    fn delay(&self, delay: Duration, lasting: Duration) {
        let mut s = self.state.lock().unwrap();
        s.delay = delay;
        s.delay_until = Some(Instant::now() + lasting);
    }

    fn partition(&self, lasting: Duration) {
        self.state.lock().unwrap().held_until = Some(Instant::now() + lasting);
    }

    /// Makes the link lossy for `lasting`: a chunk is lost with probability `p` and comes
    /// after TCP's retransmission timeout (200 ms at least on Linux) instead.
    fn lose(&self, p: f64, lasting: Duration) {
        let mut s = self.state.lock().unwrap();
        s.loss = p;
        s.lossy_until = Some(Instant::now() + lasting);
    }

    fn reset(&self) {
        self.state.lock().unwrap().epoch += 1;
    }

    /// One connection: both directions, chunk by chunk, as the faults say.
    async fn carry(self, inbound: tokio::net::TcpStream) {
        let (target, epoch) = loop {
            let (target, epoch) = {
                let s = self.state.lock().unwrap();
                (s.target.clone(), s.epoch)
            };
            match target {
                Some(t) => break (t, epoch),
                None => tokio::time::sleep(Duration::from_millis(20)).await,
            }
        };
        let Ok(outbound) = tokio::net::TcpStream::connect(&target).await else {
            return;
        };
        let (a_read, a_write) = inbound.into_split();
        let (b_read, b_write) = outbound.into_split();
        tokio::select! {
            () = self.pipe(a_read, b_write, epoch) => {}
            () = self.pipe(b_read, a_write, epoch) => {}
        }
    }

    async fn pipe(
        &self,
        mut from: tokio::net::tcp::OwnedReadHalf,
        mut to: tokio::net::tcp::OwnedWriteHalf,
        epoch: u64,
    ) {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut buffer = vec![0u8; 64 * 1024];
        loop {
            let n = match from.read(&mut buffer).await {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            loop {
                let (held, delay) = {
                    let mut s = self.state.lock().unwrap();
                    if s.epoch != epoch {
                        return;
                    }
                    let now = Instant::now();
                    let lost = s.lossy_until.is_some_and(|u| u > now) && {
                        s.draws ^= s.draws << 13;
                        s.draws ^= s.draws >> 7;
                        s.draws ^= s.draws << 17;
                        (s.draws >> 11) as f64 / (1u64 << 53) as f64 <= s.loss
                    };
                    let retransmit = Duration::from_millis(200 + s.draws % 800);
                    let delay = s.delay_until.filter(|u| *u > now).map(|_| s.delay);
                    (
                        s.held_until.filter(|u| *u > now).map(|u| u - now),
                        match (delay, lost) {
                            (d, true) => Some(d.unwrap_or_default() + retransmit),
                            (d, false) => d,
                        },
                    )
                };
                if let Some(h) = held {
                    // Checked again after each wait: a reset during a partition closes it.
                    tokio::time::sleep(h.min(Duration::from_millis(200))).await;
                    continue;
                }
                if let Some(d) = delay {
                    tokio::time::sleep(d).await;
                }
                break;
            }
            if self.state.lock().unwrap().epoch != epoch {
                return;
            }
            if to.write_all(&buffer[..n]).await.is_err() {
                return;
            }
        }
    }
}

const CONTROLLERS: [&str; 4] = ["sine", "centralized", "decentralized", "copy"];
/// The longest a scenario may take before the test fails.
const DEADLINE: Duration = Duration::from_secs(300);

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
fn states(
    rt: &tokio::runtime::Runtime,
    address: &str,
    token: Option<&str>,
) -> Option<Vec<pb::ExperimentStatus>> {
    rt.block_on(async {
        let mut c = client(address, token).await.ok()?;
        let list = tokio::time::timeout(Duration::from_secs(5), c.list(pb::ListRequest {}))
            .await
            .ok()?
            .ok()?;
        Some(list.into_inner().experiments)
    })
}

/// A client of the service, presenting `token` if given.
async fn client(
    address: &str,
    token: Option<&str>,
) -> Result<
    ExperimentsClient<
        tonic::service::interceptor::InterceptedService<tonic::transport::Channel, PresentToken>,
    >,
    tonic::transport::Error,
> {
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{address}"))
        .expect("an address")
        .connect()
        .await?;
    let token = token.map(|t| Token::new(t).expect("a valid token"));
    Ok(ExperimentsClient::with_interceptor(
        channel,
        PresentToken::new(token.as_ref()),
    ))
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    KillWorker,
    StopWorker,
    NewWorker,
    KillMaster,
    Delay,
    Reset,
    Partition,
    Loss,
    LinkDown,
    FillDisk,
}

impl Fault {
    /// How a summary names the kind.
    fn name(self) -> &'static str {
        match self {
            Fault::KillWorker => "worker kills",
            Fault::StopWorker => "worker stops",
            Fault::NewWorker => "joins",
            Fault::KillMaster => "master kills",
            Fault::Delay => "delays",
            Fault::Reset => "resets",
            Fault::Partition => "partitions",
            Fault::Loss => "lossy spells",
            Fault::LinkDown => "links down",
            Fault::FillDisk => "full disks",
        }
    }
}

/// What a scenario is: its seed, and which faults beyond the processes' and the proxy's.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    /// The seed of its schedule.
    pub seed: u64,
    /// The data directory on a tmpfs that is filled to ENOSPC at random times (root).
    pub disk: bool,
    /// Every worker in a network namespace of its own whose link goes down (root).
    pub links: bool,
}

/// What a scenario did.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Its seed.
    pub seed: u64,
    /// How long it took.
    pub elapsed: Duration,
    /// Faults injected, by kind.
    pub faults: BTreeMap<&'static str, usize>,
    /// Full disks that stopped the master (the others came when it had nothing to commit).
    pub disk_stops: usize,
    /// Workers the master dropped for missing their heartbeats.
    pub drops: usize,
    /// Experiments that finished.
    pub finished: usize,
    /// Experiments whose stored individuals differ from their undisturbed runs (by number
    /// and controller): none, or the system lost or corrupted a result.
    pub mismatches: Vec<String>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let total: usize = self.faults.values().sum();
        write!(
            f,
            "seed {}: {total} faults in {:.0?} (",
            self.seed, self.elapsed
        )?;
        let kinds: Vec<String> = self
            .faults
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        write!(
            f,
            "{}); {} full disks stopped the master; the master dropped a silent worker {} times; {} experiments finished, {} differ from their undisturbed runs",
            kinds.join(", "),
            self.disk_stops,
            self.drops,
            self.finished,
            self.mismatches.len()
        )
    }
}

/// The experiments of every scenario (8: two seeds of each controller, small populations).
pub fn specs() -> Vec<String> {
    CONTROLLERS
        .iter()
        .flat_map(|c| {
            (1..=2).map(move |seed| {
                format!("controller = \"{c}\"\nseed = {seed}\npopulation = 10\ngenerations = 8\n")
            })
        })
        .collect()
}

/// Runs every experiment of [`specs`] alone and undisturbed into `root/baseline-K`: what the
/// scenarios' results must equal. The same for every seed, so a soak makes them once.
pub fn baselines(root: &Path) -> Vec<PathBuf> {
    std::fs::create_dir_all(root).unwrap();
    let specs = specs();
    let baselines: Vec<PathBuf> = (0..specs.len())
        .map(|k| root.join(format!("baseline-{k}")))
        .collect();
    for (spec, dir) in specs.iter().zip(&baselines) {
        run_alone(spec, dir);
    }
    baselines
}

/// One scenario in `root` (created), against `baselines`. It panics, naming the seed and the
/// faults so far, if the experiments do not finish in time, a store fails its integrity check,
/// a full disk does not stop the master as it must, or a log shows a panic; differences from
/// the baselines are returned in the summary.
pub fn scenario(root: &Path, baselines: &[PathBuf], options: Options) -> Summary {
    let Options { seed, disk, links } = options;
    std::fs::create_dir_all(root).unwrap();
    let specs = specs();

    let fs = disk.then(|| Tmpfs::mount(&root.join("fs"), "64m"));
    let data = fs
        .as_ref()
        .map_or(root.join("data"), |fs| fs.0.join("data"));
    // Between namespaces the master listens off loopback, so with a token.
    let token = links.then_some("chaos-links-token-0123456789");
    // Shared by `join` (which adds namespaces) and the faults (which set links down and up).
    let network =
        std::cell::RefCell::new(links.then(|| Network::new().unwrap_or_else(|e| panic!("{e}"))));
    let set_link = |link: &NsLink, up: bool| {
        network.borrow().as_ref().expect("namespaces").set(link, up);
    };
    let address = format!(
        "{}:{}",
        if links { MASTER_IP } else { "127.0.0.1" },
        free_port()
    );
    let serve = |data: &Path| {
        ServiceProcess::start_in(
            links.then_some(MASTER_NAMESPACE),
            data,
            &address,
            &["--local-workers", "0"],
            token,
        )
    };
    // The proxies run on a runtime of their own, beside the test's.
    let net = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let join = || {
        // Between namespaces the proxy listens where the master's namespace reaches it.
        let link = Link::start(&net, if links { PROXY_IP } else { "127.0.0.1" });
        let namespace: Option<NsLink> = network
            .borrow_mut()
            .as_mut()
            .map(|n| n.add().unwrap_or_else(|e| panic!("{e}")));
        let listen = namespace
            .as_ref()
            .map_or("127.0.0.1:0".to_string(), |n| format!("{}:0", n.inside));
        let worker = WorkerProcess::start_in(
            namespace.as_ref().map(|n| n.namespace.as_str()),
            &listen,
            &[
                "--threads",
                "1",
                "--master",
                &address,
                "--advertise",
                &link.address,
            ],
            token,
        );
        link.set_target(&worker.address);
        (worker, link, namespace)
    };
    let mut service = Some(serve(&data));
    let mut logs = String::new();
    let mut workers: Vec<(WorkerProcess, Link, Option<NsLink>)> = (0..2).map(|_| join()).collect();
    let rt = runtime();
    rt.block_on(async {
        let mut c = client(&address, token).await.unwrap();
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
        Fault::Delay,
        Fault::Reset,
        Fault::Partition,
        Fault::Loss,
    ];
    if disk {
        first.push(Fault::FillDisk);
    }
    if links {
        first.push(Fault::LinkDown);
    }
    rng.shuffle(&mut first);
    let mut injected: Vec<Fault> = Vec::new();
    // Full disks that stopped the master (the others came when it had nothing to commit).
    let mut disk_stops = 0;
    // Stopped workers (by index into `workers`) and when they continue.
    let mut stopped: Vec<(usize, Instant)> = Vec::new();
    // Links set down, and when they come up again.
    let mut down: Vec<(NsLink, Instant)> = Vec::new();
    let started = Instant::now();
    let finished = |states: &[pb::ExperimentStatus]| {
        states.len() == specs.len()
            && states
                .iter()
                .all(|e| e.state == pb::ExperimentState::Finished as i32)
    };
    loop {
        if states(&rt, &address, token).is_some_and(|s| finished(&s))
            && injected.len() >= first.len()
        {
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
                workers[w].0.signal("-CONT");
                false
            } else {
                true
            }
        });
        down.retain(|(link, at)| {
            if *at <= now {
                set_link(link, true);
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
                Fault::Delay,
                Fault::Reset,
                Fault::Partition,
                Fault::Loss,
                if disk {
                    Fault::FillDisk
                } else {
                    Fault::NewWorker
                },
                if links { Fault::LinkDown } else { Fault::Delay },
            ])
        };
        let running: Vec<usize> = (0..workers.len())
            .filter(|w| !stopped.iter().any(|s| s.0 == *w))
            .collect();
        match fault {
            // Always keep one worker that is neither stopped nor about to be killed.
            Fault::KillWorker if running.len() > 1 => {
                let w = running[rng.below(running.len())];
                workers[w].0.kill();
                workers.remove(w);
                for s in &mut stopped {
                    if s.0 > w {
                        s.0 -= 1;
                    }
                }
            }
            Fault::StopWorker if running.len() > 1 => {
                let w = running[rng.below(running.len())];
                workers[w].0.signal("-STOP");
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
            Fault::Delay => {
                let link = &workers[rng.below(workers.len())].1;
                let delay = Duration::from_millis(20 + rng.below(130) as u64);
                link.delay(delay, Duration::from_millis(1000 + rng.below(3000) as u64));
            }
            Fault::Reset => workers[rng.below(workers.len())].1.reset(),
            Fault::Partition => {
                let link = &workers[rng.below(workers.len())].1;
                link.partition(Duration::from_millis(1000 + rng.below(3000) as u64));
            }
            Fault::Loss => {
                let link = &workers[rng.below(workers.len())].1;
                let p = 0.1 + 0.3 * rng.uniform();
                link.lose(p, Duration::from_millis(2000 + rng.below(4000) as u64));
            }
            // A link already down is not set down again (it comes up on its own schedule).
            Fault::LinkDown => {
                let w = rng.below(workers.len());
                let ns = workers[w].2.clone().expect("a namespace");
                if !down.iter().any(|(l, _)| l.device == ns.device) {
                    set_link(&ns, false);
                    let lasting = Duration::from_millis(1000 + rng.below(4000) as u64);
                    down.push((ns, now + lasting));
                }
            }
            Fault::FillDisk if injected.iter().filter(|f| **f == Fault::FillDisk).count() < 2 => {
                let fs = fs.as_ref().expect("a tmpfs");
                let filler = fs.fill();
                // The master stops at its next commit; with nothing left to commit it goes on.
                let mut running = service.take().expect("the service runs");
                match running.wait_exit(Duration::from_secs(30)) {
                    Some(status) => {
                        disk_stops += 1;
                        let log = running.log();
                        assert!(!status.success(), "seed {seed}: {log}");
                        assert!(
                            log.contains(&format!("mounted at {}) is full", fs.0.display())),
                            "seed {seed}, after the disk filled: {log}"
                        );
                        logs += &log;
                        std::fs::remove_file(filler).unwrap();
                        integrity(&data, &format!("seed {seed}, after a full disk"));
                        service = Some(serve(&data));
                    }
                    None => {
                        std::fs::remove_file(filler).unwrap();
                        service = Some(running);
                    }
                }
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
        workers[w].0.signal("-CONT");
    }
    for (link, _) in down.drain(..) {
        set_link(&link, true);
    }

    let experiments = states(&rt, &address, token).expect("the service answers");
    let mut mismatches = Vec::new();
    for e in &experiments {
        let k: usize = e.request_id.trim_start_matches("chaos-").parse().unwrap();
        let got = stored_results(&data.join("runs").join(&e.id));
        if got != stored_results(&baselines[k]) {
            mismatches.push(format!("experiment {k} ({})", e.controller));
        }
    }
    let service = service.take().expect("the service runs");
    logs += &service.log();
    assert!(service.terminate().success());
    assert!(!logs.contains("panicked"), "seed {seed}: {logs}");
    let mut faults = BTreeMap::new();
    for f in &injected {
        *faults.entry(f.name()).or_default() += 1;
    }
    Summary {
        seed,
        elapsed: started.elapsed(),
        faults,
        disk_stops,
        drops: logs.matches("stopped heartbeating").count(),
        finished: experiments
            .iter()
            .filter(|e| e.state == pb::ExperimentState::Finished as i32)
            .count(),
        mismatches,
    }
}
