//! The `modbots.v1` wire contract: generated protobuf and gRPC types (from `proto/modbots/v1`),
//! and the one place where they are converted to and from the domain types of
//! `modbots-common`. Nothing outside the two sides' wire modules should see these types.

/// Generated protobuf messages and gRPC client/server code.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod pb {
    tonic::include_proto!("modbots.v1");
    pub use crate::network::Network;
}

/// The encoded `FileDescriptorSet` of `modbots.v1`, served by gRPC reflection so that tools
/// such as grpcurl can call the services without the `.proto` files.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/modbots_descriptor.bin"));

/// The reflection service's builder, knowing `modbots.v1` and the standard health service: both
/// servers (the worker's and the master's) serve it, as `v1` and `v1alpha`.
pub fn reflection() -> tonic_reflection::server::Builder<'static> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
}

/// The URI to dial for an address: `host:port` becomes `http://host:port`; a full URI is kept.
pub fn uri(address: &str) -> String {
    if address.contains("://") {
        address.to_string()
    } else {
        format!("http://{address}")
    }
}

/// HTTP/2 flow-control windows for the evaluation traffic, in bytes: the most a sender may have
/// unacknowledged on one stream, and on one connection. h2's default (64 KiB each) is smaller
/// than one message of batched jobs (a centralized job is about 9 KB, and a message holds up to
/// 64), so with it a message stalls on the receiver's window updates several times on its way:
/// `modbots bench-scheduler --controller centralized` dispatched batched jobs at under half the
/// rate of one call per job (docs/proto.md, "Speed"). A receiver buffers at most this much per
/// stream, so it bounds memory as the message size limits already do.
const STREAM_WINDOW: u32 = 8 << 20;
/// See [`STREAM_WINDOW`].
const CONNECTION_WINDOW: u32 = 32 << 20;

/// The server for an `Evaluator` service (a worker, or a benchmark's stand-in), with the
/// evaluation traffic's flow-control windows ([`STREAM_WINDOW`]): the worker receives the jobs.
pub fn evaluator_server() -> tonic::transport::Server {
    tonic::transport::Server::builder()
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
}

/// `endpoint` with the evaluation traffic's flow-control windows: the master's side of an
/// `Evaluator` connection, which receives the results.
pub fn evaluator_endpoint(endpoint: tonic::transport::Endpoint) -> tonic::transport::Endpoint {
    endpoint
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
}

pub mod auth;
mod convert;
mod jobs;
pub mod join;
pub mod network;
mod replies;

pub use convert::{
    Job, MAX_WIRE_GENES, MAX_WIRE_MODULES, WIRE_REVISION, WireError, evaluation_from_proto,
    evaluation_to_proto, genome_from_bytes, genome_from_proto, genome_to_bytes, genome_to_proto,
    job_from_proto, job_to_proto, settings_from_proto, settings_to_proto,
};
pub use jobs::{EVALUATE_STREAM_PATH, EncodedJob, EncodedRequest, JobClient, WireGenome};
pub use replies::{Replies, ResultSender};
