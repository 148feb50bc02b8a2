//! Jobs as the master sends them: each genome encoded once, when it is made, and its bytes
//! shared from then on by the store and by every job that carries it.
//!
//! The master encodes a new genome anyway, to store it and to key the fitness cache on its
//! digest ([`WireGenome`]). Building a `modbots.v1.EvalJob` for it would convert the domain
//! genome a second time, and prost would then walk the message again to encode it: together
//! with cloning the genome into the scheduler's batch, that was about a tenth of the master's
//! CPU in `modbots bench-cluster`. [`EncodedJob`] and [`EncodedRequest`] are the same
//! messages with the genome field declared as bytes: protobuf encodes an embedded message and
//! a `bytes` field alike (a length-delimited field), so the worker receives exactly the bytes
//! of an `EvaluateRequest` (`encoded_messages_are_the_bytes_of_the_generated_ones` checks
//! it), and [`JobClient`] sends them on the `Evaluator` calls that carry jobs.

use crate::auth::PresentToken;
use crate::convert::{WireError, genome_from_bytes, genome_to_bytes, settings_to_proto};
use crate::pb;
use bytes::Bytes;
use modbots_common::{EvalSettings, Genome};
use tonic::codegen::http::uri::PathAndQuery;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// A genome encoded once as the bytes of its `modbots.v1.Genome` message: what the master
/// stores, hashes for the fitness cache and sends to workers. Cloning shares the bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WireGenome(Bytes);

impl WireGenome {
    /// Encodes `genome` (the bytes of [`genome_to_bytes`]).
    pub fn of(genome: &Genome) -> WireGenome {
        WireGenome(Bytes::from(genome_to_bytes(genome)))
    }

    /// The bytes, shared.
    pub fn bytes(&self) -> Bytes {
        self.0.clone()
    }

    /// The genome back, validated as on the wire.
    pub fn genome(&self) -> Result<Genome, WireError> {
        genome_from_bytes(&self.0)
    }
}

/// The gRPC path of `Evaluator.EvaluateStream`, the call [`EncodedRequest`]s travel on: the
/// master's [`JobClient`] sends them there, and a server that reads them as they are (the
/// cluster benchmark's simulated workers) routes it.
pub const EVALUATE_STREAM_PATH: &str = "/modbots.v1.Evaluator/EvaluateStream";

/// `modbots.v1.EvalJob` with its genome already encoded: on the wire, the same bytes.
#[derive(Clone, PartialEq, prost::Message)]
pub struct EncodedJob {
    /// Chosen by the master; the result carries it back.
    #[prost(string, tag = "1")]
    pub job_id: String,
    /// The bytes of the `modbots.v1.Genome` message.
    #[prost(bytes = "bytes", tag = "2")]
    pub genome: Bytes,
    /// The settings.
    #[prost(message, optional, tag = "3")]
    pub settings: Option<pb::EvalSettings>,
}

impl EncodedJob {
    /// Job `id`: `genome` with `settings`.
    pub fn new(id: String, genome: &WireGenome, settings: &EvalSettings) -> EncodedJob {
        EncodedJob {
            job_id: id,
            genome: genome.bytes(),
            settings: Some(settings_to_proto(settings)),
        }
    }
}

/// `modbots.v1.EvaluateRequest` of [`EncodedJob`]s: on the wire, the same bytes.
#[derive(Clone, PartialEq, prost::Message)]
pub struct EncodedRequest {
    /// The jobs.
    #[prost(message, repeated, tag = "1")]
    pub jobs: Vec<EncodedJob>,
    /// Ids of jobs sent earlier on the call whose results are no longer wanted.
    #[prost(string, repeated, tag = "2")]
    pub cancel: Vec<String>,
}

/// The master's client for the `Evaluator` calls that carry jobs, `Evaluate` and
/// `EvaluateStream`, sending [`EncodedRequest`]s; what the generated client would do with an
/// `EvaluateRequest` of the same bytes.
#[derive(Debug, Clone)]
pub struct JobClient(tonic::client::Grpc<InterceptedService<Channel, PresentToken>>);

/// A codec for the messages a job call sends and receives.
type Codec<Reply> = tonic_prost::ProstCodec<EncodedRequest, Reply>;

impl JobClient {
    /// A client on `channel`, presenting `token` and with the given message size limits.
    pub fn new(
        channel: Channel,
        token: PresentToken,
        max_decoding: usize,
        max_encoding: usize,
    ) -> JobClient {
        JobClient(
            tonic::client::Grpc::new(InterceptedService::new(channel, token))
                .max_decoding_message_size(max_decoding)
                .max_encoding_message_size(max_encoding),
        )
    }

    /// `Evaluate`: the results of one request's jobs, in the order they finish.
    pub async fn evaluate(
        &mut self,
        request: EncodedRequest,
    ) -> Result<tonic::Streaming<pb::EvalResult>, tonic::Status> {
        self.ready().await?;
        let request = method(tonic::Request::new(request), "Evaluate");
        let path = PathAndQuery::from_static("/modbots.v1.Evaluator/Evaluate");
        let codec: Codec<pb::EvalResult> = Default::default();
        Ok(self
            .0
            .server_streaming(request, path, codec)
            .await?
            .into_inner())
    }

    /// `EvaluateStream`: `requests` out as they come, the worker's replies back.
    pub async fn evaluate_stream<S>(
        &mut self,
        requests: S,
    ) -> Result<tonic::Streaming<pb::EvaluateReply>, tonic::Status>
    where
        S: tonic::codegen::tokio_stream::Stream<Item = EncodedRequest> + Send + 'static,
    {
        self.ready().await?;
        let request = method(tonic::Request::new(requests), "EvaluateStream");
        let path = PathAndQuery::from_static(EVALUATE_STREAM_PATH);
        let codec: Codec<pb::EvaluateReply> = Default::default();
        Ok(self.0.streaming(request, path, codec).await?.into_inner())
    }

    async fn ready(&mut self) -> Result<(), tonic::Status> {
        self.0
            .ready()
            .await
            .map_err(|e| tonic::Status::unknown(format!("the worker's channel is not ready: {e}")))
    }
}

/// `request` marked as a call of `Evaluator`'s `name`, as generated clients mark theirs.
fn method<T>(mut request: tonic::Request<T>, name: &'static str) -> tonic::Request<T> {
    request
        .extensions_mut()
        .insert(tonic::codegen::GrpcMethod::new(
            "modbots.v1.Evaluator",
            name,
        ));
    request
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job_to_proto;
    use modbots_common::body::InitialBody;
    use modbots_common::rng::{Rng, Stream};
    use modbots_common::{ControllerKind, EvalSettings};
    use prost::Message;

    #[test]
    fn encoded_messages_are_the_bytes_of_the_generated_ones() {
        let settings = EvalSettings::default();
        let genomes: Vec<Genome> = ControllerKind::ALL
            .iter()
            .enumerate()
            .map(|(i, &kind)| {
                Genome::random(
                    kind,
                    &InitialBody::default(),
                    &mut Rng::new(
                        7,
                        Stream::Initial {
                            individual: i as u64,
                        },
                    ),
                )
            })
            .collect();
        let generated = pb::EvaluateRequest {
            jobs: genomes
                .iter()
                .enumerate()
                .map(|(i, g)| job_to_proto(format!("3.{i}"), g, &settings))
                .collect(),
            cancel: vec!["2.5".into(), "2.9".into()],
        };
        let encoded = EncodedRequest {
            jobs: genomes
                .iter()
                .enumerate()
                .map(|(i, g)| EncodedJob::new(format!("3.{i}"), &WireGenome::of(g), &settings))
                .collect(),
            cancel: vec!["2.5".into(), "2.9".into()],
        };
        let bytes = encoded.encode_to_vec();
        assert_eq!(bytes, generated.encode_to_vec());
        assert_eq!(encoded.encoded_len(), bytes.len());
        // And the generated message decodes from them, genomes and all.
        assert_eq!(pb::EvaluateRequest::decode(&bytes[..]).unwrap(), generated);
        for (g, job) in genomes.iter().zip(&encoded.jobs) {
            let wire = WireGenome(job.genome.clone());
            assert_eq!(&wire.genome().unwrap(), g);
        }
    }

    #[test]
    fn a_wire_genome_is_its_genome_s_bytes_and_shares_them_when_cloned() {
        let g = Genome::random(
            ControllerKind::Centralized,
            &InitialBody::default(),
            &mut Rng::new(1, Stream::Initial { individual: 0 }),
        );
        let wire = WireGenome::of(&g);
        assert_eq!(wire.bytes(), genome_to_bytes(&g));
        assert_eq!(wire.clone().bytes().as_ptr(), wire.bytes().as_ptr());
        assert_eq!(wire.genome().unwrap(), g);
        let err = WireGenome(Bytes::from_static(b"\xff\xff"))
            .genome()
            .unwrap_err();
        assert!(err.to_string().contains("not a modbots.v1.Genome"), "{err}");
    }
}
