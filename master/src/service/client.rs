//! The command-line clients' side of the `Experiments` service: a connection and one call per
//! command, answering in the views of [`super::convert`] (protobuf stops here). A refused call is
//! a `tonic::Status`, which the command line turns into its exit status.

use super::convert::{ExperimentView, GenerationView, IndividualView};
use anyhow::Context;
use modbots_proto::auth::{PresentToken, Token};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// The address clients use unless told otherwise (also `MODBOTS_SERVER`).
pub(crate) const DEFAULT_SERVER: &str = "127.0.0.1:50051";

/// A connection to a service.
pub(crate) struct ServiceClient(ExperimentsClient<InterceptedService<Channel, PresentToken>>);

/// One event of a Watch stream.
pub(crate) enum WatchEvent {
    /// The experiment's status (first, and on every change of state).
    Status(ExperimentView),
    /// A committed generation.
    Generation(GenerationView),
}

/// What Results answers.
pub(crate) enum ResultsView {
    /// Every generation's statistics.
    Generations(Vec<GenerationView>),
    /// One stored individual.
    Individual(Box<IndividualView>),
}

impl ServiceClient {
    /// Connects to `server` (default: `MODBOTS_SERVER`, else [`DEFAULT_SERVER`]), presenting
    /// `token` on every call.
    pub(crate) async fn connect(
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
    pub(crate) async fn submit(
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
    pub(crate) async fn list(&mut self) -> Result<Vec<ExperimentView>, tonic::Status> {
        let list = self.0.list(pb::ListRequest {}).await?.into_inner();
        Ok(list.experiments.into_iter().map(Into::into).collect())
    }

    /// Follows an experiment from `from_generation`.
    pub(crate) async fn watch(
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
    pub(crate) async fn cancel(&mut self, id: String) -> Result<ExperimentView, tonic::Status> {
        let s = self.0.cancel(pb::CancelRequest { id }).await?.into_inner();
        Ok(s.into())
    }

    /// An experiment's generations, a stored individual, or a best genome.
    pub(crate) async fn results(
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
pub(crate) struct Watch(tonic::Streaming<pb::WatchEvent>);

impl Watch {
    /// The next event (None: the stream ended).
    pub(crate) async fn next(&mut self) -> Result<Option<WatchEvent>, tonic::Status> {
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
