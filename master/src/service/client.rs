//! The clients' side of the `Experiments` service (the command line's `submit`, `list`, `watch`,
//! `cancel` and `results`, and the Python package's `Client`): a connection and one call per
//! command, answering in the views of [`super::convert`] (protobuf stops here), and [`Follow`],
//! which follows an experiment across broken streams. A refused call is a `tonic::Status`.

pub use super::convert::{ExperimentView, GenerationView, IndividualView};
use crate::store::ExperimentState;
use anyhow::Context;
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// The address clients use unless told otherwise (also `MODBOTS_SERVER`).
pub const DEFAULT_SERVER: &str = "127.0.0.1:50051";

/// A connection to a service.
pub struct ServiceClient(ExperimentsClient<InterceptedService<Channel, PresentToken>>);

/// One event of a Watch stream.
pub enum WatchEvent {
    /// The experiment's status (first, and on every change of state).
    Status(ExperimentView),
    /// A committed generation.
    Generation(GenerationView),
}

/// What Results answers.
pub enum ResultsView {
    /// Every generation's statistics.
    Generations(Vec<GenerationView>),
    /// One stored individual.
    Individual(Box<IndividualView>),
}

impl ServiceClient {
    /// Connects to `server` (default: `MODBOTS_SERVER`, else [`DEFAULT_SERVER`]), presenting
    /// `token` on every call.
    pub async fn connect(
        server: Option<&str>,
        token: Option<&Token>,
    ) -> anyhow::Result<ServiceClient> {
        let address = server
            .map(str::to_string)
            .or_else(|| std::env::var("MODBOTS_SERVER").ok())
            .unwrap_or_else(|| DEFAULT_SERVER.to_string());
        let channel = tonic::transport::Endpoint::from_shared(modbots_proto::uri(&address))
            .with_context(|| format!("bad server address {address:?}"))?
            .connect_timeout(Duration::from_secs(10))
            .connect()
            .await
            .with_context(|| format!("cannot reach the modbots service at {address}"))?;
        Ok(ServiceClient(ExperimentsClient::with_interceptor(
            channel,
            PresentToken::new(token),
        )))
    }

    /// Submits a spec with its weight; returns the experiment's id and whether this call
    /// created it.
    pub async fn submit(
        &mut self,
        request_id: String,
        name: String,
        config_toml: String,
        weight: u32,
    ) -> Result<(String, bool), tonic::Status> {
        let r = self
            .0
            .submit(pb::SubmitRequest {
                request_id,
                config_toml,
                name,
                weight,
            })
            .await?
            .into_inner();
        Ok((r.id, r.created))
    }

    /// Every experiment.
    pub async fn list(&mut self) -> Result<Vec<ExperimentView>, tonic::Status> {
        let list = self.0.list(pb::ListRequest {}).await?.into_inner();
        Ok(list.experiments.into_iter().map(Into::into).collect())
    }

    /// Follows an experiment from `from_generation`.
    pub async fn watch(
        &mut self,
        id: String,
        from_generation: u64,
    ) -> Result<Watch, tonic::Status> {
        let stream = self
            .0
            .watch(pb::WatchRequest {
                id,
                from_generation,
            })
            .await?
            .into_inner();
        Ok(Watch(stream))
    }

    /// Cancels an experiment.
    pub async fn cancel(&mut self, id: String) -> Result<ExperimentView, tonic::Status> {
        let s = self.0.cancel(pb::CancelRequest { id }).await?.into_inner();
        Ok(s.into())
    }

    /// An experiment's generations, a stored individual, or a best genome.
    pub async fn results(
        &mut self,
        id: String,
        generation: Option<u64>,
        individual: Option<u32>,
        best_genome: bool,
    ) -> Result<ResultsView, tonic::Status> {
        let r = self
            .0
            .results(pb::ResultsRequest {
                id,
                generation,
                individual,
                best_genome,
            })
            .await?
            .into_inner();
        Ok(match r.individual {
            Some(i) => ResultsView::Individual(Box::new(i.into())),
            None => ResultsView::Generations(r.generations.into_iter().map(Into::into).collect()),
        })
    }
}

/// An open Watch stream.
pub struct Watch(tonic::Streaming<pb::WatchEvent>);

impl Watch {
    /// The next event (None: the stream ended).
    pub async fn next(&mut self) -> Result<Option<WatchEvent>, tonic::Status> {
        loop {
            let Some(event) = self.0.message().await? else {
                return Ok(None);
            };
            match event.event {
                Some(pb::watch_event::Event::Status(s)) => {
                    return Ok(Some(WatchEvent::Status(s.into())));
                }
                Some(pb::watch_event::Event::Generation(g)) => {
                    return Ok(Some(WatchEvent::Generation(g.into())));
                }
                // An event of a newer service: nothing this client can show.
                None => continue,
            }
        }
    }
}

/// The request id `modbots submit` gives a spec without one: a hash of the spec and the name,
/// so that submitting the same file again returns the same experiment.
pub fn default_request_id(config_toml: &str, name: &str) -> String {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    h.update(config_toml.as_bytes());
    h.update([0]);
    h.update(name.as_bytes());
    let hex: String = h
        .finalize()
        .iter()
        .take(16)
        .map(|b| format!("{b:02x}"))
        .collect();
    format!("spec-{hex}")
}

/// Consecutive broken or ended streams [`Follow`] reconnects after (a second apart), so that a
/// restarted service is followed, before it gives up.
pub const FOLLOW_ATTEMPTS: u32 = 30;

/// Follows an experiment until it reaches a final state (`modbots watch`, Python's
/// `Client.watch`): every generation once, in order, and the final status last. When the stream
/// breaks or ends early (the service restarted, the network dropped), it reconnects and watches
/// again from the generation after the last one seen, up to [`FOLLOW_ATTEMPTS`] times in a row.
/// A refusal (unknown id, bad token) ends it with that status.
///
/// The service sends a stream's status first: for an experiment that finished while the client
/// was away, a final status and then the generations it missed. The final status is held back
/// until the stream has delivered them and ended.
pub struct Follow {
    server: Option<String>,
    token: Option<Token>,
    id: String,
    next_generation: u64,
    lost: u32,
    stream: Option<Watch>,
    /// A final status, reported once the stream has ended.
    held: Option<ExperimentView>,
    done: bool,
}

impl Follow {
    /// Follows experiment `id` on `server` (as [`ServiceClient::connect`] takes it) from
    /// generation `from_generation`.
    pub fn new(
        server: Option<String>,
        token: Option<Token>,
        id: String,
        from_generation: u64,
    ) -> Follow {
        Follow {
            server,
            token,
            id,
            next_generation: from_generation,
            lost: 0,
            stream: None,
            held: None,
            done: false,
        }
    }

    /// The next event; None once a final state has been reported.
    pub async fn next(&mut self) -> anyhow::Result<Option<WatchEvent>> {
        loop {
            if self.done {
                return Ok(None);
            }
            let got = match self.stream.as_mut() {
                Some(stream) => stream.next().await.map_err(anyhow::Error::from),
                None => match self.open().await {
                    Ok(stream) => {
                        self.stream = Some(stream);
                        continue;
                    }
                    Err(e) => Err(e),
                },
            };
            match got {
                Ok(Some(WatchEvent::Status(s)))
                    if s.state.is_some_and(ExperimentState::is_final) =>
                {
                    self.held = Some(s);
                    continue;
                }
                Ok(Some(event)) => {
                    if let WatchEvent::Generation(g) = &event {
                        self.next_generation = g.generation + 1;
                        self.lost = 0;
                    }
                    return Ok(Some(event));
                }
                Ok(None) if self.held.is_some() => {
                    self.done = true;
                    return Ok(self.held.take().map(WatchEvent::Status));
                }
                Ok(None) => self.lose(anyhow::anyhow!(
                    "the watch of {} ended {FOLLOW_ATTEMPTS} times in a row before a final state",
                    self.id
                ))?,
                Err(e) => {
                    let refused = e.downcast_ref::<tonic::Status>().is_some_and(|s| {
                        s.code() != tonic::Code::Unavailable && s.code() != tonic::Code::Unknown
                    });
                    if refused {
                        return Err(e);
                    }
                    self.lose(e)?;
                }
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
    }

    async fn open(&self) -> anyhow::Result<Watch> {
        let mut client =
            ServiceClient::connect(self.server.as_deref(), self.token.as_ref()).await?;
        Ok(client.watch(self.id.clone(), self.next_generation).await?)
    }

    /// Counts a lost stream; `error` once too many were lost in a row.
    fn lose(&mut self, error: anyhow::Error) -> anyhow::Result<()> {
        self.stream = None;
        self.lost += 1;
        if self.lost > FOLLOW_ATTEMPTS {
            return Err(error);
        }
        Ok(())
    }
}
