//! Compiles `modbots/v1/*.proto` with protox (pure Rust: no system protoc needed).

fn main() {
    let files = [
        "modbots/v1/genome.proto",
        "modbots/v1/evaluator.proto",
        "modbots/v1/experiments.proto",
        "modbots/v1/workers.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={f}");
    }
    let fds = protox::compile(files, ["."]).expect("the .proto files compile");
    // The encoded descriptors, for the gRPC reflection service.
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    std::fs::write(
        out.join("modbots_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )
    .expect("write the descriptor set");
    tonic_prost_build::configure()
        // Written by hand, its columns kept as their packed bytes (src/network.rs).
        .extern_path(".modbots.v1.Network", "crate::network::Network")
        .build_server(true)
        .build_client(true)
        .compile_fds(fds)
        .expect("code generation");
}
